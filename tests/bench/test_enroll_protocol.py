"""The enroll-job protocol: enroll, animate another clip, score against tracking and a static face."""

from __future__ import annotations

import json

import numpy as np
import pytest

from psfa.bench import metrics as M
from psfa.bench.enroll_protocol import EnrollProtocolConfig, load_protocol, run_enroll_protocol
from psfa.bench.enroll_report import enroll_markdown


def test_motion_scores_against_a_static_face():
    from psfa.topology import get_topology

    topo = get_topology("mediapipe468")
    rng = np.random.default_rng(0)
    t = np.arange(200)
    gt = np.zeros((200, 468, 3), np.float32)
    gt[:, 14, 1] = -3.0 * (1 + np.sin(t / 3.0))  # lower inner lip opens and closes
    gt[:, topo.regions["lips"], 2] += rng.normal(0, 0.1, (200, len(topo.regions["lips"])))
    same = M.motion_scores(gt, gt, topo.template, topo)
    assert same.avd_l == 0 and same.ratio_l == 0 and same.gap_corr == pytest.approx(1.0) and same.amp_ratio == pytest.approx(1.0)
    still = M.motion_scores(np.zeros_like(gt), gt, topo.template, topo)
    assert still.ratio_l == pytest.approx(1.0) and still.amp_ratio < 1e-6
    half = M.motion_scores(0.5 * gt, gt, topo.template, topo)
    assert half.amp_ratio == pytest.approx(0.5, abs=0.01) and 0.4 < half.ratio_l < 0.6
    late = np.roll(gt, 3, axis=0)
    scored = M.motion_scores(late, gt, topo.template, topo)
    assert scored.best_lag == -3 and scored.gap_corr_best > scored.gap_corr  # the prediction comes 3 frames late


def test_the_protocol_file_names_real_clips(shared_data):
    persons, notes = load_protocol(shared_data)
    assert not notes, notes
    kinds = {p.kind for p in persons}
    assert {"same-session", "cross-session", "cross-take"} <= kinds
    assert any(p.language != "en" for p in persons)
    for p in persons:  # validation never overlaps training
        for t in p.train:
            for v in p.val:
                assert t.path != v.path or (t.end_s is not None and v.start_s >= t.end_s)


def test_the_length_protocol_grows_one_training_part_and_keeps_its_validation(shared_data):
    from psfa.bench.enroll_protocol import PROTOCOL

    persons, notes = load_protocol(shared_data, path=PROTOCOL.with_name("enroll_length.json"))
    assert not notes, notes
    by_val: dict = {}
    for p in persons:
        (t,), (v,) = p.train, p.val
        assert t.path != v.path or v.start_s >= t.end_s  # never validated on what it enrolled on
        by_val.setdefault(v.label, []).append(t.end_s if t.end_s is not None else float("inf"))  # whole video
    assert len(by_val) == 3 and all(len(ends) >= 2 and ends == sorted(ends) for ends in by_val.values())


