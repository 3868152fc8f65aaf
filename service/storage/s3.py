"""S3-compatible artifact store (AWS S3, MinIO ...) through boto3.

URL ``s3://bucket/prefix``; endpoint and credentials from the usual AWS variables
(``AWS_ENDPOINT_URL``, ``AWS_ACCESS_KEY_ID``, ``AWS_SECRET_ACCESS_KEY``, ``AWS_DEFAULT_REGION``).
Uploads are multipart uploads: an object appears only when the upload completes.
"""

from __future__ import annotations

import hashlib
import logging
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO

from service.storage.base import CHUNK, PROBE_PREFIX, Storage, StorageUnavailable, StoredObject, TooLarge

log = logging.getLogger(__name__)

PART = 8 * 1024 * 1024


def _client_errors(client: Any) -> tuple[type[BaseException], ...]:
    """What the S3 client raises when a call fails: its ``ClientError`` (refused: access denied, no such
    bucket, throttling ...) and botocore's transport errors (endpoint unreachable, timeouts)."""
    errors: list[type[BaseException]] = [client.exceptions.ClientError]
    try:
        from botocore.exceptions import BotoCoreError, ClientError
    except ImportError:  # pragma: no cover - boto3 always brings botocore
        return tuple(errors)
    return (*errors, ClientError, BotoCoreError)


def _reason(exc: BaseException) -> str:
    """The S3 error code (``AccessDenied``, ``NoSuchBucket`` ...) or the error's class name."""
    response = getattr(exc, "response", None)
    code = response.get("Error", {}).get("Code") if isinstance(response, dict) else None
    return str(code or type(exc).__name__)


class S3Storage(Storage):
    def __init__(self, bucket: str, prefix: str = "", client: Any | None = None) -> None:
        import boto3

        self.bucket = bucket
        self.prefix = prefix.strip("/")
        self.client = client or boto3.client("s3")

    def _key(self, key: str) -> str:
        return f"{self.prefix}/{key}" if self.prefix else key

    def put_stream(self, key: str, stream: BinaryIO, limit: int | None = None) -> StoredObject:
        """A multipart upload; a failing S3 call is a :class:`StorageUnavailable`."""
        try:
            return self._upload(key, stream, limit)
        except _client_errors(self.client) as e:
            raise StorageUnavailable(f"cannot write {key!r} to the artifact store: {_reason(e)}") from e

    def _upload(self, key: str, stream: BinaryIO, limit: int | None) -> StoredObject:
        """The upload itself; client errors pass up to :meth:`put_stream`."""
        full = self._key(key)
        digest = hashlib.sha256()
        upload = self.client.create_multipart_upload(Bucket=self.bucket, Key=full)
        parts: list[dict] = []
        size = 0
        try:
            buf = bytearray()
            while True:
                chunk = stream.read(CHUNK)
                if chunk:
                    size += len(chunk)
                    if limit is not None and size > limit:
                        raise TooLarge(f"more than {limit} bytes")
                    digest.update(chunk)
                    buf += chunk
                if len(buf) >= PART or (not chunk and (buf or not parts)):
                    n = len(parts) + 1
                    r = self.client.upload_part(Bucket=self.bucket, Key=full, UploadId=upload["UploadId"],
                                                PartNumber=n, Body=bytes(buf))
                    parts.append({"ETag": r["ETag"], "PartNumber": n})
                    buf.clear()
                if not chunk:
                    break
            self.client.complete_multipart_upload(Bucket=self.bucket, Key=full, UploadId=upload["UploadId"],
                                                  MultipartUpload={"Parts": parts})
        except BaseException:
            self._abort(full, upload["UploadId"])
            raise
        return StoredObject(key, size, digest.hexdigest())

    def _abort(self, full: str, upload_id: str) -> None:
        """Abort a multipart upload, best effort: the error that caused it is the one to report."""
        try:
            self.client.abort_multipart_upload(Bucket=self.bucket, Key=full, UploadId=upload_id)
        except _client_errors(self.client):
            log.warning("could not abort the multipart upload of %s", full, exc_info=True)

    def probe_write(self) -> None:
        """One small ``put_object`` and its ``delete_object`` (readiness)."""
        full = self._key(f"{PROBE_PREFIX}/{uuid.uuid4().hex}")
        try:
            self.client.put_object(Bucket=self.bucket, Key=full, Body=b"psfa write probe\n")
            self.client.delete_object(Bucket=self.bucket, Key=full)
        except _client_errors(self.client) as e:
            raise StorageUnavailable(f"cannot write to the artifact store: {_reason(e)}") from e

    def size(self, key: str) -> int:
        try:
            return int(self.client.head_object(Bucket=self.bucket, Key=self._key(key))["ContentLength"])
        except self.client.exceptions.ClientError as e:
            raise FileNotFoundError(key) from e

    def exists(self, key: str) -> bool:
        try:
            self.size(key)
            return True
        except FileNotFoundError:
            return False

    def iter_range(self, key: str, start: int = 0, end: int | None = None) -> Iterator[bytes]:
        rng = f"bytes={start}-{'' if end is None else end}"
        body = self.client.get_object(Bucket=self.bucket, Key=self._key(key), Range=rng)["Body"]
        yield from body.iter_chunks(CHUNK)

    def list(self, prefix: str) -> list[str]:
        keys: list[str] = []
        token: dict = {}
        base = self._key(prefix).rstrip("/") + "/"
        while True:
            r = self.client.list_objects_v2(Bucket=self.bucket, Prefix=base, **token)
            strip = len(self._key("")) if self.prefix else 0
            keys += [o["Key"][strip:] for o in r.get("Contents", [])]
            if not r.get("IsTruncated"):
                return sorted(keys)
            token = {"ContinuationToken": r["NextContinuationToken"]}

    def delete_prefix(self, prefix: str) -> int:
        try:
            keys = self.list(prefix)
            if self.exists(prefix):
                keys.append(prefix)
            for i in range(0, len(keys), 1000):
                self.client.delete_objects(Bucket=self.bucket, Delete={
                    "Objects": [{"Key": self._key(k)} for k in keys[i:i + 1000]]})
        except _client_errors(self.client) as e:
            raise StorageUnavailable(f"cannot delete {prefix!r} from the artifact store: {_reason(e)}") from e
        return len(keys)

    def download_to(self, key: str, path: Path) -> Path:
        self.client.download_file(self.bucket, self._key(key), str(path))
        return path
