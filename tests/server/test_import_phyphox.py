"""phyphox exports (written by ``exports`` from the simulator) in every separator, decimal
mark and platform, as one zip, a pair of single-sensor zips, or one CSV: canonical signs, the
values at the gyroscope's stamps, the metadata kept, and each refusal."""

from __future__ import annotations

import numpy as np
import pytest
from exports import (
    START_UNIX_S,
    PhyphoxStyle,
    Source,
    phyphox_in_g,
    phyphox_one_table,
    phyphox_raw_acceleration,
    phyphox_raw_linear,
    phyphox_raw_rotation,
    phyphox_simple,
    phyphox_table,
    source,
    zipped,
)
from importer_checks import canonical_signs, gyroscope_turns_gravity

from phonepose.importers import ImportRefused, Input, read_export

STYLES = {
    "android-comma": PhyphoxStyle(),
    "android-tab": PhyphoxStyle(separator="\t"),
    "android-semicolon-decimal-comma": PhyphoxStyle(separator=";", decimal_comma=True),
    "android-tab-decimal-comma": PhyphoxStyle(separator="\t", decimal_comma=True),
    "ios-comma": PhyphoxStyle(ios=True),
    "ios-semicolon-decimal-comma": PhyphoxStyle(separator=";", decimal_comma=True, ios=True),
}


@pytest.fixture(scope="module")
def poses() -> Source:
    """Four calibration poses: face up first, then turns that tilt gravity in the device."""
    return source("four-pose", seed=5)


def _accelerometer_at_gyroscope_stamps(src: Source, t: np.ndarray) -> np.ndarray:
    return np.stack(
        [np.interp(t, src.t_accelerometer, src.accelerometer[:, k]) for k in range(3)], axis=1
    )


@pytest.mark.parametrize("style", STYLES.values(), ids=STYLES.keys())
@pytest.mark.parametrize("layout", ["simple", "pair", "one-table"])
def test_every_variant_reads_with_canonical_signs(
    poses: Source, style: PhyphoxStyle, layout: str
) -> None:
    if layout == "simple":
        items = [Input(phyphox_simple(poses, style), "Simple 2026-01-01 00-00-00.zip")]
    elif layout == "pair":
        items = [
            Input(phyphox_raw_acceleration(poses, style), "Acceleration with g.zip"),
            Input(phyphox_raw_rotation(poses, style), "Gyroscope 2026-01-01 00-00-00.zip"),
        ]
    else:
        items = [Input(phyphox_one_table(poses, style), "Raw Data.csv")]
    imported = read_export(items)
    samples = imported.recording.samples
    assert imported.format == "phyphox" and imported.app == "phyphox"
    canonical_signs(samples)
    # The time base is the gyroscope's own stamps, the accelerometer interpolated onto them.
    assert samples.t[0] == 0.0 and np.all(np.diff(samples.t) > 0)
    gyroscope_t = poses.t_gyroscope[: len(samples)]
    assert np.allclose(samples.t, gyroscope_t - gyroscope_t[0], atol=1e-8)
    assert np.allclose(samples.gyroscope, poses.gyroscope[: len(samples)], atol=1e-8)
    expected = _accelerometer_at_gyroscope_stamps(poses, gyroscope_t)
    assert np.max(np.abs(samples.accelerometer - expected)) < 1e-6
    assert abs(imported.rate_hz - 50.0) < 0.5
    assert imported.rates_hz["gyroscope"] == pytest.approx(50.0, rel=1e-3)
    if layout == "one-table":
        assert imported.start_ms is None and any("missing values" in n for n in imported.notes)
        assert imported.name == "Raw Data"
        return
    offset = style.time_offset_s
    assert imported.start_ms == round((START_UNIX_S + poses.t_gyroscope[0] + offset) * 1000)
    assert imported.platform == ("ios" if style.ios else "android")
    assert imported.device == ("iPhone14,2" if style.ios else "google Pixel 7")
    assert imported.app_version is not None and imported.app_version.startswith("1.1.1")
    assert "meta/device.csv" in imported.files and "meta/time.csv" in imported.files
    assert imported.name.startswith("Gyroscope" if layout == "pair" else "Simple")
    if layout == "simple":
        assert "linear acceleration" in imported.sensors
        linear = samples.linear_acceleration
        assert np.all(np.isfinite(linear)) and np.median(np.linalg.norm(linear, axis=1)) < 0.5


def test_the_gyroscope_check_can_fail(poses: Source) -> None:
    samples = read_export([Input(phyphox_simple(poses))]).recording.samples
    flipped = type(samples).create(samples.t, samples.accelerometer, -samples.gyroscope)
    assert gyroscope_turns_gravity(flipped) < -0.9


def test_two_exports_recorded_at_different_times_are_refused(poses: Source) -> None:
    acceleration = phyphox_raw_acceleration(poses)
    later = zipped(
        {
            "Raw Data.csv": phyphox_table(
                [
                    ("Time (s)", poses.t_gyroscope),
                    *[
                        (f"Gyroscope {a} (rad/s)", poses.gyroscope[:, k])
                        for k, a in enumerate("xyz")
                    ],
                ]
            ),
            "meta/time.csv": (
                '"event","experiment time","system time","system time text"\n'
                f'"START",0.0,{START_UNIX_S + 3600:.3f},"later"\n'
            ).encode(),
        }
    )
    with pytest.raises(ImportRefused, match="share 0 samples of time"):
        read_export([Input(acceleration), Input(later)])


def test_a_pause_is_noted(poses: Source) -> None:
    time_csv = (
        '"event","experiment time","system time","system time text"\n'
        f'"START",0.0,{START_UNIX_S:.3f},"a"\n"PAUSE",5.0,{START_UNIX_S + 5:.3f},"b"\n'
        f'"START",5.0,{START_UNIX_S + 60:.3f},"c"\n"PAUSE",20.5,{START_UNIX_S + 75.5:.3f},"d"\n'
    ).encode()
    files = {
        "Accelerometer.csv": phyphox_raw_acceleration(poses),
        "Gyroscope.csv": phyphox_raw_rotation(poses),
    }
    # Each raw export is a zip: take its Raw Data.csv.
    import io
    import zipfile

    tables = {
        name: zipfile.ZipFile(io.BytesIO(data)).read("Raw Data.csv") for name, data in files.items()
    }
    imported = read_export([Input(zipped({**tables, "meta/time.csv": time_csv}))])
    assert any("paused 1 time" in note for note in imported.notes)


REFUSALS = {
    "accelerometer alone": (lambda s: phyphox_raw_acceleration(s), "no gyroscope"),
    "gyroscope alone": (lambda s: phyphox_raw_rotation(s), "no accelerometer"),
    "acceleration without g": (lambda s: phyphox_raw_linear(s), "without g"),
    "acceleration in g": (lambda s: phyphox_in_g(s), "in g, not m/s²"),
    "too few samples": (
        lambda s: phyphox_simple(
            Source(
                s.recording,
                s.t_accelerometer[:12],
                s.accelerometer[:12],
                s.gravity[:12],
                s.t_gyroscope[:12],
                s.gyroscope[:12],
                s.orientation[:12],
            )
        ),
        "at least 32",
    ),
}


@pytest.mark.parametrize("case", REFUSALS.values(), ids=REFUSALS.keys())
def test_refusals_say_what_to_export(poses: Source, case: tuple[object, str]) -> None:
    make, reason = case
    assert callable(make)
    with pytest.raises(ImportRefused) as refused:
        read_export([Input(make(poses), "export.zip")])
    message = str(refused.value)
    assert reason in message and "\n" not in message
