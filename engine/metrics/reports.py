"""What `nerfslam eval` decides and leaves behind besides its table: the protocol it scores a mesh with, the
results file of `--save-results`, the table of `nerfslam eval table` over such files (as evo_res tabulates
evo's), and the SVG figures of `--plot`.
"""

from __future__ import annotations

import json
import math
from html import escape
from pathlib import Path
from typing import Any

import numpy as np

from engine.data.sequence import Sequence
from engine.errors import UserError
from engine.metrics.catalog import METRICS
from engine.metrics.evaluate import EvalProtocol

RESULTS_FORMAT = "nerfslam-eval-results/1"


def chosen_protocol(sequence: Sequence, asked: EvalProtocol | None) -> tuple[EvalProtocol, str]:
    """(protocol, why) for scoring a mesh of `sequence`: `asked` when given, else that of the scenarios the
    sequence belongs to (docs/protocol.md, "evaluation protocols"): symmetric for a generated scene (its folder
    holds the generator's marker; the synthetic scenarios see part of a room), paper for recorded data."""
    from engine.data.synthetic.generate import SYNTHETIC_MARKER

    if asked is not None:
        return asked, "as asked with --protocol"
    if (sequence.root / SYNTHETIC_MARKER).is_file():
        return "symmetric", (
            f"a generated scene ({SYNTHETIC_MARKER}): the synthetic scenarios, the demo's among them, cull both "
            "meshes; --protocol paper to score it against the uncut ground truth"
        )
    return "paper", (
        "recorded data: the scenarios of real datasets score with the paper's protocol; --protocol symmetric for "
        "a sequence that sees only part of the room"
    )


def _finite(value: float | None) -> float | None:
    return None if value is None or not math.isfinite(value) else float(value)


def save_results(
    path: Path,
    *,
    sequence: Sequence,
    trajectory: Path,
    mesh: Path | None,
    options: dict[str, Any],
    metrics: dict[str, float],
    frames: np.ndarray,
    errors_m: np.ndarray,
) -> None:
    """One evaluation as JSON: what was scored, how, its metrics and each frame's position error after alignment."""
    doc = {
        "format": RESULTS_FORMAT,
        "sequence": sequence.name,
        "dataset_format": sequence.format,
        "trajectory": trajectory.name,
        "mesh": None if mesh is None else mesh.name,
        "options": options,
        "metrics": {key: _finite(value) for key, value in metrics.items()},
        "frames": [int(f) for f in frames],
        "ate_errors_cm": [round(100.0 * float(e), 6) for e in errors_m],
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=2) + "\n")


def read_results(path: Path) -> dict[str, Any]:
    """A file `save_results` wrote, or a UserError naming the file and what is wrong with it."""
    try:
        doc = json.loads(path.read_text())
    except OSError as exc:
        raise UserError(f"{path}: cannot read it ({exc.strerror})") from None
    except ValueError:
        raise UserError(f"{path}: not JSON; give files written by `nerfslam eval --save-results`") from None
    if not isinstance(doc, dict) or doc.get("format") != RESULTS_FORMAT or not isinstance(doc.get("metrics"), dict):
        raise UserError(f"{path}: not a results file of `nerfslam eval --save-results` (format {RESULTS_FORMAT})")
    return doc


def format_results_table(named: list[tuple[str, dict[str, Any]]]) -> str:
    """One row per (name, results), one column per metric any of them has (the catalog's order, then others),
    and the alignment and protocol they were made with."""
    present = {key for _, doc in named for key in doc["metrics"]}
    keys = [k for k in METRICS if k in present] + sorted(present - set(METRICS))
    heads = ["results", "sequence", "align", "protocol"] + [
        f"{METRICS[k].label} [{METRICS[k].unit}]" if k in METRICS else k for k in keys
    ]
    rows = []
    for name, doc in named:
        options = doc.get("options", {})
        align = str(options.get("align", "-")) + (" +origin" if options.get("align_origin") else "")
        cells = [name, str(doc.get("sequence", "-")), align, str(options.get("protocol") or "-")]
        for key in keys:
            value = doc["metrics"].get(key)
            precision = METRICS[key].precision if key in METRICS else 3
            cells.append("-" if value is None else f"{value:.{precision}f}")
        rows.append(cells)
    table = [heads, *rows]
    widths = [max(len(r[i]) for r in table) for i in range(len(heads))]
    lines = ["  ".join(v.ljust(w) if i < 4 else v.rjust(w) for i, (v, w) in enumerate(zip(r, widths))) for r in table]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _polyline(points: np.ndarray, colour: str, dash: str = "") -> str:
    coords = " ".join(f"{x:.1f},{y:.1f}" for x, y in points)
    extra = f' stroke-dasharray="{dash}"' if dash else ""
    return f'<polyline fill="none" stroke="{colour}" stroke-width="1.5"{extra} points="{coords}"/>'


