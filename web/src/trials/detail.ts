/**
 * One trial: metadata, downloads, delete (with a confirmation), a tracker run replayed in 3D on
 * a timeline (scrub, play/pause, speed), the sensor plots, and trackers compared side by side
 * (overlaid paths in top and side views, and a table of endpoint, distance and error against
 * the ground truth when there is one).
 *
 * Frames: everything is in the run's start frame (z up, m), as the live viewer draws it.
 */

import "./pages.css";
import { Vector3 as ThreeVector3 } from "three";
import { rotate } from "../math/quaternion";
import type { Quaternion, Vector3 } from "../protocol";
import { readingLine } from "../readings";
import { PoseInterpolator } from "../viewer/interpolation";
import { PathTrack } from "../viewer/path-track";
import { drawnBody } from "../viewer/phone-model";
import { TimePlots } from "../viewer/plots";
import { paletteColour, SceneView, type CameraMode } from "../viewer/scene-view";
import { withAccess } from "../viewer/access";
import { wireQuaternion } from "../viewer/scene-frame";
import {
  created,
  deleteTrial,
  formatDate,
  getJson,
  rerun,
  run as fetchRun,
  samples as fetchSamples,
  showError,
  trackers as fetchTrackers,
  trialUrl,
  truthText,
  type RawSample,
  type Run,
  type TrialMeta,
} from "./api";

const GRAVITY = 9.80665; // m/s², subtracted from the start-frame specific force
const SVG_SIZE = 400; // px, the compare views' viewBox
const SVG_MARGIN = 24; // px

function element<T extends HTMLElement | SVGElement>(testId: string): T {
  const found = document.querySelector<T>(`[data-testid="${testId}"]`);
  if (!found) throw new Error(`trial: missing [data-testid="${testId}"]`);
  return found;
}

const trialId = new URLSearchParams(location.search).get("id") ?? "";
const errorBox = element<HTMLElement>("trial-error");
const trackerSelect = element<HTMLSelectElement>("run-tracker");
const runStatus = element<HTMLElement>("run-status");
const scrub = element<HTMLInputElement>("replay-scrub");
const playButton = element<HTMLButtonElement>("replay-play");
const speedSelect = element<HTMLSelectElement>("replay-speed");
const timeText = element<HTMLElement>("replay-time");
const plotHost = element<HTMLDivElement>("trial-plots");

// ---------------------------------------------------------------------------- state

let meta: TrialMeta | null = null;
let current: Run | null = null;
let interpolator = new PoseInterpolator(Infinity);
let track = new PathTrack(trialId);
let t0 = 0; // s, first time of the run
let duration = 0; // s
let replayTime = 0; // s from t0
let playing = false;
let framesRendered = 0;
let rawSamples: RawSample[] | null = null;
const compared = new Map<string, Run>();
const modelQuaternion: Quaternion = [1, 0, 0, 0];
const modelPosition: Vector3 = [0, 0, 0];
const modelBodyCentre: Vector3 = [0, 0, 0];
const modelSize: Vector3 = [0, 0, 0];

const view = new SceneView(element<HTMLDivElement>("replay-scene"));
view.setMode("orbit");
const cameraButtons = [...document.querySelectorAll<HTMLButtonElement>("button[data-camera]")];
for (const button of cameraButtons) {
  button.addEventListener("click", () => {
    view.setMode(button.dataset["camera"] as CameraMode, body.model.root.position);
    for (const other of cameraButtons) other.classList.toggle("chosen", other === button);
  });
}
const body = view.addPhone(paletteColour(0));
const plots = new TimePlots(plotHost, "s", Math.max(300, plotHost.clientWidth));
new ResizeObserver(() => plots.resize(Math.max(300, plotHost.clientWidth))).observe(plotHost);

