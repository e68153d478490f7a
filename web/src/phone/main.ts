/**
 * The phone page: Start streams the phone's motion sensors to the server, Stop ends the trial.
 *
 * Events → {@link SensorPipeline} (the one place browser conventions are converted) → every
 * BATCH_INTERVAL ms a batch → {@link PhoneSession} (acks, resends, reconnects). The page shows the
 * connection, counts, the measured rate, the trial and the pose the server sends back, and
 * mirrors the same facts on `window.__phonepose` for tests.
 */

import "./phone.css";
import { socketUrl, type Quaternion, type Vector3 } from "../protocol";
import { loadDeviceId } from "./device-id";
import { describeProblem, diagnose, type Problem, type ProblemFacts } from "./problems";
import { RateMeter } from "./rate";
import { PhoneSession, type ConnectionState } from "./session";
import { isSendableMotion, orientationFromEvent, rawMotionFromEvent, SensorPipeline } from "./sensors";

const BATCH_INTERVAL = 50; // ms between batches
const PROBLEM_DELAY = 1500; // ms after Start before missing events are explained
const RATE_STALE = 1.0; // s without events after which the rate shows 0
const DISPLAY_INTERVAL = 200; // ms between screen updates

/** What tests read with page.evaluate; updated in place, never replaced. */
export interface PhonePageState {
  connection: ConnectionState;
  deviceId: string;
  trialId: string | null;
  /** Samples put into batches in this trial. */
  samplesSent: number;
  /** Samples of acknowledged batches in this trial. */
  samplesAcked: number;
  /** Hz, from event timestamps over the last 2 s. */
  rateHz: number;
  /** devicemotion events received since Start (empty ones too). */
  eventsSeen: number;
  /** The server's latest pose for this phone (start frame, m). */
  lastPose: { seq: number; t: number; q: Quaternion; p: Vector3; v: Vector3; rest: boolean } | null;
  problem: Problem | null;
  /** Extra facts, useful when reading a bug report. */
  recording: boolean;
  accelerationSign: 1 | -1 | null;
  lastError: { code: string; message: string; seq?: number } | null;
}

// ---------------------------------------------------------------------------- DOM

function element<T extends HTMLElement>(testId: string): T {
  const found = document.querySelector<T>(`[data-testid="${testId}"]`);
  if (!found) throw new Error(`phone page: missing [data-testid="${testId}"]`);
  return found;
}

const startButton = element<HTMLButtonElement>("start");
const stopButton = element<HTMLButtonElement>("stop");
const connectionText = element("connection");
const samplesSentText = element("samples-sent");
const samplesAckedText = element("samples-acked");
const rateText = element("rate");
const trialText = element("trial-id");
const poseText = element("pose");
const problemBox = element("problem");
const deviceIdText = element("device-id");
const errorText = element("last-error");

// ---------------------------------------------------------------------------- state

const deviceId = loadDeviceId();
const pipeline = new SensorPipeline();
const rate = new RateMeter();

const state: PhonePageState = {
  connection: "closed",
  deviceId,
  trialId: null,
  samplesSent: 0,
  samplesAcked: 0,
  rateHz: 0,
  eventsSeen: 0,
  lastPose: null,
  problem: null,
  recording: false,
  accelerationSign: null,
  lastError: null,
};
Object.defineProperty(window, "__phonepose", { value: state, writable: false });

const facts: ProblemFacts = {
  secureContext: window.isSecureContext,
  hasDeviceMotionEvent: typeof DeviceMotionEvent !== "undefined",
  permission: "unknown",
  usefulEvents: 0,
  emptyEvents: 0,
};

const session = new PhoneSession({
  url: socketUrl("/ws/phone"),
  deviceId,
  userAgent: navigator.userAgent,
  onChange: () => syncState(), // keep window.__phonepose current; the screen follows on a timer
});

let listening = false;
let lastEventTime = -Infinity; // s, event clock
let problemTimer: number | null = null;
let wakeLock: WakeLockSentinel | null = null;

// ---------------------------------------------------------------------------- sensors

function onMotion(event: DeviceMotionEvent): void {
  state.eventsSeen += 1;
  const motion = rawMotionFromEvent(event);
  if (!isSendableMotion(motion)) {
    // No accelerationIncludingGravity: nothing the protocol can carry (all null: no sensor).
    facts.emptyEvents += 1;
    return;
  }
  facts.usefulEvents += 1;
  rate.add(motion.t);
  lastEventTime = motion.t;
  pipeline.onMotion(motion);
  if (state.problem !== null && state.problem !== "protocol_version") state.problem = null;
}

function onOrientation(event: DeviceOrientationEvent): void {
  pipeline.onOrientation(orientationFromEvent(event));
}

function listen(): void {
  if (listening) return;
  listening = true;
  window.addEventListener("devicemotion", onMotion);
  window.addEventListener("deviceorientation", onOrientation);
}

