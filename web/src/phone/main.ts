/**
 * The phone page: trials (name, ground truth, result), the tape measure, the calibration wizard,
 * and the streaming behind them.
 *
 * Events → {@link SensorPipeline} (the one place browser conventions are converted) → every
 * BATCH_INTERVAL ms a batch → {@link PhoneSession} (acks, resends, reconnects), which reports to
 * the IndexedDB backlog so a reload keeps what the server has not acknowledged. The calibration
 * wizard reads the same samples to check poses. The page mirrors its facts on
 * `window.__phonepose` (read-only for tests).
 */

import "./phone.css";
import {
  socketUrl,
  type CalibrationSummary,
  type Measurement,
  type PoseMessage,
  type Quaternion,
  type TrialKind,
  type TrialResult,
  type TrialTruth,
  type Vector3,
} from "../protocol";
import { readingLine, readingText, sentence } from "../readings";
import { BacklogStore, MemoryBacklogBackend } from "./backlog";
import { IndexedDbBacklogBackend } from "./backlog-idb";
import {
  chooseCalibration,
  describeCalibration,
  fetchCalibrations,
  loadCurrent,
  loadUseCalibration,
  storeCurrent,
  storeUseCalibration,
} from "./calibrations";
import { type DeviceIdentity, loadDeviceIdentity, storeDeviceIdentity } from "./device-id";
import type { TrialOptions } from "./messages";
import { loadPairCode } from "./pair";
import { posePicture } from "./pictures";
import { POSES } from "./pose";
import { describeProblem, diagnose, type Problem, type ProblemFacts } from "./problems";
import { RateMeter, rateWarning, type RateWarning } from "./rate";
import { PhoneSession, type ConnectionState, type StoppedTrial } from "./session";
import {
  isSendableMotion,
  rawMotionFromEvent,
  referencedOrientation,
  SensorPipeline,
} from "./sensors";
import { CalibrationWizard, type WizardState } from "./wizard";
import { COMMON_WIDTHS_MM, LeverArmStep, leverTexts, type LeverState } from "./lever-wizard";

const BATCH_INTERVAL = 100; // ms between batches: 10 a second, well under the server's limit
const PROBLEM_DELAY = 1500; // ms after Start before missing events are explained
const RATE_STALE = 1.0; // s without events after which the rate shows 0
const DISPLAY_INTERVAL = 200; // ms between screen updates
const HEALTH_INTERVAL = 5000; // ms between server probes while not connected
const NO_SERVER_AFTER = 3000; // ms of failed connecting before "no server" is shown
const DEFAULT_HOLD = 10; // s per calibration pose (the thesis's)

type Mode = "trial" | "measure" | "calibrate";

/** What tests read with page.evaluate; updated in place, never replaced. */
export interface PhonePageState {
  connection: ConnectionState;
  /** false: /api/health did not answer (the page opened offline, or the server is down). */
  serverReachable: boolean | null;
  deviceId: string;
  mode: Mode;
  trialId: string | null;
  /** Kind of the trial being recorded; null when none. */
  recordingKind: TrialKind | null;
  /** Samples put into batches in this trial (kept over a reload). */
  samplesSent: number;
  /** Samples of acknowledged batches in this trial. */
  samplesAcked: number;
  /** Samples waiting for an acknowledgement (in memory and in IndexedDB). */
  backlog: number;
  /** Hz, from event timestamps over the last 2 s. */
  rateHz: number;
  /** ms, standard deviation of the intervals between events. */
  jitterMs: number;
  rateWarning: RateWarning;
  /** devicemotion events received since Start (empty ones too). */
  eventsSeen: number;
  /** The server's latest pose for this phone (start frame, m). */
  lastPose: Pick<PoseMessage, "seq" | "t" | "q" | "p" | "v" | "rest" | "note"> | null;
  /** What the tracker says of the position of the trial being recorded ("position held: …"), or null. */
  note: string | null;
  problem: Problem | null;
  recording: boolean;
  accelerationSign: 1 | -1 | null;
  lastError: { code: string; message: string; seq?: number } | null;
  /** The wizard and the calibration in use. */
  calibration: WizardState & { current: CalibrationSummary | null; use: boolean };
  /** The "find the sensor" step. */
  lever: LeverState;
  /** trial_stopped of the last trial, with its result. */
  lastResult: (TrialResult & { trialId: string; kind: string }) | null;
  lastStopped: { trialId: string; kind: string; samples: number; duration_s: number } | null;
  lastMeasurement: Measurement | null;
  measurements: Measurement[];
  /** Visibility changes sent in this trial. */
  hiddenChanges: number;
  /** The page took back a trial from IndexedDB at load. */
  restored: { trialId: string | null; kind: string; batches: number; samples: number } | null;
  serviceWorker: "registered" | "unsupported" | "insecure" | "failed" | null;
  /** The page is controlled by the service worker (opens offline). */
  offlineReady: boolean;
  backlogStorage: "indexeddb" | "memory" | null;
}

// ---------------------------------------------------------------------------- DOM

function element<T extends HTMLElement>(testId: string): T {
  const found = document.querySelector<T>(`[data-testid="${testId}"]`);
  if (!found) throw new Error(`phone page: missing [data-testid="${testId}"]`);
  return found;
}

