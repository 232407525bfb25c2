"""The pages over plain HTTP: error pages that say what to fix, downloads, plot data, server-side paging."""

from __future__ import annotations

import csv
import io
import json

import httpx
import pytest
from tests.support.web_scene import GT_FRAMES

from server.routers.pages import boards as board_pages
from server.routers.pages import runs as run_pages


def get(site, path: str) -> httpx.Response:
    return httpx.get(site.url(path), timeout=30)


@pytest.mark.parametrize(
    ("path", "status", "says"),
    [
        ("/scenarios/nope", 404, "There is no scenario &#39;nope&#39;. The scenarios are: lab, practical"),
        ("/scenarios/lab?sort=speed", 400, "sort by one of: g, f, method, acc_cm"),
        ("/scenarios/lab?order=up", 400, "order=&#39;up&#39;: use asc or desc"),
        ("/scenarios/lab?per_sequence=fps", 400, "per_sequence=&#39;fps&#39; is not a metric of this board"),
        ("/runs?status=done", 400, "use one of: active, queued, running"),
        ("/runs?scenario=nope", 404, "There is no scenario &#39;nope&#39;"),
        ("/runs/999999", 404, "There is no run 999999. The runs are listed at /runs."),
    ],
)
def test_bad_page_requests_get_an_html_page_naming_the_fix(site, path, status, says):
    response = get(site, path)
    assert response.status_code == status
    assert response.headers["content-type"].startswith("text/html")
    assert says in response.text


def test_compare_needs_two_runs_of_one_scenario(site):
    one = get(site, f"/compare?run={site.runs['A']}")
    assert one.status_code == 400 and "at least two different runs" in one.text
    mixed = get(site, f"/compare?run={site.runs['A']}&run={site.runs['P1']}")
    assert mixed.status_code == 400 and "different scenarios (lab, practical)" in mixed.text
    missing = get(site, f"/compare?run={site.runs['A']}&run=999999")
    assert missing.status_code == 404 and "There is no run 999999" in missing.text


def test_config_download_is_the_submitted_config(site):
    from server import models
    from server.db import session_scope

    response = get(site, f"/runs/{site.runs['A']}/config.json")
    assert response.status_code == 200
    assert response.headers["content-disposition"] == f'attachment; filename="run-{site.runs["A"]}-config.json"'
    with session_scope(site.services.factory) as s:
        stored = s.get(models.Run, site.runs["A"]).submission.config
    assert json.loads(response.text) == stored
    assert json.loads(response.text)["field"]["type"] == "dense"


def test_the_viewer_gets_a_small_mesh_as_stored(site):
    from server import models
    from server.db import session_scope

    response = get(site, f"/runs/{site.runs['A']}/sequences/room0/mesh.ply")
    assert response.status_code == 200
    with session_scope(site.services.factory) as s:
        artifact = next(a for a in s.get(models.Run, site.runs["A"]).artifacts if a.kind == "mesh")
        stored = site.services.store.path(artifact.relpath).read_bytes()
    assert response.content == stored  # 1280 triangles: under the decimation limit
    absent = get(site, f"/runs/{site.runs['A']}/sequences/room1/mesh.ply")
    assert absent.status_code == 404 and "has no mesh for sequence 'room1'" in absent.json()["detail"]


def test_the_viewer_gets_the_distance_maps_and_nothing_else(site):
    from engine.mesh.distance_map import read_distance_map
    from tests.support.web_scene import GT_SHIFT_M

    response = get(site, f"/runs/{site.runs['A']}/sequences/room0/accuracy_map.ply")
    assert response.status_code == 200
    assert b"property float distance_m" in response.content[:1000]
    other = get(site, f"/runs/{site.runs['A']}/sequences/room0/completion_map.ply")
    assert other.status_code == 200 and other.content != response.content
    unknown = get(site, f"/runs/{site.runs['A']}/sequences/room0/log.ply")
    assert unknown.status_code == 404
    assert unknown.json()["detail"] == (
        "the viewer shows mesh.ply, accuracy_map.ply, completion_map.ply; there is no log.ply"
    )
    none = get(site, f"/runs/{site.runs['B']}/sequences/room0/accuracy_map.ply")
    assert none.status_code == 404 and "has no accuracy_map for sequence 'room0'" in none.json()["detail"]
    # the seeded maps: the reconstruction is at most GT_SHIFT_M from the ground-truth sphere
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as folder:
        (Path(folder) / "map.ply").write_bytes(response.content)
        distances = read_distance_map(Path(folder) / "map.ply").distances
    assert 0 <= distances.min() < 0.005 and distances.max() == pytest.approx(GT_SHIFT_M, abs=0.005)


