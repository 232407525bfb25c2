"""The engine's readers refuse NaN and infinite values (docs/rest.md "Limits and errors"): a mesh vertex or a
trajectory row."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from engine.data import open_sequence
from engine.metrics.evaluate import load_mesh, load_trajectory_for
from tests.support.service import write_tiny_dataset


def test_a_mesh_with_a_nan_vertex_is_refused(tmp_path: Path):
    mesh = trimesh.creation.box()
    path = tmp_path / "m.ply"
    mesh.export(path)
    assert len(load_mesh(path, "reconstructed mesh").faces) == len(mesh.faces)
    mesh.vertices[0] = [np.nan, 0, 0]
    mesh.export(path)
    with pytest.raises(ValueError, match="NaN or infinite"):
        load_mesh(path, "reconstructed mesh")


@pytest.mark.parametrize("bad", ["1 nan 0 0 0 0 0 1", "1 0 0 inf 0 0 0 1", "1 0 0 0 0 0 nan 1"])
def test_a_trajectory_with_a_non_finite_row_is_refused(tmp_path: Path, bad: str):
    sequence = open_sequence(write_tiny_dataset(tmp_path / "tiny") / "plane-a")
    rows = [f"{i} {0.02 * i} 0 0 0 0 0 1" for i in range(len(sequence))]
    path = tmp_path / "t.txt"
    path.write_text("\n".join(rows) + "\n")
    assert len(load_trajectory_for(sequence, path)[1]) == len(sequence)
    rows[1] = bad
    path.write_text("\n".join(rows) + "\n")
    with pytest.raises(ValueError, match="pose row 2 has a NaN or infinite value"):
        load_trajectory_for(sequence, path)
