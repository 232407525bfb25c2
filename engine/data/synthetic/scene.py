"""A procedural furnished room as a triangle mesh, deterministic per random generator.

Built in the *builder frame*: Z up, floor at z = 0, the room centred on x = y = 0, metres. The generator
rotates it into the chosen format's world frame when writing (Replica Z up, NeuralRGBD Y up).

Layout (what keeps every camera path safe): furniture stands in a band of at most `WALL_BAND` metres along
the walls, plus corner poles inside that band and one low coffee table (top at most `LOW_TOP` m high)
anywhere. So the central rectangle `Room.free_half_extent` holds nothing taller than `LOW_TOP`, and a
camera inside it at heights between `LOW_TOP` and the ceiling keeps its distance to every surface.
Every part gets its own material index (texture base colour); the room box has one per face direction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

WALL_BAND = 0.9  # m: the deepest furniture footprint, measured from its wall
CORNER_CLEAR = WALL_BAND + 0.05  # m kept free at both ends of a wall for the neighbouring walls' furniture
LOW_TOP = 0.45  # m: nothing in the free central rectangle is higher than this
CYLINDER_SECTIONS = 24


@dataclass(frozen=True)
class Room:
    """The room in the builder frame: closed parts, part i carrying material i of the texture."""

    parts: tuple[trimesh.Trimesh, ...]  # counter-clockwise faces: normals point to the visible side
    size: np.ndarray  # [3] (length x, width y, height z) of the room box
    free_half_extent: np.ndarray  # [2] half sizes (x, y) of the central rectangle free of tall furniture

    @property
    def n_materials(self) -> int:
        return len(self.parts)

    def triangles(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(vertices [V, 3], faces [F, 3], face material [F]) of all parts together."""
        return _concatenate([(m.vertices, m.faces) for m in self.parts], per="face")

    def subdivided(self, max_edge: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The same surface with every edge shorter than `max_edge`: (vertices, faces, vertex material).

        Splitting flat triangles at edge midpoints leaves the surface unchanged; it only gives the
        ground-truth mesh enough vertices to carry the texture as vertex colours.
        """
        return _concatenate(
            [trimesh.remesh.subdivide_to_size(m.vertices, m.faces, max_edge, max_iter=16) for m in self.parts],
            per="vertex",
        )


def _concatenate(meshes: list[tuple[np.ndarray, np.ndarray]], per: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stack (vertices, faces) of parts; the third array is the part index per face or per vertex."""
    offsets = np.cumsum([0] + [len(v) for v, _ in meshes])
    vertices = np.concatenate([v for v, _ in meshes]).astype(np.float64)
    faces = np.concatenate([f + o for (_, f), o in zip(meshes, offsets)]).astype(np.int64)
    material = np.concatenate([np.full(len(v if per == "vertex" else f), i) for i, (v, f) in enumerate(meshes)])
    return vertices, faces, material.astype(np.int64)


class _Parts:
    """Collects closed meshes, each its own material, built in a local frame mapped by `transform`."""

    def __init__(self):
        self.transform = np.eye(4)
        self.meshes: list[trimesh.Trimesh] = []

    def add(self, mesh: trimesh.Trimesh) -> None:
        mesh.apply_transform(self.transform)
        self.meshes.append(mesh)

    def box(self, lo, hi) -> None:
        """Axis-aligned box between the corners `lo` and `hi` (local frame)."""
        lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
        self.add(
            trimesh.creation.box(extents=hi - lo, transform=trimesh.transformations.translation_matrix((lo + hi) / 2))
        )

    def cylinder(self, base, radius: float, height: float) -> None:
        """Vertical cylinder standing on the point `base`."""
        centre = np.asarray(base, dtype=float) + [0.0, 0.0, height / 2]
        self.add(
            trimesh.creation.cylinder(
                radius=radius,
                height=height,
                sections=CYLINDER_SECTIONS,
                transform=trimesh.transformations.translation_matrix(centre),
            )
        )

    def sphere(self, centre, radius: float) -> None:
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=radius)
        mesh.apply_translation(centre)
        self.add(mesh)


def _wall_frame(inward_normal: np.ndarray, wall_point: np.ndarray) -> np.ndarray:
    """Local frame of a wall: x along the wall, y = distance into the room, z up; origin on the floor."""
    frame = np.eye(4)
    frame[:3, 0] = np.cross(inward_normal, [0.0, 0.0, 1.0])
    frame[:3, 1] = inward_normal
    frame[:3, 3] = wall_point
    return frame


