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
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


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


def run_quality(args: argparse.Namespace) -> int:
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
    from psfa.bench.method import run_swap as run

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
    state = {"stage": None}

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
