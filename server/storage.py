"""The artifact store: every file lives under one root and is addressed by ids, never by user paths.

Run outputs go to a folder unique to the worker's claim (worker/pipeline.py) and become visible only when
their rows commit; uploads are streamed to a temporary file and renamed (`save_stream`). So a crashed or
duplicate writer never leaves a half file where a reader looks.
"""

from __future__ import annotations

import hashlib
import re
import shutil
import time
import uuid
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path

from engine.pipeline import ARTIFACTS, ArtifactSpec

SLUG_RE = re.compile(r"^[a-z0-9][a-z0-9_-]{0,63}$")

# the kinds a run's artifacts are stored and downloaded under: the files engine.pipeline writes
ARTIFACT_KINDS: dict[str, ArtifactSpec] = dict(ARTIFACTS)
PRIVATE_KINDS = frozenset({"log"})  # a log holds tracebacks: its run's token or an admin token only


class TooLarge(Exception):
    """An upload exceeded its byte limit."""


@dataclass(frozen=True)
class StoredFile:
    relpath: str
    bytes: int
    sha256: str


def file_digest(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


class ArtifactStore:
    def __init__(self, root: Path) -> None:
        self.root = Path(root).resolve()

    def run_sequence_relpath(self, run_id: int, sequence_slug: str) -> str:
        _check_slug(sequence_slug)
        return f"runs/{int(run_id)}/{sequence_slug}"

    def path(self, relpath: str) -> Path:
        """The absolute path of a stored relpath; refuses anything that resolves outside the root."""
        path = (self.root / relpath).resolve()
        if not path.is_relative_to(self.root):
            raise ValueError(f"artifact path {relpath!r} leaves the artifact root")
        return path

    async def save_stream(self, chunks: AsyncIterator[bytes], relpath: str, max_bytes: int) -> StoredFile:
        """Stream an upload to relpath; raises TooLarge (and keeps nothing) past max_bytes."""
        final = self.path(relpath)
        final.parent.mkdir(parents=True, exist_ok=True)
        tmp = final.with_name(f".{final.name}.tmp-{uuid.uuid4().hex}")
        h, size = hashlib.sha256(), 0
        try:
            with tmp.open("wb") as f:
                async for chunk in chunks:
                    size += len(chunk)
                    if size > max_bytes:
                        raise TooLarge(f"{relpath} is larger than {max_bytes} bytes")
                    h.update(chunk)
                    f.write(chunk)
            tmp.replace(final)
        finally:
            tmp.unlink(missing_ok=True)
        return StoredFile(relpath=relpath, bytes=size, sha256=h.hexdigest())

    def remove_orphans(self, referenced: set[str], older_than_s: float) -> list[str]:
        """Delete upload batches no submission refers to and half-written temporary files, both older than
        `older_than_s` (a batch younger than that may belong to an upload still in flight in another API
        process). A process killed mid-upload leaves these behind. Returns the relpaths removed."""
        cutoff = time.time() - older_than_s
        removed = []
        uploads = self.root / "uploads"
        for batch in sorted(uploads.iterdir()) if uploads.is_dir() else []:
            relpath = f"uploads/{batch.name}"
            if relpath not in referenced and batch.lstat().st_mtime < cutoff:
                if batch.is_symlink():
                    batch.unlink()
                else:
                    self.remove(relpath)
                removed.append(relpath)
        for tmp in self.root.rglob(".*.tmp-*"):
            if tmp.is_file() and tmp.lstat().st_mtime < cutoff:
                tmp.unlink(missing_ok=True)
                removed.append(str(tmp.relative_to(self.root)))
        return removed

    def remove(self, relpath: str) -> None:
        """Delete a stored file or folder (used to undo the uploads of a rejected submission)."""
        path = self.path(relpath)
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink(missing_ok=True)


def _check_slug(value: str) -> None:
    if not SLUG_RE.match(value):
        raise ValueError(f"{value!r} is not a valid name (lower-case letters, digits, '-' and '_')")
