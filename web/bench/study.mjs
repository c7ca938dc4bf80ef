// How long the Sweep view takes to draw a 20,000-run study: a Monte Carlo job
// of 20,000 short paper-case-3 runs (0.2 s, kp and kv drawn uniformly)
// is submitted through the API, then opened from the Jobs view. Prints the
// time to draw the parallel coordinates (every run's line over the two
// parameters and five metrics) and the time of the whole view (the run rows
// fetched, the table's first 500 rows, the histogram, parallel coordinates,
// scatter and importance). A benchmark, not a test:
//
//   cargo run --release -- serve &           # then
//   node web/bench/study.mjs http://127.0.0.1:8080 [runs]

import { openPage } from "../tests/browser.mjs";

const [base = "http://127.0.0.1:8080", count = "20000"] = process.argv.slice(2);
const base_spec = (await (await fetch(`${base}/v1/presets/paper-case-3`)).json()).spec;
base_spec.simulation.t_end = 0.2;
base_spec.record = { ...base_spec.record, every: 100, series: ["e"] };
const job = await (await fetch(`${base}/v1/jobs`, {
  method: "POST",
  headers: { "content-type": "application/json" },
  body: JSON.stringify({
    kind: "monte_carlo", base: base_spec, samples: Number(count), seed: 1, name: "study bench",
    parameters: [
      { pointer: "/controller/kp/0", distribution: { type: "uniform", low: 4, high: 12 } },
      { pointer: "/controller/kv/0", distribution: { type: "uniform", low: 5.5, high: 8 } },
    ],
  }),
})).json();
if (!job.id) throw new Error(`the job was refused: ${job.detail} ${JSON.stringify(job.errors?.slice(0, 3))}`);
const started = Date.now();
for (;;) {
  const view = await (await fetch(`${base}/v1/jobs/${job.id}?limit=1`)).json();
  if (view.progress.state !== "running" && view.progress.state !== "queued") break;
  await new Promise((r) => setTimeout(r, 1000));
}
console.log(`${count} runs done in ${((Date.now() - started) / 1000).toFixed(1)} s`);
const { browser, page } = await openPage();
await page.goto(base + "/");
await page.waitForSelector("body[data-ready=true]");
await page.click("#tab-jobs");
await page.waitForSelector("#jobs-list tbody tr");
const opened = Date.now();
await page.locator("#jobs-list tbody tr", { hasText: job.id }).locator("button").click();
await page.waitForFunction((n) => window.torquelab.studyTiming?.runs === n && document.querySelectorAll("#sweep-results tbody tr").length === Math.min(n, 500), Number(count), { timeout: 300000 });
const timing = await page.evaluate(() => window.torquelab.studyTiming);
await page.waitForFunction(() => new Promise((r) => requestAnimationFrame(() => r(true))));
console.log(`parallel coordinates of ${timing.runs} runs: ${timing.ms.toFixed(0)} ms; the whole view (fetch, table, plots) on screen: ${Date.now() - opened} ms`);
await browser.close();
