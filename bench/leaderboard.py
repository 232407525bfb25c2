"""The 15 F x G combinations on a synthetic lab and a synthetic practical sequence, as the paper's Tables 3 and 4.

Each combination runs `run_sequence` with the `quick` preset (F in the structure of the paper's
initialisation study), is evaluated by engine.metrics (ATE, Acc, Comp, Comp%) and printed with the
procedural PSNR / Depth L1, tracking and mapping ms and the wall time of the run. Prints, asserts nothing.

    .venv/bin/python bench/leaderboard.py --workdir /tmp/leaderboard [--frames 60 --width 160 --height 120]
        [--fields Dense Sparse] [--renderers "SDF(direct)"] [--scenarios lab] [--set key=value ...]
        [--jobs 2] [--rerun] [--seeds 919 1 2]

With --seeds every combination runs once per seed (only `seed` differs) and the board shows the mean over
the seeds, followed by each combination's ATE per seed, its mean and standard deviation: one run's ATE
moves with the seed on the synthetic lab loop (the spread is in docs/benchmarks.md), so close pairs are
ranked by the mean.

Every run writes its folder (trajectory, mesh, metrics.json, row.json) under WORKDIR/runs; a later call
prints the cached row instead of running again (--rerun forces it), so a board can be filled by several
calls and printed whole at the end.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import multiprocessing
import shutil
import statistics
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from engine.config import ConfigError, overrides_layer
from engine.data import open_sequence
from engine.data.synthetic.generate import generate_scene
from engine.grid import leaderboard_grid
from engine.pipeline import run_and_evaluate
from engine.slam.runtime import finite_mean

LAB_COLUMNS = [
    ("Acc.[cm]", "acc_cm"),
    ("Comp.[cm]", "comp_cm"),
    ("Comp.[%]", "comp_ratio"),
    ("ATE[cm]", "ate_cm"),
    ("PSNR[db]", "procedural_psnr"),
    ("DepthL1[cm]", "procedural_depth_l1_cm"),
    ("Track[ms]", "tracking_ms"),
    ("Map[ms]", "mapping_ms"),
    ("Wall[s]", "wall_s"),
]
# the practical board drops the speed columns (the paper's Table 4); the wall time stays for the record
PRACTICAL_COLUMNS = [c for c in LAB_COLUMNS if c[1] not in ("tracking_ms", "mapping_ms")]
PROGRESS_EVERY = 25  # frames between the progress lines of a run


def sequence_for(kind: str, args) -> Path:
    """The cached synthetic sequence of a scenario (generated once per workdir and size)."""
    folder = Path(args.workdir) / f"{kind}_{args.frames}_{args.width}x{args.height}"
    if kind == "lab":
        scene = folder / "synth_lab_0"
        if not scene.is_dir():
            generate_scene(folder, "lab", args.frames, args.width, args.height, 0, "replica")
        return scene
    if not (folder / "poses.txt").is_file():
        generate_scene(folder, "practical", args.frames, args.width, args.height, 0, "neuralrgbd")
    return folder


def entry_key(kind: str, entry, args) -> str:
    """The run folder name of one combination on one sequence; the config's hash keeps a changed preset or
    override from reusing an old row."""
    digest = hashlib.sha1(json.dumps(entry.config.model_dump(mode="json"), sort_keys=True).encode()).hexdigest()[:10]
    label = f"{kind}_{args.frames}_{args.width}x{args.height}__{entry.renderer}__{entry.field}__{digest}"
    return "".join(c if c.isalnum() or c in "._-" else "_" for c in label)


def run_entry(name: str, config, sequence_dir: Path, out_dir: Path, threads: int | None) -> dict:
    """One combination: run, evaluate, write the run folder (trajectory, mesh, metrics) and return its row."""
    if threads:  # the run sets torch's threads from its config (engine.process.configure_process)
        config = config.model_copy(update={"threads": threads})
    sequence = open_sequence(sequence_dir)
    start = time.perf_counter()

    def report(progress) -> None:  # a line per PROGRESS_EVERY frames: parallel runs cannot share one bar
        if (
            progress.stage == "tracking"
            and progress.frames_done % PROGRESS_EVERY
            and progress.frames_done < progress.total
        ):
            return
        ate = "-" if progress.ate_cm is None else f"{progress.ate_cm:.2f} cm"
        print(
            f"  {name}: {progress.stage}, frame {progress.frames_done}/{progress.total}, running ATE {ate}, "
            f"{time.perf_counter() - start:.0f} s",
            flush=True,
        )

    shutil.rmtree(out_dir, ignore_errors=True)  # a rerun replaces the folder of the earlier one
    # the service's composition (engine.pipeline), so these rows are the board's numbers
    # synthetic loops see part of a room: the symmetric protocol, as the service's synthetic scenarios
    outcome = run_and_evaluate(config, sequence, out_dir, on_progress=report, protocol="symmetric")
    row = outcome.summary.model_dump(mode="json", exclude_unset=True)
    row["wall_s"] = time.perf_counter() - start
    (out_dir / "row.json").write_text(json.dumps(row, indent=2))
    return row


def mean_row(runs: list[dict]) -> dict:
    """One row from the runs of several seeds: the mean of each metric over the runs where it is finite, and
    the status all runs share (else how many succeeded)."""
    row: dict = {}
    for key in runs[0]:
        values = [r.get(key) for r in runs]
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values if v is not None):
            row[key] = finite_mean([float(v) for v in values if v is not None])
    statuses = [r["status"] for r in runs]
    ok = statuses.count("succeeded")
    row["status"] = statuses[0] if len(set(statuses)) == 1 else f"{ok}/{len(runs)} succeeded"
    return row


def print_seed_spread(seeds: list[int], rows: list[tuple[str, str, list[dict]]]) -> None:
    """ATE [cm] of every combination per seed, with the mean and the sample standard deviation."""
    header = f"{'G':<13} {'F':<6} " + " ".join(f"{'seed ' + str(s):>11}" for s in seeds) + f" {'mean':>8} {'sd':>8}"
    print(f"\nATE[cm] per seed\n{header}\n{'-' * len(header)}")
    for g_label, f_label, runs in rows:
        values = [r.get("ate_cm") for r in runs]
        finite = [v for v in values if v is not None and math.isfinite(v)]
        mean = finite_mean(finite)
        sd = statistics.stdev(finite) if len(finite) > 1 else math.nan
        cells = " ".join(f"{'-':>11}" if v is None or not math.isfinite(v) else f"{v:>11.2f}" for v in values)
        print(f"{g_label:<13} {f_label:<6} {cells} {mean:>8.2f} {sd:>8.2f}")


def print_board(title: str, columns, rows: list[tuple[str, str, dict]]) -> None:
    header = f"{'G':<13} {'F':<6} " + " ".join(f"{name:>11}" for name, _ in columns) + "  status"
    print(f"\n{title}\n{header}\n{'-' * len(header)}")
    for g_label, f_label, row in rows:
        cells = []
        for _, key in columns:
            value = row.get(key)
            cells.append(f"{'-':>11}" if value is None or not math.isfinite(value) else f"{value:>11.2f}")
        print(f"{g_label:<13} {f_label:<6} " + " ".join(cells) + f"  {row['status']}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workdir", type=Path, required=True, help="sequences, run folders and cached rows")
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--width", type=int, default=160)
    parser.add_argument("--height", type=int, default=120)
    parser.add_argument("--fields", nargs="*", help="F labels to run: MLP Dense Sparse Tri. Fact. (default all)")
    parser.add_argument("--renderers", nargs="*", help="G labels: SDF(direct) SDF(density) SDF(surface) (default all)")
    parser.add_argument("--scenarios", nargs="*", default=["lab", "practical"], choices=["lab", "practical"])
    parser.add_argument("--set", dest="overrides", action="append", default=[], help="key=value over the preset")
    parser.add_argument("--jobs", type=int, default=1, help="runs at once, one torch thread each when > 1")
    parser.add_argument("--rerun", action="store_true", help="run again even where a cached row exists")
    parser.add_argument(
        "--seeds", nargs="+", type=int, help="run every combination once per seed; the board shows means"
    )
    args = parser.parse_args()
    seed_layers = [{"seed": seed} for seed in args.seeds] if args.seeds else [{}]

    # grids[k] is the board for the k-th seed; entry i is the same F x G in every one of them
    try:
        grids = [
            leaderboard_grid(
                "quick",
                overrides_layer(args.overrides),
                layer,
                fields=args.fields or None,
                renderers=args.renderers or None,
            )
            for layer in seed_layers
        ]
    except ConfigError as exc:  # a bad label or --set value: the usage line and the message, no traceback
        parser.error(str(exc))
    entries = grids[0]
    sequences = {kind: sequence_for(kind, args) for kind in args.scenarios}
    runs_dir = args.workdir / "runs"
    rows: dict[tuple[str, int, int], dict] = {}
    todo = []
    for kind in args.scenarios:
        for position in range(len(entries)):
            for k, grid in enumerate(grids):
                entry = grid[position]
                out_dir = runs_dir / entry_key(kind, entry, args)
                if (out_dir / "row.json").is_file() and not args.rerun:
                    rows[kind, position, k] = json.loads((out_dir / "row.json").read_text())
                    print(
                        f"[{kind}] {entry.renderer} {entry.field} seed {entry.config.seed}: cached in {out_dir}",
                        flush=True,
                    )
                else:
                    todo.append((kind, position, k, entry, out_dir))
    threads = 1 if args.jobs > 1 else None
    # spawn: a forked child would inherit the parent's torch thread pool state
    with ProcessPoolExecutor(max_workers=args.jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {
            pool.submit(
                run_entry,
                f"[{kind}] {entry.renderer} {entry.field} seed {entry.config.seed}",
                entry.config,
                sequences[kind],
                out_dir,
                threads,
            ): (kind, position, k, entry, out_dir)
            for kind, position, k, entry, out_dir in todo
        }
        for future in as_completed(futures):
            kind, position, k, entry, out_dir = futures[future]
            row = rows[kind, position, k] = future.result()
            print(
                f"[{kind}] {entry.renderer} {entry.field} seed {entry.config.seed}: ATE {row.get('ate_cm')}, "
                f"Acc {row.get('acc_cm')}, Comp% {row.get('comp_ratio')}, {row['wall_s']:.0f} s, {row['status']} "
                f"-> {out_dir}",
                flush=True,
            )
    seeds_text = f", mean of seeds {' '.join(map(str, args.seeds))}" if args.seeds and len(args.seeds) > 1 else ""
    for kind in args.scenarios:
        title = "Lab scenario (Table 3 layout)" if kind == "lab" else "Practical scenario (Table 4 layout)"
        runs = [(e.renderer, e.field, [rows[kind, i, k] for k in range(len(grids))]) for i, e in enumerate(entries)]
        print_board(
            f"{title}: {Path(sequences[kind]).name}, {args.frames} frames {args.width}x{args.height}, "
            "preset quick" + (f", overrides {' '.join(args.overrides)}" if args.overrides else "") + seeds_text,
            LAB_COLUMNS if kind == "lab" else PRACTICAL_COLUMNS,
            [(g, f, mean_row(per_seed)) for g, f, per_seed in runs],
        )
        if len(grids) > 1:
            print_seed_spread(args.seeds, runs)


if __name__ == "__main__":
    main()
