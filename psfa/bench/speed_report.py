"""The Markdown report of ``psfa bench speed`` (every figure comes from the results it is given)."""

from __future__ import annotations

import re

from psfa.bench.machine import markdown_header
from psfa.bench.report import fmt, table


def _flatten(d, prefix: str = "") -> list[tuple[str, object]]:
    out = []
    if isinstance(d, dict):
        for k, v in d.items():
            if k in ("machine", "traceback"):
                continue
            out += _flatten(v, f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(d, list) and d and all(isinstance(e, dict) for e in d):
        for k, e in enumerate(d):
            label = e.get("video") or e.get("name") or e.get("preset") or k
            out += _flatten(e, f"{prefix}[{label}]")
    elif isinstance(d, (int, float)) and not isinstance(d, bool):
        out.append((prefix, d))
    return out


def headline_rows(results: dict) -> list[tuple[str, object, str]]:
    """(what, value, unit) rows of the network measurements, in the order the issue lists them."""
    rows: list[tuple[str, object, str]] = []
    for preset, n in results.get("network", {}).items():
        rows += [
            (f"network alone, `{preset}` ({n.get('precision', 'fp32')}, the default here)", n["network_rtf"],
             "x real time"),
            (f"network alone, fp32, `{preset}`", n.get("network_rtf_fp32"), "x real time"),
            (f"network alone, bf16 audio encoder, `{preset}`", n.get("network_rtf_bf16"), "x real time"),
            (f"network alone, 1 thread, `{preset}`", n.get("network_rtf_1thread"), "x real time"),
            (f"end to end incl. log-mel features, `{preset}`", n["end_to_end_rtf"], "x real time"),
            (f"causal chunks of {n['chunk_frames']} frames, `{preset}`", n["chunked_rtf"], "x real time"),
            (f"naive per-window recompute, `{preset}`", n["naive_rtf"], "x real time"),
            (f"chunked / naive gain, `{preset}`", n["chunked_vs_naive_gain"], "x"),
            (f"FLOPs per output frame, `{preset}`", n["flops_per_frame"], "FLOP"),
            (f"achieved FLOP/s, `{preset}`", n["achieved_flops"], "FLOP/s"),
            (f"achieved / peak matmul FLOP/s of its precision, `{preset}`", n["achieved_to_peak"], "ratio"),
            (f"achieved / fp32 peak matmul FLOP/s, `{preset}`", n.get("achieved_to_fp32_peak"), "ratio"),
        ]
    return rows


#: Figure names of the per-topic suites that answer the issue's speed questions.
HEADLINE = re.compile(r"(fps|rtf|windows_per_second|latency|p50|rps|personali[sz]e|wall_s|enroll)", re.I)


def topic_headlines(results: dict, per_topic: int = 12) -> list[tuple[str, str, object]]:
    """(topic, figure, value) rows: the throughput / latency figures of every suite that ran."""
    rows = []
    for topic, res in results.get("topics", {}).items():
        if res.get("status") != "ok":
            continue
        hits = [(k, v) for k, v in _flatten(res["figures"]) if HEADLINE.search(k)]
        rows += [(topic, k, v) for k, v in hits[:per_topic]]
    return rows


def precision_lines(results: dict) -> list[str]:
    """bf16 vs fp32: the batch sweep that picked ``BATCH_FRAMES`` and the output error on the base model."""
    lines = []
    for preset, n in results.get("network", {}).items():
        sweep = n.get("batch_sweep_rtf")
        if sweep:
            sizes = list(next(iter(sweep.values())))
            lines += [f"Audio encoder alone, `{preset}`, real-time factor by frames per call:", "",
                      table(["precision", *sizes], [[p, *row.values()] for p, row in sweep.items()]), ""]
    err = results.get("precision_error")
    if err:
        lines += ["bf16 against fp32 on the shipped base model "
                  f"({fmt(err['audio_seconds'], 0)} s of speech-like audio): mean per-vertex difference "
                  f"{fmt(err['mean_abs_diff_mm'], 5)} mm (lips {fmt(err['lip_mean_abs_diff_mm'], 5)} mm, max "
                  f"{fmt(err['max_abs_diff_mm'], 5)} mm), against a mean motion of {fmt(err['motion_mean_mm'], 3)} mm "
                  f"(lips {fmt(err['lip_motion_mean_mm'], 3)} mm). The audio encoder runs in bf16 only at inference "
                  "(`PSFA_INFERENCE_PRECISION`, default `auto`: bf16 on CPUs with AMX); training and every "
                  "quality figure's reference stay fp32.", ""]
    return lines


def personalise_estimate(results: dict) -> list[str]:
    """Wall time of the paper's from-scratch schedule on a 60 s subject, from the measured training rate."""
    train = (((results.get("topics", {}).get("method") or {}).get("figures") or {}).get("training") or {})
    rows = []
    windows_per_epoch = 60.0 * 25.0 / 5.0  # 20-frame windows at hop 5 over 60 s of motion
    for preset, fig in train.items():
        wps = fig.get("windows_per_second_median") if isinstance(fig, dict) else None
        if wps:
            rows.append([f"`{preset}`", wps, windows_per_epoch * 50 / wps / 60.0])
    if not rows:
        return []
    return ["## Personalising a 60 s subject", "",
            "From the training rate the `method` suite measured (windows/s of the two-pass joint step): the "
            "paper's schedule, 50 epochs over the subject's own 60 s (about 300 windows per epoch), would take "
            "the minutes below on this machine (an estimate from the measured rate, not a timed run; the paper "
            "also trains on the other subjects' data, which multiplies it). The `fast` preset's timed "
            "fine-tuning of the base model, when a base model exists, is in the `method` suite's "
            "`fast_enroll` figures.", "",
            table(["preset", "windows/s (measured)", "50 epochs on 60 s, minutes (estimate)"], rows), ""]


def speed_markdown(results: dict) -> str:
    m = results["machine"]
    lines = ["# Speed benchmark", "", markdown_header(m), "",
             f"Written by `psfa bench speed` (size `{results['config']['size']}`) on {results['started']} in "
             f"{fmt(results['seconds'], 0)} s; load average {fmt(results['machine_after']['load_average_1m'], 2)} at "
             "the end. Measured peak matmul rate (1024x1024 float32 sgemm, median): "
             f"{fmt(results['peak_matmul_flops'] / 1e9, 1)} GFLOP/s; bfloat16: "
             f"{fmt((results.get('peak_matmul_flops_bf16') or float('nan')) / 1e9, 1)} GFLOP/s. Every figure below was measured by this run "
             "(`results.json` beside this file).", "",
             "## Network (randomly initialised, default topology)", "",
             f"Speech of {fmt(results['config']['audio_seconds'], 0)} s; best of {results['config']['repeats']} "
             "repeats (the least disturbed by other processes on a shared machine); `1 thread` runs the same "
             "with `torch.set_num_threads(1)`, which is robust to an oversubscribed machine. *Naive* recomputes, for every output frame, the audio encoder over its 9-frame receptive "
             "field and the decoder over it (what a server without the causal cache would do per new frame); "
             "*causal chunks* keep the last 8 audio codes between chunks (identical output).", ""]
    rows = headline_rows(results)
    lines.append(table(["measurement", "value", "unit"], [[a, b, c] for a, b, c in rows]))
    lines += ["", "FLOPs are counted with `torch.utils.flop_counter` (a multiply-add = 2 FLOPs) over whole-sequence "
              "generation, with PyTorch's fused transformer fast path switched off while counting (the counter "
              "cannot see inside it; the arithmetic is the same). What separates the achieved rate from the sgemm "
              "peak is the shape of the work: many small matmuls (16 tokens x 64 channels) and per-op overhead.", ""]
    lines += precision_lines(results)
    if "rtf" in results.get("files", {}):
        lines += [f"![real-time factors]({results['files']['rtf']})", ""]
    est = personalise_estimate(results)
    if est:
        lines += est
    heads = topic_headlines(results)
    if heads:
        lines += ["## Headline figures of the per-topic suites", "",
                  "Throughput and latency figures picked from the suites below (names as each suite reports them).",
                  "", table(["suite", "figure", "value"], [[a, f"`{b}`", c] for a, b, c in heads]), ""]
    lines += ["## Per-topic suites", ""]
    if not results.get("topics"):
        lines.append("None run at this size.")
    for topic, res in results.get("topics", {}).items():
        lines += [f"### {topic}", ""]
        if res["status"] != "ok":
            lines += [f"Not measured: {res['status']} ({res.get('error', '')}).", ""]
            continue
        if res.get("note"):
            lines += [f"Note: {res['note']}.", ""]
        flat = _flatten(res["figures"])
        own = [f for f in res.get("files", []) if f.endswith(".md")]
        lines.append(f"Took {fmt(res['seconds'], 0)} s." + (f" The suite's own report: `{own[0]}`." if own else ""))
        lines.append("")
        lines.append(table(["figure", "value"], [[k, v] for k, v in flat]) if flat else "(no numeric figures)")
        lines.append("")
    return "\n".join(lines)
