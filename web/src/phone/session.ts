/**
 * The phone's side of /ws/phone: hello, trial_start, numbered batches, acks, reconnects.
 *
 * Every batch stays in {@link PhoneSession.pending} until the server acknowledges it (it is on
 * disk then). After a reconnect the phone says hello again with the same device id; `welcome.trial`
 * names the trial the server still holds open for it. When that is the phone's trial, the phone
 * forgets the pending batches below `next_seq` (stored, only their acks were lost) and sends the
 * rest again, in order, without a new trial_start. Otherwise (the server restarted, or closed the
 * trial) it opens a new trial and sends the pending batches again, numbered from 0. A server that
 * does not say (`trial` absent) gets the pending batches resent; its `not_ready` answer means the
 * trial is gone, and leads to the same new trial. `out_of_order` makes the phone send again from
 * the error's `expected_seq`; `storage` makes it send the pending batches again after a pause.
 *
 * The network is a swappable {@link TransportFactory}, so tests drive the session without sockets.
 *
 * Persistence: every change of the pending batches and of the trial's facts (id, next seq, counts,
 * options) is reported to an optional {@link SessionPersistence} (the page's IndexedDB backlog), and
 * {@link PhoneSession.restore} takes them back after a page reload, so a reload loses nothing
 * either. Batches carry a `key` that never changes (seq can: a new trial renumbers from 0).
 *
 * The hello names the trial the phone holds open, so a restarted server resumes it (welcome.trial
 * then names it) instead of the phone opening a new one.
 *
 * Identity: the hello carries the device token the first welcome gave (reported through
 * {@link SessionOptions.onIdentity} to be kept). A server that knows the device id refuses a hello
 * without it (`bad_device_token`): the phone then goes on as a new device, with a new id and no
 * trial id; its pending batches go into a new trial, and the old trial stays on the server until
 * its resume window closes it.
 */

import {
  CLOSE_PROTOCOL_VERSION,
  type CalibrationSummary,
  type Measurement,
  type TrialResult,
  type VisibilityMessage,
  MAX_SAMPLES_PER_BATCH,
  parseServerMessage,
  type ErrorMessage,
  type OpenTrial,
  type PhoneMessage,
  type PoseMessage,
  type Sample,
  type ServerMessage,
  type TrialStoppedMessage,
  type WelcomeMessage,
} from "../protocol";
import {
  buildBatch,
  buildHello,
  buildPing,
  buildTrialStart,
  buildTrialStop,
  buildVisibility,
  type TrialOptions,
} from "./messages";
import { type DeviceIdentity, makeDeviceId } from "./device-id";

export type ConnectionState = "connecting" | "open" | "reconnecting" | "closed";

/** Where the trial stands, as far as the phone knows. */
export type TrialPhase =
  | "none" // no trial, or it was stopped
  | "starting" // trial_start sent (or to be sent after welcome), trial_started not yet seen
  | "open" // trial_started seen; batches flow
  | "stopping"; // trial_stop sent (or to be sent), trial_stopped not yet seen

export interface TransportHandlers {
  onOpen(): void;
  onMessage(text: string): void;
  onClose(code: number, reason: string): void;
}

export interface Transport {
  send(text: string): void;
  close(): void;
}

export type TransportFactory = (url: string, handlers: TransportHandlers) => Transport;

/** A transport over the browser's WebSocket. */
export const webSocketTransport: TransportFactory = (url, handlers) => {
  const socket = new WebSocket(url);
  let closed = false;
  const closeOnce = (code: number, reason: string): void => {
    if (closed) return;
    closed = true;
    handlers.onClose(code, reason);
  };
  socket.addEventListener("open", () => handlers.onOpen());
  socket.addEventListener("message", (event: MessageEvent) => {
    if (typeof event.data === "string") handlers.onMessage(event.data);
  });
  // An error is always followed by close; report once.
  socket.addEventListener("close", (event) => closeOnce(event.code, event.reason));
  return {
    send: (text) => {
      if (socket.readyState === WebSocket.OPEN) socket.send(text);
    },
    close: () => {
      socket.close();
      closeOnce(1000, "closed by the phone");
    },
  };
};

