"""Run the rows of a paper table: find or generate the sequences, build each row's config, run every
(row, sequence) once through `engine.pipeline.run_and_evaluate` (Table 2: `engine.studies.init_row`), keep
each result in the output folder so a rerun with `resume` skips it, and report progress with an ETA.

Rows run locally, in parallel processes (`jobs`), or on a service (`via`: an executor registered under the
`nerfslam.paper_executors` entry-point group, which the service's package provides).
"""

from __future__ import annotations

import concurrent.futures
import json
import multiprocessing
import shutil
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, Protocol

from engine.config import load_config
from engine.errors import ConfigError, UserError
from engine.metrics.evaluate import EvalProtocol
from engine.paper.tables import Dataset, Row

EXECUTOR_GROUP = "nerfslam.paper_executors"  # name -> a class implementing RemoteExecutor
DEFAULT_ROOT = Path("datasets")  # where `nerfslam datasets fetch` unpacks: datasets/<dataset>/
RESULT_FILE = "result.json"  # per (row, sequence): the task and its summary, written last


@dataclass(frozen=True)
class SequenceRef:
    """A sequence a row runs on: the paper's slug, and its folder here (or on a service: path None)."""

    dataset: Dataset
    slug: str
    path: Path | None
    synthetic: bool = False


@dataclass(frozen=True, eq=False)  # one task is one object: results are keyed by it
class Task:
    """One run: a row's config on one sequence, its result kept in `out`."""

    run: str
    kind: str  # run | init
    sequence: SequenceRef
    config: dict[str, Any]
    out: Path

    @property
    def label(self) -> str:
        return f"{self.run} on {self.sequence.slug}"

    def identity(self) -> dict[str, Any]:
        """What a stored result must match to be reused by `resume`."""
        return {"run": self.run, "kind": self.kind, "sequence": self.sequence.slug, "config": self.config}


class RemoteExecutor(Protocol):
    """Runs tasks on a service and returns each one's summary (metrics.json), by task."""

    def __init__(self, url: str, token: str | None) -> None: ...

    def run(self, tasks: list[Task], report: Callable[[Task, dict[str, Any]], None]) -> None: ...


# ------------------------------------------------------------------------------------------ the sequences


class MissingSequences(UserError):
    """The paper's sequences are not in any dataset root: which, and how to get them."""


def fetch_hint(dataset: Dataset) -> str:
    if dataset.name == "scannet":
        return (
            "ScanNet needs a signed terms-of-use form: `nerfslam datasets fetch scannet` prints the steps; "
            "unpack its scenes under ./datasets/scannet/"
        )
    return f"get them with `nerfslam datasets fetch {dataset.name}` (unpacks into ./datasets/{dataset.name}/)"


def find_sequences(needed: dict[Dataset, tuple[str, ...]], roots: list[Path]) -> dict[tuple[str, str], SequenceRef]:
    """The folders of the needed sequences (dataset -> slugs) under the roots (each searched a few levels
    deep by folder name); MissingSequences naming every absent one and the commands that get them."""
    from engine.data import find_sequences as sequence_folders

    search = [*roots] if roots else [DEFAULT_ROOT]
    found: dict[str, Path] = {}
    for root in search:
        if root.is_dir():
            for path in sequence_folders(root, max_depth=4):
                found.setdefault(path.name, path)
    refs: dict[tuple[str, str], SequenceRef] = {}
    missing: list[str] = []
    for dataset, slugs in needed.items():
        lost = []
        for slug, folder in dataset.sequences:
            if slug not in slugs:
                continue
            if folder in found:
                refs[(dataset.name, slug)] = SequenceRef(dataset, slug, found[folder])
            else:
                lost.append(folder)
        if lost:
            missing.append(f"  {dataset.title}: {', '.join(lost)}; {fetch_hint(dataset)}")
    if missing:
        where = ", ".join(str(r) for r in search)
        raise MissingSequences(
            f"the paper's sequences are not under {where}:\n"
            + "\n".join(missing)
            + "\nthen pass the folder with --dataset-root (for a service: `nerfslam datasets register NAME ROOT`), "
            "or run the same rows on synthetic stand-ins with --synthetic"
        )
    return refs


