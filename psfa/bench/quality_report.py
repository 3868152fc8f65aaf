"""The Markdown report of ``psfa bench quality`` (every figure comes from the results it is given)."""

from __future__ import annotations

from psfa.bench.machine import markdown_header
from psfa.bench.report import PAPER_ORDER, fmt, ordering_check, table


def _get(d: dict | None, *keys):
    for k in keys:
        if d is None:
            return None
        d = d.get(k)
    return d


def _budget_sentence(variants: dict) -> str:
    steps = [v["train"].get("steps") for v in variants.values() if v.get("train")]
    secs = [v["train"].get("seconds") for v in variants.values() if v.get("train")]
    if not steps:
        return ""
    return (f"each variant trained once (one seed) for {min(steps)}-{max(steps)} steps ({fmt(min(secs), 0)}-"
            f"{fmt(max(secs), 0)} s on this machine), far less than the paper's 50 epochs over VOCASET")


#: Our reading of each way the paper's AVD-L ordering can break (printed only where it breaks).
_PAIR_READINGS = {
    ("full", "style-embedding"):
        "`style-embedding` looks up one learned code per training subject, and every subject evaluated here is a "
        "training subject, so it is never asked for what the style encoder exists for: a person it has not seen "
        "(the service's enroll).",
    ("style-embedding", "baseline"):
        "`baseline` trains one model on each subject's own clips, so it is judged on the very subject it fits "
        "and pays nothing for sharing one network between styles.",
    ("baseline", "naive-style-encoder"):
        "`baseline` sees only its own subject's clips while every other variant pools all subjects' clips; with "
        "this little data per subject, pooled training of the audio-to-content mapping outweighs the style mixing "
        "that the naive encoder suffers (compare the variants' *nearer p* / mixing figures).",
}


def _why(holds: bool | None, variants: dict, where: str) -> list[str]:
    """Where the paper's ordering breaks: the measured gap of each broken pair and our reading of it."""
    if holds is not False:
        return []
    avd = {k: v["avd_l_mm"] for k, v in variants.items() if v.get("avd_l_mm") is not None}
    present = [v for v in PAPER_ORDER if v in avd]
    lines = [f"**Where and why it does not reproduce on {where} (the gaps are measured, the reasons are our "
             f"reading):** {_budget_sentence(variants)}."]
    for a, b in zip(present, present[1:]):
        if avd[a] < avd[b]:
            continue
        gap = avd[a] - avd[b]
        rel = gap / avd[b] if avd[b] else float("nan")
        size = ("too small for one seed to settle" if rel < 0.02 else "a clear gap")
        lines.append(f"- `{a}` is {fmt(gap, 3)} mm ({fmt(100 * rel, 1)}%) above `{b}`, {size}. "
                     + _PAIR_READINGS.get((a, b), ""))
    return lines


def synthetic_section(syn: dict) -> list[str]:
    var = syn["variants"]
    c = syn["config"]
    corp = syn["corpus"]
    out = ["## Synthetic corpus (exact ground truth)", "",
           f"{corp['train_clips']} training clips ({corp['train_minutes']:.1f} min) and {corp['heldout_clips']} "
           f"held-out clips ({corp['heldout_minutes']:.1f} min) of {len(corp['subjects'])} generated subjects "
           f"({c['heldout']} sentence(s) per subject never trained on); network preset `{c['budget']['preset']}` "
           f"with `{c['budget'].get('featurizer') or 'logmel'}` features, "
           f"at most {c['budget']['max_steps']} steps or {c['budget']['max_seconds']:g} s per variant "
           "(`baseline`: one model per subject, each with 1/subjects of that budget). Run took "
           f"{fmt(syn['seconds'], 0)} s.", "",
           "- **AVD-L / AVD-F**: audio-driven animation of held-out sentences in the subject's own style code.",
           "- **Swap**: decomposition network, content of subject q's held-out clip with subject p's style code, "
           "against the generator's exact rendering of that clip in p's style.",
           "- **Mix (Fig. 12)**: q's audio driven with p's style code, against the exact ground truth in p's "
           "style; *nearer p* = share of (clip, p) pairs whose lip error to p's style is below the error to the "
           "speaker's own motion (1.0 = no style mixing). `baseline` uses p's own model.",
           "- **Style id**: held-out clip's E_S code nearest (L2) to its own subject's code.",
           "- **Closure**: the generator's exact /p b m/ timings; minimum inner-lip gap error and recall of "
           "closures (threshold: midpoint of the ground truth's closed and running-speech gap levels); *false closures*: "
           "share of open ground-truth frames outside /p b m/ that the prediction closes (a mouth that never "
           "opens scores recall 1 and false closures 1).", ""]
    rows = []
    for name, d in var.items():
        rows.append([f"`{name}`", d["avd_l_mm"], d["avd_f_mm"], _get(d, "swap", "avd_l"), _get(d, "swap", "avd_f"),
                     _get(d, "mixing", "target", "avd_l"), _get(d, "mixing", "nearer_target_fraction"),
                     d.get("style_id_accuracy"), _get(d, "closure", "gap_error_mm"), _get(d, "closure", "recall"),
                     _get(d, "closure", "false_closure_rate"), _get(d, "train", "steps"), _get(d, "train", "seconds")])
    out.append(table(["variant", "AVD-L mm", "AVD-F mm", "swap L mm", "swap F mm", "mix L mm", "nearer p",
                      "style id", "closure gap err mm", "closure recall", "false closures", "steps", "train s"], rows))
    holds, sentence = ordering_check({k: v["avd_l_mm"] for k, v in var.items()})
    out += ["", f"Paper ordering (full < style-embedding < baseline < naive-style-encoder on AVD-L): {sentence}."]
    out += [""] + _why(holds, var, "the synthetic corpus")
    return out


