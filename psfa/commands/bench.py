"""``psfa bench quality``, ``speed`` and ``swap``: measured figures into results.json + report.md + PNGs."""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path

from psfa.errors import UserError

log = logging.getLogger(__name__)

DEFAULT_OUT = Path("docs/benchmarks")


def _size(args: argparse.Namespace) -> str:
    return "tiny" if args.tiny else "quick" if args.quick else "default"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="quality and speed benchmarks (reports into docs/benchmarks/)")
    bsub = p.add_subparsers(dest="bench_command", metavar="SUITE")

    q = bsub.add_parser("quality", help="AVD-L/AVD-F, style swap/mixing/identification, bilabial closure")
    q.add_argument("--quick", action="store_true", help="CI size (under 5 minutes)")
    q.add_argument("--tiny", action="store_true", help=argparse.SUPPRESS)
    q.add_argument("--out", type=Path, default=None, help="output folder (default docs/benchmarks/quality)")
    q.add_argument("--work", type=Path, default=None, help="scratch folder for corpora, recordings and models")
    q.add_argument("--person", help="name of the person whose clips are given with --train / --val")
    q.add_argument("--train", nargs="+", default=[], metavar="VIDEO[@A-B]",
                   help="training videos of --person (optionally a time range in seconds)")
    q.add_argument("--val", nargs="+", default=[], metavar="VIDEO[@A-B]", help="validation videos of --person")
    q.add_argument("--variants", default=None,
                   help="comma-separated: full,baseline,naive-style-encoder,style-embedding,no-swap,no-pq,"
                        "no-cycle,no-two-pass; on real clips also service (what enroll does: fine-tune the base model)")
    q.add_argument("--aux", nargs="+", type=Path, default=None, metavar="DIR",
                   help="auxiliary corpora (default: what the service uses, the synthetic corpus + PSFA_AUX_CORPORA)")
    q.add_argument("--data", type=Path, default=None,
                   help="shared test data folder with videos/ (default ../shared/data when present)")
    q.add_argument("--no-real", action="store_true", help="skip the shared-data persons")
    q.add_argument("--no-synthetic", action="store_true", help="skip the synthetic corpus protocol")
    q.add_argument("--preset", default=None, help="network preset every variant is built from (default: base)")
    q.add_argument("--steps", type=int, default=None, help="training steps per variant (overrides the size)")
    q.add_argument("--max-seconds", type=float, default=None, help="training time cap per variant")
    q.add_argument("--featurizer", default=None,
                   help="audio features of every variant (default the preset's: logmel), e.g. logmel+phones")
    q.add_argument("--enroll", action="store_true",
                   help="the enroll-job protocol instead: enroll each protocol person on each --base, animate "
                        "another clip, compare with tracking and a static face (psfa/bench/data/enroll_protocol.json)")
    q.add_argument("--base", action="append", default=[], metavar="NAME=DIR",
                   help="with --enroll: a base model to enroll on (repeatable; default the shipped one)")
    q.add_argument("--ensemble", action="append", default=[], metavar="NAME=A+B",
                   help="with --enroll: also score the mean of the displacements of the models enrolled on bases "
                        "A and B (names of --base; repeatable)")
    q.add_argument("--persons", default=None, help="with --enroll: comma-separated protocol person names")
    q.add_argument("--protocol", type=Path, default=None, metavar="FILE",
                   help="with --enroll: another protocol file (default psfa/bench/data/enroll_protocol.json; "
                        "enroll_length.json: one person enrolled on more and more of a video)")
    q.add_argument("--threads", type=int, default=None, help="with --enroll: torch threads while fine-tuning")
    q.add_argument("--merge", nargs="+", type=Path, default=[], metavar="DIR",
                   help="with --enroll: combine the results.json of runs on other bases (same persons) into --out")
    q.add_argument("--keep-base", action="append", default=[], metavar="NAME",
                   help="with --merge: keep only this base (as the merged report names it; repeatable), e.g. "
                        "the reference base of a committed run")
    q.add_argument("--reuse-enrolled", action="store_true",
                   help="with --enroll: rescore the models an earlier run enrolled in --work (no training)")
    q.add_argument("--subject-repeat", type=int, default=None, metavar="N",
                   help="with --enroll: visit the subject's windows N times per epoch (schedule study)")
    q.add_argument("--freeze", default=None, metavar="PREFIXES",
                   help="with --enroll: comma-separated parameter-name prefixes kept at the base model's values "
                        "while fine-tuning, e.g. audio_encoder (schedule study)")
    q.add_argument("--lr", type=float, default=None, help="with --enroll: fine-tuning learning rate (schedule study)")
    q.add_argument("--seed", type=int, default=None,
                   help="with --enroll: the fine-tune's seed (batch order, dropout; default the preset's 0)")
    q.add_argument("--soup", type=int, default=None, metavar="N",
                   help="with --enroll: fine-tune N copies (seeds seed..seed+N-1) and keep their mean weights")
    q.add_argument("--no-companion", action="store_true",
                   help="with --enroll: fine-tune the base alone, without the companion base the fast preset "
                        "fine-tunes beside it (psfa.inference.companion; the service's enrollments have one)")
    q.add_argument("--grad-clip", type=float, default=None, metavar="NORM",
                   help="with --enroll: clip the fine-tune's gradient norm to NORM (schedule study)")
    q.add_argument("--dropout", type=float, default=None, metavar="P",
                   help="with --enroll: the fine-tune's drop probability on every dropout (the base network's: 0.1)")
    q.add_argument("--anneal-to", type=float, default=None, metavar="F",
                   help="with --enroll: lr multiplier reached at the last planned step, linearly (schedule study)")
    q.add_argument("--closure", type=float, default=None, metavar="W",
                   help="with --enroll: weight of the bilabial closure term while fine-tuning (loss study)")
    q.add_argument("--lip-weight", type=float, default=None, metavar="W",
                   help="with --enroll: weight of the paper's lip term while fine-tuning (loss study)")
    q.add_argument("--pose-anchor", type=float, default=None, metavar="SHARE",
                   help="with --enroll: share of the fine-tune's mean-pose shift taken back (0 = none; the "
                        "fast preset's default 0.5)")
    q.add_argument("--weight-share", type=float, default=None, metavar="SHARE",
                   help="with --enroll: share of the fine-tune's weight change kept (1 = all, the fast preset's "
                        "default; 0.5 = halfway back to the base model: a WiSE-FT blend)")
    q.add_argument("--augment", action="store_true",
                   help="with --enroll: augment the fine-tune's audio as the base preset does (noise, reverb, band "
                        "limits, codec, gain; schedule study)")
    q.add_argument("--transcript-closures", action="store_true",
                   help="with --enroll: animate the validation clips with their transcript (lips closed on the "
                        "aligned /p b m/), as a caller who sends the transcript gets")
    q.set_defaults(func=run_quality)

    s = bsub.add_parser("speed", help="tracking, training, inference RTF, FLOPs vs peak, render, API latency")
    s.add_argument("--quick", action="store_true", help="CI size (under 5 minutes)")
    s.add_argument("--tiny", action="store_true", help=argparse.SUPPRESS)
    s.add_argument("--out", type=Path, default=None, help="output folder (default docs/benchmarks/speed)")
    s.add_argument("--topics", default=None, help="comma-separated per-topic suites to run (default all)")
    s.add_argument("--deadline", type=float, default=None,
                   help="start no further per-topic suite after this many seconds (0: none; --quick: 150)")
    s.set_defaults(func=run_speed)
    w = bsub.add_parser("swap", help="style-swap error vs exact ground truth: full vs ablations, several seeds")
    w.add_argument("--seeds", default="0,1,2", help="comma-separated training seeds (default 0,1,2)")
    w.add_argument("--steps", type=int, default=1200, help="training steps per variant and seed")
    w.add_argument("--preset", default="tiny", help="network preset (default tiny: 2-core CPU budget)")
    w.add_argument("--variants", default="full,naive-style-encoder,no-two-pass")
    w.add_argument("--out", type=Path, default=None, help="output folder (default docs/benchmarks/swap)")
    w.add_argument("--work", type=Path, default=None, help="scratch folder")
    w.set_defaults(func=run_swap)
    f = bsub.add_parser("features", help="feature probe: lip motion of unseen persons from each featurizer (ridge)")
    f.add_argument("corpora", nargs="+", type=Path, help="corpus folders of real clips (e.g. from psfa corpus aux)")
    f.add_argument("--featurizers", default="logmel,logmelcmn,speechemb")
    f.add_argument("--folds", type=int, default=4)
    f.add_argument("--ridge", type=float, default=10.0, help="ridge strength (default 10)")
    f.add_argument("--pca", type=int, default=0, metavar="K",
                   help="read out each featurizer through K principal components per frame (default 0: all)")
    f.add_argument("--train-only", nargs="+", type=Path, default=[], metavar="DIR",
                   help="corpora added to every training fold, never tested (e.g. the synthetic corpus)")
    f.add_argument("--out", type=Path, default=None, help="output folder (default docs/benchmarks/features)")
    f.set_defaults(func=run_features)
    k = bsub.add_parser("soak", help="the real service (make up) under mixed traffic: errors, p50/p99, memory, "
                                     "lost or duplicated jobs (service/soak.py)")
    k.add_argument("--minutes", type=float, default=10.0, help="traffic duration (default 10)")
    k.add_argument("--clients", type=int, default=4, help="closed-loop client threads (post, poll, download)")
    k.add_argument("--readers", type=int, default=1, help="threads reading old jobs and job lists meanwhile")
    k.add_argument("--out", type=Path, default=DEFAULT_OUT / "soak", help="output folder (default docs/benchmarks/soak)")
    k.set_defaults(func=run_soak)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def run_soak(args: argparse.Namespace) -> int:
    """The soak lives with the service (a ``psfa.bench`` entry point: psfa imports nothing from service/)."""
    import importlib

    from psfa.bench.speed import topic_module_name

    name = topic_module_name("soak")
    try:
        module = importlib.import_module(name)
    except ImportError as exc:
        raise UserError(f"the soak needs the service package ({name}: {exc}); install it: pip install -e .") from exc
    return module.main_from_args(args, progress=_progress_bar())


