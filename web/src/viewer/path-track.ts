/**
 * The positions a phone has been at in one trial (start frame, m), in a growing Float32Array
 * that a THREE.Line can draw without copying. Pure data: no three.js here.
 *
 * Each point also keeps its time (s, phone clock), whether the tracker had the phone at rest,
 * and whether it is provisional (live, as streamed) or corrected (a `correction` message
 * replaced it after the next rest). A correction splices: every point with t >= from_t is
 * replaced by the corrected points; the replaced provisional points move to {@link replaced},
 * so the viewer can still show what was corrected (faintly). A point is *uncertain* when the pose
 * that brought it carried a note (the tracker held or doubted the position): drawn as uncertain.
 */

const INITIAL_CAPACITY = 4096; // points; doubles when full

/** [t (s), x, y, z (m)] as on the wire. */
export type PathPoint = readonly number[];

/** Growing columns of points: positions for the GPU, the rest per point in plain arrays. */
class PointColumns {
  /** x, y, z per point, m; only the first 3·count values are used. */
  positions: Float32Array;
  /** s, phone clock. */
  times: Float64Array;
  /** m, path length from the first point to this one. */
  cumulative: Float64Array;
  /** 1: the tracker had the phone at rest. */
  rest: Uint8Array;
  /** 1: a correction wrote this point. */
  corrected: Uint8Array;
  /** 1: the tracker held or doubted the position (its pose had a note). */
  uncertain: Uint8Array;
  count = 0;

  constructor(capacity: number) {
    const size = Math.max(2, capacity);
    this.positions = new Float32Array(size * 3);
    this.times = new Float64Array(size);
    this.cumulative = new Float64Array(size);
    this.rest = new Uint8Array(size);
    this.corrected = new Uint8Array(size);
    this.uncertain = new Uint8Array(size);
  }

  get lastTime(): number {
    return this.count > 0 ? (this.times[this.count - 1] ?? -Infinity) : -Infinity;
  }

  push(
    t: number,
    x: number,
    y: number,
    z: number,
    rest: boolean,
    corrected: boolean,
    uncertain = false,
  ): void {
    if (this.count + 1 > this.times.length) this.grow();
    const offset = this.count * 3;
    let length = 0;
    if (this.count > 0) {
      const dx = x - (this.positions[offset - 3] ?? x);
      const dy = y - (this.positions[offset - 2] ?? y);
      const dz = z - (this.positions[offset - 1] ?? z);
      length = (this.cumulative[this.count - 1] ?? 0) + Math.hypot(dx, dy, dz);
    }
    this.positions[offset] = x;
    this.positions[offset + 1] = y;
    this.positions[offset + 2] = z;
    this.times[this.count] = t;
    this.cumulative[this.count] = length;
    this.rest[this.count] = rest ? 1 : 0;
    this.corrected[this.count] = corrected ? 1 : 0;
    this.uncertain[this.count] = uncertain ? 1 : 0;
    this.count += 1;
  }

  /** Index of the first point with time >= t (count if none). */
  firstAtOrAfter(t: number): number {
    let low = 0;
    let high = this.count;
    while (low < high) {
      const middle = (low + high) >> 1;
      if ((this.times[middle] ?? Infinity) < t) low = middle + 1;
      else high = middle;
    }
    return low;
  }

  get length(): number {
    return this.count > 0 ? (this.cumulative[this.count - 1] ?? 0) : 0;
  }

  private grow(): void {
    // New, larger arrays: the line notices the new object and rebuilds its buffer.
    const size = this.times.length * 2;
    const positions = new Float32Array(size * 3);
    positions.set(this.positions);
    this.positions = positions;
    const times = new Float64Array(size);
    times.set(this.times);
    this.times = times;
    const cumulative = new Float64Array(size);
    cumulative.set(this.cumulative);
    this.cumulative = cumulative;
    const rest = new Uint8Array(size);
    rest.set(this.rest);
    this.rest = rest;
    const corrected = new Uint8Array(size);
    corrected.set(this.corrected);
    this.corrected = corrected;
    const uncertain = new Uint8Array(size);
    uncertain.set(this.uncertain);
    this.uncertain = uncertain;
  }
}

export class PathTrack {
  trialId: string | null;
  private readonly points: PointColumns;
  /** Provisional points a correction replaced (drawn faintly), in time order. */
  readonly replaced: PointColumns;
  /** Bumped by every change that is not a plain append (a correction, a reset). */
  revision = 0;
  /** Corrections applied in this trial. */
  corrections = 0;

