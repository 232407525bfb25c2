"""Bundle adjustment's pose steps: a fresh Adam per mapping call (the reference implementation)
against persistent moments."""

import numpy as np
import pytest
import torch

from engine.config import load_config
from engine.data import open_sequence
from engine.data.synthetic.generate import generate_scene
from engine.slam.bounds import estimate_bound
from engine.slam.keyframes import KeyframeStore
from engine.slam.mapper import Mapper
from engine.slam.scene import FrameTensors, SceneModel

LR = 1e-3


@pytest.fixture(scope="module")
def tiny_sequence(tmp_path_factory):
    return open_sequence(
        generate_scene(tmp_path_factory.mktemp("ba"), "lab", 12, 48, 36, seed=0, fmt="replica", progress=False)
    )


def two_mapping_calls(sequence, moments: str):
    """Keyframes 0, 2, 4 at their true poses; BA at frame 6, which then joins the store; BA at frame 8.
    Returns the translations [3, 2, 3] of keyframes 2 and 4: before, after the first and after the second call."""
    config = load_config("quick", overrides=[
        "mapping.first_iters=30", "mapping.first_pixels=256", "mapping.iters=5", "mapping.pose_step_every=5",
        "mapping.pixels=256", "sampling.free_samples=8", "sampling.surface_samples=4",
        f"mapping.lr_trans={LR}", f"mapping.lr_rot={LR}", f"mapping.pose_moments={moments}",
    ])  # fmt: skip
    torch.manual_seed(0)
    generator = torch.Generator().manual_seed(0)
    bound = estimate_bound(sequence, np.arange(len(sequence)), sequence.gt_poses)
    scene = SceneModel.build(config, bound, torch.device("cpu"))
    mapper = Mapper(scene, config, generator)
    store = KeyframeStore(200, torch.device("cpu"))
    directions = torch.as_tensor(sequence.intrinsics.camera_directions()).reshape(-1, 3)
    frames = {i: FrameTensors.from_frame(sequence.frame(i), directions, torch.device("cpu")) for i in range(0, 9, 2)}
    gt = torch.as_tensor(sequence.gt_poses, dtype=torch.float32)
    mapper.initialise(frames[0], gt[0])
    for i in (0, 2, 4):
        store.add(i, frames[i].directions, frames[i].rgb, frames[i].depth, generator)
    poses = gt[[0, 2, 4]]
    first, current, _ = mapper.bundle_adjust(store, poses, frames[6], gt[6], True, 0.5)
    store.add(6, frames[6].directions, frames[6].rgb, frames[6].depth, generator)
    second, _, _ = mapper.bundle_adjust(store, torch.cat([first, current[None]]), frames[8], gt[8], True, 0.6)
    return mapper, torch.stack([poses[1:, :3, 3], first[1:, :3, 3], second[1:3, :3, 3]])


def test_a_fresh_pose_adam_moves_every_keyframe_by_the_learning_rate(tiny_sequence):
    """Adam's first step is lr * g / |g|: with a fresh optimiser in every call (the reference implementation),
    each call moves each translation component of every keyframe by lr, whatever the size of its gradient."""
    _, translations = two_mapping_calls(tiny_sequence, "per_call")
    steps = (translations[1:] - translations[:-1]).abs()
    torch.testing.assert_close(steps, torch.full_like(steps, LR), atol=2e-6, rtol=0)


def test_persistent_moments_carry_from_call_to_call(tiny_sequence):
    """With persistent moments the second call's step is Adam's second step, lr * m_hat / sqrt(v_hat): lr where
    both calls' gradients are equal, at most 0.14 % more (where the second is 1.11 times the first), and less
    wherever they differ more; each keyframe keeps its one set of parameters."""
    mapper, translations = two_mapping_calls(tiny_sequence, "persistent")
    first_steps = (translations[1] - translations[0]).abs()
    torch.testing.assert_close(first_steps, torch.full_like(first_steps, LR), atol=2e-6, rtol=0)
    second_steps = (translations[2] - translations[1]).abs()
    assert (second_steps <= 1.01 * LR).all()
    assert (second_steps < 0.99 * LR).any()
    assert sorted(mapper.persistent_poses) == [2, 4, 6, 8]
    state = mapper.persistent_pose_optimizer.state
    assert [int(state[mapper.persistent_poses[i].trans]["step"]) for i in (2, 4, 6, 8)] == [2, 2, 2, 1]
