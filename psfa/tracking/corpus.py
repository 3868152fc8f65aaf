"""Grow an auxiliary corpus from talking videos: track, transcribe, split into clips, store.

``add_videos(corpus_dir, videos)`` is what ``psfa corpus add CORPUS_DIR VIDEO...`` calls. Each video
becomes one subject (its file stem, unless ``subject`` is given) with sentence-like clips cut at
speech pauses, each with its slice of the pocketsphinx transcript for same-sentence pairing.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from psfa.data.corpus import ClipInfo, Corpus
from psfa.errors import InputMediaError
from psfa.files import atomic_write_json
from psfa.tracking.config import TrackConfig
from psfa.tracking.pipeline import track
from psfa.tracking.recording import safe_stem

if TYPE_CHECKING:
    from psfa.data.manifest import ManifestRow

log = logging.getLogger(__name__)

#: Corpus videos need not be enrollment-length: any talking clip of a second or more is useful.
CORPUS_TRACK_CONFIG = TrackConfig(min_seconds=1.0, max_seconds=1800.0, asr=True)


def add_videos(corpus_dir: Path | str, videos: Sequence[Path | str], progress: Callable[[str, float], None] | None = None,
               *, subject: str | None = None, config: TrackConfig | None = None, max_clip_seconds: float = 10.0
               ) -> list[ClipInfo]:
    """Track ``videos`` into the corpus at ``corpus_dir`` (created if missing); returns the added clips.

    Args:
        subject: one subject id for all videos (e.g. two interviews of one person); default: each
            video's file stem.
        config: tracking config (default :data:`CORPUS_TRACK_CONFIG`: 1 s to 30 min, with ASR).
    Raises:
        psfa.errors.InputMediaError: for the first video that cannot be used (earlier ones stay added).
    """
    cfg = config or CORPUS_TRACK_CONFIG
    if not cfg.asr:
        log.warning("corpus clips without ASR transcripts cannot be paired by sentence")
    corpus = Corpus.create(corpus_dir, topology=cfg.topology)
    added: list[ClipInfo] = []
    n = len(videos)
    for i, video in enumerate(videos):
        video = Path(video)
        name = safe_stem(video.name)

        def step(stage: str, fraction: float, i: int = i, name: str = name) -> None:
            if progress is not None:
                progress(f"{name}: {stage}", (i + fraction) / n)

        rec = track(video, progress=step, config=replace(cfg, topology=corpus.topology))
        clips = rec.to_clips(subject or name, max_seconds=max_clip_seconds, name=name)
        for clip in clips:
            clip.meta["tracking"] = {k: rec.quality[k] for k in ("tracked_fraction", "jitter_stable_mm", "face_size_px")}
            added.append(corpus.add(clip))
        log.info("%s: %d clips (%.1f s) added to %s", video.name, len(clips), sum(c.seconds for c in clips), corpus.root)
    if progress is not None:
        progress("done", 1.0)
    return added


def add_manifest_rows(corpus_dir: Path | str, rows: Sequence[ManifestRow],
                      progress: Callable[[str, float], None] | None = None, *, max_clip_seconds: float = 10.0
                      ) -> list[ClipInfo]:
    """Track manifest rows into a corpus, one subject per person; resumable.

    Every finished video is recorded in ``CORPUS/sources.json`` (path, person, use, licence), which a
    model card reads to name its sources; a second call skips those videos. A video that cannot be
    used (too short, no face) is logged and listed with ``skipped`` and its reason. Returns the added clips.
    """
    corpus_dir = Path(corpus_dir)
    ledger = corpus_dir / "sources.json"
    done: list[dict] = json.loads(ledger.read_text()) if ledger.is_file() else []
    seen = {d["video"] for d in done}
    todo = [r for r in rows if r.path.name not in seen]
    added: list[ClipInfo] = []
    for i, row in enumerate(todo):
        def step(stage: str, fraction: float, i: int = i) -> None:
            if progress is not None:
                progress(stage, (i + fraction) / len(todo))

        entry = {"video": row.path.name, "person": row.person, "use": row.use, "license": row.license,
                 "description": row.description, "source": row.source}
        try:
            added += add_videos(corpus_dir, [row.path], progress=step, subject=row.person,
                                max_clip_seconds=max_clip_seconds)
        except InputMediaError as exc:  # one unusable clip (too short, no face) does not stop the corpus
            log.warning("skipping %s: %s", row.path.name, exc)
            entry["skipped"] = str(exc)
        done.append(entry)
        atomic_write_json(ledger, done)
    if progress is not None:
        progress("done", 1.0)
    return added
