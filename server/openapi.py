"""The OpenAPI document at /api/v1/openapi.json: FastAPI's, plus the bearer scheme and each route's error answers.

A route's errors come from what guards it and what it does (docs/rest.md, "Errors"):

- every route that takes a parameter or a body: 422 (FastAPI's validation, server/routers/errors.py);
- a route that needs a token (server.deps.require_token and the scope checks built on it) or every write but the
  public ones (server/app.py checks those before the body is read): 401, and 403 for a scope it lacks; a write
  is also 429 past the user's write rate and 413 past the body cap (server/app.py, server/quotas.py);
- a read that takes a token where one is sent (server.deps.optional_token, or its own Authorization header):
  401 for a bad one;
- a path naming a stored thing (a run, user, token, scenario, sequence, artifact): 404;
- what a handler refuses on its own (ROUTE_ERRORS): 409 for a conflict with the stored state, 429 for a run
  quota, 403 for another user's run, 404 for a name in the body, 400 for a malformed form.

tests/service/test_openapi.py sends each route the requests that draw these answers and checks that every status
it gets is declared.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI
from fastapi.dependencies.models import Dependant
from fastapi.openapi.utils import get_openapi
from fastapi.routing import APIRoute, iter_route_contexts

from server.deps import optional_token, require_token

BEARER = "bearer"
WRITES = frozenset({"POST", "PUT", "PATCH", "DELETE"})

DESCRIPTIONS = {
    400: "a malformed request the handler cannot read",
    401: "no token, or an unknown, revoked or expired one (`WWW-Authenticate: Bearer`)",
    403: "the token lacks the scope this needs, or the run belongs to another user",
    404: "no such run, user, token, scenario, sequence, preset or artifact",
    409: "conflicts with the stored state (already in that state, a name taken, an Idempotency-Key reused)",
    413: "the body is larger than the service accepts",
    422: "invalid input: `detail` lists each field (`field`, `msg`) to fix",
    429: "over a quota or the write rate; `Retry-After` says when to retry",
}

# what handlers refuse beyond their guards and parameters, by (method, path)
ROUTE_ERRORS: dict[tuple[str, str], frozenset[int]] = {
    ("POST", "/api/v1/runs/validate"): frozenset({404, 409}),
    ("POST", "/api/v1/runs"): frozenset({404, 409}),
    ("POST", "/api/v1/runs/{run_id}/cancel"): frozenset({409}),
    ("POST", "/api/v1/runs/{run_id}/rerun"): frozenset({409}),
    ("POST", "/api/v1/runs/{run_id}/publish"): frozenset({409}),
    ("POST", "/api/v1/external-runs"): frozenset({400, 404, 409}),
    ("POST", "/api/v1/users"): frozenset({409}),
    ("POST", "/api/v1/tokens"): frozenset({404, 409}),
    ("GET", "/api/v1/runs/{run_id}/artifacts/{sequence}/{kind}"): frozenset({401, 403}),
}
NAMED_PATH_PARAMS = frozenset({"run_id", "user_id", "token_id", "slug", "scenario", "sequence", "kind"})


def api_routes(app: FastAPI) -> list[tuple[str, str, APIRoute]]:
    """(method, full path, route) of every operation in the document (routers included under a prefix)."""
    found = []
    for context in iter_route_contexts(app.routes):
        route = context.original_route
        if isinstance(route, APIRoute) and route.include_in_schema and context.path:
            found += [(method, context.path, route) for method in sorted(context.methods or ())]
    return found


def _calls(dependant: Dependant) -> set[Any]:
    found = {dependant.call}
    for sub in dependant.dependencies:
        found |= _calls(sub)
    return found


def _needs_token(route: APIRoute, method: str, path: str, public_writes: frozenset[str]) -> bool:
    return require_token in _calls(route.dependant) or (method in WRITES and path not in public_writes)


def _reads_token(route: APIRoute) -> bool:
    """A read that takes a token where one is sent (server.deps.optional_token, or its own Authorization header)."""
    headers = {p.name for p in route.dependant.header_params}
    return optional_token in _calls(route.dependant) or "authorization" in headers


def route_errors(route: APIRoute, method: str, path: str, public_writes: frozenset[str]) -> set[int]:
    """The error statuses `route` answers to `method` with (the module's docstring); `public_writes` are the
    write paths that need no token (server.app.PUBLIC_WRITES)."""
    params = route.dependant
    errors: set[int] = set(ROUTE_ERRORS.get((method, path), ()))
    if params.path_params or params.query_params or params.header_params or params.body_params:
        errors.add(422)
    if _needs_token(route, method, path, public_writes):
        errors |= {401, 403}
    if _reads_token(route):
        errors.add(401)
    if method in WRITES:
        errors |= {413, 429}
    if NAMED_PATH_PARAMS & {p.name for p in params.path_params}:
        errors.add(404)
    return errors


def build_openapi(app: FastAPI, public_writes: frozenset[str]) -> dict[str, Any]:
    """FastAPI's document with the bearer scheme, each operation's `security` and its error responses."""
    if app.openapi_schema is not None:
        return app.openapi_schema
    doc = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
    components = doc.setdefault("components", {})
    components.setdefault("securitySchemes", {})[BEARER] = {
        "type": "http",
        "scheme": "bearer",
        "description": "an API token, `nsb_...` (`nerfslam tokens create`, or `nerfslam demo` prints one)",
    }
    components.setdefault("schemas", {})["Error"] = {
        "type": "object",
        "properties": {
            "detail": {
                "anyOf": [
                    {"type": "string"},
                    {"type": "array", "items": {"type": "object"}},
                ],
                "description": "what to fix: a message, or a 422's entries with `field` and `msg`",
            }
        },
        "required": ["detail"],
    }
    for method, path, route in api_routes(app):
        operation = doc["paths"][path][method.lower()]
        if _needs_token(route, method, path, public_writes):
            operation["security"] = [{BEARER: []}]
        elif _reads_token(route):
            operation["security"] = [{}, {BEARER: []}]  # anonymous, or a token that also shows private runs
        responses = operation.setdefault("responses", {})
        for status in sorted(route_errors(route, method, path, public_writes)):
            if status == 422 and "422" in responses:  # FastAPI's own, with its schema
                continue
            responses[str(status)] = {
                "description": DESCRIPTIONS[status],
                "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}},
            }
    app.openapi_schema = doc
    return doc
