"""`generate_scene`: render a procedural room along a camera path and write it in a real on-disk format."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from engine.data.images import DEPTH_SCALE, rgb_to_uint8
from engine.data.replica import read_cam_params
from engine.data.sequence import Intrinsics
from engine.data.synthetic.noise import noisy_colour, noisy_depth
from engine.data.synthetic.render import Renderer
from engine.data.synthetic.scene import build_room
from engine.data.synthetic.texture import ProceduralTexture
from engine.data.synthetic.trajectory import CLEARANCE, lab_trajectory, practical_trajectory
from engine.data.writers import write_neuralrgbd, write_replica
from engine.mesh import Mesh

KINDS = ("lab", "practical")
FORMATS = ("replica", "neuralrgbd")
HORIZONTAL_FOV_DEG = {"lab": 90.0, "practical": 60.0}  # Replica-like and NeuralRGBD-like cameras
MESH_MAX_EDGE = 0.1  # m: vertex spacing of the written ground-truth mesh, which carries the texture
IMAGE_SIZE_RANGE = (8, 4096)

# builder frame (Z up) -> each format's world frame: Replica is Z up; NeuralRGBD is Y up, (x, y, z) -> (x, z, -y)
WORLD_FROM_BUILDER = {
    "replica": np.eye(4),
    "neuralrgbd": np.array([[1.0, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]]),
}


def camera_intrinsics(kind: str, width: int, height: int) -> Intrinsics:
    """Square-pixel pinhole with the kind's horizontal field of view and the principal point at (W/2, H/2)
    (where NeuralRGBD's focal.txt puts it, so both formats can store it). The focal length is rounded to
    1e-6 px so that files hold e.g. 160.0 rather than 160.00000000000003."""
    focal = round(width / 2 / np.tan(np.radians(HORIZONTAL_FOV_DEG[kind]) / 2), 6)
    return Intrinsics(width=width, height=height, fx=focal, fy=focal, cx=width / 2, cy=height / 2)


@dataclass
class SyntheticSequence:
    """A generated sequence in memory, in the world frame of the format it is meant for."""

    intrinsics: Intrinsics
    c2ws: np.ndarray  # [N, 4, 4] OpenGL camera-to-world
    rgbs: list[np.ndarray]  # [H, W, 3] uint8
    depths: list[np.ndarray]  # [H, W] float32 m: the input depth (sensor model applied for 'practical')
    clean_depths: list[np.ndarray]  # [H, W] float32 m: the noise-free z-depth render
    mesh: Mesh  # ground truth with the texture's albedo as vertex colours


def synthesize(
    kind: str, frames: int, width: int, height: int, seed: int, fmt: str, progress: bool = False
) -> SyntheticSequence:
    """Build, render and (for 'practical') corrupt a sequence without writing it (see `generate_scene`)."""
    _check_arguments(kind, frames, width, height, seed, fmt)
    scene_rng, texture_rng, path_rng, noise_rng = (
        np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(4)
    )
    room = build_room(scene_rng)
    texture = ProceduralTexture.random(texture_rng, room.n_materials)
    c2ws = (lab_trajectory if kind == "lab" else practical_trajectory)(room, frames, path_rng)
    renderer = Renderer(room, texture)
    closest = float(renderer.distance(c2ws[:, :3, 3]).min())
    if closest < CLEARANCE - 1e-3:  # the layout and the paths are designed so that this cannot happen
        raise RuntimeError(
            f"camera path comes {closest:.3f} m close to a surface (seed {seed}); "
            f"this is a bug in engine.data.synthetic"
        )

    intrinsics = camera_intrinsics(kind, width, height)
    rgbs, depths, clean_depths = [], [], []
    for c2w in tqdm(c2ws, desc=f"rendering {kind} scene {seed}", unit="frame", disable=not progress):
        rgb, depth = renderer.render(c2w, intrinsics)
        clean_depths.append(depth)
        if kind == "practical":
            rgb, depth = noisy_colour(rgb, noise_rng), noisy_depth(depth, noise_rng)
        rgbs.append(rgb_to_uint8(rgb))
        depths.append(depth)

    world = WORLD_FROM_BUILDER[fmt]
    vertices, faces, vertex_material = room.subdivided(MESH_MAX_EDGE)
    mesh = Mesh(vertices=vertices @ world[:3, :3].T, faces=faces, colors=texture.albedo(vertices, vertex_material))
    return SyntheticSequence(
        intrinsics=intrinsics, c2ws=world @ c2ws, rgbs=rgbs, depths=depths, clean_depths=clean_depths, mesh=mesh
    )


def generate_scene(
    out: Path, kind: str, frames: int, width: int, height: int, seed: int, fmt: str, progress: bool = True
) -> Path:
    """Generate a synthetic RGB-D sequence and return its folder (what `engine.data.open_sequence` opens).

    kind 'lab': clean depth and a closed loop covering the room (90 deg camera, like Replica);
    'practical': noisy input depth, mildly noisy colour and an open sweep over part of the room
    (60 deg camera, like NeuralRGBD). The same seed gives the same room for both kinds and byte-identical
    files. Layouts (readers: engine.data.replica, engine.data.neuralrgbd):

    * fmt 'replica': `out/synth_<kind>_<seed>/` (results/, traj.txt), the mesh `out/synth_<kind>_<seed>_mesh.ply`
      and `out/cam_params.json` (shared by every scene under `out`, so all must have the same camera);
      world Z up. Only the input depth is stored (the format has no clean depth).
    * fmt 'neuralrgbd': `out/` itself is the scene folder (images/, depth_filtered/ = input depth,
      depth/ = clean depth, poses.txt, focal.txt, gt_mesh.ply); world Y up.

    The ground-truth mesh carries the texture's albedo (without shading) as vertex colours. Output is
    written to a hidden temporary folder beside the target and moved into place at the end, so an
    interrupted run leaves nothing half-written; existing output is never overwritten (ValueError).
    """
    _check_arguments(kind, frames, width, height, seed, fmt)
    out = Path(out)
    name = f"synth_{kind}_{seed}" if fmt == "replica" else out.name
    _check_target(out, name, fmt, camera_intrinsics(kind, width, height))
    sequence = synthesize(kind, frames, width, height, seed, fmt, progress)

    parent = out if fmt == "replica" else out.parent
    parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{name}.partial-", dir=parent))
    try:
        mesh_file = staging / "mesh.ply"
        sequence.mesh.write_ply(mesh_file)
        if fmt == "replica":
            write_replica(staging, name, sequence.rgbs, sequence.depths, sequence.c2ws, sequence.intrinsics, mesh_file)
            _write_marker(staging / name, kind, frames, width, height, seed)
            for entry in (name, f"{name}_mesh.ply", "cam_params.json"):
                os.replace(staging / entry, out / entry)
            return out / name
        write_neuralrgbd(
            staging / name,
            sequence.rgbs,
            sequence.depths,
            sequence.c2ws,
            sequence.intrinsics,
            clean_depths=sequence.clean_depths,
            mesh_path=mesh_file,
        )
        _write_marker(staging / name, kind, frames, width, height, seed)
        if out.is_dir():
            out.rmdir()  # _check_target allowed only an empty folder
        os.replace(staging / name, out)
        return out
    finally:
        shutil.rmtree(staging, ignore_errors=True)


SYNTHETIC_MARKER = "synthetic.json"  # in the scene folder: what made it (`nerfslam eval` reads it to pick its protocol)


def _write_marker(scene_dir: Path, kind: str, frames: int, width: int, height: int, seed: int) -> None:
    marker = {
        "generator": "engine.data.synthetic",
        "kind": kind,
        "frames": frames,
        "size": [width, height],
        "seed": seed,
    }
    (scene_dir / SYNTHETIC_MARKER).write_text(json.dumps(marker, indent=2) + "\n")


def _check_arguments(kind, frames, width, height, seed, fmt) -> None:
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {', '.join(KINDS)}; got {kind!r}")
    if fmt not in FORMATS:
        raise ValueError(f"fmt must be one of {', '.join(FORMATS)}; got {fmt!r}")
    if not _is_int(frames) or frames < 2:
        raise ValueError(f"frames must be an integer of at least 2; got {frames!r}")
    low, high = IMAGE_SIZE_RANGE
    for label, value in (("width", width), ("height", height)):
        if not _is_int(value) or not low <= value <= high:
            raise ValueError(f"{label} must be an integer pixel count from {low} to {high}; got {value!r}")
    if not _is_int(seed) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer; got {seed!r}")


def _is_int(value) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def _check_target(out: Path, name: str, fmt: str, intrinsics: Intrinsics) -> None:
    """Refuse, before any work, output that would overwrite something or clash with what `out` holds."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"out: {out} is a file; give a folder")
    if fmt == "neuralrgbd":
        if out.is_dir() and any(out.iterdir()):
            raise ValueError(
                f"out: {out} is not empty; give a new or empty folder for the NeuralRGBD scene (nothing was changed)"
            )
        return
    for existing in (out / name, out / f"{name}_mesh.ply"):
        if existing.exists():
            raise ValueError(
                f"out: {existing} already exists; choose another OUT or seed, or delete it (nothing was changed)"
            )
    params = out / "cam_params.json"
    if params.is_file() and read_cam_params(params) != (intrinsics, DEPTH_SCALE["replica"]):
        raise ValueError(
            f"out: {params} holds another camera than this scene's ({intrinsics}); Replica "
            f"scenes under one root share it, so write this scene under another OUT"
        )
