"""A persistent offscreen face renderer: fixed frontal camera, soft three-point lighting.

One :class:`FaceRenderer` is built per video: one EGL context, one shader program, one vertex
buffer. A frame uploads the new positions, normals (and colours) of every triangle corner, lights
them per vertex (Gouraud), rasterises, reads back RGB and smooths the mesh/background border. The wireframe overlay is drawn in the same pass from barycentric coordinates (no second
line pass, which is slow on llvmpipe), anti-aliased with screen-space derivatives.
"""

from __future__ import annotations

import ctypes
import logging
from dataclasses import dataclass

import numpy as np

from psfa.geometry import vertex_normals
from psfa.render import gl

log = logging.getLogger(__name__)

_VERTEX_SHADER = """
#version 330 core
layout(location = 0) in vec3 a_position;
layout(location = 1) in vec3 a_normal;
layout(location = 2) in vec3 a_color;
layout(location = 3) in vec3 a_bary;
uniform mat4 u_mvp;
uniform int u_lit;
uniform vec3 u_base;
uniform vec3 u_eye;
uniform vec3 u_light_dir[3];
uniform float u_light_int[3];
uniform float u_ambient;
out vec3 v_front;
out vec3 v_back;
out vec3 v_bary;
vec3 shade(vec3 n, vec3 v) {
    vec3 lin = u_base * u_ambient;
    for (int i = 0; i < 3; ++i) {
        vec3 l = u_light_dir[i];
        float diff = max(dot(n, l), 0.0);
        float spec = pow(max(dot(n, normalize(l + v)), 0.0), 24.0) * 0.06;
        lin += u_light_int[i] * (u_base * diff + vec3(spec) * step(0.0, dot(n, l)));
    }
    return pow(clamp(lin, 0.0, 1.0), vec3(1.0 / 2.2));
}
void main() {
    if (u_lit == 1) {
        vec3 n = normalize(a_normal);
        vec3 v = normalize(u_eye - a_position);
        v_front = shade(n, v);
        v_back = shade(-n, v);
    } else {
        v_front = a_color;
        v_back = a_color;
    }
    v_bary = a_bary;
    gl_Position = u_mvp * vec4(a_position, 1.0);
}
"""

# Lighting is evaluated per vertex (Gouraud): on llvmpipe the fragment stage is the cost, and with
# the face's vertex density the difference from per-pixel lighting is small.
_FRAGMENT_SHADER = """
#version 330 core
in vec3 v_front;
in vec3 v_back;
in vec3 v_bary;
uniform float u_wire;
uniform vec3 u_wire_color;
out vec4 frag;
void main() {
    vec3 rgb = gl_FrontFacing ? v_front : v_back;
    if (u_wire > 0.0) {
        vec3 d = fwidth(v_bary);
        vec3 a = smoothstep(vec3(0.0), d * 1.1, v_bary);
        float edge = 1.0 - min(min(a.x, a.y), a.z);
        rgb = mix(rgb, u_wire_color, edge * u_wire);
    }
    frag = vec4(rgb, 1.0);
}
"""


@dataclass(frozen=True)
class RenderConfig:
    """How frames look.

    Attributes:
        size: width and height of one panel in pixels (even, for yuv420p video).
        antialias: ``edges`` (default: smooth the silhouette and hole borders against the
            background on the CPU, about 1 ms), ``msaa`` (4x multisampling; about 3x the frame time
            on llvmpipe) or ``none``.
        yfov_deg: vertical field of view of the perspective camera.
        margin: the face's bounding box fills ``1 / margin`` of the panel.
        background: RGB in [0, 1].
        skin: base colour of the shaded face (linear RGB in [0, 1]).
        wire_color: RGB of the wireframe overlay; wire_opacity its strength.
        key, fill, rim, ambient: light intensities of the three-point setup.
    """

    size: int = 512
    antialias: str = "edges"
    yfov_deg: float = 22.0
    margin: float = 1.18
    background: tuple[float, float, float] = (0.14, 0.15, 0.17)
    skin: tuple[float, float, float] = (0.62, 0.40, 0.32)
    wire_color: tuple[float, float, float] = (0.10, 0.12, 0.16)
    wire_opacity: float = 0.8
    key: float = 0.95
    fill: float = 0.40
    rim: float = 0.55
    ambient: float = 0.16

    def __post_init__(self) -> None:
        if not 16 <= self.size <= 4096:
            raise ValueError(f"render size must be within 16..4096 pixels, got {self.size}")
        if self.size % 2:
            raise ValueError(f"render size must be even (yuv420p video), got {self.size}")
        if self.antialias not in ANTIALIAS:
            raise ValueError(f"antialias must be one of {', '.join(ANTIALIAS)}, got {self.antialias!r}")

    @property
    def samples(self) -> int:
        return 4 if self.antialias == "msaa" else 0


