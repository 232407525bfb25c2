"""`datasets fetch` against archives served on 127.0.0.1 by a small HTTP server with Range support."""

import hashlib
import io
import re
import tarfile
import threading
import zipfile
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest
from tests.support.rgbd import SMALL_K, coded_depths, flat_colours, random_poses

from engine.cli import main
from engine.data import DatasetError
from engine.data.fetch import MIRROR_ENV, Archive, DatasetSource, fetch, unpack
from engine.data.writers import write_neuralrgbd, write_replica


class ArchiveServer(BaseHTTPRequestHandler):
    """Serves `files` by path; honours 'Range: bytes=N-'; can drop the connection part-way (`cut_next`)."""

    files: dict[str, bytes] = {}
    log: list[tuple[str, str | None]] = []
    cut_next: int | None = None  # send only this many body bytes on the next GET, then hang up

    def do_GET(self):
        cls = type(self)
        range_header = self.headers.get("Range")
        cls.log.append((self.path, range_header))
        body = cls.files.get(self.path)
        if body is None:
            self.send_error(404)
            return
        start = int(re.fullmatch(r"bytes=(\d+)-", range_header).group(1)) if range_header else 0
        if start >= len(body):
            self.send_error(416)
            return
        self.send_response(206 if range_header else 200)
        if range_header:
            self.send_header("Content-Range", f"bytes {start}-{len(body) - 1}/{len(body)}")
        self.send_header("Content-Length", str(len(body) - start))
        self.end_headers()
        payload = body[start:]
        if cls.cut_next is not None:
            payload, cls.cut_next = payload[: cls.cut_next], None
            self.close_connection = True
        self.wfile.write(payload)

    def log_message(self, *args):  # keep the test output quiet
        pass


@pytest.fixture
def server():
    handler = type("Handler", (ArchiveServer,), {"files": {}, "log": [], "cut_next": None})
    httpd = ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=httpd.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    thread.start()
    yield handler, f"http://127.0.0.1:{httpd.server_address[1]}"
    httpd.shutdown()
    httpd.server_close()


def replica_zip(tmp_path) -> bytes:
    root = tmp_path / "src" / "Replica"
    write_replica(root, "room0", flat_colours(3, 12, 16), coded_depths(3, 12, 16, 6553.5), random_poses(3), SMALL_K)
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as zf:
        for path in sorted(root.rglob("*")):
            zf.write(path, path.relative_to(root.parent).as_posix())
    return buffer.getvalue()


def test_fetch_resumes_an_interrupted_download(tmp_path, server, monkeypatch):
    handler, url = server
    body = replica_zip(tmp_path)
    handler.files["/Replica.zip"] = body
    monkeypatch.setenv(MIRROR_ENV, url)  # the official host replaced by the loopback mirror
    dest = tmp_path / "datasets"

    handler.cut_next = len(body) // 2
    with pytest.raises(DatasetError, match=r"interrupted after \d+ of \d+ bytes; run the same command again"):
        fetch("replica", dest, progress=False)
    part = dest / ".downloads" / "Replica.zip.part"
    assert part.stat().st_size == len(body) // 2

    sequences = fetch("replica", dest, progress=False)
    assert handler.log[-1] == ("/Replica.zip", f"bytes={len(body) // 2}-")
    assert [(s.name, s.format, len(s)) for s in sequences] == [("room0", "replica", 3)]
    assert (dest / "replica" / "Replica" / "room0" / "traj.txt").is_file()
    assert not (dest / ".downloads").exists()  # the archive is removed once unpacked

    requests = len(handler.log)
    assert len(fetch("replica", dest, progress=False)) == 1  # a rerun only verifies
    assert len(handler.log) == requests


def test_checksum_mismatch_is_reported_and_set_aside(tmp_path, server):
    handler, url = server
    body = replica_zip(tmp_path)
    handler.files["/Replica.zip"] = body
    wrong = hashlib.sha256(b"something else").hexdigest()
    source = DatasetSource(url, (Archive("Replica.zip", size=len(body), sha256=wrong),))
    with pytest.raises(
        DatasetError,
        match=rf"Replica\.zip has sha256 {hashlib.sha256(body).hexdigest()}, "
        rf"expected {wrong}; moved it to .*Replica\.zip\.bad",
    ):
        fetch("replica", tmp_path / "d", progress=False, source=source)
    assert (tmp_path / "d" / ".downloads" / "Replica.zip.bad").read_bytes() == body
    assert not (tmp_path / "d" / "replica").exists()

    short = DatasetSource(url, (Archive("Replica.zip", size=len(body) + 1),))
    with pytest.raises(DatasetError, match=rf"is {len(body)} bytes, expected {len(body) + 1}"):
        fetch("replica", tmp_path / "e", progress=False, source=short)


def test_fetch_tar_gz_with_known_size_and_checksum(tmp_path, server):
    handler, url = server
    scene = write_neuralrgbd(
        tmp_path / "src" / "green_room",
        flat_colours(2, 12, 16),
        coded_depths(2, 12, 16, 1000.0),
        random_poses(2),
        SMALL_K.__class__(16, 12, 14.0, 14.0, 8.0, 6.0),
    )
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w:gz") as tf:
        tf.add(scene, arcname="green_room")
    body = buffer.getvalue()
    handler.files["/sub/scenes.tgz"] = body
    source = DatasetSource(url, (Archive("sub/scenes.tgz", len(body), hashlib.sha256(body).hexdigest()),))
    (sequence,) = fetch("neuralrgbd", tmp_path / "d", progress=False, source=source)
    assert (sequence.name, sequence.format, len(sequence)) == ("green_room", "neuralrgbd", 2)
    assert sequence.bound.tolist() == [[-2.6, 5.6], [-0.3, 3.0], [0.2, 5.1]]


def test_unpack_refuses_paths_outside_the_target(tmp_path):
    archive = tmp_path / "evil.zip"
    with zipfile.ZipFile(archive, "w") as zf:
        zf.writestr("../outside.txt", "x")
    with pytest.raises(DatasetError, match=r"'\.\./outside\.txt' would be written outside"):
        unpack(archive, tmp_path / "into")
    assert not (tmp_path / "outside.txt").exists()


def test_cli_fetch_with_mirror_and_scannet_instructions(tmp_path, server, capsys):
    handler, url = server
    handler.files["/Replica.zip"] = replica_zip(tmp_path)
    assert main(["datasets", "fetch", "replica", "--dest", str(tmp_path / "d"), "--mirror", url]) == 0
    assert "room0: format replica, 3 frames, 3 valid poses, 16x12" in capsys.readouterr().out
    assert main(["datasets", "fetch", "scannet", "--dest", str(tmp_path / "d")]) == 0
    out = capsys.readouterr().out
    assert "Terms of Use" in out and "--export_depth_images --export_color_images --export_poses" in out
    assert main(["datasets", "fetch", "tum", "--dest", str(tmp_path / "t"), "--mirror", url]) == 2
    assert "HTTP 404" in capsys.readouterr().err