Object.defineProperty(window, "__phonepose", {
  value: Object.freeze({
    get trialId() {
      return trialId;
    },
    get meta() {
      return meta;
    },
    get tracker() {
      return current?.tracker ?? null;
    },
    get runPoints() {
      return current?.trajectory.t.length ?? 0;
    },
    /** s from the run's first time */
    get replayTime() {
      return replayTime;
    },
    /** s, the run's first time (phone clock): replayTime + t0 is the sample time */
    get t0() {
      return t0;
    },
    get duration() {
      return duration;
    },
    get playing() {
      return playing;
    },
    get modelQuaternion(): Quaternion {
      return [...modelQuaternion];
    },
    /** m: the pose's p, the point the model turns about. */
    get modelPosition(): Vector3 {
      return [...modelPosition];
    },
    /** What the run's p is of (run.point), as the model is drawn; null before a run is shown. */
    get trackedPoint() {
      return current === null ? null : (body.trackedPoint ?? "accelerometer");
    },
    /** Read back from the drawn mesh, scene units: the centre of the phone's body. */
    get modelBodyCentre(): Vector3 {
      return [...modelBodyCentre];
    },
    /** Read back from the drawn mesh, scene units: the body's width, height, thickness. */
    get modelSize(): Vector3 {
      return [...modelSize];
    },
    get pathLength() {
      return track.length;
    },
    get pathPoints() {
      return track.count;
    },
    get plotPoints() {
      return plots.points;
    },
    get compared() {
      return [...compared.keys()];
    },
    get framesRendered() {
      return framesRendered;
    },
  }),
  writable: false,
});

// ---------------------------------------------------------------------------- metadata

function metaRow(list: HTMLElement, label: string, value: string): void {
  const dt = document.createElement("dt");
  dt.textContent = label;
  const dd = document.createElement("dd");
  dd.textContent = value;
  dd.dataset["field"] = label;
  list.append(dt, dd);
}

function showMeta(trial: TrialMeta): void {
  element<HTMLElement>("trial-name").textContent = trial.name || trial.trial_id;
  document.title = `phonepose · ${trial.name || trial.trial_id}`;
  const list = element<HTMLElement>("trial-meta");
  list.replaceChildren();
  metaRow(list, "Trial id", trial.trial_id);
  metaRow(list, "Created", formatDate(created(trial)));
  metaRow(list, "Kind", trial.kind);
  metaRow(list, "Status", trial.status);
  metaRow(list, "Device", trial.label ? `${trial.label} (${trial.phone_id ?? "–"})` : (trial.phone_id ?? "–"));
  metaRow(list, "Browser", trial.user_agent || "–");
  metaRow(list, "Tracker (live)", trial.tracker ?? "–");
  metaRow(list, "Samples", String(trial.samples));
  metaRow(list, "Duration", trial.duration_s === null || trial.duration_s === undefined ? "–" : `${trial.duration_s.toFixed(2)} s`);
  metaRow(list, "Ground truth", truthText(trial));
  metaRow(list, "Calibration", trial.calibration_id ?? "none");
  metaRow(list, "Tags", (trial.tags ?? []).join(", ") || "–");
  const hidden = trial.hidden_intervals ?? [];
  if (hidden.length) metaRow(list, "Page hidden", hidden.map(([a, b]) => `${a.toFixed(1)}–${b.toFixed(1)} s`).join(", "));
  element<HTMLAnchorElement>("download-csv").href = withAccess(trialUrl(trial.trial_id, "/trial.csv"));
  element<HTMLAnchorElement>("download-jsonl").href = withAccess(trialUrl(trial.trial_id, "/samples.jsonl"));
  element<HTMLAnchorElement>("download-zip").href = withAccess(trialUrl(trial.trial_id, "/trial.zip"));
  element<HTMLElement>("delete-name").textContent = trial.name || trial.trial_id;
}

// ---------------------------------------------------------------------------- delete

const dialog = element<HTMLDialogElement>("delete-dialog");
element<HTMLButtonElement>("delete-button").addEventListener("click", () => dialog.showModal());
element<HTMLButtonElement>("delete-cancel").addEventListener("click", () => dialog.close());
element<HTMLButtonElement>("delete-confirm").addEventListener("click", () => {
  deleteTrial(trialId)
    .then(() => location.assign("/trials/"))
    .catch((error: unknown) => {
      dialog.close();
      showError(errorBox, error);
    });
});

// ---------------------------------------------------------------------------- the run and its replay

