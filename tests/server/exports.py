"""Small phyphox and Sensor Logger exports written from the simulator, in every variant the
importers read (and the broken ones they refuse), so the tests know the truth behind them.

A simulated recording at twice the export's rate is split: even rows become the
accelerometer's samples, odd rows the gyroscope's, so the two sensors have their own stamps
(as in a real export) and each value is the simulator's exact reading at its own time.
"""

from __future__ import annotations

import io
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from phonepose.core import quaternion as quat
from phonepose.core.samples import Recording
from phonepose.core.simulate import STANDARD_GRAVITY, simulate, simulate_calibration

START_UNIX_S = 1_767_225_600.25  # s, 2026-01-01 00:00:00.25 UTC, the exports' start
UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class Source:
    """Split simulated sensors: accelerometer (with gravity), gravity, gyroscope, orientation."""

    recording: Recording
    t_accelerometer: np.ndarray
    accelerometer: np.ndarray  # m/s², device, with gravity
    gravity: np.ndarray  # m/s², device (face up +z), at the accelerometer's stamps
    t_gyroscope: np.ndarray
    gyroscope: np.ndarray  # rad/s
    orientation: np.ndarray  # [w, x, y, z] device → world, at the gyroscope's stamps


def source(
    trajectory: str = "line_30cm", *, seed: int = 3, ideal: bool = True, rate_hz: float = 50.0
) -> Source:
    if trajectory in ("four-pose", "six-face"):
        recording = simulate_calibration(trajectory, seed=seed, ideal=ideal, rate_hz=2 * rate_hz)
    else:
        recording = simulate(trajectory, seed=seed, ideal=ideal, rate_hz=2 * rate_hz)
    samples, truth = recording.samples, recording.truth
    assert truth.orientation is not None
    even, odd = slice(0, None, 2), slice(1, None, 2)
    orientation = quat.normalize(truth.orientation)
    gravity = STANDARD_GRAVITY * quat.rotate(quat.conjugate(orientation[even]), UP)
    return Source(
        recording=recording,
        t_accelerometer=samples.t[even],
        accelerometer=samples.accelerometer[even],
        gravity=gravity,
        t_gyroscope=samples.t[odd],
        gyroscope=samples.gyroscope[odd],
        orientation=orientation[odd],
    )


def zipped(files: dict[str, bytes]) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for name, data in files.items():
            archive.writestr(name, data)
    return buffer.getvalue()


# -- phyphox -----------------------------------------------------------------------------


def _phyphox_number(value: float, decimal_comma: bool) -> str:
    """As phyphox writes: 9.927505646E0 (Java's exponent, no plus, no padding)."""
    mantissa, exponent = f"{value:.9E}".split("E")
    text = f"{mantissa}E{int(exponent)}"
    return text.replace(".", ",") if decimal_comma else text


def phyphox_table(
    columns: Sequence[tuple[str, np.ndarray]],
    *,
    separator: str = ",",
    decimal_comma: bool = False,
    missing: str = "NaN",
) -> bytes:
    """Columns of different lengths are padded with ``missing``, as phyphox does."""
    rows = max(len(values) for _, values in columns)
    lines = [separator.join(f'"{name}"' for name, _ in columns)]
    for k in range(rows):
        cells = []
        for _, values in columns:
            value = float(values[k]) if k < len(values) else float("nan")
            cells.append(missing if value != value else _phyphox_number(value, decimal_comma))
        lines.append(separator.join(cells))
    return ("\n".join(lines) + "\n").encode("utf-8")


def _axes(prefix: str, unit: str, values: np.ndarray, ios: bool) -> list[tuple[str, np.ndarray]]:
    if ios:
        return [(f"{axis.upper()} ({unit})", values[:, k]) for k, axis in enumerate("xyz")]
    return [(f"{prefix} {axis} ({unit})", values[:, k]) for k, axis in enumerate("xyz")]


def phyphox_device(ios: bool) -> bytes:
    if ios:
        rows = [("version", "1.1.14"), ("build", "10114"), ("deviceModel", "iPhone14,2")]
    else:
        rows = [
            ("version", "1.1.11"),
            ("build", "1011101"),
            ("fileFormat", "1.16"),
            ("deviceModel", "Pixel 7"),
            ("deviceBrand", "google"),
            ("deviceBaseOS", ""),
        ]
    lines = ['"property","value"', *(f'"{key}","{value}"' for key, value in rows)]
    return ("\n".join(lines) + "\n").encode("utf-8")


