"""Health and scenarios: what the service serves and which sequences have their data here."""

from __future__ import annotations

from fastapi import APIRouter
from sqlalchemy import select
from sqlalchemy.orm import Session

from server import datasets, runs
from server.deps import ServicesDep, SessionDep
from server.boards.view import column_out
from server.scenarios import ScenarioSpec
from server.schemas import ScenarioOut, SequenceOut
from server.services import Services

router = APIRouter(tags=["scenarios"])


@router.get("/health")
def health(session: SessionDep) -> dict:
    session.execute(select(1))
    return {"status": "ok"}


def _scenario_out(svc: Services, session: Session, spec: ScenarioSpec) -> ScenarioOut:
    return ScenarioOut(
        slug=spec.slug,
        title=spec.title,
        dataset=spec.dataset,
        protocol=spec.protocol,
        tracks=list(spec.tracks),
        default_track=spec.default_track,
        synthetic=spec.synthetic is not None,
        columns=[column_out(c) for c in spec.columns],
        sequences=[
            SequenceOut(
                slug=q.slug,
                path=q.path,
                available=datasets.sequence_dir(session, svc.settings, spec, q.slug) is not None,
            )
            for q in spec.sequences
        ],
    )


@router.get("/scenarios")
def list_scenarios(svc: ServicesDep, session: SessionDep) -> list[ScenarioOut]:
    return [_scenario_out(svc, session, spec) for spec in svc.manifest.scenarios]


@router.get("/scenarios/{slug}")
def get_scenario(slug: str, svc: ServicesDep, session: SessionDep) -> ScenarioOut:
    return _scenario_out(svc, session, runs.scenario_spec(svc.manifest, slug))
