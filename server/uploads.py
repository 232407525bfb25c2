"""Checks of an external submission's files at upload, so a bad file is a 422 naming it, not a failed run.

A mesh must be a PLY or OBJ file (never an archive or a compressed stream) that trimesh reads into finite
vertices and at least one face; a trajectory must be a TUM or traj.txt file of finite values with at least
3 rows, which match the sequence's frames where its data is on the server. Messages name the form field
(`mesh:room0`), never a server path.
"""

from __future__ import annotations

from contextlib import aclosing
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from starlette.datastructures import FormData
from starlette.formparsers import MultiPartException, MultiPartParser
from starlette.requests import Request

MIN_TRAJECTORY_ROWS = 3  # ATE's own minimum (engine.metrics.trajectory.ate)
MAX_MESH_VERTICES = 20_000_000  # far beyond any reconstruction of the paper's scenes; bounds the decoded size
MAX_MESH_FACES = 40_000_000

# leading bytes of archives and compressed streams: refused, so nothing is ever decompressed on the server
_PACKED = {
    b"PK\x03\x04": "a zip archive",
    b"PK\x05\x06": "a zip archive",
    b"\x1f\x8b": "a gzip stream",
    b"BZh": "a bzip2 stream",
    b"\xfd7zXZ\x00": "an xz stream",
    b"7z\xbc\xaf\x27\x1c": "a 7z archive",
    b"\x28\xb5\x2f\xfd": "a zstd stream",
    b"Rar!": "a rar archive",
}


class TextPartTooLong(Exception):
    """A multipart text part passed the parser's limit while it was read; `field` is its form field."""

    def __init__(self, field: str, limit: int) -> None:
        super().__init__(f"{field}: longer than {limit} bytes")
        self.field, self.limit = field, limit


class _NamingParser(MultiPartParser):
    """Starlette's multipart parser, naming the text field that passes `max_part_size` (its own message names
    none, and arrives as a 400)."""

    def on_part_data(self, data: bytes, start: int, end: int) -> None:
        try:
            super().on_part_data(data, start, end)
        except MultiPartException:
            raise TextPartTooLong(self._current_part.field_name, self.max_part_size) from None


async def read_form(request: Request, *, max_files: int, max_fields: int, max_part_size: int) -> FormData:
    """The multipart form of `request`, read as `request.form()` reads it (files spooled to disk, the app's
    body cap applies to the stream); the caller closes it. Raises TextPartTooLong naming the field, or
    MultiPartException for a body that is not a well-formed multipart form."""
    if not request.headers.get("content-type", "").lower().startswith("multipart/form-data"):
        raise MultiPartException("the body must be multipart/form-data")
    async with aclosing(request.stream()) as stream:
        return await _NamingParser(
            request.headers, stream, max_files=max_files, max_fields=max_fields, max_part_size=max_part_size
        ).parse()


class UploadInvalid(ValueError):
    """A file of a submission that cannot be scored; `field` is its form field."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field, self.message = field, message


@dataclass(frozen=True)
class MeshFormat:
    suffix: str  # ".ply" or ".obj": what trimesh is told the file is


def sniff_mesh(field: str, head: bytes) -> MeshFormat:
    """The mesh's format from its first bytes: PLY by its magic line, OBJ by its first statement."""
    for magic, what in _PACKED.items():
        if head.startswith(magic):
            raise UploadInvalid(field, f"is {what}; upload the mesh itself as PLY or OBJ, uncompressed")
    if not head.strip():
        raise UploadInvalid(field, "is empty; upload a triangle mesh (PLY or OBJ)")
    if head.startswith(b"ply"):
        return MeshFormat(".ply")
    for line in head.splitlines():
        word = line.strip().split(b" ", 1)[0]
        if not word or word.startswith(b"#"):
            continue
        if word in (b"v", b"vn", b"vt", b"f", b"o", b"g", b"s", b"mtllib", b"usemtl"):
            return MeshFormat(".obj")
        break
    raise UploadInvalid(field, "is neither a PLY nor an OBJ file; upload a triangle mesh (PLY or OBJ)")


def check_mesh(field: str, path: Path, fmt: MeshFormat) -> Path:
    """Raise UploadInvalid unless the file is a readable triangle mesh with finite vertices; returns the PLY
    file to keep (an OBJ is rewritten as PLY beside it, since runs store and serve meshes as mesh.ply)."""
    import trimesh

    try:
        mesh = trimesh.load(path, file_type=fmt.suffix[1:], force="mesh", process=False)
    except Exception:  # trimesh raises many types for unreadable files; the message would name our path
        raise UploadInvalid(field, f"cannot be read as a {fmt.suffix[1:].upper()} mesh") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise UploadInvalid(field, "holds no triangles (a point cloud or an empty mesh?); upload a triangle mesh")
    if len(mesh.vertices) > MAX_MESH_VERTICES or len(mesh.faces) > MAX_MESH_FACES:
        raise UploadInvalid(
            field,
            f"has {len(mesh.vertices)} vertices and {len(mesh.faces)} faces; the limits are {MAX_MESH_VERTICES} "
            f"and {MAX_MESH_FACES} (simplify the mesh)",
        )
    if not np.isfinite(mesh.vertices).all():
        raise UploadInvalid(field, "has vertices that are NaN or infinite")
    if mesh.faces.min() < 0 or mesh.faces.max() >= len(mesh.vertices):
        raise UploadInvalid(field, "has faces that index vertices it does not have")
    if fmt.suffix == ".ply":
        return path
    ply = path.with_suffix(".ply")
    mesh.export(ply, file_type="ply")
    path.unlink()
    return ply


def check_trajectory(field: str, path: Path, frames: int | None, timestamps: np.ndarray | None) -> None:
    """Raise UploadInvalid unless the file is a TUM / traj.txt trajectory of finite values with at least 3 rows
    that match the sequence (`frames` and `timestamps` where its data is known, else None)."""
    from engine.metrics.trajectory import match_frames, read_trajectory

    try:
        stamps, c2w = read_trajectory(path)
    except ValueError as exc:
        raise UploadInvalid(field, str(exc).replace(str(path), "the file")) from None
    if not (np.isfinite(stamps).all() and np.isfinite(c2w).all()):
        bad = int(np.flatnonzero(~(np.isfinite(c2w).all(axis=(1, 2)) & np.isfinite(stamps)))[0]) + 1
        raise UploadInvalid(field, f"pose row {bad} has a NaN or infinite value (or a zero quaternion)")
    if len(stamps) < MIN_TRAJECTORY_ROWS:
        raise UploadInvalid(field, f"has {len(stamps)} poses; at least {MIN_TRAJECTORY_ROWS} are needed")
    if frames is not None:
        try:
            _, matched = match_frames(stamps, frames, timestamps)
        except ValueError as exc:
            raise UploadInvalid(field, f"does not match the sequence's {frames} frames: {exc}") from None
        if len(matched) < MIN_TRAJECTORY_ROWS:
            raise UploadInvalid(
                field, f"matches {len(matched)} of the sequence's {frames} frames; at least {MIN_TRAJECTORY_ROWS}"
            )
