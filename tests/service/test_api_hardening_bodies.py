"""Issue 16 hardening: streaming body limits (with and without Content-Length), a JSON size and depth
limit, unhandled errors as problem+json 500 on a connection that stays usable, and full-stream duration
checks so a truncated upload is refused before a job exists. The connection-level cases run against
the real app under a real uvicorn server (in a thread, on a free loopback port)."""

from __future__ import annotations

import http.client
import json
import os
import select
import socket
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy import func
from sqlalchemy import select as sql_select
from svc_api import Api, make_api

from service.app import json_depth
from service.media import probe
from service.registry.models import Artifact, Job, StyleVersion, Subject
from service.uploads import spool_dir, sweep_spool

MB = 1024 * 1024
BOUNDARY = "psfa-test-boundary-7f3a"
SOCK_BUF = 128 * 1024  # bytes, kernel socket buffers of the live-server tests


# helpers ------------------------------------------------------------------------------------------
def _problem(status: int, headers, body: bytes | dict, code: str) -> dict:
    doc = body if isinstance(body, dict) else json.loads(body)
    ctype = headers.get("content-type", "")  # httpx Headers or http.client HTTPMessage
    assert status == doc["status"], (status, doc)
    assert ctype.startswith("application/problem+json"), ctype
    assert doc["code"] == code and doc["type"] == f"https://psfa.dev/problems/{code}", doc
    return doc


def _check(r, status: int, code: str) -> dict:
    assert r.status_code == status, (r.status_code, r.text[:500])
    return _problem(r.status_code, r.headers, r.json(), code)


def _multipart_head(fields: dict[str, str], file_field: str, filename: str, ctype: str) -> bytes:
    parts = [f"--{BOUNDARY}\r\nContent-Disposition: form-data; name=\"{k}\"\r\n\r\n{v}\r\n" for k, v in fields.items()]
    parts.append(f"--{BOUNDARY}\r\nContent-Disposition: form-data; name=\"{file_field}\"; filename=\"{filename}\"\r\n"
                 f"Content-Type: {ctype}\r\n\r\n")
    return "".join(parts).encode()


def _multipart_chunks(fields: dict[str, str], file_field: str, data: Iterator[bytes], filename="clip.mp4",
                      ctype="video/mp4") -> Iterator[bytes]:
    """A multipart body as a stream of chunks (sent without Content-Length)."""
    yield _multipart_head(fields, file_field, filename, ctype)
    yield from data
    yield f"\r\n--{BOUNDARY}--\r\n".encode()


def _zeros(total: int, chunk: int = 64 * 1024) -> Iterator[bytes]:
    block = bytes(chunk)
    for _ in range(total // chunk):
        yield block


def _nothing_stored(api: Api) -> None:
    with api.app.state.registry.session() as s:
        for model in (Subject, Job, Artifact):
            assert s.scalar(sql_select(func.count()).select_from(model)) == 0, model.__name__
    assert not list(spool_dir(api.settings).glob("*")), "an upload spool file was left behind"
    artifacts = api.settings.data_dir / "artifacts"
    assert not artifacts.exists() or not [p for p in artifacts.rglob("*") if p.is_file()]


def _open_temp_files() -> set[str]:
    """Files under the temp dir this process holds open (the multipart parser spools big parts there)."""
    tmp, out = tempfile.gettempdir(), set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith(tmp):
            out.add(target)
    return out


# a real server ------------------------------------------------------------------------------------
class Live:
    """The ``api`` fixture's app served by uvicorn on a loopback port, in a thread of this process."""

    def __init__(self, api: Api) -> None:
        import uvicorn

        self.api = api
        self.sock = socket.socket()
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        # small fixed kernel buffers (inherited by accepted sockets): what the client got to send is
        # then close to what the server read, whatever the machine's TCP autotuning allows
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, SOCK_BUF)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.server = uvicorn.Server(uvicorn.Config(api.app, lifespan="off", log_level="warning",
                                                    timeout_keep_alive=30))
        self.thread = threading.Thread(target=self.server.run, kwargs={"sockets": [self.sock]}, daemon=True)

    def start(self) -> Live:
        self.thread.start()
        deadline = time.monotonic() + 20
        while not self.server.started:
            assert time.monotonic() < deadline and self.thread.is_alive(), "uvicorn did not start"
            time.sleep(0.02)
        return self

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(15)
        self.sock.close()

    def auth(self, key: str | None = None) -> str:
        return f"Bearer {key or self.api.key_a}"

    def send_chunked(self, method: str, path: str, headers: dict[str, str], chunks: Iterator[bytes]
                     ) -> tuple[http.client.HTTPResponse, bytes, int]:
        """Send a chunked body (no Content-Length) until the server answers or stops reading.
        Returns (response, its body, body bytes sent)."""
        s = socket.socket()
        s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SOCK_BUF)
        s.settimeout(20)
        s.connect(("127.0.0.1", self.port))
        head = f"{method} {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nTransfer-Encoding: chunked\r\n"
        head += "".join(f"{k}: {v}\r\n" for k, v in headers.items()) + "\r\n"
        s.sendall(head.encode())
        sent = 0
        try:
            for chunk in chunks:
                if select.select([s], [], [], 0)[0]:
                    break  # the answer came before the body was done
                s.sendall(b"%x\r\n%s\r\n" % (len(chunk), chunk))
                sent += len(chunk)
            else:
                s.sendall(b"0\r\n\r\n")
        except (TimeoutError, BrokenPipeError, ConnectionResetError):
            pass  # the server closed the connection after answering
        resp = http.client.HTTPResponse(s)
        resp.begin()
        body = resp.read()
        s.close()
        return resp, body, sent


