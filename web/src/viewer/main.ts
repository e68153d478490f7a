/**
 * The live viewer (laptop): pairs with phones, draws every phone it may see in its own colour
 * (pose interpolated between updates, provisional and corrected path, rest markers), and plots
 * the chosen phone's sensor series over the last seconds.
 *
 * Frames: the scene is the tracker's start frame, z up, metres (see scene-frame.ts, the only
 * place that maps phonepose frames onto three.js). The network handler (connection.ts) stores
 * the latest state; the requestAnimationFrame loop below reads it.
 */

import "./viewer.css";
import { Vector3 as ThreeVector3 } from "three";
import type { PhoneInfo, Quaternion, TrackedPoint, Vector3 } from "../protocol";
import { ViewerConnection, ViewerStore, type ViewerConnectionState } from "./connection";
import { TimePlots } from "./plots";
import { drawnBody } from "./phone-model";
import { paletteColour, SceneView, type CameraMode, type PhoneBody } from "./scene-view";
import { wireQuaternion, yawPitchRoll } from "./scene-frame";
import { readingLine, sentence } from "../readings";

const PANEL_INTERVAL = 100; // ms between panel updates
const PLOT_INTERVAL = 100; // ms between plot updates
const DEFAULT_PLOT_SECONDS = 10;

/** What tests read with page.evaluate (read-only: getters over the viewer's state). */
export interface ViewerPageState {
  readonly connection: ViewerConnectionState;
  readonly phones: PhoneInfo[];
  /** phone_ids the viewer has drawn a pose of, in colour order. */
  readonly phonesSeen: string[];
  readonly selected: string | null;
  /** The chosen phone's latest pose: q [w, x, y, z] device → start frame, p m, t s. */
  readonly pose: { q: Quaternion; p: Vector3; t: number; rest: boolean; note: string | null } | null;
  /** What the tracker says of the chosen phone's position ("position held: …"), or null. */
  readonly note: string | null;
  /** Points of the chosen phone's path drawn as uncertain (held or doubted). */
  readonly uncertainPoints: number;
  /** The chosen phone's tape-measure readings as listed (unresolved ones keep their sentence). */
  readonly measurements: { index: number; distance_m: number; unresolved: string | null }[];
  /** Read back from the drawn mesh of the chosen phone: mesh.quaternion as [w, x, y, z]. */
  readonly modelQuaternion: Quaternion;
  /** Read back from the drawn mesh, m: the pose's p, the point the model turns about. */
  readonly modelPosition: Vector3;
  /** What the chosen phone's p is of (pose.point); null when its poses do not say. */
  readonly trackedPoint: TrackedPoint | null;
  /** Read back from the drawn mesh, scene units: the centre of the phone's body. */
  readonly modelBodyCentre: Vector3;
  /** Read back from the drawn mesh, scene units: the body's width, height, thickness (device x, y, z). */
  readonly modelSize: Vector3;
  /** s, phone time the chosen phone's model is drawn at (interpolated). */
  readonly displayTime: number | null;
  /** m, path length of the chosen phone's drawn path. */
  readonly pathLength: number;
  readonly pathPoints: number;
  readonly corrections: number;
  readonly restMarkers: number;
  readonly plotPoints: number;
  readonly cameraMode: CameraMode;
  readonly pairCode: string | null;
  readonly phoneUrl: string | null;
  readonly access: string | null;
  readonly framesRendered: number;
}

// ---------------------------------------------------------------------------- DOM

function element<T extends HTMLElement>(testId: string): T {
  const found = document.querySelector<T>(`[data-testid="${testId}"]`);
  if (!found) throw new Error(`viewer: missing [data-testid="${testId}"]`);
  return found;
}

const canvasHost = element<HTMLDivElement>("scene");
const connectionText = element("viewer-connection");
const phoneList = element<HTMLUListElement>("phone-list");
const emptyNote = element("no-phones");
const plotHost = element<HTMLDivElement>("plots");
const plotWindow = element<HTMLSelectElement>("plot-window");
const pairCode = element("pair-code");
const pairQr = element<HTMLImageElement>("pair-qr");
const pairLink = element<HTMLAnchorElement>("pair-url");
const accessNote = element("pair-access");
const measurementList = element<HTMLOListElement>("measurements");
const sceneNote = element("scene-note");
const cameraButtons = [...document.querySelectorAll<HTMLButtonElement>("button[data-camera]")];
const fields = {
  phone: element("phone"),
  tracker: element("tracker"),
  heading: element("heading"),
  trial: element("trial"),
  quaternion: element("quaternion"),
  angles: element("angles"),
  position: element("position"),
  velocity: element("velocity"),
  rest: element("rest"),
  note: element("pose-note"),
  rate: element("rate"),
  latency: element("latency"),
  samples: element("samples"),
  path: element("path-length"),
};