const ui = {
  connection: element("connection"),
  rate: element("rate"),
  jitter: element("jitter"),
  backlog: element("backlog"),
  calibrationBadge: element("calibration-badge"),
  problem: element("problem"),
  noServer: element("no-server"),
  rateWarning: element("rate-warning"),
  notice: element("notice"),
  trialStart: element<HTMLButtonElement>("trial-start"),
  trialStop: element<HTMLButtonElement>("trial-stop"),
  trialName: element<HTMLInputElement>("trial-name"),
  truthKind: element<HTMLSelectElement>("truth-kind"),
  truthValueField: element("truth-value-field"),
  truthValueLabel: element("truth-value-label"),
  truthValue: element<HTMLInputElement>("truth-value"),
  trialResult: element("trial-result"),
  trialNote: element("trial-note"),
  measureNote: element("measure-note"),
  measurementUnresolved: element("measurement-unresolved"),
  measurement: element("measurement"),
  measurementValue: element("measurement-value"),
  measurementSigma: element("measurement-sigma"),
  measureState: element("measure-state"),
  measureStart: element<HTMLButtonElement>("measure"),
  measureStop: element<HTMLButtonElement>("measure-stop"),
  history: element("measurement-history"),
  measureNotes: element("measure-notes"),
  calibrationCurrent: element("calibration-current"),
  useCalibration: element<HTMLInputElement>("use-calibration"),
  calibrate: element<HTMLButtonElement>("calibrate"),
  choose: element<HTMLButtonElement>("calibration-choose"),
  choices: element("calibration-list"),
  wizard: element("wizard"),
  wizardStep: element("wizard-step"),
  wizardTitle: element("wizard-title"),
  picture: element("pose-picture"),
  instruction: element("wizard-instruction"),
  feedback: element("pose-feedback"),
  progress: element("hold-progress"),
  offer: element("wizard-offer"),
  six: element<HTMLButtonElement>("calibrate-six"),
  finish: element<HTMLButtonElement>("calibrate-finish"),
  cancel: element<HTMLButtonElement>("calibrate-cancel"),
  calibrationResult: element("calibration-result"),
  trackedPoint: element("tracked-point"),
  measurePoint: element("measure-point"),
  leverOffer: element("lever-offer"),
  leverWidth: element<HTMLSelectElement>("lever-width"),
  findSensor: element<HTMLButtonElement>("find-sensor"),
  leverWizard: element("lever-wizard"),
  leverStep: element("lever-step"),
  leverTitle: element("lever-title"),
  leverInstruction: element("lever-instruction"),
  leverFeedback: element("lever-feedback"),
  leverProgress: element("lever-progress"),
  leverCancel: element<HTMLButtonElement>("lever-cancel"),
  leverResult: element("lever-result"),
  samplesSent: element("samples-sent"),
  samplesAcked: element("samples-acked"),
  trialId: element("trial-id"),
  trialKind: element("trial-kind"),
  pose: element("pose"),
  deviceId: element("device-id"),
  error: element("last-error"),
};
const tabs = [...document.querySelectorAll<HTMLButtonElement>("[data-tab]")];
const panels = [...document.querySelectorAll<HTMLElement>("[data-panel]")];

// ---------------------------------------------------------------------------- state

const params = new URLSearchParams(location.search);
const holdSeconds = clamp(Number(params.get("hold") ?? DEFAULT_HOLD) || DEFAULT_HOLD, 1, 120);
// The device id and its token; a new device when the server refused the token (see session.ts).
let identity: DeviceIdentity = loadDeviceIdentity();
const pipeline = new SensorPipeline();
const rate = new RateMeter();
const wizard = new CalibrationWizard(holdSeconds);
const lever = new LeverArmStep();

let currentCalibration: CalibrationSummary | null = loadCurrent();
let useCalibration = loadUseCalibration();

const state: PhonePageState = {
  connection: "closed",
  serverReachable: null,
  deviceId: identity.deviceId,
  mode: "trial",
  trialId: null,
  recordingKind: null,
  samplesSent: 0,
  samplesAcked: 0,
  backlog: 0,
  rateHz: 0,
  jitterMs: 0,
  rateWarning: null,
  eventsSeen: 0,
  lastPose: null,
  note: null,
  problem: null,
  recording: false,
  accelerationSign: null,
  lastError: null,
  calibration: { ...wizard.state, current: currentCalibration, use: useCalibration },
  lever: { ...lever.state },
  lastResult: null,
  lastStopped: null,
  lastMeasurement: null,
  measurements: [],
  hiddenChanges: 0,
  restored: null,
  serviceWorker: null,
  offlineReady: false,
  backlogStorage: null,
};
Object.defineProperty(window, "__phonepose", { value: state, writable: false });

const facts: ProblemFacts = {
  secureContext: window.isSecureContext,
  hasDeviceMotionEvent: typeof DeviceMotionEvent !== "undefined",
  permission: "unknown",
  usefulEvents: 0,
  emptyEvents: 0,
};

// In memory until IndexedDB opens (a moment after load), or for good where it is missing.
let backlog = new BacklogStore(new MemoryBacklogBackend());
let session = makeSession(backlog);

function makeSession(persistence: BacklogStore): PhoneSession {
  const pair = loadPairCode();
  return new PhoneSession({
    url: socketUrl("/ws/phone"),
    deviceId: identity.deviceId,
    deviceToken: identity.deviceToken,
    onIdentity: (next) => {
      identity = next;
      storeDeviceIdentity(next);
      state.deviceId = next.deviceId;
    },
    userAgent: navigator.userAgent,
    ...(pair ? { pair } : {}),
    persistence,
    onChange: () => onSessionChange(),
  });
}

let listening = false;
let lastEventTime = -Infinity; // s, event clock
let problemTimer: number | null = null;
let wakeLock: WakeLockSentinel | null = null;
let connectingSince: number | null = null; // ms, Date.now() when the connection was last lost
let handledStop: string | null = null; // trial id of the last trial_stopped shown
let calibrationCancelled = false;
let notice = "";
// s added to this page's event times: 0, except for a trial taken back after a reload, whose
// times go on from the clock of the page that started it (see SessionSnapshot.timeOriginMs).
let timeOffset = 0;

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
  pipeline.onMotion(timeOffset === 0 ? motion : { ...motion, t: motion.t + timeOffset });
  if (state.problem !== null && state.problem !== "protocol_version") state.problem = null;
}

function onOrientation(event: DeviceOrientationEvent): void {
  const referenced = referencedOrientation(event, false);
  if (referenced !== null) pipeline.onOrientation(referenced.q, referenced.reference);
}

