"""REST API under /api/v1. Reads are public; writes need `Authorization: Bearer <token>`."""
from __future__ import annotations

import re
import uuid
from typing import Annotated, Literal

from fastapi import APIRouter, Depends, Header, HTTPException, Query, Request
from fastapi.responses import FileResponse, JSONResponse, Response
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError

from engine.data.sequence import DatasetError
from server import datasets, leaderboard, models, runs
from server.app import Services
from server.configs import ConfigInvalid, config_digest, resolve_config
from server.db import session_scope
from server.schemas import (ArtifactOut, DatasetOut, DatasetRegister, LeaderboardOut, RunCreate, RunList, RunOut,
                            ScenarioOut, SequenceOut, SequenceResultOut, ValidateOut)
from server.security import verify_token
from server.storage import ARTIFACT_KINDS, SLUG_RE, TooLarge

router = APIRouter(prefix="/api/v1")
BoardFormat = Literal["json", "csv", "latex"]


def services(request: Request) -> Services:
    return request.app.state.services


ServicesDep = Annotated[Services, Depends(services)]


def require_token(svc: ServicesDep, authorization: Annotated[str | None, Header()] = None) -> models.ApiToken:
    """The caller's live token, else 401."""
    scheme, _, token = (authorization or "").partition(" ")
    if scheme.lower() != "bearer" or not token:
        raise HTTPException(401, "this endpoint needs `Authorization: Bearer <token>`; create one with "
                                 "`nerfslam tokens create --name NAME`", headers={"WWW-Authenticate": "Bearer"})
    with session_scope(svc.factory) as s:
        row = verify_token(s, svc.secret_key, token.strip())
    if row is None:
        raise HTTPException(401, "unknown or revoked token", headers={"WWW-Authenticate": "Bearer"})
    return row


def require_admin(token: Annotated[models.ApiToken, Depends(require_token)]) -> models.ApiToken:
    if not token.is_admin:
        raise HTTPException(403, "this endpoint needs an admin token (`nerfslam tokens create --admin`)")
    return token


TokenDep = Annotated[models.ApiToken, Depends(require_token)]
AdminDep = Annotated[models.ApiToken, Depends(require_admin)]
IdempotencyKey = Annotated[str | None, Header(alias="Idempotency-Key", max_length=200)]


# -------------------------------------------------------------------------------------------------- public


@router.get("/health")
def health(svc: ServicesDep) -> dict:
    with session_scope(svc.factory) as s:
        s.execute(select(1))
    return {"status": "ok"}


def _scenario_out(svc: Services, s, spec) -> ScenarioOut:
    return ScenarioOut(
        slug=spec.slug, title=spec.title, dataset=spec.dataset, synthetic=spec.synthetic is not None,
        columns=[leaderboard.column_out(c) for c in spec.columns],
        sequences=[SequenceOut(slug=q.slug, path=q.path,
                               available=datasets.sequence_dir(s, svc.settings, spec, q.slug) is not None)
                   for q in spec.sequences],
    )


@router.get("/scenarios")
def list_scenarios(svc: ServicesDep) -> list[ScenarioOut]:
    with session_scope(svc.factory) as s:
        return [_scenario_out(svc, s, spec) for spec in svc.manifest.scenarios]


@router.get("/scenarios/{slug}")
def get_scenario(slug: str, svc: ServicesDep) -> ScenarioOut:
    spec = runs.scenario_spec(svc.manifest, slug)
    with session_scope(svc.factory) as s:
        return _scenario_out(svc, s, spec)


@router.get("/datasets")
def list_datasets(svc: ServicesDep) -> list[DatasetOut]:
    with session_scope(svc.factory) as s:
        return [DatasetOut.model_validate(d, from_attributes=True)
                for d in s.scalars(select(models.Dataset).order_by(models.Dataset.name))]


@router.get("/runs")
def list_runs(svc: ServicesDep, scenario: str | None = None, status: str | None = None,
              limit: Annotated[int, Query(ge=1, le=500)] = 50, offset: Annotated[int, Query(ge=0)] = 0) -> RunList:
    """Runs, newest first; filter by scenario slug and status."""
    with session_scope(svc.factory) as s:
        q = select(models.Run).join(models.Submission).join(models.Scenario)
        if scenario is not None:
            q = q.where(models.Scenario.slug == scenario)
        if status is not None:
            q = q.where(models.Run.status == status)
        total = s.scalar(select(func.count()).select_from(q.subquery()))
        page = s.scalars(q.order_by(models.Run.id.desc()).limit(limit).offset(offset)).all()
        return RunList(total=total, items=[runs.run_out(r) for r in page])


