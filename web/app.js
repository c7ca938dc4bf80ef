// The torquelab dashboard over the REST API: the page's state, the API calls, the spec (form,
// JSON, URL) and the Run view here; the other views in files of their own (compare.js,
// sweep.js, tune.js, league.js, jobs.js), each wired at start with what it needs of the page.

import { renderForm, clearErrors, showErrors, setAt, getAt, numericPointers, openSection, useDocument } from "/form.js";
import { timeChart, fmt, download, colour, cursorListeners, moveCursors } from "/charts.js";
import { ArmView } from "/arm.js";
import { initTune } from "/tune.js";
import { initLeague } from "/league.js";
import { initCompare } from "/compare.js";
import { initSweep } from "/sweep.js";
import { initJobs } from "/jobs.js";

const $ = (id) => document.getElementById(id);

/** State the page holds (exposed as `window.torquelab` for tests and the console). */
const state = {
  spec: null,
  presets: [],
  models: [],
  runs: [], // { label, spec, result }
  charts: [],
  result: null,
  job: null,
  loadedPreset: null, // { name, spec } of the preset last loaded, to tell a preset's run from an edited one
  arm: null, // the Run view's arm (web/arm.js)
  compareArm: null, // the Compare view's arms, overlaid
  compareCharts: [],
  spectrumChart: null, // the Run view's torque spectrum
  units: { series: {}, metrics: {} }, // from the OpenAPI document's x-unit
  brushes: {}, // the Sweep view's parallel-coordinate brushes, { axis key: [lo, hi] }
  sort: null, // the Sweep table's sort, { key, descending }
  studyJob: null, // the job the brushes, the sort and the table's length belong to
  tableRows: 500, // rows of the Sweep table shown
};
window.torquelab = state;

// ---------- API ----------

function headers(extra = {}) {
  const token = $("token").value || localStorage.getItem("torquelab-token") || "";
  return token ? { ...extra, Authorization: `Bearer ${token}` } : extra;
}

async function api(path, options = {}) {
  const response = await fetch(path, { ...options, headers: headers(options.headers) });
  const type = response.headers.get("content-type") || "";
  const body = type.includes("json") ? await response.json() : await response.text();
  if (!response.ok) {
    const error = new Error(body.detail || `${response.status} ${response.statusText}`);
    error.problem = body;
    throw error;
  }
  return body;
}

const post = (path, body) =>
  api(path, { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) });

// ---------- views ----------

function show(view) {
  for (const tab of document.querySelectorAll("[role=tab]")) {
    const on = tab.id === `tab-${view}`;
    tab.setAttribute("aria-selected", String(on));
    $(tab.getAttribute("aria-controls")).hidden = !on;
  }
  if (view === "compare") compare?.render();
  if (view === "jobs") jobs?.refresh();
  if (view === "league") league?.refresh();
}

// ---------- the spec: form, JSON, URL ----------

function jointCount(spec) {
  return spec.initial_state?.q?.length ?? 2;
}

/** JSON with every object's keys sorted: two specs (or arms) are the same when these are equal. */
function canonical(value) {
  if (Array.isArray(value)) return `[${value.map(canonical).join(",")}]`;
  if (value && typeof value === "object") {
    return `{${Object.keys(value).sort().map((k) => `${JSON.stringify(k)}:${canonical(value[k])}`).join(",")}}`;
  }
  return JSON.stringify(value);
}

/** The library model whose arm the spec's nominal (else actual) arm is, if any. */
function libraryArmOf(spec) {
  const arms = [spec.robot?.nominal, spec.robot?.actual].filter(Boolean).map(canonical);
  for (const arm of arms) {
    const model = state.models.find((m) => canonical(m.arm) === arm);
    if (model) return model.name;
  }
  return null;
}

/** The library picker names the spec's arm, or says the arm is the spec's own. */
function syncLibraryPicker(spec) {
  const picker = $("library-model");
  const name = libraryArmOf(spec);
  picker.querySelector("option[value='']")?.remove();
  if (name) {
    picker.value = name;
  } else {
    picker.prepend(new Option("(this spec's own arm)", "", true, true));
    picker.value = "";
  }
}

/** What a run is called in Compare and the run list: the spec's name when it has one,
 *  else its controller on its arm and where the spec came from. */
