"""``psfa render IN.npz [--audio A] -o OUT.mp4 [--mode ...]``: render an animation to MP4 with sound.

``--mode arkit --arkit-face DIR``: solve the animation's ARKit-52 weights and render them driving an ARKit-rigged
face (OBJ blendshapes the user provides) beside the psfa mesh; the figures go to ``OUT.arkit.json``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("render", help="render an animation (NPZ or recording folder) to an H.264/AAC MP4")
    p.add_argument("input", type=Path, help="animation NPZ (or a `psfa track` recording folder)")
    p.add_argument("-o", "--out", type=Path, required=True, help="MP4 file to write")
    p.add_argument("--audio", type=Path, default=None,
                   help="audio or video file for the sound track (default: the audio stored in the input)")
    p.add_argument("--mode", choices=("shaded", "wireframe", "side_by_side", "arkit"), default="shaded",
                   help="arkit: the psfa mesh beside an ARKit face driven by the solved weights")
    p.add_argument("--arkit-face", type=Path, default=None,
                   help="arkit: folder or zip of ARKit blendshape OBJs (Neutral.obj, jawOpen.obj, ...); "
                        "default $PSFA_ARKIT_FACE")
    p.add_argument("--ground-truth", type=Path, default=None, help="animation to compare with (side_by_side)")
    p.add_argument("--size", type=int, default=512, help="panel width and height in pixels (default 512)")
    p.add_argument("--error-max", type=float, default=None, help="top of the heatmap scale in mm")
    p.add_argument("--no-audio", action="store_true", help="write a silent video")
    p.add_argument("--antialias", choices=("edges", "msaa", "none"), default="edges",
                   help="edges: smooth the outline (default, fast); msaa: 4x multisampling (about 3x slower)")
    p.add_argument("--backend", choices=("auto", "egl", "software"), default="auto",
                   help="auto: EGL, else the slow numpy rasteriser (default)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from tqdm import tqdm

    from psfa.commands._inputs import load_animation
    from psfa.errors import UserError
    from psfa.render.video import VideoConfig, render_mp4

    anim = load_animation(args.input)
    if args.no_audio:
        anim = anim.with_audio(None, anim.sample_rate)
    elif args.audio is not None:
        from psfa.audio.decode import SAMPLE_RATE, load_audio

        anim = anim.with_audio(load_audio(args.audio), SAMPLE_RATE)
    if args.mode == "arkit":
        return _run_arkit(args, anim)
    gt = load_animation(args.ground_truth) if args.ground_truth is not None else None
    if args.mode == "side_by_side" and gt is None:
        raise UserError("--mode side_by_side needs --ground-truth GT.npz")
    from psfa.render.scene import RenderConfig

    config = replace(VideoConfig(), error_max_mm=args.error_max, backend=args.backend,
                     render=RenderConfig(antialias=args.antialias))
    bar = tqdm(total=anim.num_frames, desc="render", unit="frame", file=sys.stderr, disable=not sys.stderr.isatty())

    def progress(stage: str, fraction: float) -> None:
        bar.update(max(0, round(fraction * anim.num_frames) - bar.n))

    try:
        out = render_mp4(anim, args.out, mode=args.mode, size=args.size, progress=progress, ground_truth=gt,
                         config=config)
    finally:
        bar.close()
    sys.stdout.write(f"{out}: {anim.num_frames} frames ({anim.seconds:.2f} s, {args.mode}), "
                     f"{out.stat().st_size / 1e6:.2f} MB\n")
    return 0


def _run_arkit(args: argparse.Namespace, anim) -> int:
    import json
    import os
    from dataclasses import replace

    from psfa.errors import UserError
    from psfa.export.arkit.reference import load_reference_face
    from psfa.render.arkit import render_arkit_mp4
    from psfa.render.scene import RenderConfig
    from psfa.render.video import VideoConfig

    face_path = args.arkit_face or (Path(os.environ["PSFA_ARKIT_FACE"]) if os.environ.get("PSFA_ARKIT_FACE") else None)
    if face_path is None:
        raise UserError("--mode arkit needs --arkit-face DIR (a folder or zip of ARKit blendshape OBJs) "
                        "or PSFA_ARKIT_FACE")
    face = load_reference_face(face_path)
    config = replace(VideoConfig(), backend=args.backend, render=RenderConfig(antialias=args.antialias))
    figures = render_arkit_mp4(anim, face, args.out, size=args.size, config=config)
    report = args.out.with_suffix(".arkit.json")
    report.write_text(json.dumps(figures, indent=2))
    sys.stdout.write(f"{args.out}: {anim.num_frames} frames (arkit), lip-gap correlation "
                     f"{figures['lip_gap_correlation']}, residual lips {figures['residual_lips_mm_mean']} mm; "
                     f"figures in {report}\n")
    return 0
