"""The runs list and a run's page: config, timeline with live progress, per-sequence results and errors,
plots from the stored artifacts, the mesh viewer, downloads."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from fastapi import APIRouter, Request
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, Response
from sqlalchemy import select
from sqlalchemy.orm import Session, selectinload

from engine.provenance import Provenance
from engine.results import SequenceStatus
from server import models
from server.db import session_scope
from server.deps import PageNumber, RunId, ServicesDep, ViewerDep
from server.errors import BadRequest, NotFound
from engine.labels import Labels
from server.boards import published as paper
from server.boards.build import labels_of
from server.boards.view import EXTRA_SETS, board_means, column_out, extra_column
from server.lifecycle import TERMINAL, RunStatus
from server.mesh_preview import mesh_for_display
from server.redact import path_names, relative
from server.routers.pages.common import (
    ACTIVE_FILTER,
    Page,
    count,
    identity,
    page_url,
    render,
    run_details,
    run_rows,
    runs_query,
    unknown_scenario,
)
from server.runs import can_see, run_out, visible_run, waiting_for
from server.scenarios import ScenarioSpec
from server.schemas import MetricOut
from server.services import Services

RUNS_PAGE_SIZE = 50
# why a trajectory is drawn without ground truth
NO_GROUND_TRUTH = "trajectory: drawn as estimated; this sequence has no ground-truth poses"
NOT_ALIGNED = (
    "trajectory: drawn as estimated, without ground truth; this run was stored before aligned "
    "trajectories were recorded (rerun it to see them)"
)

# the artifacts the run page's viewer shows (engine.artifacts ARTIFACTS): the reconstruction, and the two
# distance maps of its evaluation (engine.mesh.distance_map) for the error and completion heat maps
VIEWER_MESHES = ("mesh", "accuracy_map", "completion_map")

router = APIRouter(include_in_schema=False)


@router.get("/runs", response_class=HTMLResponse)
def runs_list(
    request: Request, svc: ServicesDep, viewer: ViewerDep, scenario: str = "", status: str = "", page: PageNumber = 1
) -> HTMLResponse:
    """Every run, newest first, paged on the server; filters by scenario and status."""
    statuses = [ACTIVE_FILTER, *RunStatus]
    if status and status not in statuses:
        raise BadRequest(
            f"status={status!r} is not a run status; use one of: {', '.join(statuses)} (or leave it empty for all)",
            title="Unknown status",
        )
    if scenario and svc.manifest.get(scenario) is None:
        raise unknown_scenario(svc, scenario)
    with session_scope(svc.factory) as session:
        query = runs_query(scenario or None, status or None, viewer)
        current = Page(page, RUNS_PAGE_SIZE, count(session, query), lambda n: page_url(request, page=n))
        rows = run_details(
            session, run_rows(session, query.order_by(models.Run.id.desc()).offset(current.offset).limit(current.size))
        )
    return render(
        request,
        "runs.html",
        runs=rows,
        page=current,
        statuses=statuses,
        scenario_slugs=[s.slug for s in svc.manifest.scenarios],
        chosen={"scenario": scenario, "status": status},
    )


# what the run page shows of each sequence's provenance (engine.provenance.Provenance), in this order
PROVENANCE_FIELDS = (
    ("hardware", "Hardware"),
    ("device", "Device"),
    ("cpu_model", "CPU"),
    ("threads", "Threads"),
    ("host", "Host"),
    ("engine_version", "Engine"),
    ("git_commit", "Commit"),
    ("python", "Python"),
    ("torch", "torch"),
    ("open3d", "Open3D"),
    ("numpy", "NumPy"),
    ("plugins", "Plugins"),  # the F / G plugins of other packages it ran with (docs/extending.md)
)


def provenance_rows(provenance: Provenance | None) -> dict[str, str] | None:
    if provenance is None:
        return None
    plugins = ", ".join(f"{key} {version}" for key, version in sorted(provenance.plugins.items())) or "none"
    values = {**provenance.model_dump(), "hardware": provenance.hardware(), "plugins": plugins}
    return {key: str(values[key]) for key, _ in PROVENANCE_FIELDS}


def load_run(session: Session, run_id: int, viewer: models.ApiToken | None) -> models.Run:
    """The run with what its page shows, or NotFound (also when it is private to another user)."""
    run = session.scalar(
        select(models.Run)
        .where(models.Run.id == run_id)
        .options(
            selectinload(models.Run.submission).selectinload(models.Submission.scenario),
            selectinload(models.Run.results).selectinload(models.SequenceResult.sequence),
            selectinload(models.Run.progress).selectinload(models.Progress.sequence),
            selectinload(models.Run.tasks).selectinload(models.SequenceTask.sequence),
            selectinload(models.Run.artifacts).selectinload(models.Artifact.sequence),
        )
    )
    if run is None or not can_see(run, viewer):
        raise NotFound(f"There is no run {run_id}. The runs are listed at /runs.", title="Unknown run")
    return run


@router.get("/runs/{run_id}", response_class=HTMLResponse)
def run_page(request: Request, svc: ServicesDep, viewer: ViewerDep, run_id: RunId) -> HTMLResponse:
    """Config, timeline with live progress, per-sequence metrics and errors, plots, mesh viewer, downloads."""
    with session_scope(svc.factory) as session:
        run = load_run(session, run_id, viewer)
        out = run_out(run, viewer=viewer, waiting=waiting_for(session, svc.settings, svc.manifest, run))
        config = run.submission.config
        results = {r.sequence.slug: r for r in run.results}
        artifacts = {(a.sequence.slug, a.kind): a for a in run.artifacts}
        paths = path_names(svc.settings, session)
        sequences = []
        for seq in out.sequences:
            result = results.get(seq.sequence)
            # a log holds tracebacks: visitors get the error, the submitter and admins the log (API, token)
            has_log = seq.error is not None and (seq.sequence, "log") in artifacts
            sequences.append(
                {
                    "slug": seq.sequence,
                    "status": seq.status,
                    "error": relative(seq.error, paths),
                    "failed": seq.status == SequenceStatus.FAILED,
                    "metric_values": result.metrics.model_dump() if result else {},
                    "protocol": result.metrics.protocol if result else None,
                    "provenance": provenance_rows(result.metrics.provenance) if result else None,
                    "log_url": f"/api/v1/runs/{run_id}/artifacts/{seq.sequence}/log" if has_log else None,
                }
            )
    spec = svc.manifest.get(out.scenario)
    columns = [column_out(c) for c in spec.columns] if spec else []
    # the trajectory's extra metrics (RPE, ATE rotation) beside the board's columns
    columns += [column_out(extra_column(k)) for k in EXTRA_SETS["trajectory"] if k not in {c.key for c in columns}]
    detail = []
    for seq in out.sequences:
        kinds = sorted(kind for (slug, kind) in artifacts if slug == seq.sequence)
        if not kinds:
            continue
        detail.append(
            {
                "slug": seq.sequence,
                "plots_url": f"/runs/{run_id}/sequences/{seq.sequence}/plots.json",
                "meshes": {k: f"/runs/{run_id}/sequences/{seq.sequence}/{k}.ply" for k in VIEWER_MESHES if k in kinds},
                "downloads": [
                    {
                        "kind": k,
                        "url": f"/api/v1/runs/{run_id}/artifacts/{seq.sequence}/{k}",
                        "bytes": artifacts[(seq.sequence, k)].bytes,
                    }
                    for k in kinds
                ],
            }
        )
    labels = labels_of(config)
    terminal = out.status in TERMINAL
    timeline = [
        (RunStatus.QUEUED.value, out.queued_at),
        ("started", out.started_at),
        (out.status.value if terminal else "finished", out.finished_at),
    ]
    return render(
        request,
        "run.html",
        run=out,
        terminal=terminal,
        identity=identity(labels),
        vs_paper=_vs_paper(spec, out.track, labels, sequences, columns) if spec and out.official else None,
        columns=columns,
        protocol=spec.protocol if spec else None,
        sequences=sequences,
        provenance_fields=PROVENANCE_FIELDS,
        with_provenance=[seq for seq in sequences if seq["provenance"]],
        failure_reason=relative(out.failure_reason, paths),
        detail_sequences=detail,
        timeline=timeline,
        config_json=json.dumps(config, indent=2) if config else None,
    )


@router.get("/runs/{run_id}/config.json")
def run_config(request: Request, svc: ServicesDep, viewer: ViewerDep, run_id: RunId) -> Response:
    """The submission's complete engine config as a download."""
    with session_scope(svc.factory) as session:
        config = load_run(session, run_id, viewer).submission.config
    if not config:
        raise NotFound(f"run {run_id} is an external submission: it has no engine config")
    return Response(
        json.dumps(config, indent=2),
        media_type="application/json",
        headers={"Content-Disposition": f'attachment; filename="run-{run_id}-config.json"'},
    )