function runLabel(spec) {
  if (spec.name) return spec.name;
  const arm = libraryArmOf(spec) ?? (spec.robot?.actual?.model === "two_link_planar" ? "a planar elbow" : "its own arm");
  const loaded = state.loadedPreset;
  const source = loaded && canonical(loaded.spec) === canonical(spec) ? loaded.name : loaded ? `edited from ${loaded.name}` : "custom";
  return `${spec.controller?.type ?? "run"} on ${arm} (${source})`;
}

function setSpec(spec, { keepUrl = false } = {}) {
  state.spec = spec;
  syncLibraryPicker(spec);
  const onChange = (pointer, value) => {
    // A field of a form drawn for an earlier spec (its change event can arrive after
    // another preset was loaded) does not write into this one.
    if (state.spec !== spec) return;
    setAt(state.spec, pointer, value);
    if (pointer.startsWith("/robot/")) syncLibraryPicker(state.spec);
    syncJson();
  };
  onChange.remove = (list, index) => {
    getAt(state.spec, list).splice(index, 1);
    setSpec(state.spec);
  };
  renderForm($("spec-form"), spec, onChange);
  $("run-name").value = spec.name ?? "";
  $("controller-type").value = spec.controller?.type ?? "ctc_fuzzy";
  $("trajectory-type").value = spec.trajectory?.type ?? "paper";
  syncJson(keepUrl);
  sweep?.refresh();
  tune?.refresh();
}

/** The views in files of their own (web/tune.js, league.js, compare.js, sweep.js, jobs.js), wired at start. */
let tune = null;
let league = null;
let compare = null;
let sweep = null;
let jobs = null;

/** Shows a stored run's result (and its spec) in the Run view. */
function openResult(result, label) {
  setSpec(structuredClone(result.resolved.spec));
  state.runs.push({ label: `${state.runs.length + 1}: ${label}`, spec: structuredClone(state.spec), result });
  showResult(result);
  $("run-status").textContent = `${label}: ${result.message}`;
  show("run");
}

function syncJson(keepUrl = false) {
  $("spec-json").value = JSON.stringify(state.spec, null, 2);
  if (!keepUrl) {
    const encoded = btoa(unescape(encodeURIComponent(JSON.stringify(state.spec))));
    history.replaceState(null, "", `#spec=${encoded}`);
  }
}

