"""The training-step benchmarks' set-up (psfa.bench.train_setup): each preset reads the features its network wants."""

from __future__ import annotations

import pytest

from psfa.audio.embedding import DIM as SPEECHEMB_DIM
from psfa.audio.features import get_featurizer
from psfa.bench.train_setup import scratch_config
from psfa.training.presets import BASE_FEATURIZER, preset_names


@pytest.mark.parametrize("preset", preset_names())
def test_every_preset_from_scratch_reads_features_of_its_networks_width(preset: str) -> None:
    cfg = scratch_config(preset)
    dims = {"logmel": get_featurizer("logmel").dim, "speechemb": SPEECHEMB_DIM}
    assert sum(dims[part] for part in cfg.featurizer.split("+")) == cfg.model.audio.feature_dim
    assert cfg.init == "scratch" and cfg.frozen == ()


def test_fast_gets_the_base_featurizer_paper_its_own() -> None:
    # `fast` fine-tunes the base and has no featurizer of its own (it reads the base checkpoint's);
    # the throughput benchmark once fed it log-mel windows its network cannot take
    assert scratch_config("fast").featurizer == BASE_FEATURIZER == "logmel+speechemb"
    assert scratch_config("base").featurizer == BASE_FEATURIZER
    assert scratch_config("paper").featurizer == "logmel"
