import type { Quaternion } from 'three';
import { fromQuaternion, toQuaternion, type LiveEdit } from './api';
import { continuousEuler } from './euler';
import { cloneKeyframe, eulerToQuaternion, forwardKinematics, keyframePose } from './kinematics';
import { jointIndex, keyframeAt, state, type GraphLane, type Motion, type RotationSpace, type Vec3, type WireQuat } from './state';

/** Three curves on one value axis: a rotation as continuous Euler angles, or the root position. */
export interface Lane {
  kind: GraphLane;
  /** The joint whose channels these are (the root joint for the root position). */
  joint: string;
  /** The channels' axes, in order: the Euler order of a rotation, XYZ for a position. */
  axes: string;
  unit: 'deg' | 'm';
  /** Generated values per frame (radians or meters). */
  values: Vec3[];
  /** Frames holding a constraint of this lane's kind on its joint. */
  constrained: Set<number>;
}

/** The edit that holds a lane's dragged channel (a keyframe's or the root's: all three) at `values` on a frame, and what it was made of. */
export interface LaneEdit {
  edit: LiveEdit;
  /** For a local rotation off a keyframe: the parent's global orientation it was composed with. */
  parent?: WireQuat;
}

const DEFAULT_ORDER = 'ZXY';
/** Local Euler curves by motion (a new motion per reply) and joint: drawn many times, computed once. */
const localCache = new WeakMap<Motion, Map<string, Vec3[]>>();

export function rootJoint(): string | null {
  const info = state.info;
  if (!info) return null;
  return info.joints[info.parents.indexOf(-1)] ?? null;
}

function constrainedFrames(joint: string, kind: 'rotation' | 'position'): Set<number> {
  const constraints = state.session?.project.constraints ?? [];
  return new Set(constraints.filter((c) => c.joint === joint && c[kind] !== undefined).map((c) => c.frame));
}

function localEuler(motion: Motion, joint: string, order: string): Vec3[] {
  let byJoint = localCache.get(motion);
  if (!byJoint) localCache.set(motion, (byJoint = new Map()));
  const key = `${joint}/${order}`;
  let values = byJoint.get(key);
  if (!values) {
    const j = motion.joints.indexOf(joint);
    values = continuousEuler(motion.rotations.map((frame) => toQuaternion(frame[j]).normalize()), order);
    byJoint.set(key, values);
  }
  return values;
}

/** The selected joint's rotation lane in the space asked for (null before there is anything to plot). */
function rotationLane(space: 'global' | 'local'): Lane | null {
  const joint = state.selectedJoint;
  if (!joint) return null;
  const curve = state.curves[joint];
  const order = curve?.euler_order.toUpperCase() ?? DEFAULT_ORDER;
  const values = space === 'global' ? curve?.euler : state.motion && localEuler(state.motion, joint, order);
  if (!values) return null;
  return { kind: space, joint, axes: order, unit: 'deg', values, constrained: constrainedFrames(joint, 'rotation') };
}

function rootLane(): Lane | null {
  const root = rootJoint();
  if (!root || !state.motion) return null;
  return { kind: 'root', joint: root, axes: 'XYZ', unit: 'm', values: state.motion.root_positions, constrained: constrainedFrames(root, 'position') };
}

/** The lanes shown: the selected joint's rotation, and the root's position when the root is selected or asked for. */
export function shownLanes(): Lane[] {
  const rotation = rotationLane(state.graph.space);
  const withRoot = state.graph.rootPosition || (!!state.selectedJoint && state.selectedJoint === rootJoint());
  return [rotation, withRoot ? rootLane() : null].filter((lane): lane is Lane => lane !== null);
}

/**
 * The edit holding a rotation lane's Euler triple at `frame`: a global rotation constraint (for a
 * local triple, the parent's global orientation `parent` times it) that pins only the dragged
 * `channel` in the lane's space, so the server lets the motion give the other two; or on a
 * keyframe, which holds a whole pose, the joint's local rotation.
 */
function rotationEdit(lane: Lane, frame: number, values: Vec3, channel: number, drag: string, parent: Quaternion | null): LaneEdit {
  const turn = eulerToQuaternion(values, lane.axes);
  const key = keyframeAt(frame);
  if (key) {
    const info = state.info!;
    const p = info.parents[jointIndex(lane.joint)];
    // a keyframe holds local rotations: a global triple is turned into the joint's local one
    const local = lane.kind === 'local' || p < 0 ? turn : keyframePose(info, key).rotations[p].clone().invert().multiply(turn);
    const next = cloneKeyframe(key);
    next.rotations[lane.joint] = fromQuaternion(local.normalize());
    return { edit: { op: 'set_keyframe', ...next, drag } };
  }
  const pinned: { channels: number[]; space: RotationSpace } = { channels: [channel], space: lane.kind === 'local' ? 'local' : 'global' };
  if (lane.kind === 'global' || !parent) return { edit: { op: 'set_constraint', frame, joint: lane.joint, rotation: fromQuaternion(turn), drag, ...pinned } };
  const global = parent.clone().multiply(turn).normalize();
  return { edit: { op: 'set_constraint', frame, joint: lane.joint, rotation: fromQuaternion(global), drag, ...pinned }, parent: fromQuaternion(parent) };
}

/** The edit holding the root at `values`: a position constraint on the root joint, or on a keyframe its root position. */
function rootEdit(lane: Lane, frame: number, values: Vec3, drag: string): LaneEdit {
  const key = keyframeAt(frame);
  if (!key) return { edit: { op: 'set_constraint', frame, joint: lane.joint, position: [...values] as Vec3, drag } };
  const next = cloneKeyframe(key);
  next.root_position = [...values] as Vec3;
  return { edit: { op: 'set_keyframe', ...next, drag } };
}

/** The parent's global orientation in the motion shown, which a local triple at `frame` is composed
 * with (null: a global lane, or the root, whose local rotation is its global one). */
export function parentRotation(lane: Lane, frame: number): Quaternion | null {
  const { info, motion } = state;
  if (lane.kind !== 'local' || !info || !motion) return null;
  const p = info.parents[jointIndex(lane.joint)];
  if (p < 0) return null;
  const locals = motion.rotations[frame].map((q) => toQuaternion(q));
  return forwardKinematics(info, motion.root_positions[frame], locals).rotations[p];
}

export function laneEdit(lane: Lane, frame: number, values: Vec3, channel: number, drag: string, parent: Quaternion | null): LaneEdit {
  return lane.kind === 'root' ? rootEdit(lane, frame, values, drag) : rotationEdit(lane, frame, values, channel, drag, parent);
}
