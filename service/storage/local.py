"""Artifact store in a local folder (the embedded default)."""

from __future__ import annotations

import hashlib
import os
import shutil
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

from service.storage.base import CHUNK, Storage, StorageUnavailable, StoredObject, hashing_chunks


def _unavailable(action: str, key: str, exc: OSError) -> StorageUnavailable:
    """The outage for a failed write, naming the OS reason but not the local path."""
    return StorageUnavailable(f"cannot {action} {key!r} in the artifact store: {exc.strerror or type(exc).__name__}")


class LocalStorage(Storage):
    def __init__(self, root: Path) -> None:
        self.root = root.resolve()
        self.root.mkdir(parents=True, exist_ok=True)

    def _path(self, key: str) -> Path:
        path = (self.root / key).resolve()
        if path != self.root and self.root not in path.parents:
            raise ValueError(f"key {key!r} escapes the store")
        return path

    def put_stream(self, key: str, stream: BinaryIO, limit: int | None = None) -> StoredObject:
        """Write atomically (temp file, fsync, rename); an OS error is a :class:`StorageUnavailable`."""
        target = self._path(key)
        try:
            return self._write(key, target, stream, limit)
        except OSError as e:
            raise _unavailable("write", key, e) from e

    def _write(self, key: str, target: Path, stream: BinaryIO, limit: int | None) -> StoredObject:
        """The write itself; OS errors pass up to :meth:`put_stream`."""
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = target.with_name(f".{target.name}.{uuid.uuid4().hex}.part")
        digest = hashlib.sha256()
        size = 0
        try:
            with open(tmp, "wb") as f:
                for chunk in hashing_chunks(stream, limit, digest):
                    f.write(chunk)
                    size += len(chunk)
                f.flush()
                os.fsync(f.fileno())
            tmp.replace(target)  # atomic: readers never see a partial file
        finally:
            tmp.unlink(missing_ok=True)
        return StoredObject(key, size, digest.hexdigest())

    def size(self, key: str) -> int:
        return self._path(key).stat().st_size

    def exists(self, key: str) -> bool:
        return self._path(key).is_file()

    def iter_range(self, key: str, start: int = 0, end: int | None = None) -> Iterator[bytes]:
        with open(self._path(key), "rb") as f:
            f.seek(start)
            remaining = None if end is None else end - start + 1
            while remaining is None or remaining > 0:
                chunk = f.read(CHUNK if remaining is None else min(CHUNK, remaining))
                if not chunk:
                    return
                if remaining is not None:
                    remaining -= len(chunk)
                yield chunk

    def delete_prefix(self, prefix: str) -> int:
        path = self._path(prefix)
        try:
            if path.is_file():
                path.unlink()
                return 1
            if path.is_dir():
                n = sum(1 for p in path.rglob("*") if p.is_file())
                shutil.rmtree(path)
                return n
        except OSError as e:
            raise _unavailable("delete", prefix, e) from e
        return 0

    def download_to(self, key: str, path: Path) -> Path:
        shutil.copyfile(self._path(key), path)
        return path

    def list(self, prefix: str) -> list[str]:
        base = self._path(prefix)
        if not base.is_dir():
            return []
        return sorted(f"{prefix}/{p.relative_to(base).as_posix()}" for p in base.rglob("*")
                      if p.is_file() and not p.name.endswith(".part"))

    def local_path(self, key: str) -> Path | None:
        return self._path(key)
