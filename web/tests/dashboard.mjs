// End-to-end test of the dashboard in headless Chromium (Debian's package),
// driven by playwright-core, against a real torquelab server.
//
//   node web/tests/dashboard.mjs http://127.0.0.1:PORT SCREENSHOT_DIR
//
// Run by tests/integration/dashboard.rs, which starts the server. Exits
// non-zero with a message on the first failed check.

import { openPage } from "./browser.mjs";
import assert from "node:assert/strict";
import { mkdirSync, readFileSync } from "node:fs";

const [base, shots = "target/dashboard-screenshots"] = process.argv.slice(2);
mkdirSync(shots, { recursive: true });

const { browser, page } = await openPage();
const pageErrors = [];
let currentStep = "";
page.on("pageerror", (e) => pageErrors.push(`${currentStep}: ${e.message} ${e.stack?.split("\n").slice(1, 6).join(" <- ") ?? ""}`));
// Nothing the page logs as an error (a failed load, a warning turned error, a library's complaint).
const consoleErrors = [];
page.on("console", (m) => m.type() === "error" && consoleErrors.push(`${currentStep}: ${m.text()}`));
// Every request the page makes stays on this server (no CDN, no fonts, no telemetry).
const elsewhere = [];
page.on("request", (r) => !r.url().startsWith(base) && !/^(data|blob):/.test(r.url()) && elsewhere.push(r.url()));

const fmt = (x) => (x === null || x === undefined ? "–" : Number.isFinite(x) ? Number(x).toPrecision(6) : String(x));
const step = (name) => {
  currentStep = name;
  console.log(`dashboard: ${name}`);
};

// The test's own calls of the API (never the page's state).
const preset = async (name) => (await (await fetch(`${base}/v1/presets/${name}`)).json()).spec;
const simulate = async (spec) => {
  const response = await fetch(base + "/v1/simulations", {
    method: "POST", headers: { "content-type": "application/json" }, body: JSON.stringify(spec),
  });
  assert.equal(response.status, 200, `the API runs the spec: ${await response.clone().text()}`);
  return response.json();
};
const withFrames = (spec) => ({ ...spec, record: { ...spec.record, series: [...spec.record.series, "frames", "frames_desired", "ee_error"] } });
// The page asks for the torque spectrum in segments of the largest power of two up to 1,024 samples.
const withSpectrum = (spec, segment) => ({ ...spec, record: { ...spec.record, spectrum_segment: segment } });
// Point k of an API frames series at sample i, [x, y, z].
const pointsAt = (frames, i) => Array.from({ length: frames.length / 3 }, (_, k) => [0, 1, 2].map((c) => frames[3 * k + c][i]));
const armDrawn = () => page.evaluate(() => {
  const d = document.querySelector("#arm-view").dataset;
  return { sample: Number(d.sample), time: Number(d.time), points: JSON.parse(d.points ?? "null") };
});
// The time every Run chart's legend shows at its cursor (uPlot writes it, to 3 decimals).
// (The torque spectrum is drawn against frequency: it has no time cursor.)
const legendTimes = () => page.$$eval("#charts .chart", (charts) => charts
  .filter((c) => !c.querySelector("h3 span").textContent.startsWith("torque spectrum"))
  .map((c) => c.querySelector(".u-legend tr.u-series:first-child td.u-value").textContent));
async function assertArmAt(reference, i, what) {
  const drawn = await armDrawn();
  assert.equal(drawn.sample, i, `${what}: the sample drawn`);
  assert.equal(drawn.time, reference.series.t[i], `${what}: its time`);
  assert.deepEqual(drawn.points, pointsAt(reference.series.frames, i), `${what}: the joints drawn are the API's frames`);
}
async function slideTo(i) {
  await page.fill("#arm-time", String(i));
  await page.dispatchEvent("#arm-time", "input");
}
/** Distinct colours on the arm's canvas (a blank or failed WebGL canvas has one). */
const canvasColours = () => page.evaluate(() => {
  const source = document.querySelector("#arm-canvas");
  const copy = Object.assign(document.createElement("canvas"), { width: source.width, height: source.height });
  const ctx = copy.getContext("2d");
  ctx.drawImage(source, 0, 0);
  const px = ctx.getImageData(0, 0, copy.width, copy.height).data;
  const seen = new Set();
  for (let k = 0; k < px.length; k += 4 * 7) seen.add((px[k] << 16) | (px[k + 1] << 8) | px[k + 2]);
  return seen.size;
});

