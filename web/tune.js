// The Tune view: a tune job over the current spec (POST /v1/jobs, "kind": "tune"),
// or one opened from the Jobs view; its live convergence chart, the Pareto
// scatter, the candidates at a glance (parallel coordinates with brushing, a
// scatter, parameter importance: web/study.js), the candidates table, and the
// best spec or any candidate's first run opened in the Run view.

import { timeChart, scatter, fmt } from "/charts.js";
import { brushed, studyAxis, studyPanel } from "/study.js";

const $ = (id) => document.getElementById(id);
const METRICS = [
  "rms_error_tail", "rms_error", "max_abs_error", "max_abs_error_tail", "iae", "ise", "itae",
  "final_abs_error", "rms_torque", "max_abs_torque", "torque_variation", "control_energy",
];

/** Wires the view; `app` gives the page's state and its helpers. */
export function initTune(app) {
  const { api, post, state, setSpec, show, numericPointers, openResult } = app;
  const study = studyPanel($("tune-study"), "tune-study", { noun: "candidate", hint: "Every candidate the search evaluated, scored on the training draws." });

  const pointers = () => numericPointers(state.spec);
  const fill = (select, value) =>
    select.replaceChildren(...pointers().map((p) => new Option(p, p, false, p === value)));

  function addField(pointer, low, high, scale = "log") {
    const div = document.createElement("div");
    div.className = "tune-param row";
    div.innerHTML = `
      <label>Field <select class="tune-pointer"></select></label>
      <label>from <input class="tune-low" type="number" step="any" value="${low}"></label>
      <label>to <input class="tune-high" type="number" step="any" value="${high}"></label>
      <label>scale <select class="tune-scale"><option value="log">log</option><option value="linear">linear</option></select></label>
      <button type="button" class="tune-remove">Remove</button>`;
    $("tune-parameters").append(div);
    fill(div.querySelector(".tune-pointer"), pointer);
    div.querySelector(".tune-scale").value = scale;
    div.querySelector(".tune-remove").addEventListener("click", () => div.remove());
  }

  function request() {
    const parameters = [...document.querySelectorAll(".tune-param")].map((div) => ({
      pointer: div.querySelector(".tune-pointer").value,
      low: Number(div.querySelector(".tune-low").value),
      high: Number(div.querySelector(".tune-high").value),
      scale: div.querySelector(".tune-scale").value,
    }));
    const seed = Number($("tune-seed").value);
    return {
      kind: "tune",
      name: "tuned from the dashboard",
      base: state.spec,
      parameters,
      uncertainty: {
        monte_carlo: {
          samples: Number($("tune-samples").value),
          seed,
          parameters: [{
            pointer: $("tune-mc-pointer").value,
            distribution: { type: "uniform", low: Number($("tune-mc-low").value), high: Number($("tune-mc-high").value) },
          }],
        },
      },
      objective: { metric: $("tune-metric").value, joints: "max", over: $("tune-over").value },
      pareto: { metric: $("tune-pareto").value, joints: "max", over: $("tune-over").value },
      optimiser: {
        method: $("tune-method").value,
        population: Number($("tune-population").value),
        budget: { generations: Number($("tune-generations").value) },
        seed,
      },
      validation: { samples: Number($("tune-validation").value), seed: seed + 1000 },
    };
  }

  async function submit() {
    $("tune-status").textContent = "Submitting…";
    $("tune-open-best").disabled = true;
    try {
      const sent = request();
      const job = await post("/v1/jobs", sent);
      follow(job.id, { objective: sent.objective.metric, pareto: sent.pareto.metric });
    } catch (e) {
      const listed = (e.problem?.errors ?? []).map((p) => `${p.pointer}: ${p.detail}`).join("; ");
      $("tune-status").textContent = `Refused: ${e.message}${listed ? ` (${listed})` : ""}`;
    }
  }

  /** Shows tune job `id` (named measures when this page submitted it) and polls it until it ends. */
  function follow(id, measures = { objective: null, pareto: null }) {
    state.tune = { id, view: null, chart: null, measures, brushes: {} };
    $("tune-status").textContent = `Tune ${id}: loading`;
    poll(id);
  }

  async function poll(id) {
    if (state.tune?.id !== id) return;
    const view = await api(`/v1/jobs/${id}?limit=0`).catch(() => null);
    if (view) {
      state.tune.view = view;
      draw(view);
    }
    const over = view && view.progress.done === view.progress.total && view.tune?.finished;
    if (over) {
      $("tune-status").textContent = `Tune ${id}: ${view.progress.state}`;
      $("tune-open-best").disabled = !view.tune.incumbent?.feasible;
    } else {
      setTimeout(() => poll(id), 500);
    }
  }

  function draw(view) {
    const { done, total } = view.progress;
    const pct = total ? Math.round((100 * done) / total) : 0;
    $("tune-progress").value = pct;
    $("tune-percent").textContent = `${pct}% (${done} of ${total} runs)`;
    const t = view.tune;
    if (!t) return;
    const best = t.incumbent;
    const v = t.validation;
    $("tune-summary").textContent =
      `${t.generations_done} of ${t.generations} generations, ${t.evaluated} candidates evaluated, ${t.pruned} pruned ` +
      `(${t.runs_saved_by_pruning} runs saved). ` +
      (best?.feasible ? `Best: candidate ${best.candidate}, score ${fmt(best.score)}. ` : "No feasible candidate yet. ") +
      (v ? `Held out: tuned ${fmt(v.best_held_out)}, base ${fmt(v.base_held_out)}.` : "");
    // Convergence: the best of each generation and the best so far.
    const gens = t.history.map((h) => h.generation);
    const lines = [
      { label: "best of the generation", values: t.history.map((h) => h.best) },
      { label: "best so far", values: t.history.map((h) => h.incumbent) },
    ];
    $("tune-convergence").replaceChildren();
    state.tune.chart = gens.length
      ? timeChart($("tune-convergence"), "convergence", gens, lines, { syncKey: "tune", xLabel: "generation" })
      : null;
    // Pareto: feasible candidates, objective against the second measure.
    const feasible = t.candidates.filter((c) => c.score != null && c.pareto_value != null);
    const byId = Object.fromEntries(feasible.map((c) => [c.candidate, c]));
    state.tune.pareto = scatter($("tune-pareto-plot"), {
      points: feasible.map((c) => ({ x: c.pareto_value, y: c.score })),
      front: t.pareto.map((k) => byId[k]).filter(Boolean).map((c) => ({ x: c.pareto_value, y: c.score })),
      xLabel: state.tune.measures.pareto ?? "second measure",
      yLabel: state.tune.measures.objective ?? "score",
      title: "objective against the second measure",
      onOpen: (k) => openCandidate(feasible[k]),
    });
    drawCandidates(t);
  }

  /** The candidates' axes: each tuned field, the score, and the second measure when there is one. */
  function candidateAxes(t) {
    const cs = t.candidates;
    const { objective, pareto } = state.tune.measures;
    const axes = [
      ...t.parameters.map((p, k) => studyAxis(p, "parameter", cs.map((c) => c.values[k]))),
      studyAxis(objective ? `score (${objective})` : "score", "metric", cs.map((c) => c.score ?? NaN)),
    ];
    if (cs.some((c) => c.pareto_value != null)) axes.push(studyAxis(pareto ?? "second measure", "metric", cs.map((c) => c.pareto_value ?? NaN)));
    return axes;
  }

  /** The analytics panel and the table, both over the candidates inside every brush. */
  function drawCandidates(t) {
    const axes = candidateAxes(t);
    const kept = brushed(axes, state.tune.brushes);
    $("tune-study").hidden = t.candidates.length < 2;
    if (t.candidates.length >= 2) {
      study.draw({
        axes,
        kept,
        brushes: state.tune.brushes,
        onBrushes: (next) => {
          state.tune.brushes = next;
          drawCandidates(t);
        },
        onOpen: (i) => openCandidate(t.candidates[i]),
        describe: (i) => `candidate ${t.candidates[i].candidate}: ${axes[t.parameters.length].key} ${fmt(axes[t.parameters.length].values[i])}`,
      });
    }
    candidatesTable(t, kept.map((i) => t.candidates[i]));
  }

  /** Opens a candidate's run on the first draw in the Run view. */
  async function openCandidate(c) {
    const id = state.tune.id;
    try {
      const result = await api(`/v1/jobs/${id}/runs/${c.first_run}`);
      openResult(result, `tune ${id}, candidate ${c.candidate} on its first draw (run ${c.first_run})`);
    } catch (e) {
      $("tune-status").textContent = `Candidate ${c.candidate}'s first run (run ${c.first_run}) cannot be opened: ${e.message}`;
    }
  }

  function candidatesTable(t, shownCandidates) {
    const table = document.createElement("table");
    table.id = "tune-table";
    const head = ["candidate", "generation", "state", "score", ...t.parameters, "cause"];
    table.createTHead().insertRow().append(...head.map((h) => Object.assign(document.createElement("th"), { textContent: h })));
    const body = table.createTBody();
    const sorted = [...shownCandidates].sort((a, b) => (a.score ?? Infinity) - (b.score ?? Infinity) || a.candidate - b.candidate);
    for (const c of sorted) {
      const row = body.insertRow();
      row.dataset.candidate = c.candidate;
      row.className = c.candidate === t.incumbent?.candidate ? "clickable best" : "clickable";
      row.tabIndex = 0;
      row.title = `Open candidate ${c.candidate}'s run on the first draw`;
      for (const cell of [c.candidate, c.generation, c.state, fmt(c.score), ...c.values.map(fmt), c.cause ?? ""]) {
        row.insertCell().textContent = cell;
      }
      row.addEventListener("click", () => openCandidate(c));
      row.addEventListener("keydown", (e) => e.key === "Enter" && openCandidate(c));
    }
    $("tune-candidates").replaceChildren(table);
  }

  async function openBest() {
    const id = state.tune?.id;
    if (!id) return;
    const spec = await api(`/v1/jobs/${id}/best`);
    setSpec(spec);
    show("run");
  }

  $("tune-metric").replaceChildren(...METRICS.map((m) => new Option(m, m, false, m === "rms_error_tail")));
  $("tune-pareto").replaceChildren(...METRICS.map((m) => new Option(m, m, false, m === "torque_variation")));
  $("add-tune-parameter").addEventListener("click", () => addField("/controller/kp/1", 2, 200));
  $("submit-tune").addEventListener("click", submit);
  $("tune-open-best").addEventListener("click", openBest);
  return {
    /** Shows a tune job from the Jobs view. */
    open: (id) => follow(id),
    /** Called when the spec changes: the pickers list its numeric fields. */
    refresh() {
      for (const select of document.querySelectorAll(".tune-pointer")) fill(select, select.value);
      fill($("tune-mc-pointer"), $("tune-mc-pointer").value || "/robot/actual/m2");
      if (!document.querySelector(".tune-param")) {
        addField("/controller/kp/0", 2, 200);
        addField("/controller/kv/0", 1, 60);
      }
    },
  };
}
