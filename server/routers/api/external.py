"""External results: another SLAM system's mesh (PLY) and trajectory (TUM) per sequence, scored like engine runs."""

from __future__ import annotations

import re
import uuid

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse

from server import models, runs
from server.configs import ConfigInvalid
from server.db import session_scope
from server.deps import IdempotencyKey, ServicesDep, TokenDep
from server.errors import PayloadTooLarge
from server.routers.api.runs import run_response
from server.schemas import RunOut
from server.storage import TooLarge

router = APIRouter(tags=["runs"])
UPLOAD_FIELD = re.compile(r"^(mesh|trajectory):([a-z0-9][a-z0-9_-]{0,63})$")


def _problem(name: str, msg: str, kind: str) -> dict:
    return {"loc": ["body", name], "field": name, "msg": msg, "type": kind}


@router.post(
    "/external-runs",
    status_code=202,
    response_model=RunOut,
    openapi_extra={
        "requestBody": {
            "content": {
                "multipart/form-data": {
                    "schema": {
                        "type": "object",
                        "required": ["method_name", "scenario"],
                        "properties": {
                            "method_name": {"type": "string"},
                            "description": {"type": "string"},
                            "scenario": {"type": "string"},
                            "sequences": {"type": "string", "description": "comma-separated subset; default all"},
                            "mesh:<sequence>": {"type": "string", "format": "binary"},
                            "trajectory:<sequence>": {
                                "type": "string",
                                "format": "binary",
                                "description": "TUM format",
                            },
                        },
                    }
                }
            }
        }
    },
)
async def submit_external(
    request: Request, svc: ServicesDep, token: TokenDep, idempotency_key: IdempotencyKey = None
) -> JSONResponse:
    """Results of another SLAM system: a mesh (PLY) and a trajectory (TUM) per sequence, scored like engine runs."""
    form = await request.form(max_files=256, max_fields=64)
    fields = {k: v for k, v in form.items() if isinstance(v, str)}
    files = {k: v for k, v in form.items() if not isinstance(v, str)}
    problems = [
        _problem(name, "required", "missing")
        for name in ("method_name", "scenario")
        if not fields.get(name, "").strip()
    ]
    problems += [
        _problem(name, "expected mesh:<sequence> or trajectory:<sequence>", "value_error")
        for name in files
        if not UPLOAD_FIELD.match(name)
    ]
    if problems:
        raise ConfigInvalid(problems)
    uploads = {name: UPLOAD_FIELD.match(name).groups() for name in files}  # type: ignore[union-attr]
    spec = runs.scenario_spec(svc.manifest, fields["scenario"])
    wanted = [x.strip() for x in fields["sequences"].split(",")] if fields.get("sequences", "").strip() else None
    with session_scope(svc.factory) as s:
        sequences = runs.select_sequences(s, svc.settings, spec, wanted)
    missing = [
        f"{kind}:{slug}" for slug in sequences for kind in ("mesh", "trajectory") if f"{kind}:{slug}" not in files
    ]
    extra = [name for name, (_, slug) in uploads.items() if slug not in sequences]
    if missing or extra:
        raise ConfigInvalid(
            [_problem(n, "a file is needed for each selected sequence", "missing") for n in missing]
            + [_problem(n, "not a selected sequence", "value_error") for n in extra]
        )
    batch = f"uploads/{uuid.uuid4().hex}"
    max_bytes = int(svc.settings.max_upload_mb * 1024 * 1024)
    stored = {}
    try:
        for name, upload in files.items():
            kind, slug = uploads[name]
            relpath = f"{batch}/{slug}/{'mesh.ply' if kind == 'mesh' else 'trajectory.txt'}"
            stored[(kind, slug)] = await svc.store.save_stream(_chunks(upload), relpath, max_bytes)
        payload = {**fields, "files": {f"{k}:{q}": f.sha256 for (k, q), f in sorted(stored.items())}}
        with session_scope(svc.factory) as s:
            replay = runs.replayed_run(s, token, idempotency_key, payload)
            if replay is not None:
                svc.store.remove(batch)
                return run_response(svc, replay.id, 200)
            submission = runs.create_external_run(
                s,
                spec,
                token,
                fields["method_name"].strip(),
                fields.get("description", ""),
                sequences,
                idempotency_key,
                payload,
            )
            seq_ids = {q.slug: q.id for q in submission.scenario.sequences}
            for (kind, slug), f in stored.items():
                submission.files.append(
                    models.SubmissionFile(
                        sequence_id=seq_ids[slug], kind=kind, relpath=f.relpath, bytes=f.bytes, sha256=f.sha256
                    )
                )
            run_id = submission.runs[0].id
    except TooLarge as exc:
        svc.store.remove(batch)
        raise PayloadTooLarge(str(exc)) from None
    except BaseException:
        svc.store.remove(batch)
        raise
    svc.try_enqueue(run_id)
    return run_response(svc, run_id, 202)


async def _chunks(upload):
    while chunk := await upload.read(1 << 20):
        yield chunk