def run_features(args: argparse.Namespace) -> int:
    from psfa.audio.features import get_featurizer
    from psfa.bench.machine import describe, markdown_header
    from psfa.bench.probe import ProbeConfig, run_probe
    from psfa.bench.report import table, write_markdown, write_results
    from psfa.data.corpus import Corpus, CorpusError

    names = tuple(n for n in args.featurizers.split(",") if n)
    for n in names:
        get_featurizer(n)
    try:
        corpora = [Corpus(c) for c in args.corpora]
        extra = [Corpus(c) for c in args.train_only]
    except CorpusError as exc:
        raise UserError(str(exc)) from exc
    if args.folds < 2:
        raise UserError("--folds must be at least 2")
    if args.pca < 0 or args.ridge <= 0:
        raise UserError("--pca must be 0 or more and --ridge above 0")
    results = run_probe(corpora, ProbeConfig(featurizers=names, folds=args.folds, ridge=args.ridge, pca=args.pca), extra)
    out = args.out or DEFAULT_OUT / "features"
    out.mkdir(parents=True, exist_ok=True)
    results["machine"] = describe()
    write_results(out / "results.json", results)
    text = table(["featurizer", "gap corr (median clip)", "gap corr at 10 dB SNR", "amplitude ratio", "lip R^2", "s"],
                 [[n, r["gap_corr"], r["gap_corr_noisy"], r["amp_ratio"], r["lip_r2"], r["seconds"]]
                  for n, r in results["featurizers"].items()])
    corp = ", ".join(f"`{Path(c['path']).name}` ({c['role']}, {c['subjects']} persons, {c['minutes']} min)"
                     for c in results["corpora"])
    write_markdown(out / "report.md", f"# Feature probe\n\n{markdown_header(results['machine'])}\n\nCorpora: {corp}; "
                   f"{args.folds} leave-persons-out folds, ridge regression (strength {args.ridge:g}) on the 16-frame "
                   f"window{f', each frame through {args.pca} principal components' if args.pca else ''} "
                   f"(psfa/bench/probe.py).\n\n{text}\n")
    sys.stdout.write(text + "\n")
    return 0


