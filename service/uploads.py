"""Streaming uploads: copy a multipart file to a local spool file with a byte limit and a SHA-256,
validate it there, then move it into the artifact store under a generated key."""

from __future__ import annotations

import hashlib
import logging
import shutil
import time
import uuid
from contextlib import contextmanager
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from psfa.settings import Settings
from service.problems import Problem
from service.storage.base import CHUNK

log = logging.getLogger(__name__)


@dataclass
class Spooled:
    path: Path
    size: int
    sha256: str


#: a spool file untouched this long (s) belongs to an upload whose process died; sweep_spool removes it
SPOOL_STALE_S = 3600.0


def spool_dir(settings: Settings) -> Path:
    """Where uploads are spooled while they are checked: ``<data_dir>/tmp/uploads``."""
    return settings.data_dir / "tmp" / "uploads"


def sweep_spool(settings: Settings, stale_s: float = SPOOL_STALE_S) -> int:
    """Remove spool files not written for ``stale_s`` seconds (left by a process killed mid-upload; a
    live upload rewrites its file continuously). Returns how many were removed."""
    folder = spool_dir(settings)
    if not folder.is_dir():
        return 0
    cutoff = time.time() - stale_s
    removed = 0
    for path in folder.iterdir():
        try:
            if path.is_file() and path.stat().st_mtime < cutoff:
                path.unlink()
                removed += 1
        except FileNotFoundError:  # another process swept it first
            continue
    if removed:
        log.info("removed %d stale upload spool file(s) from %s", removed, folder)
    return removed


@contextmanager
def spool(stream: BinaryIO, settings: Settings, suffix: str = "") -> Iterator[Spooled]:
    """Copy ``stream`` to ``<data_dir>/tmp/uploads``; 413 past ``max_upload_bytes``; the file is removed
    after, whether the upload is kept, refused or cut off."""
    folder = spool_dir(settings)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{uuid.uuid4().hex}{suffix}"
    digest = hashlib.sha256()
    size = 0
    limit = settings.max_upload_bytes
    try:
        with open(path, "wb") as f:
            while chunk := stream.read(CHUNK):
                size += len(chunk)
                if size > limit:
                    raise Problem("payload-too-large", f"uploads are limited to {settings.max_upload_mb} MB")
                digest.update(chunk)
                f.write(chunk)
        if size == 0:
            raise Problem("missing-file", "the uploaded file is empty")
        yield Spooled(path, size, digest.hexdigest())
    finally:
        path.unlink(missing_ok=True)


_EXT = {"mp4": ".mp4", "mov,mp4,m4a,3gp,3g2,mj2": ".mp4", "matroska,webm": ".mkv", "mpeg": ".mpg",
        "flac": ".flac", "wav": ".wav", "mp3": ".mp3", "ogg": ".ogg", "flv": ".flv", "avi": ".avi"}


def extension_for(container_format: str) -> str:
    """A file extension for a PyAV container name (never the user's file name)."""
    return _EXT.get(container_format, ".bin")


def content_type_for(ext: str) -> str:
    return {".mp4": "video/mp4", ".mkv": "video/x-matroska", ".mpg": "video/mpeg", ".flac": "audio/flac",
            ".wav": "audio/wav", ".mp3": "audio/mpeg", ".ogg": "audio/ogg", ".flv": "video/x-flv",
            ".avi": "video/x-msvideo", ".npz": "application/octet-stream", ".glb": "model/gltf-binary",
            ".zip": "application/zip", ".obj": "text/plain", ".ply": "application/octet-stream"}.get(
        ext, "application/octet-stream")


def copy_local(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(src, dst)
