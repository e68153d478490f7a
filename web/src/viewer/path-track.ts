/**
 * The positions a phone has been at in one trial (start frame, m), in a growing Float32Array
 * that a THREE.Line can draw without copying. Pure data: no three.js here.
 */

const INITIAL_CAPACITY = 4096; // points; doubles when full

export class PathTrack {
  trialId: string | null;
  /** x, y, z per point, m, start frame; only the first 3·count values are used. */
  positions: Float32Array;
  /** Points stored. */
  count = 0;
  /** m, sum of the segment lengths. */
  length = 0;
  /** s, time of the last point (phone clock). */
  private lastTime = -Infinity;

  constructor(trialId: string | null = null, capacity: number = INITIAL_CAPACITY) {
    this.trialId = trialId;
    this.positions = new Float32Array(Math.max(2, capacity) * 3);
  }

  /** Forget every point (a new trial). */
  reset(trialId: string | null): void {
    this.trialId = trialId;
    this.count = 0;
    this.length = 0;
    this.lastTime = -Infinity;
  }

  /** Appends [t, x, y, z] points; those not later than the last one are skipped. */
  append(points: readonly (readonly number[])[]): void {
    for (const point of points) {
      const [t, x, y, z] = point;
      if (t === undefined || x === undefined || y === undefined || z === undefined) continue;
      if (!(t > this.lastTime)) continue;
      this.lastTime = t;
      this.push(x, y, z);
    }
  }

  private push(x: number, y: number, z: number): void {
    if ((this.count + 1) * 3 > this.positions.length) {
      // A new, larger array: the line notices the new object and rebuilds its buffer.
      const grown = new Float32Array(this.positions.length * 2);
      grown.set(this.positions);
      this.positions = grown;
    }
    const offset = this.count * 3;
    if (this.count > 0) {
      const dx = x - (this.positions[offset - 3] ?? x);
      const dy = y - (this.positions[offset - 2] ?? y);
      const dz = z - (this.positions[offset - 1] ?? z);
      this.length += Math.hypot(dx, dy, dz);
    }
    this.positions[offset] = x;
    this.positions[offset + 1] = y;
    this.positions[offset + 2] = z;
    this.count += 1;
  }
}
