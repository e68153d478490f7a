/**
 * The trial list: search and filters (name, date, device, tracker, kind, ground truth), newest
 * first, a page at a time; each row opens the trial's page. Filters live in the address, so a
 * reload or the back button keeps them. Also imports a recording as a new trial: a phyphox or
 * Sensor Logger export, a trial ZIP or a canonical CSV, chosen or dropped, and says what it found.
 */

import "./pages.css";
import {
  created,
  formatDate,
  getJson,
  hasTruth,
  listTrials,
  showError,
  trackers,
  truthText,
  type TrialMeta,
} from "./api";
import { bundle } from "./bundle";

const PAGE = 50; // trials per page
const DAY_MS = 86_400_000;

function element<T extends HTMLElement>(testId: string): T {
  const found = document.querySelector<T>(`[data-testid="${testId}"]`);
  if (!found) throw new Error(`trials: missing [data-testid="${testId}"]`);
  return found;
}

const form = element<HTMLFormElement>("trial-filters");
const body = element<HTMLTableElement>("trial-table").tBodies[0]!;
const errorBox = element("trials-error");
const countText = element("trials-count");
const previous = element<HTMLButtonElement>("page-prev");
const next = element<HTMLButtonElement>("page-next");
const deviceSelect = element<HTMLSelectElement>("filter-device");
const trackerSelect = element<HTMLSelectElement>("filter-tracker");

const FIELDS = ["q", "device", "tracker", "kind", "has_truth", "from", "to"] as const;
let offset = 0;

/** What the page shows, for tests (read-only). */
const listState = { trials: [] as string[], total: 0, loading: false };
Object.defineProperty(window, "__phonepose", {
  value: Object.freeze({
    get trials() {
      return [...listState.trials];
    },
    get total() {
      return listState.total;
    },
    get loading() {
      return listState.loading;
    },
  }),
  writable: false,
});

function control(name: string): HTMLInputElement | HTMLSelectElement {
  return form.elements.namedItem(name) as HTMLInputElement | HTMLSelectElement;
}

function fromAddress(): void {
  const parameters = new URLSearchParams(location.search);
  for (const name of FIELDS) {
    const value = parameters.get(name);
    if (value !== null) control(name).value = value;
  }
  offset = Number(parameters.get("offset") ?? 0) || 0;
}

function toAddress(): void {
  const parameters = new URLSearchParams();
  for (const name of FIELDS) {
    const value = control(name).value;
    if (value) parameters.set(name, value);
  }
  if (offset) parameters.set("offset", String(offset));
  const query = parameters.toString();
  history.replaceState(null, "", query ? `?${query}` : location.pathname);
}

function cell(text: string, className = ""): HTMLTableCellElement {
  const td = document.createElement("td");
  td.textContent = text;
  if (className) td.className = className;
  return td;
}

function row(meta: TrialMeta): HTMLTableRowElement {
  const tr = document.createElement("tr");
  tr.dataset["testid"] = "trial-row";
  tr.dataset["trialId"] = meta.trial_id;
  const name = document.createElement("td");
  const link = document.createElement("a");
  link.href = `/trial/?id=${encodeURIComponent(meta.trial_id)}`;
  link.textContent = meta.name || meta.trial_id;
  link.dataset["testid"] = "trial-link";
  name.append(link);
  tr.append(
    name,
    cell(formatDate(created(meta))),
    cell(meta.kind),
    cell(meta.status),
    cell(meta.label || (meta.phone_id ?? "").slice(0, 8) || "–"),
    cell(meta.tracker ?? "–"),
    cell(String(meta.samples), "number"),
    cell(meta.duration_s === null || meta.duration_s === undefined ? "–" : `${meta.duration_s.toFixed(1)} s`, "number"),
    cell(hasTruth(meta) ? truthText(meta) : "–"),
  );
  return tr;
}

/** The date filter (the server filters the rest): local calendar days, both ends included. */
function inDates(meta: TrialMeta): boolean {
  const from = control("from").value;
  const to = control("to").value;
  const when = created(meta);
  if (when === null) return !from && !to;
  if (from && when < new Date(`${from}T00:00`).getTime()) return false;
  if (to && when >= new Date(`${to}T00:00`).getTime() + DAY_MS) return false;
  return true;
}

async function load(): Promise<void> {
  toAddress();
  errorBox.hidden = true;
  listState.loading = true;
  const truth = control("has_truth").value;
  const dated = Boolean(control("from").value || control("to").value);
  try {
    const list = await listTrials({
      q: control("q").value.trim(),
      device: control("device").value,
      tracker: control("tracker").value,
      kind: control("kind").value,
      has_truth: truth === "" ? null : truth === "true",
      limit: dated ? 500 : PAGE,
      offset: dated ? 0 : offset,
    });
    const shown = list.trials.filter(inDates);
    body.replaceChildren(...shown.map(row));
    listState.trials = shown.map((meta) => meta.trial_id);
    listState.total = dated ? shown.length : list.total;
    const first = dated ? 1 : offset + 1;
    countText.textContent = shown.length
      ? `${first}–${first + shown.length - 1} of ${listState.total} trials`
      : "No trial matches.";
    previous.disabled = dated || offset === 0;
    next.disabled = dated || offset + list.trials.length >= list.total;
    addDevices(list.trials);
  } catch (error) {
    showError(errorBox, error);
  } finally {
    listState.loading = false;
  }
}