function figure(list: HTMLElement, run: Run): void {
  list.replaceChildren();
  const f = run.figures;
  const [x, y, z] = f.endpoint_m;
  metaRow(list, "Tracker", `${run.tracker} (${run.tracker_version})`);
  if (run.heading) metaRow(list, "Heading", run.heading.replace(/^heading: /, ""));
  metaRow(list, "Positions of", pointText(run));
  metaRow(list, "Endpoint", `x ${x.toFixed(3)}  y ${y.toFixed(3)}  z ${z.toFixed(3)} m`);
  metaRow(list, "Distance travelled", `${f.path_length_m.toFixed(3)} m`);
  // An unresolved move gives its sentence instead of a number (a "; " keeps the sentences apart).
  const moves = run.segments.map((segment) =>
    readingLine({ distance_m: segment.distance_m, unresolved: segment.unresolved }, "cm"),
  );
  metaRow(list, "Moves (between rests)", moves.join("; ") || "–");
  metaRow(list, "Error vs truth", f.endpoint_error_m === null ? "– (no truth)" : `${(f.endpoint_error_m * 100).toFixed(1)} cm`);
  if (f.per_axis_error_pct) metaRow(list, "Per-axis error", f.per_axis_error_pct.map((v) => `${v.toFixed(1)} %`).join(", "));
}

/** What the run's positions are of; the replay's model turns about that point. */
function pointText(run: Run): string {
  return run.point === "bottom_edge_middle"
    ? "the middle of the phone's bottom edge (lever-arm fit): the model turns about it"
    : "the accelerometer (no lever-arm fit): the model is centred on it";
}

function showRun(run: Run): void {
  current = run;
  const trajectory = run.trajectory;
  interpolator = new PoseInterpolator(Infinity);
  trajectory.t.forEach((t, k) => {
    const p = trajectory.p[k];
    const q = trajectory.q[k];
    if (p !== undefined && q !== undefined) interpolator.push({ t, p, q });
  });
  track = new PathTrack(trialId, Math.max(16, trajectory.t.length));
  track.append(
    trajectory.t.map((t, k) => [t, ...(trajectory.p[k] ?? [0, 0, 0])]),
    trajectory.rest,
    true,
  );
  const low: Vector3 = [Infinity, Infinity, Infinity];
  const high: Vector3 = [-Infinity, -Infinity, -Infinity];
  for (const p of trajectory.p) {
    for (let axis = 0; axis < 3; axis += 1) {
      low[axis] = Math.min(low[axis] ?? 0, p[axis] ?? 0);
      high[axis] = Math.max(high[axis] ?? 0, p[axis] ?? 0);
    }
  }
  if (Number.isFinite(low[0])) view.fit(low, high);
  t0 = trajectory.t[0] ?? 0;
  duration = Math.max(0, (trajectory.t[trajectory.t.length - 1] ?? t0) - t0);
  scrub.max = String(duration);
  setTime(Math.min(replayTime, duration));
  figure(element<HTMLElement>("run-figures"), run);
  runStatus.textContent = `${run.tracker} ${run.tracker_version}, computed ${formatDate(run.computed_ms)}`;
  trackerSelect.value = run.tracker;
  updatePlots();
}

function setTime(seconds: number): void {
  replayTime = Math.max(0, Math.min(duration, seconds));
  scrub.value = String(replayTime);
  timeText.textContent = `${replayTime.toFixed(2)} / ${duration.toFixed(2)} s`;
}

scrub.addEventListener("input", () => setTime(Number(scrub.value)));
playButton.addEventListener("click", () => {
  if (!playing && replayTime >= duration) setTime(0);
  playing = !playing;
  playButton.textContent = playing ? "Pause" : "Play";
});

async function loadRun(tracker: string, recompute: boolean): Promise<void> {
  runStatus.textContent = `running ${tracker}…`;
  trackerSelect.disabled = true;
  try {
    showRun(recompute ? await rerun(trialId, tracker) : await fetchRun(trialId, tracker));
  } catch (error) {
    runStatus.textContent = "";
    showError(errorBox, error);
  } finally {
    trackerSelect.disabled = false;
  }
}

element<HTMLButtonElement>("run-button").addEventListener("click", () => {
  void loadRun(trackerSelect.value, true);
});

let lastNow = Number.NaN;
let cursorTime = Number.NaN; // s, where the plots' cursor was put last
const focus = new ThreeVector3();

