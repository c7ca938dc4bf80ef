// How long the dashboard takes to chart a big result: a 20 s paper-case-3 run
// recorded at every 1 ms step (20,001 samples, every series), from the moment
// the API's answer has arrived to the charts on screen. A benchmark, not a test:
//
//   cargo run --release -- serve &           # then
//   node web/bench/charts.mjs http://127.0.0.1:8080 [repetitions]

import { openPage } from "../tests/browser.mjs";

const [base = "http://127.0.0.1:8080", reps = "5"] = process.argv.slice(2);
const { browser, page } = await openPage();
await page.goto(base + "/");
await page.waitForSelector("body[data-ready=true]");
// The page opens on paper-case-3-reproduced.
await page.waitForFunction(() => window.torquelab.spec?.controller?.acceleration_source === "desired");
await page.evaluate(() => (window.torquelab.spec.record.every = 1));
const times = [];
for (let k = 0; k < Number(reps); k++) {
  await page.evaluate(() => (window.torquelab.timing = null));
  await page.click("#run-button");
  const timing = await (await page.waitForFunction(() => window.torquelab.timing)).jsonValue();
  times.push(timing.ms);
  console.log(`${timing.samples} samples, ${timing.charts} charts: ${timing.ms.toFixed(0)} ms`);
}
times.sort((a, b) => a - b);
console.log(`median ${times[Math.floor(times.length / 2)].toFixed(0)} ms over ${times.length} runs`);
await browser.close();
