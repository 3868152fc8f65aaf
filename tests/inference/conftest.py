from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def topology():
    from psfa.topology import get_topology

    return get_topology()


@pytest.fixture(scope="module")
def tiny_model(topology):
    """A randomly initialised ``tiny`` network (seed 0) with a non-trivial decoder basis, so outputs are not
    all near zero."""
    import torch

    from psfa.models import build_model
    from psfa.training.presets import get_preset

    torch.manual_seed(0)
    m = build_model(get_preset("tiny").model, topology.template, topology.triangles).eval()
    with torch.no_grad():
        m.decomposition.decoder.basis.weight.normal_()
    return m
