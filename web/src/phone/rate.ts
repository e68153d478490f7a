/**
 * Sample rate measured from the events' own timestamps over a sliding window.
 *
 * Browsers do not deliver a fixed rate (Chromium asks for 60 Hz and gets 29–60 Hz under load), and
 * `DeviceMotionEvent.interval` is a constant, so the rate comes from the timestamps themselves.
 */

export const DEFAULT_RATE_WINDOW = 2.0; // s

export class RateMeter {
  readonly windowSeconds: number; // s
  private readonly times: number[] = []; // s, oldest first

  constructor(windowSeconds: number = DEFAULT_RATE_WINDOW) {
    this.windowSeconds = windowSeconds;
  }

  /** Adds an event time t (s). */
  add(t: number): void {
    this.times.push(t);
    while (this.times.length > 2 && t - (this.times[0] ?? t) > this.windowSeconds) {
      this.times.shift();
    }
  }

  /**
   * ms, the standard deviation of the intervals between events in the window (0 until three
   * events): how unevenly the browser delivers them. Real phones show tens of ms.
   */
  get jitterMs(): number {
    const count = this.times.length - 1;
    if (count < 2) return 0;
    let sum = 0;
    for (let i = 1; i <= count; i += 1) sum += (this.times[i] ?? 0) - (this.times[i - 1] ?? 0);
    const mean = sum / count;
    let variance = 0;
    for (let i = 1; i <= count; i += 1) {
      const d = (this.times[i] ?? 0) - (this.times[i - 1] ?? 0) - mean;
      variance += (d * d) / count;
    }
    return Math.sqrt(variance) * 1000;
  }

  /** s covered by the window's events. */
  get spanSeconds(): number {
    const first = this.times[0];
    const last = this.times[this.times.length - 1];
    return first === undefined || last === undefined ? 0 : last - first;
  }

  /** ms, the longest interval between events in the window. */
  get maxGapMs(): number {
    let gap = 0;
    for (let i = 1; i < this.times.length; i += 1) {
      gap = Math.max(gap, (this.times[i] ?? 0) - (this.times[i - 1] ?? 0));
    }
    return gap * 1000;
  }

  /** s, time of the latest event; -Infinity before any. */
  get lastTime(): number {
    return this.times[this.times.length - 1] ?? -Infinity;
  }

  /** Hz: events per second over the window, 0 until two events are in it. */
  get rateHz(): number {
    const first = this.times[0];
    const last = this.times[this.times.length - 1];
    if (first === undefined || last === undefined || last <= first) return 0;
    return (this.times.length - 1) / (last - first);
  }
}

export const LOW_RATE_HZ = 30; // below this the page warns: fast moves are undersampled
export const EVENTS_STOPPED_S = 0.5; // s without an event while recording: "events stopped"

export type RateWarning = "stopped" | "low" | null;

/** The timing warning to show, from the meter at time `now` (s, event clock). */
export function rateWarning(meter: RateMeter, now: number, recording: boolean): RateWarning {
  if (!recording || meter.lastTime === -Infinity) return null;
  if (now - meter.lastTime > EVENTS_STOPPED_S) return "stopped";
  // Judge the rate only once the window holds a second of events.
  if (meter.rateHz > 0 && meter.rateHz < LOW_RATE_HZ && meter.spanSeconds >= 1) return "low";
  return null;
}
