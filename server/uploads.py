"""Checks of an external submission's files at upload, so a bad file is a 422 naming it, not a failed run.

A mesh must be a PLY or OBJ file (never an archive or a compressed stream) that trimesh reads into finite
vertices and at least one face; a trajectory must be a TUM or traj.txt file of finite values with at least
3 rows, which match the sequence's frames where its data is on the server. Messages name the form field
(`mesh:room0`), never a server path.

Checked while streamed (docs/rest.md, "External results"): each file part is scanned as the multipart parser
receives it (UploadScan): its first bytes name the format, each format has a hard byte cap, a PLY's header and
an OBJ's `v` / `f` lines give its counts, and a part over any of these is refused before the rest arrives. Only
then is a mesh decoded, in a child process with a memory limit (check_mesh_bounded), so no upload can grow the
API process. A field sent twice is refused, not silently replaced.
"""

from __future__ import annotations

import asyncio
import json
import os
import sys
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
# hard byte caps per format, under the request's own cap (NERFSLAM_MAX_UPLOAD_MB): an OBJ is text, and decodes to
# many times its size, so it gets less than a binary PLY; a trajectory is one short row per frame
FORMAT_MAX_BYTES = {".ply": 256 * 1024 * 1024, ".obj": 64 * 1024 * 1024, "trajectory": 16 * 1024 * 1024}
SNIFF_BYTES = 4096  # what names a mesh's format
PLY_HEADER_MAX = 64 * 1024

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
    none, and arrives as a 400), refusing a field sent twice, and scanning each file part as it arrives
    (UploadScan), so a file over its limits is refused before the rest of it is read."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._seen: set[str] = set()
        self._scan: UploadScan | None = None

    def on_headers_finished(self) -> None:
        super().on_headers_finished()
        name = self._current_part.field_name
        if name in self._seen:
            raise UploadInvalid(name, "is sent twice; send one part per field")
        self._seen.add(name)
        self._scan = UploadScan(name) if self._current_part.file is not None else None

    def on_part_data(self, data: bytes, start: int, end: int) -> None:
        if self._scan is not None:
            self._scan.feed(data[start:end])
        try:
            super().on_part_data(data, start, end)
        except MultiPartException:
            raise TextPartTooLong(self._current_part.field_name, self.max_part_size) from None

    def on_part_end(self) -> None:
        if self._scan is not None:
            self._scan.finish()
        super().on_part_end()


async def read_form(request: Request, *, max_files: int, max_fields: int, max_part_size: int) -> FormData:
    """The multipart form of `request`, read as `request.form()` reads it (files spooled to disk, the app's
    body cap and deadline apply to the stream, each file part scanned as it arrives); the caller closes it.
    Raises TextPartTooLong naming the field, UploadInvalid for a file part refused by its scan or a field sent
    twice, or MultiPartException for a body that is not a well-formed multipart form."""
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


