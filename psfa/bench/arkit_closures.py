"""ARKit weights of animate-job output on /p b m/: audio only against audio + words (issue 17 beside issue 13).

``python -m psfa.bench.arkit_closures WORK OUT``: WORK is the work folder of an enroll-protocol run
(``psfa bench quality --enroll --work WORK``), whose enrolled models animate each English protocol
person's validation clip twice, from its audio alone and with its words (the lips closed on the aligned
/p b m/, :func:`psfa.pipeline.close_bilabials`); the tracked validation mesh is solved too. For each,
the issue's rise test (``mouthClose + mouthPress`` on /p b m/, :func:`psfa.bench.arkit.bilabial_rise`),
its chance level at random places, and the mean ``jawOpen`` / ``mouthClose`` / ``mouthPress`` on the
/p b m/ frames and elsewhere. Writes ``OUT/arkit_closures.json``.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import numpy as np

from psfa.audio.alignment import align_phones, bilabial_segments
from psfa.audio.features import get_featurizer
from psfa.bench.arkit import bilabial_rise, control_spans
from psfa.bench.enroll_protocol import load_protocol
from psfa.bench.machine import describe
from psfa.bench.real import load_source
from psfa.bench.report import write_results
from psfa.bench.tracking import shared_data_dir
from psfa.export.animation import Animation
from psfa.export.arkit import solve_animation
from psfa.export.arkit.names import INDEX
from psfa.pipeline import animate_loaded
from psfa.training.checkpoint import load_checkpoint

log = logging.getLogger(__name__)


def weight_figures(weights: np.ndarray, spans: list[tuple[int, int]]) -> dict:
    """``weights (T, 52)`` on the ``spans`` frames: the rise test, its chance level, and mean weights."""
    inside = np.zeros(len(weights), bool)
    for a, b in spans:
        inside[a:b] = True
    press = 0.5 * (weights[:, INDEX["mouthPressLeft"]] + weights[:, INDEX["mouthPressRight"]])
    means = {}
    for name, x in (("jawOpen", weights[:, INDEX["jawOpen"]]), ("mouthClose", weights[:, INDEX["mouthClose"]]),
                    ("mouthPress", press)):
        means[name] = {"pbm": round(float(x[inside].mean()), 4), "elsewhere": round(float(x[~inside].mean()), 4)}
    return {"rise_rate": bilabial_rise(weights, spans)["rise_rate"],
            "chance": bilabial_rise(weights, control_spans(len(weights), spans))["rise_rate"], "mean": means}


def run(work: Path, out_dir: Path, data: Path, base: str = "shipped") -> dict:
    persons, _ = load_protocol(data)
    results: dict = {"machine": describe(), "work": str(work), "persons": {}}
    for person in persons:
        model = work / base / person.subject_id / "model"
        if person.language != "en" or not (model / "style.json").is_file():
            continue
        ck = load_checkpoint(model)
        feat = get_featurizer(ck.featurizer)
        style = np.asarray(json.loads((model / "style.json").read_text())["style_code"], np.float32)
        for src in person.val:
            rec = load_source(src, work / "recordings")
            if not rec.transcript:
                continue
            spans = [p.frames(rec.fps, rec.num_frames) for p in bilabial_segments(align_phones(rec.audio, rec.transcript))]
            if not spans:
                continue
            tracked = Animation(displacements=rec.displacements, identity=rec.identity,
                                triangles=ck.topology.triangles, fps=rec.fps, topology=rec.topology)
            row: dict = {"segments": len(spans)}
            for name, anim in (("tracked", tracked), ("audio only", animate_loaded(rec.audio, ck, feat, style)),
                               ("with words", animate_loaded(rec.audio, ck, feat, style, transcript=rec.transcript))):
                row[name] = weight_figures(solve_animation(anim).weights, spans)
            results["persons"][person.name] = row
            log.info("%s: %s", person.name, row)
    write_results(Path(out_dir) / "arkit_closures.json", results)
    return results


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("work", type=Path, help="an enroll-protocol work folder (psfa bench quality --enroll --work)")
    ap.add_argument("out", type=Path)
    ap.add_argument("--data", type=Path, default=None, help="the shared data folder (default ../shared/data)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    data = args.data or shared_data_dir()
    if data is None:
        raise SystemExit("psfa.bench.arkit_closures: the shared data folder was not found (--data)")
    run(args.work, args.out, data)


if __name__ == "__main__":
    main()
