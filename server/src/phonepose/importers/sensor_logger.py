"""Sensor Logger exports: a zip of one CSV per sensor and ``Metadata.csv``.

What the files hold (the app writes them like this on Android and iOS):
- each sensor file: header ``time,seconds_elapsed,z,y,x`` (read by name: the order is not
  x, y, z), ``time`` in Unix ns (one clock for every sensor, which need not share stamps);
- ``Gyroscope.csv``: rad/s, the same sign on both platforms;
- ``Accelerometer.csv``: m/s² *without* gravity on both platforms; ``TotalAcceleration.csv``
  (Android) is with gravity; otherwise the total is ``Accelerometer + Gravity.csv``, gravity
  interpolated onto the accelerometer's stamps;
- on iOS, unless ``Metadata.csv`` says ``standardisation`` true, acceleration and gravity have
  the opposite sign to Android (face up gravity reads −z): they are negated here, once, so face
  up reads +9.81 on z as everywhere in this project;
- ``Orientation.csv``: ``qw, qx, qy, qz`` device → earth (z up), the OS orientation → ``os_q*``;
- ``Metadata.csv``: one row under ``version,device name,recording time,platform,appVersion,
  …,sensors,sampleRateMs[,standardisation]``.

The accelerometer with gravity and the gravity-free acceleration (``la*``) go onto the
gyroscope's stamps (``common.on_time_base``).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from phonepose.core.quaternion import Array
from phonepose.importers.common import (
    Imported,
    ImportRefused,
    Stream,
    check_plausible,
    clean_stream,
    finish,
    on_time_base,
)
from phonepose.importers.tables import Table, decode, read_table
from phonepose.importers.zipped import Entries

APP = "Sensor Logger"
HEADER_START = ("time", "seconds_elapsed")
NANOSECOND = 1e-9  # s
GRAVITY_HINT = (
    "Sensor Logger's Accelerometer.csv excludes gravity: turn on Gravity (or Total "
    "Acceleration) in Sensor Logger, record again and import the whole zip"
)
_TRUE = ("true", "1", "yes")


def looks_like(header: str) -> bool:
    names = [name.strip().strip('"') for name in header.split(",")]
    return tuple(names[:2]) == HEADER_START


def _metadata(entries: Entries) -> dict[str, str]:
    found = entries.by_basename("Metadata.csv")
    if found is None:
        return {}
    rows = list(csv.reader(decode(found[1], found[0]).splitlines()))
    if len(rows) < 2:
        return {}
    return {
        key.strip().lower(): value.strip() for key, value in zip(rows[0], rows[1], strict=False)
    }


INT64_MAX = 2**63 - 1


def _nanoseconds(table: Table) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """The ``time`` column exactly (int64 ns) and which rows hold a usable time."""
    ns = np.zeros(len(table.first_column), dtype=np.int64)
    valid = np.ones(len(table.first_column), dtype=bool)
    for row, cell in enumerate(table.first_column):
        try:
            value = int(cell)
        except ValueError:
            try:
                number = float(cell)
            except ValueError:
                number = float("nan")
            value = round(number) if np.isfinite(number) else -1
        if 0 <= value <= INT64_MAX:
            ns[row] = value
        else:
            valid[row] = False
    return ns, valid


@dataclass(frozen=True)
class _Raw:
    file: str
    ns: NDArray[np.int64]  # (N,) Unix ns
    values: Array  # (N, k)


def _raw(entries: Entries, basename: str, axes: tuple[str, ...], notes: list[str]) -> _Raw | None:
    """A sensor file's columns ``axes`` (by name) and its times, or None if absent."""
    found = entries.by_basename(basename)
    if found is None:
        return None
    name, data = found
    table = read_table(data, name)
    names = [column.lower() for column in table.names]
    if not names or names[0] != "time":
        raise ImportRefused(f"{name}: the first column is not time (header {table.names[:5]})")
    missing = [axis for axis in axes if axis not in names]
    if missing:
        raise ImportRefused(f"{name} has no column {', '.join(missing)}")
    values = table.values[:, [names.index(axis) for axis in axes]]
    ns, valid = _nanoseconds(table)
    if not bool(np.all(valid)):
        notes.append(
            f"{name}: {int(valid.size - np.count_nonzero(valid))} rows without a time left out"
        )
    return _Raw(name, ns[valid], values[valid])


