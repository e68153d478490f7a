"""phyphox exports: a zip of one CSV per data set plus ``meta/device.csv`` and
``meta/time.csv``, or one data set alone as a CSV; one export, or two single-sensor exports
together (the built-in "Acceleration with g" and "Gyroscope (rotation rate)").

What the files hold (phyphox writes them like this on Android and iOS):
- separators comma, tab or semicolon, decimal point or comma, headers quoted; a missing cell
  is ``NaN`` (Android) or empty (iOS);
- ``Time (s)`` from the experiment's first START, stopped while paused (so it can start below
  0 and runs on across a pause); every sensor has its own time column: the accelerometer and
  the gyroscope are not sample-aligned. A data column belongs to the time column left of it;
- headers ``Acceleration x (m/s^2)`` / ``Gyroscope x (rad/s)`` (Android) or ``X (m/s^2)`` /
  ``X (rad/s)`` (iOS); ``Linear Acceleration …`` (or a file named so) is without gravity;
- units m/s² with gravity and rad/s, in the Android sign on both platforms (phyphox turns iOS
  readings round; face up z ≈ +9.8), so no sign changes here;
- ``meta/device.csv``: ``"property","value"`` rows (version, deviceModel, deviceBrand, …);
  ``meta/time.csv``: ``"event","experiment time","system time","system time text"`` rows,
  START / PAUSE, system time in Unix s.

Two exports are put on one clock through their ``meta/time.csv`` (experiment time → Unix time
at each START); without it they are taken to share the experiment clock, and a note says so.
"""

from __future__ import annotations

import csv
import posixpath
import re
from dataclasses import dataclass, field

import numpy as np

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

APP = "phyphox"
_TIME = re.compile(r"^\s*t(ime)?\s*\(s\)\s*$", re.IGNORECASE)
_AXIS = re.compile(r"(?:^|\s)([xyz])\s*\(([^)]*)\)\s*$", re.IGNORECASE)
_ACCELERATION_UNITS = ("m/s^2", "m/s²", "m/s2")
_RATE_UNITS = ("rad/s",)
GRAVITY_HINT = (
    'export phyphox\'s "Acceleration with g" (or a simple experiment with the Accelerometer) '
    "and the Gyroscope"
)
GYROSCOPE_HINT = (
    "phyphox's built-in experiments record one sensor each: record a simple experiment with "
    'the Accelerometer and the Gyroscope, or import the "Gyroscope (rotation rate)" export '
    "of the same recording with it"
)


@dataclass
class Export:
    """One export as given: a zip's files, or a single CSV (``files`` of one)."""

    name: str  # the file's name without its extension ("" if unknown)
    files: dict[str, bytes]
    skipped: list[str] = field(default_factory=list)


def looks_like(header: str) -> bool:
    """A phyphox data header: a quoted or plain ``Time (s)`` first, units in brackets."""
    first = re.split(r"[,;\t]", header, maxsplit=1)[0].strip().strip('"')
    return bool(_TIME.match(first))


def _properties(data: bytes, file: str) -> dict[str, str]:
    rows = list(csv.reader(decode(data, file).splitlines(), delimiter=_separator(data)))
    return {row[0].strip(): row[1].strip() for row in rows[1:] if len(row) >= 2}


def _separator(data: bytes) -> str:
    head = data.split(b"\n", 1)[0]
    return "\t" if b"\t" in head else ";" if b";" in head else ","


@dataclass(frozen=True)
class _Clock:
    """Experiment time → Unix s, from ``meta/time.csv``: one offset per START."""

    starts: Array  # experiment time of each START, s
    offsets: Array  # Unix s − experiment time, from that START on
    pauses: int

    def unix(self, t: Array, reference: float = 0.0) -> Array:
        """Unix s − ``reference`` (a nearby Unix time keeps the sub-µs digits of float64)."""
        index = np.clip(np.searchsorted(self.starts, t, side="right") - 1, 0, None)
        return np.asarray(t + (self.offsets[index] - reference))


def _clock(data: bytes, file: str) -> _Clock | None:
    separator = _separator(data)
    rows = list(csv.reader(decode(data, file).splitlines(), delimiter=separator))
    decimal_comma = separator != ","
    starts, offsets, pauses = [], [], 0
    for row in rows[1:]:
        if len(row) < 3:
            continue
        label = row[0].strip().upper()
        pauses += label == "PAUSE"
        try:
            experiment, system = (
                float(cell.strip().replace(",", ".") if decimal_comma else cell.strip())
                for cell in row[1:3]
            )
        except ValueError:
            continue
        if label == "START" and np.isfinite(experiment) and np.isfinite(system):
            starts.append(experiment)
            offsets.append(system - experiment)
    if not starts:
        return None
    return _Clock(np.array(starts), np.array(offsets), pauses)


@dataclass
class _Found:
    kind: str  # "accelerometer" | "gyroscope" | "linear"
    stream: Stream
    export: int  # which export it came from
    ios_headers: bool


