/** Pose recognition and the calibration wizard's steps, from synthetic readings. */
import { describe, expect, it } from "vitest";
import type { Sample, Vector3 } from "../src/protocol";
import {
  angleBetween,
  describeReading,
  FOUR_POSES,
  GRAVITY,
  POSES,
  SIX_FACE_EXTRA,
  StillnessWindow,
  turnHint,
  type PoseName,
} from "../src/phone/pose";
import { CalibrationWizard } from "../src/phone/wizard";

const G = GRAVITY;
const RATE = 60; // Hz

/** Samples at 60 Hz from t, reading a (optionally plus a wobble of amplitude `shake` m/s²). */
function readings(t0: number, seconds: number, a: Vector3, shake = 0, w: Vector3 | null = [0, 0, 0]): Sample[] {
  const count = Math.round(seconds * RATE);
  return Array.from({ length: count }, (_, i) => {
    const t = t0 + i / RATE;
    const wobble = shake * Math.sin(2 * Math.PI * 3 * t);
    return { t, a: [a[0] + wobble, a[1] - wobble, a[2]], la: null, w, q: null };
  });
}

function up(name: PoseName): Vector3 {
  const axis = POSES[name].up;
  return [axis[0] * G, axis[1] * G, axis[2] * G];
}

function tilted(name: PoseName, degrees: number): Vector3 {
  // Tilt the up axis toward device +x (or +y for the x poses).
  const axis = POSES[name].up;
  const toward: Vector3 = axis[0] !== 0 ? [0, 1, 0] : [1, 0, 0];
  const r = (degrees * Math.PI) / 180;
  return [
    G * (axis[0] * Math.cos(r) + toward[0] * Math.sin(r)),
    G * (axis[1] * Math.cos(r) + toward[1] * Math.sin(r)),
    G * (axis[2] * Math.cos(r) + toward[2] * Math.sin(r)),
  ];
}

describe("poses", () => {
  it("name the resting position of each axis up, as the server's face names do", () => {
    expect(describeReading(up("face_up"))).toBe("lying face up");
    expect(describeReading(up("face_down"))).toBe("lying face down");
    expect(describeReading(up("bottom_edge"))).toBe("standing on its bottom edge");
    expect(describeReading(up("top_edge"))).toBe("standing on its top edge");
    expect(describeReading(up("left_edge"))).toBe("standing on its left edge");
    expect(describeReading(up("right_edge"))).toBe("standing on its right edge");
  });

  it("cover each axis up in the four poses and down in the extension", () => {
    const ups = new Set([...FOUR_POSES, ...SIX_FACE_EXTRA].map((name) => POSES[name].up.join(",")));
    expect(ups.size).toBe(6);
    expect(FOUR_POSES).toEqual(["face_up", "bottom_edge", "left_edge", "face_up_again"]);
  });

  it("say which part to lower when close, and where the phone is when far off", () => {
    const face = POSES.face_up;
    expect(turnHint(tilted("face_up", 5), face)).toBe(""); // within tolerance
    expect(turnHint(tilted("face_up", 20), face)).toBe("Almost: tilt it so the right edge comes down (20° off).");
    expect(turnHint([0, -G * Math.sin(0.4), G * Math.cos(0.4)], face)).toContain("bottom edge comes down");
    // Standing on its left edge the top edge points left: clockwise brings it up.
    expect(turnHint(up("left_edge"), POSES.bottom_edge)).toBe(
      "It is standing on its left edge; turn it clockwise (as you look at the screen) until the top edge points up.",
    );
    expect(turnHint(up("right_edge"), POSES.bottom_edge)).toContain("counter-clockwise");
    expect(turnHint(up("face_down"), POSES.face_up)).toContain("turn it over until the screen faces up");
    expect(turnHint(up("face_up"), POSES.bottom_edge)).toBe(
      "It is lying face up; tip it until the top edge points up.",
    );
    expect(angleBetween(up("face_up"), up("face_down"))).toBeCloseTo(180);
  });
});

