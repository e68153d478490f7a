/**
 * The phonepose WebSocket protocol, version 1, as TypeScript types.
 *
 * The tables in shared/protocol/README.md are the source of truth; the server validates what
 * we send in server/src/phonepose/protocol.py. Every message is one JSON object in a text frame.
 *
 * Units on the wire are SI and frames are explicit:
 * - t: s (DeviceMotionEvent.timeStamp / 1000, the phone's page clock);
 * - a, la: m/s², device frame (x right of the screen, y to its top, z out of the screen);
 * - w: rad/s about device x, y, z;
 * - q: [w, x, y, z], rotates device-frame vectors into the world frame
 *   (earth frame on the phone side, start frame in a pose);
 * - p: m, v: m/s, start frame (z up).
 *
 * Incoming messages are checked once, here, by {@link parseServerMessage}; inside the pages
 * code trusts these types.
 */

export const PROTOCOL_VERSION = 1;
export const MAX_SAMPLES_PER_BATCH = 1000;

export type Vector3 = [number, number, number];
/** [w, x, y, z], unit norm. */
export type Quaternion = [number, number, number, number];

// ---------------------------------------------------------------- phone → server (/ws/phone)

/** One devicemotion event, with the latest deviceorientation. */
export interface Sample {
  /** s, event.timeStamp / 1000, strictly increasing. */
  t: number;
  /** m/s², accelerationIncludingGravity, device frame; face up reads z ≈ +9.81. Required. */
  a: Vector3;
  /** m/s², acceleration (gravity removed by the OS), device frame. */
  la: Vector3 | null;
  /** rad/s, rotationRate about device x, y, z. */
  w: Vector3 | null;
  /** Latest deviceorientation as [w, x, y, z], device → earth. */
  q: Quaternion | null;
}

export interface HelloMessage {
  type: "hello";
  protocol: number;
  /** [A-Za-z0-9_-]{1,64}, made once by the phone and kept in localStorage. */
  device_id: string;
  /** navigator.userAgent, ≤ 500 characters. */
  user_agent: string;
  /** Optional name the user gave the phone, ≤ 200 characters. */
  label?: string;
  /** A viewer's pair code (6 of A–Z without I and O, 2–9), from the phone URL's ?pair=. */
  pair?: string | null;
  /** The trial this phone still holds open; the server resumes it when it can. */
  trial_id?: string | null;
  /**
   * The token welcome gave this device: required with trial_id, and by a server that knows the
   * device (else error bad_device_token). Never shown or logged.
   */
  device_token?: string | null;
}

export type TrialKind = "trial" | "calibration" | "measure" | "lever_arm";

/** Ground truth the user states for a trial. */
export type TrialTruth =
  | { kind: "distance"; /** m, straight, rest to rest */ distance_m: number }
  | { kind: "semicircle"; /** m */ radius_m: number };

export interface TrialStartMessage {
  type: "trial_start";
  name?: string;
  kind?: TrialKind;
  tracker?: string;
  truth?: TrialTruth | null;
  /** null: the device's current calibration; "none": no calibration. */
  calibration_id?: string | null;
  /** m, kind lever_arm: the phone's width as the user gave it (a check of the fit). */
  phone_width_m?: number;
  /**
   * What the samples' q is for the whole trial: "absolute" (earth y is north:
   * deviceorientationabsolute, or iOS's webkitCompassHeading), "relative" (deviceorientation: the
   * yaw origin is arbitrary), or null/absent (not said, or no q).
   */
  q_reference?: QReference | null;
}

/** What a trial's OS orientation (the samples' q) is referenced to. */
export type QReference = "absolute" | "relative";

/** The page was hidden or shown; t on the sample clock (s). */
export interface VisibilityMessage {
  type: "visibility";
  hidden: boolean;
  t: number;
}

export interface BatchMessage {
  type: "batch";
  /** 0, 1, 2 … within a trial, no gaps. */
  seq: number;
  /** 1–1000 samples, times strictly increasing. */
  samples: Sample[];
}

export interface TrialStopMessage {
  type: "trial_stop";
}

