import { Quaternion, Vector3 } from 'three';
import { fromQuaternion } from './api';
import { cloneKeyframe, forwardKinematics, keyframeLocals } from './kinematics';
import type { Info, Keyframe } from './state';

const EPS = 1e-4;

function clampedAngle(cos: number): number {
  return Math.acos(Math.min(1, Math.max(-1, cos)));
}

function anyPerpendicular(v: Vector3): Vector3 {
  const helper = Math.abs(v.y) < 0.9 ? new Vector3(0, 1, 0) : new Vector3(1, 0, 0);
  return new Vector3().crossVectors(v, helper).normalize();
}

/**
 * Two-bone IK (D. Holden's analytic two-joint solve) on a keyframe: the end joint's parent and
 * grandparent turn so that the end joint reaches `target`; every other local rotation is kept.
 * Repeated a few times because one solve is exact only when the limb starts bent.
 */
export function twoBoneIk(info: Info, key: Keyframe, end: number, target: Vector3): Keyframe {
  const mid = info.parents[end];
  const top = mid >= 0 ? info.parents[mid] : -1;
  if (top < 0) return key;
  const locals = keyframeLocals(info, key);
  for (let iteration = 0; iteration < 4; iteration++) {
    const pose = forwardKinematics(info, key.root_position, locals);
    const a = pose.positions[top];
    const b = pose.positions[mid];
    const c = pose.positions[end];
    if (c.distanceTo(target) < 1e-5) break;
    const lab = b.distanceTo(a);
    const lcb = b.distanceTo(c);
    const lat = Math.min(Math.max(target.distanceTo(a), EPS), lab + lcb - EPS);
    const ac = c.clone().sub(a).normalize();
    const ab = b.clone().sub(a).normalize();
    const ba = a.clone().sub(b).normalize();
    const bc = c.clone().sub(b).normalize();
    const at = target.clone().sub(a).normalize();
    const acAb0 = clampedAngle(ac.dot(ab));
    const baBc0 = clampedAngle(ba.dot(bc));
    const acAt0 = clampedAngle(ac.dot(at));
    const acAb1 = clampedAngle((lcb * lcb - lab * lab - lat * lat) / (-2 * lab * lat));
    const baBc1 = clampedAngle((lat * lat - lab * lab - lcb * lcb) / (-2 * lab * lcb));
    // a straight limb has no bend plane of its own: bend it in the plane towards the target
    let axis0 = new Vector3().crossVectors(ac, ab);
    if (axis0.lengthSq() < 1e-10) axis0 = new Vector3().crossVectors(ac, at);
    axis0 = axis0.lengthSq() < 1e-10 ? anyPerpendicular(ac) : axis0.normalize();
    let axis1 = new Vector3().crossVectors(ac, at);
    axis1 = axis1.lengthSq() < 1e-10 ? anyPerpendicular(ac) : axis1.normalize();
    const aInv = pose.rotations[top].clone().invert();
    const bInv = pose.rotations[mid].clone().invert();
    const r0 = new Quaternion().setFromAxisAngle(axis0.clone().applyQuaternion(aInv), acAb1 - acAb0);
    const r1 = new Quaternion().setFromAxisAngle(axis0.clone().applyQuaternion(bInv), baBc1 - baBc0);
    const r2 = new Quaternion().setFromAxisAngle(axis1.clone().applyQuaternion(aInv), acAt0);
    locals[top].multiply(r0.multiply(r2)).normalize();
    locals[mid].multiply(r1).normalize();
  }
  const result = cloneKeyframe(key);
  result.rotations[info.joints[top]] = fromQuaternion(locals[top]);
  result.rotations[info.joints[mid]] = fromQuaternion(locals[mid]);
  return result;
}
