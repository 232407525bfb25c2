// The compare page's meshes: one viewer per run on the chosen sequence, all moved by one camera.
import { MeshViewer } from "./mesh-viewer.js";

const runs = JSON.parse(document.getElementById("compare-data").textContent);
const picker = document.getElementById("compare-sequence");
const viewers = runs.map((run) => new MeshViewer(document.getElementById(`compare-viewer-${run.id}`), { name: `run-${run.id}` }));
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

picker.addEventListener("change", () => show(picker.value));
show(picker.value);
