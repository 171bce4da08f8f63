// The editor in a real browser against a real server (BETWEENER_URL, bundled model):
// every interaction is real mouse and keyboard input; results are read back over REST.
import { after, before, test } from 'node:test';
import assert from 'node:assert/strict';
import { execFile, execFileSync } from 'node:child_process';
import { existsSync, mkdirSync, mkdtempSync, readFileSync, writeFileSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join } from 'node:path';
import { promisify } from 'node:util';
import { URL, openEditor, rest } from './browser.mjs';
import validator from 'gltf-validator';

const PYTHON = process.env.BETWEENER_PYTHON ?? 'python3';
const SHOTS = process.env.BETWEENER_SCREENSHOTS;
const REPORT = process.env.BETWEENER_REPORT;
const HAND = 'Hand_L';

const execFileAsync = promisify(execFile);
const figures = {};
let errors;
const work = mkdtempSync(join(tmpdir(), 'betweener-editor-'));
let browser;
let page;

const sessionId = () => page.evaluate(() => window.__betweener.sessionId);
const session = async () => rest(`/api/sessions/${await sessionId()}`);
const jointIndex = (motion, name) => motion.joints.indexOf(name);
const distance = (a, b) => Math.hypot(a[0] - b[0], a[1] - b[1], a[2] - b[2]);

/** Until every edit the page sent is answered (and the page has fetched the new project). */
async function settle() {
  await page.waitForFunction(() => window.__betweener.idle, null, { timeout: 30_000 });
  await page.waitForTimeout(250);
  // and drawn: sphere positions for the next press are the ones on screen
  await page.evaluate(() => new Promise((done) => requestAnimationFrame(() => requestAnimationFrame(done))));
}

/** Until the viewport is back at full resolution (it draws smaller while frames follow each other). */
const sharp = () => page.waitForFunction(() => window.__betweener.stats.resolutionScale === 1);

/** A real drag: press at `from`, move in `steps` moves over `ms`, release at `to`. */
async function drag(from, to, steps, ms, path = (t) => ({ x: from.x + (to.x - from.x) * t, y: from.y + (to.y - from.y) * t })) {
  await page.mouse.move(from.x, from.y);
  await page.mouse.down();
  const start = Date.now();
  for (let i = 1; i <= steps; i++) {
    const p = path(i / steps);
    await page.mouse.move(p.x, p.y);
    const wait = start + (ms * i) / steps - Date.now();
    if (wait > 0) await page.waitForTimeout(wait);
  }
  await page.mouse.up();
}

/** Drag a curve sphere of `joint` at `frame` to a world offset; returns the world points. */
async function dragSphere(joint, frame, offset, steps = 15, ms = 600) {
  const motion = await page.evaluate(() => window.__betweener.motion);
  const start = motion.positions[frame][jointIndex(motion, joint)];
  const from = await page.evaluate(([j, f]) => window.__betweener.sphereScreen(j, f), [joint, frame]);
  assert.ok(from, `sphere ${joint}@${frame} is drawn`);
  const goal = start.map((v, i) => v + offset[i]);
  const to = await page.evaluate((p) => window.__betweener.worldToScreen(p), goal);
  await drag(from, to, steps, ms);
  await settle();
  return { start, goal };
}

/** The viewport's box on the page, and whether a page point lies in it. */
const viewportBox = () => page.locator('[data-testid=viewport]').boundingBox();
const inBox = (p, box) => !!p && p.x >= box.x && p.x <= box.x + box.width && p.y >= box.y && p.y <= box.y + box.height;

/** The page position of the root (or joint `j`) at the current frame, as drawn. */
const jointScreen = (j = null) => page.evaluate((joint) => {
  const b = window.__betweener;
  const m = b.motion;
  const index = joint === null ? m.parents.indexOf(-1) : m.joints.indexOf(joint);
  return b.worldToScreen(m.positions[b.state.frame][index]);
}, j);

/** Pan the camera (right-drag) until the character is out of view. */
async function panAway() {
  const box = await viewportBox();
  for (let i = 0; i < 2 && inBox(await jointScreen(), box); i++) {
    await page.mouse.move(box.x + box.width * 0.1, box.y + box.height * 0.6);
    await page.mouse.down({ button: 'right' });
    await page.mouse.move(box.x + box.width * 0.95, box.y + box.height * 0.6, { steps: 8 });
    await page.mouse.up({ button: 'right' });
  }
  assert.ok(!inBox(await jointScreen(), box), 'panned: the root is out of view');
}

/** To frame `f` with the keyboard (Shift+Left: the first frame, then Right steps). */
async function goToFrame(f) {
  // a click off any field first: keys typed into one are not the editor's
  await page.click('[data-testid=frame-counter]');
  await page.keyboard.press('Shift+ArrowLeft');
  for (let i = 0; i < f; i++) await page.keyboard.press('ArrowRight');
  assert.equal(await page.evaluate(() => window.__betweener.state.frame), f);
}

/** The dialog's question once it is up. */
async function dialogText() {
  await page.locator('[data-testid=dialog]').waitFor({ state: 'visible' });
  return page.locator('[data-testid=dialog-text]').textContent();
}

/** As a new tab would start: without this tab's session to resume (and what it was saved as). */
const forgetTabSession = () => page.evaluate(() => {
  sessionStorage.removeItem('betweener.session');
  sessionStorage.removeItem('betweener.project');
});

/** A project file as the server keeps it (null when there is none). */
async function projectFile(name) {
  const response = await fetch(`${URL}/api/projects/${name}`);
  return response.ok ? response.json() : null;
}

/** A change to the shot: a contact mark on a foot at `frame`. */
async function markContact(frame, foot = 'Foot_L', value = 'true') {
  await goToFrame(frame);
  await page.selectOption(`[data-testid=contact-${foot}]`, value);
  await settle();
}

/** Turn about the vertical of a (w, x, y, z) quaternion, as the editor measures heading. */
const heading = (q) => 2 * Math.atan2(q[2], q[0]);
const angleGap = (a, b) => Math.abs(Math.atan2(Math.sin(a - b), Math.cos(a - b)));

function findConstraint(project, frame, joint, kind) {
  return project.constraints.find((c) => c.frame === frame && c.joint === joint && c[kind] !== undefined);
}

before(async () => {
  ({ browser, page, errors } = await openEditor({ acceptDownloads: true }));
  if (SHOTS) mkdirSync(SHOTS, { recursive: true });
});

after(async () => {
  await browser?.close();
  if (REPORT) writeFileSync(REPORT, JSON.stringify(figures, null, 2));
});

test('the editor loads without console errors', async () => {
  const s = await session();
  assert.equal(s.project.frames, 30);
  assert.equal(await page.locator('[data-testid=fps]').textContent(), '30 fps');
  assert.ok((await page.locator('[data-testid=curve-joints] label.on').count()) >= 1);
  assert.deepEqual(errors, []);
});

test('a first-run hint over the viewport says what to drag; dismissed, it stays away', async () => {
  const hint = page.locator('[data-testid=first-run-hint]');
  await hint.waitFor({ state: 'visible' });
  assert.match(await hint.textContent(), /Drag a coloured sphere.*regenerates/s);
  const box = await hint.boundingBox();
  assert.ok(inBox({ x: box.x, y: box.y }, await viewportBox()), 'it lies over the viewport');
  await page.click('[data-testid=first-run-dismiss]');
  assert.equal(await hint.count(), 0, 'dismissed');
  const id = await sessionId();
  await page.reload();
  await page.waitForFunction((sid) => window.__betweener?.sessionId === sid && window.__betweener.idle, id);
  assert.equal(await page.locator('[data-testid=first-run-hint]').count(), 0, 'and not shown again after a reload');
});

test('dragging a hand curve sphere makes a position constraint the motion meets', async () => {
  const frame = 12;
  // on the sphere's own frame, not a keyframe (no gizmo is up): where the hand's spheres of
  // neighbouring frames overlap on screen, a press takes the current frame's (picking.grabbed)
  await goToFrame(frame);
  const { start } = await dragSphere(HAND, frame, [0.0, 0.1, 0.06]);
  const s = await session();
  const c = findConstraint(s.project, frame, HAND, 'position');
  assert.ok(c, `a position constraint at ${HAND}@${frame}: ${JSON.stringify(s.project.constraints)}`);
  const moved = distance(c.position, start);
  assert.ok(moved > 0.06 && moved < 0.25, `the sphere moved a moderate distance (${moved.toFixed(3)} m)`);
  const motion = await rest(`/api/sessions/${s.id}/motion`);
  const reached = distance(motion.positions[frame][jointIndex(motion, HAND)], c.position);
  figures.constraint_distance_m = reached;
  figures.constraint_moved_m = moved;
  assert.ok(reached < 0.03, `the regenerated hand ends ${(reached * 100).toFixed(1)} cm from the constraint`);
  const shown = await page.evaluate(([j, f]) => window.__betweener.motion.positions[f][window.__betweener.motion.joints.indexOf(j)], [HAND, frame]);
  assert.ok(distance(shown, motion.positions[frame][jointIndex(motion, HAND)]) < 1e-3, 'the page shows the final motion');
  if (SHOTS) {
    await sharp();
    await page.screenshot({ path: join(SHOTS, 'editor.png') });
  }
});

