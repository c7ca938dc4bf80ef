// The arm, animated: the actual arm solid and the desired pose as a ghost, the
// end effector's path traced, the payload drawn while it is attached. Planar
// arms are drawn in 2-D on a canvas, serial and URDF arms in 3-D with three.js.
// Every point comes from the API's `frames` and `frames_desired` series (its
// forward kinematics of the recorded q and q_d): this file computes no
// kinematics. A time slider, play/pause and speed drive the pose; `onSample`
// tells the page, which moves the charts' cursor to the same time.
//
// For tests and the console, the view's element carries what was drawn last:
// `data-sample` (the sample index), `data-time`, `data-points` (JSON
// [[x, y, z], ...] of the actual arm's joints, read back from the drawing:
// the canvas path's points or the 3-D scene's joint meshes) and `data-arms`
// (the same for every arm overlaid, in order).

import * as THREE from "three";
import { OrbitControls } from "/vendor/three/examples/jsm/controls/OrbitControls.js";

const SPEEDS = [0.1, 0.25, 0.5, 1, 2, 5, 10];
const ACTUAL = "#1f5fbf";
const DESIRED = "#8a8f98";
const PATH = "#d9480f";

/** Point k of series `frames` at sample i: [x, y, z]. */
function pointAt(frames, k, i) {
  return [frames[3 * k][i], frames[3 * k + 1][i], frames[3 * k + 2][i]];
}

function posesAt(frames, i) {
  return Array.from({ length: frames.length / 3 }, (_, k) => pointAt(frames, k, i));
}

/** The first sample at or after time `t` (binary search on the sorted times). */
function sampleAt(times, t) {
  let lo = 0, hi = times.length - 1;
  while (lo < hi) {
    const mid = (lo + hi) >> 1;
    if (times[mid] < t) lo = mid + 1;
    else hi = mid;
  }
  return lo;
}

function attachedAt(payload, t) {
  return Boolean(payload) && t >= payload.attach_at && (payload.detach_at == null || t < payload.detach_at);
}

/** Why these arms cannot be drawn together, or "" when they can. */
function whyNotDrawn(arms, times) {
  if (!times?.length || arms.some((a) => !a.frames)) {
    return "This run did not record the series frames (the arm's points), so the arm cannot be drawn.";
  }
  const points = arms[0].frames.length;
  if (arms.some((a) => a.frames.length !== points || a.frames[0].length !== times.length)) {
    return "These runs are of different arms or time grids: their arms are not overlaid.";
  }
  return "";
}

function element(tag, props = {}, ...children) {
  const e = Object.assign(document.createElement(tag), props);
  e.append(...children);
  return e;
}

export class ArmView {
  /** A view inside `container`; `onSample(i)` hears every pose change the user
   * makes; its elements' ids start with `prefix` (`arm-view`, `arm-time`, ...). */
  constructor(container, { onSample = () => {}, prefix = "arm" } = {}) {
    this.prefix = prefix;
    this.onSample = onSample;
    this.root = element("figure", { className: "arm-view", id: `${prefix}-view` });
    this.root.dataset.sample = "";
    this.message = element("p", { className: "hint", id: `${prefix}-message` });
    this.stage = element("div", { className: "arm-stage" });
    this.slider = element("input", { type: "range", id: `${prefix}-time`, min: 0, max: 0, step: 1, value: 0 });
    this.slider.setAttribute("aria-label", "Time of the pose shown");
    this.play = element("button", { type: "button", id: `${prefix}-play`, textContent: "Play" });
    this.play.setAttribute("aria-pressed", "false");
    this.speed = element("select", { id: `${prefix}-speed` });
    for (const s of SPEEDS) this.speed.append(new Option(`${s}× real time`, String(s), s === 1, s === 1));
    this.speed.setAttribute("aria-label", "Playback speed");
    this.reset = element("button", { type: "button", id: `${prefix}-reset-view`, textContent: "Reset view" });
    this.readout = element("output", { id: `${prefix}-readout` });
    this.readout.setAttribute("for", `${prefix}-time`);
    const controls = element("div", { className: "row arm-controls" }, this.play, this.slider, this.readout, this.speed, this.reset);
    this.legend = element("p", { className: "hint" });
    this.root.append(element("h3", { textContent: "The arm" }), this.message, this.stage, controls, this.legend);
    container.append(this.root);
    this.slider.addEventListener("input", () => this.setSample(Number(this.slider.value), true));
    this.play.addEventListener("click", () => (this.playing ? this.pause() : this.start()));
    this.reset.addEventListener("click", () => this.drawing?.resetView());
    // While playing: the time between frames, and the time each pose took to
    // draw (charts' cursors included), ms; read by web/bench/arm.mjs.
    this.frameTimes = [];
    this.frameWork = [];
    this.hideControls(true);
  }

