// The 3D viewer of the run and compare pages (three.js, web/static/vendor/three): a reconstruction shaded by
// its colours, its normals or its error (the Acc distance of each vertex, engine.mesh.distance_map) with a
// colour bar in cm; the ground truth off, overlaid or side by side (one camera, so the two views stay in
// step), coloured by its Comp distance in the error view; the camera paths, keyframe frusta and a frame
// slider. Drag rotates, right-drag or two fingers pan, wheel or pinch zooms; "Reset view" and double-click
// go back to the first view. The container's data-state is loading | ready | error | empty.
import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";
import { PLYLoader } from "three/addons/loaders/PLYLoader.js";

const BACKGROUND = 0xf5f5f7;
const UNCOLOURED = 0xb8bcc7;
const GROUND_TRUTH = 0x7fa7d9;
const OVERLAID_GROUND_TRUTH = 0x8a8f99; // neutral grey: under a heat-coloured reconstruction it carries no colour of the scale
const GT_PATH = 0x1d2330;
const ESTIMATE_PATH = 0xc0392b;
const DEFAULT_CLIP_CM = 5;
// viridis at 0, 1/4, ..., 1: perceptually even and readable in grey; dark is near, yellow is at the clip
const COLOUR_MAP = [[0.267, 0.005, 0.329], [0.230, 0.322, 0.546], [0.128, 0.567, 0.551], [0.369, 0.789, 0.383], [0.993, 0.906, 0.144]];

/** The colour map at t in [0, 1], linear RGB in [0, 1]. */
export function colourAt(t) {
  const x = Math.min(Math.max(t, 0), 1) * (COLOUR_MAP.length - 1);
  const i = Math.min(Math.floor(x), COLOUR_MAP.length - 2), f = x - i;
  return COLOUR_MAP[i].map((c, k) => c + f * (COLOUR_MAP[i + 1][k] - c));
}

async function loadPLY(url) {
  const response = await fetch(url);
  if (!response.ok) throw new Error(`mesh download failed: HTTP ${response.status}`);
  const loader = new PLYLoader();
  loader.setCustomPropertyNameMapping({ distance: ["distance_m"] });
  const geometry = loader.parse(await response.arrayBuffer());
  if (!geometry.index && geometry.attributes.position.count < 3) throw new Error("the PLY holds no triangles");
  geometry.userData.hasColours = "color" in geometry.attributes; // before any heat map writes its own
  geometry.computeVertexNormals(); // the engine's meshes carry none
  geometry.computeBoundingSphere();
  return geometry;
}

/** Per-vertex colours of a distance attribute (metres) clipped at clipCm. */
function distanceColours(geometry, clipCm) {
  const distance = geometry.attributes.distance.array;
  const colours = new Float32Array(distance.length * 3), colour = new THREE.Color();
  for (let i = 0; i < distance.length; i++) {
    colour.setRGB(...colourAt((100 * distance[i]) / clipCm), THREE.SRGBColorSpace); // stored linear, as three.js wants
    colours.set([colour.r, colour.g, colour.b], 3 * i);
  }
  return new THREE.BufferAttribute(colours, 3);
}

/** The colour bar (0 .. clip cm) into a 2D context at (x, y), width w, height h. */
function drawColourBar(ctx, x, y, w, h, clipCm, label) {
  const gradient = ctx.createLinearGradient(x, 0, x + w, 0);
  for (let k = 0; k <= 16; k++) gradient.addColorStop(k / 16, `rgb(${colourAt(k / 16).map((c) => Math.round(255 * c)).join(",")})`);
  ctx.fillStyle = gradient;
  ctx.fillRect(x, y, w, h);
  ctx.strokeStyle = "#444";
  ctx.strokeRect(x + 0.5, y + 0.5, w - 1, h - 1);
  ctx.fillStyle = "#1d2330";
  ctx.font = "12px sans-serif";
  ctx.textBaseline = "top";
  const ticks = 5;
  for (let k = 0; k <= ticks; k++) {
    const value = (clipCm * k) / ticks;
    ctx.textAlign = k === 0 ? "left" : k === ticks ? "right" : "center";
    ctx.fillText(`${+value.toFixed(2)}${k === ticks ? "+" : ""}`, x + (w * k) / ticks, y + h + 3);
  }
  ctx.textAlign = "left";
  ctx.textBaseline = "bottom";
  ctx.fillText(label, x, y - 3);
}