element("phone-url").textContent = `${location.origin}/phone/`;

// ---------------------------------------------------------------------------- state

const store = new ViewerStore();
const connection = new ViewerConnection(store);
const view = new SceneView(canvasHost);
const bodies = new Map<string, PhoneBody>();
const plots = new TimePlots(plotHost, "s", Math.max(200, plotHost.clientWidth));
new ResizeObserver(() => plots.resize(Math.max(200, plotHost.clientWidth))).observe(plotHost);

let framesRendered = 0;
let displayTime: number | null = null;
const modelQuaternion: Quaternion = [1, 0, 0, 0];
const modelPosition: Vector3 = [0, 0, 0];
const modelBodyCentre: Vector3 = [0, 0, 0];
const modelSize: Vector3 = [0, 0, 0];
const focus = new ThreeVector3();

const state: ViewerPageState = Object.freeze({
  get connection() {
    return store.connection;
  },
  get phones() {
    return store.phones;
  },
  get phonesSeen() {
    return [...store.live.keys()];
  },
  get selected() {
    return store.selected;
  },
  get pose() {
    const pose = store.selected === null ? undefined : store.poses.get(store.selected);
    return pose === undefined ? null : { q: pose.q, p: pose.p, t: pose.t, rest: pose.rest, note: pose.note };
  },
  get note() {
    return selectedLive()?.pose?.note ?? null;
  },
  get uncertainPoints() {
    return selectedLive()?.track.uncertainCount ?? 0;
  },
  get measurements() {
    return (selectedLive()?.measurements ?? []).map((m) => ({
      index: m.index,
      distance_m: m.distance_m,
      unresolved: m.unresolved ?? null,
    }));
  },
  get modelQuaternion(): Quaternion {
    return [...modelQuaternion];
  },
  get modelPosition(): Vector3 {
    return [...modelPosition];
  },
  get trackedPoint() {
    return (store.selected === null ? undefined : bodies.get(store.selected)?.trackedPoint) ?? null;
  },
  get modelBodyCentre(): Vector3 {
    return [...modelBodyCentre];
  },
  get modelSize(): Vector3 {
    return [...modelSize];
  },
  get displayTime() {
    return displayTime;
  },
  get pathLength() {
    return selectedLive()?.track.length ?? 0;
  },
  get pathPoints() {
    return selectedLive()?.track.count ?? 0;
  },
  get corrections() {
    return selectedLive()?.track.corrections ?? 0;
  },
  get restMarkers() {
    return store.selected === null ? 0 : (bodies.get(store.selected)?.restMarkers ?? 0);
  },
  get plotPoints() {
    return plots.points;
  },
  get cameraMode() {
    return view.mode;
  },
  get pairCode() {
    return store.welcome?.pair_code ?? null;
  },
  get phoneUrl() {
    return store.welcome?.phone_url ?? null;
  },
  get access() {
    return store.welcome?.access ?? null;
  },
  get framesRendered() {
    return framesRendered;
  },
});
Object.defineProperty(window, "__phonepose", { value: state, writable: false });

function selectedLive() {
  return store.selected === null ? undefined : store.live.get(store.selected);
}

// ---------------------------------------------------------------------------- render loop

let lastPanelUpdate = 0; // ms, performance.now()
let lastPlotUpdate = 0;
let panelVersion = -1;
let welcomeVersion = -1;

