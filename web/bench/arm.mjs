// How smoothly the arm animates a big result: 20 s runs recorded at every step
// (20,001 samples plus the arm's points) of the paper's elbow (2-D, every
// default series) and the PUMA 560 (3-D, q, q_d, e and tau: all of its series
// would pass the answer's size limit), played for a few seconds at 1x. Prints
// the median and 95th percentile of the time between frames and of the work
// per frame (drawing the pose and moving every chart's cursor). A benchmark,
// not a test:
//
//   cargo run --release -- serve &           # then
//   node web/bench/arm.mjs http://127.0.0.1:8080 [seconds]

import { openPage } from "../tests/browser.mjs";

const [base = "http://127.0.0.1:8080", seconds = "4"] = process.argv.slice(2);
const { browser, page } = await openPage();
await page.goto(base + "/");
await page.waitForSelector("body[data-ready=true]");
const quantile = (xs, q) => [...xs].sort((a, b) => a - b)[Math.min(xs.length - 1, Math.floor(q * xs.length))];
for (const [name, series] of [["paper-case-3", null], ["puma560-ctc", ["q", "qd", "e", "tau"]]]) {
  await page.selectOption("#preset", name);
  await page.waitForFunction((n) => window.torquelab.loadedPreset?.name === n, name);
  await page.evaluate((chosen) => {
    const spec = window.torquelab.spec;
    spec.simulation.t_end = 20;
    spec.record.every = 1;
    spec.record.period = null;
    if (chosen) spec.record.series = chosen;
  }, series);
  await page.click("#run-button");
  await page.waitForFunction(() => window.torquelab.result?.series?.t?.length === 20001 && document.querySelector("#arm-view").dataset.sample === "0", null, { timeout: 120000 })
    .catch(async (e) => { throw new Error(`${name}: ${await page.textContent("#run-status")} (${e.message})`); });
  await page.click("#arm-play");
  await page.waitForTimeout(Number(seconds) * 1000);
  await page.click("#arm-play");
  const { frames, work, charts } = await page.evaluate(() => ({
    frames: window.torquelab.arm.frameTimes, work: window.torquelab.arm.frameWork, charts: window.torquelab.charts.length,
  }));
  console.log(
    `${name}: 20001 samples, ${charts} charts, ${frames.length} frames in ${seconds} s: ` +
      `between frames median ${quantile(frames, 0.5).toFixed(1)} ms, p95 ${quantile(frames, 0.95).toFixed(1)} ms; ` +
      `work per frame median ${quantile(work, 0.5).toFixed(1)} ms, p95 ${quantile(work, 0.95).toFixed(1)} ms`,
  );
}
await browser.close();