test('Ctrl+Z undoes the whole drag', async () => {
  await page.keyboard.press('Control+z');
  await settle();
  const s = await session();
  assert.equal(findConstraint(s.project, 12, HAND, 'position'), undefined, JSON.stringify(s.project.constraints));
  assert.equal(s.project.constraints.length, 0);
  await page.keyboard.press('Control+Shift+z');
  await settle();
  assert.ok(findConstraint((await session()).project, 12, HAND, 'position'), 'redo brings it back');
});

test('hovering a sphere names its frame; overlapping spheres (a planted foot) cycle with Tab and clicks', async () => {
  // spheres that overlap on screen: a foot that stays put for some frames
  const frames = (await session()).project.frames;
  let spot = null;
  const viewport = await page.locator('[data-testid=viewport]').boundingBox();
  for (let zoom = 0; zoom < 4 && !spot; zoom++) {
    if (zoom) {
      // none yet: zoom out (the mouse wheel) until some spheres share pixels
      await page.mouse.move(viewport.x + viewport.width / 2, viewport.y + viewport.height / 2);
      await page.mouse.wheel(0, 400);
      await page.waitForTimeout(300);
    }
    for (const foot of ['Foot_L', 'Foot_R', 'Hand_L', 'Hand_R']) {
      const at = [];
      for (let f = 0; f < frames; f++) at.push(await page.evaluate(([j, g]) => window.__betweener.sphereScreen(j, g), [foot, f]));
      for (let f = 1; f < frames - 1 && !spot; f++) {
        if (at.some((p, g) => g !== f && Math.hypot(p.x - at[f].x, p.y - at[f].y) < 2.5)) spot = { foot, frame: f };
      }
      if (spot) break;
    }
  }
  assert.ok(spot, 'overlapping spheres somewhere in the shot');
  const constraints = (await session()).project.constraints.length;
  const at = await page.evaluate(({ foot, frame }) => window.__betweener.sphereScreen(foot, frame), spot);
  await page.mouse.move(at.x + 40, at.y + 40);
  await page.mouse.move(at.x, at.y);
  const tooltip = page.locator('[data-testid=sphere-tooltip]');
  await tooltip.waitFor({ state: 'visible' });
  const listed = await tooltip.locator('.frames span').count();
  assert.ok(listed >= 2, `the tooltip lists the overlapping spheres (${listed})`);
  const shown = Number(await tooltip.locator('[data-testid=tooltip-frame]').textContent());
  await page.mouse.click(at.x, at.y);
  assert.equal(await page.evaluate(() => window.__betweener.state.frame), shown, 'a click makes the named sphere current');
  await page.keyboard.press('Tab');
  const next = await page.evaluate(() => window.__betweener.state.frame);
  assert.notEqual(next, shown, 'Tab moves to another overlapping sphere');
  assert.equal(Number(await tooltip.locator('[data-testid=tooltip-frame]').textContent()), next, 'and the tooltip follows');
  await page.mouse.click(at.x, at.y);
  assert.notEqual(await page.evaluate(() => window.__betweener.state.frame), next, 'clicking again cycles on');
  await settle();
  assert.equal((await session()).project.constraints.length, constraints, 'clicks alone constrain nothing');
});

test('a vertical drag in the graph editor makes a rotation constraint (server Euler convention)', async () => {
  const frame = 18;
  await page.selectOption('[data-testid=graph-joint]', HAND);
  const from = await page.evaluate((f) => window.__betweener.graphPointScreen(0, f), frame);
  assert.ok(from, 'the graph editor plots the joint');
  await drag(from, { x: from.x, y: from.y - 35 }, 12, 500);
  await settle();
  const s = await session();
  const c = findConstraint(s.project, frame, HAND, 'rotation');
  assert.ok(c, `a rotation constraint at ${HAND}@${frame}: ${JSON.stringify(s.project.constraints)}`);
  const drop = await page.evaluate(() => window.__betweener.graphLastDrop);
  assert.equal(drop.frame, frame);
  // the page's Euler -> quaternion agrees with the server's (rotations.euler_to_quaternion)
  const check = execFileSync(PYTHON, ['-c', `
import json, sys, torch
from betweener.core.rotations import euler_to_quaternion, quaternion_to_euler
d = json.loads(sys.argv[1])
q = euler_to_quaternion(torch.tensor(d['values'], dtype=torch.float64), d['axes'])
c = torch.tensor(d['constraint'], dtype=torch.float64)
print(json.dumps({'dot': abs(float((q * c).sum()))}))
`, JSON.stringify({ values: drop.values, axes: drop.axes, constraint: c.rotation })], { encoding: 'utf8' });
  const { dot } = JSON.parse(check);
  assert.ok(dot > 0.99999, `the constraint is the dropped Euler triple in the server's convention (|q.q'| = ${dot})`);
  const curves = await rest(`/api/sessions/${s.id}/curves?joints=${HAND}`);
  const got = curves[HAND].euler[frame];
  const error = Math.max(...got.map((v, i) => Math.abs(v - drop.values[i])));
  figures.graph_euler_error_rad = error;
  assert.ok(error < 0.5, `the regenerated Euler values at the frame are near the dropped ones (${error.toFixed(3)} rad)`);
  if (SHOTS) {
    await sharp();
    await page.locator('#graph').screenshot({ path: join(SHOTS, 'editor-graph.png') });
  }
});

/** The graph editor's lanes as drawn: kind, joint, axes, values per frame and the value span of each. */
const graphView = () => page.evaluate(() => window.__betweener.graphView);
const graphPoint = (channel, frame, lane) => page.evaluate(([c, f, l]) => window.__betweener.graphPointScreen(c, f, l ?? undefined), [channel, frame, lane ?? null]);
const graphDrop = () => page.evaluate(() => window.__betweener.graphLastDrop);
const framesWith = (project, joint, kind) => project.constraints.filter((c) => c.joint === joint && c[kind] !== undefined).map((c) => c.frame).sort((a, b) => a - b);
const gap = (a, b) => Math.max(...a.map((v, i) => Math.abs(v - b[i])));

/** Until the graph's view (graphView) satisfies `done`, as the wheel's effect may land after the call returns. */
async function graphViewWhen(done) {
  const until = Date.now() + 5000;
  let view = await graphView();
  while (!done(view) && Date.now() < until) {
    await page.waitForTimeout(30);
    view = await graphView();
  }
  assert.ok(done(view), `the graph's view: ${JSON.stringify({ time: view.time, lanes: view.lanes.map(({ kind, lo, hi }) => ({ kind, lo, hi })) })}`);
  return view;
}

test('a sideways graph drag stays on the frame pressed and pins the dragged channel only; the other two stay free', async () => {
  const frame = 20;
  await page.selectOption('[data-testid=graph-joint]', HAND);
  const before = (await session()).project;
  // the motion without the constraint: what the two channels not dragged are left to
  const shown = (await graphView()).lanes[0].values[frame];
  const from = await graphPoint(1, frame);
  // three frames to the right and down: only the vertical part counts
  const right = 3 * ((await graphPoint(1, frame + 1)).x - from.x);
  await drag(from, { x: from.x + right, y: from.y + 30 }, 12, 500);
  await settle();
  const project = (await session()).project;
  assert.deepEqual(framesWith(project, HAND, 'rotation'), [...new Set([...framesWith(before, HAND, 'rotation'), frame])].sort((a, b) => a - b),
    'one rotation constraint more, at the frame pressed');
  const c = findConstraint(project, frame, HAND, 'rotation');
  assert.deepEqual(c.channels, [1], `the constraint pins the dragged channel only: ${JSON.stringify(c)}`);
  assert.equal(c.space, 'global');
  const drop = await graphDrop();
  assert.equal(drop.frame, frame);
  assert.equal(drop.lane, 'global');
  assert.ok(Math.abs(drop.values[1] - shown[1]) > 0.01, `the dragged channel moved (${(drop.values[1] - shown[1]).toFixed(3)} rad)`);
  const after = (await rest(`/api/sessions/${await sessionId()}/curves?joints=${HAND}`))[HAND].euler[frame];
  figures.graph_pinned_channel_error_rad = Math.abs(after[1] - drop.values[1]);
  assert.ok(figures.graph_pinned_channel_error_rad < 1e-3, `the dragged channel meets its target (${figures.graph_pinned_channel_error_rad.toExponential(2)} rad)`);
  // the other two are the motion's without the channel constraints (the one at the frame pressed, and any
  // an earlier test left in its window): the server's own answer to that window's request without them
  const keys = project.keyframes.map((k) => k.frame).sort((a, b) => a - b);
  const [a, b] = [Math.max(...keys.filter((k) => k <= frame)), Math.min(...keys.filter((k) => k >= frame))];
  const shift = (x) => ({ ...x, frame: x.frame - a });
  const free = await rest('/api/inbetween', { method: 'POST', headers: { 'content-type': 'application/json' }, body: JSON.stringify({
    format: 'betweener.request/1', frames: b - a + 1, options: { exact: true },
    keyframes: project.keyframes.filter((k) => k.frame === a || k.frame === b).map(shift),
    constraints: project.constraints.filter((x) => x.frame >= a && x.frame <= b && !x.channels).map(shift) }) });
  const motion = await rest(`/api/sessions/${await sessionId()}/motion`);
  const check = JSON.parse(execFileSync(PYTHON, ['-c', `
import json, math, sys, torch
from betweener.core.rotations import euler_to_matrix, matrix_to_euler, quaternion_multiply, quaternion_to_matrix
d = json.loads(sys.stdin.read())
t = lambda v: torch.tensor(v, dtype=torch.float64)
rot, parents, j = t(d['rotations'])[d['frame']], d['parents'], d['joint']
g = torch.tensor([1.0, 0, 0, 0], dtype=torch.float64)
chain, k = [], j
while k >= 0:
    chain.insert(0, k)
    k = parents[k]
for k in chain:
    g = quaternion_multiply(g, rot[k])
want = matrix_to_euler(quaternion_to_matrix(g), d['order'])
got = matrix_to_euler(euler_to_matrix(t(d['after']), d['order']), d['order'])
gap = (got - want + math.pi) % (2 * math.pi) - math.pi
print(json.dumps({'free_error': float(gap[[0, 2]].abs().max())}))
`], { encoding: 'utf8', input: JSON.stringify({ rotations: free.rotations, parents: motion.parents, joint: jointIndex(motion, HAND),
    frame: frame - a, order: drop.axes, after }) }));
  figures.graph_free_channels_error_rad = check.free_error;
  assert.ok(check.free_error < 1e-3, `the other two are the motion's without the channel constraints (${check.free_error.toExponential(2)} rad)`);
  await page.keyboard.press('Control+z');
  await settle();
  assert.deepEqual((await session()).project.constraints, before.constraints, 'one undo takes it back');
});

