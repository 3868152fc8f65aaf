"""Mesh exports of an :class:`~psfa.export.animation.Animation`: NPZ, OBJ/PLY sequences (zip), glTF binary,
and ARKit-52 blendshape weights (JSON + Live Link Face CSV + GLB, :mod:`psfa.export.arkit`).

``write(animation, format, out_path)`` is the one entry point; it returns the files written, the
requested one first (a GLB may bring its audio track alongside; ``arkit`` writes ``.json``, ``.csv``
and ``.glb`` beside each other).
"""

from __future__ import annotations

import logging
from pathlib import Path

from psfa.export.animation import Animation, AnimationError
from psfa.export.gltf import write_glb
from psfa.export.sequence import write_sequence_zip

log = logging.getLogger(__name__)

#: Formats :func:`write` accepts, with the file suffix each one gets.
FORMATS = {"npz": ".npz", "obj": ".zip", "ply": ".zip", "glb": ".glb", "arkit": ".json"}


def write(animation: Animation, format: str, out_path: Path | str, **options: object) -> list[Path]:
    """Write ``animation`` as ``format`` (``npz | obj | ply | glb | arkit``) to ``out_path``.

    Options go to the format's writer: ``glb`` takes ``config=GlbConfig(...)``; ``obj`` / ``ply``
    take ``config=SequenceConfig(...)``; ``arkit`` takes ``config=ArkitConfig(...)``. Returns the written
    paths, ``out_path`` first.
    """
    fmt = format.lower().lstrip(".")
    out = Path(out_path)
    if fmt not in FORMATS:
        raise AnimationError(f"unknown export format {format!r}; choose one of {', '.join(FORMATS)}")
    if not isinstance(animation, Animation):
        raise AnimationError(f"expected an Animation, got {type(animation).__name__}")
    out.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "npz":
        if options:
            raise AnimationError(f"npz export takes no options, got {sorted(options)}")
        paths = [animation.save_npz(out)]
    elif fmt in ("obj", "ply"):
        paths = [write_sequence_zip(animation, out, fmt, **options)]  # type: ignore[arg-type]
    elif fmt == "arkit":
        # deferred: the ARKit solver loads scipy.optimize / sparse.linalg (~0.5 s); every import of
        # psfa.export.animation runs this package, so only an ARKit export pays for it
        from psfa.export.arkit import write_arkit

        paths = write_arkit(animation, out, **options)  # type: ignore[arg-type]
    else:
        paths = write_glb(animation, out, **options)  # type: ignore[arg-type]
    log.info("wrote %s (%s)", paths[0], fmt)
    return paths


__all__ = ["FORMATS", "Animation", "AnimationError", "write"]
