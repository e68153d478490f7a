"""``bench accuracy``'s orientation table: the real recordings that carry the phone OS's own
orientation (``os_q*`` columns), as recorded and at browser grade.

For each: tilt RMS and total orientation RMS (after the best constant yaw offset, as
``bench.orientation_errors``) of the default tracker's live estimate (the poses it sends, before
any correction), its stored run (replay), VQF online and offline (6D, the ``vqf`` package, the
same samples) and the OS orientation itself; with PASS/FAIL for

- the default at least as good as the OS: tilt and total orientation, live and stored run;
- tilt ≤ ``TILT_RATIO`` × VQF's: live against VQF online, the stored run against VQF offline.

The heading is judged through the total orientation error: after the best constant yaw offset
(the OS's north and the motion capture's x axis differ by a constant) what is left beyond the
tilt is the heading's drift and wobble.
"""

from __future__ import annotations

import math
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import vqf

from phonepose import bench
from phonepose.canonical_csv import read_csv
from phonepose.core import trackers
from phonepose.core.orientation import sample_time_for
from phonepose.core.quaternion import Array
from phonepose.core.samples import Recording
from phonepose.replay import replay

TILT_RATIO = 1.1  # –, tilt RMS against VQF's
SOURCES = ("live", "stored", "vqf_online", "vqf_offline", "os")
HEADERS = [
    "recording",
    "grade",
    "heading",
    "live tilt / orient. °",
    "stored tilt / orient. °",
    "VQF on tilt / orient. °",
    "VQF off tilt / orient. °",
    "OS tilt / orient. °",
    "≥ OS",
    "≤ 1.1× VQF",
]


def _errors(estimate: Array, truth: Array) -> dict[str, float | None]:
    tilt, total, _ = bench.orientation_errors(estimate, truth)
    return {
        "tilt_deg": None if math.isnan(tilt) else tilt,
        "orientation_deg": None if math.isnan(total) else total,
    }


def evaluate(recording: Recording) -> dict[str, Any]:
    """The five estimates' figures on one recording (with truth and an OS orientation)."""
    samples, truth = recording.samples, recording.truth.orientation
    assert truth is not None
    name = trackers.default_name()
    tracker = trackers.create(name, sample_time=sample_time_for(samples.t))
    live = tracker.update(samples).poses.orientation
    stored = replay(recording, name)
    period = float(np.median(np.diff(samples.t)))
    gyroscope = np.ascontiguousarray(np.nan_to_num(samples.gyroscope))
    accelerometer = np.ascontiguousarray(samples.accelerometer)
    online = vqf.VQF(period).updateBatch(gyroscope, accelerometer)["quat6D"]
    offline = vqf.offlineVQF(gyroscope, accelerometer, None, period)["quat6D"]
    figures = {
        "live": _errors(live, truth),
        "stored": _errors(stored.trajectory.orientation, truth),
        "vqf_online": _errors(np.asarray(online), truth),
        "vqf_offline": _errors(np.asarray(offline), truth),
        "os": _errors(samples.os_orientation, truth),
    }
    return {"heading": stored.heading, "figures": figures, **verdicts(figures)}


def _at_most(value: float | None, limit: float | None, ratio: float = 1.0) -> bool:
    return value is not None and limit is not None and value <= ratio * limit


def verdicts(figures: dict[str, dict[str, float | None]]) -> dict[str, bool]:
    os_ = figures["os"]
    return {
        "as_good_as_os": all(
            _at_most(figures[which][key], os_[key])
            for which in ("live", "stored")
            for key in ("tilt_deg", "orientation_deg")
        ),
        "within_vqf": _at_most(
            figures["live"]["tilt_deg"], figures["vqf_online"]["tilt_deg"], TILT_RATIO
        )
        and _at_most(figures["stored"]["tilt_deg"], figures["vqf_offline"]["tilt_deg"], TILT_RATIO),
    }


def job(path_text: str, grade: str) -> dict[str, Any] | None:
    path = Path(path_text)
    recording = read_csv(path.read_bytes())
    samples = recording.samples
    if not samples.has_os_orientation or recording.truth.orientation is None:
        return None
    sidecar = bench._sidecar(path)
    # The canonical CSV's os_q of a phone with a magnetometer is absolute (the sidecar says so
    # when it knows; the Tyrex recordings' is Android's rotation vector).
    reference = sidecar.get("q_reference", "absolute")
    recording = Recording(
        samples=samples,
        truth=recording.truth,
        metadata={**recording.metadata, "q_reference": reference},
    )
    if grade == "browser":
        recording = bench.browser_grade(recording)
    return {"recording": path.stem, "grade": grade, **evaluate(recording)}


def run(folder: Path) -> list[dict[str, Any]]:
    """Every recording of the folder with an OS orientation, at both grades."""
    paths = [p for p in sorted(folder.glob("*.csv")) if _has_os_columns(p)]
    jobs = [(str(p), grade) for p in paths for grade in bench.GRADES]
    if not jobs:
        return []
    workers = min(bench.WORKERS, os.cpu_count() or 1, len(jobs))
    if workers <= 1:
        found = [job(p, g) for p, g in jobs]
    else:
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
            found = list(pool.map(job, [p for p, _ in jobs], [g for _, g in jobs]))
    return [f for f in found if f is not None]


def _has_os_columns(path: Path) -> bool:
    with path.open(encoding="utf-8") as stream:
        header = stream.readline()
    return "os_qw" in [column.strip() for column in header.split(",")]


def _pair(figures: dict[str, float | None]) -> str:
    def cell(value: float | None) -> str:
        return "–" if value is None else f"{value:.2f}"

    return f"{cell(figures['tilt_deg'])} / {cell(figures['orientation_deg'])}"


def table(rows: list[dict[str, Any]]) -> tuple[list[str], list[list[str]]]:
    out = []
    for row in rows:
        f = row["figures"]
        out.append(
            [
                row["recording"],
                row["grade"],
                row["heading"].removeprefix("heading: "),
                *[_pair(f[source]) for source in SOURCES],
                "PASS" if row["as_good_as_os"] else "FAIL",
                "PASS" if row["within_vqf"] else "FAIL",
            ]
        )
    return HEADERS, out


def verdict_lines(rows: list[dict[str, Any]]) -> list[str]:
    lines = []
    for row in rows:
        source = f"{row['recording']} ({row['grade']})"
        lines.append(
            f"{'PASS' if row['as_good_as_os'] else 'FAIL'}  {source}: orientation at least as "
            "good as the OS's (tilt and total, live and stored run)"
        )
        lines.append(
            f"{'PASS' if row['within_vqf'] else 'FAIL'}  {source}: tilt ≤ {TILT_RATIO:g}× VQF "
            "(live: online, stored run: offline)"
        )
    return lines
