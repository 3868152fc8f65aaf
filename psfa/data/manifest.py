"""A clip manifest (``MANIFEST.tsv`` of a folder of talking videos) read into rows with a person id.

The auxiliary clip folder's manifest has one row per video with at least ``local_name``, ``license``,
``description`` and ``use`` (``train+ship``: may train a shipped model; ``measure-only``: may not).
Several rows can show one person (two MEAD takes of actor M003, say); the person id groups them, so a
leave-person-out protocol can drop a person from a corpus entirely. It is derived from the row:

- a MEAD actor code in the description (``MEAD M003``) -> ``MEAD-M003``;
- a note ``SAME person as <dir>/<stem>`` -> the person of the row whose path ends with that stem;
- otherwise the video's file stem (one person per clip).
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass
from pathlib import Path

from psfa.errors import UserError

USES = ("train+ship", "measure-only")
_MEAD = re.compile(r"\bMEAD\s+([MW]\d{3})\b")
_SAME = re.compile(r"SAME person as\s+(\S+)", re.IGNORECASE)


@dataclass(frozen=True)
class ManifestRow:
    """One video of the manifest."""

    path: Path
    person: str
    use: str
    license: str
    description: str
    seconds: float
    source: str = ""
    """Where the clip came from (``source_repo`` and ``path_in_repo``): the attribution a licence asks for."""


def _person(row: dict, stems: dict[str, str]) -> str:
    text = row.get("description", "")
    m = _MEAD.search(text)
    if m:
        return f"MEAD-{m.group(1)}"
    same = _SAME.search(text)
    if same:
        ref = same.group(1).rstrip(".,;")
        for source, local_stem in stems.items():
            if source == ref or source.endswith(("/" + ref, "!" + ref)):
                return local_stem
    return Path(row["local_name"]).stem


def read_manifest(path: Path | str) -> list[ManifestRow]:
    """Rows of ``path`` (a ``MANIFEST.tsv``); video paths are resolved against its folder."""
    path = Path(path)
    if path.is_dir():
        path = path / "MANIFEST.tsv"
    if not path.is_file():
        raise UserError(f"no manifest at {path}")
    with path.open(newline="") as f:
        raw = list(csv.DictReader(f, delimiter="\t"))
    need = {"local_name", "use"}
    if not raw or not need <= set(raw[0]):
        raise UserError(f"{path} lacks the columns {sorted(need)}")
    # source path without extension ("misc/Input.zip!Input/00002") -> local stem, for "SAME person as"
    stems = {str(Path(r.get("path_in_repo") or r["local_name"]).with_suffix("")): Path(r["local_name"]).stem
             for r in raw}
    rows = []
    for r in raw:
        if r["use"] not in USES:
            raise UserError(f"{path}: row {r['local_name']} has use {r['use']!r}; expected one of {USES}")
        source = " ".join(x for x in (r.get("source_repo", ""), r.get("path_in_repo", "")) if x)
        rows.append(ManifestRow(path.parent / r["local_name"], _person(r, stems), r["use"], r.get("license", ""),
                                r.get("description", ""), float(r.get("duration_s") or 0.0), source))
    return rows


def select_rows(rows: list[ManifestRow], uses: tuple[str, ...], exclude_persons: tuple[str, ...] = ()
                ) -> list[ManifestRow]:
    """Rows whose ``use`` is in ``uses`` and whose person is not excluded (unknown exclusions are an error)."""
    persons = {r.person for r in rows}
    unknown = sorted(set(exclude_persons) - persons)
    if unknown:
        raise UserError(f"no such person in the manifest: {', '.join(unknown)} (known: {', '.join(sorted(persons))})")
    return [r for r in rows if r.use in uses and r.person not in set(exclude_persons)]
