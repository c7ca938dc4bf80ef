// Study analytics for sweeps and Monte Carlo jobs: parallel coordinates over
// the parameters and metrics with brushing (which filters the run table), a
// scatter of a metric against a parameter, and parameter importance (Spearman
// rank correlation with the chosen metric, with its sign). Every number comes
// from the job's run rows (GET /v1/jobs/{id}); a click on a point or a line
// opens that run.
//
// For tests, the canvases carry what they drew: the parallel coordinates'
// `data-axes` (JSON [{ key, lo, hi, count, x, top, bottom }], pixels of the
// canvas), `data-kept` and `data-brushes`, and the scatter's `data-x`,
// `data-y` (ranges, log10 when `data-log`), `data-count` and `data-pixels`.

import { colour, fmt } from "/charts.js";

/** Metrics shown as axes beside the chosen one (when the job has them). */
const AXIS_METRICS = ["rms_error_tail", "max_abs_error", "max_abs_torque", "torque_variation"];

/** A run's value of metric `name`: joint `joint` (from 0), or the largest over joints when joint is null. */
export function metricValue(run, name, joint = null) {
  const v = run.metrics?.[name];
  if (v == null) return NaN;
  const values = [].concat(v);
  if (joint !== null) return values[joint] ?? NaN;
  const finite = values.filter((x) => x != null);
  return finite.length ? Math.max(...finite) : NaN;
}

function parameterValue(run, pointer) {
  return run.parameters.find((p) => p.pointer === pointer)?.value ?? NaN;
}

/** Ranks (from 1, ties averaged) of `values`. */
function ranks(values) {
  const order = values.map((v, i) => [v, i]).sort((a, b) => a[0] - b[0]);
  const out = new Array(values.length);
  for (let k = 0; k < order.length; ) {
    let end = k;
    while (end + 1 < order.length && order[end + 1][0] === order[k][0]) end++;
    for (let m = k; m <= end; m++) out[order[m][1]] = (k + end) / 2 + 1;
    k = end + 1;
  }
  return out;
}

/** Spearman's rank correlation of the finite pairs (NaN with fewer than 3 or no spread). */
export function spearman(xs, ys) {
  const pairs = xs.map((x, i) => [x, ys[i]]).filter(([x, y]) => Number.isFinite(x) && Number.isFinite(y));
  if (pairs.length < 3) return NaN;
  const rx = ranks(pairs.map((p) => p[0])), ry = ranks(pairs.map((p) => p[1]));
  const mean = (pairs.length + 1) / 2;
  let sxy = 0, sxx = 0, syy = 0;
  for (let i = 0; i < pairs.length; i++) {
    sxy += (rx[i] - mean) * (ry[i] - mean);
    sxx += (rx[i] - mean) ** 2;
    syy += (ry[i] - mean) ** 2;
  }
  return sxx > 0 && syy > 0 ? sxy / Math.sqrt(sxx * syy) : NaN;
}

/** The study's axes: each parameter, then the chosen metric and the usual ones. */
export function studyAxes(job, metric, joint) {
  const runs = job.runs;
  const pointers = runs[0]?.parameters.map((p) => p.pointer) ?? [];
  const names = Object.keys(runs.find((r) => r.metrics)?.metrics ?? {});
  const metrics = [metric, ...AXIS_METRICS.filter((m) => m !== metric && names.includes(m))];
  return [
    ...pointers.map((p) => studyAxis(p, "parameter", runs.map((r) => parameterValue(r, p)))),
    ...metrics.map((m) => studyAxis(m, "metric", runs.map((r) => metricValue(r, m, joint)))),
  ];
}

/** An axis of the panel: its key, kind ("parameter" or "metric"), one value per line (NaN for none), and the finite values' range and count. */
export function studyAxis(key, kind, values) {
  const finite = values.filter(Number.isFinite);
  return { key, kind, values, lo: Math.min(...finite), hi: Math.max(...finite), count: finite.length };
}

/** Indices of the runs inside every brush ({ key: [lo, hi] }). */
export function brushed(axes, brushes) {
  const active = axes.filter((a) => brushes[a.key]);
  const n = axes[0]?.values.length ?? 0;
  const keep = [];
  for (let i = 0; i < n; i++) {
    if (active.every((a) => a.values[i] >= brushes[a.key][0] && a.values[i] <= brushes[a.key][1])) keep.push(i);
  }
  return keep;
}

const MARGIN = { left: 40, right: 40, top: 30, bottom: 40 };

