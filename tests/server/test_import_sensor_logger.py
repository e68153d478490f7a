"""Sensor Logger exports (written by ``exports`` from the simulator): Android with
TotalAcceleration.csv or Accelerometer + Gravity, iOS with and without standardisation, with or
without Metadata.csv; canonical signs, Orientation.csv as os_q*, the metadata kept, refusals."""

from __future__ import annotations

import numpy as np
import pytest
from exports import START_NS, Source, sensor_logger, source
from importer_checks import canonical_signs

from phonepose.core import quaternion as quat
from phonepose.importers import ImportRefused, Input, read_export

VARIANTS = {
    "android-total": {"platform": "android"},
    "android-accelerometer-plus-gravity": {"platform": "android", "total": False},
    "ios-not-standardised": {"platform": "ios", "folder": "2026-01-01_00-00-00/"},
    "ios-standardisation-false": {"platform": "ios", "standardisation": False},
    "ios-standardised": {"platform": "ios", "standardisation": True},
    "no-metadata": {"platform": "android", "metadata": False},
}


@pytest.fixture(scope="module")
def poses() -> Source:
    return source("four-pose", seed=6)


@pytest.mark.parametrize("variant", VARIANTS.values(), ids=VARIANTS.keys())
def test_every_variant_reads_with_canonical_signs(
    poses: Source, variant: dict[str, object]
) -> None:
    imported = read_export([Input(sensor_logger(poses, **variant), "2026-01-01_00-00-00.zip")])  # type: ignore[arg-type]
    samples = imported.recording.samples
    assert imported.format == "sensor-logger" and imported.app == "Sensor Logger"
    canonical_signs(samples)
    gyroscope_t = poses.t_gyroscope[: len(samples)]
    assert np.allclose(samples.t, gyroscope_t - gyroscope_t[0], atol=1e-8)
    assert np.allclose(samples.gyroscope, poses.gyroscope[: len(samples)], atol=1e-12)
    expected = np.stack(
        [
            np.interp(gyroscope_t, poses.t_accelerometer, poses.accelerometer[:, k])
            for k in range(3)
        ],
        axis=1,
    )
    assert np.max(np.abs(samples.accelerometer - expected)) < 1e-9
    # The gravity-free acceleration as la*, the OS orientation as os_q* (device → earth).
    assert np.median(np.linalg.norm(samples.linear_acceleration, axis=1)) < 0.5
    truth = poses.orientation[: len(samples)]
    angle = quat.angle_between(samples.os_orientation, truth)
    assert float(np.max(angle)) < np.deg2rad(2.0)
    assert imported.sensors == ["accelerometer", "gyroscope", "orientation", "linear acceleration"]
    assert imported.start_ms == (START_NS + round(float(gyroscope_t[0]) * 1e9)) // 1_000_000
    assert imported.name == "2026-01-01_00-00-00"
    if variant.get("metadata", True):
        ios = variant["platform"] == "ios"
        assert imported.device == ("iPhone 13" if ios else "Pixel 7")
        assert imported.app_version == "1.40.1" and imported.platform == variant["platform"]
        # Android's orientation is north-referenced; iOS's reference is not stated by the app.
        assert imported.q_reference == (None if ios else "absolute")
        assert any("the orientation is the OS's" in note for note in imported.notes)
        negated = ios and not variant.get("standardisation")
        assert any("negated" in note for note in imported.notes) == negated
    else:
        assert any("Android signs assumed" in note for note in imported.notes)


def test_the_name_falls_back_to_the_recording_time(poses: Source) -> None:
    imported = read_export([Input(sensor_logger(poses))])
    assert imported.name == "Sensor Logger 2026-01-01_00-00-00"


def test_columns_are_read_by_name_not_position(poses: Source) -> None:
    # The export writes z, y, x; a reader taking the last three columns as x, y, z would
    # put gravity on x: face up would not read +z.
    imported = read_export([Input(sensor_logger(poses))])
    first = imported.recording.samples.accelerometer[0]
    assert first[2] > 9.0 and abs(first[0]) < 1.0


REFUSALS = {
    "accelerometer without gravity": (
        {"total": False, "gravity": False},
        "Accelerometer.csv alone has no gravity",
    ),
    "ios accelerometer without gravity": (
        {"platform": "ios", "gravity": False},
        "excludes gravity",
    ),
    "no gyroscope": ({"gyroscope": False}, "no Gyroscope.csv"),
}


@pytest.mark.parametrize("case", REFUSALS.values(), ids=REFUSALS.keys())
def test_refusals_say_what_to_export(poses: Source, case: tuple[dict[str, object], str]) -> None:
    options, reason = case
    with pytest.raises(ImportRefused) as refused:
        read_export([Input(sensor_logger(poses, **options))])  # type: ignore[arg-type]
    assert reason in str(refused.value) and "\n" not in str(refused.value)


def test_a_single_sensor_csv_is_refused(poses: Source) -> None:
    import io
    import zipfile

    data = zipfile.ZipFile(io.BytesIO(sensor_logger(poses))).read("Gyroscope.csv")
    with pytest.raises(ImportRefused, match="import the whole export zip"):
        read_export([Input(data, "Gyroscope.csv")])
