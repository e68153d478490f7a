"""Benchmarks: ``phonepose bench accuracy`` and ``phonepose bench speed``.

accuracy
    A Monte-Carlo over seeds × trajectories × trackers × accelerometer calibrations on the
    simulator (``core.simulate``), the thesis's experiment (Carlson 2018, section 6: a 0.5 m
    semicircle, 16 trials, Table 6.2.3's per-axis percent error) reproduced on simulated trials,
    and the real recordings of ``shared/datasets`` (as recorded and at browser grade). It prints
    one table (or one JSON object) and writes ``accuracy.md``, ``accuracy.json`` and SVG figures
    to the report folder.
speed
    Replay throughput of every tracker: ``phonepose.bench_speed``. Families of motion: the
    accuracy run includes ``phonepose.bench_families``; the lever arm: ``bench_lever_arm``.

Frames: every position is compared in the start frame (``core.trackers.base.StartFrame``: z up,
x along the device's initial horizontal x axis, origin at the first sample), the tracker's
fixed by its own first pose and the truth's by the truth's first pose, so the two share a frame
up to the tracker's initial tilt error. Units: SI inside (m, s, rad); tables show cm, % and deg.

Calibrations are fitted from simulated calibration recordings of the same phone
(``simulate_calibration`` → ``calibrate``), never taken from the simulator's truth.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import multiprocessing
import os
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from phonepose.canonical_csv import read_csv
from phonepose.core import families, trackers
from phonepose.core import quaternion as quat
from phonepose.core import simulate as sim
from phonepose.core.calibration import AccelerometerCalibration, CalibrationError, calibrate
from phonepose.core.quaternion import Array
from phonepose.core.samples import Recording, Samples, Truth
from phonepose.core.trackers.base import StartFrame, run
from phonepose.core.trackers.seed import SeedSettings, SeedTracker
from phonepose.replay import replay

log = logging.getLogger("phonepose.bench")

EXIT_NOT_IMPLEMENTED = 2
DATASETS_DEFAULT = Path(__file__).resolve().parents[4] / "shared" / "datasets"

# --- Monte-Carlo sizes ---
DEFAULT_SEEDS = 100  # seeds per case: about a minute on 2 cores; p90 from 100 phones
QUICK_SEEDS = 4
WORKERS = 2  # processes; the figures do not depend on it (results are gathered in seed order)
CALIBRATIONS: tuple[str, ...] = ("none", "four-pose", "six-face")
REQUIREMENT_CALIBRATION = "six-face"
BASELINE_TRACKER = "seed"  # the thesis's method

# --- The thesis (Carlson 2018, section 6.2, Table 6.2.3) ---
THESIS_TRIALS = 16
THESIS_CALIBRATION = "four-pose"  # its procedure (section 5.3.3)
THESIS_MEAN_X_PERCENT = 98.78630385
THESIS_MEAN_Z_PERCENT = 83.81514033
THESIS_MEAN_PERCENT = 91.30072209
THESIS_TABLE_6_2_3: tuple[tuple[float, float], ...] = (  # (X %, Z %) per trial, as printed
    (190.3449807, 57.56796355),
    (28.98625931, 76.56383994),
    (22.57397587, 42.57646236),
    (59.19200885, 23.134395),
    (256.1772841, 102.0745486),
    (227.6701112, 10.30787535),
    (31.70579186, 104.6697644),
    (116.5152075, 116.3123616),
    (42.13141216, 110.0086529),
    (17.14324392, 51.37810755),
    (59.14134047, 127.161594),
    (40.55806511, 111.2597066),
    (30.92049733, 121.3134739),
    (223.4083435, 125.682188),
    (56.32944296, 135.7300799),
    (177.7828967, 25.30123162),
)

# --- Metrics ---
PER_AXIS_ANGLE_DEG = 45.0  # the two evaluation axes sit at ± this from the true displacement
PER_AXIS_MIN_DISPLACEMENT = 0.05  # m; below this true horizontal displacement: no percentage
CM = 100.0  # cm per m
PERCENTILE_HIGH = 90.0  # the "p90" of the endpoint error
COVERAGE_TARGET_1SIGMA = (0.60, 0.75)  # fraction of moves within 1σ (a Gaussian gives 0.68)
COVERAGE_TARGET_2SIGMA = 0.90  # at least this within 2σ (a Gaussian gives 0.95)
# The targets are judged on this many times the seeds: the default tracker, six-face, runs
# alone on the seeds after the shown ones too. A p90 of 100 phones wanders by ±0.3 cm with
# the draw (1 m line, ten sets of 100: 4.1–5.1 cm about 4.7), so one set of 100 passed or
# failed by luck; 400 narrow it to ±0.15 cm. The tables show the 100.
JUDGED_FACTOR = 4

# --- Real recordings ---
BROWSER_RATE_HZ = 60.0  # Hz, a browser's devicemotion rate
BROWSER_JITTER_S = 0.003  # s, standard deviation of each event interval's jitter
BROWSER_MIN_INTERVAL_S = 0.001  # s, jittered intervals are clipped up to this
BROWSER_SEED = 2018  # the resampler's jitter draw: one fixed draw, so runs agree
# A walk's loop closure at browser grade hangs on the one timing draw (1.1–2.6 % for the default
# over twelve draws of the x-io walk): the walks' verdict compares the means over this many
# draws (BROWSER_SEED, BROWSER_SEED + 1, …), the first of them the tables' own.
WALK_DRAWS = 8
WINDOWS_AFTER_REST_S = (2.0, 5.0)  # s, position error windows after each rest ends
LOOP_PATH_LENGTH_M = 25.0  # m, x-io's short walk (loop closure as % of this)
CALIBRATION_MIN_POSE_S = 1.5  # s, shortest still pose for the Tyrex calibration recording
# mg, RMS |a| − g over the poses after a real recording's fit: the pose means' noise and the
# browser's rounding leave about 1 mg; a bias or gain error of 0.3 % leaves 3 mg and more.
CALIBRATION_RESIDUAL_LIMIT_MG = 3.0
GRADES = ("recorded", "browser")
# A foot's methods: run on the walks (recordings whose sidecar says the loop closes), beside
# the default, not on hands' motion.
WALK_TRACKERS = ("xio-foot",)


# --- Requirements on the default tracker with six-face calibration: (label, key, limit) ---
# key = (trajectory, figure); figures are in cm or % as named.
REQUIREMENTS: tuple[tuple[str, str, str, float, str], ...] = (
    ("semicircle endpoint median", "semicircle", "endpoint_median_cm", 6.0, "cm"),
    ("semicircle endpoint p90", "semicircle", "endpoint_p90_cm", 12.0, "cm"),
    ("semicircle thesis per-axis error", "semicircle", "per_axis_mean_percent", 6.0, "%"),
    ("1 m endpoint median", "line_1m", "endpoint_median_cm", 3.0, "cm"),
    ("1 m endpoint p90", "line_1m", "endpoint_p90_cm", 5.0, "cm"),
    ("1 m length error median", "line_1m", "length_error_median_cm", 2.0, "cm"),
    ("30 cm endpoint median", "line_30cm", "endpoint_median_cm", 1.2, "cm"),
)

Combination = tuple[str, str]  # (tracker, calibration)


# ------------------------------------------------------------------------------------------
# Metrics (pure functions, tested by hand-computed cases)
# ------------------------------------------------------------------------------------------


def _rotate_horizontal(vector: Array, angle_rad: float) -> Array:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([c * vector[0] - s * vector[1], s * vector[0] + c * vector[1]])


def per_axis_percent_error(
    true_displacement: Array, tracked_displacement: Array
) -> tuple[float, float] | None:
    """The thesis's E = |(s_r − s_m)/s_r|·100 on two horizontal axes at ±45° to the truth.

    With u the unit true horizontal displacement, a1 = R(+45°)u and a2 = R(−45°)u, and
    s_r,i = true·a_i, s_m,i = tracked·a_i. On axes along and across the chord one true
    component is ~0 and its percentage explodes; at ±45° both are |true|/√2. None when the
    true horizontal displacement is under :data:`PER_AXIS_MIN_DISPLACEMENT`.
    """
    true_h = np.asarray(true_displacement, dtype=np.float64)[:2]
    tracked_h = np.asarray(tracked_displacement, dtype=np.float64)[:2]
    length = float(np.linalg.norm(true_h))
    if length < PER_AXIS_MIN_DISPLACEMENT:
        return None
    u = true_h / length
    errors: list[float] = []
    for sign in (1.0, -1.0):
        axis = _rotate_horizontal(u, sign * math.radians(PER_AXIS_ANGLE_DEG))
        s_r = float(true_h @ axis)
        s_m = float(tracked_h @ axis)
        errors.append(abs((s_r - s_m) / s_r) * 100.0)
    return errors[0], errors[1]


@dataclass(frozen=True)
class Coverage:
    """How many moves' distance errors fall within 1σ and 2σ of the tracker's own σ."""

    moves: int  # moves that have a σ
    within_1sigma: int
    within_2sigma: int

    @property
    def fraction_1sigma(self) -> float | None:
        return self.within_1sigma / self.moves if self.moves else None

    @property
    def fraction_2sigma(self) -> float | None:
        return self.within_2sigma / self.moves if self.moves else None


def sigma_coverage(errors: Sequence[float], sigmas: Sequence[float | None]) -> Coverage:
    """Count |error| ≤ σ and ≤ 2σ over the pairs whose σ is known (finite, None skipped)."""
    moves = within_1 = within_2 = 0
    for error, sigma in zip(errors, sigmas, strict=True):
        if sigma is None or not math.isfinite(sigma):
            continue
        moves += 1
        within_1 += abs(error) <= sigma
        within_2 += abs(error) <= 2.0 * sigma
    return Coverage(moves, within_1, within_2)


def _overlap(a: tuple[float, float], b: tuple[float, float]) -> float:
    return min(a[1], b[1]) - max(a[0], b[0])


def match_moves(
    moves: Sequence[tuple[float, float]], segments: Sequence[tuple[float, float]]
) -> list[int | None]:
    """For each true move (start, end) the index of its tracker segment, or None if missed.

    Each segment belongs to the move it overlaps most in time (if any); a move keeps the
    segment of its own that overlaps it most. A segment spanning two moves (a missed rest)
    therefore counts for one of them only.
    """
    best: list[tuple[float, int] | None] = [None] * len(moves)
    for j, segment in enumerate(segments):
        overlaps = [_overlap(move, segment) for move in moves]
        if not overlaps:
            continue
        i = int(np.argmax(overlaps))
        if overlaps[i] <= 0.0:
            continue
        current = best[i]
        if current is None or overlaps[i] > current[0]:
            best[i] = (overlaps[i], j)
    return [None if b is None else b[1] for b in best]


def browser_grade(recording: Recording, *, seed: int = BROWSER_SEED) -> Recording:
    """What a phone in a browser would deliver: ~60 Hz with jitter, Chromium's rounding.

    Event times t_k = t_{k−1} + 1/60 s + N(0, 3 ms), each interval clipped up to 1 ms, from
    the first sample to the last; accelerometer and gyroscope are interpolated linearly at t_k,
    then rounded to 0.1 m/s² and 0.1 deg/s (rounded in deg/s, converted back to rad/s).
    Truth: position interpolated linearly, orientation of the nearest sample.
    """
    samples = recording.samples
    t = samples.t
    rng = np.random.default_rng(seed)
    span = float(t[-1] - t[0])
    count = int(span * BROWSER_RATE_HZ * 1.2) + 16
    intervals = 1.0 / BROWSER_RATE_HZ + rng.normal(0.0, BROWSER_JITTER_S, count)
    times = t[0] + np.concatenate([[0.0], np.cumsum(np.maximum(intervals, BROWSER_MIN_INTERVAL_S))])
    times = times[times <= t[-1]]

    def linear(values: Array) -> Array:
        return np.column_stack([np.interp(times, t, values[:, i]) for i in range(values.shape[1])])

    accelerometer = sim.round_to_step(linear(samples.accelerometer), sim.ACCELEROMETER_ROUNDING)
    gyroscope = (
        sim.round_to_step(linear(samples.gyroscope) / sim.DEG, sim.GYROSCOPE_ROUNDING_DEG) * sim.DEG
    )
    nearest = np.clip(np.searchsorted(t, times), 0, len(t) - 1)
    previous = np.clip(nearest - 1, 0, len(t) - 1)
    nearest = np.where(np.abs(t[previous] - times) < np.abs(t[nearest] - times), previous, nearest)
    has_os = samples.has_os_orientation
    truth = Truth(
        position=None if recording.truth.position is None else linear(recording.truth.position),
        orientation=(
            None if recording.truth.orientation is None else recording.truth.orientation[nearest]
        ),
    )
    resampled = Samples.create(
        times,
        accelerometer,
        gyroscope,
        samples.os_orientation[nearest] if has_os else None,
        None,
    )
    metadata = {**recording.metadata, "browser_grade": True}
    return Recording(samples=resampled, truth=truth, metadata=metadata)


def orientation_errors(estimate: Array, truth: Array) -> tuple[float, float, int]:
    """(tilt RMS, total RMS after the best constant yaw offset) in degrees, and the count.

    Only samples whose truth is finite count. The yaw offset ψ maximises Σ ⟨q_z(ψ), Δ_k⟩²
    over the world-frame errors Δ_k = q_true ⊗ q_estimate⁻¹, with q_z(ψ) = (cos ψ/2, 0, 0,
    sin ψ/2): the principal eigenvector of the 2×2 matrix of their (w, z) parts.
    """
    valid = np.all(np.isfinite(truth), axis=1) & np.all(np.isfinite(estimate), axis=1)
    if not np.any(valid):
        return math.nan, math.nan, 0
    q_est = quat.normalize(estimate[valid])
    q_true = quat.normalize(truth[valid])
    tilt = quat.tilt_angle_between(q_est, q_true)
    delta = quat.multiply(q_true, quat.conjugate(q_est))
    wz = delta[:, [0, 3]]
    _, vectors = np.linalg.eigh(wz.T @ wz)
    w, z = vectors[:, -1]
    yaw_offset = np.array([w, 0.0, 0.0, z])
    total = quat.angle_between(quat.multiply(yaw_offset, q_est), q_true)
    degrees = 180.0 / math.pi
    return (
        float(np.sqrt(np.mean(tilt**2)) * degrees),
        float(np.sqrt(np.mean(total**2)) * degrees),
        int(np.count_nonzero(valid)),
    )


def _percentile(values: Sequence[float], q: float) -> float | None:
    finite = [v for v in values if math.isfinite(v)]
    return float(np.percentile(finite, q)) if finite else None


def _median(values: Sequence[float]) -> float | None:
    return _percentile(values, 50.0)


def _mean(values: Sequence[float]) -> float | None:
    finite = [v for v in values if math.isfinite(v)]
    return float(np.mean(finite)) if finite else None


# ------------------------------------------------------------------------------------------
# Simulated trials
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MoveCheck:
    """One true move against the tracker segment matched to it (None fields: missed)."""

    distance_error_m: float | None  # |tracked distance − true distance between its samples|
    distance_sigma_m: float | None  # the tracker's 1σ of that distance; None if it gave none


@dataclass(frozen=True)
class Case:
    """One replay of one simulated trial."""

    trajectory: str
    tracker: str
    calibration: str
    seed: int
    endpoint_error_m: float  # |final tracked − final true position|, start frame
    length_error_m: float  # |‖tracked final position‖ − ‖true final position‖|
    per_axis_percent: tuple[float, float] | None  # the thesis's E on the ±45° axes
    moves: tuple[MoveCheck, ...]
    extra_segments: int  # tracker segments matched to no true move


def truth_in_start_frame(truth: Truth) -> Array:
    """(N, 3) true positions in the start frame fixed by the truth's first pose."""
    assert truth.orientation is not None and truth.position is not None
    frame = StartFrame()
    frame.fix(truth.orientation[0], truth.position[0])
    return frame.position(truth.position)


