// Charts: uPlot time-series charts with a shared cursor, and two canvas plots
// for sweeps (a heatmap for two-parameter grids, a histogram otherwise).

import uPlot from "/vendor/uPlot.esm.js";

const COLOURS = ["#1f5fbf", "#d9480f", "#2b8a3e", "#862e9c", "#e67700", "#0b7285", "#c2255c", "#5c940d"];

export function colour(i) {
  return COLOURS[i % COLOURS.length];
}

/** Functions called with a chart whenever its cursor moves (the arm view follows it). */
export const cursorListeners = new Set();

/**
 * One chart: `t` against each of `lines` ({ label, values, dash, colour }), the
 * axes labelled `xLabel` and `yLabel`; with `log`, |y| on a log scale (zeros
 * left out). Returns the uPlot instance (its `.data` is what is drawn).
 */
export function timeChart(container, title, t, lines, { syncKey = "torquelab", xLabel = "t (s)", yLabel = "", log = false } = {}) {
  // A log scale spans whole decades from the largest |y| down to at most 12
  // decades below it and not below 1e-15 (uPlot's log axes end at 1e-16, and
  // cannot range nothing); smaller values are drawn at the bottom edge.
  const positive = log ? lines.flatMap((l) => (l.values ?? []).map(Math.abs).filter((v) => v > 0 && Number.isFinite(v))) : [];
  const top = positive.length ? positive.reduce((a, b) => Math.max(a, b)) : 0;
  log &&= top > 1e-14;
  const bottom = log ? Math.max(positive.reduce((a, b) => Math.min(a, b)), top * 1e-12, 1e-15) : 0;
  const decades = [Math.floor(Math.log10(bottom)), Math.max(Math.ceil(Math.log10(top)), Math.floor(Math.log10(bottom)) + 1)];
  const box = document.createElement("figure");
  box.className = "chart";
  const head = document.createElement("h3");
  const name = document.createElement("span");
  name.textContent = title;
  const png = document.createElement("button");
  png.type = "button";
  png.textContent = "PNG";
  png.setAttribute("aria-label", `Download ${title} as PNG`);
  head.append(name, png);
  box.append(head);
  container.append(box);
  const width = Math.max(240, Math.floor(box.clientWidth || 480));
  const magnitude = (values) => values.map((v) => (v == null || v === 0 ? null : Math.abs(v)));
  const opts = {
    title: "",
    width,
    height: 220,
    cursor: { sync: { key: syncKey, setSeries: true } },
    hooks: { setCursor: [(u) => cursorListeners.forEach((listener) => listener(u))] },
    scales: { x: { time: false }, y: log ? { distr: 3, range: () => decades.map((d) => 10 ** d) } : {} },
    axes: [{ label: xLabel }, { label: log ? `|${yLabel || "y"}|, log scale` : yLabel, size: 60 }],
    series: [
      { label: "t" },
      ...lines.map((l, i) => ({ label: l.label, stroke: l.colour ?? colour(i), dash: l.dash, width: 1.25 })),
    ],
  };
  lines = log ? lines.map((l) => ({ ...l, values: magnitude(l.values) })) : lines;
  const u = new uPlot(opts, [t, ...lines.map((l) => l.values)], box);
  u.title = title;
  // Follow the figure's width (a narrow screen, a resized window).
  new ResizeObserver(() => {
    const w = Math.max(240, Math.floor(box.clientWidth));
    if (Math.abs(w - u.width) > 4) u.setSize({ width: w, height: 220 });
  }).observe(box);
  png.addEventListener("click", () => download(`${title.replace(/\W+/g, "_")}.png`, u.ctx.canvas.toDataURL("image/png")));
  return u;
}

export function download(name, href) {
  const a = document.createElement("a");
  a.href = href;
  a.download = name;
  document.body.append(a);
  a.click();
  a.remove();
}

function ramp(f) {
  // Blue (low) to yellow (high).
  const r = Math.round(40 + 215 * f), g = Math.round(60 + 170 * f), b = Math.round(160 - 120 * f);
  return `rgb(${r},${g},${b})`;
}

function frame(canvas, title) {
  const ctx = canvas.getContext("2d");
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  ctx.fillStyle = "#1d2230";
  ctx.font = "13px system-ui, sans-serif";
  ctx.fillText(title, 10, 16);
  return ctx;
}

/**
 * A heatmap of `value(i, j)` over the grid `xs` by `ys`. With `onOpen`, a
 * click on a cell calls it with (i, j); the canvas's `data-grid` holds the
 * cells' geometry ({ left, top, width, height } of cell (0, 0) at the bottom
 * left, in canvas pixels; cell (i, j) is i widths right and j heights up), for tests.
 */