/**
 * Parallel coordinates on `canvas`: one vertical axis per entry of `axes`,
 * one line per run (coloured by the first metric axis, grey when brushed
 * out). Dragging along an axis brushes it (`onBrush(key, [lo, hi])`, or null
 * on a click without a drag); a click near a line opens its run. From the
 * keyboard (the canvas takes focus), the arrow keys step through the kept runs
 * in order of that metric, smallest first, drawing the chosen one thick
 * (`onFocus(i)`), and Enter opens it.
 */
export function parallelCoordinates(canvas, axes, brushes, { onBrush, onOpen, onFocus = () => {} }) {
  const ctx = canvas.getContext("2d");
  const w = canvas.width - MARGIN.left - MARGIN.right, h = canvas.height - MARGIN.top - MARGIN.bottom;
  const x = (k) => MARGIN.left + (axes.length > 1 ? (k * w) / (axes.length - 1) : w / 2);
  const y = (axis, v) => MARGIN.top + h - (axis.hi > axis.lo ? ((v - axis.lo) / (axis.hi - axis.lo)) * h : h / 2);
  const value = (axis, py) => axis.lo + ((MARGIN.top + h - py) / h) * (axis.hi - axis.lo);
  const keep = new Set(brushed(axes, brushes));
  const n = axes[0]?.values.length ?? 0;
  const colourAxis = axes.find((a) => a.kind === "metric") ?? axes[0];
  const order = steppingOrder([...keep], colourAxis);
  const line = (i) => {
    ctx.beginPath();
    let drawing = false;
    axes.forEach((a, k) => {
      const v = a.values[i];
      if (!Number.isFinite(v)) return (drawing = false);
      drawing ? ctx.lineTo(x(k), y(a, v)) : ctx.moveTo(x(k), y(a, v));
      drawing = true;
    });
    ctx.stroke();
  };
  const paint = (focused) => {
    ctx.clearRect(0, 0, canvas.width, canvas.height);
    ctx.lineWidth = 1;
    ctx.globalAlpha = n > 2000 ? 0.25 : 0.6;
    ctx.strokeStyle = "#c9ccd3";
    for (let i = 0; i < n; i++) if (!keep.has(i)) line(i);
    for (let i = 0; i < n; i++) {
      if (!keep.has(i)) continue;
      const v = colourAxis.values[i];
      const f = colourAxis.hi > colourAxis.lo ? (v - colourAxis.lo) / (colourAxis.hi - colourAxis.lo) : 0.5;
      ctx.strokeStyle = Number.isFinite(f) ? `hsl(${220 - 200 * f}, 70%, 45%)` : "#999";
      line(i);
    }
    ctx.globalAlpha = 1;
    if (focused !== null) {
      ctx.lineWidth = 3;
      ctx.strokeStyle = "#1d2230";
      line(focused);
      ctx.lineWidth = 1;
    }
    ctx.fillStyle = "#1d2230";
    ctx.strokeStyle = "#1d2230";
    ctx.font = "12px system-ui, sans-serif";
    ctx.textAlign = "center";
    axes.forEach((a, k) => {
      ctx.beginPath();
      ctx.moveTo(x(k), MARGIN.top);
      ctx.lineTo(x(k), MARGIN.top + h);
      ctx.stroke();
      ctx.fillText(a.key.length > 22 ? `…${a.key.slice(-21)}` : a.key, x(k), MARGIN.top - 14);
      ctx.fillText(fmt(a.hi), x(k), MARGIN.top - 2);
      ctx.fillText(fmt(a.lo), x(k), MARGIN.top + h + 14);
      const b = brushes[a.key];
      if (b) {
        ctx.fillStyle = "rgba(31, 95, 191, 0.2)";
        ctx.fillRect(x(k) - 8, y(a, b[1]), 16, y(a, b[0]) - y(a, b[1]));
        ctx.fillStyle = "#1d2230";
      }
    });
    ctx.textAlign = "start";
    canvas.dataset.focused = focused === null ? "" : String(focused);
  };
  paint(null);
  canvas.dataset.axes = JSON.stringify(axes.map(({ key, lo, hi, count }, k) => ({ key, lo, hi, count, x: x(k), top: MARGIN.top, bottom: MARGIN.top + h })));
  canvas.dataset.kept = String(keep.size);
  canvas.dataset.brushes = JSON.stringify(brushes);
  stepWithKeys(canvas, order, paint, onFocus, onOpen);
  // Pointer handling: drag on an axis to brush, click near a line to open it.
  canvas.onpointerdown = (down) => {
    const box = canvas.getBoundingClientRect();
    const px = (e) => ((e.clientX - box.left) * canvas.width) / box.width;
    const py = (e) => ((e.clientY - box.top) * canvas.height) / box.height;
    const k = axes.findIndex((_, j) => Math.abs(px(down) - x(j)) <= 10);
    const start = py(down);
    canvas.onpointerup = (up) => {
      canvas.onpointerup = null;
      if (k >= 0 && Math.abs(py(up) - start) > 3) {
        const [a, b] = [value(axes[k], start), value(axes[k], py(up))];
        return onBrush(axes[k].key, [Math.min(a, b), Math.max(a, b)]);
      }
      if (k >= 0) return onBrush(axes[k].key, null);
      const nearest = nearestLine(axes, [...keep], px(up), py(up), x, y);
      if (nearest !== null) onOpen(nearest);
    };
  };
}

