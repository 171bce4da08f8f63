// The drag ghost in a real browser against a real server (BETWEENER_URL, bundled model): while a
// curve sphere is held, the dragged joint's curve and the pose as they were before the drag are
// shown faintly; on release they go. Real mouse input. Setup: browser.mjs.
import { after, before, test } from 'node:test';
import assert from 'node:assert/strict';
import { openEditor } from './browser.mjs';

let errors;
let browser;
let page;

const distance = (a, b) => Math.hypot(a[0] - b[0], a[1] - b[1], a[2] - b[2]);

/** Until every edit the page sent is answered and the result drawn. */
async function settle() {
  await page.waitForFunction(() => window.__betweener.idle, null, { timeout: 30_000 });
  await page.evaluate(() => new Promise((done) => requestAnimationFrame(() => requestAnimationFrame(done))));
}

before(async () => {
  ({ browser, page, errors } = await openEditor());
  await settle();
});

after(async () => {
  await browser?.close();
});

/** To frame `f` with the keyboard (Shift+Left: the first frame, then Right steps). */
async function goToFrame(f) {
  await page.click('[data-testid=frame-counter]'); // off any field: keys typed into one are not the editor's
  await page.keyboard.press('Shift+ArrowLeft');
  for (let i = 0; i < f; i++) await page.keyboard.press('ArrowRight');
  await settle();
  assert.equal(await page.evaluate(() => window.__betweener.state.frame), f);
}

test('a held curve sphere shows the motion before the drag until release', async () => {
  const joint = 'Hand_L';
  const frame = 14;
  // a press takes the current frame's sphere where it overlaps another (picking.ts, grabbed): on
  // frame 14 itself the press holds frame 14's, whatever path the model's hand takes
  await goToFrame(frame);
  const before = await page.evaluate(([j, f]) => {
    const b = window.__betweener;
    return { curve: b.state.curves[j].positions, pose: b.motion.positions[f], received: b.stats.motionsReceived };
  }, [joint, frame]);
  assert.equal(await page.evaluate(() => window.__betweener.ghostVisible), false, 'no ghost before a drag');

  const from = await page.evaluate(([j, f]) => window.__betweener.sphereScreen(j, f), [joint, frame]);
  assert.ok(from, `sphere ${joint}@${frame} is drawn`);
  await page.mouse.move(from.x, from.y);
  await page.mouse.down();
  for (let i = 1; i <= 10; i++) await page.mouse.move(from.x + 6 * i, from.y - 4 * i);
  // held: the regenerated motion arrives while the ghost stays as it was
  await page.waitForFunction((n) => window.__betweener.stats.motionsReceived > n, before.received, { timeout: 30_000 });
  await settle();
  const held = await page.evaluate(([j, f]) => {
    const b = window.__betweener;
    return { ghost: b.ghost, visible: b.ghostVisible, curve: b.state.curves[j].positions, pose: b.motion.positions[f], frame: b.state.frame };
  }, [joint, frame]);
  assert.equal(held.visible, true, 'the ghost is shown while the sphere is held');
  assert.equal(held.ghost.joint, joint);
  assert.equal(held.ghost.frame, frame);
  assert.equal(held.ghost.points, before.curve.length, 'a ghost point per frame of the curve');
  assert.equal(held.ghost.curve.length, before.curve.length);
  held.ghost.curve.forEach((p, f) => assert.ok(distance(p, before.curve[f]) < 1e-9, `ghost curve frame ${f} is the pre-drag one`));
  held.ghost.pose.forEach((p, j) => assert.ok(distance(p, before.pose[j]) < 1e-9, `ghost pose joint ${j} is the pre-drag one`));
  assert.ok(distance(held.curve[frame], before.curve[frame]) > 0.02, 'the motion itself moved under the drag');
  const shown = await page.evaluate(() => window.__betweener.renderInfo.calls);

  await page.mouse.up();
  await settle();
  assert.equal(await page.evaluate(() => window.__betweener.ghostVisible), false, 'the ghost goes on release');
  assert.equal(await page.evaluate(() => window.__betweener.ghost), null);
  const calls = await page.evaluate(() => window.__betweener.renderInfo.calls);
  assert.ok(calls < shown, `fewer draw calls without the ghost (${calls} < ${shown})`);
  assert.deepEqual(errors, []);
});

test('an IK drag of a hand on a keyframe shows the pose before the drag until release', async () => {
  const joint = 'Hand_L';
  const frame = 0; // the first keyframe: a drag of its sphere poses it by two-bone IK
  await goToFrame(frame);
  const hand = await page.evaluate((j) => window.__betweener.motion.joints.indexOf(j), joint);
  const before = await page.evaluate((f) => window.__betweener.motion.positions[f], frame);
  const from = await page.evaluate(([j, f]) => window.__betweener.sphereScreen(j, f), [joint, frame]);
  assert.ok(from, `sphere ${joint}@${frame} is drawn`);
  await page.mouse.move(from.x, from.y);
  await page.mouse.down();
  for (let i = 1; i <= 8; i++) await page.mouse.move(from.x - 5 * i, from.y - 3 * i);
  await settle();
  const held = await page.evaluate((f) => ({ ghost: window.__betweener.ghost, pose: window.__betweener.motion.positions[f] }), frame);
  assert.ok(held.ghost, 'the ghost is shown during the IK drag');
  assert.equal(held.ghost.frame, frame);
  held.ghost.pose.forEach((p, j) => assert.ok(distance(p, before[j]) < 1e-9, `ghost pose joint ${j} is the pre-drag one`));
  assert.ok(distance(held.pose[hand], before[hand]) > 0.02, 'the hand itself moved under the drag');
  await page.mouse.up();
  await settle();
  assert.equal(await page.evaluate(() => window.__betweener.ghostVisible), false, 'the ghost goes on release');
  assert.deepEqual(errors, []);
});