def _calibrations(seed: int, phone: sim.PhoneErrors) -> dict[str, AccelerometerCalibration | None]:
    out: dict[str, AccelerometerCalibration | None] = {"none": None}
    for method in sim.CALIBRATION_METHODS:
        recording = sim.simulate_calibration(method, seed=seed, phone=phone)
        samples = recording.samples
        out[method] = calibrate(
            samples.t,
            samples.accelerometer,
            samples.gyroscope,
            method="four-pose" if method == "four-pose" else "six-face",
        )
    return out


def _evaluate_case(
    recording: Recording, result_summary: dict[str, Any], positions: Array, truth_sf: Array
) -> tuple[float, float, tuple[float, float] | None, tuple[MoveCheck, ...], int]:
    final_true = truth_sf[-1]
    final_tracked = positions[-1]
    endpoint = float(np.linalg.norm(final_tracked - final_true))
    length = abs(float(np.linalg.norm(final_tracked)) - float(np.linalg.norm(final_true)))
    per_axis = per_axis_percent_error(final_true, final_tracked)
    t = recording.samples.t
    moves_meta = recording.metadata.get("moves", [])
    assert isinstance(moves_meta, list)
    moves = [(float(m["start_s"]), float(m["end_s"])) for m in moves_meta]
    segments = result_summary["segments"]
    spans = [(float(s["start_s"]) + float(t[0]), float(s["end_s"]) + float(t[0])) for s in segments]
    matched = match_moves(moves, spans)
    checks: list[MoveCheck] = []
    for index in matched:
        if index is None:
            checks.append(MoveCheck(None, None))
            continue
        segment = segments[index]
        first = int(np.searchsorted(t, spans[index][0] - 1e-9))
        last = int(np.searchsorted(t, spans[index][1] - 1e-9))
        true_distance = float(np.linalg.norm(truth_sf[last] - truth_sf[first]))
        sigma = segment.get("distance_sigma_m")
        checks.append(
            MoveCheck(
                abs(float(segment["distance_m"]) - true_distance),
                None if sigma is None else float(sigma),
            )
        )
    extra = len(segments) - sum(1 for m in matched if m is not None)
    return endpoint, length, per_axis, tuple(checks), extra


