"""OpenGL plumbing: an EGL context (from pyrender's EGL platform), shaders, a framebuffer, readback.

pyrender's own forward pass (per-pixel PBR shading, 4x MSAA, colour *and* depth readback) reached
6-10 frames/s here for a 468-vertex face at 512x512 on Mesa llvmpipe when a ``pyrender.Mesh`` is
rebuilt per frame, and 25-40 frames/s with its vertex buffer patched in place, so the renderer
draws with one small shader program instead and keeps one vertex buffer that is overwritten each
frame (``glBufferSubData``); see docs/benchmarks/outputs.md. The context comes from ``pyrender.platforms.egl``, so
the EGL setup is the one ``psfa doctor`` checks.

Without EGL (no ``libEGL.so.1`` / Mesa drivers) rendering cannot start; :class:`RenderUnavailable`
names the Debian packages that provide it. Exports (NPZ, OBJ/PLY, GLB) need no OpenGL at all.
"""

from __future__ import annotations

import ctypes
import logging
import os
import sys

import numpy as np

from psfa.errors import UserError

log = logging.getLogger(__name__)

#: Debian packages that provide headless EGL rendering with Mesa's llvmpipe.
EGL_PACKAGES = "libegl1 libgl1 libgl1-mesa-dri"


class RenderUnavailable(UserError):
    """Offscreen OpenGL (EGL) cannot be used on this machine."""

    code = "render-unavailable"


def select_egl() -> None:
    """Make PyOpenGL use EGL (headless). Must run before the first ``import OpenGL``."""
    current = os.environ.get("PYOPENGL_PLATFORM")
    if current is None:
        if "OpenGL" in sys.modules:
            log.warning("OpenGL was imported before psfa.render; PYOPENGL_PLATFORM=egl may not take effect")
        os.environ["PYOPENGL_PLATFORM"] = "egl"
    elif current != "egl":
        log.warning("PYOPENGL_PLATFORM=%s; psfa renders headless with egl only", current)


def check_egl_library() -> None:
    """Raise :class:`RenderUnavailable` when no EGL library can be loaded."""
    for name in ("libEGL.so.1", "libEGL.so"):
        try:
            ctypes.CDLL(name)
            return
        except OSError:
            continue
    raise RenderUnavailable(f"offscreen rendering needs EGL: apt-get install {EGL_PACKAGES} "
                            "(exports to npz/obj/ply/glb work without it)")


class EglContext:
    """A headless OpenGL 4.1 core context (pyrender's EGL platform)."""

    def __init__(self) -> None:
        select_egl()
        check_egl_library()
        try:
            from pyrender.platforms.egl import EGLPlatform

            self._platform = EGLPlatform(1, 1)
            self._platform.init_context()
            self._platform.make_current()
        except Exception as exc:  # EGL/driver failures come as many exception types
            raise RenderUnavailable(f"cannot create an EGL context ({type(exc).__name__}: {exc}); "
                                    f"apt-get install {EGL_PACKAGES}, or run `psfa doctor`") from exc

    def make_current(self) -> None:
        self._platform.make_current()

    def delete(self) -> None:
        if self._platform is not None:
            self._platform.delete_context()
            self._platform = None


def compile_program(vertex_src: str, fragment_src: str) -> int:
    """Compile and link a GLSL program; raises RuntimeError with the driver's log on failure."""
    from OpenGL import GL

    def shader(kind: int, src: str) -> int:
        sid = GL.glCreateShader(kind)
        GL.glShaderSource(sid, src)
        GL.glCompileShader(sid)
        if not GL.glGetShaderiv(sid, GL.GL_COMPILE_STATUS):
            raise RuntimeError(f"shader compile failed: {GL.glGetShaderInfoLog(sid)!r}")
        return sid

    vs, fs = shader(GL.GL_VERTEX_SHADER, vertex_src), shader(GL.GL_FRAGMENT_SHADER, fragment_src)
    prog = GL.glCreateProgram()
    GL.glAttachShader(prog, vs)
    GL.glAttachShader(prog, fs)
    GL.glLinkProgram(prog)
    if not GL.glGetProgramiv(prog, GL.GL_LINK_STATUS):
        raise RuntimeError(f"shader link failed: {GL.glGetProgramInfoLog(prog)!r}")
    GL.glDeleteShader(vs)
    GL.glDeleteShader(fs)
    return prog


class Framebuffer:
    """An RGBA8 + depth framebuffer, optionally multisampled and resolved into a plain one."""

    def __init__(self, width: int, height: int, samples: int = 0) -> None:
        from OpenGL import GL

        self.width, self.height, self.samples = width, height, samples
        self._fbos: list[int] = []
        self._rbos: list[int] = []
        self.resolve = self._make(0)
        self.draw = self._make(samples) if samples > 0 else self.resolve
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.draw)

    def _make(self, samples: int) -> int:
        from OpenGL import GL

        fbo = int(GL.glGenFramebuffers(1))
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, fbo)
        color, depth = (int(x) for x in GL.glGenRenderbuffers(2))
        for rbo, fmt, attach in ((color, GL.GL_RGBA8, GL.GL_COLOR_ATTACHMENT0),
                                 (depth, GL.GL_DEPTH_COMPONENT24, GL.GL_DEPTH_ATTACHMENT)):
            GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, rbo)
            if samples:
                GL.glRenderbufferStorageMultisample(GL.GL_RENDERBUFFER, samples, fmt, self.width, self.height)
            else:
                GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, fmt, self.width, self.height)
            GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, attach, GL.GL_RENDERBUFFER, rbo)
        if GL.glCheckFramebufferStatus(GL.GL_FRAMEBUFFER) != GL.GL_FRAMEBUFFER_COMPLETE:
            raise RenderUnavailable("the OpenGL driver cannot create an offscreen framebuffer")
        self._fbos.append(fbo)
        self._rbos += [color, depth]
        return fbo

    def bind(self) -> None:
        from OpenGL import GL

        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.draw)
        GL.glViewport(0, 0, self.width, self.height)

    def read_rgb(self) -> np.ndarray:
        """``(H, W, 3)`` uint8 of what was drawn, rows in GL order (bottom row first)."""
        from OpenGL import GL

        if self.draw != self.resolve:
            GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, self.draw)
            GL.glBindFramebuffer(GL.GL_DRAW_FRAMEBUFFER, self.resolve)
            GL.glBlitFramebuffer(0, 0, self.width, self.height, 0, 0, self.width, self.height,
                                 GL.GL_COLOR_BUFFER_BIT, GL.GL_NEAREST)
        GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, self.resolve)
        GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 1)
        buf = GL.glReadPixels(0, 0, self.width, self.height, GL.GL_RGB, GL.GL_UNSIGNED_BYTE)
        return np.frombuffer(buf, dtype=np.uint8).reshape(self.height, self.width, 3)

    def delete(self) -> None:
        from OpenGL import GL

        if self._fbos:
            GL.glDeleteFramebuffers(len(self._fbos), self._fbos)
            GL.glDeleteRenderbuffers(len(self._rbos), self._rbos)
            self._fbos, self._rbos = [], []
