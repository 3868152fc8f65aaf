"""The feature probe ranks featurizers by how well a linear map reads lip motion of held-out persons."""

from __future__ import annotations

import json

import numpy as np
import pytest

from psfa.bench.probe import ProbeConfig, collect, probe
from psfa.cli import main


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    from psfa.data.synth import make_corpus

    return make_corpus(tmp_path_factory.mktemp("probe") / "c", subjects=4, sentences=4, seed=2)


def test_probe_reads_synthetic_lip_motion_from_logmel(corpus):
    """Synthetic motion is driven by the phones of the speech: a real feature must beat shuffled audio."""
    cfg = ProbeConfig(featurizers=("logmel",), folds=2)
    data = collect([corpus], "logmel", cfg)
    assert len(set(data.persons)) == 4 and all(w.shape[1:] == (16, 40) for w in data.windows)
    real = probe(data, cfg)
    rng = np.random.default_rng(0)
    data.windows = [w[rng.permutation(len(w))] for w in data.windows]
    shuffled = probe(data, cfg)
    assert real["persons"] == 4 and real["clips"] == len(corpus)
    assert real["gap_corr"] > 0.3 and real["gap_corr"] > shuffled["gap_corr"] + 0.2


def test_train_only_corpora_are_never_tested(corpus):
    cfg = ProbeConfig(featurizers=("logmel",), folds=2)
    data = collect([], "logmel", cfg, train_only=[corpus])
    assert all(data.train_only) and probe(data, cfg)["clips"] == 0


def test_cli_writes_results_and_report(corpus, tmp_path, capsys):
    out = tmp_path / "probe"
    assert main(["bench", "features", str(corpus.root), "--featurizers", "logmel", "--folds", "2", "--out", str(out)]) == 0
    res = json.loads((out / "results.json").read_text())
    assert set(res["featurizers"]) == {"logmel"} and res["machine"]["cores"]
    assert "gap corr" in (out / "report.md").read_text()
    assert main(["bench", "features", str(corpus.root), "--featurizers", "nope", "--out", str(out)]) == 2
    assert main(["bench", "features", str(tmp_path / "missing"), "--out", str(out)]) == 2


def test_pca_reads_out_through_k_components_fitted_on_the_training_fold(corpus):
    from psfa.bench.probe import _pca_projection

    cfg = ProbeConfig(featurizers=("logmel",), folds=2)
    data = collect([corpus], "logmel", cfg)
    reduce = _pca_projection(data.windows[:3], 8)
    assert reduce(data.windows[4]).shape == (len(data.windows[4]), 16 * 8)
    assert _pca_projection(data.windows[:3], 0)(data.windows[4]).shape == (len(data.windows[4]), 16 * 40)
    reduced = probe(data, ProbeConfig(featurizers=("logmel",), folds=2, pca=8))
    assert reduced["clips"] == len(corpus) and reduced["gap_corr"] > 0.3  # 8 of 40 bands carry the phones


def test_cli_refuses_a_negative_pca_or_ridge(corpus, tmp_path):
    out = tmp_path / "probe"
    assert main(["bench", "features", str(corpus.root), "--pca", "-1", "--out", str(out)]) == 2
    assert main(["bench", "features", str(corpus.root), "--ridge", "0", "--out", str(out)]) == 2
    assert not out.exists()
