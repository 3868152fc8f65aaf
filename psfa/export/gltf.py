"""glTF 2.0 binary (``.glb``): the identity mesh, morph targets and a ``weights`` animation.

Layout: one node, one mesh with one triangle primitive (``POSITION``, ``NORMAL``, indices, a skin
material), ``K`` morph targets from :func:`psfa.export.morph.morph_basis` named in
``mesh.extras.targetNames``, and one animation whose LINEAR sampler holds a key per frame at
``k / fps`` plus a final hold key at ``T / fps``, so the animation lasts exactly as long as the
sequence (and its audio). Units are metres (glTF's convention; the animation is in mm), +Y up, the
face looks down +Z. The audio, when present, is written alongside as ``<name>.wav`` and named in
``asset.extras.audio``.
"""

from __future__ import annotations

import json
import logging
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import psfa
from psfa.export.animation import Animation, AnimationError
from psfa.export.morph import MorphBasis, morph_basis, project_onto
from psfa.export.wav import write_wav
from psfa.geometry import vertex_normals

log = logging.getLogger(__name__)

MM_TO_M = 1e-3
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_FLOAT, _UNSIGNED_SHORT, _UNSIGNED_INT = 5126, 5123, 5125


@dataclass(frozen=True)
class GlbConfig:
    """Attributes:
        num_targets: morph targets (PCA components of the sequence), capped by its rank.
        audio: write the animation's audio as a WAV file beside the GLB.
        skin: base colour of the material (linear RGB).
    """

    num_targets: int = 50
    audio: bool = True
    skin: tuple[float, float, float] = (0.62, 0.40, 0.32)

    def __post_init__(self) -> None:
        if self.num_targets < 1:
            raise ValueError(f"num_targets must be at least 1, got {self.num_targets}")


