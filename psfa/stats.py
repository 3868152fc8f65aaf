"""Small statistics helpers shared by the renderer's figures and the benchmarks."""

from __future__ import annotations

import numpy as np


def pearson(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson correlation; NaN for fewer than 3 values or a constant side."""
    if len(a) < 3 or float(np.std(a)) < 1e-6 or float(np.std(b)) < 1e-6:  # float32 constants are not exact
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])