export interface SessionSettings {
  /** ms, first reconnect delay; doubles up to {@link maxReconnectDelay}. */
  reconnectDelay: number;
  /** ms */
  maxReconnectDelay: number;
  /** ms, pause before sending pending batches again after a storage or out_of_order error. */
  resendDelay: number;
  /** ms, a connection that answered nothing for this long while batches wait is dropped. */
  silenceTimeout: number;
  /** ms, interval of keep-alive pings. */
  pingInterval: number;
  /** Batches kept at most while unacknowledged; the oldest are dropped beyond (~1 h at 20/s). */
  maxPendingBatches: number;
}

export const DEFAULT_SESSION_SETTINGS: Readonly<SessionSettings> = {
  reconnectDelay: 500,
  maxReconnectDelay: 8000,
  resendDelay: 1000,
  silenceTimeout: 6000,
  pingInterval: 3000,
  maxPendingBatches: 72000,
};

export interface PendingBatch {
  /** Never changes, unique within the page's storage; orders batches after a reload. */
  key: number;
  seq: number;
  samples: Sample[];
}

/** The trial's facts that a page reload must keep (the batches go separately). */
export interface SessionSnapshot {
  phase: TrialPhase;
  trialId: string | null;
  nextSeq: number;
  samplesSent: number;
  samplesAcked: number;
  options: TrialOptions;
  /** Visibility changes of this trial, in order. */
  visibility: VisibilityMessage[];
  /**
   * ms since the epoch: the time origin of the page clock the trial's sample times are on
   * (performance.timeOrigin of the page that started it). A reloaded page has a new origin and
   * shifts its times by the difference, so that the trial keeps one clock. null when unknown.
   */
  timeOriginMs: number | null;
  /** s, the last sample time put into a batch; later samples must come after it. */
  lastT: number | null;
}

/** Where the session reports what must survive a reload (see ./backlog.ts). */
export interface SessionPersistence {
  saveBatches(batches: readonly PendingBatch[]): void;
  deleteBatches(keys: readonly number[]): void;
  clearBatches(): void;
  saveSnapshot(snapshot: SessionSnapshot): void;
}

/** What the server said at trial_stopped, with the contract's additions. */
export interface StoppedTrial {
  trialId: string;
  kind: string;
  samples: number;
  duration_s: number;
  result: TrialResult | null;
  calibration: CalibrationSummary | null;
  calibrationError: string | null;
}

export interface SessionOptions {
  url: string;
  deviceId: string;
  /** The token an earlier welcome gave this device id (kept by the page), or null. */
  deviceToken?: string | null;
  /** Called when the identity changes: a welcome gave a token, or a refused one made a new id. */
  onIdentity?: (identity: DeviceIdentity) => void;
  /** Makes the id of a new device (tests replace it); crypto's random UUID by default. */
  makeDeviceId?: () => string;
  userAgent: string;
  label?: string;
  /** A viewer's pair code for hello. */
  pair?: string;
  transport?: TransportFactory;
  settings?: Partial<SessionSettings>;
  /** Called after every change of what the UI shows. */
  onChange?: () => void;
  persistence?: SessionPersistence;
}

type Timer = ReturnType<typeof setTimeout>;

