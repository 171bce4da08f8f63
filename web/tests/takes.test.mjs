// The take browser in a real browser against a real server (BETWEENER_URL, bundled model): a BVH
// take imported through the menu, its frame slider scrubbed with real mouse input, the preview's
// pose read back from the page's test hook; "Pose from take" keys the slider's frame. Setup:
// browser.mjs.
import { after, before, test } from 'node:test';
import assert from 'node:assert/strict';
import { existsSync, mkdirSync, mkdtempSync, writeFileSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join } from 'node:path';
import { URL, openEditor, rest, timelineMarker } from './browser.mjs';

const work = mkdtempSync(join(tmpdir(), 'betweener-takes-'));
const SHOTS = process.env.BETWEENER_SCREENSHOTS;
let errors;
let browser;
let page;

const sessionId = () => page.evaluate(() => window.__betweener.sessionId);
const session = async () => rest(`/api/sessions/${await sessionId()}`);
const preview = () => page.evaluate(() => window.__betweener.takePreview);

before(async () => {
  ({ browser, page, errors } = await openEditor());
});

after(async () => {
  await browser?.close();
});

/** Import a sample take (or, without motion data here, a BVH the server itself writes) through the menu. */
async function importTake() {
  let sample = process.env.BETWEENER_SAMPLE_BVH ?? join(import.meta.dirname, '../../../shared/data/samples/dataset-2_walk-turn-left_normal_001.bvh');
  if (!existsSync(sample)) {
    sample = join(work, 'take.bvh');
    writeFileSync(sample, await (await fetch(`${URL}/api/sessions/${await sessionId()}/export.bvh`)).text());
  }
  await page.setInputFiles('[data-testid=import-bvh]', sample);
  await page.waitForFunction(() => document.querySelector('[data-testid=take-list]').value !== '');
}

const distance = (a, b) => Math.hypot(a[0] - b[0], a[1] - b[1], a[2] - b[2]);

test('the take browser: scrubbing the slider previews the take\'s frames, Pose from take keys the one shown', async () => {
  await importTake();
  const take = await page.locator('[data-testid=take-list]').inputValue();
  const length = (await session()).takes[take];
  assert.ok(length >= 10, `the take has ${length} frames`);
  await page.waitForFunction(() => window.__betweener.takePreview?.frame === 0, null, { timeout: 30_000 });
  const first = await preview();
  assert.equal(first.take, take);

  // a real drag along the slider, from its left end to its right end
  await page.locator('[data-testid=take-slider]').scrollIntoViewIfNeeded();
  const box = await page.locator('[data-testid=take-slider]').boundingBox();
  const y = box.y + box.height / 2;
  const seen = [];
  await page.mouse.move(box.x + 2, y);
  await page.mouse.down();
  for (let i = 1; i <= 12; i++) {
    await page.mouse.move(box.x + 2 + ((box.width - 4) * i) / 12, y);
    await page.waitForTimeout(60);
    seen.push(await preview());
  }
  await page.mouse.move(box.x + box.width + 20, y);
  await page.mouse.up();
  const end = length - 1;
  await page.waitForFunction((n) => window.__betweener.takePreview?.frame === n, end, { timeout: 30_000 });
  const last = await preview();
  assert.equal(await page.locator('[data-testid=take-frame]').inputValue(), String(end), 'the frame box follows the slider');
  assert.ok(new Set(seen.map((p) => p.frame)).size >= 3, `frames previewed while scrubbing: ${seen.map((p) => p.frame)}`);
  const moved = Math.max(distance(first.root, last.root), distance(first.hand, last.hand));
  assert.ok(moved > 0.01, `the pose changed with the frame (root ${first.root} -> ${last.root}, hand ${first.hand} -> ${last.hand})`);

  // the preview is the server's pose of that frame (its root where the take has it)
  const sid = await sessionId();
  const pose = await rest(`/api/sessions/${sid}/takes/${encodeURIComponent(take)}/frames/${end}`);
  assert.ok(distance(pose.root_position, last.root) < 1e-9, 'the preview shows the frame the server reads');

  // back to a middle frame with a click, then "Pose from take" keys that frame (at the shot's root)
  await page.mouse.click(box.x + 2 + (box.width - 4) * 0.5, y);
  await page.waitForFunction((n) => {
    const p = window.__betweener.takePreview;
    return p && p.frame > 0 && p.frame < n;
  }, end, { timeout: 30_000 });
  const middle = (await preview()).frame;
  assert.equal(await page.locator('[data-testid=take-slider]').inputValue(), String(middle));
  const frameOf = await page.evaluate(() => window.__betweener.state.frame);
  await page.click('[data-testid=key-from-take]');
  const taken = await rest(`/api/sessions/${sid}/takes/${encodeURIComponent(take)}/frames/${middle}`);
  await page.waitForFunction(() => window.__betweener.idle, null, { timeout: 30_000 });
  let key;
  for (let i = 0; i < 100 && !key; i++) {
    const s = await session();
    const k = s.project.keyframes.find((x) => x.frame === frameOf);
    if (k && s.can_undo) key = k;
    else await page.waitForTimeout(100);
  }
  assert.ok(key, 'a keyframe at the current frame');
  const root = (await page.evaluate(() => window.__betweener.state.info.joints))[0];
  for (const [joint, q] of Object.entries(taken.rotations)) {
    if (joint === root) continue; // turned to the shot's heading
    const dot = Math.abs(q.reduce((sum, c, n) => sum + c * key.rotations[joint][n], 0));
    assert.ok(dot > 1 - 1e-9, `${joint}: the key has the slider's frame (${middle})`);
  }
  assert.deepEqual(errors, []);
});

test('blocking: a key from the take at frame 12, retimed to 18 on the timeline (docs/editor-takes.png)', async () => {
  const frames = (await session()).project.frames;
  await page.mouse.click((await timelineMarker(page, 12, frames)).x, (await timelineMarker(page, 12, frames)).y + 6);
  await page.waitForFunction(() => window.__betweener.state.frame === 12);
  await page.click('[data-testid=key-from-take]');
  const keyed = (k) => page.waitForFunction((want) => window.__betweener.idle
    && window.__betweener.state.session?.project.keyframes.some((x) => x.frame === want), k, { timeout: 30_000 });
  await keyed(12);
  const from = await timelineMarker(page, 12, frames);
  const to = await timelineMarker(page, 18, frames);
  await page.mouse.move(from.x, from.y);
  await page.mouse.down();
  for (let i = 1; i <= 10; i++) await page.mouse.move(from.x + ((to.x - from.x) * i) / 10, from.y);
  await page.mouse.up();
  await keyed(18);
  const keys = (await session()).project.keyframes.map((k) => k.frame);
  assert.ok(keys.includes(18) && !keys.includes(12), `the key moved from 12 to 18: ${keys}`);
  if (SHOTS) {
    mkdirSync(SHOTS, { recursive: true });
    const dismiss = page.locator('[data-testid=first-run-dismiss]');
    if (await dismiss.isVisible()) await dismiss.click();
    await page.waitForTimeout(400); // the view back at full resolution after the drag
    await page.screenshot({ path: join(SHOTS, 'editor-takes.png') });
  }
  assert.deepEqual(errors, []);
});
