"""Writing benchmark outputs: ``results.json`` (strict JSON, NaN as null) and Markdown tables."""

from __future__ import annotations

import json
import math
from pathlib import Path

from psfa.files import atomic_write_bytes

#: The paper's AVD-L ordering on its subjects (Table 6): lower is better, left to right.
PAPER_ORDER = ("full", "style-embedding", "baseline", "naive-style-encoder")


def _clean(obj):
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if hasattr(obj, "item") and callable(obj.item):  # numpy scalars
        return _clean(obj.item())
    if isinstance(obj, Path):
        return str(obj)
    return obj


def write_results(path: Path, results: dict) -> Path:
    """Write ``results`` as strict JSON (non-finite numbers become null)."""
    atomic_write_bytes(Path(path), json.dumps(_clean(results), indent=1, sort_keys=False, allow_nan=False).encode())
    return Path(path)


def fmt(value, digits: int = 3) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return "n/a"
        if value != 0 and (abs(value) >= 1e5 or abs(value) < 10 ** -digits):
            return f"{value:.{digits}g}"
        return f"{value:.{digits}f}"
    return str(value)


def table(headers: list[str], rows: list[list]) -> str:
    out = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    out += ["| " + " | ".join(fmt(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def ordering_check(avd_l: dict[str, float]) -> tuple[bool | None, str]:
    """Does ``full < style-embedding < baseline < naive-style-encoder`` hold on these AVD-L values?

    Returns ``(holds, sentence)``; ``holds`` is None when fewer than two of the four were measured.
    """
    present = [v for v in PAPER_ORDER if v in avd_l and avd_l[v] is not None and math.isfinite(avd_l[v])]
    if len(present) < 2:
        return None, "too few of the paper's four variants were measured to check its ordering"
    measured = sorted(present, key=lambda v: avd_l[v])
    expected = [v for v in PAPER_ORDER if v in present]
    if measured == expected:
        return True, "the paper's ordering holds: " + " < ".join(f"{v} {avd_l[v]:.3f}" for v in measured)
    broken = [f"{a} ({avd_l[a]:.3f}) is not below {b} ({avd_l[b]:.3f})"
              for a, b in zip(expected, expected[1:]) if not avd_l[a] < avd_l[b]]
    return False, ("the paper's ordering does NOT reproduce (measured: " +
                   " < ".join(f"{v} {avd_l[v]:.3f}" for v in measured) + "); " + "; ".join(broken))


def write_markdown(path: Path, text: str) -> Path:
    atomic_write_bytes(Path(path), (text.rstrip() + "\n").encode())
    return Path(path)
