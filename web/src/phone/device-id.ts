/**
 * The phone's identity: its device id, made once, and the device token the server's first welcome
 * gave it, both kept in localStorage. The id is [A-Za-z0-9_-]{1,64} as hello requires and is not a
 * secret (viewers show it); the token is the phone's credential, sent only in hello and in the
 * phone's own calibration requests, never shown.
 */

import { DEVICE_ID_PATTERN } from "./messages";

export const DEVICE_ID_STORAGE_KEY = "phonepose.device_id";
/** `{"device_id": …, "token": …}`: a token is kept with the id it belongs to. */
export const DEVICE_TOKEN_STORAGE_KEY = "phonepose.device_token";

export interface DeviceIdentity {
  deviceId: string;
  /** null until a welcome gives one (a new device), or when it was lost. */
  deviceToken: string | null;
}

/** A random id from crypto.randomUUID (hex and dashes) or, outside secure contexts, random bytes. */
export function makeDeviceId(): string {
  if (typeof crypto.randomUUID === "function") return crypto.randomUUID();
  const bytes = crypto.getRandomValues(new Uint8Array(16));
  return Array.from(bytes, (byte) => byte.toString(16).padStart(2, "0")).join("");
}

/** The stored id, or a new one stored now; works (unstored) where localStorage is blocked. */
export function loadDeviceId(storage: Storage | null = safeLocalStorage()): string {
  try {
    const stored = storage?.getItem(DEVICE_ID_STORAGE_KEY);
    if (stored && DEVICE_ID_PATTERN.test(stored)) return stored;
  } catch {
    // Private browsing can throw on access; fall through to a fresh id.
  }
  const id = makeDeviceId();
  try {
    storage?.setItem(DEVICE_ID_STORAGE_KEY, id);
  } catch {
    // Not stored: the phone gets a new id after a reload, which the server tolerates.
  }
  return id;
}

/** The stored id and, when it was kept for that id, its token. */
export function loadDeviceIdentity(storage: Storage | null = safeLocalStorage()): DeviceIdentity {
  const deviceId = loadDeviceId(storage);
  let deviceToken: string | null = null;
  try {
    const stored: unknown = JSON.parse(storage?.getItem(DEVICE_TOKEN_STORAGE_KEY) ?? "null");
    if (typeof stored === "object" && stored !== null) {
      const { device_id: id, token } = stored as Record<string, unknown>;
      if (id === deviceId && typeof token === "string" && token !== "") deviceToken = token;
    }
  } catch {
    // Unreadable: no token; the server then treats the phone as a new device if it knows the id.
  }
  return { deviceId, deviceToken };
}

/** Keeps an identity (a token the welcome gave, or a new device after a refused token). */
export function storeDeviceIdentity(
  identity: DeviceIdentity,
  storage: Storage | null = safeLocalStorage(),
): void {
  try {
    storage?.setItem(DEVICE_ID_STORAGE_KEY, identity.deviceId);
    if (identity.deviceToken === null) storage?.removeItem(DEVICE_TOKEN_STORAGE_KEY);
    else {
      const kept = { device_id: identity.deviceId, token: identity.deviceToken };
      storage?.setItem(DEVICE_TOKEN_STORAGE_KEY, JSON.stringify(kept));
    }
  } catch {
    // Not stored: after a reload the phone starts as a new device; nothing recorded is lost.
  }
}

function safeLocalStorage(): Storage | null {
  try {
    return window.localStorage;
  } catch {
    return null;
  }
}
