"""Tracker runs over stored trials: computed once per tracker and version, stored beside the
trial (``<trial>/results/<tracker>@<version>.json``) and served from there afterwards.

A run replays the trial's samples through :func:`phonepose.replay.replay` with the trial's
calibration (``meta.calibration_id`` → the stored CalibrationSummary's ``model``, else its gain
and bias; none when the id is null, ``"none"`` or unknown). A stored run is used again while
the tracker version, the calibration and the number of samples are the same; otherwise it is
computed again.

Figures, all in the start frame (origin at the first sample, z up):

- ``endpoint_m``: the last tracked position; ``path_length_m``; ``duration_s``.
- With a full truth trajectory (an imported recording with px..pz and qw..qz):
  ``endpoint_error_m`` = |tracked end − true end|; ``per_axis_error_pct`` = |tracked − true|
  per axis x, y, z over the true end's distance from the start, in %; ``per_axis_thesis_pct``
  the thesis's E on the two horizontal axes at ±45° to the true chord. Null without such truth
  or when the true end is under 5 cm from the start.
- With ``meta.truth`` of kind ``distance`` (d m between the first and the last rest):
  ``truth_distance_m`` = d and ``distance_error_m`` = | |tracked end| − d |.
- With kind ``semicircle`` (radius r): the true end is 2r from the start (its direction is not
  known, so there is no endpoint error), the true path πr: ``truth_distance_m`` = 2r,
  ``distance_error_m`` = | |tracked end| − 2r |, ``truth_path_length_m`` = πr and
  ``path_length_error_m`` = |path length − πr|.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from phonepose.archive import Archive, ArchiveError, CalibrationNotFound
from phonepose.archive_index import json_safe
from phonepose.bench import per_axis_percent_error, truth_in_start_frame
from phonepose.core import lever_arm, trackers
from phonepose.core.calibration import AccelerometerCalibration
from phonepose.core.samples import Recording
from phonepose.replay import Replay, replay

MIN_TRUE_DISTANCE = 0.05  # m; below this true end distance, no per-axis percentage
POSITION_DIGITS = 6  # decimals of a stored position (µm)
QUATERNION_DIGITS = 7


class RunError(ArchiveError):
    """The run cannot be made (no samples, unknown tracker, tracker failure)."""


def _calibration_of(archive: Archive, meta: dict[str, Any]) -> tuple[str | None, Any]:
    calibration_id = meta.get("calibration_id")
    if not isinstance(calibration_id, str) or calibration_id == "none":
        return None, None
    try:
        summary = archive.calibration(calibration_id)
    except CalibrationNotFound:
        return None, None
    try:
        if isinstance(summary.get("model"), dict):  # full precision, as the live tracker used
            calibration = AccelerometerCalibration.from_json(summary["model"])
        else:
            calibration = AccelerometerCalibration(
                gain=np.asarray(summary["gain"], dtype=np.float64).reshape(3, 3),
                bias=np.asarray(summary["bias"], dtype=np.float64).reshape(3),
            )
    except (KeyError, ValueError, TypeError) as error:
        raise RunError(f"calibration {calibration_id} cannot be read: {error}") from None
    return calibration_id, calibration


def _round(values: Any, digits: int) -> list[Any]:
    rounded: list[Any] = np.round(np.asarray(values, dtype=np.float64), digits).tolist()
    return rounded


def _segments(result: Replay, t0: float) -> list[dict[str, Any]]:
    out = []
    for index, segment in enumerate(result.segments):
        out.append(
            {
                "index": index,
                "t_start": t0 + float(segment["start_s"]),
                "t_end": t0 + float(segment["end_s"]),
                "start_s": segment["start_s"],
                "end_s": segment["end_s"],
                "distance_m": segment["distance_m"],
                "distance_sigma_m": segment.get("distance_sigma_m"),
                "displacement_m": segment["displacement_m"],
                "displacement_sigma_m": segment.get("displacement_sigma_m"),
                "path_length_m": segment["path_length_m"],
                **({"unresolved": segment["unresolved"]} if "unresolved" in segment else {}),
            }
        )
    return out


def figures(recording: Recording, result: Replay, truth: dict[str, Any] | None) -> dict[str, Any]:
    """The run's figures (see the module docstring for each and the truth it needs)."""
    positions = result.trajectory.position
    t = recording.samples.t
    endpoint = positions[-1]
    path_length = float(np.sum(np.linalg.norm(np.diff(positions, axis=0), axis=1)))
    out: dict[str, Any] = {
        "endpoint_m": [float(v) for v in endpoint],
        "path_length_m": path_length,
        "duration_s": float(t[-1] - t[0]),
        "moves": len(result.segments),
        "endpoint_error_m": None,
        "per_axis_error_pct": None,
        "per_axis_thesis_pct": None,
    }
    true = recording.truth
    if true.position is not None and true.orientation is not None:
        true_end = truth_in_start_frame(true)[-1]
        out["endpoint_error_m"] = float(np.linalg.norm(endpoint - true_end))
        distance = float(np.linalg.norm(true_end))
        out["truth_distance_m"] = distance
        if distance >= MIN_TRUE_DISTANCE:
            out["per_axis_error_pct"] = [
                float(v) for v in np.abs(endpoint - true_end) / distance * 100.0
            ]
        thesis = per_axis_percent_error(true_end, endpoint)
        out["per_axis_thesis_pct"] = None if thesis is None else list(thesis)
    elif truth is not None and truth.get("kind") in ("distance", "semicircle"):
        tracked = float(np.linalg.norm(endpoint))
        if truth["kind"] == "distance":
            expected = float(truth["distance_m"])
        else:
            radius = float(truth["radius_m"])
            expected = 2.0 * radius
            out["truth_path_length_m"] = math.pi * radius
            out["path_length_error_m"] = abs(path_length - math.pi * radius)
        out["truth_distance_m"] = expected
        out["distance_error_m"] = abs(tracked - expected)
    return out


