"""Pydantic request and response models of the REST API (/api/v1)."""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum
import re
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from engine.results import SequenceStatus, SequenceSummary, Stage
from server.lifecycle import RunStatus, SequenceActivity, Visibility
from server.scenarios import SLUG
from server.security import check_token_name
from server.settings import Hardware


class SubmissionKind(StrEnum):
    """Where a submission's results come from."""

    ENGINE = "engine"  # an engine config, run by the worker
    EXTERNAL = "external"  # another system's meshes and trajectories, scored by the worker


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid")


# limits of the text a submission carries (docs/rest.md lists them); the columns hold at least this much
METHOD_NAME_MAX = 200
DESCRIPTION_MAX = 5000
OVERRIDE_MAX = 500  # characters of one `key=value` override
NESTING_MAX = 32  # levels of a submitted config (and of an override's value); far beyond any real config
# control characters (NUL, ...), bidirectional overrides and isolates: they garble the boards and the LaTeX table
_UNPRINTABLE = re.compile(r"[\x00-\x1f\x7f-\x9f\u200b-\u200f\u202a-\u202e\u2066-\u2069\ufeff]")


def check_method_name(value: str) -> str:
    """A method name as boards show it: stripped, not blank, printable, one line."""
    value = value.strip()
    if not value:
        raise ValueError("a method name must not be blank")
    if _UNPRINTABLE.search(value):
        raise ValueError("a method name may hold no control or bidirectional-override characters")
    return value


def check_description(value: str) -> str:
    """Free text, several lines allowed; still no NUL or bidirectional overrides."""
    if _UNPRINTABLE.search(value.replace("\n", "").replace("\r", "").replace("\t", "")):
        raise ValueError("a description may hold no control or bidirectional-override characters")
    return value


AUTHORS_MAX = 500
URL_MAX = 500
_URL = re.compile(r"^https?://[^\s/?#@]+(?:[/?#]\S*)?$", re.IGNORECASE)


def check_authors(value: str) -> str:
    """A method's authors as boards show them: one printable line (may be empty)."""
    value = value.strip()
    if _UNPRINTABLE.search(value):
        raise ValueError("authors may hold no control or bidirectional-override characters")
    return value


def check_url(value: str) -> str:
    """A link the pages show: an absolute http or https URL with a host, no spaces or control characters."""
    value = value.strip()
    if not _URL.match(value) or _UNPRINTABLE.search(value):
        raise ValueError("an absolute http:// or https:// URL with a host, e.g. https://arxiv.org/abs/2403.19473")
    return value


def nesting(value: Any) -> int:
    """How deep lists and mappings nest in a JSON value, walked without recursion (a 300-deep body must not
    exhaust the stack before it is refused)."""
    deepest, stack = 0, [(value, 1)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, dict | list):
            deepest = max(deepest, depth)
            if depth <= NESTING_MAX:
                stack.extend((child, depth + 1) for child in (item.values() if isinstance(item, dict) else item))
    return deepest


def _bracket_depth(text: str) -> int:
    depth = deepest = 0
    for char in text:
        depth += char in "[{"
        depth -= char in "]}"
        deepest = max(deepest, depth)
    return deepest