def run_seed(
    seed: int,
    trajectories: Sequence[str],
    combinations: Sequence[Combination],
    hand_rests: bool = False,
) -> list[Case]:
    """Every (trajectory, tracker, calibration) case of one seed (one phone). ``hand_rests``:
    the rests drawn 0.5–2 s per seed (``core.families.hand_rests``), else as scripted."""
    phone = sim.draw_phone(seed)
    calibrations = _calibrations(seed, phone)
    cases: list[Case] = []
    for trajectory in trajectories:
        variation = families.hand_rests(seed, trajectory) if hand_rests else None
        recording = sim.simulate(trajectory, seed=seed, phone=phone, variation=variation)
        truth_sf = truth_in_start_frame(recording.truth)
        for tracker, calibration in combinations:
            result = replay(recording, tracker, calibration=calibrations[calibration])
            endpoint, length, per_axis, checks, extra = _evaluate_case(
                recording, result.summary(), result.trajectory.position, truth_sf
            )
            cases.append(
                Case(
                    trajectory,
                    tracker,
                    calibration,
                    seed,
                    endpoint,
                    length,
                    per_axis,
                    checks,
                    extra,
                )
            )
    return cases


def _run_seeds(
    seeds: Sequence[int],
    trajectories: Sequence[str],
    combinations: Sequence[Combination],
    hand_rests: bool = False,
) -> list[Case]:
    """All seeds, in parallel when there are several; results in seed order."""
    workers = min(WORKERS, os.cpu_count() or 1, len(seeds))
    if workers <= 1:
        return [c for seed in seeds for c in run_seed(seed, trajectories, combinations, hand_rests)]
    context = multiprocessing.get_context("spawn")  # no fork of a threaded parent
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        n = len(seeds)
        results = pool.map(
            run_seed, seeds, [trajectories] * n, [combinations] * n, [hand_rests] * n
        )
        return [c for cases in results for c in cases]


def combinations_for(tracker_names: Sequence[str], *, quick: bool) -> list[Combination]:
    """All trackers × calibrations; quick: every tracker with six-face, seed/default with all."""
    default = trackers.default_name()
    out: list[Combination] = []
    for calibration in CALIBRATIONS:
        for name in tracker_names:
            keep = (
                not quick
                or calibration == REQUIREMENT_CALIBRATION
                or name in (default, BASELINE_TRACKER)
            )
            if keep:
                out.append((name, calibration))
    return out


def _tracker_order(names: Sequence[str]) -> list[str]:
    """The baseline first (side by side with the others), then the registry order."""
    return [n for n in names if n == BASELINE_TRACKER] + [n for n in names if n != BASELINE_TRACKER]


def summarise(cases: Sequence[Case]) -> dict[str, Any]:
    """Figures of one (trajectory, tracker, calibration) group."""
    endpoint = [c.endpoint_error_m * CM for c in cases]
    length = [c.length_error_m * CM for c in cases]
    per_axis = [c.per_axis_percent for c in cases if c.per_axis_percent is not None]
    errors = [m.distance_error_m for c in cases for m in c.moves if m.distance_error_m is not None]
    sigmas = [m.distance_sigma_m for c in cases for m in c.moves if m.distance_error_m is not None]
    coverage = sigma_coverage(errors, sigmas)
    missed = sum(1 for c in cases for m in c.moves if m.distance_error_m is None)
    out: dict[str, Any] = {
        "trials": len(cases),
        "endpoint_median_cm": _median(endpoint),
        "endpoint_p90_cm": _percentile(endpoint, PERCENTILE_HIGH),
        "length_error_median_cm": _median(length),
        "per_axis_a1_mean_percent": _mean([p[0] for p in per_axis]),
        "per_axis_a2_mean_percent": _mean([p[1] for p in per_axis]),
        "per_axis_mean_percent": _mean([0.5 * (p[0] + p[1]) for p in per_axis]),
        "moves": sum(len(c.moves) for c in cases),
        "moves_missed": missed,
        "extra_segments": sum(c.extra_segments for c in cases),
        "coverage": {
            "moves_with_sigma": coverage.moves,
            "within_1sigma": coverage.fraction_1sigma,
            "within_2sigma": coverage.fraction_2sigma,
        },
    }
    return out


def _group(cases: Iterable[Case], key: Callable[[Case], Any]) -> dict[Any, list[Case]]:
    out: dict[Any, list[Case]] = {}
    for case in cases:
        out.setdefault(key(case), []).append(case)
    return out


# ------------------------------------------------------------------------------------------
# The thesis's experiment and the window investigation
# ------------------------------------------------------------------------------------------


def thesis_trials(
    seeds: Sequence[int], tracker_names: Sequence[str]
) -> dict[str, list[list[float]]]:
    """Per tracker: [[seed, a1 %, a2 %, average %]] of the 16-trial semicircle, four-pose."""
    cases = _run_seeds(seeds, ("semicircle",), [(n, THESIS_CALIBRATION) for n in tracker_names])
    out: dict[str, list[list[float]]] = {}
    for case in cases:
        assert case.per_axis_percent is not None
        a1, a2 = case.per_axis_percent
        out.setdefault(case.tracker, []).append([float(case.seed), a1, a2, 0.5 * (a1 + a2)])
    return out


# (label, velocity window in samples, dead-band in g·s); 10⁹ samples is "no window".
WINDOW_VARIANTS: tuple[tuple[str, int, float], ...] = (
    ("thesis: 64-sample window, 0.001 g·s dead-band", 64, 0.001),
    ("64-sample window, no dead-band", 64, 0.0),
    ("no window, 0.001 g·s dead-band", 10**9, 0.001),
    ("no window, no dead-band (plain double integration)", 10**9, 0.0),
)


def window_investigation(seeds: Sequence[int]) -> list[dict[str, Any]]:
    """The seed tracker's variants on perfect sensors (``ideal=True``), semicircle."""
    out: list[dict[str, Any]] = []
    recordings = [sim.simulate("semicircle", seed=s, ideal=True) for s in seeds]
    for label, window, dead_band in WINDOW_VARIANTS:
        per_axis: list[float] = []
        endpoint: list[float] = []
        peak_fraction: list[float] = []
        for recording in recordings:
            tracker = SeedTracker(
                SeedSettings(velocity_window=window, velocity_threshold=dead_band)
            )
            result = run(tracker, recording.samples)
            positions = StartFrame().poses(result.poses).position
            truth_sf = truth_in_start_frame(recording.truth)
            errors = per_axis_percent_error(truth_sf[-1], positions[-1])
            assert errors is not None
            per_axis.append(0.5 * (errors[0] + errors[1]))
            endpoint.append(float(np.linalg.norm(positions[-1] - truth_sf[-1])) * CM)
            true_distance = float(np.linalg.norm(truth_sf[-1]))
            peak_fraction.append(float(np.max(np.linalg.norm(positions, axis=1))) / true_distance)
        out.append(
            {
                "variant": label,
                "window_samples": window if window < 10**9 else None,
                "dead_band_g_s": dead_band,
                "per_axis_mean_percent": _mean(per_axis),
                "endpoint_median_cm": _median(endpoint),
                "peak_distance_fraction": _mean(peak_fraction),
            }
        )
    return out


# ------------------------------------------------------------------------------------------
# Real recordings
# ------------------------------------------------------------------------------------------


def _sidecar(csv_path: Path) -> dict[str, Any]:
    path = csv_path.with_suffix(".json")
    if not path.exists():
        return {}
    data = json.loads(path.read_text(encoding="utf-8"))
    return data if isinstance(data, dict) else {}


def _first_valid_truth(truth: Truth) -> int | None:
    if truth.orientation is None or truth.position is None:
        return None
    valid = np.all(np.isfinite(truth.orientation), axis=1) & np.all(
        np.isfinite(truth.position), axis=1
    )
    indices = np.flatnonzero(valid)
    return int(indices[0]) if len(indices) else None


def _rest_runs(flags: Array) -> int:
    """The number of runs of True (rests) in a per-sample flag array."""
    still = np.asarray(flags, dtype=bool)
    if not len(still):
        return 0
    return int(np.count_nonzero(still[1:] & ~still[:-1])) + int(still[0])


