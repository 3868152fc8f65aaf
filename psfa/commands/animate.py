"""``psfa animate AUDIO --model CKPT --style STYLE -o out.npz``: speech -> animation NPZ."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from psfa.errors import UserError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("animate", help="animate speech audio in a style (NPZ animation)")
    p.add_argument("audio", type=Path, help="audio (or video) file with speech")
    p.add_argument("--model", type=Path, default=None, help="checkpoint folder (default the shipped base model)")
    p.add_argument("--style", default=None,
                   help="style JSON (`psfa style` / enroll), or subject:ID for a training subject of the model")
    p.add_argument("--mix", default=None, metavar="STYLE2:ALPHA", help="blend with a second style JSON")
    p.add_argument("--chunk", type=int, default=None, help="decode in causal chunks of this many frames")
    p.add_argument("--precision", choices=("auto", "fp32", "bf16"), default="auto",
                   help="audio encoder arithmetic (auto: bf16 on CPUs with AMX, else fp32)")
    p.add_argument("--transcript", default=None, metavar="TEXT|@FILE",
                   help="what is said (English text, or @file): the lips close on every /p b m/ it aligns to")
    p.add_argument("--recognise-words", action="store_true",
                   help="without --transcript: recognise the (English) words with pocketsphinx and close the lips "
                        "on their /p b m/ (slower: 0.2-0.4 s per second of speech)")
    p.add_argument("--models", choices=("all", "first"), default="all",
                   help="a two-model style (a `fast` enrollment): `all` animates with the mean of both (the default), "
                        "`first` with its first model alone (faster: the companion's phone recogniser is skipped)")
    p.add_argument("-o", "--out", type=Path, required=True, help="animation .npz to write")
    p.set_defaults(func=run)


def resolve_style(spec: str | None, checkpoint: Path) -> list[float] | None:
    from psfa.pipeline import read_style
    from psfa.training.checkpoint import read_meta

    meta = read_meta(checkpoint)
    if spec is None:
        if meta.get("style_code"):
            return list(meta["style_code"])
        styles = meta.get("styles") or {}
        if not styles:
            return None
        spec = f"subject:{sorted(styles)[0]}"
    if spec.startswith("subject:"):
        styles = meta.get("styles") or {}
        name = spec.split(":", 1)[1]
        if name not in styles:
            raise UserError(f"no subject {name!r} in {checkpoint}; known: {', '.join(sorted(styles)) or 'none'}")
        return list(styles[name])
    return read_style(spec)


def read_transcript(spec: str | None) -> str | None:
    """``--transcript``: the text itself, or ``@path`` for a UTF-8 text file."""
    if spec is None or not spec.startswith("@"):
        return spec
    try:
        return Path(spec[1:]).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"--transcript {spec}: cannot read it ({exc})") from exc


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from psfa.audio.decode import load_audio
    from psfa.inference.style import interpolate_styles
    from psfa.pipeline import animate, default_base_model, read_style
    from psfa.progress import progress_bar

    model = args.model or default_base_model()
    style = resolve_style(args.style, model)
    if args.mix:
        other, _, alpha = args.mix.rpartition(":")
        try:
            style = interpolate_styles(np.asarray(style), np.asarray(read_style(other)), float(alpha)).tolist()
        except ValueError as exc:
            raise UserError(f"--mix {args.mix!r}: {exc}") from exc
    transcript = read_transcript(args.transcript)
    audio = load_audio(args.audio)
    with progress_bar("animate") as progress:
        anim = animate(audio, model, style, progress=progress, transcript=transcript, chunk=args.chunk,
                       precision=args.precision, recognise=args.recognise_words, models=args.models)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    anim.save_npz(args.out)
    sys.stdout.write(json.dumps({"animation": str(args.out), "frames": int(anim.displacements.shape[0]),
                                 "seconds": round(anim.displacements.shape[0] / anim.fps, 2), **anim.info}) + "\n")
    return 0
