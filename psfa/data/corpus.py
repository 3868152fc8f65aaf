"""A corpus on disk: ``index.json`` plus one NPZ per clip and a feature cache.

Layout::

    CORPUS/
      index.json                 {"format": 1, "topology": ..., "clips": [{id, subject, sentence, ...}]}
      clips/<clip_id>.npz        audio (S,), displacements (T, N, 3), identity (N, 3) optional
      features/<name>/<id>.npy   cached audio features (written by psfa.audio featurizers)
      meta.json                  optional: how the corpus was made (generator config, seed ...)

Writes go through a temporary file and an atomic rename, so a crash never leaves a half clip.
"""

from __future__ import annotations

import io
import json
import shutil
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from psfa.data.clip import FPS, SAMPLE_RATE, Clip
from psfa.files import atomic_write_bytes, atomic_write_json

FORMAT_VERSION = 1


class CorpusError(ValueError):
    """The corpus folder is missing, malformed, or mixes topologies."""


@dataclass(frozen=True)
class ClipInfo:
    """One row of ``index.json`` (what can be known without loading arrays)."""

    id: str
    subject: str
    sentence: str
    transcript: str
    frames: int
    source: str

    @property
    def seconds(self) -> float:
        return self.frames / FPS


class Corpus:
    """A folder of clips on one topology. Cheap to open; clips load on demand."""

    def __init__(self, root: Path | str) -> None:
        self.root = Path(root)
        index = self.root / "index.json"
        if not index.is_file():
            raise CorpusError(f"{self.root} is not a corpus (no index.json)")
        try:
            data = json.loads(index.read_text())
            self.topology: str = data["topology"]
            self.infos: list[ClipInfo] = [ClipInfo(**row) for row in data["clips"]]
        except (json.JSONDecodeError, KeyError, TypeError) as exc:
            raise CorpusError(f"{index} is malformed: {exc}") from exc
        self._by_id = {c.id: c for c in self.infos}

    # Creation -----------------------------------------------------------------------------------
    @classmethod
    def create(cls, root: Path | str, topology: str, meta: dict | None = None) -> Corpus:
        root = Path(root)
        if (root / "index.json").exists():
            existing = cls(root)
            if existing.topology != topology:
                raise CorpusError(f"{root} holds topology {existing.topology!r}, not {topology!r}")
            return existing
        root.mkdir(parents=True, exist_ok=True)
        atomic_write_json(root / "index.json", {"format": FORMAT_VERSION, "topology": topology, "clips": []})
        if meta is not None:
            atomic_write_json(root / "meta.json", meta)
        return cls(root)

    @classmethod
    def rebuild(cls, root: Path | str, topology: str, clips: Iterable[Clip]) -> Corpus:
        """A corpus at ``root`` holding exactly ``clips`` (e.g. a recording's :meth:`to_clips`): whatever
        was at ``root`` is removed first."""
        shutil.rmtree(root, ignore_errors=True)
        corpus = cls.create(root, topology)
        corpus.add_many(clips)
        return corpus

    def add(self, clip: Clip) -> ClipInfo:
        """Store a clip (replacing one with the same id) and update the index."""
        return self.add_many([clip])[0]

    def add_many(self, clips: Iterable[Clip]) -> list[ClipInfo]:
        """Store several clips (any iterable, e.g. a generator), then rewrite the index once."""
        infos = []
        for clip in clips:
            if clip.topology != self.topology:
                raise CorpusError(f"clip topology {clip.topology!r} does not match corpus {self.topology!r}")
            buf = io.BytesIO()
            arrays = {"audio": clip.audio, "displacements": clip.displacements,
                      "meta": np.frombuffer(json.dumps(clip.meta).encode(), dtype=np.uint8)}
            if clip.identity is not None:
                arrays["identity"] = clip.identity
            np.savez(buf, **arrays)
            atomic_write_bytes(self.clip_path(clip.clip_id), buf.getvalue())
            info = ClipInfo(id=clip.clip_id, subject=clip.subject, sentence=clip.sentence,
                            transcript=clip.transcript, frames=clip.num_frames, source=clip.source)
            self._by_id[info.id] = info
            infos.append(info)
        self.infos = sorted(self._by_id.values(), key=lambda c: c.id)
        self._write_index()
        return infos

    def _write_index(self) -> None:
        atomic_write_json(self.root / "index.json", {
            "format": FORMAT_VERSION, "topology": self.topology,
            "clips": [vars(c) for c in self.infos],
        })

    # Access -------------------------------------------------------------------------------------
    def clip_path(self, clip_id: str) -> Path:
        return self.root / "clips" / f"{clip_id}.npz"

    def feature_dir(self, featurizer: str) -> Path:
        return self.root / "features" / featurizer

    def __len__(self) -> int:
        return len(self.infos)

    def __iter__(self) -> Iterator[Clip]:
        for info in self.infos:
            yield self.load(info.id)

    def info(self, clip_id: str) -> ClipInfo:
        try:
            return self._by_id[clip_id]
        except KeyError:
            raise CorpusError(f"no clip {clip_id!r} in {self.root}") from None

    def load(self, clip_id: str) -> Clip:
        info = self.info(clip_id)
        try:
            with np.load(self.clip_path(clip_id), allow_pickle=False) as z:
                meta = json.loads(bytes(z["meta"]).decode()) if "meta" in z.files else {}
                return Clip(subject=info.subject, sentence=info.sentence, transcript=info.transcript,
                            audio=z["audio"], displacements=z["displacements"], topology=self.topology,
                            source=info.source, identity=z["identity"] if "identity" in z.files else None,
                            meta=meta)
        except (OSError, KeyError, ValueError) as exc:
            raise CorpusError(f"clip {clip_id} in {self.root} is unreadable: {exc}") from exc

    @property
    def subjects(self) -> list[str]:
        return sorted({c.subject for c in self.infos})

    def clips_of(self, subject: str) -> list[ClipInfo]:
        return [c for c in self.infos if c.subject == subject]

    @property
    def minutes(self) -> float:
        return sum(c.seconds for c in self.infos) / 60.0


__all__ = ["Corpus", "CorpusError", "ClipInfo", "SAMPLE_RATE"]
