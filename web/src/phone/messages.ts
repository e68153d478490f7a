/**
 * Builders of every message the phone sends (shared/protocol/README.md, "Phone → server").
 *
 * Pure functions: the tests compare their output with shared/protocol/examples/good/*.json.
 */

import {
  MAX_SAMPLES_PER_BATCH,
  PROTOCOL_VERSION,
  type BatchMessage,
  type HelloMessage,
  type PingMessage,
  type QReference,
  type Sample,
  type TrialKind,
  type TrialStartMessage,
  type TrialStopMessage,
  type TrialTruth,
  type VisibilityMessage,
} from "../protocol";

export const MAX_USER_AGENT_LENGTH = 500; // characters, the server refuses longer
export const MAX_NAME_LENGTH = 200; // characters, label and trial name

export const DEVICE_ID_PATTERN = /^[A-Za-z0-9_-]{1,64}$/;

export function buildHello(options: {
  deviceId: string;
  userAgent: string;
  label?: string;
  /** A viewer's pair code; left out when absent. */
  pair?: string;
  /** The trial this phone holds open: after a server restart the server resumes it. */
  trialId?: string;
  /** The device's token from an earlier welcome: the server wants it for a device it knows. */
  deviceToken?: string;
}): HelloMessage {
  if (!DEVICE_ID_PATTERN.test(options.deviceId)) {
    throw new Error(`device id ${JSON.stringify(options.deviceId)} is not [A-Za-z0-9_-]{1,64}`);
  }
  if (options.trialId && !options.deviceToken) {
    throw new Error("a hello that resumes a trial must carry the device token");
  }
  const message: HelloMessage = {
    type: "hello",
    protocol: PROTOCOL_VERSION,
    device_id: options.deviceId,
    user_agent: options.userAgent.slice(0, MAX_USER_AGENT_LENGTH),
  };
  if (options.label) message.label = options.label.slice(0, MAX_NAME_LENGTH);
  if (options.pair) message.pair = options.pair;
  if (options.trialId) message.trial_id = options.trialId;
  if (options.deviceToken) message.device_token = options.deviceToken;
  return message;
}

export interface TrialOptions {
  name?: string;
  kind?: TrialKind;
  tracker?: string;
  truth?: TrialTruth | null;
  /** null: the device's current calibration; "none": no calibration. */
  calibrationId?: string | null;
  /** m, kind lever_arm: the phone's width the user chose. */
  phoneWidthM?: number | null;
  /** What the samples' q is: "absolute" (north), "relative", or null (no q yet). */
  qReference?: QReference | null;
}

/**
 * trial_start. truth and calibration_id are left out when null or absent: null is what the server
 * assumes for a missing key.
 */
export function buildTrialStart(options: TrialOptions = {}): TrialStartMessage {
  const message: TrialStartMessage = { type: "trial_start", kind: options.kind ?? "trial" };
  if (options.name) message.name = options.name.slice(0, MAX_NAME_LENGTH);
  if (options.tracker) message.tracker = options.tracker;
  if (options.truth) message.truth = options.truth;
  if (options.calibrationId) message.calibration_id = options.calibrationId;
  if (options.phoneWidthM) message.phone_width_m = options.phoneWidthM;
  if (options.qReference) message.q_reference = options.qReference;
  return message;
}

export function buildVisibility(hidden: boolean, t: number): VisibilityMessage {
  return { type: "visibility", hidden, t };
}

/** A batch; `samples` must be 1–1000 samples with strictly increasing t. */
export function buildBatch(seq: number, samples: readonly Sample[]): BatchMessage {
  if (!Number.isInteger(seq) || seq < 0) throw new Error(`batch seq must be an integer >= 0`);
  if (samples.length < 1 || samples.length > MAX_SAMPLES_PER_BATCH) {
    throw new Error(`a batch holds 1 to ${MAX_SAMPLES_PER_BATCH} samples, not ${samples.length}`);
  }
  // Copy each sample with exactly the protocol's keys, whatever the caller's objects carry.
  return {
    type: "batch",
    seq,
    samples: samples.map((sample) => ({
      t: sample.t,
      a: sample.a,
      la: sample.la,
      w: sample.w,
      q: sample.q,
    })),
  };
}

export function buildTrialStop(): TrialStopMessage {
  return { type: "trial_stop" };
}

export function buildPing(id: number): PingMessage {
  return { type: "ping", id };
}