/** deviceorientationabsolute (Android Chrome): north-referenced, preferred once it comes. */
function onAbsoluteOrientation(event: Event): void {
  const referenced = referencedOrientation(event as DeviceOrientationEvent, true);
  if (referenced !== null) pipeline.onOrientation(referenced.q, referenced.reference);
}

let listeningOrientation = false;

/**
 * Orientation events from page load (no permission needed outside iOS), so that a trial's
 * trial_start already knows whether its q is absolute or relative.
 */
function listenOrientation(): void {
  if (listeningOrientation) return;
  listeningOrientation = true;
  window.addEventListener("deviceorientation", onOrientation);
  if ("ondeviceorientationabsolute" in window) {
    window.addEventListener("deviceorientationabsolute", onAbsoluteOrientation);
  }
}

function listen(): void {
  if (listening) return;
  listening = true;
  window.addEventListener("devicemotion", onMotion);
  listenOrientation();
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
      facts.permission = answers[0] ?? "unknown"; // motion is what matters; orientation adds q
    },
    () => {
      facts.permission = "denied";
    },
  );
}

// ---------------------------------------------------------------------------- wake lock, visibility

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
  const hidden = document.visibilityState === "hidden";
  // The trial records the hidden stretch (motion events stop then), so it is marked, not silently
  // shortened. Event clock: performance.now() is the clock of event.timeStamp.
  if (state.recording) session.setHidden(hidden, performance.now() / 1000 + timeOffset);
  // The lock is released whenever the page hides; take it again when it shows.
  if (!hidden) void keepScreenOn();
  render();
});

// ---------------------------------------------------------------------------- trials

function truthFromForm(): TrialTruth | null {
  const kind = ui.truthKind.value;
  const value = Number(ui.truthValue.value);
  if (!(value > 0) || !Number.isFinite(value)) return null;
  if (kind === "distance") return { kind: "distance", distance_m: value };
  if (kind === "semicircle") return { kind: "semicircle", radius_m: value };
  return null;
}

