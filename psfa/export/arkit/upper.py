"""The upper-face shapes of the procedural ARKit rig (cheek squint, nose sneer, brows, eyelids and gaze;
the left one of each pair), as handles on the features of :class:`~psfa.export.arkit.face.Face`."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from psfa.export.arkit.face import Face, field, nearest, vec

if TYPE_CHECKING:
    from psfa.export.arkit.rig import RigConfig

def upper_face_shapes(f: Face, cfg: RigConfig) -> dict[str, np.ndarray]:
    p, mark = f.p, f.mark
    r = cfg.reach_scale
    zero3 = np.zeros(3)
    out: dict[str, np.ndarray] = {}
    eye_o, eye_i = p[mark["left_eye_outer"]], p[mark["left_eye_inner"]]
    eye_c = 0.5 * (eye_o + eye_i)
    eye_half = 0.5 * abs(eye_o[0] - eye_i[0])
    up, lo = f.lid_upper, f.lid_lower
    lids = np.r_[up, lo]
    up_t = np.clip(1.0 - ((p[up, 0] - eye_c[0]) / eye_half) ** 4, 0.0, 1.0)
    lo_t = np.clip(1.0 - ((p[lo, 0] - eye_c[0]) / eye_half) ** 4, 0.0, 1.0)
    below_eye = np.flatnonzero((np.abs(p[:, 0] - eye_c[0]) < 12.0) & (p[:, 1] < eye_c[1] - 6.0)
                               & (p[:, 1] > eye_c[1] - 16.0))

    # cheekSquintLeft: "upward movement of the cheek around and below the left eye"
    cheek_low = nearest(p, np.array([eye_c[0] + 10.0, eye_c[1] - 30.0, eye_c[2] - 5.0]), 3)
    out["cheekSquintLeft"] = field(f, [(below_eye, (0.0, 2.2, 0.2)), (cheek_low, (0.4, 3.0, 0.0)),
                                        (lo, vec(lo, (0.0, 0.7, 0.2), lo_t)), (up, zero3)], 30.0 * r)
    # noseSneerLeft: "raising of the left side of the nose around the nostril" (the inner brow is
    # drawn down with it)
    nose = p[mark["nose_tip"]]
    ala = nearest(p, np.array([nose[0] + 14.0, nose[1] - 8.0, nose[2] - 14.0]), 2)
    brow = f.brow_l
    bx = p[brow, 0]
    inner = 1.0 - (bx - bx.min()) / max(float(np.ptp(bx)), 1e-6)  # 1 at the inner end of the brow
    beside_nose = below_eye[p[below_eye, 0] < eye_c[0]]
    out["noseSneerLeft"] = field(f, [(ala, (0.2, 2.5, -0.5)), (beside_nose, (-0.7, 2.1, 0.5)),
                                      (brow, vec(brow, (-0.6, -2.5, 0.7), inner ** 2)),
                                      (np.array([mark["nose_tip"]]), zero3)], 25.0 * r)

    # brows: browDown "downward movement of the outer portion" (the whole brow lowers and draws in),
    # browInnerUp "upward movement of the inner portion of both eyebrows", browOuterUp of the outer
    def lerp(a, b, t):
        return np.asarray(a)[None, :] * t[:, None] + np.asarray(b)[None, :] * (1.0 - t[:, None])

    out["browDownLeft"] = field(f, [(brow, lerp((-3.2, -5.6, 2.2), (-2.9, -3.5, 3.9), inner)),
                                     (lids, zero3)], 30.0 * r)
    inner_up = lerp((1.2, 7.0, -0.8), (0.1, 0.4, -0.2), inner ** 2)
    out["browInnerUp"] = field(f, [(brow, inner_up), (f.mirror[brow], inner_up * np.array([-1.0, 1.0, 1.0]))],
                                35.0 * r, pinned=np.r_[lids, f.mirror[lids]])
    out["browOuterUpLeft"] = field(f, [(brow, lerp((0.5, 3.0, -0.9), (0.7, 8.0, -3.2), inner)),
                                        (lids, zero3)], 30.0 * r)

    # eyelids
    order = np.argsort(p[lo, 0])
    lo_y = np.interp(p[up, 0], p[lo[order], 0], p[lo[order], 1])
    close = np.c_[-1.8 * up_t, cfg.blink * (lo_y - p[up, 1]), np.zeros(len(up))]
    out["eyeBlinkLeft"] = field(f, [(up, close), (lo, vec(lo, (-2.0, 0.0, 0.9), lo_t))], 14.0 * r)
    out["eyeSquintLeft"] = field(f, [(lo, vec(lo, (-2.3, 2.3, 0.7), lo_t)), (below_eye, (-2.1, 2.3, 0.0)),
                                      (up, zero3)], 16.0 * r)
    out["eyeWideLeft"] = field(f, [(up, vec(up, (0.2, 1.8, -0.7), up_t)), (lo, vec(lo, (0.1, -0.5, -0.2), lo_t))],
                                12.0 * r)
    out["eyeLookDownLeft"] = field(f, [(up, vec(up, (0.0, -2.5, 0.0), up_t)),
                                        (lo, vec(lo, (0.3, -1.7, -0.6), lo_t))], 12.0 * r)
    out["eyeLookUpLeft"] = field(f, [(up, vec(up, (0.2, 2.1, -0.5), up_t)),
                                      (lo, vec(lo, (0.0, 0.3, 0.0), lo_t))], 12.0 * r)
    out["eyeLookInLeft"] = field(f, [(up, vec(up, (-2.5, 0.2, 0.2), up_t)),
                                      (lo, vec(lo, (-1.6, 0.0, 0.4), lo_t))], 12.0 * r)
    out["eyeLookOutLeft"] = field(f, [(up, vec(up, (2.1, -0.2, -1.0), up_t)),
                                       (lo, vec(lo, (1.3, 0.1, -0.5), lo_t))], 12.0 * r)
    return out
