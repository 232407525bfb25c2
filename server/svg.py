"""Figures as SVG text, written out by hand: a labelled scatter plot (linear or log axes) and grouped bar charts
in stacked panels. server/routers/pages/figures.py turns a board into them (docs/rest.md, "Board figures").

Every text is escaped here, once (method names are user input), and only presentation attributes are used,
no `style`: the app's CSP (style-src 'self') would drop inline styles of an SVG shown in a page.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field

WIDTH = 720
LEFT, RIGHT, TOP, BOTTOM = 70, 30, 40, 56  # margins of a plot area: axis labels, ticks, title
SCATTER_HEIGHT = 440  # without the legend
PANEL_HEIGHT = 260  # one bar chart panel
LEGEND_ROW = 18
LEGEND_ENTRY = 170  # width of one legend entry
FONT = "system-ui, -apple-system, Segoe UI, sans-serif"
INK, MUTED, GRID = "#1d2330", "#5b6475", "#e3e6ec"
# ten distinguishable colours, in the order keys are met
PALETTE = ("#1f5fd1", "#d1495b", "#2a9d8f", "#e9a23b", "#7b4fc9", "#5c946e", "#c05299", "#3d8fd1", "#8c6d46", "#6b7280")
LABEL_CHARS = 32  # a point's or a legend entry's label is cut here (the full text is in its <title>)
CHAR_WIDTH = 6.5  # about the width of a character of an 11 px label
LABELLED_POINTS = 30  # above this many points only the accuracy/speed front is labelled
BAR_GAP = 1.0  # empty bar slots per group, half before and half after its bars
BAR_FILL = 0.8  # a bar's share of its slot

# characters XML 1.0 does not allow at all (an SVG with one is not well-formed)
_NOT_XML = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f\ufffe\uffff]")


def text(value: object) -> str:
    """A value as SVG text or attribute content: characters XML forbids dropped, & < > " ' escaped."""
    s = _NOT_XML.sub("", str(value))
    return (
        s.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;").replace('"', "&quot;").replace("'", "&#39;")
    )


def clip(label: str, chars: int = LABEL_CHARS) -> str:
    return label if len(label) <= chars else label[: chars - 1] + "…"


def _num(value: float) -> str:
    """A coordinate with two decimals at most (trailing zeros dropped)."""
    return f"{value:.2f}".rstrip("0").rstrip(".")


def nice_step(raw: float) -> float:
    """The smallest of 1, 2, 2.5, 5 times a power of ten that is at least `raw`."""
    magnitude = 10 ** math.floor(math.log10(raw))
    return next(m * magnitude for m in (1, 2, 2.5, 5, 10) if m * magnitude >= raw * (1 - 1e-12))


def tick_label(value: float) -> str:
    return f"{value:.6g}"


@dataclass(frozen=True)
class Scale:
    """Data values on [lo, hi] to pixels on [start, end] (end < start for a y axis), linear or logarithmic."""

    lo: float
    hi: float
    start: float
    end: float
    log: bool = False
    step: float = 0.0  # a linear scale's tick step

    def __call__(self, value: float) -> float:
        if self.log:
            t = (math.log10(value) - math.log10(self.lo)) / (math.log10(self.hi) - math.log10(self.lo))
        else:
            t = (value - self.lo) / (self.hi - self.lo)
        return self.start + t * (self.end - self.start)

    def ticks(self) -> list[float]:
        if self.log:
            return [10.0**e for e in range(round(math.log10(self.lo)), round(math.log10(self.hi)) + 1)]
        count = round((self.hi - self.lo) / self.step)
        return [round(self.lo + i * self.step, 10) for i in range(count + 1)]


def linear_scale(values: Sequence[float], start: float, end: float, *, zero: bool = False, ticks: int = 5) -> Scale:
    """[lo, hi] rounded out to a multiple of a nice step (about `ticks` steps); from 0 with `zero` (errors, bars)."""
    lo, hi = (min(values), max(values)) if values else (0.0, 1.0)
    if zero:
        lo = min(lo, 0.0)
    if hi - lo <= 1e-12 * max(1.0, abs(hi)):  # one value: an axis of its own size around it, not of its noise
        mid = (lo + hi) / 2
        lo, hi = (0.0, hi or 1.0) if zero else ((0.5 * mid, 1.5 * mid) if mid > 0 else (mid - 1.0, mid + 1.0))
    step = nice_step((hi - lo) / ticks)
    lo = math.floor(lo / step + 1e-9) * step
    hi = math.ceil(hi / step - 1e-9) * step
    return Scale(lo, hi, start, end, step=step)


def log_scale(values: Sequence[float], start: float, end: float) -> Scale:
    """Whole decades around the (positive) values."""
    lo = 10.0 ** math.floor(math.log10(min(values)))
    hi = 10.0 ** math.ceil(math.log10(max(values)))
    return Scale(lo, hi if hi > lo else lo * 10, start, end, log=True)