def _sequence_files(
    svc: Services, session: Session, run_id: int, sequence: str, viewer: models.ApiToken | None
) -> dict[str, Path]:
    """kind -> stored file of one sequence of a run (NotFound for a run private to another user)."""
    visible_run(session, run_id, viewer)
    artifacts = session.scalars(
        select(models.Artifact)
        .join(models.Sequence)
        .where(models.Artifact.run_id == run_id, models.Sequence.slug == sequence)
    )
    return {a.kind: path for a in artifacts if (path := _stored(svc, a.relpath)) is not None}


def _stored(svc: Services, relpath: str) -> Path | None:
    """The local file of a stored artifact, or None where it is gone, is not a regular file, or links out of
    the store (such a file is for no one to read: the pages then say it is missing, as the API does)."""
    try:
        return svc.store.local(relpath) if svc.store.exists(relpath) else None
    except ValueError:  # it resolves outside the store's root
        return None


@router.get("/runs/{run_id}/sequences/{sequence}/{kind}.ply")
def mesh_preview(
    request: Request, svc: ServicesDep, viewer: ViewerDep, run_id: RunId, sequence: str, kind: str
) -> Response:
    """A mesh of the sequence for the viewer (one of VIEWER_MESHES): decimated (and cached) when large."""
    if kind not in VIEWER_MESHES:
        raise NotFound(f"the viewer shows {', '.join(f'{k}.ply' for k in VIEWER_MESHES)}; there is no {kind}.ply")
    with session_scope(svc.factory) as session:
        path = _sequence_files(svc, session, run_id, sequence, viewer).get(kind)
    if path is None or not path.is_file():
        raise NotFound(f"run {run_id} has no {kind} for sequence {sequence!r}")
    return FileResponse(mesh_for_display(path), media_type="application/octet-stream")


