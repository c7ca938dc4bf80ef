// The torquelab dashboard: Run, Compare, Sweep, Tune and Jobs views over the REST API.

import { renderForm, clearErrors, showErrors, setAt, getAt, numericPointers, openSection, useDocument } from "/form.js";
import { timeChart, heatmap, histogram, fmt, download, colour, cursorListeners, moveCursors } from "/charts.js";
import { ArmView } from "/arm.js";
import { metricValue, studyAxes, brushed, studyPanel } from "/study.js";
import { initTune } from "/tune.js";
import { initLeague } from "/league.js";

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
  if (view === "compare") renderCompareList();
  if (view === "jobs") refreshJobs();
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
  fillPointerPickers();
  tune?.refresh();
}

/** The Tune view (web/tune.js), wired at start. */
let tune = null;
/** The League view (web/league.js), wired at start. */
let league = null;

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

function controllerTemplate(type, n) {
  const v = (x) => new Array(n).fill(x);
  switch (type) {
    case "pd":
      return { type, kp: v(100), kv: v(20), gravity_compensation: true };
    case "pid":
      return { type, kp: v(100), ki: v(10), kv: v(20), integral_limit: 1, gravity_compensation: true };
    case "ctc":
      return { type, kp: v(8), kv: v(5.5) };
    case "ctc_smc":
      return { type, kp: v(8), kv: v(5.5), lambda: v(5), gain: v(20), boundary_layer: v(0.05) };
    case "ctc_ndob":
      return { type, kp: v(8), kv: v(5.5), observer_gain: v(20) };
    case "adrc":
      return { type, observer_bandwidth: v(40), controller_bandwidth: v(8) };
    case "tde":
      return { type, kp: v(25), kv: v(10), m_bar: v(0.1) };
    case "slotine_li":
      return { type, lambda: v(5), kd: v(30), gamma: [0.05] };
    case "rbf_nn":
      return { type, lambda: v(5), kv: v(50), centres: 64, width: 0.5, rate: 1000, kappa: 0.01 };
    default:
      return {
        type: "ctc_fuzzy",
        kp: v(8),
        kv: v(5.5),
        gamma: v(9),
        normalisation: "per_input",
        gamma_convention: "rate",
        acceleration_source: "desired",
        riccati_q: { diagonal: new Array(2 * n).fill(15) },
      };
  }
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

// ---------- compare ----------

function renderCompareList() {
  const box = $("compare-runs");
  box.querySelectorAll("label").forEach((l) => l.remove());
  state.runs.forEach((run, i) => {
    const lab = document.createElement("label");
    const box2 = document.createElement("input");
    box2.type = "checkbox";
    box2.value = i;
    box2.checked = i >= state.runs.length - 2;
    box2.addEventListener("change", drawCompare);
    lab.append(box2, ` ${run.label} — ${run.result.message}`);
    box.append(lab);
  });
  drawCompare();
}

function drawCompare() {
  const chosen = [...$("compare-runs").querySelectorAll("input:checked")].map((b) => state.runs[Number(b.value)]);
  const charts = $("compare-charts");
  charts.replaceChildren();
  state.compareCharts = [];
  $("compare-metrics").replaceChildren();
  if (chosen.length < 2) return state.compareArm.overlay([]);
  const t = chosen[0].result.series.t;
  const sameGrid = chosen.every((r) => r.result.series.t.length === t.length);
  const n = chosen[0].result.series.e?.length ?? 0;
  for (const [name, title] of [["e", "tracking error"], ["tau", "torque"]]) {
    for (let j = 0; j < n && sameGrid; j++) {
      const lines = chosen.map((r, k) => ({ label: `${r.label}`, values: r.result.series[name]?.[j], colour: colour(k) }));
      if (lines.every((l) => l.values)) state.compareCharts.push(timeChart(charts, `${title}, joint ${j + 1}`, t, lines, { syncKey: "compare", yLabel: withUnit(name, unitOf("series", name, chosen[0].spec, [j])) }));
    }
  }
  if (!sameGrid) charts.textContent = "The chosen runs are recorded on different time grids; only metrics are compared.";
  state.compareArm.overlay(chosen.map((r, k) => ({ result: r.result, spec: r.result.resolved?.spec ?? r.spec, colour: colour(k), label: r.label })));
  $("compare-metrics").replaceChildren(compareTable(chosen));
}

function compareTable(runs) {
  const table = document.createElement("table");
  table.id = "compare-table";
  const head = table.createTHead().insertRow();
  head.append(th("metric"), th("joint"), ...runs.map((r) => th(r.label)), ...runs.slice(1).map((r) => th(`${r.label} − first`)));
  const body = table.createTBody();
  for (const name of Object.keys(runs[0].result.metrics)) {
    const first = [].concat(runs[0].result.metrics[name]);
    first.forEach((_, j) => {
      const row = body.insertRow();
      row.append(th(name));
      row.insertCell().textContent = j + 1;
      const values = runs.map((r) => [].concat(r.result.metrics[name])[j]);
      for (const v of values) row.insertCell().textContent = fmt(v);
      for (const v of values.slice(1)) row.insertCell().textContent = v == null || values[0] == null ? "–" : fmt(v - values[0]);
    });
  }
  return table;
}

// ---------- sweeps ----------

function fillPointerPickers() {
  const pointers = numericPointers(state.spec);
  for (const select of document.querySelectorAll(".param-pointer")) {
    const current = select.value;
    select.replaceChildren(...pointers.map((p) => new Option(p, p, false, p === current)));
  }
}

function addParameter(pointer = "/controller/kp/0") {
  const div = document.createElement("div");
  div.className = "param";
  const k = document.querySelectorAll(".param").length + 1;
  div.innerHTML = `
    <div class="row">
      <label>Field ${k} <select class="param-pointer"></select></label>
      <label>Values <select class="param-mode">
        <option value="linspace">linspace</option><option value="logspace">logspace</option><option value="list">list</option>
        <option value="uniform">uniform (MC)</option><option value="normal">normal (MC)</option><option value="log_uniform">log-uniform (MC)</option>
      </select></label>
      <label>a <input class="param-a" type="number" step="any" value="4"></label>
      <label>b <input class="param-b" type="number" step="any" value="12"></label>
      <label>count <input class="param-num" type="number" min="1" value="3"></label>
      <label>list <input class="param-list" placeholder="1, 2, 3"></label>
      <button type="button" class="param-remove">Remove</button>
    </div>`;
  $("sweep-parameters").append(div);
  fillPointerPickers();
  div.querySelector(".param-pointer").value = pointer;
  div.querySelector(".param-remove").addEventListener("click", () => div.remove());
  return div;
}

function parameterRequests() {
  return [...document.querySelectorAll(".param")].map((div) => {
    const get = (c) => div.querySelector(c).value;
    const [a, b, num] = [Number(get(".param-a")), Number(get(".param-b")), Number(get(".param-num"))];
    const mode = get(".param-mode");
    const pointer = get(".param-pointer");
    const values =
      mode === "list"
        ? { type: "list", values: get(".param-list").split(",").map(Number) }
        : mode === "logspace"
          ? { type: "logspace", start: a, stop: b, num }
          : { type: "linspace", start: a, stop: b, num };
    const distribution =
      mode === "normal" ? { type: "normal", mean: a, std: b } : { type: mode === "log_uniform" ? "log_uniform" : "uniform", low: a, high: b };
    return { pointer, values, distribution };
  });
}

async function submitSweep() {
  const kind = $("sweep-kind").value;
  const params = parameterRequests();
  const request =
    kind === "monte_carlo"
      ? {
          kind,
          base: state.spec,
          samples: Number($("mc-samples").value),
          seed: Number($("mc-seed").value),
          parameters: params.map(({ pointer, distribution }) => ({ pointer, distribution })),
        }
      : { kind: "sweep", base: state.spec, combine: kind === "zip" ? "zip" : "grid", parameters: params.map(({ pointer, values }) => ({ pointer, values })) };
  const name = $("job-name").value.trim();
  if (name) request.name = name;
  $("sweep-status").textContent = "Submitting…";
  setProgress(0, 1);
  try {
    const job = await post("/v1/jobs", request);
    state.job = { id: job.id, request };
    $("sweep-status").textContent = `Job ${job.id}: ${job.progress.state}`;
    follow(job.id);
  } catch (e) {
    const listed = (e.problem?.errors ?? []).map((p) => `${p.pointer}: ${p.detail}`).join("; ");
    $("sweep-status").textContent = `Refused: ${e.message}${listed ? ` (${listed})` : ""}`;
  }
}

function setProgress(done, total) {
  const pct = total ? Math.round((100 * done) / total) : 0;
  $("sweep-progress").value = pct;
  $("sweep-percent").textContent = `${pct}% (${done} of ${total})`;
}

/** Follows a job's progress by its event stream (or by polling when a token is needed). */
function follow(id) {
  const finish = async (state_) => {
    if (state.job?.id !== id) return;
    $("sweep-status").textContent = `Job ${id}: ${state_}`;
    await loadJob(id);
  };
  if (!$("token").value) {
    const events = new EventSource(`/v1/jobs/${id}/events`);
    const onProgress = (e) => {
      const p = JSON.parse(e.data);
      setProgress(p.done, p.total);
      refreshRowsSoon(id);
    };
    events.addEventListener("progress", onProgress);
    for (const end of ["completed", "failed", "cancelled"]) {
      events.addEventListener(end, (e) => {
        onProgress(e);
        events.close();
        finish(end);
      });
    }
    events.onerror = () => events.close();
    return;
  }
  const poll = async () => {
    const job = await api(`/v1/jobs/${id}?limit=0`).catch(() => null);
    if (!job) return;
    setProgress(job.progress.done, job.progress.total);
    refreshRowsSoon(id);
    if (["completed", "failed", "cancelled"].includes(job.progress.state)) finish(job.progress.state);
    else setTimeout(poll, 300);
  };
  poll();
}

/**
 * While a job runs, its table and plot are refreshed at most once a second,
 * so that a large sweep streaming in never keeps the page busy.
 */
let refreshTimer = null;
function refreshRowsSoon(id) {
  if (refreshTimer) return;
  refreshTimer = setTimeout(async () => {
    refreshTimer = null;
    if (state.job?.id === id) await loadJob(id).catch(() => {});
  }, 1000);
}

async function loadJob(id) {
  // The job with every run row, a page of 10,000 at a time.
  const job = await api(`/v1/jobs/${id}?limit=10000`);
  while (job.runs.length < job.progress.total) {
    const page = await api(`/v1/jobs/${id}?offset=${job.runs.length}&limit=10000`);
    if (page.runs.length === 0) break;
    job.runs.push(...page.runs);
  }
  // An answer for a job the page has left meanwhile (a refresh of the last study landing after
  // the next one was submitted) must not replace the job it shows now.
  if (state.job?.id !== id) return;
  if (state.studyJob !== id) [state.brushes, state.sort, state.studyJob, state.tableRows] = [{}, null, id, TABLE_PAGE];
  state.job = { ...(state.job?.id === id ? state.job : {}), id, view: job };
  setProgress(job.progress.done, job.progress.total);
  const joints = Math.max(0, ...job.runs.map((r) => [].concat(Object.values(r.metrics ?? {})[0] ?? []).length));
  const jointSelect = $("sweep-joint");
  const joint = jointSelect.value;
  jointSelect.replaceChildren(new Option("largest over joints", ""), ...Array.from({ length: joints }, (_, j) => new Option(`joint ${j + 1}`, String(j))));
  jointSelect.value = joint !== "" && Number(joint) < joints ? joint : "";
  const metricNames = Object.keys(job.runs.find((r) => r.metrics)?.metrics ?? {});
  const select = $("sweep-metric");
  const current = select.value || "rms_error_tail";
  select.replaceChildren(...metricNames.map((m) => new Option(m, m, false, m === current)));
  drawSweep();
}

/** The joint the Sweep view plots (from 0), or null for the largest over joints. */
function chosenJoint() {
  const v = $("sweep-joint").value;
  return v === "" ? null : Number(v);
}

/** A run's value of a metric at the chosen joint. */
function metricOf(run, name) {
  return metricValue(run, name, chosenJoint());
}

function jointWords() {
  const j = chosenJoint();
  return j === null ? "largest over joints" : `joint ${j + 1}`;
}

/** Rows of the Sweep table drawn at a time. */
const TABLE_PAGE = 500;

function drawSweep(sortKey = null, descending = false) {
  const job = state.job?.view;
  if (!job) return;
  if (sortKey !== null) state.sort = { key: sortKey, descending };
  const metric = $("sweep-metric").value;
  const axes = studyAxes(job, metric, chosenJoint());
  const kept = brushed(axes, state.brushes);
  const runs = kept.map((i) => job.runs[i]);
  const pointers = job.runs[0]?.parameters.map((p) => p.pointer) ?? [];
  const sort = state.sort;
  if (sort) {
    const key = (r) => (sort.key.startsWith("/") ? r.parameters.find((p) => p.pointer === sort.key)?.value : sort.key === "#" ? r.index : metricOf(r, sort.key));
    runs.sort((a, b) => (sort.descending ? key(b) - key(a) : key(a) - key(b)));
  }
  const metricNames = [...$("sweep-metric").options].map((o) => o.value);
  const table = document.createElement("table");
  table.id = "sweep-results";
  const head = table.createTHead().insertRow();
  for (const key of ["#", ...pointers, "state", ...metricNames, "message"]) {
    const cell = th("");
    const button = document.createElement("button");
    button.type = "button";
    button.textContent = key;
    button.title = "Sort (click again to reverse)";
    if (key === "state" || key === "message") button.disabled = true;
    else button.addEventListener("click", () => drawSweep(key, sort?.key === key ? !sort.descending : false));
    cell.append(button);
    head.append(cell);
  }
  const body = table.createTBody();
  // At most `state.tableRows` rows in the page (a 20,000-run table would take
  // seconds to lay out); sorting and brushing still cover every run.
  for (const run of runs.slice(0, state.tableRows)) {
    const row = body.insertRow();
    row.className = "clickable";
    row.tabIndex = 0;
    row.dataset.index = run.index;
    row.insertCell().textContent = run.index;
    for (const p of pointers) row.insertCell().textContent = fmt(run.parameters.find((x) => x.pointer === p)?.value);
    const stateCell = row.insertCell();
    stateCell.textContent = run.state;
    if (run.message) stateCell.title = run.message;
    for (const m of metricNames) row.insertCell().textContent = fmt(metricOf(run, m));
    const message = row.insertCell();
    message.textContent = run.message ?? "";
    message.className = "message";
    const open = () => openRun(job.id, run.index);
    row.addEventListener("click", open);
    row.addEventListener("keydown", (e) => e.key === "Enter" && open());
  }
  $("sweep-table").replaceChildren(table);
  if (runs.length > state.tableRows) {
    const more = document.createElement("button");
    more.type = "button";
    more.id = "sweep-more";
    more.textContent = `Show ${Math.min(TABLE_PAGE, runs.length - state.tableRows)} more of ${runs.length - state.tableRows} not shown`;
    more.addEventListener("click", () => {
      state.tableRows += TABLE_PAGE;
      drawSweep();
    });
    $("sweep-table").append(more);
  }
  const canvas = $("sweep-plot");
  const grid = job.kind === "sweep" && pointers.length === 2 && state.job.request?.combine !== "zip";
  if (grid) {
    const xs = [...new Set(job.runs.map((r) => r.parameters[0].value))];
    const ys = [...new Set(job.runs.map((r) => r.parameters[1].value))];
    const at = (i, j) => job.runs.find((r) => r.parameters[0].value === xs[i] && r.parameters[1].value === ys[j]);
    const value = (i, j) => metricOf(at(i, j) ?? {}, metric);
    const onOpen = (i, j) => {
      const run = at(i, j);
      if (run) openRun(job.id, run.index);
    };
    heatmap(canvas, { xs, ys, value, xLabel: pointers[0], yLabel: pointers[1], title: `${metric} (${jointWords()})`, onOpen });
    state.plot = { kind: "heatmap", metric, xs, ys, cells: xs.map((_, i) => ys.map((_, j) => value(i, j))) };
  } else {
    const values = runs.map((r) => metricOf(r, metric));
    canvas.onclick = null;
    state.plot = { kind: "histogram", metric, ...histogram(canvas, { values, title: `${metric} (${jointWords()}) over ${runs.length} runs` }) };
  }
  drawStudy(job, axes, kept);
}

/** The Sweep view's analytics panel (web/study.js), built at start. */
let sweepStudy = null;

/** The Sweep view's analytics over the job's runs. */
function drawStudy(job, axes, kept) {
  $("study").hidden = job.runs.length < 2;
  if (job.runs.length < 2) return;
  const metric = axes.find((a) => a.kind === "metric");
  const ms = sweepStudy.draw({
    axes,
    kept,
    brushes: state.brushes,
    yNote: ` (${jointWords()})`,
    onBrushes: (next) => {
      state.brushes = next;
      drawSweep();
    },
    onOpen: (i) => openRun(job.id, job.runs[i].index),
    describe: (i) => `run ${job.runs[i].index}: ${metric.key} ${fmt(metric.values[i])}`,
  });
  state.studyTiming = { runs: job.runs.length, ms };
}

async function openRun(id, index) {
  const result = await api(`/v1/jobs/${id}/runs/${index}`);
  const request = state.job?.request;
  if (request?.base) {
    const spec = structuredClone(request.base);
    for (const p of state.job.view.runs.find((r) => r.index === index)?.parameters ?? []) setAt(spec, p.pointer, p.value);
    setSpec(spec);
  }
  state.runs.push({ label: `${state.runs.length + 1}: job run ${index}`, spec: structuredClone(state.spec), result });
  showResult(result);
  $("run-status").textContent = `Job ${id}, run ${index}: ${result.message}`;
  show("run");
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

// ---------- jobs ----------

/** The view that reads a job of each kind (sweeps, Monte Carlo studies and batches: Sweep). */
const JOB_VIEWS = { tune: "Tune", league: "League" };

/** Opens a job from the Jobs view in the view for its kind. */
async function openJob(job) {
  if (job.kind === "tune") {
    tune.open(job.id);
    show("tune");
  } else if (job.kind === "league") {
    league.want(job.id);
    show("league");
  } else {
    state.job = { id: job.id };
    show("sweep");
    await loadJob(job.id);
  }
}

async function refreshJobs() {
  const list = await api("/v1/jobs").catch((e) => ({ items: [], error: e.message }));
  const table = document.createElement("table");
  table.id = "jobs-list";
  const head = table.createTHead().insertRow();
  head.append(th("id"), th("name"), th("labels"), th("kind"), th("state"), th("progress"), th("CPU-s used / estimated"), th("created"), th(""));
  const body = table.createTBody();
  for (const job of list.items) {
    const row = body.insertRow();
    row.insertCell().textContent = job.id;
    row.insertCell().textContent = job.name ?? "";
    row.insertCell().textContent = Object.entries(job.labels ?? {}).map(([k, v]) => `${k}=${v}`).join(", ");
    row.insertCell().textContent = job.kind;
    row.insertCell().textContent = job.progress.state;
    row.insertCell().textContent = `${job.progress.done} / ${job.progress.total}`;
    const estimate = job.estimated_cpu_s == null ? "–" : job.estimated_cpu_s.toPrecision(3);
    row.insertCell().textContent = `${job.used_cpu_s.toPrecision(3)} / ${estimate}`;
    row.insertCell().textContent = new Date(job.created_at * 1000).toLocaleString();
    const open = document.createElement("button");
    open.type = "button";
    open.textContent = `Open in ${JOB_VIEWS[job.kind] ?? "Sweep"}`;
    open.addEventListener("click", () => openJob(job));
    row.insertCell().append(open);
  }
  $("jobs-table").replaceChildren(table);
  if (list.error) $("jobs-table").append(` (${list.error})`);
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
  $("use-model").addEventListener("click", () => {
    const m = state.models.find((x) => x.name === $("library-model").value);
    if (!m) return;
    const spec = state.spec;
    spec.robot.nominal = structuredClone(m.arm);
    spec.robot.actual = structuredClone(m.arm);
    spec.robot.variations = [];
    spec.initial_state = { q: [...m.home], qdot: m.home.map(() => 0) };
    spec.controller = controllerTemplate(spec.controller.type, m.home.length);
    spec.trajectory = trajectoryTemplate("sinusoids", spec);
    spec.disturbances = [];
    setSpec(spec);
  });
  $("controller-type").addEventListener("change", () => {
    state.spec.controller = controllerTemplate($("controller-type").value, jointCount(state.spec));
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
  $("add-parameter").addEventListener("click", () => addParameter());
  $("submit-sweep").addEventListener("click", submitSweep);
  $("sweep-metric").addEventListener("change", () => drawSweep());
  $("sweep-joint").addEventListener("change", () => drawSweep());
  sweepStudy = studyPanel($("study"), "study", { noun: "run", hint: "Every run of the job." });
  $("refresh-jobs").addEventListener("click", refreshJobs);
  tune = initTune({ api, post, state, setSpec, show, numericPointers, openResult });
  league = initLeague({ api, openResult });
  const fromUrl = specFromUrl();
  if (fromUrl) setSpec(fromUrl, { keepUrl: true });
  else await loadPreset();
  addParameter();
  document.body.dataset.ready = "true";
}

start().catch((e) => {
  const hint = e.problem?.status === 401 ? " Enter the server's API token above." : "";
  $("run-status").textContent = `Could not reach the API: ${e.message}.${hint}`;
});

