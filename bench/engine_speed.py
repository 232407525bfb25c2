"""Milliseconds of one tracking and one mapping iteration per F, at the paper's ray counts, and model size.

One tracking iteration = render 1024 rays (48 + 12 samples) at a pose, the loss, backward into the pose
only (map frozen), one Adam step. One mapping iteration = 2048 rays, the loss, backward into the map and
one Adam step over every map parameter (the dense Adam update is part of the cost). Frames come from a
small synthetic lab scene; the field spans that room's bound. Prints numbers, asserts nothing.

    .venv/bin/python bench/engine_speed.py [--device cpu|cuda] [--repeats 5] [--width 320 --height 240]
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from engine.config import load_config
from engine.data import open_sequence
from engine.data.synthetic.generate import generate_scene
from engine.presets import HYBRID_FIELDS, LEADERBOARD_FIELDS
from engine.slam.bounds import scene_bound
from engine.slam.keyframes import sample_without_replacement
from engine.slam.loop import resolve_device, seed_everything
from engine.slam.mapper import Mapper
from engine.slam.pose import PoseParameters
from engine.slam.scene import FrameTensors, SceneModel

EXTRA_FIELDS = [entry for entry in HYBRID_FIELDS if entry[1]["type"] != "explicit"]  # mapping-only: no tracking


def _timed(fn, device: torch.device, repeats: int) -> float:
    fn()  # warm-up (allocations, kernels)
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    return 1000.0 * (time.perf_counter() - start) / repeats


def measure(label: str, field: dict, sequence, args) -> tuple[str, str, float, float, float]:
    config = load_config(
        "paper", overrides=[f"device={args.device}", "max_frames=1", *(f"field.{k}={v}" for k, v in field.items())]
    )
    device = resolve_device(config.device)
    bound, _ = scene_bound(sequence, config.bound, np.arange(len(sequence)), sequence.gt_poses)
    seed_everything(config.seed)
    scene = SceneModel.build(config, bound, device)
    mapper = Mapper(scene, config, torch.Generator().manual_seed(config.seed))  # holds the map's Adam
    directions = torch.as_tensor(sequence.intrinsics.camera_directions(), device=device).reshape(-1, 3)
    frame = FrameTensors.from_frame(sequence.frame(0), directions, device)
    c2w = torch.as_tensor(sequence.gt_poses[0], dtype=torch.float32, device=device)
    gen = torch.Generator().manual_seed(0)
    pixels = frame.height * frame.width

    def rays(count: int) -> torch.Tensor:
        return sample_without_replacement(pixels, min(count, pixels), gen).to(device)

    track_rays, map_rays = rays(config.tracking.pixels), rays(config.mapping.pixels)
    pose = PoseParameters(c2w)
    pose_optimizer = torch.optim.Adam(pose.param_groups(1e-3, 1e-3))

    def track_step() -> None:
        with scene.frozen():
            terms = scene.loss(pose.matrices()[0], frame.directions[track_rays], frame.rgb[track_rays],
                               frame.depth[track_rays], 0.5)
            pose_optimizer.zero_grad()
            terms.total.backward()
            pose_optimizer.step()

    def map_step() -> None:
        terms = scene.loss(c2w, frame.directions[map_rays], frame.rgb[map_rays], frame.depth[map_rays], 0.5)
        mapper.map_step(terms.total)

    structure = getattr(config.field, "structure", "")
    return label, structure, scene.field.size_mb(), _timed(track_step, device, args.repeats), _timed(
        map_step, device, args.repeats
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--height", type=int, default=240)
    parser.add_argument("--fields", nargs="*", help="labels to run (default: all)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        sequence = open_sequence(generate_scene(Path(tmp), "lab", 2, args.width, args.height, 0, "replica", progress=False))
        print(f"scene {sequence.name} {args.width}x{args.height}, device {args.device}, torch threads {torch.get_num_threads()}")
        print(f"{'F':<10} {'structure':<13} {'model MB':>9} {'track ms/it':>12} {'map ms/it':>10}")
        for label, field in [*LEADERBOARD_FIELDS, *EXTRA_FIELDS]:
            if args.fields and label not in args.fields:
                continue
            label, structure, size, track_ms, map_ms = measure(label, field, sequence, args)
            print(f"{label:<10} {structure:<13} {size:>9.2f} {track_ms:>12.1f} {map_ms:>10.1f}", flush=True)


if __name__ == "__main__":
    main()