@router.get("/runs/{run_id}")
def get_run(run_id: int, svc: ServicesDep) -> RunOut:
    with session_scope(svc.factory) as s:
        return runs.run_out(runs.get_run(s, run_id))


def _artifact_out(run_id: int, a: models.Artifact) -> ArtifactOut:
    return ArtifactOut(sequence=a.sequence.slug, kind=a.kind, bytes=a.bytes, sha256=a.sha256,
                       url=f"/api/v1/runs/{run_id}/artifacts/{a.sequence.slug}/{a.kind}")


@router.get("/runs/{run_id}/results")
def get_results(run_id: int, svc: ServicesDep) -> list[SequenceResultOut]:
    """Per-sequence results of a run (with error messages of failed or diverged sequences) and artifact links."""
    with session_scope(svc.factory) as s:
        run = runs.get_run(s, run_id)
        order = {slug: i for i, slug in enumerate(run.submission.sequence_slugs)}
        out = []
        for r in sorted(run.results, key=lambda r: order.get(r.sequence.slug, len(order))):
            arts = [_artifact_out(run_id, a) for a in run.artifacts if a.sequence_id == r.sequence_id]
            out.append(SequenceResultOut(sequence=r.sequence.slug, status=r.status, error=r.error, metrics=r.metrics,
                                         artifacts=arts))
        return out


@router.get("/runs/{run_id}/artifacts/{sequence}/{kind}", response_class=FileResponse,
            responses={404: {"description": "no such run, sequence or artifact kind"}})
def download_artifact(run_id: int, sequence: str, kind: str, svc: ServicesDep) -> FileResponse:
    """A stored file, addressed by (run, sequence, kind); kinds: mesh, trajectory_tum, metrics, log, ..."""
    if not SLUG_RE.match(sequence) or kind not in ARTIFACT_KINDS:
        raise HTTPException(404, f"no artifact {sequence!r}/{kind!r}; kinds: {', '.join(ARTIFACT_KINDS)}")
    with session_scope(svc.factory) as s:
        art = s.scalar(select(models.Artifact).join(models.Sequence)
                       .where(models.Artifact.run_id == run_id, models.Sequence.slug == sequence,
                              models.Artifact.kind == kind))
        if art is None:
            raise HTTPException(404, f"run {run_id} has no {kind} artifact for sequence {sequence!r}")
        path, content_type = svc.store.path(art.relpath), art.content_type
    if not path.is_file():
        raise HTTPException(404, f"the {kind} file of run {run_id} / {sequence} is missing from the artifact store")
    filename = f"run{run_id}-{sequence}-{ARTIFACT_KINDS[kind][0]}"
    return FileResponse(path, media_type=content_type, filename=filename,
                        headers={"X-Content-Type-Options": "nosniff"})


def _board_response(svc: Services, scenario: str, sequence: str | None, fmt: BoardFormat) -> Response:
    spec = runs.scenario_spec(svc.manifest, scenario)
    if sequence is not None and spec.sequence(sequence) is None:
        raise runs.NotFound(f"scenario {scenario!r} has no sequence {sequence!r}")
    key = (scenario, sequence, fmt)
    with session_scope(svc.factory) as s:
        version = leaderboard.board_version(s, scenario)
        cached = svc.board_cache.get(key)
        if cached is None or cached[0] != version:
            board = leaderboard.build_board(s, spec, sequence)
            body = {"json": lambda: board.model_dump_json(), "csv": lambda: leaderboard.to_csv(board),
                    "latex": lambda: leaderboard.to_latex(board)}[fmt]()
            cached = svc.board_cache[key] = (version, body)
    media = {"json": "application/json", "csv": "text/csv; charset=utf-8", "latex": "text/x-tex; charset=utf-8"}[fmt]
    return Response(cached[1], media_type=media)


