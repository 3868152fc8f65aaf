"""``WS /v1/stream``: real-time animation of speech as it arrives.

Protocol (see docs/benchmarks/streaming.md for the numbers):

1. Connect with an API key (``Authorization: Bearer psfa_...`` or ``X-API-Key``), or from the
   dashboard with its session cookie (then the ``Origin`` must be this host). The key needs ``write``.
2. Send a JSON text message ``{"type": "start", "subject_id": ...}`` (or ``"style_version_id"``), with
   optional ``"sample_rate": 16000``, ``"encoding": "pcm16"``, ``"dtype": "float16" | "float32"``,
   ``"gain_db"`` (a fixed input gain; default: a running loudness estimate), ``"mesh": true`` (the
   neutral mesh in the answer) and ``"output": "vertices" | "arkit"`` (per frame, the vertex
   displacements, or the 52 ARKit blendshape weights solved on the style's identity mesh).
3. The server answers ``{"type": "start", "session_id", "fps": 25, "num_vertices", "dtype", "output",
   "header_bytes", "lookahead_ms", "max_buffered_s", "models", "style_models", ...}`` (with ``"names"``,
   the 52 ARKit names in the order of the weights, for an ARKit stream). ``models`` is 1: a style enrolled
   with a companion model (``style_models`` 2, :mod:`psfa.inference.companion`) streams its first model
   alone, as the companion's phone recogniser cannot run on audio as it arrives; a job animates with both.
4. Send audio as binary messages of PCM16 little-endian mono 16 kHz, of any size. The server sends one
   binary message per frame as soon as the audio for it arrived (:mod:`psfa.streaming.frames`).
   Audio more than ``max_buffered_s`` ahead of the frames is refused (``stream-overflow``): pace by
   the frames received.
5. Send ``{"type": "end"}``: the server sends the remaining frames, then ``{"type": "end", "summary":
   {...}}`` and closes with 1000.

Errors are ``{"type": "error", "code", "type_uri", "title", "status", "detail"}`` (the fields of the
API's problem+json) followed by a close with code ``4000 + status`` (4400 bad message, 4401 no or bad
credentials, 4403 forbidden, 4404 unknown subject, 4409 subject not ready, 4413 too much buffered audio,
4408 idle, 4503 busy, 4500 internal).
"""

from __future__ import annotations

import asyncio
import json
import logging
import secrets
from typing import Any

from fastapi import APIRouter, WebSocket
from starlette.concurrency import run_in_threadpool
from starlette.types import Message
from starlette.websockets import WebSocketDisconnect, WebSocketState

from psfa.errors import UserError
from psfa.streaming.frames import DTYPES, HEADER_BYTES, KINDS, encode_frame
from service.auth import SESSION_COOKIE, Principal, _key_principal, _principal, load_session
from service.domain.problems import Problem, problem_body

log = logging.getLogger(__name__)

router = APIRouter(tags=["stream"])

#: stable codes of this endpoint beyond service/domain/problems.py's, with their status
_CODES = {"stream-overflow": (413, "Audio sent too far ahead of the frames"),
          "stream-idle": (408, "No message for too long"),
          "not-streamable": (422, "This model's featurizer cannot stream")}


class StreamError(Exception):
    def __init__(self, code: str, detail: str) -> None:
        super().__init__(detail)
        self.code, self.detail = code, detail


def _error_message(code: str, detail: str) -> dict:
    body = problem_body(code, detail)
    if code in _CODES:
        body["status"], body["title"] = _CODES[code]
    return {"type": "error", "code": code, "type_uri": body["type"], "title": body["title"],
            "status": body["status"], "detail": detail}


def _principal_of(ws: WebSocket) -> Principal:
    """The caller: an API key header, else the session cookie from a page of this origin."""
    auth = ws.headers.get("authorization", "")
    secret = auth[7:].strip() if auth.lower().startswith("bearer ") else ws.headers.get("x-api-key", "").strip()
    if secret:
        return _key_principal(ws, secret)
    cookie = ws.cookies.get(SESSION_COOKIE)
    if not cookie:
        raise Problem("unauthorized", "send an API key: Authorization: Bearer psfa_... or X-API-Key")
    origin = ws.headers.get("origin", "")
    host = ws.headers.get("host", "")
    if not origin or origin.split("://", 1)[-1] != host:
        raise Problem("forbidden", "a session cookie is accepted only from a page of this origin")
    check = load_session(ws.app.state.registry, cookie, ws.app.state.settings)
    if check.refused is not None:
        raise Problem("unauthorized", f"the session is not valid ({check.refused}); sign in again")
    assert check.key is not None  # not refused: the key is set
    return _principal(check.key, "session")


