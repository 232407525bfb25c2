"""Pydantic request and response models of the REST API (/api/v1)."""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from engine.results import SequenceStatus, SequenceSummary, Stage
from server.lifecycle import RunStatus, SequenceActivity
from server.scenarios import SLUG


class SubmissionKind(StrEnum):
    """Where a submission's results come from."""

    ENGINE = "engine"  # an engine config, run by the worker
    EXTERNAL = "external"  # another system's meshes and trajectories, scored by the worker


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid")


class RunCreate(_Request):
    """A submission of an engine configuration: a preset or a complete config, plus `key=value` overrides."""

    method_name: str = Field(min_length=1, max_length=200, examples=["Dense grid, SDF(direct)"])
    description: str = Field("", max_length=5000)
    scenario: str = Field(pattern=SLUG, examples=["lab"])
    sequences: list[str] | None = Field(
        None, min_length=1, description="a subset of the scenario's sequences; default all", examples=[["room0"]]
    )
    preset: str | None = Field(None, examples=["quick"])
    config: dict[str, Any] | None = Field(None, description="a complete engine config (see engine/config.py)")
    overrides: list[str] = Field([], max_length=100, examples=[["mapping.iters=5"]])

    @model_validator(mode="after")
    def _one_config_source(self) -> RunCreate:
        if (self.preset is None) == (self.config is None):
            raise ValueError("give exactly one of 'preset' (e.g. \"quick\") or 'config' (a complete engine config)")
        return self


class DatasetRegister(_Request):
    name: str = Field(pattern=SLUG, examples=["replica"])
    root: str = Field(min_length=1, examples=["/data/Replica"])


class DatasetOut(BaseModel):
    name: str
    root: str
    sequences_found: list[str]
    registered_at: datetime
    verified_at: datetime


class MetricOut(BaseModel):
    key: str
    label: str
    unit: str
    direction: Literal["lower", "higher"]
    precision: int
    group: str
    marked_ranks: int


class SequenceOut(BaseModel):
    slug: str
    path: str
    available: bool  # its dataset is registered and holds it, or it is generated on first use


class ScenarioOut(BaseModel):
    slug: str
    title: str
    dataset: str
    synthetic: bool
    protocol: str = Field(description="how its reconstructions are scored (docs/protocol.md)")
    columns: list[MetricOut]
    sequences: list[SequenceOut]


class SequenceProgressOut(BaseModel):
    sequence: str
    status: SequenceStatus | SequenceActivity  # a stored result's status, else pending / running
    frames_done: int | None = Field(None, description="frames processed so far, 1..total (while running)")
    total: int | None = None
    stage: Stage | None = None
    loss: float | None = None
    ate_cm: float | None = None
    error: str | None = None


class RunOut(BaseModel):
    id: int
    submission_id: int
    number: int
    is_current: bool
    status: RunStatus
    failure_reason: str | None
    cancel_requested: bool
    claim_count: int
    scenario: str
    kind: SubmissionKind
    method_name: str
    description: str
    preset: str | None
    overrides: list[str]
    queued_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    sequences: list[SequenceProgressOut]
    url: str


class RunList(BaseModel):
    total: int
    items: list[RunOut]


class ArtifactOut(BaseModel):
    sequence: str
    kind: str
    bytes: int
    sha256: str
    url: str


class SequenceResultOut(BaseModel):
    sequence: str
    status: SequenceStatus
    error: str | None
    metrics: SequenceSummary  # metrics.json of the sequence: every metric of engine.metrics.catalog
    artifacts: list[ArtifactOut]


class ValidateOut(BaseModel):
    scenario: str
    sequences: list[str]
    config: dict[str, Any]
    config_sha256: str


class LeaderboardCell(BaseModel):
    value: float | None
    rank: int | None
    mark: Literal["best", "second", "third"] | None


class LeaderboardRow(BaseModel):
    run_id: int
    submission_id: int
    method_name: str
    kind: SubmissionKind
    labels: dict[str, str]  # what the config says the method is: renderer, representation, structure
    top_mark: int | None
    cells: dict[str, LeaderboardCell]
    per_sequence: dict[str, dict[str, float | None]]
    diverged: list[str]  # sequences that diverged (their numbers are still reported)
    created_at: datetime


class LeaderboardOut(BaseModel):
    scenario: str
    sequence: str | None
    columns: list[MetricOut]
    rows: list[LeaderboardRow]


class TokenOut(BaseModel):
    id: int
    name: str
    prefix: str
    is_admin: bool
    token: str | None = None  # only in the response that creates it
