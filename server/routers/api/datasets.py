"""Dataset roots: list them; register (or re-point) one with an admin token."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter
from sqlalchemy import select

from engine.errors import DatasetError
from server import datasets, models
from server.configs import ConfigInvalid
from server.deps import AdminDep, ServicesDep, SessionDep, ViewerDep, WriteSessionDep
from server.schemas import DatasetOut, DatasetRegister

router = APIRouter(tags=["datasets"])


@router.get("/datasets")
def list_datasets(session: SessionDep, viewer: ViewerDep) -> list[DatasetOut]:
    """The registered datasets; their roots (paths on the server) only for an admin token."""
    admin = viewer is not None and viewer.is_admin
    rows = session.scalars(select(models.Dataset).order_by(models.Dataset.name))
    return [
        DatasetOut.model_validate(d, from_attributes=True).model_copy(update={} if admin else {"root": None})
        for d in rows
    ]


@router.post("/datasets", status_code=201)
def register_dataset(body: DatasetRegister, token: AdminDep, s: WriteSessionDep, svc: ServicesDep) -> DatasetOut:
    """Register (or re-point) a dataset root by its path on the server; verified before it is stored."""
    try:
        row = datasets.register(s, svc.manifest, body.name, Path(body.root))
    except DatasetError as exc:
        raise ConfigInvalid([{"loc": ["body", "root"], "field": "root", "msg": str(exc), "type": "dataset"}]) from None
    return DatasetOut.model_validate(row, from_attributes=True)