@router.get("/leaderboards/{scenario}", response_model=LeaderboardOut)
def scenario_leaderboard(scenario: str, svc: ServicesDep, format: BoardFormat = "json") -> Response:
    """Runs that finished every sequence of the scenario, metric means, ranks and the paper's marks."""
    return _board_response(svc, scenario, None, format)


@router.get("/leaderboards/{scenario}/sequences/{sequence}", response_model=LeaderboardOut)
def sequence_leaderboard(scenario: str, sequence: str, svc: ServicesDep, format: BoardFormat = "json") -> Response:
    """Runs that finished this sequence, ranked on it alone."""
    return _board_response(svc, scenario, sequence, format)


# -------------------------------------------------------------------------------------------------- writes


@router.post("/runs/validate")
def validate_run(body: RunCreate, svc: ServicesDep) -> ValidateOut:
    """Everything a submission checks, without submitting (no token needed): the resolved config, or a 404/422."""
    spec = runs.scenario_spec(svc.manifest, body.scenario)
    with session_scope(svc.factory) as s:
        sequences = runs.select_sequences(s, svc.settings, spec, body.sequences)
    config = resolve_config(body.preset, body.config, body.overrides)
    return ValidateOut(scenario=spec.slug, sequences=sequences, config=config, config_sha256=config_digest(config))


@router.post("/runs", status_code=202, responses={200: {"description": "replay of an Idempotency-Key"}})
def submit_run(body: RunCreate, svc: ServicesDep, token: TokenDep, idempotency_key: IdempotencyKey = None) -> RunOut:
    """Submit an engine config (preset or complete config, plus overrides) on a scenario or some of its sequences."""
    try:
        with session_scope(svc.factory) as s:
            run, created = runs.create_engine_run(s, svc.settings, svc.manifest, token, body, idempotency_key)
            run_id = run.id
    except IntegrityError:  # a concurrent request with the same Idempotency-Key won the insert
        with session_scope(svc.factory) as s:
            run, created = runs.create_engine_run(s, svc.settings, svc.manifest, token, body, idempotency_key)
            run_id = run.id
    if created:
        svc.try_enqueue(run_id)
    return _run_response(svc, run_id, 202 if created else 200)


def _run_response(svc: Services, run_id: int, status: int) -> JSONResponse:
    with session_scope(svc.factory) as s:
        out = runs.run_out(runs.get_run(s, run_id))
    return JSONResponse(out.model_dump(mode="json"), status_code=status, headers={"Location": out.url})


@router.post("/runs/{run_id}/cancel", status_code=202)
def cancel_run(run_id: int, svc: ServicesDep, token: TokenDep) -> RunOut:
    """Cancel a queued run now, or a running one between frames; 409 if it already finished."""
    with session_scope(svc.factory) as s:
        runs.cancel(s, runs.get_run(s, run_id))
    return _run_response(svc, run_id, 202)


@router.post("/runs/{run_id}/rerun", status_code=202)
def rerun_run(run_id: int, svc: ServicesDep, token: TokenDep) -> RunOut:
    """A new run of the same submission (the old one is kept and leaves the leaderboard)."""
    with session_scope(svc.factory) as s:
        new_id = runs.rerun(s, runs.get_run(s, run_id)).id
    svc.try_enqueue(new_id)
    return _run_response(svc, new_id, 202)


UPLOAD_FIELD = re.compile(r"^(mesh|trajectory):([a-z0-9][a-z0-9_-]{0,63})$")


@router.post("/external-runs", status_code=202, openapi_extra={"requestBody": {"content": {"multipart/form-data": {
    "schema": {"type": "object", "required": ["method_name", "scenario"], "properties": {
        "method_name": {"type": "string"}, "description": {"type": "string"}, "scenario": {"type": "string"},
        "sequences": {"type": "string", "description": "comma-separated subset; default all"},
        "mesh:<sequence>": {"type": "string", "format": "binary"},
        "trajectory:<sequence>": {"type": "string", "format": "binary", "description": "TUM format"}}}}}}})
