// The League view: a league job's tables, one per scenario (the score as the
// median over optimiser seeds with their range, held-out p50 and p95 of each
// measure, divergences, rank, whether every tune converged; figures to the
// digits the seeds' range supports), sortable by any column; a chart of
// every cell's held-out spread of one measure (p50 to p95, log scale); the
// standings. A click on a row or on a cell's mark opens that cell's median
// held-out run in the Run view.

import { colour, fmt } from "/charts.js";

const $ = (id) => document.getElementById(id);

/** The columns of a scenario's table: heading and the cell's value. */
const COLUMNS = [
  ["rank", (c) => c.rank, "integer"],
  ["controller", (c) => c.controller],
  ["score", (c) => c.judged?.score],
  ["seeds' range", (c) => (c.judged?.score_range ? c.judged.score_range.map((v) => figure(v, c)).join(" – ") : null)],
  ["converged", (c) => (c.judged ? (c.judged.converged ? "yes" : "no *") : null)],
  ["tail RMS p50", (c) => c.judged?.rms_error_tail.p50],
  ["tail RMS p95", (c) => c.judged?.rms_error_tail.p95],
  ["tail max p50", (c) => c.judged?.max_abs_error_tail.p50],
  ["tail max p95", (c) => c.judged?.max_abs_error_tail.p95],
  ["torque variation p50", (c) => c.judged?.torque_variation.p50],
  ["torque variation p95", (c) => c.judged?.torque_variation.p95],
  ["energy p50", (c) => c.judged?.control_energy.p50],
  ["energy p95", (c) => c.judged?.control_energy.p95],
  ["diverged", (c) => (c.judged ? `${c.judged.diverged}/${c.judged.samples}` : c.state)],
  ["tuned", (c) => (c.tuned ? Object.entries(c.tuned).map(([k, v]) => `${k} = ${fmt(v)}`).join(", ") : c.judged?.cause ?? "")],
];

/** A cell's figure to the significant digits the spread of its seeds' scores supports. */
function figure(v, c) {
  const digits = c.judged?.significant_digits;
  return digits && Number.isFinite(v) ? Number(v).toPrecision(digits) : fmt(v);
}

/** The measures the spread chart can show: the report's key and its words. */
const SPREADS = [
  ["rms_error_tail", "tail RMS error (rad or m)"],
  ["max_abs_error_tail", "tail max |error| (rad or m)"],
  ["torque_variation", "torque variation (N m or N)"],
  ["control_energy", "control energy"],
];

/**
 * Every cell's held-out spread of `measure` on `canvas`: a row per cell,
 * grouped by scenario, a bar from p50 to p95 on a log axis with p50 as a dot.
 * The canvas carries what it drew for tests (`data-rows`: [{ scenario,
 * controller, p50, p95, x50, x95, y }] in canvas pixels; `data-range`: the
 * axis's [lo, hi]). A click on a row opens it (`onOpen(cell)`).
 */
function spreadChart(canvas, cells, measure, onOpen) {
  const rows = cells.filter((c) => c.judged?.[measure]?.p50 > 0 && c.judged[measure].p95 > 0);
  const height = 40 + 22 * rows.length + 30;
  canvas.height = height;
  const ctx = canvas.getContext("2d");
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  canvas.dataset.rows = "[]";
  canvas.onclick = null;
  ctx.font = "12px system-ui, sans-serif";
  ctx.fillStyle = "#1d2230";
  if (rows.length === 0) return ctx.fillText("No cell has been judged on its held-out draws yet.", 6, 20);
  const [left, right, top] = [260, 30, 30];
  const values = rows.flatMap((c) => [c.judged[measure].p50, c.judged[measure].p95]);
  const lo = Math.floor(Math.log10(Math.min(...values))), hi = Math.max(Math.ceil(Math.log10(Math.max(...values))), lo + 1);
  const x = (v) => left + ((Math.log10(v) - lo) / (hi - lo)) * (canvas.width - left - right);
  const scenarios = [...new Set(rows.map((c) => c.scenario))];
  ctx.strokeStyle = "#d6d9e0";
  // Grid lines at 1, 2 and 5 of each decade, labelled.
  for (let d = lo; d <= hi; d++) {
    for (const m of d < hi ? [1, 2, 5] : [1]) {
      const v = m * 10 ** d;
      ctx.beginPath();
      ctx.moveTo(x(v), top - 6);
      ctx.lineTo(x(v), height - 24);
      ctx.stroke();
      ctx.fillText(String(Number(v.toPrecision(3))), x(v) - 10, height - 8);
    }
  }
  const drawn = rows.map((c, k) => {
    const y = top + 22 * k + 11;
    const { p50, p95 } = c.judged[measure];
    const tint = colour(scenarios.indexOf(c.scenario));
    ctx.fillStyle = "#1d2230";
    ctx.fillText(`${c.scenario}: ${c.controller}`.slice(0, 40), 6, y + 4);
    ctx.strokeStyle = tint;
    ctx.lineWidth = 4;
    ctx.beginPath();
    ctx.moveTo(x(p50), y);
    ctx.lineTo(x(p95), y);
    ctx.stroke();
    ctx.lineWidth = 1;
    ctx.fillStyle = tint;
    ctx.beginPath();
    ctx.arc(x(p50), y, 5, 0, 2 * Math.PI);
    ctx.fill();
    ctx.fillRect(x(p95) - 1, y - 7, 2, 14);
    return { scenario: c.scenario, controller: c.controller, p50, p95, x50: x(p50), x95: x(p95), y };
  });
  ctx.fillStyle = "#1d2230";
  ctx.fillText("dot: p50 of the held-out draws, bar's end: p95", left, 16);
  canvas.dataset.rows = JSON.stringify(drawn);
  canvas.dataset.range = JSON.stringify([10 ** lo, 10 ** hi]);
  canvas.onclick = (e) => {
    const box = canvas.getBoundingClientRect();
    const cy = ((e.clientY - box.top) * canvas.height) / box.height;
    const k = Math.round((cy - top - 11) / 22);
    if (k >= 0 && k < rows.length && Math.abs(cy - drawn[k].y) <= 11) onOpen(rows[k]);
  };
}

