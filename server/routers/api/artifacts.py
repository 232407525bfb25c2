"""Downloads of the files a run stored, addressed by (run, sequence, kind) only."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import FileResponse
from sqlalchemy import select

from server import models
from server.deps import RunId, ServicesDep, SessionDep
from server.errors import NotFound
from server.storage import ARTIFACT_KINDS, SLUG_RE

router = APIRouter(tags=["runs"])


@router.get(
    "/runs/{run_id}/artifacts/{sequence}/{kind}",
    response_class=FileResponse,
    responses={404: {"description": "no such run, sequence or artifact kind"}},
)
def download_artifact(run_id: RunId, sequence: str, kind: str, svc: ServicesDep, session: SessionDep) -> FileResponse:
    """A stored file; kinds: mesh, trajectory_tum, trajectory_plot, metrics, log, ... (server/storage.py)."""
    if not SLUG_RE.match(sequence) or kind not in ARTIFACT_KINDS:
        raise NotFound(f"no artifact {sequence!r}/{kind!r}; kinds: {', '.join(ARTIFACT_KINDS)}")
    art = session.scalar(
        select(models.Artifact)
        .join(models.Sequence)
        .where(models.Artifact.run_id == run_id, models.Sequence.slug == sequence, models.Artifact.kind == kind)
    )
    if art is None:
        raise NotFound(f"run {run_id} has no {kind} artifact for sequence {sequence!r}")
    path = svc.store.path(art.relpath)
    if not path.is_file():
        raise NotFound(f"the {kind} file of run {run_id} / {sequence} is missing from the artifact store")
    filename = f"run{run_id}-{sequence}-{ARTIFACT_KINDS[kind].filename}"
    return FileResponse(
        path, media_type=art.content_type, filename=filename, headers={"X-Content-Type-Options": "nosniff"}
    )
