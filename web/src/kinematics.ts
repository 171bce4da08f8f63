import { Quaternion, Vector3 } from 'three';
import { toQuaternion } from './api';
import type { Info, Keyframe, Vec3, WireQuat } from './state';

export interface Pose {
  positions: Vector3[];
  rotations: Quaternion[];
}

/** Global positions and orientations of every joint from local rotations (contracts.md FK). */
export function forwardKinematics(info: Info, root: Vec3, locals: Quaternion[]): Pose {
  const positions: Vector3[] = [];
  const rotations: Quaternion[] = [];
  const offset = new Vector3();
  for (let j = 0; j < info.joints.length; j++) {
    const p = info.parents[j];
    if (p < 0) {
      positions.push(new Vector3(...root));
      rotations.push(locals[j].clone());
    } else {
      offset.set(...info.offsets[j]).applyQuaternion(rotations[p]);
      positions.push(positions[p].clone().add(offset));
      rotations.push(rotations[p].clone().multiply(locals[j]));
    }
  }
  return { positions, rotations };
}

export function keyframeLocals(info: Info, key: Keyframe): Quaternion[] {
  return info.joints.map((name) => toQuaternion(key.rotations[name] ?? [1, 0, 0, 0]));
}

export function keyframePose(info: Info, key: Keyframe): Pose {
  return forwardKinematics(info, key.root_position, keyframeLocals(info, key));
}

export function cloneKeyframe(key: Keyframe): Keyframe {
  const rotations: Record<string, WireQuat> = {};
  for (const [name, q] of Object.entries(key.rotations)) rotations[name] = [...q] as WireQuat;
  return { frame: key.frame, root_position: [...key.root_position] as Vec3, rotations };
}

/** The turn about the vertical (Y) of an orientation: the twist of its swing-twist decomposition (radians). */
export function headingOf(q: Quaternion): number {
  return 2 * Math.atan2(q.y, q.w);
}

const AXES: Record<string, Vector3> = { X: new Vector3(1, 0, 0), Y: new Vector3(0, 1, 0), Z: new Vector3(0, 0, 1) };

/**
 * Euler angles to a quaternion in the server's convention (rotations.py, euler_to_matrix):
 * angles[n] turns about axis order[n] and R = R_order[0] R_order[1] R_order[2], i.e. intrinsic
 * rotations applied in the listed order; the quaternion product follows the same order.
 */
export function eulerToQuaternion(angles: Vec3, order: string): Quaternion {
  const q = new Quaternion();
  const step = new Quaternion();
  for (let n = 0; n < 3; n++) {
    const axis = AXES[order[n].toUpperCase()];
    if (!axis) throw new Error(`Euler order '${order}': unknown axis`);
    q.multiply(step.setFromAxisAngle(axis, angles[n]));
  }
  return q.normalize();
}
