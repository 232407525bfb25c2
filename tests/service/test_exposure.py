"""What every response carries and what the embedded mode keeps private."""

from __future__ import annotations


import pytest

from tests.support.live import Live

pytestmark = pytest.mark.usefixtures("no_traceback")


def test_every_response_carries_the_security_headers(live: Live):
    for method, path, headers in (
        ("GET", "/", {}),
        ("GET", "/api/v1/runs", {}),
        ("POST", "/api/v1/runs", {}),  # a refusal before the app runs
        ("GET", "/runs?page=abc", {}),
    ):
        resp = live.http.request(method, path, headers=headers)
        assert resp.headers["x-content-type-options"] == "nosniff", path
        assert resp.headers["referrer-policy"] == "no-referrer"
        csp = resp.headers["content-security-policy"]
        assert "script-src 'self'" in csp and "frame-ancestors 'none'" in csp and "unsafe-inline" not in csp


def test_the_embedded_database_and_broker_are_private(live: Live):
    settings = live.api.services.settings
    for name in ("nerfslam.sqlite", "broker.sqlite"):
        path = settings.data_dir / name
        assert path.exists() and path.stat().st_mode & 0o077 == 0, (name, oct(path.stat().st_mode))
