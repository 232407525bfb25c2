"""The worker's one job: claim one sequence of a run -> run (or evaluate) it -> persist -> settle the run.

A run is one Celery task per sequence (server/lifecycle.py's sequence tasks), so several workers share it.
Running and scoring a sequence is engine.pipeline's (`run_and_evaluate`, `evaluate_external`: the same
code as `nerfslam run`); every status change is server/lifecycle.py's. Safety against redelivery and dead
workers:
- claim: `lifecycle.claim`, a compare-and-set of the sequence's task `queued -> running` with a fresh claim
  token; a message whose claim fails (the sequence is running elsewhere, done, or its run finished) returns
  without touching anything;
- heartbeat: a thread extends the task's lease while its claim token still matches; if it no longer does (the
  sweeper gave the sequence to another worker) the engine is told to stop and nothing more is written;
- results: the sequence's files go to a folder unique to the claim, and its result and artifact rows are
  committed in the transaction whose compare-and-set closes the task (`lifecycle.release`), keyed (run,
  sequence), so a sequence is stored exactly once; that transaction also finishes the run when it held its
  last open sequence (`lifecycle.settle`);
- cancel: `should_stop` reads the run's cancel flag (and the claim) between frames.
"""

from __future__ import annotations

import logging
import math
import os
import shutil
import socket
import threading
import time
import traceback
import uuid
from pathlib import Path
from typing import Any

from celery.exceptions import SoftTimeLimitExceeded
from sqlalchemy import update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from engine.config import ExperimentConfig, trusted_config
from engine.pipeline import Evaluated
from engine.results import Progress, SequenceStatus, SequenceSummary
from server import datasets, lifecycle, models
from server.db import changed, session_scope, utcnow
from server.lifecycle import Claim, ClaimLost, RunStatus, TaskStatus
from server.scenarios import Manifest, ScenarioSpec
from server.schemas import SubmissionKind
from server.settings import Settings
from server.storage import ARTIFACT_KINDS, ArtifactStore, file_digest

log = logging.getLogger(__name__)
PROGRESS_EVERY_S = 0.5  # progress rows and the cancel check are throttled to this period
NOT_CLAIMED, CLAIM_LOST = "not-claimed", "claim-lost"  # what a task returns when it processed nothing


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


class Heartbeat(threading.Thread):
    """Extends the claim's lease every `period` seconds until stopped or the claim is lost."""

    def __init__(self, factory: sessionmaker[Session], claim: Claim, settings: Settings) -> None:
        super().__init__(daemon=True, name=f"heartbeat-run-{claim.run_id}-{claim.sequence}")
        self.factory, self.claim, self.settings = factory, claim, settings
        self.stopped = threading.Event()

    def run(self) -> None:
        while not self.stopped.wait(self.settings.heartbeat_s):
            try:
                if not lifecycle.extend_lease(self.factory, self.claim, self.settings.lease_s):
                    log.warning("run %s, sequence %s: claim lost; stopping", self.claim.run_id, self.claim.sequence)
                    return
            except Exception:  # a database hiccup: try again next period; the lease has slack for that
                log.exception("run %s: heartbeat failed", self.claim.run_id)


class RunMonitor:
    """The engine's on_progress / should_stop for one sequence: progress rows, cancel flag, lost claim."""

    def __init__(self, factory: sessionmaker[Session], claim: Claim, sequence_id: int) -> None:
        self.factory, self.claim, self.sequence_id = factory, claim, sequence_id
        self._last_write = self._last_check = 0.0
        self._stop = False
        self.cancelled = False

    def on_progress(self, progress: Progress) -> None:
        """engine.results.Progress -> the (run, sequence) progress row, at most every PROGRESS_EVERY_S
        (the last frame and every later stage always)."""
        now = time.monotonic()
        if now - self._last_write < PROGRESS_EVERY_S and progress.frames_done < progress.total:
            return
        self._last_write = now
        write_progress(
            self.factory,
            self.claim.run_id,
            self.sequence_id,
            frames_done=progress.frames_done,
            total=progress.total,
            stage=str(progress.stage),
            loss=_finite(progress.loss),
            ate_cm=_finite(progress.ate_cm),
        )

    def should_stop(self) -> bool:
        if self.claim.lost.is_set():
            return True
        now = time.monotonic()
        if not self._stop and now - self._last_check >= PROGRESS_EVERY_S:
            self._last_check = now
            self.cancelled = lifecycle.poll(self.factory, self.claim)
            self._stop = self.cancelled or self.claim.lost.is_set()
        return self._stop


def _finite(value: float | None) -> float | None:
    return float(value) if value is not None and math.isfinite(float(value)) else None


