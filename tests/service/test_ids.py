"""Ids, offsets, page numbers and NUL bytes past what the columns hold: a 4xx (or the HTML error page), never a 500."""

from __future__ import annotations


import pytest

from tests.support.live import Live, refused

pytestmark = pytest.mark.usefixtures("no_traceback")


@pytest.mark.services
@pytest.mark.parametrize(
    "path",
    [
        "/api/v1/runs/9223372036854775808",
        "/api/v1/runs/9223372036854775808/results",
        "/api/v1/runs/2147483648/artifacts/plane-a/mesh",
        "/api/v1/runs?offset=9223372036854775808",
    ],
)
def test_ids_and_offsets_beyond_the_columns_get_422(live_pg: Live, path: str):
    refused(live_pg, "GET", path, 422, "less than or equal to 2147483647")


@pytest.mark.services
def test_huge_page_numbers_and_ids_on_pages_get_the_error_page(live_pg: Live):
    for path in ("/runs?page=9223372036854775808", "/runs/9223372036854775808"):
        resp = live_pg.http.get(path)
        assert resp.status_code == 422 and resp.headers["content-type"].startswith("text/html"), path
    refused(live_pg, "POST", "/api/v1/runs/9223372036854775808/cancel", 422, "less than", headers=live_pg.auth)


def test_bad_page_values_on_pages_get_the_html_error_page(live: Live):
    for path in ("/runs?page=abc", "/runs?page=0", "/runs/abc"):
        resp = live.http.get(path)
        assert resp.status_code == 422 and resp.headers["content-type"].startswith("text/html"), path
        assert "Traceback" not in resp.text


@pytest.mark.services
@pytest.mark.parametrize(
    ("path", "status"),
    [
        ("/compare?run=9223372036854775808&run=1", 404),  # PostgreSQL compares it as a bigint: no such run
        ("/compare?run=2147483648&run=1", 404),
        ("/api/v1/runs?scenario=%00", 400),
        ("/runs?scenario=%00", 400),
        ("/api/v1/leaderboards/tiny?hardware=%00", 400),
    ],
)
def test_numbers_and_nul_bytes_no_route_bounds_are_still_4xx_on_postgresql(live_pg: Live, path: str, status: int):
    resp = live_pg.http.get(path)
    assert resp.status_code == status, (path, resp.status_code, resp.text[:200])
    assert "Traceback" not in resp.text
    # the API answers in JSON, the pages with the error page
    kind = "application/json" if path.startswith("/api/") else "text/html"
    assert resp.headers["content-type"].startswith(kind), (path, resp.headers["content-type"])
    if "%00" in path:
        assert "NUL byte (%00)" in resp.text


def test_a_number_past_sqlites_integers_in_an_unbounded_parameter_is_a_422(live: Live):
    resp = live.http.get("/compare?run=9223372036854775808&run=1")
    assert resp.status_code == 422 and "at most 2147483647" in resp.text
    assert resp.headers["content-type"].startswith("text/html")
