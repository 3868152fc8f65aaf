"""Quality protocol on a real person's clips: tracked, trained with auxiliary corpora, validated.

A person is named with training and validation sources; a source is a video path, optionally with a
time range (``clip.mp4@0-40`` = its first 40 s). Every video is tracked once (cached under the work
folder), the training part is cut into clips at pauses, and each variant is trained on the person's
clips plus the auxiliary corpora (``baseline``: the person's clips only). Validation runs on the
whole validation recordings, audio-driven, on tracked frames only.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from psfa.audio.alignment import align_phones, bilabial_segments
from psfa.bench import metrics as M
from psfa.bench import plots
from psfa.bench.config import RealQualityConfig
from psfa.bench.variants import TrainedVariant, audio_driven, style_code_of, train_variant
from psfa.data.corpus import Corpus
from psfa.data.synth import make_corpus
from psfa.errors import UserError
from psfa.export.animation import Animation
from psfa.inference.generate import audio_to_windows
from psfa.pipeline import default_aux_corpus, enroll
from psfa.progress import Progress
from psfa.render import render_mp4
from psfa.settings import get_settings
from psfa.topology import get_topology
from psfa.tracking import track
from psfa.tracking.asr import transcribe
from psfa.tracking.config import TrackConfig
from psfa.tracking.recording import Recording
from psfa.training.checkpoint import load_checkpoint

log = logging.getLogger(__name__)

_RANGE = re.compile(r"^(?P<path>.+?)@(?P<a>\d+(?:\.\d+)?)[-:](?P<b>\d+(?:\.\d+)?)$")


@dataclass(frozen=True)
class Source:
    """A video (or a saved recording folder), optionally restricted to ``[start_s, end_s)``."""

    path: Path
    start_s: float = 0.0
    end_s: float | None = None

    @classmethod
    def parse(cls, text: str) -> Source:
        m = _RANGE.match(text)
        if m:
            a, b = float(m["a"]), float(m["b"])
            if b <= a:
                raise UserError(f"empty time range in {text!r}")
            return cls(Path(m["path"]), a, b)
        return cls(Path(text))

    @property
    def label(self) -> str:
        if self.end_s is None:
            return self.path.name if self.start_s == 0 else f"{self.path.name}@{self.start_s:g}-"
        return f"{self.path.name}@{self.start_s:g}-{self.end_s:g}"


@dataclass
class Person:
    name: str
    train: list[Source]
    val: list[Source]
    notes: list[str] = field(default_factory=list)

    @property
    def subject_id(self) -> str:
        return re.sub(r"[^A-Za-z0-9_.-]+", "_", self.name).strip("._-") or "person"


def track_cached(path: Path, cache: Path):
    """Track ``path`` once; later calls load the saved recording. A recording folder loads as is."""
    path = Path(path)
    if Recording.is_folder(path):
        rec = Recording.load(path)
        ensure_transcript(rec)
        return rec
    if not path.is_file():
        raise UserError(f"video {path} not found")
    st = path.stat()
    key = hashlib.sha256(f"{path.resolve()}|{st.st_size}|{int(st.st_mtime)}".encode()).hexdigest()[:12]
    folder = cache / f"{path.stem}-{key}"
    if Recording.is_folder(folder):
        rec = Recording.load(folder)
    else:
        rec = track(path, out_dir=folder, config=TrackConfig(min_seconds=1.0, max_seconds=600.0))
    if not rec.words:
        ensure_transcript(rec)
        rec.save(folder)
    return rec


def ensure_transcript(rec) -> None:
    """Recognise the speech (pocketsphinx) when the recording has no transcript with word times."""
    if rec.words:
        return
    t = transcribe(rec.audio, rec.sample_rate)
    rec.words = [(str(w), float(a), float(b)) for w, a, b in t.words]
    rec.transcript = t.text
    log.info("%s: transcribed %d words (no transcript came with the recording)", rec.source, len(rec.words))


def slice_recording(rec, start_s: float, end_s: float | None):
    """The part ``[start_s, end_s)`` of a recording (motion, audio, words shifted to start at 0)."""
    a = max(0, int(round(start_s * rec.fps)))
    b = rec.num_frames if end_s is None else min(rec.num_frames, int(round(end_s * rec.fps)))
    if b - a < 2:
        raise UserError(f"{rec.source}: the range {start_s}-{end_s} s holds no tracked frames")
    hop = rec.sample_rate / rec.fps
    t0, t1 = a / rec.fps, b / rec.fps
    words = [(w, s - t0, e - t0) for w, s, e in rec.words if t0 <= 0.5 * (s + e) < t1]
    return Recording(audio=rec.audio[int(round(a * hop)):int(round(b * hop))], displacements=rec.displacements[a:b],
                     identity=rec.identity, head_pose=rec.head_pose[a:b], confidence=rec.confidence[a:b],
                     transcript=" ".join(w for w, _, _ in words), quality=rec.quality, topology=rec.topology,
                     source=rec.source, words=words, fps=rec.fps, sample_rate=rec.sample_rate)


def load_source(source: Source, cache: Path):
    rec = track_cached(source.path, cache)
    if source.start_s or source.end_s is not None:
        rec = slice_recording(rec, source.start_s, source.end_s)
    return rec


def concat_recordings(recs: list):
    """One recording of several (audio, motion, words back to back; the first one's identity)."""
    if len(recs) == 1:
        return recs[0]
    words, t0 = [], 0.0
    for r in recs:
        words += [(w, a + t0, b + t0) for w, a, b in r.words]
        t0 += r.seconds
    hop = int(recs[0].sample_rate / recs[0].fps)
    audio = np.concatenate([np.pad(r.audio, (0, max(0, r.num_frames * hop - r.audio.size)))[: r.num_frames * hop]
                            for r in recs])
    return Recording(audio=audio, displacements=np.concatenate([r.displacements for r in recs]),
                     identity=recs[0].identity, head_pose=np.concatenate([r.head_pose for r in recs]),
                     confidence=np.concatenate([r.confidence for r in recs]),
                     transcript=" ".join(w for w, _, _ in words), quality=recs[0].quality, topology=recs[0].topology,
                     source=recs[0].source, words=words, fps=recs[0].fps, sample_rate=recs[0].sample_rate)


def enroll_variant(person: Person, train_recs: list, aux: list[Corpus], work: Path) -> TrainedVariant:
    """The ``service`` variant: exactly what the enroll job does (``fast``: fine-tune the shipped base model)."""
    t0 = time.perf_counter()
    res = enroll(concat_recordings(train_recs), work, preset="fast", aux_corpora=aux, subject_id=person.subject_id)
    ck = load_checkpoint(res.checkpoint_dir)
    info = {"models": 1, "steps": res.metrics.get("steps"), "seconds": res.metrics.get("train_seconds"),
            "windows_per_second": res.metrics.get("windows_per_second"), "preset": "fast (base model fine-tuned)",
            "enroll_seconds": round(time.perf_counter() - t0, 1)}
    return TrainedVariant("service", {"*": ck}, {person.subject_id: np.asarray(res.style_code, np.float32)}, info)


def person_corpus(person: Person, recordings: list, root: Path) -> Corpus:
    """The person's training clips as a corpus (rebuilt every run)."""
    clips = []
    for k, (src, rec) in enumerate(zip(person.train, recordings)):
        clips += rec.to_clips(person.subject_id, name=f"{src.path.stem}-{k}")
    corpus = Corpus.rebuild(root, recordings[0].topology, clips)  # before the check, as it always was
    if not clips:
        raise UserError(f"{person.name}: the training videos hold no usable speech segment")
    return corpus


def synthetic_aux(cfg: RealQualityConfig, work_dir: Path) -> Corpus:
    """The synthetic auxiliary corpus: the service's own default at the default size."""
    if cfg.size == "default":
        made = default_aux_corpus(work_dir)
        if made is not None:
            return made
    root = work_dir / f"aux-synth-{cfg.synthetic_subjects}x{cfg.synthetic_sentences}"
    if (root / "index.json").is_file():
        return Corpus(root)
    return make_corpus(root, subjects=cfg.synthetic_subjects, sentences=cfg.synthetic_sentences, seed=0)


def service_aux_corpora(cfg: RealQualityConfig, work_dir: Path) -> list[Corpus]:
    """What the service trains with: the synthetic corpus plus the operator's ``PSFA_AUX_CORPORA``."""
    out = [synthetic_aux(cfg, work_dir)]
    for folder in get_settings().aux_corpora:
        try:
            out.append(Corpus(folder))
        except ValueError as exc:
            log.warning("skipping auxiliary corpus %s: %s", folder, exc)
    return out


def evaluate_person(variant: TrainedVariant, subject: str, val_recs: list, topology) -> dict:
    """Audio-driven predictions on the validation recordings; AVD on tracked frames."""
    feat = variant.featurizer()
    errs, preds = [], []
    for rec in val_recs:
        windows, t = audio_to_windows(rec.audio, feat, rec.transcript or None)
        t = min(t, rec.num_frames)
        pred = audio_driven(variant, subject, windows[:t], feat.silence)
        gt = rec.displacements[:t]
        keep = rec.confidence[:t] > 0
        if keep.sum() == 0:
            continue
        errs.append(M.region_errors(pred[keep], gt[keep], topology))
        preds.append(pred)
    pooled = M.pooled(errs)
    return {"avd_l_mm": pooled.avd_l, "avd_f_mm": pooled.avd_f, "frames": pooled.frames, "predictions": preds}


def run_person(person: Person, cfg: RealQualityConfig, work_dir: Path, out_dir: Path,
               aux: list[Corpus], progress: Progress | None = None) -> dict:
    """Track, train every variant, evaluate AVD and bilabial closure, plot, render. One person's results."""
    report = progress or (lambda stage, fraction: None)
    t0 = time.perf_counter()
    work = Path(work_dir) / "persons" / person.subject_id
    cache = Path(work_dir) / "recordings"
    report(f"{person.name}: track", 0.0)
    train_recs = [load_source(s, cache) for s in person.train]
    val_recs = [load_source(s, cache) for s in person.val]
    topology = get_topology(train_recs[0].topology)
    corpus = person_corpus(person, train_recs, work / "corpus")
    aux = [c for c in aux if c.topology == corpus.topology and person.subject_id not in c.subjects]
    # bilabial segments of the validation audio (forced alignment against the transcript)
    spans, gt_gaps, align_notes = [], [], []
    for rec in val_recs:
        phones = align_phones(rec.audio, rec.transcript) if rec.transcript else []
        if not rec.transcript:
            align_notes.append(f"{rec.source}: no transcript, no bilabial segments")
        spans.append([p.frames(rec.fps, rec.num_frames) for p in bilabial_segments(phones)])
        gt_gaps.append(M.lip_gap(rec.displacements, rec.identity, topology))
    thr = M.closure_threshold(gt_gaps, spans)
    variants: dict[str, dict] = {}
    trained: dict[str, TrainedVariant] = {}
    for k, name in enumerate(cfg.variants):
        report(f"{person.name}: train {name}", k / len(cfg.variants))
        if name == "service":
            v = enroll_variant(person, train_recs, aux, work / "service")
        else:
            corpora = [corpus] if name == "baseline" else [corpus] + aux
            v = train_variant(name, cfg.budget, corpora, [person.subject_id], work / "models" / name,
                              identity=train_recs[0].identity)
        trained[name] = v
        ev = evaluate_person(v, person.subject_id, val_recs, topology)
        preds = ev.pop("predictions")
        pred_gaps = [M.lip_gap(p, r.identity, topology) for p, r in zip(preds, val_recs)]
        closure = M.closure_metrics(pred_gaps, gt_gaps, spans, thr.threshold_mm)
        variants[name] = {**ev, "closure": closure.to_dict(), "train": v.train, "_preds": preds,
                          "_gaps": pred_gaps}
        log.info("%s %s: AVD-L %.3f mm, closure recall %s", person.name, name, ev["avd_l_mm"], closure.recall)
    # plots and the side-by-side video
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = f"quality_{person.subject_id}"
    files = {}
    if val_recs:
        n = min(len(gt_gaps[0]), int(15 * 25))
        files["lip_gap"] = plots.lip_gap_curves(
            gt_gaps[0][:n].tolist(), {k: v["_gaps"][0][:n].tolist() for k, v in variants.items() if v["_gaps"]},
            [s for s in spans[0] if s[0] < n], out_dir / f"{stem}_lip_gap.png",
            f"{person.name}: inner-lip gap, first validation {n / 25:.0f} s", thr.threshold_mm).name
    pca = _style_plot(trained, person, corpus, val_recs, out_dir / f"{stem}_style_pca.png")
    if pca:
        files["style_pca"] = pca.name
    video = _side_by_side(variants, val_recs, topology, cfg, out_dir / f"{stem}_side_by_side.mp4")
    if video:
        files["video"] = video
    for entry in variants.values():
        entry.pop("_preds")
        entry.pop("_gaps")
    return {
        "name": person.name, "subject": person.subject_id,
        "train": [s.label for s in person.train], "val": [s.label for s in person.val],
        "train_seconds": round(sum(c.seconds for c in corpus.infos), 2),
        "val_seconds": round(sum(r.seconds for r in val_recs), 2),
        "aux_corpora": [{"path": str(c.root), "subjects": len(c.subjects), "minutes": round(c.minutes, 2)} for c in aux],
        "bilabial_segments": sum(len(s) for s in spans), "closure_threshold": thr.to_dict(),
        "variants": variants, "files": files, "notes": person.notes + align_notes,
        "tracking_quality": [r.quality.get("tracked_fraction") for r in train_recs + val_recs],
        "seconds": round(time.perf_counter() - t0, 1),
    }


def _style_plot(trained: dict[str, TrainedVariant], person: Person, corpus: Corpus, val_recs: list, path: Path):
    name = next((n for n in ("full", "service") if n in trained and trained[n].has_encoder), None)
    if name is None:
        return None
    v = trained[name]
    codes: list[Any] = []  # E_S codes (has_encoder: never None)
    labels: list[str] = []
    for info in corpus.infos:
        codes.append(style_code_of(v, corpus.load(info.id).displacements))
        labels.append(f"{person.subject_id} (train)")
    for rec in val_recs:
        codes.append(style_code_of(v, rec.displacements))
        labels.append(f"{person.subject_id} (val)")
    return plots.style_pca(np.stack(codes), labels, path, f"style codes ({name} model, {person.name})",
                           references=v.styles)


def _side_by_side(variants: dict, val_recs: list, topology, cfg: RealQualityConfig, path: Path) -> str | None:
    name = next((n for n in ("full", "service") if n in variants and variants[n]["_preds"]), None)
    if name is None or not val_recs:
        return None
    rec = val_recs[0]
    n = min(len(variants[name]["_preds"][0]), int(cfg.render_seconds * 25))
    audio = rec.audio[: int(n * rec.sample_rate / rec.fps)]
    anim = Animation(displacements=variants[name]["_preds"][0][:n].astype(np.float32), identity=rec.identity,
                     triangles=topology.triangles, fps=25.0, topology=topology.name, audio=audio,
                     sample_rate=rec.sample_rate)
    try:
        render_mp4(anim, path, mode="side_by_side", size=cfg.render_size, ground_truth=rec.displacements[:n])
    except Exception as exc:  # noqa: BLE001 - rendering needs EGL; the numbers do not
        log.warning("side-by-side video not rendered: %s", exc)
        return None
    return path.name


#: The persons of the real-clip protocol (names and clips: data, not code).
REAL_PROTOCOL = Path(__file__).with_name("data") / "real_protocol.json"


def shared_data_persons(data_dir: Path, path: Path = REAL_PROTOCOL) -> tuple[list[Person], list[str]]:
    """The persons of ``path`` (default ``psfa/bench/data/real_protocol.json``) whose clips exist under
    ``data_dir`` (the shared data folder); notes for those skipped."""
    spec = json.loads(Path(path).read_text())
    persons, notes = [], []
    for p in spec["persons"]:
        train = [Source.parse(str(Path(data_dir) / t)) for t in p["train"]]
        val = [Source.parse(str(Path(data_dir) / v)) for v in p["val"]]
        missing = [s.path.name for s in train + val if not s.path.is_file()]
        if missing:
            notes.append(f"{p['name']}: skipped, {', '.join(missing)} not found in {data_dir}")
            continue
        persons.append(Person(p["name"], train, val))
    return persons, notes