def write_progress(factory: sessionmaker[Session], run_id: int, sequence_id: int, **values: Any) -> None:
    """Upsert the progress row of (run, sequence)."""
    values["updated_at"] = utcnow()
    with session_scope(factory) as s:
        updated = changed(
            s,
            update(models.Progress)
            .where(models.Progress.run_id == run_id, models.Progress.sequence_id == sequence_id)
            .values(**values),
        )
    if updated == 0:
        try:
            with session_scope(factory) as s:
                s.add(models.Progress(run_id=run_id, sequence_id=sequence_id, **values))
        except IntegrityError:  # a concurrent first write; the next update lands on that row
            pass


# ---------------------------------------------------------------------------------------------------------
# the engine calls


def ensure_synthetic(settings: Settings, spec: ScenarioSpec, sequence_slug: str) -> Path:
    """A synthetic scenario's sequence folder, generated on first use (in a temporary folder, then renamed)."""
    from engine.data import find_sequences
    from engine.data.synthetic import generate_scene

    seq, synth = spec.sequence(sequence_slug), spec.synthetic
    if seq is None or synth is None:
        raise ValueError(f"scenario {spec.slug!r} has no synthetic sequence {sequence_slug!r}")
    final = settings.generated_root / spec.dataset / seq.path
    if not final.exists():
        tmp = final.with_name(f".{final.name}.tmp-{uuid.uuid4().hex}")
        tmp.mkdir(parents=True)
        generate_scene(
            tmp,
            kind=synth.kind,
            frames=synth.frames,
            width=synth.width,
            height=synth.height,
            seed=seq.seed,
            fmt=synth.format,
            progress=False,
        )
        try:
            tmp.rename(final)
        except OSError:  # another worker generated it first: theirs is identical (same seed)
            shutil.rmtree(tmp, ignore_errors=True)
    return find_sequences(final)[0]  # the replica layout keeps the scene one folder down, beside its mesh


def failed_result(slug: str, error: str, files: dict[str, Path]) -> Evaluated:
    """A sequence that raised: stored like any other result, its summary holding only the status and error."""
    summary = lifecycle.failed_summary(slug, error)
    return Evaluated(SequenceStatus.FAILED, error, summary, files)


# ---------------------------------------------------------------------------------------------------------
# persisting


def store_sequence_result(
    factory: sessionmaker[Session], store: ArtifactStore, claim: Claim, evaluated: Evaluated
) -> RunStatus | None:
    """Commit one sequence's result and artifact rows if the claim still holds (exactly once per (run,
    sequence)); the run's final status where this was its last open sequence, else None. The files go to the
    store first (a folder unique to the claim), so no committed row points at a file not there yet."""
    files = {kind: path for kind, path in evaluated.files.items() if kind in ARTIFACT_KINDS and path.exists()}
    for path in files.values():
        store.publish(str(path.relative_to(store.root)))
    with session_scope(factory) as s:
        run = lifecycle.release(s, claim, TaskStatus.DONE)
        s.add(
            models.SequenceResult(
                run_id=claim.run_id,
                sequence_id=claim.sequence_id,
                status=evaluated.status,
                error=evaluated.error,
                metrics=SequenceSummary.model_validate(evaluated.summary),
            )
        )
        for kind, path in files.items():
            s.add(
                models.Artifact(
                    run_id=claim.run_id,
                    sequence_id=claim.sequence_id,
                    kind=kind,
                    relpath=str(path.relative_to(store.root)),
                    bytes=path.stat().st_size,
                    sha256=file_digest(path),
                    content_type=ARTIFACT_KINDS[kind].content_type,
                )
            )
        s.flush()
        return lifecycle.settle(s, run)


def release_cancelled(factory: sessionmaker[Session], claim: Claim) -> RunStatus | None:
    """Close a sequence its worker stopped on a cancel request (nothing stored); the run's final status where
    no other sequence is still running."""
    with session_scope(factory) as s:
        return lifecycle.settle(s, lifecycle.release(s, claim, TaskStatus.CANCELLED))


# ---------------------------------------------------------------------------------------------------------
# the task body


def execute_sequence(
    settings: Settings,
    factory: sessionmaker[Session],
    manifest: Manifest,
    run_id: int,
    sequence: str,
    worker: str | None = None,
    task_id: int | None = None,
) -> str:
    """Claim and process one sequence of run `run_id` (its task `task_id`, where the message names it); returns
    the run's status after it (final where this was its last sequence), or NOT_CLAIMED / CLAIM_LOST."""
    claim = lifecycle.claim(factory, run_id, sequence, worker or worker_name(), settings.lease_s, task_id)
    if claim is None:
        log.info("run %s, sequence %s: not claimable (held elsewhere, done or cancelled); skipping", run_id, sequence)
        return NOT_CLAIMED
    heartbeat = Heartbeat(factory, claim, settings)
    heartbeat.start()
    try:
        final = _process(settings, factory, manifest, claim)
    except ClaimLost:
        return CLAIM_LOST
    finally:
        heartbeat.stopped.set()
    return final or RunStatus.RUNNING