/** The world axis a room is flattest along: its vertical, the orbit's "up". */
function upAxis(box) {
  const size = box.getSize(new THREE.Vector3()).toArray();
  const up = new THREE.Vector3();
  up.setComponent(size.indexOf(Math.min(...size)), 1);
  return up;
}

/** Line segments of a small camera frustum per keyframe (OpenGL camera: looking down -z, y up). */
function frusta(keyframes, camera, size) {
  const halfW = (camera.width / (2 * camera.fx)) * size, halfH = (camera.height / (2 * camera.fy)) * size;
  const corners = [[-halfW, -halfH], [halfW, -halfH], [halfW, halfH], [-halfW, halfH]].map(([x, y]) => new THREE.Vector3(x, y, -size));
  const points = [];
  for (const { c2w } of keyframes) {
    const pose = new THREE.Matrix4().set(...c2w.flat());
    const apex = new THREE.Vector3().applyMatrix4(pose);
    const at = corners.map((c) => c.clone().applyMatrix4(pose));
    for (let k = 0; k < 4; k++) points.push(apex, at[k], at[k], at[(k + 1) % 4]);
  }
  return new THREE.LineSegments(new THREE.BufferGeometry().setFromPoints(points), new THREE.LineBasicMaterial({ color: ESTIMATE_PATH }));
}

function pathLine(rows, colour) {
  const points = rows.filter((p) => p && p.every((v) => v !== null)).map((p) => new THREE.Vector3(...p));
  return points.length > 1 ? new THREE.Line(new THREE.BufferGeometry().setFromPoints(points), new THREE.LineBasicMaterial({ color: colour })) : null;
}

export class MeshViewer {
  /** container: an element holding canvas.mesh-viewer, [data-status], [data-colour-bar] and the [data-control] inputs. */
  constructor(container, { name = "mesh" } = {}) {
    this.container = container;
    this.name = name;
    this.canvas = container.querySelector("canvas.mesh-viewer");
    this.status = container.querySelector("[data-status]");
    this.controlsOf = Object.fromEntries([...container.querySelectorAll("[data-control]")].map((el) => [el.dataset.control, el]));
    this.renderer = new THREE.WebGLRenderer({ canvas: this.canvas, antialias: true });
    this.renderer.setPixelRatio(window.devicePixelRatio || 1);
    this.renderer.setClearColor(BACKGROUND);
    this.scene = new THREE.Scene();
    this.camera = new THREE.PerspectiveCamera(45, 1, 0.01, 100);
    // a headlight: reconstructed meshes are open surfaces seen from both sides
    this.camera.add(new THREE.DirectionalLight(0xffffff, 2.2));
    this.scene.add(this.camera, new THREE.AmbientLight(0xffffff, 0.9));
    this.controls = new OrbitControls(this.camera, this.canvas);
    this.controls.addEventListener("change", () => this.draw());
    this.meshes = {}; // kind -> THREE.Mesh: mesh, accuracy_map, completion_map
    this.loading = {}; // kind -> the promise of its mesh, while it loads
    this.urls = {};
    this.paths = new THREE.Group();
    this.marker = null;
    this.linked = [];
    this.bindControls();
    new ResizeObserver(() => this.draw()).observe(this.canvas);
    this.setState("empty", "");
  }

  setState(state, message) {
    this.container.dataset.state = state;
    if (this.status) this.status.textContent = message;
  }

  get shading() { return this.controlsOf.shading?.value ?? "colour"; }
  get groundTruth() { return this.controlsOf.gt?.value ?? "off"; }
  get clipCm() {
    const value = Number(this.controlsOf.clip?.value);
    return Number.isFinite(value) && value > 0 ? value : DEFAULT_CLIP_CM;
  }

  /** Show one sequence: urls {mesh, accuracy_map, completion_map} (any may be missing); trajectory: plots.json's
   * (or a promise of it) for the camera paths. The distance maps load when the error view or the ground truth
   * first asks for them, so the page is interactive once the reconstruction is. */
  async show(urls, trajectory = null) {
    this.clear();
    const showing = (this.showing = {}); // a later show() wins over this one
    this.urls = urls;
    this.setState("loading", "Loading mesh…");
    try {
      const first = ["mesh", "accuracy_map", "completion_map"].find((kind) => urls[kind]);
      if (!first) throw new Error("this sequence has no mesh");
      const [geometry, path] = await Promise.all([loadPLY(urls[first]), trajectory]);
      if (showing !== this.showing) return;
      const main = this.add(first, geometry);
      this.setPath(path, geometry.boundingSphere.radius);
      const room = new THREE.Box3().setFromObject(main);
      this.frame(room.clone().expandByObject(this.paths), room);
      this.enableOptions();
      await this.applyShading();
      this.render();
      performance.mark("mesh-viewer-ready"); // bench/viewer_load.py times the page by it
    } catch (error) {
      if (showing !== this.showing) return;
      this.clear();
      this.setState("error", `Cannot show this mesh: ${error.message}`);
    }
  }

