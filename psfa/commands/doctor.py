"""``psfa doctor``: check every piece the service needs and say how to install what is missing."""

from __future__ import annotations

import argparse
import sys

from psfa.doctor import format_table, run_checks
from psfa.settings import get_settings


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("doctor", help="check the installation (torch, mediapipe, EGL, ffmpeg, espeak-ng, broker, database)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    results = run_checks(get_settings())
    sys.stdout.write(format_table(results) + "\n")
    return 0 if all(r.ok or not r.required for r in results) else 1