function frame(now: number): void {
  requestAnimationFrame(frame);
  let chosen: PhoneBody | null = null;
  displayTime = null;
  for (const [phoneId, live] of store.live) {
    let body = bodies.get(phoneId);
    if (body === undefined) {
      body = view.addPhone(paletteColour(live.colour));
      bodies.set(phoneId, body);
    }
    // A phone the server no longer lists for this viewer (gone, or no longer paired): hidden.
    const listed = store.phones.length === 0 || store.phones.some((phone) => phone.phone_id === phoneId);
    const t = live.clock.advance(now / 1000);
    const pose = listed ? live.interpolator.at(t) : null;
    body.visible = pose !== null;
    if (pose !== null) body.setPose(pose.q, pose.p, live.pose?.point);
    body.updatePath(listed ? live.track : null);
    if (phoneId === store.selected && pose !== null) {
      chosen = body;
      displayTime = t;
    }
  }
  if (chosen !== null) {
    const root = chosen.model.root;
    focus.copy(root.position);
    const q = wireQuaternion(root.quaternion);
    for (let index = 0; index < 4; index += 1) modelQuaternion[index] = q[index] ?? 0;
    modelPosition[0] = root.position.x;
    modelPosition[1] = root.position.y;
    modelPosition[2] = root.position.z;
    drawnBody(chosen.model, modelBodyCentre, modelSize);
  }
  view.render(chosen === null ? null : focus);
  framesRendered += 1;

  if (now - lastPanelUpdate >= PANEL_INTERVAL) {
    lastPanelUpdate = now;
    updatePanel();
  }
  if (now - lastPlotUpdate >= PLOT_INTERVAL) {
    lastPlotUpdate = now;
    const live = selectedLive();
    plots.setData(live === undefined ? [[]] : live.series.window(Number(plotWindow.value) || DEFAULT_PLOT_SECONDS));
  }
}

// ---------------------------------------------------------------------------- panel

function signed(value: number, digits: number): string {
  return (value >= 0 ? "+" : "−") + Math.abs(value).toFixed(digits);
}

function phoneName(phone: PhoneInfo): string {
  if (phone.label) return phone.label;
  const agent = phone.user_agent;
  const model = /\(([^;)]+);([^;)]*)/.exec(agent);
  const platform = model ? `${model[1] ?? ""}${model[2] ?? ""}`.trim() : "";
  return platform ? `${platform} · ${phone.phone_id.slice(0, 8)}` : phone.phone_id;
}

function hex(colour: number): string {
  return `#${colour.toString(16).padStart(6, "0")}`;
}

function updatePhoneList(): void {
  phoneList.replaceChildren(
    ...store.phones.map((phone) => {
      const item = document.createElement("li");
      const button = document.createElement("button");
      button.type = "button";
      button.dataset["phoneId"] = phone.phone_id;
      button.dataset["testid"] = "phone-item";
      button.className = phone.phone_id === store.selected ? "chosen" : "";
      button.classList.toggle("offline", !phone.connected);
      const swatch = document.createElement("span");
      swatch.className = "swatch";
      const live = store.live.get(phone.phone_id);
      swatch.style.background = live === undefined ? "transparent" : hex(paletteColour(live.colour));
      button.append(swatch, `${phone.connected ? "●" : "○"} ${phoneName(phone)}`);
      item.append(button);
      return item;
    }),
  );
  emptyNote.hidden = store.phones.some((phone) => phone.connected);
}

phoneList.addEventListener("click", (event) => {
  const button = (event.target as HTMLElement).closest<HTMLButtonElement>("button[data-phone-id]");
  const phoneId = button?.dataset["phoneId"];
  if (phoneId) store.choose(phoneId);
});

for (const button of cameraButtons) {
  button.addEventListener("click", () => {
    const mode = button.dataset["camera"] as CameraMode;
    view.setMode(mode, store.selected === null ? null : focus);
    for (const other of cameraButtons) other.classList.toggle("chosen", other === button);
  });
}

function updatePairing(): void {
  const welcome = store.welcome;
  if (welcome === null) return;
  pairCode.textContent = welcome.pair_code;
  const url = welcome.phone_url || `${location.origin}/phone/?pair=${welcome.pair_code}`;
  pairLink.href = url;
  pairLink.textContent = url;
  pairQr.src = `/api/pair/qr.svg?data=${encodeURIComponent(url)}`;
  pairQr.hidden = false;
  element("phone-url").textContent = url;
  accessNote.textContent =
    welcome.access === "all"
      ? "This viewer sees every phone (open server or access key)."
      : "This viewer sees only the phones paired with its code.";
}

