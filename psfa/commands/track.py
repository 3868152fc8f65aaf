"""``psfa track VIDEO -o REC_DIR``: track a talking video into a recording folder."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("track", help="track a talking video into a recording (audio + 3D facial motion)")
    p.add_argument("video", type=Path, help="the video file (20 s to 3 min by default)")
    p.add_argument("-o", "--out", type=Path, required=True, help="recording folder to write")
    p.add_argument("--asr", action="store_true", help="transcribe the speech with pocketsphinx")
    p.add_argument("--min-seconds", type=float, default=None, help="shortest accepted video (default 20)")
    p.add_argument("--max-seconds", type=float, default=None, help="longest accepted video (default 180)")
    p.add_argument("--smoothing", default=None, help="smoothing preset (default, light, strong, lips-off, none)")
    p.add_argument("--av-offset", type=float, default=None, help="extra audio delay in seconds")
    p.add_argument("--json", action="store_true", help="print the quality report as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from psfa.progress import progress_bar
    from psfa.tracking import TrackConfig, track

    cfg = TrackConfig(asr=args.asr)
    overrides = {"min_seconds": args.min_seconds, "max_seconds": args.max_seconds,
                 "smoothing": args.smoothing, "av_offset_s": args.av_offset}
    cfg = replace(cfg, **{k: v for k, v in overrides.items() if v is not None})
    with progress_bar("track") as progress:
        rec = track(args.video, out_dir=args.out, progress=progress, config=cfg)
    q = rec.quality
    if args.json:
        sys.stdout.write(json.dumps(q, indent=1) + "\n")
    else:
        sys.stdout.write(
            f"{args.out}: {rec.num_frames} frames ({rec.seconds:.1f} s), {100 * q['tracked_fraction']:.1f}% tracked, "
            f"{q['gaps']['count']} gaps, jitter {q['jitter_stable_mm']['smoothed']:.3f} mm, "
            f"lip gap {q['lip_gap_mm']['p5']:.1f}-{q['lip_gap_mm']['p95']:.1f} mm, "
            f"face {q['face_size_px']['width']['median']:.0f} px, {q['speed_fps']:.0f} frames/s\n")
        if rec.transcript:
            sys.stdout.write(f"transcript: {rec.transcript}\n")
    return 0