def _streams(table: Table, file: str, export: int, notes: list[str]) -> list[_Found]:
    """Every sensor in a table: columns grouped by the time column left of them."""
    found: list[_Found] = []
    groups: dict[tuple[int, str], dict[str, int]] = {}
    headers: dict[tuple[int, str], bool] = {}
    time_index: int | None = None
    for index, name in enumerate(table.names):
        if _TIME.match(name):
            time_index = index
            continue
        match = _AXIS.search(name)
        if match is None or time_index is None:
            continue
        axis, unit = match.group(1).lower(), match.group(2).strip().lower()
        if unit in _RATE_UNITS:
            kind = "gyroscope"
        elif unit in _ACCELERATION_UNITS:
            linear = "linear" in name.lower() or "linear" in posixpath.basename(file).lower()
            kind = "linear" if linear else "accelerometer"
        else:
            continue  # magnetometer, pressure, …
        groups.setdefault((time_index, kind), {})[axis] = index
        headers[(time_index, kind)] = name.strip().lower().startswith(axis)
    for (time_column, kind), axes in groups.items():
        if set(axes) != {"x", "y", "z"}:
            continue
        values = table.values[:, [axes["x"], axes["y"], axes["z"]]]
        stream = clean_stream(file, table.column(time_column), values, notes)
        found.append(_Found(kind, stream, export, headers[(time_column, kind)]))
    return found


def _pick(found: list[_Found], kind: str, notes: list[str]) -> _Found | None:
    chosen = [item for item in found if item.kind == kind and item.stream.t.size]
    if len(chosen) > 1:
        notes.append(f"{len(chosen)} {kind} data sets: {chosen[0].stream.file} used")
    return chosen[0] if chosen else None


def read(exports: list[Export]) -> Imported:
    """One or more phyphox exports → one recording on the gyroscope's time base."""
    notes: list[str] = []
    found: list[_Found] = []
    clocks: list[_Clock | None] = []
    properties: dict[str, str] = {}
    used: list[str] = []
    for number, export in enumerate(exports):
        clock = None
        for name, data in export.files.items():
            base = posixpath.basename(name).lower()
            if base == "device.csv" and "meta" in name.lower():
                properties = {**_properties(data, name), **properties}
                used.append(name)
            elif base == "time.csv" and "meta" in name.lower():
                clock = _clock(data, name)
                used.append(name)
        clocks.append(clock)
        for name, data in export.files.items():
            if "meta/" in name.lower():
                continue
            text_head = data[:4096].decode("utf-8-sig", "replace").split("\n", 1)[0]
            if not looks_like(text_head.rstrip("\r")):
                continue
            found.extend(_streams(read_table(data, name), name, number, notes))
    accelerometer = _pick(found, "accelerometer", notes)
    gyroscope = _pick(found, "gyroscope", notes)
    linear = _pick(found, "linear", notes)
    if accelerometer is None:
        if linear is not None:
            raise ImportRefused(
                f"{linear.stream.file} is acceleration without g, which no tracker can use: "
                + GRAVITY_HINT
            )
        raise ImportRefused(
            "the phyphox export has no accelerometer data (Acceleration x/y/z in m/s^2): "
            + GRAVITY_HINT
        )
    if gyroscope is None:
        raise ImportRefused(
            f"the phyphox export has no gyroscope data ({accelerometer.stream.file} alone): "
            + GYROSCOPE_HINT
        )
    parts = [accelerometer, gyroscope] + ([linear] if linear is not None else [])
    exports_used = sorted({part.export for part in parts})
    unix_times = len(exports_used) > 1 and all(clocks[i] is not None for i in exports_used)
    reference = (
        min(float(clock.offsets[0]) for clock in clocks if clock is not None) if unix_times else 0.0
    )
    if len(exports_used) > 1 and not unix_times:
        notes.append("the exports have no meta/time.csv: taken to share one experiment clock")

    def timed(part: _Found) -> Stream:
        clock = clocks[part.export]
        if not unix_times or clock is None:
            return part.stream
        return Stream(part.stream.file, clock.unix(part.stream.t, reference), part.stream.values)

    samples, origin = on_time_base(
        gyroscope=timed(gyroscope),
        accelerometer=timed(accelerometer),
        linear_acceleration=None if linear is None else timed(linear),
        notes=notes,
    )
    check_plausible(
        samples, accelerometer_file=accelerometer.stream.file, gravity_hint=GRAVITY_HINT
    )
    clock = clocks[gyroscope.export]
    start_unix = origin + reference if unix_times else None
    if start_unix is None and clock is not None:
        start_unix = float(clock.unix(np.array([origin]))[0])
    if clock is not None and clock.starts.size > 1:
        notes.append(
            f"paused {clock.starts.size - 1} time(s): phyphox's time runs on across a pause, "
            "so the samples join there"
        )
    ios = accelerometer.ios_headers or gyroscope.ios_headers
    model = properties.get("deviceModel", "")
    maker = properties.get("deviceBrand") or properties.get("deviceManufacturer") or ""
    device = model if model.lower().startswith(maker.lower()) else f"{maker} {model}".strip()
    version = properties.get("version")
    build = properties.get("build")
    return finish(
        samples,
        format="phyphox",
        name=exports[gyroscope.export].name or exports[accelerometer.export].name,
        app=APP,
        app_version=(f"{version} ({build})" if version and build else version) or None,
        device=device or model or None,
        platform="ios"
        if ios or model.lower().startswith(("iphone", "ipad"))
        else ("android" if properties else None),
        start_ms=None if start_unix is None else round(start_unix * 1000.0),
        rates_hz={
            "accelerometer": accelerometer.stream.rate_hz(),
            "gyroscope": gyroscope.stream.rate_hz(),
        },
        files=sorted({*used, *(part.stream.file for part in parts)}),
        notes=notes,
        time_base=(
            "the gyroscope's timestamps; the accelerometer"
            + (" and the linear acceleration" if linear is not None else "")
            + " linearly interpolated onto them"
            + (
                " (each export's time mapped to Unix time by its meta/time.csv)"
                if unix_times
                else ""
            )
        ),
    )
