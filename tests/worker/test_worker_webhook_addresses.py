"""Webhook addresses (issue 16, item 9): outside development only public addresses (``is_global``:
100.64.0.0/10 too is refused), checked again at delivery on the address actually connected to, so DNS
rebinding between the API's check and the worker's POST cannot reach an internal address.

DNS cannot run in this sandbox, so the tests that need a host name replace ``socket.getaddrinfo`` for that
one name (a legitimate mock: it stands for the resolver, and every other lookup still goes to the real
function). Receivers are real HTTP(S) servers on loopback.
"""

from __future__ import annotations

import shutil
import socket
import ssl
import subprocess
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

from psfa.settings import Settings
from service.domain.problems import Problem
from service.registry.db import Registry
from service.registry.models import Job, Tenant, WebhookDelivery
from service.storage.local import LocalStorage
from service.webhooks import check_webhook_url, is_public_address, pin
from worker.context import WorkerContext
from worker.webhook import deliver, schedule_delivery

NAME = "hook.example.test"
PUBLIC = "93.184.216.34"
PRODUCTION = {"env": "production", "secret_key": "p" * 40, "bootstrap_dev_keys": False}


class FakeResolver:
    """``socket.getaddrinfo`` for :data:`NAME` answers the next entry of ``answers`` (the last one
    repeats) and counts the lookups; any other host goes to the real resolver."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch, *answers: list[str]) -> None:
        self.answers = list(answers)
        self.lookups = 0
        self._real = socket.getaddrinfo
        monkeypatch.setattr(socket, "getaddrinfo", self)

    def __call__(self, host, port, family=0, type=0, proto=0, flags=0):  # socket's names
        if host != NAME:
            return self._real(host, port, family, type, proto, flags)
        addresses = self.answers[min(self.lookups, len(self.answers) - 1)]
        self.lookups += 1
        out = []
        for a in addresses:
            fam = socket.AF_INET6 if ":" in a else socket.AF_INET
            out.append((fam, socket.SOCK_STREAM, 6, "", (a, int(port or 0), 0, 0) if fam == socket.AF_INET6
                        else (a, int(port or 0))))
        return out


def _receiver(tls: ssl.SSLContext | None = None):
    got: list[dict] = []

    class Hook(BaseHTTPRequestHandler):
        def do_POST(self):
            self.rfile.read(int(self.headers["Content-Length"]))
            got.append(dict(self.headers))
            self.send_response(200)
            self.end_headers()

        def log_message(self, *a):
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), Hook)
    if tls is not None:
        server.socket = tls.wrap_socket(server.socket, server_side=True)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server, got


@pytest.fixture()
def receiver():
    server, got = _receiver()
    yield server.server_port, got
    server.shutdown()


def _ctx(tmp_path, **overrides) -> WorkerContext:
    settings = Settings(data_dir=tmp_path, webhook_max_attempts=3, webhook_timeout_s=3, **overrides)
    reg = Registry(settings.resolved_database_url)
    reg.upgrade()
    with reg.session() as s:
        s.add(Tenant(id="t", name="t"))
    return WorkerContext(settings, reg, LocalStorage(tmp_path / "a"))


def _delivery(ctx: WorkerContext, url: str) -> str:
    with ctx.registry.session() as s:
        s.add(Job(id="job_w", tenant_id="t", kind="animate", status="succeeded", webhook_url=url, input={}))
    return schedule_delivery(ctx, "job_w")


def _row(ctx: WorkerContext, delivery_id: str) -> WebhookDelivery:
    with ctx.registry.session() as s:
        return s.get(WebhookDelivery, delivery_id)


# the address rule --------------------------------------------------------------------------------------
@pytest.mark.parametrize("address", ["100.64.1.1", "100.127.255.254", "127.0.0.1", "10.1.2.3", "172.16.0.1",
                                     "192.168.1.1", "169.254.169.254", "0.0.0.0", "224.0.0.1", "::1",
                                     "fc00::1", "fe80::1", "::ffff:127.0.0.1", "64:ff9b::a00:1",
                                     "2002:a00:1::1"])
def test_non_public_addresses(address) -> None:
    assert not is_public_address(address)


@pytest.mark.parametrize("address", [PUBLIC, "2606:4700::1111", "64:ff9b::5db8:d822"])
def test_public_addresses(address) -> None:
    assert is_public_address(address)


@pytest.mark.parametrize("url", ["http://100.64.1.1/hook", "https://100.100.0.7:8443/hook", "http://127.0.0.1/h",
                                 "http://[::ffff:10.0.0.1]/h", "http://169.254.169.254/latest/meta-data"])
def test_request_time_check_refuses_them_in_production(tmp_path, url) -> None:
    settings = Settings(data_dir=tmp_path, **PRODUCTION)
    with pytest.raises(Problem) as e:
        check_webhook_url(url, settings)
    assert e.value.body["code"] == "validation-error" and "public address" in e.value.body["detail"]
    assert check_webhook_url(f"http://{PUBLIC}/hook", settings)  # a public literal needs no DNS


def test_request_time_check_refuses_a_name_with_any_internal_address(tmp_path, monkeypatch) -> None:
    """The mocked resolver stands for DNS (none here)."""
    FakeResolver(monkeypatch, [PUBLIC, "10.0.0.5"])
    with pytest.raises(Problem, match="10.0.0.5"):
        check_webhook_url(f"https://{NAME}/hook", Settings(data_dir=tmp_path, **PRODUCTION))


def test_pinned_request_keeps_the_name_for_host_and_sni() -> None:
    p = pin(f"https://u:pw@{NAME}:8443/x?y=1", PUBLIC)
    assert p.url == f"https://u:pw@{PUBLIC}:8443/x?y=1"
    assert p.host_header == f"{NAME}:8443" and p.sni_hostname == NAME
    assert pin(f"http://{NAME}/x", "2606:4700::1").url == "http://[2606:4700::1]/x"


# delivery ----------------------------------------------------------------------------------------------
def test_rebinding_to_loopback_is_refused_at_delivery(tmp_path, monkeypatch, receiver) -> None:
    """The API's check saw a public address; by delivery the name points at a loopback receiver. The
    resolver is mocked (DNS cannot run here)."""
    port, got = receiver
    url = f"http://{NAME}:{port}/hook"
    resolver = FakeResolver(monkeypatch, [PUBLIC], ["127.0.0.1"])
    ctx = _ctx(tmp_path, **PRODUCTION)
    assert check_webhook_url(url, ctx.settings) == url  # request time: public
    did = _delivery(ctx, url)
    result = deliver(ctx, did)
    assert result.status == "failed" and not result.retry
    assert got == [] and resolver.lookups == 2  # one lookup at request time, one at delivery
    row = _row(ctx, did)
    assert row.last_error.startswith("refused:") and "127.0.0.1" in row.last_error
    assert row.attempts == 1 and row.last_status_code is None
    ctx.registry.dispose()


def test_every_address_of_the_name_is_checked_at_delivery(tmp_path, monkeypatch, receiver) -> None:
    """Mocked resolver (DNS cannot run here): one public and one loopback answer."""
    port, got = receiver
    FakeResolver(monkeypatch, [PUBLIC, "127.0.0.1"])
    ctx = _ctx(tmp_path, **PRODUCTION)
    result = deliver(ctx, _delivery(ctx, f"http://{NAME}:{port}/hook"))
    assert result.status == "failed" and not result.retry and got == []
    ctx.registry.dispose()


def test_100_64_is_refused_at_delivery(tmp_path) -> None:
    ctx = _ctx(tmp_path, **PRODUCTION)
    did = _delivery(ctx, "http://100.64.1.1:9/hook")
    assert deliver(ctx, did).status == "failed" and "100.64.1.1" in _row(ctx, did).last_error
    ctx.registry.dispose()


def test_development_delivers_to_loopback_on_the_checked_address(tmp_path, monkeypatch, receiver) -> None:
    """Development still delivers to a receiver on localhost. The name is resolved once (mocked resolver:
    DNS cannot run here); a later answer (here an address where nothing listens) is never used, and the
    receiver sees the original name in Host."""
    port, got = receiver
    resolver = FakeResolver(monkeypatch, ["127.0.0.1"], ["127.0.0.2"])
    ctx = _ctx(tmp_path)
    assert deliver(ctx, _delivery(ctx, f"http://{NAME}:{port}/hook")).status == "delivered"
    assert resolver.lookups == 1 and len(got) == 1 and got[0]["Host"] == f"{NAME}:{port}"
    ctx.registry.dispose()


def test_development_falls_back_to_the_next_checked_address(tmp_path, monkeypatch, receiver) -> None:
    """``::1`` first (nothing listens there), then ``127.0.0.1``: like ``localhost``. Mocked resolver."""
    port, got = receiver
    FakeResolver(monkeypatch, ["::1", "127.0.0.1"])
    ctx = _ctx(tmp_path)
    assert deliver(ctx, _delivery(ctx, f"http://{NAME}:{port}/hook")).status == "delivered" and len(got) == 1
    ctx.registry.dispose()


def test_https_to_the_checked_address_verifies_the_certificate_of_the_name(tmp_path, monkeypatch) -> None:
    """A TLS receiver on 127.0.0.1 with a certificate for the name only: the delivery connects to the
    checked IP, sends the name as SNI and verifies the certificate against the name. Mocked resolver."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed")
    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2", "-subj", f"/CN={NAME}",
                    "-addext", f"subjectAltName=DNS:{NAME}", "-addext", "basicConstraints=critical,CA:TRUE",
                    "-keyout", str(key), "-out", str(cert)], check=True, capture_output=True)
    server_ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    server_ctx.load_cert_chain(cert, key)
    sni: list[str | None] = []
    server_ctx.sni_callback = lambda sock, name, _ctx: sni.append(name)
    server, got = _receiver(server_ctx)
    try:
        monkeypatch.setenv("SSL_CERT_FILE", str(cert))  # trust the test certificate (httpx reads it)
        FakeResolver(monkeypatch, ["127.0.0.1"])
        ctx = _ctx(tmp_path)
        result = deliver(ctx, _delivery(ctx, f"https://{NAME}:{server.server_port}/hook"))
        assert result.status == "delivered", result
        assert sni == [NAME] and got[0]["Host"] == f"{NAME}:{server.server_port}"
        ctx.registry.dispose()
    finally:
        server.shutdown()
