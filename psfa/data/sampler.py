"""Training batches of the paper: pairs of 28-frame windows (8 history + 20), hop 5.

Each epoch visits every window once as the first member ``i`` of a pair, in random order. Its partner
``j`` is a DTW-aligned recording of the same sentence by another subject when one exists
(``same_style`` False; ``target_i`` = the partner's motion resampled onto i's timeline, ``target_j`` =
i's motion on j's timeline), else another window of the same subject (``same_style`` True; targets
are the inputs themselves). Alignments come from :class:`psfa.data.pairing.AlignmentCache` (DTW on
log-mel frames, whatever featurizer the batches use).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from psfa.audio.features import Featurizer, LogMel
from psfa.audio.windows import audio_windows
from psfa.data.corpus import Corpus, CorpusError
from psfa.data.dtw import warp
from psfa.data.features import augmented_features, corpus_features
from psfa.data.pairing import AlignmentCache, ClipRef, clip_refs, peer_groups
from psfa.topology import get_topology

log = logging.getLogger(__name__)


@dataclass
class PairBatch:
    """A batch of B window pairs, L = history + window frames.

    Attributes:
        motion_i, motion_j: ``(B, L, N, 3)`` float32 displacements in mm.
        audio_i, audio_j: ``(B, L, 16, D)`` float32 feature windows.
        target_i, target_j: ``(B, L, N, 3)``: i's sentence in j's style on i's timeline (and vice
            versa); equal to ``motion_i`` / ``motion_j`` where ``same_style``.
        subject_i, subject_j: ``(B,)`` int64 indices into ``PairSampler.subjects``.
        same_style: ``(B,)`` bool.
        closed_i, closed_j, closed_ti, closed_tj: ``(B, L)`` float32 1 where the lips of ``motion_i``,
            ``motion_j``, ``target_i``, ``target_j`` are closed (None unless the sampler has a
            ``closure_level``; see :meth:`PairSampler.closed`).
    """

    motion_i: torch.Tensor
    motion_j: torch.Tensor
    audio_i: torch.Tensor
    audio_j: torch.Tensor
    target_i: torch.Tensor
    target_j: torch.Tensor
    subject_i: torch.Tensor
    subject_j: torch.Tensor
    same_style: torch.Tensor
    closed_i: torch.Tensor | None = None
    closed_j: torch.Tensor | None = None
    closed_ti: torch.Tensor | None = None
    closed_tj: torch.Tensor | None = None

    def to(self, device: torch.device | str) -> PairBatch:
        moved: dict[str, Any] = {k: v.to(device) if v is not None else None for k, v in vars(self).items()}
        return PairBatch(**moved)


class PairSampler:
    """Iterate :class:`PairBatch` es over one or more corpora of one topology.

    Args:
        corpora: the corpora (their subjects are pooled by id).
        featurizer: audio features for ``audio_i`` / ``audio_j`` (cached in each corpus).
        batch_pairs: B, pairs per batch.
        window, history, hop: sub-sequence length, extra history frames, hop between window starts.
        seed: epoch e shuffles with ``default_rng([seed, e])``.
        subjects: subject ids to use, in this order (default: all, sorted).
        width: feature frames per audio window (16 in the paper).
        augment: audio augmentation (:class:`psfa.audio.augment.AugmentConfig`); each window reads the
            features of one of its clip's ``variants`` at random (clean included). None: clean only.
        repeats: per corpus (by position), how many times each of its windows is visited per epoch
            (e.g. a small real corpus beside a large synthetic one); missing entries count 1.
        closure_level: with a value, batches carry closed-lip masks (:meth:`closed`); None: they don't.
    """

    def __init__(self, corpora: list[Corpus], featurizer: Featurizer, batch_pairs: int, window: int = 20,
                 history: int = 8, hop: int = 5, seed: int = 0, subjects: list[str] | None = None,
                 width: int = 16, augment=None, repeats: tuple[int, ...] = (),
                 closure_level: float | None = None) -> None:
        if not corpora:
            raise CorpusError("PairSampler needs at least one corpus")
        if len({c.topology for c in corpora}) > 1:
            raise CorpusError(f"corpora mix topologies: {sorted({c.topology for c in corpora})}")
        if batch_pairs < 1 or window < 1 or history < 0 or hop < 1:
            raise ValueError("batch_pairs, window and hop must be positive and history >= 0")
        self.corpora = list(corpora)
        self.featurizer = featurizer
        self.batch_pairs = batch_pairs
        self.length = window + history
        self.hop = hop
        self.seed = seed
        self.width = width
        self.augment = augment if augment is not None and augment.variants > 1 else None
        self.epoch = 0
        refs = clip_refs(self.corpora)
        available = sorted({r.subject for r in refs})
        self.subjects = list(subjects) if subjects is not None else available
        missing = sorted(set(self.subjects) - set(available))
        if missing:
            raise CorpusError(f"subjects not in the corpora: {missing}")
        keep = set(self.subjects)
        short = [r.id for r in refs if r.subject in keep and r.frames < self.length]
        if short:
            log.warning("skipping %d clips shorter than %d frames", len(short), self.length)
        self.refs: list[ClipRef] = [r for r in refs if r.subject in keep and r.frames >= self.length]
        if not self.refs:
            raise CorpusError(f"no clip of {self.length}+ frames for the chosen subjects")
        if any(int(n) < 1 for n in repeats):
            raise ValueError("corpus repeats must be at least 1")
        times = [int(repeats[r.corpus]) if r.corpus < len(repeats) else 1 for r in self.refs]
        self.windows: list[tuple[int, int]] = [(k, s) for k, r in enumerate(self.refs)
                                               for s in range(0, r.frames - self.length + 1, hop)
                                               for _ in range(times[k])]
        self._subject_index = {s: k for k, s in enumerate(self.subjects)}
        self._windows_of: dict[str, list[int]] = {}
        for w, (k, _) in enumerate(self.windows):
            self._windows_of.setdefault(self.refs[k].subject, []).append(w)
        self.peers = peer_groups(self.refs)
        self.alignments = AlignmentCache(self.corpora, LogMel())
        self._motion: dict[int, np.ndarray] = {}
        self._features: dict[int, np.ndarray] = {}
        self._variants: dict[int, list[np.ndarray]] = {}
        self.closure_level = closure_level
        self._closed: dict[int, np.ndarray] = {}
        self._topology = get_topology(self.corpora[0].topology) if closure_level is not None else None

    # Data ---------------------------------------------------------------------------------------
    def prepare(self, progress: Callable[[str, float], None] | None = None) -> None:
        """Load every clip and compute (or read) all features and DTW alignments now, not lazily."""
        n = len(self.refs)
        for k in range(n):
            self.motion(k)
            self.features(k)
            if self.augment is not None:
                self.variants(k)
            if self.closure_level is not None:
                self.closed(k)
            for d in self.peers.get(k, []):
                self.alignments.maps(self.refs[k], self.refs[d])
            if progress:
                progress("pairs", (k + 1) / n)

    def __len__(self) -> int:
        return -(-len(self.windows) // self.batch_pairs)

    @property
    def num_pairs_with_peers(self) -> int:
        return sum(1 for k, _ in self.windows if k in self.peers)

    def motion(self, k: int) -> np.ndarray:
        if k not in self._motion:
            r = self.refs[k]
            self._motion[k] = self.corpora[r.corpus].load(r.id).displacements
        return self._motion[k]

    def features(self, k: int) -> np.ndarray:
        if k not in self._features and self.featurizer.name == "logmel" and \
                self.featurizer.config() == self.alignments.featurizer.config():
            self._features[k] = self.alignments.features(self.refs[k])  # the same frames: share them
        if k not in self._features:
            r = self.refs[k]
            self._features[k] = corpus_features(self.corpora[r.corpus], r.id, self.featurizer)
        return self._features[k]

    def closed(self, k: int) -> np.ndarray:
        """``(T,)`` float32 1 where clip ``k``'s lips are closed: its lip gap (identity, or the template
        where a clip has none, plus displacements) below p5 + level x (median - p5) of that clip."""
        if k not in self._closed:
            r = self.refs[k]
            clip = self.corpora[r.corpus].load(r.id)
            assert self._topology is not None  # loaded with closure_level
            rest = clip.identity if clip.identity is not None else self._topology.template
            gap = self._topology.lip_gap(np.asarray(rest, np.float32)[None] + self.motion(k))
            low, mid = np.percentile(gap, 5), np.median(gap)
            self._closed[k] = (gap < low + self.closure_level * (mid - low)).astype(np.float32)
        return self._closed[k]

    def variants(self, k: int) -> list[np.ndarray]:
        """The clean and augmented feature frames of clip ``k``."""
        if k not in self._variants:
            r = self.refs[k]
            self._variants[k] = augmented_features(self.corpora[r.corpus], r.id, self.featurizer, self.augment)
        return self._variants[k]

    def _audio(self, k: int, start: int, rng: np.random.Generator | None = None) -> np.ndarray:
        feats = self.features(k)
        if self.augment is not None and rng is not None:
            options = self.variants(k)
            feats = options[int(rng.integers(len(options)))]
        return audio_windows(feats, self.length, self.featurizer.silence, width=self.width,
                             first_frame=start, feature_fps=self.featurizer.fps)

    def _pair(self, w: int, rng: np.random.Generator) -> tuple:
        k, s = self.windows[w]
        L = self.length
        m_i = self.motion(k)[s:s + L]
        if k in self.peers:
            d = int(self.peers[k][int(rng.integers(len(self.peers[k])))])
            a_to_b, b_to_a = self.alignments.maps(self.refs[k], self.refs[d])
            centre = float(a_to_b[s + L // 2])
            s_j = int(np.clip(round(centre - L // 2), 0, self.refs[d].frames - L))
            m_j = self.motion(d)[s_j:s_j + L]
            t_i = warp(self.motion(d), a_to_b[s:s + L])
            t_j = warp(self.motion(k), b_to_a[s_j:s_j + L])
            same = False
        else:
            own = self._windows_of[self.refs[k].subject]
            choices = [x for x in own if x != w] or own
            d, s_j = self.windows[int(choices[int(rng.integers(len(choices)))])]
            m_j = self.motion(d)[s_j:s_j + L]
            t_i, t_j, same = m_i, m_j, True
        item = (m_i, m_j, self._audio(k, s, rng), self._audio(d, s_j, rng), t_i, t_j,
                self._subject_index[self.refs[k].subject], self._subject_index[self.refs[d].subject], same)
        if self.closure_level is None:
            return item
        c_i, c_j = self.closed(k)[s:s + L], self.closed(d)[s_j:s_j + L]
        if same:
            return item + (c_i, c_j, c_i, c_j)
        c_ti = (warp(self.closed(d), a_to_b[s:s + L]) > 0.5).astype(np.float32)
        c_tj = (warp(self.closed(k), b_to_a[s_j:s_j + L]) > 0.5).astype(np.float32)
        return item + (c_i, c_j, c_ti, c_tj)

    def __iter__(self) -> Iterator[PairBatch]:
        rng = np.random.default_rng([self.seed, self.epoch])
        self.epoch += 1
        order = rng.permutation(len(self.windows))
        for b in range(len(self)):
            items = [self._pair(int(w), rng) for w in order[b * self.batch_pairs:(b + 1) * self.batch_pairs]]
            cols = list(zip(*items))
            arrays = [torch.from_numpy(np.ascontiguousarray(np.stack(c), dtype=np.float32)) for c in cols[:6]]
            masks = [torch.from_numpy(np.stack(c)) for c in cols[9:]]
            fields = [*arrays, torch.tensor(cols[6], dtype=torch.long), torch.tensor(cols[7], dtype=torch.long),
                      torch.tensor(cols[8], dtype=torch.bool), *masks]
            yield PairBatch(*fields)