def _desk_and_chair(parts: _Parts, rng: np.random.Generator, u0: float) -> None:
    """A table on square legs with a globe and books, and a chair with thin legs and a slatted back."""
    width, depth, height = rng.uniform(1.2, 1.5), rng.uniform(0.65, 0.8), rng.uniform(0.72, 0.78)
    leg, top, w0 = rng.uniform(0.03, 0.04), 0.035, 0.02
    parts.box([u0, w0, height - top], [u0 + width, w0 + depth, height])
    for u in (u0 + 0.04, u0 + width - 0.04 - leg):
        for w in (w0 + 0.04, w0 + depth - 0.04 - leg):
            parts.box([u, w, 0.0], [u + leg, w + leg, height - top])
    radius = rng.uniform(0.08, 0.13)
    parts.sphere([u0 + rng.uniform(0.2, 0.4) * width, w0 + depth * 0.5, height + radius], radius)
    books_u = u0 + rng.uniform(0.55, 0.75) * width
    parts.box([books_u, w0 + 0.1, height], [books_u + 0.25, w0 + 0.42, height + rng.uniform(0.06, 0.15)])

    seat, seat_h, post = 0.45, rng.uniform(0.43, 0.47), 0.025
    cu, cw = u0 + width + 0.15, 0.15  # chair beside the table, its back towards the room
    parts.box([cu, cw, seat_h], [cu + seat, cw + seat, seat_h + 0.04])
    for u in (cu + 0.03, cu + seat - 0.03):
        for w in (cw + 0.03, cw + seat - 0.03):
            parts.cylinder([u, w, 0.0], 0.0125, seat_h)
    back_w, back_top = cw + seat - post, seat_h + rng.uniform(0.42, 0.5)
    for u in (cu, cu + seat - post):
        parts.box([u, back_w, seat_h + 0.04], [u + post, back_w + post, back_top])
    for z in np.linspace(seat_h + 0.18, back_top - 0.03, 3):
        parts.box([cu + post, back_w + 0.003, z - 0.02], [cu + seat - post, back_w + post - 0.003, z])


def _sofa_and_ball(parts: _Parts, rng: np.random.Generator, u0: float) -> None:
    """A sofa of boxes (base, back, arms) and a ball on the floor beside it."""
    length, depth, seat_h = rng.uniform(1.6, 1.9), rng.uniform(0.8, 0.88), 0.42
    arm = 0.15
    parts.box([u0 + arm, 0.0, 0.0], [u0 + length - arm, depth, seat_h])
    parts.box([u0 + arm, 0.0, seat_h], [u0 + length - arm, 0.2, rng.uniform(0.8, 0.9)])
    arm_h = rng.uniform(0.58, 0.65)
    parts.box([u0, 0.0, 0.0], [u0 + arm, depth, arm_h])
    parts.box([u0 + length - arm, 0.0, 0.0], [u0 + length, depth, arm_h])
    radius = rng.uniform(0.15, 0.22)
    parts.sphere([u0 + length + 0.1 + radius, 0.1 + radius + rng.uniform(0.0, 0.3), radius], radius)


def _bookshelf_and_cabinet(parts: _Parts, rng: np.random.Generator, u0: float) -> None:
    """An open bookcase of 2 cm boards holding books of varied size, and a cabinet with a vase on top."""
    width, depth, height, board = rng.uniform(0.8, 1.0), rng.uniform(0.3, 0.38), rng.uniform(1.7, 1.95), 0.02
    parts.box([u0, 0.0, 0.0], [u0 + width, board, height])  # back panel
    for u in (u0, u0 + width - board):
        parts.box([u, board, 0.0], [u + board, depth, height])
    levels = np.linspace(0.0, height - board, int(rng.integers(4, 6)))
    for z in levels:
        parts.box([u0 + board, board, z], [u0 + width - board, depth, z + board])
    for z_low, z_high in zip(levels[:-1] + board, levels[1:]):
        u = u0 + board + rng.uniform(0.0, 0.1)
        while True:
            thickness = rng.uniform(0.03, 0.08)
            if u + thickness > u0 + width - board - 0.05:
                break
            parts.box(
                [u, board + 0.02, z_low],
                [u + thickness, depth - rng.uniform(0.02, 0.06), z_low + rng.uniform(0.5, 0.9) * (z_high - z_low)],
            )
            u += thickness + (rng.uniform(0.05, 0.15) if rng.random() < 0.3 else 0.003)

    cu = u0 + width + 0.1
    c_width, c_height = rng.uniform(0.45, 0.6), rng.uniform(0.6, 0.9)
    parts.box([cu, 0.0, 0.0], [cu + c_width, 0.45, c_height])
    parts.cylinder([cu + c_width / 2, 0.22, c_height], rng.uniform(0.05, 0.08), rng.uniform(0.2, 0.3))


def _lamp_bin_and_stool(parts: _Parts, rng: np.random.Generator, u0: float) -> None:
    """A floor lamp on a 2.4 cm pole, a waste bin and a three-legged stool with 2.2 cm legs."""
    lu, lw = u0 + 0.2, 0.25
    pole_top = rng.uniform(1.45, 1.6)
    parts.cylinder([lu, lw, 0.0], 0.15, 0.03)
    parts.cylinder([lu, lw, 0.03], 0.012, pole_top - 0.03)
    parts.cylinder([lu, lw, pole_top], rng.uniform(0.16, 0.2), 0.25)

    radius = rng.uniform(0.14, 0.2)
    bu = u0 + 0.55 + radius
    parts.cylinder([bu, 0.1 + radius, 0.0], radius, rng.uniform(0.35, 0.55))

    su, sw, seat_h = bu + radius + 0.15 + 0.17, 0.3, rng.uniform(0.55, 0.65)
    parts.cylinder([su, sw, seat_h], 0.17, 0.04)
    for angle in rng.uniform(0, 2 * np.pi) + np.arange(3) * 2 * np.pi / 3:
        parts.cylinder([su + 0.12 * np.cos(angle), sw + 0.12 * np.sin(angle), 0.0], 0.011, seat_h)


