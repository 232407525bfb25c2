"""The text files and folders of every format's reader and writer: listings in frame order, required files,
rows of numbers, 4x4 pose matrices.

Readers raise `DatasetError` naming the file and the line.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from engine.errors import DatasetError


def natural_key(path: Path) -> list:
    """Sort key that orders 'img2' before 'img10' (NeuralRGBD names are not zero-padded)."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", path.name)]


def integer_stem(path: Path) -> int:
    """The integer basename of a ScanNet-style file ('12.jpg' -> 12); DatasetError otherwise."""
    try:
        return int(path.stem)
    except ValueError:
        raise DatasetError(f"{path}: expected an integer file name such as 0{path.suffix}") from None


def require_dir(path: Path, what: str) -> Path:
    """Return `path` if it is a directory, else a DatasetError saying what should be there."""
    if not path.is_dir():
        raise DatasetError(f"{path}: folder is missing (expected {what})")
    return path


def require_file(path: Path, what: str) -> Path:
    """Return `path` if it is a file, else a DatasetError saying what should be there."""
    if not path.is_file():
        raise DatasetError(f"{path}: file is missing (expected {what})")
    return path


def listing(folder: Path, pattern: str, key=None) -> list[Path]:
    """Files in `folder` matching the glob `pattern`, sorted by `key` (default: name); error when none."""
    files = sorted((p for p in folder.glob(pattern) if p.is_file()), key=key or (lambda p: p.name))
    if not files:
        raise DatasetError(f"{folder}: no files matching '{pattern}'")
    return files


def check_counts(counts: dict[str, int]) -> None:
    """Raise a DatasetError listing every source when the per-frame counts differ."""
    if len(set(counts.values())) > 1:
        detail = ", ".join(f"{n} in {name}" for name, n in counts.items())
        raise DatasetError(f"unequal frame counts: {detail}; every frame needs one of each")


def content_lines(path: Path):
    """(line number, stripped text) of every line of a text file that is neither blank nor a '#' comment."""
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        text = line.strip()
        if text and not text.startswith("#"):
            yield number, text


def read_float_rows(path: Path, columns: int) -> list[tuple[int, list[float]]]:
    """Parse a whitespace-separated text file into (line number, floats) rows, skipping blanks and '#'.

    Every row must have exactly `columns` numbers ('nan' and 'inf' are accepted as numbers); a malformed
    line raises a DatasetError naming the file, the line and what was expected.
    """
    require_file(path, f"a text file with {columns} numbers per line")
    rows = []
    for number, text in content_lines(path):
        try:
            values = [float(p) for p in text.split()]
        except ValueError:
            values = None
        if values is None or len(values) != columns:
            raise DatasetError(
                f"{path}, line {number}: expected {columns} numbers separated by spaces, got '{text[:80]}'"
            )
        rows.append((number, values))
    return rows


def read_matrix_file(path: Path) -> np.ndarray:
    """Read one 4x4 matrix written as 4 lines of 4 numbers (ScanNet pose/intrinsic files)."""
    rows = read_float_rows(path, 4)
    if len(rows) != 4:
        raise DatasetError(f"{path}: expected 4 lines of 4 numbers (a 4x4 matrix), found {len(rows)} lines")
    return np.array([values for _, values in rows], dtype=np.float64)


def invalid_to_nan(c2w: np.ndarray) -> np.ndarray:
    """[N, 4, 4] poses with every matrix that holds a NaN or inf replaced by all-NaN (never the identity)."""
    c2w = np.array(c2w, dtype=np.float64)
    c2w[~np.isfinite(c2w).all(axis=(1, 2))] = np.nan
    return c2w


def write_matrix_rows(path: Path, matrices: np.ndarray) -> None:
    """Write [N, 4, 4] matrices as 4N lines of 4 numbers (full float precision; NaN written as 'nan')."""
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [" ".join(repr(float(v)) for v in row) for matrix in matrices for row in matrix]
    path.write_text("\n".join(lines) + "\n")
