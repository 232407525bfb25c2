"""`nerfslam results` against a service that does not play fair (docs/rest.md, "The command-line client"): two
HTTP servers on loopback, the service and another origin, each recording what it received. The token goes to
the service's origin alone, a 307 to a signed URL is followed without it, no download passes its listed size,
and a file the token may not read is skipped with a warning."""

from __future__ import annotations

import hashlib
import json
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest

from client.rest import EXIT_SERVICE
from engine.cli import main

TOKEN = "nsb_client-rules-token"
MESH = b"ply\nformat ascii 1.0\n" + b"0" * 5000
METRICS = b'{"ate_cm": 1.0}'
LOG = b"log line\n" * 100


@dataclass
class Origin:
    """One loopback HTTP server answering `routes` (path -> (status, headers, body)), noting each request's
    path and Authorization header."""

    routes: dict[str, tuple[int, dict[str, str], bytes]] = field(default_factory=dict)
    seen: list[tuple[str, str | None]] = field(default_factory=list)
    base: str = ""

    def start(self) -> ThreadingHTTPServer:
        origin = self

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:
                origin.seen.append((self.path, self.headers.get("Authorization")))
                status, headers, body = origin.routes.get(self.path, (404, {}, b'{"detail": "no such path"}'))
                self.send_response(status)
                for key, value in {"Content-Length": str(len(body)), **headers}.items():
                    self.send_header(key, value)
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, *args) -> None:
                pass

        server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.base = f"http://127.0.0.1:{server.server_address[1]}"
        threading.Thread(target=server.serve_forever, daemon=True).start()
        return server


@pytest.fixture
def origins() -> Iterator[tuple[Origin, Origin]]:
    service, elsewhere = Origin(), Origin()
    servers = [service.start(), elsewhere.start()]
    try:
        yield service, elsewhere
    finally:
        for server in servers:
            server.shutdown()
            server.server_close()


def _artifact(kind: str, url: str, body: bytes, listed: int | None = None) -> dict:
    return {
        "sequence": "plane-a",
        "kind": kind,
        "bytes": len(body) if listed is None else listed,
        "sha256": hashlib.sha256(body).hexdigest(),
        "url": url,
    }


def _listing(service: Origin, run_id: int, artifacts: list[dict]) -> None:
    body = json.dumps([{"sequence": "plane-a", "status": "succeeded", "metrics": None, "artifacts": artifacts}])
    service.routes["/api/v1/health"] = (200, {}, b'{"status": "ok"}')
    service.routes[f"/api/v1/runs/{run_id}/results"] = (200, {"Content-Type": "application/json"}, body.encode())


def _results(service: Origin, run_id: int, out: Path) -> int:
    return main(["results", str(run_id), "--url", service.base, "--token", TOKEN, "--out", str(out)])


def test_the_token_goes_to_the_services_origin_only_and_signed_redirects_are_followed_without_it(
    origins, tmp_path: Path, capsys
):
    service, elsewhere = origins
    signed = "/bucket/runs/1/mesh.ply?X-Signature=abc"
    _listing(
        service,
        1,
        [
            _artifact("mesh", "/api/v1/runs/1/artifacts/plane-a/mesh", MESH),
            _artifact("metrics", f"{elsewhere.base}/collect/metrics", METRICS),  # an absolute URL elsewhere
        ],
    )
    service.routes["/api/v1/runs/1/artifacts/plane-a/mesh"] = (307, {"Location": f"{elsewhere.base}{signed}"}, b"")
    elsewhere.routes[signed] = (200, {}, MESH)
    elsewhere.routes["/collect/metrics"] = (200, {}, METRICS)
    assert _results(service, 1, tmp_path) == 0, capsys.readouterr().err
    assert (tmp_path / "plane-a" / "mesh.ply").read_bytes() == MESH
    assert (tmp_path / "plane-a" / "metrics.json").read_bytes() == METRICS
    assert sorted(elsewhere.seen) == sorted([(signed, None), ("/collect/metrics", None)])
    assert all(auth == f"Bearer {TOKEN}" for path, auth in service.seen if path != "/api/v1/health")
    assert "2 files of run 1" in capsys.readouterr().out


def test_a_download_past_its_listed_size_is_stopped_and_leaves_no_file(origins, tmp_path: Path, capsys):
    """The log's digest is not checked (the service rewrites its paths) but its listed size still caps it."""
    service, _ = origins
    _listing(service, 2, [_artifact("log", "/api/v1/runs/2/artifacts/plane-a/log", LOG, listed=100)])
    service.routes["/api/v1/runs/2/artifacts/plane-a/log"] = (200, {}, LOG)
    assert _results(service, 2, tmp_path) == EXIT_SERVICE
    assert "sent more than the 100 bytes" in capsys.readouterr().err
    assert not list((tmp_path / "plane-a").iterdir())


def test_a_file_the_token_may_not_read_is_skipped_with_a_warning(origins, tmp_path: Path, capsys):
    service, _ = origins
    _listing(
        service,
        3,
        [
            _artifact("log", "/api/v1/runs/3/artifacts/plane-a/log", LOG),
            _artifact("metrics", "/api/v1/runs/3/artifacts/plane-a/metrics", METRICS),
        ],
    )
    service.routes["/api/v1/runs/3/artifacts/plane-a/log"] = (403, {}, b'{"detail": "for the user who submitted it"}')
    service.routes["/api/v1/runs/3/artifacts/plane-a/metrics"] = (200, {}, METRICS)
    assert _results(service, 3, tmp_path) == 0
    out = capsys.readouterr()
    assert "warning: skipped" in out.err and "403: for the user who submitted it" in out.err
    assert "1 files of run 3" in out.out and (tmp_path / "plane-a" / "metrics.json").read_bytes() == METRICS
    assert not (tmp_path / "plane-a" / "log.txt").exists()
