"""Trajectory files and the absolute trajectory error (ATE).

Both file formats hold camera-to-world poses in the OpenCV camera convention, as TUM ground truth and
Replica `traj.txt` do; in memory every pose is the internal OpenGL c2w (see engine.data.sequence), so
the readers and writers convert with `opencv_to_opengl` (its own inverse).

* TUM: one pose per line, "timestamp tx ty tz qx qy qz qw" (quaternion scalar-last), `#` comments.
* Replica traj.txt: one pose per line, the 16 floats of the row-major 4x4 matrix; the line number is
  the frame index.

A pose that is not finite (a diverged estimate, invalid ground truth) is written as "nan" values and read
back as a NaN matrix, so it survives a round trip and is dropped by `ate`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from engine.data.sequence import opencv_to_opengl
from engine.metrics.catalog import ALIGNMENTS, Alignment

# Nearest-timestamp association tolerance, the TUM benchmark tool's default `max_difference`.
MAX_TIMESTAMP_DIFFERENCE_S = 0.02

_TUM_HEADER = "# timestamp tx ty tz qx qy qz qw (camera-to-world, OpenCV camera axes, metres)\n"
_TUM_FIELDS = 8
_REPLICA_FIELDS = 16


@dataclass
class AteResult:
    """ATE statistics in metres over the `n_valid` frames whose estimate and ground truth are finite."""

    rmse: float
    mean: float
    median: float
    max: float
    std: float
    errors: np.ndarray  # [M] per-frame position error after alignment, metres
    aligned: np.ndarray  # [M, 3] aligned estimated positions
    valid: np.ndarray  # [N] bool, which input frames entered the metric
    rotation: np.ndarray  # [3, 3] alignment applied to the estimate: s * R @ p + t
    translation: np.ndarray  # [3]
    scale: float

    @property
    def n_valid(self) -> int:
        return int(self.valid.sum())

    @property
    def rmse_cm(self) -> float:
        return 100.0 * self.rmse

    @property
    def mean_cm(self) -> float:
        return 100.0 * self.mean

    @property
    def median_cm(self) -> float:
        return 100.0 * self.median

    @property
    def max_cm(self) -> float:
        return 100.0 * self.max

    @property
    def std_cm(self) -> float:
        return 100.0 * self.std


@dataclass
class RpeResult:
    """Relative pose error over frame pairs `delta` apart: RMSE of the translation and of the rotation angle."""

    trans_rmse: float  # metres
    rot_rmse_deg: float
    pairs: int

    @property
    def trans_rmse_cm(self) -> float:
        return 100.0 * self.trans_rmse


def rotation_angle_deg(rotations: np.ndarray) -> np.ndarray:
    """[N] angle in degrees of each rotation matrix [N, 3, 3] (the geodesic distance to the identity)."""
    cos = (np.trace(rotations, axis1=1, axis2=2) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def rpe(est_c2w: np.ndarray, gt_c2w: np.ndarray, delta: int = 1) -> RpeResult:
    """Relative pose error, evo's `evo_rpe` defaults: pairs of frames `delta` apart (in the frames whose
    estimate and ground truth are finite), error E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j) of the estimate P against
    the ground truth Q, RMSE of |translation(E)| and of the angle of rotation(E). No alignment: a relative
    motion does not depend on the world frame. The camera-axis convention does not change either number.
    Raises ValueError for mismatched shapes or fewer than delta + 1 usable frames.
    """
    est_c2w = np.asarray(est_c2w, dtype=np.float64)
    gt_c2w = np.asarray(gt_c2w, dtype=np.float64)
    if est_c2w.ndim != 3 or est_c2w.shape[1:] != (4, 4) or est_c2w.shape != gt_c2w.shape:
        raise ValueError(
            f"rpe needs estimated and ground-truth poses of equal shape [N, 4, 4], got {est_c2w.shape} "
            f"and {gt_c2w.shape}"
        )
    if delta < 1:
        raise ValueError(f"rpe: delta must be at least 1 frame, got {delta}")
    usable = np.flatnonzero(np.isfinite(gt_c2w).all(axis=(1, 2)) & np.isfinite(est_c2w).all(axis=(1, 2)))
    if len(usable) <= delta:
        raise ValueError(
            f"RPE needs more than {delta} frames with finite estimated and ground-truth poses, got {len(usable)}"
        )
    first, second = usable[:-delta], usable[delta:]
    moved_est = np.linalg.inv(est_c2w[first]) @ est_c2w[second]
    moved_gt = np.linalg.inv(gt_c2w[first]) @ gt_c2w[second]
    error = np.linalg.inv(moved_gt) @ moved_est
    trans = np.linalg.norm(error[:, :3, 3], axis=1)
    angles = rotation_angle_deg(error[:, :3, :3])
    return RpeResult(float(np.sqrt(np.mean(trans**2))), float(np.sqrt(np.mean(angles**2))), len(first))


def ate_rotation_deg(est_c2w: np.ndarray, gt_c2w: np.ndarray, result: AteResult) -> float:
    """RMSE in degrees of the rotation error of each valid frame after ATE's alignment (evo_ape's
    rot_angle_deg with --align): angle of Q_i^-1 (R_align P_i)."""
    est = np.asarray(est_c2w, dtype=np.float64)[result.valid, :3, :3]
    gt = np.asarray(gt_c2w, dtype=np.float64)[result.valid, :3, :3]
    error = np.swapaxes(gt, 1, 2) @ (result.rotation @ est)
    return float(np.sqrt(np.mean(rotation_angle_deg(error) ** 2)))


def align_rigid(
    est_xyz: np.ndarray, gt_xyz: np.ndarray, with_scale: bool = False
) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares (R, t, s) with gt ~ s * R @ est + t (Horn/Umeyama closed form, reflection fixed).

    Without `with_scale`, s = 1 (SE(3), the benchmark's protocol); with it, Sim(3) (Umeyama 1991).
    """
    est_xyz = np.asarray(est_xyz, dtype=np.float64)
    gt_xyz = np.asarray(gt_xyz, dtype=np.float64)
    if est_xyz.ndim != 2 or est_xyz.shape[1] != 3 or est_xyz.shape != gt_xyz.shape:
        raise ValueError(
            f"align_rigid needs two [N, 3] point sets of equal shape, got {est_xyz.shape} and {gt_xyz.shape}"
        )
    est_mean, gt_mean = est_xyz.mean(axis=0), gt_xyz.mean(axis=0)
    est_c, gt_c = est_xyz - est_mean, gt_xyz - gt_mean
    cross = gt_c.T @ est_c / len(est_xyz)  # cross-covariance, gt x est
    u, sigma, vt = np.linalg.svd(cross)
    # Without this sign flip a near-planar or noisy trajectory can be "aligned" by a reflection.
    flip = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        flip[2] = -1.0
    rotation = u @ np.diag(flip) @ vt
    scale = 1.0
    if with_scale:
        est_var = (est_c**2).sum(axis=1).mean()
        if est_var <= 0:
            raise ValueError("Sim(3) alignment needs an estimated trajectory that moves (all positions are equal)")
        scale = float((sigma * flip).sum() / est_var)
    translation = gt_mean - scale * rotation @ est_mean
    return rotation, translation, scale