function frame(now: number): void {
  requestAnimationFrame(frame);
  if (playing && Number.isFinite(lastNow)) {
    const step = Math.min(0.25, (now - lastNow) / 1000) * (Number(speedSelect.value) || 1);
    setTime(replayTime + step);
    if (replayTime >= duration) {
      playing = false;
      playButton.textContent = "Play";
    }
  }
  lastNow = now;
  const pose = interpolator.at(t0 + replayTime);
  body.visible = pose !== null;
  if (pose !== null) {
    body.setPose(pose.q, pose.p, current?.point);
    const root = body.model.root;
    const q = wireQuaternion(root.quaternion);
    for (let index = 0; index < 4; index += 1) modelQuaternion[index] = q[index] ?? 0;
    modelPosition[0] = root.position.x;
    modelPosition[1] = root.position.y;
    modelPosition[2] = root.position.z;
    drawnBody(body.model, modelBodyCentre, modelSize);
    focus.copy(root.position);
  }
  body.updatePath(current === null ? null : track);
  if (replayTime !== cursorTime && rawSamples !== null) {
    cursorTime = replayTime;
    plots.cursorAt(t0 + replayTime - (rawSamples[0]?.t ?? t0)); // the plots' x: s from the first sample
  }
  view.render(pose === null ? null : focus);
  framesRendered += 1;
}

// ---------------------------------------------------------------------------- plots

/** Columns for the plots at the samples' times: device and world acceleration, rate, velocity, rest. */
function plotColumns(raw: RawSample[], run: Run | null): (number | null)[][] {
  const columns: (number | null)[][] = Array.from({ length: 14 }, () => []);
  const first = raw[0]?.t ?? 0;
  const times = run?.trajectory.t ?? [];
  let cursor = 0;
  raw.forEach((sample, k) => {
    columns[0]?.push(sample.t - first);
    for (let axis = 0; axis < 3; axis += 1) {
      columns[1 + axis]?.push(sample.a[axis] ?? null);
      columns[7 + axis]?.push(sample.w?.[axis] ?? null);
    }
    const pose = run === null ? null : interpolator.at(sample.t);
    if (pose === null) {
      for (const column of [4, 5, 6, 10, 11, 12, 13]) columns[column]?.push(null);
      return;
    }
    const world = rotate(pose.q, sample.a);
    columns[4]?.push(world[0]);
    columns[5]?.push(world[1]);
    columns[6]?.push(world[2] - GRAVITY);
    const before = raw[Math.max(0, k - 1)] ?? sample;
    const after = raw[Math.min(raw.length - 1, k + 1)] ?? sample;
    const span = after.t - before.t;
    const a = interpolator.at(before.t);
    const b = interpolator.at(after.t);
    for (let axis = 0; axis < 3; axis += 1) {
      columns[10 + axis]?.push(span > 0 && a && b ? ((b.p[axis] ?? 0) - (a.p[axis] ?? 0)) / span : 0);
    }
    while (cursor + 1 < times.length && (times[cursor + 1] ?? Infinity) <= sample.t) cursor += 1;
    columns[13]?.push(run?.trajectory.rest[cursor] ? 1 : 0);
  });
  return columns;
}

function updatePlots(): void {
  if (rawSamples !== null) plots.setData(plotColumns(rawSamples, current));
}

// ---------------------------------------------------------------------------- compare

const SVG = "http://www.w3.org/2000/svg";

function svgElement(name: string, attributes: Record<string, string | number>): SVGElement {
  const node = document.createElementNS(SVG, name);
  for (const [key, value] of Object.entries(attributes)) node.setAttribute(key, String(value));
  return node;
}

