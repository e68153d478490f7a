/** The phone's conversions against the vectors the Python twin (core/frames.py) wrote. */
import { describe, expect, it } from "vitest";
import { angularRateFromW3c, orientationFromW3cAngles } from "../src/phone/sensors";
import { readJson } from "./shared";

interface FrameVectors {
  orientation: { alpha: number; beta: number; gamma: number; q: [number, number, number, number] }[];
  rotation_rate: { deg_s: [number, number, number]; rad_s: [number, number, number] }[];
}

const vectors = readJson("vectors", "frames.json") as FrameVectors;
const TOLERANCE = 1e-9;

describe("shared/vectors/frames.json", () => {
  it("has vectors to check", () => {
    expect(vectors.orientation.length).toBeGreaterThan(10);
    expect(vectors.rotation_rate.length).toBeGreaterThan(2);
  });

  it.each(vectors.orientation.map((v) => [`${v.alpha}, ${v.beta}, ${v.gamma}`, v] as const))(
    "deviceorientation (%s)° → quaternion",
    (_, vector) => {
      const q = orientationFromW3cAngles(vector.alpha, vector.beta, vector.gamma);
      // Equal up to sign: q and −q are the same rotation.
      const dot = q.reduce((sum, value, index) => sum + value * (vector.q[index] ?? NaN), 0);
      const sign = dot < 0 ? -1 : 1;
      q.forEach((value, index) => {
        expect(Math.abs(sign * value - (vector.q[index] ?? NaN))).toBeLessThan(TOLERANCE);
      });
    },
  );

  it.each(vectors.rotation_rate.map((v) => [v.deg_s.join(", "), v] as const))(
    "rotationRate [%s] deg/s → rad/s about x, y, z",
    (_, vector) => {
      const w = angularRateFromW3c(vector.deg_s);
      w.forEach((value, index) => {
        expect(Math.abs(value - (vector.rad_s[index] ?? NaN))).toBeLessThan(TOLERANCE);
      });
    },
  );
});
