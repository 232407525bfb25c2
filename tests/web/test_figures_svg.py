"""server/svg.py, the hand-written SVG of the board figures: coordinates computed by hand from its layout
(plot area x 70..690, a scatter's y 384..40, the first bar panel's y 244..60), scales, escaping."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import pytest

from server.svg import (
    Bar,
    BarGroup,
    Panel,
    Point,
    bar_slots,
    bars,
    front,
    linear_scale,
    log_scale,
    nice_step,
    scatter,
    text,
    wants_log,
)

NS = {"svg": "http://www.w3.org/2000/svg"}
HOSTILE = "<script>alert(\"x\")</script> & 'quoted' \x07bell"


def parse(svg: str) -> ET.Element:
    return ET.fromstring(svg)  # raises on anything that is not well-formed XML


def circles(root: ET.Element) -> dict[str, tuple[float, float]]:
    return {c.get("data-run"): (float(c.get("cx")), float(c.get("cy"))) for c in root.iterfind(".//svg:circle", NS)}


def test_nice_steps_and_scales():
    assert [nice_step(r) for r in (0.4, 0.8, 20, 0.23, 3)] == [0.5, 1, 20, 0.25, 5]
    s = linear_scale([0.5, 1.0, 2.0], 384, 40, zero=True)
    assert (s.lo, s.hi, s.step) == (0.0, 2.0, 0.5)
    assert s.ticks() == [0.0, 0.5, 1.0, 1.5, 2.0]
    s = linear_scale([103, 187], 0, 100)  # rounded out to the step of 20
    assert (s.lo, s.hi) == (100, 200)
    s = log_scale([3.0, 250.0], 0, 300)
    assert (s.lo, s.hi) == (1.0, 1000.0) and s.ticks() == [1.0, 10.0, 100.0, 1000.0]
    assert s(10.0) == pytest.approx(100.0)
    assert wants_log([1, 10]) and not wants_log([1, 9.9]) and not wants_log([0, 100])


def test_a_scatter_point_lies_where_its_values_say():
    # log x (1..100 spans a factor of 100): 1 -> 70, 10 -> 380, 100 -> 690; y from 0 to 2: 1 -> 384 - 344 / 2
    points = [
        Point(1, 0.5, "fast", "SDF(direct)", 1),
        Point(10, 1.0, "mid", "SDF(direct)", 2),
        Point(100, 2.0, "slow", "SDF(density)", 3),
    ]
    root = parse(scatter(points, title="t", x_label="Tracking [ms]", y_label="ATE [cm]"))
    assert circles(root) == {"1": (70, 298), "2": (380, 212), "3": (690, 40)}
    ticks = [t.text for t in root.iterfind(".//svg:text", NS) if t.get("text-anchor") == "middle" and t.get("fill")]
    assert ["1", "10", "100"] == ticks[:3]
    labels = [t.text for t in root.iterfind(".//svg:text[@class='point-label']", NS)]
    assert labels == ["fast", "mid", "slow"]
    legend = [t.text for t in root.iterfind(".//svg:g[@class='legend-entry']/svg:text", NS)]
    assert legend == ["SDF(direct)", "SDF(density)"]


def test_a_linear_scatter_when_the_times_are_close():
    points = [Point(100, 1.0, "a", "g", 1), Point(150, 1.0, "b", "g", 2), Point(200, 2.0, "c", "g", 3)]
    root = parse(scatter(points, title="t", x_label="x", y_label="y"))
    assert circles(root)["2"] == (380, 212)  # x 100..200 (step 20), y 0..2


def test_the_front_holds_the_points_no_other_beats_on_both_axes():
    points = [Point(1, 3, "a", "g"), Point(2, 1, "b", "g"), Point(3, 2, "c", "g"), Point(4, 0.5, "d", "g")]
    assert [p.label for p in front(points)] == ["a", "b", "d"]
    root = parse(scatter(points, title="t", x_label="x", y_label="y", x_log=False))
    assert len(root.findall(".//svg:polyline[@class='front']", NS)) == 1


def test_bars_sit_in_their_groups_slots():
    groups = [
        BarGroup("G1", [Bar(1, "dense", "r1", 1), Bar(2, "hash", "r2", 2)]),
        BarGroup("G2", [Bar(3, "dense", "r3", 3), Bar(4, "hash", "r4", 4)]),
    ]
    unit, slots = bar_slots(groups, 70, 690)
    assert unit == pytest.approx(620 / 6)  # 4 bars + one empty slot per group
    assert slots[0][0] == pytest.approx(70 + unit / 2) and slots[1][1] == pytest.approx(535)
    root = parse(bars([Panel("Acc. [cm]", groups)], title="t"))
    rects = {r.get("data-run"): r for r in root.iterfind(".//svg:rect[@class='bar']", NS)}
    # value 3 on 0..4 (step 1) over y 244..60: top at 244 - 3 / 4 * 184 = 106, 138 tall; x = slot + 10 % of it
    assert float(rects["3"].get("y")) == pytest.approx(106)
    assert float(rects["3"].get("height")) == pytest.approx(138)
    assert float(rects["4"].get("x")) == pytest.approx(535 + 0.1 * unit, abs=0.01)
    assert float(rects["1"].get("width")) == pytest.approx(0.8 * unit, abs=0.01)
    assert rects["1"].get("fill") == rects["3"].get("fill") != rects["2"].get("fill")  # a colour per key
    assert [t.text for t in root.iterfind(".//svg:text[@class='group-label']", NS)] == ["G1", "G2"]


def test_a_missing_value_is_a_dash_not_a_bar():
    root = parse(
        bars([Panel("p", [BarGroup("s", [Bar(None, "k", "no numbers", 9), Bar(2.0, "k", "r", 1)])])], title="t")
    )
    assert [r.get("data-run") for r in root.iterfind(".//svg:rect[@class='bar']", NS)] == ["1"]
    assert root.find(".//svg:text[@class='missing']", NS).get("data-run") == "9"


def test_every_text_is_escaped():
    assert text(HOSTILE) == "&lt;script&gt;alert(&quot;x&quot;)&lt;/script&gt; &amp; &#39;quoted&#39; bell"
    svg = scatter([Point(1, 1, HOSTILE, HOSTILE, 1)], title=HOSTILE, x_label=HOSTILE, y_label=HOSTILE, caption=HOSTILE)
    svg += bars(
        [Panel(HOSTILE, [BarGroup(HOSTILE, [Bar(1, HOSTILE, HOSTILE, 1)])], extra={"metric": HOSTILE})], title=HOSTILE
    )
    for part in svg.split("</svg>")[:2]:
        root = parse(part + "</svg>")
        assert not [e for e in root.iter() if e.tag.endswith("script")]
        assert any('<script>alert("x")</script>' in (e.text or "") for e in root.iter())  # shown as text, cut or not


def label_boxes(root: ET.Element) -> list[tuple[float, float, float, float]]:
    """Each point label's box as the figure lays it out (CHAR_WIDTH per character, 10 px above the baseline)."""
    from server.svg import CHAR_WIDTH

    boxes = []
    for t in root.iterfind(".//svg:text[@class='point-label']", NS):
        x, y, width = float(t.get("x")), float(t.get("y")), CHAR_WIDTH * len(t.text)
        start = {"end": x - width, "middle": x - width / 2}.get(t.get("text-anchor"), x)
        boxes.append((start, y - 10, start + width, y + 2))
    return boxes


