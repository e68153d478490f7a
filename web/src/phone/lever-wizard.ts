/**
 * "Find the sensor", the calibration wizard's optional lever-arm step, without the DOM.
 *
 * The phone lies flat, screen up, on a table. It rests, is turned back and forth about its
 * bottom-left corner (a fingertip holds the corner down), rests, and is turned about its
 * bottom-right corner. The page checks the motion (flat: gravity within MAX_TILT_DEG of the
 * screen's normal; turning: about the screen's normal) and counts the degrees turned about each
 * corner. The samples stream as one trial of kind "lever_arm"; the server fits where the
 * accelerometer sits from them (core/lever_arm.py) and answers in trial_stopped with the device's
 * calibration, now carrying `lever_arm`. Two corners need no phone size: the width the user picks
 * is only checked against the distance the fit finds between the corners.
 *
 * Units: s (phone clock), rad/s in, degrees shown.
 */

import type { CalibrationSummary, Sample } from "../protocol";

export type LeverPhase =
  | "idle"
  | "rest" // still, flat, before the first corner
  | "left" // turning about the bottom-left corner
  | "switch" // still again, the fingertip moves to the other corner
  | "right" // turning about the bottom-right corner
  | "fitting" // trial stopped, waiting for the server
  | "done"
  | "failed";

export const REST_SECONDS = 2; // s of stillness before each corner (the gyroscope's bias)
export const TURN_TARGET_DEG = 360; // deg turned about each corner, both ways summed
const MAX_TILT_DEG = 12; // the server's limit too
const STILL_RATE = 0.06; // rad/s
const TURNING_RATE = 0.35; // rad/s
const OFF_AXIS_FRACTION = 0.35; // |ω_xy| / |ω| above this: not turning on the table
const DEG = 180 / Math.PI;

/** Common phone widths (mm), offered on the page; the fit measures the width itself. */
export const COMMON_WIDTHS_MM: readonly { label: string; mm: number }[] = [
  { label: "compact (about 64 mm)", mm: 64 },
  { label: "6.1-inch (about 71.5 mm)", mm: 71.5 },
  { label: "6.7-inch (about 77 mm)", mm: 77 },
];

export interface LeverState {
  phase: LeverPhase;
  /** 0–1 of the current step. */
  progress: number;
  /** deg turned about the left and the right corner. */
  turnedDeg: [number, number];
  flat: boolean;
  hint: string;
  /** mm, the width the user chose, or null. */
  widthMm: number | null;
  result: CalibrationSummary | null;
  error: string | null;
}

export class LeverArmStep {
  readonly state: LeverState = {
    phase: "idle",
    progress: 0,
    turnedDeg: [0, 0],
    flat: false,
    hint: "",
    widthMm: null,
    result: null,
    error: null,
  };
  private stillSince: number | null = null;
  private lastT: number | null = null;

  begin(widthMm: number | null): void {
    Object.assign(this.state, {
      phase: "rest",
      progress: 0,
      turnedDeg: [0, 0],
      flat: false,
      hint: "Lay the phone flat, screen up, on a table, and let go.",
      widthMm,
      result: null,
      error: null,
    } satisfies Partial<LeverState>);
    this.stillSince = null;
    this.lastT = null;
  }

  get active(): boolean {
    return this.state.phase !== "idle" && this.state.phase !== "done" && this.state.phase !== "failed";
  }

  feed(samples: readonly Sample[]): void {
    for (const sample of samples) this.feedOne(sample);
  }

  private feedOne(sample: Sample): void {
    const s = this.state;
    const dt = this.lastT === null ? 0 : Math.max(0, sample.t - this.lastT);
    this.lastT = sample.t;
    if (!["rest", "left", "switch", "right"].includes(s.phase)) return;
    const [ax, ay, az] = sample.a;
    const norm = Math.hypot(ax, ay, az);
    s.flat = norm > 0 && Math.acos(Math.min(1, Math.abs(az) / norm)) * DEG < MAX_TILT_DEG && az > 0;
    const w = sample.w;
    if (w === null) {
      s.hint = "This phone reports no gyroscope: the sensor cannot be found.";
      return;
    }
    const rate = Math.hypot(w[0], w[1], w[2]);
    const still = rate < STILL_RATE;
    if (!s.flat) {
      s.hint = "Keep the phone flat on the table, screen up.";
      this.stillSince = null;
      return;
    }
    if (s.phase === "rest" || s.phase === "switch") {
      this.stillSince = still ? (this.stillSince ?? sample.t) : null;
      const held = this.stillSince === null ? 0 : sample.t - this.stillSince;
      s.progress = Math.min(1, held / REST_SECONDS);
      s.hint = still ? "Hold still…" : "Let go of the phone for a moment: it must lie still.";
      if (held >= REST_SECONDS) {
        s.phase = s.phase === "rest" ? "left" : "right";
        s.progress = 0;
        s.hint = "";
      }
      return;
    }
    const corner = s.phase === "left" ? 0 : 1;
    const offAxis = Math.hypot(w[0], w[1]) / Math.max(rate, 1e-9);
    if (rate > TURNING_RATE && offAxis > OFF_AXIS_FRACTION) {
      s.hint = "Turn the phone on the table, about the corner, without lifting it.";
      return;
    }
    if (rate > TURNING_RATE) s.turnedDeg[corner] += Math.abs(w[2]) * dt * DEG;
    s.progress = Math.min(1, s.turnedDeg[corner] / TURN_TARGET_DEG);
    s.hint = `${Math.round(s.turnedDeg[corner])}° of ${TURN_TARGET_DEG}° turned`;
    if (s.progress >= 1) {
      s.phase = corner === 0 ? "switch" : "fitting";
      s.progress = 0;
      this.stillSince = null;
      s.hint = corner === 0 ? "Stop, and let the phone lie still." : "Fitting…";
    }
  }

  fitted(summary: CalibrationSummary): void {
    this.state.phase = "done";
    this.state.result = summary;
  }

  failed(reason: string): void {
    this.state.phase = "failed";
    this.state.error = reason;
  }

  cancel(): void {
    this.state.phase = "idle";
  }
}

export interface LeverTexts {
  step: string;
  title: string;
  instruction: string;
}

/** What the page says for each phase. */
export function leverTexts(phase: LeverPhase): LeverTexts {
  switch (phase) {
    case "rest":
      return {
        step: "Find the sensor · 1 of 4",
        title: "Lay the phone flat",
        instruction: "Screen up, on a table, and let go of it for two seconds.",
      };
    case "left":
      return {
        step: "Find the sensor · 2 of 4",
        title: "Turn it about the bottom-left corner",
        instruction:
          "Hold the bottom-left corner (below the screen, on the left) down with a fingertip and turn " +
          "the phone back and forth about it on the table, tens of degrees each way, until the bar is full.",
      };
    case "switch":
      return {
        step: "Find the sensor · 3 of 4",
        title: "Let it lie still",
        instruction: "Move your fingertip to the bottom-right corner; do not move the phone.",
      };
    case "right":
      return {
        step: "Find the sensor · 4 of 4",
        title: "Turn it about the bottom-right corner",
        instruction: "The same about the bottom-right corner, until the bar is full.",
      };
    case "fitting":
      return { step: "Find the sensor", title: "Fitting…", instruction: "The server finds the sensor." };
    default:
      return { step: "", title: "", instruction: "" };
  }
}
