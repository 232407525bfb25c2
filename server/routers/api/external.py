"""External results: another SLAM system's mesh (PLY) and trajectory (TUM) per sequence, scored like engine runs."""

from __future__ import annotations

import asyncio
import logging
import re
import uuid
from pathlib import Path

import numpy as np
from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse
from starlette.datastructures import FormData
from starlette.formparsers import MultiPartException

from server import datasets, models, runs
from server.configs import ConfigInvalid
from server.db import session_scope
from server.deps import IdempotencyKey, ServicesDep, SubmitDep
from server.errors import BadRequest, PayloadTooLarge
from server.routers.api.runs import run_response
from server.scenarios import SLUG
from server.lifecycle import Visibility
from server.schemas import (
    AUTHORS_MAX,
    DESCRIPTION_MAX,
    METHOD_NAME_MAX,
    URL_MAX,
    RunOut,
    check_authors,
    check_description,
    check_method_name,
    check_url,
)
from server.services import Services
from server.storage import StoredFile, TooLarge, file_digest
from server.uploads import (
    SNIFF_BYTES,
    TextPartTooLong,
    UploadInvalid,
    check_mesh_bounded,
    check_trajectory,
    read_form,
    sniff_mesh,
)

router = APIRouter(tags=["runs"])
log = logging.getLogger(__name__)
UPLOAD_FIELD = re.compile(r"^(mesh|trajectory):([a-z0-9][a-z0-9_-]{0,63})$")
# the form's text fields and their lengths (docs/rest.md); `sequences` is a comma-separated list of slugs
TEXT_LIMITS = {
    "method_name": METHOD_NAME_MAX,
    "description": DESCRIPTION_MAX,
    "scenario": 64,
    "sequences": 65 * 256,
    "visibility": 16,
    "track": 16,
    "authors": AUTHORS_MAX,
    "paper_url": URL_MAX,
    "code_url": URL_MAX,
}
# the form's checked text fields and their checks (server/schemas.py, as for JSON submissions)
TEXT_CHECKS = {
    "method_name": check_method_name,
    "description": check_description,
    "authors": check_authors,
    "paper_url": check_url,
    "code_url": check_url,
}
TEXT_PART_MAX = 64 * 1024  # bytes of one text part as the multipart parser reads it (the limits above are less)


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
                            "visibility": {"type": "string", "enum": [v.value for v in Visibility]},
                            "track": {
                                "type": "string",
                                "description": "the ranking it competes in; default the scenario's default track",
                            },
                            "authors": {"type": "string"},
                            "paper_url": {"type": "string", "format": "uri"},
                            "code_url": {"type": "string", "format": "uri"},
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
    request: Request, svc: ServicesDep, token: SubmitDep, idempotency_key: IdempotencyKey = None
) -> JSONResponse:
    """Results of another SLAM system: a mesh (PLY or OBJ; optional where the scenario has no ground-truth mesh)
    and a trajectory (TUM or traj.txt) per sequence, checked at upload and scored like engine runs."""
    try:
        form = await read_form(request, max_files=256, max_fields=64, max_part_size=TEXT_PART_MAX)
    except TextPartTooLong as exc:
        limit = TEXT_LIMITS.get(exc.field)
        says = (
            f"at most {limit} characters"
            if limit
            else f"not a text field; the text fields are {', '.join(TEXT_LIMITS)}"
        )
        raise ConfigInvalid(
            [_problem(exc.field, f"{says} (this part is over {exc.limit} bytes)", "string_too_long")]
        ) from None
    except MultiPartException as exc:
        raise BadRequest(f"body: {exc.message}") from None
    except UploadInvalid as exc:  # a part refused while it arrived (server.uploads.UploadScan)
        raise ConfigInvalid([_problem(exc.field, exc.message, "upload")]) from None
    try:
        return await _submit(form, svc, token, idempotency_key)
    finally:
        await form.close()  # the spooled upload files