def phyphox_time(start_unix_s: float, end_s: float) -> bytes:
    lines = [
        '"event","experiment time","system time","system time text"',
        f'"START",0.000000000E0,{start_unix_s:.3f},"2026-01-01 00:00:00.250 UTC+00:00"',
        f'"PAUSE",{end_s:.9E},{start_unix_s + end_s:.3f},"2026-01-01 00:00:10.000 UTC+00:00"',
    ]
    return ("\n".join(lines) + "\n").encode("utf-8")


@dataclass(frozen=True)
class PhyphoxStyle:
    separator: str = ","
    decimal_comma: bool = False
    ios: bool = False
    time_offset_s: float = -0.02  # phyphox's time can start below 0

    @property
    def missing(self) -> str:
        return "" if self.ios else "NaN"


def _acceleration(src: Source, style: PhyphoxStyle, *, scale: float = 1.0) -> bytes:
    absolute = np.linalg.norm(src.accelerometer, axis=1)
    columns = [
        ("Time (s)", src.t_accelerometer + style.time_offset_s),
        *_axes("Acceleration", "m/s^2", scale * src.accelerometer, style.ios),
    ]
    if not style.ios:
        columns.append(("Absolute acceleration (m/s^2)", scale * absolute))
    return phyphox_table(
        columns,
        separator=style.separator,
        decimal_comma=style.decimal_comma,
        missing=style.missing,
    )


def _rotation(src: Source, style: PhyphoxStyle) -> bytes:
    columns = [
        ("Time (s)", src.t_gyroscope + style.time_offset_s),
        *_axes("Gyroscope", "rad/s", src.gyroscope, style.ios),
    ]
    return phyphox_table(
        columns, separator=style.separator, decimal_comma=style.decimal_comma, missing=style.missing
    )


def _linear(src: Source, style: PhyphoxStyle) -> bytes:
    columns = [
        ("Time (s)", src.t_accelerometer + style.time_offset_s),
        *_axes("Linear Acceleration", "m/s^2", src.accelerometer - src.gravity, style.ios),
    ]
    return phyphox_table(
        columns, separator=style.separator, decimal_comma=style.decimal_comma, missing=style.missing
    )


def _meta(src: Source, style: PhyphoxStyle) -> dict[str, bytes]:
    return {
        "meta/device.csv": phyphox_device(style.ios),
        "meta/time.csv": phyphox_time(START_UNIX_S, float(src.t_gyroscope[-1])),
    }


def phyphox_simple(src: Source, style: PhyphoxStyle = PhyphoxStyle()) -> bytes:
    """A simple experiment with both sensors (and the linear acceleration) as one zip."""
    linear_name = "Linear Accelerometer.csv" if style.ios else "Linear Acceleration.csv"
    return zipped(
        {
            "Accelerometer.csv": _acceleration(src, style),
            "Gyroscope.csv": _rotation(src, style),
            linear_name: _linear(src, style),
            **_meta(src, style),
        }
    )


def phyphox_raw_acceleration(src: Source, style: PhyphoxStyle = PhyphoxStyle()) -> bytes:
    """The built-in "Acceleration with g": Raw Data.csv alone."""
    return zipped({"Raw Data.csv": _acceleration(src, style), **_meta(src, style)})


def phyphox_raw_rotation(src: Source, style: PhyphoxStyle = PhyphoxStyle()) -> bytes:
    """The built-in "Gyroscope (rotation rate)": Raw Data.csv alone."""
    return zipped({"Raw Data.csv": _rotation(src, style), **_meta(src, style)})


def phyphox_raw_linear(src: Source, style: PhyphoxStyle = PhyphoxStyle()) -> bytes:
    """The built-in "Acceleration without g"."""
    return zipped({"Raw Data.csv": _linear(src, style), **_meta(src, style)})


def phyphox_one_table(src: Source, style: PhyphoxStyle = PhyphoxStyle()) -> bytes:
    """One CSV holding both sensors, each after its own time column (padded rows)."""
    return phyphox_table(
        [
            ("Time (s)", src.t_accelerometer),
            *_axes("Acceleration", "m/s^2", src.accelerometer, style.ios),
            ("Time (s)", src.t_gyroscope[:-3]),  # a shorter column: padded with missing cells
            *_axes("Gyroscope", "rad/s", src.gyroscope[:-3], style.ios),
        ],
        separator=style.separator,
        decimal_comma=style.decimal_comma,
        missing=style.missing,
    )


