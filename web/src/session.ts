import { ApiError, api, Live, type LiveEdit, type LiveReply } from './api';
import { CharacterMesh } from './character-mesh';
import { editQueued, editSent, replyReceived } from './latency';
import { plainError } from './messages';
import { signals } from './signals';
import { MAX_CURVES, boneFor, frames, state, type Info, type SessionState } from './state';

let live: Live | null = null;
let clearPreviewAt = 0;
let refreshTimer = 0;
let dragCounter = 0;
/** When the last live edit went out (performance.now()): autosave waits for a quiet moment. */
let lastEditAt = 0;
/** What each unanswered live edit was doing, in words, for an error answered to it. */
const editActions = new Map<number, string>();

const ACTIONS: Record<LiveEdit['op'], string> = {
  set_constraint: 'set the constraint',
  remove_constraint: 'remove the constraint',
  set_radius: "set the constraint's area of influence",
  set_falloff: "set the constraint's falloff",
  set_keyframe: 'set the keyframe',
  move_keyframes: 'move the keyframes',
  undo: 'undo',
  redo: 'redo',
  regenerate: 'regenerate the motion',
};

export function report(text: string, error = false): void {
  signals.status.dispatch({ text, error });
}

/** Show an error in plain words: what could not be done (`action`, e.g. 'save the project') and why. */
export function fail(e: unknown, action = 'do that'): void {
  // the request and the server's own words go to the console, for whoever debugs it
  if (e instanceof ApiError) console.warn(`${e.request}: ${e.status} ${e.detail}`);
  else console.warn(e);
  report(plainError(action, e), true);
}

export function newDragId(): string {
  return `d${++dragCounter}-${Math.random().toString(36).slice(2, 8)}`;
}

/** Joints whose curves ride along with every live reply: the shown curves and the graph's joint. */
function curveRequest(): string[] {
  const joints = [...state.curveJoints];
  if (state.selectedJoint && !joints.includes(state.selectedJoint)) joints.push(state.selectedJoint);
  return joints;
}

function applySession(s: SessionState): void {
  state.session = s;
  if (state.frame > s.project.frames - 1) setFrame(s.project.frames - 1);
  signals.projectChanged.dispatch();
}

function onReply(reply: LiveReply, final: boolean): void {
  const action = reply.seq !== null ? editActions.get(reply.seq) : undefined;
  if (reply.seq !== null) for (const seq of editActions.keys()) if (seq <= reply.seq) editActions.delete(seq);
  if (reply.error) {
    report(plainError(action ?? 'apply the edit', reply.error), true);
    if (final) finishPreview();
    return;
  }
  if (reply.motion) {
    replyReceived(reply.seq);
    state.motion = reply.motion;
    if (reply.curves) Object.assign(state.curves, reply.curves);
    state.stats.motionsReceived++;
    state.stats.dropped += reply.dropped ?? 0;
    if (state.session && reply.can_undo !== undefined) {
      state.session.can_undo = reply.can_undo;
      state.session.can_redo = reply.can_redo ?? false;
    }
    if (reply.seq !== null && reply.seq >= clearPreviewAt && clearPreviewAt > 0) finishPreview();
    signals.motionChanged.dispatch();
  }
  state.stats.pending = live?.pending ?? 0;
  // the live reply carries no project: fetch it once the channel has caught up
  if (final) scheduleRefresh();
}

function finishPreview(): void {
  clearPreviewAt = 0;
  state.preview = {};
  signals.previewChanged.dispatch();
}

function scheduleRefresh(): void {
  window.clearTimeout(refreshTimer);
  refreshTimer = window.setTimeout(() => {
    const id = state.session?.id;
    if (!id || (live && live.pending > 0)) return;
    api.getSession(id).then((s) => {
      if (state.session?.id === s.id && !(live && live.pending > 0)) applySession(s);
    }, (e) => fail(e, 'read the shot back from the server'));
  }, 30);
}

/** Send one live edit at once; the newest reply wins (see Live). */
export function edit(e: LiveEdit): void {
  if (!live) return;
  if ('drag' in e && e.drag) editQueued(live.nextSeq);  // before send, which may transmit it at once
  const seq = live.send(e, curveRequest());
  editActions.set(seq, ACTIONS[e.op]);
  if (e.op !== 'regenerate') lastEditAt = performance.now();
  state.stats.editsSent++;
  state.stats.pending = live.pending;
}

/** The drag is over: drop the local preview when the reply to its last edit arrives. */
export function endPreview(): void {
  if (live && live.pending > 0) clearPreviewAt = live.lastSent;
  else finishPreview();
}

export function undo(): void {
  if (state.session?.can_undo || (live && live.pending > 0)) edit({ op: 'undo' });
}

export function redo(): void {
  if (state.session?.can_redo || (live && live.pending > 0)) edit({ op: 'redo' });
}

/** Milliseconds since the last live edit that changed something went out. */
export function sinceLastEdit(): number {
  return performance.now() - lastEditAt;
}

