"""The pages in a real headless Chromium against the app on loopback (see conftest.py and
tests/support/web_scene.py).

Every test's page fixture also asserts that no request left 127.0.0.1 and that no script raised.
"""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image
from tests.support.web_scene import FAILED_ERROR, FAILED_SEQUENCE, sequence_offsets

pytestmark = pytest.mark.browser

# hand-ranked from tests/support/web_scene.py LAB_RUNS: (best, second) per column; the lab layout marks two places
LAB_MARKS = {
    "acc_cm": ("D", "A"),
    "comp_cm": ("D", "E"),
    "comp_ratio": ("D", "A"),
    "ate_cm": ("D", "A"),
    "procedural_psnr": ("B", "A"),
    "procedural_depth_l1_cm": ("A", "B"),
    "tracking_ms": ("B", "D"),
    "mapping_ms": ("A", "B"),
}
# marked places: A 6 (2 firsts), D 5 (4 firsts), B 4, E 1, C none
LAB_TOP5 = {"A": "1", "D": "2", "B": "3", "E": "4"}
# the practical layout marks a third place in its target columns only
PRACTICAL_THIRDS = {"ate_cm": "P1", "procedural_psnr": "P4", "procedural_depth_l1_cm": "P3"}
MESH_BACKGROUND = np.array([245, 245, 247])  # mesh-viewer.js BACKGROUND (0xf5f5f7)


def board_rows(site, page) -> list[str]:
    """The seeded names of the board's rows, top to bottom."""
    names = {run_id: name for name, run_id in site.runs.items()}
    ids = page.eval_on_selector_all("#leaderboard tbody tr[data-run]", "rows => rows.map(r => Number(r.dataset.run))")
    return [names[i] for i in ids]


def marked(site, page, mark: str) -> dict[str, list[str]]:
    """metric key -> seeded names of the rows whose cell in that column carries `mark`."""
    names = {run_id: name for name, run_id in site.runs.items()}
    cells = page.eval_on_selector_all(
        f"#leaderboard td.{mark}", "cells => cells.map(c => [c.dataset.key, Number(c.closest('tr').dataset.run)])"
    )
    out: dict[str, list[str]] = {}
    for key, run_id in cells:
        out.setdefault(key, []).append(names[run_id])
    return out


def cell(site, page, run: str, key: str):
    return page.locator(f'#leaderboard tr[data-run="{site.runs[run]}"] td[data-key="{key}"]')


def foreground(png: bytes) -> np.ndarray:
    """The pixels of a screenshot that differ clearly from the viewer's background colour."""
    pixels = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    return pixels[np.abs(pixels - MESH_BACKGROUND).max(axis=-1) > 12]


def test_lab_board_shows_the_rows_grouped_with_the_papers_marks(site, page, artifacts_dir):
    page.goto(site.url("/scenarios/lab"))
    # by G, then F in the paper's order; J (office4 failed) after the complete runs
    assert board_rows(site, page) == ["C", "A", "B", "D", "E", "X", "J"]
    groups = page.eval_on_selector_all("#leaderboard td.g", "cells => cells.map(c => [c.textContent, c.rowSpan])")
    assert groups == [["SDF(direct)", 3], ["SDF(density)", 2], ["external", 1], ["SDF(direct)", 1]]
    assert "external" in page.locator(f'#leaderboard tr[data-run="{site.runs["X"]}"] td.method').inner_text()
    assert cell(site, page, "A", "ate_cm").inner_text() == "1.37"
    assert cell(site, page, "B", "tracking_ms").inner_text() == "197"

    best, second = marked(site, page, "best"), marked(site, page, "second")
    assert best == {key: [b] for key, (b, _) in LAB_MARKS.items()}
    assert second == {key: [s] for key, (_, s) in LAB_MARKS.items()}
    assert marked(site, page, "third") == {}
    style = "c => { const s = getComputedStyle(c); return [s.fontWeight, s.color, s.textDecorationLine]; }"
    assert cell(site, page, "D", "ate_cm").evaluate(style) == ["700", "rgb(29, 35, 48)", "none"]  # bold
    assert cell(site, page, "A", "ate_cm").evaluate(style) == ["700", "rgb(31, 95, 209)", "none"]  # blue bold
    assert cell(site, page, "C", "ate_cm").evaluate(style)[0] == "400"

    tops = page.eval_on_selector_all(
        "#leaderboard sup.top5", "sups => sups.map(s => [Number(s.closest('tr').dataset.run), s.textContent])"
    )
    names = {run_id: name for name, run_id in site.runs.items()}
    assert {names[run_id]: mark for run_id, mark in tops} == LAB_TOP5
    in_progress = page.locator("#in-progress tbody tr").all_inner_texts()
    assert len(in_progress) == 2 and "run R" in in_progress[0] and "run Q" in in_progress[1]
    page.screenshot(path=artifacts_dir / "board-lab.png", full_page=True)


