"""The board figures' routes (/scenarios/{slug}/figures/{name}.svg): status, content type, one point or bar per
run with the board's numbers, escaped method names, and the refusals that name the parameter."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import pytest

from tests.service.test_boards import seed_run

NS = {"svg": "http://www.w3.org/2000/svg"}
HOSTILE = "<script>alert(1)</script> & \"Dense\" 'grid'"
# the lab layout's columns the figures draw; seed_run adds a sequence's position / 100 to each value
LAB = {"acc_cm": 2.0, "comp_cm": 5.0, "comp_ratio": 80.0, "ate_cm": 1.5, "tracking_ms": 250.0, "mapping_ms": 300.0}


@pytest.fixture
def seeded(api):
    fast = seed_run(api, "lab", HOSTILE, {**LAB, "ate_cm": 3.0, "tracking_ms": 20.0})
    slow = seed_run(api, "lab", "slow but right", LAB)
    return {"fast": fast, "slow": slow}


def figure(api, name: str, query: str = "") -> ET.Element:
    resp = api.client.get(f"/scenarios/lab/figures/{name}.svg{query}")
    assert resp.status_code == 200, resp.text
    assert resp.headers["content-type"] == "image/svg+xml"
    assert resp.headers["content-disposition"] == f'inline; filename="lab-{name}.svg"'
    assert "<script" not in resp.text
    return ET.fromstring(resp.text)


def test_the_tradeoff_plot_has_a_point_per_run_with_its_name_as_text(api, seeded):
    root = figure(api, "tradeoff")
    points = root.findall(".//svg:circle[@class='point']", NS)
    assert sorted(int(p.get("data-run")) for p in points) == sorted(seeded.values())
    labels = {t.text for t in root.iterfind(".//svg:text[@class='point-label']", NS)}
    assert HOSTILE[:31] + "…" in labels and "slow but right" in labels
    # 20 ms and 250 ms (+ 0.035 over 8 sequences) span a factor of 12.5: a log axis of decades 10..1000
    xlabel = root.find(".//svg:text[@class='x-label']", NS).text
    assert xlabel == "Tracking [ms] per frame, log scale"
    by_run = {int(p.get("data-run")): p for p in points}
    # y over 384..40 from 0 to 4 (3.035 / 5 ticks rounds up to a step of 1): the fast run's ATE 3.035 (3 + the
    # mean of 0..7 / 100) is at 384 - 3.035 / 4 * 344
    assert float(by_run[seeded["fast"]].get("cy")) == pytest.approx(384 - 3.035 / 4 * 344, abs=0.01)


def test_acc_comp_and_per_sequence_bars(api, seeded):
    root = figure(api, "acc-comp")
    panels = root.findall(".//svg:g[@class='panel']", NS)
    assert [p.get("data-metric") for p in panels] == ["acc_cm", "comp_ratio"]
    comp = {int(r.get("data-run")): r.get("data-value") for r in panels[1].iterfind(".//svg:rect", NS)}
    assert comp == {seeded["fast"]: "80.03", seeded["slow"]: "80.03"}  # 80 + the mean of 0..7 / 100
    assert [t.text for t in panels[0].iterfind(".//svg:text[@class='group-label']", NS)] == ["external"]

    root = figure(api, "per-sequence", f"?metric=ate_cm&run={seeded['slow']}")
    values = [r.get("data-value") for r in root.iterfind(".//svg:rect[@class='bar']", NS)]
    assert values == [f"{1.5 + i / 100:.2f}" for i in range(8)]  # room0 .. office4, one bar each
    groups = [t.text for t in root.iterfind(".//svg:text[@class='group-label']", NS)]
    assert groups == ["room0", "room1", "room2", "office0", "office1", "office2", "office3", "office4"]
    # a metric no run has: no run is chosen by it, so neither bars nor dashes
    root = figure(api, "per-sequence", "?metric=rpe_trans_cm")
    assert not root.findall(".//svg:rect[@class='bar']", NS) and not root.findall(".//svg:text[@class='missing']", NS)


def test_the_board_page_shows_each_figure_with_its_exports(api, seeded):
    page = api.client.get("/scenarios/lab").text
    for name in ("tradeoff", "acc-comp", "per-sequence"):
        assert f'id="figure-{name}"' in page
    assert 'href="/scenarios/lab/figures/tradeoff.svg"' in page
    assert 'href="/scenarios/lab/figures/per-sequence.svg?metric=ate_cm"' in page
    assert "<script>alert(1)" not in page and "&lt;script&gt;alert(1)" in page


@pytest.mark.parametrize(
    ("path", "status", "message"),
    [
        ("/scenarios/lab/figures/pie.svg", 404, "no figure 'pie'; the figures are: tradeoff, acc-comp, per-sequence"),
        ("/scenarios/nowhere/figures/tradeoff.svg", 404, "There is no scenario 'nowhere'"),
        ("/scenarios/lab/figures/per-sequence.svg?metric=speed", 400, "metric='speed' is not a metric"),
        ("/scenarios/lab/figures/per-sequence.svg?run=999999", 400, "run=999999 is not on this board"),
        ("/scenarios/lab/figures/per-sequence.svg?run=x", 422, "query.run"),
        ("/scenarios/lab/figures/per-sequence.svg?" + "&".join(f"run={i}" for i in range(21)), 422, "query.run"),
    ],
)
def test_refusals_name_the_parameter(api, seeded, path, status, message):
    resp = api.client.get(path)
    assert resp.status_code == status
    assert resp.headers["content-type"] == "application/json"
    assert message in str(resp.json()["detail"])


def test_a_large_board_draws_its_best_runs_and_says_so(api, seeded, monkeypatch):
    """Past MAX_POINTS / MAX_BARS runs the figures keep the best by ATE / Acc (a board of thousands stays a
    readable figure and a small page), in the board's order, with a caption that says how many are shown."""
    from server.routers.pages import figures

    third = seed_run(api, "lab", "third", {**LAB, "ate_cm": 2.0, "acc_cm": 1.0})
    monkeypatch.setattr(figures, "MAX_POINTS", 2)
    monkeypatch.setattr(figures, "MAX_BARS", 1)
    root = figure(api, "tradeoff")
    # ATE 1.535 (slow), 2.035 (third), 3.035 (fast): the two best
    assert sorted(int(p.get("data-run")) for p in root.findall(".//svg:circle[@class='point']", NS)) == sorted(
        [seeded["slow"], third]
    )
    assert "The 2 best of 3 runs by ATE." in ET.tostring(root, encoding="unicode")
    root = figure(api, "acc-comp")  # Acc 1.035 (third) beats 2.035: its bars alone, in both panels
    assert {int(b.get("data-run")) for b in root.findall(".//svg:rect[@class='bar']", NS)} == {third}
    assert "The 1 best of 3 runs by Acc." in ET.tostring(root, encoding="unicode")