/** The runs `indices` in order of `axis`'s value, smallest first (those without one last). */
function steppingOrder(indices, axis) {
  const v = (i) => (Number.isFinite(axis.values[i]) ? axis.values[i] : Infinity);
  return indices.sort((a, b) => v(a) - v(b) || a - b);
}

/**
 * Keyboard use of a chart: the canvas takes focus; ArrowDown/ArrowRight and
 * ArrowUp/ArrowLeft step through `order`, Home and End jump to its ends, each
 * step repainted (`paint(i)`) and announced (`onFocus(i)`); Enter opens the
 * chosen run and Escape lets it go.
 */
function stepWithKeys(canvas, order, paint, onFocus, onOpen) {
  canvas.tabIndex = 0;
  let at = -1;
  canvas.onkeydown = (e) => {
    const last = order.length - 1;
    const next = { ArrowDown: at + 1, ArrowRight: at + 1, ArrowUp: at - 1, ArrowLeft: at - 1, Home: 0, End: last }[e.key];
    if (next !== undefined && order.length) {
      e.preventDefault();
      at = Math.max(0, Math.min(last, next));
      paint(order[at]);
      onFocus(order[at]);
    } else if (e.key === "Enter" && at >= 0) {
      e.preventDefault();
      onOpen(order[at]);
    } else if (e.key === "Escape" && at >= 0) {
      at = -1;
      paint(null);
      onFocus(null);
    }
  };
}

/** The kept run whose polyline passes closest to (px, py), within 6 px. */
function nearestLine(axes, keep, px, py, x, y) {
  const k = axes.findIndex((_, j) => j + 1 < axes.length && px >= x(j) && px <= x(j + 1));
  if (k < 0) return null;
  let best = null, bestDistance = 6;
  for (const i of keep) {
    const [a, b] = [axes[k].values[i], axes[k + 1].values[i]];
    if (!Number.isFinite(a) || !Number.isFinite(b)) continue;
    const f = (px - x(k)) / (x(k + 1) - x(k));
    const distance = Math.abs(y(axes[k], a) + f * (y(axes[k + 1], b) - y(axes[k], a)) - py);
    if (distance < bestDistance) [best, bestDistance] = [i, distance];
  }
  return best;
}

/**
 * A scatter of `ys` against `xs` (one point per run, `keep` in colour, the
 * rest grey), y on a log scale when `log` and every y is positive; a click
 * opens the nearest point's run. From the keyboard, the arrow keys step
 * through the kept points by y, smallest first (`onFocus(i)`), and Enter opens one.
 */