def _svg(width: int, height: int, body: list[str], title: str) -> str:
    return (
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" viewBox="0 0 {width} {height}" '
        f'font-family="sans-serif" font-size="12">\n<title>{title}</title>\n'
        f'<rect width="{width}" height="{height}" fill="white"/>\n' + "\n".join(body) + "\n</svg>\n"
    )


def write_plots(out: Path, name: str, gt_xyz: np.ndarray, aligned_xyz: np.ndarray, frames, errors_m) -> list[Path]:
    """trajectory.svg (ground truth and aligned estimate seen from above: the two axes the ground truth spans
    most) and ate_error.svg (each frame's position error after alignment) into `out`; their paths."""
    out.mkdir(parents=True, exist_ok=True)
    name = escape(name)
    size, pad = 480, 40
    spans = np.ptp(gt_xyz, axis=0)
    axes = np.sort(np.argsort(spans)[-2:])
    both = np.concatenate([gt_xyz[:, axes], aligned_xyz[:, axes]])
    low, span = both.min(axis=0), max(float(np.ptp(both, axis=0).max()), 1e-9)

    def to_px(points: np.ndarray) -> np.ndarray:
        unit = (points[:, axes] - low) / span
        return np.stack([pad + unit[:, 0] * (size - 2 * pad), size - pad - unit[:, 1] * (size - 2 * pad)], axis=1)

    label = "xyz"
    trajectory = _svg(
        size,
        size,
        [
            _polyline(to_px(gt_xyz), "#1d2330"),
            _polyline(to_px(aligned_xyz), "#c0392b", "4 2"),
            f'<text x="{pad}" y="20">{name}: ground truth (solid), estimate aligned (dashed, red); '
            f"{label[axes[0]]}-{label[axes[1]]} plane, {span:.2f} m across</text>",
        ],
        f"{name} trajectory",
    )
    width, height = 640, 260
    errors_cm = 100.0 * np.asarray(errors_m, dtype=np.float64)
    frames = np.asarray(frames, dtype=np.float64)
    top = max(float(errors_cm.max()), 1e-9)
    f_low, f_span = float(frames.min()), max(float(np.ptp(frames)), 1.0)
    points = np.stack(
        [pad + (frames - f_low) / f_span * (width - 2 * pad), height - pad - errors_cm / top * (height - 2 * pad)],
        axis=1,
    )
    error = _svg(
        width,
        height,
        [
            f'<line x1="{pad}" y1="{height - pad}" x2="{width - pad}" y2="{height - pad}" stroke="#888"/>',
            f'<line x1="{pad}" y1="{pad}" x2="{pad}" y2="{height - pad}" stroke="#888"/>',
            _polyline(points, "#c0392b"),
            f'<text x="{pad}" y="20">{name}: position error after alignment (max {top:.2f} cm)</text>',
            f'<text x="{pad}" y="{height - 12}">frame {int(f_low)}</text>',
            f'<text x="{width - pad}" y="{height - 12}" text-anchor="end">frame {int(f_low + f_span)}</text>',
            f'<text x="{pad - 4}" y="{pad + 4}" text-anchor="end">{top:.1f}</text>',
            f'<text x="{pad - 4}" y="{height - pad}" text-anchor="end">0</text>',
        ],
        f"{name} ATE per frame",
    )
    written = []
    for filename, text in (("trajectory.svg", trajectory), ("ate_error.svg", error)):
        (out / filename).write_text(text)
        written.append(out / filename)
    return written