async def submit_external(request: Request, svc: ServicesDep, token: TokenDep,
                          idempotency_key: IdempotencyKey = None) -> RunOut:
    """Results of another SLAM system: a mesh (PLY) and a trajectory (TUM) per sequence, scored like engine runs."""
    form = await request.form(max_files=256, max_fields=64)
    fields = {k: v for k, v in form.items() if isinstance(v, str)}
    files = {k: v for k, v in form.items() if not isinstance(v, str)}
    problems = [{"loc": ["body", name], "field": name, "msg": "required", "type": "missing"}
                for name in ("method_name", "scenario") if not fields.get(name, "").strip()]
    problems += [{"loc": ["body", name], "field": name, "msg": "expected mesh:<sequence> or trajectory:<sequence>",
                  "type": "value_error"} for name in files if not UPLOAD_FIELD.match(name)]
    if problems:
        raise ConfigInvalid(problems)
    spec = runs.scenario_spec(svc.manifest, fields["scenario"])
    wanted = [x.strip() for x in fields["sequences"].split(",")] if fields.get("sequences", "").strip() else None
    with session_scope(svc.factory) as s:
        sequences = runs.select_sequences(s, svc.settings, spec, wanted)
    missing = [f"{kind}:{slug}" for slug in sequences for kind in ("mesh", "trajectory") if f"{kind}:{slug}" not in files]
    extra = [name for name in files if UPLOAD_FIELD.match(name).group(2) not in sequences]
    if missing or extra:
        raise ConfigInvalid(
            [{"loc": ["body", n], "field": n, "msg": "a file is needed for each selected sequence", "type": "missing"}
             for n in missing]
            + [{"loc": ["body", n], "field": n, "msg": "not a selected sequence", "type": "value_error"} for n in extra])
    batch = f"uploads/{uuid.uuid4().hex}"
    max_bytes = int(svc.settings.max_upload_mb * 1024 * 1024)
    stored = {}
    try:
        for name, upload in files.items():
            kind, slug = UPLOAD_FIELD.match(name).groups()
            relpath = f"{batch}/{slug}/{'mesh.ply' if kind == 'mesh' else 'trajectory.txt'}"
            stored[(kind, slug)] = await svc.store.save_stream(_chunks(upload), relpath, max_bytes)
        payload = {**fields, "files": {f"{k}:{q}": f.sha256 for (k, q), f in sorted(stored.items())}}
        with session_scope(svc.factory) as s:
            replay = runs.replayed_run(s, token, idempotency_key, payload)
            if replay is not None:
                svc.store.remove(batch)
                return _run_response(svc, replay.id, 200)
            submission = runs.create_external_run(s, spec, token, fields["method_name"].strip(),
                                                  fields.get("description", ""), sequences, idempotency_key, payload)
            seq_ids = {q.slug: q.id for q in submission.scenario.sequences}
            for (kind, slug), f in stored.items():
                submission.files.append(models.SubmissionFile(sequence_id=seq_ids[slug], kind=kind, relpath=f.relpath,
                                                              bytes=f.bytes, sha256=f.sha256))
            run_id = submission.runs[0].id
    except TooLarge as exc:
        svc.store.remove(batch)
        raise HTTPException(413, str(exc)) from None
    except BaseException:
        svc.store.remove(batch)
        raise
    svc.try_enqueue(run_id)
    return _run_response(svc, run_id, 202)


async def _chunks(upload):
    while chunk := await upload.read(1 << 20):
        yield chunk


@router.post("/datasets", status_code=201)
def register_dataset(body: DatasetRegister, svc: ServicesDep, token: AdminDep) -> DatasetOut:
    """Register (or re-point) a dataset root by its path on the server; verified before it is stored."""
    with session_scope(svc.factory) as s:
        try:
            row = datasets.register(s, svc.manifest, body.name, body.root)
        except DatasetError as exc:
            raise ConfigInvalid([{"loc": ["body", "root"], "field": "root", "msg": str(exc), "type": "dataset"}]) from None
        return DatasetOut.model_validate(row, from_attributes=True)


async def _not_found(request: Request, exc: runs.NotFound) -> JSONResponse:
    return JSONResponse({"detail": str(exc)}, status_code=404)


async def _conflict(request: Request, exc: runs.Conflict) -> JSONResponse:
    return JSONResponse({"detail": str(exc)}, status_code=409)


async def _invalid(request: Request, exc: ConfigInvalid) -> JSONResponse:
    return JSONResponse({"detail": exc.details}, status_code=422)


ERROR_HANDLERS = {runs.NotFound: _not_found, runs.Conflict: _conflict, ConfigInvalid: _invalid}
