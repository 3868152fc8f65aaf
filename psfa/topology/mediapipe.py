"""The default topology: MediaPipe Face Mesh (468 vertices, 852 triangles).

Triangles are read from the source of ``mediapipe.python.solutions.face_mesh_connections``: its
``FACEMESH_TESSELATION`` literal lists edges three by three in triangle order (the frozenset itself
loses that order). The neutral template is measured, not vendored: face mesh runs on scikit-image's
``astronaut`` photograph and the result is scaled so that the interpupillary distance (iris centres,
landmarks 468 and 473) equals :data:`MEAN_IPD_MM`.
"""

from __future__ import annotations

import ast
import functools
import importlib.util
import logging

import numpy as np

from psfa.topology.base import Topology, TopologyError

log = logging.getLogger(__name__)

NAME = "mediapipe468"
NUM_VERTICES = 468

#: Mean adult interpupillary distance in mm (Dodgson 2004, 63.4 mm over ~4000 adults; rounded).
MEAN_IPD_MM = 63.0

LANDMARKS = {
    "nose_tip": 1, "forehead": 10, "chin": 152, "mouth_right": 61, "mouth_left": 291,
    "upper_lip_outer": 0, "lower_lip_outer": 17, "upper_lip_inner": 13, "lower_lip_inner": 14,
    "right_eye_outer": 33, "left_eye_outer": 263, "right_eye_inner": 133, "left_eye_inner": 362,
    "right_cheek": 234, "left_cheek": 454,
}
IRIS_CENTRES = (468, 473)  # refined mode only: subject's right, subject's left

# Outer and inner lip contours in order (from the right mouth corner along the lower lip, back along
# the upper lip), read from FACEMESH_LIPS.
LIPS_OUTER = (61, 146, 91, 181, 84, 17, 314, 405, 321, 375, 291, 409, 270, 269, 267, 0, 37, 39, 40, 185)
LIPS_INNER = (78, 95, 88, 178, 87, 14, 317, 402, 318, 324, 308, 415, 310, 311, 312, 13, 82, 81, 80, 191)
#: (upper, lower) partners on the inner lip contour, right to left, mouth corners excluded.
LIP_PAIRS = ((191, 95), (80, 88), (81, 178), (82, 87), (13, 14), (312, 317), (311, 402), (310, 318), (415, 324))


def _connections_module_source() -> str:
    spec = importlib.util.find_spec("mediapipe.python.solutions.face_mesh_connections")
    if spec is None or spec.origin is None:
        raise TopologyError("mediapipe is not installed (pip install mediapipe==0.10.21)")
    with open(spec.origin, encoding="utf-8") as f:
        return f.read()


def _literal_edges(tree: ast.Module, name: str) -> list[tuple[int, int]]:
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == name for t in node.targets):
            call = node.value
            if isinstance(call, ast.Call) and call.args:
                return [tuple(e) for e in ast.literal_eval(call.args[0])]
    raise TopologyError(f"{name} literal not found in mediapipe's face_mesh_connections")


def read_triangles() -> np.ndarray:
    """``(852, 3)`` triangles from the tessellation literal, in source order."""
    edges = _literal_edges(ast.parse(_connections_module_source()), "FACEMESH_TESSELATION")
    if len(edges) % 3:
        raise TopologyError("tessellation literal is not a list of edge triples")
    tris = []
    for k in range(0, len(edges), 3):
        (a, b), (b2, c), (c2, a2) = edges[k : k + 3]
        if b != b2 or c != c2 or a != a2:
            raise TopologyError(f"edges {k}..{k + 2} do not close a triangle")
        tris.append((a, b, c))
    return np.asarray(tris, dtype=np.int64)


def region_vertices(name: str) -> np.ndarray:
    """Sorted vertex indices of a ``FACEMESH_*`` connection set, e.g. ``"LEFT_EYE"``."""
    edges = _literal_edges(ast.parse(_connections_module_source()), f"FACEMESH_{name}")
    return np.unique(np.asarray(edges, dtype=np.int64))


def landmarks_to_points(landmarks: np.ndarray, width: int, height: int) -> np.ndarray:
    """MediaPipe normalised landmarks -> right-handed points in pixels (x right, y up, z to camera).

    Args:
        landmarks: ``(..., L, 3)`` normalised x, y (image fractions) and z (relative depth, x scale).
    Returns:
        ``(..., L, 3)`` float64 in pixel units.
    """
    out = np.empty(landmarks.shape, dtype=np.float64)
    out[..., 0] = landmarks[..., 0] * width
    out[..., 1] = -landmarks[..., 1] * height
    out[..., 2] = -landmarks[..., 2] * width
    return out


def frontal_frame(points: np.ndarray) -> np.ndarray:
    """Rotation ``(3, 3)`` whose rows are the face's x (to its left), y (up) and z (to camera) axes."""
    x = points[LANDMARKS["left_eye_outer"]] - points[LANDMARKS["right_eye_outer"]]
    x /= np.linalg.norm(x)
    y = points[LANDMARKS["forehead"]] - points[LANDMARKS["chin"]]
    y -= x * (x @ y)
    y /= np.linalg.norm(y)
    return np.stack([x, y, np.cross(x, y)])