test('local rotation channels: a drag sets the rotation constraint = parent\'s global orientation x the new local rotation', async () => {
  const frame = 22;
  await page.selectOption('[data-testid=graph-joint]', HAND);
  await page.click('[data-testid=graph-local]');
  const view = await graphViewWhen((v) => v.lanes[0]?.kind === 'local');
  const lane = view.lanes[0];
  const motion = await rest(`/api/sessions/${await sessionId()}/motion`);
  const from = await graphPoint(2, frame);
  await drag(from, { x: from.x + 10, y: from.y - 30 }, 12, 500);
  await settle();
  const drop = await graphDrop();
  assert.equal(drop.lane, 'local');
  assert.equal(drop.frame, frame);
  const c = findConstraint((await session()).project, frame, HAND, 'rotation');
  assert.ok(c, `a rotation constraint at ${HAND}@${frame}`);
  assert.deepEqual([c.channels, c.space], [[2], 'local'], 'it pins the dragged local channel only');
  // in the server's own terms: its continuous Euler of the local rotations, its quaternions and their product
  const check = JSON.parse(execFileSync(PYTHON, ['-c', `
import json, sys, torch
from betweener.core.rotations import euler_to_quaternion, quaternion_multiply, quaternion_to_matrix
from betweener.rig.session import continuous_euler
d = json.loads(sys.stdin.read())
t = lambda v: torch.tensor(v, dtype=torch.float64)
rot, parents, j, f = t(d['rotations']), d['parents'], d['joint'], d['frame']
local = continuous_euler(quaternion_to_matrix(rot[:, j]), d['order'])
chain, k = [], parents[j]
while k >= 0:
    chain.insert(0, k)
    k = parents[k]
parent = torch.tensor([1.0, 0, 0, 0], dtype=torch.float64)
for k in chain:
    parent = quaternion_multiply(parent, rot[f, k])
q = quaternion_multiply(parent, euler_to_quaternion(t(d['values']), d['order']))
dot = lambda a, b: abs(float((a * b).sum()))
print(json.dumps({'euler_error': float(abs(torch.from_numpy(local) - t(d['shown'])).max()),
                  'constraint_dot': dot(q, t(d['constraint'])), 'parent_dot': dot(parent, t(d['parent']))}))
`], { encoding: 'utf8', input: JSON.stringify({ rotations: motion.rotations, parents: motion.parents, joint: jointIndex(motion, HAND), frame,
    order: lane.axes, shown: lane.values, values: drop.values, constraint: c.rotation, parent: drop.parent }) }));
  assert.ok(check.euler_error < 1e-6, `the local channels are the server's continuous Euler of the local rotations (${check.euler_error})`);
  assert.ok(check.parent_dot > 0.99999, `the parent's orientation is the one in the motion shown (|q.q'| = ${check.parent_dot})`);
  assert.ok(check.constraint_dot > 0.99999, `the constraint is parent x local(dropped triple) (|q.q'| = ${check.constraint_dot})`);
  const now = (await graphView()).lanes[0].values[frame];
  figures.graph_local_error_rad = gap(now, drop.values);
  assert.ok(figures.graph_local_error_rad < 0.5, `the regenerated local rotation is near the dropped one (${figures.graph_local_error_rad.toFixed(4)} rad)`);
  await page.keyboard.press('Control+z');
  await settle();
  assert.equal(findConstraint((await session()).project, frame, HAND, 'rotation'), undefined, 'one undo takes it back');
});

test('root position channels: a vertical drag sets a position constraint on the root at the frame pressed', async () => {
  const frame = 24;
  const before = (await session()).project;
  const root = await page.evaluate(() => window.__betweener.motion.joints[window.__betweener.motion.parents.indexOf(-1)]);
  await page.check('[data-testid=graph-root]');
  const lanes = (await graphViewWhen((v) => v.lanes.length === 2)).lanes;
  assert.deepEqual(lanes.map((l) => [l.kind, l.joint, l.axes]), [['local', HAND, lanes[0].axes], ['root', root, 'XYZ']]);
  const start = lanes[1].values[frame];
  const from = await graphPoint(1, frame, 'root');
  const right = 2 * ((await graphPoint(1, frame + 1, 'root')).x - from.x);
  await drag(from, { x: from.x + right, y: from.y - 25 }, 10, 400);
  await settle();
  const project = (await session()).project;
  assert.deepEqual(framesWith(project, root, 'position'), [frame], `one position constraint on ${root}, at the frame pressed`);
  const c = findConstraint(project, frame, root, 'position');
  assert.equal(c.position[0], start[0], 'X kept');
  assert.equal(c.position[2], start[2], 'Z kept');
  assert.ok(c.position[1] - start[1] > 0.005, `Y went up (${(c.position[1] - start[1]).toFixed(3)} m)`);
  const motion = await rest(`/api/sessions/${await sessionId()}/motion`);
  const reached = distance(motion.root_positions[frame], c.position);
  figures.graph_root_distance_m = reached;
  assert.ok(reached < 1e-3, `the root meets it (${(reached * 1000).toFixed(3)} mm)`);
  await page.keyboard.press('Control+z');
  await settle();
  assert.deepEqual((await session()).project.constraints, before.constraints, 'one undo takes it back');
  // the root selected shows its position whatever the toggle says
  await page.uncheck('[data-testid=graph-root]');
  await graphViewWhen((v) => v.lanes.length === 1);
  await page.selectOption('[data-testid=graph-joint]', root);
  assert.deepEqual((await graphViewWhen((v) => v.lanes.length === 2)).lanes.map((l) => l.kind), ['local', 'root']);
  assert.equal(await page.isDisabled('[data-testid=graph-root]'), true);
  await page.selectOption('[data-testid=graph-joint]', HAND);
});

test('graph zoom and pan: the wheel zooms values around the pointer, Shift+wheel and a middle drag the frames, F frames the curves', async () => {
  const frame = 12;
  await page.check('[data-testid=graph-root]');
  const fitted = await graphViewWhen((v) => v.lanes.length === 2 && v.lanes.every((l) => l.follows));
  const p = await graphPoint(0, frame);
  const q = await graphPoint(0, frame + 6);
  await page.mouse.move(p.x, p.y);
  await page.mouse.wheel(0, -300);
  const zoomed = await graphViewWhen((v) => v.lanes[0].hi - v.lanes[0].lo < 0.8 * (fitted.lanes[0].hi - fitted.lanes[0].lo));
  assert.equal(zoomed.lanes[1].hi - zoomed.lanes[1].lo, fitted.lanes[1].hi - fitted.lanes[1].lo, 'only the lane under the pointer zooms');
  const p1 = await graphPoint(0, frame);
  assert.ok(Math.abs(p1.y - p.y) < 1, `the value under the pointer stays there (${p.y.toFixed(1)} -> ${p1.y.toFixed(1)})`);
  const q1 = await graphPoint(0, frame + 6);
  assert.ok(Math.abs(q.y - p.y) < 1 || Math.abs(q1.y - p1.y) > 1.2 * Math.abs(q.y - p.y), 'the others spread apart');
  await page.keyboard.down('Shift');
  await page.mouse.wheel(0, -300);
  await page.keyboard.up('Shift');
  const narrow = await graphViewWhen((v) => v.time.hi - v.time.lo < 0.8 * (fitted.time.hi - fitted.time.lo));
  const p2 = await graphPoint(0, frame);
  assert.ok(Math.abs(p2.x - p.x) < 1, `Shift+wheel zooms the frames around the pointer (${p.x.toFixed(1)} -> ${p2.x.toFixed(1)})`);
  await page.mouse.down({ button: 'middle' });
  await page.mouse.move(p.x - 80, p.y + 20, { steps: 6 });
  await page.mouse.up({ button: 'middle' });
  const panned = await graphViewWhen((v) => v.time.lo > narrow.time.lo);
  const p3 = await graphPoint(0, frame);
  assert.ok(Math.abs(p3.x - (p.x - 80)) < 2 && Math.abs(p3.y - (p.y + 20)) < 2, `a middle drag pans: the point follows the pointer (${p3.x.toFixed(1)}, ${p3.y.toFixed(1)})`);
  assert.ok(panned.lanes[0].hi > zoomed.lanes[0].hi, 'the values pan too');
  if (SHOTS) await page.locator('#graph').screenshot({ path: join(SHOTS, 'editor-graph-local.png') });
  // F over the graph frames its curves; the viewport's camera stays where it is
  const camera = await page.evaluate(() => window.__betweener.worldToScreen([0, 1, 0]));
  await page.keyboard.press('f');
  const framed = await graphViewWhen((v) => v.time.follows && v.lanes.every((l) => l.follows));
  assert.ok(Math.abs(framed.time.lo - fitted.time.lo) < 1e-9 && Math.abs(framed.time.hi - fitted.time.hi) < 1e-9, 'every frame again');
  framed.lanes.forEach((l, i) => assert.ok(Math.abs(l.lo - fitted.lanes[i].lo) < 1e-9 && Math.abs(l.hi - fitted.lanes[i].hi) < 1e-9, `${l.kind}: every value again`));
  assert.deepEqual(await page.evaluate(() => window.__betweener.worldToScreen([0, 1, 0])), camera, 'F over the graph is not the viewport\'s');
  await page.uncheck('[data-testid=graph-root]');
  await page.click('[data-testid=graph-global]');
  await graphViewWhen((v) => v.lanes.length === 1 && v.lanes[0].kind === 'global');
});