def _default_data(args) -> Path | None:
    if args.data is not None:
        return args.data
    for cand in (Path("../shared/data"), Path(__file__).resolve().parents[3] / "shared" / "data"):
        if (cand / "videos").is_dir():
            return cand
    return None


def _default_work(size: str) -> Path:
    """Scratch space outside the repository: ``PSFA_BENCH_WORK`` or ``<data_dir>/bench/<size>``."""
    from psfa.settings import get_settings

    env = os.environ.get("PSFA_BENCH_WORK")
    return Path(env) if env else get_settings().data_dir / "bench" / size


def _motion_override(args: argparse.Namespace):
    """The enroll preset's motion-loss weights with --closure / --lip-weight applied (None: unchanged)."""
    from psfa.training.presets import get_preset, with_loss_weights

    return with_loss_weights(get_preset("fast").motion, args.lip_weight, args.closure)


def _ensembles(specs: list[str]) -> tuple[tuple[str, tuple[str, ...]], ...]:
    """``--ensemble NAME=A+B`` values as (name, members)."""
    out = []
    for spec in specs:
        name, _, members = spec.partition("=")
        parts = tuple(m.strip() for m in members.split("+") if m.strip())
        if not name or len(parts) < 2:
            raise UserError(f"--ensemble wants NAME=A+B with two or more base names, got {spec!r}")
        out.append((name, parts))
    return tuple(out)


