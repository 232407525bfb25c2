// The compare page's meshes (one viewer per run on the chosen sequence, all moved by one camera) and its
// trajectories and error curves (every run's over one plot, from each run's plots.json).
import { MeshViewer } from "./mesh-viewer.js";
import { linePlot } from "./plots.js";

const GT_COLOUR = "#1d2330";
const RUN_COLOURS = ["#c0392b", "#2f5d9e", "#1e8449", "#b9770e", "#7d3c98", "#117a65"];
const runs = JSON.parse(document.getElementById("compare-data").textContent);

function placeholder(id, text) {
  const box = document.getElementById(id);
  box.className = "muted";
  box.replaceChildren(text);
}

async function plotSequence(slug) {
  const loaded = await Promise.all(runs.map((run) =>
    fetch(`/runs/${run.id}/sequences/${encodeURIComponent(slug)}/plots.json`).then((r) => (r.ok ? r.json() : null)).catch(() => null)));
  const paths = [], errors = [];
  let gt = null, axes = null;
  loaded.forEach((plots, i) => {
    const trajectory = plots?.trajectory;
    if (!trajectory) return;
    const colour = RUN_COLOURS[i % RUN_COLOURS.length];
    gt ??= trajectory.gt;
    axes ??= trajectory.axes;
    paths.push({ name: runs[i].label, x: trajectory.estimate[0], y: trajectory.estimate[1], color: colour, dashed: true });
    if (trajectory.error_cm) errors.push({ name: runs[i].label, x: trajectory.frames, y: trajectory.error_cm, color: colour });
  });
  if (!paths.length) {
    placeholder("compare-plot-trajectory", `No run has a trajectory for ${slug}.`);
    placeholder("compare-plot-error", `No run has a trajectory for ${slug}.`);
    return;
  }
  const trajectoryBox = document.getElementById("compare-plot-trajectory");
  trajectoryBox.className = "";
  const series = gt ? [{ name: "ground truth", x: gt[0], y: gt[1], color: GT_COLOUR }, ...paths] : paths;
  linePlot(trajectoryBox, { series, xLabel: `${axes[0]} [m]`, yLabel: `${axes[1]} [m]`, equalAspect: true });
  if (!errors.length) {
    placeholder("compare-plot-error", "No ground truth to compare with.");
    return;
  }
  const errorBox = document.getElementById("compare-plot-error");
  errorBox.className = "";
  linePlot(errorBox, { series: errors, xLabel: "frame", yLabel: "position error [cm]", yFloor: 0 });
}

const plotPicker = document.getElementById("compare-plot-sequence");
if (plotPicker) {
  plotPicker.addEventListener("change", () => plotSequence(plotPicker.value));
  plotSequence(plotPicker.value);
}

const picker = document.getElementById("compare-sequence");
const viewers = picker ? runs.map((run) => new MeshViewer(document.getElementById(`compare-viewer-${run.id}`), { name: `run-${run.id}` })) : [];
MeshViewer.link(viewers);

function show(slug) {
  runs.forEach((run, i) => {
    const viewer = viewers[i];
    viewer.name = `run-${run.id}-${slug}`;
    if (run.meshes[slug]) viewer.show(run.meshes[slug]);
    else {
      viewer.clear();
      viewer.setState("empty", `Run #${run.id} has no mesh for ${slug}.`);
    }
  });
}

if (picker) {
  picker.addEventListener("change", () => show(picker.value));
  show(picker.value);
}
