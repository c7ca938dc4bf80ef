// The dashboard against a server started with --api-token: the page asks for
// the token, starts once it is entered, and runs and follows jobs with it
// (by polling: EventSource cannot send an Authorization header).
//
//   node web/tests/dashboard-token.mjs http://127.0.0.1:PORT TOKEN SCREENSHOT_DIR

import { openPage } from "./browser.mjs";
import assert from "node:assert/strict";
import { mkdirSync } from "node:fs";

const [base, token, shots = "target/dashboard-screenshots"] = process.argv.slice(2);
mkdirSync(shots, { recursive: true });
const { browser, page } = await openPage();
try {
  await page.goto(base + "/");
  await page.locator("#run-status").filter({ hasText: /token/ }).waitFor();
  await page.fill("#token", token);
  await Promise.all([page.waitForNavigation(), page.dispatchEvent("#token", "change")]);
  await page.waitForSelector("body[data-ready=true]");
  await page.fill('[data-pointer="/simulation/t_end"]', "0.5");
  await page.dispatchEvent('[data-pointer="/simulation/t_end"]', "change");
  await page.click("#run-button");
  await page.waitForFunction(() => window.torquelab.result?.series?.t?.length === 51);
  await page.click("#tab-sweep");
  await page.selectOption(".param-mode", "list");
  await page.fill(".param-list", "4, 8");
  await page.click("#submit-sweep");
  await page.waitForFunction(() => document.querySelector("#sweep-progress").value === 100);
  await page.waitForSelector("#sweep-results tbody tr:nth-child(2)");
  assert.equal(await page.textContent("#sweep-percent"), "100% (2 of 2)");
  await page.screenshot({ path: `${shots}/token-sweep.png`, fullPage: true });
  console.log("dashboard with a token: all checks passed");
} catch (e) {
  await page.screenshot({ path: `${shots}/token-failure.png`, fullPage: true }).catch(() => {});
  console.error(e);
  process.exitCode = 1;
} finally {
  await browser.close();
}
