"""The worker's one job: claim a run -> run (or evaluate) each sequence -> persist -> finish.

This is the only place that calls the engine. Safety against redelivery and dead workers:
- claim: a compare-and-set `queued -> running` on the run row with a fresh claim token; a task whose claim
  fails (the run is running elsewhere, or finished) returns without touching anything;
- heartbeat: a thread extends the lease while the claim token still matches; if it no longer does (the
  sweeper gave the run to another worker) the engine is told to stop and nothing more is written;
- results: each sequence's files go to a folder unique to the claim, and its result and artifact rows are
  committed in one transaction keyed (run, sequence), after checking the claim, so a sequence is stored
  exactly once; a resumed run skips the sequences already stored;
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
from dataclasses import dataclass, field
from datetime import timedelta
from pathlib import Path
from typing import Any

from celery.exceptions import SoftTimeLimitExceeded
from sqlalchemy import func, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from server import datasets, models
from server.db import session_scope, utcnow
from server.scenarios import Manifest, ScenarioSpec
from server.settings import Settings
from server.storage import ARTIFACT_KINDS, ArtifactStore, file_digest

log = logging.getLogger(__name__)
PROGRESS_EVERY_S = 0.5  # progress rows and the cancel check are throttled to this period


class ClaimLost(Exception):
    """Another worker holds the run now (the sweeper requeued it); this one must stop writing."""


@dataclass
class Claim:
    run_id: int
    token: str
    worker: str
    lost: threading.Event = field(default_factory=threading.Event)


@dataclass
class Outcome:
    """What one sequence produced: a status, an error, metrics and the files written."""

    status: str  # succeeded | diverged | failed | cancelled
    error: str | None
    metrics: dict[str, Any]
    files: dict[str, Path]


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def claim_run(factory: sessionmaker[Session], run_id: int, worker: str, lease_s: float) -> Claim | None:
    """Compare-and-set the run from queued to running under a new claim token; None if someone else has it."""
    token, now = uuid.uuid4().hex, utcnow()
    with session_scope(factory) as s:
        claimed = s.execute(
            update(models.Run)
            .where(models.Run.id == run_id, models.Run.status == "queued", models.Run.cancel_requested.is_(False))
            .values(status="running", claim_token=token, worker=worker, claim_count=models.Run.claim_count + 1,
                    lease_expires_at=now + timedelta(seconds=lease_s),
                    started_at=func.coalesce(models.Run.started_at, now))
        ).rowcount
    return Claim(run_id, token, worker) if claimed == 1 else None


def extend_lease(factory: sessionmaker[Session], claim: Claim, lease_s: float) -> bool:
    """Extend the lease if the claim is still ours; False (and claim.lost set) otherwise."""
    with session_scope(factory) as s:
        held = s.execute(
            update(models.Run)
            .where(models.Run.id == claim.run_id, models.Run.claim_token == claim.token, models.Run.status == "running")
            .values(lease_expires_at=utcnow() + timedelta(seconds=lease_s))
        ).rowcount
    if held != 1:
        claim.lost.set()
    return held == 1


class Heartbeat(threading.Thread):
    """Extends the claim's lease every `period` seconds until stopped or the claim is lost."""

    def __init__(self, factory: sessionmaker[Session], claim: Claim, settings: Settings) -> None:
        super().__init__(daemon=True, name=f"heartbeat-run-{claim.run_id}")
        self.factory, self.claim, self.settings = factory, claim, settings
        self.stopped = threading.Event()

    def run(self) -> None:
        while not self.stopped.wait(self.settings.heartbeat_s):
            try:
                if not extend_lease(self.factory, self.claim, self.settings.lease_s):
                    log.warning("run %s: claim lost; stopping", self.claim.run_id)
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

    def on_progress(self, progress) -> None:
        """engine.results.Progress -> the (run, sequence) progress row, at most every PROGRESS_EVERY_S."""
        now = time.monotonic()
        if now - self._last_write < PROGRESS_EVERY_S and progress.frame + 1 < progress.total:
            return
        self._last_write = now
        write_progress(self.factory, self.claim.run_id, self.sequence_id, frame=progress.frame + 1,
                       total=progress.total, stage=progress.stage, loss=_finite(progress.loss),
                       ate_cm=_finite(progress.ate_cm))

    def should_stop(self) -> bool:
        if self.claim.lost.is_set():
            return True
        now = time.monotonic()
        if not self._stop and now - self._last_check >= PROGRESS_EVERY_S:
            self._last_check = now
            with session_scope(self.factory) as s:
                row = s.execute(select(models.Run.cancel_requested, models.Run.claim_token)
                                .where(models.Run.id == self.claim.run_id)).one()
            self.cancelled = bool(row.cancel_requested)
            if row.claim_token != self.claim.token:
                self.claim.lost.set()
            self._stop = self.cancelled or self.claim.lost.is_set()
        return self._stop


def _finite(value: float | None) -> float | None:
    return float(value) if value is not None and math.isfinite(float(value)) else None