export class PhoneSession {
  readonly settings: SessionSettings;
  connection: ConnectionState = "closed";
  phase: TrialPhase = "none";
  trialId: string | null = null;
  /** Samples put into batches in this trial (counted once, however often they are resent). */
  samplesSent = 0;
  /** Samples of batches the server acknowledged in this trial. */
  samplesAcked = 0;
  /** The server's count of samples stored in the current trial (from the last ack). */
  samplesStored = 0;
  lastPose: PoseMessage | null = null;
  lastError: ErrorMessage | null = null;
  lastStopped: TrialStoppedMessage | null = null;
  /** trial_stopped with result / calibration (contract additions); null until one arrives. */
  stopped: StoppedTrial | null = null;
  /** The device's current calibration as the server said in welcome; undefined: not said. */
  serverCalibration: CalibrationSummary | null | undefined = undefined;
  /** welcome.paired; null when the server does not say. */
  paired: boolean | null = null;
  /** The device id hello names; a new one when the server refused this phone's token. */
  deviceId: string;
  /** welcome.device_token: this phone's credential in hello and for its calibrations over REST. */
  deviceToken: string | null;
  /** trial_started.calibration_id: the calibration the server applies to this trial. */
  trialCalibrationId: string | null = null;
  /** Tape-measure readings of the current (or last) trial, by index. */
  readonly measurements: Measurement[] = [];
  /** The options of the current (or last) trial: kind, name, truth, calibration. */
  trialOptions: TrialOptions = {};
  /** Visibility changes of the current trial, in order (all resent to a new trial). */
  readonly visibility: VisibilityMessage[] = [];
  /** See {@link SessionSnapshot.timeOriginMs}. */
  timeOriginMs: number | null = null;
  /** s, the last sample time put into a batch of this trial. */
  lastT: number | null = null;
  /** The server's default tracker and the ones it offers (from welcome). */
  trackers: string[] = [];
  /** Fatal: the server refused this protocol version; no reconnects. */
  protocolRefused = false;
  /** Unacknowledged batches, in seq order. */
  readonly pending: PendingBatch[] = [];

  private readonly options: SessionOptions;
  private readonly transportFactory: TransportFactory;
  private transport: Transport | null = null;
  private welcomed = false;
  private wanted = false; // stay connected (after the first start)
  private nextSeq = 0; // seq of the next batch made
  private nextKey = 0; // key of the next batch made
  private visibilitySent = 0; // visibility messages sent on this connection for this trial
  // Visibility messages known to be stored: a batch sent after them was acknowledged (the server
  // handles a connection's messages in order). The rest are sent again after a reconnect.
  private visibilityConfirmed = 0;
  private visibilityBeforeSeq: number[] = []; // per message sent: seq of the next batch sent
  private lastSnapshot = "";
  private nextToSend = 0; // seq of the first pending batch not yet sent on this connection
  private trialStartInFlight = false; // trial_start sent on this connection, no answer yet
  // The last resend after out_of_order: errors about batches sent before it, waiting for the same
  // seq, were already answered by it (the server sends one per batch that skipped ahead).
  private outOfOrderResend: { expectedSeq: number; sentBelow: number } | null = null;
  private reconnectAttempts = 0;
  private renewedDevice = false; // this connection already went on as a new device
  private reconnectTimer: Timer | null = null;
  private resendTimer: Timer | null = null;
  private pingTimer: ReturnType<typeof setInterval> | null = null;
  private pingId = 0;
  private lastHeard = 0; // ms, Date.now() of the last message from the server

  constructor(options: SessionOptions) {
    this.options = options;
    this.transportFactory = options.transport ?? webSocketTransport;
    this.settings = { ...DEFAULT_SESSION_SETTINGS, ...options.settings };
    this.deviceId = options.deviceId;
    this.deviceToken = options.deviceToken ?? null;
  }

  // ------------------------------------------------------------------ what the page calls

  /** Begins a new trial, connecting first when needed. */
  start(options: TrialOptions = {}, timeOriginMs: number | null = null): void {
    this.trialOptions = { ...options };
    this.timeOriginMs = timeOriginMs;
    this.lastT = null;
    this.pending.length = 0;
    this.options.persistence?.clearBatches();
    this.measurements.length = 0;
    this.visibility.length = 0;
    this.visibilitySent = this.visibilityConfirmed = 0;
    this.stopped = null;
    this.trialCalibrationId = null;
    this.nextSeq = 0;
    this.nextToSend = 0;
    this.samplesSent = 0;
    this.samplesAcked = 0;
    this.samplesStored = 0;
    this.trialId = null;
    this.lastStopped = null;
    this.lastError = null;
    this.phase = "starting";
    this.wanted = true;
    if (this.transport === null) this.connect();
    else if (this.welcomed) this.sendTrialStart();
    this.changed();
  }

