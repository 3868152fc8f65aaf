"""``psfa stream AUDIO --url URL --key KEY --subject ID [--realtime]``: the reference client of
``WS /v1/stream``; prints the frames received and their latency."""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("stream", help="stream an audio file through a server's WS /v1/stream and print latency")
    p.add_argument("audio", type=Path, help="audio (or video) file with speech")
    p.add_argument("--url", default="http://127.0.0.1:8000", help="the service (http://host:port)")
    p.add_argument("--key", required=True, help="an API key psfa_... with the write scope")
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--subject", help="subject id (its current style)")
    who.add_argument("--style-version", help="style version id")
    p.add_argument("--realtime", action="store_true", help="send at the audio's own pace (as a microphone)")
    p.add_argument("--chunk-ms", type=float, default=20.0, help="audio per message (default 20 ms)")
    p.add_argument("--dtype", choices=("float16", "float32"), default="float16")
    p.add_argument("--output", choices=("vertices", "arkit"), default="vertices",
                   help="per frame: vertex displacements (default) or the 52 ARKit weights")
    p.add_argument("-o", "--out", type=Path, default=None,
                   help="write the frames as .npy: (T, N, 3) mm, or (T, 52) weights with --output arkit")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from psfa.audio.decode import load_audio
    from psfa.streaming.client import StreamRefused, stream_audio

    audio = load_audio(args.audio)
    try:
        res = asyncio.run(stream_audio(args.url, args.key, audio, args.subject, args.style_version,
                                       realtime=args.realtime, chunk_ms=args.chunk_ms, dtype=args.dtype,
                                       output=args.output))
    except StreamRefused as e:
        sys.stderr.write(f"psfa stream: refused: {e}\n")
        return 2
    except OSError as e:
        sys.stderr.write(f"psfa stream: cannot connect to {args.url}: {e}\n")
        return 2
    if args.out:
        np.save(args.out, res.frames)
    report = {"frames": int(len(res.frames)), "output": args.output, "audio_seconds": round(audio.size / 16000.0, 3),
              "wall_seconds": round(res.wall_s, 3), "realtime": bool(args.realtime),
              "latency_ms": {"p50": round(res.percentile(50), 1), "p99": round(res.percentile(99), 1)},
              "lookahead_ms": res.start.get("lookahead_ms"), "late_frames": res.late_frames,
              "server": res.end.get("summary", {})}
    if args.json:
        sys.stdout.write(json.dumps(report) + "\n")
    else:
        sys.stdout.write(f"{report['frames']} frames for {report['audio_seconds']} s of audio in "
                         f"{report['wall_seconds']} s ({'real time' if args.realtime else 'as fast as allowed'})\n"
                         f"latency from the audio's send to its frames: p50 {report['latency_ms']['p50']} ms, "
                         f"p99 {report['latency_ms']['p99']} ms (plus {report['lookahead_ms']} ms of "
                         f"algorithmic look-ahead)\nserver: {report['server']}\n")
    return 0