class _BinaryBuilder:
    """Collects buffer views and accessors into one 4-byte aligned binary chunk."""

    def __init__(self) -> None:
        self.chunks: list[bytes] = []
        self.length = 0
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def add(self, array: np.ndarray, accessor_type: str, component: int, target: int | None = None,
            min_max: bool = False) -> int:
        data = np.ascontiguousarray(array).tobytes()
        view = {"buffer": 0, "byteOffset": self.length, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        self.views.append(view)
        pad = (-len(data)) % 4
        self.chunks.append(data + b"\0" * pad)
        self.length += len(data) + pad
        width = {"SCALAR": 1, "VEC3": 3}[accessor_type]
        acc = {"bufferView": len(self.views) - 1, "componentType": component,
               "count": int(array.size // width), "type": accessor_type}
        if min_max:
            flat = array.reshape(-1, width)
            acc["min"] = [float(x) for x in flat.min(axis=0)]
            acc["max"] = [float(x) for x in flat.max(axis=0)]
        self.accessors.append(acc)
        return len(self.accessors) - 1

    def blob(self) -> bytes:
        return b"".join(self.chunks)


def build_gltf(animation: Animation, basis: MorphBasis, config: GlbConfig, audio_uri: str | None,
               target_names: list[str] | None = None,
               basis_kind: str = "uncentred PCA of the sequence",
               asset_extras: dict | None = None) -> tuple[dict, bytes]:
    """The glTF JSON document and its binary buffer (``asset_extras`` are merged into ``asset.extras``)."""
    b = _BinaryBuilder()
    ident = (animation.identity * MM_TO_M).astype(np.float32)
    pos = b.add(ident, "VEC3", _FLOAT, _ARRAY_BUFFER, min_max=True)
    nrm = b.add(vertex_normals(ident, animation.triangles).astype(np.float32), "VEC3", _FLOAT, _ARRAY_BUFFER)
    big = animation.num_vertices > 65535
    idx = b.add(animation.triangles.astype(np.uint32 if big else np.uint16).reshape(-1), "SCALAR",
                _UNSIGNED_INT if big else _UNSIGNED_SHORT, _ELEMENT_ARRAY_BUFFER, min_max=False)
    targets = [{"POSITION": b.add((t * MM_TO_M).astype(np.float32), "VEC3", _FLOAT, _ARRAY_BUFFER, min_max=True)}
               for t in basis.targets]
    t_frames = animation.num_frames
    times = (np.arange(t_frames + 1, dtype=np.float64) / animation.fps).astype(np.float32)
    weights = np.concatenate([basis.weights, basis.weights[-1:]], axis=0).astype(np.float32)  # hold the last frame
    t_in = b.add(times, "SCALAR", _FLOAT, min_max=True)
    w_out = b.add(weights.reshape(-1), "SCALAR", _FLOAT)
    names = list(target_names) if target_names else [f"pc{k + 1:02d}" for k in range(basis.num_targets)]
    extras = {"fps": animation.fps, "frames": t_frames, "topology": animation.topology, "units": "m",
              "source_units": "mm", "morph_basis": basis_kind,
              "pca_error_mean_mm": round(basis.error_mean, 6), "pca_error_max_mm": round(basis.error_max, 6)}
    extras.update(asset_extras or {})
    if audio_uri is not None:
        extras["audio"] = audio_uri
        extras["audio_sample_rate"] = animation.sample_rate
    doc = {
        "asset": {"version": "2.0", "generator": f"psfa {psfa.__version__}", "extras": extras},
        "scene": 0,
        "scenes": [{"name": "psfa", "nodes": [0]}],
        "nodes": [{"name": "face", "mesh": 0}],
        "materials": [{"name": "skin", "doubleSided": True,
                       "pbrMetallicRoughness": {"baseColorFactor": [*config.skin, 1.0], "metallicFactor": 0.0,
                                                "roughnessFactor": 0.7}}],
        "meshes": [{"name": "face", "weights": [0.0] * basis.num_targets, "extras": {"targetNames": names},
                    "primitives": [{"attributes": {"POSITION": pos, "NORMAL": nrm}, "indices": idx, "material": 0,
                                    "mode": 4, "targets": targets}]}],
        "animations": [{"name": "speech", "samplers": [{"input": t_in, "output": w_out, "interpolation": "LINEAR"}],
                        "channels": [{"sampler": 0, "target": {"node": 0, "path": "weights"}}]}],
        "accessors": b.accessors,
        "bufferViews": b.views,
        "buffers": [{"byteLength": b.length}],
    }
    return doc, b.blob()


def glb_bytes(doc: dict, blob: bytes) -> bytes:
    """Pack a glTF JSON document and its buffer into the GLB container."""
    js = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    js += b" " * ((-len(js)) % 4)
    blob += b"\0" * ((-len(blob)) % 4)
    total = 12 + 8 + len(js) + 8 + len(blob)
    return b"".join([struct.pack("<III", 0x46546C67, 2, total), struct.pack("<II", len(js), 0x4E4F534A), js,
                     struct.pack("<II", len(blob), 0x004E4942), blob])


def read_glb(path: Path | str) -> tuple[dict, bytes]:
    """Split a GLB into its JSON document and binary chunk (for tests and tools)."""
    data = Path(path).read_bytes()
    magic, version, total = struct.unpack_from("<III", data, 0)
    if magic != 0x46546C67 or version != 2 or total != len(data):
        raise AnimationError(f"{path}: not a glTF 2.0 binary")
    js_len, _ = struct.unpack_from("<II", data, 12)
    doc = json.loads(data[20:20 + js_len])
    bin_len, _ = struct.unpack_from("<II", data, 20 + js_len)
    return doc, data[28 + js_len:28 + js_len + bin_len]


def accessor_array(doc: dict, blob: bytes, index: int) -> np.ndarray:
    """The data of accessor ``index`` as ``(count,)`` or ``(count, 3)``."""
    acc = doc["accessors"][index]
    view = doc["bufferViews"][acc["bufferView"]]
    dtype = {_FLOAT: np.float32, _UNSIGNED_SHORT: np.uint16, _UNSIGNED_INT: np.uint32}[acc["componentType"]]
    width = {"SCALAR": 1, "VEC3": 3}[acc["type"]]
    arr = np.frombuffer(blob, dtype=dtype, count=acc["count"] * width, offset=view["byteOffset"])
    return arr.reshape(acc["count"], 3) if width == 3 else arr


def write_glb(animation: Animation, out_path: Path | str, config: GlbConfig | None = None,
              targets: np.ndarray | None = None, target_names: list[str] | None = None) -> list[Path]:
    """Write ``out_path`` (and ``<stem>.wav`` beside it when there is audio). Returns the paths.

    Args:
        targets: optional ``(K, N, 3)`` mm morph targets to use instead of the sequence's PCA (e.g.
            the decoder's expression basis); the weights are their least-squares fit per frame.
        target_names: names for ``targets`` (default ``pc01`` ...).
    """
    cfg = config or GlbConfig()
    out = Path(out_path)
    if targets is not None:
        try:
            basis = project_onto(animation.displacements, np.asarray(targets))
        except ValueError as exc:
            raise AnimationError(str(exc)) from exc
    else:
        basis = morph_basis(animation.displacements, cfg.num_targets)
    if target_names is not None and len(target_names) != basis.num_targets:
        raise AnimationError(f"{len(target_names)} target names for {basis.num_targets} targets")
    log.info("glb: %d morph targets, PCA error mean %.4f mm, max %.4f mm (%.5f%% of the energy)",
             basis.num_targets, basis.error_mean, basis.error_max, 100 * basis.explained)
    paths = [out]
    audio_uri = None
    if cfg.audio and animation.audio is not None:
        wav = out.with_suffix(".wav")
        write_wav(wav, animation.audio, animation.sample_rate)
        audio_uri = wav.name
        paths.append(wav)
    kind = "given targets, least-squares weights" if targets is not None else "uncentred PCA of the sequence"
    doc, blob = build_gltf(animation, basis, cfg, audio_uri, target_names, kind)
    out.write_bytes(glb_bytes(doc, blob))
    return paths