const devices = new Map<string, string>();
function addDevices(trials: TrialMeta[]): void {
  let added = false;
  for (const meta of trials) {
    if (!meta.phone_id || devices.has(meta.phone_id)) continue;
    devices.set(meta.phone_id, meta.label || meta.phone_id.slice(0, 8));
    added = true;
  }
  if (!added) return;
  const chosen = deviceSelect.value;
  deviceSelect.replaceChildren(new Option("any", ""));
  for (const [id, name] of devices) deviceSelect.append(new Option(name, id));
  deviceSelect.value = chosen;
}

form.addEventListener("submit", (event) => {
  event.preventDefault();
  offset = 0;
  void load();
});
for (const name of ["device", "tracker", "kind", "has_truth", "from", "to"]) {
  control(name).addEventListener("change", () => {
    offset = 0;
    void load();
  });
}
previous.addEventListener("click", () => {
  offset = Math.max(0, offset - PAGE);
  void load();
});
next.addEventListener("click", () => {
  offset += PAGE;
  void load();
});

// Import: a file chosen or dropped (several dropped files go as one zip of them).
const importForm = element<HTMLFormElement>("import-form");
const importFile = element<HTMLInputElement>("import-file");
const importResult = element("import-result");
const dropZone = element("import-drop");

/** "phyphox 1.1.11 on google Pixel 7: accelerometer, gyroscope · 20.5 s, 1025 samples at 50 Hz" */
function foundText(meta: TrialMeta): string {
  const source = meta.source;
  const length = `${(meta.duration_s ?? 0).toFixed(1)} s, ${meta.samples} samples`;
  if (!source) return length;
  const app = [source.app ?? source.format, source.app_version].filter(Boolean).join(" ");
  const device = source.device ? ` on ${source.device}` : "";
  const rate = source.rate_hz ? ` at ${Math.round(source.rate_hz)} Hz` : "";
  const notes = source.notes.length ? ` (${source.notes.join("; ")})` : "";
  return `${app}${device}: ${source.sensors.join(", ")} · ${length}${rate}${notes}`;
}

async function importFiles(files: File[]): Promise<void> {
  if (files.length === 0) return;
  const first = files[0]!;
  // Busy at once, before the files are read and bundled: a result shown until then would be the
  // previous import's.
  importResult.textContent = `importing ${files.map((file) => file.name).join(" + ")}…`;
  importResult.dataset["state"] = "busy";
  const body: Blob =
    files.length === 1
      ? first
      : new Blob(
          [bundle(await Promise.all(files.map(async (file) => ({ name: file.name, data: new Uint8Array(await file.arrayBuffer()) }))))],
          { type: "application/zip" },
        );
  const parameters = new URLSearchParams({ filename: first.name });
  const name = element<HTMLInputElement>("import-name").value.trim();
  if (name) parameters.set("name", name);
  try {
    const meta = await getJson<TrialMeta>(`/api/trials/import?${parameters}`, {
      method: "POST",
      headers: { "Content-Type": "application/octet-stream" },
      body,
    });
    const link = document.createElement("a");
    link.href = `/trial/?id=${encodeURIComponent(meta.trial_id)}`;
    link.textContent = meta.name || meta.trial_id;
    link.dataset["testid"] = "import-link";
    const found = document.createElement("span");
    found.dataset["testid"] = "import-found";
    found.textContent = foundText(meta);
    importResult.replaceChildren("Imported ", link, ": ", found);
    importResult.dataset["state"] = "done";
    void load();
  } catch (error) {
    importResult.textContent = error instanceof Error ? error.message : String(error);
    importResult.dataset["state"] = "refused";
  }
}

importForm.addEventListener("submit", (event) => {
  event.preventDefault();
  void importFiles([...(importFile.files ?? [])]);
});
for (const type of ["dragenter", "dragover"]) {
  dropZone.addEventListener(type, (event) => {
    event.preventDefault();
    dropZone.classList.add("over");
  });
}
dropZone.addEventListener("dragleave", () => dropZone.classList.remove("over"));
dropZone.addEventListener("drop", (event) => {
  event.preventDefault();
  dropZone.classList.remove("over");
  void importFiles([...(event.dataTransfer?.files ?? [])]);
});

async function start(): Promise<void> {
  fromAddress();
  try {
    const known = await trackers();
    for (const tracker of known.trackers) trackerSelect.append(new Option(tracker.name, tracker.name));
    const wanted = new URLSearchParams(location.search).get("tracker");
    if (wanted) trackerSelect.value = wanted;
  } catch (error) {
    showError(errorBox, error);
  }
  await load();
}

void start();
