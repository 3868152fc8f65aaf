"""Same-sentence pairs across subjects and their cached DTW alignments.

Clips pair when their normalised transcripts are equal and their subjects differ. The alignment of a
pair is a DTW on log-mel frames of the two audio tracks (:mod:`psfa.data.dtw`), stored as the time map
of each clip onto the other, in video frames, under ``CORPUS/alignments/<featurizer>/<a>__<b>.npz`` of
the first clip's corpus (ids in sorted order).
"""

from __future__ import annotations

import io
import logging
from collections import defaultdict
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from psfa.audio.transcript import normalise_transcript
from psfa.data.corpus import Corpus
from psfa.data.dtw import video_time_map
from psfa.data.features import corpus_features
from psfa.files import atomic_write_bytes

if TYPE_CHECKING:
    from psfa.audio.features import Featurizer

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ClipRef:
    """A clip within a list of corpora."""

    corpus: int
    id: str
    subject: str
    transcript: str
    frames: int


def clip_refs(corpora: list[Corpus]) -> list[ClipRef]:
    return [ClipRef(k, c.id, c.subject, normalise_transcript(c.transcript), c.frames)
            for k, corpus in enumerate(corpora) for c in corpus.infos]


def peer_groups(refs: list[ClipRef]) -> dict[int, list[int]]:
    """For each clip (index into ``refs``), the indices of same-sentence clips by other subjects."""
    by_text: dict[str, list[int]] = defaultdict(list)
    for k, r in enumerate(refs):
        if r.transcript:
            by_text[r.transcript].append(k)
    peers: dict[int, list[int]] = {}
    for group in by_text.values():
        for k in group:
            others = [j for j in group if refs[j].subject != refs[k].subject]
            if others:
                peers[k] = others
    return peers


def count_pairs(corpus: Corpus) -> tuple[int, int]:
    """(number of sentences said by 2+ subjects, number of unordered cross-subject clip pairs)."""
    refs = clip_refs([corpus])
    peers = peer_groups(refs)
    texts = {refs[k].transcript for k in peers}
    return len(texts), sum(len(v) for v in peers.values()) // 2


class AlignmentCache:
    """DTW time maps between clips, kept in memory and on disk."""

    def __init__(self, corpora: list[Corpus], featurizer: Featurizer) -> None:
        self.corpora = corpora
        self.featurizer = featurizer
        self._memory: dict[tuple[tuple[int, str], tuple[int, str]], tuple[np.ndarray, np.ndarray]] = {}
        self._features: dict[tuple[int, str], np.ndarray] = {}

    def features(self, ref: ClipRef) -> np.ndarray:
        """Log-mel frames of a clip (from the corpus cache, kept in memory)."""
        key = (ref.corpus, ref.id)
        if key not in self._features:
            self._features[key] = corpus_features(self.corpora[ref.corpus], ref.id, self.featurizer)
        return self._features[key]

    def _path(self, a: ClipRef, b: ClipRef):
        return self.corpora[a.corpus].root / "alignments" / self.featurizer.name / f"{a.id}__{b.corpus}_{b.id}.npz"

    def maps(self, a: ClipRef, b: ClipRef) -> tuple[np.ndarray, np.ndarray]:
        """``(a_to_b (a.frames,), b_to_a (b.frames,))`` fractional frame positions."""
        key_a, key_b = (a.corpus, a.id), (b.corpus, b.id)
        if key_b < key_a:
            b_to_a, a_to_b = self.maps(b, a)
            return a_to_b, b_to_a
        if (key_a, key_b) in self._memory:
            return self._memory[(key_a, key_b)]
        path = self._path(a, b)
        result = None
        if path.is_file():
            try:
                with np.load(path, allow_pickle=False) as z:
                    if z["a_to_b"].shape == (a.frames,) and z["b_to_a"].shape == (b.frames,):
                        result = (z["a_to_b"], z["b_to_a"])
            except (OSError, ValueError, KeyError):
                result = None
        if result is None:
            result = video_time_map(self.features(a), self.features(b), a.frames, b.frames, self.featurizer.fps)
            buf = io.BytesIO()
            np.savez(buf, a_to_b=result[0].astype(np.float32), b_to_a=result[1].astype(np.float32))
            try:
                atomic_write_bytes(path, buf.getvalue())
            except OSError as exc:  # a read-only corpus: keep the alignment in memory only
                log.debug("cannot cache alignment %s: %s", path, exc)
            result = (result[0].astype(np.float32), result[1].astype(np.float32))
        self._memory[(key_a, key_b)] = result
        return result
