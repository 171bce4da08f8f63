// What every browser test file shares (not a test itself: node --test runs *.test.mjs): the server
// under test (BETWEENER_URL), REST calls to it, and the editor opened in Debian's chromium with its
// console errors collected.
import assert from 'node:assert/strict';
import { chromium } from 'playwright-core';

export const URL = (process.env.BETWEENER_URL ?? 'http://127.0.0.1:8765').replace(/\/$/, '');
const CHROMIUM = process.env.CHROMIUM ?? '/usr/bin/chromium';

/** A REST call to the server; asserts success and returns the JSON answer. */
export async function rest(path, init) {
  let response;
  for (let attempt = 0; !response; attempt++) {
    try {
      response = await fetch(URL + path, init);
    } catch (e) {
      // a kept-alive connection the server closed while idle: a GET may simply go again
      if (attempt > 0 || (init?.method ?? 'GET') !== 'GET') throw new Error(`${path}: ${e.cause?.message ?? e.message}`);
    }
  }
  assert.ok(response.ok, `${path}: ${response.status} ${await response.clone().text()}`);
  return response.json();
}

/** Chromium with the editor loaded and ready; `errors` collects its console errors and page errors. */
export async function openEditor(contextOptions = {}) {
  const browser = await chromium.launch({
    executablePath: CHROMIUM,
    headless: true,
    args: ['--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run', '--disable-background-networking',
      '--disable-component-update', '--disable-sync', '--use-angle=swiftshader', '--enable-unsafe-swiftshader'],
  });
  const context = await browser.newContext({ viewport: { width: 1400, height: 860 }, ...contextOptions });
  const page = await context.newPage();
  const errors = [];
  page.on('console', (m) => {
    if (m.type() === 'error') errors.push(`console: ${m.text()}`);
  });
  page.on('pageerror', (e) => errors.push(`pageerror: ${e.message}`));
  await page.goto(URL + '/');
  await page.waitForFunction(() => document.body.dataset.ready === 'true' && window.__betweener?.motion, null, { timeout: 60_000 });
  return { browser, page, errors };
}

/** The page position of frame `f` on the timeline's track (its keyframe marker) in a shot of `frames` frames. */
export async function timelineMarker(page, f, frames) {
  const track = await page.locator('[data-testid=timeline-track]').boundingBox();
  return { x: track.x + 10 + (f / (frames - 1)) * (track.width - 20), y: track.y + 19 };
}
