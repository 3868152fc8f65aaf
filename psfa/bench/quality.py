"""``psfa bench quality``: run the protocols, write ``results.json``, ``report.md`` and PNG plots."""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from psfa.bench import plots
from psfa.bench.config import RealQualityConfig, SyntheticQualityConfig
from psfa.bench.machine import describe
from psfa.bench.quality_report import quality_markdown
from psfa.bench.real import load_source, person_corpus, run_person, service_aux_corpora
from psfa.bench.report import write_markdown, write_results
from psfa.bench.synthetic import run_synthetic
from psfa.data.corpus import Corpus
from psfa.progress import Progress

log = logging.getLogger(__name__)


def run_quality(out_dir: Path, work_dir: Path, synthetic: SyntheticQualityConfig | None,
                real: RealQualityConfig | None = None, persons: list | None = None, aux: list[Path] | None = None,
                notes: list[str] | None = None, progress: Progress | None = None) -> dict:
    """Run the synthetic protocol (when ``synthetic``) and the real one for each of ``persons``.

    Args:
        aux: auxiliary corpora folders for the real protocol; None = what the service uses (the
            synthetic corpus plus ``PSFA_AUX_CORPORA``). With several persons, the other persons'
            training clips are added too (never the person under test).
    """
    out_dir, work_dir = Path(out_dir), Path(work_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    results: dict = {"kind": "quality", "machine": describe(), "notes": list(notes or []),
                     "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    files: dict[str, str] = {}
    if synthetic is not None:
        syn = run_synthetic(synthetic, work_dir / "synthetic", progress)
        results["synthetic"] = syn
        files.update(_synthetic_plots(syn, out_dir))
    if persons:
        real = real or RealQualityConfig()
        base_aux = [Corpus(p) for p in aux] if aux is not None else service_aux_corpora(real, work_dir)
        others: dict[str, Corpus] = {}
        if len(persons) > 1:
            for p in persons:
                recs = [load_source(s, work_dir / "recordings") for s in p.train]
                others[p.subject_id] = person_corpus(p, recs, work_dir / "persons" / p.subject_id / "corpus")
        results["real"] = {"config": real.to_dict(), "persons": []}
        for p in persons:
            extra = [c for sid, c in others.items() if sid != p.subject_id]
            res = run_person(p, real, work_dir, out_dir, base_aux + extra, progress)
            results["real"]["persons"].append(res)
            files.update({f"{p.subject_id}_{k}": v for k, v in res["files"].items()})
        groups = {r["name"]: {v: d["avd_l_mm"] for v, d in r["variants"].items()} for r in results["real"]["persons"]}
        files["real_avd_l"] = plots.avd_bars(groups, out_dir / "quality_real_avd_l.png",
                                             "AVD-L on validation clips per person and variant").name
    results["files"] = files
    results["seconds"] = round(time.perf_counter() - t0, 1)
    write_results(out_dir / "results.json", results)
    write_markdown(out_dir / "report.md", quality_markdown(results))
    log.info("quality benchmark written to %s in %.0f s", out_dir, results["seconds"])
    return results


def _synthetic_plots(syn: dict, out_dir: Path) -> dict[str, str]:
    files = {}
    var = syn["variants"]
    subjects = syn["corpus"]["subjects"]
    groups = {s: {v: d["per_subject"].get(s, {}).get("avd_l", float("nan")) for v, d in var.items()} for s in subjects}
    groups["all"] = {v: d["avd_l_mm"] for v, d in var.items()}
    files["synthetic_avd_l"] = plots.avd_bars(groups, out_dir / "quality_synthetic_avd_l.png",
                                              "Synthetic held-out sentences: AVD-L per subject and variant").name
    first = next(iter(var.values()), None)
    if first and first.get("lip_gap_curves"):
        cid = next(iter(first["lip_gap_curves"]))
        curve = first["lip_gap_curves"][cid]
        preds = {v: d["lip_gap_curves"][cid]["pred"] for v, d in var.items() if cid in d.get("lip_gap_curves", {})}
        thr = first.get("closure_threshold", {}).get("threshold_mm")
        files["synthetic_lip_gap"] = plots.lip_gap_curves(curve["gt"], preds, [tuple(s) for s in curve["spans"]],
                                                          out_dir / "quality_synthetic_lip_gap.png",
                                                          f"Synthetic {cid}: inner-lip gap", thr).name
    for name in ("full", "naive-style-encoder"):
        d = var.get(name)
        if d and d["style_codes"]["clips"]:
            refs = {k: np.asarray(v) for k, v in d["style_codes"]["references"].items()}
            p = plots.style_pca(np.asarray(d["style_codes"]["clips"]), d["style_codes"]["labels"],
                                out_dir / f"quality_synthetic_style_pca_{name}.png",
                                f"Style codes of held-out clips ({name}); stars: subject codes", refs)
            if p:
                files[f"synthetic_style_pca_{name}"] = p.name
    return files
