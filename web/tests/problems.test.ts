import { describe, expect, it } from "vitest";
import { describeProblem, diagnose, type ProblemFacts } from "../src/phone/problems";

const facts = (overrides: Partial<ProblemFacts>): ProblemFacts => ({
  secureContext: true, hasDeviceMotionEvent: true, permission: "granted", usefulEvents: 0, emptyEvents: 0, ...overrides,
});

describe("diagnose", () => {
  it.each([
    [{ usefulEvents: 3 }, null],
    [{ secureContext: false, hasDeviceMotionEvent: false }, "insecure_context"],
    [{ hasDeviceMotionEvent: false }, "unsupported"],
    [{ permission: "denied" as const }, "permission_denied"],
    [{ emptyEvents: 1 }, "no_sensor"],
    [{}, "no_events"],
  ])("%o → %s", (overrides, expected) => {
    expect(diagnose(facts(overrides))).toBe(expected);
  });

  it("tells an insecure page how to get motion data", () => {
    const text = describeProblem("insecure_context", { protocol: "http:", host: "192.168.1.5:8000", port: "8000" } as Location);
    expect(text).toContain("https://");
    expect(text).toContain("adb reverse tcp:8000 tcp:8000");
    expect(text).toContain("http://localhost:8000/phone/");
  });
});