export interface PingMessage {
  type: "ping";
  id: number;
}

export type PhoneMessage =
  | HelloMessage
  | TrialStartMessage
  | BatchMessage
  | TrialStopMessage
  | PingMessage
  | VisibilityMessage;

// ---------------------------------------------------------------- viewer → server (/ws/viewer)

export interface WatchMessage {
  type: "watch";
  /** Phones to stream poses of; [] means all. */
  phone_ids: string[];
}

export type ViewerMessage = WatchMessage | PingMessage;

// ---------------------------------------------------------------- server → phone / viewer

export interface WelcomeMessage {
  type: "welcome";
  protocol: number;
  phone_id: string;
  trackers: string[];
  tracker: string;
  /** ms, server wall clock (epoch). */
  server_time_ms: number;
  /**
   * A trial this device id still has open on the server (kept across reconnects), or null.
   * Absent from servers older than this key: the phone then finds out by resending.
   */
  trial?: OpenTrial | null;
  /** The device's current calibration, or null. */
  calibration?: CalibrationSummary | null;
  /** The phone is paired with a viewer. */
  paired?: boolean;
  /** The phone's credential for its own calibrations over REST (header X-Phonepose-Device). */
  device_token?: string;
}

/** A fitted accelerometer calibration, as the server keeps it. */
export interface CalibrationSummary {
  calibration_id: string;
  device_id: string;
  created_ms: number;
  method: "four-pose" | "six-face" | string;
  /** m/s², the raw reading at zero specific force, per axis. */
  bias: Vector3;
  /** 3×3, calibrated = gain · (raw − bias). */
  gain: [Vector3, Vector3, Vector3];
  /** mg, RMS over the poses of |calibrated mean| − g. */
  residual_mg: number | null;
  poses: { label: string; residual_mg: number; start_s: number | null; end_s: number | null }[];
  verdict: "good" | "fair" | "poor" | string;
  verdict_text: string;
  /** Where the accelerometer sits, when the "find the sensor" step was done. */
  lever_arm?: LeverArmSummary | null;
}

/** The accelerometer's offset from the tracked point, the middle of the bottom edge. */
export interface LeverArmSummary {
  /** m, device frame (x right of the screen, y to its top, z out of it). */
  offset_m: Vector3;
  /** m, 1σ per axis. */
  sigma_m: Vector3;
  /** m, distance between the two corners turned about. */
  width_m: number;
  verdict: string;
  warnings: string[];
  text: string;
}

/** A move between two rests: the tape measure. Start frame, m. */
export interface Measurement {
  trial_id: string;
  index: number;
  /** s, phone clock */
  t_start: number;
  t_end: number;
  distance_m: number;
  /** m, 1σ; null when the tracker gives no uncertainty. */
  distance_sigma_m: number | null;
  displacement_m: Vector3;
  displacement_sigma_m: Vector3 | null;
  path_length_m: number;
  /**
   * Why the move has no reading (too long without a rest, too fast, too far, too uncertain): the
   * position was held, distance_m is 0 with σ the hand's reach, and a page shows this instead.
   */
  unresolved?: string;
}

export interface MeasurementMessage extends Measurement {
  type: "measurement";
  phone_id: string;
}

/** Replaces every provisional path point with t >= from_t. */
export interface CorrectionMessage {
  type: "correction";
  phone_id: string;
  trial_id: string;
  tracker: string;
  from_t: number;
  path: [number, number, number, number][];
}

/** What a finished trial (kind trial or measure) measured. */
export interface TrialResult {
  tracker: string;
  /** m, path length */
  distance_m: number;
  /** m, start → end, start frame */
  displacement_m: Vector3;
  duration_s: number;
  measurements: Measurement[];
  truth: TrialTruth | null;
  /** m, |‖displacement‖ − the true distance (2r for a semicircle)|, when truth was given. */
  error_m: number | null;
  /** What the positions are of (absent from older servers: the accelerometer). */
  point?: TrackedPoint;
  /** The pose note that ended each held or uncertain stretch (absent from older servers). */
  notes?: string[];
  /** Where the heading came from, in words ("heading: OS absolute (north)"; absent from older servers). */
  heading?: string;
}