  add(kind, geometry) {
    this.meshes[kind] = new THREE.Mesh(geometry, new THREE.MeshLambertMaterial({ side: THREE.DoubleSide }));
    this.scene.add(this.meshes[kind]);
    return this.meshes[kind];
  }

  /** The mesh of `kind`, loaded on first use; null where the sequence has none. */
  async need(kind) {
    if (this.meshes[kind] || !this.urls?.[kind]) return this.meshes[kind] ?? null;
    const showing = this.showing;
    this.loading[kind] ??= loadPLY(this.urls[kind]).then((geometry) => (showing === this.showing ? this.add(kind, geometry) : null));
    return this.loading[kind];
  }

  clear() {
    for (const object of [...Object.values(this.meshes), ...this.paths.children, this.marker]) {
      if (!object) continue;
      object.removeFromParent();
      object.geometry.dispose();
      object.material.dispose();
    }
    this.meshes = {};
    this.loading = {};
    this.urls = {};
    this.paths.clear();
    this.marker = null;
    this.draw();
  }

  /** The first view: from the first camera of the paths where it stands inside the reconstruction's box
   * `room` (a room seen from within, as its sequence began), looking at the box's centre; else all of `box`
   * (the mesh and the camera paths) from above and aside (an object seen from outside). */
  frame(box, room = box) {
    const centre = box.getCenter(new THREE.Vector3()), radius = Math.max(box.getSize(new THREE.Vector3()).length() / 2, 1e-6);
    const up = upAxis(box);
    this.camera.up.copy(up);
    this.camera.near = radius / 100;
    this.camera.far = radius * 40;
    this.camera.updateProjectionMatrix();
    const across = new THREE.Vector3(1, 1, 1).sub(up).normalize();
    this.camera.position.copy(centre).addScaledVector(across, 1.9 * radius).addScaledVector(up, 1.3 * radius);
    const path = this.trajectory?.path_3d, first = path?.gt?.[0] ?? path?.estimate?.[0];
    const eye = first && first.every((v) => v !== null) ? new THREE.Vector3(...first) : null;
    const inside = eye && room.containsPoint(eye) && eye.distanceTo(room.getCenter(new THREE.Vector3())) > radius / 50;
    if (inside) this.camera.position.copy(eye);
    this.container.dataset.view = inside ? "first-camera" : "outside";
    this.controls.target.copy(inside ? room.getCenter(new THREE.Vector3()) : centre);
    this.controls.update();
    this.controls.saveState();
    this.draw();
  }

  /** path: plots.json's trajectory (path_3d, frames, error_cm); draws the paths, frusta and the slider. */
  setPath(trajectory, radius) {
    const slider = this.controlsOf.frame;
    const path = trajectory?.path_3d;
    if (!path) {
      if (slider) slider.closest("[data-frame-slider]").hidden = true;
      this.trajectory = null;
      return;
    }
    this.trajectory = trajectory;
    for (const line of [pathLine(path.estimate, ESTIMATE_PATH), path.gt && pathLine(path.gt, GT_PATH)]) if (line) this.paths.add(line);
    if (path.keyframes?.length && path.camera) this.paths.add(frusta(path.keyframes, path.camera, Math.min(0.1, radius / 15)));
    this.scene.add(this.paths);
    this.marker = new THREE.Mesh(new THREE.SphereGeometry(radius / 60, 16, 12), new THREE.MeshBasicMaterial({ color: ESTIMATE_PATH }));
    this.paths.add(this.marker);
    if (slider) {
      slider.closest("[data-frame-slider]").hidden = false;
      slider.min = 0;
      slider.max = path.estimate.length - 1;
      slider.value = 0;
      this.moveMarker(0);
    }
  }

  moveMarker(i) {
    const path = this.trajectory.path_3d, position = path.estimate[i];
    if (position && position.every((v) => v !== null)) this.marker.position.set(...position);
    const info = this.container.querySelector("[data-frame-info]");
    const frame = this.trajectory.frames[i], error = this.trajectory.error_cm?.[i];
    if (info) info.textContent = `frame ${frame ?? i}` + (error == null ? "" : ` · position error ${error.toFixed(2)} cm`);
    this.container.dataset.frame = String(frame ?? i);
    this.draw();
  }