def execute_run(settings: Settings, factory: sessionmaker[Session], manifest: Manifest, run_id: int) -> str:
    """Every queued sequence of a run, one after another in this process (what N workers share through the
    broker); the run's status at the end. The tests and bench/ call it to run a run without a worker."""
    for sequence in lifecycle.queued_tasks(factory, run_id):
        execute_sequence(settings, factory, manifest, run_id, sequence)
    with session_scope(factory) as s:
        return s.get_one(models.Run, run_id).status


def _process(settings: Settings, factory: sessionmaker[Session], manifest: Manifest, claim: Claim) -> RunStatus | None:
    store = ArtifactStore.from_settings(settings)
    slug = claim.sequence
    with session_scope(factory) as s:
        submission = s.get_one(models.Run, claim.run_id).submission
        spec = manifest.get(submission.scenario.slug)
        uploads = {(f.sequence.slug, f.kind): store.local(f.relpath) for f in submission.files}
        kind, config, version = submission.kind, submission.config, submission.config_version
        sequence_dir = None if spec is None else datasets.sequence_dir(s, settings, spec, slug)
    if spec is None:
        evaluated = failed_result(slug, f"scenario {submission.scenario.slug!r} left the manifest", {})
        return store_sequence_result(factory, store, claim, evaluated)
    monitor = RunMonitor(factory, claim, claim.sequence_id)
    out_dir = store.path(f"{store.run_sequence_relpath(claim.run_id, slug)}/{claim.token[:12]}")
    try:
        evaluated = _run_one(settings, spec, slug, sequence_dir, kind, config, version, uploads, out_dir, monitor)
    except SoftTimeLimitExceeded:
        evaluated = failed_result(slug, f"time limit of {settings.run_time_limit_s} s exceeded", {})
    if claim.lost.is_set():
        raise ClaimLost(f"run {claim.run_id}, sequence {slug} was given to another worker")
    if evaluated.status == SequenceStatus.CANCELLED:
        return release_cancelled(factory, claim)
    return store_sequence_result(factory, store, claim, evaluated)


def run_config(config: dict[str, Any], version: int | None, settings: Settings) -> ExperimentConfig:
    """A submission's engine config as this worker runs it: the stored config the API validated, trusted in its
    format version (engine.config.trusted_config), and where it names no `threads`, the worker's own
    (NERFSLAM_WORKER_THREADS), so two workers on one machine do not oversubscribe its cores."""
    resolved = trusted_config(config, version)
    if resolved.threads is None and settings.worker_threads is not None:
        resolved = resolved.model_copy(update={"threads": settings.worker_threads})
    return resolved


def _run_one(
    settings: Settings,
    spec: ScenarioSpec,
    slug: str,
    sequence_dir: Path | None,
    kind: str,
    config: dict | None,
    config_version: int | None,
    uploads: dict[tuple[str, str], Path],
    out_dir: Path,
    monitor: RunMonitor,
) -> Evaluated:
    """One sequence through engine.pipeline, with every failure turned into a stored 'failed' result carrying
    its error and traceback."""
    from engine.data import open_sequence
    from engine.pipeline import evaluate_external, run_and_evaluate

    try:
        if spec.synthetic is not None:
            sequence_dir = ensure_synthetic(settings, spec, slug)
        if sequence_dir is None:
            raise FileNotFoundError(f"dataset {spec.dataset!r} is no longer registered or lacks {slug!r}")
        sequence = open_sequence(sequence_dir)
        # metrics.json names it as the API and the boards do (a generated scene's folder is synth_<kind>_<seed>)
        sequence.name = slug
        if kind == SubmissionKind.EXTERNAL:
            return evaluate_external(
                sequence,
                uploads.get((slug, "mesh")),  # optional where the scenario has no ground-truth mesh
                uploads[(slug, "trajectory")],
                out_dir,
                protocol=spec.protocol,
                eval_samples=settings.eval_samples,
            )
        if config is None:
            raise ValueError(f"submission of run {monitor.claim.run_id} has no engine config")
        return run_and_evaluate(
            run_config(config, config_version, settings),
            sequence,
            out_dir,
            on_progress=monitor.on_progress,
            should_stop=monitor.should_stop,
            protocol=spec.protocol,
            eval_samples=settings.eval_samples,
            max_model_bytes=settings.max_model_gb * 1e9,
        )
    except (ClaimLost, SoftTimeLimitExceeded):
        raise
    except Exception as exc:
        log.exception("run %s, sequence %s failed", monitor.claim.run_id, slug)
        out_dir.mkdir(parents=True, exist_ok=True)
        log_path = out_dir / ARTIFACT_KINDS["log"].filename
        log_path.write_text(traceback.format_exc())
        return failed_result(slug, f"{type(exc).__name__}: {exc}", {"log": log_path})
