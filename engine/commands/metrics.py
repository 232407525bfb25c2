"""`nerfslam eval`: score a trajectory (and a mesh) from any RGB-D SLAM system against a sequence's ground truth."""

from __future__ import annotations

import json
import math
from pathlib import Path


def register(sub) -> None:
    """Add the `eval` subcommand to the `nerfslam` parser."""
    parser = sub.add_parser(
        "eval",
        help="evaluate a trajectory and a mesh against ground truth",
        description="Print ATE and reconstruction metrics of a trajectory (TUM or Replica traj.txt, OpenCV "
        "camera axes) and optionally a mesh against the sequence's ground truth.",
    )
    parser.add_argument("--dataset", type=Path, required=True, help="sequence directory (any supported format)")
    parser.add_argument("--trajectory", type=Path, required=True, help="estimated trajectory file")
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
        default="paper",
        help="paper: cull the reconstruction only and score it against the ground truth as released (the paper's "
        "numbers); symmetric: cull both with the same views (sequences that see part of a room); docs/protocol.md",
    )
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

    sequence = open_sequence(args.dataset)
    try:
        trajectory, frame_indices = load_trajectory_for(sequence, args.trajectory)
        scored = score_trajectory(sequence, trajectory, frame_indices)
    except ValueError as exc:  # every bad input (incl. DatasetError) is a ValueError naming its cause
        raise UserError(str(exc)) from None
    metrics = dict(scored.metrics)
    print(f"{sequence.name} ({sequence.format}): {len(frame_indices)} of {len(sequence)} frames in the trajectory")
    mesh_error = None
    if args.mesh is not None:  # scored on its own: a mesh that cannot be scored leaves the trajectory's numbers
        try:
            metrics.update(
                score_reconstruction(
                    sequence,
                    args.mesh,
                    scored.frames,
                    protocol=args.protocol,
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
    if args.mesh is not None and mesh_error is None:
        print(f"reconstruction scored with the {args.protocol} protocol" + ("" if args.cull else ", uncut"))
    if args.json is not None:
        finite = {k: (v if math.isfinite(v) else None) for k, v in metrics.items()}
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(finite, indent=2) + "\n")
    if mesh_error is not None:
        raise UserError(f"no reconstruction metrics: {mesh_error}")
    return 0