  /** Connects without starting a trial (the page shows the server's state at once). */
  open(): void {
    if (this.protocolRefused) return;
    this.wanted = true;
    if (this.transport === null && this.reconnectTimer === null) this.connect();
  }

  /** Ends the trial: trial_stop follows the batches already made. */
  stop(): void {
    if (this.phase === "none" || this.phase === "stopping") return;
    this.phase = "stopping";
    // While trial_start is unanswered, trial_started sends the stop (after the batches).
    if (this.welcomed && !this.trialStartInFlight) this.sendStop();
    this.changed();
  }

  /** Queues samples (time order) as batches of at most 1000 and sends what can be sent. */
  addSamples(samples: readonly Sample[]): void {
    if (samples.length === 0 || (this.phase !== "starting" && this.phase !== "open")) return;
    // The protocol wants strictly increasing times within a trial, whatever the page's clock did.
    const after = this.lastT;
    if (after !== null && !((samples[0]?.t ?? Infinity) > after)) {
      samples = samples.filter((sample) => sample.t > after);
      if (samples.length === 0) return;
    }
    this.lastT = samples[samples.length - 1]?.t ?? this.lastT;
    const made: PendingBatch[] = [];
    for (let start = 0; start < samples.length; start += MAX_SAMPLES_PER_BATCH) {
      const chunk = samples.slice(start, start + MAX_SAMPLES_PER_BATCH);
      const batch = { key: this.nextKey, seq: this.nextSeq, samples: chunk };
      this.pending.push(batch);
      made.push(batch);
      this.nextKey += 1;
      this.nextSeq += 1;
      this.samplesSent += chunk.length;
    }
    this.options.persistence?.saveBatches(made);
    const dropped: number[] = [];
    while (this.pending.length > this.settings.maxPendingBatches) {
      const old = this.pending.shift();
      if (old) dropped.push(old.key);
    }
    if (dropped.length > 0) this.options.persistence?.deleteBatches(dropped);
    this.flush();
    this.changed();
  }

  /** The page was hidden or shown: recorded in the trial (sent now, or when connected). */
  setHidden(hidden: boolean, t: number): void {
    if (this.phase === "none") return;
    this.visibility.push(buildVisibility(hidden, t));
    this.flushVisibility();
    this.changed();
  }

  /** Samples waiting for an acknowledgement (the backlog). */
  get backlogSamples(): number {
    let count = 0;
    for (const batch of this.pending) count += batch.samples.length;
    return count;
  }

  /** What a reload must keep, besides the batches. */
  snapshot(): SessionSnapshot {
    return {
      phase: this.phase,
      trialId: this.trialId,
      nextSeq: this.nextSeq,
      samplesSent: this.samplesSent,
      samplesAcked: this.samplesAcked,
      options: { ...this.trialOptions },
      visibility: this.visibility.map((item) => ({ ...item })),
      timeOriginMs: this.timeOriginMs,
      lastT: this.lastT,
    };
  }

  /**
   * Takes back a trial a previous page left open (from IndexedDB) and connects: the server is
   * asked in welcome whether it still holds that trial, and the batches are resent as after any
   * reconnect. Does nothing for a snapshot without a trial.
   */
  restore(snapshot: SessionSnapshot, batches: readonly PendingBatch[]): void {
    if (snapshot.phase === "none") return;
    this.trialOptions = { ...snapshot.options };
    this.phase = snapshot.phase;
    this.trialId = snapshot.trialId;
    this.samplesSent = snapshot.samplesSent;
    this.samplesAcked = snapshot.samplesAcked;
    this.visibility.length = 0;
    this.visibility.push(...snapshot.visibility);
    this.timeOriginMs = snapshot.timeOriginMs ?? null;
    this.lastT = snapshot.lastT ?? null;
    this.pending.length = 0;
    const ordered = [...batches].sort((a, b) => a.key - b.key);
    for (const batch of ordered) this.pending.push({ ...batch, samples: [...batch.samples] });
    this.nextKey = (ordered[ordered.length - 1]?.key ?? -1) + 1;
    const lastBatch = ordered[ordered.length - 1]?.samples;
    const lastRestored = lastBatch?.[lastBatch.length - 1]?.t;
    if (lastRestored !== undefined) this.lastT = Math.max(this.lastT ?? -Infinity, lastRestored);
    const lastSeq = ordered[ordered.length - 1]?.seq;
    this.nextSeq = Math.max(snapshot.nextSeq, lastSeq === undefined ? 0 : lastSeq + 1);
    this.nextToSend = this.pending[0]?.seq ?? this.nextSeq;
    if (this.trialId === null && this.phase !== "stopping") this.phase = "starting";
    this.wanted = true;
    if (this.transport === null) this.connect();
    this.changed();
  }

