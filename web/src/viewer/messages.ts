/**
 * Server → viewer messages of the team contract that web/src/protocol.ts does not parse yet
 * (`viewer_welcome`, `correction`, `measurement`, and `pose.series`). Defined here, checked
 * here, for the viewer only; when protocol.ts gains them these can go.
 */

import { parseSeries, type PoseSeries } from "./plot-buffer";

export interface ViewerWelcome {
  type: "viewer_welcome";
  viewer_token: string;
  /** 6 characters, A–Z and 2–9. */
  pair_code: string;
  /** The phone page's address with ?pair=CODE (what the QR code holds). */
  phone_url: string;
  access: "paired" | "all";
}

export interface Correction {
  type: "correction";
  phone_id: string;
  trial_id: string;
  tracker: string;
  /** s, phone clock: every provisional point with t >= from_t is replaced. */
  from_t: number;
  path: [number, number, number, number][];
}

export interface Measurement {
  type: "measurement";
  phone_id: string;
  trial_id: string;
  index: number;
  t_start: number;
  t_end: number;
  distance_m: number;
  distance_sigma_m: number | null;
  displacement_m: [number, number, number];
  path_length_m: number;
  /** Why the move has no reading (the tracker held the position): shown instead of a number. */
  unresolved?: string;
}

export type ViewerExtra = ViewerWelcome | Correction | Measurement;

type Json = Record<string, unknown>;

const finite = (value: unknown): value is number =>
  typeof value === "number" && Number.isFinite(value);

function points(value: unknown): [number, number, number, number][] | null {
  if (!Array.isArray(value)) return null;
  const out: [number, number, number, number][] = [];
  for (const point of value) {
    if (!Array.isArray(point) || point.length !== 4 || !point.every(finite)) return null;
    out.push(point as [number, number, number, number]);
  }
  return out;
}

/** A contract message protocol.ts does not know, checked; null if it is not one or malformed. */
export function parseViewerExtra(data: Json): ViewerExtra | null {
  switch (data["type"]) {
    case "viewer_welcome": {
      const { viewer_token, pair_code, phone_url, access } = data;
      if (typeof viewer_token !== "string" || typeof pair_code !== "string") return null;
      return {
        type: "viewer_welcome",
        viewer_token,
        pair_code,
        phone_url: typeof phone_url === "string" ? phone_url : "",
        access: access === "all" ? "all" : "paired",
      };
    }
    case "correction": {
      const path = points(data["path"]);
      const { phone_id, trial_id, tracker, from_t } = data;
      if (path === null || typeof phone_id !== "string" || !finite(from_t)) return null;
      return {
        type: "correction",
        phone_id,
        trial_id: typeof trial_id === "string" ? trial_id : "",
        tracker: typeof tracker === "string" ? tracker : "",
        from_t,
        path,
      };
    }
    case "measurement": {
      const { phone_id, trial_id, index, t_start, t_end, distance_m, path_length_m } = data;
      const displacement = data["displacement_m"];
      if (typeof phone_id !== "string" || !finite(distance_m)) return null;
      return {
        type: "measurement",
        phone_id,
        trial_id: typeof trial_id === "string" ? trial_id : "",
        index: finite(index) ? index : 0,
        t_start: finite(t_start) ? t_start : 0,
        t_end: finite(t_end) ? t_end : 0,
        distance_m,
        distance_sigma_m: finite(data["distance_sigma_m"]) ? (data["distance_sigma_m"] as number) : null,
        displacement_m:
          Array.isArray(displacement) && displacement.length === 3 && displacement.every(finite)
            ? (displacement as [number, number, number])
            : [0, 0, 0],
        path_length_m: finite(path_length_m) ? path_length_m : 0,
        ...(typeof data["unresolved"] === "string" ? { unresolved: data["unresolved"] } : {}),
      };
    }
    default:
      return null;
  }
}

/** pose.series of a raw pose message, checked (null when absent). */
export function seriesOf(data: Json): PoseSeries | null {
  return parseSeries(data["series"]);
}
