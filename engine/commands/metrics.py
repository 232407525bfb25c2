"""`nerfslam eval`: score a trajectory (and a mesh) from any RGB-D SLAM system against a sequence's ground truth."""

from __future__ import annotations

import json
import math
from pathlib import Path

from engine.metrics.catalog import ALIGNMENTS, Alignment


def register(sub) -> None:
    """Add the `eval` subcommand to the `nerfslam` parser."""
    parser = sub.add_parser(
        "eval",
        help="evaluate a trajectory and a mesh against ground truth",
        description="Print ATE and reconstruction metrics of a trajectory (TUM or Replica traj.txt, OpenCV "
        "camera axes) and optionally a mesh against the sequence's ground truth.",
    )
    parser.add_argument("--dataset", type=Path, help="sequence directory (any supported format); required")
    parser.add_argument("--trajectory", type=Path, help="estimated trajectory file; required")
    parser.add_argument("--mesh", type=Path, help="reconstructed mesh (PLY/OBJ, world frame, metres)")
    parser.add_argument("--gt-mesh", type=Path, help="ground-truth mesh (default: where the format keeps it)")
    parser.add_argument(
        "--mode",
        choices=("points", "surface"),
        default="points",
        help="distance to the other mesh's samples (the published protocol) or to its exact surface",
    )
    parser.add_argument(
        "--protocol",
        choices=("paper", "symmetric"),
        help="paper: cull the reconstruction only and score it against the ground truth as released (the paper's "
        "numbers); symmetric: cull both with the same views (sequences that see part of a room); default: that of "
        "the sequence's scenarios, symmetric for a generated scene, else paper (printed); docs/protocol.md",
    )
    parser.add_argument(
        "--align",
        choices=ALIGNMENTS,
        help="how ATE aligns the estimate: se3 (the benchmark's, default), sim3 (with scale, for monocular "
        "systems), none (as given); evo_ape's -a, -as and no flag",
    )
    parser.add_argument(
        "--align-origin",
        action="store_true",
        help="move the estimate rigidly so its first pose is the ground truth's, instead of a fit (--align none)",
    )
    parser.add_argument("--plot", type=Path, metavar="DIR", help="write trajectory.svg and ate_error.svg here")
    parser.add_argument(
        "--save-results", type=Path, metavar="FILE", help="write the results (JSON) for `nerfslam eval table`"
    )
    commands = parser.add_subparsers(dest="eval_command", metavar="[table]")
    table = commands.add_parser("table", help="tabulate results files of --save-results side by side (as evo_res)")
    table.add_argument("files", type=Path, nargs="+", metavar="FILE")
    table.set_defaults(func=run_table)
    parser.add_argument("--no-icp", dest="icp", action="store_false", help="skip ICP pre-alignment of the mesh")
    parser.add_argument("--no-cull", dest="cull", action="store_false", help="compare the meshes uncut")
    parser.add_argument("--samples", type=int, default=200_000, help="surface samples per mesh (default 200000)")
    parser.add_argument("--json", type=Path, help="also write the metrics as JSON here")
    parser.set_defaults(func=run_eval)


def run_eval(args) -> int:
    """Handler of `nerfslam eval`: print the metrics table, write JSON if asked."""
    from engine.errors import UserError
    from engine.data import open_sequence
    from engine.metrics.evaluate import (
        format_metrics_table,
        load_trajectory_for,
        score_reconstruction,
        score_trajectory,
    )

    from engine.metrics.reports import chosen_protocol, save_results, write_plots

    for flag, value in (("--dataset", args.dataset), ("--trajectory", args.trajectory)):
        if value is None:
            raise UserError(f"{flag} is required (or `nerfslam eval table FILE...` to tabulate saved results)")
    if args.align_origin and args.align not in (None, "none"):
        raise UserError(f"--align-origin replaces the --align {args.align} fit; leave --align out or give none")
    align: Alignment = args.align or ("none" if args.align_origin else "se3")
    sequence = open_sequence(args.dataset)
    try:
        trajectory, frame_indices = load_trajectory_for(sequence, args.trajectory)
        scored = score_trajectory(sequence, trajectory, frame_indices, align, args.align_origin)
    except ValueError as exc:  # every bad input (incl. DatasetError) is a ValueError naming its cause
        raise UserError(str(exc)) from None
    metrics = dict(scored.metrics)
    print(f"{sequence.name} ({sequence.format}): {len(frame_indices)} of {len(sequence)} frames in the trajectory")
    print(f"ATE aligned by {align}" + (" from the first pose" if args.align_origin else ""))
    protocol = None
    mesh_error = None
    if args.mesh is not None:
        protocol, why = chosen_protocol(sequence, args.protocol)
        print(
            f"reconstruction scored with the {protocol} protocol: {why}"
        )  # scored on its own: a mesh that cannot be scored leaves the trajectory's numbers
        try:
            metrics.update(
                score_reconstruction(
                    sequence,
                    args.mesh,
                    scored.frames,
                    protocol=protocol,
                    gt_mesh=args.gt_mesh,
                    cull=args.cull,
                    icp=args.icp,
                    mode=args.mode,
                    n_samples=args.samples,
                ).metrics
            )
        except ValueError as exc:
            mesh_error = str(exc)
    print(format_metrics_table(metrics))
    if args.mesh is not None and mesh_error is None and not args.cull:
        print("the meshes were compared uncut (--no-cull)")
    ate = scored.ate
    if args.plot is not None:
        gt_xyz = scored.ground_truth[ate.valid, :3, 3]
        written = write_plots(args.plot, sequence.name, gt_xyz, ate.aligned, scored.frames[ate.valid], ate.errors)
        print("plots: " + ", ".join(str(p) for p in written))
    if args.save_results is not None:
        options = {"align": align, "align_origin": args.align_origin, "protocol": protocol, "mode": args.mode}
        metrics_saved = {**metrics, "ate_std_cm": ate.std_cm}
        save_results(
            args.save_results,
            sequence=sequence,
            trajectory=args.trajectory,
            mesh=args.mesh,
            options={**options, "icp": args.icp, "cull": args.cull, "samples": args.samples},
            metrics=metrics_saved,
            frames=scored.frames[ate.valid],
            errors_m=ate.errors,
        )
        print(f"results: {args.save_results}")
    if args.json is not None:
        finite = {k: (v if math.isfinite(v) else None) for k, v in metrics.items()}
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(finite, indent=2) + "\n")
    if mesh_error is not None:
        raise UserError(f"no reconstruction metrics: {mesh_error}")
    return 0


def run_table(args) -> int:
    """Handler of `nerfslam eval table`: one row per results file."""
    from engine.metrics.reports import format_results_table, read_results

    print(format_results_table([(str(path), read_results(path)) for path in args.files]))
    return 0