def wants_log(values: Sequence[float]) -> bool:
    """A log axis when the values are positive and span a factor of ten or more."""
    return bool(values) and min(values) > 0 and max(values) / min(values) >= 10


class Colors:
    """A colour per key, in the order the keys are met."""

    def __init__(self) -> None:
        self.keys: dict[str, str] = {}

    def __call__(self, key: str) -> str:
        return self.keys.setdefault(key, PALETTE[len(self.keys) % len(PALETTE)])


def _svg(height: float, title: str, body: list[str]) -> str:
    return "\n".join(
        [
            f'<svg xmlns="http://www.w3.org/2000/svg" width="{WIDTH}" height="{_num(height)}" '
            f'viewBox="0 0 {WIDTH} {_num(height)}" font-family="{text(FONT)}" font-size="12" fill="{INK}" '
            f'role="img" aria-label="{text(title)}">',
            f"<title>{text(title)}</title>",
            f'<rect class="background" x="0" y="0" width="{WIDTH}" height="{_num(height)}" fill="#ffffff"/>',
            f'<text class="figure-title" x="{LEFT}" y="22" font-size="14" font-weight="600">{text(title)}</text>',
            *body,
            "</svg>",
        ]
    )


def _legend(colors: Colors, top: float) -> tuple[list[str], float]:
    """Swatches in rows under the plot; the elements and their height."""
    per_row = max(1, (WIDTH - LEFT - RIGHT) // LEGEND_ENTRY)
    out = []
    for i, (key, color) in enumerate(colors.keys.items()):
        x = LEFT + (i % per_row) * LEGEND_ENTRY
        y = top + (i // per_row) * LEGEND_ROW
        out.append(
            f'<g class="legend-entry"><title>{text(key)}</title>'
            f'<rect x="{x}" y="{_num(y)}" width="10" height="10" fill="{color}"/>'
            f'<text x="{x + 14}" y="{_num(y + 9)}" font-size="11">{text(clip(key, 24))}</text></g>'
        )
    rows = math.ceil(len(colors.keys) / per_row)
    return out, rows * LEGEND_ROW


def _axis_lines(x0: float, x1: float, y0: float, y1: float) -> list[str]:
    return [
        f'<line x1="{x0}" y1="{_num(y1)}" x2="{x1}" y2="{_num(y1)}" stroke="{INK}"/>',
        f'<line x1="{x0}" y1="{_num(y0)}" x2="{x0}" y2="{_num(y1)}" stroke="{INK}"/>',
    ]


def _y_ticks(scale: Scale, x0: float, x1: float) -> list[str]:
    out = []
    for t in scale.ticks():
        y = _num(scale(t))
        out.append(f'<line x1="{x0}" y1="{y}" x2="{x1}" y2="{y}" stroke="{GRID}"/>')
        out.append(f'<text x="{x0 - 6}" y="{y}" dy="0.32em" text-anchor="end" fill="{MUTED}">{tick_label(t)}</text>')
    return out


@dataclass
class Point:
    """One run in a scatter plot."""

    x: float
    y: float
    label: str  # next to the point (cut to LABEL_CHARS)
    color_key: str  # the legend entry it belongs to
    run_id: int | None = None


def front(points: Sequence[Point]) -> list[Point]:
    """The points no other point beats on both axes (lower x and lower y are better), by x."""
    best: list[Point] = []
    for p in sorted(points, key=lambda p: (p.x, p.y)):
        if not best or p.y < best[-1].y:
            best.append(p)
    return best


LABEL_HEIGHT = 12  # an 11 px label's box: 10 above its baseline, 2 below
POINT_RADIUS = 5


class LabelPlacer:
    """Boxes for point labels that overlap no other label, no point and nothing outside the plot area: each label
    tries spots beside its point (right, left, above, below), then the same farther out with a leader line."""

    def __init__(self, x0: float, x1: float, y0: float, y1: float, points: list[tuple[float, float]]) -> None:
        self.area = (x0, y0 - 30, WIDTH - 4, y1)  # labels may run into the right margin and over the title gap
        pad = POINT_RADIUS + 1
        self.taken = [(x - pad, y - pad, x + pad, y + pad) for x, y in points]

    def _free(self, box: tuple[float, float, float, float]) -> bool:
        left, top, right, bottom = self.area
        if box[0] < left or box[1] < top or box[2] > right or box[3] > bottom:
            return False
        return all(box[2] <= t[0] or t[2] <= box[0] or box[3] <= t[1] or t[3] <= box[1] for t in self.taken)

    def place(self, x: float, y: float, width: float):
        """(text x, baseline y, anchor, leader end or None) of a free spot for a label `width` wide, or None."""
        for reach in (7.0, 20.0, 34.0):
            spots = [
                (x + reach, y - reach + 3, "start"),  # above right
                (x + reach, y + reach + 7, "start"),  # below right
                (x - reach, y - reach + 3, "end"),  # above left
                (x - reach, y + reach + 7, "end"),  # below left
                (x, y - reach - 2, "middle"),  # above
                (x, y + reach + 12, "middle"),  # below
            ]
            for tx, baseline, anchor in spots:
                start = tx if anchor == "start" else tx - width if anchor == "end" else tx - width / 2
                box = (start, baseline - 10, start + width, baseline + 2)
                if self._free(box):
                    self.taken.append(box)
                    # a leader from the point to the near edge of a label set farther than beside it
                    leader = None if reach == 7.0 else (min(max(x, box[0]), box[2]), min(max(y, box[1]), box[3]))
                    return tx, baseline, anchor, leader
        return None


def scatter(
    points: Sequence[Point],
    *,
    title: str,
    x_label: str,
    y_label: str,
    x_log: bool | None = None,
    caption: str = "",
) -> str:
    """A labelled scatter plot, y from 0, x logarithmic when `x_log` (None: when the x values span a factor of
    ten, wants_log). The points no other beats on both axes are joined by a dashed line (the trade-off front)."""
    x0, x1, y0, y1 = LEFT, WIDTH - RIGHT, TOP, SCATTER_HEIGHT - BOTTOM
    xs, ys = [p.x for p in points], [p.y for p in points]
    log = wants_log(xs) if x_log is None else x_log
    xscale = log_scale(xs, x0, x1) if log and xs else linear_scale(xs, x0, x1)
    yscale = linear_scale(ys, y1, y0, zero=True)
    body = _y_ticks(yscale, x0, x1)
    for t in xscale.ticks():
        x = _num(xscale(t))
        body.append(f'<line x1="{x}" y1="{y0}" x2="{x}" y2="{y1}" stroke="{GRID}"/>')
        body.append(f'<text x="{x}" y="{y1 + 16}" text-anchor="middle" fill="{MUTED}">{tick_label(t)}</text>')
    body += _axis_lines(x0, x1, y0, y1)
    body.append(f'<text class="x-label" x="{(x0 + x1) / 2}" y="{y1 + 36}" text-anchor="middle">{text(x_label)}</text>')
    body.append(
        f'<text class="y-label" transform="translate(16 {(y0 + y1) / 2}) rotate(-90)" text-anchor="middle">'
        f"{text(y_label)}</text>"
    )
    best = front(points)
    if len(best) > 1:
        path = " ".join(f"{_num(xscale(p.x))},{_num(yscale(p.y))}" for p in best)
        body.append(f'<polyline class="front" points="{path}" fill="none" stroke="{MUTED}" stroke-dasharray="4 3"/>')
    if not points:
        body.append(
            f'<text class="empty" x="{(x0 + x1) / 2}" y="{(y0 + y1) / 2}" text-anchor="middle" fill="{MUTED}">'
            "No run has both values yet: the figure fills in as runs finish.</text>"
        )
    colors = Colors()
    labelled = {id(p) for p in (points if len(points) <= LABELLED_POINTS else best)}
    placed = LabelPlacer(x0, x1, y0, y1, [(xscale(p.x), yscale(p.y)) for p in points])
    for p in points:
        cx, cy = _num(xscale(p.x)), _num(yscale(p.y))
        run = f' data-run="{p.run_id}"' if p.run_id is not None else ""
        tip = f"{p.label}: {tick_label(p.x)}, {tick_label(p.y)}"
        body.append(
            f'<circle class="point"{run} cx="{cx}" cy="{cy}" r="5" fill="{colors(p.color_key)}" stroke="#ffffff">'
            f"<title>{text(tip)}</title></circle>"
        )
    # front points first: where labels compete, the trade-off's own are placed nearest their points
    for p in sorted((p for p in points if id(p) in labelled), key=lambda p: id(p) not in {id(b) for b in best}):
        label = clip(p.label)
        spot = placed.place(xscale(p.x), yscale(p.y), CHAR_WIDTH * len(label))
        if spot is None:  # no free place near it: its name stays in the point's tooltip
            continue
        label_x, label_y, anchor, leader = spot
        if leader is not None:
            body.append(
                f'<line class="leader" x1="{_num(xscale(p.x))}" y1="{_num(yscale(p.y))}" x2="{_num(leader[0])}" '
                f'y2="{_num(leader[1])}" stroke="{MUTED}" stroke-width="0.75"/>'
            )
        anchor_attr = "" if anchor == "start" else f' text-anchor="{anchor}"'
        body.append(
            f'<text class="point-label" x="{_num(label_x)}" y="{_num(label_y)}" font-size="11"{anchor_attr}>'
            f"{text(label)}</text>"
        )
    legend, legend_height = _legend(colors, SCATTER_HEIGHT - 6)
    height = SCATTER_HEIGHT + legend_height
    if caption:
        body.append(f'<text class="caption" x="{LEFT}" y="{_num(height + 6)}" fill="{MUTED}">{text(caption)}</text>')
        height += 20
    return _svg(height, title, body + legend)


@dataclass
class Bar:
    value: float | None  # None: no value (drawn as a dash on the baseline)
    color_key: str
    label: str  # its tooltip
    run_id: int | None = None


@dataclass
class BarGroup:
    label: str  # under the group
    bars: list[Bar]


@dataclass
class Panel:
    """One bar chart: its y axis title and the groups of bars along x."""

    title: str
    groups: list[BarGroup]
    note: str = ""  # after the title, e.g. "lower is better"
    value_precision: int = 2
    extra: dict[str, str] = field(default_factory=dict)  # data-* attributes of the panel's <g>


def bar_slots(groups: Sequence[BarGroup], x0: float, x1: float) -> tuple[float, list[list[float]]]:
    """The width of a bar's slot and the left edge of each bar's slot, per group: one slot per bar and BAR_GAP
    empty ones per group (half before, half after), so a group is as wide as its bars."""
    total = sum(len(g.bars) for g in groups) + BAR_GAP * len(groups)
    unit = (x1 - x0) / total if total else 0.0
    slots, before = [], 0
    for i, group in enumerate(groups):
        start = x0 + unit * (before + BAR_GAP * i + BAR_GAP / 2)
        slots.append([start + unit * j for j in range(len(group.bars))])
        before += len(group.bars)
    return unit, slots


def bars(panels: Sequence[Panel], *, title: str, caption: str = "") -> str:
    """Grouped bars in panels stacked top to bottom (each its own y axis from 0), one legend under them."""
    colors = Colors()
    body: list[str] = []
    x0, x1 = LEFT, WIDTH - RIGHT
    for n, panel in enumerate(panels):
        top = TOP + n * PANEL_HEIGHT
        y0, y1 = top + 20, top + PANEL_HEIGHT - BOTTOM
        values = [b.value for g in panel.groups for b in g.bars if b.value is not None]
        yscale = linear_scale(values, y1, y0, zero=True)
        attrs = "".join(f' data-{text(k)}="{text(v)}"' for k, v in panel.extra.items())
        body.append(f'<g class="panel"{attrs}>')
        note = f" ({panel.note})" if panel.note else ""
        body.append(
            f'<text class="panel-title" x="{x0}" y="{top + 10}" font-weight="600">{text(panel.title + note)}</text>'
        )
        body += _y_ticks(yscale, x0, x1)
        unit, group_slots = bar_slots(panel.groups, x0, x1)
        shown_values = sum(len(g.bars) for g in panel.groups) <= 16
        for group, slots in zip(panel.groups, group_slots):
            for bar, slot in zip(group.bars, slots):
                x = slot + unit * (1 - BAR_FILL) / 2
                run = f' data-run="{bar.run_id}"' if bar.run_id is not None else ""
                if bar.value is None:
                    body.append(
                        f'<text class="missing"{run} x="{_num(x + unit * BAR_FILL / 2)}" y="{_num(y1 - 4)}" '
                        f'text-anchor="middle" fill="{MUTED}"><title>{text(bar.label)}: no value</title>–</text>'
                    )
                    continue
                y = yscale(bar.value)
                value = f"{bar.value:.{panel.value_precision}f}"
                body.append(
                    f'<rect class="bar"{run} x="{_num(x)}" y="{_num(y)}" width="{_num(unit * BAR_FILL)}" '
                    f'height="{_num(y1 - y)}" fill="{colors(bar.color_key)}" data-value="{value}">'
                    f"<title>{text(f'{bar.label}: {value}')}</title></rect>"
                )
                if shown_values:
                    body.append(
                        f'<text x="{_num(x + unit * BAR_FILL / 2)}" y="{_num(y - 3)}" text-anchor="middle" '
                        f'font-size="10" fill="{MUTED}">{value}</text>'
                    )
            if slots:
                middle = (slots[0] + slots[-1] + unit) / 2
                body.append(
                    f'<text class="group-label" x="{_num(middle)}" y="{_num(y1 + 16)}" text-anchor="middle">'
                    f"{text(clip(group.label, 24))}</text>"
                )
        body += _axis_lines(x0, x1, y0, y1)
        body.append("</g>")
    legend_top = TOP + len(panels) * PANEL_HEIGHT - 16
    legend, legend_height = _legend(colors, legend_top)
    height = legend_top + legend_height + 8
    if caption:
        body.append(f'<text class="caption" x="{LEFT}" y="{_num(height + 6)}" fill="{MUTED}">{text(caption)}</text>')
        height += 20
    return _svg(height, title, body + legend)
