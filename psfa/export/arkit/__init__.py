"""ARKit-52 blendshape output: a procedural ARKit rig on psfa's topology, a bounded least-squares solver
from displacements to the 52 weights, and JSON / Live Link Face CSV / GLB writers.

``solve_animation(animation)`` returns an :class:`ArkitTrack`; ``write_arkit(animation, out)`` writes
``out.json``, ``out.csv`` and ``out.glb`` (and ``out.wav`` beside the GLB when there is audio). The rig
is built from the mesh itself (:mod:`psfa.export.arkit.rig`); no ARKit geometry ships with psfa. The
reference ARKit face of the test data is read at run time by :mod:`psfa.export.arkit.reference` (tests,
benchmarks, ``psfa render --mode arkit``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from psfa.export.animation import Animation, AnimationError
from psfa.export.arkit.formats import ArkitTrack, write_arkit_glb, write_json, write_live_link_csv
from psfa.export.arkit.names import ARKIT_NAMES, LIVE_LINK_FACE_COLUMNS, NUM_SHAPES
from psfa.export.arkit.rig import RIG_VERSION, ArkitBasis, RigConfig, build_basis
from psfa.export.arkit.solver import ArkitSolver, SolverConfig, SolveResult
from psfa.topology import TopologyError, get_topology

log = logging.getLogger(__name__)

#: Files :func:`write_arkit` writes, by key, with their suffix.
ARKIT_FILES = {"json": ".json", "csv": ".csv", "glb": ".glb"}


@dataclass(frozen=True)
class ArkitConfig:
    """Attributes:
        rig: the procedural rig's controls.
        solver: the solver's priors and iterations.
        files: which of ``json``, ``csv``, ``glb`` :func:`write_arkit` writes.
        audio: write the animation's audio as a WAV beside the GLB.
    """

    rig: RigConfig = field(default_factory=RigConfig)
    solver: SolverConfig = field(default_factory=SolverConfig)
    files: tuple[str, ...] = ("json", "csv", "glb")
    audio: bool = True

    def __post_init__(self) -> None:
        bad = [f for f in self.files if f not in ARKIT_FILES]
        if bad or not self.files:
            raise ValueError(f"files must be among {', '.join(ARKIT_FILES)}; got {list(self.files) or 'none'}")


def solver_for(topology: str, identity: np.ndarray, config: ArkitConfig | None = None) -> ArkitSolver:
    """The solver of the rig built on ``identity (N, 3)`` of ``topology`` (build once per identity, then
    :meth:`ArkitSolver.solve` per clip or per streamed block).

    Raises:
        AnimationError: the topology cannot carry the rig (no landmarks, not symmetric).
    """
    cfg = config or ArkitConfig()
    try:
        topo = get_topology(topology)
        basis = build_basis(topo, identity, cfg.rig)
    except TopologyError as exc:
        raise AnimationError(f"ARKit output needs a face topology with landmarks: {exc}") from exc
    return ArkitSolver(basis, face=topo.regions["face"], lips=topo.regions["lips"], config=cfg.solver)


def solve_animation(animation: Animation, config: ArkitConfig | None = None) -> ArkitTrack:
    """ARKit weights of ``animation``: the rig is built on its identity mesh, then solved per clip.

    Raises:
        AnimationError: the animation's topology cannot carry the rig (no landmarks, not symmetric).
    """
    cfg = config or ArkitConfig()
    solver = solver_for(animation.topology, animation.identity, cfg)
    basis = solver.basis
    fit = solver.solve(animation.displacements)
    log.info("ARKit: %d frames solved in %.1f ms (%d iterations), residual face %.2f mm, lips %.2f mm",
             animation.num_frames, fit.seconds * 1e3, fit.iterations, float(fit.residual_face_mm.mean()),
             float(fit.residual_lips_mm.mean()))
    return ArkitTrack(weights=fit.weights, fps=animation.fps, basis=basis, fit=fit, solver=solver.describe())


def arkit_paths(out_path: Path | str, files: tuple[str, ...] = tuple(ARKIT_FILES)) -> dict[str, Path]:
    """Where :func:`write_arkit` puts each file: ``out_path`` with each file's suffix."""
    out = Path(out_path)
    return {key: out.with_suffix(ARKIT_FILES[key]) for key in files}


def write_arkit(animation: Animation, out_path: Path | str, config: ArkitConfig | None = None) -> list[Path]:
    """Solve and write the ARKit files next to ``out_path`` (its suffix is replaced per file).

    Returns the written paths in the order ``json, csv, glb`` (those configured), then the WAV.
    """
    cfg = config or ArkitConfig()
    track = solve_animation(animation, cfg)
    targets = arkit_paths(out_path, cfg.files)
    paths: list[Path] = []
    extra: list[Path] = []
    for key, path in targets.items():
        path.parent.mkdir(parents=True, exist_ok=True)
        if key == "json":
            paths.append(write_json(track, path))
        elif key == "csv":
            paths.append(write_live_link_csv(track.weights, track.fps, path))
        else:
            glb, *rest = write_arkit_glb(animation, track, path, audio=cfg.audio)
            paths.append(glb)
            extra.extend(rest)
    return paths + extra


__all__ = ["ARKIT_FILES", "ARKIT_NAMES", "LIVE_LINK_FACE_COLUMNS", "NUM_SHAPES", "RIG_VERSION", "ArkitBasis",
           "ArkitConfig", "ArkitSolver", "ArkitTrack", "RigConfig", "SolveResult", "SolverConfig", "arkit_paths",
           "build_basis", "solve_animation", "solver_for", "write_arkit"]
