/**
 * The one boundary where the browser's motion-event conventions become phonepose's.
 *
 * Browser side (W3C DeviceOrientation and Motion, see /work/shared/BROWSER.md):
 * - devicemotion.accelerationIncludingGravity, .acceleration: m/s², device frame
 *   (x right of the screen, y to its top, z out of the screen). Spec: face up reads z = +9.8.
 *   iOS Safari has historically reported the opposite sign; {@link GravitySignDetector} finds out
 *   from a resting sample instead of guessing from the user agent.
 * - devicemotion.rotationRate: deg/s; since the spec fix (w3c/deviceorientation #43/#44) alpha is
 *   the rate about device x, beta about y, gamma about z.
 * - deviceorientation alpha, beta, gamma: degrees, intrinsic Z-X'-Y'', the rotation from the
 *   device frame to the earth frame (x east, y north, z up; yaw origin arbitrary when relative).
 * - event.timeStamp: ms on the page's monotonic clock.
 *
 * phonepose side (shared/protocol/README.md): SI units, t in s, w in rad/s, q = [w, x, y, z]
 * rotating device-frame vectors into the earth frame. Python twin: core/frames.py.
 */

import { canonical, fromAxisAngle, multiply, norm3, rotate, conjugate } from "../math/quaternion";
import type { QReference, Quaternion, Sample, Vector3 } from "../protocol";

export const DEGREE = Math.PI / 180; // rad per degree
export const STANDARD_GRAVITY = 9.80665; // m/s²

const AXIS_X: Vector3 = [1, 0, 0];
const AXIS_Y: Vector3 = [0, 1, 0];
const AXIS_Z: Vector3 = [0, 0, 1];

/** Sample time in s from an event's timeStamp in ms (page clock, monotonic). */
export function sampleTime(timeStampMs: number): number {
  return timeStampMs / 1000;
}

/** A device-frame vector from a DeviceMotionEventAcceleration; null when any axis is missing. */
export function vectorFromAcceleration(
  acceleration: DeviceMotionEventAcceleration | null | undefined,
): Vector3 | null {
  if (!acceleration) return null;
  const { x, y, z } = acceleration;
  // Chromium reports m/s² already; no unit change, no axis change (both are the device frame).
  if (x === null || y === null || z === null) return null;
  if (!Number.isFinite(x) || !Number.isFinite(y) || !Number.isFinite(z)) return null;
  return [x, y, z];
}

/** rotationRate [alpha, beta, gamma] in deg/s → angular rate [x, y, z] in rad/s. */
export function angularRateFromW3c(rateDegreesPerSecond: Readonly<Vector3>): Vector3 {
  // Since the spec fix alpha is about x, beta about y, gamma about z: the order is already x, y, z,
  // only the unit changes (deg/s → rad/s).
  return [
    rateDegreesPerSecond[0] * DEGREE,
    rateDegreesPerSecond[1] * DEGREE,
    rateDegreesPerSecond[2] * DEGREE,
  ];
}

/** angular rate [x, y, z] rad/s of a DeviceMotionEventRotationRate; null when any is missing. */
export function angularRateFromRotationRate(
  rate: DeviceMotionEventRotationRate | null | undefined,
): Vector3 | null {
  if (!rate) return null;
  const { alpha, beta, gamma } = rate;
  if (alpha === null || beta === null || gamma === null) return null;
  if (!Number.isFinite(alpha) || !Number.isFinite(beta) || !Number.isFinite(gamma)) return null;
  return angularRateFromW3c([alpha, beta, gamma]);
}

/**
 * deviceorientation angles (degrees, intrinsic Z-X'-Y'') → quaternion [w, x, y, z], device → earth.
 *
 * Works for Chromium's ranges (beta ∈ [-180, 180), gamma ∈ [-90, 90)) and iOS's
 * (beta ∈ [-90, 90], gamma ∈ [-180, 180]): both describe the same rotation R = Rz·Rx·Ry.
 * Returned with w >= 0, as the Python twin does.
 */
export function orientationFromW3cAngles(
  alphaDegrees: number,
  betaDegrees: number,
  gammaDegrees: number,
): Quaternion {
  const qAlpha = fromAxisAngle(AXIS_Z, alphaDegrees * DEGREE); // first about earth z
  const qBeta = fromAxisAngle(AXIS_X, betaDegrees * DEGREE); // then about the new x'
  const qGamma = fromAxisAngle(AXIS_Y, gammaDegrees * DEGREE); // then about the new y''
  // Intrinsic rotations compose left to right: q = qz(alpha) ⊗ qx(beta) ⊗ qy(gamma).
  return canonical(multiply(multiply(qAlpha, qBeta), qGamma));
}

