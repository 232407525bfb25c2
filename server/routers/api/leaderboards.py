"""Leaderboards of a scenario or of one of its sequences, as JSON, CSV or LaTeX (through the shared cache)."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import Response

from server import runs
from server.deps import ServicesDep, SessionDep
from server.errors import NotFound
from server.leaderboard import FORMATS, BoardFormat
from server.schemas import LeaderboardOut

router = APIRouter(tags=["leaderboards"])


def _board(svc: ServicesDep, session: SessionDep, scenario: str, sequence: str | None, fmt: BoardFormat) -> Response:
    spec = runs.scenario_spec(svc.manifest, scenario)
    if sequence is not None and spec.sequence(sequence) is None:
        raise NotFound(f"scenario {scenario!r} has no sequence {sequence!r}")
    return Response(svc.boards.rendered(session, spec, sequence, fmt), media_type=FORMATS[fmt][0])


@router.get("/leaderboards/{scenario}", response_model=LeaderboardOut)
def scenario_leaderboard(
    scenario: str, svc: ServicesDep, session: SessionDep, format: BoardFormat = "json"
) -> Response:
    """Runs that finished every sequence of the scenario, metric means, ranks and the paper's marks."""
    return _board(svc, session, scenario, None, format)


@router.get("/leaderboards/{scenario}/sequences/{sequence}", response_model=LeaderboardOut)
def sequence_leaderboard(
    scenario: str, sequence: str, svc: ServicesDep, session: SessionDep, format: BoardFormat = "json"
) -> Response:
    """Runs that finished this sequence, ranked on it alone."""
    return _board(svc, session, scenario, sequence, format)