function updateMeasurements(): void {
  const live = selectedLive();
  const list = live?.measurements ?? [];
  if (measurementList.childElementCount === list.length) return;
  measurementList.replaceChildren(
    ...list.slice(-8).map((m) => {
      const item = document.createElement("li");
      item.dataset["testid"] = "viewer-measurement";
      if (m.unresolved !== undefined) {
        item.className = "unresolved";
        item.dataset["unresolved"] = "true";
      }
      item.textContent = readingLine(m, "cm");
      return item;
    }),
  );
}

function updatePanel(): void {
  connectionText.textContent = store.connection;
  connectionText.dataset["state"] = store.connection;
  if (store.phonesVersion !== panelVersion) {
    panelVersion = store.phonesVersion;
    updatePhoneList();
  }
  if (store.welcomeVersion !== welcomeVersion) {
    welcomeVersion = store.welcomeVersion;
    updatePairing();
  }
  updateMeasurements();
  const selected = store.selected;
  const info = store.phones.find((phone) => phone.phone_id === selected);
  const live = selectedLive();
  const pose = live?.pose ?? undefined;
  fields.phone.textContent = info ? phoneName(info) : (selected ?? "–");
  fields.tracker.textContent = pose?.tracker ?? info?.tracker ?? "–";
  fields.trial.textContent = pose?.trial_id ?? info?.trial_id ?? "–";
  fields.heading.textContent = headingSource(info);
  fields.rate.textContent = info?.rate_hz ? `${info.rate_hz.toFixed(1)} Hz` : "–";
  fields.samples.textContent = info ? String(info.samples) : "–";
  showSceneNote(pose?.note ?? null);
  if (pose === undefined || pose === null) {
    for (const key of ["quaternion", "angles", "position", "velocity", "rest", "note", "latency", "path"] as const) {
      fields[key].textContent = "–";
    }
    fields.note.dataset["note"] = "";
    return;
  }
  const [w, x, y, z] = pose.q;
  fields.quaternion.textContent = `w ${signed(w, 3)} x ${signed(x, 3)} y ${signed(y, 3)} z ${signed(z, 3)}`;
  const angles = yawPitchRoll(pose.q);
  fields.angles.textContent = `yaw ${signed(angles.yaw, 1)}° pitch ${signed(angles.pitch, 1)}° roll ${signed(angles.roll, 1)}°`;
  fields.position.textContent = `x ${signed(pose.p[0], 3)}  y ${signed(pose.p[1], 3)}  z ${signed(pose.p[2], 3)} m`;
  fields.velocity.textContent = `x ${signed(pose.v[0], 2)}  y ${signed(pose.v[1], 2)}  z ${signed(pose.v[2], 2)} m/s`;
  fields.rest.textContent = pose.rest ? "still (zero velocity)" : "moving";
  fields.rest.dataset["rest"] = String(pose.rest);
  // The tracker's word on the position; nothing to say while it is trusted.
  fields.note.textContent = pose.note === null ? "trusted" : sentence(pose.note);
  fields.note.dataset["note"] = pose.note ?? "";
  fields.note.classList.toggle("held", pose.note !== null);
  // Wall-clock latency from the server receiving the batch to now (same clock when both run here).
  fields.latency.textContent = `${Math.round(Date.now() - pose.server_ms)} ms`;
  const track = live?.track;
  fields.path.textContent = track
    ? `${track.length.toFixed(3)} m, ${track.count} points, ${track.corrections} corrections`
    : "–";
}

/** Where the chosen phone's heading comes from: the OS orientation its trial declared, or the gyro. */
function headingSource(info: PhoneInfo | undefined): string {
  if (!info?.trial_id) return "–";
  if (info.q_reference === "absolute") return "OS absolute (north)";
  if (info.q_reference === "relative") return "OS relative";
  return "gyroscope, or an OS orientation not said";
}

/** The chosen phone's note over the scene, where the eye is; hidden while the position is trusted. */
function showSceneNote(note: string | null): void {
  const text = note === null ? "" : `${sentence(note)} Its path is drawn faded.`;
  sceneNote.hidden = text === "";
  if (sceneNote.textContent !== text) sceneNote.textContent = text;
}

connection.connect();
window.addEventListener("pagehide", () => connection.dispose());
requestAnimationFrame(frame);
