"""Where a training step's time goes: the torch profiler over joint two-pass steps of each preset.

``run(out_dir, quick)`` (the ``train_profile`` suite of ``psfa bench speed``, or
``python -m psfa.bench.train_profile OUT``) builds each preset's network from scratch on a small
synthetic corpus, times ``steps`` unprofiled steps (windows/s, median), then profiles ``steps`` more and
sums the operators' self CPU time into categories (matmuls, the spiral gathers, dropout, element-wise
ops, ...). Writes ``train_profile.json`` and ``train_profile.md``.

The categories are by operator name (forward and backward alike: ``MmBackward0`` runs ``aten::mm``),
so they answer "what kind of work" rather than "which layer".
"""

from __future__ import annotations

import argparse
import logging
import os
import statistics
import time
from dataclasses import dataclass
from pathlib import Path

import torch
from torch.profiler import ProfilerActivity, profile
from torch.utils.flop_counter import FlopCounterMode

from psfa.bench.machine import describe, markdown_header, peak_matmul_flops
from psfa.bench.report import table, write_markdown, write_results
from psfa.bench.train_setup import endless_batches, step_setup
from psfa.data.synth import make_corpus
from psfa.training.step import joint_loss, train_step, two_pass_forward

log = logging.getLogger(__name__)

#: Categories by operator base name (``aten::`` prefix, in-place ``_`` and ``_backward`` suffixes
#: stripped: ``aten::index_add_`` -> ``index_add``, ``aten::leaky_relu_backward`` -> ``leaky_relu``).
CATEGORIES: tuple[tuple[str, frozenset[str]], ...] = (
    ("matmul / conv", frozenset({"mm", "addmm", "bmm", "baddbmm", "matmul", "linear", "convolution",
                                 "_convolution", "mkldnn_convolution", "conv1d", "_nnpack_spatial_convolution"})),
    ("spiral / index gather", frozenset({"index", "index_select", "index_add", "index_put", "gather", "scatter",
                                         "scatter_add", "embedding", "embedding_dense", "take"})),
    ("dropout", frozenset({"dropout", "native_dropout", "bernoulli", "feature_dropout", "random", "bitwise_and"})),
    ("normalisation", frozenset({"layer_norm", "native_layer_norm", "batch_norm", "native_batch_norm"})),
    ("copies / layout", frozenset({"copy", "clone", "contiguous", "cat", "stack", "to", "_to_copy", "empty",
                                   "empty_like", "empty_strided", "zeros", "zeros_like", "ones", "ones_like", "fill",
                                   "zero", "permute", "transpose", "reshape", "view", "_unsafe_view", "expand",
                                   "narrow", "slice", "select", "unsqueeze", "squeeze", "as_strided", "t", "flip",
                                   "pad", "constant_pad_nd", "new_zeros", "new_empty", "resize", "split", "unbind",
                                   "full", "arange", "detach", "alias", "lift_fresh", "masked_fill"})),
    ("reductions", frozenset({"sum", "mean", "var", "std", "max", "min", "amax", "norm", "linalg_vector_norm",
                              "cumsum", "_softmax", "softmax", "_log_softmax"})),
    ("element-wise", frozenset({"add", "sub", "mul", "div", "relu", "gelu", "tanh", "sigmoid", "pow", "sqrt",
                                "rsqrt", "exp", "log", "abs", "neg", "elu", "leaky_relu", "silu", "where", "clamp",
                                "clamp_min", "clamp_max", "threshold", "mse_loss", "square", "maximum", "minimum",
                                "lerp", "addcmul", "addcdiv", "sign", "sgn", "gt", "lt", "ge", "le", "eq", "ne",
                                "rsub", "reciprocal", "erf", "hardtanh", "l1_loss", "smooth_l1_loss", "relu_"})),
)


def _base_name(op_name: str) -> str:
    name = op_name.removeprefix("aten::")
    name = name.removesuffix("_backward")
    return name.rstrip("_") if name not in ("_", "") else name


def category(op_name: str) -> str:
    """The category of a profiler operator name (``optimizer`` for Adam's kernels, ``other`` otherwise)."""
    if "_foreach_" in op_name or "Optimizer" in op_name or "adam" in op_name.lower():
        return "optimizer (Adam)"
    base = _base_name(op_name)
    for name, ops in CATEGORIES:
        if base in ops:
            return name
    return "other"