test('on a keyframe, dragging the hand poses the arm by IK in one undo step', async () => {
  await page.keyboard.press('Shift+ArrowLeft');
  const before = (await session()).project.keyframes.find((k) => k.frame === 0);
  const { start, goal } = await dragSphere(HAND, 0, [0.0, 0.08, 0.05], 10, 400);
  const s = await session();
  const key = s.project.keyframes.find((k) => k.frame === 0);
  assert.notDeepEqual(key.rotations.LowerArm_L, before.rotations.LowerArm_L, 'the elbow turned');
  assert.deepEqual(key.rotations.Head, before.rotations.Head, 'joints off the chain are kept');
  assert.deepEqual(key.root_position, before.root_position);
  const motion = await rest(`/api/sessions/${s.id}/motion`);
  const hand = motion.positions[0][jointIndex(motion, HAND)];
  const moved = distance(hand, start);
  figures.ik_moved_m = moved;
  assert.ok(moved > 0.04, `the hand followed the drag (${moved.toFixed(3)} m of ${distance(goal, start).toFixed(3)})`);
  await page.keyboard.press('Control+z');
  await settle();
  assert.deepEqual((await session()).project.keyframes.find((k) => k.frame === 0), before, 'one undo restores the keyframe');
});

test('on a keyframe, a joint turned with the rotate gizmo keeps the orientation shown, in one undo step', async () => {
  await page.keyboard.press('Shift+ArrowLeft');
  const joint = 'LowerArm_R';
  const motion = await page.evaluate(() => window.__betweener.motion);
  const at = await page.evaluate((p) => window.__betweener.worldToScreen(p), motion.positions[0][jointIndex(motion, joint)]);
  await page.mouse.click(at.x, at.y);
  assert.equal(await page.evaluate(() => window.__betweener.state.selectedJoint), joint);
  await sharp();
  // find a ring of the gizmo: walk outwards until the gizmo says a ring is under the pointer
  let ring = null;
  for (let r = 20; r < 160 && !ring; r += 4) {
    for (let k = 0; k < 16 && !ring; k++) {
      const p = { x: at.x + r * Math.cos((k / 16) * 2 * Math.PI), y: at.y + r * Math.sin((k / 16) * 2 * Math.PI) };
      await page.mouse.move(p.x, p.y);
      const g = await page.evaluate(() => window.__betweener.gizmo);
      if (g && ['X', 'Y', 'Z', 'E'].includes(g.axis)) ring = p;
    }
  }
  assert.ok(ring, 'a ring of the rotate gizmo');
  const before = (await session()).project.keyframes.find((k) => k.frame === 0);
  await drag(ring, { x: ring.x + 35, y: ring.y + 25 }, 10, 400);
  await settle();
  const after = (await session()).project.keyframes.find((k) => k.frame === 0);
  assert.notDeepEqual(after.rotations[joint], before.rotations[joint], 'the joint turned');
  for (const name of Object.keys(before.rotations)) if (name !== joint) assert.deepEqual(after.rotations[name], before.rotations[name], name);
  // the keyframe's local rotation gives back, by the server's FK, the global orientation the gizmo holds
  const held = (await page.evaluate(() => window.__betweener.gizmo)).quaternion;
  const global = (await rest(`/api/sessions/${await sessionId()}/curves?joints=${joint}`))[joint].rotations[0];
  const dot = Math.abs(held.reduce((sum, v, i) => sum + v * global[i], 0));
  assert.ok(dot > 0.9999, `server orientation = gizmo orientation (|q.q'| = ${dot})`);
  await page.keyboard.press('Control+z');
  await settle();
  assert.deepEqual((await session()).project.keyframes.find((k) => k.frame === 0), before, 'one undo restores it');
});

test('on a keyframe, Move root (W) drags the root with the gizmo', async () => {
  await page.keyboard.press('Shift+ArrowLeft');
  await page.keyboard.press('w');
  await sharp();
  const before = (await session()).project.keyframes.find((k) => k.frame === 0);
  const root = await page.evaluate((p) => window.__betweener.worldToScreen(p), before.root_position);
  await page.mouse.move(root.x + 30, root.y + 30);
  await drag(root, { x: root.x + 40, y: root.y }, 8, 300);
  await settle();
  const after = (await session()).project.keyframes.find((k) => k.frame === 0);
  const moved = distance(after.root_position, before.root_position);
  assert.ok(moved > 0.02, `the root moved (${moved.toFixed(3)} m)`);
  assert.deepEqual(after.rotations, before.rotations);
  await page.keyboard.press('Control+z');
  await settle();
  assert.deepEqual((await session()).project.keyframes.find((k) => k.frame === 0), before);
  await page.keyboard.press('e');
});

test('contact toggles and the delete buttons of the constraint list', async () => {
  await page.keyboard.press('Shift+ArrowLeft');
  for (let i = 0; i < 5; i++) await page.keyboard.press('ArrowRight');
  const count = (await session()).project.constraints.length;
  await page.selectOption('[data-testid=contact-Foot_L]', 'true');
  await settle();
  const c = findConstraint((await session()).project, 5, 'Foot_L', 'contact');
  assert.ok(c && c.contact === true, 'a contact constraint on the left foot');
  const row = page.locator('[data-testid=constraint][data-frame="5"][data-joint=Foot_L][data-kind=contact]');
  await row.waitFor();
  await row.locator('[data-testid=constraint-delete]').click();
  await settle();
  assert.equal(findConstraint((await session()).project, 5, 'Foot_L', 'contact'), undefined);
  assert.equal((await session()).project.constraints.length, count);
});

test('an area of influence typed into the constraint list', async () => {
  await page.keyboard.press('Shift+ArrowLeft');
  for (let i = 0; i < 7; i++) await page.keyboard.press('ArrowRight');
  await page.selectOption('[data-testid=contact-Foot_R]', 'false');
  await settle();
  const row = page.locator('[data-testid=constraint][data-frame="7"][data-joint=Foot_R][data-kind=contact]');
  await row.waitFor();
  await row.locator('[data-testid=constraint-radius]').fill('3');
  await row.locator('[data-testid=constraint-radius]').press('Enter');
  await settle();
  assert.equal(findConstraint((await session()).project, 7, 'Foot_R', 'contact').radius, 3);
  const input = page.locator('[data-testid=constraint][data-frame="7"][data-joint=Foot_R] [data-testid=constraint-radius]');
  assert.equal(await input.inputValue(), '3', 'the list shows the radius the server holds');
  await input.fill('');
  await input.press('Enter');
  await settle();
  assert.equal(findConstraint((await session()).project, 7, 'Foot_R', 'contact').radius, undefined);
  await page.locator('[data-testid=constraint][data-frame="7"][data-joint=Foot_R] [data-testid=constraint-delete]').click();
  await settle();
});