def test_an_unofficial_run_is_never_ranked_and_shows_apart_with_its_changed_keys(site, page, artifacts_dir):
    """U has the best numbers of every column, on 12 frames a sequence: not on the ranked board, not marked; its
    block (asked for) names max_frames. The paper's rows sit in a block of their own beside the measured ones."""
    page.goto(site.url("/scenarios/lab"))
    unofficial = site.runs["U"]
    assert page.locator(f'#leaderboard tr[data-run="{unofficial}"]').count() == 0
    assert cell(site, page, "D", "ate_cm").get_attribute("class") == "best"  # 1.31: U's 0.15 takes no mark
    assert page.locator("#unofficial").count() == 0
    page.click("#toggle-unofficial")
    page.wait_for_selector("#unofficial")
    row = page.locator(f'#unofficial-runs tr[data-run="{unofficial}"]')
    assert row.locator("[data-reason]").all_inner_texts() == ["changes max_frames"]
    assert row.locator('td[data-key="ate_cm"]').inner_text() == "0.15"
    assert row.locator("td.best, td.second, td.third, sup").count() == 0
    assert page.locator(f'#leaderboard tr[data-run="{unofficial}"]').count() == 0
    # the paper's own Table 3 below, never ranked: Dense x SDF(density)'s printed ATE with its printed mark
    printed = page.locator('#published-rows tr[data-row="SDF(density) / Dense"] td[data-key="ate_cm"]')
    assert printed.inner_text() == "1.31" and printed.get_attribute("class") == "best"
    page.locator("#unofficial").screenshot(path=artifacts_dir / "board-unofficial.png")


def test_the_quick_track_ranks_its_own_runs(site, page):
    page.goto(site.url("/scenarios/lab"))
    assert page.locator(f'#leaderboard tr[data-run="{site.runs["K"]}"]').count() == 0
    page.click('#tracks a[data-track="quick"]')
    page.wait_for_selector('#tracks strong[data-track="quick"]')
    assert board_rows(site, page) == ["K"]
    assert page.locator("#published").count() == 0  # the paper's numbers are of the paper protocol


def test_practical_board_underlines_third_places_in_its_target_columns(site, page):
    page.goto(site.url("/scenarios/practical"))
    assert marked(site, page, "third") == {key: [run] for key, run in PRACTICAL_THIRDS.items()}
    decoration = cell(site, page, "P1", "ate_cm").evaluate("c => getComputedStyle(c).textDecorationLine")
    assert decoration == "underline"


def test_sorting_by_ate_reorders_the_rows(site, page):
    page.goto(site.url("/scenarios/lab"))
    ate_head = page.locator('#leaderboard th[data-key="ate_cm"]')
    with page.expect_navigation():
        ate_head.locator("a").click()
    assert board_rows(site, page) == ["D", "A", "B", "E", "C", "X", "J"]  # 1.31 1.37 1.40 1.49 14.41 30, fail
    assert page.locator('#leaderboard th[data-key="ate_cm"]').get_attribute("aria-sort") == "ascending"
    assert page.locator("#leaderboard td.g").count() == 0  # a sorted board is not grouped by G
    with page.expect_navigation():
        page.locator('#leaderboard th[data-key="ate_cm"] a').click()
    assert board_rows(site, page) == ["X", "C", "E", "B", "A", "D", "J"]  # a run that failed stays last
    assert page.locator('#leaderboard th[data-key="ate_cm"]').get_attribute("aria-sort") == "descending"
    with page.expect_navigation():  # higher is better: the first click puts the best PSNR first
        page.locator('#leaderboard th[data-key="procedural_psnr"] a').click()
    assert board_rows(site, page) == ["B", "A", "D", "E", "C", "X", "J"]


