"""Request bodies (docs/rest.md, "Request bodies"): capped on the bytes received, authenticated before they are read,
parsed without a traceback. Over real HTTP; a refused request changes nothing."""

from __future__ import annotations

import io
import json
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from server import models
from server.db import session_scope, upgrade_database
from tests.support.live import RUN, Live, refused, served
from tests.support.service import Api, make_settings, write_tiny_dataset

pytestmark = pytest.mark.usefixtures("no_traceback")


def _chunks(total: int, size: int = 64 * 1024) -> Iterator[bytes]:
    sent = 0
    yield b'{"method_name": "x", "scenario": "tiny", "preset": "quick", "overrides": ["a='
    while sent < total:
        yield b"x" * size
        sent += size
    yield b'"]}'


def test_a_chunked_body_over_the_limit_gets_413_and_stores_nothing(live: Live):
    # no Content-Length: httpx sends a generator with Transfer-Encoding: chunked
    resp = refused(
        live,
        "POST",
        "/api/v1/runs",
        413,
        "request body larger than",
        content=_chunks(2 << 20),
        headers={**live.auth, "Content-Type": "application/json"},
    )
    assert "content-length" not in resp.request.headers
    refused(
        live,
        "POST",
        "/api/v1/runs/validate",
        413,
        "request body larger than",
        content=_chunks(2 << 20),
        headers={"Content-Type": "application/json"},
    )
    assert live.http.get("/api/v1/runs").json()["total"] == 0


def test_an_under_declared_body_is_read_only_to_its_declared_length(live: Live):
    """A Content-Length smaller than what follows: the server reads the declared bytes only (the rest is not
    a body), so nothing past the limit is ever read into the app."""
    body = json.dumps({**RUN, "description": "y" * 400_000}).encode()
    with socket.create_connection(("127.0.0.1", int(live.base.rsplit(":", 1)[1]))) as sock:
        sock.sendall(
            b"POST /api/v1/runs HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nConnection: close\r\n"
            + f"Authorization: {live.auth['Authorization']}\r\nContent-Length: 100\r\n\r\n".encode()
            + body
        )
        reply = b""
        try:
            while chunk := sock.recv(65536):
                reply += chunk
        except ConnectionResetError:  # the bytes past the declared length are a bad next request: dropped
            pass
    assert reply.startswith(b"HTTP/1.1 4")  # the 100 declared bytes are not JSON: 422, never a 202
    assert live.api.counts()["submission"] == 0


def test_writes_check_the_token_before_reading_the_body(live: Live):
    huge = _chunks(50 << 20)  # 50 MB that must not be read: the 401 comes first
    started = time.monotonic()
    refused(
        live,
        "POST",
        "/api/v1/runs",
        401,
        "Authorization: Bearer",
        content=huge,
        headers={"Content-Type": "application/json"},
    )
    refused(
        live,
        "POST",
        "/api/v1/external-runs",
        401,
        "unknown token",
        files={"mesh:plane-a": ("m.ply", io.BytesIO(b"x" * (1 << 20)))},
        headers={"Authorization": "Bearer nsb_x"},
    )
    assert time.monotonic() - started < 20
    # /runs/validate needs no token; its multipart body still gets the JSON limit, not the upload limit
    refused(
        live,
        "POST",
        "/api/v1/runs/validate",
        413,
        "request body larger than",
        files={"f": ("f", io.BytesIO(b"x" * (1 << 20)))},
    )


def test_a_long_override_is_refused_naming_it(live: Live):
    body = {**RUN, "overrides": ["tracking.iters=" + "9" * 600]}
    refused(live, "POST", "/api/v1/runs", 422, "overrides.0", json=body, headers=live.auth)


def test_deeply_nested_json_gets_422_without_a_traceback(live: Live):
    deep = "{}"
    for _ in range(300):
        deep = '{"a": ' + deep + "}"
    body = '{"method_name": "m", "scenario": "tiny", "config": ' + deep + "}"
    refused(
        live,
        "POST",
        "/api/v1/runs/validate",
        422,
        "nests deeper than 32",
        content=body,
        headers={"Content-Type": "application/json"},
    )
    refused(
        live,
        "POST",
        "/api/v1/runs",
        422,
        "nests deeper than 32",
        content=body,
        headers={**live.auth, "Content-Type": "application/json"},
    )
    refused(live, "POST", "/api/v1/runs/validate", 422, "overrides", json={**RUN, "overrides": ["a=" + "[" * 300]})


# a body's deadline (docs/rest.md, "Request bodies"): 8 s of grace, then 1 KB/s; the trickle sends 4 bytes a second
TRICKLE = {"body_grace_s": 8.0, "min_body_rate_kb_s": 1.0}


@pytest.fixture
def slow_live(tmp_path: Path, tiny_root: Path) -> Iterator[Live]:
    settings = make_settings(tmp_path / "data", **TRICKLE)
    upgrade_database(settings.resolved_database_url)
    yield from served(settings, tiny_root)


