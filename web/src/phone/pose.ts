/**
 * Calibration poses and how the page recognises them from accelerationIncludingGravity.
 *
 * At rest the accelerometer reads the specific force, which points up: in the device frame
 * (x right of the screen, y to its top, z out of the screen) a phone lying face up reads
 * (0, 0, +g), standing on its bottom edge (0, +g, 0), standing on its left edge (+g, 0, 0)
 * (the right edge is then up). A pose is therefore the device axis that must point up.
 *
 * Samples here are after the iOS sign fix (the pipeline applies it), so the spec's signs hold.
 */

import type { Sample, Vector3 } from "../protocol";

export type PoseName =
  | "face_up"
  | "bottom_edge"
  | "left_edge"
  | "face_up_again"
  | "face_down"
  | "top_edge"
  | "right_edge";

export interface Pose {
  name: PoseName;
  /** Unit vector, device frame: which way the reading must point (up). */
  up: Vector3;
  title: string;
  /** How to place the phone, in plain words. */
  instruction: string;
  /** What points up when it is right ("the top edge points up"). */
  goal: string;
}

export const POSES: Readonly<Record<PoseName, Pose>> = {
  face_up: {
    name: "face_up",
    up: [0, 0, 1],
    title: "Face up",
    instruction: "Lay the phone flat on a level table, screen up.",
    goal: "the screen faces up",
  },
  bottom_edge: {
    name: "bottom_edge",
    up: [0, 1, 0],
    title: "On its bottom edge",
    instruction: "Stand the phone upright on its bottom edge, screen toward you; lean it on something.",
    goal: "the top edge points up",
  },
  left_edge: {
    name: "left_edge",
    up: [1, 0, 0],
    title: "On its left edge",
    instruction: "Stand the phone on its left edge (sideways), screen toward you; lean it on something.",
    goal: "the right edge points up",
  },
  face_up_again: {
    name: "face_up_again",
    up: [0, 0, 1],
    title: "Face up again",
    instruction: "Lay the phone flat on the table again, screen up.",
    goal: "the screen faces up",
  },
  face_down: {
    name: "face_down",
    up: [0, 0, -1],
    title: "Face down",
    instruction: "Lay the phone flat, screen down (on a soft cloth).",
    goal: "the screen faces down",
  },
  top_edge: {
    name: "top_edge",
    up: [0, -1, 0],
    title: "On its top edge",
    instruction: "Stand the phone upside down on its top edge; lean it on something.",
    goal: "the bottom edge points up",
  },
  right_edge: {
    name: "right_edge",
    up: [-1, 0, 0],
    title: "On its right edge",
    instruction: "Stand the phone on its right edge (sideways the other way); lean it on something.",
    goal: "the left edge points up",
  },
};

/** The thesis's four poses, in its order. */
export const FOUR_POSES: readonly PoseName[] = ["face_up", "bottom_edge", "left_edge", "face_up_again"];
/** The six-face extension adds each axis pointing down (the up ones are in the four poses). */
export const SIX_FACE_EXTRA: readonly PoseName[] = ["face_down", "top_edge", "right_edge"];

export interface PoseSettings {
  /** s, the window stillness is judged over. */
  window: number;
  /** m/s², largest standard deviation of |a − mean| over the window for "still". */
  maxAccelerationSpread: number;
  /** rad/s, largest |w| in the window for "still" (when the gyroscope reports). */
  maxAngularRate: number;
  /** deg, largest angle between the reading and the pose's axis to count as "in the pose". */
  poseTolerance: number;
  /** m/s², how far |a| may be from g for a still reading (a bad sensor is still accepted). */
  gravityTolerance: number;
}

export const DEFAULT_POSE_SETTINGS: Readonly<PoseSettings> = {
  window: 0.5,
  // Chromium rounds to 0.1 m/s² and a phone on a table shows ~0.02–0.05 m/s² of noise; a hand
  // holding it still shows ~0.1–0.3, a phone being turned much more.
  maxAccelerationSpread: 0.15,
  maxAngularRate: 0.1,
  poseTolerance: 12,
  gravityTolerance: 2.0,
};

export const GRAVITY = 9.80665; // m/s²

function norm(v: Readonly<Vector3>): number {
  return Math.hypot(v[0], v[1], v[2]);
}

