"""A phone's accelerometer calibrations on the live path: the one a trial applies, the fit
at the end of a calibration trial, and the summary a phone shows and the archive keeps.

The model is :mod:`phonepose.core.calibration` (calibrated = gain · (raw − bias), m/s²); the
verdict is the RMS over the poses of |calibrated mean| − g, in mg.
"""

from __future__ import annotations

import logging
import time
from typing import Any

from phonepose.archive import Archive, ArchiveError
from phonepose.core.calibration import AccelerometerCalibration, CalibrationError, calibrate
from phonepose.protocol import ProtocolError, TrialStart

log = logging.getLogger("phonepose.live")

# Calibration verdicts: RMS over the poses of |calibrated mean| − g.
GOOD_RESIDUAL_MG = 5.0  # mg; the benchmark's six-face fits land near 1–2 mg
FAIR_RESIDUAL_MG = 15.0  # mg; beyond this, position drifts visibly within a second


def _round_list(values: Any, digits: int) -> list[float]:
    return [round(float(v), digits) for v in values]


def calibration_summary(
    calibration: AccelerometerCalibration, *, device_id: str, created_ms: int
) -> dict[str, Any]:
    """What a phone shows and the archive keeps of a fitted calibration."""
    residual = calibration.residual_mg if calibration.residual_mg is not None else float("nan")
    if residual <= GOOD_RESIDUAL_MG:
        verdict = "good"
    elif residual <= FAIR_RESIDUAL_MG:
        verdict = "fair"
    else:
        verdict = "poor"
    worst = max(calibration.poses, key=lambda p: abs(p.residual_mg), default=None)
    text = f"{verdict}: the poses agree with 1 g to {residual:.1f} mg RMS"
    if worst is not None:
        text += f" (worst {worst.residual_mg:+.1f} mg, {worst.label})"
    if calibration.method == "four-pose":
        text += (
            "; the four-pose method trusts the phone to sit exactly on each face, "
            "the six-face extension does not"
        )
    if calibration.note is not None:
        text += f"; {calibration.note}"
    return {
        "device_id": device_id,
        "created_ms": created_ms,
        "method": calibration.method,
        "bias": _round_list(calibration.bias, 6),
        "gain": [_round_list(row, 6) for row in calibration.gain],
        "residual_mg": None if calibration.residual_mg is None else round(residual, 3),
        "poses": [
            {
                "label": pose.label,
                "residual_mg": round(pose.residual_mg, 3),
                "residual_uncalibrated_mg": (
                    None
                    if pose.residual_uncalibrated_mg is None
                    else round(pose.residual_uncalibrated_mg, 3)
                ),
                "start_s": pose.start_s,
                "end_s": pose.end_s,
            }
            for pose in calibration.poses
        ],
        "kept_defaults": list(calibration.kept_defaults),
        "verdict": verdict,
        "verdict_text": text,
        "model": calibration.to_json(),
    }


def stored_calibration(archive: Archive, calibration_id: Any) -> AccelerometerCalibration | None:
    """A stored calibration's model (None: no id, or one that cannot be read)."""
    if not isinstance(calibration_id, str):
        return None
    summary = archive.calibration(calibration_id)
    try:
        return AccelerometerCalibration.from_json(summary["model"])
    except (KeyError, ValueError, TypeError):
        return None


def current_calibration(archive: Archive, phone_id: str) -> dict[str, Any] | None:
    """The device's current calibration, for its welcome (None: none, or unreadable)."""
    try:
        current: dict[str, Any] | None = archive.current_calibration(phone_id)
    except ArchiveError as error:
        log.warning("calibration of %s not read: %s", phone_id, error)
        return None
    return current


def calibration_for(
    archive: Archive, phone_id: str, message: TrialStart
) -> tuple[str | None, AccelerometerCalibration | None]:
    """The calibration a new trial applies: its id and model (None, None: raw readings)."""
    if message.kind == "calibration" or message.calibration_id == "none":
        return None, None  # a calibration is fitted to raw readings
    try:
        if message.calibration_id is None:
            summary = archive.current_calibration(phone_id)
        else:
            summary = archive.calibration(message.calibration_id)
    except ArchiveError as error:
        raise ProtocolError(
            "unknown_calibration", f"no calibration {message.calibration_id!r}: {error}"
        ) from None
    if summary is None:
        return None, None
    try:
        model = AccelerometerCalibration.from_json(summary["model"])
    except (KeyError, ValueError, TypeError):
        raise ProtocolError(
            "unknown_calibration",
            f"calibration {summary.get('calibration_id')!r} cannot be read; calibrate again",
        ) from None
    return str(summary["calibration_id"]), model


def fit_calibration(
    archive: Archive, phone_id: str, trial_id: str
) -> tuple[dict[str, Any] | None, str | None]:
    """Fit a calibration trial's recording and store it as the device's current one: its
    summary, or None and what is missing, in words."""
    try:
        recording = archive.recording(trial_id)
    except ArchiveError as error:
        return None, f"the calibration recording cannot be read: {error}"
    samples = recording.samples
    if len(samples) < 2:
        return None, "no samples were recorded; hold each pose still until it is done"
    try:
        fitted = calibrate(samples.t, samples.accelerometer, samples.gyroscope, method="auto")
    except CalibrationError as error:
        return None, str(error)
    summary = calibration_summary(fitted, device_id=phone_id, created_ms=int(time.time() * 1000.0))
    summary["trial_id"] = trial_id
    # The sensor has not moved in the phone: a new accelerometer fit keeps the lever arm.
    current = current_calibration(archive, phone_id)
    if current is not None and isinstance(current.get("lever_arm"), dict):
        summary["lever_arm"] = current["lever_arm"]
    try:
        summary["calibration_id"] = archive.save_calibration(phone_id, summary)
    except ArchiveError as error:
        return None, f"the calibration could not be stored: {error}"
    return summary, None
