"""The ``psfa`` command line. Thin: each sub-command lives in ``psfa/commands/<name>.py``.

A command module defines ``register(subparsers)``, which adds its parser and sets ``func`` to a
callable taking the parsed namespace and returning the exit code (modules named ``_*`` are helpers
shared by commands). Errors the user can fix are raised as :class:`psfa.errors.UserError` and printed
as one line with exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil
import sys

import psfa
import psfa.commands
from psfa.errors import UserError

log = logging.getLogger("psfa")


def command_names() -> list[str]:
    """The sub-commands: the modules of ``psfa/commands`` (``_*`` are helpers shared by commands)."""
    return sorted(m.name for m in pkgutil.iter_modules(psfa.commands.__path__) if not m.name.startswith("_"))


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser with every sub-command, or, when ``argv`` names one (its first word that is not an
    option), with that one only: ``psfa track`` then does not import what ``psfa train`` needs (torch,
    ~0.7 s). Help, errors and unknown commands get the full parser."""
    parser = argparse.ArgumentParser(prog="psfa", description="Personalized speech-driven 3D facial animation")
    parser.add_argument("--version", action="version", version=f"psfa {psfa.__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    names = command_names()
    first = next((a for a in (argv or []) if not a.startswith("-")), None)
    for name in [first] if first in names else names:
        importlib.import_module(f"psfa.commands.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(levelname)s %(name)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        sys.stderr.write(f"psfa {args.command}: error: {exc}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("interrupted\n")
        return 130


if __name__ == "__main__":
    sys.exit(main())
