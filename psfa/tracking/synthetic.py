"""Ground-truth videos for validating the tracker: a real face photo warped by known motion.

A photograph that ships with scikit-image (``astronaut``) is tracked once in static mode; every
frame then moves its lower lip and jaw by a known 2D displacement and rotates the whole picture by
a known in-plane head rotation. The warp is piecewise affine over the face-mesh triangles (plus a
fan over the mouth opening, whose inner-lip vertices move); pixels outside the mesh follow the
rigid head motion, so the face boundary stays continuous (the jaw weights fade out before the face
oval). The known per-vertex displacement in mm (scale: the photo's interpupillary distance is
63 mm, the same convention as the tracker) and the rotation angle are returned with the frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from psfa.topology.mediapipe import IRIS_CENTRES, LANDMARKS, LIPS_INNER, MEAN_IPD_MM, NUM_VERTICES, read_triangles


@dataclass
class WarpedSequence:
    """Frames and their ground truth.

    Attributes:
        frames: ``(T, H, W, 3)`` uint8 RGB.
        displacement_px: ``(T, 468, 2)`` image-plane vertex displacement before the head rotation
            (x right, y down, pixels).
        angle_deg: ``(T,)`` in-plane head rotation, counter-clockwise as seen by the viewer.
        mm_per_px: ground-truth scale (63 mm / photo interpupillary distance in pixels).
        points_px: ``(468, 2)`` neutral vertex positions in the photo.
    """

    frames: np.ndarray
    displacement_px: np.ndarray
    angle_deg: np.ndarray
    mm_per_px: float
    points_px: np.ndarray


def photo_landmarks(image: np.ndarray) -> np.ndarray:
    """``(478, 3)`` pixel-unit landmarks (x right, y down, z at x scale) of the one face in ``image``."""
    import mediapipe as mp

    with mp.solutions.face_mesh.FaceMesh(static_image_mode=True, refine_landmarks=True, max_num_faces=1) as fm:
        res = fm.process(image)
    if not res.multi_face_landmarks:
        raise RuntimeError("no face in the photograph")
    h, w = image.shape[:2]
    lm = np.array([[p.x * w, p.y * h, p.z * w] for p in res.multi_face_landmarks[0].landmark])
    return lm


def jaw_weights(points: np.ndarray) -> np.ndarray:
    """``(468,)`` how much each vertex follows the lower lip: 1 at the lower lip, 0 above the upper
    inner lip and beyond 75% of the lip-to-chin distance (so the face oval stays put)."""
    lower = points[LANDMARKS["lower_lip_inner"]]
    upper_y = points[LANDMARKS["upper_lip_inner"], 1]
    reach = 0.75 * np.linalg.norm(points[LANDMARKS["chin"]] - lower)
    d = np.linalg.norm(points - lower, axis=1)
    w = np.clip(1.0 - d / reach, 0.0, 1.0) ** 0.5
    w[points[:, 1] <= upper_y + 0.5] = 0.0
    return w


def _rotation_about(centre: np.ndarray, angle_deg: float) -> np.ndarray:
    """``(2, 3)`` image-space affine rotating counter-clockwise on screen about ``centre``."""
    a = np.radians(angle_deg)
    # y points down in images, so a counter-clockwise turn on screen is R(-a) in image coordinates
    r = np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]])
    return np.hstack([r, (centre - r @ centre)[:, None]])


def _affine_from(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """``(K, 2, 3)`` affines mapping each destination triangle ``dst (K, 3, 2)`` onto ``src``."""
    ones = np.ones((len(dst), 3, 1))
    a = np.concatenate([dst, ones], axis=2)  # (K, 3, 3)
    return np.transpose(np.linalg.solve(a, src), (0, 2, 1))


def warp_frame(image: np.ndarray, points: np.ndarray, triangles: np.ndarray, moved: np.ndarray,
               rigid: np.ndarray) -> np.ndarray:
    """Warp ``image`` so that ``points (V, 2)`` land on ``moved (V, 2)``, triangle by triangle;
    pixels outside all triangles follow the ``rigid`` ``(2, 3)`` affine."""
    import cv2

    h, w = image.shape[:2]
    ids = np.zeros((h, w), np.int32)
    for k, tri in enumerate(triangles):
        cv2.fillConvexPoly(ids, np.round(moved[tri] * 16).astype(np.int32), (k + 1,), lineType=cv2.LINE_8, shift=4)
    aff = _affine_from(points[triangles], moved[triangles])  # dest -> source
    inv_rigid = cv2.invertAffineTransform(rigid)
    all_aff = np.concatenate([inv_rigid[None], aff])
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    m = all_aff[ids]
    map_x = (m[..., 0, 0] * xx + m[..., 0, 1] * yy + m[..., 0, 2]).astype(np.float32)
    map_y = (m[..., 1, 0] * xx + m[..., 1, 1] * yy + m[..., 1, 2]).astype(np.float32)
    return cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def warped_astronaut(num_frames: int = 60, fps: float = 25.0, lip_px: float = 14.0, max_angle_deg: float = 8.0,
                     upscale: int = 2, still: bool = False) -> WarpedSequence:
    """The astronaut's face (a 256 px crop, upscaled) with a known lip/jaw motion and head roll.

    The lower lip opens as ``lip_px * max(0, sin(2 pi t))`` (half of the frames closed), the head
    rolls by ``max_angle_deg * sin(2 pi 0.4 t)`` about the nose. ``still=True`` gives the
    unmoved photo in every frame (for jitter measurements).
    """
    import cv2
    import skimage.data

    crop = skimage.data.astronaut()[0:256, 96:352]
    image = cv2.resize(crop, None, fx=upscale, fy=upscale, interpolation=cv2.INTER_CUBIC)
    lm = photo_landmarks(image)
    pts = lm[:NUM_VERTICES, :2]
    k = MEAN_IPD_MM / float(np.linalg.norm(lm[IRIS_CENTRES[0]] - lm[IRIS_CENTRES[1]]))
    inner = np.array(LIPS_INNER)
    # control mesh: the face-mesh triangles plus a fan over the mouth opening around its centre
    centre_idx = len(pts)
    fan = np.array([[inner[i], inner[(i + 1) % len(inner)], centre_idx] for i in range(len(inner))])
    tris = np.concatenate([read_triangles(), fan])
    wts = jaw_weights(pts)
    t = np.arange(num_frames) / fps
    amp = np.zeros(num_frames) if still else lip_px * np.maximum(0.0, np.sin(2 * np.pi * 1.0 * t))
    ang = np.zeros(num_frames) if still else max_angle_deg * np.sin(2 * np.pi * 0.4 * t)
    nose = pts[LANDMARKS["nose_tip"]]
    frames, disp = [], []
    for a, th in zip(amp, ang):
        d = np.zeros_like(pts)
        d[:, 1] = a * wts
        src = np.vstack([pts, pts[inner].mean(axis=0)])
        moved = np.vstack([pts + d, (pts[inner] + d[inner]).mean(axis=0)])
        rigid = _rotation_about(nose, th)
        moved = moved @ rigid[:, :2].T + rigid[:, 2]
        frames.append(image if (still or (a == 0 and th == 0)) else warp_frame(image, src, tris, moved, rigid))
        disp.append(d)
    return WarpedSequence(frames=np.stack(frames), displacement_px=np.stack(disp), angle_deg=ang,
                          mm_per_px=k, points_px=pts)
