"""The app served by uvicorn on a random loopback port, for tests that must go through real HTTP handling
(chunked bodies, declared lengths, the middleware): an Api (tokens, row counts) plus a second user's token
(user "other")."""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx

from server.db import session_scope
from server.security import create_token, create_user
from server.settings import Settings
from tests.support.service import Api


class Live:
    """An Api (tokens, row counts) whose app is served by uvicorn on a random loopback port."""

    def __init__(self, api: Api, base_url: str) -> None:
        self.api, self.base = api, base_url
        self.http = httpx.Client(base_url=base_url, timeout=30)
        with session_scope(api.services.factory) as s:
            self.other_token = create_token(s, api.services.secret_key, create_user(s, "other"))[1]
        self.auth, self.admin = api.auth, api.admin
        self.other = {"Authorization": f"Bearer {self.other_token}"}

    def state(self) -> tuple[dict[str, int], list[str]]:
        """Row counts and every file under the artifact root (a refused request must change neither)."""
        root = self.api.services.store.root
        files = sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file()) if root.exists() else []
        return self.api.counts(), files

    def user_id(self, name: str) -> int:
        """The id of the user called `name`, as an admin lists it."""
        users = self.http.get("/api/v1/users", headers=self.admin).json()
        return next(u["id"] for u in users if u["name"] == name)


@contextmanager
def serve(api: Api) -> Iterator[str]:
    """The app on a random loopback port while the block runs; its base URL. log_config=None lets uvicorn's
    records (an "Exception in ASGI application" among them) reach pytest's caplog."""
    import uvicorn

    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(api.app, log_level="info", lifespan="on", log_config=None))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            raise RuntimeError("uvicorn did not start within 30 s")
        time.sleep(0.05)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=10)
        sock.close()


def served(settings: Settings, tiny_root: Path) -> Iterator[Live]:
    """A Live app on `settings` (migrated) with the tiny dataset registered, for the length of a fixture."""
    api = Api(settings)
    api.register_tiny(tiny_root)
    with serve(api) as base:
        live = Live(api, base)
        yield live
        live.http.close()


RUN = {"method_name": "dense quick", "scenario": "tiny", "preset": "quick"}  # the quickest engine submission


def refused(live: Live, method: str, path: str, status: int, says: str, **kwargs) -> httpx.Response:
    """Send a request that must be refused with `status` and a detail containing `says`, changing nothing."""
    before = live.state()
    resp = live.http.request(method, path, **kwargs)
    assert resp.status_code == status, resp.text[:500]
    assert says in json.dumps(resp.json()), resp.text[:500]
    assert "Traceback" not in resp.text and str(live.api.services.store.root) not in resp.text
    assert live.state() == before
    return resp