def write_progress(factory: sessionmaker[Session], run_id: int, sequence_id: int, **values: Any) -> None:
    """Upsert the progress row of (run, sequence)."""
    values["updated_at"] = utcnow()
    with session_scope(factory) as s:
        changed = s.execute(
            update(models.Progress)
            .where(models.Progress.run_id == run_id, models.Progress.sequence_id == sequence_id).values(**values)
        ).rowcount
    if changed == 0:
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
    final = settings.generated_root / spec.dataset / seq.path
    if not final.exists():
        tmp = final.with_name(f".{final.name}.tmp-{uuid.uuid4().hex}")
        tmp.mkdir(parents=True)
        generate_scene(tmp, kind=synth.kind, frames=synth.frames, width=synth.width, height=synth.height,
                       seed=seq.seed, fmt=synth.format, progress=False)
        try:
            tmp.rename(final)
        except OSError:  # another worker generated it first: theirs is identical (same seed)
            shutil.rmtree(tmp, ignore_errors=True)
    return find_sequences(final)[0]  # the replica layout keeps the scene one folder down, beside its mesh


def run_engine_sequence(config: dict[str, Any], sequence_dir: Path, out_dir: Path, monitor: RunMonitor,
                        eval_samples: int) -> Outcome:
    """Run the engine on one sequence, evaluate it against ground truth and write its artifacts to out_dir."""
    from engine import run_sequence
    from engine.config import validate_config
    from engine.data import open_sequence
    from engine.metrics.evaluate import evaluate_run

    sequence = open_sequence(sequence_dir)
    result = run_sequence(validate_config(config), sequence, on_progress=monitor.on_progress,
                          should_stop=monitor.should_stop)
    if result.status == "cancelled":
        return Outcome("cancelled", None, {}, {})
    paths = result.write(out_dir)
    if result.status in ("succeeded", "diverged"):
        try:
            result.metrics = evaluate_run(sequence, result.trajectory, result.frame_indices, paths.get("mesh"),
                                          n_samples=eval_samples)
        except ValueError as exc:  # e.g. a diverged run's mesh that no camera sees: keep the run's numbers
            result.log.append(f"evaluation failed: {exc}")
        paths = result.write(out_dir)  # again, now with the metrics in metrics.json
    return Outcome(result.status, result.error, result.summary(), paths)


def evaluate_external_sequence(sequence_dir: Path, mesh: Path, trajectory: Path, out_dir: Path,
                               eval_samples: int) -> Outcome:
    """Score an uploaded mesh and trajectory with the same metrics as engine runs."""
    import json

    from engine.data import open_sequence
    from engine.metrics.evaluate import evaluate_run, load_trajectory_for

    sequence = open_sequence(sequence_dir)
    c2w, frames = load_trajectory_for(sequence, trajectory)
    metrics = evaluate_run(sequence, c2w, frames, mesh, n_samples=eval_samples)
    out_dir.mkdir(parents=True, exist_ok=True)
    files = {"mesh": out_dir / "mesh.ply", "trajectory_tum": out_dir / "trajectory.txt",
             "metrics": out_dir / "metrics.json"}
    shutil.copyfile(mesh, files["mesh"])
    shutil.copyfile(trajectory, files["trajectory_tum"])
    summary = {"sequence": sequence.name, "status": "succeeded", "error": None, **metrics}
    files["metrics"].write_text(json.dumps(summary, indent=2))
    return Outcome("succeeded", None, summary, files)


# ---------------------------------------------------------------------------------------------------------
# persisting


def store_sequence_result(factory: sessionmaker[Session], store: ArtifactStore, claim: Claim, sequence_id: int,
                          outcome: Outcome) -> None:
    """Commit one sequence's result and artifact rows if the claim still holds; exactly once per (run, sequence)."""
    with session_scope(factory) as s:
        run = s.scalar(select(models.Run).where(models.Run.id == claim.run_id).with_for_update())
        if run is None or run.claim_token != claim.token or run.status != "running":
            claim.lost.set()
            raise ClaimLost(f"run {claim.run_id} was given to another worker")
        s.add(models.SequenceResult(run_id=claim.run_id, sequence_id=sequence_id, status=outcome.status,
                                    error=outcome.error, metrics=outcome.metrics))
        for kind, path in outcome.files.items():
            if kind in ARTIFACT_KINDS and path.exists():
                s.add(models.Artifact(
                    run_id=claim.run_id, sequence_id=sequence_id, kind=kind,
                    relpath=str(path.relative_to(store.root)), bytes=path.stat().st_size, sha256=file_digest(path),
                    content_type=ARTIFACT_KINDS[kind][1],
                ))


