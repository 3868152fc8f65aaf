"""The topology interface: a fixed-connectivity face mesh with named regions in millimetres."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

#: Region names every topology provides.
REQUIRED_REGIONS = ("lips_outer", "lips_inner", "lips", "face", "eyes", "stable")


class TopologyError(ValueError):
    """A topology (or data claiming one) is malformed or does not match."""


def centre_lip_pairs(lip_pairs):
    """The three central rows of ``lip_pairs (K, 2)`` (numpy or torch): the pairs the lip gap averages."""
    mid = len(lip_pairs) // 2
    return lip_pairs[mid - 1 : mid + 2]


@dataclass(frozen=True)
class Topology:
    """A face mesh topology.

    Attributes:
        name: stable identifier stored in every artifact (e.g. ``"mediapipe468"``).
        template: ``(N, 3)`` float32 neutral face in mm; x to the subject's left, y up, z to the camera.
        triangles: ``(F, 3)`` int64 vertex indices, counter-clockwise seen from the camera.
        regions: name -> sorted int64 vertex index array. ``lips`` is the AVD-L set, ``face`` the AVD-F
            set (eyes excluded), ``stable`` the vertices for rigid alignment.
        lip_pairs: ``(K, 2)`` int64 (upper, lower) inner-lip partners for the lip loss and lip gap.
        landmarks: named single vertices (``nose_tip``, ``chin``, ``mouth_left`` ...).
    """

    name: str
    template: np.ndarray
    triangles: np.ndarray
    regions: dict[str, np.ndarray]
    lip_pairs: np.ndarray
    landmarks: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.template.ndim != 2 or self.template.shape[1] != 3:
            raise TopologyError(f"template must be (N, 3), got {self.template.shape}")
        if self.triangles.ndim != 2 or self.triangles.shape[1] != 3:
            raise TopologyError(f"triangles must be (F, 3), got {self.triangles.shape}")
        n = self.num_vertices
        if self.triangles.min() < 0 or self.triangles.max() >= n:
            raise TopologyError("triangle index out of range")
        missing = [r for r in REQUIRED_REGIONS if r not in self.regions]
        if missing:
            raise TopologyError(f"topology {self.name!r} lacks regions {missing}")
        for key, idx in self.regions.items():
            if idx.size == 0 or idx.min() < 0 or idx.max() >= n:
                raise TopologyError(f"region {key!r} is empty or out of range")

    @property
    def num_vertices(self) -> int:
        return int(self.template.shape[0])

    def check_vertices(self, array: np.ndarray, what: str = "array") -> None:
        """Raise TopologyError unless ``array`` is ``(..., N, 3)`` for this topology."""
        if array.ndim < 2 or array.shape[-2:] != (self.num_vertices, 3):
            raise TopologyError(
                f"{what} has shape {tuple(array.shape)}; topology {self.name!r} needs (..., {self.num_vertices}, 3)"
            )

    def edges(self) -> np.ndarray:
        """``(E, 2)`` unique undirected edges, sorted."""
        e = np.concatenate([self.triangles[:, [0, 1]], self.triangles[:, [1, 2]], self.triangles[:, [2, 0]]])
        return np.unique(np.sort(e, axis=1), axis=0)

    @property
    def centre_lip_pairs(self) -> np.ndarray:
        """``(3, 2)`` the central inner-lip pairs, whose mean vertical distance is the lip gap."""
        return centre_lip_pairs(self.lip_pairs)

    def lip_gap(self, vertices: np.ndarray) -> np.ndarray:
        """Inner-lip gap in mm: mean upper-minus-lower y over the central lip pairs.

        Args:
            vertices: ``(..., N, 3)`` positions (template + displacement).
        Returns:
            ``(...)`` gap in mm, about 0 when the lips touch.
        """
        centre = self.centre_lip_pairs
        up = vertices[..., centre[:, 0], 1]
        lo = vertices[..., centre[:, 1], 1]
        return (up - lo).mean(axis=-1)

    def save(self, path: Path) -> None:
        """Write the topology to one NPZ (for topologies built from user files, e.g. FLAME)."""
        arrays = {f"region_{k}": v for k, v in self.regions.items()}
        arrays.update({f"landmark_{k}": np.array(v) for k, v in self.landmarks.items()})
        np.savez(path, name=np.array(self.name), template=self.template, triangles=self.triangles,
                 lip_pairs=self.lip_pairs, **arrays)

    @classmethod
    def load(cls, path: Path) -> Topology:
        """Read a topology written by :meth:`save` (no pickles)."""
        with np.load(path, allow_pickle=False) as z:
            regions = {k[len("region_"):]: z[k].astype(np.int64) for k in z.files if k.startswith("region_")}
            marks = {k[len("landmark_"):]: int(z[k]) for k in z.files if k.startswith("landmark_")}
            return cls(name=str(z["name"]), template=z["template"].astype(np.float32),
                       triangles=z["triangles"].astype(np.int64), regions=regions,
                       lip_pairs=z["lip_pairs"].astype(np.int64), landmarks=marks)
