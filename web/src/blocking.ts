import { Quaternion, Vector3 } from 'three';
import { api, fromQuaternion, toQuaternion } from './api';
import { cloneKeyframe, headingOf } from './kinematics';
import { edit, endPreview, fail, report, restEdit, whenIdle } from './session';
import { signals } from './signals';
import { keyframeAt, state, type Keyframe, type Vec3, type WireQuat } from './state';

// Blocking a shot out of poses: copy a frame's pose and paste it as a key elsewhere, key the pose
// shown, and take a pose from an imported take, placed where the shot's character stands.

const UP = new Vector3(0, 1, 0);

/** The pose shown at the current frame, as a key there: the keyframe itself (exact) or the generated pose. */
function shownPose(): Keyframe | null {
  const f = state.frame;
  const key = keyframeAt(f);
  if (key) return cloneKeyframe(key);
  const m = state.motion;
  if (!m || !m.rotations[f]) return null;
  const rotations: Record<string, WireQuat> = {};
  m.joints.forEach((name, j) => {
    rotations[name] = [...m.rotations[f][j]] as WireQuat;
  });
  return { frame: f, root_position: [...m.root_positions[f]] as Vec3, rotations };
}

/** Set `key` as a keyframe (one undo step), shown at once until the server's answer arrives. */
function setKey(key: Keyframe): void {
  state.preview = { pose: key };
  signals.previewChanged.dispatch();
  edit({ op: 'set_keyframe', frame: key.frame, root_position: key.root_position, rotations: key.rotations });
  endPreview();
}

/** I, "Add key": key the current frame with the pose shown. */
export function insertKey(): void {
  const pose = shownPose();
  if (!pose) return;
  if (keyframeAt(pose.frame)) return report(`frame ${pose.frame} is already a keyframe`);
  setKey(pose);
  report(`frame ${pose.frame} keyed with the pose shown`);
}

/** Ctrl+C: keep the current frame's pose to paste elsewhere. */
export function copyPose(): void {
  const pose = shownPose();
  if (!pose) return;
  state.clipboard = pose;
  report(`copied the pose of frame ${pose.frame}${keyframeAt(pose.frame) ? ' (keyframe)' : ''}: Ctrl+V keys it at another frame`);
}

/** Ctrl+V: key the current frame with the copied pose. */
export function pastePose(): void {
  const copied = state.clipboard;
  if (!copied) return report('nothing to paste: Ctrl+C copies the pose of the frame shown', true);
  setKey({ ...cloneKeyframe(copied), frame: state.frame });
  report(`frame ${state.frame} keyed with the pose of frame ${copied.frame}`);
}

/**
 * The take's pose turned about the vertical and moved over the ground so that its root stands
 * where `here`'s does, facing the same way; the take's root height is kept.
 */
export function placedAt(pose: Keyframe, here: Keyframe, root: string): Keyframe {
  const taken = toQuaternion(pose.rotations[root]);
  const turn = headingOf(toQuaternion(here.rotations[root])) - headingOf(taken);
  const placed = cloneKeyframe(pose);
  placed.rotations[root] = fromQuaternion(new Quaternion().setFromAxisAngle(UP, turn).multiply(taken).normalize());
  placed.root_position = [here.root_position[0], pose.root_position[1], here.root_position[2]];
  return placed;
}

/** A take's frame as a keyframe pose. The server reads no take back, so the key is taken and undone
 * at once: the history is left as it was (the step undone is dropped by the next edit). */
async function takenPose(take: string, takeFrame: number, frame: number): Promise<Keyframe> {
  const id = state.session!.id;
  const s = await api.keyframeFromTake(id, frame, take, takeFrame);
  await api.undo(id);
  return s.project.keyframes.find((k) => k.frame === frame)!;
}

/** "Pose from take": key the current frame with a take's frame, placed at the shot's root there
 * (its ground position and heading), or where the take has it (`keepRoot`). One undo step. */
export async function poseFromTake(take: string, takeFrame: number, keepRoot: boolean): Promise<void> {
  const f = state.frame;
  const done = `frame ${f}: pose from ${take} frame ${takeFrame}`;
  const action = `take the pose of ${take} frame ${takeFrame}`;
  if (keepRoot) {
    if (await restEdit((id) => api.keyframeFromTake(id, f, take, takeFrame), action, `${done}, where the take has it`)) {
      signals.frameRequested.dispatch('pose');
    }
    return;
  }
  const here = shownPose();
  const root = state.info?.joints[state.info.parents.indexOf(-1)];
  if (!here || !root || !state.session) return;
  try {
    await whenIdle();
    setKey(placedAt(await takenPose(take, takeFrame, f), here, root));
    report(`${done}, placed at the shot's root`);
    signals.frameRequested.dispatch('pose');
  } catch (e) {
    fail(e, action);
  }
}
