"""Tracking against a frozen field fitted to ground truth recovers a 3 cm / 2 degree perturbation."""

import math

import numpy as np
import pytest
import torch

from engine.config import load_config
from engine.data import open_sequence
from engine.data.synthetic.generate import generate_scene
from engine.fields import build_field
from engine.render import build_renderer
from engine.slam.bounds import estimate_bound
from engine.slam.mapper import Mapper
from engine.slam.scene import FrameTensors, SceneModel
from engine.slam.tracker import track_frame


def rotation_about(axis: np.ndarray, degrees: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    angle = math.radians(degrees)
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


@pytest.mark.slow
def test_tracking_recovers_a_3cm_2deg_perturbation_to_5mm(tmp_path):
    sequence = open_sequence(generate_scene(tmp_path, "lab", 100, 64, 48, seed=0, fmt="replica", progress=False))
    config = load_config("quick", overrides=[
        "mapping.first_iters=200", "mapping.first_pixels=256", "sampling.free_samples=16", "sampling.surface_samples=8",
        "tracking.iters=60", "tracking.pixels=512", "tracking.edge_px=4", "tracking.lr_rot=0.002", "tracking.lr_trans=0.002",
    ])  # fmt: skip
    torch.manual_seed(0)
    generator = torch.Generator().manual_seed(0)
    gt = sequence.gt_poses[0]
    bound = estimate_bound(sequence, np.arange(len(sequence)), sequence.gt_poses)
    scene = SceneModel(
        config, build_field(config.field, bound), build_renderer(config.renderer), torch.tensor(bound).float()
    )
    directions = torch.as_tensor(sequence.intrinsics.camera_directions()).reshape(-1, 3)
    frame = FrameTensors.from_frame(sequence.frame(0), directions, torch.device("cpu"))
    Mapper(scene, config, generator).initialise(frame, torch.tensor(gt).float())  # fit the map at the true pose

    perturbed = gt.copy()
    perturbed[:3, :3] = rotation_about(np.array([1.0, -2.0, 0.5]), 2.0) @ gt[:3, :3]
    perturbed[:3, 3] += 0.03 * np.array([2.0, 1.0, -2.0]) / 3.0
    before = [p.detach().clone() for p in scene.parameters()]
    for p in scene.parameters():
        p.grad = None  # the last initialisation step leaves its gradients behind
    result = track_frame(scene, frame, torch.tensor(perturbed).float(), config.tracking, generator, 0.0, 1e4)
    tracked = result.c2w.double().numpy()

    assert np.linalg.norm(tracked[:3, 3] - gt[:3, 3]) < 0.005
    cos_angle = (np.trace(tracked[:3, :3].T @ gt[:3, :3]) - 1) / 2
    assert math.degrees(math.acos(min(1.0, cos_angle))) < 0.5
    assert result.loss < result.initial_loss
    # the map is frozen: tracking changed no parameter and left no gradient behind
    assert all(torch.equal(a, b) for a, b in zip(before, scene.parameters()))
    assert all(p.grad is None for p in scene.parameters())


def test_fixed_jitter_makes_the_tracking_loss_a_function_of_the_pose(tmp_path):
    """With tracking.fixed_jitter every step renders the same samples, so steps that leave the pose where it
    is score exactly the same loss; a redrawn jitter (the reference implementation) scores the same pose
    differently."""
    sequence = open_sequence(generate_scene(tmp_path, "lab", 2, 32, 24, seed=0, fmt="replica", progress=False))
    bound = estimate_bound(sequence, np.arange(len(sequence)), sequence.gt_poses)
    directions = torch.as_tensor(sequence.intrinsics.camera_directions()).reshape(-1, 3)
    frame = FrameTensors.from_frame(sequence.frame(0), directions, torch.device("cpu"))
    pose = torch.tensor(sequence.gt_poses[0]).float()
    # a step size far below float32 resolution: the pose cannot move, only the samples could
    config = load_config(
        "quick",
        overrides=[
            "tracking.iters=6",
            "tracking.pixels=128",
            "tracking.edge_px=2",
            "tracking.lr_rot=1e-12",
            "tracking.lr_trans=1e-12",
            "tracking.fixed_jitter=true",
        ],
    )
    torch.manual_seed(0)
    scene = SceneModel.build(config, bound, torch.device("cpu"))
    result = track_frame(scene, frame, pose, config.tracking, torch.Generator().manual_seed(0), 0.0, 1e4)
    torch.testing.assert_close(result.c2w, pose, atol=1e-6, rtol=0)
    assert result.loss == result.initial_loss

    rays = slice(0, 128)
    args = (pose, frame.directions[rays], frame.rgb[rays], frame.depth[rays], 0.0)
    with torch.no_grad():
        draws = torch.rand(128, config.sampling.samples_per_ray)
        assert scene.loss(*args, draws).total.item() == scene.loss(*args, draws).total.item()
        assert scene.loss(*args).total.item() != scene.loss(*args).total.item()