@pytest.fixture()
def live(api: Api) -> Iterator[Live]:
    server = Live(api).start()
    yield server
    server.stop()


@pytest.fixture()
def long_api(settings_env: Path) -> Iterator[Api]:
    """An app that accepts the 25 s shared clip for enrollment (the ``api`` fixture allows only 8 s)."""
    a = make_api(settings_env, enroll_min_seconds=1.0, enroll_max_seconds=60.0, animate_max_seconds=60.0,
                 max_upload_mb=2)
    yield a
    a.client.close()
    a.app.state.registry.dispose()


# 1. streaming body limits -------------------------------------------------------------------------
def test_chunked_upload_past_limit_is_cut_off_with_413_and_nothing_stored(api: Api, live: Live) -> None:
    """``max_upload_mb=2``: a 40 MB chunked upload is answered 413 while it streams (before: read whole
    into a temp file, then 413 from the spool); the connection is closed, nothing is stored."""
    temp_before = _open_temp_files()
    total = 40 * MB
    headers = {"Authorization": live.auth(), "Content-Type": f"multipart/form-data; boundary={BOUNDARY}"}
    resp, body, sent = live.send_chunked("POST", "/v1/subjects", headers,
                                         _multipart_chunks({"name": "ann"}, "video", _zeros(total)))
    doc = _problem(resp.status, resp.headers, body, "payload-too-large")
    assert resp.status == 413 and "2 MB" in doc["detail"]
    assert resp.getheader("connection", "").lower() == "close"
    # the client was stopped near the limit (2 MB + 1 MB multipart slack), far from the 40 MB it had
    assert sent < 6 * MB, f"the server read {sent / MB:.1f} MB of a body it had refused"
    time.sleep(0.2)  # let the server thread finish the request
    _nothing_stored(api)
    assert _open_temp_files() <= temp_before, "a spooled part of the cut-off upload is still open"


def test_chunked_json_past_limit_is_cut_off_with_413(api: Api, live: Live) -> None:
    """A 30 MB chunked JSON body to ``POST /v1/animations`` is refused after ``max_json_bytes`` (1 MB),
    not parsed after reading it whole (before: the whole body in memory, then 422)."""
    def body() -> Iterator[bytes]:
        yield b'{"text": "'
        yield from (b"a" * (64 * 1024) for _ in range(30 * 16))
        yield b'", "subject_id": "sub_x"}'

    resp, raw, sent = live.send_chunked("POST", "/v1/animations",
                                        {"Authorization": live.auth(), "Content-Type": "application/json"}, body())
    doc = _problem(resp.status, resp.headers, raw, "payload-too-large")
    assert "1 MB" in doc["detail"] and resp.getheader("connection", "").lower() == "close"
    assert sent < 3 * MB, f"the server read {sent / MB:.1f} MB of a refused JSON body"
    _nothing_stored(api)


