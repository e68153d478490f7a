/**
 * The archive's REST API as the trial pages use it (team contract, "REST"). Types are defined
 * here for the pages; the server's OpenAPI schema (/docs) is the reference.
 */

import type { TrackedPoint } from "../protocol";
import { accessHeaders } from "../viewer/access";

export interface Truth {
  kind: string;
  distance_m?: number;
  radius_m?: number;
}

export interface TrialMeta {
  trial_id: string;
  name: string;
  kind: string;
  status: string;
  phone_id: string | null;
  label: string;
  user_agent: string;
  tracker: string | null;
  created_ms: number | null;
  started_ms?: number;
  samples: number;
  duration_s: number | null;
  first_t: number | null;
  last_t: number | null;
  truth: Truth | null;
  has_truth?: boolean;
  calibration_id: string | null;
  hidden_intervals: [number, number][] | null;
  tags: string[] | null;
  format_version: number;
  source?: ImportSource;
}

/** What an imported trial's export said about itself (meta.source). */
export interface ImportSource {
  format: string;
  app: string | null;
  app_version: string | null;
  device: string | null;
  platform: string | null;
  samples: number;
  rate_hz: number;
  duration_s: number;
  sensors: string[];
  start_ms: number | null;
  files: string[];
  notes: string[];
}

export interface TrialList {
  trials: TrialMeta[];
  total: number;
  limit: number;
  offset: number;
}

export interface RunFigures {
  endpoint_m: [number, number, number];
  path_length_m: number;
  duration_s: number;
  endpoint_error_m: number | null;
  per_axis_error_pct: number[] | null;
}

export interface Run {
  trial_id: string;
  tracker: string;
  tracker_version: string;
  computed_ms: number;
  calibration_id: string | null;
  trajectory: {
    t: number[];
    p: [number, number, number][];
    q: [number, number, number, number][];
    rest: boolean[];
  };
  segments: {
    distance_m: number;
    distance_sigma_m?: number;
    start_s?: number;
    end_s?: number;
    /** Why the move has no reading (the tracker held the position): shown instead of a number. */
    unresolved?: string;
  }[];
  figures: RunFigures;
  /** What the trajectory is of (absent from runs stored before: the accelerometer). */
  point?: TrackedPoint;
  /** Where the heading came from, in words (absent from runs stored before). */
  heading?: string;
}

export interface TrackerInfo {
  name: string;
  description: string;
}

/** A failed request, with the server's own words when it gave some. */
export class ApiError extends Error {
  constructor(
    readonly status: number,
    message: string,
  ) {
    super(message);
  }
}

async function problem(response: Response): Promise<ApiError> {
  let detail = `${response.status} ${response.statusText}`;
  try {
    const body = (await response.json()) as { detail?: unknown };
    if (typeof body.detail === "string") detail = body.detail;
    else if (body.detail !== undefined) detail = JSON.stringify(body.detail);
  } catch {
    // not JSON: keep the status line
  }
  return new ApiError(response.status, detail);
}

/** fetch with the access key or viewer token the server asks for trial data. */
export function request(url: string, init: RequestInit = {}): Promise<Response> {
  return fetch(url, { ...init, headers: { ...accessHeaders(), ...(init.headers as Record<string, string> | undefined) } });
}

export async function getJson<T>(url: string, init?: RequestInit): Promise<T> {
  const response = await request(url, init);
  if (!response.ok) throw await problem(response);
  return (await response.json()) as T;
}

export interface TrialQuery {
  q?: string;
  device?: string;
  tracker?: string;
  kind?: string;
  status?: string;
  has_truth?: boolean | null;
  limit?: number;
  offset?: number;
}

export function listTrials(query: TrialQuery): Promise<TrialList> {
  const parameters = new URLSearchParams();
  for (const [key, value] of Object.entries(query)) {
    if (value === undefined || value === null || value === "") continue;
    parameters.set(key, String(value));
  }
  return getJson<TrialList>(`/api/trials?${parameters.toString()}`);
}

export function trialUrl(trialId: string, tail = ""): string {
  return `/api/trials/${encodeURIComponent(trialId)}${tail}`;
}

export async function trackers(): Promise<{ default: string; trackers: TrackerInfo[] }> {
  return getJson(`/api/trackers`);
}

/**
 * A tracker's run of a trial: the server computes it once per tracker version and serves the
 * stored one after that (POST answers both ways, and a missing run is no failed request).
 */
export function run(trialId: string, tracker: string): Promise<Run> {
  return rerun(trialId, tracker);
}

/** Compute (or fetch the stored) run of a tracker. */
export function rerun(trialId: string, tracker: string): Promise<Run> {
  return getJson<Run>(trialUrl(trialId, `/runs?tracker=${encodeURIComponent(tracker)}`), { method: "POST" });
}

export async function deleteTrial(trialId: string): Promise<void> {
  const response = await request(trialUrl(trialId), { method: "DELETE" });
  if (!response.ok && response.status !== 404) throw await problem(response);
}

/** The raw samples as stored (JSON lines: one batch a line). */
export async function samples(trialId: string): Promise<RawSample[]> {
  const response = await request(trialUrl(trialId, "/samples.jsonl"));
  if (!response.ok) throw await problem(response);
  const text = await response.text();
  const out: RawSample[] = [];
  for (const line of text.split("\n")) {
    if (!line.trim()) continue;
    const batch = JSON.parse(line) as { samples?: RawSample[] };
    for (const sample of batch.samples ?? []) out.push(sample);
  }
  return out;
}

export interface RawSample {
  t: number;
  a: [number, number, number];
  la?: [number, number, number] | null;
  w?: [number, number, number] | null;
  q?: [number, number, number, number] | null;
}

export function created(meta: TrialMeta): number | null {
  return meta.created_ms ?? meta.started_ms ?? null;
}

export function formatDate(ms: number | null): string {
  if (ms === null) return "–";
  const date = new Date(ms);
  const pad = (n: number): string => String(n).padStart(2, "0");
  return `${date.getFullYear()}-${pad(date.getMonth() + 1)}-${pad(date.getDate())} ${pad(date.getHours())}:${pad(date.getMinutes())}`;
}

export function truthText(meta: TrialMeta): string {
  const truth = meta.truth;
  if (truth === null || truth === undefined) return meta.has_truth ? "trajectory" : "–";
  if (truth.kind === "semicircle" && truth.radius_m !== undefined) return `semicircle r ${truth.radius_m} m`;
  if (truth.kind === "distance" && truth.distance_m !== undefined) return `distance ${truth.distance_m} m`;
  return truth.kind;
}

export function hasTruth(meta: TrialMeta): boolean {
  return (meta.truth !== null && meta.truth !== undefined) || meta.has_truth === true;
}

/** Show an error in an element (and not on the console: a failed request is the user's news). */
export function showError(where: HTMLElement, error: unknown): void {
  where.hidden = false;
  where.textContent = error instanceof Error ? error.message : String(error);
}
