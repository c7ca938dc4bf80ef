// Headless Debian Chromium through playwright-core, with the flags this
// machine's closed network needs (no background connections, no QUIC).

import { chromium } from "playwright-core";

/** A browser and a 1280 x 900 page. */
export async function openPage() {
  const browser = await chromium.launch({
    executablePath: process.env.CHROMIUM ?? "/usr/bin/chromium",
    args: ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-quic",
      "--no-first-run", "--disable-component-update", "--disable-sync"],
  });
  const page = await browser.newPage({ viewport: { width: 1280, height: 900 } });
  return { browser, page };
}
