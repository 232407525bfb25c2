"""Download, check, unpack and verify the official dataset archives (`nerfslam datasets fetch`).

Downloads resume: bytes land in `<dest>/.downloads/<archive>.part` and a rerun asks the server for the rest
(HTTP Range). Size and sha256 are checked where they are known. The base URL of every dataset can be
replaced by a mirror (`--mirror` or NERFSLAM_DATASET_MIRROR) holding the same relative paths.
"""

from __future__ import annotations

import hashlib
import http.client
import os
import tarfile
import urllib.error
import urllib.request
import zipfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from tqdm import tqdm

from engine.data import Sequence, find_sequences, open_sequence
from engine.errors import DatasetError

MIRROR_ENV = "NERFSLAM_DATASET_MIRROR"
CHUNK = 1 << 20


@dataclass(frozen=True)
class Archive:
    """One downloadable file: its path relative to the base URL, and its size and sha256 where published."""

    path: str
    size: int | None = None
    sha256: str | None = None

    @property
    def filename(self) -> str:
        return PurePosixPath(self.path).name


@dataclass(frozen=True)
class DatasetSource:
    base_url: str
    archives: tuple[Archive, ...]


# The published archives of each dataset (those NICE-SLAM and Co-SLAM use), at their official hosts.
# None of them publishes a byte size or a checksum (the NeuralRGBD zip is described only as "7.25 GB").
SOURCES = {
    "replica": DatasetSource("https://cvg-data.inf.ethz.ch/nice-slam/data/", (Archive("Replica.zip"),)),
    "neuralrgbd": DatasetSource("http://kaldir.vc.in.tum.de/neural_rgbd/", (Archive("neural_rgbd_data.zip"),)),
    "tum": DatasetSource(
        "https://cvg.cit.tum.de/rgbd/dataset/",
        (
            Archive("freiburg1/rgbd_dataset_freiburg1_desk.tgz"),
            Archive("freiburg2/rgbd_dataset_freiburg2_xyz.tgz"),
            Archive("freiburg3/rgbd_dataset_freiburg3_long_office_household.tgz"),
        ),
    ),
}

SCANNET_INSTRUCTIONS = """\
ScanNet cannot be downloaded automatically: its licence requires each user to agree to the ScanNet Terms
of Use. To get the six scenes of the paper (scene0000_00, scene0059_00, scene0106_00, scene0169_00,
scene0181_00, scene0207_00):
  1. Fill in the ScanNet Terms of Use form (http://www.scan-net.org/ -> "ScanNet Data") and wait for the
     e-mail with the download script download-scannet.py.
  2. Download the raw streams:  python download-scannet.py -o <raw> --id scene0000_00 --type .sens
  3. Export every scene with the official SensReader (github.com/ScanNet/ScanNet, SensReader/python):
       python reader.py --filename <raw>/scans/scene0000_00/scene0000_00.sens \\
           --output_path {dest}/scannet/scene0000_00 \\
           --export_depth_images --export_color_images --export_poses --export_intrinsics
     which writes color/, depth/, pose/ and intrinsic/ for the scene.
  4. Check the layout:  nerfslam datasets verify {dest}/scannet
"""


def archive_url(source: DatasetSource, archive: Archive, mirror: str | None = None) -> str:
    """The URL of `archive`: under the mirror when one is given (argument, else NERFSLAM_DATASET_MIRROR)."""
    base = mirror or os.environ.get(MIRROR_ENV) or source.base_url
    return base.rstrip("/") + "/" + archive.path


def download(url: str, target: Path, size: int | None = None, sha256: str | None = None, progress: bool = True) -> Path:
    """Download `url` to `target`, resuming from `target.part`; check size and sha256 when given.

    An interrupted transfer keeps the .part file and raises a DatasetError saying to run again. A file
    that fails the checks is moved aside to `<target>.bad` (never silently reused) and reported.
    """
    if target.is_file():  # completed and checked by an earlier run
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    part = target.with_name(target.name + ".part")
    have = part.stat().st_size if part.is_file() else 0
    request = urllib.request.Request(url, headers={"Range": f"bytes={have}-"} if have else {})
    try:
        response = urllib.request.urlopen(request, timeout=60)
    except urllib.error.HTTPError as exc:
        if exc.code != 416:  # 416: nothing after our bytes, so the .part is already whole
            raise DatasetError(f"{url}: download failed with HTTP {exc.code} {exc.reason}") from exc
        response = None
    except (urllib.error.URLError, OSError) as exc:
        raise DatasetError(f"{url}: cannot connect ({exc}); check the network or the mirror URL") from exc
    if response is not None:
        with response:
            resumed = response.status == 206 and response.headers.get("Content-Range", "").startswith(f"bytes {have}-")
            if have and not resumed:  # the server ignored the Range header: start again
                have = 0
            remaining = response.headers.get("Content-Length")
            total = have + int(remaining) if remaining is not None else size
            written = _copy(
                response, part, append=have > 0, initial=have, total=total, desc=target.name, progress=progress
            )
        if remaining is not None and written < int(remaining):
            raise DatasetError(
                f"{url}: download interrupted after {have + written} of {total} bytes; "
                f"run the same command again to resume from {part}"
            )
    _check(part, target, size, sha256)
    part.replace(target)
    return target