# (builder, the most wall length it can use); the two longest go on the long walls
_LONG_WALL_GROUPS = ((_desk_and_chair, 2.1), (_sofa_and_ball, 2.44))
_SHORT_WALL_GROUPS = ((_bookshelf_and_cabinet, 1.7), (_lamp_bin_and_stool, 1.5))


# (low, high) of the room's size per axis in metres, drawn uniformly per seed
ROOM_SIZE_RANGES = ((4.6, 5.4), (3.7, 4.3), (2.5, 2.8))


# the depth noise (engine.data.synthetic.noise) puts back-projected points up to a few cm behind the walls
DEPTH_NOISE_ALLOWANCE_M = 0.05


def largest_room_box(margin_m: float) -> np.ndarray:
    """[3, 2] box holding the room of any seed (centred on x, y; floor at z = 0), its depth noise and
    `margin_m`: what a memory budget can size a synthetic sequence by before it is generated."""
    size = np.array([high for _, high in ROOM_SIZE_RANGES])
    low, high = np.array([-size[0] / 2, -size[1] / 2, 0.0]), np.array([size[0] / 2, size[1] / 2, size[2]])
    pad = margin_m + DEPTH_NOISE_ALLOWANCE_M
    return np.stack([low - pad, high + pad], axis=1)


def build_room(rng: np.random.Generator) -> Room:
    """A closed room of about 5 x 4 x 2.7 m with furniture, thin structures and a free centre."""
    size = np.array([rng.uniform(low, high) for low, high in ROOM_SIZE_RANGES])
    half = size[:2] / 2
    parts = _Parts()
    box = trimesh.creation.box(
        extents=size, transform=trimesh.transformations.translation_matrix([0.0, 0.0, size[2] / 2])
    )
    box.invert()  # seen from inside: normals point into the room
    directions = np.round(box.face_normals).astype(int)
    for direction in np.unique(directions, axis=0):  # floor, ceiling and each wall: a material of its own
        parts.add(box.submesh([np.flatnonzero((directions == direction).all(axis=1))], append=True))

    long_groups = [_LONG_WALL_GROUPS[i] for i in rng.permutation(2)]
    short_groups = [_SHORT_WALL_GROUPS[i] for i in rng.permutation(2)]
    walls = [  # (inward normal, wall centre on the floor, wall length, furniture group)
        (np.array([0.0, -1.0, 0.0]), np.array([0.0, half[1], 0.0]), size[0], long_groups[0]),
        (np.array([0.0, 1.0, 0.0]), np.array([0.0, -half[1], 0.0]), size[0], long_groups[1]),
        (np.array([-1.0, 0.0, 0.0]), np.array([half[0], 0.0, 0.0]), size[1], short_groups[0]),
        (np.array([1.0, 0.0, 0.0]), np.array([-half[0], 0.0, 0.0]), size[1], short_groups[1]),
    ]
    for normal, point, length, (build, used) in walls:
        parts.transform = _wall_frame(normal, point)
        build(parts, rng, rng.uniform(-length / 2 + CORNER_CLEAR, length / 2 - CORNER_CLEAR - used))

    parts.transform = np.eye(4)
    corners = rng.permutation([(sx, sy) for sx in (-1, 1) for sy in (-1, 1)])
    (sx, sy), (tx, ty) = corners[0], corners[1]
    rack = np.array([sx * (half[0] - 0.3), sy * (half[1] - 0.3), 0.0])  # coat rack: 3 cm pole, ball on top
    rack_h = rng.uniform(1.6, 1.8)
    parts.cylinder(rack, 0.2, 0.03)
    parts.cylinder(rack + [0, 0, 0.03], 0.015, rack_h)
    parts.sphere(rack + [0, 0, rack_h + 0.03], 0.04)
    parts.cylinder([tx * (half[0] - 0.15), ty * (half[1] - 0.15), 0.0], 0.02, size[2])  # floor-to-ceiling pipe

    t_half = np.array([rng.uniform(0.4, 0.5), rng.uniform(0.22, 0.28)])  # coffee table, off centre along x
    centre = np.array([rng.choice([-1.0, 1.0]) * rng.uniform(0.55, 0.75), rng.uniform(-0.3, 0.3)])
    parts.box([*(centre - t_half), LOW_TOP - 0.03], [*(centre + t_half), LOW_TOP])
    for lx in (-1, 1):
        for ly in (-1, 1):
            leg = centre + [lx, ly] * (t_half - 0.05)
            parts.cylinder([leg[0], leg[1], 0.0], 0.015, LOW_TOP - 0.03)
    return Room(parts=tuple(parts.meshes), size=size, free_half_extent=half - WALL_BAND)
