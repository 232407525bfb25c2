// A small WebGL mesh viewer: vertex colours, a headlight, orbit by drag, zoom by wheel, reset by double-click.
import { parsePLY } from "./ply.js";

const VERTEX_SHADER = `
attribute vec3 position;
attribute vec3 normal;
attribute vec3 color;
uniform mat4 viewProjection;
varying vec3 vColor;
varying vec3 vNormal;
void main() {
  vColor = color;
  vNormal = normal;
  gl_Position = viewProjection * vec4(position, 1.0);
}`;

// Two-sided headlight: reconstructed meshes are open surfaces seen from both sides.
const FRAGMENT_SHADER = `
precision mediump float;
uniform vec3 lightDirection;
varying vec3 vColor;
varying vec3 vNormal;
void main() {
  float diffuse = abs(dot(normalize(vNormal), lightDirection));
  gl_FragColor = vec4(vColor * (0.35 + 0.65 * diffuse), 1.0);
}`;

const BACKGROUND = [0.96, 0.96, 0.97];
const UNCOLOURED = [0.72, 0.74, 0.78];

const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
const normalize = (a) => { const n = Math.hypot(...a) || 1; return [a[0] / n, a[1] / n, a[2] / n]; };

// Column-major 4x4 matrices, as WebGL expects.
function perspective(fovY, aspect, near, far) {
  const f = 1 / Math.tan(fovY / 2), nf = 1 / (near - far);
  return [f / aspect, 0, 0, 0, 0, f, 0, 0, 0, 0, (far + near) * nf, -1, 0, 0, 2 * far * near * nf, 0];
}

function lookAt(eye, target, up) {
  const z = normalize(sub(eye, target));
  const x = normalize(cross(up, z));
  const y = cross(z, x);
  return [x[0], y[0], z[0], 0, x[1], y[1], z[1], 0, x[2], y[2], z[2], 0, -dot(x, eye), -dot(y, eye), -dot(z, eye), 1];
}

function multiply(a, b) {
  const out = new Array(16).fill(0);
  for (let col = 0; col < 4; col++)
    for (let row = 0; row < 4; row++)
      for (let k = 0; k < 4; k++) out[col * 4 + row] += a[k * 4 + row] * b[col * 4 + k];
  return out;
}

/** Area-weighted vertex normals (the engine's meshes carry none). */
export function vertexNormals(positions, indices) {
  const normals = new Float32Array(positions.length);
  for (let t = 0; t < indices.length; t += 3) {
    const [a, b, c] = [indices[t] * 3, indices[t + 1] * 3, indices[t + 2] * 3];
    const pa = [positions[a], positions[a + 1], positions[a + 2]];
    const n = cross(sub([positions[b], positions[b + 1], positions[b + 2]], pa), sub([positions[c], positions[c + 1], positions[c + 2]], pa));
    for (const v of [a, b, c]) for (let k = 0; k < 3; k++) normals[v + k] += n[k];
  }
  for (let v = 0; v < normals.length; v += 3) {
    const n = normalize([normals[v], normals[v + 1], normals[v + 2]]);
    normals.set(n, v);
  }
  return normals;
}

function bounds(positions) {
  const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
  for (let i = 0; i < positions.length; i += 3)
    for (let k = 0; k < 3; k++) { lo[k] = Math.min(lo[k], positions[i + k]); hi[k] = Math.max(hi[k], positions[i + k]); }
  return { lo, hi };
}

