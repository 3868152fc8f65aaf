"""PNG plots of benchmark results (matplotlib, Agg backend; no display needed)."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from psfa.audio.frames import FPS

log = logging.getLogger(__name__)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def avd_bars(groups: dict[str, dict[str, float]], path: Path, title: str, ylabel: str = "AVD-L (mm)") -> Path:
    """Grouped bars: one group per person / subject, one bar per variant."""
    plt = _pyplot()
    names = list(groups)
    variants: list[str] = []
    for g in groups.values():
        variants += [v for v in g if v not in variants]
    fig, ax = plt.subplots(figsize=(max(5.0, 1.2 * len(names) * max(1, len(variants)) / 3 + 2), 3.6), dpi=110)
    width = 0.8 / max(1, len(variants))
    x = np.arange(len(names))
    for k, v in enumerate(variants):
        vals = [groups[n].get(v, np.nan) for n in names]
        ax.bar(x + (k - (len(variants) - 1) / 2) * width, vals, width, label=v)
    ax.set_xticks(x, names, rotation=20 if len(names) > 4 else 0)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=7, ncol=min(4, len(variants)))
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def lip_gap_curves(gt: list[float], preds: dict[str, list[float]], spans: list[tuple[int, int]], path: Path,
                   title: str, threshold: float | None = None) -> Path:
    """Inner-lip gap over time: ground truth and each variant's prediction, /p b m/ segments shaded."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(9, 3.2), dpi=110)
    t = np.arange(len(gt)) / FPS
    for a, b in spans:
        ax.axvspan(a / FPS, b / FPS, color="tab:orange", alpha=0.18, lw=0)
    ax.plot(t, gt, color="black", lw=1.6, label="ground truth")
    for name, p in preds.items():
        ax.plot(np.arange(len(p)) / FPS, p, lw=1.0, label=name)
    if threshold is not None and np.isfinite(threshold):
        ax.axhline(threshold, color="grey", ls="--", lw=0.8, label=f"closure threshold {threshold:.2f} mm")
    ax.set_xlabel("time (s); shaded: /p b m/")
    ax.set_ylabel("inner-lip gap (mm)")
    ax.set_title(title)
    ax.legend(fontsize=7, ncol=3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def style_pca(codes: np.ndarray, labels: list[str], path: Path, title: str,
              references: dict[str, np.ndarray] | None = None) -> Path | None:
    """Style codes in 2-D (PCA over all codes shown): one colour per subject, references as stars."""
    plt = _pyplot()
    refs = references or {}
    pts = [np.asarray(codes, np.float32).reshape(len(labels), -1)] if len(labels) else []
    ref_names = sorted(refs)
    if ref_names:
        pts.append(np.stack([np.asarray(refs[n], np.float32) for n in ref_names]))
    if not pts:
        return None
    allp = np.concatenate(pts)
    if allp.shape[0] < 2 or allp.shape[1] < 2:
        return None
    mean = allp.mean(0)
    _, _, vt = np.linalg.svd(allp - mean, full_matrices=False)
    proj = lambda x: (np.asarray(x, np.float32) - mean) @ vt[:2].T  # noqa: E731
    fig, ax = plt.subplots(figsize=(5, 4.2), dpi=110)
    subjects = sorted(set(labels) | set(ref_names))
    cmap = plt.get_cmap("tab10" if len(subjects) <= 10 else "tab20")
    for k, s in enumerate(subjects):
        idx = [i for i, lab in enumerate(labels) if lab == s]
        if idx:
            xy = proj(np.asarray(codes)[idx])
            ax.scatter(xy[:, 0], xy[:, 1], color=cmap(k % cmap.N), s=22, label=s)
        if s in refs:
            xy = proj(np.asarray(refs[s])[None])
            ax.scatter(xy[:, 0], xy[:, 1], color=cmap(k % cmap.N), marker="*", s=140, edgecolor="black", lw=0.6,
                       label=None if idx else f"{s} (subject code)")
    ax.set_title(title)
    ax.set_xlabel("PC 1")
    ax.set_ylabel("PC 2")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def speed_bars(rows: list[tuple[str, float]], path: Path, title: str, xlabel: str) -> Path:
    """Horizontal bars of speeds (e.g. x real time)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 0.45 * max(3, len(rows)) + 1), dpi=110)
    names = [r[0] for r in rows]
    vals = [r[1] for r in rows]
    ax.barh(np.arange(len(rows)), vals, color="tab:blue")
    ax.set_yticks(np.arange(len(rows)), names, fontsize=8)
    ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_title(title)
    for i, v in enumerate(vals):
        ax.text(v, i, f" {v:.3g}", va="center", fontsize=7)
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