  /** Closes the connection for good (page unload). */
  dispose(): void {
    this.wanted = false;
    this.clearTimers();
    this.transport?.close();
    this.transport = null;
    this.connection = "closed";
  }

  // ------------------------------------------------------------------ connection lifecycle

  private connect(): void {
    this.connection = this.reconnectAttempts === 0 ? "connecting" : "reconnecting";
    this.welcomed = false;
    this.renewedDevice = false;
    this.transport = this.transportFactory(this.options.url, {
      onOpen: () => {
        this.onOpen();
        this.changed();
      },
      onMessage: (text) => this.onMessage(text),
      onClose: (code) => this.onClose(code),
    });
    this.changed();
  }

  private onOpen(): void {
    this.connection = "open";
    this.lastHeard = Date.now();
    this.sendHello();
    this.pingTimer = setInterval(() => this.keepAlive(), this.settings.pingInterval);
  }

  /** hello with the device's token; the open trial is named only with it (no resume without). */
  private sendHello(): void {
    const token = this.deviceToken;
    const resume = this.trialId !== null && (this.phase === "open" || this.phase === "stopping");
    this.send(
      buildHello({
        deviceId: this.deviceId,
        userAgent: this.options.userAgent,
        ...(this.options.label ? { label: this.options.label } : {}),
        ...(this.options.pair ? { pair: this.options.pair } : {}),
        ...(token !== null ? { deviceToken: token } : {}),
        ...(token !== null && resume && this.trialId !== null ? { trialId: this.trialId } : {}),
      }),
    );
  }

  /**
   * The server knows this device id and refused the hello's token (none, or not its own): go on
   * as a new device, once per connection. The old trial is not ours to resume any more; what is
   * pending goes into a new trial after the welcome.
   */
  private renewDevice(error: ErrorMessage): void {
    if (this.renewedDevice || this.transport === null) {
      console.warn(`phonepose: the server refused this phone's new device too: ${error.message}`);
      return;
    }
    console.warn(`phonepose: ${error.message}; going on as a new device`);
    this.renewedDevice = true;
    this.deviceId = (this.options.makeDeviceId ?? makeDeviceId)();
    this.deviceToken = null;
    this.trialId = null;
    this.serverCalibration = undefined;
    this.options.onIdentity?.({ deviceId: this.deviceId, deviceToken: null });
    this.sendHello();
  }

  private onClose(code: number): void {
    this.transport = null;
    this.welcomed = false;
    this.trialStartInFlight = false;
    this.outOfOrderResend = null;
    this.visibilitySent = this.visibilityConfirmed; // unconfirmed ones go again
    this.clearTimers();
    if (code === CLOSE_PROTOCOL_VERSION || this.protocolRefused) {
      this.protocolRefused = true;
      this.wanted = false;
    }
    if (!this.wanted) {
      this.connection = "closed";
      this.changed();
      return;
    }
    this.connection = "reconnecting";
    const delay = Math.min(
      this.settings.maxReconnectDelay,
      this.settings.reconnectDelay * 2 ** this.reconnectAttempts,
    );
    this.reconnectAttempts += 1;
    // Up to 25 % jitter so that many phones do not come back in step after a server restart.
    this.reconnectTimer = setTimeout(() => this.connect(), delay * (1 + 0.25 * Math.random()));
    this.changed();
  }

