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
    ...pointers.map((p) => ({ key: p, kind: "parameter", values: runs.map((r) => parameterValue(r, p)) })),
    ...metrics.map((m) => ({ key: m, kind: "metric", values: runs.map((r) => metricValue(r, m, joint)) })),
  ].map((axis) => {
    const finite = axis.values.filter(Number.isFinite);
    return { ...axis, lo: Math.min(...finite), hi: Math.max(...finite), count: finite.length };
  });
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
 * one line per run (coloured by the last metric chosen, grey when brushed
 * out). Dragging along an axis brushes it (`onBrush(key, [lo, hi])`, or null
 * on a click without a drag); a click near a line opens its run.
 */
export function parallelCoordinates(canvas, axes, brushes, { onBrush, onOpen }) {
  const ctx = canvas.getContext("2d");
  const w = canvas.width - MARGIN.left - MARGIN.right, h = canvas.height - MARGIN.top - MARGIN.bottom;
  const x = (k) => MARGIN.left + (axes.length > 1 ? (k * w) / (axes.length - 1) : w / 2);
  const y = (axis, v) => MARGIN.top + h - (axis.hi > axis.lo ? ((v - axis.lo) / (axis.hi - axis.lo)) * h : h / 2);
  const value = (axis, py) => axis.lo + ((MARGIN.top + h - py) / h) * (axis.hi - axis.lo);
  const keep = new Set(brushed(axes, brushes));
  const n = axes[0]?.values.length ?? 0;
  const colourAxis = axes.find((a) => a.kind === "metric") ?? axes[0];
  ctx.clearRect(0, 0, canvas.width, canvas.height);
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
  canvas.dataset.axes = JSON.stringify(axes.map(({ key, lo, hi, count }, k) => ({ key, lo, hi, count, x: x(k), top: MARGIN.top, bottom: MARGIN.top + h })));
  canvas.dataset.kept = String(keep.size);
  canvas.dataset.brushes = JSON.stringify(brushes);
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
 * opens the nearest point's run.
 */
export function scatterPlot(canvas, { xs, ys, keep, xLabel, yLabel, log, onOpen }) {
  const ctx = canvas.getContext("2d");
  const [left, top, w, h] = [70, 20, canvas.width - 90, canvas.height - 60];
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  const finite = xs.map((x, i) => i).filter((i) => Number.isFinite(xs[i]) && Number.isFinite(ys[i]));
  const useLog = log && finite.every((i) => ys[i] > 0);
  const fy = (v) => (useLog ? Math.log10(v) : v);
  const [x0, x1] = [Math.min(...finite.map((i) => xs[i])), Math.max(...finite.map((i) => xs[i]))];
  const [y0, y1] = [Math.min(...finite.map((i) => fy(ys[i]))), Math.max(...finite.map((i) => fy(ys[i])))];
  const px = (v) => left + (x1 > x0 ? ((v - x0) / (x1 - x0)) * w : w / 2);
  const py = (v) => top + h - (y1 > y0 ? ((fy(v) - y0) / (y1 - y0)) * h : h / 2);
  const kept = new Set(keep);
  for (const pass of [false, true]) {
    ctx.fillStyle = pass ? colour(0) : "#c9ccd3";
    for (const i of finite) if (kept.has(i) === pass) ctx.fillRect(px(xs[i]) - 2, py(ys[i]) - 2, 4, 4);
  }
  ctx.fillStyle = "#1d2230";
  ctx.font = "12px system-ui, sans-serif";
  ctx.fillText(fmt(x0), left, top + h + 14);
  ctx.fillText(fmt(x1), left + w - 50, top + h + 14);
  ctx.fillText(fmt(useLog ? 10 ** y1 : y1), 4, top + 10);
  ctx.fillText(fmt(useLog ? 10 ** y0 : y0), 4, top + h);
  ctx.fillText(`x: ${xLabel}    y: ${yLabel}${useLog ? " (log scale)" : ""}`, left, canvas.height - 8);
  Object.assign(canvas.dataset, { x: JSON.stringify([x0, x1]), y: JSON.stringify([y0, y1]), count: String(finite.length), log: String(useLog) });
  // Where each point was drawn (canvas pixels, run position), for small studies.
  canvas.dataset.pixels = finite.length <= 500 ? JSON.stringify(finite.map((i) => [px(xs[i]), py(ys[i]), i])) : "";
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

/** A table of each parameter's Spearman correlation with the metric, strongest first. */
export function importanceTable(axes, runsKept) {
  const metric = axes.find((a) => a.kind === "metric");
  const rows = axes
    .filter((a) => a.kind === "parameter")
    .map((a) => ({ key: a.key, rho: spearman(runsKept.map((i) => a.values[i]), runsKept.map((i) => metric.values[i])) }))
    .sort((a, b) => (Math.abs(b.rho) || 0) - (Math.abs(a.rho) || 0));
  const table = document.createElement("table");
  table.id = "importance-table";
  table.createCaption().textContent = `Parameter importance for ${metric.key}: Spearman rank correlation over ${runsKept.length} runs`;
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
