import { describe, expect, it } from "vitest";
import { PathTrack } from "../src/viewer/path-track";
import { ViewerStore } from "../src/viewer/connection";
import type { PoseMessage } from "../src/protocol";

describe("PathTrack", () => {
  it("sums segment lengths and grows past its capacity", () => {
    const track = new PathTrack("T1", 2);
    const points = Array.from({ length: 101 }, (_, i) => [i * 0.01, i * 0.03, i * 0.04, 0]);
    track.append(points);
    expect(track.count).toBe(101);
    expect(track.length).toBeCloseTo(100 * 0.05, 5);
    expect(track.positions.length).toBeGreaterThanOrEqual(101 * 3);
    expect(track.positions[300]).toBeCloseTo(3);
  });

  it("skips points that are not later than the last one", () => {
    const track = new PathTrack();
    track.append([[1, 0, 0, 0], [1, 5, 5, 5], [0.5, 5, 5, 5], [2, 1, 0, 0]]);
    expect(track.count).toBe(2);
    expect(track.length).toBeCloseTo(1);
  });
});

describe("ViewerStore", () => {
  const pose = (phone: string, trial: string, t: number): PoseMessage => ({
    type: "pose", phone_id: phone, trial_id: trial, tracker: "seed", seq: 0, t, q: [1, 0, 0, 0],
    p: [t, 0, 0], v: [0, 0, 0], rest: false, path: [[t, t, 0, 0]], rate_hz: 60, server_ms: 0, note: null,
  });
  const info = (phone_id: string, connected: boolean) => ({
    phone_id, label: "", user_agent: "", connected, trial_id: null, tracker: null, rate_hz: null, samples: 0,
  });

  it("auto-chooses the first connected phone and keeps the user's choice", () => {
    const store = new ViewerStore();
    store.setPhones([info("a", false), info("b", true), info("c", true)]);
    expect(store.selected).toBe("b");
    store.choose("c");
    store.setPhones([info("a", true), info("b", true), info("c", false)]);
    expect(store.selected).toBe("c");
    store.setPhones([info("a", true)]);
    expect(store.selected).toBe("a");
  });

  it("starts a new path when the trial changes", () => {
    const store = new ViewerStore();
    store.addPose(pose("a", "T1", 1));
    store.addPose(pose("a", "T1", 2));
    expect(store.tracks.get("a")?.count).toBe(2);
    store.addPose(pose("a", "T2", 3));
    expect(store.tracks.get("a")?.count).toBe(1);
  });
});
