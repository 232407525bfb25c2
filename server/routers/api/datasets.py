"""Dataset roots: list them; register (or re-point) one with an admin token."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter
from sqlalchemy import select

from engine.data.sequence import DatasetError
from server import datasets, models
from server.configs import ConfigInvalid
from server.db import session_scope
from server.deps import AdminDep, ServicesDep, SessionDep
from server.schemas import DatasetOut, DatasetRegister

router = APIRouter(tags=["datasets"])


@router.get("/datasets")
def list_datasets(session: SessionDep) -> list[DatasetOut]:
    return [
        DatasetOut.model_validate(d, from_attributes=True)
        for d in session.scalars(select(models.Dataset).order_by(models.Dataset.name))
    ]


@router.post("/datasets", status_code=201)
def register_dataset(body: DatasetRegister, svc: ServicesDep, token: AdminDep) -> DatasetOut:
    """Register (or re-point) a dataset root by its path on the server; verified before it is stored."""
    with session_scope(svc.factory) as s:
        try:
            row = datasets.register(s, svc.manifest, body.name, Path(body.root))
        except DatasetError as exc:
            raise ConfigInvalid(
                [{"loc": ["body", "root"], "field": "root", "msg": str(exc), "type": "dataset"}]
            ) from None
        return DatasetOut.model_validate(row, from_attributes=True)
