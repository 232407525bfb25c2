"""The REST API reference at /api/v1/docs in headless Chromium: the vendored Swagger UI renders the app's
OpenAPI document (every operation, the bearer scheme's Authorize button) under the site's strict CSP, and no
request leaves 127.0.0.1 (the page fixture, tests/web/conftest.py, checks that and script errors)."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.browser


def test_the_api_reference_renders_offline_under_the_strict_csp(site, page, artifacts_dir):
    blocked: list[str] = []  # a CSP refusal is a console error, not a page error
    page.on("console", lambda msg: blocked.append(msg.text) if msg.type == "error" else None)
    response = page.goto(site.url("/api/v1/docs"))
    assert response is not None and response.status == 200
    csp = response.headers["content-security-policy"]
    assert "script-src 'self' 'sha256-" in csp and "unsafe-inline" not in csp and "unsafe-eval" not in csp
    page.wait_for_selector(".swagger-ui .opblock", timeout=30_000)
    document = page.evaluate("fetch('/api/v1/openapi.json').then(r => r.json())")
    operations = sum(len(methods) for methods in document["paths"].values())
    assert page.locator(".swagger-ui .opblock").count() == operations
    assert page.locator(".swagger-ui .info .title").inner_text().startswith(document["info"]["title"])
    assert page.locator(".swagger-ui button.authorize").count() == 1  # the bearer scheme
    submit = page.locator('.swagger-ui .opblock-post:has(.opblock-summary-path[data-path="/api/v1/runs"])')
    submit.locator(".opblock-summary").click()
    codes = submit.locator(".responses-table .response-col_status").all_inner_texts()
    assert {"202", "401", "403", "409", "413", "422", "429"} <= {c.split()[0] for c in codes if c.strip()}
    assert not blocked, f"console errors (a CSP refusal among them?): {blocked}"
    page.screenshot(path=artifacts_dir / "api-docs.png", full_page=False)
