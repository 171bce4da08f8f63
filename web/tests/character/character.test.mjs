// The editor animating a character (issue 19): the server runs with --character (a Mixamo-named
// skeleton, tests/data/mixamo_tpose.bvh, tests/test_editor.py); the page draws its skeleton,
// a drag on its hand is met on its own bones, and both exports are its own: a BVH in the file's
// layout, and a skinned GLB that the Khronos validator passes and Blender imports as an armature.
import { after, before, test } from 'node:test';
import assert from 'node:assert/strict';
import { execFile } from 'node:child_process';
import { existsSync, mkdtempSync, readFileSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join } from 'node:path';
import { promisify } from 'node:util';
import validator from 'gltf-validator';
import { openEditor, rest, timelineMarker } from '../browser.mjs';

const SHOTS = process.env.BETWEENER_SCREENSHOTS;
const HAND = 'mixamorig:LeftHand';
const execFileAsync = promisify(execFile);
const work = mkdtempSync(join(tmpdir(), 'betweener-character-'));
let browser;
let page;
let errors;

const sessionId = () => page.evaluate(() => window.__betweener.sessionId);
const settle = async () => {
  await page.waitForFunction(() => window.__betweener.idle, null, { timeout: 30_000 });
  await page.evaluate(() => new Promise((done) => requestAnimationFrame(() => requestAnimationFrame(done))));
};

/** Go to `frame` (between the keys: on a key the rotate gizmo sits over the hand), drag `bone`'s
 * curve sphere there by `offset` (m, world) with real mouse input, and wait for the answer. */
async function dragSphere(bone, frame, offset) {
  const mark = await timelineMarker(page, frame, 30);
  await page.mouse.click(mark.x, mark.y);
  await page.waitForFunction((f) => window.__betweener.state.frame === f, frame);
  const motion = await page.evaluate(() => window.__betweener.motion);
  const start = motion.positions[frame][motion.joints.indexOf(bone)];
  const from = await page.evaluate(([b, f]) => window.__betweener.sphereScreen(b, f), [bone, frame]);
  assert.ok(from, `the ${bone} sphere at frame ${frame} is drawn`);
  const to = await page.evaluate((p) => window.__betweener.worldToScreen(p), start.map((v, i) => v + offset[i]));
  await page.mouse.move(from.x, from.y);
  await page.mouse.down();
  for (let i = 1; i <= 12; i++) await page.mouse.move(from.x + ((to.x - from.x) * i) / 12, from.y + ((to.y - from.y) * i) / 12);
  await page.mouse.up();
  await settle();
  return start;
}

before(async () => {
  ({ browser, page, errors } = await openEditor());
});

after(async () => {
  await browser?.close();
});

test('the editor draws the character the server animates, its hands and feet on the curves', async () => {
  const info = await rest('/api/info');
  assert.equal(info.character.mapping.Hand_L, HAND);
  const shown = await page.evaluate(() => ({ joints: window.__betweener.motion.joints, curves: window.__betweener.state.curveJoints }));
  assert.deepEqual(shown.joints, info.joints, 'the motion is on the character\'s bones');
  assert.equal(shown.joints.length, 65);
  assert.deepEqual(shown.curves, ['Hand_L', 'Hand_R', 'Foot_L', 'Foot_R'].map((j) => info.character.mapping[j]));
  assert.deepEqual(errors, []);
});

test('dragging the character\'s hand makes a constraint on its own bone, met exactly', async () => {
  const frame = 14;
  const start = await dragSphere(HAND, frame, [0.15, 0.2, 0]);
  const j = (await page.evaluate(() => window.__betweener.motion)).joints.indexOf(HAND);
  const project = (await rest(`/api/sessions/${await sessionId()}`)).project;
  const c = project.constraints.find((x) => x.joint === HAND && x.frame === frame && x.position);
  assert.ok(c, `a position constraint on ${HAND} at frame ${frame}: ${JSON.stringify(project.constraints)}`);
  const after = await rest(`/api/sessions/${await sessionId()}/motion`);
  const at = after.positions[frame][j];
  const error = Math.hypot(at[0] - c.position[0], at[1] - c.position[1], at[2] - c.position[2]);
  assert.ok(error < 1e-3, `the hand meets its constraint (${(error * 1000).toFixed(3)} mm)`);
  assert.ok(Math.hypot(at[0] - start[0], at[1] - start[1], at[2] - start[2]) > 0.1, 'and it moved');
  if (SHOTS) await page.screenshot({ path: join(SHOTS, 'editor-character.png') });
});