/** First message on /ws/viewer. */
export interface ViewerWelcomeMessage {
  type: "viewer_welcome";
  /** Keep it (localStorage) and reconnect with ?token= to keep the pair code and pairings. */
  viewer_token: string;
  pair_code: string;
  /** The phone page's URL with ?pair=, for the QR code; "" when unknown. */
  phone_url: string;
  access: "paired" | "all";
}

/** welcome.trial: resume by sending batches from next_seq on, without a new trial_start. */
export interface OpenTrial {
  trial_id: string;
  /** The first batch seq the server has not stored. */
  next_seq: number;
  kind: string;
}

/** The point of the phone whose positions are reported (core/lever_arm.py). */
export type TrackedPoint = "bottom_edge_middle" | "accelerometer";

function trackedPoint(data: JsonObject): TrackedPoint | undefined {
  const value = data["point"];
  return value === "bottom_edge_middle" || value === "accelerometer" ? value : undefined;
}

export interface TrialStartedMessage {
  type: "trial_started";
  trial_id: string;
  tracker: string;
  kind: string;
  calibration_id?: string | null;
  point?: TrackedPoint;
}

export interface AckMessage {
  type: "ack";
  seq: number;
  /** Total samples stored in this trial. */
  samples: number;
}

export interface TrialStoppedMessage {
  type: "trial_stopped";
  trial_id: string;
  samples: number;
  /** s */
  duration_s: number;
  kind?: string;
  /** Kind trial or measure. */
  result?: TrialResult;
  /** Kind calibration: the fitted calibration, or null with calibration_error saying why. */
  calibration?: CalibrationSummary | null;
  calibration_error?: string | null;
}

/** Per-sample values of one batch, for live plots. */
export interface PoseSeries {
  t: number[];
  /** m/s², accelerometer including gravity, device frame */
  a: number[][];
  /** m/s², gravity-free, start frame */
  a_world: number[][];
  /** rad/s, null entries where the phone gave no gyro */
  w: (number | null)[][];
  /** m/s, start frame */
  v: number[][];
  rest: boolean[];
}

export interface PoseMessage {
  type: "pose";
  phone_id: string;
  trial_id: string;
  tracker: string;
  /** The batch this pose answers. */
  seq: number;
  /** s, sample time of the last sample (phone clock). */
  t: number;
  /** Orientation [w, x, y, z], device → start frame. */
  q: Quaternion;
  /** m, position in the start frame. */
  p: Vector3;
  /** m/s, velocity in the start frame. */
  v: Vector3;
  /** The tracker believes the phone is still. */
  rest: boolean;
  /** What p is of: the middle of the bottom edge, or (no lever-arm fit) the accelerometer. */
  point?: TrackedPoint;
  /** [[t (s), x, y, z (m)], …], one point per sample of the batch, start frame. */
  path: [number, number, number, number][];
  /** Hz, sample rate over the last seconds. */
  rate_hz: number;
  /** ms, server wall clock (epoch) when the batch arrived. */
  server_ms: number;
  series?: PoseSeries;
  /**
   * What p is worth when the tracker bounds it ("position held: no rest for 14 s"); null while
   * it is trusted, and from older servers, which do not send the key.
   */
  note: string | null;
}

export interface PongMessage {
  type: "pong";
  id: number;
}

export type ErrorCode =
  | "bad_json"
  | "bad_message"
  | "unknown_type"
  | "protocol_version"
  | "invalid"
  | "not_ready"
  | "out_of_order"
  | "time_backwards"
  | "unknown_tracker"
  | "unknown_calibration"
  | "unknown_pair_code"
  | "bad_device_token"
  | "rate_limited"
  | "server_full"
  | "batch_too_large"
  | "bad_key"
  | "storage";

export interface ErrorMessage {
  type: "error";
  /** One of {@link ErrorCode}; kept as string so a newer server's code is not refused. */
  code: string;
  message: string;
  /** Present when the error is about a batch. */
  seq?: number;
  /** out_of_order only: the batch the server waits for; send again from it. */
  expected_seq?: number;
}