def _conditions_audio(data: Path) -> str | None:
    """The shared audio folder when it holds the noise set and the language clips (scored beside the
    protocol: psfa.bench.speech_conditions), else None."""
    from psfa.bench.speech_conditions import missing

    folder = Path(data) / "audio"
    return str(folder) if folder.is_dir() and not missing(folder) else None


def run_enroll_quality(args: argparse.Namespace) -> int:
    import time

    from psfa.audio.augment import AugmentConfig
    from psfa.bench.enroll_protocol import PROTOCOL, EnrollProtocolConfig, load_protocol, run_enroll_protocol
    from psfa.bench.enroll_report import enroll_markdown
    from psfa.bench.machine import describe
    from psfa.bench.report import write_markdown, write_results
    from psfa.pipeline import default_base_model

    out = args.out or DEFAULT_OUT / "quality-enroll"
    if args.merge:
        import json

        from psfa.bench.enroll_report import merge_results

        try:
            parts = [json.loads((Path(d) / "results.json").read_text()) for d in args.merge]
        except (OSError, ValueError) as exc:
            raise UserError(f"cannot read a results.json to merge: {exc}") from exc
        res = merge_results(parts, args.keep_base)
        res["notes"].append("merged from " + ", ".join(str(d) for d in args.merge) + " (one run each)")
        write_results(out / "results.json", res)
        write_markdown(out / "report.md", enroll_markdown(res))
        sys.stdout.write(f"wrote {out / 'results.json'} and {out / 'report.md'}\n")
        return 0
    if args.dropout is not None and not 0.0 <= args.dropout < 1.0:
        raise UserError(f"--dropout takes a probability within [0, 1), got {args.dropout}")
    if args.weight_share is not None and not 0.0 <= args.weight_share <= 1.0:
        raise UserError(f"--weight-share takes a share within 0..1, got {args.weight_share}")
    ensembles = _ensembles(args.ensemble)
    data = _default_data(args)
    if data is None:
        raise UserError("the enroll protocol needs the shared data folder (../shared/data or --data)")
    bases = {}
    for spec in args.base or [f"shipped={default_base_model()}"]:
        name, _, folder = spec.partition("=")
        if not folder or not (Path(folder) / "meta.json").is_file():
            raise UserError(f"--base wants NAME=DIR with a checkpoint folder, got {spec!r}")
        bases[name] = Path(folder)
    names = [n.strip() for n in args.persons.split(",")] if args.persons else None
    protocol = args.protocol or PROTOCOL
    if not protocol.is_file() and (PROTOCOL.parent / protocol).is_file():  # a name in psfa/bench/data
        protocol = PROTOCOL.parent / protocol
    try:
        persons, notes = load_protocol(data, names, path=protocol)
    except (OSError, ValueError, KeyError) as exc:
        raise UserError(f"cannot read the protocol {protocol}: {exc}") from exc
    if not persons:
        raise UserError("no protocol person has its videos in " + str(data))
    machine = describe()
    t0 = time.perf_counter()
    repeat = (args.subject_repeat,) if args.subject_repeat else None
    frozen = tuple(p.strip() for p in args.freeze.split(",") if p.strip()) if args.freeze else None
    overrides = tuple((k, v) for k, v in (("max_steps", args.steps), ("max_seconds", args.max_seconds),
                                          ("corpus_repeats", repeat), ("motion", _motion_override(args)),
                                          ("frozen", frozen), ("lr", args.lr), ("grad_clip", args.grad_clip),
                                          ("seed", args.seed), ("soup", args.soup), ("pose_anchor", args.pose_anchor),
                                          ("weight_share", args.weight_share),
                                          ("anneal_to", args.anneal_to), ("dropout", args.dropout),
                                          ("augment", AugmentConfig() if args.augment else None))
                      if v is not None) + ((("companion_lr", None),) if args.no_companion else ())
    if overrides:
        notes.append("enroll schedule override: " + ", ".join(f"{k}={v}" for k, v in overrides))
    res = run_enroll_protocol(bases, persons, args.work or _default_work("enroll"), out,
                              EnrollProtocolConfig(threads=args.threads, overrides=overrides,
                                                   reuse_enrolled=args.reuse_enrolled,
                                                   transcript_closures=args.transcript_closures,
                                                   ensembles=ensembles, conditions_audio=_conditions_audio(data)),
                              progress=_progress_bar())
    res.update({"machine": machine, "notes": notes, "seconds": round(time.perf_counter() - t0, 1)})
    write_results(out / "results.json", res)
    write_markdown(out / "report.md", enroll_markdown(res))
    sys.stdout.write(f"wrote {out / 'results.json'} and {out / 'report.md'}\n")
    return 0