  hideControls(hidden) {
    for (const e of [this.slider, this.play, this.speed, this.reset, this.readout]) e.hidden = hidden;
  }

  /** Shows a result's arm (or says why there is none) at its first sample. */
  show(result, spec) {
    this.overlay([{ result, spec, colour: ACTUAL }]);
  }

  /**
   * Shows the arms of several runs of one arm on one time grid, overlaid
   * ({ result, spec, colour, label }), with the first run's desired pose as
   * the ghost and its payload.
   */
  overlay(runs) {
    this.pause();
    this.drawing?.dispose();
    this.drawing = null;
    this.stage.replaceChildren();
    const first = runs[0]?.result.series;
    this.times = first?.t;
    this.arms = runs.map((r) => ({ frames: r.result.series.frames, colour: r.colour ?? ACTUAL, label: r.label }));
    this.frames = first?.frames;
    this.desired = first?.frames_desired;
    this.payload = runs[0]?.spec?.robot?.payload ?? null;
    this.sample = null;
    this.root.dataset.sample = "";
    const why = runs.length ? whyNotDrawn(this.arms, this.times) : "";
    this.message.textContent = why;
    this.legend.textContent = runs.length > 1
      ? `${runs.map((r) => r.label).join(", ")}: each in its colour, as in the charts; grey: the desired pose of the first.`
      : "Solid: the arm; grey: the desired pose; orange: the end effector's path.";
    this.hideControls(Boolean(why) || runs.length === 0);
    if (why || runs.length === 0) return;
    const planar = runs.every((r) => r.spec?.robot?.actual?.model === "two_link_planar");
    this.reset.hidden = planar;
    this.drawing = planar ? new PlanarDrawing(this.stage, this) : new SpatialDrawing(this.stage, this);
    this.slider.max = String(this.times.length - 1);
    this.setSample(0);
  }

  /** Draws sample i; `fromUser` when the slider moved (the page then moves its charts). */
  setSample(i, fromUser = false) {
    if (!this.drawing) return;
    i = Math.max(0, Math.min(this.times.length - 1, Math.round(i)));
    if (i === this.sample && !fromUser) return;
    this.sample = i;
    this.slider.value = String(i);
    const started = performance.now();
    const t = this.times[i];
    this.readout.textContent = `t = ${t.toFixed(3)} s`;
    const drawn = this.drawing.draw(i, attachedAt(this.payload, t));
    this.root.dataset.sample = String(i);
    this.root.dataset.time = String(t);
    this.root.dataset.points = JSON.stringify(drawn[0]);
    this.root.dataset.arms = JSON.stringify(drawn);
    if (fromUser) this.onSample(i);
    if (this.playing) this.frameWork.push(performance.now() - started);
  }

  /** Moves to the sample nearest time `t` (from the charts' cursor). */
  setTime(t) {
    if (this.times && !this.playing) this.setSample(sampleAt(this.times, t));
  }

  start() {
    if (!this.drawing) return;
    if (this.sample >= this.times.length - 1) this.setSample(0, true);
    this.playing = true;
    this.play.textContent = "Pause";
    this.play.setAttribute("aria-pressed", "true");
    this.frameTimes = [];
    this.frameWork = [];
    let last = null;
    let simTime = this.times[this.sample];
    const tick = (now) => {
      if (!this.playing) return;
      if (last !== null) {
        this.frameTimes.push(now - last);
        simTime += ((now - last) / 1000) * Number(this.speed.value);
      }
      last = now;
      const i = sampleAt(this.times, simTime);
      this.setSample(i, true);
      if (i >= this.times.length - 1) return this.pause();
      this.raf = requestAnimationFrame(tick);
    };
    this.raf = requestAnimationFrame(tick);
  }

  pause() {
    this.playing = false;
    cancelAnimationFrame(this.raf);
    this.play.textContent = "Play";
    this.play.setAttribute("aria-pressed", "false");
  }
}

