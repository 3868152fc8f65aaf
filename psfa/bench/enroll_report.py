"""The enroll protocol's report and the merge of runs side by side (:mod:`psfa.bench.enroll_protocol` runs it).

``enroll_markdown`` renders one results dict (per base: a table per person with the quality issue's targets,
where the lip error comes from, and the in-sample fit on the training clip); ``merge_results`` joins runs of
the same persons on different bases or schedules, labelling each base by its schedule overrides.
"""

from __future__ import annotations

from psfa.bench.enroll_protocol import finite_mean
from psfa.bench.machine import markdown_header
from psfa.bench.report import table
from psfa.errors import UserError


def enroll_markdown(results: dict) -> str:
    """The report: one table per base, the targets of the quality issue beside each column."""
    lines = ["# Quality through the enroll job (cross-session, leave-person-out)", "",
             markdown_header(results["machine"]), "",
             f"Run: {results['seconds']:.0f} s; bases: " + ", ".join(f"`{k}` = {v}" for k, v in results["bases"].items()),
             "", "Every person is outside the base models' training corpora. `ratio` = AVD-L / AVD-L of a static "
             "neutral face (lower is better, 1 = no better than not moving); `corr` = inner-lip gap correlation "
             "(best within +-5 frames in brackets); `amp` = std of predicted / tracked gap; closures on /p b m/ "
             "from forced alignment; `own` = AVD-L gain of the person's own enrolled model and style over the other "
             "persons'; `closure gap` = mean |predicted - tracked| minimum inner-lip gap over the /p b m/ segments; "
             "`10 dB` = AVD-L change with white noise at 10 dB SNR; `A/V offset` = the training clip's "
             "audio delay estimated by the enroll job (applied when trusted); `val A/V` = the same estimate for the "
             "validation clip (by the shipped base, for every base alike), applied before scoring; `ratio raw` = "
             "the ratio with the validation audio as recorded.", ""]
    for note in results.get("notes", []):
        lines.append(f"- {note}")
    for bname in results["bases"]:
        lines += ["", f"## Base `{bname}`", ""]
        rows = []
        for p in results["persons"]:
            b = p["bases"][bname]
            c = b["clean"]
            off = b["enroll"].get("av_offset") or {}
            offset = (f"{off['delay_ms']:+.0f}" + (" applied" if off.get("applied") else "")) if off else "-"
            voff = (p.get("val_offset") or [{}])[0]
            val_offset = (f"{voff['delay_ms']:+.0f}" + (" applied" if voff.get("applied") else "")) if voff else "-"
            r = b.get("raw") or c
            rows.append([p["name"], p["kind"], b["enroll"].get("steps"), offset, val_offset, c["avd_l"], c["static_l"],
                         c["ratio_l"], r["ratio_l"],
                         f"{c['gap_corr']:.2f} ({c['gap_corr_best']:.2f})", c["amp_ratio"], b["closure"]["recall"],
                         b["closure"]["false_closure_rate"], b["closure"].get("gap_error_mm"), f"{100 * b['own_style_gain']:.1f}%",
                         f"{100 * b['noisy_avd_l_change']:+.1f}%"])
        lines.append(table(["person", "validation", "steps", "train A/V ms", "val A/V ms", "AVD-L mm", "static mm", "ratio", "ratio raw", "corr", "amp",
                            "closure recall", "false closures", "closure gap mm", "own", "10 dB"], rows))
        s = results["by_base"][bname]
        lines += ["", f"Mean over persons: ratio {s['ratio_l']:.3f} (target <= 0.75), corr {s['gap_corr']:.2f} "
                  f"(best-lag {s['gap_corr_best']:.2f}; target >= 0.6), amp {s['amp_ratio']:.2f} (target 0.7-1.3), "
                  f"closure recall {s['closure_recall']:.2f} (>= 0.8), false closures {s['false_closures']:.2f} "
                  f"(<= 0.1), closure gap error {s.get('closure_gap_mm', float('nan')):.2f} mm, own-style gain "
                  f"{100 * s['own_style_gain']:.1f}% (>= 3%), 10 dB "
                  f"{100 * s['noisy_avd_l_change']:+.1f}% (within 10%)."]
        lines += _fit(results, bname)
        lines += _breakdown(results, bname)
    if len(results["bases"]) > 1:
        lines += _comparison(results)
    lines += _conditions(results)
    files = sorted({f for p in results["persons"] for f in p.get("files", {}).values()})
    lines += ["", "Files: " + ", ".join(f"`{f}`" for f in files) + " (side-by-side MP4s carry the clips' audio "
              "and are not committed)."]
    return "\n".join(lines) + "\n"


