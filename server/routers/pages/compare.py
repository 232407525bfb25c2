"""Two or more runs of one scenario side by side, metric by metric, against the first one."""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping, Sequence
from typing import Annotated, Any

from fastapi import APIRouter, Query, Request
from fastapi.responses import HTMLResponse

from engine.results import SequenceStatus
from server.db import session_scope
from server.deps import ServicesDep, ViewerDep
from server.errors import BadRequest
from engine.metrics.catalog import TIMING_KEYS
from server.boards.build import MIXED, UNRECORDED, hardware_label_of, hardware_of, labels_of, protocol_of
from server.boards.view import board_means, column_out
from server.routers.pages.common import identity, render
from server.routers.pages.runs import VIEWER_MESHES, load_run
from server.runs import run_out

router = APIRouter(include_in_schema=False)


def _flatten(config: Mapping[str, Any] | None, prefix: str = "") -> Iterator[tuple[str, Any]]:
    for key, value in (config or {}).items():
        if isinstance(value, Mapping):
            yield from _flatten(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", value


def config_differences(configs: Sequence[Mapping[str, Any] | None]) -> list[tuple[str, list[str]]]:
    """The dotted config keys whose values are not the same in every config, with each config's value."""
    flat = [dict(_flatten(c)) for c in configs]
    keys = sorted(set().union(*flat))
    rows = []
    for key in keys:
        values = [json.dumps(f[key]) if key in f else "–" for f in flat]
        if len(set(values)) > 1:
            rows.append((key, values))
    return rows


def compare_cells(
    values: Sequence[float | None],
    failed: Sequence[bool],
    direction: str,
    precision: int,
    comparable: Sequence[bool] | None = None,
) -> list[dict]:
    """Each run's value against the first run's, at display precision: better / worse / equal, and the delta.
    A run not `comparable` with the first (a timing measured on other hardware) shows its value, unjudged."""
    reference = values[0]
    cells = []
    for i, (value, fail) in enumerate(zip(values, failed)):
        cell: dict[str, Any] = {"value": value, "failed": fail, "verdict": "", "delta": None, "unjudged": False}
        if i > 0 and value is not None and reference is not None:
            if comparable is not None and not comparable[i]:
                cell["unjudged"] = True
            else:
                delta = round(value - reference, precision)
                cell["delta"] = delta
                better = delta < 0 if direction == "lower" else delta > 0
                cell["verdict"] = "" if delta == 0 else "better" if better else "worse"
        cells.append(cell)
    return cells


def same_hardware(hardware: Sequence[str | None]) -> list[bool]:
    """Per run, whether its timings compare with the first run's: both measured on one known kind of hardware
    (server.boards.build.hardware_of: a label, or "mixed" where a run's sequences disagree)."""
    first = hardware[0]
    return [h is not None and h == first and h not in (MIXED, UNRECORDED) for h in hardware]


@router.get("/compare", response_class=HTMLResponse)
def compare(
    request: Request,
    svc: ServicesDep,
    viewer: ViewerDep,
    run: Annotated[list[int], Query()] = [],  # noqa: B006 (FastAPI copies it)
) -> HTMLResponse:
    """Two or more runs of one scenario side by side, metric by metric, against the first one."""
    if len(set(run)) < 2:
        raise BadRequest(
            "Compare needs at least two different runs: tick them on a scenario board, or open /compare?run=1&run=2.",
            title="Pick two runs",
        )
    with session_scope(svc.factory) as session:
        loaded = [load_run(session, run_id, viewer) for run_id in dict.fromkeys(run)]
        scenarios = {r.submission.scenario.slug for r in loaded}
        if len(scenarios) > 1:
            raise BadRequest(
                f"These runs belong to different scenarios ({', '.join(sorted(scenarios))}); compare "
                "runs of one scenario.",
                title="Different scenarios",
            )
        outs = [run_out(r) for r in loaded]
        per_run = [{res.sequence.slug: res for res in r.results} for r in loaded]
        configs = [r.submission.config for r in loaded]
        # what the side-by-side viewers show: per run, sequence -> {kind: the viewer's URL}
        meshes: list[dict[str, dict[str, str]]] = []
        for r in loaded:
            shown: dict[str, dict[str, str]] = {}
            for a in r.artifacts:
                if a.kind in VIEWER_MESHES:
                    shown.setdefault(a.sequence.slug, {})[a.kind] = (
                        f"/runs/{r.id}/sequences/{a.sequence.slug}/{a.kind}.ply"
                    )
            meshes.append(shown)
        views = [
            {
                "id": o.id,
                "method_name": o.method_name,
                "status": o.status,
                "identity": identity(labels_of(c)),
                # where its numbers came from (server.boards.build: "mixed" when its sequences disagree)
                "protocol": protocol_of([res.metrics.protocol for res in r.results]) if r.results else None,
                "hardware": hardware_of([hardware_label_of(res.metrics.provenance) for res in r.results])
                if r.results
                else None,
            }
            for o, c, r in zip(outs, configs, loaded)
        ]
    spec = svc.manifest.get(outs[0].scenario)
    if spec is None:
        raise BadRequest(f"scenario {outs[0].scenario!r} is no longer in the manifest", title="Unknown scenario")
    columns = [column_out(c) for c in spec.columns]
    keys = [c.key for c in columns]
    slugs = [q.slug for q in spec.sequences]
    metric_rows = []
    comparable = same_hardware([r["hardware"] if isinstance(r["hardware"], str) else None for r in views])
    for sequence in [None, *slugs]:
        # the board's number (server.boards.view.board_means): none unless every sequence succeeded
        if sequence is None:
            summaries = [
                {slug: res.metrics.model_dump() for slug, res in r.items() if res.status == SequenceStatus.SUCCEEDED}
                for r in per_run
            ]
            values = [board_means(found, slugs, keys) or {} for found in summaries]
            failed = [False] * len(loaded)
        elif any(sequence in r for r in per_run):
            values = [r[sequence].metrics.model_dump() if sequence in r else {} for r in per_run]
            failed = [sequence in r and r[sequence].status == SequenceStatus.FAILED for r in per_run]
        else:
            continue
        for n, column in enumerate(columns):
            metric_rows.append(
                {
                    "key": column.key,
                    "label": column.label,
                    "unit": column.unit,
                    "direction": column.direction,
                    "precision": column.precision,
                    "sequence": sequence,
                    "first_of_sequence": n == 0,
                    "cells": compare_cells(
                        [v.get(column.key) for v in values],
                        failed,
                        column.direction,
                        column.precision,
                        comparable if column.key in TIMING_KEYS else None,
                    ),
                }
            )
    viewer_sequences = [slug for slug in slugs if any(slug in m for m in meshes)]
    # the sequences any run stored a result for: their trajectories and error curves overlay (compare-page.js)
    plotted_sequences = [slug for slug in slugs if any(slug in r for r in per_run)]
    viewers = [{"id": v["id"], "label": f"#{v['id']} {v['method_name']}", "meshes": m} for v, m in zip(views, meshes)]
    return render(
        request,
        "compare.html",
        viewer_sequences=viewer_sequences,
        plotted_sequences=plotted_sequences,
        viewers=viewers,
        scenario=spec,
        runs=views,
        metric_rows=metric_rows,
        hardware_differs=len({v["hardware"] for v in views if v["hardware"]}) > 1,
        config_rows=config_differences(configs),
    )