export interface PhoneInfo {
  phone_id: string;
  label: string;
  user_agent: string;
  connected: boolean;
  trial_id: string | null;
  tracker: string | null;
  /** What the trial's OS orientation is (its trial_start said), null when not said or no trial. */
  q_reference?: QReference | null;
  /** Hz */
  rate_hz: number | null;
  samples: number;
}

export interface PhonesMessage {
  type: "phones";
  phones: PhoneInfo[];
}

export type ServerMessage =
  | WelcomeMessage
  | TrialStartedMessage
  | AckMessage
  | TrialStoppedMessage
  | PoseMessage
  | PongMessage
  | ErrorMessage
  | PhonesMessage
  | CorrectionMessage
  | MeasurementMessage
  | ViewerWelcomeMessage;

/** WebSocket close codes the server uses. */
export const CLOSE_PROTOCOL_VERSION = 4002;
export const CLOSE_FORBIDDEN = 4003;
export const CLOSE_TOO_MANY_ERRORS = 4008;
export const CLOSE_TIMEOUT = 4010;
export const CLOSE_SERVER_FULL = 4013;

// ---------------------------------------------------------------- validation of what arrives

export type ParseResult =
  | { ok: true; message: ServerMessage }
  | { ok: false; error: string };

/** Thrown inside the checkers below, turned into a ParseResult by parseServerMessage. */
class MessageShapeError extends Error {}

type JsonObject = Record<string, unknown>;

function isObject(value: unknown): value is JsonObject {
  return typeof value === "object" && value !== null && !Array.isArray(value);
}

function fail(what: string): never {
  throw new MessageShapeError(what);
}

function string(data: JsonObject, key: string): string {
  const value = data[key];
  if (typeof value !== "string") fail(`${key} must be a string`);
  return value;
}

function nullableString(data: JsonObject, key: string): string | null {
  const value = data[key];
  if (value === null || value === undefined) return null;
  if (typeof value !== "string") fail(`${key} must be a string or null`);
  return value;
}

function finite(data: JsonObject, key: string): number {
  const value = data[key];
  if (typeof value !== "number" || !Number.isFinite(value)) fail(`${key} must be a finite number`);
  return value;
}

function nullableFinite(data: JsonObject, key: string): number | null {
  const value = data[key];
  if (value === null || value === undefined) return null;
  return finite(data, key);
}

function integer(data: JsonObject, key: string): number {
  const value = finite(data, key);
  if (!Number.isInteger(value)) fail(`${key} must be an integer`);
  return value;
}

function boolean(data: JsonObject, key: string): boolean {
  const value = data[key];
  if (typeof value !== "boolean") fail(`${key} must be true or false`);
  return value;
}

function numbers(value: unknown, length: number, what: string): number[] {
  if (!Array.isArray(value) || value.length !== length) fail(`${what} must be ${length} numbers`);
  for (const item of value) {
    if (typeof item !== "number" || !Number.isFinite(item)) fail(`${what} must be finite numbers`);
  }
  return value as number[];
}

function stringList(data: JsonObject, key: string): string[] {
  const value = data[key];
  if (!Array.isArray(value) || !value.every((item) => typeof item === "string")) {
    fail(`${key} must be a list of strings`);
  }
  return value as string[];
}

function qReference(value: unknown): QReference | null {
  return value === "absolute" || value === "relative" ? value : null;
}

function phoneInfo(value: unknown): PhoneInfo {
  if (!isObject(value)) fail("each phone must be an object");
  return {
    phone_id: string(value, "phone_id"),
    label: nullableString(value, "label") ?? "",
    user_agent: nullableString(value, "user_agent") ?? "",
    connected: boolean(value, "connected"),
    trial_id: nullableString(value, "trial_id"),
    tracker: nullableString(value, "tracker"),
    ...(value["q_reference"] === undefined ? {} : { q_reference: qReference(value["q_reference"]) }),
    rate_hz: nullableFinite(value, "rate_hz"),
    samples: nullableFinite(value, "samples") ?? 0,
  };
}