class RunCreate(_Request):
    """A submission of an engine configuration: a preset or a complete config, plus `key=value` overrides."""

    method_name: str = Field(min_length=1, max_length=METHOD_NAME_MAX, examples=["Dense grid, SDF(direct)"])
    description: str = Field("", max_length=DESCRIPTION_MAX)
    scenario: str = Field(pattern=SLUG, examples=["lab"])
    sequences: list[Annotated[str, Field(max_length=64)]] | None = Field(
        None,
        min_length=1,
        max_length=256,
        description="a subset of the scenario's sequences; default all",
        examples=[["room0"]],
    )
    preset: str | None = Field(None, max_length=64, examples=["quick"])
    track: str | None = Field(
        None,
        max_length=16,
        description="the ranking it competes in (docs/protocol.md, Tracks); default its preset, else the scenario's"
        " default track. A config that changes a protocol key of its track is stored as unofficial",
        examples=["quick"],
    )
    config: dict[str, Any] | None = Field(None, description="a complete engine config (see engine/config.py)")
    overrides: list[Annotated[str, Field(max_length=OVERRIDE_MAX)]] = Field(
        [], max_length=100, examples=[["mapping.iters=5"]]
    )
    visibility: Visibility | None = Field(
        None, description="private (owner and admins), public, anonymous (no submitter's name); default: the server's"
    )
    authors: str = Field("", max_length=AUTHORS_MAX, examples=["A. Author, B. Author"])
    paper_url: str | None = Field(None, max_length=URL_MAX, examples=["https://arxiv.org/abs/2403.19473"])
    code_url: str | None = Field(None, max_length=URL_MAX, examples=["https://github.com/owner/repo"])
    hardware: Hardware | None = Field(
        None,
        description="the worker kind to run on: cpu or cuda; default the scenario's, else the server's"
        " NERFSLAM_DEFAULT_HARDWARE, else any worker of the kindless queue",
        examples=["cuda"],
    )

    # before other validation: pydantic and YAML recurse over what they read, so depth is checked first
    @field_validator("config", mode="before")
    @classmethod
    def _config_not_too_deep(cls, value: Any) -> Any:
        if nesting(value) > NESTING_MAX:
            raise ValueError(f"config nests deeper than {NESTING_MAX} levels; an engine config needs a few")
        return value

    @field_validator("overrides", mode="before")
    @classmethod
    def _overrides_not_too_deep(cls, value: Any) -> Any:
        if isinstance(value, list) and any(isinstance(o, str) and _bracket_depth(o) > NESTING_MAX for o in value):
            raise ValueError(f"an override's value nests deeper than {NESTING_MAX} levels")
        return value

    @field_validator("preset")
    @classmethod
    def _preset_names_one(cls, value: str | None) -> str | None:
        if value is not None and not value.strip():
            raise ValueError('an empty preset names none: give one such as "quick" or "paper", or leave it out')
        return value

    @field_validator("method_name")
    @classmethod
    def _method_name(cls, value: str) -> str:
        return check_method_name(value)

    @field_validator("description")
    @classmethod
    def _description(cls, value: str) -> str:
        return check_description(value)

    @field_validator("authors")
    @classmethod
    def _authors(cls, value: str) -> str:
        return check_authors(value)

    @field_validator("paper_url", "code_url")
    @classmethod
    def _url(cls, value: str | None) -> str | None:
        return None if value is None or not value.strip() else check_url(value)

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
    root: str | None = Field(description="its path on the server: shown to admin tokens only")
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
    tracks: list[str] = Field([], description="its boards' rankings, one per protocol (docs/protocol.md, Tracks)")
    default_track: str = "paper"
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
    seconds_per_frame: float | None = Field(
        None, description="while running: its time since it started over frames_done (loading included)"
    )
    eta_s: float | None = Field(None, description="while running: seconds to its last frame at that pace")
    error: str | None = None


class RunActionOut(BaseModel):
    action: str  # server.lifecycle.Action
    at: datetime
    by_admin: bool  # an admin acted on another user's run
    by: str | None = Field(None, description="the admin's user name; null when the run's owner acted")
    detail: str | None = Field(None, description="what changed, e.g. `private -> public` for a publish")


