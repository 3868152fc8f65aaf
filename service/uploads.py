"""Streaming uploads: copy a multipart file to a local spool file with a byte limit and a SHA-256,
validate it there, then move it into the artifact store under a generated key."""

from __future__ import annotations

import fcntl
import hashlib
import logging
import os
import shutil
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from psfa.settings import Settings
from service.domain.problems import Problem
from service.storage.base import CHUNK

log = logging.getLogger(__name__)


@dataclass
class Spooled:
    path: Path
    size: int
    sha256: str


#: a spool file untouched this long (s) is removed by sweep_spool even when its lock cannot be tested
SPOOL_STALE_S = 3600.0


def spool_dir(settings: Settings) -> Path:
    """Where uploads are spooled while they are checked: ``<data_dir>/tmp/uploads``."""
    return settings.data_dir / "tmp" / "uploads"


def _in_use(path: Path) -> bool | None:
    """Whether a live process holds the spool file's lock (:func:`spool` holds it while the file
    exists); None when locks cannot be tested here."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        return True  # gone already: nothing to do
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    except OSError:
        return None
    finally:
        os.close(fd)  # releases the probe's lock
    return False


def sweep_spool(settings: Settings, stale_s: float = SPOOL_STALE_S) -> int:
    """Remove spool files no live upload holds: those whose lock is free (their process died, e.g. a
    ``kill -9`` of the API mid-upload: the kernel released the lock), and any untouched for ``stale_s``
    seconds where locks cannot be tested. Returns how many were removed."""
    folder = spool_dir(settings)
    if not folder.is_dir():
        return 0
    cutoff = time.time() - stale_s
    removed = 0
    for path in folder.iterdir():
        try:
            if not path.is_file():
                continue
            in_use = _in_use(path)
            if in_use is False or (in_use is None and path.stat().st_mtime < cutoff):
                path.unlink()
                removed += 1
        except FileNotFoundError:  # another process swept it first
            continue
    if removed:
        log.info("removed %d abandoned upload spool file(s) from %s", removed, folder)
    return removed


def _open_locked(folder: Path, suffix: str) -> tuple[Path, BinaryIO]:
    """A new spool file, open for writing and locked (``flock``) for as long as it is open. A sweep may
    remove a file between its creation and its lock; then the file is made again under a new name."""
    while True:
        path = folder / f"{uuid.uuid4().hex}{suffix}"
        f = open(path, "xb")
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:  # no locks on this filesystem: sweep_spool falls back to the file's age
            pass
        try:
            if os.stat(path).st_ino == os.fstat(f.fileno()).st_ino:
                return path, f
        except FileNotFoundError:
            pass
        f.close()  # swept before it was locked: try another name


@contextmanager
def spool(stream: BinaryIO, settings: Settings, suffix: str = "") -> Iterator[Spooled]:
    """Copy ``stream`` to ``<data_dir>/tmp/uploads``; 413 past ``max_upload_bytes``; the file is removed
    after, whether the upload is kept, refused or cut off. It is locked while it exists, so that a
    process starting meanwhile (:func:`sweep_spool`) tells a live upload from one whose process died."""
    folder = spool_dir(settings)
    folder.mkdir(parents=True, exist_ok=True)
    path, f = _open_locked(folder, suffix)
    digest = hashlib.sha256()
    size = 0
    limit = settings.max_upload_bytes
    try:
        with f:  # the lock lives as long as the file is open: up to its removal below
            while chunk := stream.read(CHUNK):
                size += len(chunk)
                if size > limit:
                    raise Problem("payload-too-large", f"uploads are limited to {settings.max_upload_mb} MB")
                digest.update(chunk)
                f.write(chunk)
            f.flush()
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
            ".zip": "application/zip", ".obj": "text/plain", ".ply": "application/octet-stream",
            ".json": "application/json", ".csv": "text/csv"}.get(
        ext, "application/octet-stream")


def copy_local(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(src, dst)
