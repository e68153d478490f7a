/** parseServerMessage: the one place where what the server sends is checked. */
import { describe, expect, it } from "vitest";
import { parseServerMessage, socketUrl } from "../src/protocol";

const pose = {
  type: "pose", phone_id: "p1", trial_id: "T1", tracker: "seed", seq: 3, t: 12.5,
  q: [1, 0, 0, 0], p: [0.1, 0.2, 0.3], v: [0, 0, 0], rest: true,
  path: [[12.484, 0.1, 0.2, 0.3], [12.5, 0.1, 0.2, 0.3]], rate_hz: 60, server_ms: 1_700_000_000_000,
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