  constructor(trialId: string | null = null, capacity: number = INITIAL_CAPACITY) {
    this.trialId = trialId;
    this.points = new PointColumns(capacity);
    this.replaced = new PointColumns(Math.min(capacity, 256));
  }

  /** x, y, z per point (m); only the first 3·count values are used. */
  get positions(): Float32Array {
    return this.points.positions;
  }
  get times(): Float64Array {
    return this.points.times;
  }
  get rest(): Uint8Array {
    return this.points.rest;
  }
  get corrected(): Uint8Array {
    return this.points.corrected;
  }
  get uncertain(): Uint8Array {
    return this.points.uncertain;
  }
  /** Points drawn as uncertain (a loop over the track: for tests and panels, not per frame). */
  get uncertainCount(): number {
    let count = 0;
    for (let index = 0; index < this.points.count; index += 1) count += this.points.uncertain[index] ?? 0;
    return count;
  }
  get count(): number {
    return this.points.count;
  }
  /** m, sum of the segment lengths. */
  get length(): number {
    return this.points.length;
  }
  get lastTime(): number {
    return this.points.lastTime;
  }

  /** Forget every point (a new trial). */
  reset(trialId: string | null): void {
    this.trialId = trialId;
    this.points.count = 0;
    this.replaced.count = 0;
    this.corrections = 0;
    this.revision += 1;
  }

  /**
   * Appends provisional [t, x, y, z] points; those not later than the last one are skipped.
   * `rest` gives each point's rest flag (same length as points) or one flag for all;
   * `corrected` marks them final (a stored run, drawn like a corrected path); `uncertain` marks
   * them held or doubted (the pose carried a note).
   */
  append(
    points: readonly PathPoint[],
    rest: readonly boolean[] | boolean = false,
    corrected = false,
    uncertain = false,
  ): void {
    points.forEach((point, index) => {
      const [t, x, y, z] = point;
      if (t === undefined || x === undefined || y === undefined || z === undefined) return;
      if (!(t > this.points.lastTime)) return;
      const still = typeof rest === "boolean" ? rest : (rest[index] ?? false);
      this.points.push(t, x, y, z, still, corrected, uncertain);
    });
  }

  /**
   * A correction: every point with t >= fromT is replaced by `points` (marked corrected).
   * The rest and uncertain flags of the replaced points are kept for the corrected points at the
   * same times (nearest earlier replaced point), since the correction carries positions only: a
   * held move stays held when it is revised.
   */
  correct(fromT: number, points: readonly PathPoint[]): void {
    const first = this.points.firstAtOrAfter(fromT);
    const oldTimes = this.points.times.slice(first, this.points.count);
    const oldRest = this.points.rest.slice(first, this.points.count);
    const oldUncertain = this.points.uncertain.slice(first, this.points.count);
    for (let index = first; index < this.points.count; index += 1) {
      if (this.points.corrected[index] === 1) continue; // a second correction of the same move
      const offset = index * 3;
      const t = this.points.times[index] ?? 0;
      if (!(t > this.replaced.lastTime)) continue;
      this.replaced.push(
        t,
        this.points.positions[offset] ?? 0,
        this.points.positions[offset + 1] ?? 0,
        this.points.positions[offset + 2] ?? 0,
        this.points.rest[index] === 1,
        false,
      );
    }
    this.points.count = first;
    let cursor = 0;
    for (const point of points) {
      const [t, x, y, z] = point;
      if (t === undefined || x === undefined || y === undefined || z === undefined) continue;
      if (!(t > this.points.lastTime)) continue;
      while (cursor + 1 < oldTimes.length && (oldTimes[cursor + 1] ?? Infinity) <= t) cursor += 1;
      const known = oldTimes.length > 0 && (oldTimes[cursor] ?? Infinity) <= t;
      const still = known && oldRest[cursor] === 1;
      const doubted = known && oldUncertain[cursor] === 1;
      this.points.push(t, x, y, z, still, true, doubted);
    }
    this.corrections += 1;
    this.revision += 1;
  }

  /** Indices of the first point of each rest (a run of rest flags), for markers. */
  restStarts(): number[] {
    const out: number[] = [];
    for (let index = 0; index < this.points.count; index += 1) {
      if (this.points.rest[index] === 1 && (index === 0 || this.points.rest[index - 1] !== 1)) {
        out.push(index);
      }
    }
    return out;
  }

  /** The point at index as [x, y, z]. */
  point(index: number): [number, number, number] {
    const offset = index * 3;
    return [
      this.points.positions[offset] ?? 0,
      this.points.positions[offset + 1] ?? 0,
      this.points.positions[offset + 2] ?? 0,
    ];
  }
}