function nullableBoolean(data: JsonObject, key: string): boolean | undefined {
  const value = data[key];
  if (value === null || value === undefined) return undefined;
  return boolean(data, key);
}

function pathPoints(value: unknown): [number, number, number, number][] {
  if (!Array.isArray(value)) fail("path must be a list of [t, x, y, z]");
  return value.map((point) => numbers(point, 4, "path point")) as [number, number, number, number][];
}

function calibrationSummary(value: unknown): CalibrationSummary {
  if (!isObject(value)) fail("calibration must be an object or null");
  const gain = value["gain"];
  if (!Array.isArray(gain) || gain.length !== 3) fail("calibration.gain must be 3×3");
  const poses = value["poses"];
  if (!Array.isArray(poses)) fail("calibration.poses must be a list");
  return {
    calibration_id: string(value, "calibration_id"),
    device_id: string(value, "device_id"),
    created_ms: finite(value, "created_ms"),
    method: string(value, "method"),
    bias: numbers(value["bias"], 3, "calibration.bias") as Vector3,
    gain: gain.map((row) => numbers(row, 3, "calibration.gain row")) as CalibrationSummary["gain"],
    residual_mg: nullableFinite(value, "residual_mg"),
    poses: poses.map((pose) => {
      if (!isObject(pose)) fail("each calibration pose must be an object");
      return {
        label: string(pose, "label"),
        residual_mg: finite(pose, "residual_mg"),
        start_s: nullableFinite(pose, "start_s"),
        end_s: nullableFinite(pose, "end_s"),
      };
    }),
    verdict: string(value, "verdict"),
    verdict_text: string(value, "verdict_text"),
    lever_arm: leverArm(value["lever_arm"]),
  };
}

function leverArm(value: unknown): LeverArmSummary | null {
  if (value === null || value === undefined) return null;
  if (!isObject(value)) fail("calibration.lever_arm must be an object or null");
  const warnings = value["warnings"];
  return {
    offset_m: numbers(value["offset_m"], 3, "lever_arm.offset_m") as Vector3,
    sigma_m: numbers(value["sigma_m"], 3, "lever_arm.sigma_m") as Vector3,
    width_m: finite(value, "width_m"),
    verdict: string(value, "verdict"),
    warnings: Array.isArray(warnings) ? warnings.map((w) => String(w)) : [],
    text: string(value, "text"),
  };
}

function measurement(value: unknown): Measurement {
  if (!isObject(value)) fail("a measurement must be an object");
  const sigma = value["displacement_sigma_m"];
  return {
    trial_id: string(value, "trial_id"),
    index: integer(value, "index"),
    t_start: finite(value, "t_start"),
    t_end: finite(value, "t_end"),
    distance_m: finite(value, "distance_m"),
    distance_sigma_m: nullableFinite(value, "distance_sigma_m"),
    displacement_m: numbers(value["displacement_m"], 3, "displacement_m") as Vector3,
    displacement_sigma_m:
      sigma === null || sigma === undefined
        ? null
        : (numbers(sigma, 3, "displacement_sigma_m") as Vector3),
    path_length_m: finite(value, "path_length_m"),
    ...optionalString(value, "unresolved", "unresolved"),
  };
}

/** `{[name]: value}` when data[key] is a string, `{}` when it is absent or null. */
function optionalString<K extends string>(data: JsonObject, key: string, name: K): { [P in K]?: string } {
  const value = nullableString(data, key);
  return value === null ? {} : ({ [name]: value } as { [P in K]?: string });
}

function truth(value: unknown): TrialTruth | null {
  if (value === null || value === undefined) return null;
  if (!isObject(value)) fail("truth must be an object or null");
  if (value["kind"] === "distance") return { kind: "distance", distance_m: finite(value, "distance_m") };
  if (value["kind"] === "semicircle") return { kind: "semicircle", radius_m: finite(value, "radius_m") };
  return fail("truth.kind must be distance or semicircle");
}

