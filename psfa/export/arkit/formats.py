"""ARKit outputs of an animation: JSON weights, a Live Link Face CSV, and a GLB with ARKit-named morph targets.

* JSON (``psfa-arkit`` v1): ``names`` (the 52, Apple's order), ``fps``, ``frames``, ``weights``
  (``T x 52`` in [0, 1]), the fit's residual in mm per frame and in summary, the rig and solver.
* CSV: the column layout of a Live Link Face recording (``Timecode, BlendShapeCount``, the 52
  shapes in Live Link Face's order with capitalised names, then ``HeadYaw ... RightEyeRoll``).
  ``Timecode`` is ``HH:MM:SS:FF.fff`` (frame within the second at the animation's rate, then the
  sub-frame fraction); ``BlendShapeCount`` is 61 as the app writes it. psfa animations have the head
  pose removed and no gaze, so the nine rotation columns are 0.
* GLB: the identity mesh with the 52 rig shapes as morph targets named by ``mesh.extras.targetNames``
  (the glTF convention engines bind by name) and the solved weights as its animation; see
  :mod:`psfa.export.gltf` for the layout.
"""

from __future__ import annotations

import csv
import io
import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from psfa.export.animation import Animation, AnimationError
from psfa.export.arkit.names import (
    ARKIT_NAMES,
    INDEX,
    LIVE_LINK_FACE_COLUMNS,
    LIVE_LINK_FACE_ROTATIONS,
    LIVE_LINK_FACE_SHAPES,
    NUM_SHAPES,
    live_link_face_name,
)
from psfa.export.arkit.rig import ArkitBasis
from psfa.export.arkit.solver import SolveResult
from psfa.export.gltf import GlbConfig, build_gltf, glb_bytes
from psfa.export.morph import MorphBasis
from psfa.export.wav import write_wav

log = logging.getLogger(__name__)

JSON_FORMAT = "psfa-arkit"
JSON_VERSION = 1
#: ``BlendShapeCount`` as Live Link Face writes it (52 shapes + 9 rotations).
LIVE_LINK_FACE_COUNT = 61


@dataclass(frozen=True)
class ArkitTrack:
    """Solved ARKit weights of one animation, ready to write.

    Attributes:
        weights: ``(T, 52)`` float32 in [0, 1], :data:`ARKIT_NAMES` order.
        fps: frame rate.
        basis: the rig the weights drive (on the animation's identity mesh).
        fit: the solver's result (residuals per frame).
        solver: the solver's description (configuration, conditioning).
    """

    weights: np.ndarray
    fps: float
    basis: ArkitBasis
    fit: SolveResult
    solver: dict

    @property
    def num_frames(self) -> int:
        return int(self.weights.shape[0])

    def to_json(self) -> dict:
        return {
            "format": JSON_FORMAT, "version": JSON_VERSION, "names": list(ARKIT_NAMES), "fps": self.fps,
            "frames": self.num_frames, "duration_s": round(self.num_frames / self.fps, 6),
            "topology": self.basis.topology, "basis": self.basis.version,
            "weights": np.round(self.weights.astype(np.float64), 5).tolist(),
            "residual_mm": {"face": np.round(self.fit.residual_face_mm.astype(np.float64), 4).tolist(),
                            "lips": np.round(self.fit.residual_lips_mm.astype(np.float64), 4).tolist()},
            "fit": self.fit.summary(), "solver": self.solver,
        }


def write_json(track: ArkitTrack, path: Path | str) -> Path:
    """Write the JSON weights file. Returns the path."""
    path = Path(path)
    path.write_text(json.dumps(track.to_json(), separators=(",", ":")), encoding="utf-8")
    return path


