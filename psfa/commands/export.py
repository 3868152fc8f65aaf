"""``psfa export IN.npz --format glb|obj|ply|npz|arkit -o OUT``: convert an animation to a mesh format, or to
ARKit-52 blendshape weights (``arkit``: ``OUT.json``, a Live Link Face ``OUT.csv`` and ``OUT.glb``)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="export an animation as GLB (morph targets), OBJ/PLY sequence zip, NPZ, or "
                                      "ARKit-52 weights (JSON + Live Link Face CSV + GLB)")
    p.add_argument("input", type=Path, help="animation NPZ (or a `psfa track` recording folder)")
    p.add_argument("-o", "--out", type=Path, required=True,
                   help="file to write (.glb, .zip, .npz; arkit: .json, with .csv and .glb beside it)")
    p.add_argument("--format", choices=("glb", "obj", "ply", "npz", "arkit"), default=None,
                   help="output format (default: from the suffix of --out; .zip and arkit need --format)")
    p.add_argument("--targets", type=int, default=50, help="GLB morph targets (PCA components, default 50)")
    p.add_argument("--audio", type=Path, default=None, help="audio file to store instead of the input's")
    p.add_argument("--no-audio", action="store_true", help="GLB: do not write the WAV file alongside")
    p.add_argument("--arkit-files", default="json,csv,glb",
                   help="arkit: comma-separated files to write among json, csv, glb (default: all)")
    p.add_argument("--arkit-smoothing", type=float, default=None,
                   help="arkit: temporal smoothness of the weights (solver lambda_t; 0: frames independent)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from psfa.commands._inputs import load_animation
    from psfa.errors import UserError
    from psfa.export import write
    from psfa.export.gltf import GlbConfig

    fmt = args.format or {".glb": "glb", ".npz": "npz"}.get(args.out.suffix.lower())
    if fmt is None:
        raise UserError(f"cannot tell the format from {args.out.name!r}; pass --format glb|obj|ply|npz|arkit")
    anim = load_animation(args.input)
    if args.audio is not None:
        from psfa.audio.decode import SAMPLE_RATE, load_audio

        anim = anim.with_audio(load_audio(args.audio), SAMPLE_RATE)
    options = {}
    if fmt == "glb":
        try:
            options["config"] = GlbConfig(num_targets=args.targets, audio=not args.no_audio)
        except ValueError as exc:
            raise UserError(str(exc)) from exc
    elif fmt == "arkit":
        options["config"] = _arkit_config(args)
    paths = write(anim, fmt, args.out, **options)
    for p in paths:
        sys.stdout.write(f"{p}: {p.stat().st_size / 1e6:.2f} MB\n")
    return 0


def _arkit_config(args: argparse.Namespace):
    from dataclasses import replace

    from psfa.errors import UserError
    from psfa.export.arkit import ArkitConfig, SolverConfig

    files = tuple(f for part in args.arkit_files.split(",") if (f := part.strip()))
    try:
        solver = SolverConfig() if args.arkit_smoothing is None else replace(SolverConfig(),
                                                                               temporal=args.arkit_smoothing)
        return ArkitConfig(solver=solver, files=files, audio=not args.no_audio)
    except ValueError as exc:
        raise UserError(str(exc)) from exc
