"""Transcript text as the aligner and the same-sentence pairing compare it."""

from __future__ import annotations

import re


def normalise_transcript(text: str) -> str:
    """Lower case, letters, digits and apostrophes only, single spaces (for same-sentence pairing)."""
    return " ".join(re.sub(r"[^a-z0-9' ]+", " ", text.lower()).split())
