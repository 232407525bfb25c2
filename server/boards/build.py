"""A board read from the database: its runs (`Entry`) and per catalog metric a [runs, sequences] array.

Two queries of SQLAlchemy Core, no ORM or pydantic object per run, their columns read by name: the runs of the
scenario on one track that a board may show, and one row per stored result with the columns the boards read
(models.result_scores: protocol, hardware, the frames covered, one per metric). The layout's metrics are read
when the board is built; another metric (an extra column) is read by `Board.load` when a view first asks.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from functools import lru_cache
from typing import Any

import numpy as np
from sqlalchemy import JSON, Select, select, type_coerce
from sqlalchemy.orm import Session

from engine.labels import Labels, describe
from engine.provenance import Provenance, hardware_label
from engine.results import SequenceStatus
from server import models, ranking
from server.lifecycle import ON_BOARDS, RANKED
from server.scenarios import ScenarioSpec
from server.schemas import SubmissionKind

MIXED = "mixed"  # a run whose sequences disagree (on hardware or protocol)
UNRECORDED = "unrecorded"  # results stored before provenance / protocols were recorded


def board_version(session: Session) -> int:
    """The boards' cache key: the board epoch, which the database advances in the transaction of every change
    a board depends on (a run finishing, rerun, cancelled or published: models.BoardEpoch), so it is exact on
    every backend and costs one primary-key read however many runs there are."""
    return session.execute(select(models.BoardEpoch.n).where(models.BoardEpoch.id == 1)).scalar_one()


def hardware_of(labels: Sequence[str | None]) -> str:
    """A run's hardware from its sequences' (Provenance.hardware, None where unrecorded): theirs if they agree,
    else "mixed"."""
    found = {UNRECORDED if label is None else label for label in labels} or {UNRECORDED}
    return found.pop() if len(found) == 1 else MIXED


def hardware_label_of(provenance: Provenance | Mapping[str, Any] | None) -> str | None:
    """The hardware label of a sequence's provenance (a Provenance, or the dict a stored summary holds)."""
    if provenance is None:
        return None
    if isinstance(provenance, Provenance):
        return provenance.hardware()
    return hardware_label(provenance["device"], provenance["cpu_model"], provenance["threads"])


def protocol_of(protocols: Sequence[str | None]) -> str:
    """A run's evaluation protocol: its sequences' if they agree, else "mixed"."""
    found = {UNRECORDED if p is None else p for p in protocols} or {UNRECORDED}
    return found.pop() if len(found) == 1 else MIXED


def plugins_of(labels: Sequence[str | None]) -> str | None:
    """A run's plugin versions: its sequences' if they agree (None: the built-ins alone), else "mixed"."""
    found = set(labels)
    return found.pop() if len(found) == 1 else MIXED if found else None


def labels_of(config: Mapping[str, Any] | None) -> Labels | None:
    """G, F, structure and dims of an engine config in the paper's words (engine.labels); None for an external
    result, which has no config."""
    return describe(dict(config)) if config else None


def coverage_reason(kind: str, slug: str, frames: int | None, frames_total: int | None) -> str | None:
    """Why a result does not count for a board: it covers fewer frames than its sequence has."""
    if frames is None or frames_total is None or frames >= frames_total:
        return None
    what = "trajectory has" if kind == SubmissionKind.EXTERNAL else "ran"
    return f"{what} {frames} of {frames_total} frames on {slug}"


@dataclass(slots=True)  # 10,000 per board: a frozen dataclass sets each field the slow way
class Entry:
    """A run on a built board: who it is, what it ran and how each of the board's sequences ended; its numbers
    are row `index` of the board's metric arrays."""

    index: int
    run_id: int
    submission_id: int
    method_name: str
    kind: str
    labels: Labels | None  # None: an external result
    created_at: datetime
    sequence_status: dict[str, str]  # slug -> engine.results.SequenceStatus
    failed: tuple[str, ...]  # the sequences that failed or diverged, in the board's order
    protocol: str
    hardware: str
    plugins: str | None  # the F and G plugins its results ran with ("field:kplanes 0.1.0"), MIXED, None: built-ins
    config_digest: str | None  # the resolved config's sha256: runs sharing it (and hardware) are repeats
    protocol_changes: tuple[str, ...]  # the protocol keys its config changes against the track
    short: tuple[str, ...]  # the results that cover too few frames (coverage_reason)
    # who made the method, as stored: the view shows it as server.runs.method_view lets visitors see it
    visibility: str
    submitter: str
    authors: str
    paper_url: str | None
    code_url: str | None

    @property
    def complete(self) -> bool:
        return not self.failed

    @property
    def official(self) -> bool:
        return not self.protocol_changes and not self.short

    def unofficial_reasons(self) -> list[str]:
        changed = [f"changes {', '.join(self.protocol_changes)}"] if self.protocol_changes else []
        return [*changed, *self.short]


