"""Artifact storage: a local folder by default, S3-compatible by ``s3://bucket/prefix``."""

from __future__ import annotations

from pathlib import Path
from urllib.parse import urlparse

from service.storage.base import Storage, StorageUnavailable, StoredObject, TooLarge

__all__ = ["Storage", "StorageUnavailable", "StoredObject", "TooLarge", "open_storage"]


def open_storage(url: str) -> Storage:
    """The store for ``file:///path`` or ``s3://bucket/prefix``."""
    parsed = urlparse(url)
    if parsed.scheme == "file":
        from service.storage.local import LocalStorage

        return LocalStorage(Path(parsed.path))
    if parsed.scheme == "s3":
        from service.storage.s3 import S3Storage

        return S3Storage(parsed.netloc, parsed.path)
    raise ValueError(f"unsupported storage URL {url!r} (file:// or s3://)")
