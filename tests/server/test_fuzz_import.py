"""Property-based tests of the importers: any bytes, any phyphox- or Sensor Logger-like table,
and any damage to a real-shaped export either import (with canonical, finite samples that
write and read back byte-identically) or raise ImportRefused with one line, never anything
else."""

from __future__ import annotations

import numpy as np
import pytest
from exports import PhyphoxStyle, Source, phyphox_simple, sensor_logger, source, zipped
from fuzzing import profile
from hypothesis import given
from hypothesis import strategies as st

from phonepose.canonical_csv import read_csv, write_csv
from phonepose.importers import Imported, ImportRefused, Input, read_export

_POSES: Source | None = None


def _poses() -> Source:
    global _POSES  # built once: hypothesis runs the test body many times
    if _POSES is None:
        _POSES = source("line_30cm", seed=11, rate_hz=25.0)
    return _POSES


def _import_or_refuse(items: list[Input]) -> Imported | ImportRefused:
    try:
        imported = read_export(items)
    except ImportRefused as error:
        text = str(error)
        assert text and "\n" not in text  # one line saying what is wrong
        return error
    samples = imported.recording.samples
    assert np.all(np.isfinite(samples.t)) and np.all(np.diff(samples.t) > 0)
    assert np.all(np.isfinite(samples.accelerometer))
    text = write_csv(imported.recording)
    assert write_csv(read_csv(text)) == text
    return imported


@profile()
@given(st.binary(max_size=400) | st.text(max_size=300).map(str.encode))
def test_any_bytes_import_or_are_refused(data: bytes) -> None:
    _import_or_refuse([Input(data)])


PHYPHOX_NAMES = [
    "Time (s)",
    "Acceleration x (m/s^2)",
    "Acceleration y (m/s^2)",
    "Acceleration z (m/s^2)",
    "Gyroscope x (rad/s)",
    "Gyroscope y (rad/s)",
    "Gyroscope z (rad/s)",
    "X (m/s^2)",
    "Y (rad/s)",
    "Linear Acceleration z (m/s^2)",
    "Absolute acceleration (m/s^2)",
]
SENSOR_LOGGER_NAMES = ["time", "seconds_elapsed", "z", "y", "x", "qw", "qx", "qy", "qz"]
CELLS = st.one_of(
    st.floats(-1e3, 1e3).map(lambda v: f"{v:.9E}"),
    st.integers(0, 2**62).map(str),
    st.sampled_from(["NaN", "", "inf", "1,5", "-0", "9.81E0", "x", '"']),
)


@st.composite
def tables(draw: st.DrawFn) -> bytes:
    names = draw(st.lists(st.sampled_from(PHYPHOX_NAMES + SENSOR_LOGGER_NAMES), max_size=9))
    if draw(st.booleans()):
        names = ["Time (s)", *names]
    separator = draw(st.sampled_from([",", "\t", ";"]))
    quote = draw(st.booleans())
    lines = [separator.join(f'"{n}"' if quote else n for n in names)]
    for _ in range(draw(st.integers(0, 40))):
        width = len(names) if draw(st.integers(0, 5)) else draw(st.integers(0, len(names) + 1))
        lines.append(separator.join(draw(st.lists(CELLS, min_size=width, max_size=width))))
    return ("\n".join(lines) + "\n").encode()


@profile()
@given(tables(), st.booleans())
def test_app_like_tables_import_or_are_refused(table: bytes, in_a_zip: bool) -> None:
    if in_a_zip:
        _import_or_refuse([Input(zipped({"Gyroscope.csv": table, "Accelerometer.csv": table}))])
    else:
        _import_or_refuse([Input(table)])


@pytest.fixture(scope="module")
def exports_of_each_app() -> list[bytes]:
    poses = _poses()
    return [
        phyphox_simple(poses, PhyphoxStyle(separator=";", decimal_comma=True, ios=True)),
        sensor_logger(poses, platform="ios"),
    ]


@profile(0.5)
@given(st.data())
def test_a_damaged_export_imports_or_is_refused(
    exports_of_each_app: list[bytes], data: st.DataObject
) -> None:
    original = data.draw(st.sampled_from(exports_of_each_app))
    at = data.draw(st.integers(0, len(original)))
    cut = data.draw(st.integers(0, 8))
    damage = data.draw(st.binary(max_size=6))
    _import_or_refuse([Input(original[:at] + damage + original[at + cut :])])


@profile(0.5)
@given(st.data())
def test_a_damaged_file_inside_an_export_imports_or_is_refused(data: st.DataObject) -> None:
    import io
    import zipfile

    poses = _poses()
    original = sensor_logger(poses) if data.draw(st.booleans()) else phyphox_simple(poses)
    files = {
        name: zipfile.ZipFile(io.BytesIO(original)).read(name)
        for name in zipfile.ZipFile(io.BytesIO(original)).namelist()
    }
    victim = data.draw(st.sampled_from(sorted(files)))
    text = files[victim]
    at = data.draw(st.integers(0, len(text)))
    damage = data.draw(st.sampled_from([b"", b",", b'"', b"\n", b"NaN", b"\x00", b";", b"1e999"]))
    files[victim] = text[:at] + damage + text[at + data.draw(st.integers(0, 12)) :]
    _import_or_refuse([Input(zipped(files))])


def test_a_sensor_logger_time_that_is_not_a_time_is_left_out() -> None:
    # Found by the fuzz test above: "1e999…" in the ns column.
    import io
    import zipfile

    original = sensor_logger(_poses())
    files = {
        name: zipfile.ZipFile(io.BytesIO(original)).read(name)
        for name in zipfile.ZipFile(io.BytesIO(original)).namelist()
    }
    lines = files["Accelerometer.csv"].split(b"\n")
    lines[1] = b"1e999" + lines[1]
    files["Accelerometer.csv"] = b"\n".join(lines)
    imported = read_export([Input(zipped(files))])
    assert "Accelerometer.csv: 1 rows without a time left out" in imported.notes