def phyphox_in_g(src: Source) -> bytes:
    style = PhyphoxStyle()
    return zipped(
        {
            "Accelerometer.csv": _acceleration(src, style, scale=1.0 / STANDARD_GRAVITY),
            "Gyroscope.csv": _rotation(src, style),
        }
    )


# -- Sensor Logger ---------------------------------------------------------------------------


START_NS = int(START_UNIX_S * 1e9)


def _sensor_logger_csv(
    t: np.ndarray, columns: dict[str, np.ndarray], order: Sequence[str]
) -> bytes:
    lines = [",".join(["time", "seconds_elapsed", *order])]
    for k in range(len(t)):
        ns = START_NS + round(float(t[k]) * 1e9)
        cells = [str(ns), repr(float(t[k]) - 0.1)]  # seconds_elapsed from Start (0.1 s earlier)
        cells += [repr(float(columns[name][k])) for name in order]
        lines.append(",".join(cells))
    return ("\n".join(lines) + "\n").encode("utf-8")


def _xyz(values: np.ndarray) -> dict[str, np.ndarray]:
    return {"x": values[:, 0], "y": values[:, 1], "z": values[:, 2]}


def _orientation(src: Source) -> bytes:
    q = src.orientation
    columns = {
        "qw": q[:, 0],
        "qx": q[:, 1],
        "qy": q[:, 2],
        "qz": q[:, 3],
        "yaw": quat.yaw(q),
        "roll": np.zeros(len(q)),
        "pitch": np.zeros(len(q)),
    }
    every = slice(0, None, 3)  # the OS orientation comes at its own, lower rate
    return _sensor_logger_csv(
        src.t_gyroscope[every],
        {name: values[every] for name, values in columns.items()},
        ("yaw", "qx", "qz", "roll", "qw", "qy", "pitch"),
    )


def sensor_logger_metadata(platform: str, standardisation: bool | None) -> bytes:
    names = [
        "version",
        "device name",
        "recording time",
        "platform",
        "appVersion",
        "device id",
        "sensors",
        "sampleRateMs",
    ]
    device = "iPhone 13" if platform == "ios" else "Pixel 7"
    values = [
        "3",
        device,
        "2026-01-01_00-00-00",
        platform,
        "1.40.1",
        "abc123",
        '"Accelerometer|Gravity|Gyroscope|Orientation"',
        "10",
    ]
    if standardisation is not None:
        names.append("standardisation")
        values.append("true" if standardisation else "false")
    return (",".join(names) + "\n" + ",".join(values) + "\n").encode("utf-8")


def sensor_logger(
    src: Source,
    *,
    platform: str = "android",
    standardisation: bool | None = None,
    total: bool | None = None,
    gravity: bool = True,
    gyroscope: bool = True,
    orientation: bool = True,
    metadata: bool = True,
    folder: str = "",
) -> bytes:
    """A Sensor Logger zip. Android writes TotalAcceleration.csv (``total`` default); iOS
    without standardisation writes acceleration and gravity with the opposite sign."""
    order = ("z", "y", "x")
    sign = -1.0 if platform == "ios" and not standardisation else 1.0
    files: dict[str, bytes] = {}
    linear = src.accelerometer - src.gravity
    files["Accelerometer.csv"] = _sensor_logger_csv(src.t_accelerometer, _xyz(sign * linear), order)
    if total if total is not None else platform == "android":
        files["TotalAcceleration.csv"] = _sensor_logger_csv(
            src.t_accelerometer, _xyz(sign * src.accelerometer), order
        )
    if gravity:
        files["Gravity.csv"] = _sensor_logger_csv(
            src.t_accelerometer, _xyz(sign * src.gravity), order
        )
    if gyroscope:
        files["Gyroscope.csv"] = _sensor_logger_csv(src.t_gyroscope, _xyz(src.gyroscope), order)
    if orientation:
        files["Orientation.csv"] = _orientation(src)
    if metadata:
        files["Metadata.csv"] = sensor_logger_metadata(platform, standardisation)
    return zipped({folder + name: data for name, data in files.items()})
