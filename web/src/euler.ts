import type { Quaternion } from 'three';
import type { Vec3 } from './state';

// Quaternions to Euler angles exactly as the server does (rotations.py matrix_to_euler and
// session.py continuous_euler), so that curves the page computes itself (the local rotation
// channels of the graph editor) read like the global ones the server sends.

/** Row-major rotation matrix of a unit quaternion. */
function matrix(q: Quaternion): number[][] {
  const { w, x, y, z } = q;
  return [
    [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
    [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
    [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
  ];
}

/**
 * Euler angles of a rotation in `order` (angles[n] about axis order[n], R = R0 R1 R2): the
 * middle angle in [-pi/2, pi/2], the others in [-pi, pi]; at gimbal lock the last one is 0.
 */
function quaternionToEuler(q: Quaternion, order: string): Vec3 {
  const [i, j, k] = [...order.toUpperCase()].map((a) => 'XYZ'.indexOf(a));
  const R = matrix(q);
  const parity = (j - i + 3) % 3 === 1 ? 1 : -1;
  const cosBSq = R[i][i] ** 2 + R[i][j] ** 2;
  const locked = cosBSq < Number.EPSILON ** 2;
  const b = Math.atan2(parity * R[i][k], locked ? 0 : Math.sqrt(cosBSq));
  const c = locked ? 0 : Math.atan2(-parity * R[i][j], R[i][i]);
  // a from column j of R R_k(c)^T = R_i(a) R_j(b), well conditioned near gimbal lock
  const column = [0, 1, 2].map((r) => Math.cos(c) * R[r][j] + parity * Math.sin(c) * R[r][i]);
  const a = Math.atan2(parity * column[k], column[j]);
  return [a, b, c];
}

/**
 * Euler angles over frames without jumps: of each rotation's two triples, (a, b, c) and
 * (a + pi, pi - b, c + pi), and their multiples of 2 pi, the one nearest the previous frame's.
 */
export function continuousEuler(rotations: Quaternion[], order: string): Vec3[] {
  const out: Vec3[] = [];
  for (const q of rotations) {
    const [a, b, c] = quaternionToEuler(q, order);
    const prev = out[out.length - 1];
    if (!prev) {
      out.push([a, b, c]);
      continue;
    }
    const options = ([[a, b, c], [a + Math.PI, Math.PI - b, c + Math.PI]] as Vec3[])
      .map((o) => o.map((v, n) => v + 2 * Math.PI * Math.round((prev[n] - v) / (2 * Math.PI))) as Vec3);
    const cost = (o: Vec3) => o.reduce((sum, v, n) => sum + Math.abs(v - prev[n]), 0);
    out.push(cost(options[1]) < cost(options[0]) ? options[1] : options[0]);
  }
  return out;
}
