import { describe, expect, it } from "vitest";
import { PathTrack } from "../src/viewer/path-track";
import { ViewerConnection, ViewerStore } from "../src/viewer/connection";

const line = (from: number, to: number, step: number, y = 0): number[][] => {
  const out: number[][] = [];
  for (let t = from; t <= to + 1e-9; t += step) out.push([t, t, y, 0]);
  return out;
};

describe("PathTrack corrections", () => {
  it("replaces every point from from_t on and keeps the ones before", () => {
    const track = new PathTrack("T");
    track.append(line(0, 4, 1), [true, false, false, false, false]);
    expect(track.length).toBeCloseTo(4);
    track.correct(2, [[2, 2, 1, 0], [3, 3, 1, 0], [3.5, 3.5, 1, 0]]);
    expect(track.count).toBe(5); // t 0, 1, then 2, 3, 3.5
    expect(Array.from(track.times.slice(0, 5))).toEqual([0, 1, 2, 3, 3.5]);
    expect(Array.from(track.corrected.slice(0, 5))).toEqual([0, 0, 1, 1, 1]);
    expect(track.point(2)).toEqual([2, 1, 0]);
    // length: 0→1 (1), 1→(2,1) (√2), then 1 and 0.5
    expect(track.length).toBeCloseTo(1 + Math.SQRT2 + 1 + 0.5, 6);
    // the replaced provisional points are kept for the faint line
    expect(track.replaced.count).toBe(3);
    expect(Array.from(track.replaced.times.slice(0, 3))).toEqual([2, 3, 4]);
    expect(track.corrections).toBe(1);
    // later provisional points append after the corrected ones
    track.append([[3.5, 9, 9, 9], [5, 5, 1, 0]]);
    expect(track.count).toBe(6);
    expect(track.corrected[5]).toBe(0);
  });

  it("marks the start of each rest", () => {
    const track = new PathTrack("T");
    track.append(line(0, 6, 1), [true, true, false, false, true, true, false]);
    expect(track.restStarts()).toEqual([0, 4]);
  });

  it("a correction before every point replaces them all", () => {
    const track = new PathTrack("T");
    track.append(line(1, 3, 1));
    track.correct(0, [[1, 0, 0, 0], [2, 0, 0, 1]]);
    expect(track.count).toBe(2);
    expect(track.length).toBeCloseTo(1);
  });
});

describe("ViewerConnection messages", () => {
  const pose = (t: number, extra: Record<string, unknown> = {}) =>
    JSON.stringify({
      type: "pose", phone_id: "P", trial_id: "T", tracker: "smoother", seq: 0, t, q: [1, 0, 0, 0],
      p: [t, 0, 0], v: [0, 0, 0], rest: false, path: [[t - 0.5, t - 0.5, 0, 0], [t, t, 0, 0]],
      rate_hz: 60, server_ms: 0, ...extra,
    });

  it("splices a correction into the phone's path and keeps the series for the plots", () => {
    const store = new ViewerStore();
    const connection = new ViewerConnection(store);
    const series = { t: [0.5, 1], a: [[0, 0, 9.8], [0, 0, 9.8]], a_world: [[0, 0, 0], [0, 0, 0]], w: [[0, 0, 0], [0, 0, 0]], v: [[0, 0, 0], [0, 0, 0]], rest: [true, false] };
    connection.receive(pose(1, { series }));
    connection.receive(pose(2));
    expect(store.tracks.get("P")?.count).toBe(4);
    expect(store.live.get("P")?.series.count).toBe(2);
    expect(Array.from(store.tracks.get("P")!.rest.slice(0, 2))).toEqual([1, 0]);
    connection.receive(JSON.stringify({ type: "correction", phone_id: "P", trial_id: "T", tracker: "smoother", from_t: 1, path: [[1, 1, 0.1, 0], [2, 2, 0.1, 0]] }));
    const track = store.tracks.get("P")!;
    expect(track.count).toBe(3);
    expect(track.corrections).toBe(1);
    // a correction of another trial is ignored
    connection.receive(JSON.stringify({ type: "correction", phone_id: "P", trial_id: "OLD", tracker: "s", from_t: 0, path: [] }));
    expect(track.count).toBe(3);
  });

  it("marks the points of a pose with a note uncertain, and keeps them so through a correction", () => {
    const store = new ViewerStore();
    const connection = new ViewerConnection(store);
    connection.receive(pose(1, { note: null }));
    connection.receive(pose(2, { note: "position held: no rest for 14 s" }));
    connection.receive(pose(3)); // an older server: no note, trusted
    const track = store.tracks.get("P")!;
    expect(Array.from(track.uncertain.slice(0, track.count))).toEqual([0, 0, 1, 1, 0, 0]);
    expect(track.uncertainCount).toBe(2);
    connection.receive(JSON.stringify({ type: "correction", phone_id: "P", trial_id: "T", tracker: "s", from_t: 1.5, path: [[1.5, 1.5, 0, 0], [2, 2, 0, 0], [2.5, 2, 0, 0], [3, 2, 0, 0]] }));
    expect(Array.from(track.uncertain.slice(0, track.count))).toEqual([0, 0, 1, 1, 0, 0]);
    expect(Array.from(track.corrected.slice(0, track.count))).toEqual([0, 0, 1, 1, 1, 1]);
  });

  it("keeps the sentence of an unresolved measurement", () => {
    const store = new ViewerStore();
    const connection = new ViewerConnection(store);
    connection.receive(pose(1));
    const move = { type: "measurement", phone_id: "P", trial_id: "T", index: 0, t_start: 0, t_end: 1, distance_m: 0, distance_sigma_m: 0.5, displacement_m: [0, 0, 0], path_length_m: 0 };
    connection.receive(JSON.stringify({ ...move, unresolved: "too far" }));
    connection.receive(JSON.stringify({ ...move, index: 1 }));
    const kept = store.live.get("P")!.measurements;
    expect(kept.map((m) => m.unresolved)).toEqual(["too far", undefined]);
  });

  it("keeps the pair code of the welcome", () => {
    const store = new ViewerStore();
    const connection = new ViewerConnection(store);
    connection.receive(JSON.stringify({ type: "viewer_welcome", viewer_token: "tok", pair_code: "ABC234", phone_url: "https://x/phone/?pair=ABC234", access: "paired" }));
    expect(store.welcome?.pair_code).toBe("ABC234");
    expect(store.welcome?.access).toBe("paired");
  });
});
