"""The command-line contract: one JSON object on stdout, exit code 2 and one line for bad files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from phonepose.canonical_csv import write_csv
from phonepose.core import simulate as sim
from phonepose.core import trackers


def _run(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "phonepose.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=120,
        check=False,
    )


@pytest.fixture(scope="module")
def trial(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("cli")
    phone = sim.draw_phone(7)
    (folder / "line.csv").write_text(write_csv(sim.simulate("line_1m", seed=7, phone=phone)))
    poses = sim.simulate_calibration("six-face", seed=7, phone=phone)
    (folder / "six.csv").write_text(write_csv(poses))
    return folder


def test_calibrate_then_replay(trial: Path) -> None:
    calibration = _run("calibrate", "six.csv", "--json", cwd=trial)
    assert calibration.returncode == 0, calibration.stderr
    data = json.loads(calibration.stdout)
    assert data["method"] == "six-face" and len(data["bias_m_s2"]) == 3
    assert len(data["gain"]) == 3 and data["residual_mg"] < 5
    (trial / "cal.json").write_text(calibration.stdout)

    replay = _run(
        "replay",
        "line.csv",
        "--calibration",
        "cal.json",
        "--json",
        "--trajectory",
        "out.csv",
        cwd=trial,
    )
    assert replay.returncode == 0, replay.stderr
    summary = json.loads(replay.stdout)  # exactly one JSON object, nothing else on stdout
    assert (
        summary["tracker"] == trackers.default_name() and summary["orientation_source"] == "fusion"
    )
    rows = (trial / "line.csv").read_text().count("\n") - 1
    assert summary["samples"] == rows
    assert summary["duration_s"] > 7
    assert len(summary["final_position_m"]) == 3
    (segment,) = summary["segments"]
    assert {
        "start_s",
        "end_s",
        "displacement_m",
        "distance_m",
        "path_length_m",
        "distance_sigma_m",
    } <= set(segment)
    assert abs(segment["distance_m"] - 1.0) < 0.15
    trajectory = (trial / "out.csv").read_text().splitlines()
    assert trajectory[0] == "t,px,py,pz,qw,qx,qy,qz" and len(trajectory) == rows + 1
    again = _run("replay", "line.csv", "--calibration", "cal.json", "--json", cwd=trial)
    assert again.stdout == replay.stdout  # deterministic


def test_seed_tracker_and_list(trial: Path) -> None:
    names = _run("trackers", cwd=trial).stdout.splitlines()
    assert names[0].split("\t")[0] == trackers.default_name()
    assert "seed" in [line.split("\t")[0] for line in names]
    replay = _run("replay", "line.csv", "--tracker", "seed", "--json", cwd=trial)
    summary = json.loads(replay.stdout)
    assert summary["tracker"] == "seed" and summary["orientation_source"] == "os"


BAD_FILES = {
    "missing columns": ("t,ax,ay\n0,1,2\n", "missing"),
    "non-numeric cell": ("t,ax,ay,az,wx,wy,wz\n0,1,2,x,0,0,0\n", "non-numeric"),
    "nan in a required column": ("t,ax,ay,az,wx,wy,wz\n0,nan,0,9.8,0,0,0\n", "nan"),
    "inf in a required column": ("t,ax,ay,az,wx,wy,wz\n0,inf,0,9.8,0,0,0\n", "inf"),
    "time not increasing": ("t,ax,ay,az,wx,wy,wz\n0,0,0,9.8,0,0,0\n0,0,0,9.8,0,0,0\n", "increas"),
    "empty file": ("", "empty"),
    "not a csv": ("\x00\x01\x02 binary", ""),
}


@pytest.mark.parametrize("case", list(BAD_FILES), ids=list(BAD_FILES))
def test_bad_files_exit_2_with_one_line(trial: Path, case: str) -> None:
    text, word = BAD_FILES[case]
    path = trial / f"bad-{case.replace(' ', '_')}.csv"
    path.write_text(text)
    for command in (["replay", path.name, "--json"], ["calibrate", path.name, "--json"]):
        result = _run(*command, cwd=trial)
        assert result.returncode == 2, (case, result.stderr)
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
        assert word in lines[0].lower(), lines[0]
        assert result.stdout == ""


def test_calibrate_refuses_without_poses(trial: Path) -> None:
    result = _run("calibrate", "line.csv", "--method", "six-face", "--json", cwd=trial)
    assert result.returncode == 2
    assert "six-face needs" in result.stderr


def test_unknown_tracker_is_bad_input(trial: Path) -> None:
    result = _run("replay", "line.csv", "--tracker", "nope", "--json", cwd=trial)
    assert result.returncode == 2 and "unknown tracker" in result.stderr


# -- convert ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from exports import phyphox_raw_acceleration, phyphox_raw_rotation, sensor_logger, source

    folder = tmp_path_factory.mktemp("exports")
    poses = source("four-pose", seed=8)
    (folder / "2026-01-01_00-00-00.zip").write_bytes(sensor_logger(poses, platform="ios"))
    (folder / "Acceleration with g 2026-01-01 00-00-00.zip").write_bytes(
        phyphox_raw_acceleration(poses)
    )
    (folder / "Gyroscope 2026-01-01 00-00-00.zip").write_bytes(phyphox_raw_rotation(poses))
    (folder / "no-gravity.zip").write_bytes(sensor_logger(poses, total=False, gravity=False))
    return folder


def test_convert_prints_what_it_found_and_writes_a_canonical_csv(exported: Path) -> None:
    from phonepose.canonical_csv import read_csv

    done = _run("convert", "2026-01-01_00-00-00.zip", "-o", "out.csv", "--json", cwd=exported)
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert {"format", "device", "samples", "rate_hz", "duration_s", "notes"} <= set(summary)
    assert summary["format"] == "sensor-logger" and summary["device"] == "iPhone 13"
    assert summary["rate_hz"] == pytest.approx(50.0, rel=0.01)
    recording = read_csv((exported / "out.csv").read_bytes())
    assert len(recording.samples) == summary["samples"]
    assert recording.samples.accelerometer[0, 2] > 9.5  # face up reads +g, iOS sign undone

    again = _run("convert", "out.csv", "-o", "again.csv", "--format", "canonical", cwd=exported)
    assert again.returncode == 0, again.stderr
    assert (exported / "again.csv").read_bytes() == (exported / "out.csv").read_bytes()


def test_convert_takes_two_phyphox_exports_together(exported: Path) -> None:
    done = _run(
        "convert",
        "Acceleration with g 2026-01-01 00-00-00.zip",
        "Gyroscope 2026-01-01 00-00-00.zip",
        "-o",
        "pair.csv",
        cwd=exported,
    )
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["format"] == "phyphox"


@pytest.mark.parametrize(
    ("arguments", "reason"),
    [
        (("no-gravity.zip",), "no gravity"),
        (("Acceleration with g 2026-01-01 00-00-00.zip",), "no gyroscope"),
        (("2026-01-01_00-00-00.zip", "--format", "phyphox"), "not phyphox"),
        (("missing.zip",), "No such file"),
    ],
)
def test_convert_refuses_with_exit_2_and_one_line(
    exported: Path, arguments: tuple[str, ...], reason: str
) -> None:
    done = _run("convert", *arguments, "-o", "refused.csv", cwd=exported)
    assert done.returncode == 2 and done.stdout == ""
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and reason in lines[0], done.stderr
    assert not (exported / "refused.csv").exists()  # nothing half-written
