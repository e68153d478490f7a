/** parseServerMessage: the one place where what the server sends is checked. */
import { describe, expect, it } from "vitest";
import { parseServerMessage, socketUrl } from "../src/protocol";

const pose = {
  type: "pose", phone_id: "p1", trial_id: "T1", tracker: "seed", seq: 3, t: 12.5,
  q: [1, 0, 0, 0], p: [0.1, 0.2, 0.3], v: [0, 0, 0], rest: true,
  path: [[12.484, 0.1, 0.2, 0.3], [12.5, 0.1, 0.2, 0.3]], rate_hz: 60, server_ms: 1_700_000_000_000,
  note: null,
};

describe("parseServerMessage", () => {
  it.each([
    { type: "welcome", protocol: 1, phone_id: "p1", trackers: ["seed"], tracker: "seed", server_time_ms: 1 },
    { type: "welcome", protocol: 1, phone_id: "p1", trackers: ["seed"], tracker: "seed", server_time_ms: 1, trial: null },
    {
      type: "welcome", protocol: 1, phone_id: "p1", trackers: ["seed"], tracker: "seed", server_time_ms: 1,
      trial: { trial_id: "T1", next_seq: 4, kind: "trial" },
    },
    { type: "error", code: "out_of_order", message: "expected batch 2, got 5", seq: 5, expected_seq: 2 },
    { type: "trial_started", trial_id: "T1", tracker: "seed", kind: "trial" },
    { type: "ack", seq: 0, samples: 12 },
    { type: "trial_stopped", trial_id: "T1", samples: 12, duration_s: 0.2 },
    pose,
    { type: "pong", id: 3 },
    { type: "error", code: "storage", message: "disk full", seq: 4 },
    { type: "error", code: "bad_json", message: "not JSON" },
    {
      type: "phones",
      phones: [{ phone_id: "p1", label: "", user_agent: "UA", connected: true, trial_id: null, tracker: null, rate_hz: null, samples: 0 }],
    },
  ])("accepts $type", (message) => {
    const result = parseServerMessage(JSON.stringify(message));
    expect(result).toEqual({ ok: true, message });
  });

  it("ignores extra keys a newer server may add", () => {
    const result = parseServerMessage(JSON.stringify({ type: "ack", seq: 1, samples: 2, extra: true }));
    expect(result).toEqual({ ok: true, message: { type: "ack", seq: 1, samples: 2 } });
  });

  it.each([
    ["not JSON", "{"],
    ["not an object", "[1]"],
    ["unknown type", JSON.stringify({ type: "dance" })],
    ["missing key", JSON.stringify({ type: "ack", seq: 1 })],
    ["short vector", JSON.stringify({ ...pose, p: [0, 0] })],
    ["string number", JSON.stringify({ ...pose, seq: "3" })],
    ["bad welcome.trial", JSON.stringify({
      type: "welcome", protocol: 1, phone_id: "p1", trackers: [], tracker: "seed", server_time_ms: 1,
      trial: { trial_id: "T1", next_seq: -1, kind: "trial" },
    })],
  ])("refuses %s with a plain error", (_, text) => {
    const result = parseServerMessage(text);
    expect(result.ok).toBe(false);
    if (!result.ok) expect(result.error.length).toBeGreaterThan(5);
  });
});

describe("pose notes and unresolved measurements", () => {
  const measurement = {
    type: "measurement", phone_id: "p1", trial_id: "T1", index: 0, t_start: 1, t_end: 36,
    distance_m: 0, distance_sigma_m: 0.5, displacement_m: [0, 0, 0], displacement_sigma_m: [0.5, 0.5, 0.5],
    path_length_m: 0,
  };

  it("reads a pose's note, and takes a pose without one (an older server) as trusted", () => {
    const { note: _, ...older } = pose;
    const withNote = parseServerMessage(JSON.stringify({ ...pose, note: "position held: no rest for 14 s" }));
    const without = parseServerMessage(JSON.stringify(older));
    expect(withNote.ok && withNote.message.type === "pose" && withNote.message.note).toBe(
      "position held: no rest for 14 s",
    );
    expect(without.ok && without.message.type === "pose" && without.message.note).toBe(null);
    expect(parseServerMessage(JSON.stringify({ ...pose, note: 3 })).ok).toBe(false);
  });

  it("keeps a measurement's unresolved sentence, and leaves it out when there is none", () => {
    const why = "the move lasted 35 s without a rest: longer than 30 s, the sensors cannot tell where it went";
    expect(parseServerMessage(JSON.stringify({ ...measurement, unresolved: why }))).toEqual({
      ok: true,
      message: { ...measurement, unresolved: why },
    });
    const plain = parseServerMessage(JSON.stringify(measurement));
    expect(plain.ok && "unresolved" in plain.message).toBe(false);
  });

  it("reads a result's notes and its unresolved measurements", () => {
    const { type: _, phone_id: __, ...move } = measurement;
    const result = {
      tracker: "strapdown", distance_m: 0, displacement_m: [0, 0, 0], duration_s: 40,
      measurements: [{ ...move, unresolved: "too far" }], truth: null, error_m: null,
      notes: ["position held: no rest for 14 s"],
    };
    const parsed = parseServerMessage(
      JSON.stringify({ type: "trial_stopped", trial_id: "T1", samples: 10, duration_s: 40, result }),
    );
    expect(parsed.ok).toBe(true);
    if (!parsed.ok || parsed.message.type !== "trial_stopped") return;
    expect(parsed.message.result?.notes).toEqual(["position held: no rest for 14 s"]);
    expect(parsed.message.result?.measurements[0]?.unresolved).toBe("too far");
    const bad = parseServerMessage(
      JSON.stringify({ type: "trial_stopped", trial_id: "T1", samples: 10, duration_s: 40, result: { ...result, notes: [1] } }),
    );
    expect(bad.ok).toBe(false);
  });
});

describe("socketUrl", () => {
  it("follows the page's scheme and host", () => {
    expect(socketUrl("/ws/phone", { protocol: "https:", host: "192.168.1.5:8443" } as Location)).toBe(
      "wss://192.168.1.5:8443/ws/phone",
    );
    expect(socketUrl("/ws/viewer", { protocol: "http:", host: "localhost:8000" } as Location)).toBe(
      "ws://localhost:8000/ws/viewer",
    );
  });
});
