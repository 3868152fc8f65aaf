from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def small_corpus(tmp_path_factory):
    """3 subjects x 6 sentences of the synthetic corpus (seed 0), shared by the data tests."""
    from psfa.data.synth import make_corpus

    return make_corpus(tmp_path_factory.mktemp("synth") / "c", subjects=3, sentences=6, seed=0)