function trialResult(value: unknown): TrialResult {
  if (!isObject(value)) fail("result must be an object");
  const measurements = value["measurements"];
  if (!Array.isArray(measurements)) fail("result.measurements must be a list");
  return {
    tracker: string(value, "tracker"),
    distance_m: finite(value, "distance_m"),
    displacement_m: numbers(value["displacement_m"], 3, "result.displacement_m") as Vector3,
    duration_s: finite(value, "duration_s"),
    measurements: measurements.map(measurement),
    truth: truth(value["truth"]),
    error_m: nullableFinite(value, "error_m"),
    ...(trackedPoint(value) ? { point: trackedPoint(value) } : {}),
    ...(value["notes"] === undefined || value["notes"] === null ? {} : { notes: stringList(value, "notes") }),
    ...(typeof value["heading"] === "string" ? { heading: value["heading"] } : {}),
  };
}

function series(value: unknown): PoseSeries {
  if (!isObject(value)) fail("series must be an object");
  const t = value["t"];
  if (!Array.isArray(t)) fail("series.t must be a list");
  const n = t.length;
  const rows = (key: string, allowNull: boolean): (number | null)[][] => {
    const list = value[key];
    if (!Array.isArray(list) || list.length !== n) fail(`series.${key} must have ${n} rows`);
    return list.map((row) => {
      if (!Array.isArray(row) || row.length !== 3) fail(`series.${key} rows must be 3 values`);
      for (const item of row) {
        const ok = typeof item === "number" ? Number.isFinite(item) : allowNull && item === null;
        if (!ok) fail(`series.${key} must hold finite numbers`);
      }
      return row as (number | null)[];
    });
  };
  const rest = value["rest"];
  if (!Array.isArray(rest) || rest.length !== n || !rest.every((r) => typeof r === "boolean")) {
    fail("series.rest must be one boolean per sample");
  }
  return {
    t: numbers(t, n, "series.t"),
    a: rows("a", false) as number[][],
    a_world: rows("a_world", false) as number[][],
    w: rows("w", true),
    v: rows("v", false) as number[][],
    rest: rest as boolean[],
  };
}

function openTrial(value: unknown): OpenTrial {
  if (!isObject(value)) fail("trial must be an object or null");
  const nextSeq = integer(value, "next_seq");
  if (nextSeq < 0) fail("trial.next_seq must not be negative");
  return { trial_id: string(value, "trial_id"), next_seq: nextSeq, kind: string(value, "kind") };
}

