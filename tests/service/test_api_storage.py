"""Artifact stores: the local folder (real) and the S3 backend against moto's S3 server over HTTP (the
real boto3 client of service/storage/s3.py; no stand-in)."""

from __future__ import annotations

import io

import pytest

from service.storage import TooLarge, open_storage
from service.storage.local import LocalStorage
from service.storage.s3 import PART, S3Storage


class SmallPages:
    """The real S3 client, with ``list_objects_v2`` pages of 2 keys, so that listing must follow
    continuation tokens (S3's own page is 1000 keys)."""

    def __init__(self, client) -> None:
        self._client = client

    def list_objects_v2(self, **kwargs):
        return self._client.list_objects_v2(MaxKeys=2, **kwargs)

    def __getattr__(self, name):
        return getattr(self._client, name)


@pytest.fixture(params=["local", "s3"])
def store(request, tmp_path):
    if request.param == "local":
        return open_storage(f"file://{tmp_path / 'store'}")
    s3 = request.getfixturevalue("s3_server")
    return S3Storage(s3.new_bucket(), "pre/fix", client=SmallPages(s3.client()))


def test_s3_url_uses_the_aws_environment(s3_server, monkeypatch) -> None:
    """``PSFA_STORAGE_URL=s3://bucket/prefix`` with the endpoint from ``AWS_ENDPOINT_URL``, as deployed."""
    for k, v in s3_server.env().items():
        monkeypatch.setenv(k, v)
    bucket = s3_server.new_bucket()
    store = open_storage(f"s3://{bucket}/deploy")
    store.put_stream("k/v.txt", io.BytesIO(b"hello"))
    store.probe_write()
    assert s3_server.keys(bucket) == ["deploy/k/v.txt"]
    assert b"".join(store.iter_range("k/v.txt", 1, 3)) == b"ell"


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
    else:  # the multipart upload was aborted
        assert not store.client.list_multipart_uploads(Bucket=store.bucket).get("Uploads")


def test_local_keys_cannot_escape(tmp_path) -> None:
    store = LocalStorage(tmp_path / "s")
    with pytest.raises(ValueError):
        store.put_stream("../outside", io.BytesIO(b"x"))


def test_concurrent_fetches_of_one_folder(s3_server, tmp_path) -> None:
    """Pool processes of one worker fetch the same checkpoint folder at once: each download has its own
    temporary name (before: one ``<name>.part`` for all, so one fetch could move another's file away)."""
    import threading

    store = S3Storage(s3_server.new_bucket(), "c", client=s3_server.client())
    for i in range(4):
        store.put_stream(f"ck/f{i}.bin", io.BytesIO(bytes([i]) * 300_000))
    errors: list[BaseException] = []

    def fetch() -> None:
        try:
            store.fetch_dir("ck", tmp_path / "cache")
        except BaseException as e:  # noqa: BLE001 - reported below
            errors.append(e)

    threads = [threading.Thread(target=fetch) for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert not errors, errors
    got = sorted(p.name for p in (tmp_path / "cache").iterdir())
    assert got == [f"f{i}.bin" for i in range(4)], got  # and no .part file left
    assert all((tmp_path / "cache" / f"f{i}.bin").read_bytes() == bytes([i]) * 300_000 for i in range(4))