def ate(est_c2w: np.ndarray, gt_c2w: np.ndarray, align: Alignment = "se3", align_origin: bool = False) -> AteResult:
    """Absolute trajectory error of camera positions, frames matched by index.

    Frames whose ground truth or estimate is not finite (NaN or +-inf) are dropped from both. The
    estimate is aligned to the ground truth by `align` (ALIGNMENTS: se3, the benchmark's protocol, or sim3 with
    `align_rigid`; none), or, with `align_origin` (and align none), moved rigidly so that its first usable pose
    is the ground truth's: evo_ape's -a, -as, no flag and --align_origin.
    Raises ValueError for mismatched shapes, an unknown alignment or fewer than 3 usable frames.
    """
    est_c2w = np.asarray(est_c2w, dtype=np.float64)
    gt_c2w = np.asarray(gt_c2w, dtype=np.float64)
    if est_c2w.ndim != 3 or est_c2w.shape[1:] != (4, 4) or est_c2w.shape != gt_c2w.shape:
        raise ValueError(
            f"ate needs estimated and ground-truth poses of equal shape [N, 4, 4], got {est_c2w.shape} "
            f"and {gt_c2w.shape}"
        )
    valid = np.isfinite(gt_c2w).all(axis=(1, 2)) & np.isfinite(est_c2w).all(axis=(1, 2))
    if valid.sum() < 3:
        raise ValueError(
            f"ATE needs at least 3 frames with finite estimated and ground-truth poses, "
            f"got {int(valid.sum())} of {len(valid)}"
        )
    if align not in ALIGNMENTS:
        raise ValueError(f"align must be one of {', '.join(ALIGNMENTS)}; got {align!r}")
    if align_origin and align != "none":
        raise ValueError(f"align_origin replaces the {align} fit; use it with align none")
    est_xyz, gt_xyz = est_c2w[valid, :3, 3], gt_c2w[valid, :3, 3]
    rotation, translation, scale = np.eye(3), np.zeros(3), 1.0
    if align != "none":
        rotation, translation, scale = align_rigid(est_xyz, gt_xyz, with_scale=align == "sim3")
    elif align_origin:
        first = np.flatnonzero(valid)[0]
        origin = gt_c2w[first] @ np.linalg.inv(est_c2w[first])  # the same in either camera-axis convention
        rotation, translation = origin[:3, :3], origin[:3, 3]
    aligned = scale * est_xyz @ rotation.T + translation
    errors = np.linalg.norm(aligned - gt_xyz, axis=1)
    return AteResult(
        rmse=float(np.sqrt(np.mean(errors**2))),
        mean=float(errors.mean()),
        median=float(np.median(errors)),
        max=float(errors.max()),
        std=float(errors.std()),
        errors=errors,
        aligned=aligned,
        valid=valid,
        rotation=rotation,
        translation=translation,
        scale=scale,
    )


