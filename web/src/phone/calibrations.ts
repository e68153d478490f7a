/**
 * The phone's calibrations: the current one kept in localStorage (so the page shows it offline),
 * the list and the choice on the server (GET /api/calibrations?device=…,
 * PUT /api/devices/{id}/calibration), and whether trials use one at all.
 */

import { parseServerMessage, type CalibrationSummary } from "../protocol";

/**
 * A CalibrationSummary from stored or REST JSON, checked by protocol.ts's own rules (the one place
 * that validates what the server sends): it is checked as a welcome's `calibration`.
 */
export function parseCalibration(value: unknown): CalibrationSummary {
  const parsed = parseServerMessage(
    JSON.stringify({
      type: "welcome",
      protocol: 1,
      phone_id: "-",
      trackers: [],
      tracker: "-",
      server_time_ms: 0,
      calibration: value,
    }),
  );
  if (!parsed.ok) throw new Error(parsed.error);
  if (parsed.message.type !== "welcome" || !parsed.message.calibration) {
    throw new Error("not a calibration");
  }
  return parsed.message.calibration;
}

export const CURRENT_KEY = "phonepose.calibration";
export const HISTORY_KEY = "phonepose.calibrations";
export const USE_KEY = "phonepose.use_calibration"; // "none" to record without calibration
const HISTORY_LIMIT = 20;

function storage(): Storage | null {
  try {
    return window.localStorage;
  } catch {
    return null;
  }
}

function readJson(key: string): unknown {
  try {
    const text = storage()?.getItem(key);
    return text ? (JSON.parse(text) as unknown) : null;
  } catch {
    return null;
  }
}

function writeJson(key: string, value: unknown): void {
  try {
    if (value === null) storage()?.removeItem(key);
    else storage()?.setItem(key, JSON.stringify(value));
  } catch {
    // Storage full or blocked: the server still has it.
  }
}

export function loadCurrent(): CalibrationSummary | null {
  const value = readJson(CURRENT_KEY);
  if (value === null) return null;
  try {
    return parseCalibration(value);
  } catch {
    return null;
  }
}

export function loadHistory(): CalibrationSummary[] {
  const value = readJson(HISTORY_KEY);
  if (!Array.isArray(value)) return [];
  const found: CalibrationSummary[] = [];
  for (const item of value) {
    try {
      found.push(parseCalibration(item));
    } catch {
      // skip a malformed entry
    }
  }
  return found;
}

/** Makes `summary` the current one here, and remembers it in the history (newest first). */
export function storeCurrent(summary: CalibrationSummary | null): void {
  writeJson(CURRENT_KEY, summary);
  if (summary === null) return;
  const history = loadHistory().filter((item) => item.calibration_id !== summary.calibration_id);
  history.unshift(summary);
  writeJson(HISTORY_KEY, history.slice(0, HISTORY_LIMIT));
}

/** Whether trials ask for the device's current calibration (true) or for none. */
export function loadUseCalibration(): boolean {
  try {
    return storage()?.getItem(USE_KEY) !== "none";
  } catch {
    return true;
  }
}

export function storeUseCalibration(use: boolean): void {
  try {
    if (use) storage()?.removeItem(USE_KEY);
    else storage()?.setItem(USE_KEY, "none");
  } catch {
    // not kept over a reload
  }
}

/** The REST headers of a phone: its device token (from welcome) lets it see its own calibrations. */
function headers(deviceToken: string | null): Record<string, string> {
  return deviceToken ? { "X-Phonepose-Device": deviceToken } : {};
}

/** The server's calibrations of a device, newest first; throws with a plain message. */
export async function fetchCalibrations(
  deviceId: string,
  deviceToken: string | null,
): Promise<CalibrationSummary[]> {
  const response = await fetch(`/api/calibrations?device=${encodeURIComponent(deviceId)}`, {
    headers: headers(deviceToken),
  });
  if (!response.ok) throw new Error(`the server answered ${response.status}`);
  const body = (await response.json()) as { calibrations?: unknown };
  if (!Array.isArray(body.calibrations)) throw new Error("the server sent no list");
  const found: CalibrationSummary[] = [];
  for (const item of body.calibrations) {
    try {
      found.push(parseCalibration(item));
    } catch {
      // skip
    }
  }
  return found.sort((a, b) => b.created_ms - a.created_ms);
}

/** Makes an old calibration the device's current one on the server. */
export async function chooseCalibration(
  deviceId: string,
  calibrationId: string,
  deviceToken: string | null,
): Promise<void> {
  const response = await fetch(`/api/devices/${encodeURIComponent(deviceId)}/calibration`, {
    method: "PUT",
    headers: { "content-type": "application/json", ...headers(deviceToken) },
    body: JSON.stringify({ calibration_id: calibrationId }),
  });
  if (!response.ok) throw new Error(`the server answered ${response.status}`);
}

export function describeCalibration(summary: CalibrationSummary): string {
  const when = new Date(summary.created_ms).toLocaleString();
  const method = summary.method.replace(/_/g, "-");
  return `${summary.verdict} · ${method} · ${when}`;
}