function compile(gl, type, source) {
  const shader = gl.createShader(type);
  gl.shaderSource(shader, source);
  gl.compileShader(shader);
  if (!gl.getShaderParameter(shader, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(shader));
  return shader;
}

function program(gl) {
  const prog = gl.createProgram();
  gl.attachShader(prog, compile(gl, gl.VERTEX_SHADER, VERTEX_SHADER));
  gl.attachShader(prog, compile(gl, gl.FRAGMENT_SHADER, FRAGMENT_SHADER));
  gl.linkProgram(prog);
  if (!gl.getProgramParameter(prog, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(prog));
  return prog;
}

function attribute(gl, prog, name, data) {
  const location = gl.getAttribLocation(prog, name);
  gl.bindBuffer(gl.ARRAY_BUFFER, gl.createBuffer());
  gl.bufferData(gl.ARRAY_BUFFER, data, gl.STATIC_DRAW);
  gl.enableVertexAttribArray(location);
  gl.vertexAttribPointer(location, 3, gl.FLOAT, false, 0, 0);
}

/** One viewer per canvas; show(url) replaces the mesh. The canvas's data-state is loading | ready | error. */
export class MeshViewer {
  constructor(canvas, statusElement) {
    this.canvas = canvas;
    this.status = statusElement;
    this.gl = canvas.getContext("webgl", { antialias: true });
    if (!this.gl) throw new Error("this browser has no WebGL; download the PLY to view it");
    this.indexType = this.gl.getExtension("OES_element_index_uint") ? this.gl.UNSIGNED_INT : null;
    this.program = program(this.gl);
    this.mesh = null;
    this.bindControls();
  }

  setState(state, message) {
    this.canvas.dataset.state = state;
    if (this.status) this.status.textContent = message;
  }

  async show(url) {
    this.setState("loading", "Loading mesh…");
    try {
      const response = await fetch(url);
      if (!response.ok) throw new Error(`mesh download failed: HTTP ${response.status}`);
      this.upload(parsePLY(await response.arrayBuffer()));
      this.setState("ready", `${this.mesh.vertexCount.toLocaleString()} vertices, ${(this.mesh.count / 3).toLocaleString()} triangles · drag to rotate, wheel to zoom, double-click to reset`);
    } catch (error) {
      this.clear();
      this.setState("error", `Cannot show this mesh: ${error.message}`);
    }
  }

  clear() {
    this.mesh = null;
    this.draw();
    this.setState("empty", "");
  }

  upload({ positions, colors, indices }) {
    const gl = this.gl;
    const vertexCount = positions.length / 3;
    if (vertexCount > 65535 && this.indexType === null) throw new Error("mesh too large for this browser's WebGL");
    gl.useProgram(this.program);
    attribute(gl, this.program, "position", positions);
    attribute(gl, this.program, "normal", vertexNormals(positions, indices));
    attribute(gl, this.program, "color", colors ?? new Float32Array(positions.length).map((_, i) => UNCOLOURED[i % 3]));
    gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, gl.createBuffer());
    const type = vertexCount > 65535 ? gl.UNSIGNED_INT : gl.UNSIGNED_SHORT;
    gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, type === gl.UNSIGNED_INT ? indices : Uint16Array.from(indices), gl.STATIC_DRAW);
    const { lo, hi } = bounds(positions);
    const extent = sub(hi, lo);
    // Rooms are flatter along their vertical axis than across it, so that axis is "up" for the orbit.
    const up = extent.indexOf(Math.min(...extent));
    this.mesh = {
      count: indices.length, vertexCount, type,
      center: [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2],
      radius: Math.max(Math.hypot(...extent) / 2, 1e-6),
      up, across: [(up + 1) % 3, (up + 2) % 3],
    };
    this.resetView();
  }

  resetView() {
    this.azimuth = -Math.PI / 3;
    this.elevation = Math.PI / 5;
    this.distance = this.mesh ? 2.2 * this.mesh.radius : 1;
    this.draw();
  }

  eye() {
    const m = this.mesh, e = [0, 0, 0];
    const flat = Math.cos(this.elevation) * this.distance;
    e[m.across[0]] = flat * Math.cos(this.azimuth);
    e[m.across[1]] = flat * Math.sin(this.azimuth);
    e[m.up] = Math.sin(this.elevation) * this.distance;
    return [m.center[0] + e[0], m.center[1] + e[1], m.center[2] + e[2]];
  }

  draw() {
    requestAnimationFrame(() => this.render());
  }

  render() {
    const gl = this.gl, canvas = this.canvas;
    const scale = window.devicePixelRatio || 1;
    canvas.width = Math.round(canvas.clientWidth * scale);
    canvas.height = Math.round(canvas.clientHeight * scale);
    gl.viewport(0, 0, canvas.width, canvas.height);
    gl.clearColor(...BACKGROUND, 1);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    if (!this.mesh) return;
    const m = this.mesh, eye = this.eye(), up = [0, 0, 0];
    up[m.up] = 1;
    const near = this.distance / 100, far = this.distance + 2 * m.radius;
    const viewProjection = multiply(perspective(Math.PI / 4, canvas.width / canvas.height, near, far), lookAt(eye, m.center, up));
    gl.enable(gl.DEPTH_TEST);
    gl.useProgram(this.program);
    gl.uniformMatrix4fv(gl.getUniformLocation(this.program, "viewProjection"), false, viewProjection);
    gl.uniform3fv(gl.getUniformLocation(this.program, "lightDirection"), normalize(sub(eye, m.center)));
    gl.drawElements(gl.TRIANGLES, m.count, m.type, 0);
  }

  bindControls() {
    const canvas = this.canvas;
    let drag = null;
    canvas.addEventListener("pointerdown", (event) => {
      drag = { x: event.clientX, y: event.clientY };
      canvas.setPointerCapture(event.pointerId);
    });
    canvas.addEventListener("pointermove", (event) => {
      if (!drag || !this.mesh) return;
      this.azimuth -= (event.clientX - drag.x) * 0.01;
      const limit = Math.PI / 2 - 0.01;
      this.elevation = Math.max(-limit, Math.min(limit, this.elevation + (event.clientY - drag.y) * 0.01));
      drag = { x: event.clientX, y: event.clientY };
      this.draw();
    });
    canvas.addEventListener("pointerup", () => { drag = null; });
    canvas.addEventListener("wheel", (event) => {
      if (!this.mesh) return;
      event.preventDefault();
      const r = this.mesh.radius;
      this.distance = Math.max(0.05 * r, Math.min(20 * r, this.distance * Math.exp(event.deltaY * 0.001)));
      this.draw();
    }, { passive: false });
    canvas.addEventListener("dblclick", () => this.resetView());
    new ResizeObserver(() => this.draw()).observe(canvas);
  }
}
