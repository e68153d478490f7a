/**
 * The viewer (laptop): lists live phones and draws the chosen one's pose and path in three.js.
 *
 * Frames: the scene is the tracker's start frame, z up, metres (see scene-frame.ts, the only
 * place that maps phonepose frames onto three.js). The network handler (connection.ts) stores
 * the latest state; the requestAnimationFrame loop below reads it and allocates nothing.
 */

import "./viewer.css";
import {
  AxesHelper,
  BufferAttribute,
  BufferGeometry,
  Color,
  DirectionalLight,
  HemisphereLight,
  Line,
  LineBasicMaterial,
  PerspectiveCamera,
  Scene,
  Vector3 as ThreeVector3,
  WebGLRenderer,
} from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";
import type { PhoneInfo, Quaternion, Vector3 } from "../protocol";
import { ViewerConnection, ViewerStore, type ViewerConnectionState } from "./connection";
import type { PathTrack } from "./path-track";
import { createPhoneModel } from "./phone-model";
import {
  applyPoseToModel,
  makeGroundGrid,
  SCENE_UP,
  useSceneUp,
  wireQuaternion,
  yawPitchRoll,
} from "./scene-frame";

const PANEL_INTERVAL = 100; // ms between panel updates
const FOLLOW_RATE = 0.1; // fraction of the way the camera target moves toward the phone per frame
const GRID_SIZE = 4; // m
const GRID_DIVISIONS = 40; // 10 cm squares
const WORLD_AXES_LENGTH = 0.5; // m