try {
  step("load the page");
  await page.goto(base + "/");
  await page.waitForSelector("body[data-ready=true]");

  step("pick paper-case-3 and run it");
  await page.selectOption("#preset", "paper-case-3");
  await page.waitForFunction(() => window.torquelab.spec?.controller?.normalisation === "global");
  await page.click("#run-button");
  await page.waitForFunction(() => window.torquelab.charts.length > 0 && window.torquelab.result);
  await page.screenshot({ path: `${shots}/run-paper-case-3.png`, fullPage: true });

  step("the charts hold the API's numbers for the preset's spec");
  const reference = await simulate(withSpectrum(withFrames(await preset("paper-case-3")), 1024));
  const charts = await page.evaluate(() => window.torquelab.charts.map((u) => ({ title: u.title, data: u.data })));
  const byTitle = Object.fromEntries(charts.map((c) => [c.title, c.data]));
  const s = reference.series;
  const expect = {
    "q and qd, joint 1": [s.t, s.q[0], s.qd[0]],
    "q and qd, joint 2": [s.t, s.q[1], s.qd[1]],
    "tracking error e": [s.t, s.e[0], s.e[1]],
    "torques, joint 1": [s.t, s.tau[0], s.tau0[0], s.tau_c[0]],
    "torques, joint 2": [s.t, s.tau[1], s.tau0[1], s.tau_c[1]],
    "rho and rho_hat, joint 1": [s.t, s.rho[0], s.rho_hat[0]],
    "rho and rho_hat, joint 2": [s.t, s.rho[1], s.rho_hat[1]],
    "Lyapunov V(t)": [s.t, s.lyapunov],
    "norm of W_hat": [s.t, s.w_hat_norm],
  };
  for (const [title, series] of Object.entries(expect)) {
    assert.ok(byTitle[title], `chart "${title}" missing; charts are ${Object.keys(byTitle)}`);
    assert.equal(byTitle[title].length, series.length, `${title}: number of series`);
    series.forEach((values, k) => {
      assert.equal(byTitle[title][k].length, values.length, `${title}: series ${k} length`);
      assert.deepEqual(byTitle[title][k], values, `${title}: series ${k} values`);
    });
  }
  assert.equal(s.t.length, 2001, "20 s recorded every 10 steps of 1 ms");

  step("the metrics table shows the same numbers");
  const table = await page.$$eval("#metrics-table tbody tr", (rows) =>
    rows.map((r) => [r.dataset.metric, [...r.querySelectorAll("td:not(.unit)")].map((c) => c.textContent)]));
  assert.ok(table.length >= 10, "metrics rows");
  for (const [name, cells] of table) {
    assert.deepEqual(cells, [].concat(reference.metrics[name]).map(fmt), `metric ${name}`);
  }

  step("units come from the document: the metrics table, every chart's axis; a log scale shows |y|");
  const doc = await (await fetch(`${base}/openapi.json`)).json();
  const unitCells = await page.$$eval("#metrics-table tbody tr", (rows) => rows.map((r) => [r.dataset.metric, r.querySelector("td.unit").textContent]));
  for (const [name, unit] of unitCells) assert.equal(unit, doc.components.schemas.Metrics.properties[name]["x-unit"], `unit of ${name}`);
  assert.equal(Object.fromEntries(unitCells).max_abs_torque, "N m");
  // The end effector's Cartesian metrics, as the API computed them.
  const cartesian = await page.$$eval("#cartesian-table tbody tr", (rows) => rows.map((r) => [r.dataset.metric, r.querySelector("td.unit").textContent, r.cells[2].textContent]));
  assert.deepEqual(cartesian.map(([name]) => name), Object.keys(reference.cartesian));
  for (const [name, unit, value] of cartesian) {
    assert.equal(value, fmt(reference.cartesian[name]), `Cartesian ${name}`);
    assert.equal(unit, doc.components.schemas.CartesianMetrics.properties[name]["x-unit"]);
  }
  const axisLabels = await page.evaluate(() => Object.fromEntries(window.torquelab.charts.map((u) => [u.title, u.axes[1].label])));
  const seriesUnit = (key) => doc.components.schemas.Series.properties[key]["x-unit"];
  assert.equal(axisLabels["tracking error e"], `e (${seriesUnit("e")})`);
  assert.equal(axisLabels["torques, joint 2"], `tau (${seriesUnit("tau")})`);
  assert.equal(axisLabels["rho and rho_hat, joint 1"], `rho (${seriesUnit("rho")})`);
  assert.equal(axisLabels["end-effector tracking error |p(q) - p(q_d)|"], `|e_p| (${seriesUnit("ee_error")})`);
  assert.ok(Object.values(axisLabels).every((l) => l), `every chart's y axis is labelled: ${JSON.stringify(axisLabels)}`);
  await page.check("#log-scale");
  const logged = await page.evaluate(() => {
    const u = window.torquelab.charts.find((c) => c.title === "tracking error e");
    return { distr: u.scales.y.distr, label: u.axes[1].label, e1: u.data[1] };
  });
  assert.equal(logged.distr, 3, "a log y scale");
  assert.equal(logged.label, `|e (${seriesUnit("e")})|, log scale`);
  assert.deepEqual(logged.e1, reference.series.e[0].map((v) => (v === 0 ? null : Math.abs(v))), "|e1| drawn, zeros left out");
  await page.uncheck("#log-scale");
  // The torque spectrum is the API's, in decibels against frequency.
  const spectrum = await page.evaluate(() => {
    const u = window.torquelab.spectrumChart;
    return { data: u.data, x: u.axes[0].label, y: u.axes[1].label, title: u.title };
  });
  assert.deepEqual(spectrum.data[0], reference.spectrum.frequency, "the spectrum's frequencies");
  // (Node's and Chromium's Math.log10 may differ in the last bit.)
  reference.spectrum.tau.forEach((p, j) => p.forEach((v, k) => {
    const drawn = spectrum.data[j + 1][k];
    assert.ok(v > 0 ? Math.abs(drawn - 10 * Math.log10(v)) < 1e-12 : drawn === null, `joint ${j + 1}'s PSD in dB at ${reference.spectrum.frequency[k]} Hz: ${drawn}`);
  }));
  assert.equal(spectrum.x, "f (Hz)");
  assert.equal(spectrum.y, `PSD of tau (dB re 1 (${seriesUnit("tau")})^2/Hz)`);
  assert.match(spectrum.title, /Welch, 38 segments of 1024 steps/);
  assert.equal(await page.evaluate(() => window.torquelab.charts.find((c) => c.title === "tracking error e").scales.y.distr), 1);

  step("the form takes every enumeration's choices and each field's help from the document");
  const schemas = doc.components.schemas;
  const firstSentence = (d) => { const t = d.replace(/\s+/g, " ").trim(); const k = t.search(/\.(\s|$)/); return k >= 0 ? t.slice(0, k + 1) : t; };
  const optionsOf = (pointer) => page.$$eval(`select[data-pointer="${pointer}"] option`, (os) => os.map((o) => o.value));
  assert.deepEqual(await optionsOf("/simulation/integrator"), schemas.IntegratorKind.enum);
  assert.deepEqual(await optionsOf("/record/series/0"), schemas.SeriesName.enum, "each recorded series is chosen from the document's names");
  const fuzzy = schemas.ControllerSpec_ctc_fuzzy.properties;
  for (const key of ["normalisation", "gamma_convention", "acceleration_source", "rules"]) {
    const named = fuzzy[key].$ref ? schemas[fuzzy[key].$ref.split("/").pop()] : fuzzy[key];
    assert.deepEqual(await optionsOf(`/controller/${key}`), named.enum, `the controller's ${key}`);
  }
  const helpOf = (pointer) => page.$eval(`[data-pointer="${pointer}"]`, (el) => document.getElementById(el.getAttribute("aria-describedby").split(" ")[0])?.textContent);
  assert.equal(await helpOf("/simulation/dt"), firstSentence(schemas.SimulationSettings.properties.dt.description));
  assert.equal(await helpOf("/simulation/integrator"), firstSentence(schemas.SimulationSettings.properties.integrator.description));
  assert.equal(await page.textContent('[data-pointer="/controller/kp"] .help'), firstSentence(fuzzy.kp.description));
  // The form's sections are grouped by meaning, each with the document's line on it.
  const formGroups = await page.$$eval("#spec-form > section.form-group", (gs) => gs.map((g) => [g.getAttribute("aria-label"), [...g.querySelectorAll(":scope > details")].map((d) => d.dataset.section)]));
  assert.deepEqual(formGroups, [
    ["Control", ["controller"]],
    ["Task", ["trajectory", "initial_state"]],
    ["Arm and what is not known of it", ["robot", "disturbances"]],
    ["Simulation", ["simulation"]],
    ["Output", ["record", "metrics"].concat(Object.keys(await page.evaluate(() => window.torquelab.spec)).filter((k) => ["name", "labels"].includes(k)))],
  ]);
  for (const key of ["robot", "trajectory", "simulation", "record"]) {
    const property = schemas.SimulationSpec.properties[key];
    const described = property.description ?? schemas[(property.$ref ?? property.allOf?.[0]?.$ref ?? "").split("/").pop()]?.description;
    assert.equal(await page.textContent(`#spec-form details[data-section=${key}] > .help`), firstSentence(described), `the ${key} section's help`);
  }
  // Charts come in collapsible groups, tracking first.
  assert.deepEqual(await page.$$eval("#charts > details.chart-group", (ds) => ds.map((d) => d.dataset.group)), ["tracking", "torques", "estimates"]);
  assert.equal(await page.$eval("#charts details[data-group=tracking] .chart h3 span", (e) => e.textContent), "tracking error e");
  // At 1280 px the metrics sit beside the arm, and the charts go two to a row.
  {
    const arm = await page.locator("#arm").boundingBox(), metrics = await page.locator("#metrics").boundingBox();
    assert.ok(metrics.x >= arm.x + arm.width - 1 && metrics.y < arm.y + arm.height, `metrics beside the arm: ${JSON.stringify([arm, metrics])}`);
    const boxes = await page.$$eval("#charts details[data-group=tracking] .chart", (cs) => cs.slice(0, 2).map((c) => c.getBoundingClientRect().toJSON()));
    assert.ok(Math.abs(boxes[0].top - boxes[1].top) < 1 && boxes[1].left > boxes[0].right - 1, `two charts a row: ${JSON.stringify(boxes)}`);
  }

  step("the arm (2-D) follows the slider, the keyboard, play and the charts' cursor, at the API's frames");
  await page.waitForSelector("#arm-view[data-sample='0']");
  assert.equal(await page.getAttribute("#arm-canvas", "aria-label"), "The arm in its plane of motion");
  await assertArmAt(reference, 0, "the first sample");
  assert.equal(reference.series.frames.length, 9, "the elbow: base, elbow and tip");
  await slideTo(800);
  await assertArmAt(reference, 800, "slider at 8 s");
  const shownTimes = await legendTimes();
  assert.ok(shownTimes.length >= 9, `every chart has a legend (${shownTimes.length})`);
  for (const text of shownTimes) assert.equal(Number(text), 8, `a chart's cursor follows the slider to 8 s (legend ${text})`);
  await page.focus("#arm-time");
  await page.keyboard.press("ArrowRight");
  await assertArmAt(reference, 801, "one arrow key later");
  await page.locator("#arm-view").screenshot({ path: `${shots}/arm-2d.png` });
  assert.ok((await canvasColours()) > 3, "the 2-D arm is drawn");
  // A chart's cursor moves the arm: hover the tracking-error chart a third of the way in.
  const over = page.locator("#charts .chart", { hasText: "tracking error e" }).locator(".u-over");
  const box = await over.boundingBox();
  await page.mouse.move(box.x + box.width / 3, box.y + box.height / 2);
  const hovered = await armDrawn();
  const legend = await page.locator("#charts .chart", { hasText: "tracking error e" }).locator(".u-legend tr.u-series:first-child td.u-value").textContent();
  assert.ok(Math.abs(hovered.time - Number(legend)) < 6e-3, `the arm is at the chart's time (${hovered.time} vs ${legend})`);
  assert.ok(hovered.sample > 500 && hovered.sample < 900, `a third of 20 s (${hovered.sample})`);
  await assertArmAt(reference, hovered.sample, "from the chart's cursor");
  await page.mouse.move(0, 0);
  await page.click("#arm-play");
  assert.equal(await page.getAttribute("#arm-play", "aria-pressed"), "true");
  await page.waitForFunction((start) => Number(document.querySelector("#arm-view").dataset.sample) > start + 10, hovered.sample);
  await page.click("#arm-play");
  assert.equal(await page.getAttribute("#arm-play", "aria-pressed"), "false");
  const played = await armDrawn();
  await assertArmAt(reference, played.sample, "paused after playing");

  step("an invalid value shows its error at its field");
  await page.fill('[data-pointer="/simulation/dt"]', "-1");
  await page.dispatchEvent('[data-pointer="/simulation/dt"]', "change");
  await page.click("#run-button");
  const error = page.locator('[data-error-for="/simulation/dt"]');
  await error.filter({ hasText: /./ }).waitFor();
  assert.match(await error.textContent(), /positive/);
  assert.equal(await page.getAttribute('[data-pointer="/simulation/dt"]', "aria-invalid"), "true");
  await page.screenshot({ path: `${shots}/invalid-field.png`, fullPage: true });
  await page.fill('[data-pointer="/simulation/dt"]', "0.001");
  await page.dispatchEvent('[data-pointer="/simulation/dt"]', "change");
  await page.fill('[data-pointer="/simulation/t_end"]', "1");
  await page.dispatchEvent('[data-pointer="/simulation/t_end"]', "change");

  step("a small sweep reaches 100% and fills the table");
  await page.click("#tab-sweep");
  await page.selectOption(".param-pointer", "/controller/kp/0");
  await page.selectOption(".param-mode", "list");
  await page.fill(".param-list", "4, 8, 16");
  await page.click("#submit-sweep");
  await page.waitForFunction(() => document.querySelector("#sweep-progress").value === 100);
  await page.waitForSelector("#sweep-results tbody tr:nth-child(3)");
  const rows = await page.$$eval("#sweep-results tbody tr", (r) => r.map((x) => [...x.cells].map((c) => c.textContent)));
  assert.equal(rows.length, 3);
  assert.deepEqual(rows.map((r) => r[1]), ["4.00000", "8.00000", "16.0000"]);
  assert.ok(rows.every((r) => r[2] === "completed"), JSON.stringify(rows));
  assert.equal(await page.textContent("#sweep-percent"), "100% (3 of 3)");
  await page.screenshot({ path: `${shots}/sweep.png`, fullPage: true });

  step("a sweep whose event stream breaks is followed to its end by polling");
  // The same sweep again, its event stream cut as a restart or a proxy would cut it.
  const firstSweep = await page.evaluate(() => window.torquelab.job.id);
  await page.route("**/v1/jobs/*/events", (route) => route.abort());
  await page.click("#submit-sweep");
  await page.waitForFunction((first) => window.torquelab.job && window.torquelab.job.id !== first, firstSweep);
  const polled = await page.evaluate(() => window.torquelab.job.id);
  await page.waitForFunction((id) => document.querySelector("#sweep-status").textContent === `Job ${id}: completed`, polled);
  const polledJob = await (await fetch(`${base}/v1/jobs/${polled}`)).json();
  assert.equal(polledJob.progress.state, "completed");
  assert.equal(await page.textContent("#sweep-percent"), "100% (3 of 3)");
  await page.unroute("**/v1/jobs/*/events");
  // The browser logs the cut stream's request as failed: expected here, and only here.
  consoleErrors.splice(0, consoleErrors.length, ...consoleErrors.filter((e) => !e.startsWith(`${currentStep}:`)));

  step("sorting by a metric orders the rows");
  await page.click('#sweep-results thead button:text-is("rms_error_tail")');
  const column = await page.$$eval("#sweep-results thead th", (h) => h.map((x) => x.textContent).indexOf("rms_error_tail"));
  const tails = await page.$$eval("#sweep-results tbody tr", (r, c) => r.map((x) => Number(x.cells[c].textContent)), column);
  assert.deepEqual(tails, [...tails].sort((a, b) => a - b), "ascending by rms_error_tail");
  assert.equal(tails.length, 3);

  step("opening a run from the table shows it in the Run view");
  const jobId = await page.evaluate(() => window.torquelab.job.id);
  await page.click('#sweep-results tbody tr[data-index="2"]');
  await page.waitForSelector("#view-run:not([hidden])");
  await page.waitForFunction(() => window.torquelab.result?.series?.t?.length === 101);
  const opened = await page.evaluate(() => ({ kp: window.torquelab.spec.controller.kp[0], e: window.torquelab.charts.find((c) => c.title === "tracking error e").data }));
  const run2 = await (await fetch(`${base}/v1/jobs/${jobId}/runs/2`)).json();
  assert.equal(opened.kp, 16);
  assert.deepEqual(opened.e, [run2.series.t, run2.series.e[0], run2.series.e[1]]);
  await page.screenshot({ path: `${shots}/opened-run.png`, fullPage: true });

  step("compare overlays two runs on one time grid, with a difference table");
  await page.fill('[data-pointer="/controller/kp/0"]', "8");
  await page.dispatchEvent('[data-pointer="/controller/kp/0"]', "change");
  await page.click("#run-button");
  await page.waitForFunction(() => window.torquelab.runs.length === 3);
  // A fourth run on the same grid as the third (kp = 12): Compare ticks the last two.
  await page.fill('[data-pointer="/controller/kp/0"]', "12");
  await page.dispatchEvent('[data-pointer="/controller/kp/0"]', "change");
  await page.click("#run-button");
  await page.waitForFunction(() => window.torquelab.runs.length === 4);
  await page.click("#tab-compare");
  await page.waitForSelector("#compare-table tbody tr");
  assert.ok((await page.$$("#compare-charts .chart")).length >= 2);
  await page.waitForSelector("#compare-arm-view[data-sample='0']");
  const [third, fourth] = await Promise.all([2, 3].map(async (k) =>
    simulate(await page.evaluate((i) => window.torquelab.runs[i].result.resolved.spec, k))));
  await page.fill("#compare-arm-time", "50");
  await page.dispatchEvent("#compare-arm-time", "input");
  const overlaid = await page.evaluate(() => JSON.parse(document.querySelector("#compare-arm-view").dataset.arms));
  assert.equal(overlaid.length, 2, "two arms overlaid");
  assert.deepEqual(overlaid[0], pointsAt(third.series.frames, 50), "the third run's arm at 0.5 s: the API's frames");
  assert.deepEqual(overlaid[1], pointsAt(fourth.series.frames, 50), "the fourth run's arm at 0.5 s: the API's frames");
  assert.notDeepEqual(overlaid[0], overlaid[1], "kp = 8 and kp = 12 move the arm differently");
  const compareTimes = await page.$$eval("#compare-charts .u-legend tr.u-series:first-child td.u-value", (c) => c.map((x) => x.textContent));
  assert.ok(compareTimes.length >= 2 && compareTimes.every((x) => Number(x) === 0.5), `the compare charts' cursors at 0.5 s: ${compareTimes}`);
  // Run 2 was opened from the sweep (stored without the arm's points): the view says so.
  await page.check("#compare-runs input[value='1']");
  assert.match(await page.textContent("#compare-arm-message"), /did not record the series frames/);
  await page.uncheck("#compare-runs input[value='1']");
  await page.waitForSelector("#compare-arm-view[data-sample='0']");
  await page.locator("#compare-arm-view").screenshot({ path: `${shots}/compare-arms.png` });

  step("a two-parameter grid draws a heatmap, a Monte Carlo study a histogram");
  await page.click("#tab-sweep");
  await page.click("#add-parameter");
  const second = page.locator(".param").nth(1);
  await second.locator(".param-pointer").selectOption("/controller/kv/0");
  await second.locator(".param-mode").selectOption("linspace");
  await second.locator(".param-a").fill("5");
  await second.locator(".param-b").fill("6");
  await second.locator(".param-num").fill("2");
  await page.click("#submit-sweep");
  const settled = (n) => window.torquelab.job.view?.runs.length === n && window.torquelab.job.view.runs.every((r) => r.state === "completed");
  await page.waitForFunction(`window.torquelab.plot?.kind === "heatmap" && (${settled})(6)`);
  const heat = await page.evaluate(() => window.torquelab.plot);
  assert.deepEqual(heat.xs, [4, 8, 16]);
  assert.deepEqual(heat.ys, [5, 6]);
  // The cells against the job as the API lists it (not the page's copy).
  const gridJob = await (await fetch(`${base}/v1/jobs/${await page.evaluate(() => window.torquelab.job.id)}?limit=100`)).json();
  assert.equal(gridJob.runs.length, 6);
  for (const r of gridJob.runs) {
    const [kp, kv] = r.parameters.map((p) => p.value);
    assert.equal(heat.cells[heat.xs.indexOf(kp)][heat.ys.indexOf(kv)], Math.max(...r.metrics.rms_error_tail), `cell kp ${kp}, kv ${kv}`);
  }
  await page.screenshot({ path: `${shots}/heatmap.png`, fullPage: true });
  // A click on the cell kp = 8, kv = 6 opens that run.
  {
    const grid = JSON.parse(await page.getAttribute("#sweep-plot", "data-grid"));
    const [i, j] = [heat.xs.indexOf(8), heat.ys.indexOf(6)];
    const target = gridJob.runs.find((r) => r.parameters[0].value === 8 && r.parameters[1].value === 6);
    await page.locator("#sweep-plot").scrollIntoViewIfNeeded();
    const box = await page.locator("#sweep-plot").boundingBox();
    const k = box.width / Number(await page.getAttribute("#sweep-plot", "width"));
    await page.mouse.click(box.x + (grid.left + (i + 0.5) * grid.width) * k, box.y + (grid.top - j * grid.height + 0.5 * grid.height) * k);
    await page.waitForSelector("#view-run:not([hidden])");
    await page.waitForFunction((n) => document.querySelector("#run-status").textContent.includes(`run ${n}:`), target.index);
    await page.click("#tab-sweep");
  }
  await page.click(".param:nth-child(2) .param-remove");
  await page.selectOption("#sweep-kind", "monte_carlo");
  await page.fill("#mc-samples", "7");
  await page.selectOption(".param-mode", "uniform");
  await page.fill(".param-a", "4");
  await page.fill(".param-b", "12");
  await page.fill("#job-name", "kp study");
  await page.click("#submit-sweep");
  await page.waitForFunction(`window.torquelab.plot?.kind === "histogram" && (${settled})(7)`);
  const hist = await page.evaluate(() => window.torquelab.plot);
  assert.equal(hist.counts.reduce((a, b) => a + b, 0), 7, "every sample in the histogram");
  await page.screenshot({ path: `${shots}/histogram.png`, fullPage: true });

  step("the study's parallel coordinates, brushing, scatter, importance and p50/p95 hold the API's numbers");
  const mcId = await page.evaluate(() => window.torquelab.job.id);
  const mc = await (await fetch(`${base}/v1/jobs/${mcId}?limit=100`)).json();
  assert.equal(mc.name, "kp study", "the job's name as the user set it");
  const kpOf = (r) => r.parameters.find((p) => p.pointer === "/controller/kp/0").value;
  const tailOf = (r, joint) => (joint === null ? Math.max(...r.metrics.rms_error_tail) : r.metrics.rms_error_tail[joint]);
  // Written here, apart from web/study.js: ranks with ties averaged, Pearson of the ranks.
  const rankOf = (xs) => xs.map((x) => { const below = xs.filter((y) => y < x).length, same = xs.filter((y) => y === x).length; return below + (same + 1) / 2; });
  const pearson = (a, b) => {
    const ma = a.reduce((s, x) => s + x, 0) / a.length, mb = b.reduce((s, x) => s + x, 0) / b.length;
    const cov = a.reduce((s, x, i) => s + (x - ma) * (b[i] - mb), 0);
    return cov / Math.sqrt(a.reduce((s, x) => s + (x - ma) ** 2, 0) * b.reduce((s, x) => s + (x - mb) ** 2, 0));
  };
  const quantileOf = (values, p) => { const v = [...values].sort((a, b) => a - b), at = (v.length - 1) * p, k = Math.floor(at); return k + 1 < v.length ? v[k] + (at - k) * (v[k + 1] - v[k]) : v[k]; };
  for (const joint of [null, 1]) {
    await page.selectOption("#sweep-joint", joint === null ? "" : String(joint));
    const axes = JSON.parse(await page.getAttribute("#study-parallel", "data-axes"));
    const kps = mc.runs.map(kpOf), tails = mc.runs.map((r) => tailOf(r, joint));
    const byKey = Object.fromEntries(axes.map((a) => [a.key, a]));
    assert.deepEqual([byKey["/controller/kp/0"].lo, byKey["/controller/kp/0"].hi, byKey["/controller/kp/0"].count], [Math.min(...kps), Math.max(...kps), 7], "the kp axis spans the job's kp");
    assert.deepEqual([byKey.rms_error_tail.lo, byKey.rms_error_tail.hi], [Math.min(...tails), Math.max(...tails)], `the metric axis (joint ${joint})`);
    const rho = Number(await page.getAttribute("#study-importance-table tr[data-parameter='/controller/kp/0']", "data-rho"));
    assert.ok(Math.abs(rho - pearson(rankOf(kps), rankOf(tails))) < 1e-12, `importance = Spearman's rho (${rho})`);
    assert.ok(Math.abs(Number(await page.getAttribute("#sweep-plot", "data-p50")) - quantileOf(tails, 0.5)) < 1e-12, "p50 marked");
    assert.ok(Math.abs(Number(await page.getAttribute("#sweep-plot", "data-p95")) - quantileOf(tails, 0.95)) < 1e-12, "p95 marked");
    assert.equal(await page.getAttribute("#study-scatter", "data-count"), "7");
    assert.deepEqual(JSON.parse(await page.getAttribute("#study-scatter", "data-x")), [Math.min(...kps), Math.max(...kps)]);
  }
  // Brushing from the form (keyboard) and by dragging along an axis: the table keeps exactly those rows.
  const rowIndices = () => page.$$eval("#sweep-results tbody tr", (rs) => rs.map((r) => Number(r.dataset.index)).sort((a, b) => a - b));
  const inside = (lo, hi) => mc.runs.filter((r) => kpOf(r) >= lo && kpOf(r) <= hi).map((r) => r.index).sort((a, b) => a - b);
  await page.selectOption("#study-brush-axis", "/controller/kp/0");
  await page.fill("#study-brush-low", "6");
  await page.fill("#study-brush-high", "10");
  await page.click("#study-brush-apply");
  assert.deepEqual(await rowIndices(), inside(6, 10), "the form's brush keeps kp in [6, 10]");
  await page.click("#study-brush-clear");
  assert.equal((await rowIndices()).length, 7);
  const kpAxis = JSON.parse(await page.getAttribute("#study-parallel", "data-axes"))[0];
  await page.locator("#study-parallel").scrollIntoViewIfNeeded();
  const pc = await page.locator("#study-parallel").boundingBox();
  const scale = pc.width / Number(await page.getAttribute("#study-parallel", "width"));
  await page.mouse.move(pc.x + kpAxis.x * scale, pc.y + kpAxis.top * scale);
  await page.mouse.down();
  await page.mouse.move(pc.x + kpAxis.x * scale, pc.y + ((kpAxis.top + kpAxis.bottom) / 2) * scale, { steps: 4 });
  await page.mouse.up();
  const [dragLo, dragHi] = JSON.parse(await page.getAttribute("#study-parallel", "data-brushes"))["/controller/kp/0"];
  // Pointer events carry whole CSS pixels: the ends are within 1% of the axis's span.
  const span = kpAxis.hi - kpAxis.lo;
  assert.ok(Math.abs(dragHi - kpAxis.hi) < 0.01 * span && Math.abs(dragLo - (kpAxis.lo + kpAxis.hi) / 2) < 0.01 * span, `the dragged brush is the upper half (${dragLo}, ${dragHi})`);
  assert.deepEqual(await rowIndices(), inside(dragLo, dragHi), "the dragged brush keeps the upper half of kp");
  assert.match(await page.textContent("#study-brush-status"), new RegExp(`^${inside(dragLo, dragHi).length} of 7 runs`));
  await page.screenshot({ path: `${shots}/study.png`, fullPage: true });
  await page.click("#study-brush-clear");
  // A click on a line between two axes opens that line's run: the line of the
  // run with the largest kp (well apart from the others there), clicked a tenth
  // of the way from the kp axis to the next (the metric of joint 2, still chosen).
  {
    const axesNow = JSON.parse(await page.getAttribute("#study-parallel", "data-axes"));
    const [a0, a1] = axesNow;
    const top = mc.runs.reduce((best, r) => (kpOf(r) > kpOf(best) ? r : best));
    const yOf = (axis, v) => axis.bottom - ((v - axis.lo) / (axis.hi - axis.lo)) * (axis.bottom - axis.top);
    assert.equal(a1.key, "rms_error_tail");
    const [y0, y1] = [yOf(a0, kpOf(top)), yOf(a1, tailOf(top, 1))];
    const midX = a0.x + 0.1 * (a1.x - a0.x), midY = y0 + 0.1 * (y1 - y0);
    await page.locator("#study-parallel").scrollIntoViewIfNeeded();
    const box = await page.locator("#study-parallel").boundingBox();
    const k = box.width / Number(await page.getAttribute("#study-parallel", "width"));
    await page.mouse.click(box.x + midX * k, box.y + midY * k);
    await page.waitForSelector("#view-run:not([hidden])");
    await page.waitForFunction((i) => document.querySelector("#run-status").textContent.includes(`run ${i}:`), top.index);
    await page.click("#tab-sweep");
  }
  // A click on a scatter point opens that run.
  const [px, py, position] = JSON.parse(await page.getAttribute("#study-scatter", "data-pixels"))[3];
  await page.locator("#study-scatter").scrollIntoViewIfNeeded();
  const sc = await page.locator("#study-scatter").boundingBox();
  const sscale = sc.width / Number(await page.getAttribute("#study-scatter", "width"));
  await page.mouse.click(sc.x + px * sscale, sc.y + py * sscale);
  await page.waitForSelector("#view-run:not([hidden])");
  await page.waitForFunction((i) => document.querySelector("#run-status").textContent.includes(`run ${i}:`), mc.runs[position].index);
  await page.click("#tab-sweep");
  // From the keyboard: the charts take focus, the arrow keys step through the
  // runs by the chosen metric (joint 2), smallest first, and Enter opens one.
  {
    const byTail = [...mc.runs.keys()].sort((a, b) => tailOf(mc.runs[a], 1) - tailOf(mc.runs[b], 1) || a - b);
    const opened = new Set();
    for (const [canvas, keys, position] of [["#study-parallel", ["Home", "ArrowDown"], byTail[1]], ["#study-scatter", ["End"], byTail.at(-1)]]) {
      await page.focus(canvas);
      for (const key of keys) await page.keyboard.press(key);
      assert.equal(await page.getAttribute(canvas, "data-focused"), String(position), `${canvas}: ${keys.join(", ")} chooses run ${mc.runs[position].index}`);
      assert.match(await page.textContent("#study-focus"), new RegExp(`^run ${mc.runs[position].index}: rms_error_tail`));
      await page.keyboard.press("Enter");
      await page.waitForSelector("#view-run:not([hidden])");
      await page.waitForFunction((i) => document.querySelector("#run-status").textContent.includes(`run ${i}:`), mc.runs[position].index);
      opened.add(position);
      await page.click("#tab-sweep");
    }
    assert.equal(opened.size, 2);
  }

  step("a tune converges live, lists its candidates, draws its Pareto set and opens its best");
  await page.click("#tab-tune");
  await page.waitForSelector(".tune-param");
  await page.fill("#tune-population", "4");
  await page.fill("#tune-generations", "2");
  await page.fill("#tune-samples", "2");
  await page.fill("#tune-validation", "2");
  await page.click("#submit-tune");
  await page.waitForFunction(() => window.torquelab.tune?.view?.tune?.finished === true, null, { timeout: 120000 });
  const tuned = await page.evaluate(() => window.torquelab.tune.view);
  assert.equal(tuned.kind, "tune");
  assert.equal(tuned.progress.done, tuned.progress.total);
  assert.equal(tuned.tune.generations_done, 2);
  assert.equal(await page.textContent("#tune-percent"), `100% (${tuned.progress.total} of ${tuned.progress.total} runs)`);
  // Against the report as the API gives it now, not the page's copy.
  const tuneReport = (await (await fetch(`${base}/v1/jobs/${tuned.id}?limit=0`)).json()).tune;
  const candidates = await page.$$eval("#tune-table tbody tr", (r) => r.length);
  assert.equal(candidates, tuneReport.candidates.length, "every candidate of both generations in the table");
  assert.equal(candidates, 8);
  const chart = await page.evaluate(() => window.torquelab.tune.chart.data);
  assert.deepEqual(chart[0], tuneReport.history.map((h) => h.generation), "one point per generation");
  assert.deepEqual(chart[2], tuneReport.history.map((h) => h.incumbent), "the chart draws the API's numbers");
  const pareto = await page.evaluate(() => window.torquelab.tune.pareto);
  assert.equal(pareto.front, tuneReport.pareto.length, "the Pareto set is the API's");
  await page.screenshot({ path: `${shots}/tune.png`, fullPage: true });
  // The candidates at a glance, against the report as the API gives it.
  {
    const report = (await (await fetch(`${base}/v1/jobs/${tuned.id}?limit=0`)).json()).tune;
    const cands = report.candidates;
    const tAxes = Object.fromEntries(JSON.parse(await page.getAttribute("#tune-study-parallel", "data-axes")).map((a) => [a.key, a]));
    report.parameters.forEach((p, k) => {
      const v = cands.map((c) => c.values[k]);
      assert.deepEqual([tAxes[p].lo, tAxes[p].hi, tAxes[p].count], [Math.min(...v), Math.max(...v), v.length], `the ${p} axis spans the candidates`);
    });
    const scored = cands.filter((c) => c.score != null);
    const scoreAxis = tAxes["score (rms_error_tail)"];
    assert.deepEqual([scoreAxis.lo, scoreAxis.hi, scoreAxis.count], [Math.min(...scored.map((c) => c.score)), Math.max(...scored.map((c) => c.score)), scored.length]);
    const rho = Number(await page.getAttribute(`#tune-study-importance-table tr[data-parameter='${report.parameters[0]}']`, "data-rho"));
    assert.ok(Math.abs(rho - pearson(rankOf(scored.map((c) => c.values[0])), rankOf(scored.map((c) => c.score)))) < 1e-12, `the candidates' importance is Spearman's rho (${rho})`);
    // A brush on the first tuned field keeps exactly those candidates in the table.
    const first = report.parameters[0];
    const [lo, hi] = [tAxes[first].lo, (tAxes[first].lo + tAxes[first].hi) / 2];
    await page.selectOption("#tune-study-brush-axis", first);
    await page.fill("#tune-study-brush-low", String(lo));
    await page.fill("#tune-study-brush-high", String(hi));
    await page.click("#tune-study-brush-apply");
    const listed = await page.$$eval("#tune-table tbody tr", (rs) => rs.map((r) => Number(r.dataset.candidate)).sort((a, b) => a - b));
    assert.deepEqual(listed, cands.filter((c) => c.values[0] >= lo && c.values[0] <= hi).map((c) => c.candidate).sort((a, b) => a - b), "the brushed table");
    assert.match(await page.textContent("#tune-study-brush-status"), new RegExp(`^${listed.length} of ${cands.length} candidates`));
    await page.click("#tune-study-brush-clear");
    // The keyboard opens the best-scored candidate's run on its first draw.
    const best = [...scored].sort((a, b) => a.score - b.score || a.candidate - b.candidate)[0];
    await page.focus("#tune-study-parallel");
    await page.keyboard.press("Home");
    assert.equal(Number(await page.getAttribute("#tune-study-parallel", "data-focused")), cands.indexOf(best));
    await page.keyboard.press("Enter");
    await page.waitForSelector("#view-run:not([hidden])");
    await page.waitForFunction((c) => document.querySelector("#run-status").textContent.includes(`candidate ${c.candidate} on its first draw (run ${c.first_run})`), best);
    const openedRun = await (await fetch(`${base}/v1/jobs/${tuned.id}/runs/${best.first_run}`)).json();
    assert.deepEqual(await page.evaluate(() => window.torquelab.result.metrics), openedRun.metrics, "the opened run is the API's");
    assert.equal(openedRun.resolved.spec.controller.kp[0], best.values[report.parameters.indexOf("/controller/kp/0")], "at the candidate's kp");
    await page.click("#tab-tune");
    // A click on a point of the Pareto plot opens that candidate (the feasible ones, in the report's order).
    const feasible = cands.filter((c) => c.score != null && c.pareto_value != null);
    const chosenPoint = feasible.length - 1;
    const [ppx, ppy] = JSON.parse(await page.getAttribute("#tune-pareto-plot", "data-pixels"))[chosenPoint];
    await page.locator("#tune-pareto-plot").scrollIntoViewIfNeeded();
    const pbox = await page.locator("#tune-pareto-plot").boundingBox();
    const pk = pbox.width / Number(await page.getAttribute("#tune-pareto-plot", "width"));
    await page.mouse.click(pbox.x + ppx * pk, pbox.y + ppy * pk);
    await page.waitForSelector("#view-run:not([hidden])");
    await page.waitForFunction((c) => document.querySelector("#run-status").textContent.includes(`candidate ${c.candidate} on its first draw`), feasible[chosenPoint]);
    await page.click("#tab-tune");
  }
  if (tuned.tune.incumbent?.feasible) {
    await page.waitForSelector("#tune-open-best:not([disabled])");
    await page.click("#tune-open-best");
    await page.waitForSelector("#view-run:not([hidden])");
    const kp = await page.evaluate(() => window.torquelab.spec.controller.kp[0]);
    assert.equal(kp, tuned.tune.incumbent.values[0], "the Run view holds the best spec");
  }

  step("jobs lists the sweep, and a job's name and labels");
  const named = await (await fetch(base + "/v1/jobs", {
    method: "POST",
    headers: { "content-type": "application/json" },
    body: JSON.stringify({ kind: "batch", name: "named study", labels: { team: "control" }, specs: [{ simulation: { t_end: 0.1 } }] }),
  })).json();
  await page.click("#tab-jobs");
  await page.click("#refresh-jobs");
  await page.waitForSelector(`#jobs-list td:text-is("${jobId}")`);
  await page.waitForSelector(`#jobs-list td:text-is("${named.id}")`);
  const namedRow = await page.$$eval(`#jobs-list tr`, (rows, id) => {
    const row = rows.find((r) => r.cells[0]?.textContent === id);
    return [row.cells[1].textContent, row.cells[2].textContent, row.cells[6].textContent];
  }, named.id);
  assert.deepEqual(namedRow.slice(0, 2), ["named study", "team=control"]);
  // CPU-seconds used against the estimate, as the API states them when the list was drawn.
  const listed = (await (await fetch(base + "/v1/jobs")).json()).items.find((j) => j.id === named.id);
  assert.equal(named.estimated_cpu_s, listed.estimated_cpu_s, "the estimate is kept");
  const [used, estimated] = namedRow[2].split(" / ").map(Number);
  assert.ok(Math.abs(estimated - listed.estimated_cpu_s) <= 0.005 * listed.estimated_cpu_s, namedRow[2]);
  assert.ok(used >= 0 && used <= listed.used_cpu_s * 1.005 + 1e-12, `${namedRow[2]} vs ${listed.used_cpu_s}`);

  // A tune job opens in the Tune view, drawn from the API afresh (the page's copy dropped first).
  await page.evaluate(() => {
    window.torquelab.tune = null;
    document.getElementById("tune-candidates").replaceChildren();
  });
  await page.click(`#jobs-list tr:has(td:text-is("${tuned.id}")) button:text-is("Open in Tune")`);
  await page.waitForSelector("#view-tune:not([hidden])");
  await page.waitForFunction((n) => document.querySelectorAll("#tune-table tbody tr").length === n, tuned.tune.candidates.length);
  assert.deepEqual(
    await page.$$eval("#tune-table tbody tr", (rs) => rs.map((r) => Number(r.dataset.candidate)).sort((a, b) => a - b)),
    tuned.tune.candidates.map((c) => c.candidate).sort((a, b) => a - b),
  );
  assert.equal(await page.evaluate(() => window.torquelab.tune.id), tuned.id);

  step("each comparison controller from the picker runs on the elbow, with its estimates");
  await page.click("#tab-run");
  const saved = await page.evaluate(() => structuredClone(window.torquelab.spec));
  // The picker's controllers come from the API (GET /v1/controllers), sized for the arm.
  const templates = (await (await fetch(`${base}/v1/controllers?joints=2`)).json()).controllers;
  for (const type of ["ctc_ndob", "adrc", "tde", "slotine_li", "rbf_nn"]) {
    await page.selectOption("#controller-type", type);
    await page.waitForFunction((t) => window.torquelab.spec.controller.type === t, type);
    const picked = await page.evaluate(() => window.torquelab.spec.controller);
    assert.deepEqual(picked, templates.find((c) => c.type === type), `${type}: the API's template`);
    await page.fill('[data-pointer="/simulation/t_end"]', "0.5");
    await page.dispatchEvent('[data-pointer="/simulation/t_end"]', "change");
    const count = await page.evaluate(() => window.torquelab.runs.length);
    await page.click("#run-button");
    await page.waitForFunction((n) => window.torquelab.runs.length === n + 1, count);
    assert.match(await page.textContent("#run-status"), /completed/, type);
    const ran = await page.evaluate(() => {
      const r = window.torquelab.result;
      return { type: r.resolved.spec.controller.type, tauC: r.series.tau_c?.[0]?.some((v) => v !== 0), weights: !!r.series.w_hat_norm };
    });
    // Observer and parameter estimates are drawn as they were sent, checked against a run of
    // the same spec made here, not the page's copy of the result.
    const reference = await (await fetch(base + "/v1/simulations", {
      method: "POST", headers: { "content-type": "application/json" },
      body: JSON.stringify(await page.evaluate(() => window.torquelab.runs.at(-1).spec)),
    })).json();
    const drawn = Object.fromEntries(await page.evaluate(() => window.torquelab.charts.map((u) => [u.title, u.data])));
    const s = reference.series;
    if (type === "adrc") {
      assert.deepEqual(drawn["observer z1 and q, joint 2"], [s.t, s.q[1], s.q_hat[1]]);
      assert.deepEqual(drawn["observer z2 and qdot, joint 1"], [s.t, s.qdot[0], s.qdot_hat[0]]);
    } else {
      assert.equal(s.q_hat, undefined, `${type}: q_hat is ADRC's`);
      assert.ok(!drawn["observer z1 and q, joint 1"], `${type}: no observer chart`);
    }
    if (type === "slotine_li") {
      assert.equal(s.theta_hat.length, 5, "the elbow's five base parameters");
      assert.deepEqual(drawn["parameter estimates a_hat"], [s.t, ...s.theta_hat]);
    } else {
      assert.ok(!drawn["parameter estimates a_hat"], `${type}: no parameter chart`);
    }
    assert.equal(ran.type, type);
    assert.ok(ran.tauC, `${type}: its compensating torque tau_c is recorded`);
    assert.equal(ran.weights, type === "slotine_li" || type === "rbf_nn", `${type}: w_hat_norm only for adaptive laws`);
  }
  await page.evaluate((spec) => { window.torquelab.spec = spec; }, saved);

  step("every controller, trajectory and disturbance the document names is in its picker, and its template runs");
  {
    const tagsOf = (union) => schemas[union].oneOf.map((b) => (b.$ref ? schemas[b.$ref.split("/").pop()] : b).properties.type.enum[0]);
    const optionValues = (id) => page.$$eval(`#${id} option`, (os) => os.map((o) => o.value));
    assert.deepEqual(await optionValues("controller-type"), tagsOf("ControllerSpec"));
    assert.deepEqual(await optionValues("trajectory-type"), tagsOf("TrajectorySpec"));
    assert.deepEqual(await optionValues("disturbance-type"), tagsOf("DisturbanceSpec"));
    const before = await page.evaluate(() => structuredClone(window.torquelab.spec));
    const runs = async (what) => {
      const spec = await page.evaluate(() => structuredClone(window.torquelab.spec));
      spec.simulation = { ...spec.simulation, t_end: 0.05 };
      const response = await fetch(base + "/v1/simulations", { method: "POST", headers: { "content-type": "application/json" }, body: JSON.stringify(spec) });
      const body = await response.json();
      assert.equal(response.status, 200, `${what}: ${JSON.stringify(body.errors ?? body.detail)}`);
      assert.equal(body.status, "completed", `${what}: ${body.message}`);
    };
    for (const type of tagsOf("ControllerSpec")) {
      await page.selectOption("#controller-type", type);
      await page.waitForFunction((t) => window.torquelab.spec.controller.type === t, type);
      await runs(`controller ${type}`);
    }
    await page.selectOption("#controller-type", "ctc");
    await page.waitForFunction(() => window.torquelab.spec.controller.type === "ctc");
    for (const type of tagsOf("TrajectorySpec")) {
      await page.selectOption("#trajectory-type", type);
      assert.equal(await page.evaluate(() => window.torquelab.spec.trajectory.type), type);
      await runs(`trajectory ${type}`);
    }
    await page.click("#clear-disturbances");
    for (const type of tagsOf("DisturbanceSpec")) {
      await page.selectOption("#disturbance-type", type);
      await page.click("#add-disturbance");
      assert.equal(await page.evaluate(() => window.torquelab.spec.disturbances.at(-1).type), type);
    }
    await runs("every disturbance at once");
    await page.evaluate((spec) => { window.torquelab.spec = spec; }, before);
  }

  step("a league's tables sort by any column, and a row opens its median held-out run");
  const leagueFile = readFileSync(new URL("../../examples/league/elbow-small.json", import.meta.url), "utf8");
  const submitted = await (await fetch(base + "/v1/jobs", {
    method: "POST", headers: { "content-type": "application/json" }, body: leagueFile,
  })).json();
  for (let k = 0; ; k++) {
    const v = await (await fetch(`${base}/v1/jobs/${submitted.id}?limit=0`)).json();
    if (v.league?.finished) break;
    assert.ok(k < 600, "the league did not finish in time");
    await new Promise((r) => setTimeout(r, 200));
  }
  const saved2 = await page.evaluate(() => structuredClone(window.torquelab.spec));
  await page.click("#tab-league");
  await page.waitForFunction(() => document.querySelectorAll(".league-table tbody tr").length === 6);
  assert.equal(await page.$$eval(".league-table", (t) => t.length), 2, "one table per scenario");
  assert.equal(await page.$$eval("#league-standings tbody tr", (r) => r.length), 3);
  const leagueColumn = (name) => page.$$eval(".league-table", (tables, name) => {
    const t = tables[0];
    const k = [...t.tHead.rows[0].cells].findIndex((c) => c.textContent === name);
    return [...t.tBodies[0].rows].map((r) => r.cells[k].textContent);
  }, name);
  const ranks = await leagueColumn("rank");
  assert.deepEqual(ranks, ["1", "2", "3"], `sorted by rank at first: ${ranks}`);
  // Each controller's rank is the API's, not the page's own ranking.
  {
    const report = (await (await fetch(`${base}/v1/jobs/${submitted.id}?limit=0`)).json()).league;
    const first = report.cells[0].scenario;
    const fromApi = report.cells.filter((c) => c.scenario === first).map((c) => [c.controller, String(c.rank)]).sort((a, b) => a[1].localeCompare(b[1]));
    const shown = await page.$$eval(".league-table", (tables) => {
      const t = tables[0];
      const k = [...t.tHead.rows[0].cells].findIndex((c) => c.textContent === "rank");
      return [...t.tBodies[0].rows].map((r) => [r.dataset.controller, r.cells[k].textContent]);
    });
    assert.deepEqual(shown, fromApi, "the ranks of the first scenario");
    // The score is the median over seeds, to the digits their range supports, with the range and the flag.
    const scores = await page.$$eval(".league-table", (tables) => {
      const t = tables[0];
      const column = (name) => [...t.tHead.rows[0].cells].findIndex((c) => c.textContent === name);
      const [score, range, converged] = ["score", "seeds' range", "converged"].map(column);
      return [...t.tBodies[0].rows].map((r) => [r.dataset.controller, r.cells[score].textContent, r.cells[range].textContent, r.cells[converged].textContent]);
    });
    for (const [controller, score, range, converged] of scores) {
      const j = report.cells.find((c) => c.scenario === first && c.controller === controller).judged;
      const digits = (v) => Number(v).toPrecision(j.significant_digits);
      assert.equal(score, j.score == null ? "-" : digits(j.score), `${controller}'s score`);
      assert.equal(range, j.score_range == null ? "-" : j.score_range.map(digits).join(" – "));
      assert.equal(converged, j.converged ? "yes" : "no *");
    }
    const standings = await page.$$eval("#league-standings tbody tr", (rows) => rows.map((r) => [r.cells[1].textContent, Number(r.cells[3].textContent)]));
    assert.deepEqual(standings, report.standings.map((s) => [s.controller, s.wins]), "the standings are the API's, in its order");
  }
  await page.click(".league-table >> nth=0 >> th:text-is('tail RMS p50')");
  const ascending = (await leagueColumn("tail RMS p50")).map(Number);
  assert.deepEqual(ascending, [...ascending].sort((a, b) => a - b), `ascending: ${ascending}`);
  await page.click(".league-table >> nth=0 >> th:text-is('tail RMS p50')");
  const descending = (await leagueColumn("tail RMS p50")).map(Number);
  assert.deepEqual(descending, [...ascending].reverse(), `descending: ${descending}`);
  await page.screenshot({ path: `${shots}/league.png`, fullPage: true });
  // The spread chart holds each cell's held-out p50 and p95, as the API gives them, for each measure.
  const leagueReport = (await (await fetch(`${base}/v1/jobs/${submitted.id}?limit=0`)).json()).league;
  for (const measure of ["rms_error_tail", "torque_variation"]) {
    await page.selectOption("#league-measure", measure);
    const rows = JSON.parse(await page.getAttribute("#league-spread", "data-rows"));
    const expected = leagueReport.cells.filter((c) => c.judged?.[measure].p50 > 0 && c.judged[measure].p95 > 0);
    assert.equal(rows.length, expected.length, `${measure}: a row per judged cell`);
    for (const c of expected) {
      const row = rows.find((r) => r.scenario === c.scenario && r.controller === c.controller);
      assert.deepEqual([row.p50, row.p95], [c.judged[measure].p50, c.judged[measure].p95], `${measure} of ${c.controller} on ${c.scenario}`);
      assert.ok(row.x50 <= row.x95, "p50 left of p95");
    }
  }
  {
    const rows = JSON.parse(await page.getAttribute("#league-spread", "data-rows"));
    const target = rows.at(-1);
    const cell = leagueReport.cells.find((c) => c.scenario === target.scenario && c.controller === target.controller);
    await page.locator("#league-spread").scrollIntoViewIfNeeded();
    const box = await page.locator("#league-spread").boundingBox();
    const k = box.width / Number(await page.getAttribute("#league-spread", "width"));
    await page.mouse.click(box.x + target.x50 * k, box.y + target.y * k);
    await page.waitForSelector("#view-run:not([hidden])");
    await page.waitForFunction((t) => document.querySelector("#run-status").textContent.startsWith(t), `${cell.controller} on ${cell.scenario}, median held-out run ${cell.judged.median_run}`);
    // From the Jobs view, the league opens in the League view.
    await page.click("#tab-jobs");
    await page.click("#refresh-jobs");
    await page.click(`#jobs-list tr:has(td:text-is("${submitted.id}")) button:text-is("Open in League")`);
    await page.waitForSelector("#view-league:not([hidden])");
    await page.waitForFunction((id) => document.getElementById("league-job").value === id && document.querySelectorAll(".league-table").length === 2, submitted.id);
    await page.selectOption("#league-measure", "rms_error_tail");
  }
  const chosen = await page.$eval(".league-table tbody tr", (r) => r.dataset.controller);
  await page.click(".league-table tbody tr >> nth=0");
  await page.waitForFunction(() => !document.getElementById("view-run").hidden);
  assert.match(await page.textContent("#run-status"), new RegExp(`${chosen.replace(/[+]/g, "\\+")} on .*median held-out run`));
  const openedSpec = await page.evaluate(() => window.torquelab.result.resolved.spec);
  const entrant = JSON.parse(leagueFile).controllers.find((c) => c.name === chosen);
  assert.equal(openedSpec.controller.type, entrant.controller.type, `a run of ${chosen}`);
  assert.match(openedSpec.name, /held out/, "a held-out run");
  await page.evaluate((spec) => { window.torquelab.spec = spec; }, saved2);

  step("a library arm runs with one chart per joint");
  await page.click("#tab-run");
  await page.selectOption("#library-model", "puma560");
  await page.click("#use-model");
  await page.waitForFunction(() => window.torquelab.spec.controller.kp?.length === 6 || window.torquelab.spec.controller.lambda?.length === 6);
  const puma = (await (await fetch(`${base}/v1/controllers?joints=6`)).json()).controllers;
  const usedController = await page.evaluate(() => window.torquelab.spec.controller);
  assert.deepEqual(usedController, puma.find((c) => c.type === usedController.type), "the API's controller sized for six joints");
  await page.fill('[data-pointer="/simulation/t_end"]', "0.5");
  await page.dispatchEvent('[data-pointer="/simulation/t_end"]', "change");
  await page.click("#run-button");
  await page.waitForFunction(() => window.torquelab.result?.series?.q?.length === 6);
  const titles = await page.evaluate(() => window.torquelab.charts.map((c) => c.title));
  for (let j = 1; j <= 6; j++) assert.ok(titles.includes(`q and qd, joint ${j}`), titles.join());
  assert.equal(await page.$$eval("#metrics-table thead th", (h) => h.length), 8, "metric, unit and 6 joints");

  step("the PUMA 560 and the Panda are drawn in 3-D at the API's frames");
  for (const [name, n] of [["puma560-ctc", 6], ["panda-ctc-fuzzy", 7]]) {
    await page.selectOption("#preset", name);
    await page.waitForFunction((k) => window.torquelab.spec?.initial_state?.q?.length === k, n);
    await page.fill('[data-pointer="/simulation/t_end"]', "0.3");
    await page.dispatchEvent('[data-pointer="/simulation/t_end"]', "change");
    const runsBefore3d = await page.evaluate(() => window.torquelab.runs.length);
    await page.click("#run-button");
    // This run's result (not the last one's), drawn at its first sample.
    await page.waitForFunction(([k, before]) => window.torquelab.runs.length === before + 1 && window.torquelab.result?.series?.q?.length === k
      && document.querySelector("#arm-view").dataset.sample === "0", [n, runsBefore3d]);
    const spec3d = await preset(name);
    spec3d.simulation.t_end = 0.3;
    const ref3d = await simulate(withFrames(spec3d));
    assert.equal(ref3d.series.frames.length, 3 * (n + 1), `${name}: the base and ${n} frames`);
    const last = ref3d.series.t.length - 1;
    await slideTo(last);
    await assertArmAt(ref3d, last, `${name} at its last sample`);
    assert.ok((await canvasColours()) > 20, `${name}: the 3-D scene is drawn`);
    await page.click("#arm-reset-view");
    await page.locator("#arm-view").screenshot({ path: `${shots}/arm-3d-${name}.png` });
  }
  // A study of the Panda's spec: a joint picker with its seven joints, and the chosen joint's axis at the API's numbers.
  {
    await page.click("#tab-sweep");
    await page.selectOption("#sweep-kind", "monte_carlo");
    await page.fill("#mc-samples", "3");
    const first = page.locator(".param").first();
    await first.locator(".param-pointer").selectOption("/controller/kp/0");
    await first.locator(".param-mode").selectOption("uniform");
    await first.locator(".param-a").fill("20");
    await first.locator(".param-b").fill("40");
    await page.fill("#job-name", "panda study");
    await page.click("#submit-sweep");
    await page.waitForFunction(() => window.torquelab.job?.view?.name === "panda study" && window.torquelab.job.view.runs.length === 3
      && window.torquelab.job.view.runs.every((r) => r.state === "completed"), null, { timeout: 60000 });
    const pandaJob = await (await fetch(`${base}/v1/jobs/${await page.evaluate(() => window.torquelab.job.id)}?limit=10`)).json();
    assert.equal((await page.$$eval("#sweep-joint option", (os) => os.length)), 8, "the largest over joints and the Panda's seven");
    await page.selectOption("#sweep-joint", "6");
    const axes = Object.fromEntries(JSON.parse(await page.getAttribute("#study-parallel", "data-axes")).map((a) => [a.key, a]));
    const joint7 = pandaJob.runs.map((r) => r.metrics.rms_error_tail[6]);
    assert.deepEqual([axes.rms_error_tail.lo, axes.rms_error_tail.hi], [Math.min(...joint7), Math.max(...joint7)], "joint 7's tail RMS axis");
    await page.screenshot({ path: `${shots}/study-panda.png`, fullPage: true });
    await page.selectOption("#sweep-joint", "");
    await page.click("#tab-run");
  }

  step("the library picker and the run names follow the spec; the icon is served");
  {
    // The expectation comes from the API, matched here: the model whose arm is the preset's
    // nominal arm, compared as JSON with sorted keys.
    const sorted = (v) => Array.isArray(v) ? `[${v.map(sorted).join(",")}]`
      : v && typeof v === "object" ? `{${Object.keys(v).sort().map((k) => `${JSON.stringify(k)}:${sorted(v[k])}`).join(",")}}`
      : JSON.stringify(v);
    const models = await (await fetch(base + "/v1/models")).json();
    const modelOf = async (preset) => {
      const { spec } = await (await fetch(`${base}/v1/presets/${preset}`)).json();
      return models.find((m) => sorted(m.arm) === sorted(spec.robot.nominal))?.name;
    };
    const picked = () => page.$eval("#library-model", (s) => ({ value: s.value, text: s.selectedOptions[0]?.textContent }));
    for (const preset of ["puma560-ctc", "paper-case-3"]) {
      const expected = await modelOf(preset);
      assert.ok(expected, `a library model is the nominal arm of ${preset}`);
      await page.selectOption("#preset", preset);
      await page.waitForFunction((name) => document.querySelector("#library-model").value === name, expected);
      assert.ok((await picked()).text.startsWith(expected), `${preset}: the picker reads ${JSON.stringify(await picked())}`);
    }
    // paper-case-3's actual arm is not the library's elbow: once the nominal one is edited,
    // neither arm is a library arm.
    if (!(await page.isVisible('[data-pointer="/robot/nominal/m1"]'))) await page.click("#spec-form summary:text-is('robot')");
    await page.fill('[data-pointer="/robot/nominal/m1"]', "4.5");
    await page.dispatchEvent('[data-pointer="/robot/nominal/m1"]', "change");
    assert.deepEqual(await picked(), { value: "", text: "(this spec's own arm)" });
    // A run of an unedited preset is named by its controller, arm and preset.
    await page.selectOption("#preset", "puma560-ctc");
    await page.waitForFunction(() => document.querySelector("#library-model").value === "puma560");
    await page.fill('[data-pointer="/simulation/t_end"]', "0.2");
    await page.dispatchEvent('[data-pointer="/simulation/t_end"]', "change");
    await page.click("#run-button");
    await page.waitForFunction(() => document.querySelector("#run-status").textContent === "completed at t = 0.2 s")
      .catch(async (e) => { throw new Error(`${e.message}; the status reads ${await page.textContent("#run-status")}`); });
    await page.click("#tab-compare");
    const labels = await page.$$eval("#compare-runs label", (ls) => ls.map((l) => l.textContent));
    assert.match(labels.at(-1), /: ctc on puma560 \(edited from puma560-ctc\) — completed/, labels.join(" | "));
    await page.click("#tab-run");
    // A name the user sets is the spec's name: the run's label and the result's.
    await page.fill("#run-name", "PUMA, my gains");
    await page.dispatchEvent("#run-name", "change");
    assert.equal(await page.evaluate(() => JSON.parse(document.querySelector("#spec-json").value).name), "PUMA, my gains");
    const namedRuns = await page.evaluate(() => window.torquelab.runs.length);
    await page.click("#run-button");
    await page.waitForFunction((k) => window.torquelab.runs.length === k + 1, namedRuns);
    assert.equal(await page.evaluate(() => window.torquelab.result.resolved.spec.name), "PUMA, my gains", "the API ran the named spec");
    await page.click("#tab-compare");
    const named = await page.$$eval("#compare-runs label", (ls) => ls.at(-1).textContent);
    assert.match(named, /: PUMA, my gains — completed/);
    await page.click("#tab-run");
    await page.fill("#run-name", "");
    await page.dispatchEvent("#run-name", "change");
    assert.equal(await page.evaluate(() => "name" in JSON.parse(document.querySelector("#spec-json").value)), false);
    const icon = await fetch(base + "/favicon.ico");
    assert.equal(icon.status, 200, "/favicon.ico");
    assert.equal(icon.headers.get("content-type"), "image/svg+xml");
    assert.match(await icon.text(), /<svg/);
  }

  step("disturbances, a payload and a parameter step are added from the pickers");
  await page.selectOption("#disturbance-type", "viscous");
  await page.click("#add-disturbance");
  await page.click("#add-payload");
  await page.click("#add-variation");
  const changed = await page.evaluate(() => window.torquelab.spec);
  assert.deepEqual(changed.disturbances.at(-1), { type: "viscous", coefficient: [0.5, 0.5, 0.5, 0.5, 0.5, 0.5] });
  assert.equal(changed.robot.payload.mass, 1);
  assert.deepEqual(changed.robot.variations[0].parameter, { link_mass: 5 });
  await page.fill('[data-pointer="/disturbances/0/coefficient/2"]', "0.25");
  await page.dispatchEvent('[data-pointer="/disturbances/0/coefficient/2"]', "change");
  assert.equal(await page.evaluate(() => window.torquelab.spec.disturbances[0].coefficient[2]), 0.25);
  const before = await page.evaluate(() => window.torquelab.runs.length);
  await page.click("#run-button");
  await page.waitForFunction((n) => window.torquelab.runs.length === n + 1, before);
  assert.match(await page.textContent("#run-status"), /completed/);
  assert.ok(await page.isHidden("#run-warnings"), "no warnings for sound settings");

  step("a suspect setting comes back as a warning at the run");
  const limited = await page.evaluate(() => {
    const spec = structuredClone(window.torquelab.spec);
    spec.simulation.torque_limit = spec.robot.nominal.links.map(() => 0.01);
    window.torquelab.spec = spec;
    return spec;
  });
  const expected = await (await fetch(base + "/v1/simulations", {
    method: "POST",
    headers: { "content-type": "application/json" },
    body: JSON.stringify(limited),
  })).json();
  assert.ok(expected.warnings.length > 0, "the API warns about a torque limit it keeps hitting");
  await page.click("#run-button");
  await page.waitForFunction((n) => window.torquelab.runs.length === n + 2, before);
  await page.waitForSelector("#run-warnings li");
  const shown = await page.$$eval("#run-warnings li", (items) => items.map((i) => i.textContent));
  assert.deepEqual(shown, expected.warnings.map((w) => `${w.pointer}: ${w.message}`));
  // The limit is drawn on every torque chart as +-limit.
  const overlays = await page.evaluate(() => window.torquelab.charts.filter((u) => u.title.startsWith("torques, joint")).map((u) => ({
    labels: u.series.map((x) => x.label), data: u.data,
  })));
  assert.equal(overlays.length, limited.simulation.torque_limit.length);
  overlays.forEach(({ labels, data }, j) => {
    const [up, down] = [labels.indexOf("limit"), labels.indexOf("-limit")];
    assert.ok(up > 0 && down > 0, `joint ${j + 1}: ${labels}`);
    assert.ok(data[up].every((v) => v === limited.simulation.torque_limit[j]) && data[down].every((v) => v === -limited.simulation.torque_limit[j]));
    assert.deepEqual(data[labels.indexOf(`tau${j + 1}`)], expected.series.tau[j], `joint ${j + 1}: the torque drawn is the API's, clipped`);
  });
  await page.evaluate(() => {
    window.torquelab.spec.simulation.torque_limit = null;
  });
  const count = changed.disturbances.length;
  await page.click('[aria-label="Remove disturbances 0"]');
  assert.equal(await page.evaluate(() => window.torquelab.spec.disturbances.length), count - 1, "one removed");
  await page.click("#clear-changes");
  await page.click("#clear-disturbances");
  assert.deepEqual(await page.evaluate(() => [window.torquelab.spec.disturbances, window.torquelab.spec.robot.payload]), [[], null]);

  step("the spec travels in the URL; specs, charts and data download");
  const shared = page.url();
  const specNow = await page.evaluate(() => window.torquelab.spec);
  const other = await browser.newPage();
  await other.goto(shared);
  await other.waitForSelector("body[data-ready=true]");
  assert.deepEqual(await other.evaluate(() => window.torquelab.spec), specNow, "the shared link restores the spec");
  await other.close();
  const downloaded = async (click) => {
    const [d] = await Promise.all([page.waitForEvent("download"), click()]);
    return d;
  };
  const specFile = await downloaded(() => page.click("#download-spec"));
  assert.equal(specFile.suggestedFilename(), "spec.json");
  const csv = await downloaded(() => page.click("#download-csv"));
  const text = await (await import("node:fs/promises")).readFile(await csv.path(), "utf8");
  const lines = text.trim().split("\n");
  const last = await page.evaluate(() => window.torquelab.result.series);
  assert.equal(lines.length, last.t.length + 1, "a CSV row per sample");
  assert.ok(lines[0].startsWith("t,q_1,q_2,q_3,q_4,q_5,q_6"), lines[0]);
  assert.equal(Number(lines[1].split(",")[1]), last.q[0][0]);
  const png = await downloaded(() => page.click(".chart button"));
  assert.match(png.suggestedFilename(), /\.png$/);

  step("the keyboard alone reaches the views and runs a spec");
  await page.focus("#tab-compare");
  await page.keyboard.press("Enter");
  await page.waitForSelector("#view-compare:not([hidden])");
  await page.focus("#tab-run");
  await page.keyboard.press("Enter");
  const runsBefore = await page.evaluate(() => window.torquelab.runs.length);
  await page.focus("#run-button");
  await page.keyboard.press("Enter");
  await page.waitForFunction((n) => window.torquelab.runs.length === n + 1, runsBefore);
  const unlabelled = await page.$$eval("input, select, textarea", (els) =>
    els.filter((e) => e.type !== "hidden" && !e.labels?.length && !e.getAttribute("aria-label")).map((e) => e.id || e.outerHTML));
  assert.deepEqual(unlabelled, [], "every form control has a label");

  step("an uploaded spec replaces the current one");
  const uploaded = { ...specNow, simulation: { ...specNow.simulation, t_end: 0.25 } };
  await page.setInputFiles("#upload-spec", { name: "spec.json", mimeType: "application/json", buffer: Buffer.from(JSON.stringify(uploaded)) });
  await page.waitForFunction(() => window.torquelab.spec.simulation.t_end === 0.25);
  assert.equal(await page.inputValue('[data-pointer="/simulation/t_end"]'), "0.25");

  step("a narrow screen still shows the page");
  await page.setViewportSize({ width: 420, height: 900 });
  await page.click("#tab-run");
  // Laid out for the new width once the Run view is shown again (two frames after the resize).
  await page.waitForFunction(() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(() => r(true)))));
  const overflow = await page.evaluate(() => document.documentElement.scrollWidth);
  const widest = await page.evaluate(() => [...document.querySelectorAll("#view-run *")]
    .filter((e) => e.getBoundingClientRect().right > 421).slice(0, 5).map((e) => `${e.tagName}#${e.id}.${e.className} ${Math.round(e.getBoundingClientRect().right)}`));
  assert.ok(overflow <= 420, `the page is ${overflow} px wide on a 420 px screen: ${widest.join(", ")}`);
  await page.screenshot({ path: `${shots}/narrow.png`, fullPage: true });
  assert.deepEqual(pageErrors, [], `no script errors on the page: ${pageErrors.join(" | ")}`);
  assert.deepEqual(elsewhere, [], "no request leaves the server");
  // The invalid-spec steps are answered 422 on purpose: the browser logs those responses.
  const unexpected = consoleErrors.filter((e) => !/status of 422/.test(e));
  assert.deepEqual(unexpected, [], `no console errors: ${unexpected.join(" | ")}`);
  console.log("dashboard: all checks passed");
} catch (e) {
  await page.screenshot({ path: `${shots}/failure.png`, fullPage: true }).catch(() => {});
  console.error(e);
  process.exitCode = 1;
} finally {
  await browser.close();
}