def read_trajectory(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM or Replica traj.txt file (detected from the field count) -> (stamps [N], c2w [N,4,4] OpenGL).

    For TUM the stamps are the file's timestamps; for traj.txt they are the frame indices 0..N-1.
    Raises ValueError naming the file and line for a malformed line or an empty file.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"cannot read trajectory file {path}: {exc}") from exc
    rows: list[list[float]] = []
    expected = None
    for number, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.split()
        if expected is None:
            if len(fields) not in (_TUM_FIELDS, _REPLICA_FIELDS):
                raise ValueError(
                    f"{path} line {number}: {len(fields)} values; expected 8 (TUM: timestamp tx ty tz qx qy qz qw) "
                    f"or 16 (Replica traj.txt: a row-major 4x4 camera-to-world matrix)"
                )
            expected = len(fields)
        elif len(fields) != expected:
            raise ValueError(f"{path} line {number}: {len(fields)} values, but earlier lines have {expected}")
        try:
            rows.append([float(f) for f in fields])
        except ValueError:
            raise ValueError(f"{path} line {number}: not a number in {line!r}") from None
    if not rows:
        raise ValueError(f"{path} holds no poses (empty or only comments)")
    values = np.array(rows)
    if expected == _REPLICA_FIELDS:
        return np.arange(len(values), dtype=np.float64), opencv_to_opengl(values.reshape(-1, 4, 4))
    return values[:, 0], opencv_to_opengl(_tum_rows_to_c2w(values[:, 1:], path))


def _tum_rows_to_c2w(rows: np.ndarray, path: Path) -> np.ndarray:
    """[N, 7] (tx ty tz qx qy qz qw) -> [N, 4, 4]; a row with a non-finite value becomes a NaN pose."""
    c2w = np.full((len(rows), 4, 4), np.nan)
    finite = np.isfinite(rows).all(axis=1)
    norms = np.linalg.norm(rows[:, 3:], axis=1)
    bad = np.flatnonzero(finite & (norms < 1e-12))
    if len(bad):
        raise ValueError(f"{path}: pose {bad[0] + 1} has a zero quaternion; expected a unit quaternion qx qy qz qw")
    if finite.any():
        poses = np.tile(np.eye(4), (int(finite.sum()), 1, 1))
        poses[:, :3, :3] = Rotation.from_quat(rows[finite, 3:]).as_matrix()
        poses[:, :3, 3] = rows[finite, :3]
        c2w[finite] = poses
    return c2w