/** Overlaid paths in one view: axes (0, 1) = top (x, y), (0, 2) = side (x, z); equal scales. */
function drawView(svg: SVGElement, runs: Run[], second: 1 | 2, truth: TruthPath | null): void {
  svg.replaceChildren();
  let low = [Infinity, Infinity];
  let high = [-Infinity, -Infinity];
  const paths = [...runs.map((run) => run.trajectory.p), ...(truth === null ? [] : [truth.p])];
  for (const path of paths) {
    for (const p of path) {
      const u = p[0];
      const v = p[second];
      low = [Math.min(low[0] ?? 0, u), Math.min(low[1] ?? 0, v)];
      high = [Math.max(high[0] ?? 0, u), Math.max(high[1] ?? 0, v)];
    }
  }
  if (!Number.isFinite(low[0] ?? NaN)) return;
  const span = Math.max((high[0] ?? 0) - (low[0] ?? 0), (high[1] ?? 0) - (low[1] ?? 0), 0.05); // m
  const scale = (SVG_SIZE - 2 * SVG_MARGIN) / span; // px per m
  const centre = [((low[0] ?? 0) + (high[0] ?? 0)) / 2, ((low[1] ?? 0) + (high[1] ?? 0)) / 2];
  const x = (u: number): number => SVG_SIZE / 2 + (u - (centre[0] ?? 0)) * scale;
  const y = (v: number): number => SVG_SIZE / 2 - (v - (centre[1] ?? 0)) * scale;
  // A 10 cm scale bar and the origin.
  // A scale bar of 1, 2 or 5 × 10ⁿ m, 40–100 px long.
  const target = 60 / scale; // m in about 60 px
  const power = 10 ** Math.floor(Math.log10(target));
  const metres = [1, 2, 5, 10].map((k) => k * power).find((m) => m * scale >= 40) ?? power;
  const bar = metres * scale;
  const barLabel = svgElement("text", { x: SVG_MARGIN + bar + 4, y: SVG_SIZE - 6, fill: "#90a4ae", "font-size": 11 });
  barLabel.textContent = metres < 1 ? `${Math.round(metres * 100)} cm` : `${metres} m`;
  svg.append(
    svgElement("line", { x1: SVG_MARGIN, y1: SVG_SIZE - 10, x2: SVG_MARGIN + bar, y2: SVG_SIZE - 10, stroke: "#90a4ae" }),
    barLabel,
    svgElement("circle", { cx: x(0), cy: y(0), r: 4, fill: "none", stroke: "#eceff1" }),
  );
  runs.forEach((run, index) => {
    const colour = `#${paletteColour(index).toString(16).padStart(6, "0")}`;
    const points = run.trajectory.p.map((p) => `${x(p[0]).toFixed(1)},${y(p[second]).toFixed(1)}`).join(" ");
    const line = svgElement("polyline", { points, fill: "none", stroke: colour, "stroke-width": 1.5 });
    line.dataset["tracker"] = run.tracker;
    const end = run.trajectory.p[run.trajectory.p.length - 1] ?? [0, 0, 0];
    svg.append(line, svgElement("circle", { cx: x(end[0]), cy: y(end[second]), r: 3.5, fill: colour }));
    const label = svgElement("text", { x: SVG_SIZE - 8, y: 16 + index * 14, fill: colour, "font-size": 12, "text-anchor": "end" });
    label.textContent = run.tracker;
    svg.append(label);
  });
  if (truth !== null) {
    // On top: the paths that follow it closely would hide it.
    const points = truth.p.map((p) => `${x(p[0]).toFixed(1)},${y(p[second]).toFixed(1)}`).join(" ");
    const line = svgElement("polyline", { points, fill: "none", stroke: "#eceff1", "stroke-width": 1.5, "stroke-dasharray": "5 4" });
    line.dataset["truth"] = "true";
    const label = svgElement("text", { x: SVG_SIZE - 8, y: 16 + runs.length * 14, fill: "#eceff1", "font-size": 12, "text-anchor": "end" });
    label.textContent = "truth (dashed)";
    svg.append(line, label);
  }
}

function truthRow(truth: TruthPath): HTMLTableRowElement {
  const tr = document.createElement("tr");
  tr.dataset["testid"] = "compare-truth";
  const end = truth.p[truth.p.length - 1] ?? [0, 0, 0];
  let travelled = 0;
  for (let k = 1; k < truth.p.length; k += 1) {
    const a = truth.p[k - 1] ?? end;
    const b = truth.p[k] ?? end;
    travelled += Math.hypot(b[0] - a[0], b[1] - a[1], b[2] - a[2]);
  }
  for (const text of ["truth", end.map((v) => v.toFixed(3)).join(", "), Math.hypot(...end).toFixed(3), travelled.toFixed(3), "", ""]) {
    const td = document.createElement("td");
    td.textContent = text;
    tr.append(td);
  }
  return tr;
}