class MethodInfo(BaseModel):
    """Who made a method and where to read about it, as the submitter gave it (hidden for anonymous runs)."""

    authors: str = ""
    paper_url: str | None = None
    code_url: str | None = None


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
    track: str = Field("paper", description="the ranking it competes in (docs/protocol.md, Tracks)")
    official: bool = Field(True, description="ranked on its track's boards: its config changes no protocol key")
    protocol_changes: list[str] = Field([], description="the protocol keys its config changes against its track")
    visibility: Visibility = Visibility.PUBLIC
    submitter: str | None = Field(None, description="the owner's user name; null for others on anonymous runs")
    method: MethodInfo = MethodInfo()
    hardware: Hardware | None = Field(description="the worker kind its sequences are sent to; null: the kindless queue")
    waiting_for: str | None = Field(
        None,
        description="why its queued sequences do not start: no live worker of its kind can read its dataset",
        examples=["waiting for a cuda worker that can read dataset 'replica'"],
    )
    queued_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    sequences: list[SequenceProgressOut]
    eta_s: float | None = Field(
        None,
        description="while a sequence runs: seconds until the run's last frame, from the running sequences' pace "
        "(server.runs.run_eta); scoring after the last frame is not counted",
    )
    actions: list[RunActionOut] = Field([], description="cancels, reruns and publishes of this run, oldest first")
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
    track: str = Field(description="the ranking it would compete in (docs/protocol.md, Tracks)")
    protocol_changes: list[str] = Field(
        [], description="the protocol keys it changes against that track: any makes the run unofficial (never ranked)"
    )


class LeaderboardCell(BaseModel):
    value: float | None
    rank: int | None
    mark: Literal["best", "second", "third"] | None
    spread: float | None = Field(
        None, description="the sample standard deviation of the value over the row's runs (n >= 2), else null"
    )
    published: float | None = Field(
        None, description="the paper's value for the same F x G on this track (its Tables 3 and 4), where printed"
    )
    vs_published: float | None = Field(None, description="value - published")


class MethodLabels(BaseModel):
    """What a config says the method is, in the paper's words (engine.labels)."""

    renderer: str = Field(description="G, e.g. SDF(direct)")
    representation: str = Field(description="F, e.g. Dense")
    structure: str = Field(description="Coupled(base), Coupled, Decoupled, or - where F has none")
    dims: str = Field("-", description="features per level x levels, or - where F has none")


class LeaderboardRow(BaseModel):
    source: Literal["measured"] = "measured"
    run_id: int = Field(description="the row's latest run; `run_ids` lists every repeat")
    run_ids: list[int] = Field([], description="the runs of this row: one config on one track and hardware")
    n: int = Field(1, description="how many runs the row's numbers are the mean of")
    submission_id: int
    method_name: str
    kind: SubmissionKind
    submitter: str | None = Field(None, description="the owner's user name; null for anonymous runs")
    method: MethodInfo = MethodInfo()
    labels: MethodLabels | None = Field(description="null for an external result (no engine config)")
    track: str = Field("paper", description="the protocol it ran under (a preset; docs/protocol.md)")
    official: bool = Field(True, description="ranked: it changes no protocol key and covers every frame")
    unofficial_reasons: list[str] = Field(
        [], description="why it is not ranked, e.g. `changes max_frames` or `trajectory has 12 of 120 frames on room-b`"
    )
    protocol_changes: list[str] = Field([], description="the protocol keys its config changes against its track")
    published_row: str | None = Field(
        None, description="the paper's row of the same F x G that `cells.*.published` come from (table / row)"
    )
    top_mark: int | None
    cells: dict[str, LeaderboardCell]
    per_sequence: dict[str, dict[str, float | None]]
    diverged: list[str]  # sequences that diverged (their numbers stay on the run page, not on the board)
    sequence_status: dict[str, SequenceStatus] = Field(
        {}, description="how each of the board's sequences ended; where not succeeded, its per_sequence values are null"
    )
    complete: bool = Field(
        True,
        description="every sequence succeeded; an incomplete row has null cells (fail), no rank, and follows the "
        "complete rows",
    )
    created_at: datetime
    protocol: str | None = Field(
        None, description="evaluation protocol of its sequences' numbers: paper / symmetric, mixed, unrecorded"
    )
    hardware: str | None = Field(
        None, description="its sequences' hardware (engine.provenance.Provenance.hardware), mixed, unrecorded"
    )
    plugins: dict[str, str] = Field(
        {},
        description="the F and G plugins from other packages its runs used, key -> version "
        '(e.g. {"field:kplanes": "0.1.0"}; docs/extending.md); empty for the built-ins',
    )


class PublishedCell(BaseModel):
    value: float | None
    mark: Literal["best", "second", "third"] | None = None


