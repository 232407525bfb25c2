"""Leaderboards of a scenario or of one of its sequences, as JSON (paged) or CSV / LaTeX (every row), through the
shared cache. The hottest reads of the service: each one runs in a single trip to the thread pool (its session is
opened inside the handler, not by a sync dependency of its own)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query
from fastapi.responses import Response

from server import runs
from server.db import session_scope
from server.deps import Limit, Offset, ServicesDep
from server.errors import NotFound
from server.leaderboard import EXTRA_SETS, FORMATS, PAGE_SIZE, BoardFormat, parse_extra
from server.schemas import LeaderboardOut

router = APIRouter(tags=["leaderboards"])

Extra = Annotated[
    list[str],
    Query(
        max_length=50,
        description="extra columns beside the layout's: catalog metric keys (engine/metrics/catalog.py), comma-"
        f"separated or repeated, or {', '.join(EXTRA_SETS)} (RPE translation and rotation, ATE rotation)",
    ),
]
Hardware = Annotated[
    str | None,
    Query(
        max_length=300,
        description="only the runs of this hardware (a row's `hardware`), ranked among themselves",
    ),
]


def _board(
    svc: ServicesDep,
    scenario: str,
    sequence: str | None,
    fmt: BoardFormat,
    extra: list[str],
    hardware: str | None,
    offset: int,
    limit: int,
) -> Response:
    spec = runs.scenario_spec(svc.manifest, scenario)
    if sequence is not None and spec.sequence(sequence) is None:
        raise NotFound(f"scenario {scenario!r} has no sequence {sequence!r}")
    with session_scope(svc.factory) as session:
        body = svc.boards.rendered(
            session, spec, sequence, fmt, parse_extra(extra, spec), hardware or None, offset, limit
        )
    return Response(body, media_type=FORMATS[fmt][0])


@router.get("/leaderboards/{scenario}", response_model=LeaderboardOut)
def scenario_leaderboard(
    scenario: str,
    svc: ServicesDep,
    format: BoardFormat = "json",
    extra: Extra = [],  # noqa: B006 (FastAPI copies query defaults)
    hardware: Hardware = None,
    offset: Offset = 0,
    limit: Limit = PAGE_SIZE,
) -> Response:
    """The current runs with a result on every sequence of the scenario: metric means, ranks and the paper's
    marks; runs with a failed or diverged sequence follow the complete ones, their cells null (fail). JSON holds
    the rows offset .. offset + limit of `total`; CSV and LaTeX hold every row."""
    return _board(svc, scenario, None, format, extra, hardware, offset, limit)


@router.get("/leaderboards/{scenario}/sequences/{sequence}", response_model=LeaderboardOut)
def sequence_leaderboard(
    scenario: str,
    sequence: str,
    svc: ServicesDep,
    format: BoardFormat = "json",
    extra: Extra = [],  # noqa: B006 (FastAPI copies query defaults)
    hardware: Hardware = None,
    offset: Offset = 0,
    limit: Limit = PAGE_SIZE,
) -> Response:
    """The current runs with a result on this sequence, ranked on it alone (those it failed or diverged on last)."""
    return _board(svc, scenario, sequence, format, extra, hardware, offset, limit)
