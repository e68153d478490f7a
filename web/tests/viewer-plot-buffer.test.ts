import { describe, expect, it } from "vitest";
import { parseSeries, SeriesBuffer, type PoseSeries } from "../src/viewer/plot-buffer";

function series(times: number[]): PoseSeries {
  return {
    t: times,
    a: times.map((t) => [t, 0, 9.81]),
    a_world: times.map(() => [0.1, 0.2, 0.3]),
    w: times.map(() => [NaN, 0, 0]),
    v: times.map((t) => [0, t, 0]),
    rest: times.map((t) => t <= 1),
  };
}

describe("SeriesBuffer", () => {
  it("keeps the last N seconds, relative to the newest sample", () => {
    const buffer = new SeriesBuffer(100);
    buffer.push(series([0, 0.5, 1, 1.5, 2]));
    const data = buffer.window(1);
    expect(data[0]).toEqual([-1, -0.5, 0]);
    expect(data[1]).toEqual([1, 1.5, 2]); // ax
    expect(data[3]).toEqual([9.81, 9.81, 9.81]); // az
    expect(data[7]).toEqual([null, null, null]); // wx NaN → a gap
    expect(data[11]).toEqual([1, 1.5, 2]); // vy
    expect(data[13]).toEqual([1, 0, 0]); // rest
  });

  it("drops the oldest when full and skips samples that are not later", () => {
    const buffer = new SeriesBuffer(3);
    buffer.push(series([0, 1, 2, 3]));
    buffer.push(series([2.5, 4]));
    expect(buffer.count).toBe(3);
    expect(buffer.window(100)[0]).toEqual([-2, -1, 0]);
    expect(buffer.window(100)[1]).toEqual([2, 3, 4]);
  });
});

describe("parseSeries", () => {
  it("accepts the contract's shape and refuses mismatched lengths", () => {
    expect(parseSeries({ t: [1], a: [[0, 0, 9.8]], a_world: [[0, 0, 0]], w: [[0, 0, 0]], v: [[0, 0, 0]], rest: [true] })?.rest).toEqual([true]);
    expect(parseSeries({ t: [1, 2], a: [[0, 0, 9.8]] })).toBeNull();
    expect(parseSeries(undefined)).toBeNull();
    expect(parseSeries({ t: [1], a: null })?.a[0]?.every(Number.isNaN)).toBe(true);
  });
});
