"""Face topologies. ``get_topology(name)`` returns one; ``mediapipe468`` is the default.

A topology built from user files (e.g. FLAME, 5023 vertices, from the user's own model file) is
saved with :meth:`Topology.save` and loaded by passing its ``.npz`` path as the name.
"""

from __future__ import annotations

from pathlib import Path

from psfa.topology.base import REQUIRED_REGIONS, Topology, TopologyError
from psfa.topology.mediapipe import NAME as DEFAULT_TOPOLOGY
from psfa.topology.mediapipe import mediapipe_topology

_BUILTIN = {DEFAULT_TOPOLOGY: mediapipe_topology}


def available_topologies() -> list[str]:
    return sorted(_BUILTIN)


def get_topology(name: str = DEFAULT_TOPOLOGY) -> Topology:
    """Return a built-in topology by name, or load one from a ``.npz`` written by ``Topology.save``."""
    if name in _BUILTIN:
        return _BUILTIN[name]()
    path = Path(name)
    if path.suffix == ".npz" and path.is_file():
        return Topology.load(path)
    raise TopologyError(f"unknown topology {name!r}; built-in: {', '.join(available_topologies())}")


__all__ = ["DEFAULT_TOPOLOGY", "REQUIRED_REGIONS", "Topology", "TopologyError", "available_topologies", "get_topology"]
