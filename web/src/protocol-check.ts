/**
 * What the server accepts from a phone, mirrored from server/src/phonepose/protocol.py.
 *
 * The pages do not need it to run; the tests use it to hold the phone's builders and the shared
 * examples (shared/protocol/examples/good and bad) to the same rules as the server, error code for
 * error code, so that the two sides cannot drift apart unnoticed.
 */

import { MAX_SAMPLES_PER_BATCH, PROTOCOL_VERSION, type ErrorCode } from "./protocol";

const MAX_ABS_ACCELERATION = 2000; // m/s², about 200 g
const MAX_ABS_ANGULAR_RATE = 200; // rad/s
const MAX_TIME = 1e9; // s
const UNIT_NORM_TOLERANCE = 0.01;
const IDENTIFIER = /^[A-Za-z0-9_-]{1,64}$/;
const PAIR_CODE = /^[A-HJ-NP-Z2-9]{6}$/;
const DEVICE_TOKEN = /^[A-Za-z0-9_-]{1,128}$/;
const MAX_TRUTH_LENGTH = 1000; // m
const PHONE_TYPES = ["hello", "trial_start", "batch", "trial_stop", "ping", "visibility"];

export type CheckResult = { ok: true } | { ok: false; code: ErrorCode; message: string };

class Invalid extends Error {}
/** A hello that resumes a trial without the device's token (the server: bad_device_token). */
class DeviceTokenMissing extends Error {}

type Json = Record<string, unknown>;

function only(data: Json, allowed: readonly string[]): void {
  for (const key of Object.keys(data)) {
    if (!allowed.includes(key)) throw new Invalid(`${key}: extra inputs are not permitted`);
  }
}

function isInteger(value: unknown): value is number {
  return typeof value === "number" && Number.isInteger(value);
}

function optionalString(data: Json, key: string, maxLength: number, pattern?: RegExp): void {
  const value = data[key];
  if (value === undefined) return;
  if (typeof value !== "string" || value.length > maxLength) {
    throw new Invalid(`${key}: a string of at most ${maxLength} characters`);
  }
  if (pattern && !pattern.test(value)) throw new Invalid(`${key}: must match ${pattern.source}`);
}

function vector(value: unknown, length: number, limit: number, key: string, nullable: boolean): void {
  if (value === null && nullable) return;
  if (!Array.isArray(value) || value.length !== length) {
    throw new Invalid(`${key}: ${length} numbers${nullable ? " or null" : ""}`);
  }
  for (const item of value) {
    if (typeof item !== "number" || !Number.isFinite(item)) throw new Invalid(`${key}: not finite`);
    if (Math.abs(item) > limit) throw new Invalid(`${key}: |value| > ${limit}`);
  }
}

function sample(value: unknown, index: number): number {
  if (typeof value !== "object" || value === null || Array.isArray(value)) {
    throw new Invalid(`samples.${index}: an object`);
  }
  const data = value as Json;
  only(data, ["t", "a", "la", "w", "q"]);
  const t = data["t"];
  if (typeof t !== "number" || !Number.isFinite(t) || t < 0 || t > MAX_TIME) {
    throw new Invalid(`samples.${index}.t: a finite time in seconds, 0 <= t <= 1e9`);
  }
  vector(data["a"], 3, MAX_ABS_ACCELERATION, `samples.${index}.a`, false);
  if (data["la"] !== undefined) vector(data["la"], 3, MAX_ABS_ACCELERATION, `samples.${index}.la`, true);
  if (data["w"] !== undefined) vector(data["w"], 3, MAX_ABS_ANGULAR_RATE, `samples.${index}.w`, true);
  const q = data["q"];
  if (q !== undefined && q !== null) {
    vector(q, 4, Infinity, `samples.${index}.q`, false);
    const norm = Math.hypot(...(q as number[]));
    if (Math.abs(norm - 1) > UNIT_NORM_TOLERANCE) throw new Invalid(`samples.${index}.q: unit norm`);
  }
  return t;
}

function truth(value: unknown): void {
  if (value === undefined || value === null) return;
  if (typeof value !== "object" || Array.isArray(value)) throw new Invalid("truth: an object");
  const data = value as Json;
  const key = data["kind"] === "distance" ? "distance_m" : data["kind"] === "semicircle" ? "radius_m" : null;
  if (key === null) throw new Invalid("truth.kind: distance or semicircle");
  only(data, ["kind", key]);
  const length = data[key];
  if (typeof length !== "number" || !(length > 0) || length > MAX_TRUTH_LENGTH) {
    throw new Invalid(`truth.${key}: a length in m, > 0 and <= ${MAX_TRUTH_LENGTH}`);
  }
}