def synthetic_sequences(
    needed: dict[Dataset, tuple[str, ...]], root: Path, frames: int, size: tuple[int, int], count: int
) -> dict[Dataset, list[SequenceRef]]:
    """`count` synthetic stand-ins per needed dataset (engine.data.synthetic: 'lab' for Replica, 'practical'
    for NeuralRGBD and ScanNet), generated under root once and reused."""
    from engine.data.synthetic.generate import generate_scene

    out: dict[Dataset, list[SequenceRef]] = {}
    width, height = size
    for dataset in needed:
        kind = dataset.synthetic_kind
        refs = []
        for seed in range(count):
            name = f"synthetic-{kind}-{seed}"
            base = root / f"{kind}-{frames}f-{width}x{height}"
            folder = base / f"synth_{kind}_{seed}" if kind == "lab" else base / name
            if not folder.is_dir():
                if kind == "lab":
                    generate_scene(base, kind, frames, width, height, seed, "replica", progress=False)
                else:
                    generate_scene(folder, kind, frames, width, height, seed, "neuralrgbd", progress=False)
            refs.append(SequenceRef(dataset, name, folder, synthetic=True))
        out[dataset] = refs
    return out


# ------------------------------------------------------------------------------------------ the configs


def row_config(row: Row, preset: str, overrides: list[str]) -> dict[str, Any]:
    """The validated config of a row: the preset, the row's layer, then each `--set` override that is a key
    of this row's config (a tracking key does not apply to the explicit system's row, nor a grid key to the
    MLP): a table's rows are different systems and F, and one override list serves them all."""
    assert row.layer is not None
    kept = [o for o in overrides if _applies(row.layer, preset, o)]
    return load_config(preset, layers=[row.layer], overrides=kept).model_dump(mode="json")


def _applies(layer: dict, preset: str, override: str) -> bool:
    key = override.partition("=")[0].strip()
    try:
        load_config(preset, layers=[layer], overrides=[override])
    except ConfigError as exc:
        # the key, or a section above it that this row's system does not have (the explicit system's tracking)
        unknown = [
            p
            for p, m in exc.issues
            if (key == p or key.startswith(p + ".")) and ("unknown key" in m or "not a key" in m)
        ]
        if unknown and len(unknown) == len(exc.issues):
            return False
        raise
    return True


def check_overrides(rows: Iterable[Row], preset: str, overrides: list[str]) -> None:
    """Every override must be a key of at least one row (a typo is an error, not a silent no-op)."""
    layers = [r.layer for r in rows if r.layer is not None]
    for override in overrides:
        if not any(_applies(layer, preset, override) for layer in layers):
            raise ConfigError(
                [(override.partition("=")[0].strip(), "not a key of any row of this table; see docs/config.md")],
                source="overrides",
            )


# ---------------------------------------------------------------------------------------------- running


def stored_result(task: Task) -> dict[str, Any] | None:
    """The summary kept for this task, if it is there and was made by the same task (config included)."""
    path = task.out / RESULT_FILE
    if not path.is_file():
        return None
    try:
        kept = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if kept.get("task") != task.identity():
        return None
    return kept.get("summary")


def store_result(task: Task, summary: dict[str, Any]) -> None:
    task.out.mkdir(parents=True, exist_ok=True)
    partial = task.out / f".{RESULT_FILE}.partial"
    partial.write_text(json.dumps({"task": task.identity(), "summary": summary}, indent=1))
    partial.replace(task.out / RESULT_FILE)  # a result is there whole or not at all


def execute(
    kind: str, config: dict[str, Any], sequence_path: str, out: str, protocol: EvalProtocol, eval_samples: int
) -> dict:
    """One task, in this process or a child: the summary of run_and_evaluate (or of Table 2's fit)."""
    from engine.config import validate_config
    from engine.data import open_sequence

    validated = validate_config(config)
    sequence = open_sequence(Path(sequence_path))
    out_dir = Path(out)
    if out_dir.exists():
        shutil.rmtree(out_dir)  # a stale or interrupted run of this task: the pipeline writes a fresh one
    if kind == "init":
        from engine.studies import init_row

        fit = init_row(sequence, validated, validated.mapping.first_iters, 0)
        return {"sequence": sequence.name, "status": "succeeded", "psnr": fit.psnr, "depth_l1_cm": fit.depth_l1_cm,
                "time_s": fit.time_s}  # fmt: skip
    from engine.pipeline import run_and_evaluate
    from engine.results import write_summary

    outcome = run_and_evaluate(validated, sequence, out_dir, protocol=protocol, eval_samples=eval_samples)
    return json.loads(write_summary(outcome.summary))  # as metrics.json holds it


