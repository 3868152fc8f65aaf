"""Load VOCASET (for users who have it) into a :class:`~psfa.data.Corpus`.

VOCASET is not downloadable here; this reads the release's training-data layout::

    VOCASET/
      data_verts.npy         (frames, 5023, 3) float32 in metres, all sequences, 60 fps
      raw_audio_fixed.pkl    {subject: {sequence: {"audio": int16 (S,), "sample_rate": int}}}
      templates.pkl          {subject: (5023, 3) metres}
      subj_seq_to_idx.pkl    {subject: {sequence: {frame_number: row of data_verts}}}

and, optionally, the per-sequence layout of derived releases (``vertices_npy/<subject>_<sequence>.npy``
holding ``(T, 5023 * 3)`` metres at 60 fps, ``wav/<subject>_<sequence>.wav``, ``templates.pkl``).

The pickles are read with a restricted unpickler that only rebuilds dicts, lists, numbers, strings and
numpy arrays (nothing can execute code). Motion becomes displacements from the subject's template in
mm, resampled from 60 to 25 fps; audio is resampled to 16 kHz. VOCASET has no transcripts: pass a TSV
(``subject<TAB>sequence<TAB>text``), or ``same_name_same_sentence=True`` when equal sequence names mean
the same sentence, to let the sampler pair subjects.
"""

from __future__ import annotations

import io
import logging
import pickle
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from psfa.audio.decode import load_audio, resample_audio
from psfa.data.clip import FPS, SAMPLE_RATE, Clip, check_id, resample_motion
from psfa.data.corpus import Corpus, CorpusError

log = logging.getLogger(__name__)

VOCASET_FPS = 60.0
FLAME_TOPOLOGY = "flame5023"

_ALLOWED = {
    ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
    ("numpy", "ndarray"), ("numpy", "dtype"), ("collections", "OrderedDict"),
    ("numpy.core.numeric", "_frombuffer"), ("numpy._core.numeric", "_frombuffer"),
    ("_codecs", "encode"),  # protocol-2 pickles store array bytes as latin-1 text
}


class _SafeUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        if (module, name) in _ALLOWED:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"refusing to load {module}.{name} from a data pickle")


def safe_load_pickle(path: Path) -> Any:
    """Unpickle plain data (dicts, lists, numbers, strings, numpy arrays) only; Python 2 pickles too."""
    with open(path, "rb") as f:
        return _SafeUnpickler(io.BytesIO(f.read()), encoding="latin1").load()


def read_transcripts(path: Path) -> dict[tuple[str, str], str]:
    out = {}
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        parts = line.rstrip("\n").split("\t")
        if len(parts) >= 3 and not line.startswith("#"):
            out[(parts[0], parts[1])] = parts[2]
    return out


def _sequences(root: Path) -> tuple[dict, Callable[[str, str], tuple[np.ndarray, np.ndarray, int]]]:
    """(subject -> [sequences]) and a reader returning (vertices (T, N, 3) m, audio, rate)."""
    if (root / "data_verts.npy").is_file():
        verts = np.load(root / "data_verts.npy", mmap_mode="r", allow_pickle=False)
        index = safe_load_pickle(root / "subj_seq_to_idx.pkl")
        audio = safe_load_pickle(root / "raw_audio_fixed.pkl")

        def read(subject: str, seq: str):
            frames = index[subject][seq]
            rows = [frames[k] for k in sorted(frames)]
            a = audio[subject][seq]
            return np.asarray(verts[rows], np.float32), np.asarray(a["audio"]), int(a["sample_rate"])

        listing: dict[str, list[str]] = {s: sorted(seqs) for s, seqs in index.items()}
        return listing, read
    if (root / "vertices_npy").is_dir():
        listing = {}
        for path in sorted((root / "vertices_npy").glob("*.npy")):
            subject, _, seq = path.stem.rpartition("_")
            if subject:
                listing.setdefault(subject, []).append(seq)

        def read(subject: str, seq: str):
            v = np.load(root / "vertices_npy" / f"{subject}_{seq}.npy", allow_pickle=False)
            a = load_audio(root / "wav" / f"{subject}_{seq}.wav")
            return np.asarray(v, np.float32).reshape(len(v), -1, 3), a, SAMPLE_RATE

        return listing, read
    raise CorpusError(f"{root} is not a VOCASET folder (no data_verts.npy or vertices_npy/)")


def load_vocaset(root: Path | str, out_dir: Path | str, topology: str = FLAME_TOPOLOGY,
                 transcripts: Path | None = None, same_name_same_sentence: bool = False,
                 subjects: list[str] | None = None, progress: Callable[[str, float], None] | None = None) -> Corpus:
    """Convert a VOCASET folder into a corpus at ``out_dir``. Returns the corpus."""
    root = Path(root)
    listing, read = _sequences(root)
    templates = safe_load_pickle(root / "templates.pkl")
    texts = read_transcripts(transcripts) if transcripts else {}
    chosen = subjects or sorted(listing)
    corpus = Corpus.create(out_dir, topology, meta={"source": "vocaset", "root": str(root)})
    jobs = [(s, q) for s in chosen for q in listing.get(s, [])]
    if not jobs:
        raise CorpusError(f"no sequences found in {root} for subjects {chosen}")
    clips = []
    for done, (subject, seq) in enumerate(jobs, start=1):
        check_id(subject, "subject id")
        verts, audio, rate = read(subject, seq)
        template = np.asarray(templates[subject], np.float32).reshape(-1, 3)
        if verts.shape[1:] != template.shape:
            raise CorpusError(f"{subject}/{seq}: vertices {verts.shape[1:]} do not match the template {template.shape}")
        disp = (verts - template[None]) * 1000.0
        motion = resample_motion(disp, VOCASET_FPS, FPS)
        audio = np.asarray(audio)
        if audio.dtype.kind in "iu":
            audio = audio.astype(np.float32) / float(np.iinfo(audio.dtype).max)
        if audio.ndim > 1:
            audio = audio.mean(axis=1)
        audio = resample_audio(audio.astype(np.float32), rate, SAMPLE_RATE)
        n = motion.shape[0] * int(SAMPLE_RATE / FPS)
        audio = np.pad(audio[:n], (0, max(0, n - audio.size)))
        text = texts.get((subject, seq), f"vocaset {seq}" if same_name_same_sentence else "")
        clips.append(Clip(subject=subject, sentence=seq, transcript=text, audio=audio, displacements=motion,
                          topology=topology, source="vocaset", identity=template * 1000.0))
        if progress:
            progress("vocaset", done / len(jobs))
    corpus.add_many(clips)
    log.info("loaded %d VOCASET sequences (%.1f min)", len(clips), corpus.minutes)
    return corpus
