"""ARKit weights for a stream (``"output": "arkit"``): each step's displacement frames are solved with
the last ``context`` frames before them, so the solver's temporal prior reaches across steps and the
streamed weights stay close to a whole-file solve of the same animation (docs/benchmarks/streaming.md).

The solver (the rig built on the style version's identity mesh, :func:`psfa.export.arkit.solver_for`)
is read-only after construction and shared by the streams of one style version; the context frames
are per stream.
"""

from __future__ import annotations

import numpy as np

from psfa.export.arkit import ArkitSolver


class ArkitStream:
    """Displacement blocks ``(t, N, 3)`` in, weights ``(t, 52)`` out, in stream order."""

    def __init__(self, solver: ArkitSolver, context: int = 8) -> None:
        self.solver = solver
        self.context = max(0, int(context))
        self._tail = np.zeros((0, solver.basis.num_vertices, 3), np.float32)

    def push(self, displacements: np.ndarray) -> np.ndarray:
        """The weights of ``displacements`` (the stream's next frames); ``(0, 52)`` for none."""
        if len(displacements) == 0:
            return np.zeros((0, 52), np.float32)
        block = np.concatenate([self._tail, np.asarray(displacements, np.float32)])
        weights = self.solver.solve(block).weights[len(self._tail):]
        self._tail = block[-self.context:] if self.context else block[:0]
        return weights