export function heatmap(canvas, { xs, ys, value, xLabel, yLabel, title, onOpen = null }) {
  const ctx = frame(canvas, title);
  const [left, top, w, h] = [70, 28, canvas.width - 160, canvas.height - 70];
  const cells = xs.flatMap((_, i) => ys.map((_, j) => value(i, j))).filter(Number.isFinite);
  const lo = Math.min(...cells), hi = Math.max(...cells);
  const cw = w / xs.length, ch = h / ys.length;
  xs.forEach((x, i) =>
    ys.forEach((y, j) => {
      const v = value(i, j);
      ctx.fillStyle = Number.isFinite(v) ? ramp(hi > lo ? (v - lo) / (hi - lo) : 0.5) : "#ccc";
      ctx.fillRect(left + i * cw, top + (ys.length - 1 - j) * ch, cw - 1, ch - 1);
    }),
  );
  ctx.fillStyle = "#1d2230";
  xs.forEach((x, i) => ctx.fillText(fmt(x), left + i * cw + 2, top + h + 14));
  ys.forEach((y, j) => ctx.fillText(fmt(y), 4, top + (ys.length - 1 - j) * ch + ch / 2));
  ctx.fillText(`x: ${xLabel}    y: ${yLabel}`, left, canvas.height - 8);
  for (let k = 0; k <= 10; k++) {
    ctx.fillStyle = ramp(k / 10);
    ctx.fillRect(left + w + 10, top + h - 20 - k * 12, 14, 12);
  }
  ctx.fillStyle = "#1d2230";
  ctx.fillText(fmt(hi), left + w + 28, top + h - 140);
  ctx.fillText(fmt(lo), left + w + 28, top + h - 20);
  canvas.dataset.grid = JSON.stringify({ left, top: top + (ys.length - 1) * ch, width: cw, height: ch });
  canvas.onclick = onOpen && ((e) => {
    const box = canvas.getBoundingClientRect();
    const cx = ((e.clientX - box.left) * canvas.width) / box.width, cy = ((e.clientY - box.top) * canvas.height) / box.height;
    const i = Math.floor((cx - left) / cw), j = ys.length - 1 - Math.floor((cy - top) / ch);
    if (i >= 0 && i < xs.length && j >= 0 && j < ys.length) onOpen(i, j);
  });
}

/** The p-quantile of sorted values, linear between order statistics (numpy's default). */
export function quantile(sorted, p) {
  if (sorted.length === 0) return NaN;
  const at = (sorted.length - 1) * p, k = Math.floor(at);
  return k + 1 < sorted.length ? sorted[k] + (at - k) * (sorted[k + 1] - sorted[k]) : sorted[k];
}

/** A histogram of `values` in `bins` bins, with five x ticks and the p50 and p95 marked. */
export function histogram(canvas, { values, bins = 20, title, unit = "" }) {
  const ctx = frame(canvas, title);
  const finite = values.filter(Number.isFinite).sort((a, b) => a - b);
  if (finite.length === 0) return { counts: [] };
  const lo = finite[0], hi = finite[finite.length - 1];
  const width = hi > lo ? (hi - lo) / bins : 1;
  const counts = new Array(bins).fill(0);
  for (const v of finite) counts[Math.min(bins - 1, Math.floor((v - lo) / width))]++;
  const [left, top, w, h] = [50, 28, canvas.width - 70, canvas.height - 60];
  const px = (v) => left + (hi > lo ? ((v - lo) / (hi - lo)) * w : w / 2);
  const most = Math.max(...counts);
  counts.forEach((c, k) => {
    ctx.fillStyle = colour(0);
    const bh = (c / most) * h;
    ctx.fillRect(left + (k * w) / bins, top + h - bh, w / bins - 2, bh);
  });
  ctx.fillStyle = "#1d2230";
  ctx.textAlign = "center";
  for (let k = 0; k <= 4; k++) {
    const v = lo + ((hi - lo) * k) / 4;
    ctx.fillRect(px(v), top + h, 1, 4);
    ctx.fillText(fmt(v), Math.min(Math.max(px(v), left + 20), left + w - 20), top + h + 16);
  }
  ctx.textAlign = "start";
  const p50 = quantile(finite, 0.5), p95 = quantile(finite, 0.95);
  for (const [name, v, c] of [["p50", p50, "#2b8a3e"], ["p95", p95, "#c2255c"]]) {
    ctx.strokeStyle = c;
    ctx.fillStyle = c;
    ctx.lineWidth = 2;
    ctx.setLineDash([5, 3]);
    ctx.beginPath();
    ctx.moveTo(px(v), top);
    ctx.lineTo(px(v), top + h);
    ctx.stroke();
    ctx.setLineDash([]);
    ctx.fillText(`${name} ${fmt(v)}`, Math.min(px(v) + 4, left + w - 90), top + (name === "p50" ? 24 : 38));
  }
  ctx.fillStyle = "#1d2230";
  ctx.fillText(`max count ${most}, ${finite.length} runs${unit ? `; x in ${unit}` : ""}`, left, top + 10);
  canvas.dataset.p50 = String(p50);
  canvas.dataset.p95 = String(p95);
  return { lo, hi, counts, p50, p95 };
}