/** iOS 13+ asks for permission, and only from a tap handler; elsewhere this resolves at once. */
type PermissionRequester = { requestPermission?: () => Promise<"granted" | "denied" | "default"> };

function requestMotionPermission(): Promise<void> {
  // Both requests are made synchronously inside the tap, before any await (iOS requires it).
  const requests: Promise<"granted" | "denied" | "default">[] = [];
  for (const eventClass of [
    typeof DeviceMotionEvent === "undefined" ? undefined : DeviceMotionEvent,
    typeof DeviceOrientationEvent === "undefined" ? undefined : DeviceOrientationEvent,
  ]) {
    const request = (eventClass as PermissionRequester | undefined)?.requestPermission;
    if (typeof request === "function") requests.push(request.call(eventClass));
  }
  if (requests.length === 0) return Promise.resolve();
  return Promise.all(requests).then(
    (answers) => {
      // Motion is what matters; orientation only adds q.
      facts.permission = answers[0] ?? "unknown";
    },
    () => {
      facts.permission = "denied";
    },
  );
}

// ---------------------------------------------------------------------------- wake lock

async function keepScreenOn(): Promise<void> {
  if (!state.recording || document.visibilityState !== "visible") return;
  if (!("wakeLock" in navigator) || (wakeLock !== null && !wakeLock.released)) return;
  try {
    wakeLock = await navigator.wakeLock.request("screen");
  } catch {
    wakeLock = null; // refused (battery saver, insecure context): the page still works
  }
}

document.addEventListener("visibilitychange", () => {
  // The lock is released whenever the page hides; take it again when it shows.
  void keepScreenOn();
});

// ---------------------------------------------------------------------------- start / stop

function start(): void {
  const permission = requestMotionPermission(); // first, synchronously in the tap
  listen();
  pipeline.clear();
  facts.usefulEvents = 0;
  facts.emptyEvents = 0;
  state.eventsSeen = 0;
  state.problem = null;
  state.recording = true;
  session.start();
  void keepScreenOn();
  if (problemTimer !== null) window.clearTimeout(problemTimer);
  problemTimer = window.setTimeout(() => {
    problemTimer = null;
    void permission.then(() => {
      if (state.problem !== "protocol_version") state.problem = diagnose(facts);
      render();
    });
  }, PROBLEM_DELAY);
  render();
}

function stop(): void {
  session.addSamples(pipeline.take());
  session.stop();
  state.recording = false;
  void wakeLock?.release().catch(() => undefined);
  wakeLock = null;
  render();
}

startButton.addEventListener("click", start);
stopButton.addEventListener("click", stop);

window.setInterval(() => {
  const samples = pipeline.take();
  if (state.recording) session.addSamples(samples);
}, BATCH_INTERVAL);

window.addEventListener("pagehide", () => session.dispose());

// ---------------------------------------------------------------------------- display

function fixed(value: number, digits: number): string {
  return (value >= 0 ? "+" : "") + value.toFixed(digits);
}

function syncState(): void {
  state.connection = session.connection;
  state.trialId = session.trialId;
  state.samplesSent = session.samplesSent;
  state.samplesAcked = session.samplesAcked;
  const now = performance.now() / 1000; // s, the same clock as event.timeStamp
  state.rateHz = now - lastEventTime > RATE_STALE ? 0 : rate.rateHz;
  state.accelerationSign = pipeline.gravitySign.sign;
  const pose = session.lastPose;
  state.lastPose =
    pose === null
      ? null
      : { seq: pose.seq, t: pose.t, q: pose.q, p: pose.p, v: pose.v, rest: pose.rest };
  const error = session.lastError;
  state.lastError = error === null ? null : { ...error };
  if (session.protocolRefused) state.problem = "protocol_version";
}

function render(): void {
  syncState();
  startButton.disabled = state.recording || state.problem === "protocol_version";
  stopButton.disabled = !state.recording;
  connectionText.textContent = state.connection;
  connectionText.dataset["state"] = state.connection;
  samplesSentText.textContent = String(state.samplesSent);
  samplesAckedText.textContent = String(state.samplesAcked);
  rateText.textContent = `${state.rateHz.toFixed(1)} Hz`;
  trialText.textContent = state.trialId ?? "–";
  const p = state.lastPose?.p;
  poseText.textContent = p
    ? `x ${fixed(p[0], 2)}  y ${fixed(p[1], 2)}  z ${fixed(p[2], 2)} m${state.lastPose?.rest ? "  (still)" : ""}`
    : "–";
  deviceIdText.textContent = state.deviceId;
  errorText.textContent = state.lastError
    ? `${state.lastError.code}: ${state.lastError.message}`
    : "";
  errorText.hidden = state.lastError === null;
  problemBox.hidden = state.problem === null;
  problemBox.dataset["problem"] = state.problem ?? "";
  problemBox.textContent = state.problem === null ? "" : describeProblem(state.problem);
}

window.setInterval(render, DISPLAY_INTERVAL);
render();
