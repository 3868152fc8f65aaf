"""The Markdown report of the method benchmark and of ``psfa bench swap`` (:mod:`psfa.bench.method`)."""

from __future__ import annotations

from typing import Any

from psfa.bench.report import fmt


def _fmt(value: Any, digits: int = 3) -> str:
    """Counts with thousands separators; everything else as :func:`psfa.bench.report.fmt` writes it."""
    return f"{value:,}" if isinstance(value, int) and not isinstance(value, bool) else fmt(value, digits)


def _cuda(machine: dict) -> bool:
    """Whether a GPU was there: :func:`psfa.bench.machine.describe`'s ``gpu``, or the ``cuda`` flag
    of results recorded before this suite used it."""
    return bool(machine["cuda"]) if "cuda" in machine else machine.get("gpu") is not None


def _load(machine: dict) -> Any:
    """The load average recorded in ``machine`` (1 minute; 1/5/15 minutes in older results)."""
    return machine.get("load_average_1_5_15", machine.get("load_average_1m"))


def method_markdown(results: dict) -> str:
    """Markdown summary of the method / swap results (numbers only from ``results``)."""
    lines = ["# Method benchmark (psfa/bench/method.py)", ""]
    m, after = results.get("machine", {}), results.get("machine_after", {})
    lines += [f"Measured {results.get('started', '?')} on {m.get('cores', m.get('cpus'))} CPU cores, "
              f"torch {m.get('torch')}, {m.get('torch_threads')} torch thread(s), CUDA {'yes' if _cuda(m) else 'no'}; "
              f"load average at start {_load(m)} and at the end {_load(after)} (the machine is shared with "
              "other engineers' jobs: speed figures are medians and depend on that load).", ""]
    if "parameters" in results:
        lines += ["## Parameters", "", "| preset | total | E_A | E_C | E_S | D |", "|---|---|---|---|---|---|"]
        for k, p in results["parameters"].items():
            lines.append(f"| {k} | {_fmt(p['total'])} | {_fmt(p['audio_encoder'])} | {_fmt(p['content_encoder'])} | "
                         f"{_fmt(p['style_encoder'])} | {_fmt(p['decoder'])} |")
        lines.append("")
    if "inference" in results:
        lines += ["## Network inference on CPU (audio windows -> displacements, 25 fps)", "",
                  "| preset | audio s | median s | real-time factor | streaming (chunks of 20) |", "|---|---|---|---|---|"]
        for k, r in results["inference"].items():
            if isinstance(r, dict):
                lines.append(f"| {k} | {r['audio_seconds']} | {r['median_s']} | {r['rtf']}x | {r['streaming_chunk20_rtf']}x |")
        lines.append("")
        inf = results["inference"]
        if "sgemm_gflops_now" in inf:
            lines += [f"For scale: a 1024^3 float32 matmul ran at {inf['sgemm_gflops_now']} GFLOP/s with the same "
                      "thread count at the same time.", ""]
    if "training" in results:
        lines += ["## Training throughput (joint two-pass step, real sampler batches)", "",
                  "| preset | windows/s (median) | windows/step | frames/window | steps timed |", "|---|---|---|---|---|"]
        for k, r in results["training"].items():
            lines.append(f"| {k} | {r['windows_per_second_median']} | {r['windows_per_step']} | {r['window_frames']} | {r['steps']} |")
        lines.append("")
    if "fast_enroll" in results:
        r = results["fast_enroll"]
        lines += ["## `fast` enrollment of a new synthetic subject", "",
                  f"Subject audio {r['subject_seconds']} s; wall time {r['wall_seconds']} s (target under 300 s) "
                  f"for {r['steps']} fine-tuning steps at {r['windows_per_second']} windows/s; stage start times "
                  f"(s): {r['stage_start_s']}; audio-driven AVD-L on its own clips {_fmt(r['avd_l_mm_train_clips'])} mm.", ""]
    for key in sorted(k for k in results if k.startswith("style_swap")):
        s = results[key]
        p = s["protocol"]
        lines += [f"## Style swap against exact ground truth (synthetic corpus, held-out sentences; `{key}`)", "",
                  f"{p['subjects']} subjects x {p['sentences_per_subject']} sentences; {p['held_out_clips']} held-out clips "
                  f"(2 per subject, never seen in training), {p['train_clips']} training clips; every variant trained "
                  f"from scratch for {p['steps']} steps of {p['batch_windows']} windows ({p['network']}, seed(s) {p['seed']}; "
                  "with several seeds each figure is the mean over seeds ± the standard deviation between seeds). "
                  "For each held-out clip of subject p and each other subject q: the audio driven through the model "
                  "with q's style code (from q's longest training clip) against the generator's exact rendering of "
                  "that clip's timeline in q's style (`psfa.data.synth.restyle`). Mean per-vertex distance, mm.", "",
                  "| variant | swap, face (mm) | swap, lips (mm) | content-path swap, face | own style, face | final loss | train s | seeds where full is lower |",
                  "|---|---|---|---|---|---|---|---|"]
        for k, r in s.items():
            if k == "protocol":
                continue
            sd = f" ± {_fmt(r['swap_audio_mm_sd'], 4)}" if "swap_audio_mm_sd" in r else ""
            sd_l = f" ± {_fmt(r['swap_audio_lips_mm_sd'], 4)}" if "swap_audio_lips_mm_sd" in r else ""
            won = f"{r['seeds_full_better']} of {len(p.get('seeds', [0]))}" if "seeds_full_better" in r else "-"
            lines.append(f"| {k} | {_fmt(r.get('swap_audio_mm'), 4)}{sd} | {_fmt(r.get('swap_audio_lips_mm'), 4)}{sd_l} | "
                         f"{_fmt(r.get('swap_content_mm'), 4)} | {_fmt(r.get('self_audio_mm'), 4)} | "
                         f"{_fmt(r.get('final_loss'), 2)} | {r.get('train_seconds')} | {won} |")
        first: dict = next((r for k, r in s.items() if k != "protocol"), {})
        lines += ["", f"References: the clip left in its own style scores {_fmt(first.get('reference_unchanged_clip_mm'), 4)} mm "
                  f"(lips {_fmt(first.get('reference_unchanged_clip_lips_mm'), 4)}); predicting no motion at all scores "
                  f"{_fmt(first.get('reference_zero_motion_mm'), 4)} mm (lips {_fmt(first.get('reference_zero_motion_lips_mm'), 4)}).", ""]
    return "\n".join(lines) + "\n"
