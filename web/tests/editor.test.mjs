// The editor in a real browser against a real server (BETWEENER_URL, bundled model):
// every interaction is real mouse and keyboard input; results are read back over REST.
import { after, before, test } from 'node:test';
import assert from 'node:assert/strict';
import { execFileSync } from 'node:child_process';
import { existsSync, mkdirSync, mkdtempSync, readFileSync, writeFileSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join } from 'node:path';
import { chromium } from 'playwright-core';
import validator from 'gltf-validator';

const URL = (process.env.BETWEENER_URL ?? 'http://127.0.0.1:8765').replace(/\/$/, '');
const CHROMIUM = process.env.CHROMIUM ?? '/usr/bin/chromium';
const PYTHON = process.env.BETWEENER_PYTHON ?? 'python3';
const SHOTS = process.env.BETWEENER_SCREENSHOTS;
const REPORT = process.env.BETWEENER_REPORT;
const HAND = 'Hand_L';

const figures = {};
const errors = [];
const work = mkdtempSync(join(tmpdir(), 'betweener-editor-'));
let browser;
let page;

async function rest(path, init) {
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

function findConstraint(project, frame, joint, kind) {
  return project.constraints.find((c) => c.frame === frame && c.joint === joint && c[kind] !== undefined);
}

before(async () => {
  browser = await chromium.launch({
    executablePath: CHROMIUM,
    headless: true,
    args: ['--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run', '--disable-background-networking',
      '--disable-component-update', '--disable-sync', '--use-angle=swiftshader', '--enable-unsafe-swiftshader'],
  });
  const context = await browser.newContext({ viewport: { width: 1400, height: 860 }, acceptDownloads: true });
  page = await context.newPage();
  page.on('console', (m) => {
    if (m.type() === 'error') errors.push(`console: ${m.text()}`);
  });
  page.on('pageerror', (e) => errors.push(`pageerror: ${e.message}`));
  await page.goto(URL + '/');
  await page.waitForFunction(() => document.body.dataset.ready === 'true' && window.__betweener?.motion, null, { timeout: 60_000 });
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

test('dragging a hand curve sphere makes a position constraint the motion meets', async () => {
  const frame = 12;
  // off the keyframe, so no gizmo is up: only the curves are in the way
  await page.keyboard.press('ArrowRight');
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
q = euler_to_quaternion(torch.tensor(d['euler'], dtype=torch.float64), d['order'])
c = torch.tensor(d['constraint'], dtype=torch.float64)
print(json.dumps({'dot': abs(float((q * c).sum()))}))
`, JSON.stringify({ euler: drop.euler, order: drop.order, constraint: c.rotation })], { encoding: 'utf8' });
  const { dot } = JSON.parse(check);
  assert.ok(dot > 0.99999, `the constraint is the dropped Euler triple in the server's convention (|q.q'| = ${dot})`);
  const curves = await rest(`/api/sessions/${s.id}/curves?joints=${HAND}`);
  const got = curves[HAND].euler[frame];
  const error = Math.max(...got.map((v, i) => Math.abs(v - drop.euler[i])));
  figures.graph_euler_error_rad = error;
  assert.ok(error < 0.5, `the regenerated Euler values at the frame are near the dropped ones (${error.toFixed(3)} rad)`);
  if (SHOTS) {
    await sharp();
    await page.locator('#graph').screenshot({ path: join(SHOTS, 'editor-graph.png') });
  }
});

test('on a keyframe, dragging the hand poses the arm by IK in one undo step', async () => {
  await page.keyboard.press('Home');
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
  await page.keyboard.press('Home');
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
  await page.keyboard.press('Home');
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
  await page.keyboard.press('Home');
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
  await page.keyboard.press('Home');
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

test('export GLB downloads a valid glTF 2.0 binary with an animation', async () => {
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
  // and the Khronos validator finds no errors in it
  const report = await validator.validateBytes(new Uint8Array(glb));
  figures.glb_validator = { errors: report.issues.numErrors, warnings: report.issues.numWarnings };
  assert.equal(report.issues.numErrors, 0, JSON.stringify(report.issues.messages.slice(0, 5)));
});

test('the view updates at 20 Hz or more during a several-second drag', async () => {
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
  assert.ok(figures.drag_fps >= 20, `frames drawn per second during the drag: ${figures.drag_fps.toFixed(1)}`);
  assert.ok(stats.motionsReceived >= 3, `regenerated motions arrived during the drag (${stats.motionsReceived})`);
  assert.ok(findConstraint((await session()).project, frame, 'Hand_R', 'position'));
});

test('timeline: play, loop, scrub and shot length', async () => {
  await page.keyboard.press('Home');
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
  await page.click('[data-testid=edit-take]');
  await page.waitForFunction((t) => window.__betweener.state.session.editing === t
    && window.__betweener.motion.positions.length === window.__betweener.state.session.project.frames, take);
  await settle();
  const s = await session();
  assert.equal(s.editing, take);
  assert.equal(s.project.frames, before.takes[take], 'the shot is as long as the take');
  assert.equal(s.project.constraints.length, 0);
  assert.match(await page.locator('[data-testid=editing-info]').textContent(), /Editing take/);
  assert.equal(await page.locator('[data-testid=stop-editing]').isEnabled(), true);
  const frame = 12;
  await page.keyboard.press('Home');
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
