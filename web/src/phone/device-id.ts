/**
 * The phone's device id: made once, kept in localStorage, [A-Za-z0-9_-]{1,64} as hello requires.
 */

import { DEVICE_ID_PATTERN } from "./messages";

export const DEVICE_ID_STORAGE_KEY = "phonepose.device_id";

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

function safeLocalStorage(): Storage | null {
  try {
    return window.localStorage;
  } catch {
    return null;
  }
}
