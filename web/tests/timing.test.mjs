// Retiming on the timeline in a real browser against a real server (BETWEENER_URL, bundled model):
// keyframe markers dragged (one or several, Shift-click selects), the end marker dragged for the
// shot's length; real mouse input, results read back over REST. Setup: browser.mjs.
import { after, before, test } from 'node:test';
import assert from 'node:assert/strict';
import { openEditor, rest, timelineMarker } from './browser.mjs';

let errors;
let browser;
let page;

const sessionId = () => page.evaluate(() => window.__betweener.sessionId);
const session = async () => rest(`/api/sessions/${await sessionId()}`);
const keyFrames = (s) => s.project.keyframes.map((k) => k.frame);

/** Until the page shows the shot with these keyframes (its live edits answered, the project fetched). */
const shows = (keys, frames = null) => page.waitForFunction(([k, n]) => {
  const p = window.__betweener.state.session?.project;
  return window.__betweener.idle && p && JSON.stringify(p.keyframes.map((x) => x.frame)) === JSON.stringify(k)
    && (n === null || (p.frames === n && window.__betweener.motion.positions.length === n));
}, [keys, frames], { timeout: 30_000 });

/** The page position of frame `f`'s keyframe marker on the track. */
const marker = async (f) => timelineMarker(page, f, (await session()).project.frames);

/** A real drag: press at `from`, move in `steps` moves, release at `to`. */
async function drag(from, to, steps = 10) {
  await page.mouse.move(from.x, from.y);
  await page.mouse.down();
  for (let i = 1; i <= steps; i++) await page.mouse.move(from.x + ((to.x - from.x) * i) / steps, from.y + ((to.y - from.y) * i) / steps);
  await page.mouse.up();
}

async function undo() {
  await page.click('[data-testid=frame-counter]'); // keys typed into a field are not the editor's
  await page.keyboard.press('Control+z');
}

before(async () => {
  ({ browser, page, errors } = await openEditor());
  // two keys between the ends, set over REST; a reload resumes the session and shows them
  const sid = await sessionId();
  const rotations = (await session()).project.keyframes[0].rotations;
  for (const [f, z] of [[10, 0.3], [20, 0.7]]) {
    await rest(`/api/sessions/${sid}/keyframes/${f}`, { method: 'PUT', headers: { 'Content-Type': 'application/json' },
      body: JSON.stringify({ root_position: [0.1, 0.9, z], rotations }) });
  }
  await page.reload();
  await page.waitForFunction((id) => window.__betweener?.sessionId === id && window.__betweener.idle, sid);
  await shows([0, 10, 20, 29]);
});

after(async () => {
  await browser?.close();
});

test('dragging a keyframe marker retimes it: the motion regenerates, one undo step', async () => {
  const before = await session();
  const key = before.project.keyframes.find((k) => k.frame === 10);
  await drag(await marker(10), await marker(14));
  await shows([0, 14, 20, 29]);
  const s = await session();
  assert.deepEqual(keyFrames(s), [0, 14, 20, 29]);
  assert.deepEqual({ ...s.project.keyframes[1], frame: 10 }, key, 'the same pose, four frames later');
  const motion = await rest(`/api/sessions/${s.id}/motion`);
  assert.deepEqual(motion.root_positions[14], key.root_position, 'the regenerated motion passes the key at its new frame');
  await undo();
  await shows([0, 10, 20, 29]);
  assert.deepEqual((await session()).project, before.project, 'one undo step takes the whole drag back');
});

test('Shift-click selects several keyframes and a drag moves them together, one undo step', async () => {
  const before = await session();
  await page.keyboard.down('Shift');
  await page.mouse.click((await marker(10)).x, (await marker(10)).y);
  await page.mouse.click((await marker(20)).x, (await marker(20)).y);
  await page.keyboard.up('Shift');
  assert.deepEqual(keyFrames(await session()), [0, 10, 20, 29], 'selecting changes nothing');
  await drag(await marker(20), await marker(23));
  await shows([0, 13, 23, 29]);
  const s = await session();
  assert.deepEqual(s.project.keyframes.map((k) => k.root_position), before.project.keyframes.map((k) => k.root_position));
  await undo();
  await shows([0, 10, 20, 29]);
  assert.deepEqual((await session()).project, before.project, 'one undo step moves both back');
  assert.deepEqual(errors, []);
});

test('dragging the end marker sets the shot length, one undo step', async () => {
  const before = await session();
  await drag(await marker(29), await marker(17));
  await shows([0, 10, 17], 18);
  const s = await session();
  assert.equal(s.project.frames, 18);
  assert.deepEqual(s.project.keyframes.at(-1).root_position, before.project.keyframes.at(-1).root_position,
    'the last keyframe moved to the new last frame');
  await undo();
  await shows([0, 10, 20, 29], 30);
  assert.deepEqual((await session()).project, before.project, 'one undo step gives the length back');
  assert.deepEqual(errors, []);
});