def _fit(results: dict, bname: str) -> list[str]:
    """Markdown: the enrolled model on its own training video (in-sample) beside the validation clips;
    nothing for results written before the fit was scored."""
    rows = []
    for p in results["persons"]:
        b = p["bases"][bname]
        f, c = b.get("fit"), b["clean"]
        if not f:
            return []
        rows.append([p["name"], f["ratio_l"], c["ratio_l"], f"{f['gap_corr']:.2f}", f"{c['gap_corr']:.2f}",
                     f["amp_ratio"], c["amp_ratio"]])
    m, s = results["by_base"][bname]["fit"], results["by_base"][bname]
    rows.append(["**mean**", m["ratio_l"], s["ratio_l"], f"{m['gap_corr']:.2f}", f"{s['gap_corr']:.2f}",
                 m["amp_ratio"], s["amp_ratio"]])
    return ["", "In-sample fit: the enrolled model on its own training video (`train`, the clip it was fine-tuned "
            "on, its offset corrected like the validation clips') beside the validation clips (`val`). A low "
            "`train` correlation means the fine-tune cannot fit its own data; a high one that does not carry to "
            "`val` means it fits its own video by heart.", "",
            table(["person", "train ratio", "val ratio", "train corr", "val corr", "train amp", "val amp"], rows)]


def _breakdown(results: dict, bname: str) -> list[str]:
    """Markdown: where the lip error comes from (:func:`psfa.bench.metrics.error_breakdown`), per person;
    nothing for results written before it existed."""
    rows = []
    for p in results["persons"]:
        b = p["bases"][bname]["clean"].get("breakdown")
        if not b:
            return []
        smooth = [k for k in b if k.startswith("smooth_")]
        rows.append([p["name"], b["as_is"], b["session_mean"], b["oracle_offset"], b["oracle_gain"], b["gain"]]
                    + [b[k] for k in smooth])
    m = results["by_base"][bname].get("breakdown") or {}
    smooth = [k for k in m if k.startswith("smooth_")]
    rows.append(["**mean**", m["as_is"], m["session_mean"], m["oracle_offset"], m["oracle_gain"], m["gain"]]
                + [m[k] for k in smooth])
    return ["", "Where the lip error comes from (static ratios; the oracles use the tracked truth: diagnostics, "
            "not scores): `session mean` = a face that does not move, at the session's own mean pose; `oracle "
            "offset` = the predicted motion moved onto that mean pose; `oracle gain` = that motion scaled by the "
            "least-squares `gain`; `smooth s` = the prediction smoothed in time (Gaussian, s frames).", "",
            table(["person", "as is", "session mean", "oracle offset", "oracle gain", "gain"]
                  + [f"smooth {k.removeprefix('smooth_')}" for k in smooth], rows)]


def _comparison(results: dict) -> list[str]:
    """Markdown: the means of every base side by side, and each person's static ratio per base with its
    change against the first base (the reference)."""
    names = list(results["bases"])
    ref = names[0]
    keys = (("ratio_l", "{:.3f}"), ("gap_corr", "{:.2f}"), ("amp_ratio", "{:.2f}"), ("closure_recall", "{:.2f}"),
            ("false_closures", "{:.2f}"), ("closure_gap_mm", "{:.2f}"))
    nan = float("nan")
    fitted = any("fit" in results["by_base"][b] for b in names)  # runs before the in-sample fit have none
    means = [[f"`{b}`"] + [fmt.format(results["by_base"][b].get(k, nan)) for k, fmt in keys]
             + [f"{100 * results['by_base'][b]['own_style_gain']:.1f}%",
                f"{100 * results['by_base'][b]['noisy_avd_l_change']:+.1f}%"]
             + ([fmt.format(results["by_base"][b].get("fit", {}).get(k, nan)) for k, fmt in keys[:2]] if fitted else [])
             for b in names]
    per_person = [[p["name"]] + [f"{p['bases'][b]['clean']['ratio_l']:.3f}"
                                 + ("" if b == ref else f" ({p['bases'][b]['clean']['avd_l'] / max(p['bases'][ref]['clean']['avd_l'], 1e-9):.3f}x)")
                                 for b in names] for p in results["persons"]]
    return ["", "## All bases (means over persons)", "",
            table(["base", "ratio", "corr", "amp", "closure recall", "false closures", "closure gap mm", "own", "10 dB"]
                  + (["train ratio", "train corr"] if fitted else []), means),
            "", f"## Static ratio per person (in brackets: AVD-L against `{ref}`)", "",
            table(["person"] + [f"`{b}`" for b in names], per_person)]


def _conditions(results: dict) -> list[str]:
    """Markdown: real noise and other languages (:mod:`psfa.bench.speech_conditions`), means over the
    persons, one column group per base; nothing for runs without them."""
    names = [b for b in results["bases"] if "conditions" in results["by_base"][b]]
    if not names:
        return []
    cond = {b: results["by_base"][b]["conditions"] for b in names}
    noise = [[label] + [f"{cond[b]['noise'][label][k]:.2f}" for b in names for k in ("drift", "gap_corr", "amp")]
             for label in cond[names[0]]["noise"]]
    langs = [[label] + [f"{cond[b]['languages'][label][k]:.2f}" for b in names for k in ("amp_vs_tracked", "closed_share")]
             + [f"{cond[names[0]]['languages'][label]['tracked_closed_share']:.2f}"]
             for label in cond[names[0]]["languages"]]
    return ["", "## Real noise and other languages (no tracking of these clips: means over persons)", "",
            "The DreamTalk noise set: each person's model animates the clean sentence and its noisy versions. "
            "`drift` = AVD-L of the noisy animation against the clean one / AVD-L of the clean one against a "
            "still face (0 = the noise changes nothing, 1 = a change as large as the motion itself); `corr` = "
            "inner-lip gap correlation with the clean animation; `amp` = std of the noisy gap / the clean one's.", "",
            table(["noise"] + [f"`{b}` {k}" for b in names for k in ("drift", "corr", "amp")], noise), "",
            "Speech in other languages (and two English clips for reference): `amp` = std of the animated "
            "inner-lip gap / std of the person's tracked gap on the validation clips; `closed` = share of frames "
            "animated with the lips closed (under the person's closure threshold); `tracked closed` = that share "
            "in the person's tracking.", "",
            table(["clip"] + [f"`{b}` {k}" for b in names for k in ("amp", "closed")] + ["tracked closed"], langs)]


