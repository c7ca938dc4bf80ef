// The Compare view: the chosen runs of this page overlaid on one time grid (tracking error and
// torque per joint, their arms drawn together) with a table of every metric and its difference
// from the first run.

import { timeChart, fmt, colour } from "/charts.js";

const $ = (id) => document.getElementById(id);

/** Wires the view; `app` gives the page's state and its helpers. */
export function initCompare(app) {
  const { state, th, withUnit, unitOf } = app;

  function render() {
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

  /** Lists this page's runs (the last two ticked) and draws the chosen ones. */
  return { render };
}