def test_a_failed_run_shows_fail_cells_on_the_board_and_on_its_sequence_board(site, page, artifacts_dir):
    page.goto(site.url("/scenarios/lab?per_sequence=ate_cm"))
    row = page.locator(f'#leaderboard tr[data-run="{site.runs["J"]}"]')
    means = row.locator("td[data-key]").all_inner_texts()
    assert means == ["fail"] * 8  # one per column of the lab layout
    assert row.locator("td[data-key]").first.evaluate("c => getComputedStyle(c).color") == "rgb(179, 38, 30)"
    per_sequence = row.locator("td.per-sequence").all_inner_texts()
    offsets = sequence_offsets(8)
    assert per_sequence == [f"{1.40 + o:.2f}" for o in offsets[:7]] + ["fail"]  # office4 is the 8th sequence
    assert row.locator(f'[data-failed="{FAILED_SEQUENCE}"]').inner_text() == f"failed {FAILED_SEQUENCE}"
    assert page.locator("#incomplete").inner_text().startswith("A sequence failed or diverged")
    page.screenshot(path=artifacts_dir / "board-fail.png", full_page=True)
    # its own board: every other run ranked on office4, J last with fail
    with page.expect_navigation():
        page.locator(f'#sequence-boards a[data-sequence-board="{FAILED_SEQUENCE}"]').click()
    assert page.url.endswith(f"/scenarios/lab/sequences/{FAILED_SEQUENCE}")
    assert board_rows(site, page)[-1] == "J" and len(board_rows(site, page)) == 7
    assert cell(site, page, "J", "ate_cm").inner_text() == "fail"
    assert cell(site, page, "D", "ate_cm").inner_text() == f"{1.31 + offsets[7]:.2f}"
    # on room0, which J finished, it is ranked like any other run: J is B's config again, so the two are one row
    # of two runs with B's numbers and no spread
    page.goto(site.url("/scenarios/lab/sequences/room0"))
    assert page.locator(f'#leaderboard tr[data-run="{site.runs["B"]}"]').count() == 0
    assert cell(site, page, "J", "ate_cm").inner_text() == f"{1.40 + offsets[0]:.2f} ± 0.00"
    assert page.locator(f'#leaderboard tr[data-run="{site.runs["J"]}"] [data-n="2"]').count() == 1
    assert page.locator("#incomplete").count() == 0


def test_filters_and_per_sequence_columns(site, page):
    page.goto(site.url("/scenarios/lab"))
    with page.expect_navigation():
        page.select_option('select[name="g"]', "SDF(density)")
    assert board_rows(site, page) == ["D", "E"]
    with page.expect_navigation():
        page.select_option('select[name="per_sequence"]', "ate_cm")
    assert board_rows(site, page) == ["D", "E"]  # the filter stays
    heads = page.locator("#leaderboard thead th.per-sequence").all_inner_texts()
    assert heads[1:] == ["room0", "room1", "room2", "office0", "office1", "office2", "office3", "office4"]
    row = page.locator(f'#leaderboard tr[data-run="{site.runs["D"]}"] td.per-sequence').all_inner_texts()
    assert row == [f"{1.31 + offset:.2f}" for offset in sequence_offsets(8)]
    with page.expect_navigation():
        page.select_option('select[name="f"]', "Tri.")
    assert board_rows(site, page) == ["E"]
    page.goto(site.url("/scenarios/lab"))
    assert page.locator('select[name="kind"] option').all_inner_texts() == ["all", "engine", "external"]
    with page.expect_navigation():
        page.select_option('select[name="kind"]', "external")
    assert board_rows(site, page) == ["X"]


VIEWER = "#mesh-viewer"
CANVAS = "#mesh-viewer canvas.mesh-viewer"


def open_viewer(site, page):
    """The run page of run A with its viewer ready (mesh, distance maps and paths loaded and drawn)."""
    page.goto(site.url(f"/runs/{site.runs['A']}"))
    page.wait_for_selector(f"{VIEWER}[data-state=ready]", timeout=30_000)
    page.wait_for_timeout(300)  # let the first frame reach the compositor
    return page.locator(CANVAS)


def settle(page):
    """Wait for the viewer: the distance maps load on first use, and it draws on the next animation frame."""
    page.wait_for_selector(f"{VIEWER}[data-state=ready]", timeout=30_000)
    page.wait_for_timeout(250)