  private keepAlive(): void {
    if (this.transport === null) return;
    if (Date.now() - this.lastHeard > this.settings.silenceTimeout) {
      // Not even a pong: a half-open connection (Wi-Fi roamed, laptop slept). Reconnect.
      this.transport.close();
      return;
    }
    this.send(buildPing(this.pingId++));
  }

  private clearTimers(): void {
    if (this.reconnectTimer !== null) clearTimeout(this.reconnectTimer);
    if (this.resendTimer !== null) clearTimeout(this.resendTimer);
    if (this.pingTimer !== null) clearInterval(this.pingTimer);
    this.reconnectTimer = this.resendTimer = this.pingTimer = null;
  }

  // ------------------------------------------------------------------ sending

  private send(message: PhoneMessage): void {
    this.transport?.send(JSON.stringify(message));
  }

  /** Sends the pending batches not yet sent on this connection, once the trial is open. */
  private flush(): void {
    if (!this.welcomed || this.transport === null || this.trialStartInFlight) return;
    if (this.phase !== "open" && this.phase !== "stopping") return;
    for (const batch of this.pending) {
      if (batch.seq < this.nextToSend) continue;
      this.send(buildBatch(batch.seq, batch.samples));
      this.nextToSend = batch.seq + 1;
    }
  }

  private sendTrialStart(): void {
    this.trialStartInFlight = true;
    this.send(buildTrialStart(this.trialOptions));
  }

  /** Visibility messages not yet sent on this connection, once the trial is open. */
  private flushVisibility(): void {
    if (!this.welcomed || this.transport === null || this.trialStartInFlight) return;
    if (this.phase !== "open" && this.phase !== "stopping") return;
    while (this.visibilitySent < this.visibility.length) {
      const message = this.visibility[this.visibilitySent];
      if (message) this.send(message);
      this.visibilityBeforeSeq[this.visibilitySent] = this.nextToSend;
      this.visibilitySent += 1;
    }
  }

  private sendStop(): void {
    this.flush(); // batches first: the server handles one connection's messages in order
    this.flushVisibility();
    this.send(buildTrialStop());
  }

  private resendAll(): void {
    this.nextToSend = this.pending[0]?.seq ?? this.nextSeq;
    this.flush();
  }

  private scheduleResend(): void {
    if (this.resendTimer !== null) return;
    this.resendTimer = setTimeout(() => {
      this.resendTimer = null;
      this.resendAll();
    }, this.settings.resendDelay);
  }

  // ------------------------------------------------------------------ receiving

  private onMessage(text: string): void {
    this.lastHeard = Date.now();
    const parsed = parseServerMessage(text);
    if (!parsed.ok) {
      console.warn(`phonepose: ignored a server message: ${parsed.error}`);
      return;
    }
    this.handle(parsed.message);
    this.changed();
  }

  /** A measurement of the current trial, once per index (a resend replaces it). */
  private addMeasurement(measurement: Measurement): void {
    if (this.trialId !== null && measurement.trial_id !== this.trialId) return;
    const copy: Measurement = {
      trial_id: measurement.trial_id,
      index: measurement.index,
      t_start: measurement.t_start,
      t_end: measurement.t_end,
      distance_m: measurement.distance_m,
      distance_sigma_m: measurement.distance_sigma_m,
      displacement_m: measurement.displacement_m,
      displacement_sigma_m: measurement.displacement_sigma_m,
      path_length_m: measurement.path_length_m,
      ...(measurement.unresolved === undefined ? {} : { unresolved: measurement.unresolved }),
    };
    const at = this.measurements.findIndex((item) => item.index === copy.index);
    if (at >= 0) this.measurements[at] = copy;
    else {
      this.measurements.push(copy);
      this.measurements.sort((a, b) => a.index - b.index);
    }
  }