def read_json(path: Path | str) -> tuple[np.ndarray, float]:
    """``(T, 52)`` weights and fps from a JSON written by :func:`write_json` (names may be in any order)."""
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
        names, weights, fps = doc["names"], np.asarray(doc["weights"], np.float32), float(doc["fps"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise AnimationError(f"{path}: not an ARKit weights JSON ({exc})") from exc
    if weights.ndim != 2 or weights.shape[1] != len(names):
        raise AnimationError(f"{path}: weights must be (T, {len(names)}), got {weights.shape}")
    out = np.zeros((len(weights), NUM_SHAPES), np.float32)
    for j, name in enumerate(names):
        if name in INDEX:
            out[:, INDEX[name]] = weights[:, j]
    return out, fps


def timecode(frame: int, fps: float) -> str:
    """Live Link Face timecode ``HH:MM:SS:FF.fff`` of ``frame`` at ``fps`` (from 00:00:00:00.000)."""
    rate = max(1, int(round(fps)))
    t = frame / fps
    whole = int(np.floor(t + 1e-9))
    sub = (t - whole) * rate
    ff = int(np.floor(sub + 1e-6))
    frac = max(0.0, sub - ff)
    h, rem = divmod(whole, 3600)
    m, s = divmod(rem, 60)
    return f"{h:02d}:{m:02d}:{s:02d}:{ff:02d}.{int(round(frac * 1000)) % 1000:03d}"


def write_live_link_csv(weights: np.ndarray, fps: float, path: Path | str) -> Path:
    """Write ``(T, 52)`` weights (:data:`ARKIT_NAMES` order) as a Live Link Face CSV. Returns the path."""
    w = np.asarray(weights, np.float64)
    if w.ndim != 2 or w.shape[1] != NUM_SHAPES:
        raise AnimationError(f"weights must be (T, {NUM_SHAPES}), got {w.shape}")
    order = [INDEX[n[0].lower() + n[1:]] for n in LIVE_LINK_FACE_SHAPES]
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(LIVE_LINK_FACE_COLUMNS)
    zeros = ["0"] * len(LIVE_LINK_FACE_ROTATIONS)
    for k, row in enumerate(w[:, order]):
        writer.writerow([timecode(k, fps), LIVE_LINK_FACE_COUNT, *(f"{x:.6f}" for x in row), *zeros])
    path = Path(path)
    path.write_text(buf.getvalue(), encoding="utf-8")
    return path


def read_live_link_csv(path: Path | str) -> np.ndarray:
    """``(T, 52)`` weights in :data:`ARKIT_NAMES` order from a Live Link Face CSV (columns by name)."""
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.reader(f))
    except (OSError, UnicodeDecodeError) as exc:
        raise AnimationError(f"{path}: cannot read the CSV ({exc})") from exc
    if not rows:
        raise AnimationError(f"{path}: empty CSV")
    header = rows[0]
    col = {name: j for j, name in enumerate(header)}
    missing = [live_link_face_name(n) for n in ARKIT_NAMES if live_link_face_name(n) not in col]
    if missing:
        raise AnimationError(f"{path}: not a Live Link Face CSV (missing columns {missing[:3]} ...)")
    try:
        return np.asarray([[float(r[col[live_link_face_name(n)]]) for n in ARKIT_NAMES] for r in rows[1:] if r],
                          np.float32).reshape(-1, NUM_SHAPES)
    except (ValueError, IndexError) as exc:
        raise AnimationError(f"{path}: malformed row ({exc})") from exc


def write_arkit_glb(animation: Animation, track: ArkitTrack, path: Path | str, audio: bool = True) -> list[Path]:
    """Write a GLB whose 52 morph targets are the ARKit rig (named by ``mesh.extras.targetNames``)
    driven by the solved weights; ``<stem>.wav`` beside it when ``audio`` and the animation has audio."""
    path = Path(path)
    if track.basis.num_vertices != animation.num_vertices:
        raise AnimationError(f"the ARKit basis has {track.basis.num_vertices} vertices, the animation "
                             f"{animation.num_vertices}")
    fit = track.fit
    morph = MorphBasis(targets=track.basis.shapes, weights=track.weights.astype(np.float32),
                       error_mean=float(fit.residual_face_mm.mean()), error_max=float(fit.residual_face_mm.max()),
                       explained=float("nan"))
    paths = [path]
    audio_uri = None
    if audio and animation.audio is not None:
        wav = path.with_suffix(".wav")
        write_wav(wav, animation.audio, animation.sample_rate)
        audio_uri = wav.name
        paths.append(wav)
    doc, blob = build_gltf(animation, morph, GlbConfig(num_targets=NUM_SHAPES, audio=audio), audio_uri,
                           list(ARKIT_NAMES), f"ARKit-52 ({track.basis.version}), solved weights in [0, 1]",
                           asset_extras={"arkit": {"basis": track.basis.version, "fit": fit.summary()}})
    path.write_bytes(glb_bytes(doc, blob))
    return paths