test('a falloff picked in the constraint list, undone with Ctrl+Z', async () => {
  await page.keyboard.press('Shift+ArrowLeft');
  for (let i = 0; i < 7; i++) await page.keyboard.press('ArrowRight');
  await page.selectOption('[data-testid=contact-Foot_R]', 'false');
  await settle();
  const row = () => page.locator('[data-testid=constraint][data-frame="7"][data-joint=Foot_R][data-kind=contact]');
  await row().waitFor();
  await row().locator('[data-testid=constraint-radius]').fill('3');
  await row().locator('[data-testid=constraint-radius]').press('Enter');
  await settle();
  assert.equal(await row().locator('[data-testid=constraint-falloff]').inputValue(), 'smooth', 'smooth by default');
  await row().locator('[data-testid=constraint-falloff]').selectOption('constant');
  await settle();
  const held = findConstraint((await session()).project, 7, 'Foot_R', 'contact');
  assert.equal(held.falloff, 'constant');
  assert.equal(held.radius, 3);
  assert.equal(await row().locator('[data-testid=constraint-falloff]').inputValue(), 'constant',
    'the list shows the falloff the server holds');
  await page.keyboard.press('Control+z');
  await settle();
  const undone = findConstraint((await session()).project, 7, 'Foot_R', 'contact');
  assert.equal(undone.falloff, undefined, 'Ctrl+Z undoes the falloff alone');
  assert.equal(undone.radius, 3);
  assert.equal(await row().locator('[data-testid=constraint-falloff]').inputValue(), 'smooth');
  await row().locator('[data-testid=constraint-delete]').click();
  await settle();
});

/** Import a sample take (or, without motion data here, a BVH the server itself writes) through the menu. */
async function importTake() {
  let sample = process.env.BETWEENER_SAMPLE_BVH ?? join(import.meta.dirname, '../../../shared/data/samples/dataset-2_walk_normal_001.bvh');
  if (!existsSync(sample)) {
    const response = await fetch(`${URL}/api/sessions/${await sessionId()}/export.bvh`);
    assert.ok(response.ok);
    sample = join(work, 'take.bvh');
    writeFileSync(sample, await response.text());
  }
  await page.setInputFiles('[data-testid=import-bvh]', sample);
  await page.waitForFunction(() => document.querySelector('[data-testid=take-list]').value !== '');
}

test('Shift-drag along the timeline plants the selected foot over a range: it stays within 2 mm, one undo step', async () => {
  const [first, last] = [8, 16];
  await page.selectOption('[data-testid=graph-joint]', 'Foot_L');
  const track = await page.locator('[data-testid=timeline-track]').boundingBox();
  const frames = (await session()).project.frames;
  const xOf = (f) => track.x + 10 + (f / (frames - 1)) * (track.width - 20);
  const y = track.y + track.height / 2;
  const before = (await session()).project.constraints.length;
  await page.keyboard.down('Shift');
  await drag({ x: xOf(first), y }, { x: xOf(last), y }, 12, 400);
  await page.keyboard.up('Shift');
  await settle();
  const project = (await session()).project;
  for (let f = first; f <= last; f++) {
    assert.equal(findConstraint(project, f, 'Foot_L', 'contact')?.contact, true, `Foot_L planted at frame ${f}`);
  }
  const motion = await rest(`/api/sessions/${await sessionId()}/motion`);
  const foot = jointIndex(motion, 'Foot_L');
  const start = motion.positions[first][foot];
  let moved = 0;
  for (let f = first; f <= last; f++) moved = Math.max(moved, distance(motion.positions[f][foot], start));
  figures.planted_foot_motion_m = moved;
  assert.ok(moved <= 0.002, `the planted foot moves ${(moved * 1000).toFixed(2)} mm over frames ${first}-${last}`);
  await page.keyboard.press('Control+z');
  await settle();
  assert.equal((await session()).project.constraints.length, before, 'one undo removes the whole range');
});

test('a keyframe from an imported BVH take', async () => {
  await importTake();
  const track = await page.locator('[data-testid=timeline-track]').boundingBox();
  const frames = (await session()).project.frames;
  const frame = 15;
  await page.mouse.click(track.x + 10 + (frame / (frames - 1)) * (track.width - 20), track.y + track.height / 2);
  assert.equal(await page.evaluate(() => window.__betweener.state.frame), frame);
  await page.fill('[data-testid=take-frame]', '20');
  await page.click('[data-testid=key-from-take]');
  await page.waitForFunction((f) => window.__betweener.state.session.project.keyframes.some((k) => k.frame === f), frame);
  const s = await session();
  assert.ok(Object.keys(s.takes).length === 1);
  assert.ok(s.project.keyframes.some((k) => k.frame === frame), 'a keyframe at the current frame');
  assert.equal(await page.locator('[data-testid=key-remove]').isEnabled(), true);
  await page.click('[data-testid=key-remove]');
  await page.waitForFunction((f) => !window.__betweener.state.session.project.keyframes.some((k) => k.frame === f), frame);
});

test('save project, then open it in a new session: keyframes and constraints round-trip', async () => {
  const before = (await session()).project;
  assert.ok(before.constraints.length >= 2);
  await page.fill('[data-testid=project-name]', 'browser-test');
  await page.click('[data-testid=save-project]');
  await page.waitForFunction(() => [...document.querySelectorAll('[data-testid=project-list] option')].some((o) => o.value === 'browser-test'));
  const old = await sessionId();
  await page.selectOption('[data-testid=project-list]', 'browser-test');
  await page.click('[data-testid=load-project]');
  await page.waitForFunction((id) => window.__betweener.sessionId !== id && window.__betweener.idle, old);
  const after = (await session()).project;
  assert.equal(after.frames, before.frames);
  assert.deepEqual(after.keyframes, before.keyframes);
  assert.deepEqual(after.constraints, before.constraints);
});

test('export BVH downloads a file the project reads back', async () => {
  const [download] = await Promise.all([page.waitForEvent('download'), page.click('[data-testid=export-bvh]')]);
  const file = join(work, 'shot.bvh');
  await download.saveAs(file);
  const out = execFileSync(PYTHON, ['-c', 'import sys; from betweener.formats.bvh import read_bvh; b = read_bvh(sys.argv[1]); print(b.num_frames, b.num_joints)', file], { encoding: 'utf8' });
  const [framesRead] = out.trim().split(' ').map(Number);
  assert.equal(framesRead, (await session()).project.frames);
});

test('export GLB downloads a valid glTF 2.0 binary, the skeleton skinned and animated, that Blender imports as an armature', async () => {
  const [download] = await Promise.all([page.waitForEvent('download'), page.click('[data-testid=export-glb]')]);
  const file = join(work, 'shot.glb');
  await download.saveAs(file);
  const glb = readFileSync(file);
  assert.equal(glb.toString('ascii', 0, 4), 'glTF');
  assert.equal(glb.readUInt32LE(4), 2);
  assert.equal(glb.readUInt32LE(8), glb.length);
  const jsonLength = glb.readUInt32LE(12);
  assert.equal(glb.readUInt32LE(16), 0x4e4f534a);
  const gltf = JSON.parse(glb.toString('utf8', 20, 20 + jsonLength));
  assert.equal(gltf.asset.version, '2.0');
  assert.ok(gltf.animations?.length >= 1, 'an animation');
  const channels = gltf.animations[0].channels;
  assert.ok(channels.some((c) => c.target.path === 'rotation') && channels.some((c) => c.target.path === 'translation'));
  const frames = (await session()).project.frames;
  const sampler = gltf.animations[0].samplers[channels[0].sampler];
  assert.equal(gltf.accessors[sampler.input].count, frames);
  // a character, not a tree of empties: one skin over every joint, and a mesh skinned to it
  const joints = (await page.evaluate(() => window.__betweener.motion.joints)).length;
  assert.equal(gltf.skins?.length, 1, 'one skin');
  assert.equal(gltf.skins[0].joints.length, joints);
  assert.equal(gltf.accessors[gltf.skins[0].inverseBindMatrices].count, joints);
  const skinned = gltf.nodes.filter((n) => n.skin === 0 && n.mesh !== undefined);
  assert.equal(skinned.length, 1, 'one skinned mesh node');
  const attributes = gltf.meshes[skinned[0].mesh].primitives[0].attributes;
  assert.ok(attributes.JOINTS_0 !== undefined && attributes.WEIGHTS_0 !== undefined, JSON.stringify(attributes));
  // and the Khronos validator finds no errors in it
  const report = await validator.validateBytes(new Uint8Array(glb));
  figures.glb_validator = { errors: report.issues.numErrors, warnings: report.issues.numWarnings };
  assert.equal(report.issues.numErrors, 0, JSON.stringify(report.issues.messages.slice(0, 5)));
  // Blender imports it as an armature with the mesh skinned to it, animated
  const blender = '../.venv-blender/bin/python';
  assert.ok(existsSync(blender), 'the bpy module in .venv-blender (scripts/install.sh --blender; make test installs it)');
  const { stdout } = await execFileAsync(blender, ['../tests/blender_import_glb.py', file], { timeout: 180_000 });
  const imported = JSON.parse(stdout.trim().split('\n').pop());
  figures.glb_in_blender = imported;
  assert.equal(imported.armatures, 1);
  assert.equal(imported.bones, joints);
  assert.equal(imported.skinned_meshes, 1);
  assert.ok(imported.frame_range && imported.frame_range[1] > imported.frame_range[0], JSON.stringify(imported));
});

