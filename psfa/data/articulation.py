"""A procedural articulation model: phoneme timings + a speaking style -> facial motion.

Geometry (:class:`FaceRig`): displacement fields built from the template of a topology: a jaw rotation
about a pivot near the jaw joints carrying the lower face, upper/lower lip opening, lip rounding
(narrower mouth) and protrusion, lip stretch, a labiodental lower-lip raise, a smile field at the
mouth corners, and a bilabial closure that moves both lips together until the inner-lip gap is 0.

Timing (:func:`articulation_tracks`): each phoneme segment has a viseme target and a dominance
``alpha * exp(-|t - centre| / tau)``; a parameter at time t is the dominance-weighted mean of the
targets (Cohen & Massaro 1993). The bilabial closure is a separate track that holds 1 over every
/p b m/ (at least :data:`MIN_HOLD` long) so that the lips always close, in every style.

Style (:class:`Style`): amplitudes (jaw, lip opening, rounding, protrusion, stretch), protrusion while
the lips are closed, a smile bias, left/right asymmetry, anticipation and smoothness.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, fields

import numpy as np
from scipy.special import expit

from psfa.data.visemes import PARAMS, VISEMES, classify
from psfa.topology import Topology, get_topology

#: Jaw angle (radians) at jaw parameter 1 (about 11 mm at the lower lip).
JAW_MAX = np.deg2rad(7.0)
#: Shortest lip closure (s) held on a bilabial phoneme.
MIN_HOLD = 0.07
#: Share of a closure done by the upper lip (the jaw and lower lip do the rest).
UPPER_SHARE = 0.3


@dataclass(frozen=True)
class Style:
    """Per-subject speaking style. 1.0 / 0.0 are the neutral values."""

    jaw: float = 1.0                  # jaw opening amplitude (x)
    lip_open: float = 1.0             # extra lip separation (x)
    rounding: float = 1.0             # mouth narrowing on rounded sounds (x)
    protrusion: float = 1.0           # lip protrusion on rounded sounds (x)
    stretch: float = 1.0              # lip spreading on /i s/ (x)
    bilabial_protrusion: float = 1.0  # mm the closed lips push forward on /p b m/
    smile: float = 0.0                # static corner raise (1 = about 2 mm up, 1.5 mm out)
    asymmetry: float = 0.0            # >0: the subject's left side moves more (fraction)
    anticipation: float = 0.03        # s: targets start this much before their phoneme
    smoothness: float = 1.0           # x dominance width and closure ramps (slower, smoother motion)

    @classmethod
    def random(cls, rng: np.random.Generator) -> Style:
        """A plausible random style (uniform ranges, chosen so styles differ visibly)."""
        u = lambda lo, hi: float(np.round(rng.uniform(lo, hi), 3))  # noqa: E731
        return cls(jaw=u(0.55, 1.5), lip_open=u(0.5, 1.6), rounding=u(0.5, 1.5), protrusion=u(0.4, 1.7),
                   stretch=u(0.5, 1.5), bilabial_protrusion=u(0.0, 3.0), smile=u(-0.6, 1.2),
                   asymmetry=u(-0.3, 0.3), anticipation=u(0.0, 0.07), smoothness=u(0.6, 1.6))

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, data: dict) -> Style:
        return cls(**{f.name: float(data[f.name]) for f in fields(cls) if f.name in data})


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


class FaceRig:
    """Displacement fields of one topology (all ``(N, 3)`` float64 in mm, or ``(N,)`` weights)."""

    def __init__(self, topology: Topology) -> None:
        self.topology = topology
        t = topology.template.astype(np.float64)
        self.template = t
        lm = topology.landmarks
        pairs = topology.lip_pairs
        r_corner, l_corner = t[lm["mouth_right"]], t[lm["mouth_left"]]
        self.centre = 0.5 * (t[lm["upper_lip_inner"]] + t[lm["lower_lip_inner"]])
        cx = self.centre[0]
        half_w = 0.5 * abs(l_corner[0] - r_corner[0])
        x, y = t[:, 0], t[:, 1]
        # Lip midline y(x): between paired inner-lip vertices, flat from the outer pairs to the corners.
        px = 0.5 * (t[pairs[:, 0], 0] + t[pairs[:, 1], 0])
        py = 0.5 * (t[pairs[:, 0], 1] + t[pairs[:, 1], 1])
        order = np.argsort(px)
        self.pair_x = px[order]
        self.pair_order = order
        xs = np.concatenate([[r_corner[0]], self.pair_x, [l_corner[0]]])
        ys = np.concatenate([[r_corner[1]], py[order], [l_corner[1]]])
        y_mid = np.interp(x, xs, ys)
        # Lower-ness: sharp between the lips, soft beyond the mouth corners.
        inner_half = np.abs(self.pair_x - cx).max()
        softness = 0.05 + 6.0 * np.clip((np.abs(x - cx) - inner_half) / 12.0, 0.0, 1.0)
        lower = expit((y_mid - y) / softness)
        lower[pairs[:, 0]] = 0.0  # the paired inner-lip vertices belong exactly to one lip
        lower[pairs[:, 1]] = 1.0
        self.lower = lower
        # Distance (x-y plane) to the outer lip contour, 0 inside it.
        outer = np.asarray(topology.regions["lips_outer"])
        contour = t[outer, :2]
        d = np.sqrt(((t[:, None, :2] - contour[None]) ** 2).sum(-1)).min(1)
        lips = np.zeros(len(t), bool)
        lips[np.asarray(topology.regions["lips"])] = True
        d[lips] = 0.0
        lipness = np.exp(-((d / 6.0) ** 2))
        mouthness = np.exp(-((d / 11.0) ** 2))
        self.lipness = lipness
        rel_x = (x - cx) / half_w
        # Jaw: the lower face turns about a pivot near the jaw joints; fades out towards the ears.
        x_side = 0.5 * abs(t[lm["left_cheek"], 0] - t[lm["right_cheek"], 0])
        wx = np.clip((x_side - np.abs(x - cx)) / max(x_side - half_w, 1e-6), 0.0, 1.0) ** 0.7
        self.jaw_weight = lower * wx
        cheek_y = 0.5 * (t[lm["left_cheek"], 1] + t[lm["right_cheek"], 1])
        cheek_z = 0.5 * (t[lm["left_cheek"], 2] + t[lm["right_cheek"], 2])
        self.pivot = np.array([cx, cheek_y - 5.0, cheek_z - 15.0])
        # Linear fields, per unit parameter.
        up_lip = lipness * (1.0 - lower)
        lo_lip = lipness * lower
        self.up_lip, self.lo_lip = up_lip, lo_lip
        taper = np.clip(1.0 - rel_x ** 2, 0.0, 1.0)
        f_open = np.zeros_like(t)
        f_open[:, 1] = 1.5 * taper * (up_lip - lo_lip)
        f_round = np.zeros_like(t)
        f_round[:, 0] = -0.28 * (x - cx) * mouthness
        f_round[:, 1] = 0.8 * taper * (up_lip - lo_lip)
        f_prot = np.zeros_like(t)
        f_prot[:, 2] = 5.0 * lipness * (1.0 - 0.5 * np.clip(rel_x ** 2, 0, 1))
        f_prot[:, 1] = 0.6 * taper * (up_lip - lo_lip)
        corner_w = np.exp(-(((t[:, None, :2] - np.stack([r_corner[:2], l_corner[:2]])[None]) ** 2).sum(-1) / 12.0 ** 2)).sum(1)
        f_stretch = np.zeros_like(t)
        f_stretch[:, 0] = 0.12 * (x - cx) * mouthness
        f_stretch[:, 1] = 0.8 * corner_w
        f_stretch[:, 2] = -1.5 * corner_w
        f_labio = np.zeros_like(t)
        lo_near = np.exp(-((d / 4.0) ** 2)) * lower
        f_labio[:, 1] = 3.0 * lo_near * taper + 0.8 * up_lip * taper
        f_labio[:, 2] = -3.0 * lo_near * taper
        self.fields = {"open": f_open, "round": f_round, "protrude": f_prot, "stretch": f_stretch,
                       "labiodental": f_labio}
        self.smile_field = np.zeros_like(t)
        self.smile_field[:, 0] = 1.5 * np.sign(x - cx) * corner_w
        self.smile_field[:, 1] = 2.0 * corner_w
        self.smile_field[:, 2] = -1.0 * corner_w
        self.side = np.tanh((x - cx) / 20.0)
        # Mobility: 0 on the stable vertices (rigid alignment reference, e.g. the nose), blending to 1
        # over two rings of neighbours, exactly 1 on the lips.
        mob = np.ones(len(t))
        stable = np.asarray(topology.regions["stable"])
        edges = topology.edges()
        deg = np.bincount(edges.ravel(), minlength=len(t)).astype(np.float64)
        for _ in range(2):
            mob[stable] = 0.0
            acc = mob.copy()
            np.add.at(acc, edges[:, 0], mob[edges[:, 1]])
            np.add.at(acc, edges[:, 1], mob[edges[:, 0]])
            mob = acc / (deg + 1.0)
        mob[stable] = 0.0
        mob[lips] = 1.0
        self.mobility = mob

    def jaw_displacement(self, angle: np.ndarray) -> np.ndarray:
        """``(T,)`` jaw angles (radians) -> ``(T, N, 3)`` displacement of the weighted lower face."""
        rel = self.template - self.pivot
        c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
        dy = rel[None, :, 1] * c - rel[None, :, 2] * s - rel[None, :, 1]
        dz = rel[None, :, 1] * s + rel[None, :, 2] * c - rel[None, :, 2]
        out = np.zeros((len(angle),) + self.template.shape)
        out[..., 1] = dy * self.jaw_weight
        out[..., 2] = dz * self.jaw_weight
        return out

    def pair_gaps(self, displacements: np.ndarray) -> np.ndarray:
        """``(T, K)`` inner-lip gaps (upper minus lower y, mm) of the lip pairs, ordered by x."""
        v = self.template[None] + displacements
        pairs = self.topology.lip_pairs[self.pair_order]
        return v[:, pairs[:, 0], 1] - v[:, pairs[:, 1], 1]

    def close_lips(self, displacements: np.ndarray, closure: np.ndarray) -> np.ndarray:
        """Move the lips together: gap -> ``(1 - closure) * gap``; lips that overlap are separated to 0."""
        gaps = self.pair_gaps(displacements)                                   # (T, K)
        target = np.where(gaps > 0, (1.0 - closure[:, None]) * gaps, 0.0)
        delta = gaps - target                                                  # (T, K) >= 0 or < 0
        x = self.template[:, 0]
        per_vertex = np.stack([np.interp(x, self.pair_x, d) for d in delta])   # (T, N)
        pairs = self.topology.lip_pairs[self.pair_order]
        per_vertex[:, pairs[:, 0]] = delta                                      # exact on the pairs
        per_vertex[:, pairs[:, 1]] = delta
        out = displacements.copy()
        out[..., 1] += -UPPER_SHARE * per_vertex * self.up_lip + (1.0 - UPPER_SHARE) * per_vertex * self.lo_lip
        return out


@functools.cache
def rig_for(topology_name: str) -> FaceRig:
    """The rig of a built-in topology (built once per process)."""
    return FaceRig(get_topology(topology_name))


@dataclass(frozen=True)
class Segment:
    """A viseme segment: class name and its interval in seconds."""

    viseme: str
    start: float
    end: float


def segments_from_phonemes(phonemes: list[tuple[str, float, float]]) -> list[Segment]:
    """espeak phonemes ``(name, start, end)`` -> viseme segments (diphthongs split in halves)."""
    out: list[Segment] = []
    for name, start, end in phonemes:
        classes = classify(name)
        step = (end - start) / len(classes)
        for k, cls in enumerate(classes):
            out.append(Segment(cls, start + k * step, start + (k + 1) * step))
    return out


def articulation_tracks(segments: list[Segment], times: np.ndarray, style: Style,
                        jitter: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Parameter tracks at ``times`` (s).

    Args:
        segments: viseme segments covering the utterance.
        times: ``(T,)`` sample times in seconds.
        jitter: ``(len(segments), P)`` multiplicative per-segment target variation (``None``: 1).
    Returns:
        ``params (T, P)`` in the order of :data:`PARAMS`, and ``closure (T,)`` in [0, 1].
    """
    if not segments:
        return np.zeros((len(times), len(PARAMS))), np.zeros(len(times))
    first, last = segments[0].start, segments[-1].end
    segs = [Segment("rest", first - 1.0, first)] + list(segments) + [Segment("rest", last, last + 1.0)]
    targets = np.array([VISEMES[s.viseme].target for s in segs], dtype=np.float64)
    if jitter is not None:
        targets[1:-1] *= jitter
    lip_dom = np.array([VISEMES[s.viseme].lip for s in segs])
    jaw_dom = np.array([VISEMES[s.viseme].jaw for s in segs])
    dom = np.repeat(lip_dom[:, None], len(PARAMS), axis=1)
    dom[:, PARAMS.index("jaw")] = jaw_dom
    centres = np.array([0.5 * (s.start + s.end) for s in segs]) - style.anticipation
    halfw = np.array([0.5 * (s.end - s.start) for s in segs])
    tau = 0.045 * style.smoothness
    dist = np.maximum(np.abs(times[None, :] - centres[:, None]) - halfw[:, None], 0.0)   # (S, T)
    weight = dom[:, None, :] * np.exp(-dist / tau)[..., None]                          # (S, T, P)
    params = (weight * targets[:, None, :]).sum(0) / (weight.sum(0) + 1e-9)
    # Bilabial closures: hold over the whole phoneme (MIN_HOLD at least), ramp in earlier by the
    # anticipation, ramp out over the smoothness.
    closure = np.zeros(len(times))
    ramp_in = 0.05 * style.smoothness + style.anticipation
    ramp_out = 0.05 * style.smoothness
    for s in segments:
        if not VISEMES[s.viseme].bilabial:
            continue
        mid = 0.5 * (s.start + s.end)
        half = max(0.5 * (s.end - s.start) + 0.01, 0.5 * MIN_HOLD)
        a, b = mid - half, mid + half
        up = _smoothstep((times - (a - ramp_in)) / ramp_in)
        down = 1.0 - _smoothstep((times - b) / ramp_out)
        closure = np.maximum(closure, np.where(times < a, up, np.where(times > b, down, 1.0)))
    return params, closure