def test_a_bad_protocol_file_is_one_line_and_exit_2(tmp_path, capsys):
    from psfa.cli import main

    bad = tmp_path / "protocol.json"
    bad.write_text("{not json")
    for path in (bad, tmp_path / "missing.json"):
        assert main(["bench", "quality", "--enroll", "--protocol", str(path), "--data", str(tmp_path),
                     "--out", str(tmp_path / "out")]) == 2
        err = capsys.readouterr().err.strip()
        assert "protocol" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "out" / "results.json").exists()
    assert main(["bench", "quality", "--enroll", "--dropout", "1.5", "--data", str(tmp_path),
                 "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert "--dropout" in err and len(err.splitlines()) == 1
    assert main(["bench", "quality", "--enroll", "--ensemble", "pair=shipped", "--data", str(tmp_path),
                 "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert "--ensemble" in err and len(err.splitlines()) == 1


@pytest.mark.shared_data
@pytest.mark.slow
def test_tiny_run_scores_two_persons(shared_data, tmp_path, settings_env):
    spec = {"persons": [
        {"name": "Grid A", "train": ["videos/v_grid_bbaf2n.mpg"], "val": ["videos/v_grid_bbaf2n.mpg"], "kind": "same-clip"},
        {"name": "Grid B", "train": ["videos/v_grid_lwbsza.mpg"], "val": ["videos/v_grid_lwbsza.mpg"], "kind": "same-clip"}]}
    path = tmp_path / "protocol.json"
    path.write_text(json.dumps(spec))
    persons, _ = load_protocol(shared_data, path=path)
    from psfa.pipeline import default_base_model

    res = run_enroll_protocol({"shipped": default_base_model()}, persons, tmp_path / "work", tmp_path / "out",
                              EnrollProtocolConfig(preset="tiny", render_seconds=1.0, render_size=96))
    assert [p["name"] for p in res["persons"]] == ["Grid A", "Grid B"]
    for p in res["persons"]:
        b = p["bases"]["shipped"]
        assert b["clean"]["static_l"] > 0 and np.isfinite(b["clean"]["ratio_l"])
        assert set(b["other_styles_avd_l"]) == {q["subject"] for q in res["persons"]} - {p["subject"]}
        assert np.isfinite(b["own_style_gain"]) and np.isfinite(b["noisy_avd_l_change"])
        assert (tmp_path / "out" / p["files"]["lip_gap"]).is_file()
        parts = b["clean"]["breakdown"]
        assert parts["as_is"] == pytest.approx(b["clean"]["ratio_l"], rel=1e-4)
        assert parts["oracle_gain"] <= parts["oracle_offset"] + 1e-9
        # train and validation are the same video here, so the in-sample fit is the validation score
        assert b["fit"]["avd_l"] == pytest.approx(b["clean"]["avd_l"], rel=1e-5)
        assert b["fit"]["gap_corr"] == pytest.approx(b["clean"]["gap_corr"], abs=1e-5)
    assert "val_offset" in res["persons"][0] and "raw" in res["persons"][0]["bases"]["shipped"]
    again = run_enroll_protocol({"shipped": default_base_model()}, persons[:1] + persons[1:], tmp_path / "work",
                                tmp_path / "out2", EnrollProtocolConfig(preset="tiny", render_seconds=1.0,
                                                                        render_size=96, reuse_enrolled=True,
                                                                        conditions_audio=str(shared_data / "audio")))
    first, second = res["persons"][0]["bases"]["shipped"], again["persons"][0]["bases"]["shipped"]
    assert second["enroll"]["reused"] and second["clean"]["avd_l"] == pytest.approx(first["clean"]["avd_l"])
    _check_conditions(again)
    _check_ensembles(shared_data, persons, tmp_path, first)
    res.update({"machine": {"cpu": "x", "cores": 2, "gpu": None, "torch": "t", "torch_threads": 1,
                            "load_average_1m": 0.0}, "seconds": 1.0})
    text = enroll_markdown(res)
    assert "Grid A" in text and "static" in text and "oracle gain" in text and "In-sample fit" in text
    assert res["by_base"]["shipped"]["fit"]["ratio_l"] == pytest.approx(res["by_base"]["shipped"]["ratio_l"], rel=1e-5)


def _check_conditions(res: dict) -> None:
    """The real-noise and language figures of an enrolled model: every clip scored, louder meeting noise
    moving the animation further from the clean sentence's, and the section in the report."""
    from psfa.bench import speech_conditions as SC

    for p in res["persons"]:
        cond = p["bases"]["shipped"]["conditions"]
        assert set(cond["noise"]) == set(SC.NOISY) and set(cond["languages"]) == set(SC.LANGUAGES)
        assert cond["noise"]["meeting 20 dB"]["drift"] < cond["noise"]["meeting 0 dB"]["drift"]
        assert all(v["amp_vs_tracked"] > 0 for v in cond["languages"].values())
    means = res["by_base"]["shipped"]["conditions"]
    first = res["persons"][0]["bases"]["shipped"]["conditions"]["noise"]["office 0 dB"]["drift"]
    second = res["persons"][1]["bases"]["shipped"]["conditions"]["noise"]["office 0 dB"]["drift"]
    assert means["noise"]["office 0 dB"]["drift"] == pytest.approx((first + second) / 2)
    res = dict(res, machine={"cpu": "x", "cores": 2, "gpu": None, "torch": "t", "torch_threads": 1,
                             "load_average_1m": 0.0}, seconds=1.0, notes=[])
    text = enroll_markdown(res)
    assert "## Real noise and other languages" in text and "cafeteria 0 dB" in text and "| zh |" in text


def _check_ensembles(shared_data, persons, tmp_path, first: dict) -> None:
    """An ensemble animates with the mean of its members' displacements; one of a model with itself
    scores as the model does."""
    from psfa.audio.features import get_featurizer
    from psfa.bench.enroll_protocol import _Member, _predict
    from psfa.pipeline import default_base_model
    from psfa.training.checkpoint import load_checkpoint

    (tmp_path / "work" / "again").symlink_to(tmp_path / "work" / "shipped")
    base = default_base_model()
    both = run_enroll_protocol({"shipped": base, "again": base}, persons, tmp_path / "work", tmp_path / "out3",
                               EnrollProtocolConfig(preset="tiny", render_seconds=1.0, render_size=96,
                                                    reuse_enrolled=True, ensembles=(("pair", ("shipped", "again")),)))
    pair = both["persons"][0]["bases"]["pair"]
    assert pair["enroll"]["members"] == ["shipped", "again"] and "pair" in both["by_base"]
    assert pair["clean"]["avd_l"] == pytest.approx(first["clean"]["avd_l"], rel=1e-5)
    assert set(pair["other_styles_avd_l"]) == {persons[1].subject_id}
    members = []
    for p in persons:  # two different enrolled models (one per person), each in its own style
        ck = load_checkpoint(tmp_path / "work" / "shipped" / p.subject_id / "model")
        style = np.asarray(json.loads((tmp_path / "work" / "shipped" / p.subject_id / "model" / "style.json")
                                      .read_text())["style_code"], np.float32)
        members.append(_Member(ck, get_featurizer(ck.featurizer), style))
    audio = np.random.default_rng(1).normal(0, 0.05, 16000).astype(np.float32)
    a, b = _predict(members[:1], audio, 25), _predict(members[1:], audio, 25)
    assert not np.allclose(a, b)
    np.testing.assert_allclose(_predict(tuple(members), audio, 25), (a + b) / 2, rtol=1e-5, atol=1e-6)


def _fake_run(base: str, persons=("a", "b")) -> dict:
    clean = {"avd_l": 1.0, "static_l": 2.0, "ratio_l": 0.5, "gap_corr": 0.5, "gap_corr_best": 0.6, "amp_ratio": 0.8}
    entry = {"enroll": {"steps": 3}, "clean": clean, "closure": {"recall": 0.5, "false_closure_rate": 0.1},
             "own_style_gain": 0.05, "noisy_avd_l_change": 0.02}
    return {"bases": {base: f"/x/{base}"}, "by_base": {base: {"ratio_l": 0.5, "gap_corr": 0.5, "gap_corr_best": 0.6,
                                                                 "amp_ratio": 0.8, "own_style_gain": 0.05,
                                                                 "closure_recall": 0.5, "false_closures": 0.1,
                                                                 "noisy_avd_l_change": 0.02}},
            "persons": [{"name": p, "subject": p, "kind": "k", "bases": {base: entry}, "files": {"lip_gap": f"{p}.png"}}
                        for p in persons],
            "machine": {"cpu": "x", "cores": 2, "gpu": None, "torch": "t", "torch_threads": 1, "load_average_1m": 0.0},
            "seconds": 5.0, "notes": []}


def test_runs_on_two_bases_merge_into_one_comparison(tmp_path, capsys):
    from psfa.bench.enroll_report import merge_results
    from psfa.cli import main
    from psfa.errors import UserError

    merged = merge_results([_fake_run("today"), _fake_run("new")])
    assert list(merged["bases"]) == ["today", "new"]
    assert set(merged["persons"][0]["bases"]) == {"today", "new"}
    assert "against `today`" in enroll_markdown(merged)
    with pytest.raises(UserError, match="same persons"):
        merge_results([_fake_run("today"), _fake_run("new", persons=("a",))])
    with pytest.raises(UserError, match="repeat"):
        merge_results([_fake_run("today"), _fake_run("today")])
    for name in ("today", "new"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "results.json").write_text(json.dumps(_fake_run(name)))
    out = tmp_path / "both"
    assert main(["bench", "quality", "--enroll", "--merge", str(tmp_path / "today"), str(tmp_path / "new"),
                 "--out", str(out)]) == 0
    assert json.loads((out / "results.json").read_text())["bases"] == {"today": "/x/today", "new": "/x/new"}
    assert main(["bench", "quality", "--enroll", "--merge", str(tmp_path / "nothing"), "--out", str(out)]) == 2


def test_merge_keeps_only_the_named_bases_of_earlier_runs(tmp_path):
    """A committed run's reference base merges beside a new run without its other bases."""
    from psfa.bench.enroll_report import merge_results
    from psfa.cli import main
    from psfa.errors import UserError

    short = _fake_run("shipped")
    short["config"] = {"overrides": [["max_steps", 100]]}
    committed = merge_results([short, _fake_run("old-idea")])
    assert list(committed["bases"]) == ["shipped max_steps=100", "old-idea"]
    merged = merge_results([committed, _fake_run("new")], keep=["shipped max_steps=100", "new"])
    assert list(merged["bases"]) == list(merged["by_base"]) == ["shipped max_steps=100", "new"]  # not relabelled
    assert all(set(p["bases"]) == {"shipped max_steps=100", "new"} for p in merged["persons"])
    assert not any("old-idea" in f for p in merged["persons"] for f in p["files"])
    with pytest.raises(UserError, match="old-idea"):  # a name no run has is an error, not an empty report
        merge_results([_fake_run("shipped"), _fake_run("new")], keep=["shipped", "old-idea"])
    for name, run in (("committed", committed), ("new", _fake_run("new"))):
        (tmp_path / name).mkdir()
        (tmp_path / name / "results.json").write_text(json.dumps(run))
    out = tmp_path / "both"
    assert main(["bench", "quality", "--enroll", "--merge", str(tmp_path / "committed"), str(tmp_path / "new"),
                 "--keep-base", "shipped max_steps=100", "--keep-base", "new", "--out", str(out)]) == 0
    assert list(json.loads((out / "results.json").read_text())["bases"]) == ["shipped max_steps=100", "new"]


def test_schedule_runs_of_one_base_merge_under_their_overrides():
    """Runs of the same base with different step budgets are told apart by their overrides."""
    from psfa.bench.enroll_report import merge_results

    short, plain = _fake_run("shipped"), _fake_run("shipped")
    short["config"] = {"overrides": [["max_steps", 100], ["frozen", ["audio_encoder"]]]}
    merged = merge_results([plain, short])
    assert list(merged["bases"]) == ["shipped", "shipped max_steps=100 frozen=audio_encoder"]
    assert set(merged["persons"][1]["bases"]) == set(merged["bases"]) == set(merged["by_base"])
    augmented = _fake_run("shipped")  # a config-valued override (--augment) is labelled by its name only
    augmented["config"] = {"overrides": [["augment", {"variants": 4, "snr_db": [0.0, 5.0]}]]}
    assert list(merge_results([plain, augmented])["bases"]) == ["shipped", "shipped augment=on"]
    weights = _fake_run("shipped")  # the motion-loss weights by their two figures
    weights["config"] = {"overrides": [["motion", {"motion_weight": 5.0, "lip_weight": 25.0, "closure_weight": 0.0}]]}
    assert list(merge_results([plain, weights])["bases"]) == ["shipped", "shipped motion=lip25+closure0"]


#: committed enroll runs written by today's report code (older folders were rendered by older code)
_CURRENT_REPORTS = ("quality-enroll-anchor-share", "quality-enroll-audio-window", "quality-enroll-augment",
                    "quality-enroll-base-lip", "quality-enroll-base-longer", "quality-enroll-closures",
                    "quality-enroll-flite", "quality-enroll-flite-2", "quality-enroll-lr", "quality-enroll-replay",
                    "quality-enroll-weight-share", "quality-enroll-fit", "quality-enroll-fit/length",
                    "quality-enroll-layer", "quality-enroll-cmn", "quality-enroll-phonectc",
                    "quality-enroll-ensemble", "quality-enroll-service")


@pytest.mark.parametrize("folder", _CURRENT_REPORTS)
def test_committed_enroll_reports_render_unchanged(folder):
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / "docs" / "benchmarks" / folder
    results = json.loads((root / "results.json").read_text())
    assert enroll_markdown(results) == (root / "report.md").read_text()
