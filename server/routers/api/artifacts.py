"""Downloads of the files a run stored, addressed by (run, sequence, kind) only."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import FileResponse, RedirectResponse, Response, StreamingResponse
from sqlalchemy import select

from server import models, runs
from server.deps import RunId, ServicesDep, SessionDep, ViewerDep
from server.errors import Forbidden, NotFound, Unauthorized
from server.redact import path_names, relative
from server.storage import ARTIFACT_KINDS, PRIVATE_KINDS, SLUG_RE

router = APIRouter(tags=["runs"])


@router.get(
    "/runs/{run_id}/artifacts/{sequence}/{kind}",
    response_class=FileResponse,
    responses={404: {"description": "no such run, sequence or artifact kind"}},
)
def download_artifact(
    run_id: RunId,
    sequence: str,
    kind: str,
    svc: ServicesDep,
    session: SessionDep,
    viewer: ViewerDep,
) -> Response:
    """A stored file; kinds: mesh, trajectory_tum, trajectory_plot, metrics, log, ... (server/storage.py).

    The log needs a token of the run's owner or an admin token and comes with the server's paths made relative;
    a private run's files are for them alone (404 for others)."""
    run = runs.visible_run(session, run_id, viewer)
    if not SLUG_RE.match(sequence) or kind not in ARTIFACT_KINDS:
        raise NotFound(f"no artifact {sequence!r}/{kind!r}; kinds: {', '.join(ARTIFACT_KINDS)}")
    art = session.scalar(
        select(models.Artifact)
        .join(models.Sequence)
        .where(models.Artifact.run_id == run_id, models.Sequence.slug == sequence, models.Artifact.kind == kind)
    )
    if art is None:
        raise NotFound(f"run {run_id} has no {kind} artifact for sequence {sequence!r}")
    missing = NotFound(f"the {kind} file of run {run_id} / {sequence} is missing from the artifact store")
    try:
        if not svc.store.exists(art.relpath):
            raise missing
    except ValueError:  # a link out of the artifact root
        raise missing from None
    filename = f"run{run_id}-{sequence}-{ARTIFACT_KINDS[kind].filename}"
    disposition = {"Content-Disposition": f'attachment; filename="{filename}"', "X-Content-Type-Options": "nosniff"}
    if kind in PRIVATE_KINDS:
        if viewer is None:
            raise Unauthorized(
                f"the log of run {run_id} needs `Authorization: Bearer <token>` of its owner or an admin"
            )
        if not runs.sees_all_of(run.submission, viewer):
            raise Forbidden(f"the log of run {run_id} is for the user who submitted it and admin tokens")
        log_text = svc.store.local(art.relpath).read_text(errors="replace")
        text = relative(log_text, path_names(svc.settings, session))
        return Response(
            text,
            media_type="text/plain; charset=utf-8",
            headers=disposition,
        )
    if svc.store.remote:  # docs/deploy.md "Artifact store": signed URLs where asked and offered, else streamed
        signed = svc.store.signed_url(art.relpath, svc.settings.artifact_signed_url_s)
        if signed is not None:
            return RedirectResponse(signed, status_code=307)
        headers = {**disposition, "Content-Length": str(art.bytes)}
        return StreamingResponse(svc.store.chunks(art.relpath), media_type=art.content_type, headers=headers)
    return FileResponse(
        svc.store.path(art.relpath),
        media_type=art.content_type,
        filename=filename,
        headers={"X-Content-Type-Options": "nosniff"},
    )