def compute_run(archive: Archive, *, trial_id: str, tracker: str) -> dict[str, Any]:
    """Replay the trial through the tracker now (nothing stored)."""
    if tracker not in trackers.names():
        raise RunError(f"no tracker {tracker!r}; known: {', '.join(trackers.names())}")
    meta = archive.meta(trial_id)
    recording = archive.recording(trial_id)
    if len(recording.samples) < 2:
        raise RunError(f"trial {trial_id} has fewer than 2 samples: nothing to track")
    calibration_id, calibration = _calibration_of(archive, meta)
    arm = (
        lever_arm.offset_of(archive.calibration(calibration_id))
        if calibration_id is not None and meta.get("kind") not in ("calibration", "lever_arm")
        else None
    )
    try:
        result = replay(recording, tracker, calibration=calibration, lever_arm=arm)
    except Exception as error:  # a tracker bug must not take the server down
        raise RunError(f"tracker {tracker} failed on trial {trial_id}: {error}") from error
    poses = result.trajectory
    if not (np.all(np.isfinite(poses.position)) and np.all(np.isfinite(poses.orientation))):
        raise RunError(f"tracker {tracker} gave non-finite poses on trial {trial_id}")
    t0 = float(recording.samples.t[0])
    truth = meta.get("truth") if isinstance(meta.get("truth"), dict) else None
    return {
        "trial_id": trial_id,
        "tracker": tracker,
        "tracker_version": trackers.version(tracker),
        "computed_ms": int(time.time() * 1000),
        "calibration_id": calibration_id,
        "samples": len(recording.samples),
        "orientation_source": result.orientation_source,
        "heading": result.heading,
        # What the trajectory is of: the viewer's model turns about that point of the phone.
        "point": lever_arm.SENSOR_POINT_KEY if arm is None else lever_arm.REFERENCE_POINT_KEY,
        "trajectory": {
            "t": [float(v) for v in poses.t],
            "p": _round(poses.position, POSITION_DIGITS),
            "q": _round(poses.orientation, QUATERNION_DIGITS),
            "rest": [bool(v) for v in poses.rest],
        },
        "segments": json_safe(_segments(result, t0)),
        "figures": json_safe(figures(recording, result, truth)),
    }


def _fresh(archive: Archive, run: dict[str, Any] | None, meta: dict[str, Any]) -> bool:
    if run is None:
        return False
    calibration_id, _ = _calibration_of(archive, meta)
    return bool(
        run.get("calibration_id") == calibration_id and run.get("samples") == meta.get("samples")
    )


def stored_run(archive: Archive, *, trial_id: str, tracker: str) -> dict[str, Any] | None:
    """The stored run of the tracker's current version, if it is still valid."""
    if tracker not in trackers.names():
        raise RunError(f"no tracker {tracker!r}; known: {', '.join(trackers.names())}")
    run = archive.result(trial_id, tracker, trackers.version(tracker))
    return run if _fresh(archive, run, archive.meta(trial_id)) else None


def get_run(
    archive: Archive, *, trial_id: str, tracker: str, force: bool = False
) -> tuple[dict[str, Any], bool]:
    """The run, from storage when valid, else computed and stored; (run, computed now)."""
    if not force:
        found = stored_run(archive, trial_id=trial_id, tracker=tracker)
        if found is not None:
            return found, False
    run = compute_run(archive, trial_id=trial_id, tracker=tracker)
    archive.save_result(trial_id, run)
    return run, True


def run_list(archive: Archive, *, trial_id: str) -> list[dict[str, Any]]:
    """Every stored run of the trial, briefly, with whether it is still current."""
    meta = archive.meta(trial_id)
    out = []
    for run in archive.results(trial_id):
        name = str(run.get("tracker"))
        current = name in trackers.names() and run.get("tracker_version") == trackers.version(name)
        out.append(
            {
                "tracker": name,
                "tracker_version": run.get("tracker_version"),
                "computed_ms": run.get("computed_ms"),
                "calibration_id": run.get("calibration_id"),
                "current": bool(current and _fresh(archive, run, meta)),
            }
        )
    return out