/** What tests read with page.evaluate; updated in place, never replaced. */
export interface ViewerPageState {
  connection: ViewerConnectionState;
  phones: PhoneInfo[];
  selected: string | null;
  /** The chosen phone's latest pose: q [w, x, y, z] device → start frame, p m, t s. */
  pose: { q: Quaternion; p: Vector3; t: number } | null;
  /** Read back from the drawn mesh: mesh.quaternion as [w, x, y, z]. */
  modelQuaternion: Quaternion;
  /** Read back from the drawn mesh, m. */
  modelPosition: Vector3;
  /** m, sum of the segment lengths of the drawn path. */
  pathLength: number;
  /** Points in the drawn path. */
  pathPoints: number;
  framesRendered: number;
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
const followBox = element<HTMLInputElement>("follow");
const fields = {
  phone: element("phone"),
  tracker: element("tracker"),
  trial: element("trial"),
  quaternion: element("quaternion"),
  angles: element("angles"),
  position: element("position"),
  velocity: element("velocity"),
  rest: element("rest"),
  rate: element("rate"),
  latency: element("latency"),
  samples: element("samples"),
};

element("phone-url").textContent = `${location.origin}/phone/`;

// ---------------------------------------------------------------------------- state

const store = new ViewerStore();
const connection = new ViewerConnection(store);

const state: ViewerPageState = {
  connection: store.connection,
  phones: [],
  selected: null,
  pose: null,
  modelQuaternion: [1, 0, 0, 0],
  modelPosition: [0, 0, 0],
  pathLength: 0,
  pathPoints: 0,
  framesRendered: 0,
};
Object.defineProperty(window, "__phonepose", { value: state, writable: false });

// ---------------------------------------------------------------------------- scene (z up)

const renderer = new WebGLRenderer({ antialias: true });
renderer.setPixelRatio(Math.min(window.devicePixelRatio, 2));
canvasHost.append(renderer.domElement);

const scene = new Scene();
scene.background = new Color(0x0f1a20);

const camera = new PerspectiveCamera(45, 1, 0.01, 200);
useSceneUp(camera); // before lookAt and before OrbitControls reads camera.up
camera.position.set(0.45, -0.6, 0.5); // m: south-east of the origin and above it
camera.lookAt(0, 0, 0);

const controls = new OrbitControls(camera, renderer.domElement);
controls.enableDamping = true;
controls.target.set(0, 0, 0);

const sky = new HemisphereLight(0xdfefff, 0x303030, 2.0);
sky.position.copy(SCENE_UP); // the hemisphere's "sky" is along +z
scene.add(sky);
const sun = new DirectionalLight(0xffffff, 2.0);
sun.position.set(1, -1.5, 3);
scene.add(sun);

scene.add(makeGroundGrid(GRID_SIZE, GRID_DIVISIONS));
const worldAxes = new AxesHelper(WORLD_AXES_LENGTH); // start frame: x red, y green, z (up) blue
worldAxes.position.z = 0.001; // m: 1 mm above the grid lines it would otherwise fight with
scene.add(worldAxes);

const phoneModel = createPhoneModel();
scene.add(phoneModel.root);

const pathMaterial = new LineBasicMaterial({ color: 0xffca28 });
const pathLine = new Line(new BufferGeometry(), pathMaterial);
pathLine.frustumCulled = false; // the bounding sphere is not recomputed as the path grows
scene.add(pathLine);

// What the line currently draws.
let drawnTrack: PathTrack | null = null;
let drawnArray: Float32Array | null = null;
let drawnCount = 0;

// Scratch objects, reused every frame.
const followTarget = new ThreeVector3();
const followStep = new ThreeVector3();

function resize(): void {
  const width = Math.max(1, canvasHost.clientWidth);
  const height = Math.max(1, canvasHost.clientHeight);
  renderer.setSize(width, height, false);
  camera.aspect = width / height;
  camera.updateProjectionMatrix();
}
new ResizeObserver(resize).observe(canvasHost);
resize();

/** Point the line at the selected track's array; upload only the new points. */
function updatePath(track: PathTrack | null): void {
  if (track === null) {
    if (drawnTrack !== null) {
      pathLine.geometry.setDrawRange(0, 0);
      drawnTrack = null;
      drawnArray = null;
      drawnCount = 0;
    }
    return;
  }
  if (track !== drawnTrack || track.positions !== drawnArray) {
    // A new track or a grown array: a new GPU buffer over the same Float32Array (no copy).
    pathLine.geometry.dispose();
    const geometry = new BufferGeometry();
    geometry.setAttribute("position", new BufferAttribute(track.positions, 3));
    pathLine.geometry = geometry;
    drawnTrack = track;
    drawnArray = track.positions;
    drawnCount = track.count;
    geometry.setDrawRange(0, track.count);
    return;
  }
  if (track.count < drawnCount) {
    drawnCount = 0; // the track was reset for a new trial
  }
  if (track.count !== drawnCount) {
    const position = pathLine.geometry.getAttribute("position") as BufferAttribute;
    position.clearUpdateRanges();
    position.addUpdateRange(drawnCount * 3, (track.count - drawnCount) * 3);
    position.needsUpdate = true;
    drawnCount = track.count;
    pathLine.geometry.setDrawRange(0, drawnCount);
  }
}

// ---------------------------------------------------------------------------- render loop

let lastPanelUpdate = 0; // ms, performance.now()
let panelVersion = -1;

function frame(now: number): void {
  requestAnimationFrame(frame);
  const selected = store.selected;
  const pose = selected === null ? undefined : store.poses.get(selected);
  const track = selected === null ? null : (store.tracks.get(selected) ?? null);

  if (pose !== undefined) {
    applyPoseToModel(phoneModel.root, pose.q, pose.p);
    if (followBox.checked) {
      // Move the orbit target (and the camera with it) part of the way toward the phone.
      followTarget.copy(phoneModel.root.position);
      followStep.subVectors(followTarget, controls.target).multiplyScalar(FOLLOW_RATE);
      controls.target.add(followStep);
      camera.position.add(followStep);
    }
  }
  phoneModel.root.visible = pose !== undefined;
  updatePath(track);
  controls.update();
  renderer.render(scene, camera);

  state.framesRendered += 1;
  const modelQuaternion = wireQuaternion(phoneModel.root.quaternion);
  for (let index = 0; index < 4; index += 1) state.modelQuaternion[index] = modelQuaternion[index] ?? 0;
  state.modelPosition[0] = phoneModel.root.position.x;
  state.modelPosition[1] = phoneModel.root.position.y;
  state.modelPosition[2] = phoneModel.root.position.z;
  state.pathPoints = drawnTrack === null ? 0 : drawnCount;
  state.pathLength = drawnTrack === null ? 0 : drawnTrack.length;
  state.connection = store.connection;
  state.phones = store.phones;
  state.selected = selected;
  state.pose = pose === undefined ? null : { q: pose.q, p: pose.p, t: pose.t };

  if (now - lastPanelUpdate >= PANEL_INTERVAL) {
    lastPanelUpdate = now;
    updatePanel();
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
      button.textContent = `${phone.connected ? "●" : "○"} ${phoneName(phone)}`;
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

function updatePanel(): void {
  connectionText.textContent = store.connection;
  connectionText.dataset["state"] = store.connection;
  if (store.phonesVersion !== panelVersion) {
    panelVersion = store.phonesVersion;
    updatePhoneList();
  }
  const selected = store.selected;
  const info = store.phones.find((phone) => phone.phone_id === selected);
  const pose = selected === null ? undefined : store.poses.get(selected);
  fields.phone.textContent = info ? phoneName(info) : (selected ?? "–");
  fields.tracker.textContent = pose?.tracker ?? info?.tracker ?? "–";
  fields.trial.textContent = pose?.trial_id ?? info?.trial_id ?? "–";
  fields.samples.textContent = info ? String(info.samples) : "–";
  const rateHz = pose?.rate_hz ?? info?.rate_hz ?? null;
  fields.rate.textContent = rateHz === null ? "–" : `${rateHz.toFixed(1)} Hz`;
  if (pose === undefined) {
    for (const key of ["quaternion", "angles", "position", "velocity", "rest", "latency"] as const) {
      fields[key].textContent = "–";
    }
    return;
  }
  const [w, x, y, z] = pose.q;
  fields.quaternion.textContent = `w ${signed(w, 3)}  x ${signed(x, 3)}  y ${signed(y, 3)}  z ${signed(z, 3)}`;
  const angles = yawPitchRoll(pose.q);
  fields.angles.textContent = `yaw ${signed(angles.yaw, 1)}°  pitch ${signed(angles.pitch, 1)}°  roll ${signed(angles.roll, 1)}°`;
  fields.position.textContent = `x ${signed(pose.p[0], 3)}  y ${signed(pose.p[1], 3)}  z ${signed(pose.p[2], 3)} m`;
  fields.velocity.textContent = `x ${signed(pose.v[0], 2)}  y ${signed(pose.v[1], 2)}  z ${signed(pose.v[2], 2)} m/s`;
  fields.rest.textContent = pose.rest ? "still" : "moving";
  // Wall-clock latency from the server receiving the batch to now (same clock when both run here).
  fields.latency.textContent = `${Math.round(Date.now() - pose.server_ms)} ms`;
}

connection.connect();
window.addEventListener("pagehide", () => connection.dispose());
requestAnimationFrame(frame);
