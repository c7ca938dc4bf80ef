// The Sweep view: a sweep or Monte Carlo study over the current spec (POST /v1/jobs), followed
// by its event stream (or by polling, when a token is needed or the stream breaks), its run
// table, a heatmap of a two-parameter grid or a histogram, the study panel (web/study.js), and
// any run opened in the Run view.

import { heatmap, histogram, fmt } from "/charts.js";
import { setAt } from "/form.js";
import { metricValue, studyAxes, brushed, studyPanel } from "/study.js";

const $ = (id) => document.getElementById(id);

/** Wires the view; `app` gives the page's state and its helpers. */
export function initSweep(app) {
  const { api, post, state, setSpec, show, showResult, numericPointers, th } = app;
  const sweepStudy = studyPanel($("study"), "study", { noun: "run", hint: "Every run of the job." });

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

  /**
   * Follows a job's progress by its event stream, or by polling: when a token is needed (an
   * EventSource cannot send one), and when the stream breaks (a restart, a proxy's timeout).
   */
  function follow(id) {
    const finish = async (state_) => {
      if (state.job?.id !== id) return;
      $("sweep-status").textContent = `Job ${id}: ${state_}`;
      await loadJob(id);
    };
    const poll = async () => {
      if (state.job?.id !== id) return;
      const job = await api(`/v1/jobs/${id}?limit=0`).catch(() => null);
      // The service may be restarting: ask again a little later.
      if (!job) return setTimeout(poll, 1000);
      setProgress(job.progress.done, job.progress.total);
      refreshRowsSoon(id);
      if (["completed", "failed", "cancelled"].includes(job.progress.state)) finish(job.progress.state);
      else setTimeout(poll, 300);
    };
    if ($("token").value) return poll();
    const events = new EventSource(`/v1/jobs/${id}/events`);
    let ended = false;
    const onProgress = (e) => {
      const p = JSON.parse(e.data);
      setProgress(p.done, p.total);
      refreshRowsSoon(id);
    };
    events.addEventListener("progress", onProgress);
    for (const end of ["completed", "failed", "cancelled"]) {
      events.addEventListener(end, (e) => {
        ended = true;
        onProgress(e);
        events.close();
        finish(end);
      });
    }
    events.onerror = () => {
      events.close();
      if (!ended) poll();
    };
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

  $("add-parameter").addEventListener("click", () => addParameter());
  $("submit-sweep").addEventListener("click", submitSweep);
  $("sweep-metric").addEventListener("change", () => drawSweep());
  $("sweep-joint").addEventListener("change", () => drawSweep());
  return {
    /** Called when the spec changes: the pickers list its numeric fields. */
    refresh: fillPointerPickers,
    /** Adds a parameter row (at start, one on Kp of joint 1). */
    addParameter,
    /** Shows a stored job of this view's kinds (from the Jobs view). */
    open: async (id) => {
      state.job = { id };
      show("sweep");
      await loadJob(id);
    },
  };
}