class Progress:
    """Prints one line per finished task: how many are done, its time and the ETA of the rest."""

    def __init__(self, total: int, jobs: int, stream=None) -> None:
        self.total, self.jobs = total, jobs
        self.stream = sys.stderr if stream is None else stream  # at call time: a test may have replaced it
        self.done = 0
        self.ran = 0  # tasks run in this invocation (the ETA is their mean wall time times the rest)
        self.started = time.monotonic()

    def finished(self, task: Task, summary: dict[str, Any], seconds: float | None, kept: bool = False) -> None:
        """One task done: `seconds` it took here (None: on a service), or `kept` from an earlier run."""
        self.done += 1
        self.ran += 0 if kept else 1
        took = (
            "kept from an earlier run"
            if kept
            else ("collected from the service" if seconds is None else f"{seconds:.1f} s")
        )
        elapsed = time.monotonic() - self.started
        left = self.total - self.done
        eta = "-" if not self.ran or not left else _duration(elapsed / self.ran * left)
        status = summary.get("status", "?")
        print(f"[{self.done}/{self.total}] {task.label}: {status}, {took}; ETA {eta}", file=self.stream, flush=True)


def _duration(seconds: float) -> str:
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def run_tasks(
    tasks: list[Task],
    *,
    resume: bool,
    jobs: int,
    protocol: EvalProtocol,
    eval_samples: int,
    via: str | None = None,
    token: str | None = None,
    stream=None,
) -> dict[Task, dict[str, Any]]:
    """Every task's summary: kept ones (with resume) read back, the others run and stored as they finish."""
    results: dict[Task, dict[str, Any]] = {}
    progress = Progress(len(tasks), jobs, stream)
    todo = []
    for task in tasks:
        kept = stored_result(task) if resume else None
        if kept is not None:
            results[task] = kept
            progress.finished(task, kept, None, kept=True)
        else:
            todo.append(task)
    if via is not None:
        executor = remote_executor(via, token)

        def report(task: Task, summary: dict[str, Any]) -> None:
            store_result(task, summary)
            results[task] = summary
            progress.finished(task, summary, None)

        executor.run(todo, report)
        return results
    if jobs <= 1:
        for task in todo:
            start = time.monotonic()
            summary = execute(task.kind, task.config, str(task.sequence.path), str(task.out), protocol, eval_samples)
            store_result(task, summary)
            results[task] = summary
            progress.finished(task, summary, time.monotonic() - start)
        return results
    context = multiprocessing.get_context("spawn")  # no fork of a process that holds torch threads
    with concurrent.futures.ProcessPoolExecutor(max_workers=jobs, mp_context=context) as pool:
        started: dict[concurrent.futures.Future, tuple[Task, float]] = {}
        for task in todo:
            future = pool.submit(
                execute, task.kind, task.config, str(task.sequence.path), str(task.out), protocol, eval_samples
            )
            started[future] = (task, time.monotonic())
        for future in concurrent.futures.as_completed(started):
            task, start = started[future]
            summary = future.result()
            store_result(task, summary)
            results[task] = summary
            progress.finished(task, summary, time.monotonic() - start)
    return results


def remote_executor(url: str, token: str | None) -> RemoteExecutor:
    """The executor that submits tasks to a service (registered by the service's package)."""
    hint = "--via needs the service's client: pip install 'nerfslam-bench[service]' (it registers the executor)"
    found = [e for e in entry_points(group=EXECUTOR_GROUP) if e.name == "service"]
    if not found:
        raise UserError(hint)
    try:
        executor = found[0].load()
    except ModuleNotFoundError as exc:  # registered, but the extra's packages are not installed
        raise UserError(f"{hint}; {exc.name} is missing") from None
    return executor(url, token)


__all__ = [
    "DEFAULT_ROOT",
    "MissingSequences",
    "RemoteExecutor",
    "SequenceRef",
    "Task",
    "check_overrides",
    "find_sequences",
    "row_config",
    "run_tasks",
    "stored_result",
    "synthetic_sequences",
]
