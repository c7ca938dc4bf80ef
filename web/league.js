// The League view: a league job's tables, one per scenario (held-out p50 and
// p95 of each measure, divergences, rank), sortable by any column; the
// standings; a click on a row opens that cell's median held-out run in the Run view.

import { fmt } from "/charts.js";

const $ = (id) => document.getElementById(id);

/** The columns of a scenario's table: heading and the cell's value. */
const COLUMNS = [
  ["rank", (c) => c.rank, "integer"],
  ["controller", (c) => c.controller],
  ["score", (c) => c.judged?.score],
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

/** Wires the view; `app` gives the page's helpers. */
export function initLeague(app) {
  const { api, openResult } = app;
  const sort = { column: 0, descending: false };
  let shown = null;

  async function refresh() {
    const list = await api("/v1/jobs?limit=200").catch(() => ({ items: [] }));
    const leagues = (list.items ?? []).filter((j) => j.kind === "league");
    const current = $("league-job").value;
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
    standings(report.standings);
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
        row.insertCell().textContent = typeof v === "number" && !integer ? fmt(v) : String(v ?? "-");
      }
      const run = c.judged?.median_run;
      if (run != null) {
        const open = async () => {
          const result = await api(`/v1/jobs/${shown.id}/runs/${run}`);
          openResult(result, `${c.controller} on ${scenario}, median held-out run ${run}`);
        };
        row.addEventListener("click", open);
        row.addEventListener("keydown", (e) => e.key === "Enter" && open());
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

  $("refresh-leagues").addEventListener("click", refresh);
  $("league-job").addEventListener("change", () => load($("league-job").value));
  return { refresh, load };
}