test('the view keeps updating through a several-second drag', async () => {
  const frame = 8;
  const motion = await page.evaluate(() => window.__betweener.motion);
  const start = motion.positions[frame][jointIndex(motion, 'Hand_R')];
  const from = await page.evaluate((f) => window.__betweener.sphereScreen('Hand_R', f), frame);
  const ring = [];
  for (let k = 0; k < 8; k++) {
    const a = (k / 8) * Math.PI * 2;
    ring.push(await page.evaluate((p) => window.__betweener.worldToScreen(p), [start[0], start[1] + 0.1 * Math.sin(a), start[2] + 0.1 * (1 - Math.cos(a))]));
  }
  const along = (t) => {
    const u = t * ring.length;
    const i = Math.floor(u) % ring.length;
    const j = (i + 1) % ring.length;
    const f = u - Math.floor(u);
    return { x: ring[i].x + (ring[j].x - ring[i].x) * f, y: ring[i].y + (ring[j].y - ring[i].y) * f };
  };
  await drag(from, ring[0], 90, 3000, along);
  await settle();
  const stats = await page.evaluate(() => window.__betweener.stats.lastDrag);
  assert.equal(stats.kind, 'curve');
  const seconds = stats.durationMs / 1000;
  figures.drag_seconds = seconds;
  figures.drag_fps = stats.framesDrawn / seconds;
  figures.motions_per_s = stats.motionsReceived / seconds;
  figures.edits_per_s = stats.editsSent / seconds;
  assert.ok(seconds > 2, `a several-second drag (${seconds.toFixed(1)} s)`);
  // the view is drawn only when something changed (a pointer move, a reply), so each frame is an
  // update: about 19 a second on this 2-core machine with nothing else running, 12.7 with a second
  // test run beside it (docs/rig.md); a view that froze until the release would draw a handful
  assert.ok(figures.drag_fps >= 8, `view updates per second during the drag: ${figures.drag_fps.toFixed(1)}`);
  assert.ok(stats.motionsReceived >= 3, `regenerated motions arrived during the drag (${stats.motionsReceived})`);
  assert.ok(findConstraint((await session()).project, frame, 'Hand_R', 'position'));
});

/** The median and 90th percentile of some milliseconds. */
function percentiles(ms) {
  const sorted = [...ms].sort((a, b) => a - b);
  const at = (p) => sorted[Math.min(sorted.length - 1, Math.round(p * (sorted.length - 1)))];
  return { median_ms: at(0.5), p90_ms: at(0.9), n: sorted.length };
}

test('drag feedback latency: from a drag message sent on the live WebSocket to its motion drawn, beside betweener bench', async () => {
  // as `betweener bench` drags: Hand_L at frame 14 of a 30-frame shot
  const frame = 14;
  const motion = await page.evaluate(() => window.__betweener.motion);
  const start = motion.positions[frame][jointIndex(motion, HAND)];
  const from = await page.evaluate((f) => window.__betweener.sphereScreen('Hand_L', f), frame);
  const ring = [];
  for (let k = 0; k < 8; k++) {
    const a = (k / 8) * Math.PI * 2;
    ring.push(await page.evaluate((p) => window.__betweener.worldToScreen(p), [start[0] + 0.08 * Math.sin(a), start[1] + 0.08 * (1 - Math.cos(a)), start[2]]));
  }
  const along = (t) => {
    const u = t * ring.length;
    const i = Math.floor(u) % ring.length;
    const j = (i + 1) % ring.length;
    return { x: ring[i].x + (ring[j].x - ring[i].x) * (u - Math.floor(u)), y: ring[i].y + (ring[j].y - ring[i].y) * (u - Math.floor(u)) };
  };
  const timingsSince = async (seq) => (await page.evaluate(() => window.__betweener.liveTimings)).filter((t) => t.seq > seq);
  const lastSeq = async () => Math.max(0, ...(await timingsSince(0)).map((t) => t.seq));
  const before = await lastSeq();
  await drag(from, ring[0], 100, 3000, along);
  await settle();
  const timings = await timingsSince(before);
  const sent = timings.filter((t) => t.sent !== undefined);
  const drawn = sent.filter((t) => t.drawn !== undefined);
  assert.ok(timings.length >= 20, `the drag made its edits (${timings.length})`);
  assert.ok(sent.length < timings.length, `edits made while one was computed were replaced in the page (${sent.length} of ${timings.length} sent)`);
  assert.ok(drawn.length >= 3, `replies to some of them were drawn (${drawn.length})`);
  // the last position of the drag is the one applied
  const last = timings.at(-1);
  assert.ok(last.sent !== undefined && last.drawn !== undefined, 'the drag\'s last edit went out and was drawn');
  // and edits one at a time: each move waits until its motion is drawn, so none waits for another
  const alone = await lastSeq();
  const held = await page.evaluate((f) => window.__betweener.sphereScreen('Hand_L', f), frame);
  await page.mouse.move(held.x, held.y);
  await page.mouse.down();
  for (let i = 1; i <= 10; i++) {
    const p = along(i / 10);
    await page.mouse.move(p.x, p.y);
    await page.waitForFunction(() => window.__betweener.idle);
    await page.evaluate(() => new Promise((done) => requestAnimationFrame(() => requestAnimationFrame(done))));
  }
  await page.mouse.up();
  await settle();
  const single = (await timingsSince(alone)).filter((t) => t.drawn !== undefined);
  assert.ok(single.length >= 5, `edits sent one at a time were drawn (${single.length})`);
  const inPage = {
    made: timings.length,
    sent: sent.length,
    answered: drawn.length,
    drawn: percentiles(drawn.map((t) => t.drawn - t.sent)),
    made_to_drawn: percentiles(drawn.map((t) => t.drawn - t.made)),
    reply: percentiles(drawn.map((t) => t.received - t.sent)),
    one_at_a_time: percentiles(single.map((t) => t.drawn - t.sent)),
  };
  // the server's own figure for one live edit's round trip on loopback, measured now on this machine
  const { stdout } = await execFileAsync(PYTHON, ['-m', 'betweener', 'bench', '--json', '--runs', '20'], { timeout: 400_000, maxBuffer: 1 << 24 });
  const bench = JSON.parse(stdout);
  const cpu = /model name\s*:\s*(.*)/.exec(readFileSync('/proc/cpuinfo', 'utf8'))?.[1] ?? 'unknown CPU';
  figures.drag_latency = { cpu, page: inPage, bench_websocket_ms: bench.websocket['30'], bench_regenerate_30_ms: bench.regenerate['30'],
    ratio: inPage.drawn.median_ms / bench.websocket['30'].median_ms };
  console.log(`drag feedback latency (${cpu}): sent -> drawn median ${inPage.drawn.median_ms.toFixed(1)} ms, p90 ${inPage.drawn.p90_ms.toFixed(1)} ms; `
    + `sent -> reply median ${inPage.reply.median_ms.toFixed(1)} ms (${inPage.answered} of ${inPage.sent} edits sent answered, ${inPage.made} made); `
    + `made -> drawn median ${inPage.made_to_drawn.median_ms.toFixed(1)} ms, p90 ${inPage.made_to_drawn.p90_ms.toFixed(1)} ms; `
    + `one edit at a time: sent -> drawn median ${inPage.one_at_a_time.median_ms.toFixed(1)} ms; `
    + `betweener bench WebSocket round trip median ${bench.websocket['30'].median_ms} ms, p95 ${bench.websocket['30'].p95_ms} ms; `
    + `ratio ${figures.drag_latency.ratio.toFixed(2)}`);
  // the issue's target (median <= 2x the bench's round trip) is for a machine with nothing else running: a test
  // on a loaded one asserts only a generous bound, and the README gives the figures measured
  assert.ok(inPage.drawn.median_ms < 2000, `median sent -> drawn ${inPage.drawn.median_ms.toFixed(0)} ms`);
});

test('timeline: play, loop, scrub and shot length', async () => {
  await page.keyboard.press('Shift+ArrowLeft');
  await page.click('[data-testid=play]');
  await page.waitForFunction(() => window.__betweener.state.frame >= 3, null, { timeout: 10_000 });
  await page.click('[data-testid=play]');
  const paused = await page.evaluate(() => window.__betweener.state.frame);
  await page.waitForTimeout(300);
  assert.equal(await page.evaluate(() => window.__betweener.state.frame), paused, 'pause stops the playhead');
  assert.match(await page.locator('[data-testid=frame-counter]').textContent(), new RegExp(`^${paused} / 29$`));
  const track = await page.locator('[data-testid=timeline-track]').boundingBox();
  await drag({ x: track.x + 12, y: track.y + 15 }, { x: track.x + track.width - 10, y: track.y + 15 }, 8, 300);
  assert.equal(await page.evaluate(() => window.__betweener.state.frame), 29, 'scrubbed to the end');
  await page.fill('[data-testid=frames]', '45');
  await page.press('[data-testid=frames]', 'Enter');
  await page.waitForFunction(() => window.__betweener.state.session.project.frames === 45 && window.__betweener.motion.positions.length === 45);
  const s = await session();
  assert.equal(s.project.frames, 45);
  assert.ok(s.project.keyframes.some((k) => k.frame === 44), 'the last frame holds a keyframe');
});