def real_section(real: dict) -> list[str]:
    out = ["## Real clips", "",
           "Each person's training part is tracked, cut at pauses into clips and trained together with the "
           "auxiliary corpora (the service's synthetic corpus, `PSFA_AUX_CORPORA`, and the other persons' clips, "
           "never the person under test); `baseline` sees the person's clips only. Validation: audio-driven "
           "animation of the whole validation part, tracked frames only.", "",
           "**Bilabial closure.** The validation audio is forced-aligned to its transcript with pocketsphinx; in "
           "every /p b m/ segment the minimum inner-lip gap of prediction and tracked ground truth are compared. "
           "*Closure threshold*: the midpoint between the tracked data's closed level (median over bilabial "
           "segments of the ground truth's minimum gap) and its running-speech level (median gap over all "
           "validation frames), i.e. a segment counts as closed when its gap is nearer the level the tracker "
           "reports for closed lips than the typical open one. The levels are listed per person. The transcript is "
           "pocketsphinx's own recognition of the clip when none came with it (word errors move or drop "
           "segments). *False closures*: the share of open ground-truth frames outside /p b m/ that the "
           "prediction closes, so that a mouth that never opens cannot score a perfect recall unnoticed.", ""]
    b = real.get("config", {}).get("budget", {})
    if b:
        out += [f"Every variant: network preset `{b.get('preset')}` with `{b.get('featurizer') or 'logmel'}` "
                "audio features, trained from scratch, at most "
                f"{b.get('max_steps')} steps or {b.get('max_seconds'):g} s of training (seed {b.get('seed')}); the "
                "paper trains a larger network for 50 epochs. With one seed, differences of about 1% between "
                "variants are not separations.",
                ""]
    for p in real["persons"]:
        thr = p["closure_threshold"]
        out += [f"### {p['name']}", "",
                f"Train: {', '.join(p['train'])} ({p['train_seconds']:.1f} s of clips); validation: "
                f"{', '.join(p['val'])} ({p['val_seconds']:.1f} s); {p['bilabial_segments']} bilabial segments; "
                f"closure threshold {fmt(thr['threshold_mm'], 2)} mm (closed level {fmt(thr['closed_mm'], 2)} mm, "
                f"running speech {fmt(thr['open_mm'], 2)} mm). Run took {fmt(p['seconds'], 0)} s.", ""]
        rows = [[f"`{n}`", d["avd_l_mm"], d["avd_f_mm"], _get(d, "closure", "gap_error_mm"),
                 _get(d, "closure", "recall"), _get(d, "closure", "false_closure_rate"),
                 _get(d, "closure", "gt_closures"), _get(d, "train", "steps"),
                 _get(d, "train", "seconds")] for n, d in p["variants"].items()]
        out.append(table(["variant", "AVD-L mm", "AVD-F mm", "closure gap err mm", "closure recall",
                          "false closures", "GT closures", "steps", "train s"], rows))
        holds, sentence = ordering_check({k: v["avd_l_mm"] for k, v in p["variants"].items()})
        out += ["", f"Paper ordering: {sentence}.", ""] + _why(holds, p["variants"], p["name"])
        for note in p.get("notes", []):
            out.append(f"- note: {note}")
        files = p.get("files", {})
        for key in ("lip_gap", "style_pca"):
            if key in files:
                out += ["", f"![{key}]({files[key]})"]
        if "video" in files:
            out += ["", f"Side-by-side video (prediction | ground truth | error): `{files['video']}` "
                        "(written next to this report by the run; not committed, since it carries the audio of the real clip)."]
        out.append("")
    return out


def quality_markdown(results: dict) -> str:
    lines = ["# Quality benchmark", "", markdown_header(results["machine"]), "",
             f"Written by `psfa bench quality` on {results['started']} in {fmt(results['seconds'], 0)} s. "
             "Every figure below was measured by that run (see `results.json` beside this file)."]
    for note in results.get("notes", []):
        lines.append(f"- note: {note}")
    if any(n in ("size: quick", "size: tiny") for n in results.get("notes", [])):
        lines += ["", "**This is a reduced-size run** (`--quick`: the CI size, a tiny network and a few dozen "
                  "training steps at most). Its figures are measured, but the models are barely trained, so they "
                  "test the pipeline, not the method; the default size trains the `base` network."]
    lines.append("")
    if "synthetic" in results:
        lines += synthetic_section(results["synthetic"])
        for key, label in (("synthetic_avd_l", "AVD-L per subject"), ("synthetic_lip_gap", "lip gap"),
                           ("synthetic_style_pca_full", "style codes (full)"),
                           ("synthetic_style_pca_naive-style-encoder", "style codes (naive encoder)")):
            if key in results["files"]:
                lines += ["", f"![{label}]({results['files'][key]})"]
        lines.append("")
    if "real" in results:
        lines += real_section(results["real"])
        if "real_avd_l" in results["files"]:
            lines += [f"![AVD-L per person]({results['files']['real_avd_l']})", ""]
    return "\n".join(lines)