test('export BVH writes the character\'s own file: its bones, layout and frames', async () => {
  const [download] = await Promise.all([page.waitForEvent('download'), page.click('[data-testid=export-bvh]')]);
  const file = join(work, 'shot.bvh');
  await download.saveAs(file);
  const text = readFileSync(file, 'utf8');
  const source = readFileSync('../tests/data/mixamo_tpose.bvh', 'utf8');
  const hierarchy = (t) => t.slice(0, t.indexOf('MOTION')).split(/\s+/).filter((w) => !/^-?[\d.e+-]+$/.test(w));
  assert.deepEqual(hierarchy(text), hierarchy(source), 'the same hierarchy and channels as the character\'s file');
  const frames = Number(/Frames:\s*(\d+)/.exec(text)[1]);
  assert.equal(frames, (await rest(`/api/sessions/${await sessionId()}`)).project.frames);
});

test('export GLB: the character skinned and animated, valid glTF, an armature in Blender', async () => {
  const [download] = await Promise.all([page.waitForEvent('download'), page.click('[data-testid=export-glb]')]);
  const file = join(work, 'shot.glb');
  await download.saveAs(file);
  const glb = readFileSync(file);
  const gltf = JSON.parse(glb.toString('utf8', 20, 20 + glb.readUInt32LE(12)));
  const joints = await page.evaluate(() => window.__betweener.motion.joints);
  assert.equal(gltf.skins?.length, 1);
  assert.deepEqual(gltf.skins[0].joints.map((n) => gltf.nodes[n].name), joints, 'one bone per character bone, by its name');
  const report = await validator.validateBytes(new Uint8Array(glb));
  assert.equal(report.issues.numErrors, 0, JSON.stringify(report.issues.messages.slice(0, 5)));
  const blender = '../.venv-blender/bin/python';
  assert.ok(existsSync(blender), 'the bpy module in .venv-blender (make test installs it)');
  const { stdout } = await execFileAsync(blender, ['../tests/blender_import_glb.py', file], { timeout: 180_000 });
  const imported = JSON.parse(stdout.trim().split('\n').pop());
  assert.equal(imported.armatures, 1);
  assert.equal(imported.bones, joints.length);
  assert.equal(imported.skinned_meshes, 1);
  assert.ok(imported.frame_range && imported.frame_range[1] > imported.frame_range[0], JSON.stringify(imported));
});

test('Character… loads another character from the page: a new shot on it, drags on its bones, saved and reopened with it, New stays on it', async () => {
  await page.setInputFiles('[data-testid=open-character]', '../tests/data/rigify_metarig_zup_in.bvh');
  // the shot has the drag of the test before: it asks before it is replaced
  await page.locator('[data-testid=dialog]').waitFor({ state: 'visible' });
  assert.match(await page.locator('[data-testid=dialog-text]').textContent(), /unsaved changes/);
  await page.click('[data-testid=dialog-discard]');
  await page.waitForFunction(() => window.__betweener.motion?.joints.length === 159, null, { timeout: 60_000 });
  await settle();
  const info = await rest(`/api/sessions/${await sessionId()}/info`);
  assert.equal(info.character.up, 'z');
  assert.deepEqual(await page.evaluate(() => window.__betweener.state.curveJoints), ['hand.L', 'hand.R', 'foot.L', 'foot.R']);
  assert.match(await page.locator('[data-testid=status]').textContent(), /character 'rigify_metarig_zup_in\.bvh': 159 bones, 21 of them/);
  // a drag on its hand
  const frame = 10;
  await dragSphere('hand.L', frame, [0, 0.2, 0]);
  const project = (await rest(`/api/sessions/${await sessionId()}`)).project;
  const c = project.constraints.find((x) => x.joint === 'hand.L' && x.frame === frame);
  assert.ok(c?.position, JSON.stringify(project.constraints));
  // saved and reopened: the same character, the same motion
  await page.fill('[data-testid=project-name]', 'rigify-shot');
  await page.click('[data-testid=save-project]');
  await page.waitForFunction(() => document.querySelector('[data-testid=unsaved]').hidden);
  const saved = await rest(`/api/sessions/${await sessionId()}/motion`);
  await page.setInputFiles('[data-testid=open-character]', '../tests/data/mixamo_tpose.bvh');
  await page.waitForFunction(() => window.__betweener.motion?.joints.length === 65, null, { timeout: 60_000 });
  await page.click('[data-testid=project-list]');
  await page.selectOption('[data-testid=project-list]', 'rigify-shot');
  await page.click('[data-testid=load-project]');
  await page.waitForFunction(() => window.__betweener.motion?.joints.length === 159, null, { timeout: 60_000 });
  await settle();
  const reopened = await rest(`/api/sessions/${await sessionId()}/motion`);
  const gap = Math.max(...reopened.positions.flatMap((f, t) => f.map((p, k) => Math.hypot(...p.map((v, i) => v - saved.positions[t][k][i])))));
  assert.ok(gap < 1e-6, `the reopened project's motion is the saved one (${gap})`);
  await page.click('[data-testid=new-shot]');
  await page.waitForFunction(() => document.querySelector('[data-testid=status]').textContent.startsWith('new shot'), null, { timeout: 60_000 });
  await settle();
  assert.deepEqual((await rest(`/api/sessions/${await sessionId()}`)).project.constraints, []);
  assert.equal((await page.evaluate(() => window.__betweener.motion.joints)).length, 159, 'New stays on the character');
  if (SHOTS) await page.screenshot({ path: join(SHOTS, 'editor-character-rigify.png') });
  assert.deepEqual(errors, []);
});

