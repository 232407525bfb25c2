"""The files a sequence's run or evaluation leaves, by kind: the one list of their names and content types.

engine.pipeline and engine.results write them under these names; the service (server/storage.py) stores and
serves them under these kinds. It imports nothing, so reading the names loads no torch.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class ArtifactSpec:
    filename: str
    content_type: str


_TEXT, _JSON = "text/plain; charset=utf-8", "application/json"
ARTIFACTS: dict[str, ArtifactSpec] = {
    "mesh": ArtifactSpec("mesh.ply", "application/octet-stream"),
    "trajectory_tum": ArtifactSpec("trajectory.txt", _TEXT),
    "trajectory_replica": ArtifactSpec("traj.txt", _TEXT),
    "trajectory_raw": ArtifactSpec("trajectory_raw.txt", _TEXT),
    "metrics": ArtifactSpec("metrics.json", _JSON),
    "curves": ArtifactSpec("curves.json", _JSON),
    "config": ArtifactSpec("config.json", _JSON),
    "log": ArtifactSpec("log.txt", _TEXT),
    "trajectory_plot": ArtifactSpec("trajectory_plot.json", _JSON),
    # engine.mesh.distance_map: the reconstruction as scored, each vertex with its Acc distance, and the
    # ground truth as scored, each vertex with its Comp distance (the run page's heat maps)
    "accuracy_map": ArtifactSpec("accuracy_map.ply", "application/octet-stream"),
    "completion_map": ArtifactSpec("completion_map.ply", "application/octet-stream"),
}


def artifact_path(out_dir: Path, kind: str) -> Path:
    """Where an artifact of `kind` goes in a sequence's output folder."""
    return Path(out_dir) / ARTIFACTS[kind].filename