def test_body_without_content_length_is_counted(api: Api) -> None:
    """No Content-Length (a streamed body): the limit still applies (before: only the header was checked)."""
    gen = (b" " * (256 * 1024) for _ in range(8))  # 2 MB of JSON whitespace, streamed
    r = api.client.post("/v1/animations", content=gen, headers=api.h(**{"Content-Type": "application/json"}))
    _check(r, 413, "payload-too-large")
    r = api.client.post("/v1/tenants", content=(b" " * (256 * 1024) for _ in range(8)),
                        headers=api.h(api.admin, **{"Content-Type": "application/json"}))
    _check(r, 413, "payload-too-large")


def test_json_limit_is_smaller_than_the_upload_limit(api: Api) -> None:
    """A declared 1.5 MB JSON body is refused before reading (the upload limit, 2 MB + slack, is for
    multipart uploads only); the same size as a multipart upload is fine as far as the limit goes."""
    r = api.client.post("/v1/animations", content=b" " * (MB + MB // 2),
                        headers=api.h(**{"Content-Type": "application/json"}))
    doc = _check(r, 413, "payload-too-large")
    assert "multipart" in doc["detail"]
    r = api.client.post("/v1/subjects", headers=api.h(), data={"name": "ann"},
                        files={"video": ("a.mp4", b"\x00\x00\x00\x18ftypmp42" + bytes(MB + MB // 2), "video/mp4")})
    assert r.status_code == 422 and r.json()["code"] == "corrupt-media", r.text  # past the limit check
    _nothing_stored(api)


def test_chunked_upload_within_limit_is_accepted(api: Api, media: dict[str, Path]) -> None:
    """A good upload sent without Content-Length still works through the counting receive."""
    data = media["ok_video"].read_bytes()
    chunks = _multipart_chunks({"name": "ann", "preset": "tiny"}, "video", iter([data[i:i + 65536]
                                                                                for i in range(0, len(data), 65536)]))
    r = api.client.post("/v1/subjects", content=chunks,
                        headers=api.h(**{"Content-Type": f"multipart/form-data; boundary={BOUNDARY}"}))
    assert r.status_code == 201, r.text
    assert not list(spool_dir(api.settings).glob("*"))


def test_stale_spool_files_are_swept_at_start(settings_env: Path) -> None:
    """Spool files left by a process killed mid-upload are removed when the app starts, an old one and a
    just-written one alike (their lock died with the process); one a live upload holds locked is kept."""
    import fcntl

    folder = settings_env / "tmp" / "uploads"
    folder.mkdir(parents=True)
    stale, dead, live = folder / "stale.bin", folder / "dead.bin", folder / "live.bin"
    for path in (stale, dead, live):
        path.write_bytes(b"x" * 100)
    old = time.time() - 2 * 3600
    os.utime(stale, (old, old))
    with open(live, "rb") as holder:  # what service.uploads.spool holds while an upload is received
        fcntl.flock(holder.fileno(), fcntl.LOCK_EX)
        a = make_api(settings_env)
        try:
            assert not stale.exists() and not dead.exists() and live.exists()
            assert sweep_spool(a.settings) == 0
        finally:
            a.client.close()
            a.app.state.registry.dispose()
    assert sweep_spool(a.settings) == 1 and not live.exists()  # its holder is gone


# 2. JSON depth ------------------------------------------------------------------------------------
def test_json_depth_counts_brackets_outside_strings_only() -> None:
    assert json_depth(b"") == 0 and json_depth(b"1") == 0 and json_depth(b"[]") == 1
    assert json_depth(json.dumps({"a": [1, {"b": [[]]}]}).encode()) == 5
    assert json_depth(json.dumps({"t": "[[[[{{{{" * 50, "u": "\\\"[[["}).encode()) == 1
    assert json_depth(b"[" * 100_000) == 100_000
    assert json_depth(b'["unterminated [[[[[[') == 1
    # linear time on escape-heavy and unterminated input (a naive string regex is quadratic here)
    t0 = time.perf_counter()
    assert json_depth(b'"' + b'\\"' * 400_000 + b"\\") == 0
    assert time.perf_counter() - t0 < 2.0


@pytest.mark.parametrize("path,key", [("/v1/animations", "a"), ("/v1/tenants", "admin"),
                                      ("/v1/tenants/ten_a/keys", "admin")])
def test_deep_json_is_400_json_too_deep(api: Api, path: str, key: str) -> None:
    """``[`` x 100000 (before: RecursionError, a 500) and just past the limit get 400 ``json-too-deep``
    on every JSON route (hand-read and FastAPI body models)."""
    headers = api.h(api.admin if key == "admin" else api.key_a, **{"Content-Type": "application/json"})
    for body in (b"[" * 100_000, b"[" * 65 + b"]" * 65, b'{"name": ' + b"[" * 64 + b"]" * 64 + b"}"):
        doc = _check(api.client.post(path, content=body, headers=headers), 400, "json-too-deep")
        assert "64" in doc["detail"]


def test_json_at_the_depth_limit_and_brackets_in_strings_are_parsed(api: Api) -> None:
    h = api.h(api.admin, **{"Content-Type": "application/json"})
    nested = b'{"name": ' + b"[" * 63 + b"]" * 63 + b"}"  # depth 64: parsed, then refused by the model
    _check(api.client.post("/v1/tenants", content=nested, headers=h), 422, "validation-error")
    r = api.client.post("/v1/tenants", json={"name": "[" * 100 + "{" * 90}, headers=api.h(api.admin))
    assert r.status_code == 201, r.text
    _check(api.client.post("/v1/animations", content=b"{not json", headers=h), 400, "malformed-json")


# 3. unhandled errors keep the connection --------------------------------------------------------------
def test_deep_json_then_good_request_on_the_same_connection(api: Api, live: Live) -> None:
    """The original report: deep JSON, then the next request on the same keep-alive connection (before:
    500 and the connection reset)."""
    conn = http.client.HTTPConnection("127.0.0.1", live.port, timeout=20)
    conn.request("POST", "/v1/animations", body=b"[" * 100_000,
                 headers={"Authorization": live.auth(), "Content-Type": "application/json"})
    r1 = conn.getresponse()
    _problem(r1.status, r1.headers, r1.read(), "json-too-deep")
    sock = conn.sock
    assert not r1.will_close
    conn.request("GET", "/v1/subjects", headers={"Authorization": live.auth()})
    r2 = conn.getresponse()
    assert r2.status == 200 and json.loads(r2.read())["items"] == []
    assert conn.sock is sock, "the second request needed a new connection"
    conn.close()


def test_unhandled_error_is_problem_500_and_connection_stays_usable(api: Api, live: Live, monkeypatch) -> None:
    """Any exception a route does not handle: 500 problem+json ``internal-error`` (no traceback in the
    body), then a good request on the same connection (before: uvicorn dropped the connection)."""
    from service.routes import subjects

    with api.app.state.registry.session() as s:
        s.add(Subject(id="sub_boom", tenant_id="ten_a", name="b"))

    def boom(*args, **kwargs):
        raise RuntimeError("simulated bug with a secret path /srv/internal")

    monkeypatch.setattr(subjects, "_versions", boom)
    conn = http.client.HTTPConnection("127.0.0.1", live.port, timeout=20)
    conn.request("GET", "/v1/subjects/sub_boom", headers={"Authorization": live.auth()})
    r1 = conn.getresponse()
    raw = r1.read()
    doc = _problem(r1.status, r1.headers, raw, "internal-error")
    assert r1.status == 500 and doc["instance"] == "/v1/subjects/sub_boom" and b"/srv/internal" not in raw
    sock = conn.sock
    assert not r1.will_close
    monkeypatch.undo()
    conn.request("GET", "/v1/subjects/sub_boom", headers={"Authorization": live.auth()})
    r2 = conn.getresponse()
    assert r2.status == 200 and json.loads(r2.read())["id"] == "sub_boom"
    assert conn.sock is sock, "the second request needed a new connection"
    conn.close()


# 4. truncated media -------------------------------------------------------------------------------
def _truncated(shared_data: Path, tmp_path: Path, fraction: float, name="v_andrewng_01.mp4") -> Path:
    """The shared clip (25.07 s, moov atom first) with its end cut off: the header still claims 25 s."""
    data = (shared_data / "videos" / name).read_bytes()
    out = tmp_path / f"cut_{fraction}_{name}"
    out.write_bytes(data[:int(len(data) * fraction)])
    return out


def test_probe_refuses_a_truncated_mp4_and_keeps_good_ones(shared_data: Path, tmp_path: Path) -> None:
    from psfa.errors import InputMediaError

    full = probe(shared_data / "videos" / "v_andrewng_01.mp4")
    assert abs(full.duration_s - 25.07) < 0.05
    for fraction in (0.5, 0.9):
        with pytest.raises(InputMediaError) as e:
            probe(_truncated(shared_data, tmp_path, fraction))
        assert e.value.code == "corrupt-media" and "truncated" in str(e.value)
    # a cut inside the last packet loses under the tolerance: still usable, declared duration kept
    assert probe(_truncated(shared_data, tmp_path, 0.999)).duration_s == pytest.approx(full.duration_s)
    for clip in sorted((shared_data / "videos").iterdir()) + sorted((shared_data / "audio").iterdir()):
        probe(clip)  # every real clip still passes


def test_truncated_upload_is_422_before_a_job_exists(long_api: Api, shared_data: Path, tmp_path: Path) -> None:
    """Before: 201 and a job that later failed ``too-short``. Now 422 ``corrupt-media`` at upload, nothing
    stored; the same clip uncut is accepted."""
    api = long_api
    cut = _truncated(shared_data, tmp_path, 0.5)
    with open(cut, "rb") as f:
        r = api.client.post("/v1/subjects", headers=api.h(), data={"name": "ann"},
                            files={"video": ("clip.mp4", f, "video/mp4")})
    doc = _check(r, 422, "corrupt-media")
    assert "12.3 s" in doc["detail"] and "25.1 s" in doc["detail"]
    with api.app.state.registry.session() as s:  # a ready subject (rows only), to animate with
        s.add(Subject(id="sub_r", tenant_id="ten_a", name="r", status="ready", current_style_version_id="sty_r"))
        s.flush()
        s.add(StyleVersion(id="sty_r", tenant_id="ten_a", subject_id="sub_r", version=1, code=[0.0] * 8,
                           checkpoint_key="nowhere"))
    with open(cut, "rb") as f:  # the same file as speech for an animation
        r = api.client.post("/v1/animations", headers=api.h(), data={"subject_id": "sub_r"},
                            files={"audio": ("a.mp4", f, "video/mp4")})
    _check(r, 422, "corrupt-media")
    with api.app.state.registry.session() as s:
        assert s.scalar(sql_select(func.count()).select_from(Job)) == 0
        assert s.scalar(sql_select(func.count()).select_from(Artifact)) == 0
    assert not list(spool_dir(api.settings).glob("*"))
    with open(shared_data / "videos" / "v_andrewng_01.mp4", "rb") as f:
        r = api.client.post("/v1/subjects", headers=api.h(), data={"name": "ann", "preset": "tiny"},
                            files={"video": ("clip.mp4", f, "video/mp4")})
    assert r.status_code == 201, r.text
    assert r.json()["job"]["input"]["media"]["duration_s"] == pytest.approx(25.067, abs=0.01)


def test_probe_of_a_60s_video_stays_fast(shared_data: Path) -> None:
    """The tail check reads the last seconds of packets, not the whole stream: a 60 s clip probes in
    milliseconds (a full decode takes seconds). Loose bound: the machine may be busy."""
    clip = shared_data / "videos" / "v_tedlieu_01.mp4"
    probe(clip)
    best = min(_timed(probe, clip) for _ in range(3))
    assert best < 0.5, f"probe took {best * 1000:.0f} ms"


def _timed(fn, *args) -> float:
    t0 = time.perf_counter()
    fn(*args)
    return time.perf_counter() - t0
