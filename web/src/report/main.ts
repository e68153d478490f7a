/**
 * The report page: the thesis's Tables 6.2.1–6.2.3 and figures 6.2.1–6.2.4 per tracker for the
 * trials with ground truth that match a search, as the server computes them (GET /api/report,
 * server/src/phonepose/report.py); exports as CSV and HTML.
 */

import "../trials/pages.css";
import { getJson, showError, trackers as fetchTrackers } from "../trials/api";
import { withAccess } from "../viewer/access";

interface ReportRow {
  trial: number;
  trial_id: string;
  name: string;
  truth_kind: string;
  calibration: string;
  model_endpoint_m: [number, number, number];
  true_endpoint_m: [number, number, number];
  a1_percent: number | null;
  a2_percent: number | null;
  average_percent: number | null;
  endpoint_error_m: number;
  path_length_m: number;
}

interface ReportSection {
  tracker: string;
  version: string;
  trials: ReportRow[];
  means: {
    a1_percent: number | null;
    a2_percent: number | null;
    average_percent: number | null;
    endpoint_error_median_cm: number | null;
    endpoint_error_p90_cm: number | null;
  };
  figures: Record<string, string>;
}

interface Report {
  query: string;
  trial_ids: string[];
  trackers: ReportSection[];
  skipped: { trial_id: string; tracker: string; reason: string }[];
  thesis: { trials: number; means: { a1_percent: number; a2_percent: number; average_percent: number } };
  method: string;
}

const FIGURES: [string, string][] = [
  ["fig-6.2.1", "Figure 6.2.1: histogram of the a1 (+45°) axis % error"],
  ["fig-6.2.2", "Figure 6.2.2: histogram of the a2 (−45°) axis % error"],
  ["fig-6.2.3", "Figure 6.2.3: histogram of the average % error"],
  ["fig-6.2.4", "Figure 6.2.4: % error per trial"],
];

function element<T extends HTMLElement>(testId: string): T {
  const found = document.querySelector<T>(`[data-testid="${testId}"]`);
  if (!found) throw new Error(`report: missing [data-testid="${testId}"]`);
  return found;
}

const form = element<HTMLFormElement>("report-form");
const query = element<HTMLInputElement>("report-q");
const checks = element<HTMLElement>("report-trackers");
const output = element<HTMLDivElement>("report-body");
const status = element<HTMLElement>("report-status");
const errorBox = element<HTMLElement>("report-error");

let report: Report | null = null;
let loading = false;
Object.defineProperty(window, "__phonepose", {
  value: Object.freeze({
    get report() {
      return report;
    },
    get loading() {
      return loading;
    },
  }),
  writable: false,
});

/** Same rounding in every cell: the tests compare the shown text with the server's numbers. */
function number(value: number | null | undefined, digits: number): string {
  return value === null || value === undefined || !Number.isFinite(value) ? "–" : value.toFixed(digits);
}

function table(testId: string, headers: string[], rows: string[][]): HTMLTableElement {
  const node = document.createElement("table");
  node.className = "list";
  node.dataset["testid"] = testId;
  const head = node.createTHead().insertRow();
  for (const header of headers) {
    const th = document.createElement("th");
    th.textContent = header;
    head.append(th);
  }
  const body = node.createTBody();
  for (const row of rows) {
    const tr = body.insertRow();
    for (const text of row) tr.insertCell().textContent = text;
  }
  return node;
}

function heading(level: "h2" | "h3", text: string): HTMLElement {
  const node = document.createElement(level);
  node.textContent = text;
  return node;
}