def _photo_landmarks() -> tuple[np.ndarray, int, int]:
    import mediapipe as mp
    import skimage.data

    image = skimage.data.astronaut()
    with mp.solutions.face_mesh.FaceMesh(static_image_mode=True, refine_landmarks=True, max_num_faces=1) as fm:
        result = fm.process(image)
    if not result.multi_face_landmarks:
        raise TopologyError("face mesh found no face in the template photograph")
    lm = np.array([[p.x, p.y, p.z] for p in result.multi_face_landmarks[0].landmark])
    return lm, image.shape[1], image.shape[0]


#: Inner-lip gap of the neutral template after :func:`close_mouth` (relaxed, lips just apart).
NEUTRAL_LIP_GAP_MM = 0.5


def close_mouth(template: np.ndarray, target_gap: float = NEUTRAL_LIP_GAP_MM) -> np.ndarray:
    """Raise the lower face so the inner-lip gap becomes ``target_gap`` (the photo smiles, mouth open).

    The shift is full from the lower inner lip down to the chin, blends linearly to zero between the
    lower inner lip and the upper inner lip (or the mouth corners when lower), and fades out sideways from the mouth corners
    to the cheeks, which is roughly how the jaw carries the lower face. Returns a new ``(N, 3)`` array.
    """
    t = template.astype(np.float64).copy()
    centre = np.asarray(LIP_PAIRS[3:6])
    gap = float((t[centre[:, 0], 1] - t[centre[:, 1], 1]).mean())
    shift = gap - target_gap
    if shift <= 0:
        return template.copy()
    y_corner = 0.5 * (t[LANDMARKS["mouth_left"], 1] + t[LANDMARKS["mouth_right"], 1])
    y_top = min(y_corner, float(t[centre[:, 0], 1].min()))  # the upper lip never moves
    y_lower = float(t[centre[:, 1], 1].max())
    wy = np.clip((y_top - t[:, 1]) / max(y_top - y_lower, 1e-6), 0.0, 1.0)
    x_corner = 0.5 * abs(t[LANDMARKS["mouth_left"], 0] - t[LANDMARKS["mouth_right"], 0])
    x_side = 0.5 * abs(t[LANDMARKS["left_cheek"], 0] - t[LANDMARKS["right_cheek"], 0])
    wx = np.clip((x_side - np.abs(t[:, 0])) / max(x_side - x_corner, 1e-6), 0.0, 1.0)
    t[:, 1] += shift * wy * wx
    return t.astype(template.dtype)


def _inside_polygon(points_xy: np.ndarray, polygon_xy: np.ndarray, radius: float) -> np.ndarray:
    from matplotlib.path import Path as MplPath

    return MplPath(polygon_xy).contains_points(points_xy, radius=radius)


def _build_regions(template: np.ndarray) -> dict[str, np.ndarray]:
    n = template.shape[0]
    outer = np.array(LIPS_OUTER)
    inner = np.array(LIPS_INNER)
    # Lip region (AVD-L): vertices inside the outer lip contour, widened by 3 mm; the contour is
    # counter-clockwise or clockwise depending on the face, so test both radius signs.
    poly = template[outer, :2]
    inside = _inside_polygon(template[:, :2], poly, 3.0) | _inside_polygon(template[:, :2], poly, -3.0)
    lips = np.union1d(np.flatnonzero(inside), np.union1d(outer, inner))
    eyes = np.union1d(region_vertices("LEFT_EYE"), region_vertices("RIGHT_EYE"))
    brows = np.union1d(region_vertices("LEFT_EYEBROW"), region_vertices("RIGHT_EYEBROW"))
    face = np.setdiff1d(np.arange(n), eyes)
    # Stable vertices: the forehead above the eyebrows (2 mm margin) and the nose ridge; none of them
    # moves with the jaw, the lips, the eyelids or the eyebrows.
    brow_top = template[brows, 1].max()
    forehead = np.flatnonzero(template[:, 1] > brow_top + 2.0)
    nose = region_vertices("NOSE")
    stable = np.setdiff1d(np.union1d(forehead, nose), np.union1d(brows, eyes))
    return {
        "lips_outer": np.sort(outer), "lips_inner": np.sort(inner), "lips": lips,
        "face": face, "eyes": eyes, "eyebrows": brows, "stable": stable,
        "oval": region_vertices("FACE_OVAL"),
    }


@functools.cache
def mediapipe_topology() -> Topology:
    """The default topology (built once per process, about 1 s)."""
    triangles = read_triangles()
    lm, w, h = _photo_landmarks()
    pts = landmarks_to_points(lm, w, h)
    ipd_px = np.linalg.norm(pts[IRIS_CENTRES[0]] - pts[IRIS_CENTRES[1]])
    pts = pts[:NUM_VERTICES] * (MEAN_IPD_MM / ipd_px)
    rot = frontal_frame(pts)
    pts = (pts - pts[LANDMARKS["nose_tip"]]) @ rot.T
    template = close_mouth(pts.astype(np.float32))
    # Orient every triangle counter-clockwise seen from +z (the camera).
    v = template[triangles]
    normals_z = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])[:, 2]
    if np.median(normals_z) < 0:
        triangles = triangles[:, [0, 2, 1]]
    topo = Topology(name=NAME, template=template, triangles=triangles, regions=_build_regions(template),
                    lip_pairs=np.asarray(LIP_PAIRS, dtype=np.int64), landmarks=dict(LANDMARKS))
    log.debug("built %s: %d vertices, %d triangles", NAME, topo.num_vertices, len(triangles))
    return topo
