"""The ``progress(stage, fraction)`` callback type of the library, and the CLI's progress bar behind it."""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable, Iterator

#: ``progress(stage, fraction)``: ``stage`` names what runs, ``fraction`` in ``[0, 1]`` how far it is (each
#: function that takes one documents its stages).
Progress = Callable[[str, float], None]


@contextlib.contextmanager
def progress_bar(desc: str) -> Iterator[Progress]:
    """A tqdm bar on stderr (hidden when stderr is not a terminal) driven by ``progress(stage, fraction)``."""
    from tqdm import tqdm

    bar = tqdm(total=100, desc=desc, unit="%", file=sys.stderr, disable=not sys.stderr.isatty())

    def progress(stage: str, fraction: float) -> None:
        bar.set_description(f"{desc}: {stage}")
        bar.update(max(0, int(100 * fraction) - bar.n))

    try:
        yield progress
    finally:
        bar.close()