#: Anti-aliasing choices of :class:`RenderConfig`.
ANTIALIAS = ("edges", "msaa", "none")

#: Light directions (towards the light, world axes: x to the subject's left, y up, z to the camera):
#: key upper front on the subject's right, fill front on the left, rim from behind above.
LIGHT_DIRECTIONS = ((-0.55, 0.55, 1.0), (0.75, 0.05, 1.0), (0.2, 0.8, -1.0))


def camera_matrices(identity: np.ndarray, config: RenderConfig) -> tuple[np.ndarray, np.ndarray]:
    """Frontal perspective camera on +z framing the identity's bounding box.

    Returns:
        ``(4, 4)`` float32 model-view-projection (image rows top-down: y is flipped), ``(3,)`` eye.
    """
    lo, hi = identity.min(axis=0), identity.max(axis=0)
    centre = 0.5 * (lo + hi)
    half = 0.5 * float(max(hi[0] - lo[0], hi[1] - lo[1])) * config.margin
    f = 1.0 / np.tan(np.radians(config.yfov_deg) / 2)
    dist = half * f
    eye = np.array([centre[0], centre[1], hi[2] + dist])
    near, far = max(0.25 * dist, 1.0), dist + 4.0 * float(hi[2] - lo[2]) + 100.0
    view = np.eye(4)
    view[:3, 3] = -eye
    proj = np.zeros((4, 4))
    proj[0, 0], proj[1, 1] = f, -f  # -f: GL's bottom-up rows come back top-down
    proj[2, 2], proj[2, 3] = (far + near) / (near - far), 2 * far * near / (near - far)
    proj[3, 2] = -1.0
    return (proj @ view).astype(np.float32), eye.astype(np.float32)


def smooth_silhouette(image: np.ndarray, background: np.ndarray) -> np.ndarray:
    """Anti-alias where the mesh meets the (uniform) background: pixels on either side of that border
    get a 3x3 binomial blur. ``(H, W, 3)`` uint8 -> a new array; everything else is untouched."""
    bg = (image[..., 0] == background[0]) & (image[..., 1] == background[1]) & (image[..., 2] == background[2])
    border = np.zeros_like(bg)
    vert = bg[1:] != bg[:-1]
    horiz = bg[:, 1:] != bg[:, :-1]
    border[1:] |= vert
    border[:-1] |= vert
    border[:, 1:] |= horiz
    border[:, :-1] |= horiz
    border[[0, -1]] = False
    border[:, [0, -1]] = False
    h, w = bg.shape
    idx = np.flatnonzero(border)
    out = image.copy()
    if idx.size == 0:
        return out
    flat = image.reshape(-1, 3)
    acc = flat[idx].astype(np.uint16) * 4
    for off, wt in ((-w, 2), (w, 2), (-1, 2), (1, 2), (-w - 1, 1), (-w + 1, 1), (w - 1, 1), (w + 1, 1)):
        acc += flat[idx + off].astype(np.uint16) * wt
    out.reshape(-1, 3)[idx] = ((acc + 8) >> 4).astype(np.uint8)
    return out