def top_view_axes(xyz: np.ndarray) -> tuple[int, int]:
    """The two world axes of a top view: all but the one the camera moves least along (its height axis).

    Datasets disagree on which axis is up (Replica z, NeuralRGBD y); a hand-held camera stays near one height.
    """
    spread = np.nanstd(xyz, axis=0)
    up = int(np.argmin(spread))
    a, b = [axis for axis in range(3) if axis != up]
    return a, b


def _points(rows: Sequence[Sequence[float] | None]) -> np.ndarray:
    """[[x, y, z] or null, ...] -> [N, 3] with NaN rows for the nulls."""
    return np.array([[math.nan] * 3 if row is None else row for row in rows], dtype=float).reshape(-1, 3)


def _floats(values: Sequence[float | None] | np.ndarray) -> list[float | None]:
    """JSON has no NaN: non-finite values become null (a gap in the plot)."""
    return [None if v is None or not math.isfinite(float(v)) else float(v) for v in values]


def trajectory_plot(stored: dict[str, Any]) -> dict[str, Any]:
    """The run page's top view and error curve from a stored trajectory_plot.json: engine.pipeline wrote the
    estimate aligned as ATE aligns it, the ground truth, the per-frame error and the ATE RMSE, so nothing
    here is recomputed. Without ground truth (`ground_truth` null) the estimate is drawn as it is."""
    estimate = _points(stored["estimate_aligned"])
    ground_truth = None if stored.get("ground_truth") is None else _points(stored["ground_truth"])
    a, b = top_view_axes(ground_truth if ground_truth is not None and np.isfinite(ground_truth).any() else estimate)
    error = stored.get("error_cm")
    return {
        "axes": ["xyz"[a], "xyz"[b]],
        "frames": _floats(stored["frames"]),
        "gt": None if ground_truth is None else [_floats(ground_truth[:, a]), _floats(ground_truth[:, b])],
        "estimate": [_floats(estimate[:, a]), _floats(estimate[:, b])],
        "error_cm": None if error is None else _floats(error),
        "ate_rmse_cm": stored.get("ate_cm"),
        # the viewer's 3D paths, in the meshes' world frame; keyframes and camera only where the engine wrote them
        "path_3d": {
            "estimate": [_floats(row) for row in estimate],
            "gt": None if ground_truth is None else [_floats(row) for row in ground_truth],
            "keyframes": stored.get("keyframes", []),
            "camera": stored.get("camera"),
        },
    }


