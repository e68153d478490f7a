import { describe, expect, it } from "vitest";
import { PlaybackClock, PoseInterpolator, slerp } from "../src/viewer/interpolation";
import type { Quaternion } from "../src/protocol";

const yaw = (angle: number): Quaternion => [Math.cos(angle / 2), 0, 0, Math.sin(angle / 2)];
const angleOf = (q: Quaternion): number => 2 * Math.atan2(q[3], q[0]);

describe("slerp", () => {
  it("interpolates the angle linearly and keeps unit norm", () => {
    const q = slerp(yaw(0), yaw(Math.PI / 2), 0.25);
    expect(angleOf(q)).toBeCloseTo(Math.PI / 8, 10);
    expect(Math.hypot(...q)).toBeCloseTo(1, 12);
  });

  it("takes the short way when the signs differ", () => {
    const b = yaw(0.2).map((v) => -v) as Quaternion; // the same rotation as yaw(0.2)
    const q = slerp(yaw(0), b, 0.5);
    const sign = q[0] < 0 ? -1 : 1;
    expect(angleOf(q.map((v) => v * sign) as Quaternion)).toBeCloseTo(0.1, 10);
  });

  it("returns the ends at 0 and 1", () => {
    expect(slerp(yaw(0.3), yaw(1.1), 0)[3]).toBeCloseTo(yaw(0.3)[3], 12);
    expect(slerp(yaw(0.3), yaw(1.1), 1)[3]).toBeCloseTo(yaw(1.1)[3], 12);
  });
});

describe("PoseInterpolator", () => {
  it("interpolates position and orientation between keyframes and holds at the ends", () => {
    const interpolator = new PoseInterpolator();
    interpolator.push({ t: 1, p: [0, 0, 0], q: yaw(0) });
    interpolator.push({ t: 2, p: [1, 2, 0], q: yaw(1) });
    interpolator.push({ t: 1.5, p: [9, 9, 9], q: yaw(3) }); // not later: ignored
    const middle = interpolator.at(1.25);
    expect(middle?.p).toEqual([0.25, 0.5, 0]);
    expect(angleOf(middle!.q)).toBeCloseTo(0.25, 10);
    expect(interpolator.at(0)?.p).toEqual([0, 0, 0]);
    expect(interpolator.at(5)?.p).toEqual([1, 2, 0]);
    expect(new PoseInterpolator().at(1)).toBeNull();
  });
});

describe("PlaybackClock", () => {
  it("runs at real speed behind the newest keyframe and never ahead of it", () => {
    const clock = new PlaybackClock();
    expect(Number.isNaN(clock.advance(0))).toBe(true);
    for (let k = 0; k <= 40; k += 1) clock.keyframe(10 + 0.05 * k); // 20 Hz batches
    const start = clock.advance(100);
    expect(start).toBeCloseTo(12 - clock.delay, 10);
    expect(clock.delay).toBeGreaterThan(0.03);
    // 16 ms later with no new keyframe: moved on by about 16 ms (pulled a little toward target)
    const next = clock.advance(100.016);
    expect(next - start).toBeGreaterThan(0.01);
    expect(next - start).toBeLessThan(0.017);
    // a long stall: held at the newest keyframe
    let t = next;
    for (let k = 1; k < 100; k += 1) t = clock.advance(100.016 + k * 0.016);
    expect(t).toBeLessThanOrEqual(12);
    expect(t).toBeCloseTo(12, 2);
  });
});