/** Whether edits are still on their way (sent, not yet answered). */
export function editsPending(): boolean {
  return !!live && live.pending > 0;
}

/** Until every live edit sent is answered and the project it made is fetched (at most `timeout` ms). */
export async function whenIdle(timeout = 10_000): Promise<void> {
  const until = performance.now() + timeout;
  while (editsPending() && performance.now() < until) await new Promise((done) => setTimeout(done, 50));
  if (state.session) applySession(await api.getSession(state.session.id));
}

export function regenerate(): void {
  edit({ op: 'regenerate' });
}

export function setFrame(frame: number): void {
  const last = Math.max(0, frames() - 1);
  const f = Math.min(last, Math.max(0, Math.round(frame)));
  if (f === state.frame) return;
  state.frame = f;
  signals.frameChanged.dispatch(f);
}

export function setCurveJoints(joints: string[]): void {
  state.curveJoints = joints.slice(0, MAX_CURVES);
  signals.curveJointsChanged.dispatch();
  regenerate();
}

export function select(joint: string | null): void {
  if (state.selectedJoint === joint) return;
  state.selectedJoint = joint;
  signals.selectionChanged.dispatch();
  if (joint && !state.curves[joint]) regenerate();
}

/** Everything from REST: after edits that have no live op (keyframe removal, takes, length). */
export async function refreshAll(s?: SessionState): Promise<void> {
  const id = s?.id ?? state.session?.id;
  if (!id) return;
  const [session, motion, curves] = await Promise.all([
    s ? Promise.resolve(s) : api.getSession(id),
    api.motion(id),
    api.curves(id, curveRequest()),
  ]);
  state.motion = motion;
  state.curves = curves;
  applySession(session);
  signals.motionChanged.dispatch();
}

/** Where a tab keeps its session id across reloads. */
export const SESSION_KEY = 'betweener.session';

/** Hands and feet first (a character's bones mapped onto them): the joints an animator blocks a motion with. */
function defaultCurveJoints(info: Info): string[] {
  const preferred = ['Hand_L', 'Hand_R', 'Foot_L', 'Foot_R'].map((j) => boneFor(info, j)).filter((j): j is string => j !== null);
  if (preferred.length) return preferred;
  return info.joints.filter((j) => /hand|wrist|foot|ankle/i.test(j)).slice(0, 4);
}

/** Animate `info`'s skeleton: its hands' and feet's curves shown, the first selected. */
export function useSkeleton(info: Info): void {
  state.info = info;
  state.curveJoints = defaultCurveJoints(info);
  state.selectedJoint = state.curveJoints[0] ?? null;
}

/** The mesh of a session's glTF character, fetched from the server's projects folder where it is not
 * the one loaded (a project reopened on it, a recovered session); none on other skeletons. A file the
 * server no longer keeps leaves the skeleton drawn, and says so. */
async function useCharacterMesh(info: Info): Promise<void> {
  const digest = info.character?.gltf ?? null;
  if (state.characterMesh?.digest === digest && digest) return;
  state.characterMesh = null;
  if (!digest) return;
  try {
    const [bytes, { nodes }] = await Promise.all([api.characterGltf(digest), api.characterGltfNodes(digest)]);
    state.characterMesh = await CharacterMesh.load(bytes, nodes, info.joints, digest);
  } catch (e) {
    report(`The character's mesh could not be loaded (${e instanceof Error ? e.message : e}); its skeleton is drawn.`, true);
  }
}

export async function openSession(s: SessionState): Promise<void> {
  const previous = state.session?.id;
  sessionStorage.setItem(SESSION_KEY, s.id);
  live?.close();
  state.session = s;
  state.curves = {};
  state.preview = {};
  state.frame = 0;
  // a session may animate another skeleton than the last one (a character)
  const info = await api.sessionInfo(s.id);
  if (!state.info || JSON.stringify(info.joints) !== JSON.stringify(state.info.joints) || JSON.stringify(info.offsets) !== JSON.stringify(state.info.offsets)) useSkeleton(info);
  await useCharacterMesh(info);
  live = new Live(s.id, onReply, (reason) => {
    if (state.session?.id === s.id) report(`Lost the live connection to the server (${reason}); the next edit reconnects.`, true);
  }, editSent);
  await refreshAll(s);
  signals.sessionOpened.dispatch();
  signals.frameChanged.dispatch(0);
  if (previous && previous !== s.id) api.closeSession(previous).catch(() => undefined);
}

/** A REST edit whose answer is the new session state; the motion follows from REST too. `action` says
 * in words what it does, for the error message; true when it went through. */
export async function restEdit(run: (id: string) => Promise<SessionState>, action: string, done?: string): Promise<boolean> {
  const id = state.session?.id;
  if (!id) return false;
  try {
    await refreshAll(await run(id));
    if (done) report(done);
    return true;
  } catch (e) {
    fail(e, action);
    return false;
  }
}