export function scatterPlot(canvas, { xs, ys, keep, xLabel, yLabel, log, onOpen, onFocus = () => {} }) {
  const ctx = canvas.getContext("2d");
  const [left, top, w, h] = [70, 20, canvas.width - 90, canvas.height - 60];
  const finite = xs.map((x, i) => i).filter((i) => Number.isFinite(xs[i]) && Number.isFinite(ys[i]));
  const useLog = log && finite.every((i) => ys[i] > 0);
  const fy = (v) => (useLog ? Math.log10(v) : v);
  const [x0, x1] = [Math.min(...finite.map((i) => xs[i])), Math.max(...finite.map((i) => xs[i]))];
  const [y0, y1] = [Math.min(...finite.map((i) => fy(ys[i]))), Math.max(...finite.map((i) => fy(ys[i])))];
  const px = (v) => left + (x1 > x0 ? ((v - x0) / (x1 - x0)) * w : w / 2);
  const py = (v) => top + h - (y1 > y0 ? ((fy(v) - y0) / (y1 - y0)) * h : h / 2);
  const kept = new Set(keep);
  const paint = (focused) => {
    ctx.clearRect(0, 0, canvas.width, canvas.height);
    for (const pass of [false, true]) {
      ctx.fillStyle = pass ? colour(0) : "#c9ccd3";
      for (const i of finite) if (kept.has(i) === pass) ctx.fillRect(px(xs[i]) - 2, py(ys[i]) - 2, 4, 4);
    }
    if (focused !== null) {
      ctx.strokeStyle = "#1d2230";
      ctx.lineWidth = 2;
      ctx.strokeRect(px(xs[focused]) - 6, py(ys[focused]) - 6, 12, 12);
      ctx.lineWidth = 1;
    }
    ctx.fillStyle = "#1d2230";
    ctx.font = "12px system-ui, sans-serif";
    ctx.fillText(fmt(x0), left, top + h + 14);
    ctx.fillText(fmt(x1), left + w - 50, top + h + 14);
    ctx.fillText(fmt(useLog ? 10 ** y1 : y1), 4, top + 10);
    ctx.fillText(fmt(useLog ? 10 ** y0 : y0), 4, top + h);
    ctx.fillText(`x: ${xLabel}    y: ${yLabel}${useLog ? " (log scale)" : ""}`, left, canvas.height - 8);
    canvas.dataset.focused = focused === null ? "" : String(focused);
  };
  paint(null);
  Object.assign(canvas.dataset, { x: JSON.stringify([x0, x1]), y: JSON.stringify([y0, y1]), count: String(finite.length), log: String(useLog) });
  // Where each point was drawn (canvas pixels, run position), for small studies.
  canvas.dataset.pixels = finite.length <= 500 ? JSON.stringify(finite.map((i) => [px(xs[i]), py(ys[i]), i])) : "";
  stepWithKeys(canvas, steppingOrder(finite.filter((i) => kept.has(i)), { values: ys }), paint, onFocus, onOpen);
  canvas.onclick = (e) => {
    const box = canvas.getBoundingClientRect();
    const cx = ((e.clientX - box.left) * canvas.width) / box.width, cy = ((e.clientY - box.top) * canvas.height) / box.height;
    let best = null, bestDistance = 8;
    for (const i of finite) {
      const d = Math.hypot(px(xs[i]) - cx, py(ys[i]) - cy);
      if (d < bestDistance) [best, bestDistance] = [i, d];
    }
    if (best !== null) onOpen(best);
  };
}

/** A table (id `id`) of each parameter's Spearman correlation with the metric over the kept runs, strongest first. */
export function importanceTable(axes, runsKept, { id = "study-importance-table", noun = "runs" } = {}) {
  const metric = axes.find((a) => a.kind === "metric");
  const rows = axes
    .filter((a) => a.kind === "parameter")
    .map((a) => ({ key: a.key, rho: spearman(runsKept.map((i) => a.values[i]), runsKept.map((i) => metric.values[i])) }))
    .sort((a, b) => (Math.abs(b.rho) || 0) - (Math.abs(a.rho) || 0));
  const table = document.createElement("table");
  table.id = id;
  table.createCaption().textContent = `Parameter importance for ${metric.key}: Spearman rank correlation over ${runsKept.length} ${noun}`;
  const head = table.createTHead().insertRow();
  for (const text of ["parameter", "rank correlation", "effect"]) head.append(Object.assign(document.createElement("th"), { textContent: text }));
  const body = table.createTBody();
  for (const { key, rho } of rows) {
    const row = body.insertRow();
    row.dataset.parameter = key;
    row.dataset.rho = String(rho);
    row.insertCell().textContent = key;
    row.insertCell().textContent = Number.isFinite(rho) ? rho.toFixed(3) : "–";
    row.insertCell().textContent = !Number.isFinite(rho) ? "no spread" : rho > 0 ? `${metric.key} rises with it` : `${metric.key} falls as it rises`;
  }
  return table;
}

/**
 * The analytics panel, built once in `root` with ids `${prefix}-parallel`,
 * `-focus`, `-brush-axis`, `-brush-low`, `-brush-high`, `-brush-apply`,
 * `-brush-clear`, `-brush-status`, `-scatter-x`, `-scatter-log`, `-scatter`,
 * `-importance` (and its table `-importance-table`). The Sweep view draws a
 * job's runs in it, the Tune view a tune's candidates. `noun` names what one
 * line is ("run", "candidate").
 */