function specFromUrl() {
  const m = location.hash.match(/^#spec=(.+)$/);
  if (!m) return null;
  try {
    return JSON.parse(decodeURIComponent(escape(atob(m[1]))));
  } catch {
    return null;
  }
}

/** One controller of each type sized for `n` joints, as the API gives them
 * (`GET /v1/controllers?joints=n`), asked for once per joint count. */
const templatesByJoints = new Map();
async function controllerTemplate(type, n) {
  if (!templatesByJoints.has(n)) {
    const asked = api(`/v1/controllers?joints=${n}`).then((r) => r.controllers);
    asked.catch(() => templatesByJoints.delete(n));
    templatesByJoints.set(n, asked);
  }
  const all = await templatesByJoints.get(n);
  return structuredClone(all.find((c) => c.type === type) ?? all.find((c) => c.type === "ctc_fuzzy"));
}

function trajectoryTemplate(type, spec) {
  const q0 = spec.initial_state.q;
  switch (type) {
    case "sinusoids":
      return { type, joints: q0.map((q, i) => ({ offset: q, components: [{ amplitude: 0.3, omega: 1 + 0.25 * i, phase: 0 }] })) };
    case "quintic":
      return { type, start: [...q0], goal: q0.map((q) => q + 0.5), duration: 2, t0: 0 };
    case "constant":
      return { type, position: [...q0] };
    case "spline":
      return { type, times: [0, 2, 4], points: [[...q0], q0.map((q) => q + 0.5), [...q0]] };
    case "fourier":
      return { type, period: 10, joints: q0.map((q, i) => ({ offset: q, a: [0.3, 0.1 * (i + 1)], b: [0, 0.1] })) };
    default:
      return { type: "paper" };
  }
}

function disturbanceTemplate(type, n) {
  const v = (x) => new Array(n).fill(x);
  switch (type) {
    case "viscous":
      return { type, coefficient: v(0.5) };
    case "coulomb":
      return { type, level: v(0.5), sharpness: 100 };
    case "stribeck":
      return { type, coulomb: v(0.5), stiction: v(0.8), stribeck_velocity: v(0.1), sharpness: 100 };
    case "sinusoid":
      return { type, amplitude: v(1), omega: v(1) };
    case "step":
      return { type, magnitude: v(1), at: 5 };
    case "torque_noise":
      return { type, std: v(0.1), sample_period: 0.01, seed: 1 };
    case "measurement_noise":
      return { type, q_std: v(1e-4), qdot_std: v(1e-3), sample_period: 0.001, seed: 1 };
    default:
      return { type: "paper" };
  }
}

/** A step of a parameter of the actual arm at half the run: m2 of the elbow, or the last link's mass. */
function variationTemplate(spec) {
  const at = spec.simulation.t_end / 2;
  const arm = spec.robot.actual;
  if (arm.model === "two_link_planar") return { type: "step", parameter: "m2", at, value: arm.m2 * 1.5 };
  const last = arm.links.length - 1;
  return { type: "step", parameter: { link_mass: last }, at, value: Math.max(arm.links[last].mass, 0.1) * 1.5 };
}

// ---------- running ----------

async function runSpec() {
  const form = $("spec-form");
  clearErrors(form);
  $("run-status").textContent = "Running…";
  $("run-button").disabled = true;
  try {
    const result = await post("/v1/simulations", withDashboardRecording(state.spec));
    const label = `${state.runs.length + 1}: ${runLabel(state.spec)}`;
    state.runs.push({ label, spec: structuredClone(state.spec), result });
    showResult(result);
    $("run-status").textContent = result.message;
    showWarnings(result.warnings ?? []);
  } catch (e) {
    const errors = e.problem?.errors ?? [];
    const unplaced = showErrors(form, errors);
    const listed = unplaced.map((p) => `${p.pointer || "(document)"}: ${p.detail}`).join("; ");
    $("run-status").textContent = `Refused: ${e.message}${listed ? ` (${listed})` : ""}`;
  } finally {
    $("run-button").disabled = false;
  }
}

/** The arm's points at q and q_d, asked for beside the spec's own series (the
 * arm view draws them), and the torque spectrum (segments of up to 1,024
 * steps, fixed-step integrators); a spec that leaves `record.series` to the
 * server's default keeps it. */
const ARM_SERIES = ["frames", "frames_desired", "ee_error"];
function withDashboardRecording(spec) {
  const record = { ...spec.record };
  if (Array.isArray(record.series)) record.series = [...new Set([...record.series, ...ARM_SERIES])];
  const { t_end, dt, integrator } = spec.simulation ?? {};
  const samples = Math.ceil(t_end / dt - 1e-9) + 1;
  if (record.spectrum_segment == null && integrator !== "dormand_prince45" && samples >= 16) {
    record.spectrum_segment = Math.min(1024, 2 ** Math.floor(Math.log2(samples)));
  }
  return { ...spec, record };
}

/** The applied torque's power spectral density per joint (computed by the API), in decibels. */
function showSpectrum(box, result, spec) {
  state.spectrumChart = null;
  const sp = result.spectrum;
  if (!sp) return;
  const decibels = (values) => values.map((v) => (v > 0 ? 10 * Math.log10(v) : null));
  const lines = sp.tau.map((values, j) => ({ label: `tau${j + 1}`, values: decibels(values) }));
  const unit = unitOf("series", "tau", spec);
  state.spectrumChart = timeChart(box, `torque spectrum (Welch, ${sp.segments} segments of ${sp.segment} steps)`, sp.frequency, lines, {
    syncKey: "spectrum", xLabel: "f (Hz)", yLabel: `PSD of tau (dB re 1 (${unit})^2/Hz)`,
  });
}

/** Joint kinds of a spec's actual arm ("revolute" or "prismatic"), or null when the page cannot tell (URDF). */
function jointKinds(spec) {
  const arm = spec?.robot?.actual;
  if (arm?.model === "two_link_planar") return ["revolute", "revolute"];
  if (arm?.model === "serial") return arm.links.map((l) => l.joint ?? "revolute");
  return null;
}

/**
 * The unit of series or metric `key` (`kind` "series" or "metrics") at
 * `joints` (indices; all of the arm's when null), from the OpenAPI document's
 * `x-unit` and `x-unit-prismatic`: "rad", "m", or "rad or m" for a mix or an
 * arm whose joint kinds the page cannot tell; "" for mixed or no units.
 */
function unitOf(kind, key, spec, joints = null) {
  const entry = state.units[kind]?.[key];
  if (!entry) return "";
  const kinds = jointKinds(spec);
  const at = joints ?? (kinds ? kinds.map((_, j) => j) : [0]);
  const units = new Set(at.map((j) => (kinds ? (kinds[j] === "prismatic" ? entry.prismatic : entry.revolute) : null)));
  if (units.has(null)) return entry.revolute === entry.prismatic ? entry.revolute : `${entry.revolute} or ${entry.prismatic}`;
  return [...units].join(" or ");
}

/** "name (unit)", or the name alone for a quantity of mixed or no units. */
function withUnit(name, unit) {
  return unit ? `${name} (${unit})` : name;
}

/** The units of every series and metric, read once from the OpenAPI document
 * (which the form also reads its fields' choices and help from). */
async function loadUnits() {
  const doc = await api("/openapi.json");
  useDocument(doc);
  const read = (schema) =>
    Object.fromEntries(Object.entries(doc.components.schemas[schema].properties)
      .filter(([, p]) => "x-unit" in p)
      .map(([key, p]) => [key, { revolute: p["x-unit"], prismatic: p["x-unit-prismatic"] }]));
  state.units = { series: read("Series"), metrics: read("Metrics"), cartesian: read("CartesianMetrics") };
  for (const [id, union] of Object.entries(TAG_PICKERS)) fillTagPicker($(id), doc, union);
}

/** The pickers above the form, each choosing a tagged union's variant. */
const TAG_PICKERS = { "controller-type": "ControllerSpec", "trajectory-type": "TrajectorySpec", "disturbance-type": "DisturbanceSpec" };

/** Words for a variant's tag in the pickers (a tag not listed shows as itself). */
const TAG_WORDS = {
  pd: "PD", pid: "PID", ctc: "CTC", ctc_fuzzy: "CTC + fuzzy", ctc_smc: "CTC + sliding mode",
  ctc_ndob: "CTC + disturbance observer", adrc: "ADRC (linear, per joint)", tde: "Time-delay estimation",
  slotine_li: "Slotine–Li adaptive", rbf_nn: "RBF neural network",
  paper: "the paper's", sinusoids: "sinusoids", quintic: "quintic", constant: "constant", spline: "spline through waypoints",
  fourier: "Fourier series (excitation)",
  viscous: "viscous friction", coulomb: "Coulomb friction", stribeck: "Stribeck friction", sinusoid: "sinusoidal torque",
  step: "torque step", torque_noise: "torque noise", measurement_noise: "measurement noise",
};

/** Fills `select` with every variant of the document's tagged union `union`, in the document's order. */
function fillTagPicker(select, doc, union) {
  const resolve = (b) => (b.$ref ? doc.components.schemas[b.$ref.split("/").pop()] : b);
  const tags = doc.components.schemas[union].oneOf.map((b) => resolve(b).properties.type.enum[0]);
  const current = select.value;
  select.replaceChildren(...tags.map((tag) => new Option(TAG_WORDS[tag] ?? tag, tag, false, tag === current)));
}

/** A collapsible group of charts in the Run view (its open state kept across runs). */
const closedGroups = new Set();
function chartGroup(box, key, title) {
  const details = document.createElement("details");
  details.className = "chart-group";
  details.dataset.group = key;
  details.open = !closedGroups.has(key);
  details.addEventListener("toggle", () => (details.open ? closedGroups.delete(key) : closedGroups.add(key)));
  const summary = document.createElement("summary");
  summary.textContent = title;
  const grid = document.createElement("div");
  grid.className = "charts";
  details.append(summary, grid);
  box.append(details);
  return grid;
}

/** Draws every chart of one result, grouped with the most read first (tracking, torques), and its metrics table. */
function showResult(result) {
  const started = performance.now();
  state.result = result;
  const spec = result.resolved?.spec ?? state.spec;
  const box = $("charts");
  box.replaceChildren();
  state.charts = [];
  const groups = {
    tracking: chartGroup(box, "tracking", "Tracking: errors and positions"),
    torques: chartGroup(box, "torques", "Torques and their spectrum"),
    estimates: chartGroup(box, "estimates", "Uncertainty, adaptation and estimates"),
  };
  const s = result.series;
  const t = s.t;
  const n = (s.q ?? s.e ?? s.tau ?? [[]]).length;
  const log = $("log-scale").checked;
  const add = (group, title, lines, yLabel = "") => {
    if (lines.every((l) => l.values)) state.charts.push(timeChart(groups[group], title, t, lines, { yLabel, log }));
  };
  const label = (name, key, joints = null) => withUnit(name, unitOf("series", key, spec, joints));
  if (s.e) add("tracking", "tracking error e", s.e.map((values, j) => ({ label: `e${j + 1}`, values })), label("e", "e"));
  add("tracking", "end-effector tracking error |p(q) - p(q_d)|", [{ label: "|e_p|", values: s.ee_error }], label("|e_p|", "ee_error"));
  for (let j = 0; j < n; j++) {
    add("tracking", `q and qd, joint ${j + 1}`, [
      { label: `q${j + 1}`, values: s.q?.[j] },
      { label: `qd${j + 1}`, values: s.qd?.[j], dash: [6, 4] },
    ], label("q", "q", [j]));
  }
  // A torque limit is drawn as two flat lines at +-limit.
  const limit = spec?.simulation?.torque_limit;
  for (let j = 0; j < n; j++) {
    const bounds = limit ? [
      { label: "limit", values: t.map(() => limit[j]), colour: "#b3261e", dash: [2, 2] },
      { label: "-limit", values: t.map(() => -limit[j]), colour: "#b3261e", dash: [2, 2] },
    ] : [];
    add("torques", `torques, joint ${j + 1}`, [
      { label: `tau${j + 1}`, values: s.tau?.[j] },
      { label: `tau0_${j + 1}`, values: s.tau0?.[j], dash: [6, 4] },
      { label: `tau_c${j + 1}`, values: s.tau_c?.[j], dash: [2, 3] },
      ...bounds,
    ], label("tau", "tau", [j]));
  }
  showSpectrum(groups.torques, result, spec);
  for (let j = 0; j < n; j++) {
    add("estimates", `rho and rho_hat, joint ${j + 1}`, [
      { label: `rho${j + 1}`, values: s.rho?.[j] },
      { label: `rho_hat${j + 1}`, values: s.rho_hat?.[j], dash: [6, 4] },
    ], label("rho", "rho", [j]));
  }
  add("estimates", "Lyapunov V(t)", [{ label: "V", values: s.lyapunov }], "V = x^T P x");
  add("estimates", "norm of W_hat", [{ label: "||W_hat||", values: s.w_hat_norm }], "||W_hat||");
  // ADRC's observer states against the true state they estimate.
  for (let j = 0; j < (s.q_hat?.length ?? 0); j++) {
    add("estimates", `observer z1 and q, joint ${j + 1}`, [
      { label: `q${j + 1}`, values: s.q?.[j] },
      { label: `z1_${j + 1}`, values: s.q_hat[j], dash: [6, 4] },
    ], label("q", "q_hat", [j]));
    add("estimates", `observer z2 and qdot, joint ${j + 1}`, [
      { label: `qdot${j + 1}`, values: s.qdot?.[j] },
      { label: `z2_${j + 1}`, values: s.qdot_hat?.[j], dash: [6, 4] },
    ], label("qdot", "qdot_hat", [j]));
  }
  if (s.theta_hat) add("estimates", "parameter estimates a_hat", s.theta_hat.map((values, k) => ({ label: `a${k + 1}`, values })), "a_hat (each in its own unit)");
  for (const grid of Object.values(groups)) grid.parentElement.hidden = grid.childElementCount === 0;
  state.arm.show(result, spec);
  $("metrics").replaceChildren(metricsTable(result.metrics, spec));
  if (result.cartesian) $("metrics").append(cartesianTable(result.cartesian));
  $("download-csv").disabled = false;
  // Time to charts on screen (the next frame), read by web/bench/charts.mjs.
  requestAnimationFrame(() => (state.timing = { samples: t.length, charts: state.charts.length, ms: performance.now() - started }));
}

function metricsTable(metrics, spec) {
  const table = document.createElement("table");
  table.id = "metrics-table";
  const names = Object.keys(metrics);
  const n = Math.max(...names.map((k) => (Array.isArray(metrics[k]) ? metrics[k].length : 1)));
  const head = table.createTHead().insertRow();
  head.append(th("metric"), th("unit"), ...Array.from({ length: n }, (_, j) => th(`joint ${j + 1}`)));
  const body = table.createTBody();
  for (const name of names) {
    const row = body.insertRow();
    row.dataset.metric = name;
    row.append(th(name));
    const unit = row.insertCell();
    unit.className = "unit";
    unit.textContent = unitOf("metrics", name, spec);
    const values = Array.isArray(metrics[name]) ? metrics[name] : [metrics[name]];
    for (const v of values) row.insertCell().textContent = fmt(v);
  }
  return table;
}

/** The end effector's Cartesian tracking-error metrics (every step, computed by the API). */
function cartesianTable(metrics) {
  const table = document.createElement("table");
  table.id = "cartesian-table";
  table.createCaption().textContent = "End effector: Cartesian tracking error |p(q) - p(q_d)|";
  const head = table.createTHead().insertRow();
  head.append(th("metric"), th("unit"), th("value"));
  const body = table.createTBody();
  for (const [name, value] of Object.entries(metrics)) {
    const row = body.insertRow();
    row.dataset.metric = name;
    row.append(th(name));
    const unit = row.insertCell();
    unit.className = "unit";
    unit.textContent = state.units.cartesian?.[name]?.revolute ?? "";
    row.insertCell().textContent = fmt(value);
  }
  return table;
}

function th(text) {
  const cell = document.createElement("th");
  cell.scope = "col";
  cell.textContent = text;
  return cell;
}

function resultCsv(result) {
  const s = result.series;
  const columns = [["t", s.t]];
  for (const [name, value] of Object.entries(s)) {
    if (name === "t" || !value) continue;
    if (Array.isArray(value[0])) value.forEach((v, j) => columns.push([`${name}_${j + 1}`, v]));
    else columns.push([name, value]);
  }
  const lines = [columns.map((c) => c[0]).join(",")];
  for (let k = 0; k < s.t.length; k++) lines.push(columns.map((c) => c[1][k]).join(","));
  return lines.join("\n") + "\n";
}

/** The result's warnings (legal but suspect settings), each at its field. */
function showWarnings(warnings) {
  const list = $("run-warnings");
  list.replaceChildren(
    ...warnings.map((w) => {
      const item = document.createElement("li");
      item.dataset.pointer = w.pointer;
      item.textContent = `${w.pointer}: ${w.message}`;
      return item;
    }),
  );
  list.hidden = warnings.length === 0;
}

// ---------- start ----------

async function start() {
  $("token").value = localStorage.getItem("torquelab-token") || "";
  $("token").addEventListener("change", () => {
    localStorage.setItem("torquelab-token", $("token").value);
    // A page that could not start (a missing or wrong token) starts again with the new one.
    if (document.body.dataset.ready !== "true") location.reload();
  });
  for (const tab of document.querySelectorAll("[role=tab]")) tab.addEventListener("click", () => show(tab.id.slice(4)));
  // The arm and the Run view's charts share one time: the slider moves the
  // charts' cursor, a chart's cursor moves the arm.
  state.arm = new ArmView($("arm"), { onSample: (i) => moveCursors(state.charts, state.result.series.t[i]) });
  state.compareArm = new ArmView($("compare-arm"), {
    prefix: "compare-arm",
    onSample: (i) => moveCursors(state.compareCharts, state.compareArm.times[i]),
  });
  cursorListeners.add((u) => {
    const i = u.cursor.idx;
    if (i == null) return;
    if (state.charts.includes(u)) state.arm.setTime(u.data[0][i]);
    if (state.compareCharts.includes(u)) state.compareArm.setTime(u.data[0][i]);
  });
  await loadUnits();
  $("log-scale").addEventListener("change", () => state.result && showResult(state.result));
  state.presets = await api("/v1/presets");
  state.models = await api("/v1/models");
  $("preset").replaceChildren(...state.presets.map((p) => new Option(p.name, p.name, false, p.name === "paper-case-3-reproduced")));
  $("library-model").replaceChildren(...state.models.map((m) => new Option(`${m.name} (${m.home.length} joints)`, m.name)));
  const loadPreset = async () => {
    const name = $("preset").value;
    const spec = (await api(`/v1/presets/${name}`)).spec;
    state.loadedPreset = { name, spec: structuredClone(spec) };
    setSpec(spec);
  };
  $("load-preset").addEventListener("click", loadPreset);
  $("preset").addEventListener("change", loadPreset);
  $("use-model").addEventListener("click", async () => {
    const m = state.models.find((x) => x.name === $("library-model").value);
    if (!m) return;
    const controller = await controllerTemplate(state.spec.controller.type, m.home.length);
    const spec = state.spec;
    spec.robot.nominal = structuredClone(m.arm);
    spec.robot.actual = structuredClone(m.arm);
    spec.robot.variations = [];
    spec.initial_state = { q: [...m.home], qdot: m.home.map(() => 0) };
    spec.controller = controller;
    spec.trajectory = trajectoryTemplate("sinusoids", spec);
    spec.disturbances = [];
    setSpec(spec);
  });
  $("controller-type").addEventListener("change", async () => {
    state.spec.controller = await controllerTemplate($("controller-type").value, jointCount(state.spec));
    // Time-delay estimation delays by one control period: give it one if the run has none.
    const simulation = (state.spec.simulation ??= {});
    if (state.spec.controller.type === "tde" && !simulation.control_period) simulation.control_period = simulation.dt ?? 0.001;
    setSpec(state.spec);
  });
  $("trajectory-type").addEventListener("change", () => {
    state.spec.trajectory = trajectoryTemplate($("trajectory-type").value, state.spec);
    setSpec(state.spec);
  });
  $("add-disturbance").addEventListener("click", () => {
    state.spec.disturbances.push(disturbanceTemplate($("disturbance-type").value, jointCount(state.spec)));
    openSection("disturbances");
    setSpec(state.spec);
  });
  $("clear-disturbances").addEventListener("click", () => {
    state.spec.disturbances = [];
    setSpec(state.spec);
  });
  $("add-payload").addEventListener("click", () => {
    state.spec.robot.payload = { mass: 1, inertia: 0, attach_at: 0, detach_at: null };
    openSection("robot");
    setSpec(state.spec);
  });
  $("add-variation").addEventListener("click", () => {
    state.spec.robot.variations.push(variationTemplate(state.spec));
    openSection("robot");
    setSpec(state.spec);
  });
  $("clear-changes").addEventListener("click", () => {
    state.spec.robot.payload = null;
    state.spec.robot.variations = [];
    setSpec(state.spec);
  });
  $("run-button").addEventListener("click", runSpec);
  // The spec's own name (`name`): the run's label here and in Compare, and the result's.
  $("run-name").addEventListener("change", () => {
    const name = $("run-name").value.trim();
    if (name) state.spec.name = name;
    else delete state.spec.name;
    setSpec(state.spec);
  });
  $("apply-json").addEventListener("click", () => {
    try {
      setSpec(JSON.parse($("spec-json").value));
      $("run-status").textContent = "";
    } catch (e) {
      $("run-status").textContent = `Not JSON: ${e.message}`;
    }
  });
  $("download-spec").addEventListener("click", () =>
    download("spec.json", URL.createObjectURL(new Blob([JSON.stringify(state.spec, null, 2)], { type: "application/json" }))),
  );
  $("upload-spec").addEventListener("change", async (e) => {
    const file = e.target.files[0];
    if (!file) return;
    try {
      setSpec(JSON.parse(await file.text()));
    } catch (err) {
      $("run-status").textContent = `${file.name} is not JSON: ${err.message}`;
    }
  });
  $("download-csv").addEventListener("click", () =>
    download("result.csv", URL.createObjectURL(new Blob([resultCsv(state.result)], { type: "text/csv" }))),
  );
  tune = initTune({ api, post, state, setSpec, show, numericPointers, openResult });
  league = initLeague({ api, openResult });
  compare = initCompare({ state, th, withUnit, unitOf });
  sweep = initSweep({ api, post, state, setSpec, show, showResult, numericPointers, th });
  jobs = initJobs({ api, show, th, views: { tune, league, sweep } });
  const fromUrl = specFromUrl();
  if (fromUrl) setSpec(fromUrl, { keepUrl: true });
  else await loadPreset();
  sweep.addParameter();
  document.body.dataset.ready = "true";
}

start().catch((e) => {
  const hint = e.problem?.status === 401 ? " Enter the server's API token above." : "";
  $("run-status").textContent = `Could not reach the API: ${e.message}.${hint}`;
});

