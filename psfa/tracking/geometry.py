"""Rigid geometry: metric scale, weighted similarity Procrustes, head pose matrices.

Conventions: camera space is MediaPipe's image space made right-handed and metric,
``landmarks_to_points(...) * mm_per_px`` (x right, y up, z towards the camera, origin at the image's
top-left corner, weak perspective); identity space is the topology template's (x to the subject's
left, y up, z to the camera, mm, nose tip near the origin).
"""

from __future__ import annotations

import numpy as np

from psfa.topology.mediapipe import IRIS_CENTRES, MEAN_IPD_MM


def interpupillary_px(points: np.ndarray) -> np.ndarray:
    """``(..., 478, 3)`` refined points -> ``(...)`` 3D distance between the iris centres."""
    return np.linalg.norm(points[..., IRIS_CENTRES[0], :] - points[..., IRIS_CENTRES[1], :], axis=-1)


def mm_per_pixel(points: np.ndarray) -> float:
    """Global metric scale: the median interpupillary distance over frames is :data:`MEAN_IPD_MM`.

    Args:
        points: ``(T, 478, 3)`` pixel-unit points of tracked frames.
    """
    ipd = float(np.median(interpupillary_px(points)))
    if not np.isfinite(ipd) or ipd <= 0:
        raise ValueError("cannot measure the interpupillary distance")
    return MEAN_IPD_MM / ipd


def similarity_fit(src: np.ndarray, dst: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weighted least-squares similarity (Umeyama) per frame: ``dst ~ s * R @ src + t``.

    Args:
        src: ``(T, K, 3)`` points per frame.
        dst: ``(K, 3)`` or ``(T, K, 3)`` targets.
        weights: ``(K,)`` or ``(T, K)`` non-negative weights.
    Returns:
        ``s (T,)``, ``R (T, 3, 3)`` proper rotations, ``t (T, 3)``.
    """
    src = np.asarray(src, np.float64)
    dst = np.broadcast_to(np.asarray(dst, np.float64), src.shape)
    w = np.broadcast_to(np.asarray(weights, np.float64), src.shape[:2])
    w = w / w.sum(axis=1, keepdims=True)
    mu_s = np.einsum("tk,tkd->td", w, src)
    mu_d = np.einsum("tk,tkd->td", w, dst)
    xs = src - mu_s[:, None]
    xd = dst - mu_d[:, None]
    cov = np.einsum("tk,tki,tkj->tij", w, xd, xs)
    u, sig, vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(u @ vt))
    fix = np.ones((len(src), 3))
    fix[:, 2] = d
    rot = u @ (fix[:, :, None] * vt)
    var_s = np.einsum("tk,tkd->t", w, xs**2)
    scale = (sig * fix).sum(axis=1) / var_s
    trans = mu_d - scale[:, None] * np.einsum("tij,tj->ti", rot, mu_s)
    return scale, rot, trans


def apply_similarity(points: np.ndarray, scale: np.ndarray, rot: np.ndarray, trans: np.ndarray) -> np.ndarray:
    """``(T, L, 3)`` -> ``s * R @ p + t`` per frame."""
    return scale[:, None, None] * np.einsum("tij,tlj->tli", rot, points) + trans[:, None, :]


def robust_align(points: np.ndarray, reference: np.ndarray, idx: np.ndarray, iterations: int = 3
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Align frames to a reference on vertices ``idx`` by iteratively reweighted similarity Procrustes.

    The weights are Cauchy weights of each vertex's residual, ``1 / (1 + (r / c)^2)`` with ``c`` 2x
    the frame's median residual, so a few badly tracked stable vertices do not tilt the head.

    Args:
        points: ``(T, L, 3)`` frames (camera space); ``reference``: ``(N, 3)``; ``idx``: ``(K,)`` into both.
    Returns:
        ``s, R, t`` (camera -> reference) and ``rms (T,)`` weighted residual in reference units.
    """
    src = points[:, idx]
    dst = reference[idx]
    w = np.ones(src.shape[:2])
    for _ in range(iterations):
        s, r, t = similarity_fit(src, dst, w)
        res = np.linalg.norm(apply_similarity(src, s, r, t) - dst, axis=-1)
        c = 2.0 * np.median(res, axis=1, keepdims=True) + 1e-9
        w = 1.0 / (1.0 + (res / c) ** 2)
    s, r, t = similarity_fit(src, dst, w)
    res = np.linalg.norm(apply_similarity(src, s, r, t) - dst, axis=-1)
    rms = np.sqrt((w * res**2).sum(axis=1) / w.sum(axis=1))
    return s, r, t, rms


def pose_matrices(scale: np.ndarray, rot: np.ndarray, trans: np.ndarray) -> np.ndarray:
    """Invert camera->identity similarities into identity->camera head poses.

    Returns:
        ``(T, 4, 4)`` float64 ``M`` with ``camera = M @ [identity_point, 1]``; its 3x3 block is
        ``R^T / s`` (a rotation times the weak-perspective scale, about 1).
    """
    m = np.zeros((len(scale), 4, 4))
    rt = np.transpose(rot, (0, 2, 1)) / scale[:, None, None]
    m[:, :3, :3] = rt
    m[:, :3, 3] = -np.einsum("tij,tj->ti", rt, trans)
    m[:, 3, 3] = 1.0
    return m


def orthonormalise_poses(poses: np.ndarray) -> np.ndarray:
    """Project interpolated/smoothed ``(T, 4, 4)`` poses back to scale x rotation (polar decomposition)."""
    out = poses.copy()
    u, sig, vt = np.linalg.svd(poses[:, :3, :3])
    d = np.sign(np.linalg.det(u @ vt))
    vt[:, 2] *= d[:, None]
    out[:, :3, :3] = sig.mean(axis=1)[:, None, None] * (u @ vt)
    out[:, 3] = (0.0, 0.0, 0.0, 1.0)
    return out


def rotation_angles_deg(rot: np.ndarray) -> np.ndarray:
    """``(T, 3, 3)`` rotations -> ``(T,)`` rotation angle in degrees."""
    cos = (np.trace(rot, axis1=1, axis2=2) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