def _copy(response, part: Path, append: bool, initial: int, total: int | None, desc: str, progress: bool) -> int:
    written = 0
    with (
        open(part, "ab" if append else "wb") as out,
        tqdm(total=total, initial=initial, unit="B", unit_scale=True, desc=desc, disable=not progress) as bar,
    ):
        while True:
            try:
                chunk = response.read(CHUNK)
            except (OSError, http.client.HTTPException):  # connection dropped mid-body: keep what arrived
                break
            if not chunk:
                break
            out.write(chunk)
            written += len(chunk)
            bar.update(len(chunk))
    return written


def _check(part: Path, target: Path, size: int | None, sha256: str | None) -> None:
    actual_size = part.stat().st_size
    problem = None
    if size is not None and actual_size != size:
        problem = f"is {actual_size} bytes, expected {size}"
    elif sha256 is not None:
        digest = hashlib.sha256()
        with open(part, "rb") as f:
            for chunk in iter(lambda: f.read(CHUNK), b""):
                digest.update(chunk)
        if digest.hexdigest() != sha256.lower():
            problem = f"has sha256 {digest.hexdigest()}, expected {sha256.lower()}"
    if problem:
        bad = target.with_name(target.name + ".bad")
        part.replace(bad)
        raise DatasetError(
            f"downloaded {target.name} {problem}; moved it to {bad}. Run again to download it "
            "afresh, or check the mirror"
        )


def unpack(archive: Path, into: Path) -> None:
    """Extract a .zip or .tar.gz/.tgz into `into`, refusing members that would land outside it."""
    into.mkdir(parents=True, exist_ok=True)
    name = archive.name.lower()
    try:
        if name.endswith(".zip"):
            with zipfile.ZipFile(archive) as zf:
                for member in zf.namelist():
                    if not (into / member).resolve().is_relative_to(into.resolve()):
                        raise DatasetError(f"{archive}: member {member!r} would be written outside {into}")
                zf.extractall(into)
        elif name.endswith((".tar.gz", ".tgz")):
            with tarfile.open(archive, "r:gz") as tf:
                tf.extractall(into, filter="data")  # 'data' rejects absolute paths, '..' and device files
        else:
            raise DatasetError(f"{archive}: unknown archive type; expected .zip, .tar.gz or .tgz")
    except (zipfile.BadZipFile, tarfile.TarError, EOFError) as exc:
        raise DatasetError(f"{archive}: corrupt archive ({exc}); delete it and fetch again") from exc


def fetch(
    dataset: str, dest: Path, mirror: str | None = None, progress: bool = True, source: DatasetSource | None = None
) -> list[Sequence]:
    """Download, check and unpack every archive of `dataset` into `<dest>/<dataset>/`, then open every
    sequence found there with its reader. Finished archives are skipped on a rerun. `source` replaces the
    built-in table (tests serve their own archives). Returns the opened sequences."""
    if source is None:
        if dataset not in SOURCES:
            raise DatasetError(f"unknown dataset {dataset!r}; fetch one of {', '.join(SOURCES)} (or scannet)")
        source = SOURCES[dataset]
    dest = Path(dest)
    into = dest / dataset
    downloads = dest / ".downloads"
    for archive in source.archives:
        done_marker = into / f".unpacked-{archive.filename}"
        if done_marker.is_file():
            continue
        path = download(
            archive_url(source, archive, mirror), downloads / archive.filename, archive.size, archive.sha256, progress
        )
        unpack(path, into)
        done_marker.touch()
        path.unlink()  # the unpacked copy is what we keep; the archive would double the disk use
    sequences = [open_sequence(p) for p in find_sequences(into)]
    if not sequences:
        raise DatasetError(f"{into}: the archives unpacked, but no sequence layout was found in them")
    if downloads.is_dir() and not any(downloads.iterdir()):
        downloads.rmdir()
    return sequences