def estimate_plot(trajectory_path: Path) -> dict[str, Any]:
    """The top view of a TUM trajectory as estimated, for sequences without a stored aligned one."""
    from engine.metrics.trajectory import read_trajectory

    stamps, poses = read_trajectory(trajectory_path)
    xyz = poses[:, :3, 3]
    a, b = top_view_axes(xyz)
    return {
        "axes": ["xyz"[a], "xyz"[b]],
        "frames": _floats(stamps),
        "gt": None,
        "estimate": [_floats(xyz[:, a]), _floats(xyz[:, b])],
        "error_cm": None,
        "ate_rmse_cm": None,
        "path_3d": {"estimate": [_floats(row) for row in xyz], "gt": None, "keyframes": [], "camera": None},
    }


@router.get("/runs/{run_id}/sequences/{sequence}/plots.json")
def plot_data(request: Request, svc: ServicesDep, viewer: ViewerDep, run_id: RunId, sequence: str) -> JSONResponse:
    """What the run page plots for one sequence, all read from its stored artifacts: the trajectory (aligned
    by the engine, see `trajectory_plot`) and the curves. `problems` says why something is missing."""
    with session_scope(svc.factory) as session:
        files = _sequence_files(svc, session, run_id, sequence, viewer)
    body: dict[str, Any] = {"trajectory": None, "curves": None, "problems": []}
    try:
        if "trajectory_plot" in files:
            body["trajectory"] = trajectory_plot(json.loads(files["trajectory_plot"].read_text()))
            if body["trajectory"]["gt"] is None:
                body["problems"].append(NO_GROUND_TRUTH)
        elif "trajectory_tum" in files:
            body["trajectory"] = estimate_plot(files["trajectory_tum"])
            body["problems"].append(NOT_ALIGNED)
    except (OSError, ValueError, KeyError) as exc:  # an unreadable or malformed file: say why instead of plotting
        body["problems"].append(f"trajectory: {exc}")
    if "curves" in files:
        try:
            curves = json.loads(files["curves"].read_text())
            body["curves"] = {k: _floats(curves.get(k, [])) for k in ("psnr", "depth_l1_cm")}
        except (OSError, ValueError) as exc:
            body["problems"].append(f"curves.json: {exc}")
    return JSONResponse(body)


def _vs_paper(
    spec: ScenarioSpec, track: str, labels: Labels | None, sequences: list[dict], columns: list[MetricOut]
) -> dict | None:
    """The run's means over every sequence of its scenario beside the paper's printed row of the same F x G
    (server.boards.published), as its board row shows them; None where the board shows no such row or the run
    has no mean (a sequence not run, failed or diverged)."""
    match = paper.matching(paper.rows_for(spec.slug, None, track), labels)
    if match is None:
        return None
    per = {
        seq["slug"]: seq["metric_values"] if seq["status"] == SequenceStatus.SUCCEEDED else None for seq in sequences
    }
    shown = [c for c in columns if c.key in match.values and match.values[c.key] is not None]
    means = board_means(per, [q.slug for q in spec.sequences], [c.key for c in shown])
    if means is None:
        return None
    cells = []
    for column in shown:
        ours, printed = means[column.key], match.values[column.key]
        cells.append((column, ours, printed, None if ours is None or printed is None else ours - printed))
    return {"row": f"{paper.table_name(match)}, {match.row}", "cells": cells}
