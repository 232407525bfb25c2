"""The home page: the scenarios, the latest runs with live status, and how to submit."""

from __future__ import annotations

import json
import shlex

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse
from sqlalchemy import func

from server import models
from server.db import session_scope
from server.deps import ServicesDep
from server.lifecycle import RANKED
from server.routers.pages.common import ACTIVE_FILTER, render, run_rows, runs_query

LATEST_RUNS_SHOWN = 10
# how an operator makes a user and its token, for each way of running the service (README.md, "Using the service")
TOKEN_COMMANDS = {
    "embedded": "nerfslam users create alice --data-dir /path/to/data\n"
    "nerfslam tokens create --user alice --name my-lab --data-dir /path/to/data",
    "compose": "docker compose exec api nerfslam users create alice\n"
    "docker compose exec api nerfslam tokens create --user alice --name my-lab",
}

router = APIRouter(include_in_schema=False)


def _curl_examples(request: Request, scenario: str) -> tuple[str, str]:
    base = str(request.base_url).rstrip("/")
    body = json.dumps(
        {
            "method_name": "Dense grid, SDF(direct)",
            "scenario": scenario,
            "preset": "quick",
            "overrides": ["field.type=dense", "renderer.type=sdf_direct"],
        }
    )
    json_header = '-H "Content-Type: application/json"'
    validate = f"curl -sS -X POST {base}/api/v1/runs/validate {json_header} \\\n  -d {shlex.quote(body)}"
    submit = (
        f"curl -sS -X POST {base}/api/v1/runs {json_header} \\\n"
        f'  -H "Authorization: Bearer $NERFSLAM_TOKEN" -H "Idempotency-Key: dense-sdf-direct-1" \\\n'
        f"  -d {shlex.quote(body)}"
    )
    return validate, submit


@router.get("/", response_class=HTMLResponse)
def home(request: Request, svc: ServicesDep) -> HTMLResponse:
    """The scenarios, the latest runs with live status, and how to submit."""
    with session_scope(svc.factory) as session:
        per_scenario = (models.Scenario.slug, func.count(models.Run.id))
        ranked = dict(
            session.execute(
                runs_query()
                .where(models.Run.is_current.is_(True), models.Run.status.in_(RANKED))
                .group_by(models.Scenario.slug)
                .with_only_columns(*per_scenario)
            ).all()
        )
        active = dict(
            session.execute(
                runs_query(status=ACTIVE_FILTER).group_by(models.Scenario.slug).with_only_columns(*per_scenario)
            ).all()
        )
        latest = run_rows(session, runs_query().order_by(models.Run.id.desc()).limit(LATEST_RUNS_SHOWN))
    scenarios = [
        {
            "slug": s.slug,
            "title": s.title,
            "sequences": [q.slug for q in s.sequences],
            "ranked": ranked.get(s.slug, 0),
            "active": active.get(s.slug, 0),
        }
        for s in svc.manifest.scenarios
    ]
    validate, submit = _curl_examples(request, "demo-lab")
    return render(
        request,
        "home.html",
        scenarios=scenarios,
        latest_runs=latest,
        curl_validate=validate,
        curl_submit=submit,
        token_commands=TOKEN_COMMANDS,
    )