def _parse_start(text: str) -> dict:
    try:
        msg = json.loads(text)
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise StreamError("bad-request", "the start message is not valid JSON") from None
    if not isinstance(msg, dict) or msg.get("type") != "start":
        raise StreamError("bad-request", 'send {"type": "start", "subject_id": ...} first')
    if not (isinstance(msg.get("subject_id"), str) or isinstance(msg.get("style_version_id"), str)):
        raise StreamError("bad-request", "the start message needs a subject_id or a style_version_id")
    if msg.get("sample_rate", 16000) != 16000:
        raise StreamError("bad-request", "only 16000 Hz audio is accepted (sample_rate)")
    if msg.get("encoding", "pcm16") != "pcm16":
        raise StreamError("bad-request", "only encoding pcm16 (signed 16-bit little-endian, mono) is accepted")
    if msg.get("dtype") is not None and msg["dtype"] not in DTYPES:
        raise StreamError("bad-request", f"dtype must be one of {sorted(DTYPES)}")
    if msg.get("output", "vertices") not in KINDS:
        raise StreamError("bad-request", f"output must be one of {sorted(KINDS)}")
    gain = msg.get("gain_db")
    if gain is not None and (isinstance(gain, bool) or not isinstance(gain, (int, float)) or abs(gain) > 60):
        raise StreamError("bad-request", "gain_db must be a number of decibels within +-60")
    return msg


@router.websocket("/v1/stream")
async def stream(ws: WebSocket) -> None:
    """Stream PCM16 audio in, get displacement frames back (see the module docstring)."""
    from service.streaming.engine import get_engine

    await ws.accept()
    engine = get_engine(ws.app)
    if not engine.acquire():
        await _fail(ws, "unavailable", f"this process serves {engine.config.max_sessions} streams already")
        return
    try:
        await _serve(ws, engine)
    except StreamError as e:
        await _fail(ws, e.code, e.detail)
    except Problem as e:
        await _fail(ws, e.body["code"], e.body.get("detail") or e.body["title"])
    except UserError as e:
        await _fail(ws, e.code, str(e))
    except WebSocketDisconnect:
        log.debug("stream client went away")
    except Exception:  # the client gets a clean error, the log the trace
        log.exception("stream failed")
        await _fail(ws, "internal-error", "an unexpected error occurred")
    finally:
        engine.release()


async def _serve(ws: WebSocket, engine) -> None:
    from service.routes.animations import _resolve_style
    from service.streaming.session import StreamSession, pcm16_to_float, stream_precision

    cfg = engine.config
    principal = await run_in_threadpool(_principal_of, ws)
    if not principal.has("write"):
        raise Problem("forbidden", "this key lacks the 'write' scope")
    start = _parse_start(await _receive_text(ws, cfg.start_timeout_s))
    style = await run_in_threadpool(_resolve_style, ws.app.state.registry, principal, start.get("subject_id"),
                                    start.get("style_version_id"))
    loop = asyncio.get_running_loop()
    loaded = await loop.run_in_executor(engine.pool, engine.load, style)
    settings = ws.app.state.settings
    output = start.get("output", "vertices")
    arkit = None
    if output == "arkit":
        from service.streaming.arkit import ArkitStream

        arkit = ArkitStream(await loop.run_in_executor(engine.pool, engine.arkit_solver, style, loaded),
                            cfg.arkit_context)
    session = await loop.run_in_executor(engine.pool, lambda: StreamSession(
        loaded, loaded.style, start.get("gain_db"), stream_precision(settings.inference_precision, cfg.precision),
        cfg.step_frames, arkit))
    dtype = start.get("dtype") or cfg.default_dtype
    sid = "str_" + secrets.token_hex(8)
    await ws.send_json(_start_message(sid, style, loaded, session, dtype, cfg, bool(start.get("mesh")), output))
    log.info("stream %s started: %s for %s", sid, style.id, principal.tenant_id)

    send_lock = asyncio.Lock()
    kick = asyncio.Event()

    async def pump() -> None:
        while True:
            await kick.wait()
            kick.clear()
            while session.pending:
                frames = await loop.run_in_executor(engine.pool, engine.step, session)
                values = frames.weights if frames.weights is not None else frames.displacements
                async with send_lock:
                    for i, v in enumerate(values):
                        t = frames.first + i
                        await ws.send_bytes(encode_frame(t, t / 25.0, v, dtype, output))
            if session.done:
                return

    task = asyncio.create_task(pump())
    try:
        while True:
            msg = await _receive(ws, cfg.idle_timeout_s, task)
            if msg.get("bytes") is not None:
                data = msg["bytes"]
                if len(data) > cfg.max_message_bytes:
                    raise StreamError("payload-too-large", f"an audio message holds at most {cfg.max_message_bytes} bytes")
                if len(data) % 2:
                    raise StreamError("bad-request", "PCM16 audio has an even number of bytes per message")
                session.push(pcm16_to_float(data))
                if session.windows.received > cfg.max_seconds * 16000:
                    raise StreamError("too-long", f"a stream holds at most {cfg.max_seconds:g} s of audio")
                if session.buffered_seconds() > cfg.max_buffered_s:
                    raise StreamError("stream-overflow",
                                      f"more than {cfg.max_buffered_s:g} s of audio wait for frames; send audio "
                                      "no faster than frames come back")
                kick.set()
            else:
                _check_end(msg.get("text"))
                session.end()
                kick.set()
                await asyncio.wait_for(task, timeout=60)
                summary = session.summary()
                async with send_lock:
                    await ws.send_json({"type": "end", "session_id": sid, "summary": summary})
                log.info("stream %s ended: %s", sid, summary)
                await ws.close(1000)
                return
    finally:
        if not task.done():
            task.cancel()