async def _submit(form: FormData, svc: Services, token: models.ApiToken, idempotency_key: str | None) -> JSONResponse:
    fields = {k: v for k, v in form.items() if isinstance(v, str)}
    files = {k: v for k, v in form.items() if not isinstance(v, str)}
    problems = _text_problems(fields)
    problems += [
        _problem(name, "expected mesh:<sequence> or trajectory:<sequence>", "value_error")
        for name in files
        if not UPLOAD_FIELD.match(name)
    ]
    if problems:
        raise ConfigInvalid(problems)
    uploads = {name: UPLOAD_FIELD.match(name).groups() for name in files}  # type: ignore[union-attr]
    spec = runs.scenario_spec(svc.manifest, fields["scenario"])
    track = runs.choose_track(spec, None, fields.get("track", "").strip() or None)
    wanted = [x.strip() for x in fields["sequences"].split(",")] if fields.get("sequences", "").strip() else None

    def selected() -> tuple[list[str], dict[str, Path | None]]:
        with session_scope(svc.factory) as s:
            sequences = runs.select_sequences(s, svc.settings, spec, wanted)
            return sequences, {slug: datasets.sequence_dir(s, svc.settings, spec, slug) for slug in sequences}

    sequences, dirs = await asyncio.to_thread(selected)
    kinds = ("mesh", "trajectory") if spec.ground_truth_mesh else ("trajectory",)
    missing = [f"{kind}:{slug}" for slug in sequences for kind in kinds if f"{kind}:{slug}" not in files]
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
            stored[(kind, slug)] = await _store_checked(
                svc, name, kind, upload, f"{batch}/{slug}", max_bytes, dirs[slug]
            )
        payload = {**fields, "files": {f"{k}:{q}": f.sha256 for (k, q), f in sorted(stored.items())}}
        hardware = runs.resolve_hardware(svc.settings, spec)

        def record() -> JSONResponse:
            # the database work of the submission, in one session inside the write turn
            with session_scope(svc.factory) as s:
                replay = runs.replayed_run(s, token, idempotency_key, payload)
                if replay is not None:
                    svc.store.remove(batch)
                    return run_response(s, svc, replay.id, 200, token)
                submission = runs.create_external_run(
                    s, svc.settings, spec, token, fields, sequences, idempotency_key, payload, hardware, track
                )
                seq_ids = {q.slug: q.id for q in submission.scenario.sequences}
                for (kind, slug), f in stored.items():
                    submission.files.append(
                        models.SubmissionFile(
                            sequence_id=seq_ids[slug], kind=kind, relpath=f.relpath, bytes=f.bytes, sha256=f.sha256
                        )
                    )
                run_id = submission.runs[0].id
                s.commit()
                svc.try_enqueue(run_id, session=s)
                return run_response(s, svc, run_id, 202, token)

        async with svc.write_turn():
            return await asyncio.to_thread(record)
    except TooLarge as exc:
        svc.store.remove(batch)
        raise PayloadTooLarge(str(exc)) from None
    except UploadInvalid as exc:
        svc.store.remove(batch)
        raise ConfigInvalid([_problem(exc.field, exc.message, "upload")]) from None
    except BaseException:
        svc.store.remove(batch)
        raise


def _text_problems(fields: dict[str, str]) -> list[dict]:
    """422 entries for the form's text fields: required ones, lengths and printable method names."""
    problems = [
        _problem(name, "required", "missing")
        for name in ("method_name", "scenario")
        if not fields.get(name, "").strip()
    ]
    for name, value in fields.items():
        limit = TEXT_LIMITS.get(name)
        if limit is None:
            problems.append(
                _problem(name, f"unknown field; the text fields are {', '.join(TEXT_LIMITS)}", "value_error")
            )
        elif len(value) > limit:
            problems.append(_problem(name, f"at most {limit} characters (got {len(value)})", "string_too_long"))
    for name, check in TEXT_CHECKS.items():
        if name in fields and fields[name].strip() and len(fields[name]) <= TEXT_LIMITS[name]:
            try:
                check(fields[name])
            except ValueError as exc:
                problems.append(_problem(name, str(exc), "value_error"))
    visibility = fields.get("visibility", "").strip()
    if visibility and visibility not in set(Visibility):
        problems.append(_problem("visibility", f"one of {', '.join(Visibility)}", "value_error"))
    if fields.get("scenario", "").strip() and not re.match(SLUG, fields["scenario"]):
        problems.append(_problem("scenario", "a scenario slug (lower-case letters, digits, '-', '_')", "value_error"))
    return problems


async def _store_checked(
    svc: Services, field: str, kind: str, upload, folder: str, max_bytes: int, sequence_dir: Path | None
) -> StoredFile:
    """Stream one upload into the batch and check it (a worker thread: trimesh and numpy hold the CPU)."""
    if kind == "trajectory":
        stored = await svc.store.save_stream(_chunks(upload), f"{folder}/trajectory.txt", max_bytes)
        frames, stamps = await asyncio.to_thread(_sequence_frames, sequence_dir)
        await asyncio.to_thread(check_trajectory, field, svc.store.path(stored.relpath), frames, stamps)
        return stored
    head = await upload.read(SNIFF_BYTES)  # the parser checked the part while it arrived (UploadScan)
    await upload.seek(0)
    fmt = sniff_mesh(field, head)
    stored = await svc.store.save_stream(_chunks(upload), f"{folder}/mesh{fmt.suffix}", max_bytes)
    path = svc.store.path(stored.relpath)
    kept = await check_mesh_bounded(field, path, fmt, svc.settings.max_decode_mb)
    if kept == path:
        return stored
    relpath = f"{folder}/{kept.name}"  # an OBJ, rewritten as PLY
    return StoredFile(relpath=relpath, bytes=kept.stat().st_size, sha256=await asyncio.to_thread(file_digest, kept))


def _sequence_frames(sequence_dir: Path | None) -> tuple[int | None, np.ndarray | None]:
    """The frame count and timestamps of a sequence whose data is on the server, else (None, None)."""
    from engine.data import open_sequence

    if sequence_dir is None or not sequence_dir.is_dir():
        return None, None  # a synthetic sequence not generated yet: rows are checked when it is scored
    try:
        sequence = open_sequence(sequence_dir)
    except Exception:  # a reader's error belongs to the dataset, not this upload; the worker reports it
        log.warning("cannot open %s to check an upload against it", sequence_dir.name, exc_info=False)
        return None, None
    return len(sequence), sequence.timestamps


async def _chunks(upload):
    while chunk := await upload.read(1 << 20):
        yield chunk
