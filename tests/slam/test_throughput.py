"""What the faster engine must keep: tracking changes no map parameter, the map optimiser keys validate,
and a run applies its thread count."""

import numpy as np
import pytest
import torch

from engine.config import ConfigError, load_config
from engine.data import open_sequence
from engine.data.synthetic.generate import generate_scene
from engine.presets import HYBRID_FIELDS, LEADERBOARD_FIELDS
from engine.slam.bounds import estimate_bound
from engine.slam.loop import run_sequence
from engine.slam.mapper import Mapper
from engine.process import configure_process, default_threads
from engine.slam.scene import FrameTensors, SceneModel
from engine.slam.tracker import track_frame

FIELDS = [entry for entry in [*LEADERBOARD_FIELDS, *HYBRID_FIELDS] if entry[1]["type"] != "explicit"]
TINY = ["field.fine_cell_m=0.24", "sampling.free_samples=6", "sampling.surface_samples=4", "mapping.first_iters=3",
        "mapping.first_pixels=64", "tracking.iters=3", "tracking.pixels=64", "tracking.edge_px=2"]  # fmt: skip


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    root = tmp_path_factory.mktemp("seq")
    return open_sequence(generate_scene(root, "lab", 12, 32, 24, seed=0, fmt="replica", progress=False))


@pytest.mark.parametrize("optimizer", ["adam", "sparse_adam"])
@pytest.mark.parametrize("label,field", FIELDS, ids=[label for label, _ in FIELDS])
def test_a_tracking_step_leaves_every_map_parameter_bit_identical(sequence, label, field, optimizer):
    overrides = [*(f"field.{k}={v}" for k, v in field.items()), f"mapping.optimizer={optimizer}", *TINY]
    if field["type"] == "mlp":
        overrides = [o for o in overrides if not o.startswith("field.fine_cell_m")] + [
            "field.width=16",
            "field.depth=2",
        ]
    config = load_config("quick", overrides=overrides)
    torch.manual_seed(0)
    generator = torch.Generator().manual_seed(0)
    bound = estimate_bound(sequence, np.arange(len(sequence)), sequence.gt_poses)
    scene = SceneModel.build(config, bound, torch.device("cpu"))
    directions = torch.as_tensor(sequence.intrinsics.camera_directions()).reshape(-1, 3)
    mapper = Mapper(scene, config, generator)
    mapper.initialise(
        FrameTensors.from_frame(sequence.frame(0), directions, torch.device("cpu")),
        torch.tensor(sequence.gt_poses[0]).float(),
    )
    for p in scene.parameters():
        p.grad = None
    before = [p.detach().clone() for p in scene.parameters()]
    state_before = {
        id(p): {k: v.clone() if torch.is_tensor(v) else v for k, v in s.items()}
        for p, s in mapper.optimizer.state.items()
    }
    frame = FrameTensors.from_frame(sequence.frame(1), directions, torch.device("cpu"))
    prediction = torch.tensor(sequence.gt_poses[0]).float()
    tracked = track_frame(scene, frame, prediction, config.tracking, generator, 0.1, 1e4)
    assert torch.isfinite(tracked.c2w).all()  # the step ran and moved the pose estimate, not the map
    assert all(torch.equal(a, b) for a, b in zip(before, scene.parameters()))
    assert all(p.grad is None for p in scene.parameters())
    assert all(p.requires_grad for p in scene.field.parameters())  # unfrozen again for mapping
    for p, s in mapper.optimizer.state.items():  # nor did it touch the map optimiser's moments
        for key, value in s.items():
            old = state_before[id(p)][key]
            assert torch.equal(value, old) if torch.is_tensor(value) else value == old


def test_bad_optimizer_and_thread_values_name_their_keys():
    with pytest.raises(ConfigError, match="mapping.optimizer"):
        load_config(overrides=["mapping.optimizer=sgd"])
    with pytest.raises(ConfigError, match="threads"):
        load_config(overrides=["threads=0"])
    with pytest.raises(ConfigError, match="threads"):
        load_config(overrides=["threads=two"])
    assert load_config().threads is None and load_config(overrides=["threads=3"]).threads == 3


def test_a_run_applies_its_thread_count(sequence):
    previous = torch.get_num_threads()
    try:
        config = load_config(
            "quick", overrides=[*TINY, "threads=1", "max_frames=2", "heldout_frames=0", "mesh_voxel_m=0.5"]
        )
        torch.set_num_threads(2)
        result = run_sequence(config, sequence)
        assert result.status == "succeeded" and torch.get_num_threads() == 1
        configure_process(None)
        assert torch.get_num_threads() == default_threads() >= 1
    finally:
        torch.set_num_threads(previous)
