// The run page's sequence detail: trajectory and error plots, procedural curves, the mesh viewer, downloads.
import { linePlot } from "./plots.js";
import { MeshViewer } from "./mesh-viewer.js";

const GT_COLOUR = "#1d2330";
const ESTIMATE_COLOUR = "#c0392b";
const CURVE_COLOUR = "#2f5d9e";

const sequences = JSON.parse(document.getElementById("detail-data").textContent);
const picker = document.getElementById("sequence-picker");
const viewerBox = document.getElementById("mesh-viewer");
const runId = document.getElementById("run-page").dataset.runId;

let viewer = null;
try {
  viewer = new MeshViewer(viewerBox, { name: `run-${runId}` });
} catch (error) {  // no WebGL
  viewerBox.dataset.state = "error";
  viewerBox.querySelector("[data-status]").textContent = `${error.message}; download the PLY to view it`;
}

function placeholder(id, text) {
  const box = document.getElementById(id);
  box.className = "muted";
  box.textContent = text;
  return box;
}

function plotInto(id, spec) {
  const box = document.getElementById(id);
  box.className = "";
  linePlot(box, spec);
}

function drawTrajectory(trajectory) {
  if (!trajectory) {
    placeholder("plot-trajectory", "No trajectory for this sequence.");
    placeholder("plot-error", "No trajectory for this sequence.");
    return;
  }
  const [a, b] = trajectory.axes;
  const series = [];
  if (trajectory.gt) series.push({ name: "ground truth", x: trajectory.gt[0], y: trajectory.gt[1], color: GT_COLOUR });
  series.push({ name: trajectory.gt ? "estimate (aligned)" : "estimate", x: trajectory.estimate[0], y: trajectory.estimate[1], color: ESTIMATE_COLOUR, dashed: Boolean(trajectory.gt) });
  plotInto("plot-trajectory", { series, xLabel: `${a} [m]`, yLabel: `${b} [m]`, equalAspect: true });
  if (trajectory.error_cm) {
    const title = trajectory.ate_rmse_cm == null ? "error" : `error (ATE RMSE ${trajectory.ate_rmse_cm.toFixed(2)} cm)`;
    plotInto("plot-error", { series: [{ name: title, x: trajectory.frames, y: trajectory.error_cm, color: ESTIMATE_COLOUR }], xLabel: "frame", yLabel: "position error [cm]", yFloor: 0 });
  } else placeholder("plot-error", "No ground truth to compare with.");
}

function drawCurve(id, values, yLabel) {
  if (!values || !values.length) {
    placeholder(id, "No curve recorded for this sequence.");
    return;
  }
  plotInto(id, { series: [{ name: yLabel, x: values.map((_, i) => i + 1), y: values, color: CURVE_COLOUR }], xLabel: "mapping iteration", yLabel });
}

function listDownloads(downloads) {
  const list = document.getElementById("downloads");
  list.replaceChildren(...downloads.map(({ kind, url, bytes }) => {
    const item = document.createElement("li");
    const link = document.createElement("a");
    link.href = url;
    link.textContent = kind;
    link.setAttribute("download", "");
    item.append(link, ` (${(bytes / 1024).toFixed(1)} KiB)`);
    return item;
  }));
}

async function show(slug) {
  const seq = sequences.find((s) => s.slug === slug);
  picker.value = slug;
  listDownloads(seq.downloads);
  // the plot data and the mesh load together; the viewer draws the camera paths from the plot data
  const plotsLoaded = fetch(seq.plots_url).then((response) => (response.ok ? response.json() : { failed: response.status }));
  if (viewer) {
    viewer.name = `run-${runId}-${slug}`;
    if (Object.keys(seq.meshes).length) viewer.show(seq.meshes, plotsLoaded.then((p) => p.trajectory ?? null, () => null));
    else {
      viewer.clear();
      viewer.setState("empty", "No mesh for this sequence.");
    }
  }
  const plots = await plotsLoaded;
  if (plots.failed) {
    placeholder("plot-trajectory", `Cannot load the plot data: HTTP ${plots.failed}`);
    return;
  }
  document.getElementById("plot-problems").textContent = plots.problems.join(" · ");
  drawTrajectory(plots.trajectory);
  drawCurve("plot-psnr", plots.curves?.psnr, "PSNR [dB]");
  drawCurve("plot-depth", plots.curves?.depth_l1_cm, "Depth L1 [cm]");
}

picker.addEventListener("change", () => show(picker.value));
for (const link of document.querySelectorAll("[data-pick]")) {
  if (sequences.some((s) => s.slug === link.dataset.pick)) link.addEventListener("click", () => show(link.dataset.pick));
}
show(sequences[0].slug);