class UploadScan:
    """The checks of one file part that need no decoding, fed its bytes as they arrive: the format from its
    first bytes (sniff_mesh; a trajectory is text of its own), the format's byte cap (FORMAT_MAX_BYTES), and a
    mesh's counts: a PLY's from its header, an OBJ's from its `v` and `f` lines. Raises UploadInvalid naming
    the field as soon as one fails. Form fields that name no file kind are left to the form's own checks."""

    def __init__(self, field: str) -> None:
        self.field, self.size = field, 0
        self.kind = field.split(":", 1)[0]
        self.format: MeshFormat | None = None
        self._head = b""  # bytes kept until the format (and a PLY's header) is known
        self._carry = b"\n"  # the end of the previous chunk, so an OBJ line split across chunks counts once
        self.vertices = self.faces = 0

    @property
    def limit(self) -> int:
        return FORMAT_MAX_BYTES["trajectory" if self.kind == "trajectory" else (self.format or PLY).suffix]

    def feed(self, chunk: bytes) -> None:
        if self.kind not in ("mesh", "trajectory"):
            return
        self.size += len(chunk)
        if self.kind == "mesh":
            if self.format is None:
                self._head += chunk
                if len(self._head) < SNIFF_BYTES:
                    return
                self._sniffed()
            elif self.format == PLY:
                if self._head:  # still in the header
                    self._head += chunk
                    self._ply_header()
            else:
                self._count_obj(chunk)
        if self.size > self.limit:
            what = "a trajectory" if self.kind == "trajectory" else f"an {self.format.suffix[1:].upper()} mesh"  # type: ignore[union-attr]
            raise UploadInvalid(self.field, f"is larger than {self.limit} bytes, the limit of {what}; simplify it")

    def finish(self) -> None:
        """The part ended: the checks a short file did not reach while it was fed."""
        if self.kind == "mesh" and self.format is None:
            self._sniffed()
        if self.kind == "mesh" and self.format == PLY and self._head:
            raise UploadInvalid(self.field, "has a PLY header without `end_header`; upload a complete PLY file")
        if self.kind == "mesh" and self.format == OBJ and self.faces == 0:
            raise UploadInvalid(self.field, "holds no triangles (no `f` lines); upload a triangle mesh")

    def _sniffed(self) -> None:
        self.format = sniff_mesh(self.field, self._head[:SNIFF_BYTES])
        head, self._head = self._head, b""
        if self.format == PLY:
            self._head = head
            self._ply_header()
        else:
            self._count_obj(head)

    def _ply_header(self) -> None:
        end = self._head.find(b"end_header")
        if end < 0:
            if len(self._head) > PLY_HEADER_MAX:
                raise UploadInvalid(self.field, f"has a PLY header longer than {PLY_HEADER_MAX} bytes")
            return
        counts = {}
        for line in self._head[:end].decode("ascii", "replace").splitlines():
            words = line.split()
            if len(words) == 3 and words[0] == "element":
                if not words[2].isdigit():
                    raise UploadInvalid(self.field, f"has a PLY header line {line.strip()[:80]!r}: not a count")
                counts[words[1]] = int(words[2])
        self._head = b""
        self._counted(counts.get("vertex", 0), counts.get("face", 0))
        if not counts.get("face"):
            raise UploadInvalid(
                self.field, "holds no triangles (its header declares no faces: a point cloud?); upload a triangle mesh"
            )

    def _count_obj(self, chunk: bytes) -> None:
        data = self._carry + chunk
        self._carry = data[-2:]
        self._counted(
            self.vertices + data.count(b"\nv ") + data.count(b"\nv\t"),
            self.faces + data.count(b"\nf ") + data.count(b"\nf\t"),
        )

    def _counted(self, vertices: int, faces: int) -> None:
        self.vertices, self.faces = vertices, faces
        if vertices > MAX_MESH_VERTICES or faces > MAX_MESH_FACES:
            raise UploadInvalid(
                self.field,
                f"has {vertices} vertices and {faces} faces (read so far); the limits are {MAX_MESH_VERTICES} "
                f"and {MAX_MESH_FACES} (simplify the mesh)",
            )


PLY, OBJ = MeshFormat(".ply"), MeshFormat(".obj")


async def check_mesh_bounded(field: str, path: Path, fmt: MeshFormat, memory_mb: int) -> Path:
    """check_mesh in a child process whose address space is capped at `memory_mb`: decoding a mesh costs many
    times its size, and the API process must not pay it (docs/rest.md, "External results")."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    child = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "server.uploads",
        field,
        str(path),
        fmt.suffix,
        str(memory_mb),
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.DEVNULL,
        env=env,
    )
    out, _ = await child.communicate()
    try:
        answer = json.loads(out.decode().strip().splitlines()[-1])
    except (ValueError, IndexError):
        answer = {"error": f"cannot be read within the server's limits ({memory_mb} MB to decode); simplify the mesh"}
    if "error" in answer:
        raise UploadInvalid(field, answer["error"])
    return path.with_name(answer["kept"])


def _check_in_child(field: str, path: Path, suffix: str, memory_mb: int) -> dict[str, str]:
    """The child of check_mesh_bounded: cap the address space, decode, answer one JSON line."""
    try:
        import resource

        limit = memory_mb * 1024 * 1024
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    except (ImportError, ValueError, OSError):  # no rlimits here: the child still keeps it out of the API
        pass
    try:
        return {"kept": check_mesh(field, path, MeshFormat(suffix)).name}
    except UploadInvalid as exc:
        return {"error": exc.message}
    except MemoryError:
        return {"error": f"needs more than {memory_mb} MB to decode; simplify the mesh"}


def check_mesh(field: str, path: Path, fmt: MeshFormat) -> Path:
    """Raise UploadInvalid unless the file is a readable triangle mesh with finite vertices; returns the PLY
    file to keep (an OBJ is rewritten as PLY beside it, since runs store and serve meshes as mesh.ply)."""
    import trimesh

    try:
        mesh = trimesh.load(path, file_type=fmt.suffix[1:], force="mesh", process=False)
    except MemoryError:
        raise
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


if __name__ == "__main__":  # the child of check_mesh_bounded: FIELD PATH SUFFIX MEMORY_MB
    print(json.dumps(_check_in_child(sys.argv[1], Path(sys.argv[2]), sys.argv[3], int(sys.argv[4]))))
