from __future__ import annotations

from psfa.cli import main


def test_corpus_synth_and_info(tmp_path, capsys) -> None:
    out = tmp_path / "c"
    assert main(["corpus", "synth", "--subjects", "2", "--sentences", "3", "--seed", "4", "--out", str(out)]) == 0
    assert "wrote 6 clips" in capsys.readouterr().out
    assert main(["corpus", "info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "subjects  2" in text and "clips     6" in text and "cross-subject pairs" in text
    assert main(["corpus", "synth", "--subjects", "2", "--sentences", "3", "--out", str(out)]) == 2  # exists
    assert "already holds a corpus" in capsys.readouterr().err
    assert main(["corpus", "info", str(tmp_path / "nothing")]) == 2
    assert main(["corpus", "synth", "--sentences", "0", "--out", str(tmp_path / "x")]) == 2
