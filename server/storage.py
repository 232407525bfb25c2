"""The artifact store: every file lives under one root and is addressed by ids, never by user paths.

Run outputs go to a folder unique to the worker's claim (worker/pipeline.py) and become visible only when
their rows commit; uploads are streamed to a temporary file and renamed (`save_stream`). So a crashed or
duplicate writer never leaves a half file where a reader looks.

The root is a local folder (NERFSLAM_ARTIFACT_DIR, the default) or any fsspec URL (NERFSLAM_ARTIFACT_STORE:
s3://bucket/prefix, gs://..., docs/deploy.md). With a URL the local folder is the staging area and a cache:
files are written there at the same relpath, `publish`ed to the store before their rows commit, and fetched
back (`local`) where a reader needs a file on disk; downloads stream from the store or redirect to a signed URL.
"""

from __future__ import annotations

import asyncio
import hashlib
import re
import shutil
import time
import uuid
from collections.abc import AsyncIterator, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import fsspec

from engine.artifacts import ARTIFACTS, ArtifactSpec

if TYPE_CHECKING:
    from server.settings import Settings

SLUG_RE = re.compile(r"^[a-z0-9][a-z0-9_-]{0,63}$")

# the kinds a run's artifacts are stored and downloaded under: the files the engine writes (engine.artifacts)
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
    def __init__(self, root: Path, url: str = "", options: dict[str, Any] | None = None) -> None:
        self.root = Path(root).resolve()
        self.url = url
        self.fs: fsspec.AbstractFileSystem | None = None
        self.base = ""
        if url:
            self.fs, self.base = fsspec.core.url_to_fs(url, **(options or {}))
            self.base = self.base.rstrip("/")

    @classmethod
    def from_settings(cls, settings: Settings) -> ArtifactStore:
        return cls(settings.artifact_root, settings.artifact_store, settings.artifact_store_options)

    @property
    def remote(self) -> bool:
        """Whether the files are kept in an fsspec store rather than the local folder."""
        return self.fs is not None

    def _key(self, relpath: str) -> str:
        self.path(relpath)  # the same check: nothing outside the root
        return f"{self.base}/{relpath}"

    def publish(self, relpath: str) -> None:
        """Copy a file written to the local folder into the store (nothing to do for the local store)."""
        if self.fs is not None:
            self.fs.put_file(str(self.path(relpath)), self._key(relpath))

    def local(self, relpath: str) -> Path:
        """A stored file on local disk: itself for the local store, else a copy fetched once into the folder."""
        path = self.path(relpath)
        if self.fs is not None and not path.is_file():
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f".{path.name}.tmp-{uuid.uuid4().hex}")
            try:
                self.fs.get_file(self._key(relpath), str(tmp))
                tmp.replace(path)
            finally:
                tmp.unlink(missing_ok=True)
        return path

    def exists(self, relpath: str) -> bool:
        """Whether a stored file is there (a local one must be a regular file, not a link)."""
        if self.fs is not None:
            return bool(self.fs.isfile(self._key(relpath)))
        path = self.path(relpath)
        return path.is_file() and not path.is_symlink()

    def chunks(self, relpath: str, size: int = 1 << 20) -> Iterator[bytes]:
        """A stored file's bytes, read from the store as they are sent."""
        assert self.fs is not None, "the local store's files are sent as files"
        with self.fs.open(self._key(relpath), "rb") as f:
            while chunk := f.read(size):
                yield chunk

    def signed_url(self, relpath: str, expires_s: int) -> str | None:
        """A URL that fetches the file without the API for `expires_s` seconds, where the store signs (S3)."""
        if self.fs is None or expires_s <= 0:
            return None
        try:
            return str(self.fs.sign(self._key(relpath), expiration=expires_s))
        except NotImplementedError:  # fsspec's default for stores that cannot sign (a mount, gcs without keys)
            return None  # the caller streams the file through the API instead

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
        await asyncio.to_thread(self.publish, relpath)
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
        if self.fs is not None and self.fs.exists(self._key(relpath)):
            self.fs.rm(self._key(relpath), recursive=True)


def _check_slug(value: str) -> None:
    if not SLUG_RE.match(value):
        raise ValueError(f"{value!r} is not a valid name (lower-case letters, digits, '-' and '_')")
