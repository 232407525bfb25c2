"""Leaderboards of a scenario or of one of its sequences, as JSON (paged) or CSV / LaTeX (every row), through the
shared cache. The hottest reads of the service: each one runs in a single trip to the thread pool (its session is
opened inside the handler, not by a sync dependency of its own)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query
from fastapi.responses import Response

from server import datasets, runs
from server.boards.cache import BoardFormat
from server.boards.exports import FORMATS
from server.boards.view import EXTRA_SETS, PAGE_SIZE, parse_extra
from server.configs import ConfigInvalid
from server.db import session_scope
from server.deps import Limit, Offset, ServicesDep
from server.errors import NotFound
from server.scenarios import ScenarioSpec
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
Track = Annotated[
    str | None,
    Query(max_length=16, description="the protocol to rank (a preset: docs/protocol.md); default the scenario's"),
]
Unofficial = Annotated[
    bool, Query(description="also list the unofficial runs (protocol changed, frames missing), never ranked")
]
Published = Annotated[bool, Query(description="list the paper's printed rows (lab and practical, paper track)")]
Hardware = Annotated[
    str | None,
    Query(
        max_length=300,
        description="only the runs of this hardware (a row's `hardware`), ranked among themselves",
    ),
]


def board_track(spec: ScenarioSpec, track: str | None) -> str:
    """The track a board request asks for (default: the scenario's); 422 naming `track` and the valid ones."""
    chosen = track or spec.default_track
    if chosen not in spec.tracks:
        raise ConfigInvalid(
            [
                {
                    "loc": ["query", "track"],
                    "field": "track",
                    "msg": f"{chosen!r} is not a track of scenario {spec.slug!r}; its tracks: {', '.join(spec.tracks)}",
                    "type": "value_error",
                }
            ]
        )
    return chosen


def _board(
    svc: ServicesDep,
    scenario: str,
    sequence: str | None,
    fmt: BoardFormat,
    extra: list[str],
    hardware: str | None,
    offset: int,
    limit: int,
    track: str | None,
    unofficial: bool,
    published: bool,
) -> Response:
    spec = runs.scenario_spec(svc.manifest, scenario)
    if sequence is not None and spec.sequence(sequence) is None:
        raise NotFound(f"scenario {scenario!r} has no sequence {sequence!r}")
    chosen = board_track(spec, track)
    with session_scope(svc.factory) as session:
        body = svc.boards.rendered(
            session,
            spec,
            sequence,
            chosen,
            fmt,
            parse_extra(extra, spec),
            hardware or None,
            offset,
            limit,
            unofficial=unofficial,
            published=published,
            missing_datasets=datasets.missing(session, spec),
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
    track: Track = None,
    unofficial: Unofficial = False,
    published: Published = True,
) -> Response:
    """The current runs of one track with a result on every sequence of the scenario: metric means (repeats of
    one config as one row, with n and the spread), ranks and the paper's marks among the official rows; runs
    with a failed or diverged sequence follow the complete ones, their cells null (fail). JSON holds the rows
    offset .. offset + limit of `total`; CSV and LaTeX hold every row. Unofficial rows and the paper's printed
    rows come in lists of their own."""
    return _board(svc, scenario, None, format, extra, hardware, offset, limit, track, unofficial, published)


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
    track: Track = None,
    unofficial: Unofficial = False,
) -> Response:
    """The current runs of one track with a result on this sequence, ranked on it alone (those it failed or
    diverged on last)."""
    return _board(svc, scenario, sequence, format, extra, hardware, offset, limit, track, unofficial, False)