export function studyPanel(root, prefix, { noun, hint }) {
  const id = (name) => `${prefix}-${name}`;
  root.innerHTML = `
    <h3>Parallel coordinates</h3>
    <p class="hint">${hint} One line per ${noun} over its parameters and metrics, coloured by the chosen metric.
      Drag along an axis to keep only the ${noun}s inside that range (click the axis to clear it); the table, the
      scatter and the importance follow. Click a line to open it; from the keyboard, focus the chart, step with the
      arrow keys (best first) and press Enter.</p>
    <canvas id="${id("parallel")}" class="study-canvas" width="960" height="320"
      aria-label="Parallel coordinates of the ${noun}s' parameters and metrics; arrow keys step through them, Enter opens one"></canvas>
    <p id="${id("focus")}" class="hint" role="status" aria-live="polite"></p>
    <div class="row">
      <label>Brush axis <select id="${id("brush-axis")}"></select></label>
      <label>from <input id="${id("brush-low")}" type="number" step="any"></label>
      <label>to <input id="${id("brush-high")}" type="number" step="any"></label>
      <button id="${id("brush-apply")}" type="button">Brush</button>
      <button id="${id("brush-clear")}" type="button">Clear brushes</button>
      <span id="${id("brush-status")}" role="status" aria-live="polite"></span>
    </div>
    <h3>Scatter</h3>
    <div class="row">
      <label>Parameter <select id="${id("scatter-x")}"></select></label>
      <label class="check"><input id="${id("scatter-log")}" type="checkbox"> log scale (y)</label>
    </div>
    <canvas id="${id("scatter")}" class="study-canvas" width="640" height="320"
      aria-label="The chosen metric against a parameter, one point per ${noun}; arrow keys step through them, Enter opens one"></canvas>
    <div id="${id("importance")}" class="table-wrap"></div>`;
  const $ = (name) => root.querySelector(`#${id(name)}`);
  let shown = null;
  const setBrush = (key, range) => {
    const next = { ...shown.brushes };
    if (range) next[key] = range;
    else delete next[key];
    shown.onBrushes(next);
  };
  $("brush-apply").addEventListener("click", () => {
    const [lo, hi] = [Number($("brush-low").value), Number($("brush-high").value)];
    if (shown && Number.isFinite(lo) && Number.isFinite(hi) && $("brush-axis").value) setBrush($("brush-axis").value, [Math.min(lo, hi), Math.max(lo, hi)]);
  });
  $("brush-clear").addEventListener("click", () => shown?.onBrushes({}));
  for (const name of ["scatter-x", "scatter-log"]) $(name).addEventListener("change", () => shown && draw(shown));

  /**
   * Draws `study`: { axes, kept (positions inside every brush), brushes,
   * yNote (words after the metric's name), onBrushes(next), onOpen(i),
   * describe(i) (a line of text for position i) }. Returns the milliseconds
   * the parallel coordinates took.
   */
  function draw(study) {
    shown = study;
    const { axes, kept, brushes, onOpen } = study;
    const announce = (i) => ($("focus").textContent = i === null ? "" : `${study.describe(i)} (Enter opens it)`);
    const started = performance.now();
    parallelCoordinates($("parallel"), axes, brushes, { onBrush: setBrush, onOpen, onFocus: announce });
    const ms = performance.now() - started;
    $("focus").textContent = "";
    const chosenAxis = $("brush-axis").value;
    $("brush-axis").replaceChildren(...axes.map((a) => new Option(a.key, a.key, false, a.key === chosenAxis)));
    const total = axes[0]?.values.length ?? 0;
    const active = Object.entries(brushes).map(([k, [lo, hi]]) => `${k} in [${fmt(lo)}, ${fmt(hi)}]`);
    $("brush-status").textContent = `${kept.length} of ${total} ${noun}s${active.length ? `: ${active.join(", ")}` : ""}`;
    const parameters = axes.filter((a) => a.kind === "parameter");
    const chosenX = $("scatter-x").value;
    $("scatter-x").replaceChildren(...parameters.map((a) => new Option(a.key, a.key, false, a.key === chosenX)));
    const x = parameters.find((a) => a.key === $("scatter-x").value) ?? parameters[0];
    const y = axes.find((a) => a.kind === "metric");
    if (x && y) {
      scatterPlot($("scatter"), {
        xs: x.values, ys: y.values, keep: kept, xLabel: x.key, yLabel: `${y.key}${study.yNote ?? ""}`, log: $("scatter-log").checked, onOpen, onFocus: announce,
      });
    }
    $("importance").replaceChildren(...(y ? [importanceTable(axes, kept, { id: id("importance-table"), noun: `${noun}s` })] : []));
    return ms;
  }
  return { draw };
}
