/**
 * The last N seconds of a phone's per-sample series, for the live plots.
 *
 * A ring buffer of columns (time, device acceleration, world acceleration, angular rate,
 * velocity, rest) fed from the pose messages' `series`; {@link SeriesBuffer.window} copies the
 * samples of the last `seconds` into uPlot's column layout, times relative to the newest sample
 * (≤ 0 s). Pure data: no DOM.
 */

/** pose.series on the wire (see the team contract): one entry per sample of the batch. */
export interface PoseSeries {
  t: number[];
  /** m/s², device frame, including gravity */
  a: number[][];
  /** m/s², start frame, gravity removed */
  a_world: number[][];
  /** rad/s, device frame */
  w: number[][];
  /** m/s, start frame */
  v: number[][];
  rest: boolean[];
}

/** Column order of the buffer (and of {@link SeriesBuffer.window}'s result after time). */
export const SERIES_COLUMNS = [
  "ax", "ay", "az",
  "awx", "awy", "awz",
  "wx", "wy", "wz",
  "vx", "vy", "vz",
  "rest",
] as const;
const VALUES = SERIES_COLUMNS.length;

export class SeriesBuffer {
  private readonly capacity: number;
  private readonly times: Float64Array;
  private readonly values: Float64Array; // capacity × VALUES
  private start = 0; // index of the oldest sample
  count = 0;

  constructor(capacity = 6000) {
    this.capacity = capacity;
    this.times = new Float64Array(capacity);
    this.values = new Float64Array(capacity * VALUES);
  }

  clear(): void {
    this.start = 0;
    this.count = 0;
  }

  get newestTime(): number {
    if (this.count === 0) return Number.NaN;
    return this.times[(this.start + this.count - 1) % this.capacity] ?? Number.NaN;
  }

  /** Append a batch's series; samples not later than the newest are skipped. */
  push(series: PoseSeries): void {
    for (let k = 0; k < series.t.length; k += 1) {
      const t = series.t[k];
      if (t === undefined || !(t > (this.count ? this.newestTime : -Infinity))) continue;
      const index = this.count < this.capacity ? (this.start + this.count) % this.capacity : this.start;
      if (this.count < this.capacity) this.count += 1;
      else this.start = (this.start + 1) % this.capacity; // full: drop the oldest
      this.times[index] = t;
      const row = index * VALUES;
      const triples = [series.a[k], series.a_world[k], series.w[k], series.v[k]];
      triples.forEach((triple, j) => {
        for (let axis = 0; axis < 3; axis += 1) {
          const value = triple?.[axis];
          this.values[row + j * 3 + axis] = typeof value === "number" ? value : Number.NaN;
        }
      });
      this.values[row + 12] = series.rest[k] ? 1 : 0;
    }
  }

  /**
   * uPlot data of the last `seconds`: [t − newest (s), then one array per {@link SERIES_COLUMNS}].
   * NaN values (a missing gyroscope) become null, which uPlot draws as a gap.
   */
  window(seconds: number): (number | null)[][] {
    const newest = this.newestTime;
    const out: (number | null)[][] = Array.from({ length: VALUES + 1 }, () => []);
    if (this.count === 0) return out;
    let first = 0;
    while (first < this.count) {
      const t = this.times[(this.start + first) % this.capacity] ?? 0;
      if (t >= newest - seconds) break;
      first += 1;
    }
    for (let k = first; k < this.count; k += 1) {
      const index = (this.start + k) % this.capacity;
      out[0]?.push((this.times[index] ?? 0) - newest);
      for (let j = 0; j < VALUES; j += 1) {
        const value = this.values[index * VALUES + j] ?? Number.NaN;
        out[j + 1]?.push(Number.isFinite(value) ? value : null);
      }
    }
    return out;
  }
}

/** Checks pose.series from the wire; null when absent or malformed (the plots then stay empty). */
export function parseSeries(value: unknown): PoseSeries | null {
  if (typeof value !== "object" || value === null) return null;
  const data = value as Record<string, unknown>;
  const t = data["t"];
  if (!Array.isArray(t) || !t.every((x) => typeof x === "number" && Number.isFinite(x))) return null;
  const n = t.length;
  const triples = (key: string): number[][] | null => {
    const list = data[key];
    if (list === undefined || list === null) return Array.from({ length: n }, () => [NaN, NaN, NaN]);
    if (!Array.isArray(list) || list.length !== n) return null;
    return list.map((row: unknown) =>
      Array.isArray(row) && row.length === 3
        ? row.map((x: unknown) => (typeof x === "number" ? x : Number.NaN))
        : [NaN, NaN, NaN],
    );
  };
  const a = triples("a");
  const aWorld = triples("a_world");
  const w = triples("w");
  const v = triples("v");
  const restList = data["rest"];
  const rest =
    Array.isArray(restList) && restList.length === n
      ? restList.map((x: unknown) => x === true)
      : Array.from({ length: n }, () => false);
  if (a === null || aWorld === null || w === null || v === null) return null;
  return { t: t as number[], a, a_world: aWorld, w, v, rest };
}
