/**
 * Quaternion maths for the pages, the TypeScript twin of server/src/phonepose/core/quaternion.py.
 *
 * Convention, as everywhere in phonepose: scalar first, q = [w, x, y, z], unit norm, Hamilton
 * product, right-handed frames; q rotates device-frame vectors into the world frame:
 * v_world = q ⊗ v_device ⊗ q*.
 */

import type { Quaternion, Vector3 } from "../protocol";

export const IDENTITY: Readonly<Quaternion> = [1, 0, 0, 0];

/** Hamilton product p ⊗ q (apply q first, then p, when both rotate vectors). */
export function multiply(p: Readonly<Quaternion>, q: Readonly<Quaternion>): Quaternion {
  const [pw, px, py, pz] = p;
  const [qw, qx, qy, qz] = q;
  return [
    pw * qw - px * qx - py * qy - pz * qz,
    pw * qx + px * qw + py * qz - pz * qy,
    pw * qy - px * qz + py * qw + pz * qx,
    pw * qz + px * qy - py * qx + pz * qw,
  ];
}

export function conjugate(q: Readonly<Quaternion>): Quaternion {
  return [q[0], -q[1], -q[2], -q[3]];
}

/** Rotation by `angle` (rad) about the unit vector `axis`. */
export function fromAxisAngle(axis: Readonly<Vector3>, angle: number): Quaternion {
  const half = 0.5 * angle;
  const s = Math.sin(half);
  return [Math.cos(half), s * axis[0], s * axis[1], s * axis[2]];
}

/** The same rotation with w >= 0, so that equal rotations compare equal. */
export function canonical(q: Readonly<Quaternion>): Quaternion {
  return q[0] < 0 ? [-q[0], -q[1], -q[2], -q[3]] : [q[0], q[1], q[2], q[3]];
}

/** Rotate v by q (device → world when q is an orientation). */
export function rotate(q: Readonly<Quaternion>, v: Readonly<Vector3>): Vector3 {
  const [w, x, y, z] = q;
  // v' = v + 2w(u × v) + 2u × (u × v), u = (x, y, z): the expanded sandwich product.
  const cx = y * v[2] - z * v[1];
  const cy = z * v[0] - x * v[2];
  const cz = x * v[1] - y * v[0];
  return [
    v[0] + 2 * w * cx + 2 * (y * cz - z * cy),
    v[1] + 2 * w * cy + 2 * (z * cx - x * cz),
    v[2] + 2 * w * cz + 2 * (x * cy - y * cx),
  ];
}

export function norm3(v: Readonly<Vector3>): number {
  return Math.hypot(v[0], v[1], v[2]);
}