def evaluate_recording(
    recording: Recording, sidecar: dict[str, Any], tracker: str
) -> dict[str, Any]:
    """Figures of one tracker on one real recording (whatever its truth allows)."""
    result = replay(recording, tracker)
    summary = result.summary()
    t = recording.samples.t
    positions = result.trajectory.position
    out: dict[str, Any] = {
        "samples": len(t),
        "orientation_source": result.orientation_source,
        "final_position_m": summary["final_position_m"],
        "path_length_m": summary["path_length_m"],
        "segments": len(summary["segments"]),
        # The seed tracker has no rest detector (replay finds its moves with the shared one).
        "rest_runs": None if tracker == BASELINE_TRACKER else _rest_runs(result.trajectory.rest),
    }
    truth = recording.truth
    if truth.orientation is not None:
        tilt, total, count = orientation_errors(result.trajectory.orientation, truth.orientation)
        out["tilt_rms_deg"] = tilt
        out["orientation_rms_deg"] = total
        out["orientation_samples"] = count
    first = _first_valid_truth(truth)
    intervals = sidecar.get("stationary_intervals") or []
    if (
        first is not None
        and truth.position is not None
        and truth.orientation is not None
        and intervals
    ):
        frame = StartFrame()
        frame.fix(truth.orientation[first], truth.position[first])
        truth_sf = frame.position(truth.position)
        tracked = positions - positions[first]
        for window in WINDOWS_AFTER_REST_S:
            errors: list[float] = []
            for _, rest_end in intervals:
                if rest_end + window > t[-1]:
                    continue
                k0 = int(np.searchsorted(t, rest_end))
                k1 = int(np.searchsorted(t, rest_end + window))
                true_move = truth_sf[k1] - truth_sf[k0]
                if not np.all(np.isfinite(true_move)):
                    continue
                errors.append(float(np.linalg.norm(tracked[k1] - tracked[k0] - true_move)))
            out[f"error_{window:g}s_after_rest_median_cm"] = (
                None if not errors else float(np.median(errors)) * CM
            )
            out[f"error_{window:g}s_after_rest_windows"] = len(errors)
        last = np.flatnonzero(np.all(np.isfinite(truth_sf), axis=1))[-1]
        out["end_error_cm"] = float(np.linalg.norm(tracked[last] - truth_sf[last])) * CM
    if sidecar.get("loop_closed"):
        length = float(sidecar.get("path_length_m", LOOP_PATH_LENGTH_M))
        out["loop_closure_percent"] = float(np.linalg.norm(positions[-1])) / length * 100.0
    return out


def _calibration_figures(recording: Recording) -> dict[str, Any]:
    samples = recording.samples
    try:
        result = calibrate(
            samples.t,
            samples.accelerometer,
            samples.gyroscope,
            min_duration_s=CALIBRATION_MIN_POSE_S,
        )
    except CalibrationError as error:
        return {"error": str(error)}
    return {
        "method": result.method,
        "poses": len(result.poses),
        "residual_uncalibrated_mg": result.residual_uncalibrated_mg,
        "residual_mg": result.residual_mg,
        **_calibration_check(result),
    }


def _calibration_check(result: AccelerometerCalibration) -> dict[str, Any]:
    """The poses found, the residual per pose, and PASS/FAIL: a full fit that brings |a| to g."""
    after = result.residual_mg if result.residual_mg is not None else math.inf
    before = result.residual_uncalibrated_mg if result.residual_uncalibrated_mg is not None else 0.0
    passed = not result.is_partial and after <= CALIBRATION_RESIDUAL_LIMIT_MG and after < before
    return {
        "faces": [pose.label.split(" ")[0] for pose in result.poses],
        "pose_residuals_mg": [
            [pose.residual_uncalibrated_mg, pose.residual_mg] for pose in result.poses
        ],
        "kept_defaults": list(result.kept_defaults),
        "verdict": (
            f"{'PASS' if passed else 'FAIL'}: full fit, residual ≤ "
            f"{CALIBRATION_RESIDUAL_LIMIT_MG:g} mg and below the raw one"
        ),
    }


def _is_calibration_recording(path: Path) -> bool:
    return "calib" in path.stem


def dataset_job(path_text: str, grade: str, tracker_names: Sequence[str]) -> dict[str, Any]:
    """One recording at one grade: every tracker that can run on it (or the calibration)."""
    path = Path(path_text)
    raw = read_csv(path.read_bytes())
    recording = browser_grade(raw) if grade == "browser" else raw
    sidecar = _sidecar(path)
    out: dict[str, Any] = {
        "recording": path.stem,
        "grade": grade,
        "samples": len(recording.samples),
    }
    if _is_calibration_recording(path):
        out["calibration"] = _calibration_figures(recording)
        return out
    per_tracker: dict[str, Any] = {}
    for name in tracker_names:
        if name in WALK_TRACKERS and not sidecar.get("loop_closed"):
            continue
        if name.endswith("-os") and not recording.samples.has_os_orientation:
            per_tracker[name] = {"skipped": "no os_q columns"}
            continue
        try:
            per_tracker[name] = evaluate_recording(recording, sidecar, name)
        except ValueError as error:
            per_tracker[name] = {"error": str(error)}
    out["trackers"] = per_tracker
    if grade == "browser" and sidecar.get("loop_closed"):
        # The first draw is the tables' own, already run above.
        draws = [browser_grade(raw, seed=BROWSER_SEED + k) for k in range(1, WALK_DRAWS)]
        out["walk_draws"] = {
            name: [
                per_tracker[name]["loop_closure_percent"],
                *(_loop_closure(draw, sidecar, name) for draw in draws),
            ]
            for name in (trackers.default_name(), *WALK_TRACKERS)
            if "loop_closure_percent" in per_tracker.get(name, {})
        }
    return out


def _loop_closure(recording: Recording, sidecar: dict[str, Any], tracker: str) -> float:
    """How far from its start a closed walk ends, in % of its length."""
    positions = replay(recording, tracker).trajectory.position
    length = float(sidecar.get("path_length_m", LOOP_PATH_LENGTH_M))
    return float(np.linalg.norm(positions[-1])) / length * 100.0


def run_datasets(folder: Path, tracker_names: Sequence[str]) -> list[dict[str, Any]]:
    paths = sorted(folder.glob("*.csv"))
    jobs = [(str(p), grade) for p in paths for grade in GRADES]
    workers = min(WORKERS, os.cpu_count() or 1, len(jobs))
    if workers <= 1:
        return [dataset_job(p, g, tracker_names) for p, g in jobs]
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        return list(
            pool.map(
                dataset_job, [p for p, _ in jobs], [g for _, g in jobs], [tracker_names] * len(jobs)
            )
        )


# ------------------------------------------------------------------------------------------
# Tables and figures
# ------------------------------------------------------------------------------------------


def _fmt(value: float | None, digits: int = 1) -> str:
    return "–" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def _fraction(value: float | None) -> str:
    return "–" if value is None else f"{100.0 * value:.0f}"


def text_table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """Aligned plain-text table: first column left-aligned, the others right-aligned."""
    widths = [max(len(str(r[i])) for r in [headers, *rows]) for i in range(len(headers))]

    def line(row: Sequence[str]) -> str:
        cells = [
            str(c).ljust(w) if i == 0 else str(c).rjust(w)
            for i, (c, w) in enumerate(zip(row, widths, strict=True))
        ]
        return "  ".join(cells).rstrip()

    return "\n".join([line(headers), line(["-" * w for w in widths]), *(line(r) for r in rows)])


def markdown_table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    out = [
        "| " + " | ".join(headers) + " |",
        "|" + "|".join(["---"] + ["---:"] * (len(headers) - 1)) + "|",
    ]
    out += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(out)


def _svg_escape(text: str) -> str:
    return text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def _nice_step(maximum: float, bins: int) -> float:
    raw = max(maximum, 1e-9) / bins
    magnitude = 10.0 ** math.floor(math.log10(raw))
    for factor in (1.0, 2.0, 2.5, 5.0, 10.0):
        if factor * magnitude >= raw:
            return factor * magnitude
    return 10.0 * magnitude


SVG_WIDTH = 520  # px
SVG_HEIGHT = 320  # px
SVG_MARGIN = (60, 20, 40, 55)  # px: left, right, top, bottom
SVG_COLOURS = ("#4C72B0", "#DD8452", "#55A868")