/** Wires the view; `app` gives the page's helpers. */
export function initLeague(app) {
  const { api, openResult } = app;
  const sort = { column: 0, descending: false };
  let shown = null;
  let wanted = null;

  async function refresh() {
    const list = await api("/v1/jobs?limit=200").catch(() => ({ items: [] }));
    const leagues = (list.items ?? []).filter((j) => j.kind === "league");
    const current = wanted ?? $("league-job").value;
    wanted = null;
    $("league-job").replaceChildren(
      ...leagues.map((j) => new Option(`${j.name ?? j.id} (${j.progress.state})`, j.id, false, j.id === current)),
    );
    if (leagues.length) await load($("league-job").value);
  }

  async function load(id) {
    const view = await api(`/v1/jobs/${id}?limit=0`);
    shown = view;
    draw();
    if (!view.league?.finished) setTimeout(() => shown?.id === id && load(id), 1000);
  }

  function draw() {
    const report = shown?.league;
    if (!report) return;
    const { done, total } = shown.progress;
    $("league-status").textContent = `${shown.name ?? shown.id}: ${done} of ${total} runs, ${report.finished ? "finished" : "running"}`;
    const scenarios = [...new Set(report.cells.map((c) => c.scenario))];
    $("league-tables").replaceChildren(...scenarios.map((s) => table(s, report.cells.filter((c) => c.scenario === s))));
    spreadChart($("league-spread"), report.cells, $("league-measure").value, openMedian);
    standings(report.standings);
  }

  /** Opens a cell's median held-out run in the Run view. */
  async function openMedian(c) {
    const run = c.judged?.median_run;
    if (run == null) return;
    const result = await api(`/v1/jobs/${shown.id}/runs/${run}`);
    openResult(result, `${c.controller} on ${c.scenario}, median held-out run ${run}`);
  }

  function table(scenario, cells) {
    const wrap = document.createElement("div");
    wrap.className = "table-wrap";
    const title = Object.assign(document.createElement("h3"), { textContent: scenario });
    const t = document.createElement("table");
    t.className = "league-table";
    t.dataset.scenario = scenario;
    const head = t.createTHead().insertRow();
    COLUMNS.forEach(([name], k) => {
      const th = Object.assign(document.createElement("th"), { textContent: name, tabIndex: 0 });
      if (k === sort.column) th.setAttribute("aria-sort", sort.descending ? "descending" : "ascending");
      const by = () => {
        sort.descending = sort.column === k ? !sort.descending : false;
        sort.column = k;
        draw();
      };
      th.addEventListener("click", by);
      th.addEventListener("keydown", (e) => e.key === "Enter" && by());
      head.append(th);
    });
    const value = COLUMNS[sort.column][1];
    const key = (c) => value(c) ?? (sort.descending ? -Infinity : Infinity);
    const sorted = [...cells].sort((a, b) => {
      const [x, y] = [key(a), key(b)];
      const order = typeof x === "number" && typeof y === "number" ? x - y : String(x).localeCompare(String(y));
      return sort.descending ? -order : order;
    });
    const body = t.createTBody();
    for (const c of sorted) {
      const row = body.insertRow();
      row.tabIndex = 0;
      row.dataset.controller = c.controller;
      for (const [, f, integer] of COLUMNS) {
        const v = f(c);
        row.insertCell().textContent = typeof v === "number" && !integer ? figure(v, c) : String(v ?? "-");
      }
      if (c.judged?.median_run != null) {
        row.className = "clickable";
        row.addEventListener("click", () => openMedian(c));
        row.addEventListener("keydown", (e) => e.key === "Enter" && openMedian(c));
      }
    }
    wrap.append(title, t);
    return wrap;
  }

  function standings(list) {
    const t = document.createElement("table");
    t.id = "league-standings";
    t.createTHead().insertRow().append(
      ...["place", "controller", "mean rank", "wins"].map((h) => Object.assign(document.createElement("th"), { textContent: h })),
    );
    const body = t.createTBody();
    list.forEach((s, k) => {
      const row = body.insertRow();
      for (const v of [k + 1, s.controller, fmt(s.mean_rank), s.wins]) row.insertCell().textContent = v;
    });
    $("league-standings-wrap").replaceChildren(...(list.length ? [t] : []));
  }

  $("league-measure").replaceChildren(...SPREADS.map(([key, words]) => new Option(words, key)));
  $("league-measure").addEventListener("change", draw);
  $("refresh-leagues").addEventListener("click", refresh);
  $("league-job").addEventListener("change", () => load($("league-job").value));
  /** The league the next refresh shows (a job opened from the Jobs view). */
  const want = (id) => (wanted = id);
  return { refresh, load, want };
}
