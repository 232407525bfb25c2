"""Dataset roots: registered by path, verified by the engine's readers, resolved per scenario sequence."""

from __future__ import annotations

import os
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session

from engine.errors import DatasetError
from server import models
from server.db import utcnow
from server.scenarios import Manifest, ScenarioSpec
from server.settings import Settings


def verify_root(manifest: Manifest, name: str, root: Path) -> list[str]:
    """The sequence folders of dataset `name` that the engine can open under `root`.

    Raises DatasetError naming the root and the expected folders when none is usable, and naming the
    folder and the reader's message when one that exists does not open.
    """
    from engine.data import open_sequence

    specs = [s for s in manifest.scenarios if s.dataset == name]
    if not specs:
        known = sorted({s.dataset for s in manifest.scenarios if s.synthetic is None})
        raise DatasetError(f"no scenario uses a dataset named {name!r}; known datasets: {', '.join(known)}")
    if any(s.synthetic is not None for s in specs):
        raise DatasetError(f"dataset {name!r} is synthetic and generated on first use; it cannot be registered")
    root = Path(root).expanduser().resolve()
    if not root.is_dir():
        raise DatasetError(f"dataset root {root} is not a directory (give the folder that holds the sequences)")
    expected = sorted({seq.path for spec in specs for seq in spec.sequences})
    found = []
    for folder in expected:
        if (root / folder).is_dir():
            try:
                open_sequence(root / folder)
            except DatasetError as exc:
                raise DatasetError(f"dataset {name!r}: sequence {root / folder} does not open: {exc}") from None
            found.append(folder)
    if not found:
        raise DatasetError(
            f"dataset root {root} holds none of the {name} sequences; expected folders such as {', '.join(expected[:4])}"
        )
    return found


def register(session: Session, manifest: Manifest, name: str, root: Path) -> models.Dataset:
    """Verify and store (or re-point) a dataset root."""
    found = verify_root(manifest, name, root)
    row = session.scalar(select(models.Dataset).where(models.Dataset.name == name))
    if row is None:
        row = models.Dataset(name=name, root=str(root))
        session.add(row)
    row.root = str(Path(root).expanduser().resolve())
    row.sequences_found = found
    row.verified_at = utcnow()
    session.flush()
    return row


def sequence_dir(session: Session, settings: Settings, spec: ScenarioSpec, sequence_slug: str) -> Path | None:
    """Where a scenario sequence lives, or None when its dataset is not registered or lacks it.

    Synthetic scenarios live under the generated dataset folder (created on first use by the worker).
    """
    seq = spec.sequence(sequence_slug)
    if seq is None:
        return None
    if spec.synthetic is not None:
        return settings.generated_root / spec.dataset / seq.path
    row = session.scalar(select(models.Dataset).where(models.Dataset.name == spec.dataset))
    if row is None or seq.path not in row.sequences_found:
        return None
    return Path(row.root) / seq.path


def readable(session: Session, settings: Settings, manifest: Manifest) -> list[str]:
    """The manifest's datasets this process can serve: a registered one whose root is a folder it may read; a
    synthetic one where it may write the generated scenes. A worker consumes only these datasets' queues."""
    roots = {row.name: Path(row.root) for row in session.scalars(select(models.Dataset))}
    found = set()
    for spec in manifest.scenarios:
        if spec.synthetic is not None:
            target = settings.generated_root
            try:
                target.mkdir(parents=True, exist_ok=True)
            except OSError:
                continue
            if os.access(target, os.W_OK | os.X_OK):
                found.add(spec.dataset)
        elif spec.dataset in roots:
            root = roots[spec.dataset]
            if root.is_dir() and os.access(root, os.R_OK | os.X_OK):
                found.add(spec.dataset)
    return sorted(found)


def missing(session: Session, spec: ScenarioSpec) -> list[str]:
    """The datasets to register before the scenario's sequences can run here: [] when every sequence is
    available (a synthetic scenario always is: it is generated on first use), else its dataset's name."""
    if spec.synthetic is not None:
        return []
    row = session.scalar(select(models.Dataset).where(models.Dataset.name == spec.dataset))
    if row is None or any(seq.path not in row.sequences_found for seq in spec.sequences):
        return [spec.dataset]
    return []
