"""Benchmark ``phonepose bench lever-arm``: the pose of the phone, not of its accelerometer.

Per seed one simulated phone (``sim.draw_phone``) with its accelerometer at a drawn lever arm
(``sim.draw_lever_arm``: within ±4 cm, ±4 cm, ±3 mm of a 7 × 15 cm body's centre, measured from
the reference point, the middle of the bottom edge). The phone is calibrated (six-face, as the
accuracy bench's requirement), its lever arm is fitted from the wizard's corner turns
(``simulate_corner_turns`` → ``fit_lever_arm``, calibrated readings), and every family is
tracked by the default tracker three times: with the true arm, with the estimated one and with
none (the sensor's own path). The error is the distance between the tracked and the true end
point of the reference point, in the start frame. Browser grade throughout: the simulator's
~60 Hz delivery with jitter, drops and Chromium's rounding.

Families: the semicircle with its 180° turn, rotation in place (180° of yaw), the figure-8
with tilt, and a 50 cm tape-measure move during which the phone turns 90° (``tape_turn``).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import sys
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from phonepose.core import simulate as sim
from phonepose.core import trackers
from phonepose.core.calibration import calibrate
from phonepose.core.lever_arm import LeverArmError, fit_lever_arm
from phonepose.core.quaternion import Array
from phonepose.core.samples import Truth
from phonepose.core.simulate_lever_arm import FAMILIES, simulate_corner_turns, simulate_family
from phonepose.core.trackers.base import StartFrame
from phonepose.replay import replay

DEFAULT_SEEDS = 40  # phones; a few minutes on 2 cores
QUICK_SEEDS = 4
WORKERS = 2  # processes; results are gathered in seed order
ARMS = ("true", "estimated", "none")
# The default tracker, and one whose rests hold still through a turn in place (the default's
# own error there, with no lever arm at all, is 2.9 cm median: see the README's accuracy table).
SECOND_TRACKER = "xio"
CALIBRATION: Literal["six-face"] = "six-face"
CM = 100.0  # cm per m
MM = 1000.0  # mm per m

# --- targets (issue #18): median over fresh seeds ---
TARGET_OFFSET_MM = 3.0  # the estimated arm within this of the true one (3D)
TARGET_SEMICIRCLE_RATIO = 1.2  # semicircle end point: estimated arm's error ≤ this × true arm's
TARGET_ROTATION_CM = 1.0  # rotation in place, estimated arm


@dataclass(frozen=True)
class SeedResult:
    seed: int
    lever_arm_m: list[float]
    estimated_m: list[float] | None  # None: the fit refused
    sigma_m: list[float] | None
    fit_error: str | None
    endpoint_cm: dict[str, dict[str, dict[str, float]]]  # tracker → family → arm → cm


def tracker_names() -> list[str]:
    return [trackers.default_name(), SECOND_TRACKER]


def truth_end(truth: Truth) -> Array:
    assert truth.orientation is not None and truth.position is not None
    frame = StartFrame()
    frame.fix(truth.orientation[0], truth.position[0])
    return np.asarray(frame.position(truth.position)[-1])


def run_seed(seed: int) -> SeedResult:
    phone = sim.draw_phone(seed)
    arm = sim.draw_lever_arm(seed)
    recorded = sim.simulate_calibration(CALIBRATION, seed=seed, phone=phone).samples
    calibration = calibrate(
        recorded.t, recorded.accelerometer, recorded.gyroscope, method=CALIBRATION
    )
    turns = simulate_corner_turns(seed=seed, phone=phone, lever_arm=arm)
    samples = turns.recording.samples
    estimated: Array | None = None
    sigma: list[float] | None = None
    problem: str | None = None
    try:
        fit = fit_lever_arm(samples.t, calibration.apply(samples.accelerometer), samples.gyroscope)
        estimated, sigma = fit.offset, [float(v) for v in fit.sigma]
    except LeverArmError as error:
        problem = str(error)
    endpoint: dict[str, dict[str, dict[str, float]]] = {n: {} for n in tracker_names()}
    arms: dict[str, Array | None] = {"true": np.asarray(arm), "estimated": estimated, "none": None}
    for family in FAMILIES:
        recording = simulate_family(family, seed=seed, phone=phone, lever_arm=arm)
        true_end = truth_end(recording.truth)
        for name in tracker_names():
            endpoint[name][family] = {}
            for label, offset in arms.items():
                if label == "estimated" and offset is None:
                    continue
                result = replay(recording, name, calibration=calibration, lever_arm=offset)
                miss = float(np.linalg.norm(result.trajectory.position[-1] - true_end))
                endpoint[name][family][label] = miss * CM
    return SeedResult(
        seed=seed,
        lever_arm_m=list(arm),
        estimated_m=None if estimated is None else [float(v) for v in estimated],
        sigma_m=sigma,
        fit_error=problem,
        endpoint_cm=endpoint,
    )


def run_seeds(seeds: Sequence[int]) -> list[SeedResult]:
    workers = min(WORKERS, os.cpu_count() or 1, len(seeds))
    if workers <= 1:
        return [run_seed(seed) for seed in seeds]
    context = multiprocessing.get_context("spawn")  # no fork of a threaded parent
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        return list(pool.map(run_seed, seeds))


def _median(values: Sequence[float]) -> float | None:
    return float(np.median(values)) if values else None


def _percentile(values: Sequence[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def summarise(results: Sequence[SeedResult]) -> dict[str, Any]:
    """Offset errors, endpoint medians per family and arm, and the targets met."""
    fitted = [r for r in results if r.estimated_m is not None and r.sigma_m is not None]
    offset_errors = [
        np.asarray(r.estimated_m) - np.asarray(r.lever_arm_m)
        for r in fitted
        if r.estimated_m is not None
    ]
    errors_3d = [float(np.linalg.norm(e)) * MM for e in offset_errors]
    errors_xy = [float(np.linalg.norm(e[:2])) * MM for e in offset_errors]
    within = [
        float(np.mean(np.abs(e[:2]) <= np.asarray(r.sigma_m)[:2]))
        for e, r in zip(offset_errors, fitted, strict=True)
        if r.sigma_m is not None
    ]
    by_tracker: dict[str, dict[str, dict[str, dict[str, float | None]]]] = {}
    for name in tracker_names():
        by_tracker[name] = {}
        for family in FAMILIES:
            by_tracker[name][family] = {}
            for arm in ARMS:
                values = [
                    r.endpoint_cm[name][family][arm]
                    for r in results
                    if arm in r.endpoint_cm[name][family]
                ]
                by_tracker[name][family][arm] = {
                    "median_cm": _median(values),
                    "p90_cm": _percentile(values, 90.0),
                }
    families = by_tracker[trackers.default_name()]
    semicircle = families["semicircle"]
    true_median = semicircle["true"]["median_cm"]
    estimated_median = semicircle["estimated"]["median_cm"]
    ratio = (
        None
        if true_median is None or estimated_median is None or true_median <= 0.0
        else estimated_median / true_median
    )
    offset_median = _median(errors_3d)
    rotation = families["rotation_in_place"]["estimated"]["median_cm"]
    targets = {
        "offset_mm": {
            "value": offset_median,
            "limit": TARGET_OFFSET_MM,
            "met": offset_median is not None and offset_median <= TARGET_OFFSET_MM,
        },
        "semicircle_ratio": {
            "value": ratio,
            "limit": TARGET_SEMICIRCLE_RATIO,
            "met": ratio is not None and ratio <= TARGET_SEMICIRCLE_RATIO,
        },
        "rotation_in_place_cm": {
            "value": rotation,
            "limit": TARGET_ROTATION_CM,
            "met": rotation is not None and rotation <= TARGET_ROTATION_CM,
        },
    }
    return {
        "seeds": len(results),
        "fits": len(fitted),
        "fit_errors": [r.fit_error for r in results if r.fit_error is not None],
        "offset_error_mm": {
            "median_3d": offset_median,
            "p90_3d": _percentile(errors_3d, 90.0),
            "median_xy": _median(errors_xy),
            "within_1sigma_xy": _median(within) if within else None,
            "within_1sigma_xy_fraction": float(np.mean(within)) if within else None,
        },
        "trackers": by_tracker,
        "targets": targets,
        "rotation_in_place_second_tracker_cm": by_tracker[SECOND_TRACKER]["rotation_in_place"],
    }


def _fmt(value: float | None, digits: int = 1) -> str:
    return "–" if value is None or not np.isfinite(value) else f"{value:.{digits}f}"


def markdown(summary: dict[str, Any]) -> str:
    """The README's table: per family the end point's error with the true, estimated, no arm."""
    lines = [
        "End point of the reference point, error median (p90) in cm:",
        "",
        "| family | tracker | true arm | estimated arm | no arm |",
        "|---|---|---:|---:|---:|",
    ]
    for family in FAMILIES:
        for name, per_family in summary["trackers"].items():
            arms = per_family[family]
            cells = [
                f"{_fmt(arms[arm]['median_cm'])} ({_fmt(arms[arm]['p90_cm'])})" for arm in ARMS
            ]
            lines.append(f"| {family} | `{name}` | " + " | ".join(cells) + " |")
    offset = summary["offset_error_mm"]
    lines += [
        "",
        f"Sensor offset error over {summary['fits']} fits of {summary['seeds']} phones: median "
        f"{_fmt(offset['median_3d'])} mm in 3D (p90 {_fmt(offset['p90_3d'])} mm), "
        f"{_fmt(offset['median_xy'])} mm in the screen's plane; the stated 1σ covers "
        f"{_fmt(100.0 * (offset['within_1sigma_xy_fraction'] or 0.0), 0)} % of the x and y "
        "errors.",
        "",
        "| target | value | limit | met |",
        "|---|---:|---:|---|",
    ]
    for name, target in summary["targets"].items():
        met = "yes" if target["met"] else "no"
        lines.append(f"| {name} | {_fmt(target['value'], 2)} | {target['limit']} | {met} |")
    return "\n".join(lines) + "\n"


def main(args: argparse.Namespace) -> int:
    """``phonepose bench lever-arm``: prints the table (or JSON) and writes the report."""
    count = args.seeds or (QUICK_SEEDS if args.quick else DEFAULT_SEEDS)
    seeds = list(range(args.first_seed, args.first_seed + count))
    results = run_seeds(seeds)
    summary = summarise(results)
    text = markdown(summary)
    folder = Path(args.report)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "lever-arm.md").write_text(text, encoding="utf-8")
    report = {"summary": summary, "seeds": [asdict(r) for r in results]}
    (folder / "lever-arm.json").write_text(json.dumps(report, indent=1), encoding="utf-8")
    sys.stdout.write(json.dumps(summary, indent=1) + "\n" if args.json else text)
    return 0