/** The bounding box of every point of both series over the whole run. */
function bounds(series) {
  const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
  for (const frames of series.filter(Boolean)) {
    frames.forEach((column, k) => {
      const c = k % 3;
      for (const v of column) {
        if (v < lo[c]) lo[c] = v;
        if (v > hi[c]) hi[c] = v;
      }
    });
  }
  return { lo, hi };
}

/** A planar arm (x-y plane, y up) on a 2-D canvas. */
class PlanarDrawing {
  constructor(stage, view) {
    this.view = view;
    this.canvas = element("canvas", { id: `${view.prefix}-canvas`, width: 480, height: 360 });
    this.canvas.setAttribute("role", "img");
    this.canvas.setAttribute("aria-label", "The arm in its plane of motion");
    stage.append(this.canvas);
    const { lo, hi } = bounds([...view.arms.map((a) => a.frames), view.desired]);
    const span = Math.max(hi[0] - lo[0], hi[1] - lo[1], 1e-6) * 1.15;
    const mid = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2];
    const scale = Math.min(this.canvas.width, this.canvas.height) / span;
    this.toPixel = ([x, y]) => [this.canvas.width / 2 + (x - mid[0]) * scale, this.canvas.height / 2 - (y - mid[1]) * scale];
    this.tip = view.frames.length / 3 - 1;
  }

  polyline(ctx, points, colour, width) {
    ctx.strokeStyle = colour;
    ctx.lineWidth = width;
    ctx.beginPath();
    points.forEach((p, k) => (k ? ctx.lineTo(...this.toPixel(p)) : ctx.moveTo(...this.toPixel(p))));
    ctx.stroke();
  }

  draw(i, payload) {
    const { arms, desired } = this.view;
    const ctx = this.canvas.getContext("2d");
    ctx.clearRect(0, 0, this.canvas.width, this.canvas.height);
    // Each end effector's path up to now (at most 4,000 segments a frame).
    const step = Math.max(1, Math.floor(i / 4000));
    for (const { frames, colour } of arms) {
      ctx.strokeStyle = arms.length > 1 ? colour : PATH;
      ctx.lineWidth = 1;
      ctx.beginPath();
      const [xs, ys] = [frames[3 * this.tip], frames[3 * this.tip + 1]];
      for (let k = 0; k <= i; k += step) {
        const [px, py] = this.toPixel([xs[k], ys[k]]);
        k ? ctx.lineTo(px, py) : ctx.moveTo(px, py);
      }
      ctx.lineTo(...this.toPixel([xs[i], ys[i]]));
      ctx.stroke();
    }
    if (desired) this.polyline(ctx, posesAt(desired, i), DESIRED, 5);
    const poses = arms.map(({ frames, colour }) => {
      const pose = posesAt(frames, i);
      this.polyline(ctx, pose, colour, arms.length > 1 ? 4 : 7);
      ctx.fillStyle = "#1d2230";
      for (const p of pose) {
        const [px, py] = this.toPixel(p);
        ctx.beginPath();
        ctx.arc(px, py, 5, 0, 2 * Math.PI);
        ctx.fill();
      }
      return pose;
    });
    if (payload) {
      const [px, py] = this.toPixel(poses[0][this.tip]);
      ctx.fillStyle = "#e67700";
      ctx.fillRect(px - 9, py - 9, 18, 18);
    }
    return poses;
  }

  resetView() {}

  dispose() {}
}

