"""The embedded broker's message files appear whole: a consumer never reads a half-written one."""

from __future__ import annotations

import threading

from kombu import Connection

from worker.fs_broker import TRANSPORT


def test_concurrent_publish_and_consume_loses_nothing(tmp_path) -> None:
    folder = tmp_path / "queue"
    folder.mkdir()
    opts = {"data_folder_in": str(folder), "data_folder_out": str(folder), "store_processed": False,
            "processed_folder": str(tmp_path)}
    n = 300
    payload = {"body": "x" * 20000}  # large enough that a write takes a while
    got, errors = [], []
    with Connection("filesystem://", transport=TRANSPORT, transport_options=opts) as pub, \
            Connection("filesystem://", transport=TRANSPORT, transport_options=opts) as sub:
        put, get = pub.default_channel, sub.default_channel

        def consume() -> None:
            while len(got) < n and not errors:
                try:
                    got.append(get._get("cpu"))
                except Exception as exc:  # noqa: BLE001 - Empty, or the decode error this test is about
                    if type(exc).__name__ != "Empty":
                        errors.append(exc)

        reader = threading.Thread(target=consume)
        reader.start()
        for i in range(n):
            put._put("cpu", {**payload, "i": i})
        reader.join(30)
    assert not errors and sorted(m["i"] for m in got) == list(range(n))
    assert not list(folder.iterdir())  # nothing left behind, no partial files