  private onStopped(message: TrialStoppedMessage): void {
    this.stopped = {
      trialId: message.trial_id,
      kind: message.kind ?? this.trialOptions.kind ?? "trial",
      samples: message.samples,
      duration_s: message.duration_s,
      result: message.result ?? null,
      calibration: message.calibration ?? null,
      calibrationError: message.calibration_error ?? null,
    };
    for (const measurement of message.result?.measurements ?? []) this.addMeasurement(measurement);
  }

  private handle(message: ServerMessage): void {
    switch (message.type) {
      case "welcome":
        if (message.calibration !== undefined) this.serverCalibration = message.calibration;
        this.paired = message.paired ?? null;
        if (message.device_token !== undefined && message.device_token !== this.deviceToken) {
          this.deviceToken = message.device_token;
          this.options.onIdentity?.({ deviceId: this.deviceId, deviceToken: this.deviceToken });
        }
        this.onWelcome(message);
        break;
      case "trial_started":
        this.trialCalibrationId = message.calibration_id ?? null;
        this.trialId = message.trial_id;
        this.trialStartInFlight = false;
        this.outOfOrderResend = null;
        if (this.phase === "starting") this.phase = "open";
        // A new trial numbers its batches from 0. Nothing was sent before trial_started, except
        // when an old trial was lost over a reconnect: then what is left is renumbered from 0.
        this.coalesce(0);
        this.samplesStored = 0;
        this.visibilitySent = this.visibilityConfirmed = 0; // a new trial: all go (again) to it
        this.resendAll();
        this.flushVisibility();
        if (this.phase === "stopping") this.sendStop();
        break;
      case "ack": {
        let acknowledged = 0;
        const keys: number[] = [];
        while (this.pending.length > 0 && (this.pending[0]?.seq ?? Infinity) <= message.seq) {
          const batch = this.pending.shift();
          acknowledged += batch?.samples.length ?? 0;
          if (batch) keys.push(batch.key);
        }
        if (keys.length > 0) this.options.persistence?.deleteBatches(keys);
        while (
          this.visibilityConfirmed < this.visibilitySent &&
          (this.visibilityBeforeSeq[this.visibilityConfirmed] ?? Infinity) <= message.seq
        ) {
          this.visibilityConfirmed += 1;
        }
        this.samplesAcked += acknowledged;
        this.samplesStored = message.samples;
        break;
      }
      case "trial_stopped":
        this.lastStopped = message;
        this.onStopped(message);
        if (this.phase === "stopping") {
          this.phase = "none";
          this.pending.length = 0; // the trial is closed; nothing more can be stored in it
          this.options.persistence?.clearBatches();
        }
        break;
      case "pose":
        this.lastPose = message;
        break;
      case "error":
        this.onError(message);
        break;
      case "measurement":
        this.addMeasurement(message);
        break;
      case "pong":
      case "phones":
      case "correction": // the viewer draws corrections; the phone shows results and measurements
      case "viewer_welcome":
        break;
    }
  }

  private onWelcome(welcome: WelcomeMessage): void {
    this.welcomed = true;
    this.reconnectAttempts = 0;
    this.trackers = welcome.trackers;
    if (this.phase === "starting") {
      // First connection, or the trial_start was lost with the old connection.
      this.sendTrialStart();
      return;
    }
    if (this.phase !== "open" && this.phase !== "stopping") return;
    // Reconnected inside a trial.
    const open = welcome.trial;
    if (open === undefined || (open !== null && open.trial_id === this.trialId)) {
      if (open) {
        this.forgetStored(open);
        // Nothing is in flight on this new connection and the server holds nothing from
        // next_seq on: the backlog can go in few, full batches (a long drop leaves hundreds).
        this.coalesce(open.next_seq);
      }
      this.resendAll();
      this.flushVisibility();
      if (this.phase === "stopping") this.send(buildTrialStop());
    } else {
      // The server no longer holds our trial (it restarted, or another trial replaced it):
      // a new trial takes the pending batches, renumbered from 0 when trial_started comes.
      if (this.phase === "open") this.phase = "starting";
      this.sendTrialStart();
    }
  }