def run_quality(args: argparse.Namespace) -> int:
    if args.enroll:
        return run_enroll_quality(args)
    from psfa.bench.config import REAL_VARIANTS, check_variants, real_config, synthetic_config, with_budget
    from psfa.bench.quality import run_quality as run
    from psfa.bench.real import Person, Source, shared_data_persons

    size = _size(args)
    out = args.out or DEFAULT_OUT / "quality"
    work = args.work or _default_work(size)
    variants = check_variants(args.variants.split(",")) if args.variants else None
    notes: list[str] = [f"size: {size}"]
    persons = []
    if args.person or args.train or args.val:
        if not (args.person and args.train and args.val):
            raise UserError("--person needs --train and --val videos")
        persons = [Person(args.person, [Source.parse(t) for t in args.train], [Source.parse(v) for v in args.val])]
        synthetic = None
    else:
        synthetic = None if args.no_synthetic else synthetic_config(size, variants)
        if not args.no_real and size != "tiny":
            data = _default_data(args)
            if data is None:
                notes.append("real clips skipped: no shared data folder (../shared/data) found")
            else:
                found, skipped = shared_data_persons(data)
                persons, notes = found, notes + skipped
                if size == "quick":
                    persons = []
                    notes.append("quick: the shared-data persons are skipped (run without --quick, or --person)")
    real = real_config(size, variants or REAL_VARIANTS) if persons else None
    if args.featurizer:
        from psfa.audio.features import get_featurizer

        get_featurizer(args.featurizer)  # an unknown name fails here, before any training
    override = {"preset": args.preset, "steps": args.steps, "seconds": args.max_seconds,
                "featurizer": args.featurizer}
    if any(v is not None for v in override.values()):
        notes.append("budget override: " + ", ".join(f"{k}={v}" for k, v in override.items() if v is not None))
    synthetic = with_budget(synthetic, **override) if synthetic is not None else None
    real = with_budget(real, **override) if real is not None else None
    bar = _progress_bar()
    run(out, work, synthetic, real, persons, args.aux, notes, progress=bar)
    sys.stderr.write("\n")
    sys.stdout.write(f"wrote {out / 'results.json'} and {out / 'report.md'}\n")
    return 0


def run_swap(args: argparse.Namespace) -> int:
    from psfa.bench.config import check_variants
    from psfa.bench.swap import run_swap as run

    try:
        seeds = tuple(int(x) for x in args.seeds.split(",") if x.strip())
    except ValueError:
        raise UserError(f"--seeds must be comma-separated integers, got {args.seeds!r}") from None
    variants = check_variants(args.variants.split(","))
    if "full" not in variants:
        raise UserError("--variants must include full (the others are compared with it)")
    out = args.out or DEFAULT_OUT / "swap"
    run(out, args.work or _default_work("swap"), seeds, args.steps, args.preset, variants)
    sys.stdout.write(f"wrote {out / 'results.json'} and {out / 'report.md'}\n")
    return 0


def run_speed(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from psfa.bench.config import speed_config
    from psfa.bench.speed import run_speed as run

    cfg = speed_config(_size(args))
    if args.topics is not None:
        cfg = replace(cfg, topics=tuple(t for t in args.topics.split(",") if t))
    if args.deadline is not None:
        cfg = replace(cfg, deadline_s=args.deadline or None)
    out = args.out or DEFAULT_OUT / "speed"
    run(out, cfg, progress=_progress_bar())
    sys.stderr.write("\n")
    sys.stdout.write(f"wrote {out / 'results.json'} and {out / 'report.md'}\n")
    return 0


def _progress_bar():
    state: dict[str, str | None] = {"stage": None}

    def report(stage: str, fraction: float) -> None:
        if not sys.stderr.isatty():
            if stage != state["stage"]:
                log.info("bench: %s", stage)
                state["stage"] = stage
            return
        width = 30
        done = int(width * max(0.0, min(1.0, fraction)))
        sys.stderr.write(f"\r{stage[:40]:40s} [{'#' * done}{'.' * (width - done)}] {100 * fraction:5.1f}%")
        sys.stderr.flush()

    return report