def test_crowded_labels_do_not_overlap_each_other_nor_the_points():
    # twelve runs within a few ms and mm of each other: the board's usual cluster of close configurations
    points = [Point(100 + i % 4, 1.0 + 0.01 * (i // 4), f"Hash grid variant {i}", "g", i) for i in range(12)]
    root = parse(scatter(points, title="t", x_label="x", y_label="y"))
    boxes = label_boxes(root)
    assert len(boxes) >= 8  # most are placed; any left out keeps its name in the point's tooltip
    for i, a in enumerate(boxes):
        for b in boxes[i + 1 :]:
            assert a[2] <= b[0] or b[2] <= a[0] or a[3] <= b[1] or b[3] <= a[1], (a, b)
        for cx, cy in circles(root).values():
            assert a[2] <= cx - 5 or cx + 5 <= a[0] or a[3] <= cy - 5 or cy + 5 <= a[1], (a, cx, cy)
    leaders = root.findall(".//svg:line[@class='leader']", NS)
    assert leaders  # the ones set farther out point back to their points


def test_a_single_point_gets_ticks_of_its_own_size_and_an_empty_figure_says_so():
    root = parse(scatter([Point(821.0, 1.2, "only", "g", 1)], title="t", x_label="x", y_label="y"))
    ticks = [
        float(t.text) for t in root.iterfind(".//svg:text", NS) if t.get("text-anchor") == "middle" and t.get("fill")
    ]
    assert ticks == [400.0, 600.0, 800.0, 1000.0, 1200.0, 1400.0]  # not 820.2 ... 821.4
    s = linear_scale([821.0], 0, 100)
    assert s.step == 200 and s.lo <= 821 <= s.hi
    empty = parse(scatter([], title="t", x_label="x", y_label="y"))
    assert empty.find(".//svg:text[@class='empty']", NS).text.startswith("No run has both values yet")
