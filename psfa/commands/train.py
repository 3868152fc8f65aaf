"""``psfa train --preset P --corpus DIR [--subject REC] -o CKPT``: train or fine-tune the method.

The base model shipped in ``psfa/assets/base`` is built with the commands in its ``meta.json``
(``build_command``) and docs/method.md ("The base model").
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from psfa.errors import UserError


def register(sub: argparse._SubParsersAction) -> None:
    from psfa.training.presets import preset_names

    p = sub.add_parser("train", help="train (or fine-tune) the audio-to-motion model on corpora")
    p.add_argument("--preset", default="fast", help=f"one of {', '.join(preset_names())} (default fast)")
    p.add_argument("--corpus", type=Path, action="append", default=[], metavar="DIR",
                   help="corpus folder (repeatable)")
    p.add_argument("--subject", type=Path, action="append", default=[], metavar="REC",
                   help="a recording folder of the subject (from `psfa track`), added as its own corpus")
    p.add_argument("--subject-id", default="subject", help="subject id for --subject clips")
    p.add_argument("--init", type=Path, default=None,
                   help="checkpoint to fine-tune (presets that fine-tune default to the shipped base model)")
    p.add_argument("--repeat", type=int, action="append", default=[], metavar="N",
                   help="visit the windows of the i-th corpus N times per epoch (repeatable; order: --subject "
                        "corpora first, then --corpus)")
    p.add_argument("--epochs", type=int, default=None, help="override the preset's epochs")
    p.add_argument("--max-steps", type=int, default=None, help="override the preset's step cap")
    p.add_argument("--max-seconds", type=float, default=None, help="override the preset's time cap")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--lip-weight", type=float, default=None, metavar="W",
                   help="override the preset's lip-loss weight (paper 1; the enroll preset uses 25)")
    p.add_argument("--closure-weight", type=float, default=None, metavar="W",
                   help="override the preset's closure-loss weight (paper 0; the enroll preset uses 5)")
    p.add_argument("--featurizer", default=None,
                   help="audio features, e.g. logmel+phones (default the preset's; fine-tuning keeps the init's)")
    p.add_argument("--audio-window", type=int, default=None, metavar="W",
                   help="feature frames per audio window (at 50 Hz; the preset's 16 = +-160 ms); from scratch only")
    p.add_argument("--device", default="auto", help="auto, cpu, cuda, cuda:N")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (1 is fastest on a busy machine)")
    p.add_argument("--resume", action="store_true", help="continue the run saved in -o")
    p.add_argument("-o", "--out", type=Path, required=True, help="checkpoint folder to write")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from psfa.data.corpus import Corpus, CorpusError
    from psfa.pipeline import default_base_model
    from psfa.training.loop import train
    from psfa.training.presets import get_preset, with_loss_weights

    if args.featurizer:
        from psfa.audio.features import get_featurizer

        get_featurizer(args.featurizer)  # an unknown name fails here, before any corpus is read
    overrides = {k: v for k, v in {"epochs": args.epochs, "max_steps": args.max_steps,
                                   "max_seconds": args.max_seconds, "seed": args.seed,
                                   "featurizer": args.featurizer}.items() if v is not None}
    if args.repeat:
        if len(args.repeat) > len(args.corpus) + len(args.subject) or min(args.repeat) < 1:
            raise UserError("--repeat takes one count of 1 or more per corpus (--subject ones first, then --corpus)")
        overrides["corpus_repeats"] = tuple(args.repeat)
    if any(w is not None and w < 0 for w in (args.lip_weight, args.closure_weight)):
        raise UserError("--lip-weight and --closure-weight take a weight of 0 or more")
    config = get_preset(args.preset, **overrides)
    if args.audio_window is not None:
        if args.audio_window < 2 or args.audio_window % 2:
            raise UserError("--audio-window takes an even number of feature frames, 2 or more")
        if args.init is not None or config.init == "base":
            raise UserError("--audio-window is for training from scratch; a fine-tune keeps its base's window")
        config = replace(config, model=replace(config.model, audio=replace(config.model.audio, window=args.audio_window)))
    motion = with_loss_weights(config.motion, args.lip_weight, args.closure_weight)
    config = replace(config, motion=motion) if motion is not None else config
    corpora = []
    try:
        corpora = [Corpus(c) for c in args.corpus]
    except CorpusError as exc:
        raise UserError(str(exc)) from exc
    identity = None
    for k, rec_dir in enumerate(args.subject):
        from psfa.tracking.recording import Recording, RecordingError

        try:
            rec = Recording.load(rec_dir)
        except RecordingError as exc:
            raise UserError(str(exc)) from exc
        root = args.out.parent / f".{args.out.name}-subject{k}"
        corpus = Corpus.create(root, rec.topology)
        for clip in rec.to_clips(args.subject_id):
            corpus.add(clip)
        corpora.insert(k, corpus)  # subject corpora first, as in the enroll job (presets oversample corpus 0)
        identity = rec.identity
    if not corpora:
        raise UserError("give at least one --corpus or --subject")
    init = args.init
    if init is None and config.init == "base":
        init = default_base_model()
    subjects = [args.subject_id] if config.subject_only and args.subject else None
    bar = tqdm(total=1000, desc=f"train {config.name}", file=sys.stderr, disable=not sys.stderr.isatty())

    def progress(stage: str, fraction: float) -> None:
        bar.set_description(f"{stage} {config.name}")
        bar.update(max(0, int(1000 * fraction) - bar.n) if stage == "train" else 0)

    try:
        result = train(config, corpora, args.out, init=init, subjects=subjects, progress=progress,
                       resume=args.resume, device=args.device, identity=identity, threads=args.threads)
    finally:
        bar.close()
    sys.stdout.write(json.dumps({"checkpoint": str(result.checkpoint_dir), "steps": result.steps,
                                 "seconds": round(result.seconds, 1),
                                 "windows_per_second": round(result.windows_per_second, 2),
                                 "metrics": result.metrics}, indent=1) + "\n")
    return 0
