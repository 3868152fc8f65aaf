"""The jaw and mouth shapes of the procedural ARKit rig (``jawOpen``, ``mouthClose``, ``mouthFunnel`` ...,
the left one of each pair), as handles on the features of :class:`~psfa.export.arkit.face.Face`."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from psfa.export.arkit.face import Face, field, lip_sets, nearest, rigid, vec

if TYPE_CHECKING:
    from psfa.export.arkit.rig import RigConfig

def jaw_open(f: Face, cfg: RigConfig) -> np.ndarray:
    """The mandible rotates about the jaw hinge (in front of the ears, a little above the nose tip);
    the mouth corners draw in and the upper lip sags a little as the mouth opens."""
    p, mark = f.p, f.mark
    lower = p[mark["lower_lip_inner"]]
    cheeks_z = 0.5 * (p[mark["left_cheek"], 2] + p[mark["right_cheek"], 2])
    pivot = np.array([0.0, p[mark["nose_tip"], 1] + 5.0, cheeks_z])
    radius = float(np.hypot(*(lower[1:] - pivot[1:])))
    a = cfg.jaw_open_mm / radius  # about +x: the chin goes down and back
    c, s = np.cos(a), np.sin(a)
    rot = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    mandible = rigid(f, rot, pivot, np.zeros(3))
    k = cfg.jaw_open_mm / 36.0
    ls = lip_sets(f)
    corners = np.array([f.corner_l, f.corner_r])
    inward = np.array([[-4.5, 0.0, 1.0], [4.5, 0.0, 1.0]]) * k
    upper_t = f.corner_taper(ls["upper"], 2.0)
    soft = field(f, [(corners, inward), (ls["upper"], vec(ls["upper"], (0.0, -2.5, -1.5), k * upper_t)),
                      (ls["lower"], np.zeros(3))], 35.0 * cfg.reach_scale)
    return mandible + soft


def corner_shape(f: Face, corner: tuple[float, float, float], reach: float,
                  lower_extra: tuple[float, float, float] | None = None) -> np.ndarray:
    """The left mouth corner moves by ``corner``; the lips follow with the square of the left-side
    weight (the right corner stays); optionally the lower lip adds ``lower_extra`` on the left."""
    s = lip_sets(f)
    lips = s["lips"]
    d = vec(lips, corner, f.side_l(lips) ** 2)
    if lower_extra is not None:
        lo = np.isin(lips, s["lower"])
        d[lo] += vec(lips[lo], lower_extra, f.side_l(lips[lo]) * f.corner_taper(lips[lo], 2.0))
    handles: list[tuple[np.ndarray, ArrayLike]] = [(lips, d), (np.array([f.corner_r]), np.zeros(3)),
                                                   (np.array([f.corner_l]), corner)]
    return field(f, handles, reach)


# The shape definitions below follow the one-line descriptions Apple gives for each
# ARFaceAnchor.BlendShapeLocation ("upward compression of the lower lip on the left side", ...), as
# handles on the features of :class:`Face`; vectors are mm at weight 1 (x to the subject's left for
# the left shape, y up, z forward), reaches mm along the surface.


def mouth_shapes(f: Face, cfg: RigConfig, jaw_open: np.ndarray) -> dict[str, np.ndarray]:
    p = f.p
    s = lip_sets(f)
    r = cfg.reach_scale
    zero3 = np.zeros(3)
    out: dict[str, np.ndarray] = {}
    corners = s["corners"]
    sign = np.sign(p[corners, 0])[:, None]  # +1 left corner, -1 right corner
    mirror_x = np.array([-1.0, 1.0, 1.0])
    upper_t = f.corner_taper(s["upper"], 2.0)
    lower_t = f.corner_taper(s["lower"], 2.0)

    # mouthClose: "closure of the lips independent of jaw position": against an open jaw the lower
    # lip rises two thirds of the opening and the upper lip sags one third; the chin follows a little.
    lower = s["lower"]
    drop = float(-jaw_open[f.mark["lower_lip_inner"], 1])
    out["mouthClose"] = field(f, [
        (lower, -0.65 * jaw_open[lower]),
        (s["upper"], vec(s["upper"], (0.0, -0.35 * drop, -0.07 * drop), upper_t)),
        (s["above"], (0.0, -0.3 * drop, -0.06 * drop)),
        (s["chin"], -0.3 * jaw_open[s["chin"]]),
        (corners, np.c_[-2.2 * sign[:, 0], np.zeros(2), 1.6 * np.ones(2)])], 35.0 * r)

    lips = s["lips"]
    taper = f.corner_taper(lips, 2.0)
    up = np.isin(lips, s["upper"])
    # mouthFunnel: "contraction of both lips into an open shape": forward, corners in, lips apart
    funnel = np.zeros((len(lips), 3))
    funnel[:, 2] = np.where(up, 8.0, 10.5) * (0.5 + 0.5 * taper)
    funnel[:, 1] = np.where(up, 1.0, -4.0) * taper
    out["mouthFunnel"] = field(f, [(lips, funnel), (corners, np.c_[-10.0 * sign[:, 0], -np.ones(2), 9.0 * np.ones(2)])],
                                45.0 * r)
    # mouthPucker: "contraction and compression of both closed lips": forward, corners in, closed
    pucker = np.zeros((len(lips), 3))
    pucker[:, 2] = 9.0 * (0.5 + 0.5 * taper)
    pucker[:, 1] = np.where(up, 1.5, 0.5) * taper
    out["mouthPucker"] = field(f, [(lips, pucker), (corners, np.c_[-5.5 * sign[:, 0], 1.4 * np.ones(2), 7.5 * np.ones(2)])],
                                45.0 * r)
    # mouthLeft: "leftward motion of both lips together"; the corners slide along the face (the
    # leading one back and up, the trailing one forward)
    out["mouthLeft"] = field(f, [(lips, (9.5, 1.0, -1.0)), (np.array([f.corner_l]), (5.0, 5.0, -7.0)),
                                  (np.array([f.corner_r]), (6.5, 1.0, 5.0))], 45.0 * r)

    # corners: smile "upward", frown "downward", dimple "backward", stretch "leftward" movement of
    # the left corner of the mouth (each along the cheek surface, so also backward)
    out["mouthSmileLeft"] = corner_shape(f, (7.0, 8.0, -13.0), 45.0 * r)
    out["mouthFrownLeft"] = corner_shape(f, (1.5, -5.0, -2.0), 35.0 * r)
    out["mouthDimpleLeft"] = corner_shape(f, (4.0, 1.5, -8.0), 40.0 * r)
    out["mouthStretchLeft"] = corner_shape(f, (5.5, -5.5, -10.0), 45.0 * r, lower_extra=(0.0, -1.0, -1.5))

    # rolls: "movement of the lower / upper lip toward the inside of the mouth"
    lo_t, li_t = f.corner_taper(s["lo"], 2.0), f.corner_taper(s["li"], 2.0)
    uo_t, ui_t = f.corner_taper(s["uo"], 2.0), f.corner_taper(s["ui"], 2.0)
    out["mouthRollLower"] = field(f, [(s["lo"], vec(s["lo"], (0.0, 3.0, -4.0), lo_t)),
                                       (s["li"], vec(s["li"], (0.0, 2.5, -4.5), li_t)),
                                       (s["chin"], (0.0, 4.5, 1.5)), (s["upper"], zero3)], 30.0 * r)
    out["mouthRollUpper"] = field(f, [(s["uo"], vec(s["uo"], (0.0, -4.5, -4.0), uo_t)),
                                       (s["ui"], vec(s["ui"], (0.0, -3.5, -6.0), ui_t)),
                                       (s["above"], (0.0, -7.0, -3.0)), (corners, (0.0, 1.2, -1.7)),
                                       (s["lower"], zero3)], 30.0 * r)
    # shrugs: "outward movement of the lower / upper lip" (the chin boss pushes the lower lip up)
    out["mouthShrugLower"] = field(f, [(s["lower"], vec(s["lower"], (0.0, 4.5, 3.2), lower_t)),
                                        (s["chin"], (0.0, 3.3, 0.8)), (s["upper"], zero3)], 35.0 * r)
    out["mouthShrugUpper"] = field(f, [(s["upper"], vec(s["upper"], (0.0, 3.5, 0.0), upper_t)),
                                        (s["above"], (0.0, 3.2, -0.4)), (s["lower"], zero3)], 30.0 * r)
    # mouthPressLeft: "upward compression of the lower lip on the left side": the left corner, both
    # lips on the left and the skin below them rise
    side = f.side_l(lips) ** 2
    chin_l = s["chin_left"]
    out["mouthPressLeft"] = field(f, [(lips, vec(lips, (1.0, 6.5, 0.0), side)),
                                       (chin_l, vec(chin_l, (1.0, 6.0, 2.0), f.side_l(chin_l))),
                                       (np.array([f.corner_l]), (4.0, 7.0, -1.0)),
                                       (np.array([f.corner_r]), zero3)], 45.0 * r)
    # mouthLowerDownLeft / mouthUpperUpLeft: "downward / upward movement of the lower / upper lip on
    # the left side"
    side_lower = f.side_l(s["lower"]) * lower_t
    out["mouthLowerDownLeft"] = field(f, [(s["lower"], vec(s["lower"], (0.0, -8.0, -0.8), side_lower)),
                                           (np.array([f.corner_l]), (0.0, -1.5, 0.0)),
                                           (chin_l, vec(chin_l, (0.0, -2.0, 0.0), f.side_l(chin_l))),
                                           (np.array([f.corner_r]), zero3), (s["upper"], zero3)], 35.0 * r)
    side_upper = f.side_l(s["upper"]) * upper_t
    above = s["above"]
    out["mouthUpperUpLeft"] = field(f, [(s["upper"], vec(s["upper"], (1.0, 7.5, -5.0), side_upper)),
                                         (above, vec(above, (1.0, 6.0, -3.0), f.side_l(above))),
                                         (np.array([f.corner_l]), (0.3, 2.0, -2.4)),
                                         (np.array([f.corner_r]), zero3), (s["lower"], zero3)], 35.0 * r)

    # cheekPuff: "outward movement of both cheeks": the mouth region inflates forward
    cl = p[f.corner_l]
    cheek_l = p[f.mark["left_cheek"]]
    puff_l = nearest(p, np.array([0.55 * cl[0] + 0.45 * cheek_l[0], cl[1] + 3.0, 0.55 * cl[2] + 0.45 * cheek_l[2]]), 3)
    puff_r = f.mirror[puff_l]
    out["cheekPuff"] = field(f, [(lips, (0.0, 0.0, 6.5)),
                                  (corners, np.c_[-2.4 * sign[:, 0], np.zeros(2), 7.5 * np.ones(2)]),
                                  (puff_l, (0.5, 1.0, 5.0)), (puff_r, np.array([0.5, 1.0, 5.0]) * mirror_x)], 50.0 * r)
    return out