def articulate(phonemes: list[tuple[str, float, float]], num_frames: int, style: Style, rig: FaceRig,
               fps: float = 25.0, jitter_seed: int | None = None) -> np.ndarray:
    """Facial motion of an utterance.

    Args:
        phonemes: ``(name, start_s, end_s)`` espeak phonemes.
        num_frames: T, frames at ``fps`` (frame k at time k / fps).
        style: the speaking style.
        rig: geometry of the topology.
        jitter_seed: seed of the per-segment target variation (the same seed gives the same content
            in every style; ``None``: no variation).
    Returns:
        ``(T, N, 3)`` float32 displacements in mm.
    """
    segments = segments_from_phonemes(phonemes)
    times = np.arange(num_frames) / fps
    jitter = None
    if jitter_seed is not None and segments:
        rng = np.random.default_rng(jitter_seed)
        jitter = np.clip(rng.normal(1.0, 0.12, size=(len(segments), len(PARAMS))), 0.6, 1.4)
    params, closure = articulation_tracks(segments, times, style, jitter)
    p = {name: params[:, k] for k, name in enumerate(PARAMS)}
    disp = rig.jaw_displacement(p["jaw"] * style.jaw * JAW_MAX)
    amp = {"open": style.lip_open, "round": style.rounding, "protrude": style.protrusion,
           "stretch": style.stretch, "labiodental": 1.0}
    for name, field in rig.fields.items():
        disp += (p[name] * amp[name])[:, None, None] * field[None]
    disp += style.smile * rig.smile_field[None]
    disp *= (1.0 + style.asymmetry * rig.side)[None, :, None]
    disp = rig.close_lips(disp, closure)
    disp[..., 2] += (style.bilabial_protrusion * closure)[:, None] * rig.lipness[None]
    disp *= rig.mobility[None, :, None]  # 1 on the lips: the closure stays exact
    return disp.astype(np.float32)
