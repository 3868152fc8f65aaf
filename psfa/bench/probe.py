"""Feature probe: how well does a featurizer predict lip motion of people it never heard?

A fast filter before the costly network trainings of ``psfa bench quality``. For each featurizer, a
ridge regression maps the paper's audio window (16 feature frames around a video frame, flattened) to
the frame's lip motion (the inner-lip gap and the lip vertices' displacements), trained on some
persons and tested on the others (leave-persons-out folds). Scored on the held-out persons:

- ``gap_corr``: Pearson correlation of predicted vs tracked inner-lip gap, per held-out clip, median;
- ``lip_r2``: share of the lip vertices' motion variance explained (1 - SSE / SST pooled over clips,
  each clip's mean removed from truth and prediction: the motion, not a person's neutral offset);
- ``gap_corr_noisy``: the same with the test audio mixed with white noise at ``noisy_snr_db``.

A linear probe measures what is linearly readable from the features, not what the network will
reach; it ranks features, the enroll-job benchmark decides.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from psfa.audio.augment import add_noise
from psfa.audio.features import get_featurizer
from psfa.audio.windows import audio_windows
from psfa.data.corpus import Corpus
from psfa.stats import pearson
from psfa.topology import get_topology

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ProbeConfig:
    featurizers: tuple[str, ...] = ("logmel", "speechemb")
    folds: int = 4
    ridge: float = 10.0
    noisy_snr_db: float = 10.0
    seed: int = 0
    max_frames_per_clip: int = 750
    pca: int = 0
    """Project each frame's features onto this many principal components of the training fold's frames
    before the ridge (0: none), so featurizers of different widths are read out with the same number of
    inputs (a 192-d layer has twice the ridge inputs of a 96-d embedding otherwise)."""


@dataclass
class ProbeData:
    """Per clip: person, features windows ``(T, 16, D)``, lip gap ``(T,)``, lip displacements ``(T, L*3)``."""

    persons: list[str] = field(default_factory=list)
    windows: list[np.ndarray] = field(default_factory=list)
    noisy: list[np.ndarray] = field(default_factory=list)
    gaps: list[np.ndarray] = field(default_factory=list)
    lips: list[np.ndarray] = field(default_factory=list)
    train_only: list[bool] = field(default_factory=list)


def collect(corpora: list[Corpus], featurizer_name: str, cfg: ProbeConfig,
            train_only: Sequence[Corpus] = ()) -> ProbeData:
    """Windows and lip targets of every clip; ``train_only`` corpora (e.g. synthetic) are never tested on."""
    feat = get_featurizer(featurizer_name)
    rng = np.random.default_rng(cfg.seed)
    out = ProbeData()
    for corpus in [*corpora, *train_only]:
        only = corpus in train_only
        topo = get_topology(corpus.topology)
        lips = topo.regions["lips"]
        for info in corpus.infos:
            clip = corpus.load(info.id)
            t = min(clip.num_frames, cfg.max_frames_per_clip)
            disp = clip.displacements[:t]
            identity = clip.identity if clip.identity is not None else topo.template
            out.persons.append(f"{corpus.root.name}:{info.subject}")
            out.windows.append(audio_windows(feat(clip.audio), t, feat.silence))
            out.noisy.append(audio_windows(feat(add_noise(clip.audio, cfg.noisy_snr_db, rng, "white")), t, feat.silence))
            out.gaps.append(topo.lip_gap(identity[None] + disp))
            out.lips.append(disp[:, lips].reshape(t, -1))
            out.train_only.append(only)
    return out


def _fit(x: np.ndarray, y: np.ndarray, ridge: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Ridge weights on standardised ``x``; returns ``(w, x mean, x std, y mean)``."""
    mu, sd = x.mean(0), x.std(0) + 1e-6
    xs = (x - mu) / sd
    ym = y.mean(0)
    a = xs.T @ xs + ridge * len(xs) / 100.0 * np.eye(xs.shape[1])
    w = np.linalg.solve(a, xs.T @ (y - ym))
    return w, mu, sd, ym