/** The quaternion of a deviceorientation event; null when the angles are missing (no sensor). */
export function orientationFromEvent(event: DeviceOrientationEvent): Quaternion | null {
  const { alpha, beta, gamma } = event;
  if (alpha === null || beta === null || gamma === null) return null;
  if (!Number.isFinite(alpha) || !Number.isFinite(beta) || !Number.isFinite(gamma)) return null;
  return orientationFromW3cAngles(alpha, beta, gamma);
}

/** iOS Safari's extra deviceorientation fields (not in the W3C interface). */
interface CompassFields {
  webkitCompassHeading?: number | null;
  webkitCompassAccuracy?: number | null;
}

/** An orientation event's quaternion and what its yaw is referenced to. */
export interface ReferencedOrientation {
  q: Quaternion;
  reference: QReference;
}

/**
 * What an orientation event says, referenced:
 * - `deviceorientationabsolute` (Android Chrome; `absolute` true): north-referenced as it is;
 * - `deviceorientation` with iOS's `webkitCompassHeading` (degrees clockwise from north, with a
 *   non-negative `webkitCompassAccuracy`): alpha replaced by 360° − heading, so the earth frame's
 *   y is north (exact with the phone near flat, where iOS measures the heading of its top edge);
 * - any other `deviceorientation`: relative (yaw origin arbitrary).
 * null when the angles are missing (no sensor; Chromium without a magnetometer fires
 * `deviceorientationabsolute` with nulls).
 */
export function referencedOrientation(
  event: DeviceOrientationEvent,
  absoluteEvent: boolean,
): ReferencedOrientation | null {
  const q = orientationFromEvent(event);
  if (q === null) return null;
  if (absoluteEvent || event.absolute) return { q, reference: "absolute" };
  const compass = event as DeviceOrientationEvent & CompassFields;
  const heading = compass.webkitCompassHeading;
  const accuracy = compass.webkitCompassAccuracy;
  const trusted = accuracy === undefined || accuracy === null || accuracy >= 0;
  if (typeof heading === "number" && Number.isFinite(heading) && trusted) {
    const alpha = (((360 - heading) % 360) + 360) % 360;
    return {
      q: orientationFromW3cAngles(alpha, event.beta ?? 0, event.gamma ?? 0),
      reference: "absolute",
    };
  }
  return { q, reference: "relative" };
}

// ------------------------------------------------------------------------- iOS sign inversion

/** +1: the browser follows the spec (face up reads z = +9.8); -1: it reports the opposite sign. */
export type AccelerationSign = 1 | -1;

export interface GravitySignSettings {
  /** Consecutive resting samples needed to decide. */
  restingSamples: number;
  /** m/s², how far |a| may be from standard gravity for a sample to count as resting. */
  gravityTolerance: number;
  /** rad/s, the largest |w| of a resting sample (when the gyroscope is there). */
  angularRateTolerance: number;
  /** s, after this long without a decision the spec's sign (+1) is assumed for good. */
  decisionTimeout: number;
}

export const DEFAULT_GRAVITY_SIGN_SETTINGS: Readonly<GravitySignSettings> = {
  restingSamples: 5,
  gravityTolerance: 1.0,
  angularRateTolerance: 0.2,
  decisionTimeout: 2.0,
};

/**
 * Decides once whether accelerationIncludingGravity has the spec's sign or iOS's historic
 * opposite one, from the first resting samples (|a| ≈ g, small angular rate).
 *
 * The sign test, for a resting phone whose reading is the specific force (pointing up):
 * - with an orientation q (device → earth): the spec reading is R^T·(0, 0, +g), so
 *   a · (q* ⊗ ẑ ⊗ q) > 0 means spec sign, < 0 means inverted;
 * - without one, assume the user holds the phone as they do to tap Start, screen toward them and
 *   top edge up, so the spec reading has a_y + a_z > 0 (face up: z = +9.8; upright: y = +9.8).
 *   Only a clear answer (|a_y + a_z| > g/2) decides.
 * Until it decides, {@link sign} is null: the caller holds samples back so that a whole trial has
 * one convention. After `decisionTimeout` s without a decision it settles on +1 (the spec).
 */