def write_tum_trajectory(path: Path, c2w_gl: np.ndarray, timestamps: np.ndarray) -> None:
    """Write internal OpenGL c2w poses [N,4,4] as a TUM file (OpenCV convention) with the given timestamps [N]."""
    c2w_gl = _check_poses(c2w_gl)
    timestamps = np.asarray(timestamps, dtype=np.float64).reshape(-1)
    if len(timestamps) != len(c2w_gl):
        raise ValueError(f"write_tum_trajectory: {len(timestamps)} timestamps for {len(c2w_gl)} poses")
    c2w_cv = opencv_to_opengl(c2w_gl)
    rows = np.full((len(c2w_cv), 7), np.nan)
    finite = np.isfinite(c2w_cv).all(axis=(1, 2))
    if finite.any():
        rows[finite, :3] = c2w_cv[finite, :3, 3]
        rows[finite, 3:] = Rotation.from_matrix(c2w_cv[finite, :3, :3]).as_quat()
    lines = [_TUM_HEADER]
    for stamp, row in zip(timestamps, rows):
        lines.append(f"{stamp:.6f} " + " ".join(f"{v:.9f}" for v in row) + "\n")
    Path(path).write_text("".join(lines))


def write_replica_traj(path: Path, c2w_gl: np.ndarray) -> None:
    """Write internal OpenGL c2w poses [N,4,4] as Replica traj.txt lines (16 floats, OpenCV convention)."""
    c2w_cv = opencv_to_opengl(_check_poses(c2w_gl))
    lines = (" ".join(f"{v:.12g}" for v in pose.reshape(-1)) + "\n" for pose in c2w_cv)
    Path(path).write_text("".join(lines))


def _check_poses(c2w: np.ndarray) -> np.ndarray:
    c2w = np.asarray(c2w, dtype=np.float64)
    if c2w.ndim != 3 or c2w.shape[1:] != (4, 4):
        raise ValueError(f"expected camera-to-world poses of shape [N, 4, 4], got {c2w.shape}")
    return c2w


def match_frames(
    stamps: np.ndarray,
    n_frames: int,
    frame_timestamps: np.ndarray | None = None,
    max_difference: float = MAX_TIMESTAMP_DIFFERENCE_S,
) -> tuple[np.ndarray, np.ndarray]:
    """Match trajectory stamps [N] to the frames of a sequence -> (rows [M] into the file, frame indices [M]).

    Integer stamps inside 0..n_frames-1 are frame indices (what our writers and traj.txt produce).
    Any other stamps are timestamps: each is matched to the nearest frame timestamp within
    `max_difference` seconds (0.02 s, as the TUM benchmark tool); when several rows match one frame the
    closest wins, and rows without a match are left out.
    """
    stamps = np.asarray(stamps, dtype=np.float64).reshape(-1)
    if len(stamps) == 0:
        raise ValueError("the trajectory holds no poses")
    if np.all(stamps == np.round(stamps)) and stamps.min() >= 0 and stamps.max() < n_frames:
        indices = stamps.astype(np.int64)
        if len(np.unique(indices)) != len(indices):
            raise ValueError("the trajectory names some frame index more than once")
        return np.arange(len(stamps)), indices
    if frame_timestamps is None:
        raise ValueError(
            f"the trajectory's stamps are not frame indices 0..{n_frames - 1} and the sequence has no timestamps "
            f"to match them against; write frame indices as the first column"
        )
    frame_timestamps = np.asarray(frame_timestamps, dtype=np.float64).reshape(-1)
    if len(frame_timestamps) == 0:
        raise ValueError("the sequence has no frame timestamps to match the trajectory against")
    order = np.argsort(frame_timestamps)
    sorted_times = frame_timestamps[order]
    last = len(sorted_times) - 1
    right = np.clip(np.searchsorted(sorted_times, stamps), 0, last)  # first frame at or after each stamp
    left = np.clip(right - 1, 0, last)
    nearest = np.where(np.abs(sorted_times[left] - stamps) <= np.abs(sorted_times[right] - stamps), left, right)
    gap = np.abs(sorted_times[nearest] - stamps)
    rows = np.flatnonzero(gap <= max_difference)
    # closest row first, then keep the first row seen per frame
    rows = rows[np.argsort(gap[rows], kind="stable")]
    frames = order[nearest[rows]]
    _, first = np.unique(frames, return_index=True)
    rows, frames = rows[first], frames[first]
    if len(rows) == 0:
        raise ValueError(f"no trajectory timestamp lies within {max_difference} s of a frame timestamp")
    return rows, frames
