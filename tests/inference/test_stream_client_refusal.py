"""The reference stream client (psfa/streaming/client.py) reports a refusal as :class:`StreamRefused`
however it arrives: as the server's error message before the client could send its start (a bad key is
refused on connect, so the close may reach the client before its first send), or as a bare close.
The servers here are small websockets servers that refuse at once, as service/routes/stream.py does."""

from __future__ import annotations

import asyncio
import json

import numpy as np
import pytest
import websockets

from psfa.streaming.client import StreamRefused, stream_audio

ERROR = {"type": "error", "code": "unauthorized", "status": 401, "detail": "the API key is not valid"}


async def _refuse_with_message(ws) -> None:
    await ws.send(json.dumps(ERROR))
    await ws.close(4401, "the API key is not valid")


async def _refuse_with_close(ws) -> None:
    await ws.close(4401, "the API key is not valid")


async def _refuse_mid_stream(ws) -> None:
    json.loads(await ws.recv())
    await ws.send(json.dumps({"type": "started", "lookahead_ms": 80.0}))
    await ws.recv()
    await ws.send(json.dumps({**ERROR, "code": "stream-overflow", "status": 413, "detail": "too much audio"}))
    await ws.close(4413, "too much audio")


async def _run(handler, tries: int, seconds: float = 1.0) -> list[StreamRefused]:
    errors = []
    async with websockets.serve(handler, "127.0.0.1", 0, max_queue=None) as server:  # reads all: no back-pressure
        port = server.sockets[0].getsockname()[1]
        for _ in range(tries):
            with pytest.raises(StreamRefused) as info:
                await stream_audio(f"http://127.0.0.1:{port}", "psfa_bad", np.zeros(int(16000 * seconds), np.float32),
                                   "sub_x")
            errors.append(info.value)
    return errors


def test_a_refusal_sent_on_connect_is_the_servers_error_every_time() -> None:
    errors = asyncio.run(_run(_refuse_with_message, 30))
    assert [e.message["code"] for e in errors] == ["unauthorized"] * 30
    assert str(errors[0]) == "unauthorized: the API key is not valid"


def test_a_bare_close_is_a_refusal_with_its_code_and_reason() -> None:
    (error,) = asyncio.run(_run(_refuse_with_close, 1))
    assert error.message == {"code": "closed-4401", "detail": "the API key is not valid"}


def test_a_refusal_mid_stream_is_the_servers_error() -> None:
    # 3 s of audio: the client has sent its 1 s ahead and waits for frames when the refusal comes
    errors = asyncio.run(_run(_refuse_mid_stream, 5, seconds=3.0))
    assert {e.message["code"] for e in errors} == {"stream-overflow"}
