"""Scenarios as data: the shipped manifest (scenarios.json) plus an optional extra manifest.

A scenario names its dataset (a root registered by path, or a synthetic set generated on first use under
the data directory), its sequences and its leaderboard layout: column groups of metric keys, as the paper's
Tables 3 (lab) and 4 (practical). Labels, units, directions and precision come from the engine's metric
catalog (engine.metrics.catalog), the one place metric keys are spelled.
"""

from __future__ import annotations

import json
from functools import cached_property
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from sqlalchemy import select
from sqlalchemy.orm import Session

from engine import presets
from engine.metrics.catalog import METRICS
from server import models
from server.settings import Hardware

SHIPPED_MANIFEST = Path(__file__).with_name("scenarios.json")
SLUG = r"^[a-z0-9][a-z0-9_-]{0,63}$"


class ManifestError(ValueError):
    """A scenario manifest is malformed; the message names the file and the field."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Metric(_Strict):
    key: str
    label: str
    unit: str
    direction: Literal["lower", "higher"]
    precision: int = Field(ge=0, le=6)


class ColumnGroup(_Strict):
    title: str
    metrics: list[str]
    marked_ranks: int = Field(2, ge=1, le=3)  # how many places get a mark: bold, blue, underline


class TrackSpec(_Strict):
    """A track's protocol: a preset, and `key=value` overrides of its protocol keys (a manifest may define tracks
    of its own, e.g. a short one for smoke tests; the presets are tracks as they are)."""

    preset: str
    overrides: list[str] = []

    @model_validator(mode="after")
    def _is_a_preset(self) -> TrackSpec:
        if self.preset not in presets.names():
            raise ValueError(f"preset {self.preset!r} is not a preset; presets: {', '.join(presets.names())}")
        return self


class Column(_Strict):
    """One leaderboard column: a metric in its group."""

    metric: Metric
    group: str
    marked_ranks: int


class Synthetic(_Strict):
    kind: Literal["lab", "practical"]
    frames: int = Field(ge=2, le=2000)
    width: int = Field(ge=16, le=1280)
    height: int = Field(ge=16, le=960)
    format: Literal["replica", "neuralrgbd"]


class SequenceSpec(_Strict):
    slug: str = Field(pattern=SLUG)
    path: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")  # one folder name under the dataset root
    seed: int = 0  # synthetic scenes only


class ScenarioSpec(_Strict):
    slug: str = Field(pattern=SLUG)
    title: str
    layout: str
    dataset: str = Field(pattern=SLUG)
    synthetic: Synthetic | None = None
    # how reconstructions are scored (engine.metrics.evaluate.PROTOCOLS, docs/protocol.md): the real
    # scenarios as the paper's numbers were made, synthetic ones (which see part of a room) symmetric
    protocol: Literal["paper", "symmetric"] = "paper"
    # false where the dataset ships no ground-truth mesh (TUM, ScanNet): only trajectories are scored, so an
    # external submission's mesh is optional there
    ground_truth_mesh: bool = True
    # the worker kind its runs go to where a submission asks for none (docs/deploy.md); none: the deployment's
    # NERFSLAM_DEFAULT_HARDWARE
    hardware: Hardware | None = None
    sequences: list[SequenceSpec] = Field(min_length=1)
    # the rankings of its board, one per protocol (docs/protocol.md, "Tracks": a preset, or a track the manifest
    # defines), and the one a board shows first
    tracks: list[str] = Field(default_factory=presets.names, min_length=1)
    default_track: str = "paper"
    columns: list[Column] = []  # resolved from the layout by Manifest
    track_specs: dict[str, TrackSpec] = {}  # resolved from the tracks by Manifest

    @model_validator(mode="after")
    def _default_is_a_track(self) -> ScenarioSpec:
        if self.default_track not in self.tracks:
            raise ValueError(f"default_track {self.default_track!r} is not one of its tracks {self.tracks}")
        return self

    def sequence(self, slug: str) -> SequenceSpec | None:
        return next((s for s in self.sequences if s.slug == slug), None)


class Manifest(_Strict):
    layouts: dict[str, list[ColumnGroup]]
    tracks: dict[str, TrackSpec] = {}  # tracks beside the presets (each preset is a track of its own name)
    scenarios: list[ScenarioSpec]

    @model_validator(mode="after")
    def _resolve(self) -> Manifest:
        known = {name: TrackSpec(preset=name) for name in presets.names()} | self.tracks
        resolved = []
        for scenario in self.scenarios:
            if scenario.layout not in self.layouts:
                raise ValueError(f"scenario {scenario.slug}: unknown layout {scenario.layout!r}")
            unknown = [t for t in scenario.tracks if t not in known]
            if unknown:
                raise ValueError(
                    f"scenario {scenario.slug}: tracks {unknown} are neither presets nor tracks of the manifest; "
                    f"known: {', '.join(known)}"
                )
            columns = []
            for group in self.layouts[scenario.layout]:
                for key in group.metrics:
                    spec = METRICS.get(key)
                    if spec is None:
                        raise ValueError(
                            f"layout {scenario.layout}: unknown metric {key!r}; known: {', '.join(METRICS)}"
                        )
                    metric = Metric(
                        key=key, label=spec.label, unit=spec.unit, direction=spec.direction, precision=spec.precision
                    )
                    columns.append(Column(metric=metric, group=group.title, marked_ranks=group.marked_ranks))
            tracks = {t: known[t] for t in scenario.tracks}
            resolved.append(scenario.model_copy(update={"columns": columns, "track_specs": tracks}))
        object.__setattr__(self, "scenarios", resolved)
        return self

    @cached_property
    def by_slug(self) -> dict[str, ScenarioSpec]:
        return {s.slug: s for s in self.scenarios}

    def get(self, slug: str) -> ScenarioSpec | None:
        return self.by_slug.get(slug)


def _read(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise ManifestError(f"scenario manifest {path} does not exist (fix NERFSLAM_SCENARIOS_FILE)") from None
    except json.JSONDecodeError as exc:
        raise ManifestError(f"scenario manifest {path} is not valid JSON: {exc}") from None


def load_manifest(extra: Path | None = None) -> Manifest:
    """The shipped manifest, with the scenarios and layouts of `extra` added (same slug = replaced)."""
    data = _read(SHIPPED_MANIFEST)
    source = str(SHIPPED_MANIFEST)
    if extra is not None:
        more = _read(extra)
        source = f"{SHIPPED_MANIFEST} + {extra}"
        data["layouts"] = {**data["layouts"], **more.get("layouts", {})}
        data["tracks"] = {**data.get("tracks", {}), **more.get("tracks", {})}
        replaced = {s.get("slug") for s in more.get("scenarios", [])}
        data["scenarios"] = [s for s in data["scenarios"] if s["slug"] not in replaced] + more.get("scenarios", [])
    try:
        return Manifest.model_validate(data)
    except ValidationError as exc:
        fields = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in exc.errors())
        raise ManifestError(f"scenario manifest {source} is invalid: {fields}") from None


def sync_scenarios(session: Session, manifest: Manifest) -> None:
    """Insert the manifest's scenarios and sequences that the database lacks; keep existing rows' ids."""
    existing = {s.slug: s for s in session.scalars(select(models.Scenario))}
    for spec in manifest.scenarios:
        row = existing.get(spec.slug)
        if row is None:
            row = models.Scenario(slug=spec.slug, title=spec.title)
            session.add(row)
        row.title = spec.title
        have = {s.slug: s for s in row.sequences}
        for position, seq in enumerate(spec.sequences):
            if seq.slug in have:
                have[seq.slug].position = position
            else:
                row.sequences.append(models.Sequence(slug=seq.slug, position=position))
    session.flush()