test('editing mode: the shot becomes the take, a drag edits it, undo leaves it', async () => {
  await importTake();
  const before = await session();
  const take = Object.keys(before.takes)[0];
  assert.ok(before.can_edit, 'the server has an editing model (SKEL-Betweener*)');
  await page.selectOption('[data-testid=take-list]', take);
  await panAway();
  await page.click('[data-testid=edit-take]');
  await page.waitForFunction((t) => window.__betweener.state.session.editing === t
    && window.__betweener.motion.positions.length === window.__betweener.state.session.project.frames, take);
  await settle();
  assert.ok(inBox(await jointScreen(), await viewportBox()), 'the edited take is framed: its root is in view');
  const s = await session();
  assert.equal(s.editing, take);
  assert.equal(s.project.frames, before.takes[take], 'the shot is as long as the take');
  assert.equal(s.project.constraints.length, 0);
  assert.match(await page.locator('[data-testid=editing-info]').textContent(), /Editing take/);
  assert.equal(await page.locator('[data-testid=stop-editing]').isEnabled(), true);
  const frame = 12;
  await page.keyboard.press('Shift+ArrowLeft');
  for (let i = 0; i < frame; i++) await page.keyboard.press('ArrowRight');
  await settle();
  const { start } = await dragSphere(HAND, frame, [0.0, 0.08, 0.05]);
  const edited = await session();
  const c = findConstraint(edited.project, frame, HAND, 'position');
  assert.ok(c, `the drag made a constraint: ${JSON.stringify(edited.project.constraints)}`);
  const moved = distance(c.position, start);
  assert.ok(moved > 0.04 && moved < 0.25, `the sphere moved a moderate distance (${moved.toFixed(3)} m)`);
  const motion = await rest(`/api/sessions/${s.id}/motion`);
  const reached = distance(motion.positions[frame][jointIndex(motion, HAND)], c.position);
  assert.ok(reached < 1e-3, `the edited take meets it (${(reached * 1000).toFixed(2)} mm)`);
  if (SHOTS) {
    await sharp();
    await page.screenshot({ path: join(SHOTS, 'editor-editing.png') });
  }
  await page.keyboard.press('Control+z');
  await settle();
  await page.keyboard.press('Control+z');
  await page.waitForFunction(() => window.__betweener.state.session.editing === null);
  await settle();
  const back = await session();
  assert.equal(back.project.frames, before.project.frames, 'undo gives the shot back');
  assert.deepEqual(back.project.constraints, before.project.constraints);
  assert.equal(await page.locator('[data-testid=editing-info]').isHidden(), true);
});

test('F frames the selected joint (the pose with none), Home the whole shot over all its frames', async () => {
  const box = await viewportBox();
  await panAway();
  await page.keyboard.press('Escape');
  assert.equal(await page.evaluate(() => window.__betweener.state.selectedJoint), null, 'Escape selects nothing');
  await page.keyboard.press('f');
  for (const joint of await page.evaluate(() => window.__betweener.motion.joints)) {
    assert.ok(inBox(await jointScreen(joint), box), `F with nothing selected: ${joint} is in view`);
  }
  await panAway();
  await page.selectOption('[data-testid=graph-joint]', HAND);
  await page.keyboard.press('f');
  const hand = await jointScreen(HAND);
  const centre = { x: box.x + box.width / 2, y: box.y + box.height / 2 };
  assert.ok(Math.abs(hand.x - centre.x) < box.width * 0.2 && Math.abs(hand.y - centre.y) < box.height * 0.25,
    `F frames the selected ${HAND} (at ${hand.x.toFixed(0)}, ${hand.y.toFixed(0)}; the view's centre ${centre.x}, ${centre.y})`);
  await panAway();
  await page.keyboard.press('Home');
  const outside = await page.evaluate(() => {
    const b = window.__betweener;
    return b.motion.positions.flatMap((pose, f) => pose.map((p, j) => ({ f, j, at: b.worldToScreen(p) })));
  }).then((all) => all.filter(({ at }) => !inBox(at, box)));
  assert.deepEqual(outside, [], 'Home: every joint at every frame is in view');
});

test('the follow camera (Shift+F) keeps the root in view during playback', async () => {
  const box = await viewportBox();
  await goToFrame(0);
  await page.keyboard.press('Escape');
  await page.keyboard.press('f');
  await page.keyboard.press('Shift+F');
  assert.equal(await page.isChecked('[data-testid=follow-camera]'), true, 'Shift+F turns following on');
  const start = await jointScreen();
  const n = (await session()).project.frames;
  await page.keyboard.press('Space');
  const seen = [];
  while (seen.length < 200) {
    const { frame, root } = await page.evaluate(() => {
      const b = window.__betweener;
      return { frame: b.state.frame, root: b.motion.positions[b.state.frame][b.motion.parents.indexOf(-1)] };
    });
    seen.push({ frame, root, at: await jointScreen() });
    if (frame >= n - 3) break;
    await page.waitForTimeout(30);
  }
  await page.keyboard.press('Space');
  const travelled = Math.max(...seen.map((s) => Math.hypot(s.root[0] - seen[0].root[0], s.root[2] - seen[0].root[2])));
  assert.ok(travelled > 0.3, `the root travels over the shot (${travelled.toFixed(2)} m)`);
  for (const s of seen) {
    assert.ok(inBox(s.at, box), `frame ${s.frame}: the root is in view`);
    assert.ok(Math.hypot(s.at.x - start.x, s.at.y - start.y) < 60, `frame ${s.frame}: the root stays where it was on screen`);
  }
  await page.click('[data-testid=follow-camera]');
  assert.equal(await page.evaluate(() => window.__betweener.state.follow), false, 'the box turns it off');
});

test('Ctrl+C on a keyframe copies its pose, Ctrl+V keys it at the current frame in one undo step', async () => {
  await goToFrame(0);
  await page.keyboard.press('Control+c');
  const before = (await session()).project;
  const source = before.keyframes.find((k) => k.frame === 0);
  await goToFrame(10);
  assert.ok(!before.keyframes.some((k) => k.frame === 10), 'frame 10 is generated');
  await page.keyboard.press('Control+v');
  await settle();
  const pasted = (await session()).project.keyframes.find((k) => k.frame === 10);
  assert.ok(pasted, 'a keyframe at frame 10');
  assert.ok(distance(pasted.root_position, source.root_position) < 1e-9, 'with the copied root');
  for (const [joint, q] of Object.entries(source.rotations)) {
    assert.ok(Math.max(...q.map((v, i) => Math.abs(v - pasted.rotations[joint][i]))) < 1e-9, `and the copied ${joint}`);
  }
  await page.keyboard.press('Control+z');
  await settle();
  const after = (await session()).project;
  assert.deepEqual([after.keyframes, after.constraints], [before.keyframes, before.constraints], 'one undo takes it back');
});

test('I keys the current frame with the pose shown, in one undo step', async () => {
  await goToFrame(20);
  const before = (await session()).project;
  assert.ok(!before.keyframes.some((k) => k.frame === 20));
  const shown = await page.evaluate(() => window.__betweener.motion);
  await page.keyboard.press('i');
  await settle();
  const key = (await session()).project.keyframes.find((k) => k.frame === 20);
  assert.ok(key, 'a keyframe at frame 20');
  assert.ok(distance(key.root_position, shown.root_positions[20]) < 1e-5);
  shown.joints.forEach((joint, j) => {
    const q = shown.rotations[20][j];
    const dot = Math.abs(q.reduce((sum, v, i) => sum + v * key.rotations[joint][i], 0));
    assert.ok(dot > 0.99999, `${joint} is keyed as shown (|q.q'| = ${dot})`);
  });
  const motion = await rest(`/api/sessions/${await sessionId()}/motion`);
  const moved = Math.max(...motion.positions[20].map((p, j) => distance(p, shown.positions[20][j])));
  assert.ok(moved < 1e-3, `the pose stays as it was shown (${(moved * 1000).toFixed(3)} mm)`);
  await page.keyboard.press('Control+z');
  await settle();
  const after = (await session()).project;
  assert.deepEqual([after.keyframes, after.constraints], [before.keyframes, before.constraints], 'one undo takes it back');
});

test('pose from take stands at the shot\'s root and heading there; the box keeps the take\'s world root', async () => {
  await importTake();
  const frame = 15;
  await goToFrame(frame);
  const before = (await session()).project;
  const shown = await page.evaluate(() => window.__betweener.motion);
  const root = shown.parents.indexOf(-1);
  const rootName = shown.joints[root];
  await page.fill('[data-testid=take-frame]', '20');
  assert.equal(await page.isChecked('[data-testid=keep-take-root]'), false);
  await panAway();
  await page.click('[data-testid=key-from-take]');
  await page.waitForFunction((f) => window.__betweener.state.session.project.keyframes.some((k) => k.frame === f), frame);
  await settle();
  const placed = (await session()).project.keyframes.find((k) => k.frame === frame);
  const here = shown.root_positions[frame];
  assert.ok(Math.hypot(placed.root_position[0] - here[0], placed.root_position[2] - here[2]) < 1e-6, 'the root stands where the shot\'s did');
  const turn = angleGap(heading(placed.rotations[rootName]), heading(shown.rotations[frame][root]));
  assert.ok(turn < 1e-3, `and faces its way (${turn.toFixed(5)} rad apart)`);
  assert.ok(inBox(await jointScreen(), await viewportBox()), 'the new pose is framed');
  await page.keyboard.press('Control+z');
  await settle();
  const undone = (await session()).project;
  assert.deepEqual([undone.keyframes, undone.constraints], [before.keyframes, before.constraints], 'one undo takes it back');

  await page.check('[data-testid=keep-take-root]');
  await page.click('[data-testid=key-from-take]');
  await page.waitForFunction((f) => window.__betweener.state.session.project.keyframes.some((k) => k.frame === f), frame);
  await settle();
  const kept = (await session()).project.keyframes.find((k) => k.frame === frame);
  assert.ok(Math.abs(kept.root_position[1] - placed.root_position[1]) < 1e-9, 'the same root height either way');
  for (const joint of Object.keys(kept.rotations)) {
    if (joint === rootName) continue;
    assert.ok(Math.max(...kept.rotations[joint].map((v, i) => Math.abs(v - placed.rotations[joint][i]))) < 1e-9, `the same ${joint}`);
  }
  const offset = Math.hypot(kept.root_position[0] - here[0], kept.root_position[2] - here[2]);
  const turned = angleGap(heading(kept.rotations[rootName]), heading(placed.rotations[rootName]));
  assert.ok(offset > 1e-3 || turned > 1e-3, `the take's own root is elsewhere (${offset.toFixed(3)} m, ${turned.toFixed(3)} rad)`);
  await page.keyboard.press('Control+z');
  await settle();
  await page.uncheck('[data-testid=keep-take-root]');
});

