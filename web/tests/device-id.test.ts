/** The phone's identity in localStorage: the token is kept with the id it belongs to. */
import { describe, expect, it } from "vitest";
import {
  DEVICE_ID_STORAGE_KEY,
  DEVICE_TOKEN_STORAGE_KEY,
  loadDeviceIdentity,
  storeDeviceIdentity,
} from "../src/phone/device-id";

/** localStorage's interface over a Map. */
class MemoryStorage implements Storage {
  private readonly items = new Map<string, string>();
  get length(): number {
    return this.items.size;
  }
  clear(): void {
    this.items.clear();
  }
  getItem(key: string): string | null {
    return this.items.get(key) ?? null;
  }
  key(index: number): string | null {
    return [...this.items.keys()][index] ?? null;
  }
  removeItem(key: string): void {
    this.items.delete(key);
  }
  setItem(key: string, value: string): void {
    this.items.set(key, value);
  }
}

describe("the device identity", () => {
  it("a new phone has an id and no token; the token the welcome gave comes back after a reload", () => {
    const storage = new MemoryStorage();
    const first = loadDeviceIdentity(storage);
    expect(first.deviceToken).toBeNull();
    storeDeviceIdentity({ ...first, deviceToken: "token-1" }, storage);
    expect(loadDeviceIdentity(storage)).toEqual({ deviceId: first.deviceId, deviceToken: "token-1" });
  });

  it("a token kept for another id, or unreadable, is not used", () => {
    const storage = new MemoryStorage();
    storage.setItem(DEVICE_ID_STORAGE_KEY, "dev-2");
    storage.setItem(DEVICE_TOKEN_STORAGE_KEY, JSON.stringify({ device_id: "dev-1", token: "token-1" }));
    expect(loadDeviceIdentity(storage)).toEqual({ deviceId: "dev-2", deviceToken: null });
    storage.setItem(DEVICE_TOKEN_STORAGE_KEY, "{not json");
    expect(loadDeviceIdentity(storage).deviceToken).toBeNull();
  });

  it("a new device forgets the old token", () => {
    const storage = new MemoryStorage();
    storeDeviceIdentity({ deviceId: "dev-1", deviceToken: "token-1" }, storage);
    storeDeviceIdentity({ deviceId: "dev-2", deviceToken: null }, storage);
    expect(loadDeviceIdentity(storage)).toEqual({ deviceId: "dev-2", deviceToken: null });
    expect(storage.getItem(DEVICE_TOKEN_STORAGE_KEY)).toBeNull();
  });
});