def finish_run(factory: sessionmaker[Session], claim: Claim, status: str | None = None,
               reason: str | None = None) -> str | None:
    """Set the run's final status (given, or from its results) if the claim holds; returns it (None if lost)."""
    with session_scope(factory) as s:
        run = s.scalar(select(models.Run).where(models.Run.id == claim.run_id).with_for_update())
        if run is None or run.claim_token != claim.token or run.status != "running":
            return None
        if status is None:
            status, reason = final_status(run.submission.sequence_slugs, {r.sequence.slug: r for r in run.results})
        run.status, run.failure_reason, run.finished_at, run.lease_expires_at = status, reason, utcnow(), None
        return status


def final_status(wanted: list[str], results: dict[str, models.SequenceResult]) -> tuple[str, str | None]:
    """succeeded: every sequence succeeded; partial: some have numbers; failed: none has."""
    bad = [f"{slug}: {results[slug].status}" + (f" ({results[slug].error})" if results[slug].error else "")
           for slug in wanted if results[slug].status != "succeeded"]
    if not bad:
        return "succeeded", None
    with_numbers = [slug for slug in wanted if results[slug].status in ("succeeded", "diverged")]
    return ("partial" if with_numbers else "failed"), "; ".join(bad)


# ---------------------------------------------------------------------------------------------------------
# the task body


def execute_run(settings: Settings, factory: sessionmaker[Session], manifest: Manifest, run_id: int,
                worker: str | None = None) -> str:
    """Claim and process run `run_id`; returns its final status, or "not-claimed" / "claim-lost"."""
    claim = claim_run(factory, run_id, worker or worker_name(), settings.lease_s)
    if claim is None:
        log.info("run %s: not claimable (running elsewhere, finished or cancelled); skipping", run_id)
        return "not-claimed"
    heartbeat = Heartbeat(factory, claim, settings)
    heartbeat.start()
    try:
        return _process(settings, factory, manifest, claim)
    except ClaimLost:
        return "claim-lost"
    except SoftTimeLimitExceeded:
        status = finish_run(factory, claim, "failed", f"time limit of {settings.run_time_limit_s} s exceeded")
        return status or "claim-lost"
    finally:
        heartbeat.stopped.set()


def _process(settings: Settings, factory: sessionmaker[Session], manifest: Manifest, claim: Claim) -> str:
    store = ArtifactStore(settings.artifact_root)
    with session_scope(factory) as s:
        run = s.get(models.Run, claim.run_id)
        submission = run.submission
        spec = manifest.get(submission.scenario.slug)
        done = {r.sequence.slug for r in run.results}
        seq_ids = {seq.slug: seq.id for seq in submission.scenario.sequences}
        uploads = {(f.sequence.slug, f.kind): store.path(f.relpath) for f in submission.files}
        dirs = {slug: datasets.sequence_dir(s, settings, spec, slug) for slug in submission.sequence_slugs}
        kind, config = submission.kind, submission.config
    if spec is None:
        return finish_run(factory, claim, "failed", f"scenario {submission.scenario.slug!r} left the manifest") or "claim-lost"
    for slug in submission.sequence_slugs:
        if slug in done:
            continue  # stored by an earlier claim of this run
        monitor = RunMonitor(factory, claim, seq_ids[slug])
        if monitor.should_stop():
            break
        out_dir = store.path(f"{store.run_sequence_relpath(claim.run_id, slug)}/{claim.token[:12]}")
        outcome = _run_one(settings, spec, slug, dirs[slug], kind, config, uploads, out_dir, monitor)
        if outcome.status == "cancelled":
            break
        store_sequence_result(factory, store, claim, seq_ids[slug], outcome)
    if claim.lost.is_set():
        return "claim-lost"
    with session_scope(factory) as s:
        cancelled = s.scalar(select(models.Run.cancel_requested).where(models.Run.id == claim.run_id))
    if cancelled:
        return finish_run(factory, claim, "cancelled", "cancelled by request") or "claim-lost"
    return finish_run(factory, claim) or "claim-lost"


def _run_one(settings: Settings, spec: ScenarioSpec, slug: str, sequence_dir: Path | None, kind: str,
             config: dict | None, uploads: dict, out_dir: Path, monitor: RunMonitor) -> Outcome:
    """One sequence, with every failure turned into a stored 'failed' outcome carrying its error."""
    try:
        if spec.synthetic is not None:
            sequence_dir = ensure_synthetic(settings, spec, slug)
        if sequence_dir is None:
            raise FileNotFoundError(f"dataset {spec.dataset!r} is no longer registered or lacks {slug!r}")
        if kind == "external":
            return evaluate_external_sequence(sequence_dir, uploads[(slug, "mesh")], uploads[(slug, "trajectory")],
                                              out_dir, settings.eval_samples)
        return run_engine_sequence(config, sequence_dir, out_dir, monitor, settings.eval_samples)
    except (ClaimLost, SoftTimeLimitExceeded):
        raise
    except Exception as exc:
        log.exception("run %s, sequence %s failed", monitor.claim.run_id, slug)
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "log.txt").write_text(traceback.format_exc())
        return Outcome("failed", f"{type(exc).__name__}: {exc}", {}, {"log": out_dir / "log.txt"})
