"""The display copy of a mesh: decimated when large, the mesh itself when small, cached beside it."""

from __future__ import annotations

import os

import numpy as np
import pytest
import trimesh

from engine.mesh.distance_map import DistanceMap, read_distance_map
from engine.mesh import Mesh
from server.mesh_preview import mesh_for_display, ply_face_count, preview_path


def _coloured_sphere(path, subdivisions: int) -> trimesh.Trimesh:
    """A unit icosphere whose vertex colour is a known function of position: (p + 1) / 2."""
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    Mesh(sphere.vertices, sphere.faces, (sphere.vertices + 1) / 2).write_ply(path)
    return sphere


def test_face_count_is_read_from_the_header(tmp_path):
    sphere = _coloured_sphere(tmp_path / "mesh.ply", subdivisions=2)
    assert ply_face_count(tmp_path / "mesh.ply") == len(sphere.faces) == 320


def test_a_small_mesh_is_shown_as_it_is(tmp_path):
    _coloured_sphere(tmp_path / "mesh.ply", subdivisions=2)
    assert mesh_for_display(tmp_path / "mesh.ply", max_triangles=320) == tmp_path / "mesh.ply"
    assert not preview_path(tmp_path / "mesh.ply").exists()


def test_a_large_mesh_is_decimated_keeping_shape_and_colours(tmp_path):
    source = tmp_path / "mesh.ply"
    _coloured_sphere(source, subdivisions=4)  # 5120 triangles
    shown = mesh_for_display(source, max_triangles=500)
    assert shown == preview_path(source) == tmp_path / "mesh.preview.ply"
    preview = trimesh.load(shown, process=False)
    assert 0 < len(preview.faces) <= 500
    # still the unit sphere, and each vertex keeps about the colour of its position: quadric decimation
    # places merged vertices off the old ones and blends their colours (a lost colour would be off by ~0.5)
    assert np.allclose(np.linalg.norm(preview.vertices, axis=1), 1.0, atol=0.05)
    colours = preview.visual.vertex_colors[:, :3] / 255.0
    assert np.abs(colours - (preview.vertices + 1) / 2).max() < 0.06


def test_the_preview_is_cached_and_rebuilt_when_the_source_is_newer(tmp_path):
    source = tmp_path / "mesh.ply"
    _coloured_sphere(source, subdivisions=4)
    first = mesh_for_display(source, max_triangles=500)
    os.utime(first, (1_000_000_000, 1_000_000_000))  # older than the source: stale
    os.utime(source, (1_000_000_100, 1_000_000_100))
    mesh_for_display(source, max_triangles=500)
    rebuilt_at = first.stat().st_mtime
    assert rebuilt_at > 1_000_000_100
    assert mesh_for_display(source, max_triangles=500) == first
    assert first.stat().st_mtime == rebuilt_at  # fresh cache: not written again
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temp files left


def test_a_file_that_is_not_ply_is_refused(tmp_path):
    (tmp_path / "mesh.ply").write_text("solid cube\nendsolid\n")
    with pytest.raises(ValueError, match="not a PLY file"):
        mesh_for_display(tmp_path / "mesh.ply")


def test_a_large_distance_map_is_decimated_keeping_each_vertexs_distance(tmp_path):
    sphere = trimesh.creation.icosphere(subdivisions=4)
    # the distance is a known function of position: 5 cm times the height above the sphere's bottom
    DistanceMap(sphere.vertices, sphere.faces, 0.05 * (sphere.vertices[:, 2] + 1)).write_ply(tmp_path / "map.ply")
    shown = mesh_for_display(tmp_path / "map.ply", max_triangles=500)
    assert shown == preview_path(tmp_path / "map.ply")
    preview = read_distance_map(shown)
    assert 0 < len(preview.faces) <= 500
    assert np.allclose(np.linalg.norm(preview.vertices, axis=1), 1.0, atol=0.05)
    # each decimated vertex keeps about the distance of its position (a lost or shuffled one is off by up to 10 cm)
    assert np.abs(preview.distances - 0.05 * (preview.vertices[:, 2] + 1)).max() < 0.005