  /**
   * Merges the pending batches into as few as the protocol allows (1000 samples each), numbered
   * from `firstSeq`. Only when the server has none of them stored: after welcome.trial named
   * next_seq, or for a new trial. The server limits messages per second, so a backlog of
   * hundreds of small batches would be refused.
   */
  private coalesce(firstSeq: number): void {
    const merged: PendingBatch[] = [];
    const gone: number[] = [];
    for (const batch of this.pending) {
      const last = merged[merged.length - 1];
      if (last && last.samples.length + batch.samples.length <= MAX_SAMPLES_PER_BATCH) {
        last.samples = last.samples.concat(batch.samples);
        gone.push(batch.key);
      } else {
        merged.push({ key: batch.key, seq: 0, samples: batch.samples });
      }
    }
    merged.forEach((batch, index) => (batch.seq = firstSeq + index));
    this.pending.splice(0, this.pending.length, ...merged);
    this.nextSeq = firstSeq + merged.length;
    this.nextToSend = firstSeq;
    if (gone.length > 0) this.options.persistence?.deleteBatches(gone);
    if (merged.length > 0) this.options.persistence?.saveBatches(merged);
  }

  /** The server stored the batches below next_seq; only their acks were lost. */
  private forgetStored(open: OpenTrial): void {
    const keys: number[] = [];
    while (this.pending.length > 0 && (this.pending[0]?.seq ?? Infinity) < open.next_seq) {
      const batch = this.pending.shift();
      this.samplesAcked += batch?.samples.length ?? 0;
      if (batch) keys.push(batch.key);
    }
    if (keys.length > 0) this.options.persistence?.deleteBatches(keys);
    // Never number a new batch below what the server expects (it would be taken as a resend).
    this.nextSeq = Math.max(this.nextSeq, open.next_seq);
  }

  /** Sends again from the batch the server waits for, once per gap. */
  private onOutOfOrder(error: ErrorMessage): void {
    if (this.trialStartInFlight) return; // about the old trial; the new one starts from 0
    const expected = error.expected_seq;
    if (expected === undefined) {
      this.scheduleResend(); // a server that does not say which: all pending, after a pause
      return;
    }
    const last = this.outOfOrderResend;
    if (last !== null && last.expectedSeq === expected && (error.seq ?? -1) < last.sentBelow) {
      return; // about a batch sent before that resend, which already answers it
    }
    const first = this.pending[0]?.seq ?? this.nextSeq;
    if (expected < first) {
      // The batch it waits for is gone (dropped beyond maxPendingBatches): that trial cannot be
      // completed, so what is left goes into a new one.
      if (this.phase === "open") this.phase = "starting";
      if (!this.trialStartInFlight) this.sendTrialStart();
      return;
    }
    this.outOfOrderResend = { expectedSeq: expected, sentBelow: this.nextToSend };
    this.nextToSend = Math.min(this.nextToSend, expected);
    this.flush();
  }

  private onError(error: ErrorMessage): void {
    this.lastError = error;
    switch (error.code) {
      case "not_ready":
        // A batch outside a trial: the server did not keep ours over the reconnect.
        const inTrial = this.phase === "open" || this.phase === "stopping";
        if (error.seq !== undefined && inTrial && !this.trialStartInFlight) {
          if (this.phase === "open") this.phase = "starting";
          this.sendTrialStart();
        }
        break;
      case "storage":
        this.scheduleResend();
        break;
      case "out_of_order":
        this.onOutOfOrder(error);
        break;
      case "protocol_version":
        this.protocolRefused = true; // the server closes with 4002 next; no reconnects then
        break;
      case "bad_device_token":
        this.renewDevice(error);
        break;
      default:
        console.warn(`phonepose: server error ${error.code}: ${error.message}`);
    }
  }

  private changed(): void {
    const persistence = this.options.persistence;
    if (persistence) {
      const snapshot = this.snapshot();
      const text = JSON.stringify(snapshot);
      if (text !== this.lastSnapshot) {
        this.lastSnapshot = text;
        persistence.saveSnapshot(snapshot);
      }
    }
    this.options.onChange?.();
  }
}
