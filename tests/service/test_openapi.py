"""The OpenAPI document declares the bearer scheme, which operations need it, and every error status a route
really answers with: each route is sent the requests that draw its refusals (no token, a bad token, a token
without the scope, unknown ids and names, an invalid body, a conflicting action) over real HTTP, and every
status >= 400 it answers must be among the operation's declared responses (server/openapi.py)."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from pathlib import Path

import pytest

from server.openapi import api_routes
from tests.support.live import Live, served

# what a path parameter is set to: something that exists, then something that does not
PATH_VALUES = {
    "run_id": ("{run}", "999999"),
    "user_id": ("1", "999999"),
    "token_id": ("{token}", "999999"),
    "slug": ("tiny", "nope"),
    "scenario": ("tiny", "nope"),
    "sequence": ("plane-a", "nope"),
    "kind": ("mesh", "log", "nope"),
}
BODIES = (
    None,
    {},
    {"method_name": "m", "scenario": "tiny", "preset": "quick", "overrides": ["tracking.iters=2"]},
    {"method_name": "m", "scenario": "nope", "preset": "quick"},
    {"name": "alice"},
    {"name": "laptop", "scopes": ["admin"]},
    {"name": "tiny", "root": "/nonexistent"},
    {"max_active_runs": 2},
)


@pytest.fixture(scope="module")
def live(tmp_path_factory, tiny_root: Path) -> Iterator[Live]:
    from server.db import upgrade_database
    from tests.support.service import make_settings

    settings = make_settings(tmp_path_factory.mktemp("openapi") / "data")
    upgrade_database(settings.resolved_database_url)
    yield from served(settings, tiny_root)


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory) -> Path:
    from tests.support.service import write_tiny_dataset

    return write_tiny_dataset(tmp_path_factory.mktemp("tiny"))


def _declared(doc: dict, path: str, method: str) -> set[int]:
    return {int(code) for code in doc["paths"][path][method.lower()]["responses"] if code.isdigit()}


def test_the_document_declares_the_bearer_scheme_and_who_needs_it(live: Live):
    doc = live.http.get("/api/v1/openapi.json").json()
    assert doc["components"]["securitySchemes"]["bearer"] == {
        "type": "http",
        "scheme": "bearer",
        "description": doc["components"]["securitySchemes"]["bearer"]["description"],
    }
    assert doc["paths"]["/api/v1/runs"]["post"]["security"] == [{"bearer": []}]
    assert doc["paths"]["/api/v1/users/me"]["get"]["security"] == [{"bearer": []}]
    assert "security" not in doc["paths"]["/api/v1/runs/validate"]["post"]  # a public write
    assert "security" not in doc["paths"]["/api/v1/scenarios"]["get"]
    assert doc["paths"]["/api/v1/runs/{run_id}"]["get"]["security"] == [{}, {"bearer": []}]  # optional
    error = doc["paths"]["/api/v1/runs"]["post"]["responses"]["401"]
    assert error["content"]["application/json"]["schema"] == {"$ref": "#/components/schemas/Error"}


@pytest.mark.slow
def test_every_error_a_route_answers_is_declared(live: Live, tiny_root: Path):
    doc = live.http.get("/api/v1/openapi.json").json()
    run_id = live.api.queue_tiny_run(tiny_root)
    spare = live.http.post("/api/v1/tokens", json={"name": "spare"}, headers=live.auth)  # the one DELETE revokes
    assert spare.status_code == 201, spare.text
    token_id = spare.json()["id"]
    identities = (
        {},
        {"Authorization": "Bearer nsb_unknown"},
        live.other,  # a submit token of another, non-admin user
        live.auth,
        live.admin,
    )
    seen: dict[tuple[str, str], set[int]] = {}
    undeclared = []
    operations = api_routes(live.api.app)
    assert len(operations) > 20
    for method, template, route in operations:
        names = [p.name for p in route.dependant.path_params]
        choices = [PATH_VALUES[name] for name in names]
        declared = _declared(doc, template, method)
        # a body only where the operation takes one (its document says so); the others never read it
        bodies = BODIES if "requestBody" in doc["paths"][template][method.lower()] else (None,)
        for values, headers, body in itertools.product(itertools.product(*choices), identities, bodies):
            path = template
            for name, value in zip(names, values):
                path = path.replace("{" + name + "}", value.format(run=run_id, token=token_id))
            kwargs = {} if body is None else {"json": body}
            status = live.http.request(method, path, headers=headers, **kwargs).status_code
            if status >= 400:
                seen.setdefault((method, template), set()).add(status)
                if status not in declared:
                    undeclared.append(f"{method} {path} -> {status} (declared {sorted(declared)})")
    assert not undeclared, "\n".join(sorted(set(undeclared)))
    drawn = set().union(*seen.values())
    assert {401, 403, 404, 409, 422} <= drawn  # the probes reach the refusals they are meant to
    assert 409 in seen[("POST", "/api/v1/runs/{run_id}/cancel")]  # the second cancel of the queued run
