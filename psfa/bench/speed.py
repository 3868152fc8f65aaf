"""``psfa bench speed``: the per-topic speed suites plus the network against the compute bound.

Per-topic suites (``psfa/bench/<topic>.py`` with ``run(out_dir, quick) -> dict``, owned by each
package's engineers) measure tracking, training / personalisation, rendering and the API; this module
runs them, adds the network measurements of :mod:`psfa.bench.network`, and writes ``results.json``,
``report.md`` and a plot.
"""

from __future__ import annotations

import importlib
import inspect
import logging
import os
import shutil
import time
import traceback
from importlib.metadata import entry_points
from pathlib import Path

from psfa.bench import plots
from psfa.bench.config import SpeedConfig
from psfa.bench.machine import describe, load_after, peak_matmul_flops
from psfa.bench.network import measure_network, precision_error
from psfa.bench.report import write_markdown, write_results
from psfa.bench.speed_report import headline_rows, speed_markdown
from psfa.pipeline import default_base_model
from psfa.progress import Progress
from psfa.settings import get_settings

log = logging.getLogger(__name__)


def topic_module_name(topic: str) -> str:
    """The module of a speed suite: a ``psfa.bench`` entry point of that name (suites of other packages,
    e.g. the service's API latency in ``service.bench``), else ``psfa.bench.<topic>``."""
    for ep in entry_points(group="psfa.bench"):
        if ep.name == topic:
            return ep.value
    return f"psfa.bench.{topic}"


def run_topic(topic: str, out_dir: Path, quick: bool) -> dict:
    """Run ``<suite module>.run(out_dir, quick)``; a missing or failing suite is recorded, not raised."""
    name = topic_module_name(topic)
    try:
        module = importlib.import_module(name)
    except ImportError as exc:
        return {"status": "missing", "error": f"{name} is not available ({exc})"}
    if not hasattr(module, "run"):
        return {"status": "missing", "error": f"{name} has no run(out_dir, quick)"}
    kwargs, note = _topic_kwargs(topic, module)
    t0 = time.perf_counter()
    try:
        figures = module.run(out_dir, quick, **kwargs)
    except Exception as exc:  # noqa: BLE001 - a broken suite must not hide the others' figures
        log.warning("speed suite %s failed: %s", topic, exc)
        return {"status": "failed", "error": f"{type(exc).__name__}: {exc}",
                "traceback": traceback.format_exc(limit=4), "seconds": round(time.perf_counter() - t0, 1)}
    out = {"status": "ok", "seconds": round(time.perf_counter() - t0, 1),
           "figures": figures if isinstance(figures, dict) else {"value": figures}}
    if note:
        out["note"] = note
    return out


def _topic_kwargs(topic: str, module) -> tuple[dict, str]:
    """Arguments beyond (out_dir, quick): the method suite's fine-tuning part needs a base model."""
    if topic != "method" or "parts" not in inspect.signature(module.run).parameters:
        return {}, ""
    if (default_base_model() / "meta.json").is_file():
        return {}, ""
    default = inspect.signature(module.run).parameters["parts"].default
    parts = tuple(p for p in (default or ()) if p != "fast")
    return {"parts": parts}, f"no base model at {default_base_model()}: its 'fast' (personalisation) part was skipped"


#: Files of a per-topic suite's folder copied next to the report (the rest stays in the work folder).
_KEEP_SUFFIXES = (".json", ".md", ".png")
_KEEP_MAX_BYTES = 1 << 20


def _keep_small_files(src: Path, dst: Path) -> list[str]:
    kept = []
    for f in sorted(Path(src).glob("*")):
        if f.is_file() and not f.name.startswith(".") and f.suffix in _KEEP_SUFFIXES \
                and f.stat().st_size <= _KEEP_MAX_BYTES:
            dst.mkdir(parents=True, exist_ok=True)
            shutil.copy2(f, dst / f.name)
            kept.append(f"{dst.name}/{f.name}")
    return kept


def default_work_dir() -> Path:
    env = os.environ.get("PSFA_BENCH_WORK")
    return Path(env) / "speed" if env else get_settings().data_dir / "bench" / "speed"


def run_speed(out_dir: Path, cfg: SpeedConfig, progress: Progress | None = None,
              work_dir: Path | None = None) -> dict:
    report = progress or (lambda stage, fraction: None)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    results: dict = {"kind": "speed", "machine": describe(), "config": cfg.to_dict(),
                     "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    report("peak matmul", 0.0)
    peak = peak_matmul_flops()
    peak_bf16 = peak_matmul_flops(dtype="bfloat16")
    results["peak_matmul_flops"] = peak
    results["peak_matmul_flops_bf16"] = peak_bf16
    results["network"] = {}
    steps = len(cfg.presets) + len(cfg.topics)
    for k, preset in enumerate(cfg.presets):
        report(f"network {preset}", k / max(1, steps))
        results["network"][preset] = measure_network(preset, cfg.audio_seconds, cfg.repeats, cfg.chunk, peak,
                                                     peak_bf16)
    if (default_base_model() / "meta.json").is_file():
        results["precision_error"] = precision_error(default_base_model())
    results["topics"] = {}
    for k, topic in enumerate(cfg.topics):
        report(f"suite {topic}", (len(cfg.presets) + k) / max(1, steps))
        elapsed = time.perf_counter() - t0
        if cfg.deadline_s is not None and elapsed > cfg.deadline_s:
            results["topics"][topic] = {"status": "skipped",
                                        "error": f"the run had taken {elapsed:.0f} s, over this size's "
                                                 f"{cfg.deadline_s:.0f} s budget; run without --quick"}
            continue
        scratch = Path(work_dir or default_work_dir()) / topic
        results["topics"][topic] = run_topic(topic, scratch, cfg.size != "default")
        results["topics"][topic]["files"] = _keep_small_files(scratch, out_dir / topic)
    results["machine_after"] = load_after()
    rows = headline_rows(results)
    files = {}
    rtf = [(label, val) for label, val, unit in rows if unit == "x real time" and isinstance(val, (int, float))
           and val > 0]
    if rtf:
        files["rtf"] = plots.speed_bars(rtf, out_dir / "speed_rtf.png", "Real-time factors (higher is faster)",
                                        "x real time (log)").name
    results["files"] = files
    results["seconds"] = round(time.perf_counter() - t0, 1)
    write_results(out_dir / "results.json", results)
    write_markdown(out_dir / "report.md", speed_markdown(results))
    report("done", 1.0)
    return results
