"""Small synthetic sequences shared by the tests (generated once per session, 64x48)."""

from __future__ import annotations

import pytest

from engine.data.synthetic import generate_scene, synthesize
from tests.support.synthetic import FRAMES, SEED, SIZE


@pytest.fixture(scope="session")
def lab_replica(tmp_path_factory):
    """(scene folder written in the Replica layout, the same sequence in memory)."""
    root = tmp_path_factory.mktemp("lab_replica")
    path = generate_scene(root, "lab", FRAMES, *SIZE, seed=SEED, fmt="replica", progress=False)
    return path, synthesize("lab", FRAMES, *SIZE, seed=SEED, fmt="replica")


@pytest.fixture(scope="session")
def practical_neuralrgbd(tmp_path_factory):
    """(scene folder written in the NeuralRGBD layout, the same sequence in memory)."""
    out = tmp_path_factory.mktemp("practical") / "scene"
    path = generate_scene(out, "practical", FRAMES, *SIZE, seed=SEED, fmt="neuralrgbd", progress=False)
    return path, synthesize("practical", FRAMES, *SIZE, seed=SEED, fmt="neuralrgbd")
