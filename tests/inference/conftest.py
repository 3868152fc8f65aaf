from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def topology():
    from psfa.topology import get_topology

    return get_topology()