@dataclass
class Board:
    """A scenario's (or one sequence's) runs on one track and, per catalog metric, a [runs, sequences] array of
    their values (NaN where a sequence did not succeed or has no value)."""

    spec: ScenarioSpec
    sequence: str | None
    track: str
    entries: list[Entry]  # by run id
    run_ids: Sequence[int] | None = None  # built from these runs only (server.boards.state, a page's rows)
    _values: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    _means: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    @property
    def sequences(self) -> list[str]:
        return board_sequences(self.spec, self.sequence)

    def load(self, session: Session, keys: Sequence[str]) -> None:
        """Read the metrics of `keys` not read yet (one query for all of them)."""
        missing = [k for k in keys if k not in self._values]
        if missing:
            self._values.update(read_metrics(session, self, missing))

    def values(self, key: str) -> np.ndarray:
        """[runs, sequences] of one loaded metric."""
        return self._values[key]

    def means(self, key: str) -> np.ndarray:
        """Per entry, the metric's mean over the board's sequences; NaN for an incomplete run, or where any
        sequence lacks a finite value."""
        found = self._means.get(key)
        if found is None:
            found = ranking.mean_array(self.values(key))
            self._means[key] = found
        return found

    def per_sequence(self, entry: Entry, keys: Sequence[str]) -> dict[str, dict[str, float | None]]:
        columns = {k: self.values(k)[entry.index].tolist() for k in keys}
        return {
            slug: {k: None if math.isnan(columns[k][j]) else columns[k][j] for k in keys}
            for j, slug in enumerate(self.sequences)
        }


def board_sequences(spec: ScenarioSpec, sequence: str | None) -> list[str]:
    return [sequence] if sequence else [s.slug for s in spec.sequences]


def _scenario_id(spec: ScenarioSpec):
    scenario = models.Scenario.__table__
    return select(scenario.c.id).where(scenario.c.slug == spec.slug).scalar_subquery()


def _on_boards(run, sub, track: str) -> list:
    """The runs a board may show: current, finished, public or anonymous (a private run enters when published),
    submitted to the board's track."""
    return [
        run.c.is_current.is_(True),
        run.c.status.in_(RANKED),
        sub.c.visibility.in_(ON_BOARDS),
        sub.c.track == track,
    ]


# the config keys the board's labels read (labels_of), each a JSON path into submission.config
LABEL_PATHS = {
    "field_type": ("field", "type"),
    "structure": ("field", "structure"),
    "feature_dim": ("field", "feature_dim"),
    "levels": ("field", "levels"),
    "renderer_type": ("renderer", "type"),
}


def runs_query(spec: ScenarioSpec, track: str, run_ids: Sequence[int] | None = None) -> Select:
    """The scenario's runs on `track` that a board may show (those of `run_ids` only, where given), by id: who
    ran, what, and the config's labels."""
    run, sub = models.Run.__table__, models.Submission.__table__
    token, user = models.ApiToken.__table__, models.User.__table__
    config = type_coerce(sub.c.config, JSON)
    return (
        select(
            run.c.id.label("run_id"),
            run.c.submission_id,
            sub.c.method_name,
            sub.c.kind,
            sub.c.created_at,
            sub.c.visibility,
            user.c.name.label("submitter"),
            sub.c.authors,
            sub.c.paper_url,
            sub.c.code_url,
            sub.c.config_sha256,
            sub.c.protocol_changes,
            *(config[path].as_string().label(name) for name, path in LABEL_PATHS.items()),
        )
        .select_from(
            run.join(sub, sub.c.id == run.c.submission_id)
            .join(token, token.c.id == sub.c.token_id)
            .join(user, user.c.id == token.c.user_id)
        )
        .where(sub.c.scenario_id == _scenario_id(spec), *_on_boards(run, sub, track), *_among(run, run_ids))
        .order_by(run.c.id)
    )


def _among(run, run_ids: Sequence[int] | None) -> list:
    if run_ids is None:
        return []
    if isinstance(run_ids, range):  # a full rebuild's chunk
        return [run.c.id >= run_ids.start, run.c.id < run_ids.stop]
    return [run.c.id.in_(list(run_ids))]


# the columns of results_query before the metrics
RESULT_COLUMNS = ("run_id", "slug", "status", "protocol", "hardware", "plugins", "frames", "frames_total")


def results_query(
    spec: ScenarioSpec, sequence: str | None, track: str, columns: Sequence[str], run_ids: Sequence[int] | None = None
) -> Select:
    """One row per stored result of those runs on the board's sequences: RESULT_COLUMNS, then the metric
    `columns`, by run id and then in the scenario's sequence order."""
    run, sub = models.Run.__table__, models.Submission.__table__
    result, seq = models.SequenceResult.__table__, models.Sequence.__table__
    return (
        select(
            result.c.run_id,
            seq.c.slug,
            result.c.status,
            result.c.protocol,
            result.c.hardware,
            result.c.plugins,
            result.c.frames,
            result.c.frames_total,
            *(result.c[name] for name in columns),
        )
        .select_from(
            result.join(seq, seq.c.id == result.c.sequence_id)
            .join(run, run.c.id == result.c.run_id)
            .join(sub, sub.c.id == run.c.submission_id)
        )
        .where(seq.c.scenario_id == _scenario_id(spec), seq.c.slug.in_(board_sequences(spec, sequence)))
        .where(*_on_boards(run, sub, track), *_among(run, run_ids))
        .order_by(result.c.run_id, seq.c.position)
    )