def test_the_import_map_is_the_only_inline_script_and_the_csp_allows_just_it(site):
    import base64
    import hashlib
    import re

    response = get(site, f"/runs/{site.runs['A']}")
    inline = re.findall(r"<script(?![^>]*\bsrc=)[^>]*>(.*?)</script>", response.text, re.S)
    import_map = [body for body in inline if '"imports"' in body]
    assert len(import_map) == 1
    digest = base64.b64encode(hashlib.sha256(import_map[0].encode()).digest()).decode()
    csp = response.headers["content-security-policy"]
    assert f"script-src 'self' 'sha256-{digest}';" in csp and "unsafe-inline" not in csp
    assert json.loads(import_map[0])["imports"]["three"] == "/static/vendor/three/three.module.min.js"
    assert get(site, "/static/vendor/three/three.module.min.js").status_code == 200
    assert "MIT License" in get(site, "/static/vendor/three/LICENSE").text


def test_plot_data_of_a_sequence_with_ground_truth(site):
    body = get(site, f"/runs/{site.runs['A']}/sequences/room0/plots.json").json()
    assert body["problems"] == []
    trajectory = body["trajectory"]
    assert trajectory["axes"] == ["x", "y"] and trajectory["frames"] == list(range(GT_FRAMES))
    assert trajectory["ate_rmse_cm"] == pytest.approx(1.0, abs=1e-6)
    assert len(body["curves"]["psnr"]) == len(body["curves"]["depth_l1_cm"]) == 40
    path = trajectory["path_3d"]  # the viewer's 3D paths: every frame's x, y, z (the circle at 1.2 m height)
    assert len(path["estimate"]) == len(path["gt"]) == GT_FRAMES
    assert [row[2] for row in path["gt"]] == pytest.approx([1.2] * GT_FRAMES)
    assert [k["frame"] for k in path["keyframes"]] == [0, 5, 10, 15]
    assert path["camera"] == {"width": 8, "height": 6, "fx": 6.0, "fy": 6.0}
    assert body["curves"]["psnr"][0] == pytest.approx(18.0)


def test_plot_data_of_a_run_stored_before_aligned_trajectories_says_so(site):
    body = get(site, f"/runs/{site.runs['P1']}/sequences/br/plots.json").json()
    assert body["problems"] == [run_pages.NOT_ALIGNED]
    assert body["trajectory"]["gt"] is None and len(body["trajectory"]["estimate"][0]) == GT_FRAMES
    assert body["curves"] is None


def test_runs_are_paged_on_the_server_newest_first(site, monkeypatch):
    monkeypatch.setattr(run_pages, "RUNS_PAGE_SIZE", 5)
    total = len(site.runs)
    second = get(site, "/runs?page=2").text
    newest_first = sorted(site.runs.values(), reverse=True)
    shown = [run_id for run_id in newest_first if f'href="/runs/{run_id}"' in second]
    assert shown == newest_first[5:10]
    assert f"page 2 of {-(-total // 5)} · {total} in all" in second
    assert 'href="/runs?page=1" rel="prev"' in second and 'href="/runs?page=3" rel="next"' in second
    active = get(site, "/runs?status=active").text
    assert f'href="/runs/{site.runs["R"]}"' in active and f'href="/runs/{site.runs["A"]}"' not in active