/** Starts recording a trial of `kind`; called from a tap (iOS permission). */
function startRecording(kind: TrialKind, options: TrialOptions): void {
  const permission = requestMotionPermission(); // first, synchronously in the tap
  listen();
  pipeline.clear();
  facts.usefulEvents = 0;
  facts.emptyEvents = 0;
  state.eventsSeen = 0;
  state.problem = null;
  state.recording = true;
  state.recordingKind = kind;
  state.hiddenChanges = 0;
  notice = "";
  handledStop = null;
  timeOffset = 0;
  // What the page's orientation is now (listened to since load); none yet (iOS asks in this
  // tap): trial_start does not say, and the trial keeps to the first reference that comes.
  const qReference = pipeline.reference;
  pipeline.lockReference(qReference);
  session.start({ ...options, kind, qReference }, performance.timeOrigin);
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

function stopRecording(): void {
  if (!state.recording) return;
  session.addSamples(pipeline.take());
  pipeline.unlockReference();
  session.stop();
  state.recording = false;
  void wakeLock?.release().catch(() => undefined);
  wakeLock = null;
  render();
}

function calibrationChoice(): string | null {
  return useCalibration ? null : "none";
}

function startTrial(): void {
  if (state.recording) return;
  const name = ui.trialName.value.trim();
  startRecording("trial", {
    ...(name ? { name } : {}),
    truth: truthFromForm(),
    calibrationId: calibrationChoice(),
  });
}

function startMeasure(): void {
  if (state.recording) return;
  startRecording("measure", { name: "tape measure", calibrationId: calibrationChoice() });
}

function startCalibration(): void {
  if (state.recording) return;
  calibrationCancelled = false;
  wizard.begin();
  // The calibration trial records raw readings: the server fits them, so none is applied.
  startRecording("calibration", { name: "calibration", calibrationId: "none" });
  ui.wizard.scrollIntoView({ block: "start" }); // the wizard gets the whole screen
}

ui.trialStart.addEventListener("click", startTrial);
ui.trialStop.addEventListener("click", stopRecording);
ui.measureStart.addEventListener("click", startMeasure);
ui.measureStop.addEventListener("click", stopRecording);
ui.calibrate.addEventListener("click", startCalibration);

for (const width of COMMON_WIDTHS_MM) {
  const option = document.createElement("option");
  option.value = String(width.mm);
  option.textContent = width.label;
  ui.leverWidth.append(option);
}

function findSensor(): void {
  if (state.recording) return;
  const widthMm = Number(ui.leverWidth.value) || null;
  lever.begin(widthMm);
  // The current calibration is applied to the turns (null: the device's current one).
  startRecording("lever_arm", {
    name: "find the sensor",
    calibrationId: null,
    phoneWidthM: widthMm === null ? null : widthMm / 1000,
  });
  ui.leverWizard.scrollIntoView({ block: "start" });
}

ui.findSensor.addEventListener("click", findSensor);
ui.leverCancel.addEventListener("click", () => {
  lever.cancel();
  if (state.recordingKind === "lever_arm") stopRecording();
  render();
});
ui.six.addEventListener("click", () => {
  wizard.extend();
  render();
});
ui.finish.addEventListener("click", () => {
  wizard.finish();
  stopRecording();
});
ui.cancel.addEventListener("click", () => {
  calibrationCancelled = true;
  wizard.cancel();
  if (state.recordingKind === "calibration") stopRecording();
  render();
});
ui.truthKind.addEventListener("change", () => render());
ui.useCalibration.addEventListener("change", () => {
  useCalibration = ui.useCalibration.checked;
  storeUseCalibration(useCalibration);
  render();
});
for (const tab of tabs) {
  tab.addEventListener("click", () => {
    state.mode = (tab.dataset["tab"] as Mode | undefined) ?? "trial";
    render();
  });
}

window.setInterval(() => {
  const samples = pipeline.take();
  if (!state.recording) return;
  session.addSamples(samples);
  if (state.recordingKind === "calibration") {
    wizard.feed(samples);
    // The last pose held: stop the trial; the server fits and answers in trial_stopped.
    if (wizard.state.phase === "fitting") stopRecording();
  }
  if (state.recordingKind === "lever_arm") {
    lever.feed(samples);
    if (lever.state.phase === "fitting") stopRecording();
  }
}, BATCH_INTERVAL);

window.addEventListener("pagehide", () => {
  void backlog.flush();
  session.dispose();
});
// Back from the browser's page cache: the same page, its socket closed by pagehide.
window.addEventListener("pageshow", (event) => {
  if (event.persisted) session.open();
});

// ---------------------------------------------------------------------------- server replies

function onSessionChange(): void {
  syncState();
  const stopped = session.stopped;
  if (stopped !== null && stopped.trialId !== handledStop) {
    handledStop = stopped.trialId;
    onStopped(stopped);
  }
  const told = session.serverCalibration;
  if (told !== undefined && told !== null && told.calibration_id !== currentCalibration?.calibration_id) {
    setCurrentCalibration(told);
  }
}

function onStopped(stopped: StoppedTrial): void {
  if (stopped.kind === "lever_arm") {
    if (lever.state.phase !== "fitting") return; // cancelled
    if (stopped.calibration?.lever_arm) {
      lever.fitted(stopped.calibration);
      setCurrentCalibration(stopped.calibration);
    } else {
      lever.failed(stopped.calibrationError ?? "The server sent no fit back (it may be older than this page).");
    }
    return;
  }
  if (stopped.kind !== "calibration") return;
  if (calibrationCancelled || wizard.state.phase === "idle") return;
  if (stopped.calibration) {
    wizard.fitted(stopped.calibration);
    setCurrentCalibration(stopped.calibration);
  } else {
    wizard.failed(
      stopped.calibrationError ??
        "The server stored the poses but sent no calibration back (it may be older than this page).",
    );
  }
}

function setCurrentCalibration(summary: CalibrationSummary | null): void {
  currentCalibration = summary;
  storeCurrent(summary);
}

// ---------------------------------------------------------------------------- calibrations list

async function showChoices(): Promise<void> {
  ui.choices.hidden = false;
  ui.choices.replaceChildren(listItem("Loading…"));
  let found: CalibrationSummary[];
  try {
    found = await fetchCalibrations(session.deviceId, session.deviceToken);
  } catch (error) {
    ui.choices.replaceChildren(listItem(`Could not load the list: ${String(error)}`));
    return;
  }
  const items = found.map((summary) => {
    const button = document.createElement("button");
    button.type = "button";
    button.className = "wide-button";
    button.dataset["testid"] = "calibration-choice";
    button.dataset["calibrationId"] = summary.calibration_id;
    button.textContent =
      (summary.calibration_id === currentCalibration?.calibration_id ? "✓ " : "") +
      describeCalibration(summary);
    button.addEventListener("click", () => void choose(summary));
    const item = document.createElement("li");
    item.append(button);
    return item;
  });
  ui.choices.replaceChildren(...(items.length > 0 ? items : [listItem("No calibrations on the server yet.")]));
}

async function choose(summary: CalibrationSummary): Promise<void> {
  try {
    await chooseCalibration(session.deviceId, summary.calibration_id, session.deviceToken);
  } catch (error) {
    notice = `Could not choose that calibration: ${String(error)}`;
    render();
    return;
  }
  setCurrentCalibration(summary);
  useCalibration = true;
  storeUseCalibration(true);
  ui.choices.hidden = true;
  render();
}

function listItem(text: string): HTMLLIElement {
  const item = document.createElement("li");
  item.textContent = text;
  return item;
}

ui.choose.addEventListener("click", () => void showChoices());

// ---------------------------------------------------------------------------- server reachability

async function probeServer(): Promise<void> {
  try {
    const response = await fetch("/api/health", { cache: "no-store" });
    state.serverReachable = response.ok;
  } catch {
    state.serverReachable = false;
  }
  render();
}

window.setInterval(() => {
  // While the socket reconnects, its attempts are the probe (each failed fetch is a console line).
  if (state.connection === "closed") void probeServer();
}, HEALTH_INTERVAL);

// ---------------------------------------------------------------------------- PWA

function registerServiceWorker(): void {
  if (!window.isSecureContext) {
    state.serviceWorker = "insecure";
    return;
  }
  if (!("serviceWorker" in navigator)) {
    state.serviceWorker = "unsupported";
    return;
  }
  state.offlineReady = navigator.serviceWorker.controller !== null;
  navigator.serviceWorker.addEventListener("controllerchange", () => {
    state.offlineReady = navigator.serviceWorker.controller !== null;
  });
  navigator.serviceWorker.register("/phone/sw.js", { scope: "/phone/" }).then(
    () => {
      state.serviceWorker = "registered";
    },
    (error: unknown) => {
      // A self-signed certificate refuses service workers (see the README); the page still works.
      state.serviceWorker = "failed";
      console.warn(`phonepose: no service worker: ${String(error)}`);
    },
  );
}

// ---------------------------------------------------------------------------- display

function clamp(value: number, low: number, high: number): number {
  return Math.min(high, Math.max(low, value));
}

function fixed(value: number, digits: number): string {
  return (value >= 0 ? "+" : "") + value.toFixed(digits);
}

function metres(value: number): string {
  return `${value.toFixed(3)} m`;
}

function syncState(): void {
  state.connection = session.connection;
  state.trialId = session.trialId;
  state.samplesSent = session.samplesSent;
  state.samplesAcked = session.samplesAcked;
  state.backlog = session.backlogSamples;
  const now = performance.now() / 1000; // s, the same clock as event.timeStamp
  const stale = now - lastEventTime > RATE_STALE;
  state.rateHz = stale ? 0 : rate.rateHz;
  state.jitterMs = stale ? 0 : rate.jitterMs;
  state.rateWarning = rateWarning(rate, now, state.recording && document.visibilityState === "visible");
  state.accelerationSign = pipeline.gravitySign.sign;
  const pose = session.lastPose;
  state.lastPose =
    pose === null
      ? null
      : { seq: pose.seq, t: pose.t, q: pose.q, p: pose.p, v: pose.v, rest: pose.rest, note: pose.note };
  // A note is of the trial being recorded: the last pose of a finished trial says nothing now.
  state.note = state.recording && pose !== null && pose.trial_id === session.trialId ? pose.note : null;
  const error = session.lastError;
  state.lastError = error === null ? null : { ...error };
  if (session.protocolRefused) state.problem = "protocol_version";
  state.calibration = {
    ...wizard.state,
    held: wizard.state.held.map((held) => ({ ...held })),
    current: currentCalibration,
    use: useCalibration,
  };
  state.lever = { ...lever.state, turnedDeg: [...lever.state.turnedDeg] };
  const stopped = session.stopped;
  state.lastStopped = stopped
    ? { trialId: stopped.trialId, kind: stopped.kind, samples: stopped.samples, duration_s: stopped.duration_s }
    : null;
  state.lastResult =
    stopped?.result != null ? { ...stopped.result, trialId: stopped.trialId, kind: stopped.kind } : null;
  state.measurements = session.measurements.map((item) => ({ ...item }));
  state.lastMeasurement = state.measurements[state.measurements.length - 1] ?? null;
  state.hiddenChanges = session.visibility.length;
  if (state.connection === "open") {
    connectingSince = null;
    state.serverReachable = true;
  } else if (connectingSince === null) {
    connectingSince = Date.now();
  }
}

function connectionText(): string {
  switch (state.connection) {
    case "open":
      return "connected";
    case "connecting":
      return "connecting…";
    case "reconnecting":
      return "reconnecting…";
    case "closed":
      return state.serverReachable === false ? "no server" : "not connected";
  }
}

function noServerText(): string {
  const waiting = connectingSince !== null && Date.now() - connectingSince > NO_SERVER_AFTER;
  const unreachable = state.serverReachable === false;
  if (state.connection === "open" || !(unreachable || waiting)) return "";
  const backlogText =
    state.backlog > 0
      ? ` ${state.backlog} samples wait on this phone and go as soon as it is back.`
      : " What you record is kept on this phone and sent when it is back.";
  return (
    `No server: the phonepose server at ${location.host} does not answer` +
    `${navigator.onLine ? "" : " (this phone is offline)"}.` +
    backlogText
  );
}

function renderTabs(): void {
  for (const tab of tabs) {
    const selected = tab.dataset["tab"] === state.mode;
    tab.setAttribute("aria-selected", String(selected));
  }
  for (const panel of panels) panel.hidden = panel.dataset["panel"] !== state.mode;
}

function renderTrial(): void {
  const recordingTrial = state.recording && state.recordingKind === "trial";
  ui.trialStart.disabled = state.recording || state.problem === "protocol_version";
  ui.trialStop.disabled = !recordingTrial;
  const kind = ui.truthKind.value;
  ui.truthValueField.hidden = kind === "";
  ui.truthValueLabel.textContent = kind === "semicircle" ? "radius (m)" : "distance (m)";
  ui.trialName.disabled = state.recording;
  ui.truthKind.disabled = state.recording;
  ui.truthValue.disabled = state.recording;
  showNote(ui.trialNote, recordingTrial ? state.note : null);
  const stopped = session.stopped;
  const showResult = stopped !== null && stopped.kind === "trial" && !state.recording;
  ui.trialResult.hidden = !showResult && !recordingTrial;
  if (recordingTrial) {
    delete ui.trialResult.dataset["trialId"];
    const still = state.lastPose?.rest;
    ui.trialResult.dataset["state"] = "recording";
    ui.trialResult.textContent = `Recording${still === undefined ? "" : still ? " · still" : " · moving"}… ${state.samplesSent} samples.`;
    return;
  }
  if (!showResult) return;
  if (ui.trialResult.dataset["trialId"] !== stopped.trialId) {
    ui.trialResult.dataset["trialId"] = stopped.trialId;
    ui.trialResult.replaceChildren(...resultRows(stopped));
    ui.trialResult.dataset["state"] = "result";
    ui.trialResult.scrollIntoView({ block: "nearest" }); // below the form on a small phone
  }
}

function resultRows(stopped: StoppedTrial): HTMLElement[] {
  const rows: [string, string][] = [];
  const result = stopped.result;
  if (result === null) {
    rows.push(["Stored", `${stopped.samples} samples, ${stopped.duration_s.toFixed(1)} s`]);
    rows.push(["Result", "the server sent none"]);
  } else {
    const d = result.displacement_m;
    rows.push(["Distance", metres(Math.hypot(d[0], d[1], d[2]))]);
    rows.push(["Path length", metres(result.distance_m)]);
    rows.push(["Displacement", `x ${fixed(d[0], 3)}  y ${fixed(d[1], 3)}  z ${fixed(d[2], 3)} m`]);
    rows.push(["Duration", `${result.duration_s.toFixed(1)} s`]);
    rows.push(["Tracker", result.tracker]);
    if (result.truth) {
      const truth =
        result.truth.kind === "distance"
          ? `moved ${result.truth.distance_m.toFixed(2)} m`
          : `semicircle r = ${result.truth.radius_m.toFixed(2)} m`;
      rows.push(["Ground truth", truth]);
    }
    if (result.error_m !== null) rows.push(["Error", metres(result.error_m)]);
    rows.push(["Samples", String(stopped.samples)]);
    if (result.heading) rows.push(["Heading", result.heading.replace(/^heading: /, "")]);
  }
  result?.measurements.forEach((move, index) => {
    rows.push([`Move ${index + 1}`, readingLine(move)]);
  });
  rows.push(["Trial", stopped.trialId]);
  const heading = document.createElement("h3");
  heading.textContent = "Result";
  const list = document.createElement("dl");
  list.className = "rows";
  for (const [name, value] of rows) {
    const term = document.createElement("dt");
    term.textContent = name;
    const detail = document.createElement("dd");
    detail.textContent = value;
    detail.dataset["field"] = name.toLowerCase().replace(/ /g, "-");
    list.append(term, detail);
  }
  const notes = result?.notes ?? [];
  return notes.length === 0 ? [heading, list] : [heading, list, notesList(notes, "result-notes")];
}

/** Where the tracker held or doubted the position in a finished trial: its numbers are worth that much. */
function notesList(notes: readonly string[], testId: string): HTMLUListElement {
  const noted = document.createElement("ul");
  noted.className = "notes";
  noted.dataset["testid"] = testId;
  for (const note of notes) {
    const item = document.createElement("li");
    item.dataset["testid"] = "result-note";
    item.textContent = sentence(note);
    noted.append(item);
  }
  return noted;
}

/** The tracker's word on the live position, or nothing while it is trusted. */
function showNote(line: HTMLElement, note: string | null): void {
  const text = note === null ? "" : sentence(note);
  line.hidden = text === "";
  if (line.textContent !== text) line.textContent = text;
}

function renderMeasure(): void {
  const measuring = state.recording && state.recordingKind === "measure";
  ui.measureStart.disabled = state.recording || state.problem === "protocol_version";
  ui.measureStop.disabled = !measuring;
  const last = session.measurements[session.measurements.length - 1];
  const own = state.recordingKind === "measure" || session.stopped?.kind === "measure";
  const reading = last && own ? readingText(last) : null;
  if (last && own && reading !== null && reading.unresolved !== null) {
    // No number, no ±: the sentence says why the move has none.
    ui.measurementValue.textContent = "No reading";
    ui.measurementSigma.textContent = "";
    ui.measurementUnresolved.textContent = reading.unresolved;
    ui.measurement.dataset["distance"] = "";
  } else if (last && own && reading !== null) {
    ui.measurementValue.textContent = reading.value;
    ui.measurementSigma.textContent = reading.sigma === "" ? "" : `${reading.sigma} (1σ)`;
    ui.measurementUnresolved.textContent = "";
    ui.measurement.dataset["distance"] = String(last.distance_m);
  } else {
    ui.measurementValue.textContent = "–";
    ui.measurementSigma.textContent = "";
    ui.measurementUnresolved.textContent = "";
    ui.measurement.dataset["distance"] = "";
  }
  ui.measurementUnresolved.hidden = ui.measurementUnresolved.textContent === "";
  ui.measurement.dataset["unresolved"] = String(reading?.unresolved != null);
  showNote(ui.measureNote, measuring ? state.note : null);
  if (measuring) {
    const rest = state.lastPose?.rest;
    ui.measureState.textContent =
      rest === undefined
        ? "Hold still…"
        : rest
          ? "Still. Move the phone to the other end, then hold it still."
          : "Moving… hold still at the end to get the reading.";
  } else if (own && session.stopped) {
    ui.measureState.textContent = `${session.measurements.length} reading(s) in this session.`;
  }
  const items = own
    ? [...session.measurements].reverse().map((item) => {
        const li = document.createElement("li");
        li.dataset["testid"] = "measurement-item";
        li.dataset["index"] = String(item.index);
        if (item.unresolved !== undefined) {
          li.className = "unresolved";
          li.dataset["unresolved"] = "true";
        }
        const seconds = `${(item.t_end - item.t_start).toFixed(1)} s`;
        // A sentence reads to its end: the move's duration goes first then.
        li.textContent =
          item.unresolved === undefined ? `${readingLine(item)} · ${seconds}` : `${seconds} · ${readingLine(item)}`;
        return li;
      })
    : [];
  if (ui.history.childElementCount !== items.length || items.length > 0) ui.history.replaceChildren(...items);
  // A finished session's notes, once, under its readings.
  const stopped = own && !measuring ? session.stopped : null;
  const notes = stopped?.kind === "measure" ? (stopped.result?.notes ?? []) : [];
  const shownFor = notes.length > 0 && stopped !== null ? stopped.trialId : "";
  if (ui.measureNotes.dataset["trialId"] !== shownFor) {
    ui.measureNotes.dataset["trialId"] = shownFor;
    ui.measureNotes.replaceChildren(...(notes.length > 0 ? [notesList(notes, "measure-notes-list")] : []));
  }
  ui.measureNotes.hidden = notes.length === 0;
}

function renderCalibration(): void {
  const w = wizard.state;
  ui.calibrate.disabled = state.recording || state.problem === "protocol_version";
  ui.calibrate.textContent = currentCalibration ? "Calibrate again" : "Calibrate";
  ui.useCalibration.checked = useCalibration;
  ui.calibrationCurrent.replaceChildren(...currentCalibrationRows());
  ui.calibrationBadge.textContent = !useCalibration
    ? "calibration off"
    : currentCalibration
      ? `calibrated: ${currentCalibration.verdict}`
      : "no calibration";
  const active = w.phase === "pose" || w.phase === "offer_six" || w.phase === "fitting";
  ui.wizard.hidden = !active;
  // While the wizard runs it has the screen: the rest of the panel would push it off a phone.
  ui.calibrationCurrent.hidden = active;
  ui.useCalibration.parentElement?.toggleAttribute("hidden", active);
  ui.calibrate.parentElement?.toggleAttribute("hidden", active);
  ui.wizard.dataset["phase"] = w.phase;
  ui.choose.hidden = active;
  if (active) ui.choices.hidden = true;
  if (w.phase === "pose" && w.pose !== null) {
    const pose = POSES[w.pose];
    ui.wizardStep.textContent = `Pose ${w.step + 1} of ${w.poses.length}`;
    ui.wizardTitle.textContent = pose.title;
    if (ui.picture.dataset["pose"] !== pose.name) {
      ui.picture.innerHTML = posePicture(pose.name, pose.title); // static markup of ours
      ui.picture.dataset["pose"] = pose.name;
    }
    ui.instruction.textContent = `${pose.instruction} Hold it still for ${w.holdSeconds} s.`;
    ui.feedback.textContent = w.hint;
    ui.feedback.dataset["state"] = w.feedback ?? "";
  } else if (w.phase === "offer_six") {
    ui.wizardStep.textContent = "Four poses done";
    ui.wizardTitle.textContent = "Six-face extension?";
    ui.picture.replaceChildren();
    ui.picture.dataset["pose"] = "";
    ui.instruction.textContent = "";
    ui.feedback.textContent = "";
    ui.feedback.dataset["state"] = "";
  } else if (w.phase === "fitting") {
    ui.wizardStep.textContent = "";
    ui.wizardTitle.textContent = "Fitting…";
    ui.instruction.textContent = state.connection === "open" ? "The server fits the calibration." : "Waiting for the server…";
    ui.feedback.textContent = "";
  }
  ui.progress.style.width = `${Math.round(w.progress * 100)}%`;
  ui.progress.dataset["value"] = w.progress.toFixed(2);
  ui.offer.hidden = w.phase !== "offer_six";
  ui.calibrationResult.hidden = w.phase !== "done" && w.phase !== "failed";
  ui.calibrationResult.dataset["state"] = w.phase;
  if (w.phase === "done" && w.result) ui.calibrationResult.replaceChildren(...calibrationResultRows(w.result));
  if (w.phase === "failed") {
    const text = document.createElement("p");
    text.textContent = `Calibration failed: ${w.error ?? "unknown reason"}. Press Calibrate to try again.`;
    ui.calibrationResult.replaceChildren(text);
  }
}

function currentCalibrationRows(): HTMLElement[] {
  const line = document.createElement("p");
  if (!currentCalibration) {
    line.textContent = "No calibration yet. Trials use the raw readings.";
    return [line];
  }
  line.textContent = `Current: ${describeCalibration(currentCalibration)}`;
  line.dataset["calibrationId"] = currentCalibration.calibration_id;
  const arm = currentCalibration.lever_arm;
  const sensor = document.createElement("p");
  sensor.dataset["testid"] = "sensor-position";
  sensor.textContent = arm
    ? `Sensor: ${arm.text}.`
    : "Sensor position not found: positions are of the accelerometer.";
  return [line, sensor];
}

/** What point of the phone the positions are of, said on the trial and tape-measure tabs. */
function trackedPointText(): string {
  const fitted = useCalibration && currentCalibration?.lever_arm;
  return fitted
    ? "Positions are of the middle of the phone's bottom edge (the edge below the screen)."
    : "Positions are of the accelerometer inside the phone (its position is not known: " +
        "Calibrate → Find the sensor makes them the middle of the bottom edge).";
}

function renderLever(): void {
  const s = lever.state;
  const running = lever.active;
  ui.leverWizard.hidden = !running;
  ui.leverWizard.dataset["phase"] = s.phase;
  ui.leverOffer.hidden = running || wizard.state.phase === "pose" || wizard.state.phase === "offer_six";
  ui.findSensor.disabled = state.recording || state.problem === "protocol_version";
  const texts = leverTexts(s.phase);
  ui.leverStep.textContent = texts.step;
  ui.leverTitle.textContent = texts.title;
  ui.leverInstruction.textContent = texts.instruction;
  ui.leverFeedback.textContent = s.hint;
  ui.leverProgress.style.width = `${Math.round(s.progress * 100)}%`;
  ui.leverProgress.dataset["value"] = s.progress.toFixed(2);
  ui.leverResult.hidden = s.phase !== "done" && s.phase !== "failed";
  ui.leverResult.dataset["state"] = s.phase;
  const line = document.createElement("p");
  if (s.phase === "done" && s.result?.lever_arm) {
    const arm = s.result.lever_arm;
    line.textContent = `${arm.verdict.toUpperCase()}: ${arm.text}.`;
    ui.leverResult.replaceChildren(line);
  } else if (s.phase === "failed") {
    line.textContent = `The sensor was not found: ${s.error ?? "unknown reason"}. Press Find the sensor to try again.`;
    ui.leverResult.replaceChildren(line);
  }
  ui.trackedPoint.textContent = trackedPointText();
  ui.measurePoint.textContent = trackedPointText();
}

function calibrationResultRows(summary: CalibrationSummary): HTMLElement[] {
  const verdict = document.createElement("p");
  verdict.className = `verdict ${summary.verdict}`;
  verdict.dataset["testid"] = "calibration-verdict";
  const text = summary.verdict_text.replace(new RegExp(`^${summary.verdict}:\\s*`, "i"), "");
  verdict.textContent = `${summary.verdict.toUpperCase()}: ${text}`;
  const table = document.createElement("table");
  table.className = "numbers";
  const header = table.insertRow();
  for (const text of ["axis", "bias (mg)", "gain"]) {
    const cell = document.createElement("th");
    cell.textContent = text;
    header.append(cell);
  }
  (["x", "y", "z"] as const).forEach((axis, index) => {
    const row = table.insertRow();
    row.insertCell().textContent = axis;
    row.insertCell().textContent = (((summary.bias[index] ?? 0) / 9.80665) * 1000).toFixed(1);
    row.insertCell().textContent = (summary.gain[index]?.[index] ?? 1).toFixed(4);
  });
  const poses = document.createElement("table");
  poses.className = "numbers";
  const poseHeader = poses.insertRow();
  for (const text of ["pose", "|g| residual (mg)", "held (s)"]) {
    const cell = document.createElement("th");
    cell.textContent = text;
    poseHeader.append(cell);
  }
  for (const pose of summary.poses) {
    const row = poses.insertRow();
    row.insertCell().textContent = pose.label.replace(/_/g, " ");
    row.insertCell().textContent = pose.residual_mg.toFixed(1);
    row.insertCell().textContent =
      pose.start_s !== null && pose.end_s !== null ? (pose.end_s - pose.start_s).toFixed(1) : "–";
  }
  const method = document.createElement("p");
  const methodName = summary.method.startsWith("six") ? "Six-face" : "Four-pose";
  method.textContent = `${methodName} calibration, stored on the server and on this phone; later trials use it.`;
  return [verdict, table, poses, method];
}

function render(): void {
  syncState();
  renderTabs();
  renderLever();
  ui.connection.textContent = connectionText();
  ui.connection.dataset["state"] = state.connection;
  ui.rate.textContent = `${state.rateHz.toFixed(1)} Hz`;
  ui.jitter.textContent = state.rateHz > 0 ? `jitter ${state.jitterMs.toFixed(1)} ms` : "jitter –";
  ui.backlog.textContent = `backlog ${state.backlog}`;
  ui.backlog.dataset["count"] = String(state.backlog);
  ui.backlog.classList.toggle("waiting", state.backlog > 0 && state.connection !== "open");
  const noServer = noServerText();
  ui.noServer.hidden = noServer === "";
  ui.noServer.textContent = noServer;
  ui.rateWarning.hidden = state.rateWarning === null;
  ui.rateWarning.dataset["warning"] = state.rateWarning ?? "";
  ui.rateWarning.textContent =
    state.rateWarning === "stopped"
      ? "Motion events stopped. Keep this page in front and the screen on."
      : state.rateWarning === "low"
        ? `Only ${state.rateHz.toFixed(0)} Hz of motion events (under 30 Hz): close other apps and tabs; fast moves will be less accurate.`
        : "";
  const hidden = state.recording && state.hiddenChanges > 0;
  const noticeText =
    notice ||
    (hidden
      ? "This page was hidden during the trial: motion stopped then, and the trial marks that stretch."
      : "");
  ui.notice.hidden = noticeText === "";
  ui.notice.textContent = noticeText;
  renderTrial();
  renderMeasure();
  renderCalibration();
  ui.samplesSent.textContent = String(state.samplesSent);
  ui.samplesAcked.textContent = String(state.samplesAcked);
  ui.trialId.textContent = state.trialId ?? "–";
  ui.trialKind.textContent = state.recordingKind ?? "–";
  const p = state.lastPose?.p;
  ui.pose.textContent = p
    ? `x ${fixed(p[0], 2)}  y ${fixed(p[1], 2)}  z ${fixed(p[2], 2)} m${state.lastPose?.rest ? "  (still)" : ""}`
    : "–";
  ui.deviceId.textContent = state.deviceId;
  ui.error.textContent = state.lastError ? `${state.lastError.code}: ${state.lastError.message}` : "";
  ui.error.hidden = state.lastError === null;
  ui.problem.hidden = state.problem === null;
  ui.problem.dataset["problem"] = state.problem ?? "";
  ui.problem.textContent = state.problem === null ? "" : describeProblem(state.problem);
}

// ---------------------------------------------------------------------------- start-up

/** Opens the IndexedDB backlog and takes back a trial the last page left open. */
async function restoreBacklog(): Promise<void> {
  let opened: BacklogStore;
  try {
    opened = new BacklogStore(await IndexedDbBacklogBackend.open());
    state.backlogStorage = "indexeddb";
  } catch (error) {
    state.backlogStorage = "memory";
    console.warn(`phonepose: no IndexedDB, the backlog is kept in memory only: ${String(error)}`);
    return;
  }
  if (state.recording) {
    // A trial began before the database opened: keep this session, persist from now on.
    return;
  }
  backlog = opened;
  session.dispose();
  session = makeSession(backlog);
  const found = await backlog.load();
  const snapshot = found.snapshot;
  if (snapshot === null || snapshot.phase === "none") return;
  const kind = snapshot.options.kind ?? "trial";
  const samples = found.batches.reduce((sum, batch) => sum + batch.samples.length, 0);
  state.restored = { trialId: snapshot.trialId, kind, batches: found.batches.length, samples };
  // This page's clock starts at its own origin; the trial's times go on from the first page's.
  timeOffset =
    snapshot.timeOriginMs === null ? 0 : (performance.timeOrigin - snapshot.timeOriginMs) / 1000;
  session.restore(snapshot, found.batches);
  // The restored trial said what its q is: only orientations of that reference go on.
  pipeline.lockReference(snapshot.options.qReference ?? null);
  if (session.lastT !== null) pipeline.continueAfter(session.lastT);
  handledStop = null;
  if (kind === "calibration" || snapshot.phase === "stopping") {
    // The wizard's place is not kept; what was recorded is sent and the trial closed.
    session.stop();
    notice =
      kind === "calibration"
        ? "The calibration was interrupted by a reload; its data is sent. Press Calibrate to do it again."
        : `A stopped trial's last ${samples} samples are being sent.`;
    state.mode = kind === "calibration" ? "calibrate" : state.mode;
  } else {
    // Keep recording the trial the page was recording (motion access is per page; iOS may need
    // a tap, and then the page says that events are missing).
    listen();
    state.recording = true;
    state.recordingKind = kind;
    state.mode = kind === "measure" ? "measure" : "trial";
    notice = `Trial resumed after a reload; ${samples} samples from before are being sent.`;
    void keepScreenOn();
  }
  render();
}

registerServiceWorker();
listenOrientation();
void probeServer();
// Connect at once (the server says which calibration is current); a trial left open by the last
// page is taken back first, so its hello names it.
void restoreBacklog().finally(() => session.open());
window.setInterval(render, DISPLAY_INTERVAL);
render();
