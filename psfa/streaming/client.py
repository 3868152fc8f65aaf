"""The reference client of ``WS /v1/stream`` (``psfa stream``, the streaming benchmark).

It sends PCM16 chunks -- in real time (one chunk per chunk duration, as a microphone would) or as fast
as the server's flow control allows (never more than ``ahead_s`` of audio beyond the frames received
plus the look-ahead) -- and times each frame from the moment the client sent the audio that completed it
(the chunk holding sample ``(2 t + 8) * 320 + featurizer look-ahead``) to the frame's arrival: the
latency a caller sees, network included, algorithmic look-ahead excluded (stated by the server).
"""

from __future__ import annotations

import asyncio
import bisect
import json
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import websockets
from websockets.exceptions import ConnectionClosed

from psfa.streaming.frames import decode_frame


@dataclass
class StreamResult:
    frames: np.ndarray                      # (T, N, 3) float32 mm, or (T, 52) ARKit weights
    latencies_ms: list[float] = field(default_factory=list)
    start: dict = field(default_factory=dict)
    end: dict = field(default_factory=dict)
    wall_s: float = 0.0
    late_frames: int = 0
    """Real time only: frames that arrived after their audio's playback time + look-ahead + 100 ms."""

    def percentile(self, q: float) -> float:
        return float(np.percentile(self.latencies_ms, q)) if self.latencies_ms else float("nan")


class StreamRefused(RuntimeError):
    def __init__(self, message: dict) -> None:
        super().__init__(f"{message.get('code')}: {message.get('detail')}")
        self.message = message


def _closed_refusal(e: ConnectionClosed) -> StreamRefused:
    """A close without an error message before it, as a refusal: the server's ``4000 + status`` code
    and its reason (the error's detail)."""
    code, reason = (e.rcvd.code, e.rcvd.reason) if e.rcvd is not None else (None, str(e))
    return StreamRefused({"code": f"closed-{code}" if code is not None else "closed", "detail": reason})


def ws_url(url: str) -> str:
    """``http(s)://host[:port]`` or ``ws(s)://...`` -> the ``/v1/stream`` WebSocket URL."""
    base = url.rstrip("/")
    if base.startswith("http"):
        base = "ws" + base[4:]
    return base if base.endswith("/v1/stream") else base + "/v1/stream"


async def stream_audio(url: str, key: str, audio: np.ndarray, subject_id: str | None = None,
                       style_version_id: str | None = None, realtime: bool = False, chunk_ms: float = 20.0,
                       ahead_s: float = 1.0, dtype: str = "float16", gain_db: float | None = None,
                       output: str = "vertices") -> StreamResult:
    """Stream ``audio (S,)`` float32 16 kHz through the server at ``url``; see the module docstring.
    ``output``: ``vertices`` (displacement frames) or ``arkit`` (52 weights per frame)."""

    pcm = (np.clip(audio, -1.0, 1.0) * 32767).astype("<i2")
    chunk = max(1, int(16000 * chunk_ms / 1000.0))
    start_msg: dict[str, Any] = {"type": "start", "dtype": dtype, "output": output,
                 **({"subject_id": subject_id} if subject_id else {"style_version_id": style_version_id})}
    if gain_db is not None:
        start_msg["gain_db"] = gain_db
    frames: dict[int, np.ndarray] = {}
    arrived: dict[int, float] = {}
    sent_end: list[int] = []
    sent_at: list[float] = []
    async with websockets.connect(ws_url(url), additional_headers={"Authorization": f"Bearer {key}"},
                                  max_size=2 ** 24) as ws:
        t_open = time.monotonic()
        try:
            await ws.send(json.dumps(start_msg))
        except ConnectionClosed:
            pass  # refused before the start was read (bad key): the error message is buffered, read below
        try:
            hello = json.loads(await ws.recv())
        except ConnectionClosed as e:
            raise _closed_refusal(e) from e
        if hello.get("type") == "error":
            raise StreamRefused(hello)
        lookahead = float(hello["lookahead_ms"]) / 1000.0
        progress = asyncio.Event()
        end: dict = {}

        async def reader() -> None:
            try:
                async for msg in ws:
                    if isinstance(msg, bytes):
                        t, _, disp = decode_frame(msg)
                        frames[t] = disp
                        arrived[t] = time.monotonic()
                        progress.set()
                    else:
                        m = json.loads(msg)
                        if m.get("type") == "error":
                            raise StreamRefused(m)
                        if m.get("type") == "end":
                            end.update(m)
                            return
            finally:
                progress.set()  # a sender waiting for frames sees the reader is done

        task = asyncio.create_task(reader())
        t0 = time.monotonic()
        try:
            for i in range(0, pcm.size, chunk):
                if realtime:
                    delay = t0 + i / 16000.0 - time.monotonic()
                    if delay > 0:
                        await asyncio.sleep(delay)
                else:
                    while i / 16000.0 - len(frames) / 25.0 - lookahead > ahead_s and not task.done():
                        progress.clear()
                        await progress.wait()
                if task.done():
                    break
                await ws.send(pcm[i:i + chunk].tobytes())
                sent_end.append(min(pcm.size, i + chunk))
                sent_at.append(time.monotonic())
            end_at = time.monotonic()
            if not task.done():
                await ws.send(json.dumps({"type": "end"}))
        except ConnectionClosed:
            end_at = time.monotonic()  # the server closed mid-stream: the reader has its error message
        try:
            await task
        except ConnectionClosed as e:
            raise _closed_refusal(e) from e
    reach = hello.get("lookahead_ms", 560.0) * 16.0  # samples past a frame's time it needs
    lat, late = [], 0
    for t, at in arrived.items():
        need = int(t * 640 + reach)
        k = bisect.bisect_left(sent_end, need)
        sent = sent_at[k] if k < len(sent_at) else end_at
        lat.append((at - sent) * 1000.0)
        if realtime and at - (t0 + t / 25.0) > lookahead + 0.1:
            late += 1
    empty = np.zeros((0, 52) if output == "arkit" else (0, 0, 3), np.float32)
    out = np.stack([frames[t] for t in sorted(frames)]) if frames else empty
    return StreamResult(out, lat, hello, end, time.monotonic() - t_open, late)