@lru_cache(maxsize=4096)
def _labels(field_type: Any, structure: Any, feature_dim: Any, levels: Any, renderer_type: Any) -> Labels | None:
    """labels_of the config keys the labels read (a board has few distinct methods)."""
    if field_type is None and renderer_type is None:
        return None  # an external result: no config
    field = {k: v for k, v in (("type", field_type), ("structure", structure)) if v is not None}
    if feature_dim is not None and levels is not None:
        field |= {"feature_dim": feature_dim, "levels": levels}
    return labels_of({"field": field, "renderer": {} if renderer_type is None else {"type": renderer_type}})


def build_board(
    session: Session,
    spec: ScenarioSpec,
    sequence: str | None,
    track: str,
    keys: Sequence[str] | None = None,
    run_ids: Sequence[int] | None = None,
) -> Board:
    """The runs of a scenario's board (means over all its sequences) or of one of its sequences on `track`
    (of `run_ids` only, where given), with the layout's metrics (or `keys`) read: a run is on it when it has a
    stored result on every board sequence."""
    wanted = board_sequences(spec, sequence)
    keys = [c.metric.key for c in spec.columns] if keys is None else list(keys)
    results = session.execute(results_query(spec, sequence, track, keys, run_ids)).all()
    spans: dict[int, tuple[int, int]] = {}  # run id -> its rows [start, stop), in the board's sequence order
    for i, row in enumerate(results):
        spans[row.run_id] = (spans.get(row.run_id, (i, i))[0], i + 1)

    entries: list[Entry] = []
    starts: list[int] = []  # per entry, its first result row
    for row in session.execute(runs_query(spec, track, run_ids)):
        start, stop = spans.get(row.run_id, (0, 0))
        if stop - start != len(wanted):  # a board sequence not run (not selected, or cancelled): not on it
            continue
        mine = results[start:stop]
        ran = [r for r in mine if r.status == SequenceStatus.SUCCEEDED]
        short = (coverage_reason(row.kind, r.slug, r.frames, r.frames_total) for r in ran)
        starts.append(start)
        entries.append(
            Entry(
                index=len(entries),
                run_id=row.run_id,
                submission_id=row.submission_id,
                method_name=row.method_name,
                kind=row.kind,
                # shared by the runs of one method: read, never changed
                labels=_labels(row.field_type, row.structure, row.feature_dim, row.levels, row.renderer_type),
                created_at=row.created_at,
                sequence_status={r.slug: r.status for r in mine},
                failed=()
                if len(ran) == len(mine)
                else tuple(r.slug for r in mine if r.status != SequenceStatus.SUCCEEDED),
                protocol=protocol_of([r.protocol for r in ran]),
                hardware=hardware_of([r.hardware for r in ran]),
                plugins=plugins_of([r.plugins for r in ran]),
                config_digest=row.config_sha256,
                protocol_changes=tuple(row.protocol_changes or ()),
                short=tuple(reason for reason in short if reason),
                visibility=row.visibility,
                submitter=row.submitter,
                authors=row.authors,
                paper_url=row.paper_url,
                code_url=row.code_url,
            )
        )
    board = Board(spec, sequence, track, entries, run_ids=run_ids)
    board._values.update(_arrays(results, len(RESULT_COLUMNS), keys, np.array(starts, dtype=np.int64), len(wanted)))
    return board


def _arrays(
    results: Sequence[Any], first: int, keys: Sequence[str], starts: np.ndarray, sequences: int
) -> dict[str, np.ndarray]:
    """{key: [entries, sequences]} of the values in columns first.. of the result rows; entry e's sequences are
    rows starts[e] .. starts[e] + sequences. NaN where a sequence did not succeed or has no value."""
    values = np.array([r[first:] for r in results], dtype=np.float64).reshape(len(results), len(keys))  # None: NaN
    succeeded = np.array([r.status == SequenceStatus.SUCCEEDED for r in results], dtype=bool)
    rows = starts[:, None] + np.arange(sequences)[None, :]  # [entries, sequences]
    table = values[rows]  # [entries, sequences, keys]
    table[~succeeded[rows][:, :, None] | ~np.isfinite(table)] = math.nan
    return {key: np.ascontiguousarray(table[:, :, k]) for k, key in enumerate(keys)}


def read_metrics(session: Session, board: Board, keys: Sequence[str]) -> dict[str, np.ndarray]:
    """{key: [runs, sequences]} of more metrics for a built board's entries (NaN unless the sequence
    succeeded)."""
    results = session.execute(results_query(board.spec, board.sequence, board.track, keys, board.run_ids)).all()
    first_row: dict[int, int] = {}
    for i, row in enumerate(results):
        first_row.setdefault(row.run_id, i)
    starts = np.array([first_row[e.run_id] for e in board.entries], dtype=np.int64)
    return _arrays(results, len(RESULT_COLUMNS), keys, starts, len(board.sequences))
