/**
 * The calibration wizard's steps, without the DOM: which pose is asked, whether the phone is still
 * and in it, how far the averaging has got, and what comes next.
 *
 * The samples of the whole wizard stream as one trial of kind "calibration"; the server finds the
 * rests, fits the calibration at trial_stop and answers with a CalibrationSummary (or a plain
 * calibration_error). The page's own per-pose means are shown while it waits and kept for the
 * result screen; the fit is the server's.
 */

import type { CalibrationSummary, Sample, Vector3 } from "../protocol";
import {
  FOUR_POSES,
  GRAVITY,
  POSES,
  SIX_FACE_EXTRA,
  StillnessWindow,
  type PoseFeedback,
  type PoseName,
  type PoseSettings,
} from "./pose";

export type WizardPhase =
  | "idle" // not started
  | "pose" // asking for poses[step]
  | "offer_six" // four poses done: six-face extension, or finish
  | "fitting" // trial stopped, waiting for the server's fit
  | "done" // the server's summary arrived
  | "failed"; // the server could not fit (calibration_error), or the trial was lost

export interface HeldPose {
  name: PoseName;
  /** m/s², mean reading over the hold. */
  mean: Vector3;
  /** mg, | |mean| − g |, before calibration. */
  residualMg: number;
  samples: number;
  /** s, phone clock */
  tStart: number;
  tEnd: number;
}

/** What the page (and tests, through window.__phonepose) read; plain data. */
export interface WizardState {
  phase: WizardPhase;
  /** Index into poses of the asked pose. */
  step: number;
  pose: PoseName | null;
  poses: PoseName[];
  method: "four_pose" | "six_face";
  feedback: PoseFeedback | null;
  hint: string;
  /** deg off the asked pose, when known. */
  angle: number | null;
  /** 0–1 of the hold. */
  progress: number;
  /** s, the hold asked for each pose. */
  holdSeconds: number;
  held: HeldPose[];
  result: CalibrationSummary | null;
  error: string | null;
}

export class CalibrationWizard {
  readonly state: WizardState;
  private readonly window: StillnessWindow;
  private holdStart: number | null = null; // s
  private sum: Vector3 = [0, 0, 0];
  private count = 0;

  constructor(holdSeconds: number, settings: Partial<PoseSettings> = {}) {
    this.window = new StillnessWindow(settings);
    this.state = {
      phase: "idle",
      step: 0,
      pose: null,
      poses: [...FOUR_POSES],
      method: "four_pose",
      feedback: null,
      hint: "",
      angle: null,
      progress: 0,
      holdSeconds,
      held: [],
      result: null,
      error: null,
    };
  }

  begin(): void {
    Object.assign(this.state, {
      phase: "pose",
      step: 0,
      pose: FOUR_POSES[0] ?? null,
      poses: [...FOUR_POSES],
      method: "four_pose",
      feedback: "waiting",
      hint: "Waiting for motion data…",
      angle: null,
      progress: 0,
      held: [],
      result: null,
      error: null,
    } satisfies Partial<WizardState>);
    this.restartHold();
    this.window.clear();
  }

  /** Six-face extension: three more poses, each axis pointing down. */
  extend(): void {
    if (this.state.phase !== "offer_six") return;
    this.state.poses = [...FOUR_POSES, ...SIX_FACE_EXTRA];
    this.state.method = "six_face";
    this.state.phase = "pose";
    this.state.step = FOUR_POSES.length;
    this.state.pose = this.state.poses[this.state.step] ?? null;
    this.state.feedback = "waiting";
    this.restartHold();
  }

  /** The poses are done (or the person stops early): the trial is stopped, the fit awaited. */
  finish(): void {
    this.state.phase = "fitting";
    this.state.pose = null;
    this.state.feedback = null;
    this.state.hint = "Fitting the calibration…";
  }

  fitted(summary: CalibrationSummary): void {
    this.state.phase = "done";
    this.state.result = summary;
    this.state.error = null;
    this.state.hint = "";
  }

  failed(reason: string): void {
    this.state.phase = "failed";
    this.state.error = reason;
    this.state.hint = "";
  }

  cancel(): void {
    this.state.phase = "idle";
    this.state.pose = null;
    this.state.feedback = null;
    this.state.hint = "";
    this.restartHold();
  }

  /** Feeds samples (time order, sign already fixed); advances when a hold completes. */
  feed(samples: readonly Sample[]): void {
    for (const sample of samples) this.feedOne(sample);
  }

  private feedOne(sample: Sample): void {
    if (this.state.phase !== "pose" || this.state.pose === null) return;
    const pose = POSES[this.state.pose];
    this.window.add(sample);
    const reading = this.window.judge(pose);
    this.state.feedback = reading.feedback;
    this.state.angle = reading.angle;
    if (reading.feedback !== "holding") {
      this.state.hint =
        this.holdStart !== null && reading.feedback === "moving"
          ? "Moved: hold it still, starting the count again."
          : reading.hint;
      this.restartHold();
      return;
    }
    if (this.holdStart === null) this.holdStart = sample.t;
    this.sum = [this.sum[0] + sample.a[0], this.sum[1] + sample.a[1], this.sum[2] + sample.a[2]];
    this.count += 1;
    const elapsed = sample.t - this.holdStart;
    this.state.progress = Math.min(1, elapsed / this.state.holdSeconds);
    const left = Math.max(0, this.state.holdSeconds - elapsed);
    // The four-pose method takes each pose as exact, so how far off it sits matters there.
    const off = reading.angle === null ? "" : ` ${reading.angle.toFixed(1)}° from the exact pose.`;
    this.state.hint = `Hold still: ${Math.ceil(left)} s left.${off}`;
    if (elapsed >= this.state.holdSeconds) this.completePose(sample.t);
  }

  private completePose(t: number): void {
    const name = this.state.pose;
    if (name === null || this.holdStart === null) return;
    const mean: Vector3 = [this.sum[0] / this.count, this.sum[1] / this.count, this.sum[2] / this.count];
    const magnitude = Math.hypot(mean[0], mean[1], mean[2]);
    this.state.held.push({
      name,
      mean,
      residualMg: (Math.abs(magnitude - GRAVITY) / GRAVITY) * 1000,
      samples: this.count,
      tStart: this.holdStart,
      tEnd: t,
    });
    this.restartHold();
    this.window.clear();
    const next = this.state.step + 1;
    if (next < this.state.poses.length) {
      this.state.step = next;
      this.state.pose = this.state.poses[next] ?? null;
      this.state.feedback = "waiting";
      this.state.hint = "Done. Now the next pose.";
      return;
    }
    if (this.state.method === "four_pose") {
      this.state.phase = "offer_six";
      this.state.pose = null;
      this.state.feedback = null;
      this.state.hint = "";
      return;
    }
    this.finish();
  }

  private restartHold(): void {
    this.holdStart = null;
    this.sum = [0, 0, 0];
    this.count = 0;
    this.state.progress = 0;
  }
}
