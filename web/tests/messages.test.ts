/** The phone's messages against shared/protocol/examples and the server's rules. */
import { describe, expect, it } from "vitest";
import { buildBatch, buildHello, buildPing, buildTrialStart, buildTrialStop } from "../src/phone/messages";
import { sampleFromMotion } from "../src/phone/sensors";
import type { Sample } from "../src/protocol";
import { checkPhoneMessage } from "../src/protocol-check";
import { jsonFiles } from "./shared";

type Json = Record<string, unknown>;

const good = new Map(jsonFiles("protocol", "examples", "good") as [string, Json][]);
const bad = jsonFiles("protocol", "examples", "bad") as [string, { expect: string; message: unknown }][];

function example(name: string): Json {
  const found = good.get(name);
  if (!found) throw new Error(`missing shared example ${name}`);
  return found;
}

/** A description of a JSON value's shape: key names and value types, recursively. */
function shape(value: unknown): unknown {
  if (value === null) return "null";
  if (Array.isArray(value)) {
    // Fixed-length numeric vectors (a, w, q, …) keep their length; other arrays their items' shape.
    if (value.every((item) => typeof item === "number")) return `number[${value.length}]`;
    return value.map(shape);
  }
  if (typeof value === "object") {
    return Object.fromEntries(
      Object.entries(value as Json)
        .sort(([a], [b]) => a.localeCompare(b))
        .map(([key, item]) => [key, shape(item)]),
    );
  }
  return typeof value;
}

describe("builders match the good examples key for key and type for type", () => {
  it("hello", () => {
    const reference = example("hello.json");
    const built = buildHello({
      deviceId: reference["device_id"] as string,
      userAgent: reference["user_agent"] as string,
      label: reference["label"] as string,
    });
    expect(shape(built)).toEqual(shape(reference));
    expect(built).toEqual(reference);
  });

  it("hello without a label leaves label out and keeps the required keys", () => {
    const built = buildHello({ deviceId: "abc-DEF_123", userAgent: "Mozilla/5.0" }) as unknown as Json;
    expect(Object.keys(built).sort()).toEqual(["device_id", "protocol", "type", "user_agent"]);
    expect(checkPhoneMessage(JSON.stringify(built))).toEqual({ ok: true });
  });

  it("hello that resumes a trial carries the device token", () => {
    const reference = example("hello_resume.json");
    const built = buildHello({
      deviceId: reference["device_id"] as string,
      userAgent: "",
      deviceToken: reference["device_token"] as string,
      trialId: reference["trial_id"] as string,
    });
    expect({ ...built, user_agent: undefined }).toEqual({ ...reference, user_agent: undefined });
    expect(() => buildHello({ deviceId: "abc", userAgent: "", trialId: "T1" })).toThrow();
  });

  it("hello refuses a device id the server would refuse", () => {
    expect(() => buildHello({ deviceId: "../../etc", userAgent: "" })).toThrow();
  });

  it("trial_start", () => {
    const reference = example("trial_start.json");
    const built = buildTrialStart({
      name: reference["name"] as string,
      kind: "trial",
      tracker: reference["tracker"] as string,
    });
    expect(built).toEqual(reference);
    // What the page sends: kind only.
    expect(buildTrialStart()).toEqual({ type: "trial_start", kind: "trial" });
  });

  it("trial_start says what the samples' q is (absolute: north-referenced)", () => {
    const reference = example("trial_start_absolute.json");
    const built = buildTrialStart({ name: reference["name"] as string, kind: "trial", qReference: "absolute" });
    expect(built).toEqual(reference);
    expect(buildTrialStart({ qReference: null })).toEqual({ type: "trial_start", kind: "trial" });
  });

  it("trial_stop and ping", () => {
    expect(buildTrialStop()).toEqual(example("trial_stop.json"));
    expect(buildPing(3)).toEqual(example("ping.json"));
  });

  it("batch: the example's samples come back unchanged", () => {
    const reference = example("batch.json");
    const built = buildBatch(reference["seq"] as number, reference["samples"] as Sample[]);
    expect(shape(built)).toEqual(shape(reference));
    expect(built).toEqual(reference);
  });

  it("batch: a sample made from a motion event has the full example sample's keys and types", () => {
    const referenceSample = (example("batch.json")["samples"] as Json[])[0];
    const sample = sampleFromMotion(
      { t: 12.016, a: [0.1, -0.2, 9.8], la: [0, 0, 0], w: [0.001, 0, -0.003] },
      [1, 0, 0, 0],
      1,
    );
    expect(shape(buildBatch(4, [sample]).samples[0])).toEqual(shape(referenceSample));
  });

  it("batch: the minimal example's keys are a subset of what the phone sends", () => {
    const minimal = example("batch_minimal.json");
    const built = buildBatch(minimal["seq"] as number, [
      { t: 0.5, a: [0, 9.8, 0], la: null, w: null, q: null },
    ]);
    const builtKeys = Object.keys(built.samples[0] ?? {});
    for (const key of Object.keys((minimal["samples"] as Json[])[0] ?? {})) {
      expect(builtKeys).toContain(key);
    }
    expect(checkPhoneMessage(JSON.stringify(built))).toEqual({ ok: true });
  });

  it("batch refuses what the server refuses", () => {
    expect(() => buildBatch(0, [])).toThrow();
    expect(() => buildBatch(-1, [{ t: 1, a: [0, 0, 9.8], la: null, w: null, q: null }])).toThrow();
  });
});

describe("the TypeScript check agrees with the shared examples", () => {
  it.each([...good.entries()])("accepts good/%s", (_, message) => {
    expect(checkPhoneMessage(JSON.stringify(message))).toEqual({ ok: true });
  });

  it.each(bad)("refuses bad/%s with its expected code", (_, { expect: code, message }) => {
    // The raw text is under "message" (some bad examples are not even JSON).
    const text = typeof message === "string" ? message : JSON.stringify(message);
    const result = checkPhoneMessage(text);
    expect(result.ok).toBe(false);
    if (!result.ok) expect(result.code).toBe(code);
  });
});