def read(entries: Entries, name: str = "") -> Imported:
    """A Sensor Logger zip's files → one recording on the gyroscope's time base."""
    notes: list[str] = []
    meta = _metadata(entries)
    platform = meta.get("platform", "").lower() or None
    standardised = meta.get("standardisation", "").lower() in _TRUE
    xyz = ("x", "y", "z")
    raw = {
        key: _raw(entries, basename, axes, notes)
        for key, basename, axes in (
            ("gyroscope", "Gyroscope.csv", xyz),
            ("total", "TotalAcceleration.csv", xyz),
            ("accelerometer", "Accelerometer.csv", xyz),
            ("gravity", "Gravity.csv", xyz),
            ("orientation", "Orientation.csv", ("qw", "qx", "qy", "qz")),
        )
    }
    present = [found for found in raw.values() if found is not None and found.ns.size]
    origin_ns = int(min(int(found.ns.min()) for found in present)) if present else 0

    def stream(key: str) -> Stream | None:
        found = raw[key]
        if found is None:
            return None
        t = (found.ns - origin_ns).astype(np.float64) * NANOSECOND  # exact ns difference first
        return clean_stream(found.file, t, found.values, notes)

    gyroscope = stream("gyroscope")
    total = stream("total")
    accelerometer = stream("accelerometer")
    gravity = stream("gravity")
    orientation = stream("orientation")
    if total is None and (accelerometer is None or gravity is None):
        if accelerometer is not None:
            raise ImportRefused(f"{accelerometer.file} alone has no gravity: " + GRAVITY_HINT)
        raise ImportRefused(
            "the Sensor Logger export has no accelerometer: turn on the Accelerometer and "
            "Gravity (or Total Acceleration) in Sensor Logger"
        )
    if gyroscope is None:
        raise ImportRefused(
            "the Sensor Logger export has no Gyroscope.csv: turn on the Gyroscope in Sensor "
            "Logger, record again and import the whole zip"
        )

    # iOS without standardisation: acceleration and gravity in the opposite sign (once, here).
    sign = -1.0 if platform == "ios" and not standardised else 1.0
    if platform is None:
        notes.append("no Metadata.csv platform: Android signs assumed")
    elif sign < 0:
        notes.append("iOS acceleration and gravity negated (the export is not standardised)")
    linear: Stream | None = None
    if accelerometer is not None:
        linear = Stream(accelerometer.file, accelerometer.t, sign * accelerometer.values)
    if total is not None:
        with_gravity = Stream(total.file, total.t, sign * total.values)
        files = [total.file]
    else:
        assert accelerometer is not None and gravity is not None and linear is not None
        down = gravity
        inside = (linear.t >= down.t[0]) & (linear.t <= down.t[-1])
        t = linear.t[inside]
        pulled = np.stack([np.interp(t, down.t, down.values[:, k]) for k in range(3)], axis=1)
        with_gravity = Stream(
            f"{accelerometer.file} + {gravity.file}", t, linear.values[inside] + sign * pulled
        )
        files = [accelerometer.file, gravity.file]
    samples, origin = on_time_base(
        gyroscope=gyroscope,
        accelerometer=with_gravity,
        os_orientation=orientation,
        linear_acceleration=linear,
        notes=notes,
    )
    check_plausible(samples, accelerometer_file=with_gravity.file, gravity_hint=GRAVITY_HINT)
    files += [gyroscope.file]
    if accelerometer is not None and total is not None:
        files.append(accelerometer.file)
    if orientation is not None:
        files.append(orientation.file)
    metadata_file = entries.by_basename("Metadata.csv")
    if metadata_file is not None:
        files.append(metadata_file[0])
    recorded = meta.get("recording time", "")
    rates = {"gyroscope": gyroscope.rate_hz(), "accelerometer": with_gravity.rate_hz()}
    if orientation is not None:
        rates["orientation"] = orientation.rate_hz()
    start_ns = origin_ns + round(origin / NANOSECOND)
    # Android's orientation is the rotation vector (magnetometer: north-referenced); the app does
    # not document iOS's yaw reference, so it is not stated there.
    q_reference = "absolute" if orientation is not None and platform == "android" else None
    if orientation is not None:
        notes.append(
            "the orientation is the OS's: "
            + (
                "Android's rotation vector, north-referenced (absolute)"
                if q_reference == "absolute"
                else "its yaw reference (north or arbitrary) is not stated by the export"
            )
        )
    return finish(
        samples,
        format="sensor-logger",
        name=name or (f"Sensor Logger {recorded}" if recorded else ""),
        app=APP,
        app_version=meta.get("appversion") or None,
        device=meta.get("device name") or None,
        platform=platform,
        start_ms=start_ns // 1_000_000,
        rates_hz=rates,
        files=files,
        notes=notes,
        q_reference=q_reference,
        time_base=(
            "the gyroscope's timestamps; the acceleration with gravity"
            + ("" if total is not None else " (Accelerometer + Gravity)")
            + (", the gravity-free acceleration" if linear is not None else "")
            + (" and the orientation" if orientation is not None else "")
            + " linearly interpolated onto them"
        ),
    )