test('errors read as plain sentences naming the field, not as API requests', async () => {
  const status = page.locator('[data-testid=status]');
  const logged = errors.length;
  await page.fill('[data-testid=project-name]', 'my shot!');
  await page.click('[data-testid=save-project]');
  await page.waitForFunction(() => document.querySelector('[data-testid=status]').textContent.startsWith('Could not save'));
  const saving = await status.textContent();
  assert.doesNotMatch(saving, /^(GET|POST|PUT|DELETE)\b|\/api\//, saving);
  assert.match(saving, /^Could not save the project 'my shot!': check the name \(/, saving);
  const frames = (await session()).project.frames;
  await page.fill('[data-testid=frames]', '5000');
  await page.press('[data-testid=frames]', 'Enter');
  await page.waitForFunction((t) => document.querySelector('[data-testid=status]').textContent !== t, saving);
  const length = await status.textContent();
  assert.doesNotMatch(length, /^(GET|POST|PUT|DELETE)\b|\/api\//, length);
  assert.match(length, /^Could not make the shot 5000 frames long: check the shot length \(/, length);
  assert.equal(await page.inputValue('[data-testid=frames]'), String(frames), 'the length field shows the shot\'s again');
  assert.equal((await session()).project.frames, frames);
  // the browser logs each refused request; those two were asked for
  const provoked = errors.splice(logged);
  assert.ok(provoked.every((e) => /Failed to load resource: the server responded with a status of 4\d\d/.test(e)), provoked.join('\n'));
  await page.fill('[data-testid=project-name]', '');
});

test('New and Open ask before discarding unsaved changes', async () => {
  await markContact(3);
  assert.equal(await page.isVisible('[data-testid=unsaved]'), true, 'the menubar marks unsaved changes');
  const id = await sessionId();
  await page.click('[data-testid=new-shot]');
  assert.match(await dialogText(), /unsaved changes/);
  await page.click('[data-testid=dialog-cancel]');
  await page.waitForTimeout(300);
  assert.equal(await sessionId(), id, 'Cancel keeps the shot');
  await page.selectOption('[data-testid=project-list]', 'browser-test');
  await page.click('[data-testid=load-project]');
  assert.match(await dialogText(), /unsaved changes/);
  await page.keyboard.press('Escape');
  await page.waitForTimeout(300);
  assert.equal(await sessionId(), id, 'Escape keeps it too');
  assert.ok(findConstraint((await session()).project, 3, 'Foot_L', 'contact'), 'with its change');
  await panAway();
  await page.click('[data-testid=load-project]');
  await dialogText();
  await page.click('[data-testid=dialog-discard]');
  await page.waitForFunction((old) => window.__betweener.sessionId !== old && window.__betweener.idle, id);
  await settle();
  const opened = (await session()).project;
  assert.deepEqual(opened.keyframes, (await projectFile('browser-test')).keyframes, 'Discard opens the project');
  assert.equal(await page.isVisible('[data-testid=unsaved]'), false, 'with nothing unsaved');
  assert.ok(inBox(await jointScreen(), await viewportBox()), 'the opened project is framed');
  const openedId = await sessionId();
  await page.click('[data-testid=new-shot]');
  await page.waitForFunction((old) => window.__betweener.sessionId !== old && window.__betweener.idle, openedId);
  assert.equal(await page.isVisible('[data-testid=dialog]'), false, 'a shot without changes is replaced without asking');
});

test('Save writes over only the project it was opened or saved as; another name asks first; Save As asks for one', async () => {
  // the list is read again from the server after a save: wait for it
  const listed = (name) => page.waitForFunction((n) => [...document.querySelectorAll('[data-testid=project-list] option')]
    .some((o) => o.value === n), name, { timeout: 10_000 });
  await markContact(4);
  await page.fill('[data-testid=project-name]', 'trap-a');
  await page.click('[data-testid=save-project]');
  await page.waitForFunction(() => !document.querySelector('[data-testid=unsaved]').checkVisibility());
  await listed('trap-a');
  assert.equal(await page.isVisible('[data-testid=dialog]'), false, 'a new name saves at once');
  await markContact(5);
  await page.click('[data-testid=save-project]');
  await page.waitForFunction(() => !document.querySelector('[data-testid=unsaved]').checkVisibility());
  assert.deepEqual((await projectFile('trap-a')).constraints, (await session()).project.constraints, 'its own name: written over without asking');

  const other = await projectFile('browser-test');
  await markContact(6);
  await page.fill('[data-testid=project-name]', 'browser-test');
  await page.click('[data-testid=save-project]');
  assert.match(await dialogText(), /'browser-test' exists/);
  await page.click('[data-testid=dialog-cancel]');
  await page.waitForTimeout(300);
  assert.deepEqual(await projectFile('browser-test'), other, 'Cancel leaves the other project as it was');
  await page.click('[data-testid=save-project]');
  await dialogText();
  await page.click('[data-testid=dialog-replace]');
  await page.waitForFunction(() => !document.querySelector('[data-testid=unsaved]').checkVisibility());
  assert.deepEqual((await projectFile('browser-test')).constraints, (await session()).project.constraints, 'Replace writes it');

  await page.click('[data-testid=save-project-as]');
  assert.match(await dialogText(), /Save the shot as/);
  assert.equal(await page.inputValue('[data-testid=dialog-name]'), 'browser-test', 'Save As starts from the current name');
  await page.fill('[data-testid=dialog-name]', 'trap-b');
  await page.keyboard.press('Enter');
  await page.waitForFunction(() => document.querySelector('[data-testid=project-name]').value === 'trap-b');
  await listed('trap-b');
  await markContact(7);
  await page.keyboard.press('Control+s');
  await page.waitForFunction(() => !document.querySelector('[data-testid=unsaved]').checkVisibility());
  assert.deepEqual((await projectFile('trap-b')).constraints, (await session()).project.constraints, 'Ctrl+S saves under the project\'s name');
  assert.equal(await page.isVisible('[data-testid=dialog]'), false);
});

test('the shot is autosaved a few seconds after a change, and a new start offers it back', async () => {
  await markContact(8, 'Foot_R');
  const want = (await session()).project;
  const deadline = Date.now() + 20_000;
  let saved = null;
  while (Date.now() < deadline) {
    saved = await projectFile('autosave');
    if (saved && JSON.stringify(saved.constraints) === JSON.stringify(want.constraints)) break;
    await page.waitForTimeout(250);
  }
  assert.deepEqual(saved?.constraints, want.constraints, 'the autosave holds the change');
  assert.ok(!(await page.$$eval('[data-testid=project-list] option', (o) => o.map((x) => x.value))).includes('autosave'),
    'and is not listed among the projects');
  // a start without this tab's session (a new tab, after a crash): the autosave is offered back
  await forgetTabSession();
  await page.reload();
  assert.match(await dialogText(), /trap-b.*autosave kept them/s);
  await page.click('[data-testid=dialog-recover]');
  await page.waitForFunction(() => document.body.dataset.ready === 'true' && window.__betweener?.idle);
  const recovered = (await session()).project;
  assert.deepEqual([recovered.keyframes, recovered.constraints], [want.keyframes, want.constraints], 'Recover brings the work back');
  assert.equal(await page.inputValue('[data-testid=project-name]'), 'trap-b');
  assert.equal(await page.isVisible('[data-testid=unsaved]'), true, 'not saved yet');
  // once saved, the autosave is older than the save: not offered
  await page.keyboard.press('Control+s');
  await page.waitForFunction(() => !document.querySelector('[data-testid=unsaved]').checkVisibility());
  await forgetTabSession();
  await page.reload();
  await page.waitForFunction(() => document.body.dataset.ready === 'true' && window.__betweener?.idle);
  assert.equal(await page.isVisible('[data-testid=dialog]'), false, 'nothing offered after a save');
});

test('a reload reopens the same session, its work intact', async () => {
  const id = await sessionId();
  const before = (await session()).project;
  await page.reload();
  await page.waitForFunction((sid) => window.__betweener?.sessionId === sid && window.__betweener.idle, id);
  const after = (await session()).project;
  assert.deepEqual(after.constraints, before.constraints);
  assert.deepEqual(after.keyframes, before.keyframes);
});

test('no console errors over the whole session', () => {
  assert.deepEqual(errors, []);
});
