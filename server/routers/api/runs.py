"""Runs: list, read, results; validate and submit engine configs; cancel; rerun; publish.

Reads hide other users' private runs (a 404, as for a run that does not exist: server.runs.visible_to)."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from server import lifecycle, models, quotas, runs
from server.configs import config_digest
from server.deps import (
    IdempotencyKey,
    Limit,
    Offset,
    RunId,
    ServicesDep,
    SessionDep,
    SubmitDep,
    ViewerDep,
    WriteSessionDep,
)
from server.lifecycle import RunStatus
from server.redact import path_names, relative
from server.schemas import ArtifactOut, PublishIn, RunCreate, RunList, RunOut, SequenceResultOut, ValidateOut
from server.services import Services

router = APIRouter(tags=["runs"])


@router.get("/runs")
def list_runs(
    session: SessionDep,
    svc: ServicesDep,
    viewer: ViewerDep,
    scenario: str | None = None,
    status: RunStatus | None = None,
    limit: Limit = 50,
    offset: Offset = 0,
) -> RunList:
    """Runs, newest first; filter by scenario slug and status. Private runs only for their owner and admins."""
    q = select(models.Run).join(models.Submission).join(models.Scenario).where(runs.visible_to(viewer))
    if scenario is not None:
        q = q.where(models.Scenario.slug == scenario)
    if status is not None:
        q = q.where(models.Run.status == status)
    total = session.scalar(select(func.count()).select_from(q.subquery())) or 0
    page = session.scalars(q.order_by(models.Run.id.desc()).limit(limit).offset(offset)).all()
    names = path_names(svc.settings, session)
    return RunList(total=total, items=[runs.run_out(r, names, viewer) for r in page])


@router.get("/runs/{run_id}")
def get_run(run_id: RunId, svc: ServicesDep, session: SessionDep, viewer: ViewerDep) -> RunOut:
    run = runs.visible_run(session, run_id, viewer)
    waiting = runs.waiting_for(session, svc.settings, svc.manifest, run)
    return runs.run_out(run, path_names(svc.settings, session), viewer, waiting)


def artifact_out(run_id: int, a: models.Artifact) -> ArtifactOut:
    return ArtifactOut(
        sequence=a.sequence.slug,
        kind=a.kind,
        bytes=a.bytes,
        sha256=a.sha256,
        url=f"/api/v1/runs/{run_id}/artifacts/{a.sequence.slug}/{a.kind}",
    )


@router.get("/runs/{run_id}/results")
def get_results(run_id: RunId, svc: ServicesDep, session: SessionDep, viewer: ViewerDep) -> list[SequenceResultOut]:
    """Per-sequence results of a run (with error messages of failed or diverged sequences) and artifact links."""
    run = runs.visible_run(session, run_id, viewer)
    names = path_names(svc.settings, session)  # errors name files where they lie: made relative
    order = {slug: i for i, slug in enumerate(run.submission.sequence_slugs)}
    out = []
    for r in sorted(run.results, key=lambda r: order.get(r.sequence.slug, len(order))):
        arts = [artifact_out(run_id, a) for a in run.artifacts if a.sequence_id == r.sequence_id]
        out.append(
            SequenceResultOut(
                sequence=r.sequence.slug,
                status=r.status,
                error=relative(r.error, names),
                metrics=r.metrics,
                artifacts=arts,
            )
        )
    return out


@router.post("/runs/validate")
def validate_run(body: RunCreate, svc: ServicesDep, session: SessionDep) -> ValidateOut:
    """Everything a submission checks, without submitting (no token needed): the resolved config, or a 404/422."""
    spec = runs.scenario_spec(svc.manifest, body.scenario)
    sequences = runs.select_sequences(session, svc.settings, spec, body.sequences)
    experiment = runs.resolve_checked(svc.settings, spec, sequences, body, session)
    config = experiment.model_dump(mode="json")
    track = runs.choose_track(spec, body.preset, body.track)
    return ValidateOut(
        scenario=spec.slug,
        sequences=sequences,
        config=config,
        config_sha256=config_digest(config),
        track=track,
        protocol_changes=runs.track_changes_of(spec, track, experiment),
    )


@router.post(
    "/runs", status_code=202, response_model=RunOut, responses={200: {"description": "replay of an Idempotency-Key"}}
)
def submit_run(
    body: RunCreate, token: SubmitDep, s: WriteSessionDep, svc: ServicesDep, idempotency_key: IdempotencyKey = None
) -> JSONResponse:
    """Submit an engine config (preset or complete config, plus overrides) on a scenario or some of its sequences;
    429 past the user's run quotas (server/quotas.py)."""
    try:
        run, created = runs.create_engine_run(s, svc.settings, svc.manifest, token, body, idempotency_key)
        run_id = run.id
        s.commit()
    except IntegrityError:  # a concurrent request with the same Idempotency-Key won the insert
        s.rollback()
        run, created = runs.create_engine_run(s, svc.settings, svc.manifest, token, body, idempotency_key)
        run_id = run.id
    if not created:
        return run_response(s, svc, run_id, 200, token)
    svc.try_enqueue(run_id, session=s, created=run)
    # the new run as this session wrote it (enqueueing noted its tasks' send time, which the view does not show)
    return run_response(s, svc, run_id, 202, token, run)