def _pca_projection(windows: list[np.ndarray], components: int):
    """A function ``(T, W, D) -> (T, W * k)``: each frame onto the first ``k = min(components, D)`` principal
    components of the centre frames of ``windows`` (the training fold), flattened; plain flattening when
    ``components`` is 0 or not below ``D``."""
    d = windows[0].shape[-1]
    if not components or components >= d:
        return lambda win: win.reshape(len(win), -1)
    frames = np.concatenate([win[:, win.shape[1] // 2] for win in windows]).astype(np.float64)
    mean = frames.mean(0)
    basis = np.linalg.svd(frames - mean, full_matrices=False)[2][:components].T  # (D, k)
    return lambda win: ((win - mean) @ basis).reshape(len(win), -1)


def probe(data: ProbeData, cfg: ProbeConfig) -> dict:
    """Leave-persons-out folds over ``data``; returns the scores (see the module docstring)."""
    persons = sorted({p for p, only in zip(data.persons, data.train_only) if not only})
    rng = np.random.default_rng(cfg.seed)
    order = list(rng.permutation(persons))
    folds = [set(order[k::cfg.folds]) for k in range(cfg.folds)]
    corrs: list[float] = []
    noisy_corrs: list[float] = []
    amps, sse, sst = [], 0.0, 0.0
    for held in folds:
        tr = [k for k, p in enumerate(data.persons) if p not in held]
        te = [k for k, p in enumerate(data.persons) if p in held and not data.train_only[k]]
        if not tr or not te:
            continue
        reduce = _pca_projection([data.windows[k] for k in tr], cfg.pca)
        x = np.concatenate([reduce(data.windows[k]) for k in tr])
        y = np.concatenate([np.concatenate([data.gaps[k][:, None], data.lips[k]], 1) for k in tr])
        w, mu, sd, ym = _fit(x, y, cfg.ridge)
        for k in te:
            for source, bucket in ((data.windows, corrs), (data.noisy, noisy_corrs)):
                pred = ((reduce(source[k]) - mu) / sd) @ w + ym
                bucket.append(pearson(pred[:, 0], data.gaps[k]))
                if bucket is corrs:
                    amps.append(float(pred[:, 0].std() / max(data.gaps[k].std(), 1e-9)))
                    truth = data.lips[k] - data.lips[k].mean(0)
                    sse += float(np.square(pred[:, 1:] - pred[:, 1:].mean(0) - truth).sum())
                    sst += float(np.square(truth).sum())
    ok = [c for c in corrs if np.isfinite(c)]
    ok_noisy = [c for c in noisy_corrs if np.isfinite(c)]
    return {"gap_corr": float(np.median(ok)) if ok else None,
            "gap_corr_noisy": float(np.median(ok_noisy)) if ok_noisy else None,
            "amp_ratio": float(np.median(amps)) if amps else None,
            "lip_r2": 1.0 - sse / sst if sst else None, "clips": len(corrs), "persons": len(persons)}


def run_probe(corpora: list[Corpus], cfg: ProbeConfig = ProbeConfig(), train_only: Sequence[Corpus] = ()) -> dict:
    """Probe every featurizer of ``cfg``; ``train_only`` corpora join every training fold only."""
    def describe(c: Corpus, role: str) -> dict:
        return {"path": str(c.root), "role": role, "clips": len(c), "subjects": len(c.subjects),
                "minutes": round(c.minutes, 2)}

    results: dict[str, Any] = {"config": asdict(cfg), "corpora": [describe(c, "folds") for c in corpora] +
               [describe(c, "train only") for c in train_only], "featurizers": {}}
    for name in cfg.featurizers:
        t0 = time.perf_counter()
        data = collect(corpora, name, cfg, list(train_only))
        res = probe(data, cfg)
        res["seconds"] = round(time.perf_counter() - t0, 1)
        log.info("probe %s: %s", name, res)
        results["featurizers"][name] = res
    return results
