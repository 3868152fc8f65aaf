"""Clip manifests: person ids (MEAD actors, 'same person' notes), licence selection, the aux command."""

from __future__ import annotations

import pytest

from psfa.cli import main
from psfa.data.manifest import read_manifest, select_rows
from psfa.errors import UserError

HEADER = "local_name\tpath_in_repo\tduration_s\tlicense\tdescription\tuse\n"
ROWS = [
    "videos/a.mp4\tdata/MEAD/M003_x.mp4\t4.0\tresearch\tMEAD M003 (male)\tmeasure-only",
    "videos/b.mp4\tdata/other/M003_y.mp4\t2.0\tresearch\tMEAD M003 (male), 2nd clip\tmeasure-only",
    "videos/c.mp4\tmisc/Input.zip!Input/00002.mp4\t5.0\tCC-BY-4.0\tVoxCeleb2: woman\ttrain+ship",
    "videos/d.mp4\tmisc/Pose.zip!Pose/517.mp4\t4.5\tCC-BY-4.0\twoman - MAY BE SAME person as Input/00002\ttrain+ship",
    "videos/e.mp4\tsamples/LRS3/00002.mp4\t2.0\tresearch\tLRS3 speaker\tmeasure-only",
]


@pytest.fixture()
def manifest(tmp_path):
    (tmp_path / "MANIFEST.tsv").write_text(HEADER + "\n".join(ROWS) + "\n")
    return tmp_path


def test_persons_group_takes_of_one_person(manifest):
    rows = {r.path.name: r for r in read_manifest(manifest)}
    assert rows["a.mp4"].person == rows["b.mp4"].person == "MEAD-M003"
    assert rows["d.mp4"].person == rows["c.mp4"].person == "c"  # "SAME person as Input/00002", not LRS3/00002
    assert rows["e.mp4"].person == "e"
    assert rows["c.mp4"].path == manifest / "videos" / "c.mp4" and rows["c.mp4"].seconds == 5.0


def test_selection_by_licence_and_leave_person_out(manifest):
    rows = read_manifest(manifest / "MANIFEST.tsv")
    assert {r.path.name for r in select_rows(rows, ("train+ship",))} == {"c.mp4", "d.mp4"}
    kept = select_rows(rows, ("train+ship", "measure-only"), ("MEAD-M003",))
    assert {r.path.name for r in kept} == {"c.mp4", "d.mp4", "e.mp4"}
    with pytest.raises(UserError, match="no such person"):
        select_rows(rows, ("train+ship",), ("nobody",))


def test_bad_manifests_are_clear_errors(tmp_path, capsys):
    with pytest.raises(UserError, match="no manifest"):
        read_manifest(tmp_path)
    (tmp_path / "MANIFEST.tsv").write_text(HEADER + "videos/a.mp4\tx\t1\tl\td\tshare-freely\n")
    with pytest.raises(UserError, match="use"):
        read_manifest(tmp_path)
    assert main(["corpus", "aux", str(tmp_path), "--out", str(tmp_path / "c")]) == 2
    assert "psfa corpus: error:" in capsys.readouterr().err


@pytest.mark.shared_data
def test_aux_listing_of_the_shared_clips(shared_data, capsys):
    assert main(["corpus", "aux", str(shared_data / "aux"), "--list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines and all(line.split("\t")[1] == "train+ship" for line in lines)
    assert main(["corpus", "aux", str(shared_data / "aux"), "--use", "all", "--list",
                 "--exclude-person", "MEAD-M003"]) == 0
    listed = capsys.readouterr().out
    assert "M003" not in listed and "MEAD-M030" in listed


@pytest.mark.shared_data
@pytest.mark.slow
def test_aux_corpus_tracks_two_clips_and_resumes(shared_data, tmp_path, capsys):
    """Two GRID rows (3 s each, train+ship) through the real tracker; a rerun tracks nothing."""
    import json

    rows = [r for r in read_manifest(shared_data / "aux") if r.path.suffix == ".mpg"][:2]
    sub = tmp_path / "m"
    (sub / "videos").mkdir(parents=True)
    lines = [HEADER.rstrip("\n")]
    for r in rows:
        (sub / "videos" / r.path.name).symlink_to(r.path)
        lines.append(f"videos/{r.path.name}\tp\t3\tCC-BY-4.0\tGRID speaker\ttrain+ship")
    (sub / "MANIFEST.tsv").write_text("\n".join(lines) + "\n")
    out = tmp_path / "corpus"
    assert main(["corpus", "aux", str(sub), "--out", str(out)]) == 0
    assert "2 videos of 2 persons" in capsys.readouterr().out
    ledger = json.loads((out / "sources.json").read_text())
    assert [d["license"] for d in ledger] == ["CC-BY-4.0", "CC-BY-4.0"]
    assert main(["corpus", "aux", str(sub), "--out", str(out)]) == 0
    assert "added 0 clips" in capsys.readouterr().out