function compareTable(runs: Run[], truth: TruthPath | null): void {
  const tbody = element<HTMLTableElement>("compare-table").tBodies[0];
  if (tbody === undefined) return;
  tbody.replaceChildren(
    ...(truth === null ? [] : [truthRow(truth)]),
    ...runs.map((run, index) => {
      const f = run.figures;
      const tr = document.createElement("tr");
      tr.dataset["testid"] = "compare-row";
      tr.dataset["tracker"] = run.tracker;
      const cells = [
        run.tracker,
        f.endpoint_m.map((v) => v.toFixed(3)).join(", "),
        Math.hypot(...f.endpoint_m).toFixed(3),
        f.path_length_m.toFixed(3),
        f.endpoint_error_m === null ? "–" : (f.endpoint_error_m * 100).toFixed(1),
        f.per_axis_error_pct === null ? "–" : f.per_axis_error_pct.map((v) => v.toFixed(1)).join(", "),
      ];
      for (const [k, text] of cells.entries()) {
        const td = document.createElement("td");
        td.textContent = text;
        if (k === 0) td.style.color = `#${paletteColour(index).toString(16).padStart(6, "0")}`;
        tr.append(td);
      }
      return tr;
    }),
  );
}

element<HTMLButtonElement>("compare-button").addEventListener("click", () => {
  void compare();
});

interface TruthPath {
  t: number[];
  p: [number, number, number][];
}

let truthCache: TruthPath | null | undefined;

/** The true trajectory in the start frame, for trials that have one (imports with truth). */
async function truthPath(): Promise<TruthPath | null> {
  if (truthCache !== undefined) return truthCache;
  truthCache = null;
  if (meta?.truth?.kind === "trajectory" || meta?.has_truth === true) {
    try {
      truthCache = await getJson<TruthPath>(trialUrl(trialId, "/truth"));
    } catch (error) {
      showError(errorBox, error);
    }
  }
  return truthCache;
}

async function compare(): Promise<void> {
  const chosen = [...document.querySelectorAll<HTMLInputElement>("[data-testid=compare-trackers] input:checked")].map(
    (box) => box.value,
  );
  const status = element<HTMLElement>("compare-status");
  const runs: Run[] = [];
  try {
    for (const name of chosen) {
      status.textContent = `running ${name}…`;
      const found = compared.get(name) ?? (await fetchRun(trialId, name));
      compared.set(name, found);
      runs.push(found);
    }
    status.textContent = runs.length ? "" : "Choose trackers to compare.";
  } catch (error) {
    status.textContent = "";
    showError(errorBox, error);
  }
  const truth = await truthPath();
  drawView(element<SVGElement>("compare-top"), runs, 1, truth);
  drawView(element<SVGElement>("compare-side"), runs, 2, truth);
  compareTable(runs, truth);
}

// ---------------------------------------------------------------------------- start

async function start(): Promise<void> {
  if (!trialId) {
    showError(errorBox, "No trial chosen: open a trial from the list.");
    return;
  }
  try {
    meta = await getJson<TrialMeta>(trialUrl(trialId));
    showMeta(meta);
    const known = await fetchTrackers();
    const checks = element<HTMLElement>("compare-trackers");
    for (const tracker of known.trackers) {
      trackerSelect.append(new Option(tracker.name, tracker.name));
      const label = document.createElement("label");
      const box = document.createElement("input");
      box.type = "checkbox";
      box.value = tracker.name;
      box.checked = true;
      box.dataset["testid"] = `compare-${tracker.name}`;
      label.append(box, ` ${tracker.name}`);
      label.title = tracker.description;
      checks.append(label);
    }
    const first = meta.tracker && known.trackers.some((t) => t.name === meta?.tracker) ? meta.tracker : known.default;
    trackerSelect.value = first;
    if (meta.samples > 0) {
      rawSamples = await fetchSamples(trialId);
      await loadRun(first, false);
    } else {
      runStatus.textContent = "No samples: nothing to replay.";
    }
  } catch (error) {
    showError(errorBox, error);
  }
}

trackerSelect.addEventListener("change", () => {
  void loadRun(trackerSelect.value, false);
});

requestAnimationFrame(frame);
void start();
