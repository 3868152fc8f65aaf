"""espeak-ng phoneme names -> articulation targets (visemes) with coarticulation dominance.

Each target sets the articulation parameters of :data:`PARAMS` (see :mod:`psfa.data.articulation`);
``lip`` and ``jaw`` dominance say how strongly a segment imposes its lip and jaw targets on its
neighbours (Cohen & Massaro's dominance model): /p b m/, /f v/ and rounded vowels dominate the lips,
/t d n k g h/ barely do, so the lips of a /t/ take the shape of the surrounding vowels.
"""

from __future__ import annotations

from dataclasses import dataclass

#: Articulation parameters, in the order of :attr:`Viseme.target`.
PARAMS = ("jaw", "open", "round", "protrude", "stretch", "labiodental")


@dataclass(frozen=True)
class Viseme:
    name: str
    target: tuple[float, float, float, float, float, float]
    lip: float  # dominance of the lip parameters (open, round, protrude, stretch, labiodental)
    jaw: float  # dominance of the jaw
    bilabial: bool = False


def _v(name, jaw=0.0, open=0.0, round=0.0, protrude=0.0, stretch=0.0, labio=0.0, lip=0.5, jawd=0.5, bilabial=False):
    return Viseme(name, (jaw, open, round, protrude, stretch, labio), lip, jawd, bilabial)


VISEMES = {
    "rest": _v("rest", lip=0.4, jawd=0.4),
    "bilabial": _v("bilabial", jaw=0.08, lip=1.0, jawd=0.6, bilabial=True),
    "labiodental": _v("labiodental", jaw=0.1, labio=1.0, lip=1.0, jawd=0.6),
    "dental": _v("dental", jaw=0.25, open=0.5, lip=0.4, jawd=0.5),
    "sibilant": _v("sibilant", jaw=0.05, open=0.25, stretch=0.45, lip=0.5, jawd=0.9),
    "postalveolar": _v("postalveolar", jaw=0.1, open=0.5, round=0.5, protrude=0.8, lip=0.8, jawd=0.8),
    "r": _v("r", jaw=0.2, open=0.3, round=0.4, protrude=0.4, lip=0.5, jawd=0.4),
    "w": _v("w", jaw=0.1, open=0.1, round=1.0, protrude=1.0, lip=0.95, jawd=0.5),
    "l": _v("l", jaw=0.3, open=0.4, lip=0.2, jawd=0.4),
    "alveolar": _v("alveolar", jaw=0.15, open=0.3, lip=0.15, jawd=0.5),
    "velar": _v("velar", jaw=0.3, open=0.35, lip=0.1, jawd=0.25),
    "open": _v("open", jaw=0.85, open=1.0, stretch=0.15, lip=0.6, jawd=0.8),
    "mid": _v("mid", jaw=0.5, open=0.6, stretch=0.35, lip=0.45, jawd=0.6),
    "schwa": _v("schwa", jaw=0.35, open=0.4, stretch=0.1, lip=0.25, jawd=0.4),
    "front": _v("front", jaw=0.15, open=0.3, stretch=0.9, lip=0.6, jawd=0.5),
    "back_round": _v("back_round", jaw=0.5, open=0.55, round=0.7, protrude=0.6, lip=0.7, jawd=0.7),
    "close_round": _v("close_round", jaw=0.15, open=0.2, round=1.0, protrude=1.0, lip=0.9, jawd=0.5),
}

# espeak-ng English phoneme mnemonics (stress and length marks stripped) -> viseme class.
_CLASS = {
    "p": "bilabial", "b": "bilabial", "m": "bilabial",
    "f": "labiodental", "v": "labiodental",
    "T": "dental", "D": "dental",
    "s": "sibilant", "z": "sibilant",
    "S": "postalveolar", "Z": "postalveolar", "tS": "postalveolar", "dZ": "postalveolar",
    "r": "r", "w": "w", "l": "l", "j": "front",
    "t": "alveolar", "d": "alveolar", "n": "alveolar", "t#": "alveolar", "d#": "alveolar",
    "k": "velar", "g": "velar", "N": "velar", "h": "velar", "x": "velar", "?": "velar",
    "a": "open", "aa": "open", "A": "open", "a#": "open", "A:": "open", "V": "mid",
    "E": "mid", "e": "mid", "3": "mid", "3:": "mid",
    "@": "schwa", "@2": "schwa", "@5": "schwa", "@L": "l", "I#": "schwa", "I2": "front",
    "i": "front", "i:": "front", "I": "front",
    "0": "back_round", "O": "back_round", "O:": "back_round", "o": "back_round",
    "u:": "close_round", "U": "close_round", "u": "close_round",
}

# Diphthongs: (first, second) halves.
_DIPHTHONGS = {
    "aI": ("a", "I"), "aU": ("a", "U"), "eI": ("e", "I"), "OI": ("O:", "I"), "oU": ("@", "U"),
    "i@": ("i", "@"), "e@": ("e", "@"), "U@": ("U", "@"), "A@": ("A:", "@"), "O@": ("O:", "@"),
    "o@": ("O:", "@"), "I@": ("I", "@"), "aI@": ("a", "@"), "aU@": ("a", "@"), "i@3": ("i", "@"),
}


def _clean(name: str) -> str:
    return name.replace("'", "").replace(",", "").replace("%", "").replace("=", "").strip()


def classify(name: str) -> list[str]:
    """Viseme class names of one espeak phoneme (two for a diphthong; ``rest`` for pauses)."""
    n = _clean(name)
    if not n or n.startswith("_") or n in ("||", "|"):
        return ["rest"]
    if n in _DIPHTHONGS:
        return [classify(half)[0] for half in _DIPHTHONGS[n]]
    for key in (n, n.rstrip(":"), n.rstrip("#"), n[:2], n[:1]):
        if key in _CLASS:
            return [_CLASS[key]]
    return ["schwa"]


def is_bilabial(name: str) -> bool:
    return classify(name) == ["bilabial"]


def is_labiodental(name: str) -> bool:
    return classify(name) == ["labiodental"]
