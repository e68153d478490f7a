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

  /** Hz: events per second over the window, 0 until two events are in it. */
  get rateHz(): number {
    const first = this.times[0];
    const last = this.times[this.times.length - 1];
    if (first === undefined || last === undefined || last <= first) return 0;
    return (this.times.length - 1) / (last - first);
  }
}