function check(data: JsonObject): ServerMessage {
  switch (data["type"]) {
    case "welcome": {
      const message: WelcomeMessage = {
        type: "welcome",
        protocol: integer(data, "protocol"),
        phone_id: string(data, "phone_id"),
        trackers: stringList(data, "trackers"),
        tracker: string(data, "tracker"),
        server_time_ms: finite(data, "server_time_ms"),
      };
      if (data["trial"] === null) message.trial = null;
      else if (data["trial"] !== undefined) message.trial = openTrial(data["trial"]);
      if (data["calibration"] === null) message.calibration = null;
      else if (data["calibration"] !== undefined) {
        message.calibration = calibrationSummary(data["calibration"]);
      }
      const paired = nullableBoolean(data, "paired");
      if (paired !== undefined) message.paired = paired;
      const deviceToken = nullableString(data, "device_token");
      if (deviceToken !== null) message.device_token = deviceToken;
      return message;
    }
    case "trial_started": {
      const message: TrialStartedMessage = {
        type: "trial_started",
        trial_id: string(data, "trial_id"),
        tracker: string(data, "tracker"),
        kind: string(data, "kind"),
      };
      if (data["calibration_id"] !== undefined) {
        message.calibration_id = nullableString(data, "calibration_id");
      }
      const point = trackedPoint(data);
      if (point !== undefined) message.point = point;
      return message;
    }
    case "ack":
      return { type: "ack", seq: integer(data, "seq"), samples: integer(data, "samples") };
    case "trial_stopped": {
      const message: TrialStoppedMessage = {
        type: "trial_stopped",
        trial_id: string(data, "trial_id"),
        samples: integer(data, "samples"),
        duration_s: finite(data, "duration_s"),
      };
      const kind = nullableString(data, "kind");
      if (kind !== null) message.kind = kind;
      if (data["result"] !== undefined && data["result"] !== null) {
        message.result = trialResult(data["result"]);
      }
      if (data["calibration"] === null) message.calibration = null;
      else if (data["calibration"] !== undefined) {
        message.calibration = calibrationSummary(data["calibration"]);
      }
      if (data["calibration_error"] !== undefined) {
        message.calibration_error = nullableString(data, "calibration_error");
      }
      return message;
    }
    case "pose": {
      const message: PoseMessage = {
        type: "pose",
        phone_id: string(data, "phone_id"),
        trial_id: string(data, "trial_id"),
        tracker: string(data, "tracker"),
        seq: integer(data, "seq"),
        t: finite(data, "t"),
        q: numbers(data["q"], 4, "q") as Quaternion,
        p: numbers(data["p"], 3, "p") as Vector3,
        v: numbers(data["v"], 3, "v") as Vector3,
        rest: boolean(data, "rest"),
        path: pathPoints(data["path"]),
        rate_hz: finite(data, "rate_hz"),
        server_ms: finite(data, "server_ms"),
        note: nullableString(data, "note"),
      };
      if (data["series"] !== undefined && data["series"] !== null) {
        message.series = series(data["series"]);
      }
      const point = trackedPoint(data);
      if (point !== undefined) message.point = point;
      return message;
    }
    case "correction":
      return {
        type: "correction",
        phone_id: string(data, "phone_id"),
        trial_id: string(data, "trial_id"),
        tracker: string(data, "tracker"),
        from_t: finite(data, "from_t"),
        path: pathPoints(data["path"]),
      };
    case "measurement":
      return { type: "measurement", phone_id: string(data, "phone_id"), ...measurement(data) };
    case "viewer_welcome": {
      const access = string(data, "access");
      if (access !== "paired" && access !== "all") fail("access must be paired or all");
      return {
        type: "viewer_welcome",
        viewer_token: string(data, "viewer_token"),
        pair_code: string(data, "pair_code"),
        phone_url: string(data, "phone_url"),
        access,
      };
    }
    case "pong":
      return { type: "pong", id: integer(data, "id") };
    case "error": {
      const message: ErrorMessage = {
        type: "error",
        code: string(data, "code"),
        message: string(data, "message"),
      };
      if (data["seq"] !== undefined && data["seq"] !== null) message.seq = integer(data, "seq");
      if (data["expected_seq"] !== undefined && data["expected_seq"] !== null) {
        message.expected_seq = integer(data, "expected_seq");
      }
      return message;
    }
    case "phones": {
      const phones = data["phones"];
      if (!Array.isArray(phones)) fail("phones must be a list");
      return { type: "phones", phones: phones.map(phoneInfo) };
    }
    default:
      return fail(`unknown message type ${JSON.stringify(data["type"])}`);
  }
}

/**
 * Parse one text frame from the server into a typed message.
 *
 * Extra keys are ignored (a newer server may add some); missing or mistyped keys are refused
 * with a plain-language error, never a thrown exception.
 */
export function parseServerMessage(text: string): ParseResult {
  let data: unknown;
  try {
    data = JSON.parse(text);
  } catch {
    return { ok: false, error: "the message is not valid JSON" };
  }
  if (!isObject(data)) return { ok: false, error: "a message must be a JSON object" };
  try {
    return { ok: true, message: check(data) };
  } catch (error) {
    if (error instanceof MessageShapeError) {
      return { ok: false, error: `${String(data["type"])}: ${error.message}` };
    }
    throw error;
  }
}

/** ws:// or wss:// URL of a server endpoint on the page's own origin. */
export function socketUrl(path: "/ws/phone" | "/ws/viewer", where: Location = location): string {
  const scheme = where.protocol === "https:" ? "wss" : "ws";
  return `${scheme}://${where.host}${path}`;
}
