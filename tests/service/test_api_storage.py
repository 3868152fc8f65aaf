"""Artifact stores: the local folder (real) and the S3 backend against an in-memory stand-in for the
S3 API (no S3 or MinIO server can run here; the stand-in implements the calls S3Storage makes)."""

from __future__ import annotations

import io

import pytest

from service.storage import TooLarge, open_storage
from service.storage.local import LocalStorage
from service.storage.s3 import PART, S3Storage


class FakeS3:
    class exceptions:  # noqa: N801 - mirrors boto3's client.exceptions
        class ClientError(Exception):
            pass

    def __init__(self) -> None:
        self.objects: dict[str, bytes] = {}
        self.uploads: dict[str, dict[int, bytes]] = {}

    def create_multipart_upload(self, Bucket, Key):  # noqa: N803
        self.uploads[Key] = {}
        return {"UploadId": Key}

    def upload_part(self, Bucket, Key, UploadId, PartNumber, Body):  # noqa: N803
        self.uploads[UploadId][PartNumber] = Body
        return {"ETag": f"e{PartNumber}"}

    def complete_multipart_upload(self, Bucket, Key, UploadId, MultipartUpload):  # noqa: N803
        parts = self.uploads.pop(UploadId)
        self.objects[Key] = b"".join(parts[p["PartNumber"]] for p in MultipartUpload["Parts"])

    def abort_multipart_upload(self, Bucket, Key, UploadId):  # noqa: N803
        self.uploads.pop(UploadId, None)

    def head_object(self, Bucket, Key):  # noqa: N803
        if Key not in self.objects:
            raise self.exceptions.ClientError("404")
        return {"ContentLength": len(self.objects[Key])}

    def get_object(self, Bucket, Key, Range):  # noqa: N803
        a, b = Range.removeprefix("bytes=").split("-")
        data = self.objects[Key][int(a): (int(b) + 1) if b else None]

        class Body:
            def iter_chunks(self, n):
                for i in range(0, len(data), n):
                    yield data[i:i + n]

        return {"Body": Body()}

    def list_objects_v2(self, Bucket, Prefix, ContinuationToken=None):  # noqa: N803
        keys = sorted(k for k in self.objects if k.startswith(Prefix))
        start = int(ContinuationToken or 0)
        page = keys[start:start + 2]
        more = start + 2 < len(keys)
        return {"Contents": [{"Key": k} for k in page], "IsTruncated": more,
                **({"NextContinuationToken": str(start + 2)} if more else {})}

    def delete_objects(self, Bucket, Delete):  # noqa: N803
        for o in Delete["Objects"]:
            self.objects.pop(o["Key"], None)

    def download_file(self, bucket, key, path):
        with open(path, "wb") as f:
            f.write(self.objects[key])


@pytest.fixture(params=["local", "s3"])
def store(request, tmp_path):
    if request.param == "local":
        return open_storage(f"file://{tmp_path / 'store'}")
    return S3Storage("bucket", "pre/fix", client=FakeS3())


def test_put_range_list_delete(store, tmp_path) -> None:
    data = bytes(range(256)) * 40000  # > one S3 part
    assert len(data) > PART
    obj = store.put_stream("a/b/x.bin", io.BytesIO(data))
    assert obj.size == len(data) and store.size("a/b/x.bin") == len(data)
    assert b"".join(store.iter_range("a/b/x.bin", 100, 199)) == data[100:200]
    assert b"".join(store.iter_range("a/b/x.bin")) == data
    store.put_stream("a/b/y.bin", io.BytesIO(b"y"))
    store.put_stream("a/c.bin", io.BytesIO(b""))
    assert store.list("a/b") == ["a/b/x.bin", "a/b/y.bin"]
    got = store.fetch_dir("a/b", tmp_path / "copy")
    assert (got / "y.bin").read_bytes() == b"y"
    assert store.delete_prefix("a/b") == 2 and not store.exists("a/b/x.bin") and store.exists("a/c.bin")


def test_limit_keeps_nothing(store) -> None:
    with pytest.raises(TooLarge):
        store.put_stream("big", io.BytesIO(b"x" * 5000), limit=4000)
    assert not store.exists("big")
    if isinstance(store, LocalStorage):
        assert not list(store.root.rglob("*.part"))
    else:
        assert not store.client.uploads  # the multipart upload was aborted


def test_local_keys_cannot_escape(tmp_path) -> None:
    store = LocalStorage(tmp_path / "s")
    with pytest.raises(ValueError):
        store.put_stream("../outside", io.BytesIO(b"x"))
