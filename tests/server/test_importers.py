"""``phonepose.importers.read_export``: the format found from the content, the project's own
trial ZIP, zips read in memory within limits, the round trip through the canonical CSV, and
every tracker replaying an imported export."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np
import pytest
from exports import (
    PhyphoxStyle,
    Source,
    phyphox_raw_acceleration,
    phyphox_raw_rotation,
    phyphox_simple,
    sensor_logger,
    source,
    zipped,
)
from importer_checks import canonical_signs

from phonepose.archive import Archive
from phonepose.canonical_csv import write_csv
from phonepose.core import trackers
from phonepose.core.simulate import simulate
from phonepose.importers import ImportRefused, Input, read_export
from phonepose.importers import zipped as zip_limits
from phonepose.replay import replay


@pytest.fixture(scope="module")
def poses() -> Source:
    return source("four-pose", seed=7)


@pytest.fixture(scope="module")
def variants(poses: Source) -> dict[str, list[Input]]:
    return {
        "phyphox simple": [Input(phyphox_simple(poses))],
        "phyphox ios decimal comma": [
            Input(phyphox_simple(poses, PhyphoxStyle(separator=";", decimal_comma=True, ios=True)))
        ],
        "phyphox pair": [
            Input(phyphox_raw_acceleration(poses)),
            Input(phyphox_raw_rotation(poses)),
        ],
        "phyphox pair in one zip": [
            Input(
                zipped(
                    {
                        "Acceleration with g.zip": phyphox_raw_acceleration(poses),
                        "Gyroscope.zip": phyphox_raw_rotation(poses),
                    }
                )
            )
        ],
        "sensor logger android": [Input(sensor_logger(poses))],
        "sensor logger ios": [Input(sensor_logger(poses, platform="ios"))],
    }


def test_the_format_comes_from_the_content_not_the_name(poses: Source) -> None:
    assert read_export([Input(phyphox_simple(poses), "recording.csv")]).format == "phyphox"
    assert read_export([Input(sensor_logger(poses), "phyphox.zip")]).format == "sensor-logger"
    canonical = write_csv(simulate("line_30cm", seed=1))
    assert read_export([Input(canonical.encode(), "data.zip")]).format == "canonical"


def test_a_forced_format_must_match(poses: Source) -> None:
    data = sensor_logger(poses)
    assert read_export([Input(data)], format="sensor-logger").format == "sensor-logger"
    with pytest.raises(ImportRefused, match="this is sensor-logger, not phyphox"):
        read_export([Input(data)], format="phyphox")


def test_round_trip_through_the_canonical_csv_is_byte_identical(
    variants: dict[str, list[Input]],
) -> None:
    for name, items in variants.items():
        imported = read_export(items)
        canonical_signs(imported.recording.samples)
        text = write_csv(imported.recording)
        again = read_export([Input(text.encode(), "again.csv")])
        assert again.format == "canonical"
        assert write_csv(again.recording) == text, name


def test_the_projects_trial_zip_imports_to_the_same_csv(tmp_path: Path, poses: Source) -> None:
    archive = Archive(tmp_path / "recordings")
    imported = read_export([Input(sensor_logger(poses))])
    trial_id = archive.import_recording(imported.recording, name="from the app")
    again = read_export([Input(archive.zip_bytes(trial_id), f"{trial_id}.zip")])
    assert again.format == "phonepose" and again.name == "from the app"
    assert again.notes == [f"from trial {trial_id}"]
    assert write_csv(again.recording) == archive.export_csv(trial_id)
    assert archive.export_csv(trial_id) == write_csv(imported.recording)


@pytest.mark.parametrize("variant", ["phyphox pair", "sensor logger ios"])
def test_an_imported_export_replays_through_every_tracker(
    variants: dict[str, list[Input]], variant: str
) -> None:
    recording = read_export(variants[variant]).recording
    for name in trackers.names():
        try:
            result = replay(recording, name)
        except ValueError as error:
            # phyphox has no OS orientation: the tracker that needs it says so and stops.
            assert not recording.samples.has_os_orientation, name
            assert "needs the OS orientation" in str(error), name
            continue
        assert np.all(np.isfinite(result.trajectory.position)), name
        # Poses on a table, lifted a few cm between them: no tracker flies off.
        if name != "xio":
            assert float(np.max(np.abs(result.trajectory.position))) < 1.0, name


def test_an_imported_move_measures_like_the_simulated_one() -> None:
    line = source("line_30cm", seed=2, ideal=False)
    recording = read_export([Input(sensor_logger(line, platform="ios"))]).recording
    result = replay(recording, "eskf")
    moved = float(np.linalg.norm(result.trajectory.position[-1]))
    truth = float(np.linalg.norm(line.recording.metadata["moves"][0]["displacement_m"]))  # type: ignore[index]
    assert abs(moved - truth) < 0.03


# -- zips: limits, paths, something else --------------------------------------------------


def _one_line(refused: pytest.ExceptionInfo[ImportRefused]) -> str:
    message = str(refused.value)
    assert message and "\n" not in message
    return message


def test_a_zip_of_something_else_is_refused() -> None:
    data = zipped({"notes.txt": b"hello", "photo.png": b"\x89PNG"})
    with pytest.raises(ImportRefused) as refused:
        read_export([Input(data, "holiday.zip")])
    assert "a zip of something else (notes.txt, photo.png)" in _one_line(refused)


def test_a_zip_bomb_is_refused_before_it_is_inflated() -> None:
    bomb = zipped({"Gyroscope.csv": b"0" * (8 * 1024 * 1024)})  # ~8 kB packed
    with pytest.raises(ImportRefused) as refused:
        read_export([Input(bomb)])
    assert "zip bomb" in _one_line(refused)


def test_the_unpacked_size_is_limited(monkeypatch: pytest.MonkeyPatch, poses: Source) -> None:
    monkeypatch.setattr(zip_limits, "MAX_TOTAL_BYTES", 4096)
    with pytest.raises(ImportRefused) as refused:
        read_export([Input(sensor_logger(poses))])
    assert "would unpack to" in _one_line(refused)


def test_a_zip_that_lies_about_its_sizes_is_refused(poses: Source) -> None:
    data = bytearray(zipped({"Gyroscope.csv": b"time,seconds_elapsed,z,y,x\n" * 100}))
    # Shrink the declared size in the central directory (offset 24 of its header).
    at = data.rfind(b"PK\x01\x02")
    data[at + 24 : at + 28] = (10).to_bytes(4, "little")
    with pytest.raises(ImportRefused) as refused:
        read_export([Input(bytes(data))])
    _one_line(refused)


def test_paths_in_entries_are_never_used(tmp_path: Path, poses: Source) -> None:
    good = zipfile.ZipFile(io.BytesIO(sensor_logger(poses)))
    files = {f"../../{name}": good.read(name) for name in good.namelist()}
    files["/etc/Gyroscope.csv"] = good.read("Gyroscope.csv")
    with pytest.raises(ImportRefused, match="a path outside it"):
        read_export([Input(zipped(files))])
    assert list(tmp_path.iterdir()) == []  # and nothing was written anywhere


def test_every_file_must_be_one_format(poses: Source) -> None:
    with pytest.raises(ImportRefused, match="different formats"):
        read_export([Input(phyphox_simple(poses)), Input(sensor_logger(poses))])
    with pytest.raises(ImportRefused, match="one at a time"):
        read_export([Input(sensor_logger(poses)), Input(sensor_logger(poses))])


def test_not_a_csv_at_all_is_refused() -> None:
    for data, reason in (
        (b"", "empty"),
        (b"\x00\x01binary", "NUL"),
        (b"PK\x03\x04broken", "not a readable zip"),
        (b"name,value\n1,2\n", "missing required column"),
    ):
        with pytest.raises(ImportRefused) as refused:
            read_export([Input(data)])
        assert reason in _one_line(refused), data


def test_damaged_compressed_data_is_refused(poses: Source) -> None:
    data = bytearray(sensor_logger(poses))
    # Inside the first entry's deflate stream (its header and name take the first ~60 bytes).
    for at in range(80, 400, 7):
        data[at] ^= 0xFF
    with pytest.raises(ImportRefused) as refused:
        read_export([Input(bytes(data))])
    assert "unreadable" in _one_line(refused)