class FaceRenderer:
    """Renders meshes of one topology into ``size x size`` RGB frames.

    Usage::

        with FaceRenderer(identity, triangles, RenderConfig()) as r:
            rgb = r.shaded(vertices)                  # (H, W, 3) uint8, lit skin
            rgb = r.shaded(vertices, wireframe=True)  # with the mesh edges
            rgb = r.colored(vertices, colors)         # unlit per-vertex RGB in [0, 1]
    """

    _STRIDE = 12  # floats per corner: position, normal, colour, barycentric

    def __init__(self, identity: np.ndarray, triangles: np.ndarray, config: RenderConfig | None = None) -> None:
        self.config = cfg = config or RenderConfig()
        ctx = gl.EglContext()
        self._ctx: gl.EglContext | None = ctx  # None once closed
        from OpenGL import GL

        self._GL = GL
        self._tri = np.asarray(triangles, dtype=np.int64)
        self._corners = self._tri.reshape(-1)
        self._data = np.zeros((len(self._corners), self._STRIDE), np.float32)
        self._data[:, 9:12] = np.tile(np.eye(3, dtype=np.float32), (len(self._tri), 1))
        try:
            self._fb = gl.Framebuffer(cfg.size, cfg.size, cfg.samples)
            self._prog = gl.compile_program(_VERTEX_SHADER, _FRAGMENT_SHADER)
        except Exception:
            ctx.delete()
            raise
        self._vao = int(GL.glGenVertexArrays(1))
        GL.glBindVertexArray(self._vao)
        self._vbo = int(GL.glGenBuffers(1))
        GL.glBindBuffer(GL.GL_ARRAY_BUFFER, self._vbo)
        GL.glBufferData(GL.GL_ARRAY_BUFFER, self._data.nbytes, self._data, GL.GL_DYNAMIC_DRAW)
        for loc in range(4):
            GL.glEnableVertexAttribArray(loc)
            GL.glVertexAttribPointer(loc, 3, GL.GL_FLOAT, GL.GL_FALSE, 4 * self._STRIDE, ctypes.c_void_p(12 * loc))
        GL.glUseProgram(self._prog)
        mvp, eye = camera_matrices(np.asarray(identity, np.float64), cfg)
        self._uniforms = {name: GL.glGetUniformLocation(self._prog, name)
                          for name in ("u_mvp", "u_lit", "u_wire", "u_base", "u_wire_color", "u_eye",
                                       "u_light_dir", "u_light_int", "u_ambient")}
        u = self._uniforms
        GL.glUniformMatrix4fv(u["u_mvp"], 1, GL.GL_TRUE, mvp)
        GL.glUniform3f(u["u_eye"], *eye)
        GL.glUniform3f(u["u_base"], *cfg.skin)
        GL.glUniform3f(u["u_wire_color"], *cfg.wire_color)
        dirs = np.array([d / np.linalg.norm(d) for d in np.asarray(LIGHT_DIRECTIONS, np.float64)], np.float32)
        GL.glUniform3fv(u["u_light_dir"], 3, dirs)
        GL.glUniform1fv(u["u_light_int"], 3, np.array([cfg.key, cfg.fill, cfg.rim], np.float32))
        GL.glUniform1f(u["u_ambient"], cfg.ambient)
        GL.glEnable(GL.GL_DEPTH_TEST)
        GL.glDisable(GL.GL_CULL_FACE)
        GL.glFrontFace(GL.GL_CW)  # the projection flips y, which flips the winding on screen
        if cfg.samples:
            GL.glEnable(GL.GL_MULTISAMPLE)
        GL.glClearColor(*cfg.background, 1.0)
        self._background = (np.asarray(cfg.background) * 255 + 0.5).astype(np.uint8)
        log.debug("face renderer %dx%d (%d samples), eye at %s", cfg.size, cfg.size, cfg.samples, eye.round(1))

    # ------------------------------------------------------------------ frames

    def _draw(self, vertices: np.ndarray, colors: np.ndarray | None, lit: bool, wire: float) -> np.ndarray:
        GL = self._GL
        v = np.asarray(vertices, dtype=np.float32)
        d = self._data
        d[:, 0:3] = v[self._corners]
        if lit:
            d[:, 3:6] = vertex_normals(v, self._tri)[self._corners]
        if colors is not None:
            d[:, 6:9] = np.asarray(colors, np.float32)[self._corners]
        if self._ctx is None:
            raise RuntimeError("the renderer is closed")
        self._ctx.make_current()
        self._fb.bind()
        GL.glBindBuffer(GL.GL_ARRAY_BUFFER, self._vbo)
        GL.glBufferSubData(GL.GL_ARRAY_BUFFER, 0, d.nbytes, d)
        GL.glUniform1i(self._uniforms["u_lit"], int(lit))
        GL.glUniform1f(self._uniforms["u_wire"], float(wire))
        GL.glClear(GL.GL_COLOR_BUFFER_BIT | GL.GL_DEPTH_BUFFER_BIT)
        GL.glDrawArrays(GL.GL_TRIANGLES, 0, len(self._corners))
        img = self._fb.read_rgb()
        if self.config.antialias == "edges":
            img = smooth_silhouette(img, self._background)
        return img

    def shaded(self, vertices: np.ndarray, wireframe: bool = False) -> np.ndarray:
        """``(N, 3)`` mm -> ``(size, size, 3)`` uint8, lit skin (optionally with the mesh edges)."""
        return self._draw(vertices, None, True, self.config.wire_opacity if wireframe else 0.0)

    def colored(self, vertices: np.ndarray, colors: np.ndarray) -> np.ndarray:
        """Unlit per-vertex colours: ``(N, 3)`` mm and ``(N, 3)`` RGB in [0, 1] -> ``(size, size, 3)`` uint8."""
        return self._draw(vertices, colors, False, 0.0)

    def close(self) -> None:
        if self._ctx is not None:
            GL = self._GL
            self._ctx.make_current()
            GL.glDeleteBuffers(1, [self._vbo])
            GL.glDeleteVertexArrays(1, [self._vao])
            GL.glDeleteProgram(self._prog)
            self._fb.delete()
            self._ctx.delete()
            self._ctx = None

    def __enter__(self) -> FaceRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
