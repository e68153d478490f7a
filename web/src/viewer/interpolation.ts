/**
 * Smooth display between pose updates.
 *
 * Poses arrive once per batch (about every 50 ms, with network jitter); the screen refreshes at
 * 60 Hz or more. {@link PoseInterpolator} keeps the last few keyframes (phone time t, position,
 * orientation) and answers the pose at any phone time by linear interpolation of the position
 * and spherical interpolation (slerp) of the orientation. {@link PlaybackClock} maps the page's
 * clock to phone time: it runs at real speed, a little behind the newest keyframe (so there is
 * always a keyframe on both sides), and is pulled gently toward that target instead of jumping
 * when a batch arrives early or late. Pure maths: no three.js, no DOM.
 */

import type { Quaternion, Vector3 } from "../protocol";

export interface Keyframe {
  /** s, phone clock */
  t: number;
  p: Vector3;
  /** [w, x, y, z] device → start frame */
  q: Quaternion;
}

/** Spherical interpolation from a to b (unit quaternions), shortest way, fraction u in [0, 1]. */
export function slerp(a: Readonly<Quaternion>, b: Readonly<Quaternion>, u: number): Quaternion {
  let dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3];
  const sign = dot < 0 ? -1 : 1; // q and −q are the same rotation: take the short way
  dot *= sign;
  let wa: number;
  let wb: number;
  if (dot > 0.9995) {
    wa = 1 - u; // nearly equal: linear, then normalise
    wb = u;
  } else {
    const angle = Math.acos(Math.min(1, dot));
    const sine = Math.sin(angle);
    wa = Math.sin((1 - u) * angle) / sine;
    wb = Math.sin(u * angle) / sine;
  }
  const out: Quaternion = [
    wa * a[0] + sign * wb * b[0],
    wa * a[1] + sign * wb * b[1],
    wa * a[2] + sign * wb * b[2],
    wa * a[3] + sign * wb * b[3],
  ];
  const norm = Math.hypot(out[0], out[1], out[2], out[3]) || 1;
  return [out[0] / norm, out[1] / norm, out[2] / norm, out[3] / norm];
}

const KEYFRAMES = 64; // kept per phone (about 3 s of batches)

export class PoseInterpolator {
  private readonly frames: Keyframe[] = [];

  /** capacity: keyframes kept (the oldest go); Infinity for a whole recorded trajectory. */
  constructor(private readonly capacity: number = KEYFRAMES) {}

  /** Add a keyframe; one not later than the newest is ignored. */
  push(frame: Keyframe): void {
    const last = this.frames[this.frames.length - 1];
    if (last !== undefined && !(frame.t > last.t)) return;
    this.frames.push({ t: frame.t, p: [...frame.p], q: [...frame.q] });
    if (this.frames.length > this.capacity) this.frames.shift();
  }

  clear(): void {
    this.frames.length = 0;
  }

  get size(): number {
    return this.frames.length;
  }

  get newest(): Keyframe | undefined {
    return this.frames[this.frames.length - 1];
  }

  get oldest(): Keyframe | undefined {
    return this.frames[0];
  }

  /** The pose at phone time t: interpolated inside, held at the ends. */
  at(t: number): Keyframe | null {
    const frames = this.frames;
    const first = frames[0];
    const last = frames[frames.length - 1];
    if (first === undefined || last === undefined) return null;
    if (t <= first.t) return { t, p: [...first.p], q: [...first.q] };
    if (t >= last.t) return { t, p: [...last.p], q: [...last.q] };
    let low = 0;
    let high = frames.length - 1;
    while (high - low > 1) {
      const middle = (low + high) >> 1;
      if ((frames[middle]?.t ?? Infinity) <= t) low = middle;
      else high = middle;
    }
    const a = frames[low] ?? first;
    const b = frames[high] ?? last;
    const u = (t - a.t) / (b.t - a.t);
    return {
      t,
      p: [a.p[0] + (b.p[0] - a.p[0]) * u, a.p[1] + (b.p[1] - a.p[1]) * u, a.p[2] + (b.p[2] - a.p[2]) * u],
      q: slerp(a.q, b.q, u),
    };
  }
}

const MIN_DELAY = 0.03; // s behind the newest keyframe, at least
const MAX_DELAY = 0.3; // s, at most
const DELAY_INTERVALS = 1.5; // keyframe intervals behind the newest
const PULL = 0.08; // fraction of the clock's error removed per frame
const SNAP = 1.0; // s: farther than this from the target, jump

/** Phone time to display, following the newest keyframe at real speed. */
export class PlaybackClock {
  /** s, phone time on screen; NaN until the first keyframe. */
  time = Number.NaN;
  private interval = 0.05; // s, smoothed time between keyframes
  private lastKeyframe = Number.NaN;
  private lastNow = Number.NaN;

  /** A keyframe with phone time t arrived. */
  keyframe(t: number): void {
    if (Number.isFinite(this.lastKeyframe) && t > this.lastKeyframe) {
      this.interval += 0.1 * (t - this.lastKeyframe - this.interval);
    }
    this.lastKeyframe = t;
  }

  get delay(): number {
    return Math.min(MAX_DELAY, Math.max(MIN_DELAY, DELAY_INTERVALS * this.interval));
  }

  /** Advance to page time now (s); returns the phone time to draw. */
  advance(now: number): number {
    if (!Number.isFinite(this.lastKeyframe)) return Number.NaN;
    const target = this.lastKeyframe - this.delay;
    if (!Number.isFinite(this.time) || Math.abs(target - this.time) > SNAP) {
      this.time = target;
    } else {
      const elapsed = Number.isFinite(this.lastNow) ? Math.max(0, Math.min(0.25, now - this.lastNow)) : 0;
      this.time += elapsed;
      this.time += PULL * (target - this.time);
      if (this.time > this.lastKeyframe) this.time = this.lastKeyframe; // never run ahead of data
    }
    this.lastNow = now;
    return this.time;
  }
}
