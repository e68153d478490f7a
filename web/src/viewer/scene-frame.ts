/**
 * The one place where phonepose's frames meet three.js's.
 *
 * The scene frame IS the tracker's start frame: metres, x and y horizontal, z up
 * (shared/protocol/README.md, "Start frame"). three.js cameras default to y up, so every camera
 * gets `up = (0, 0, 1)` before `lookAt` (and before OrbitControls reads it), and the ground grid
 * is built here directly in the x-y plane (three.js's GridHelper lies in its x-z plane).
 *
 * The phone model is built in its own device frame (x right of the screen, y to its top, z out of
 * the screen). pose.q rotates device-frame vectors into the start frame, which is exactly what an
 * Object3D's quaternion does for its children, so the model's quaternion is set directly from
 * pose.q — no extra rotation. A phone lying face up (q = identity) therefore shows its screen (+z)
 * to a camera looking down. (three.js's old DeviceOrientationControls added −90° about x because
 * it turned a camera looking out of the back of the device; a model of the phone needs none.)
 */

import {
  BufferGeometry,
  Color,
  Euler,
  Float32BufferAttribute,
  LineBasicMaterial,
  LineSegments,
  Quaternion as ThreeQuaternion,
  Vector3 as ThreeVector3,
} from "three";
import type { Camera, Object3D } from "three";
import type { Quaternion, Vector3 } from "../protocol";

/** Scene up: start-frame z. */
export const SCENE_UP: Readonly<ThreeVector3> = new ThreeVector3(0, 0, 1);

const DEGREE = 180 / Math.PI; // degrees per rad

/** Make a camera z-up; call before lookAt and before creating OrbitControls. */
export function useSceneUp(camera: Camera): void {
  camera.up.copy(SCENE_UP);
}

/** Place the phone model: pose.q [w, x, y, z] (device → start frame) and pose.p [m], start frame. */
export function applyPoseToModel(model: Object3D, q: Readonly<Quaternion>, p: Readonly<Vector3>): void {
  // three.js stores (x, y, z, w); the wire is scalar first.
  model.quaternion.set(q[1], q[2], q[3], q[0]).normalize();
  // Start-frame metres are scene units, axis for axis.
  model.position.set(p[0], p[1], p[2]);
}

/** A three.js quaternion back in phonepose's order [w, x, y, z]. */
export function wireQuaternion(q: Readonly<ThreeQuaternion>): Quaternion {
  return [q.w, q.x, q.y, q.z];
}

/**
 * A grid on the ground plane z = 0, centred on the start point, made of one segment per cell edge.
 *
 * Short segments rather than GridHelper's long lines: a line that passes behind the camera is
 * dropped whole by some renderers (SwiftShader, headless), which left the ground near the phone
 * empty; a cell edge at most is lost that way.
 */
export function makeGroundGrid(sizeMetres: number, divisions: number): LineSegments {
  const half = sizeMetres / 2; // m
  const step = sizeMetres / divisions; // m
  const axisColour = new Color(0x78909c); // the lines through the origin
  const cellColour = new Color(0x37474f);
  const positions: number[] = [];
  const colours: number[] = [];
  for (let line = 0; line <= divisions; line += 1) {
    const across = -half + line * step;
    const colour = line * 2 === divisions ? axisColour : cellColour;
    for (let cell = 0; cell < divisions; cell += 1) {
      const from = -half + cell * step;
      const to = from + step;
      positions.push(from, across, 0, to, across, 0); // parallel to x
      positions.push(across, from, 0, across, to, 0); // parallel to y
      for (let vertex = 0; vertex < 4; vertex += 1) colours.push(colour.r, colour.g, colour.b);
    }
  }
  const geometry = new BufferGeometry();
  geometry.setAttribute("position", new Float32BufferAttribute(positions, 3));
  geometry.setAttribute("color", new Float32BufferAttribute(colours, 3));
  const grid = new LineSegments(geometry, new LineBasicMaterial({ vertexColors: true }));
  grid.name = "ground grid";
  return grid;
}

export interface YawPitchRoll {
  /** degrees, about start-frame z */
  yaw: number;
  /** degrees, about the turned x' */
  pitch: number;
  /** degrees, about the twice-turned y'' */
  roll: number;
}

const scratchQuaternion = new ThreeQuaternion();
const scratchEuler = new Euler();

/**
 * Yaw, pitch, roll (degrees) of pose.q as intrinsic Z-X'-Y'' angles, the deviceorientation order:
 * R = Rz(yaw)·Rx(pitch)·Ry(roll), so a phone face up has all three 0, and yaw/pitch/roll play the
 * roles of alpha/beta/gamma. three.js's 'ZXY' Euler is that same order; its pitch is in [−90°, 90°].
 */
export function yawPitchRoll(q: Readonly<Quaternion>): YawPitchRoll {
  scratchQuaternion.set(q[1], q[2], q[3], q[0]).normalize();
  scratchEuler.setFromQuaternion(scratchQuaternion, "ZXY");
  return { yaw: scratchEuler.z * DEGREE, pitch: scratchEuler.x * DEGREE, roll: scratchEuler.y * DEGREE };
}