function check(data: Json): void {
  switch (data["type"]) {
    case "hello":
      only(data, [
        "type",
        "protocol",
        "device_id",
        "user_agent",
        "label",
        "pair",
        "trial_id",
        "device_token",
      ]);
      if (!isInteger(data["protocol"])) throw new Invalid("protocol: an integer");
      if (typeof data["device_id"] !== "string") throw new Invalid("device_id: required string");
      optionalString(data, "device_id", 64, IDENTIFIER);
      optionalString(data, "user_agent", 500);
      optionalString(data, "label", 200);
      if (data["pair"] !== null) optionalString(data, "pair", 6, PAIR_CODE);
      if (data["trial_id"] !== null) optionalString(data, "trial_id", 64, IDENTIFIER);
      if (data["device_token"] !== null) optionalString(data, "device_token", 128, DEVICE_TOKEN);
      if (data["trial_id"] != null && data["device_token"] == null) throw new DeviceTokenMissing();
      return;
    case "trial_start": {
      only(data, ["type", "name", "kind", "tracker", "truth", "calibration_id", "q_reference"]);
      optionalString(data, "name", 200);
      const kind = data["kind"];
      if (kind !== undefined && kind !== "trial" && kind !== "calibration" && kind !== "measure") {
        throw new Invalid("kind: trial, calibration or measure");
      }
      if (data["tracker"] !== null) optionalString(data, "tracker", 64, IDENTIFIER);
      if (data["calibration_id"] !== null) optionalString(data, "calibration_id", 64, IDENTIFIER);
      truth(data["truth"]);
      const reference = data["q_reference"];
      if (
        reference !== undefined &&
        reference !== null &&
        reference !== "absolute" &&
        reference !== "relative"
      ) {
        throw new Invalid("q_reference: absolute, relative or null");
      }
      return;
    }
    case "visibility": {
      only(data, ["type", "hidden", "t"]);
      if (typeof data["hidden"] !== "boolean") throw new Invalid("hidden: true or false");
      const t = data["t"];
      if (typeof t !== "number" || !Number.isFinite(t) || t < 0 || t > MAX_TIME) {
        throw new Invalid("t: a finite time in seconds, 0 <= t <= 1e9");
      }
      return;
    }
    case "batch": {
      only(data, ["type", "seq", "samples"]);
      const seq = data["seq"];
      if (!isInteger(seq) || seq < 0) throw new Invalid("seq: an integer >= 0");
      const samples = data["samples"];
      if (!Array.isArray(samples) || samples.length < 1 || samples.length > MAX_SAMPLES_PER_BATCH) {
        throw new Invalid(`samples: 1 to ${MAX_SAMPLES_PER_BATCH} samples`);
      }
      let previous = -Infinity;
      samples.forEach((item: unknown, index) => {
        const t = sample(item, index);
        if (!(t > previous)) throw new Invalid("samples: times must increase strictly");
        previous = t;
      });
      return;
    }
    case "trial_stop":
      only(data, ["type"]);
      return;
    case "ping":
      only(data, ["type", "id"]);
      if (data["id"] !== undefined && !isInteger(data["id"])) throw new Invalid("id: an integer");
      return;
  }
}

/** The server's verdict on one text frame from a phone, as far as the message itself goes. */
export function checkPhoneMessage(text: string): CheckResult {
  let data: unknown;
  try {
    // JSON.parse refuses NaN, as Python's json does not; both end in a refusal, with other codes.
    data = JSON.parse(text);
  } catch {
    if (/\bNaN\b|\bInfinity\b/.test(text)) {
      return { ok: false, code: "invalid", message: "a value is not a finite number" };
    }
    return { ok: false, code: "bad_json", message: "the message is not valid JSON" };
  }
  if (typeof data !== "object" || data === null || Array.isArray(data)) {
    return { ok: false, code: "bad_message", message: "a message must be a JSON object" };
  }
  const json = data as Json;
  if (typeof json["type"] !== "string" || !PHONE_TYPES.includes(json["type"])) {
    return { ok: false, code: "unknown_type", message: `unknown message type` };
  }
  if (json["type"] === "hello" && json["protocol"] !== PROTOCOL_VERSION) {
    return { ok: false, code: "protocol_version", message: `protocol must be ${PROTOCOL_VERSION}` };
  }
  try {
    check(json);
    return { ok: true };
  } catch (error) {
    if (error instanceof Invalid) return { ok: false, code: "invalid", message: error.message };
    if (error instanceof DeviceTokenMissing) {
      return { ok: false, code: "bad_device_token", message: "resuming a trial needs device_token" };
    }
    throw error;
  }
}
