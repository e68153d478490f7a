/** Measured rate, jitter and the timing warnings, from event times. */
import { describe, expect, it } from "vitest";
import { RateMeter, rateWarning } from "../src/phone/rate";

function meterWith(times: number[]): RateMeter {
  const meter = new RateMeter();
  for (const t of times) meter.add(t);
  return meter;
}

describe("RateMeter", () => {
  it("has no jitter for evenly spaced events", () => {
    const meter = meterWith(Array.from({ length: 121 }, (_, i) => 10 + i / 60));
    expect(meter.rateHz).toBeCloseTo(60, 6);
    expect(meter.jitterMs).toBeCloseTo(0, 6);
    expect(meter.maxGapMs).toBeCloseTo(1000 / 60, 6);
  });

  it("gives the standard deviation of the intervals as jitter (ms)", () => {
    // Intervals alternate 10 ms and 30 ms: mean 20 ms, standard deviation 10 ms.
    const times: number[] = [0];
    for (let i = 0; i < 60; i += 1) times.push((times[times.length - 1] ?? 0) + (i % 2 === 0 ? 0.01 : 0.03));
    const meter = meterWith(times);
    expect(meter.rateHz).toBeCloseTo(50, 6);
    expect(meter.jitterMs).toBeCloseTo(10, 6);
    expect(meter.maxGapMs).toBeCloseTo(30, 6);
  });

  it("keeps only the last two seconds", () => {
    const slow = Array.from({ length: 60 }, (_, i) => i / 20); // 20 Hz for 3 s
    const fast = Array.from({ length: 120 }, (_, i) => 3 + (i + 1) / 60); // then 60 Hz for 2 s
    expect(meterWith([...slow, ...fast]).rateHz).toBeCloseTo(60, 0);
  });
});

describe("rateWarning", () => {
  it("warns under 30 Hz once a second of events is in, and when events stop", () => {
    const slow = meterWith(Array.from({ length: 30 }, (_, i) => i / 25)); // 25 Hz over 1.16 s
    expect(rateWarning(slow, 1.17, true)).toBe("low");
    expect(rateWarning(slow, 1.17, false)).toBeNull(); // not recording: nothing to warn about
    const fine = meterWith(Array.from({ length: 120 }, (_, i) => i / 60));
    expect(rateWarning(fine, 2.0, true)).toBeNull();
    expect(rateWarning(fine, 2.6, true)).toBe("stopped"); // 0.6 s without an event
    const young = meterWith([0, 0.04, 0.08]); // 25 Hz, but only 80 ms of events: not judged yet
    expect(rateWarning(young, 0.09, true)).toBeNull();
  });
});