  enableOptions() {
    const options = this.controlsOf.shading?.options ?? [];
    for (const option of options) if (option.value === "error") option.disabled = !this.urls.accuracy_map;
    if (this.controlsOf.shading?.value === "error" && !this.urls.accuracy_map) this.controlsOf.shading.value = "colour";
    if (this.controlsOf.gt) this.controlsOf.gt.disabled = !this.urls.completion_map;
  }

  /** Materials and visibility for the chosen shading, clip and ground-truth mode (loading what they need). */
  async applyShading() {
    const missing = [];
    if (this.shading === "error" && this.urls.accuracy_map && !this.meshes.accuracy_map) missing.push("accuracy_map");
    if (this.groundTruth !== "off" && this.urls.completion_map && !this.meshes.completion_map) missing.push("completion_map");
    if (missing.length) {
      this.setState("loading", "Loading the distance maps…");
      try {
        await Promise.all(missing.map((kind) => this.need(kind)));
      } catch (error) {
        this.setState("error", `Cannot show the distance maps: ${error.message}`);
        return;
      }
    }
    const { mesh, accuracy_map: accuracy, completion_map: completion } = this.meshes;
    const error = this.shading === "error" && accuracy;
    const shown = error ? accuracy : mesh ?? accuracy;
    for (const m of [mesh, accuracy]) if (m) m.visible = m === shown;
    this.recon = shown;
    if (shown) this.shade(shown, error ? "distance" : this.shading === "normals" ? "normals" : "colour", UNCOLOURED);
    const overlay = this.groundTruth === "overlay";
    if (completion) {
      completion.visible = this.groundTruth !== "off";
      if (overlay) {
        // overlaid: a neutral grey wireframe under the reconstruction, which keeps its colours (or heat map)
        completion.material.dispose();
        completion.material = new THREE.MeshBasicMaterial({ color: OVERLAID_GROUND_TRUTH, wireframe: true, transparent: true, opacity: 0.5, depthWrite: false });
        completion.renderOrder = -1;
      } else {
        this.shade(completion, error ? "distance" : this.shading === "normals" ? "normals" : "tint", GROUND_TRUTH);
        completion.renderOrder = 0;
      }
    }
    if (Object.keys(this.meshes).length) this.setState("ready", this.caption(shown, error, completion?.visible ? completion : null));
    const bar = this.container.querySelector("[data-colour-bar]");
    if (bar) bar.hidden = !error;
    if (error) this.paintColourBar(bar);
    this.container.dataset.shading = error ? "error" : this.shading;
    this.draw();
  }

  /** What the view shows in this mode, with the counts of the meshes it draws (colour and normals: the
   * reconstruction as submitted; error: as scored, culled and ICP-aligned; the ground truth as scored). */
  caption(shown, error, groundTruth) {
    const counts = (object) => {
      const geometry = object.geometry, vertices = geometry.attributes.position.count;
      const triangles = (geometry.index ? geometry.index.count : vertices) / 3;
      return `${vertices.toLocaleString()} vertices, ${triangles.toLocaleString()} triangles`;
    };
    const parts = [];
    if (shown) {
      const what = error ? "the reconstruction as scored (culled to the views, ICP-aligned), coloured by its distance to the ground truth"
        : shown === this.meshes.mesh ? "the reconstruction as submitted" : "the reconstruction as scored";
      parts.push(`${counts(shown)}: ${what}`);
    }
    if (groundTruth) {
      const how = this.groundTruth === "overlay" ? "grey wireframe under it" : error ? "right, coloured by its distance to the reconstruction" : "right";
      parts.push(`ground truth as scored (${how}): ${counts(groundTruth)}`);
    }
    return `${parts.join(" · ")} · drag to rotate, right-drag to pan, wheel or pinch to zoom`;
  }

  shade(object, how, tint) {
    const geometry = object.geometry;
    const old = object.material;
    if (how === "normals") object.material = new THREE.MeshNormalMaterial({ side: THREE.DoubleSide });
    else {
      const withColours = how === "distance" || (how === "colour" && geometry.userData.hasColours);
      if (how === "distance") geometry.setAttribute("color", distanceColours(geometry, this.clipCm));
      object.material = new THREE.MeshLambertMaterial({ side: THREE.DoubleSide, vertexColors: Boolean(withColours), color: withColours ? 0xffffff : tint });
    }
    old.dispose();
  }

