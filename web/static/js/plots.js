// Line plots drawn as SVG: trajectories (equal aspect), error over time, the procedural PSNR / Depth L1 curves.

const SVG = "http://www.w3.org/2000/svg";
const MARGIN = { left: 58, right: 14, top: 26, bottom: 42 };

function element(name, attributes = {}, text) {
  const node = document.createElementNS(SVG, name);
  for (const [key, value] of Object.entries(attributes)) node.setAttribute(key, value);
  if (text !== undefined) node.textContent = text;
  return node;
}

/** Round tick positions covering [lo, hi], about `count` of them. */
function niceTicks(lo, hi, count = 5) {
  if (!(hi > lo)) return [lo];
  const raw = (hi - lo) / count;
  const magnitude = 10 ** Math.floor(Math.log10(raw));
  const step = [1, 2, 5, 10].map((m) => m * magnitude).find((s) => s >= raw);
  const ticks = [];
  for (let t = Math.ceil(lo / step) * step; t <= hi + step * 1e-9; t += step) ticks.push(Number(t.toPrecision(12)));
  return ticks;
}

function extent(values, floor) {
  const finite = values.filter(Number.isFinite);
  if (!finite.length) return [0, 1];
  let lo = floor ?? Math.min(...finite), hi = Math.max(...finite);
  // A constant series (up to rounding noise) gets a unit-wide range instead of magnified noise.
  if (hi - lo <= 1e-9 * Math.max(1, Math.abs(hi))) { lo -= 0.5; hi += 0.5; }
  const pad = (hi - lo) * 0.04;
  return [floor ?? lo - pad, hi + pad];
}

/**
 * Draw series [{name, x: number[], y: number[], color, dashed}] into `container` (replacing its content).
 * Non-finite points break a line. With `equalAspect` one unit has the same length on both axes;
 * `yFloor` fixes the bottom of the y axis (0 for errors).
 */
export function linePlot(container, { series, xLabel, yLabel, equalAspect = false, yFloor, height = 260 }) {
  const width = Math.max(container.clientWidth, 320);
  const inner = { w: width - MARGIN.left - MARGIN.right, h: height - MARGIN.top - MARGIN.bottom };
  let [x0, x1] = extent(series.flatMap((s) => s.x));
  let [y0, y1] = extent(series.flatMap((s) => s.y), yFloor);
  if (equalAspect) {
    const unit = Math.max((x1 - x0) / inner.w, (y1 - y0) / inner.h);
    const [cx, cy] = [(x0 + x1) / 2, (y0 + y1) / 2];
    [x0, x1] = [cx - (unit * inner.w) / 2, cx + (unit * inner.w) / 2];
    [y0, y1] = [cy - (unit * inner.h) / 2, cy + (unit * inner.h) / 2];
  }
  const px = (x) => MARGIN.left + ((x - x0) / (x1 - x0)) * inner.w;
  const py = (y) => MARGIN.top + (1 - (y - y0) / (y1 - y0)) * inner.h;
  const svg = element("svg", { class: "plot", width, height, viewBox: `0 0 ${width} ${height}`, role: "img", "aria-label": `${yLabel} over ${xLabel}` });

  const axes = element("g", { class: "axes" });
  for (const t of niceTicks(x0, x1)) {
    axes.append(element("line", { x1: px(t), x2: px(t), y1: MARGIN.top, y2: MARGIN.top + inner.h, class: "grid" }));
    axes.append(element("text", { x: px(t), y: MARGIN.top + inner.h + 16, "text-anchor": "middle" }, String(t)));
  }
  for (const t of niceTicks(y0, y1)) {
    axes.append(element("line", { x1: MARGIN.left, x2: MARGIN.left + inner.w, y1: py(t), y2: py(t), class: "grid" }));
    axes.append(element("text", { x: MARGIN.left - 6, y: py(t) + 4, "text-anchor": "end" }, String(t)));
  }
  axes.append(element("rect", { x: MARGIN.left, y: MARGIN.top, width: inner.w, height: inner.h, class: "frame", fill: "none" }));
  axes.append(element("text", { x: MARGIN.left + inner.w / 2, y: height - 6, "text-anchor": "middle", class: "label" }, xLabel));
  axes.append(element("text", { x: 14, y: MARGIN.top + inner.h / 2, "text-anchor": "middle", class: "label", transform: `rotate(-90 14 ${MARGIN.top + inner.h / 2})` }, yLabel));
  svg.append(axes);

  const clip = `clip-${Math.random().toString(36).slice(2)}`;
  const defs = element("defs");
  const clipPath = element("clipPath", { id: clip });
  clipPath.append(element("rect", { x: MARGIN.left, y: MARGIN.top, width: inner.w, height: inner.h }));
  defs.append(clipPath);
  svg.append(defs);

  let legendX = MARGIN.left;
  for (const s of series) {
    const runs = [[]];
    s.x.forEach((x, i) => {
      if (Number.isFinite(x) && Number.isFinite(s.y[i])) runs[runs.length - 1].push(`${px(x).toFixed(1)},${py(s.y[i]).toFixed(1)}`);
      else if (runs[runs.length - 1].length) runs.push([]);
    });
    const group = element("g", { "data-series": s.name, "clip-path": `url(#${clip})` });
    for (const points of runs.filter((r) => r.length)) {
      group.append(element("polyline", { points: points.join(" "), fill: "none", stroke: s.color, "stroke-width": 1.8, "stroke-dasharray": s.dashed ? "5 3" : "none" }));
    }
    svg.append(group);
    svg.append(element("line", { x1: legendX, x2: legendX + 18, y1: 12, y2: 12, stroke: s.color, "stroke-width": 2.5, "stroke-dasharray": s.dashed ? "5 3" : "none" }));
    const label = element("text", { x: legendX + 22, y: 16, class: "legend" }, s.name);
    svg.append(label);
    legendX += 30 + 7 * s.name.length;
  }
  container.replaceChildren(svg);
  return svg;
}