function section(data: Report, part: ReportSection): HTMLElement {
  const box = document.createElement("section");
  box.className = "report-tracker";
  box.dataset["testid"] = `report-${part.tracker}`;
  box.append(heading("h2", `Tracker ${part.tracker} (${part.version}), ${part.trials.length} trials`));
  box.append(
    heading("h3", "Table 6.2.1: model final displacement per trial (m, start frame)"),
    table(
      `table-6.2.1-${part.tracker}`,
      ["trial", "trial id", "name", "x", "y", "z"],
      part.trials.map((r) => [String(r.trial), r.trial_id, r.name, ...r.model_endpoint_m.map((v) => number(v, 4))]),
    ),
    heading("h3", "Table 6.2.2: true final displacement per trial (m, start frame)"),
    table(
      `table-6.2.2-${part.tracker}`,
      ["trial", "truth", "x", "y", "z"],
      part.trials.map((r) => [String(r.trial), r.truth_kind, ...r.true_endpoint_m.map((v) => number(v, 4))]),
    ),
    heading("h3", "Table 6.2.3: percent error by trial"),
    table(
      `table-6.2.3-${part.tracker}`,
      ["trial", "a1 (+45°) %", "a2 (−45°) %", "average %", "endpoint error cm"],
      [
        ...part.trials.map((r) => [
          String(r.trial),
          number(r.a1_percent, 2),
          number(r.a2_percent, 2),
          number(r.average_percent, 2),
          number(r.endpoint_error_m * 100, 1),
        ]),
        [
          "mean",
          number(part.means.a1_percent, 2),
          number(part.means.a2_percent, 2),
          number(part.means.average_percent, 2),
          `${number(part.means.endpoint_error_median_cm, 1)} (median)`,
        ],
        [
          "thesis",
          number(data.thesis.means.a1_percent, 2),
          number(data.thesis.means.a2_percent, 2),
          number(data.thesis.means.average_percent, 2),
          "",
        ],
      ],
    ),
  );
  const figures = document.createElement("div");
  figures.className = "figures";
  for (const [key, title] of FIGURES) {
    const holder = document.createElement("figure");
    holder.dataset["testid"] = `${key}-${part.tracker}`;
    const caption = document.createElement("figcaption");
    caption.textContent = title;
    // The server's own SVG (plain shapes and escaped text, from the benchmark's chart code).
    const svg = new DOMParser().parseFromString(part.figures[key] ?? "<svg/>", "image/svg+xml").documentElement;
    holder.append(caption, document.importNode(svg, true));
    figures.append(holder);
  }
  box.append(figures);
  return box;
}

/** Every tracker side by side: the means of Table 6.2.3 and the endpoint error. */
function summary(data: Report): HTMLElement {
  const box = document.createElement("section");
  box.append(
    heading("h2", "Trackers side by side"),
    table(
      "report-summary",
      ["tracker", "trials", "a1 (+45°) %", "a2 (−45°) %", "average %", "endpoint median cm", "endpoint p90 cm"],
      [
        ...data.trackers.map((part) => [
          part.tracker,
          String(part.trials.length),
          number(part.means.a1_percent, 2),
          number(part.means.a2_percent, 2),
          number(part.means.average_percent, 2),
          number(part.means.endpoint_error_median_cm, 1),
          number(part.means.endpoint_error_p90_cm, 1),
        ]),
        [
          "thesis (16 real trials)",
          String(data.thesis.trials),
          number(data.thesis.means.a1_percent, 2),
          number(data.thesis.means.a2_percent, 2),
          number(data.thesis.means.average_percent, 2),
          "–",
          "–",
        ],
      ],
    ),
  );
  return box;
}

function parameters(): URLSearchParams {
  const chosen = [...checks.querySelectorAll<HTMLInputElement>("input:checked")].map((box) => box.value);
  const out = new URLSearchParams();
  out.set("q", query.value.trim());
  out.set("trackers", chosen.join(","));
  return out;
}

async function compute(): Promise<void> {
  const search = parameters();
  history.replaceState(null, "", `?${search.toString()}`);
  element<HTMLAnchorElement>("report-csv").href = withAccess(`/api/report.csv?${search.toString()}`);
  element<HTMLAnchorElement>("report-html").href = withAccess(`/api/report.html?${search.toString()}`);
  errorBox.hidden = true;
  loading = true;
  status.textContent = "computing…";
  try {
    const data = await getJson<Report>(`/api/report?${search.toString()}`);
    report = data;
    output.replaceChildren(summary(data), ...data.trackers.map((part) => section(data, part)));
    status.textContent = data.trial_ids.length
      ? `${data.trial_ids.length} trials with ground truth match “${data.query}”. ${data.method}`
      : `No trial with ground truth matches “${data.query}”.`;
    if (data.skipped.length) status.textContent += ` Skipped: ${data.skipped.map((s) => `${s.trial_id} (${s.tracker}: ${s.reason})`).join("; ")}.`;
  } catch (error) {
    status.textContent = "";
    showError(errorBox, error);
  } finally {
    loading = false;
  }
}

form.addEventListener("submit", (event) => {
  event.preventDefault();
  void compute();
});

async function start(): Promise<void> {
  const address = new URLSearchParams(location.search);
  const wanted = (address.get("trackers") ?? "").split(",").filter(Boolean);
  if (address.has("q")) query.value = address.get("q") ?? "";
  try {
    const known = await fetchTrackers();
    for (const tracker of known.trackers) {
      const label = document.createElement("label");
      const box = document.createElement("input");
      box.type = "checkbox";
      box.value = tracker.name;
      box.checked = wanted.length ? wanted.includes(tracker.name) : true;
      box.dataset["testid"] = `report-tracker-${tracker.name}`;
      label.append(box, ` ${tracker.name}`);
      checks.append(label);
    }
  } catch (error) {
    showError(errorBox, error);
  }
  await compute();
}

void start();