  paintColourBar(bar) {
    const scale = window.devicePixelRatio || 1, w = bar.clientWidth || 320, h = 44;
    bar.width = Math.round(w * scale);
    bar.height = Math.round(h * scale);
    const ctx = bar.getContext("2d");
    ctx.setTransform(scale, 0, 0, scale, 0, 0);
    ctx.clearRect(0, 0, w, h);
    drawColourBar(ctx, 4, 14, w - 8, 12, this.clipCm, this.barLabel());
  }

  barLabel() {
    return this.groundTruth === "off" ? "distance to the ground truth [cm]" : "distance to the other mesh [cm] (reconstruction: Acc, ground truth: Comp)";
  }

  draw() {
    if (this.pending) return;
    this.pending = requestAnimationFrame(() => {
      this.pending = null;
      this.render();
    });
  }

  /** Render now: one view, or the reconstruction left and the ground truth right under the same camera. */
  render() {
    const canvas = this.canvas, width = canvas.clientWidth, height = canvas.clientHeight;
    if (!width || !height) return;
    this.renderer.setPixelRatio(window.devicePixelRatio || 1);
    this.renderer.setSize(width, height, false);
    const gt = this.meshes.completion_map, side = this.groundTruth === "side" && gt;
    this.camera.aspect = (side ? width / 2 : width) / height;
    this.camera.updateProjectionMatrix();
    if (!side) {
      this.renderer.setScissorTest(false);
      this.renderer.setViewport(0, 0, width, height);
      this.renderer.render(this.scene, this.camera);
      return;
    }
    this.renderer.setScissorTest(true);
    const half = Math.floor(width / 2);
    for (const [x, w, showGroundTruth] of [[0, half, false], [half, width - half, true]]) {
      if (this.recon) this.recon.visible = !showGroundTruth;
      gt.visible = showGroundTruth;
      this.renderer.setViewport(x, 0, w, height);
      this.renderer.setScissor(x, 0, w, height);
      this.renderer.render(this.scene, this.camera);
    }
    if (this.recon) this.recon.visible = true;
  }

  /** A PNG of the view as shown, with the colour bar under it in the error view. */
  screenshot() {
    this.render(); // read the drawing buffer in the same task as the draw
    const scale = window.devicePixelRatio || 1, bar = this.shading === "error" && this.meshes.accuracy_map ? 60 * scale : 0;
    const out = document.createElement("canvas");
    out.width = this.canvas.width;
    out.height = this.canvas.height + bar;
    const ctx = out.getContext("2d");
    ctx.fillStyle = "#f5f5f7";
    ctx.fillRect(0, 0, out.width, out.height);
    ctx.drawImage(this.canvas, 0, 0);
    if (bar) {
      ctx.scale(scale, scale);
      drawColourBar(ctx, 12, this.canvas.height / scale + 20, Math.min(360, out.width / scale - 24), 12, this.clipCm, this.barLabel());
    }
    out.toBlob((blob) => {
      const link = document.createElement("a");
      link.href = URL.createObjectURL(blob);
      link.download = `${this.name}-${this.container.dataset.shading}.png`;
      link.click();
      setTimeout(() => URL.revokeObjectURL(link.href), 1000);
    }, "image/png");
  }

  bindControls() {
    const c = this.controlsOf;
    c.shading?.addEventListener("change", () => this.applyShading());
    c.gt?.addEventListener("change", () => this.applyShading());
    c.clip?.addEventListener("input", () => this.applyShading());
    c.paths?.addEventListener("change", () => { this.paths.visible = c.paths.checked; this.draw(); });
    c.frame?.addEventListener("input", () => this.moveMarker(Number(c.frame.value)));
    c.reset?.addEventListener("click", () => this.controls.reset());
    c.screenshot?.addEventListener("click", () => this.screenshot());
    this.canvas.addEventListener("dblclick", () => this.controls.reset());
  }

  /** Move every viewer's camera with this one's (the compare page's side-by-side runs). */
  static link(viewers) {
    let syncing = false;
    for (const source of viewers) {
      source.controls.addEventListener("change", () => {
        if (syncing) return;
        syncing = true;
        for (const other of viewers) {
          if (other === source) continue;
          other.camera.position.copy(source.camera.position);
          other.camera.up.copy(source.camera.up);
          other.controls.target.copy(source.controls.target);
          other.controls.update();
        }
        syncing = false;
      });
    }
  }
}
