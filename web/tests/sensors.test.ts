/** The sign test for accelerationIncludingGravity, and the pipeline that applies it once. */
import { describe, expect, it } from "vitest";
import {
  GravitySignDetector,
  orientationFromW3cAngles,
  SensorPipeline,
  STANDARD_GRAVITY,
  vectorFromAcceleration,
  type RawMotion,
} from "../src/phone/sensors";
import { rotate, conjugate } from "../src/math/quaternion";
import type { Quaternion, Vector3 } from "../src/protocol";

const G = STANDARD_GRAVITY;

function resting(t: number, a: Vector3): RawMotion {
  return { t, a, la: [0, 0, 0], w: [0, 0, 0] };
}

describe("GravitySignDetector", () => {
  it("keeps the spec's sign for a face-up phone reading z = +g", () => {
    const detector = new GravitySignDetector();
    let sign = null;
    for (let i = 0; i < 5; i += 1) sign = detector.update(i * 0.016, [0, 0, G], [0, 0, 0], [1, 0, 0, 0]);
    expect(sign).toBe(1);
    expect(detector.reason).toBe("orientation");
  });

  it("flips a face-up phone reading z = −g (iOS's historic sign)", () => {
    const detector = new GravitySignDetector();
    let sign = null;
    for (let i = 0; i < 5; i += 1) sign = detector.update(i * 0.016, [0, 0, -G], [0, 0, 0], [1, 0, 0, 0]);
    expect(sign).toBe(-1);
  });

  it("uses the orientation for a tilted phone", () => {
    const q: Quaternion = orientationFromW3cAngles(30, 50, -20);
    const specReading = rotate(conjugate(q), [0, 0, G]); // R^T (0, 0, g)
    const inverted: Vector3 = [-specReading[0], -specReading[1], -specReading[2]];
    const spec = new GravitySignDetector();
    const ios = new GravitySignDetector();
    for (let i = 0; i < 5; i += 1) {
      spec.update(i * 0.016, specReading, null, q);
      ios.update(i * 0.016, inverted, null, q);
    }
    expect(spec.sign).toBe(1);
    expect(ios.sign).toBe(-1);
  });

  it("without an orientation, reads the way a phone is held (upright: y = +g)", () => {
    const detector = new GravitySignDetector();
    for (let i = 0; i < 5; i += 1) detector.update(i * 0.016, [0, -G, 0], [0, 0, 0], null);
    expect(detector.sign).toBe(-1);
    expect(detector.reason).toBe("holding");
  });

  it("does not decide while the phone moves, then settles on the spec after the timeout", () => {
    const detector = new GravitySignDetector({ decisionTimeout: 1.0 });
    let t = 0;
    for (; t < 0.99; t += 0.016) expect(detector.update(t, [3, 0, 15], [1, 0, 0], null)).toBeNull();
    expect(detector.update(1.0, [3, 0, 15], [1, 0, 0], null)).toBe(1);
    expect(detector.reason).toBe("timeout");
  });

  it("needs consecutive agreeing resting samples", () => {
    const detector = new GravitySignDetector();
    detector.update(0, [0, 0, G], null, [1, 0, 0, 0]);
    detector.update(0.016, [0, 0, G], null, [1, 0, 0, 0]);
    detector.update(0.032, [0, 0, -G], null, [1, 0, 0, 0]); // disagreement: the run is not unanimous
    detector.update(0.048, [0, 0, G], null, [1, 0, 0, 0]);
    expect(detector.update(0.064, [0, 0, G], null, [1, 0, 0, 0])).toBeNull();
  });
});

describe("SensorPipeline", () => {
  it("holds samples until the sign is known, then flips all of them", () => {
    const pipeline = new SensorPipeline();
    pipeline.onOrientation([1, 0, 0, 0]);
    for (let i = 0; i < 4; i += 1) pipeline.onMotion(resting(i * 0.016, [0.1, 0, -G]));
    expect(pipeline.take()).toEqual([]);
    pipeline.onMotion(resting(0.064, [0.1, 0, -G]));
    const samples = pipeline.take();
    expect(samples).toHaveLength(5);
    for (const sample of samples) {
      expect(sample.a).toEqual([-0.1, -0, G]);
      expect(sample.q).toEqual([1, 0, 0, 0]);
    }
  });

  it("drops motions without acceleration and times that do not increase", () => {
    const pipeline = new SensorPipeline(new GravitySignDetector({ restingSamples: 1 }));
    expect(pipeline.onMotion({ t: 1, a: null, la: null, w: null })).toBe(false);
    expect(pipeline.onMotion(resting(1, [0, 0, G]))).toBe(true);
    expect(pipeline.onMotion(resting(1, [0, 0, G]))).toBe(false);
    expect(pipeline.onMotion(resting(0.5, [0, 0, G]))).toBe(false);
    expect(pipeline.take().map((sample) => sample.t)).toEqual([1]);
  });

  it("sends q = null until an orientation event arrives", () => {
    const pipeline = new SensorPipeline(new GravitySignDetector({ restingSamples: 1 }));
    pipeline.onMotion(resting(1, [0, 0, G]));
    pipeline.onOrientation(orientationFromW3cAngles(0, 0, 0));
    pipeline.onMotion(resting(2, [0, 0, G]));
    expect(pipeline.take().map((sample) => sample.q)).toEqual([null, [1, 0, 0, 0]]);
  });
});

describe("vectorFromAcceleration", () => {
  it("is null when any axis is missing", () => {
    expect(vectorFromAcceleration({ x: 1, y: null, z: 2 })).toBeNull();
    expect(vectorFromAcceleration(null)).toBeNull();
    expect(vectorFromAcceleration({ x: 1, y: 2, z: 3 })).toEqual([1, 2, 3]);
  });
});