export class GravitySignDetector {
  readonly settings: GravitySignSettings;
  /** null until decided. */
  sign: AccelerationSign | null = null;
  /** How the decision was made, for the UI and tests. */
  reason: "orientation" | "holding" | "timeout" | null = null;
  private restingRun = 0;
  private votes = 0; // sum of +1/-1 over the current resting run
  private firstTime: number | null = null; // s

  constructor(settings: Partial<GravitySignSettings> = {}) {
    this.settings = { ...DEFAULT_GRAVITY_SIGN_SETTINGS, ...settings };
  }

  /** Feed one raw sample (a as the browser gave it); returns the sign once decided. */
  update(
    t: number,
    a: Readonly<Vector3> | null,
    w: Readonly<Vector3> | null,
    q: Readonly<Quaternion> | null,
  ): AccelerationSign | null {
    if (this.sign !== null) return this.sign;
    this.firstTime ??= t;
    const vote = a === null ? 0 : this.vote(a, w, q);
    if (vote === 0) {
      this.restingRun = 0;
      this.votes = 0;
    } else {
      this.restingRun += 1;
      this.votes += vote;
      if (this.restingRun >= this.settings.restingSamples && Math.abs(this.votes) === this.restingRun) {
        this.sign = vote;
        this.reason = q === null ? "holding" : "orientation";
        return this.sign;
      }
    }
    if (t - this.firstTime >= this.settings.decisionTimeout) {
      this.sign = 1;
      this.reason = "timeout";
    }
    return this.sign;
  }

  /** +1 or -1 for a resting sample with a clear sign, 0 otherwise. */
  private vote(
    a: Readonly<Vector3>,
    w: Readonly<Vector3> | null,
    q: Readonly<Quaternion> | null,
  ): AccelerationSign | 0 {
    if (Math.abs(norm3(a) - STANDARD_GRAVITY) > this.settings.gravityTolerance) return 0;
    if (w !== null && norm3(w) > this.settings.angularRateTolerance) return 0;
    if (q !== null) {
      // Earth "up" seen in the device frame: q* ⊗ ẑ ⊗ q.
      const up = rotate(conjugate(q), AXIS_Z);
      const along = a[0] * up[0] + a[1] * up[1] + a[2] * up[2];
      if (Math.abs(along) < 0.5 * STANDARD_GRAVITY) return 0;
      return along > 0 ? 1 : -1;
    }
    const screenAndTop = a[1] + a[2];
    if (Math.abs(screenAndTop) < 0.5 * STANDARD_GRAVITY) return 0;
    return screenAndTop > 0 ? 1 : -1;
  }
}

/** Multiply a device-frame acceleration by the detected sign (the iOS fix). */
export function applyAccelerationSign<V extends Vector3 | null>(a: V, sign: AccelerationSign): V {
  if (a === null || sign === 1) return a;
  return [-a[0], -a[1], -a[2]] as V;
}

// ------------------------------------------------------------------------- events → samples

/** What one devicemotion event says, converted but before the sign fix. */
export interface RawMotion {
  /** s */
  t: number;
  /** m/s², device frame, as the browser reported it. */
  a: Vector3 | null;
  /** m/s², device frame, as the browser reported it. */
  la: Vector3 | null;
  /** rad/s, device frame. */
  w: Vector3 | null;
}

export function rawMotionFromEvent(event: DeviceMotionEvent): RawMotion {
  return {
    t: sampleTime(event.timeStamp),
    a: vectorFromAcceleration(event.accelerationIncludingGravity),
    la: vectorFromAcceleration(event.acceleration),
    w: angularRateFromRotationRate(event.rotationRate),
  };
}

/** A motion event with every field null: no sensor, or (Chromium) access denied. */
export function isEmptyMotion(motion: RawMotion): boolean {
  return motion.a === null && motion.la === null && motion.w === null;
}

/** A motion event the protocol can carry: accelerationIncludingGravity is required there. */
export function isSendableMotion(motion: RawMotion): motion is RawMotion & { a: Vector3 } {
  return motion.a !== null;
}

/**
 * A wire sample from a raw motion, the latest orientation and the decided sign.
 *
 * The sign is applied to `a` (the protocol asks for the spec's sign) and also to `la`: both come
 * from the same platform conversion, so a platform that inverts one inverts the other.
 */
