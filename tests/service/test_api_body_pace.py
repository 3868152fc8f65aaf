"""Slow-loris bodies against a real server (uvicorn on a loopback socket): a body that trickles in
slower than ``body_min_rate_bytes_s`` after ``body_rate_grace_s``, or stalls for ``body_idle_timeout_s``,
gets 408 ``request-timeout`` with ``Connection: close`` in bounded time (before: uvicorn has no body
timeout, so the connection was held as long as the client liked), while other requests are answered."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import httpx
import pytest
from svc_api import make_api
from svc_procs import send_slowly
from test_api_idempotency_races import _serve

IDLE_S, GRACE_S = 1.0, 1.0


@pytest.fixture()
def paced(settings_env: Path):
    a = make_api(settings_env, body_idle_timeout_s=IDLE_S, body_rate_grace_s=GRACE_S, body_min_rate_bytes_s=1024)
    with _serve(a.app) as url:
        yield a, int(url.rsplit(":", 1)[1])
    a.client.close()
    a.app.state.registry.dispose()


def _head(api, path: str, ctype: str, length: int) -> bytes:
    return (f"POST {path} HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {api.key_a}\r\nContent-Type: {ctype}\r\n"
            f"Content-Length: {length}\r\n\r\n").encode()


FILE_PART = b'--b\r\nContent-Disposition: form-data; name="video"; filename="v.mp4"\r\n\r\n'


@pytest.mark.parametrize("path,ctype,start,every_s", [
    ("/v1/animations", "application/json", b"{", 0.2),  # trickled JSON (read whole by BodyLimits)
    ("/v1/animations", "application/json", b"{", None),  # stalled JSON
    ("/v1/subjects", "multipart/form-data; boundary=b", FILE_PART, 0.2),  # trickled upload (the form parser)
    ("/v1/subjects", "multipart/form-data; boundary=b", FILE_PART, None),
    ("/v1/tenants", "application/json", b"{", None),
])
def test_slow_body_gets_408_in_bounded_time(paced, path: str, ctype: str, start: bytes, every_s: float | None) -> None:
    api, port = paced
    seconds, answer = send_slowly(port, _head(api, path, ctype, 10_000) + start, every_s)
    assert answer.startswith(b"HTTP/1.1 408"), answer[:400]
    assert b'"code":"request-timeout"' in answer and b"connection: close" in answer.lower()
    assert seconds < GRACE_S + IDLE_S + 2.0, seconds


def test_other_requests_are_served_while_slow_bodies_wait(paced) -> None:
    api, port = paced
    out: list = []
    slow = [threading.Thread(target=lambda: out.append(send_slowly(
        port, _head(api, "/v1/animations", "application/json", 10_000), 0.3))) for _ in range(5)]
    for t in slow:
        t.start()
    latencies = []
    with httpx.Client(timeout=10) as c:
        t_end = time.monotonic() + GRACE_S + 0.5
        while time.monotonic() < t_end:
            t0 = time.perf_counter()
            assert c.get(f"http://127.0.0.1:{port}/v1/subjects", headers=api.h()).status_code == 200
            latencies.append(time.perf_counter() - t0)
    for t in slow:
        t.join(20)
    assert len(out) == 5 and all(a.startswith(b"HTTP/1.1 408") for _, a in out)
    # blocked, each request would wait for the slow bodies to be cut (~GRACE_S): a handful in the window;
    # served alongside, hundreds (a single outlier of the shared machine is not a block)
    assert len(latencies) >= 20 and sorted(latencies)[len(latencies) // 2] < 0.2, latencies


def test_a_steady_body_is_not_cut(paced) -> None:
    """A body that keeps coming faster than the minimum rate passes, however long it takes overall."""
    api, port = paced
    body = b'{"name": "Steady Inc"' + b" " * 3000 + b"}"  # JSON whitespace as padding

    def chunks():
        for i in range(0, len(body), 400):  # ~2 KB/s for ~1.6 s: past the grace period, above the rate
            yield body[i:i + 400]
            time.sleep(0.2)

    r = httpx.post(f"http://127.0.0.1:{port}/v1/tenants", content=chunks(), timeout=20,
                   headers=api.h(api.admin, **{"Content-Type": "application/json"}))
    assert r.status_code == 201, r.text