def _label_by_schedule(part: dict) -> dict:
    """``part`` with each base named after the run's schedule overrides too (``shipped max_steps=100``),
    so runs of one base with different schedules can be merged side by side."""
    if any(str(n).startswith("merged from ") for n in part.get("notes", [])):
        return part  # a merge written before merges dropped their first run's config: labelled already
    config = part.get("config") or {}
    overrides = config.get("overrides") or []
    words = [f"{k}={_short(v)}" for k, v in overrides]
    if config.get("transcript_closures"):
        words.append("transcript closures")
    if not words:
        return part
    suffix = " ".join(words)
    name = {b: f"{b} {suffix}" for b in part["bases"]}
    persons = [dict(p, bases={name[b]: v for b, v in p["bases"].items()}) for p in part["persons"]]
    return dict(part, bases={name[b]: v for b, v in part["bases"].items()},
                by_base={name[b]: v for b, v in part["by_base"].items()}, persons=persons)


def _short(value) -> str:
    """An override's value for a label: lists and tuples joined by commas, the motion-loss weights as
    ``lip25+closure5``, another config (``augment``) as ``on``, numbers as they are."""
    if isinstance(value, dict):
        if "lip_weight" in value and "closure_weight" in value:
            return f"lip{value['lip_weight']:g}+closure{value['closure_weight']:g}"
        return "on"
    if isinstance(value, (list, tuple)):
        return ",".join(map(str, value))
    return str(value)


def _keep_bases(part: dict, keep: set[str]) -> dict:
    """``part`` (labelled) with only the bases named in ``keep``; their files go with them."""
    persons = [dict(p, bases={b: v for b, v in p["bases"].items() if b in keep},
                    files=p.get("files", {}) if set(p["bases"]) <= keep else {}) for p in part["persons"]]
    return dict(part, bases={b: v for b, v in part["bases"].items() if b in keep},
                by_base={b: v for b, v in part["by_base"].items() if b in keep}, persons=persons)


def merge_results(parts: list[dict], keep: list[str] | None = None) -> dict:
    """One results dict from runs of the same persons on different bases (e.g. one process per base,
    side by side on one machine). Persons must match; bases must not repeat. ``keep``: only these
    (labelled) bases, e.g. the reference base of a committed run merged beside new ones."""
    labelled = list(map(_label_by_schedule, parts))
    if keep:
        labelled = [_keep_bases(p, set(keep)) for p in labelled]
        missing = set(keep) - {b for p in labelled for b in p["bases"]}
        if missing:
            raise UserError(f"no run to merge has the base(s) {', '.join(sorted(missing))}")
        labelled = [p for p in labelled if p["bases"]]
    # the labels carry each run's overrides; one run's config would relabel the merge if merged again
    out = {k: v for k, v in labelled[0].items() if k not in ("bases", "by_base", "persons", "config")}
    out.update({"bases": {}, "by_base": {}, "persons": [dict(p, bases={}, files=dict(p.get("files", {})))
                                                      for p in labelled[0]["persons"]]})
    names = [p["subject"] for p in labelled[0]["persons"]]
    for part in labelled:
        if [p["subject"] for p in part["persons"]] != names:
            raise UserError("the runs to merge do not cover the same persons in the same order")
        clash = set(part["bases"]) & set(out["bases"])
        if clash:
            raise UserError(f"base names repeat across the runs: {', '.join(sorted(clash))}")
        out["bases"].update(part["bases"])
        out["by_base"].update(part["by_base"])
        for mine, theirs in zip(out["persons"], part["persons"]):
            mine["bases"].update(theirs["bases"])
            mine["files"].update({f"{k}_{next(iter(part['bases']))}": v for k, v in theirs.get("files", {}).items()})
    for bname, means in out["by_base"].items():  # runs from before the closure gap was averaged
        if "closure_gap_mm" not in means:
            means["closure_gap_mm"] = finite_mean([p["bases"][bname]["closure"].get("gap_error_mm")
                                                    for p in out["persons"]])
    out["seconds"] = max(p.get("seconds", 0.0) for p in labelled)
    out["notes"] = list(dict.fromkeys(n for p in labelled for n in p.get("notes", [])))
    out["machine"] = labelled[0]["machine"]
    return out