def pixels(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def yellowish(png: bytes) -> int:
    """How many pixels wear the colour map's top end (viridis yellow), lit or not."""
    rgb = pixels(png)
    return int(((rgb[..., 0] > 140) & (rgb[..., 1] > 130) & (rgb[..., 2] < 90)).sum())


def reddish(png: bytes) -> int:
    """Pixels of the estimated path's colour (#c0392b)."""
    rgb = pixels(png)
    return int(((rgb[..., 0] > 150) & (rgb[..., 1] < 90) & (rgb[..., 2] < 80)).sum())


def test_run_page_draws_the_trajectory_curves_and_an_interactive_mesh(site, page, artifacts_dir):
    canvas = open_viewer(site, page)
    page.wait_for_selector("#plot-trajectory svg")
    series = page.eval_on_selector_all("#plot-trajectory svg g[data-series]", "gs => gs.map(g => g.dataset.series)")
    assert series == ["ground truth", "estimate (aligned)"]
    assert page.locator("#plot-trajectory polyline").count() == 2
    assert "ATE RMSE 1.00 cm" in page.locator("#plot-error svg").text_content()
    for plot in ("#plot-psnr", "#plot-depth"):
        points = page.locator(f"{plot} polyline").get_attribute("points").split()
        assert len(points) == 40  # one per mapping iteration of curves.json
    assert page.locator(f"{VIEWER} [data-status]").inner_text().startswith("642 vertices, 1,280 triangles")
    assert page.locator("#downloads a").all_inner_texts() == [
        "accuracy_map",
        "completion_map",
        "curves",
        "mesh",
        "trajectory_plot",
        "trajectory_tum",
    ]

    first = canvas.screenshot()
    mesh = foreground(first)
    box = canvas.bounding_box()
    assert len(mesh) > 0.03 * box["width"] * box["height"]  # the mesh covers a good part of the canvas
    assert len(np.unique(mesh // 16, axis=0)) > 20  # in many vertex colours, not one flat colour
    page.screenshot(path=artifacts_dir / "run-page.png", full_page=True)

    centre = (box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    page.mouse.move(*centre)
    page.mouse.down()
    page.mouse.move(centre[0] + 150, centre[1] + 40, steps=5)
    page.mouse.up()
    settle(page)
    rotated = canvas.screenshot()
    assert rotated != first  # dragging turned the mesh
    page.mouse.move(*centre)
    page.mouse.down(button="right")
    page.mouse.move(centre[0] - 120, centre[1], steps=5)
    page.mouse.up(button="right")
    settle(page)
    panned = canvas.screenshot()
    assert panned != rotated  # right-dragging moved the view
    page.mouse.move(*centre)
    page.mouse.wheel(0, -600)
    settle(page)
    page.click(f"{VIEWER} [data-control=reset]")
    settle(page)
    after_reset = pixels(canvas.screenshot())
    assert np.abs(after_reset - pixels(first)).max() < 3  # reset: the first view again


def test_the_viewer_zooms_and_its_screenshot_button_saves_a_png(site, page):
    canvas = open_viewer(site, page)
    before = len(foreground(canvas.screenshot()))
    box = canvas.bounding_box()
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    page.mouse.wheel(0, -600)
    settle(page)
    assert len(foreground(canvas.screenshot())) > 1.5 * before  # zoomed in: the mesh fills more of it
    page.select_option(f"{VIEWER} [data-control=shading]", "error")
    with page.expect_download() as download:
        page.click(f"{VIEWER} [data-control=screenshot]")
    assert download.value.suggested_filename == f"run-{site.runs['A']}-room0-error.png"
    png = Image.open(download.value.path())
    width, height = page.eval_on_selector(CANVAS, "c => [c.width, c.height]")
    # the drawing buffer as shown, and 60 px of colour bar under it
    assert png.format == "PNG" and png.size == (width, height + 60)


def test_the_viewer_draws_at_the_devices_pixel_ratio_and_follows_resizes(site, browser):
    context = browser.new_context(viewport={"width": 1000, "height": 900}, device_scale_factor=2)
    tab = context.new_page()
    try:
        tab.goto(site.url(f"/runs/{site.runs['A']}"))
        tab.wait_for_selector(f"{VIEWER}[data-state=ready]", timeout=30_000)
        size = "c => [c.width, c.height, c.clientWidth, c.clientHeight]"
        settle(tab)
        width, height, css_width, css_height = tab.eval_on_selector(CANVAS, size)
        assert (width, height) == (2 * css_width, 2 * css_height)
        tab.set_viewport_size({"width": 700, "height": 900})
        settle(tab)
        width, height, css_width, css_height = tab.eval_on_selector(CANVAS, size)
        assert css_width < 700 and (width, height) == (2 * css_width, 2 * css_height)
    finally:
        context.close()


def test_the_heat_maps_colours_follow_the_colour_bars_maximum(site, page, artifacts_dir):
    canvas = open_viewer(site, page)
    colours = canvas.screenshot()
    page.select_option(f"{VIEWER} [data-control=shading]", "error")
    settle(page)
    assert page.locator(f"{VIEWER}[data-shading=error] canvas.colour-bar").is_visible()
    default = canvas.screenshot()  # clipped at 5 cm: the 0..6 cm distances span the whole map
    assert default != colours
    page.screenshot(path=artifacts_dir / "run-page-heat-map.png", full_page=True)
    page.fill(f"{VIEWER} [data-control=clip]", "1")
    settle(page)
    tight = canvas.screenshot()  # most of the sphere is more than 1 cm off: yellow
    page.fill(f"{VIEWER} [data-control=clip]", "20")
    settle(page)
    loose = canvas.screenshot()  # every distance under a third of the bar: no yellow
    assert yellowish(tight) > 0.02 * len(foreground(tight))
    assert yellowish(tight) > 10 * yellowish(loose)
    assert yellowish(default) > yellowish(loose)
    page.select_option(f"{VIEWER} [data-control=shading]", "normals")
    settle(page)
    assert canvas.screenshot() not in (colours, default)


def test_the_ground_truth_shows_overlaid_or_side_by_side_coloured_by_its_completion(site, page, artifacts_dir):
    canvas = open_viewer(site, page)
    page.uncheck(f"{VIEWER} [data-control=paths]")
    settle(page)
    alone = canvas.screenshot()
    page.select_option(f"{VIEWER} [data-control=gt]", "overlay")
    settle(page)
    overlay = canvas.screenshot()
    assert overlay != alone
    assert len(foreground(overlay)) > 1.1 * len(foreground(alone))  # the box under the sphere appears
    page.select_option(f"{VIEWER} [data-control=gt]", "side")
    settle(page)
    side = pixels(canvas.screenshot())
    half = side.shape[1] // 2
    left, right = foreground_count(side[:, :half]), foreground_count(side[:, half:])
    assert left > 0 and right > 0  # the reconstruction left, the ground truth right
    # completion view: the box the reconstruction lacks is far from it, at the top of the colour bar
    page.select_option(f"{VIEWER} [data-control=shading]", "error")
    settle(page)
    completion = canvas.screenshot()
    right_half = pixels(completion)[:, half:]
    assert yellowish(_png(right_half)) > 0.05 * foreground_count(right_half)
    page.screenshot(path=artifacts_dir / "run-page-ground-truth.png", full_page=True)


def test_the_camera_paths_draw_in_3d_with_a_frame_slider(site, page, artifacts_dir):
    canvas = open_viewer(site, page)
    with_paths = canvas.screenshot()
    page.uncheck(f"{VIEWER} [data-control=paths]")
    settle(page)
    without = canvas.screenshot()
    assert reddish(with_paths) > 200 and reddish(without) < reddish(with_paths) / 10
    info = page.locator(f"{VIEWER} [data-frame-info]")
    assert info.inner_text() == "frame 0 · position error 1.00 cm"
    page.check(f"{VIEWER} [data-control=paths]")
    page.locator(f"{VIEWER} [data-control=frame]").fill("7")
    settle(page)
    assert info.inner_text() == "frame 7 · position error 1.00 cm"
    assert page.get_attribute(VIEWER, "data-frame") == "7"
    assert canvas.screenshot() != with_paths  # the marker moved
    page.screenshot(path=artifacts_dir / "run-page-trajectory-3d.png", full_page=True)


def foreground_count(rgb: np.ndarray) -> int:
    return int((np.abs(rgb - MESH_BACKGROUND).max(axis=-1) > 12).sum())


def _png(rgb: np.ndarray) -> bytes:
    out = io.BytesIO()
    Image.fromarray(rgb.astype(np.uint8)).save(out, format="PNG")
    return out.getvalue()


def test_a_failed_sequence_shows_its_error_and_where_its_owner_gets_the_log(site, page):
    page.goto(site.url(f"/runs/{site.runs['J']}"))
    assert page.locator("#run-page [data-status]").first.inner_text() == "partial"
    row = page.locator(f'#sequence-table tr[data-sequence="{FAILED_SEQUENCE}"]')
    assert row.locator("td.fail").inner_text() == "fail"
    error = page.locator(f'tr[data-sequence-error="{FAILED_SEQUENCE}"]')
    assert error.locator(".error-message").inner_text() == FAILED_ERROR
    assert "frame 12 loss nan" not in page.content()  # the log is not for visitors (docs/rest.md)
    assert f"/api/v1/runs/{site.runs['J']}/artifacts/{FAILED_SEQUENCE}/log" in error.locator(".log-note").inner_text()
    assert page.locator('#sequence-table tr[data-sequence="room0"] [data-status]').inner_text() == "succeeded"


def test_live_progress_comes_from_the_json_api(site, page):
    with page.expect_response(lambda r: r.url.endswith(f"/api/v1/runs/{site.runs['R']}")):
        page.goto(site.url("/"))
    row = page.locator(f'#latest-runs tr[data-live-run="/api/v1/runs/{site.runs["R"]}"]')
    page.wait_for_function("row => row.querySelector('[data-progress] progress') !== null", arg=row.element_handle())
    assert "0/8 sequences · room0: tracking frame 10/20 · ATE so far 0.84 cm" in row.inner_text()
    fraction = row.locator("progress").evaluate("p => p.value")
    assert fraction == pytest.approx((10 / 20) / 8)

    page.goto(site.url(f"/runs/{site.runs['R']}"))
    room0 = page.locator('#sequence-table tr[data-sequence="room0"]')
    # the server renders the status; the progress text appears only once the page's first poll returns
    page.wait_for_function(
        "row => row.querySelector('[data-sequence-progress]').textContent !== ''", arg=room0.element_handle()
    )
    assert room0.locator("[data-status]").inner_text() == "running"
    assert room0.locator("[data-sequence-progress]").inner_text().strip() == "tracking 10/20"
    assert page.locator('#sequence-table tr[data-sequence="room1"] [data-status]').inner_text() == "pending"


def test_compare_two_runs_picked_on_the_board(site, page):
    page.goto(site.url("/scenarios/lab"))
    for name in ("A", "D"):
        page.locator(f'#leaderboard tr[data-run="{site.runs[name]}"] input[type=checkbox]').check()
    with page.expect_navigation():
        page.get_by_role("button", name="Compare selected runs").click()
    assert page.url.endswith(f"/compare?run={site.runs['A']}&run={site.runs['D']}")
    mean = lambda key: page.locator(f'#compare-table tr[data-metric="{key}"][data-sequence="mean"] td')  # noqa: E731
    ate = mean("ate_cm")
    assert ate.nth(1).inner_text() == "1.37" and ate.nth(2).inner_text() == "1.31 (-0.06)"
    assert ate.nth(2).get_attribute("class") == "better"
    psnr = mean("procedural_psnr")
    assert psnr.nth(2).inner_text() == "27.77 (-0.11)" and psnr.nth(2).get_attribute("class") == "worse"
    room0 = page.locator('#compare-table tr[data-metric="ate_cm"][data-sequence="room0"] td').all_inner_texts()
    assert room0[1:] == [f"{1.37 - 0.35:.2f}", f"{1.31 - 0.35:.2f} (-0.06)"]
    differing = page.locator("#compare-config tbody code").all_inner_texts()
    assert "renderer.type" in differing and '"sdf_density"' in differing


def test_the_tradeoff_plot_has_a_point_per_run_and_exports_a_png(site, page, artifacts_dir):
    page.goto(site.url("/scenarios/lab"))
    # a point per complete run: a run with a failed sequence has no mean ATE to plot
    rows = page.eval_on_selector_all(
        "#leaderboard tbody tr[data-run][data-complete=true]", "rows => rows.map(r => Number(r.dataset.run))"
    )
    figure = page.locator("#figure-tradeoff")
    points = figure.locator("circle.point")
    assert sorted(points.evaluate_all("cs => cs.map(c => Number(c.dataset.run))")) == sorted(rows)
    assert len(rows) == 6
    # drawn inside the plot: every point's box within the figure's
    box = figure.locator("svg").bounding_box()
    for i in range(points.count()):
        p = points.nth(i).bounding_box()
        assert box["x"] <= p["x"] and p["x"] + p["width"] <= box["x"] + box["width"]
        assert box["y"] <= p["y"] and p["y"] + p["height"] <= box["y"] + box["height"]
    # D (1.31 cm, 253 ms) is on the front, below and left of C (14.41 cm, 293 ms)
    at = {name: points.locator(f"xpath=self::*[@data-run='{site.runs[name]}']").bounding_box() for name in "CD"}
    assert at["D"]["y"] > at["C"]["y"] and at["D"]["x"] < at["C"]["x"]

    with page.expect_download() as download_info:
        figure.locator("[data-export-png]").click()
    download = download_info.value
    assert download.suggested_filename == "lab-tradeoff.png"
    png = download.path().read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    image = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    width, height = (int(figure.locator("svg").get_attribute(a)) for a in ("width", "height"))
    assert image.shape == (2 * height, 2 * width, 3)  # twice the SVG's size
    blue = np.abs(image - np.array([0x1F, 0x5F, 0xD1])).max(axis=-1) < 16  # the first G's points (SDF(direct))
    assert blue.sum() > 100
    (artifacts_dir / "board-tradeoff.png").write_bytes(png)

    svg = page.request.get(site.url(figure.locator("a", has_text="Export SVG").get_attribute("href")))
    assert svg.status == 200 and svg.headers["content-type"] == "image/svg+xml"
    assert svg.text().count('class="point"') == 6
    page.locator("#figures").screenshot(path=artifacts_dir / "board-figures.png")


def test_compare_shows_the_runs_meshes_side_by_side_under_one_camera(site, page, artifacts_dir):
    a, b = site.runs["A"], site.runs["B"]
    page.goto(site.url(f"/compare?run={a}&run={b}"))
    for run in (a, b):
        page.wait_for_selector(f"#compare-viewer-{run}[data-state=ready]", timeout=30_000)
    page.wait_for_timeout(250)
    first, second = (page.locator(f"#compare-viewer-{run} canvas.mesh-viewer") for run in (a, b))
    assert page.locator(f"#compare-viewer-{a} [data-status]").inner_text().startswith("642 vertices")
    sphere, cube = first.screenshot(), second.screenshot()
    assert len(foreground(sphere)) > 0 and len(foreground(cube)) > 0 and sphere != cube  # each run's own mesh
    page.screenshot(path=artifacts_dir / "compare-meshes.png", full_page=True)
    box = first.bounding_box()
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    page.mouse.down()
    page.mouse.move(box["x"] + box["width"] / 2 + 160, box["y"] + box["height"] / 2, steps=5)
    page.mouse.up()
    page.wait_for_timeout(250)
    assert first.screenshot() != sphere
    assert second.screenshot() != cube  # dragging the first view turned the second with it
    camera = "id => { const v = document.getElementById(id); return v.dataset.state; }"
    assert page.evaluate(camera, f"compare-viewer-{b}") == "ready"


def test_a_one_finger_drag_turns_the_mesh_on_a_touch_screen(site, browser):
    context = browser.new_context(viewport={"width": 1000, "height": 900}, has_touch=True)
    tab = context.new_page()
    try:
        tab.goto(site.url(f"/runs/{site.runs['A']}"))
        tab.wait_for_selector(f"{VIEWER}[data-state=ready]", timeout=30_000)
        settle(tab)
        canvas = tab.locator(CANVAS)
        canvas.scroll_into_view_if_needed()
        before = canvas.screenshot()
        box = canvas.bounding_box()
        x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
        cdp = context.new_cdp_session(tab)
        cdp.send("Input.dispatchTouchEvent", {"type": "touchStart", "touchPoints": [{"x": x, "y": y}]})
        for step in range(1, 8):
            cdp.send("Input.dispatchTouchEvent", {"type": "touchMove", "touchPoints": [{"x": x + 20 * step, "y": y}]})
        cdp.send("Input.dispatchTouchEvent", {"type": "touchEnd", "touchPoints": []})
        settle(tab)
        changed = np.abs(pixels(canvas.screenshot()) - pixels(before)).max(axis=-1) > 40
        assert changed.mean() > 0.005  # the sphere and the paths turned, not a few pixels of noise
    finally:
        context.close()