describe("StillnessWindow", () => {
  it("waits for half a second of samples, then judges still, moving and wrong", () => {
    const window = new StillnessWindow();
    for (const sample of readings(0, 0.2, up("face_up"))) window.add(sample);
    expect(window.judge(POSES.face_up).feedback).toBe("waiting");
    for (const sample of readings(0.2, 0.6, up("face_up"))) window.add(sample);
    expect(window.judge(POSES.face_up).feedback).toBe("holding");
    expect(window.judge(POSES.bottom_edge).feedback).toBe("wrong");
    for (const sample of readings(0.8, 0.6, up("face_up"), 0.5)) window.add(sample);
    expect(window.judge(POSES.face_up).feedback).toBe("moving");
  });

  it("counts a turning phone (gyroscope) as moving even when the accelerometer is quiet", () => {
    const window = new StillnessWindow();
    for (const sample of readings(0, 0.6, up("face_up"), 0, [0, 0, 0.5])) window.add(sample);
    expect(window.judge(POSES.face_up).feedback).toBe("moving");
  });

  it("accepts the noise of a phone on a table in Chrome (rounded to 0.1 m/s²)", () => {
    const window = new StillnessWindow();
    const samples = readings(0, 0.6, up("face_up")).map((sample, i) => ({
      ...sample,
      a: sample.a.map((v, k) => Math.round((v + 0.04 * Math.sin(i * 1.7 + k)) * 10) / 10) as Vector3,
    }));
    for (const sample of samples) window.add(sample);
    expect(window.judge(POSES.face_up).feedback).toBe("holding");
  });
});

describe("CalibrationWizard", () => {
  function hold(wizard: CalibrationWizard, t: number, seconds: number, a: Vector3, shake = 0): number {
    wizard.feed(readings(t, seconds, a, shake));
    return t + seconds;
  }

  it("walks the four poses, refusing a wrong one, then offers the six-face extension", () => {
    const wizard = new CalibrationWizard(2);
    wizard.begin();
    expect(wizard.state).toMatchObject({ phase: "pose", step: 0, pose: "face_up" });
    let t = hold(wizard, 0, 2.8, up("face_up"));
    expect(wizard.state).toMatchObject({ step: 1, pose: "bottom_edge" });
    expect(wizard.state.held[0]?.name).toBe("face_up");
    expect(wizard.state.held[0]?.residualMg).toBeCloseTo(0, 6);

    t = hold(wizard, t, 3, up("left_edge")); // still, but the wrong pose: not taken
    expect(wizard.state).toMatchObject({ step: 1, feedback: "wrong", progress: 0 });
    expect(wizard.state.hint).toContain("left edge");

    t = hold(wizard, t, 1.5, up("bottom_edge"));
    expect(wizard.state.feedback).toBe("holding");
    expect(wizard.state.progress).toBeGreaterThan(0.4);
    t = hold(wizard, t, 0.5, up("bottom_edge"), 0.6); // moved: the count starts again
    expect(wizard.state).toMatchObject({ step: 1, progress: 0 });
    t = hold(wizard, t, 2.8, up("bottom_edge"));
    t = hold(wizard, t, 2.8, up("left_edge"));
    t = hold(wizard, t, 2.8, up("face_up"));
    expect(wizard.state.phase).toBe("offer_six");
    expect(wizard.state.held.map((held) => held.name)).toEqual(FOUR_POSES);

    wizard.extend();
    expect(wizard.state).toMatchObject({ phase: "pose", method: "six_face", step: 4, pose: "face_down" });
    t = hold(wizard, t, 2.8, up("face_down"));
    t = hold(wizard, t, 2.8, up("top_edge"));
    hold(wizard, t, 2.8, up("right_edge"));
    expect(wizard.state.phase).toBe("fitting");
    expect(wizard.state.held).toHaveLength(7);
  });

  it("shows the raw |g| residual of each pose it held", () => {
    const wizard = new CalibrationWizard(1);
    wizard.begin();
    hold(wizard, 0, 1.8, [0, 0, G * 1.02]); // a 2 % gain error
    expect(wizard.state.held[0]?.residualMg).toBeCloseTo(20, 3);
  });

  it("takes the server's answer, or its reason", () => {
    const wizard = new CalibrationWizard(10);
    wizard.begin();
    wizard.finish();
    expect(wizard.state.phase).toBe("fitting");
    wizard.failed("found 2 still poses");
    expect(wizard.state).toMatchObject({ phase: "failed", error: "found 2 still poses" });
  });
});