/** A serial or URDF arm in 3-D (z up): spheres at the joints, cylinders between them. */
class SpatialDrawing {
  constructor(stage, view) {
    this.view = view;
    const width = Math.max(320, Math.min(640, stage.clientWidth || 480)), height = 400;
    this.renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
    this.renderer.setSize(width, height, false); // sized by CSS: at most its container's width
    this.renderer.domElement.id = `${view.prefix}-canvas`;
    this.renderer.domElement.setAttribute("role", "img");
    this.renderer.domElement.setAttribute("aria-label", "The arm in 3-D: drag to orbit, scroll to zoom");
    stage.append(this.renderer.domElement);
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color("#f6f7f9");
    this.scene.add(new THREE.AmbientLight(0xffffff, 1.2));
    const sun = new THREE.DirectionalLight(0xffffff, 1.8);
    sun.position.set(2, -3, 4);
    this.scene.add(sun);
    const { lo, hi } = bounds([...view.arms.map((a) => a.frames), view.desired]);
    this.centre = new THREE.Vector3((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2);
    this.size = Math.max(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2], 0.1);
    const grid = new THREE.GridHelper(2 * Math.ceil(this.size), 2 * Math.ceil(this.size) * 5, 0xb0b4bb, 0xdadde2);
    grid.rotation.x = Math.PI / 2; // the XY plane (z up)
    this.scene.add(grid, new THREE.AxesHelper(this.size / 4));
    this.camera = new THREE.PerspectiveCamera(40, width / height, this.size / 100, this.size * 100);
    this.camera.up.set(0, 0, 1);
    this.controls = new OrbitControls(this.camera, this.renderer.domElement);
    this.controls.addEventListener("change", () => this.render());
    const count = view.frames.length / 3;
    this.radius = this.size / 60;
    this.actual = view.arms.map((a) => this.skeleton(count, a.colour, 1));
    this.ghost = view.desired ? this.skeleton(count, DESIRED, 0.35) : null;
    this.paths = view.arms.map((a) => this.trace(a.frames, count - 1, view.arms.length > 1 ? a.colour : PATH));
    this.payload = new THREE.Mesh(
      new THREE.BoxGeometry(3 * this.radius, 3 * this.radius, 3 * this.radius),
      new THREE.MeshStandardMaterial({ color: "#e67700" }),
    );
    this.scene.add(this.payload);
    this.resetView();
  }

  skeleton(count, colour, opacity) {
    const material = new THREE.MeshStandardMaterial({ color: colour, transparent: opacity < 1, opacity });
    const joints = Array.from({ length: count }, () => new THREE.Mesh(new THREE.SphereGeometry(this.radius * 1.6, 16, 12), material));
    const links = Array.from({ length: count - 1 }, () => new THREE.Mesh(new THREE.CylinderGeometry(this.radius, this.radius, 1, 12), material));
    this.scene.add(...joints, ...links);
    return { joints, links };
  }

  trace(frames, tip, colour) {
    const n = frames[0].length;
    const positions = new Float32Array(3 * n);
    for (let i = 0; i < n; i++) for (let c = 0; c < 3; c++) positions[3 * i + c] = frames[3 * tip + c][i];
    const geometry = new THREE.BufferGeometry();
    geometry.setAttribute("position", new THREE.BufferAttribute(positions, 3));
    const line = new THREE.Line(geometry, new THREE.LineBasicMaterial({ color: colour }));
    this.scene.add(line);
    return line;
  }

  place({ joints, links }, pose) {
    const up = new THREE.Vector3(0, 1, 0);
    pose.forEach((p, k) => joints[k].position.set(...p));
    links.forEach((link, k) => {
      const a = joints[k].position, b = joints[k + 1].position;
      const d = new THREE.Vector3().subVectors(b, a);
      const length = d.length();
      link.visible = length > 1e-9;
      if (!link.visible) return;
      link.position.copy(a).addScaledVector(d, 0.5);
      link.quaternion.setFromUnitVectors(up, d.divideScalar(length));
      link.scale.set(1, length, 1);
    });
  }

  draw(i, payload) {
    const { arms, desired } = this.view;
    arms.forEach((a, k) => this.place(this.actual[k], posesAt(a.frames, i)));
    if (this.ghost) this.place(this.ghost, posesAt(desired, i));
    for (const path of this.paths) path.geometry.setDrawRange(0, i + 1);
    const joints = this.actual[0].joints;
    this.payload.visible = payload;
    this.payload.position.copy(joints[joints.length - 1].position);
    this.render();
    // Read back from the scene: what the joints' meshes hold.
    return this.actual.map((arm) => arm.joints.map((j) => [j.position.x, j.position.y, j.position.z]));
  }

  resetView() {
    const d = this.size * 1.5;
    this.camera.position.set(this.centre.x + d, this.centre.y - d, this.centre.z + d * 0.7);
    this.controls.target.copy(this.centre);
    this.controls.update();
    this.render();
  }

  render() {
    this.renderer.render(this.scene, this.camera);
  }

  dispose() {
    this.controls.dispose();
    this.renderer.dispose();
    this.scene.traverse((o) => {
      o.geometry?.dispose();
      o.material?.dispose?.();
    });
  }
}