export function sampleFromMotion(
  motion: RawMotion & { a: Vector3 },
  q: Quaternion | null,
  sign: AccelerationSign,
): Sample {
  return {
    t: motion.t,
    a: applyAccelerationSign(motion.a, sign),
    la: applyAccelerationSign(motion.la, sign),
    w: motion.w,
    q,
  };
}

/**
 * Turns motion and orientation events into samples with one acceleration sign per page.
 *
 * Samples wait in {@link held} until the sign is decided (a second or two at most), then come out
 * of {@link take} in time order. Samples whose time does not increase are dropped (the protocol
 * requires strictly increasing times).
 */
export class SensorPipeline {
  readonly gravitySign: GravitySignDetector;
  /** Latest deviceorientation, device → earth; null until one arrives. */
  orientation: Quaternion | null = null;
  /**
   * What {@link orientation} is referenced to: "absolute" once an absolute event came (relative
   * ones are ignored from then on, so a trial's q never mixes two yaw origins), else "relative".
   */
  reference: QReference | null = null;
  private held: { motion: RawMotion & { a: Vector3 }; q: Quaternion | null }[] = [];
  private ready: Sample[] = [];
  private lastTime = -Infinity; // s

  constructor(gravitySign: GravitySignDetector = new GravitySignDetector()) {
    this.gravitySign = gravitySign;
  }

  /** The reference a trial keeps to: orientations of the other one are ignored (null: any). */
  private locked: QReference | null = null;
  /** A trial started before any orientation: it keeps to the first reference that comes. */
  private lockFirst = false;

  /** An orientation event; `reference` "relative" unless said (a plain deviceorientation). */
  onOrientation(q: Quaternion | null, reference: QReference = "relative"): void {
    if (q === null) return;
    if (this.lockFirst) {
      this.locked = reference;
      this.lockFirst = false;
    }
    if (this.locked !== null && reference !== this.locked) return;
    if (reference === "relative" && this.reference === "absolute") return;
    this.orientation = q;
    this.reference = reference;
  }

  /**
   * A trial starts and says its q is `reference` (its trial_start's q_reference): from now on
   * only orientations of that reference are sent (a latest one of the other is forgotten), so
   * the trial's q is what it said, or null. null (no orientation yet, so trial_start did not
   * say): the trial keeps to the first reference that comes, so its q never mixes two yaw
   * origins either.
   */
  /** The trial ended: any reference again (an absolute one preferred once it comes). */
  unlockReference(): void {
    this.locked = null;
    this.lockFirst = false;
  }

  lockReference(reference: QReference | null): void {
    this.locked = reference;
    this.lockFirst = reference === null;
    if (reference !== null && this.reference !== null && this.reference !== reference) {
      this.orientation = null;
      this.reference = null;
    }
  }

  /** Motions dropped because they had no accelerationIncludingGravity. */
  droppedWithoutAcceleration = 0;

  /**
   * Adds one motion; returns false when it was dropped: no accelerationIncludingGravity (the
   * protocol requires `a`), or a time not after the previous one.
   */
  onMotion(motion: RawMotion): boolean {
    if (!isSendableMotion(motion)) {
      if (!isEmptyMotion(motion)) this.droppedWithoutAcceleration += 1;
      return false;
    }
    if (!(motion.t > this.lastTime)) return false;
    this.lastTime = motion.t;
    const q = this.orientation;
    const sign = this.gravitySign.update(motion.t, motion.a, motion.w, q);
    if (sign === null) {
      this.held.push({ motion, q });
      return true;
    }
    for (const item of this.held) this.ready.push(sampleFromMotion(item.motion, item.q, sign));
    this.held = [];
    this.ready.push(sampleFromMotion(motion, q, sign));
    return true;
  }

  /** Samples ready to send, oldest first; they are removed from the pipeline. */
  take(): Sample[] {
    const out = this.ready;
    this.ready = [];
    return out;
  }

  /** Samples at or before t (s) are dropped from now on: a restored trial's clock goes on. */
  continueAfter(t: number): void {
    this.lastTime = Math.max(this.lastTime, t);
  }

  /** Forget held and ready samples (a new trial starts). The decided sign is kept. */
  clear(): void {
    this.held = [];
    this.ready = [];
  }
}