@dataclass(frozen=True)
class ProfileConfig:
    """What to profile: presets, steps per phase, threads."""

    presets: tuple[str, ...] = ("paper", "base", "fast")
    steps: int = 8
    threads: int | None = None
    """torch threads (``None``: leave torch's setting)."""
    top: int = 12
    """Operators listed per preset."""
    dropouts: tuple[str, ...] = ("byte",)
    """``byte`` (the models' :class:`~psfa.models.dropout.ByteDropout`) and/or ``torch`` (``nn.Dropout``,
    the baseline before it), each profiled in the same run."""
    compile: bool = False
    """Also time each preset's step with the two-pass forward under ``torch.compile`` (inductor)."""


def profile_preset(corpus_dir: Path, preset: str, steps: int, top: int, dropout: str = "byte") -> dict:
    """Windows/s of ``steps`` unprofiled steps and the profile of ``steps`` more, for one preset."""
    s = step_setup(corpus_dir, preset, dropout)
    model, cfg, opt, lips = s.model, s.config, s.optimizer, s.lip_pairs
    batches = endless_batches(s.sampler)
    train_step(model, next(batches), cfg, opt, lips)  # warm-up
    rates, windows = [], 0
    for _ in range(steps):
        batch = next(batches)
        t0 = time.perf_counter()
        train_step(model, batch, cfg, opt, lips)
        windows = 2 * batch.motion_i.shape[0]
        rates.append(windows / (time.perf_counter() - t0))
    with FlopCounterMode(display=False) as flops:
        train_step(model, next(batches), cfg, opt, lips)
    profiled = [next(batches) for _ in range(steps)]
    t0 = time.perf_counter()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for batch in profiled:
            train_step(model, batch, cfg, opt, lips)
    wall = time.perf_counter() - t0
    ops = [(e.key, e.self_cpu_time_total / 1e3 / steps, e.count // steps) for e in prof.key_averages()]
    total = sum(ms for _, ms, _ in ops) or 1e-9
    by_cat: dict[str, float] = {}
    for name, ms, _ in ops:
        by_cat[category(name)] = by_cat.get(category(name), 0.0) + ms
    ops.sort(key=lambda o: -o[1])
    return {
        "windows_per_step": windows, "window_frames": cfg.window + cfg.history,
        "windows_per_second_median": round(statistics.median(rates), 2),
        "matmul_gflop_per_window": round(flops.get_total_flops() / windows / 1e9, 3),
        "profiled_ms_per_step": round(wall * 1e3 / steps, 1), "self_ms_per_step": round(total, 1),
        "ops_per_step": sum(c for _, _, c in ops),
        "categories": {k: {"ms": round(v, 2), "share": round(v / total, 4)}
                       for k, v in sorted(by_cat.items(), key=lambda kv: -kv[1])},
        "top_ops": [{"op": n, "ms": round(ms, 2), "share": round(ms / total, 4), "calls": c,
                     "category": category(n)} for n, ms, c in ops[:top]],
    }


def compiled_rate(corpus_dir: Path, preset: str, steps: int) -> dict:
    """Windows/s of ``steps`` joint steps with :func:`~psfa.training.step.two_pass_forward` compiled by
    inductor (the loss, backward and Adam as usual), and the seconds the first, compiling step took.

    Two things keep dynamo from tracing the models as trained: the style encoder's GRU (traced only with
    ``allow_rnn``, experimental) and ``ByteDropout``'s in-place ``random_`` (not traceable), so the
    compiled variant runs ``nn.Dropout``, which inductor draws inside its fused kernels."""
    import torch._dynamo

    s = step_setup(corpus_dir, preset, "torch")
    model, cfg, opt, lips = s.model, s.config, s.optimizer, s.lip_pairs
    batches = endless_batches(s.sampler)
    torch._dynamo.config.allow_rnn = True
    forward = torch.compile(lambda b: two_pass_forward(model, b, cfg), dynamic=False)

    def step(batch) -> None:
        model.train()
        opt.zero_grad(set_to_none=True)
        total, _ = joint_loss(forward(batch), batch, cfg, lips, model.history)
        total.backward()
        opt.step()

    t0 = time.perf_counter()
    step(next(batches))
    first = time.perf_counter() - t0
    rates = []
    for _ in range(steps):
        batch = next(batches)
        t0 = time.perf_counter()
        step(batch)
        rates.append(2 * batch.motion_i.shape[0] / (time.perf_counter() - t0))
    torch._dynamo.reset()
    return {"windows_per_second_median": round(statistics.median(rates), 2), "first_step_seconds": round(first, 1)}


def run(out_dir: Path, quick: bool, config: ProfileConfig | None = None, work: Path | None = None) -> dict:
    """Profile each preset's training step; ``quick`` profiles 2 steps of ``fast`` only (CI)."""
    cfg = config or (ProfileConfig(presets=("fast",), steps=2) if quick else ProfileConfig())
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    work = Path(work) if work else out_dir / ".profile-work"
    cdir = work / "corpus"
    if not (cdir / "index.json").is_file():
        make_corpus(cdir, subjects=3, sentences=6, seed=0)
    results: dict = {"machine": describe(), "steps": cfg.steps, "presets": {},
                     "peak_matmul_gflops": round(peak_matmul_flops() / 1e9, 1)}
    for preset in cfg.presets:
        for dropout in cfg.dropouts:
            key = preset if len(cfg.dropouts) == 1 else f"{preset} ({dropout} dropout)"
            log.info("profiling %s", key)
            results["presets"][key] = profile_preset(cdir, preset, cfg.steps, cfg.top, dropout)
        if cfg.compile:
            log.info("timing %s compiled", preset)
            results.setdefault("compiled", {})[preset] = compiled_rate(cdir, preset, cfg.steps)
    results["load_average_after"] = round(os.getloadavg()[0], 2)
    write_results(out_dir / "train_profile.json", results)
    write_markdown(out_dir / "train_profile.md", report(results))
    return results


def report(results: dict) -> str:
    """The markdown tables: categories side by side per preset, then each preset's top operators."""
    presets = results["presets"]
    cats = sorted({c for p in presets.values() for c in p["categories"]},
                  key=lambda c: -max(p["categories"].get(c, {}).get("share", 0.0) for p in presets.values()))
    head = ["", *presets]
    rows = [["windows/s (median, unprofiled)", *[p["windows_per_second_median"] for p in presets.values()]],
            ["ms per step (profiled)", *[p["profiled_ms_per_step"] for p in presets.values()]],
            ["operator calls per step", *[p["ops_per_step"] for p in presets.values()]]]
    peak = results.get("peak_matmul_gflops")
    if peak and all("matmul_gflop_per_window" in p for p in presets.values()):
        per = [p["matmul_gflop_per_window"] for p in presets.values()]
        rows += [["matmul GFLOP per window (forward + backward)", *per],
                 [f"windows/s if every matmul ran at the sgemm peak ({peak} GFLOP/s)", *[round(peak / g, 1) for g in per]],
                 ["share of that bound reached", *[f"{100 * p['windows_per_second_median'] * g / peak:.0f}%"
                                                   for p, g in zip(presets.values(), per, strict=True)]]]
    rows += [[c, *[f"{100 * p['categories'].get(c, {}).get('share', 0.0):.1f}%" for p in presets.values()]]
             for c in cats]
    lines = ["# Training step profile", "", markdown_header(results["machine"]), "",
             f"{results['steps']} steps per preset after one warm-up step, 16-window batches of a synthetic "
             "corpus; shares are of the operators' summed self CPU time.", "", table(head, rows)]
    if results.get("compiled"):
        eager = {name.split(" (")[0]: p["windows_per_second_median"] for name, p in presets.items()
                 if "byte dropout" in name or " (" not in name}
        lines += ["", "## `torch.compile` (inductor) of the two-pass forward", "",
                  table(["preset", "eager windows/s", "compiled windows/s", "first (compiling) step, s"],
                        [[k, eager.get(k, "-"), c["windows_per_second_median"], c["first_step_seconds"]]
                         for k, c in results["compiled"].items()])]
    for name, p in presets.items():
        lines += ["", f"## `{name}`: top operators", "",
                  table(["operator", "category", "ms/step", "share", "calls/step"],
                        [[o["op"], o["category"], o["ms"], f"{100 * o['share']:.1f}%", o["calls"]]
                         for o in p["top_ops"]])]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--presets", default="paper,base,fast")
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--dropouts", default="byte", help="byte, torch or both (torch,byte): one table")
    ap.add_argument("--compile", action="store_true", help="also time each step with torch.compile (inductor)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    run(args.out, False, ProfileConfig(presets=tuple(args.presets.split(",")), steps=args.steps,
                                       threads=args.threads, dropouts=tuple(args.dropouts.split(",")),
                                       compile=args.compile))


if __name__ == "__main__":
    main()