/**
 * A scatter of `points` ({x, y}), with `front` (points, in order) drawn as a
 * line over them; y on a log scale when every y is positive. With `onOpen`,
 * a click within 8 px of a point calls it with the point's position in
 * `points`; the canvas's `data-pixels` holds where each point was drawn
 * ([x, y] in canvas pixels), for tests.
 */
export function scatter(canvas, { points, front, xLabel, yLabel, title, onOpen = null }) {
  const ctx = frame(canvas, title);
  const [left, top, w, h] = [70, 28, canvas.width - 90, canvas.height - 70];
  if (points.length === 0) return { points: 0 };
  const xs = points.map((p) => p.x), ys = points.map((p) => p.y);
  const log = ys.every((y) => y > 0);
  const fy = (y) => (log ? Math.log10(y) : y);
  const [x0, x1] = [Math.min(...xs), Math.max(...xs)];
  const [y0, y1] = [Math.min(...ys.map(fy)), Math.max(...ys.map(fy))];
  const px = (x) => left + (x1 > x0 ? ((x - x0) / (x1 - x0)) * w : w / 2);
  const py = (y) => top + h - (y1 > y0 ? ((fy(y) - y0) / (y1 - y0)) * h : h / 2);
  ctx.fillStyle = "#8a8f98";
  for (const p of points) ctx.fillRect(px(p.x) - 2, py(p.y) - 2, 4, 4);
  ctx.strokeStyle = colour(1);
  ctx.fillStyle = colour(1);
  ctx.lineWidth = 2;
  ctx.beginPath();
  front.forEach((p, i) => (i ? ctx.lineTo(px(p.x), py(p.y)) : ctx.moveTo(px(p.x), py(p.y))));
  ctx.stroke();
  for (const p of front) ctx.fillRect(px(p.x) - 3, py(p.y) - 3, 6, 6);
  ctx.fillStyle = "#1d2230";
  ctx.fillText(fmt(x0), left, top + h + 14);
  ctx.fillText(fmt(x1), left + w - 50, top + h + 14);
  ctx.fillText(fmt(log ? 10 ** y1 : y1), 4, top + 10);
  ctx.fillText(fmt(log ? 10 ** y0 : y0), 4, top + h);
  ctx.fillText(`x: ${xLabel}    y: ${yLabel}${log ? " (log)" : ""}    grey: feasible candidates, line: Pareto set`, left, canvas.height - 8);
  const drawn = points.map((p) => [px(p.x), py(p.y)]);
  canvas.dataset.pixels = JSON.stringify(drawn);
  canvas.onclick = onOpen && ((e) => {
    const box = canvas.getBoundingClientRect();
    const cx = ((e.clientX - box.left) * canvas.width) / box.width, cy = ((e.clientY - box.top) * canvas.height) / box.height;
    let best = null, bestDistance = 8;
    drawn.forEach(([x, y], i) => {
      const d = Math.hypot(x - cx, y - cy);
      if (d < bestDistance) [best, bestDistance] = [i, d];
    });
    if (best !== null) onOpen(best);
  });
  return { points: points.length, front: front.length };
}

export function fmt(x) {
  if (x === null || x === undefined || Number.isNaN(x)) return "–";
  if (!Number.isFinite(x)) return String(x);
  return Number(x).toPrecision(6);
}

/** Puts every chart's cursor at time `t` (charts zoomed away from t hide theirs). */
export function moveCursors(charts, t) {
  for (const u of charts) {
    const left = u.valToPos(t, "x");
    const inside = left >= 0 && left <= u.over.clientWidth;
    u.setCursor({ left: inside ? left : -10, top: inside ? u.over.clientHeight / 2 : -10 }, false, false);
  }
}