function dot(a: Readonly<Vector3>, b: Readonly<Vector3>): number {
  return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

/** deg, the angle between two vectors (0 when one is zero). */
export function angleBetween(a: Readonly<Vector3>, b: Readonly<Vector3>): number {
  const n = norm(a) * norm(b);
  if (n === 0) return 0;
  return (Math.acos(Math.max(-1, Math.min(1, dot(a, b) / n))) * 180) / Math.PI;
}

/** The resting position closest to a reading, in words ("lying face up" …). */
export function describeReading(a: Readonly<Vector3>): string {
  const ax = Math.abs(a[0]);
  const ay = Math.abs(a[1]);
  const az = Math.abs(a[2]);
  if (az >= ax && az >= ay) return a[2] >= 0 ? "lying face up" : "lying face down";
  if (ay >= ax) return a[1] >= 0 ? "standing on its bottom edge" : "standing on its top edge";
  return a[0] >= 0 ? "standing on its left edge" : "standing on its right edge";
}

/** Which part of the phone points up when the reading has a positive / negative axis component. */
const HIGH_PART: Record<"x" | "y" | "z", [string, string]> = {
  x: ["right edge", "left edge"],
  y: ["top edge", "bottom edge"],
  z: ["screen side", "back"],
};

/**
 * The way to turn, far off: the reading must go from `a` to the pose's axis, about k = â × d
 * (device frame); the phone itself turns the other way about k. Along the screen's normal that is
 * a turn in the screen's plane: k_z > 0 means clockwise as you look at the screen.
 */
function turnWay(a: Readonly<Vector3>, pose: Pose): string {
  const n = norm(a);
  const d = pose.up;
  const k: Vector3 = [
    (a[1] * d[2] - a[2] * d[1]) / n,
    (a[2] * d[0] - a[0] * d[2]) / n,
    (a[0] * d[1] - a[1] * d[0]) / n,
  ];
  const size = norm(k);
  if (size < 0.2) return "turn it over"; // opposite: any axis will do
  if (Math.abs(k[2]) / size > 0.9) {
    return `turn it ${k[2] > 0 ? "clockwise" : "counter-clockwise"} (as you look at the screen)`;
  }
  return "tip it";
}

/**
 * Which way to turn the phone from reading `a` into `pose`, in plain words: a description of the
 * current position and the pose's instruction when far off; the part to lower when close.
 */
export function turnHint(a: Readonly<Vector3>, pose: Pose, settings = DEFAULT_POSE_SETTINGS): string {
  const angle = angleBetween(a, pose.up);
  if (angle <= settings.poseTolerance) return "";
  if (angle > 45) return `It is ${describeReading(a)}; ${turnWay(a, pose)} until ${pose.goal}.`;
  // Close: the largest component across the wanted axis shows which part is too high.
  const n = norm(a);
  const unit: Vector3 = [a[0] / n, a[1] / n, a[2] / n];
  let best: { axis: "x" | "y" | "z"; value: number } | null = null;
  (["x", "y", "z"] as const).forEach((axis, index) => {
    if (pose.up[index] !== 0) return;
    const value = unit[index] ?? 0;
    if (best === null || Math.abs(value) > Math.abs(best.value)) best = { axis, value };
  });
  const found = best as { axis: "x" | "y" | "z"; value: number } | null;
  if (found === null) return pose.instruction;
  const part = HIGH_PART[found.axis][found.value > 0 ? 0 : 1];
  return `Almost: tilt it so the ${part} comes down (${angle.toFixed(0)}° off).`;
}

export type PoseFeedback = "waiting" | "moving" | "wrong" | "holding";

export interface PoseReading {
  feedback: PoseFeedback;
  /** m/s², mean over the window; null without samples. */
  mean: Vector3 | null;
  /** deg from the pose's axis. */
  angle: number | null;
  /** m/s², spread of a over the window. */
  spread: number;
  /** Plain words for the person: what to do now. */
  hint: string;
}

/**
 * A sliding window of recent samples: is the phone still, and in which position.
 */
export class StillnessWindow {
  readonly settings: PoseSettings;
  private samples: Sample[] = [];

  constructor(settings: Partial<PoseSettings> = {}) {
    this.settings = { ...DEFAULT_POSE_SETTINGS, ...settings };
  }

  add(sample: Sample): void {
    this.samples.push(sample);
    const oldest = sample.t - this.settings.window;
    while (this.samples.length > 1 && (this.samples[0]?.t ?? Infinity) < oldest) {
      this.samples.shift();
    }
  }

  clear(): void {
    this.samples = [];
  }

  /** s covered by the window. */
  get span(): number {
    const first = this.samples[0];
    const last = this.samples[this.samples.length - 1];
    return first && last ? last.t - first.t : 0;
  }

  /** The window against a pose. */
  judge(pose: Pose): PoseReading {
    const count = this.samples.length;
    if (count < 3 || this.span < 0.6 * this.settings.window) {
      return { feedback: "waiting", mean: null, angle: null, spread: 0, hint: "Waiting for motion data…" };
    }
    const mean: Vector3 = [0, 0, 0];
    let maxRate = 0;
    for (const sample of this.samples) {
      mean[0] += sample.a[0] / count;
      mean[1] += sample.a[1] / count;
      mean[2] += sample.a[2] / count;
      if (sample.w) maxRate = Math.max(maxRate, norm(sample.w));
    }
    let variance = 0;
    for (const sample of this.samples) {
      const d: Vector3 = [sample.a[0] - mean[0], sample.a[1] - mean[1], sample.a[2] - mean[2]];
      variance += dot(d, d) / count;
    }
    const spread = Math.sqrt(variance);
    const angle = angleBetween(mean, pose.up);
    const still =
      spread <= this.settings.maxAccelerationSpread &&
      maxRate <= this.settings.maxAngularRate &&
      Math.abs(norm(mean) - GRAVITY) <= this.settings.gravityTolerance;
    if (angle > this.settings.poseTolerance) {
      const hint = turnHint(mean, pose, this.settings);
      return { feedback: "wrong", mean, angle, spread, hint: `Turn it. ${hint}` };
    }
    if (!still) {
      return { feedback: "moving", mean, angle, spread, hint: "Right pose. Now let go and keep it still." };
    }
    return { feedback: "holding", mean, angle, spread, hint: "Still. Keep it so." };
  }
}