def _svg_frame(
    title: str, x_label: str, y_label: str, y_max: float, y_ticks: Sequence[float]
) -> list[str]:
    left, right, top, bottom = SVG_MARGIN
    plot_h = SVG_HEIGHT - top - bottom
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{SVG_WIDTH}" height="{SVG_HEIGHT}" '
        f'viewBox="0 0 {SVG_WIDTH} {SVG_HEIGHT}" font-family="sans-serif" font-size="11">',
        f'<rect width="{SVG_WIDTH}" height="{SVG_HEIGHT}" fill="white"/>',
        f'<text x="{SVG_WIDTH / 2}" y="18" text-anchor="middle" font-size="13">'
        f"{_svg_escape(title)}</text>",
        f'<text x="{left + (SVG_WIDTH - left - right) / 2}" y="{SVG_HEIGHT - 12}" '
        f'text-anchor="middle">{_svg_escape(x_label)}</text>',
        f'<text x="14" y="{top + plot_h / 2}" text-anchor="middle" '
        f'transform="rotate(-90 14 {top + plot_h / 2})">{_svg_escape(y_label)}</text>',
        f'<line x1="{left}" y1="{top}" x2="{left}" y2="{top + plot_h}" stroke="black"/>',
        f'<line x1="{left}" y1="{top + plot_h}" x2="{SVG_WIDTH - right}" y2="{top + plot_h}" '
        'stroke="black"/>',
    ]
    for tick in y_ticks:
        y = top + plot_h * (1.0 - tick / y_max)
        parts.append(
            f'<line x1="{left - 4}" y1="{y:.1f}" x2="{left}" y2="{y:.1f}" stroke="black"/>'
        )
        parts.append(f'<text x="{left - 6}" y="{y + 4:.1f}" text-anchor="end">{tick:g}</text>')
    return parts


