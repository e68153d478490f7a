/**
 * The trial list: search and filters (name, date, device, tracker, kind, ground truth), newest
 * first, a page at a time; each row opens the trial's page. Filters live in the address, so a
 * reload or the back button keeps them. Also imports a canonical CSV as a new trial.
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

// Import a canonical CSV.
const importForm = element<HTMLFormElement>("import-form");
importForm.addEventListener("submit", (event) => {
  event.preventDefault();
  const file = element<HTMLInputElement>("import-file").files?.[0];
  const result = element("import-result");
  if (file === undefined) return;
  const name = element<HTMLInputElement>("import-name").value.trim() || file.name.replace(/\.csv$/i, "");
  result.textContent = "importing…";
  getJson<TrialMeta>(`/api/trials/import?name=${encodeURIComponent(name)}`, {
    method: "POST",
    headers: { "Content-Type": "text/csv" },
    body: file,
  })
    .then((meta) => {
      result.replaceChildren("imported: ");
      const link = document.createElement("a");
      link.href = `/trial/?id=${encodeURIComponent(meta.trial_id)}`;
      link.textContent = meta.name || meta.trial_id;
      result.append(link);
      void load();
    })
    .catch((error: unknown) => {
      result.textContent = error instanceof Error ? error.message : String(error);
    });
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
