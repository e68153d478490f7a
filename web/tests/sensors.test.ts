/** The sign test for accelerationIncludingGravity, and the pipeline that applies it once. */
import { describe, expect, it } from "vitest";
import {
  GravitySignDetector,
  orientationFromW3cAngles,
  referencedOrientation,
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

describe("referencedOrientation and the trial's q reference", () => {
  function event(fields: Record<string, unknown>): DeviceOrientationEvent {
    return { alpha: 30, beta: 10, gamma: -5, absolute: false, ...fields } as unknown as DeviceOrientationEvent;
  }

  it("says absolute for deviceorientationabsolute and relative for a plain deviceorientation", () => {
    expect(referencedOrientation(event({}), true)?.reference).toBe("absolute");
    expect(referencedOrientation(event({ absolute: true }), false)?.reference).toBe("absolute");
    const relative = referencedOrientation(event({}), false);
    expect(relative?.reference).toBe("relative");
    expect(relative?.q).toEqual(orientationFromW3cAngles(30, 10, -5));
    expect(referencedOrientation(event({ alpha: null }), true)).toBeNull();
  });

  it("turns iOS's compass heading into an absolute alpha (360° − heading)", () => {
    const flat = referencedOrientation(event({ alpha: 123, beta: 0, gamma: 0, webkitCompassHeading: 90 }), false);
    expect(flat?.reference).toBe("absolute");
    // Heading 90° (the top edge points east): alpha = 270°, the device's y axis is earth +x.
    const top = rotate(flat!.q, [0, 1, 0]);
    expect(top[0]).toBeCloseTo(1, 9);
    expect(top[1]).toBeCloseTo(0, 9);
    // An uncalibrated compass (accuracy −1) is no heading: the event stays relative.
    const untrusted = event({ webkitCompassHeading: 90, webkitCompassAccuracy: -1 });
    expect(referencedOrientation(untrusted, false)?.reference).toBe("relative");
  });

  it("prefers an absolute orientation once one came, and keeps to the reference a trial locked", () => {
    const pipeline = new SensorPipeline();
    const a: Quaternion = [1, 0, 0, 0];
    const b: Quaternion = orientationFromW3cAngles(40, 0, 0);
    pipeline.onOrientation(a, "relative");
    expect(pipeline.reference).toBe("relative");
    pipeline.onOrientation(b, "absolute");
    pipeline.onOrientation(a, "relative"); // ignored: the absolute one is there
    expect(pipeline.orientation).toEqual(b);
    expect(pipeline.reference).toBe("absolute");

    const locked = new SensorPipeline();
    locked.onOrientation(a, "relative");
    locked.lockReference("absolute"); // the trial said absolute: the relative q is forgotten
    expect(locked.orientation).toBeNull();
    locked.onOrientation(a, "relative");
    expect(locked.orientation).toBeNull();
    locked.onOrientation(b, "absolute");
    expect(locked.orientation).toEqual(b);
  });

  it("keeps a trial started before any orientation to the first reference that comes", () => {
    const pipeline = new SensorPipeline();
    pipeline.lockReference(null);
    const b: Quaternion = orientationFromW3cAngles(40, 0, 0);
    pipeline.onOrientation([1, 0, 0, 0], "relative");
    pipeline.onOrientation(b, "absolute"); // ignored: the trial's q is relative from its first
    expect(pipeline.orientation).toEqual([1, 0, 0, 0]);
    expect(pipeline.reference).toBe("relative");
    // After the trial the absolute one is taken again, for the next trial to say so.
    pipeline.unlockReference();
    pipeline.onOrientation(b, "absolute");
    expect(pipeline.reference).toBe("absolute");
  });
});