def test_the_board_is_paged_and_each_page_keeps_its_g_groups(site, monkeypatch):
    monkeypatch.setattr(board_pages, "BOARD_PAGE_SIZE", 2)
    second = get(site, "/scenarios/lab?page=2").text
    table = second.split('id="leaderboard"', 1)[1].split("</table>", 1)[0]  # the figures name every run too
    rows = [name for name in ("C", "A", "B", "D", "E", "X") if f'data-run="{site.runs[name]}"' in table]
    assert rows == ["B", "D"]  # grouped order C A | B D | E X
    assert second.count('class="g"') == 2  # B opens its SDF(direct) part, D its SDF(density) part
    assert "page 2 of 4 · 7 in all" in second  # J, with a failed sequence, is the last page's row


def test_pages_and_assets_name_no_other_host(site):
    """Every URL a page or script names is on this server (no CDN); w3.org names the SVG namespace, never fetched."""
    import re

    paths = [
        "/",
        "/runs",
        "/scenarios/lab",
        f"/runs/{site.runs['A']}",
        "/static/js/run-page.js",
        "/static/js/mesh-viewer.js",
        "/static/js/plots.js",
        "/static/js/compare-page.js",
        "/static/vendor/importmap.json",
        "/static/js/pages.js",
        "/static/js/figures.js",
        "/scenarios/lab/figures/tradeoff.svg",
        "/static/css/site.css",
    ]
    for path in paths:
        response = get(site, path)
        assert response.status_code == 200, path
        foreign = [
            u
            for u in re.findall(r"(?:https?:)?//[\w.-]+", response.text)
            if "127.0.0.1" not in u and not u.endswith("//www.w3.org")
        ]
        assert not foreign, (path, foreign)


def test_the_home_pages_curl_example_validates_as_it_is_printed(site):
    """Copy-paste works: the JSON body shown for `runs/validate` is accepted by the API."""
    import html
    import re
    import shlex

    home = get(site, "/").text
    command = html.unescape(re.search(r'<pre class="command" id="curl-validate">(.*?)</pre>', home, re.S).group(1))
    words = shlex.split(command.replace("\\\n", " "))
    assert words[:4] == ["curl", "-sS", "-X", "POST"] and words[4] == site.url("/api/v1/runs/validate")
    body = json.loads(words[words.index("-d") + 1])
    response = httpx.post(words[4], json=body, timeout=30)
    assert response.status_code == 200, response.text
    assert response.json()["config"]["field"]["type"] == "dense"


def test_an_unofficial_run_is_in_no_ranking_or_export_over_http(site):
    """Over real HTTP (uvicorn on 127.0.0.1): U (12 frames) is in no ranked row, mark or export; asked for, it
    comes apart with its changed key, and its run says so."""
    unofficial = site.runs["U"]
    board = get(site, "/api/v1/leaderboards/lab").json()
    assert unofficial not in [r["run_id"] for r in board["rows"]] and board["unofficial_total"] == 1
    shown = get(site, "/api/v1/leaderboards/lab?unofficial=true").json()
    (row,) = shown["unofficial"]
    assert row["run_id"] == unofficial and row["unofficial_reasons"] == ["changes max_frames"]
    assert row["top_mark"] is None and {c["mark"] for c in row["cells"].values()} == {None}
    best_ate = next(r for r in shown["rows"] if r["cells"]["ate_cm"]["mark"] == "best")
    assert best_ate["run_id"] == site.runs["D"]
    exported = list(csv.DictReader(io.StringIO(get(site, "/api/v1/leaderboards/lab?format=csv").text)))
    assert str(unofficial) not in [r["run_id"] for r in exported] and "run U" not in [r["method"] for r in exported]
    assert "run U" not in get(site, "/api/v1/leaderboards/lab?format=latex").text
    flagged = list(csv.DictReader(io.StringIO(get(site, "/api/v1/leaderboards/lab?format=csv&unofficial=true").text)))
    (u,) = [r for r in flagged if r["run_id"] == str(unofficial)]
    assert (u["official"], u["unofficial_reasons"], u["top_mark"]) == ("no", "changes max_frames", "")
    run = get(site, f"/api/v1/runs/{unofficial}").json()
    assert (run["official"], run["protocol_changes"], run["track"]) == (False, ["max_frames"], "paper")
    quick = get(site, "/api/v1/leaderboards/lab?track=quick").json()
    assert [r["run_id"] for r in quick["rows"]] == [site.runs["K"]] and quick["published"] == []