def _check_end(text: Any) -> None:
    try:
        msg = json.loads(text or "")
    except (json.JSONDecodeError, TypeError):
        raise StreamError("bad-request", "text messages are JSON; audio goes in binary messages") from None
    if not isinstance(msg, dict) or msg.get("type") != "end":
        raise StreamError("bad-request", 'after the start message, only audio and {"type": "end"} are accepted')


def _start_message(sid: str, style, loaded, session, dtype: str, cfg, mesh: bool, output: str = "vertices") -> dict:
    from service.streaming.features import lookahead_ms

    ck = loaded.checkpoint
    out = {"type": "start", "session_id": sid, "style_version_id": style.id, "subject_id": style.subject_id,
           "fps": 25.0, "sample_rate": 16000, "num_vertices": int(ck.model.num_vertices), "dtype": dtype,
           "output": output, "header_bytes": HEADER_BYTES, "lookahead_ms": lookahead_ms(ck.featurizer, ck.model.config.audio.window),
           "max_buffered_s": cfg.max_buffered_s, "topology": ck.topology.name,
           "models": 1, "style_models": loaded.style_models}
    if output == "arkit":
        from psfa.export.arkit import ARKIT_NAMES

        out["names"] = list(ARKIT_NAMES)
    if mesh:
        identity = ck.identity if ck.identity is not None else ck.topology.template
        out["mesh"] = {"vertices": [round(float(v), 4) for v in identity.reshape(-1)],
                       "triangles": [int(i) for i in ck.topology.triangles.reshape(-1)]}
    return out


async def _receive_text(ws: WebSocket, timeout: float) -> str:
    try:
        msg = await asyncio.wait_for(ws.receive(), timeout)
    except TimeoutError:
        raise StreamError("stream-idle", f"send the start message within {timeout:g} s") from None
    if msg["type"] == "websocket.disconnect":
        raise WebSocketDisconnect(msg.get("code", 1000))
    if msg.get("text") is None:
        raise StreamError("bad-request", 'the first message is the JSON start message, not audio')
    return msg["text"]


async def _receive(ws: WebSocket, timeout: float, task: asyncio.Task) -> Message:
    """The next message; a failure of the frame pump surfaces here."""
    recv = asyncio.ensure_future(ws.receive())
    done, _ = await asyncio.wait({recv, task}, timeout=timeout, return_when=asyncio.FIRST_COMPLETED)
    if task in done and (failure := task.exception()) is not None:
        recv.cancel()
        raise failure
    if recv not in done:
        if task in done:  # finished without an end message: cannot happen before end(); wait on
            return await asyncio.wait_for(recv, timeout)
        recv.cancel()
        raise StreamError("stream-idle", f"no message for {timeout:g} s")
    msg = recv.result()
    if msg["type"] == "websocket.disconnect":
        raise WebSocketDisconnect(msg.get("code", 1000))
    return msg


async def _fail(ws: WebSocket, code: str, detail: str) -> None:
    """Send the error message and close with ``4000 + status`` (when the socket is still open)."""
    if ws.client_state != WebSocketState.CONNECTED or ws.application_state != WebSocketState.CONNECTED:
        return
    msg = _error_message(code, detail)
    try:
        await ws.send_json(msg)
        await ws.close(4000 + int(msg["status"]), reason=detail[:120])
    except (RuntimeError, WebSocketDisconnect):
        pass
    log.info("stream refused: %s (%s)", code, detail)