def run_response(
    s: Session, svc: Services, run_id: int, status: int, viewer: models.ApiToken, created: models.Run | None = None
) -> JSONResponse:
    """A run's view for `viewer` (read in the caller's session, or the run it just `created`) with the given status
    code and its URL as Location."""
    if created is None:
        s.expire_all()  # the acts update rows by statement: read what was committed, not what the session holds
    run = created or runs.get_run(s, run_id, runs.RUN_VIEW)
    waiting = runs.waiting_for(s, svc.settings, svc.manifest, run)
    names = [] if created is not None else path_names(svc.settings, s)  # a new run holds no error to redact
    out = runs.run_out(run, names, viewer, waiting)
    return JSONResponse(out.model_dump(mode="json"), status_code=status, headers={"Location": out.url})


@router.post("/runs/{run_id}/cancel", status_code=202, response_model=RunOut)
def cancel_run(run_id: RunId, token: SubmitDep, s: WriteSessionDep, svc: ServicesDep) -> JSONResponse:
    """Cancel a queued run now, or a running one between frames; 409 if it already finished, 403 for a run of
    another user (an admin token may cancel any run; the act is recorded on the run)."""
    runs.visible_run(s, run_id, token)
    lifecycle.act(s, run_id, token, lifecycle.Action.CANCEL)
    s.commit()
    return run_response(s, svc, run_id, 202, token)


@router.post("/runs/{run_id}/rerun", status_code=202, response_model=RunOut)
def rerun_run(run_id: RunId, token: SubmitDep, s: WriteSessionDep, svc: ServicesDep) -> JSONResponse:
    """A new run of the same submission (the old one is kept and leaves the leaderboard); 403 for a run of
    another user (an admin token may rerun any run); 429 past the owner's run quotas when the owner asks."""
    run = runs.visible_run(s, run_id, token)
    if lifecycle.owns(run, token):  # an admin's rerun of another user's run is recorded, not counted
        quotas.check_new_run(s, svc.settings, token.user)
    new_id = lifecycle.act(s, run_id, token, lifecycle.Action.RERUN).id
    s.commit()
    svc.try_enqueue(new_id, session=s)
    return run_response(s, svc, new_id, 202, token)


@router.post("/runs/{run_id}/publish", response_model=RunOut)
def publish_run(
    run_id: RunId, token: SubmitDep, s: WriteSessionDep, svc: ServicesDep, body: PublishIn | None = None
) -> JSONResponse:
    """Make a private (or anonymous) run's submission more public: `public` (default) or `anonymous`; its
    finished runs then enter the boards. 409 when it is that public already; 403 for another user's run."""
    runs.visible_run(s, run_id, token)
    lifecycle.act(s, run_id, token, lifecycle.Action.PUBLISH, (body or PublishIn()).visibility)
    s.commit()
    return run_response(s, svc, run_id, 200, token)