class PublishedRowOut(BaseModel):
    """A row as the paper printed it (engine/paper/published.json): never ranked against measured runs."""

    source: Literal["paper"] = "paper"
    table: str = Field(description="the paper's table, e.g. `Table 3`")
    row: str = Field(description="the row as the table names it, e.g. `SDF(direct) / Dense`")
    labels: MethodLabels | None = Field(description="F x G of this engine; null for another system's row")
    method: str | None = Field(None, description="another system's name (NICE-SLAM, Co-SLAM) and its citation")
    cite: str | None = None
    top_mark: int | None = None
    cells: dict[str, PublishedCell] = Field(description="the board's columns the table prints")


class LeaderboardOut(BaseModel):
    scenario: str
    sequence: str | None
    track: str = Field("paper", description="the protocol this board ranks (a preset: docs/protocol.md)")
    tracks: list[str] = Field([], description="the scenario's tracks (`track=` chooses one)")
    protocol: str = Field("paper", description="the scenario's evaluation protocol (docs/protocol.md)")
    available: bool = Field(True, description="every sequence's data is on this server (its dataset registered)")
    missing_datasets: list[str] = Field([], description="the datasets to register before runs can be submitted")
    columns: list[MetricOut]
    rows: list[LeaderboardRow] = Field(description="the ranked (official) rows, complete ones first")
    total: int = Field(
        0, description="rows on the board (or the hardware's board); `rows` holds offset .. offset + limit"
    )
    offset: int = 0
    limit: int | None = Field(None, description="the page size asked for; null in an export, which holds every row")
    unofficial: list[LeaderboardRow] = Field(
        [], description="with `unofficial=true`: the runs that change the protocol or miss frames, never ranked"
    )
    unofficial_total: int = Field(0, description="how many unofficial rows the board holds")
    published: list[PublishedRowOut] = Field(
        [],
        description="the paper's printed rows for this board (lab and practical, paper track; `published=false` hides them)",
    )
    hardware: list[str] = Field([], description="the distinct hardware of the rows")
    mixed_hardware: bool = Field(False, description="the rows' timings come from more than one machine")


class PublishIn(_Request):
    visibility: Literal[Visibility.PUBLIC, Visibility.ANONYMOUS] = Visibility.PUBLIC


class UserLimits(_Request):
    """A user's own limits; null takes the server's setting, 0 means none (docs/rest.md)."""

    max_active_runs: int | None = Field(None, ge=0, le=1_000_000)
    max_runs_per_day: int | None = Field(None, ge=0, le=1_000_000)
    max_writes_per_minute: int | None = Field(None, ge=0, le=1_000_000)


class UserCreate(UserLimits):
    name: str = Field(min_length=1, max_length=100, pattern=r"^[A-Za-z0-9][A-Za-z0-9._@-]*$", examples=["alice"])
    email: str | None = Field(None, max_length=254, pattern=r"^[^@\s]+@[^@\s]+$")
    is_admin: bool = False


class UserOut(BaseModel):
    id: int
    name: str
    email: str | None
    is_admin: bool
    created_at: datetime
    max_active_runs: int | None
    max_runs_per_day: int | None
    max_writes_per_minute: int | None


class TokenCreate(_Request):
    user: str | None = Field(None, max_length=100, description="an admin names the user; default: the caller's")
    name: str | None = Field(
        None, min_length=1, max_length=100, description="what the token is for: printable text, no control characters"
    )
    scopes: list[Literal["submit", "admin"]] = Field(["submit"], min_length=1, max_length=2)
    expires_in_days: float | None = Field(
        None, gt=0, le=3650, description="default: never, or the calling token's expiry where it has one"
    )

    @field_validator("name")
    @classmethod
    def _printable_name(cls, value: str | None) -> str | None:
        return None if value is None else check_token_name(value)


class TokenOut(BaseModel):
    id: int
    user: str
    name: str
    prefix: str
    scopes: list[str]
    created_at: datetime
    expires_at: datetime | None
    last_used_at: datetime | None
    revoked_at: datetime | None
    token: str | None = Field(None, description="the secret: only in the response that creates it")
