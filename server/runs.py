"""Submissions and runs: create (engine config or external uploads) and their read views.

These functions never commit; the caller's transaction does, and only then is the run enqueued
(`Services.enqueue`), so a worker never sees a run that is not in the database. Cancel and rerun are
transitions of server/lifecycle.py.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from datetime import datetime, timedelta

from sqlalchemy import ColumnElement, or_, select, true
from sqlalchemy.orm import Session, joinedload, selectinload

from server import datasets, lifecycle, models, plugins, quotas
from server.configs import ConfigInvalid, check_budget, config_digest, resolve_config, track_changes
from server.db import utcnow
from server.errors import Conflict, NotFound
from server.lifecycle import SequenceActivity, TaskStatus, Visibility
from server.redact import relative
from server.scenarios import Manifest, ScenarioSpec
from server.schemas import MethodInfo, RunActionOut, RunCreate, RunOut, SequenceProgressOut, SubmissionKind
from server.settings import Hardware, Settings

if TYPE_CHECKING:
    from engine.config import ExperimentConfig


def scenario_spec(manifest: Manifest, slug: str) -> ScenarioSpec:
    spec = manifest.get(slug)
    if spec is None:
        raise NotFound(f"unknown scenario {slug!r}; known: {', '.join(s.slug for s in manifest.scenarios)}")
    return spec


def select_sequences(session: Session, settings: Settings, spec: ScenarioSpec, wanted: list[str] | None) -> list[str]:
    """The requested sequences in scenario order, each checked to exist and to have its data available."""
    slugs = [s.slug for s in spec.sequences]
    wanted = slugs if wanted is None else wanted
    for slug in wanted:
        if slug not in slugs:
            raise NotFound(f"scenario {spec.slug!r} has no sequence {slug!r}; its sequences: {', '.join(slugs)}")
    twice = sorted({slug for slug in wanted if wanted.count(slug) > 1})
    if twice:
        raise ConfigInvalid(
            [
                {
                    "loc": ["body", "sequences"],
                    "field": "sequences",
                    "msg": f"{', '.join(twice)} listed twice; name each sequence once",
                    "type": "value_error",
                }
            ]
        )
    for slug in wanted:
        if datasets.sequence_dir(session, settings, spec, slug) is None:
            raise NotFound(
                f"dataset {spec.dataset!r} is not registered or lacks sequence {slug!r}: "
                f"run `nerfslam datasets register {spec.dataset} /path/to/root` (or POST /api/v1/datasets)"
            )
    return [slug for slug in slugs if slug in wanted]


def sequence_bounds(spec: ScenarioSpec, sequences: list[str], experiment: ExperimentConfig) -> list[tuple[str, Any]]:
    """The scene box each selected sequence will run in, where it is known before the run: the config's
    `bound`, else the sequence's published box (engine.data.bounds), else for a synthetic scenario the box
    of the largest room the generator makes. Sequences without any are left out here; the worker checks
    them once their box is estimated from the depth (engine.slam.loop.run_sequence's max_model_bytes)."""
    from engine.data.bounds import published_bound
    from engine.data.synthetic.scene import largest_room_box
    from engine.slam.bounds import MARGIN_M

    if experiment.bound is not None:
        return [(slug, experiment.bound) for slug in sequences]
    if spec.synthetic is not None:
        return [(slug, largest_room_box(MARGIN_M).tolist()) for slug in sequences]
    found = []
    for slug in sequences:
        seq = spec.sequence(slug)
        bound = None if seq is None else published_bound(spec.dataset, seq.path)
        if bound is not None:
            found.append((slug, bound))
    return found


def resolve_checked(
    settings: Settings, spec: ScenarioSpec, sequences: list[str], body: RunCreate, session: Session
) -> ExperimentConfig:
    """The resolved config of a submission, validated once, then checked against the worker's memory budget
    on its sequences and against the plugins the workers have reported (server.plugins)."""
    experiment = resolve_config(body.preset, body.config, body.overrides)
    check_budget(experiment, sequence_bounds(spec, sequences, experiment), settings.max_model_gb)
    plugins.check_builds(experiment)
    plugins.check_reported(session, experiment.model_dump(mode="json"))
    return experiment


def _track_problem(message: str) -> ConfigInvalid:
    return ConfigInvalid([{"loc": ["body", "track"], "field": "track", "msg": message, "type": "value_error"}])


def choose_track(spec: ScenarioSpec, preset: str | None, asked: str | None) -> str:
    """The track a submission competes in (docs/protocol.md, "Tracks"): the one asked for; else the scenario's
    default track where the submission uses its preset (or names none); else the track of its preset.
    ConfigInvalid (422, field `track`) for a track the scenario does not have, or one of another preset."""
    default = spec.track_specs[spec.default_track]
    if asked:
        track = asked
    elif preset is None or preset == default.preset:
        track = spec.default_track
    else:
        track = preset
    if track not in spec.tracks:
        raise _track_problem(
            f"{track!r} is not a track of scenario {spec.slug!r}; its tracks: {', '.join(spec.tracks)}"
            + ("" if asked else " (a submission of another preset competes on that preset's track; set track)")
        )
    if asked and preset and spec.track_specs[asked].preset != preset:
        raise _track_problem(
            f"a run competes on a track of its own preset: track {asked!r} runs preset "
            f"{spec.track_specs[asked].preset!r}, not {preset!r}; drop track, or set the preset you mean"
        )
    return track


def track_changes_of(spec: ScenarioSpec, track: str, experiment: ExperimentConfig) -> list[str]:
    """The protocol keys a resolved config changes against one of the scenario's tracks."""
    protocol = spec.track_specs[track]
    return track_changes(experiment, protocol.preset, protocol.overrides)


def resolve_hardware(settings: Settings, spec: ScenarioSpec, asked: Hardware | None = None) -> Hardware | None:
    """The worker kind a submission's runs go to: what it asks, else its scenario's, else the deployment's
    NERFSLAM_DEFAULT_HARDWARE; None: the kindless queue (docs/deploy.md)."""
    return asked or spec.hardware or settings.default_hardware


def _request_digest(payload: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()


def replayed_run(
    session: Session, token: models.ApiToken, key: str | None, payload: dict[str, Any]
) -> models.Run | None:
    """The current run of an earlier submission with this Idempotency-Key, or None if the key is new.

    Raises Conflict when the key was used for a different request.
    """
    if key is None:
        return None
    earlier = session.scalar(
        select(models.Submission).where(
            models.Submission.token_id == token.id, models.Submission.idempotency_key == key
        )
    )
    if earlier is None:
        return None
    if earlier.request_sha256 != _request_digest(payload):
        raise Conflict(f"Idempotency-Key {key!r} was already used for a different submission; use a new key")
    return next(r for r in earlier.runs if r.is_current)


def _new_submission(
    session: Session,
    settings: Settings,
    spec: ScenarioSpec,
    token: models.ApiToken,
    key: str | None,
    payload: dict[str, Any],
    visibility: Visibility | None,
    **fields: Any,
) -> models.Submission:
    quotas.check_new_run(session, settings, token.user)
    # with its sequences (the new run's tasks name them): one statement
    scenario = (
        session.execute(
            select(models.Scenario)
            .where(models.Scenario.slug == spec.slug)
            .options(joinedload(models.Scenario.sequences))
        )
        .unique()
        .scalar_one()
    )
    submission = models.Submission(
        scenario=scenario,
        token=token,  # the caller's token, its user loaded with it: the run's view reads them
        idempotency_key=key,
        request_sha256=_request_digest(payload),
        visibility=visibility or settings.default_visibility,
        **fields,
    )
    session.add(submission)
    submission.runs.append(lifecycle.new_run(1, lifecycle.selected_sequences(submission)))
    session.flush()
    return submission


def create_engine_run(
    session: Session, settings: Settings, manifest: Manifest, token: models.ApiToken, body: RunCreate, key: str | None
) -> tuple[models.Run, bool]:
    """Validate and store an engine submission with its first run; (run, created). A replayed key -> (run, False)."""
    payload = body.model_dump(mode="json")
    replay = replayed_run(session, token, key, payload)
    if replay is not None:
        return replay, False
    spec = scenario_spec(manifest, body.scenario)
    sequences = select_sequences(session, settings, spec, body.sequences)
    from engine.config import CONFIG_VERSION

    experiment = resolve_checked(settings, spec, sequences, body, session)
    config = experiment.model_dump(mode="json")
    track = choose_track(spec, body.preset, body.track)
    submission = _new_submission(
        session,
        settings,
        spec,
        token,
        key,
        payload,
        body.visibility,
        kind=SubmissionKind.ENGINE,
        method_name=body.method_name,
        description=body.description,
        authors=body.authors,
        paper_url=body.paper_url,
        code_url=body.code_url,
        preset=body.preset,
        overrides=body.overrides,
        track=track,
        protocol_changes=track_changes_of(spec, track, experiment),
        hardware=resolve_hardware(settings, spec, body.hardware),
        config=config,
        config_version=CONFIG_VERSION,
        config_sha256=config_digest(config),
        sequence_slugs=sequences,
    )
    return submission.runs[0], True


def create_external_run(
    session: Session,
    settings: Settings,
    spec: ScenarioSpec,
    token: models.ApiToken,
    fields: dict[str, str],
    sequences: list[str],
    key: str | None,
    payload: dict[str, Any],
    hardware: Hardware | None,
    track: str,
) -> models.Submission:
    """Store an external submission from its checked form fields (its files are attached by the caller) with its
    first run, scored on `hardware` (resolve_hardware: external runs ask for no kind of their own) and ranked on
    `track` (choose_track)."""
    visibility = fields.get("visibility", "").strip()
    return _new_submission(
        session,
        settings,
        spec,
        token,
        key,
        payload,
        Visibility(visibility) if visibility else None,
        kind=SubmissionKind.EXTERNAL,
        method_name=fields["method_name"].strip(),
        description=fields.get("description", ""),
        authors=fields.get("authors", "").strip(),
        paper_url=fields.get("paper_url", "").strip() or None,
        code_url=fields.get("code_url", "").strip() or None,
        sequence_slugs=sequences,
        hardware=hardware,
        track=track,
        protocol_changes=[],
    )


def visible_to(viewer: models.ApiToken | None) -> ColumnElement[bool]:
    """The WHERE clause of the runs (joined to their submission) a viewer may see: every run but private ones,
    plus their own user's private runs; an admin sees all. Lists, pages and reads use this one rule."""
    if viewer is not None and viewer.is_admin:
        return true()
    shown = models.Submission.visibility != Visibility.PRIVATE
    if viewer is None:
        return shown
    own = select(models.ApiToken.id).where(models.ApiToken.user_id == viewer.user_id)
    return or_(shown, models.Submission.token_id.in_(own))


def sees_all_of(submission: models.Submission, viewer: models.ApiToken | None) -> bool:
    """Whether the viewer is the submission's owner or an admin (who see it whatever its visibility)."""
    return viewer is not None and (viewer.is_admin or submission.token.user_id == viewer.user_id)


def can_see(run: models.Run, viewer: models.ApiToken | None) -> bool:
    """`visible_to` for one loaded run."""
    return run.submission.visibility != Visibility.PRIVATE or sees_all_of(run.submission, viewer)


def visible_run(session: Session, run_id: int, viewer: models.ApiToken | None) -> models.Run:
    """The run, or NotFound, as for a run that does not exist, when it is private to someone else."""
    run = get_run(session, run_id)
    if not can_see(run, viewer):
        raise NotFound(f"no run {run_id}")
    return run


# everything run_out reads, loaded with the run in five statements (the lazy loads were about twenty)
RUN_VIEW = (
    joinedload(models.Run.submission).options(
        joinedload(models.Submission.scenario), joinedload(models.Submission.token)
    ),
    selectinload(models.Run.tasks).joinedload(models.SequenceTask.sequence),
    selectinload(models.Run.results).joinedload(models.SequenceResult.sequence),
    selectinload(models.Run.progress).joinedload(models.Progress.sequence),
    selectinload(models.Run.actions).joinedload(models.RunAction.user),
)


def get_run(session: Session, run_id: int, options: Sequence[Any] = ()) -> models.Run:
    """The run (NotFound where there is none), with its relationships loaded as `options` say (RUN_VIEW)."""
    run = session.get(models.Run, run_id, options=options)
    if run is None:
        raise NotFound(f"no run {run_id}")
    return run


def method_info(submission: models.Submission, viewer: models.ApiToken | None = None) -> tuple[str | None, MethodInfo]:
    """The submitter's name and the method's authors and links as `viewer` may see them (method_view)."""
    return method_view(
        submission.visibility,
        submission.token.user.name,
        submission.authors,
        submission.paper_url,
        submission.code_url,
        sees_all_of(submission, viewer),
    )


def method_view(
    visibility: str, submitter: str, authors: str, paper_url: str | None, code_url: str | None, sees_all: bool
) -> tuple[str | None, MethodInfo]:
    """An anonymous run names neither its submitter nor its authors but to its owner and admins (`sees_all`);
    its links are the submitter's choice. The boards call this with stored columns, for every visitor alike."""
    hidden = visibility == Visibility.ANONYMOUS and not sees_all
    return (None if hidden else submitter), MethodInfo(
        authors="" if hidden else authors, paper_url=paper_url, code_url=code_url
    )


def waiting_for(session: Session, settings: Settings, manifest: Manifest, run: models.Run) -> str | None:
    """What a run with queued sequences waits for when no live worker (a heartbeat within NERFSLAM_LEASE_S;
    worker/presence.py) of its kind can read its scenario's dataset, or none of those has the plugins its config
    names; None when one can, or nothing is queued."""
    spec = manifest.get(run.submission.scenario.slug)
    if spec is None or not any(t.status == TaskStatus.QUEUED for t in run.tasks):
        return None
    kind = run.submission.hardware or settings.default_hardware
    live = session.scalars(
        select(models.WorkerHeartbeat).where(
            models.WorkerHeartbeat.last_seen >= utcnow() - timedelta(seconds=settings.lease_s),
            models.WorkerHeartbeat.kind.is_(None) if kind is None else models.WorkerHeartbeat.kind == kind,
        )
    ).all()
    reading = [worker for worker in live if spec.dataset in worker.datasets]
    if reading:
        return plugins.waiting_for_plugins(reading, plugins.needed(run.submission.config or {}), kind)
    return f"waiting for a {kind + ' ' if kind else ''}worker that can read dataset {spec.dataset!r}"


def seconds_per_frame(started: datetime | None, updated: datetime | None, frames_done: int) -> float | None:
    """A running sequence's pace so far: its time from the claim to its latest progress over its frames."""
    if started is None or updated is None or frames_done < 1 or updated <= started:
        return None
    return (updated - started).total_seconds() / frames_done


def run_eta(sequences: list[SequenceProgressOut]) -> float | None:
    """Seconds until a run's last frame: the slowest running sequence's own ETA, then the pending ones, each at
    the running ones' mean time per sequence, as many at once as run now. None while none runs (no pace yet)."""
    paced = [
        (q.eta_s, q.seconds_per_frame * q.total)  # (its ETA, its whole time at its pace)
        for q in sequences
        if q.eta_s is not None and q.seconds_per_frame is not None and q.total
    ]
    if not paced:
        return None
    pending = sum(q.status == SequenceActivity.PENDING for q in sequences)
    per_sequence = sum(whole for _, whole in paced) / len(paced)
    return max(eta for eta, _ in paced) + math.ceil(pending / len(paced)) * per_sequence


def run_out(
    run: models.Run,
    names: list[tuple[str, str]] | None = None,
    viewer: models.ApiToken | None = None,
    waiting: str | None = None,
) -> RunOut:
    """The API view of a run, as `viewer` may see it, with the status and progress of each of its sequences;
    `names` (server.redact.path_names) make the server's paths in its errors relative; `waiting` is
    waiting_for's."""
    names = names or []
    submission = run.submission
    submitter, method = method_info(submission, viewer)
    results = {r.sequence.slug: r for r in run.results}
    progress = {p.sequence.slug: p for p in run.progress}
    running = {t.sequence.slug: t for t in run.tasks if t.status == TaskStatus.RUNNING}
    sequences = []
    for slug in submission.sequence_slugs:
        if slug in results:
            error = relative(results[slug].error, names)
            sequences.append(SequenceProgressOut(sequence=slug, status=results[slug].status, error=error))
        elif slug in progress and slug in running:
            p = progress[slug]
            pace = seconds_per_frame(running[slug].started_at, p.updated_at, p.frames_done)
            sequences.append(
                SequenceProgressOut(
                    sequence=slug,
                    status=SequenceActivity.RUNNING,
                    frames_done=p.frames_done,
                    total=p.total,
                    stage=p.stage,
                    loss=p.loss,
                    ate_cm=p.ate_cm,
                    seconds_per_frame=pace,
                    eta_s=None if pace is None else max(0, p.total - p.frames_done) * pace,
                )
            )
        else:
            sequences.append(SequenceProgressOut(sequence=slug, status=SequenceActivity.PENDING))
    return RunOut(
        id=run.id,
        submission_id=submission.id,
        number=run.number,
        is_current=run.is_current,
        status=run.status,
        failure_reason=relative(run.failure_reason, names),
        cancel_requested=run.cancel_requested,
        claim_count=run.claim_count,
        scenario=submission.scenario.slug,
        kind=submission.kind,
        method_name=submission.method_name,
        description=submission.description,
        preset=submission.preset,
        overrides=submission.overrides,
        track=submission.track,
        official=not submission.protocol_changes,
        protocol_changes=submission.protocol_changes or [],
        visibility=submission.visibility,
        submitter=submitter,
        method=method,
        hardware=submission.hardware,
        waiting_for=waiting,
        queued_at=run.queued_at,
        started_at=run.started_at,
        finished_at=run.finished_at,
        sequences=sequences,
        eta_s=run_eta(sequences),
        actions=[
            RunActionOut(
                action=a.action, at=a.at, by_admin=a.as_admin, by=a.user.name if a.as_admin else None, detail=a.detail
            )
            for a in run.actions
        ],
        url=f"/api/v1/runs/{run.id}",
    )