test('Character… loads a skinned GLB: its own mesh drawn and driven by the motion, a hand drag, its GLB exported with its skin, the project reopened with its mesh', async () => {
  await page.setInputFiles('[data-testid=open-character]', '../tests/data/mixamo_skinned.glb');
  await page.waitForFunction(() => window.__betweener.characterMesh?.inScene === true, null, { timeout: 60_000 });
  await settle();
  const meshAgrees = async () => page.evaluate(() => {
    const b = window.__betweener;
    const m = b.motion;
    const drawn = b.characterMesh;
    const at = m.positions[b.state.frame];
    return Math.max(...drawn.joints.map((j, k) => Math.hypot(...drawn.positions[k].map((v, i) => v - at[m.joints.indexOf(j)][i]))));
  });
  assert.equal((await page.evaluate(() => window.__betweener.motion.joints)).length, 65);
  assert.ok((await meshAgrees()) < 1e-4, `the mesh's bones are where the motion's joints are (${await meshAgrees()} m)`);
  // a hand drag; the mesh follows the new motion
  const frame = 16;
  const hand = 'mixamorig:RightHand';
  await dragSphere(hand, frame, [0, 0.25, 0]);
  const project = (await rest(`/api/sessions/${await sessionId()}`)).project;
  assert.ok(project.constraints.some((c) => c.joint === hand && c.frame === frame && c.position), JSON.stringify(project.constraints));
  assert.ok((await meshAgrees()) < 1e-4, 'and after the drag');
  if (SHOTS) await page.screenshot({ path: join(SHOTS, 'editor-character-glb.png') });
  // its GLB: the file's own mesh and skin, animated; valid, and an armature with the mesh in Blender
  const [download] = await Promise.all([page.waitForEvent('download'), page.click('[data-testid=export-glb]')]);
  const file = join(work, 'skinned.glb');
  await download.saveAs(file);
  const glb = readFileSync(file);
  const gltf = JSON.parse(glb.toString('utf8', 20, 20 + glb.readUInt32LE(12)));
  assert.equal(gltf.skins?.length, 1);
  assert.equal(gltf.skins[0].joints.length, 65);
  assert.ok(gltf.nodes.some((n) => n.name === 'body' && n.mesh !== undefined && n.skin === 0), `the file's own mesh: ${JSON.stringify(gltf.nodes.filter((n) => n.mesh !== undefined))}`);
  assert.equal(gltf.accessors[gltf.animations[0].samplers[0].input].count, 30);
  const report = await validator.validateBytes(new Uint8Array(glb));
  assert.equal(report.issues.numErrors, 0, JSON.stringify(report.issues.messages.slice(0, 5)));
  const { stdout } = await execFileAsync('../.venv-blender/bin/python', ['../tests/blender_import_glb.py', file], { timeout: 180_000 });
  const imported = JSON.parse(stdout.trim().split('\n').pop());
  assert.equal(imported.armatures, 1);
  assert.equal(imported.bones, 65);
  assert.equal(imported.skinned_meshes, 1);
  assert.ok(imported.frame_range && imported.frame_range[1] > imported.frame_range[0], JSON.stringify(imported));
  // saved as a project and reopened from another character: its mesh comes back with it
  await page.fill('[data-testid=project-name]', 'glb-shot');
  await page.click('[data-testid=save-project]');
  await page.waitForFunction(() => document.querySelector('[data-testid=unsaved]').hidden);
  await page.setInputFiles('[data-testid=open-character]', '../tests/data/mixamo_tpose.bvh');
  await page.waitForFunction(() => window.__betweener.characterMesh === null && window.__betweener.motion?.joints.length === 65, null, { timeout: 60_000 });
  await page.click('[data-testid=project-list]');
  await page.selectOption('[data-testid=project-list]', 'glb-shot');
  await page.click('[data-testid=load-project]');
  await page.waitForFunction(() => window.__betweener.characterMesh?.inScene === true, null, { timeout: 60_000 });
  await settle();
  assert.ok((await meshAgrees()) < 1e-4, `the reopened project's mesh follows its motion (${await meshAgrees()} m)`);
  assert.ok((await rest(`/api/sessions/${await sessionId()}`)).project.constraints.some((c) => c.joint === hand && c.frame === frame));
  assert.deepEqual(errors, []);
});