class Trickle:
    """A client sending a JSON body to `path` a byte every 0.25 s over a raw socket, in a thread; `answer` is the
    status line and body the server sent back, `answered` set once it came."""

    def __init__(self, base: str, path: str, headers: dict[str, str] | None = None) -> None:
        import threading

        host, port = base.removeprefix("http://").split(":")
        self.sock = socket.create_connection((host, int(port)), timeout=60)
        self.body = json.dumps(RUN).encode()
        head = f"POST {path} HTTP/1.1\r\nHost: {host}\r\nContent-Type: application/json\r\n"
        head += "".join(f"{k}: {v}\r\n" for k, v in (headers or {}).items())
        self.sock.sendall(f"{head}Content-Length: {len(self.body)}\r\n\r\n".encode())
        self.sent, self.answer, self.answered = 0, b"", threading.Event()
        self.started = threading.Event()
        self.thread = threading.Thread(target=self._send, daemon=True)
        self.thread.start()

    def _send(self) -> None:
        self.sock.settimeout(0.25)
        try:
            while self.sent < len(self.body) - 1:  # never the last byte: the body stays incomplete
                self.sock.sendall(self.body[self.sent : self.sent + 1])
                self.sent += 1
                if self.sent >= 4:
                    self.started.set()
                try:
                    data = self.sock.recv(65536)
                except TimeoutError:
                    continue
                self.answer += data
                break
            self.sock.settimeout(10)
            while data := self.sock.recv(65536):
                self.answer += data
        except OSError:
            pass
        finally:
            self.answered.set()
            self.sock.close()


@pytest.mark.slow
def test_a_trickled_body_holds_up_no_other_write_and_gets_408_after_its_deadline(slow_live: Live):
    """One unauthenticated client trickles a body to /runs/validate and one authenticated client a body to
    /runs: meanwhile another user submits and cancels a run, and both answers come while the trickles are still
    open (before their deadline); then each trickle gets a 408 that names the settings."""
    live = slow_live
    validate = Trickle(live.base, "/api/v1/runs/validate")
    submit = Trickle(live.base, "/api/v1/runs", live.auth)
    assert validate.started.wait(10) and submit.started.wait(10)
    run = live.http.post("/api/v1/runs", json=RUN, headers=live.other)
    assert run.status_code == 202, run.text
    cancel = live.http.post(f"/api/v1/runs/{run.json()['id']}/cancel", headers=live.other)
    assert cancel.status_code == 202 and cancel.json()["status"] == "cancelled", cancel.text
    assert not validate.answered.is_set() and not submit.answered.is_set()  # both still trickling
    for trickle in (validate, submit):
        assert trickle.answered.wait(60)
        status, _, rest = trickle.answer.partition(b"\r\n")
        assert status.startswith(b"HTTP/1.1 408"), trickle.answer[:300]
        assert b"NERFSLAM_BODY_GRACE_S" in rest and trickle.sent < len(trickle.body) - 1
    with session_scope(live.api.services.factory) as s:
        assert s.query(models.Run).count() == 1  # the trickled submission stored nothing


def test_a_body_that_arrives_at_its_minimum_rate_is_read(slow_live: Live):
    """The deadline grows with the bytes received: a body sent in pieces within it is read whole."""
    live = slow_live

    def pieces() -> Iterator[bytes]:
        body = json.dumps(RUN).encode()
        for i in range(0, len(body), 16):
            time.sleep(0.05)
            yield body[i : i + 16]

    resp = live.http.post("/api/v1/runs/validate", content=pieces(), headers={"Content-Type": "application/json"})
    assert resp.status_code == 200, resp.text


EIGHT = tuple(f"plane-{c}" for c in "abcdefgh")


def test_a_submission_on_eight_sequences_opens_at_most_three_database_sessions(tmp_path: Path):
    """Authentication and the write rate share one session (the middleware), the submission, its enqueue and
    its answer another: the token is looked up once, not per dependency, and no sequence costs a session."""
    from sqlalchemy import event

    root = write_tiny_dataset(tmp_path / "eight", frames=8, scenes=EIGHT)
    settings = make_settings(tmp_path / "data", EIGHT, max_writes_per_minute=100)
    upgrade_database(settings.resolved_database_url)
    api = Api(settings)
    api.register_tiny(root)
    opened: list = []  # the sessions themselves, so that no id is reused while the test runs
    event.listen(api.services.factory, "after_begin", lambda s, _t, _c: opened.append(s) if s not in opened else None)
    resp = api.client.post("/api/v1/runs", json=RUN, headers=api.auth)
    assert resp.status_code == 202, resp.text
    assert len(resp.json()["sequences"]) == 8
    with session_scope(api.services.factory) as s:
        tasks = s.query(models.SequenceTask).filter_by(run_id=resp.json()["id"]).all()
        assert len(tasks) == 8 and all(t.enqueued_at is not None for t in tasks)
    assert 1 <= len(opened) - 1 <= 3, len(opened)  # less the check's own session above
