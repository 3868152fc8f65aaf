from __future__ import annotations

import pytest
import torch

from psfa.data.sampler import PairBatch


@pytest.fixture(scope="session")
def topology():
    from psfa.topology import get_topology

    return get_topology()



def fake_batch(b: int = 2, length: int = 28, n: int = 468, d: int = 40, seed: int = 0) -> PairBatch:
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.randn(*s, generator=g)  # noqa: E731
    return PairBatch(r(b, length, n, 3), r(b, length, n, 3), r(b, length, 16, d), r(b, length, 16, d),
                     r(b, length, n, 3), r(b, length, n, 3), torch.zeros(b, dtype=torch.long),
                     torch.ones(b, dtype=torch.long), torch.tensor([True] + [False] * (b - 1)))


@pytest.fixture()
def make_batch():
    """PairBatch-shaped random tensors (the contract of psfa.data.sampler)."""
    return fake_batch


@pytest.fixture(scope="session")
def synth_corpus(tmp_path_factory):
    """3 subjects x 3 sentences of the synthetic corpus (a few seconds to make)."""
    from psfa.data.synth import make_corpus

    return make_corpus(tmp_path_factory.mktemp("synth") / "corpus", subjects=3, sentences=3, seed=0)