def histogram_svg(values: Sequence[float], *, title: str, x_label: str, bins: int = 10) -> str:
    """A histogram (counts per bin of equal width from 0) as plain SVG text."""
    left, right, top, bottom = SVG_MARGIN
    plot_w, plot_h = SVG_WIDTH - left - right, SVG_HEIGHT - top - bottom
    finite = [v for v in values if math.isfinite(v)]
    step = _nice_step(max(finite, default=1.0), bins)
    n_bins = max(1, math.ceil(max(finite, default=1.0) / step + 1e-9))
    if max(finite, default=0.0) >= n_bins * step:
        n_bins += 1
    counts = [0] * n_bins
    for v in finite:
        counts[min(int(v // step), n_bins - 1)] += 1
    y_max = float(max(max(counts), 1))
    y_ticks = list(range(0, int(y_max) + 1, max(1, math.ceil(y_max / 5))))
    parts = _svg_frame(title, x_label, "trials", y_max, [float(v) for v in y_ticks])
    bar_w = plot_w / n_bins
    for i, count in enumerate(counts):
        h = plot_h * count / y_max
        x = left + i * bar_w
        parts.append(
            f'<rect x="{x + 1:.1f}" y="{top + plot_h - h:.1f}" width="{bar_w - 2:.1f}" '
            f'height="{h:.1f}" fill="{SVG_COLOURS[0]}"/>'
        )
    label_every = max(1, math.ceil(n_bins / 10))
    for i in range(0, n_bins + 1, label_every):
        x = left + i * bar_w
        parts.append(
            f'<text x="{x:.1f}" y="{top + plot_h + 15}" text-anchor="middle">{i * step:g}</text>'
        )
    parts.append("</svg>")
    return "\n".join(parts) + "\n"


def column_chart_svg(
    series: dict[str, Sequence[float]], *, title: str, x_label: str, y_label: str
) -> str:
    """Grouped columns per trial (thesis fig. 6.2.4), one colour per series, with a legend."""
    left, right, top, bottom = SVG_MARGIN
    plot_w, plot_h = SVG_WIDTH - left - right, SVG_HEIGHT - top - bottom
    names = list(series)
    trials = max((len(v) for v in series.values()), default=0)
    peak = max((v for values in series.values() for v in values if math.isfinite(v)), default=1.0)
    step = _nice_step(peak, 5)
    y_max = step * max(1, math.ceil(peak / step + 1e-9))
    y_ticks = [step * k for k in range(round(y_max / step) + 1)]
    parts = _svg_frame(title, x_label, y_label, y_max, y_ticks)
    group_w = plot_w / max(trials, 1)
    bar_w = group_w * 0.8 / max(len(names), 1)
    for k in range(trials):
        for j, name in enumerate(names):
            value = series[name][k]
            h = plot_h * min(value, y_max) / y_max if math.isfinite(value) else 0.0
            x = left + k * group_w + group_w * 0.1 + j * bar_w
            parts.append(
                f'<rect x="{x:.1f}" y="{top + plot_h - h:.1f}" width="{bar_w:.1f}" '
                f'height="{h:.1f}" fill="{SVG_COLOURS[j % len(SVG_COLOURS)]}"/>'
            )
        parts.append(
            f'<text x="{left + (k + 0.5) * group_w:.1f}" y="{top + plot_h + 15}" '
            f'text-anchor="middle">{k + 1}</text>'
        )
    for j, name in enumerate(names):
        x = left + 10 + j * 140
        parts.append(
            f'<rect x="{x}" y="{top - 14}" width="10" height="10" '
            f'fill="{SVG_COLOURS[j % len(SVG_COLOURS)]}"/>'
        )
        parts.append(f'<text x="{x + 14}" y="{top - 5}">{_svg_escape(name)}</text>')
    parts.append("</svg>")
    return "\n".join(parts) + "\n"


# ------------------------------------------------------------------------------------------
# The accuracy bench
# ------------------------------------------------------------------------------------------


@dataclass
class AccuracyResult:
    """Everything ``bench accuracy`` computed (the JSON is :func:`asdict` of it)."""

    seeds: list[int]
    trackers: list[str]
    default_tracker: str
    combinations: list[list[str]]
    simulated: dict[str, dict[str, dict[str, dict[str, Any]]]]  # trajectory → cal → tracker
    coverage_all: dict[str, dict[str, dict[str, Any]]]  # cal → tracker → figures
    requirements: list[dict[str, Any]]
    thesis: dict[str, Any]
    window_investigation: list[dict[str, Any]]
    datasets: dict[str, Any] = field(default_factory=dict)
    families: dict[str, Any] = field(default_factory=dict)
    # The recordings with an OS orientation: every estimate beside the OS's (bench_orientation).
    orientation: dict[str, Any] = field(default_factory=dict)


def judged_seeds(seeds: Sequence[int]) -> list[int]:
    """The further seeds the targets are judged on besides ``seeds``: after the last of them."""
    if not seeds:
        return []
    return list(range(max(seeds) + 1, max(seeds) + 1 + (JUDGED_FACTOR - 1) * len(seeds)))


def _requirements(
    judged: Sequence[Case], shown: Sequence[Case], default: str
) -> list[dict[str, Any]]:
    """Each target on the ``judged`` cases (the default tracker, six-face, on every seed
    judged), with its figure on the ``shown`` seeds beside it."""

    def default_cases(cases: Sequence[Case], trajectory: str | None = None) -> list[Case]:
        return [
            c
            for c in cases
            if c.tracker == default
            and c.calibration == REQUIREMENT_CALIBRATION
            and trajectory in (None, c.trajectory)
        ]

    def figures(cases: Sequence[Case], trajectory: str) -> dict[str, Any]:
        group = default_cases(cases, trajectory)
        return summarise(group) if group else {}

    trials = sorted({c.seed for c in judged})
    out: list[dict[str, Any]] = []
    for label, trajectory, key, limit, unit in REQUIREMENTS:
        value = figures(judged, trajectory).get(key)
        out.append(
            {
                "requirement": f"{label} ≤ {limit:g} {unit}",
                "value": value,
                "shown": figures(shown, trajectory).get(key),
                "seeds": len(trials),
                "unit": unit,
                "limit": limit,
                "pass": value is not None and value <= limit,
            }
        )
    mine = default_cases(judged)
    if mine:
        coverage = summarise(mine)["coverage"]
        seen = summarise(default_cases(shown))["coverage"]
        one, two = coverage["within_1sigma"], coverage["within_2sigma"]
        low, high = COVERAGE_TARGET_1SIGMA

        def percent(value: float | None) -> float | None:
            return None if value is None else 100.0 * value

        out.append(
            {
                "requirement": f"moves within 1σ in {100 * low:.0f}–{100 * high:.0f} %",
                "value": percent(one),
                "shown": percent(seen["within_1sigma"]),
                "seeds": len(trials),
                "unit": "%",
                "limit": [100 * low, 100 * high],
                "pass": one is not None and low <= one <= high,
            }
        )
        out.append(
            {
                "requirement": f"moves within 2σ ≥ {100 * COVERAGE_TARGET_2SIGMA:.0f} %",
                "value": percent(two),
                "shown": percent(seen["within_2sigma"]),
                "seeds": len(trials),
                "unit": "%",
                "limit": 100 * COVERAGE_TARGET_2SIGMA,
                "pass": two is not None and two >= COVERAGE_TARGET_2SIGMA,
            }
        )
    return out


def run_accuracy(
    *,
    seeds: Sequence[int],
    quick: bool,
    datasets: Path | None,
    trajectories: Sequence[str] = sim.TRAJECTORIES,
    thesis_seeds: Sequence[int] | None = None,
) -> AccuracyResult:
    names = [n for n in _tracker_order(trackers.names()) if n not in WALK_TRACKERS]
    default = trackers.default_name()
    combinations = combinations_for(names, quick=quick)
    started = time.perf_counter()
    cases = _run_seeds(seeds, trajectories, combinations, hand_rests=True)
    log.info(
        "simulated Monte-Carlo: %d replays in %.1f s", len(cases), time.perf_counter() - started
    )
    started = time.perf_counter()
    further = _run_seeds(
        judged_seeds(seeds), trajectories, [(default, REQUIREMENT_CALIBRATION)], hand_rests=True
    )
    log.info(
        "targets' further seeds: %d replays in %.1f s", len(further), time.perf_counter() - started
    )
    simulated: dict[str, dict[str, dict[str, dict[str, Any]]]] = {}
    for (trajectory, calibration, tracker), group in _group(
        cases, lambda c: (c.trajectory, c.calibration, c.tracker)
    ).items():
        simulated.setdefault(trajectory, {}).setdefault(calibration, {})[tracker] = summarise(group)
    coverage_all: dict[str, dict[str, dict[str, Any]]] = {}
    for (calibration, tracker), group in _group(
        cases, lambda c: (c.calibration, c.tracker)
    ).items():
        figures = summarise(group)
        coverage_all.setdefault(calibration, {})[tracker] = {
            **figures["coverage"],
            "moves": figures["moves"],
            "moves_missed": figures["moves_missed"],
            "extra_segments": figures["extra_segments"],
        }

    trial_seeds = (
        list(thesis_seeds)
        if thesis_seeds is not None
        else [seeds[0] + k for k in range(THESIS_TRIALS)]
    )
    started = time.perf_counter()
    trials = thesis_trials(trial_seeds, names)
    windows = window_investigation(trial_seeds)
    log.info("thesis experiment and window investigation in %.1f s", time.perf_counter() - started)
    thesis = {
        "calibration": THESIS_CALIBRATION,
        "seeds": trial_seeds,
        "trials": trials,
        "means": {
            name: {
                "a1_percent": _mean([row[1] for row in rows]),
                "a2_percent": _mean([row[2] for row in rows]),
                "average_percent": _mean([row[3] for row in rows]),
            }
            for name, rows in trials.items()
        },
        "thesis_means": {
            "x_percent": THESIS_MEAN_X_PERCENT,
            "z_percent": THESIS_MEAN_Z_PERCENT,
            "average_percent": THESIS_MEAN_PERCENT,
        },
    }
    result = AccuracyResult(
        seeds=list(seeds),
        trackers=names,
        default_tracker=default,
        combinations=[list(c) for c in combinations],
        simulated=simulated,
        coverage_all=coverage_all,
        requirements=_requirements([*cases, *further], cases, default),
        thesis=thesis,
        window_investigation=windows,
    )
    if datasets is None or not datasets.is_dir():
        result.datasets = {"folder": None if datasets is None else str(datasets), "absent": True}
    else:
        started = time.perf_counter()
        result.datasets = {
            "folder": str(datasets),
            "absent": False,
            "recordings": run_datasets(datasets, [*names, *WALK_TRACKERS]),
        }
        log.info("real recordings in %.1f s", time.perf_counter() - started)
    if datasets is not None and datasets.is_dir():
        from phonepose import bench_orientation  # it builds on this module's metrics

        started = time.perf_counter()
        rows = bench_orientation.run(datasets)
        headers, cells = bench_orientation.table(rows)
        result.orientation = {"headers": headers, "rows": cells, "recordings": rows}
        log.info("orientation against the OS's in %.1f s", time.perf_counter() - started)
    started = time.perf_counter()
    result.families = _families(seeds, datasets if datasets is not None else None)
    log.info("families and real recordings in %.1f s", time.perf_counter() - started)
    return result


def _families(seeds: Sequence[int], datasets: Path | None) -> dict[str, Any]:
    """Every family of motion and real recording: the default beside standing still, the
    thesis and VQF (``bench_families``)."""
    from phonepose import bench_families  # it builds on this module's metrics

    trials = bench_families.run(seeds, datasets if datasets and datasets.is_dir() else None)
    headers, rows = bench_families.table(trials)
    return {"headers": headers, "rows": rows, **bench_families.report(trials)}


def _simulated_rows(
    result: AccuracyResult,
    figure: Callable[[dict[str, Any]], str],
    trajectories: Sequence[str] | None = None,
) -> list[list[str]]:
    rows: list[list[str]] = []
    for trajectory, by_calibration in result.simulated.items():
        if trajectories is not None and trajectory not in trajectories:
            continue
        for calibration in CALIBRATIONS:
            by_tracker = by_calibration.get(calibration)
            if by_tracker is None:
                continue
            rows.append(
                [
                    trajectory,
                    calibration,
                    *(
                        figure(by_tracker[name]) if name in by_tracker else "·"
                        for name in result.trackers
                    ),
                ]
            )
    return rows


def _tracker_headers(result: AccuracyResult) -> list[str]:
    return [
        f"{n} (thesis)"
        if n == BASELINE_TRACKER
        else (f"{n} (default)" if n == result.default_tracker else n)
        for n in result.trackers
    ]


def _per_axis_trajectories(result: AccuracyResult) -> list[str]:
    return [
        t
        for t, by_cal in result.simulated.items()
        if any(
            f.get("per_axis_mean_percent") is not None
            for by_tracker in by_cal.values()
            for f in by_tracker.values()
        )
    ]


def _dataset_rows(result: AccuracyResult) -> tuple[list[str], list[list[str]], list[list[str]]]:
    headers = [
        "recording",
        "grade",
        "tracker",
        "tilt RMS °",
        "orient. RMS °",
        "2 s err cm",
        "5 s err cm",
        "end err cm",
        "loop %",
        "moves",
        "rests",
    ]
    rows: list[list[str]] = []
    calibration_rows: list[list[str]] = []
    for job in result.datasets.get("recordings", []):
        if "calibration" in job:
            c = job["calibration"]
            calibration_rows.append(
                [
                    job["recording"],
                    job["grade"],
                    str(c.get("method", "–")),
                    str(c.get("poses", "–")),
                    _fmt(c.get("residual_uncalibrated_mg")),
                    _fmt(c.get("residual_mg")),
                    str(c.get("error", "")) or " ".join(c.get("faces", [])),
                    str(c.get("verdict", "FAIL")),
                ]
            )
            continue
        for name, f in job["trackers"].items():
            if "skipped" in f or "error" in f:
                rows.append(
                    [
                        job["recording"],
                        job["grade"],
                        name,
                        f"({f.get('skipped') or f.get('error')})",
                        *[""] * 7,
                    ]
                )
                continue
            rows.append(
                [
                    job["recording"],
                    job["grade"],
                    name,
                    _fmt(f.get("tilt_rms_deg"), 2),
                    _fmt(f.get("orientation_rms_deg"), 2),
                    _fmt(f.get("error_2s_after_rest_median_cm")),
                    _fmt(f.get("error_5s_after_rest_median_cm")),
                    _fmt(f.get("end_error_cm")),
                    _fmt(f.get("loop_closure_percent")),
                    str(f["segments"]),
                    "–" if f["rest_runs"] is None else str(f["rest_runs"]),
                ]
            )
    return headers, rows, calibration_rows


CALIBRATION_HEADERS = [
    "recording",
    "grade",
    "method",
    "poses",
    "residual before mg",
    "residual after mg",
    "note (poses found)",
    "verdict",
]


def _sections(
    result: AccuracyResult, table: Callable[[Sequence[str], Sequence[Sequence[str]]], str]
) -> list[str]:
    """The tables, in the given format, each preceded by its title line."""
    n = len(result.seeds)
    headers = ["trajectory", "calibration", *_tracker_headers(result)]
    out = [
        f"Endpoint error |final tracked − final true position|, cm: median / p90 over {n} seeds",
        table(
            headers,
            _simulated_rows(
                result, lambda f: f"{_fmt(f['endpoint_median_cm'])} / {_fmt(f['endpoint_p90_cm'])}"
            ),
        ),
        "Thesis per-axis % error on the ±45° axes, mean of the two (the thesis: 91.3 %)",
        table(
            headers,
            _simulated_rows(
                result, lambda f: _fmt(f["per_axis_mean_percent"]), _per_axis_trajectories(result)
            ),
        ),
        "1 m line: length error |‖tracked‖ − ‖true‖|, cm, median",
        table(
            headers,
            _simulated_rows(result, lambda f: _fmt(f["length_error_median_cm"]), ["line_1m"]),
        ),
        "Tape-measure coverage, all trajectories: moves with |distance error| ≤ 1σ / ≤ 2σ, % "
        "(moves with a σ; missed moves)",
        table(
            ["calibration", *_tracker_headers(result)],
            [
                [
                    calibration,
                    *(
                        (
                            f"{_fraction(c['within_1sigma'])} / {_fraction(c['within_2sigma'])} "
                            f"(n={c['moves_with_sigma']}; missed {c['moves_missed']})"
                        )
                        if (c := result.coverage_all.get(calibration, {}).get(name))
                        else "·"
                        for name in result.trackers
                    ),
                ]
                for calibration in CALIBRATIONS
                if calibration in result.coverage_all
            ],
        ),
    ]
    thesis = result.thesis
    seed_rows = thesis["trials"].get(BASELINE_TRACKER, [])
    means = thesis["means"]
    trial_table = [
        [str(k + 1), str(int(r[0])), _fmt(r[1]), _fmt(r[2]), _fmt(r[3])]
        for k, r in enumerate(seed_rows)
    ]
    m = means.get(BASELINE_TRACKER, {})
    trial_table.append(
        [
            "mean",
            "",
            _fmt(m.get("a1_percent")),
            _fmt(m.get("a2_percent")),
            _fmt(m.get("average_percent")),
        ]
    )
    trial_table.append(
        [
            "thesis",
            "",
            _fmt(THESIS_MEAN_X_PERCENT),
            _fmt(THESIS_MEAN_Z_PERCENT),
            _fmt(THESIS_MEAN_PERCENT),
        ]
    )
    out += [
        f"Table 6.2.3 reproduced: {len(seed_rows)} simulated semicircle trials, tracker "
        f"{BASELINE_TRACKER}, {THESIS_CALIBRATION} calibration (thesis columns: X, Z)",
        table(["trial", "seed", "a1 (X) %", "a2 (Z) %", "average %"], trial_table),
        f"The same {len(seed_rows)} trials, every tracker, {THESIS_CALIBRATION}: mean % error",
        table(
            ["tracker", "a1 %", "a2 %", "average %"],
            [
                [
                    name,
                    _fmt(means[name]["a1_percent"]),
                    _fmt(means[name]["a2_percent"]),
                    _fmt(means[name]["average_percent"]),
                ]
                for name in result.trackers
                if name in means
            ]
            + [
                [
                    "thesis (real phone)",
                    _fmt(THESIS_MEAN_X_PERCENT),
                    _fmt(THESIS_MEAN_Z_PERCENT),
                    _fmt(THESIS_MEAN_PERCENT),
                ]
            ],
        ),
        "The seed tracker on perfect sensors (simulate(..., ideal=True)), same semicircle seeds",
        table(
            ["variant", "per-axis %", "endpoint cm", "peak/true dist"],
            [
                [
                    w["variant"],
                    _fmt(w["per_axis_mean_percent"]),
                    _fmt(w["endpoint_median_cm"]),
                    _fmt(w["peak_distance_fraction"], 2),
                ]
                for w in result.window_investigation
            ],
        ),
    ]
    if result.datasets.get("absent"):
        out += [f"Real recordings: folder {result.datasets.get('folder')} is absent: skipped", ""]
    else:
        headers, rows, calibration_rows = _dataset_rows(result)
        out += [
            "Real recordings (as recorded, and at browser grade: 60 Hz ± 3 ms, 0.1 m/s², 0.1 °/s)",
            table(headers, rows),
        ]
        walks = walk_verdicts(result)
        if walks:
            out += [
                "Walks: the default's loop closure against x-io's own method (xio-foot)",
                "\n".join(walks),
            ]
        if calibration_rows:
            out += [
                "Calibration on a real recording (min pose 1.5 s)",
                table(CALIBRATION_HEADERS, calibration_rows),
            ]
    return out


def walk_verdicts(result: AccuracyResult) -> list[str]:
    """Per walk and grade: the default's loop closure against x-io's own method's (PASS when
    it closes at least as well)."""
    default = result.default_tracker
    lines = []
    for job in result.datasets.get("recordings", []):
        figures = job.get("trackers", {})
        ours = figures.get(default, {}).get("loop_closure_percent")
        draws = job.get("walk_draws", {})
        for reference in WALK_TRACKERS:
            theirs = figures.get(reference, {}).get("loop_closure_percent")
            if ours is None or theirs is None:
                continue
            mine, other = draws.get(default), draws.get(reference)
            if mine and other:
                wins = sum(1 for a, b in zip(mine, other, strict=True) if a <= b)
                verdict = "PASS" if np.mean(mine) <= np.mean(other) else "FAIL"
                lines.append(
                    f"- {verdict}: {job['recording']} ({job['grade']}, mean over {len(mine)} "
                    f"timing draws) loop closes to {np.mean(mine):.2f} % with {default} "
                    f"({min(mine):.2f}–{max(mine):.2f}), {np.mean(other):.2f} % with "
                    f"{reference} ({min(other):.2f}–{max(other):.2f}); {default} closes "
                    f"better in {wins} of {len(mine)}; the tables' draw: {ours:.2f} / "
                    f"{theirs:.2f} %"
                )
                continue
            verdict = "PASS" if ours <= theirs else "FAIL"
            lines.append(
                f"- {verdict}: {job['recording']} ({job['grade']}) loop closes to "
                f"{ours:.2f} % with {default}, {theirs:.2f} % with {reference}"
            )
    return lines


def _verdict_lines(result: AccuracyResult) -> list[str]:
    lines = []
    for r in result.requirements:
        value, seen = r["value"], r.get("shown")
        judged = "–" if value is None else f"{value:.2f} {r['unit']}"
        beside = "" if seen is None else f" ({seen:.2f} on the {len(result.seeds)} shown)"
        lines.append(
            f"{'PASS' if r['pass'] else 'FAIL'}  {result.default_tracker}, "
            f"{REQUIREMENT_CALIBRATION}: {r['requirement']}: {judged} over "
            f"{r.get('seeds', len(result.seeds))} seeds{beside}"
        )
    return lines


def human_report(result: AccuracyResult) -> str:
    sections = _sections(result, text_table)
    parts: list[str] = [
        f"phonepose bench accuracy: seeds {result.seeds[0]}–{result.seeds[-1]} "
        f"({len(result.seeds)}), trackers {', '.join(result.trackers)}",
        "",
    ]
    for title, body in zip(sections[::2], sections[1::2], strict=True):
        parts += [title, body, ""] if body else [title]
    if result.families:
        from phonepose.bench_families import COVERAGE_FACTOR

        parts += [
            "Families of motion (fresh seeds, rests 0.5–3 s, browser grade unless said) and "
            "real recordings: the default beside standing still, the thesis and VQF "
            f"(coverage over {COVERAGE_FACTOR}× the seeds: the default alone on the further ones)",
            text_table(result.families["headers"], result.families["rows"]),
            "",
        ]
    if result.orientation.get("rows"):
        parts += [
            "Orientation on the real recordings with the phone OS's own orientation: tilt RMS / "
            "total orientation RMS after the best constant yaw offset (°)",
            text_table(result.orientation["headers"], result.orientation["rows"]),
            "",
        ]
    parts += ["Requirements", *_verdict_lines(result), *_family_verdicts(result)]
    if result.orientation.get("recordings"):
        from phonepose import bench_orientation

        parts += bench_orientation.verdict_lines(result.orientation["recordings"])
    return "\n".join(parts) + "\n"


def _family_verdicts(result: AccuracyResult) -> list[str]:
    """PASS/FAIL per family or recording and criterion (position, σ, rests, tilt)."""
    if not result.families:
        return []
    headers = result.families["headers"]
    lines: list[str] = []
    for row in result.families["rows"]:
        cells = dict(zip(headers, row, strict=True))
        for criterion, column in (
            ("position ≤ standing still", "position"),
            ("1σ 60–75 %, 2σ ≥ 90 %", "coverage"),
            ("tilt ≤ 1.1× VQF (live, run)", "tilt"),
        ):
            verdict = cells[column]
            if verdict in ("PASS", "FAIL"):
                lines.append(f"{verdict}  {cells['source']}: {criterion}")
        lost = cells["rests lost"].split(" of ")
        if lost[1] != "0":
            verdict = "PASS" if lost[0] == "0" else "FAIL"
            lines.append(
                f"{verdict}  {cells['source']}: no rest of 0.8 s lost ({cells['rests lost']})"
            )
    return lines


def window_explanation(variants: Sequence[dict[str, Any]]) -> str:
    """Why the 64-sample window alone puts the thesis's method near 100 %, with our figures."""
    figures = {w["variant"]: w for w in variants}
    window_s = SeedSettings().velocity_window / BROWSER_RATE_HZ
    dead_band = SeedSettings().velocity_threshold * sim.STANDARD_GRAVITY * BROWSER_RATE_HZ

    def figure(index: int) -> str:
        label = WINDOW_VARIANTS[index][0]
        w = figures.get(label, {})
        return (
            f"{_fmt(w.get('per_axis_mean_percent'))} % (endpoint "
            f"{_fmt(w.get('endpoint_median_cm'))} cm)"
        )

    return (
        "Why the thesis's method sits near 100 % whatever the sensors. Its velocity is the sum "
        "of the last 64 velocity increments (eq. 5.6.1): with perfect increments that is "
        f"v̂(t) = v(t) − v(t − T), T = 64 samples ≈ {window_s:.2f} s at 60 Hz. The velocity "
        "only remembers the last ~1 s: after a 4 s move the window has forgotten most of it. "
        "Integrated over the trial, ∫v̂ dt = ∫v(t) dt − ∫v(t − T) dt, which is exactly zero "
        "once the device has rested for T after the move: the window is a high-pass filter "
        "with zero gain at DC, so the model walks back to where it began, and an endpoint at "
        "the start gives E = |(s_r − 0)/s_r| = 100 % on every axis, whatever the sensor "
        "quality. On perfect sensors (table above) the window without the dead-band gives "
        f"{figure(1)}: the start point, exactly. The 0.001 g·s dead-band (at 60 Hz any "
        f"acceleration component under {dead_band:.2f} m/s² is dropped) is what the window "
        "was added to fix: without the window it leaves the velocity stuck after the "
        f'deceleration (the thesis\'s "continue to move at a constant velocity"), '
        f"{figure(2)}; with both, as in the thesis, {figure(0)}. Only plain double "
        f"integration is right on perfect sensors: {figure(3)}. So the thesis's 91.3 % says "
        "little about its Nexus 5's sensors: the method returns near the start by design, "
        "and a real phone's noise and bias only scatter it around 100 %.\n"
    )


REAL_RECORDINGS_NOTE = (
    "How: tilt RMS = RMS over samples with finite truth of `quaternion.tilt_angle_between`; "
    "orient. RMS = the total orientation error after removing the best constant yaw offset. "
    "BROAD: for each end of a sidecar stationary interval (used for evaluation only), the error "
    "of the tracked displacement over the next 2 s / 5 s against the truth's, both in their start "
    "frames (truth frame fixed by its first valid pose), median over the rest ends; end err = "
    "position error at the last valid truth sample. x-io walk: loop % = |final position| as % of "
    "25 m; xio-foot (x-io Gait-Tracking's own method for a foot: 3 m/s² threshold, 0.1 s margin) "
    "runs on the walk only. moves = replay segments; rests = runs of the tracker's own rest "
    "flags (– for seed, which has none). Browser grade: 60 Hz events with N(0, 3 ms) interval "
    "jitter, accelerometer and gyroscope interpolated linearly and rounded to 0.1 m/s² and "
    "0.1 °/s. smoother-os needs os_q columns, which these recordings lack."
)


def _svg_name(tracker: str, figure: str) -> str:
    return f"thesis-{figure}-{tracker}.svg"


def write_report(result: AccuracyResult, folder: Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "accuracy.json").write_text(
        json.dumps(asdict(result), indent=1, allow_nan=False) + "\n", encoding="utf-8"
    )
    sections = _sections(result, markdown_table)
    lines = [
        "# phonepose accuracy benchmark",
        "",
        f"Seeds {result.seeds[0]}–{result.seeds[-1]} ({len(result.seeds)} phones, one "
        f"`draw_phone(seed)` each), trackers {', '.join(result.trackers)} (default "
        f"`{result.default_tracker}`, baseline `{BASELINE_TRACKER}` = the 2018 thesis's method), "
        f"calibrations {', '.join(CALIBRATIONS)} fitted from simulated calibration recordings of "
        "the same phone. Positions are compared in the start frame; truth in the start frame "
        "fixed by the truth's first pose.",
        "",
        "Metrics: endpoint error = |final tracked − final true position| (3-D); per-axis error = "
        "the thesis's E = |(s_r − s_m)/s_r| on two horizontal axes at ±45° to the true "
        "displacement (on chord-aligned axes one true component is ~0 and its percentage "
        "explodes), mean over trials of the two axes' average; coverage = fraction of true "
        "moves whose distance error (tracked segment distance against the true distance "
        "between the same samples) is within the tracker's 1σ / 2σ, moves matched to tracker "
        "segments by time overlap (missed moves are listed, not counted).",
        "",
        "## Requirements (default tracker, six-face calibration)",
        "",
        *[f"- {line}" for line in _verdict_lines(result)],
        "",
    ]
    for title, body in zip(sections[::2], sections[1::2], strict=True):
        lines += [f"## {title}", "", body, ""] if body else [f"## {title}", ""]
        if title.startswith("Real recordings ("):
            lines += [REAL_RECORDINGS_NOTE, ""]
        if title.startswith("The seed tracker on perfect sensors"):
            lines += [window_explanation(result.window_investigation), ""]
    if result.orientation.get("rows"):
        from phonepose import bench_orientation

        lines += [
            "## Orientation against the phone OS's own (real recordings with os_q)",
            "",
            markdown_table(result.orientation["headers"], result.orientation["rows"]),
            "",
            *[
                f"- {line}"
                for line in bench_orientation.verdict_lines(result.orientation["recordings"])
            ],
            "",
        ]
    lines += ["## Histograms of the 16 semicircle trials (thesis figs. 6.2.1–6.2.4)", ""]
    trials = dict(result.thesis["trials"])
    trials_thesis = [
        [float(k + 1), x, z, 0.5 * (x + z)] for k, (x, z) in enumerate(THESIS_TABLE_6_2_3)
    ]
    for name, rows in [("thesis-table-6.2.3", trials_thesis), *trials.items()]:
        label = (
            "the thesis's own trials (Table 6.2.3, real Nexus 5)"
            if name.startswith("thesis")
            else f"tracker {name}, {THESIS_CALIBRATION} calibration, simulated"
        )
        axis_names = ("X", "Z") if name.startswith("thesis") else ("a1 (+45°)", "a2 (−45°)")
        figures = {
            "fig-6.2.1": histogram_svg(
                [r[1] for r in rows],
                title=f"{axis_names[0]} axis % error: {name}",
                x_label="% error",
            ),
            "fig-6.2.2": histogram_svg(
                [r[2] for r in rows],
                title=f"{axis_names[1]} axis % error: {name}",
                x_label="% error",
            ),
            "fig-6.2.3": histogram_svg(
                [r[3] for r in rows], title=f"average % error: {name}", x_label="% error"
            ),
            "fig-6.2.4": column_chart_svg(
                {
                    axis_names[0]: [r[1] for r in rows],
                    axis_names[1]: [r[2] for r in rows],
                    "average": [r[3] for r in rows],
                },
                title=f"% error per trial: {name}",
                x_label="trial",
                y_label="% error",
            ),
        }
        lines += [f"### {label}", ""]
        for figure, svg in figures.items():
            filename = _svg_name(name, figure)
            (folder / filename).write_text(svg, encoding="utf-8")
            lines.append(f"![{figure} {name}]({filename})")
        lines.append("")
    (folder / "accuracy.md").write_text("\n".join(lines) + "\n", encoding="utf-8")


def _seeds(args: argparse.Namespace) -> list[int]:
    count = args.seeds if args.seeds is not None else (QUICK_SEEDS if args.quick else DEFAULT_SEEDS)
    return [args.first_seed + k for k in range(max(1, int(count)))]


def _datasets_folder(args: argparse.Namespace) -> Path:
    return Path(args.datasets) if args.datasets else DATASETS_DEFAULT


def accuracy(args: argparse.Namespace) -> int:
    started = time.perf_counter()
    trajectories = tuple(getattr(args, "trajectories", None) or sim.TRAJECTORIES)
    thesis_seeds = getattr(args, "thesis_seeds", None)
    result = run_accuracy(
        seeds=_seeds(args),
        quick=bool(args.quick),
        datasets=_datasets_folder(args),
        trajectories=trajectories,
        thesis_seeds=thesis_seeds,
    )
    if args.report:
        write_report(result, Path(args.report))
        log.info("report written to %s", Path(args.report) / "accuracy.md")
    if args.json:
        sys.stdout.write(json.dumps(asdict(result), indent=1, allow_nan=False) + "\n")
    else:
        sys.stdout.write(human_report(result))
    log.info("bench accuracy took %.1f s", time.perf_counter() - started)
    return 0


def main(args: argparse.Namespace) -> int:
    """Entry point of ``phonepose bench``; returns the exit code."""
    if args.what == "accuracy":
        return accuracy(args)
    if args.what == "speed":
        from phonepose import bench_speed  # its own module: it shares only the datasets folder

        return bench_speed.speed(args)
    sys.stderr.write(
        "phonepose: bench load is not implemented yet (left to a later issue: "
        "many simulated phones streaming to a live server)\n"
    )
    return EXIT_NOT_IMPLEMENTED
