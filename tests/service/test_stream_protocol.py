"""``WS /v1/stream``: the protocol, auth and tenant scoping, clear errors, and streamed frames equal to the
whole-file animation of the same audio (service/routes/stream.py, service/streaming/)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from starlette.websockets import WebSocketDisconnect
from test_api_fast_path import _base_subject, _pair_subject

from psfa.streaming.frames import HEADER_BYTES, decode_frame, encode_frame
from service.registry.models import Subject
from service.streaming.config import StreamConfig


def _pcm16(audio: np.ndarray) -> bytes:
    return (np.clip(audio, -1, 1) * 32767).astype("<i2").tobytes()


def _closed_with(ws) -> int:
    """The close code the server sent next."""
    with pytest.raises(WebSocketDisconnect) as e:
        while True:
            ws.receive_bytes()
    return e.value.code


def _refused(api, start: dict | None, headers: dict | None = None, first: bytes | str | None = None):
    """Open, send ``first`` (or the start message), and return (error message, close code)."""
    with api.client.websocket_connect("/v1/stream", headers=headers if headers is not None else api.h()) as ws:
        if first is not None:
            ws.send_bytes(first) if isinstance(first, bytes) else ws.send_text(first)
        else:
            ws.send_text(json.dumps(start))
        msg = ws.receive_json()
        assert msg["type"] == "error", msg
        return msg, _closed_with(ws)


@pytest.fixture()
def sub(api) -> str:
    return _base_subject(api)


def test_frame_encoding_round_trips() -> None:
    disp = np.random.default_rng(0).standard_normal((468, 3)).astype(np.float32)
    for dtype, tol in (("float32", 0.0), ("float16", 2e-3)):
        msg = encode_frame(7, 0.28, disp, dtype)
        assert len(msg) == HEADER_BYTES + 468 * 3 * (2 if dtype == "float16" else 4)
        t, ts, back = decode_frame(msg)
        assert t == 7 and abs(ts - 0.28) < 1e-6 and np.abs(back - disp).max() <= tol * np.abs(disp).max() + 1e-9


def test_arkit_frames_round_trip_and_say_what_they_carry() -> None:
    from psfa.streaming.frames import frame_kind

    w = np.random.default_rng(1).uniform(0, 1, 52).astype(np.float32)
    msg = encode_frame(3, 0.12, w, "float32", "arkit")
    assert len(msg) == HEADER_BYTES + 52 * 4 and frame_kind(msg) == "arkit"
    t, ts, back = decode_frame(msg)
    assert t == 3 and back.shape == (52,) and np.array_equal(back, w)
    assert frame_kind(encode_frame(0, 0.0, np.zeros((468, 3)), "float16")) == "vertices"
    with pytest.raises(ValueError, match="52 weights"):
        decode_frame(msg[:-4])


def test_credentials_are_required_and_checked(api, sub) -> None:
    start = {"type": "start", "subject_id": sub}
    msg, code = _refused(api, start, headers={})
    assert (msg["code"], msg["status"], code) == ("unauthorized", 401, 4401) and "API key" in msg["detail"]
    msg, code = _refused(api, start, headers={"Authorization": "Bearer psfa_not-a-key"})
    assert (msg["code"], code) == ("unauthorized", 4401)
    assert msg["type_uri"] == "https://psfa.dev/problems/unauthorized"


def test_a_read_only_key_is_forbidden(api, sub) -> None:
    from service.auth import create_key

    ro, _ = create_key(api.app.state.registry, "ten_a", "ro", scopes=("read",))
    msg, code = _refused(api, {"type": "start", "subject_id": sub}, headers=api.h(ro))
    assert (msg["code"], code) == ("forbidden", 4403)


def test_another_tenants_subject_is_not_found(api, sub) -> None:
    msg, code = _refused(api, {"type": "start", "subject_id": sub}, headers=api.h(api.key_b))
    assert (msg["code"], code) == ("not-found", 4404) and sub in msg["detail"]
    msg, code = _refused(api, {"type": "start", "style_version_id": "sty_fast_ten_a"}, headers=api.h(api.key_b))
    assert (msg["code"], code) == ("not-found", 4404)


def test_a_subject_without_a_style_is_not_ready(api) -> None:
    with api.app.state.registry.session() as s:
        s.add(Subject(id="sub_new", tenant_id="ten_a", name="new", status="enrolling"))
    msg, code = _refused(api, {"type": "start", "subject_id": "sub_new"})
    assert (msg["code"], code) == ("subject-not-ready", 4409)


@pytest.mark.parametrize("first, start, words", [
    (b"\x00\x01" * 100, None, "start message"),
    ("{not json", None, "not valid JSON"),
    (None, {"type": "hello"}, "type"),
    (None, {"type": "start"}, "subject_id"),
    (None, {"type": "start", "subject_id": "x", "sample_rate": 44100}, "16000"),
    (None, {"type": "start", "subject_id": "x", "encoding": "opus"}, "pcm16"),
    (None, {"type": "start", "subject_id": "x", "dtype": "int8"}, "dtype"),
    (None, {"type": "start", "subject_id": "x", "gain_db": "loud"}, "gain_db"),
    (None, {"type": "start", "subject_id": "x", "output": "blendshapes"}, "output"),
])
def test_bad_start_messages_get_clear_errors(api, sub, first, start, words) -> None:
    msg, code = _refused(api, start, first=first)
    assert (msg["code"], code) == ("bad-request", 4400) and words in msg["detail"], msg


def _open(api, sub: str, **start):
    ws = api.client.websocket_connect("/v1/stream", headers=api.h())
    conn = ws.__enter__()
    conn.send_text(json.dumps({"type": "start", "subject_id": sub, **start}))
    hello = conn.receive_json()
    assert hello["type"] == "start", hello
    return ws, conn, hello


def test_bad_messages_after_start_get_clear_errors(api, sub) -> None:
    ws, conn, hello = _open(api, sub)
    try:
        assert hello["fps"] == 25.0 and hello["num_vertices"] == 468 and hello["header_bytes"] == 12
        assert hello["lookahead_ms"] == 562.0 and hello["dtype"] == "float16"
        conn.send_bytes(b"\x00\x00\x00")
        msg = conn.receive_json()
        assert (msg["code"], "even number") == ("bad-request", "even number") and "even number" in msg["detail"]
        assert _closed_with(conn) == 4400
    finally:
        ws.__exit__(None, None, None)
    ws, conn, _ = _open(api, sub)
    try:
        conn.send_text(json.dumps({"type": "pause"}))
        msg = conn.receive_json()
        assert msg["code"] == "bad-request" and "end" in msg["detail"] and _closed_with(conn) == 4400
    finally:
        ws.__exit__(None, None, None)


def test_a_flooding_client_is_refused(api, sub) -> None:
    api.app.state.stream_config = StreamConfig(max_buffered_s=1.0)
    ws, conn, hello = _open(api, sub)
    try:
        assert hello["max_buffered_s"] == 1.0
        conn.send_bytes(_pcm16(np.zeros(16000 * 3, np.float32)))
        msg = conn.receive_json()
        assert (msg["code"], msg["status"]) == ("stream-overflow", 413) and "no faster" in msg["detail"]
        assert _closed_with(conn) == 4413
    finally:
        ws.__exit__(None, None, None)


def test_the_start_message_can_carry_the_mesh(api, sub) -> None:
    ws, conn, hello = _open(api, sub, mesh=True)
    try:
        assert len(hello["mesh"]["vertices"]) == 468 * 3 and len(hello["mesh"]["triangles"]) % 3 == 0
    finally:
        ws.__exit__(None, None, None)


def test_a_style_with_a_companion_streams_its_first_model_and_says_so(api, sub) -> None:
    """The companion's phone recogniser cannot stream: the stream of a paired style runs the first model
    (the start message says ``models`` 1 of ``style_models`` 2) and sends its frames."""
    pair, _, _ = _pair_subject(api)
    for subject, models in ((sub, 1), (pair, 2)):
        ws, conn, hello = _open(api, subject)
        try:
            assert (hello["models"], hello["style_models"]) == (1, models), hello
            conn.send_bytes(_pcm16(0.1 * np.sin(np.arange(16000) / 8.0)))
            conn.send_text(json.dumps({"type": "end"}))
            frames = 0
            while True:
                msg = conn.receive()
                if msg.get("bytes") is None:
                    assert json.loads(msg["text"])["summary"]["frames"] == frames == 25
                    break
                frames += 1
        finally:
            ws.__exit__(None, None, None)


def stream_audio(conn, hello: dict, audio: np.ndarray, sizes, ahead_s: float = 0.9) -> tuple[np.ndarray, dict]:
    """Send ``audio`` in pieces of the given sizes, never more than ``ahead_s`` beyond the frames received
    plus the look-ahead; returns (frames (T, N, 3), end summary)."""
    frames: dict[int, np.ndarray] = {}
    lookahead = hello["lookahead_ms"] / 1000.0
    i = 0
    sizes = iter(sizes)
    while i < audio.size:
        while i / 16000 - len(frames) / 25.0 - lookahead > ahead_s:
            t, _, disp = decode_frame(conn.receive_bytes())
            frames[t] = disp
        k = next(sizes)
        conn.send_bytes(_pcm16(audio[i:i + k]))
        i += k
    conn.send_text(json.dumps({"type": "end"}))
    while True:
        msg = conn.receive()
        if msg.get("bytes") is not None:
            t, _, disp = decode_frame(msg["bytes"])
            frames[t] = disp
        else:
            end = json.loads(msg["text"])
            break
    assert sorted(frames) == list(range(len(frames)))
    return np.stack([frames[t] for t in range(len(frames))]), end


@pytest.mark.shared_data
@pytest.mark.slow
def test_streamed_frames_equal_the_whole_file_animation(api, sub, shared_data) -> None:
    from psfa.audio.decode import load_audio, normalise_loudness
    from psfa.pipeline import animate

    audio = load_audio(shared_data / "audio" / "a_en_ljspeech_LJ001-0001.wav")
    audio = (np.round(audio * 32767) / 32767).astype(np.float32)[: 16000 * 6]  # what PCM16 carries
    whole = animate(audio, api.settings.data_dir / "artifacts" / "styles" / "base", np.zeros(32, np.float32),
                    precision="fp32").displacements
    # the whole-file gain (normalise_loudness), given as a fixed gain: the same arithmetic throughout
    gain_db = float(20 * np.log10(np.abs(normalise_loudness(audio)).max() / np.abs(audio).max()))
    rng = np.random.default_rng(0)
    results = {}
    for name, extra in (("fixed gain", {"gain_db": gain_db}), ("running gain", {})):
        ws, conn, hello = _open(api, sub, dtype="float32", **extra)
        try:
            got, end = stream_audio(conn, hello, audio, (int(k) for k in rng.integers(50, 4000, 10_000)))
            assert _closed_with(conn) == 1000
        finally:
            ws.__exit__(None, None, None)
        assert got.shape == whole.shape and end["summary"]["frames"] == len(whole)
        results[name] = float(np.abs(got - whole).max())
    print(f"max abs difference vs whole file (mm): {results}; motion range "
          f"{float(np.abs(whole).max()):.2f} mm")
    assert results["fixed gain"] < 0.05, results
    assert results["running gain"] < 1.0, results


def test_an_arkit_stream_sends_weights_close_to_a_whole_file_solve(api, sub) -> None:
    """``"output": "arkit"``: 52 weights per frame in [0, 1], named in the start message, and close to
    solving the whole animation at once (the solver's temporal prior sees only the last frames)."""
    from psfa.export.arkit import ARKIT_NAMES, solver_for

    audio = _voiced(3.0)
    got = {}
    for output in ("vertices", "arkit"):
        ws, conn, hello = _open(api, sub, dtype="float32", gain_db=0.0, output=output)
        try:
            assert hello["output"] == output
            got[output], end = stream_audio(conn, hello, audio, [1600] * 30)
            assert _closed_with(conn) == 1000 and end["summary"]["frames"] == len(got[output])
        finally:
            ws.__exit__(None, None, None)
    assert hello["names"] == list(ARKIT_NAMES)
    disp, weights = got["vertices"], got["arkit"]
    assert weights.shape == (len(disp), 52) and weights.min() >= 0.0 and weights.max() <= 1.0
    from psfa.training.checkpoint import load_checkpoint

    ck = load_checkpoint(api.settings.data_dir / "artifacts" / "styles" / "base")
    whole = solver_for(ck.topology.name, ck.identity if ck.identity is not None else ck.topology.template
                       ).solve(disp).weights
    diff = np.abs(weights - whole)
    print(f"ARKit stream vs whole-file solve: mean {diff.mean():.4f}, max {diff.max():.4f}; "
          f"weights up to {whole.max():.2f}")
    jaw = ARKIT_NAMES.index("jawOpen")
    assert whole[:, jaw].max() > 0.05  # the voiced syllables open the jaw
    assert diff.mean() < 0.01 and diff.max() < 0.1, (diff.mean(), diff.max())


def _voiced(seconds: float) -> np.ndarray:
    """A voiced, syllable-paced signal with pauses (speech-like loudness contour)."""
    t = np.arange(int(seconds * 16000)) / 16000
    env = np.clip(np.sin(2 * np.pi * 2.5 * t), 0, None) ** 2
    x = 0.2 * env * (np.sin(2 * np.pi * 140 * t) + 0.5 * np.sin(2 * np.pi * 1130 * t))
    return (np.round(x * 32767) / 32767).astype(np.float32)


@pytest.mark.parametrize("name, width", [("logmel+speechemb", 16), ("logmel+speechemb", 18),
                                         ("logmel+speechemb", 32), ("logmel+speechmid", 16)])
def test_incremental_features_equal_the_whole_file_windows(name: str, width: int) -> None:
    """Each featurizer part runs incrementally (service/streaming/parts.py: every feature frame computed
    once); with the whole-file gain the streamed windows equal the whole file's, whatever the chunking,
    for the paper's 16-frame windows and wider ones (a model trained with ``--audio-window``)."""
    from psfa.audio.decode import normalise_loudness
    from psfa.audio.features import get_featurizer
    from psfa.inference.generate import audio_to_windows
    from service.streaming.features import IncrementalWindows, lookahead_ms, stream_parts

    audio = _voiced(4.0)
    feat = get_featurizer(name)
    assert lookahead_ms(feat.name, width) == pytest.approx(lookahead_ms(feat.name) + 10.0 * (width - 16))  # 20 ms frames
    whole, frames = audio_to_windows(audio, feat, width=width)
    gain_db = float(20 * np.log10(np.abs(normalise_loudness(audio)).max() / np.abs(audio).max()))
    rng = np.random.default_rng(1)
    for sizes in ((320,), (50, 4000), (7, 700)):
        iw = IncrementalWindows(feat, stream_parts(feat.name), gain_db, width=width)
        got, i = [], 0
        while i < audio.size:
            k = sizes[0] if len(sizes) == 1 else int(rng.integers(*sizes))
            iw.push(audio[i:i + k])
            i += k
            if rng.random() < 0.5:
                got.append(iw.step().windows)
        iw.end()
        got.append(iw.step().windows)
        got = np.concatenate(got)
        assert got.shape == whole.shape == (frames, width, feat.dim)
        assert np.abs(got[..., :40] - whole[..., :40]).max() < 1e-4  # logmel
        # the embedding (scale ~70) or its inner layer (~1)
        scale = np.abs(whole[..., 40:]).max()
        assert np.abs(got[..., 40:] - whole[..., 40:]).max() < 1e-3 * scale


def test_a_session_steps_once_per_step_frames() -> None:
    """Steps are coalesced: one featurize + decode per ``step_frames`` frames, the rest at the end."""
    from psfa.audio.features import get_featurizer
    from psfa.pipeline import default_base_model
    from psfa.training.checkpoint import load_checkpoint
    from service.streaming.engine import Loaded
    from service.streaming.features import stream_parts
    from service.streaming.session import StreamSession, stream_precision

    assert stream_precision("auto") == "fp32" and stream_precision("bf16") == "bf16"
    ck = load_checkpoint(default_base_model())
    feat = get_featurizer(ck.featurizer)
    loaded = Loaded(ck, feat, stream_parts(ck.featurizer), np.zeros(32, np.float32))
    session = StreamSession(loaded, loaded.style, 0.0, "fp32", step_frames=4)
    audio = _voiced(2.0)
    sizes = []
    for i in range(0, audio.size, 320):
        session.push(audio[i:i + 320])
        if session.pending:
            sizes.append(len(session.step().displacements))
    assert sizes and set(sizes) == {4}
    session.end()
    while session.pending:
        sizes.append(len(session.step().displacements))
    assert sum(sizes) == 50 and session.done and session.steps == len(sizes)


@pytest.mark.parametrize("name", ["logmelcmn", "logmel+speechmidcmn", "phones", "logmel+phonectc"])
def test_a_featurizer_that_needs_the_whole_utterance_is_refused_for_streaming(name: str) -> None:
    """Utterance-wide normalisation (``*cmn``), forced alignment and the phoneme recogniser's 5 s chunks with
    1 s of context need audio a stream has not sent yet: a model on them is refused with the stable
    ``not-streamable`` code, not streamed with other numbers."""
    from psfa.errors import UserError
    from service.streaming.features import stream_parts, streamable

    assert not streamable(name) and streamable("logmel+speechmid")
    with pytest.raises(UserError, match="cannot stream") as err:
        stream_parts(name)
    assert err.value.code == "not-streamable"
