"""Tests of the canonical CSV reader and writer, on simulated and hand-written data."""

from __future__ import annotations

import io

import numpy as np
import pytest

from phonepose.canonical_csv import CsvFormatError, read_csv, write_csv
from phonepose.core import simulate as sim
from phonepose.core.quaternion import Array
from phonepose.core.samples import Recording, Samples, Truth

HEADER = "t,ax,ay,az,wx,wy,wz"
LARGE_ROWS = 55_000  # rows, the size of the largest shared dataset


def _arrays(recording: Recording) -> list[Array | None]:
    samples, truth = recording.samples, recording.truth
    return [
        samples.t,
        samples.accelerometer,
        samples.gyroscope,
        samples.os_orientation,
        samples.linear_acceleration,
        truth.position,
        truth.orientation,
    ]


def _assert_same(a: Recording, b: Recording) -> None:
    for x, y in zip(_arrays(a), _arrays(b), strict=True):
        if x is None or y is None:
            assert x is None and y is None
        else:
            assert x.dtype == y.dtype == np.float64
            assert np.array_equal(x, y, equal_nan=True)
            # Bit-exact, not merely equal (0.0 vs -0.0 included).
            assert x.tobytes() == y.tobytes()


def _text(*rows: str, header: str = HEADER) -> str:
    return "\n".join([header, *rows]) + "\n"


def test_simulated_recording_round_trips_exactly() -> None:
    recording = sim.simulate("figure8_tilt", seed=3)
    text = write_csv(recording)
    back = read_csv(text)
    _assert_same(recording, back)
    assert write_csv(back) == text
    header = text.split("\n", 1)[0].split(",")
    assert header == [
        "t",
        "ax",
        "ay",
        "az",
        "wx",
        "wy",
        "wz",
        "px",
        "py",
        "pz",
        "qw",
        "qx",
        "qy",
        "qz",
        "os_qw",
        "os_qx",
        "os_qy",
        "os_qz",
        "lax",
        "lay",
        "laz",
    ]


def test_arbitrary_floats_round_trip_exactly() -> None:
    rng = np.random.default_rng(0)
    n = 500
    t = np.cumsum(rng.uniform(1e-6, 0.05, n))
    values = rng.normal(size=(n, 6)) * 10.0 ** rng.integers(-300, 300, (n, 6))
    values[0, 0] = -0.0
    values[1, 1] = 5e-324  # the smallest subnormal
    values[2, 2] = np.finfo(np.float64).max
    truth_position = rng.normal(size=(n, 3))
    truth_position[:10] = np.nan  # truth may be missing in places
    recording = Recording(
        samples=Samples.create(t, values[:, :3], values[:, 3:]),
        truth=Truth(position=truth_position),
    )
    text = write_csv(recording)
    back = read_csv(text)
    _assert_same(recording, back)
    assert write_csv(back) == text


def test_foreign_formatting_reads_and_then_writes_stably() -> None:
    # Fixed-decimal numbers, a BOM, CRLF line ends and a trailing blank line.
    text = (
        "\ufeff"
        + _text(
            "0.000000,0.090941,0.031511,9.807097,0.0042603,0.0042603,-0.0053267",
            "0.003500,0.043853,-0.001843,9.740389,0.0042603,0.0031957,-0.0074578",
        ).replace("\n", "\r\n")
        + "\r\n"
    )
    recording = read_csv(text.encode("utf-8"))
    assert recording.samples.t.tolist() == [0.0, 0.0035]
    assert recording.samples.accelerometer[1].tolist() == [0.043853, -0.001843, 9.740389]
    assert recording.truth.position is None and recording.truth.orientation is None
    assert not recording.samples.has_os_orientation
    first = write_csv(recording)
    second = write_csv(read_csv(first))
    assert first == second
    assert first.splitlines()[1] == "0.0,0.090941,0.031511,9.807097,0.0042603,0.0042603,-0.0053267"


def test_file_like_sources() -> None:
    text = write_csv(sim.simulate("line_30cm", seed=1))
    from_text = read_csv(io.StringIO(text))
    from_bytes = read_csv(io.BytesIO(text.encode("utf-8")))
    _assert_same(from_text, from_bytes)
    _assert_same(from_text, read_csv(text))


def test_optional_groups_and_ignored_columns() -> None:
    text = _text(
        "0,0,0,9.8,0,0,0,1,2,3,nan,nan,nan,nan,7,1",
        "0.01,0,0,9.8,0,0,0,1,2,3,nan,nan,nan,nan,8,2",
        header=HEADER + ",px,py,pz,os_qw,os_qx,os_qy,os_qz,temperature,comment",
    )
    recording = read_csv(text)
    assert recording.truth.position is not None
    assert recording.truth.position.tolist() == [[1.0, 2.0, 3.0], [1.0, 2.0, 3.0]]
    assert recording.truth.orientation is None
    assert np.all(np.isnan(recording.samples.os_orientation))  # all NaN: no data
    assert recording.metadata["ignored_columns"] == ["temperature", "comment"]
    written = write_csv(recording)
    assert written.splitlines()[0] == HEADER + ",px,py,pz"


def test_a_phone_without_gyroscope_reads_as_nan_gyroscope() -> None:
    recording = read_csv(_text("0,0,0,9.8,nan,nan,nan", "0.02,0,0,9.8,nan,nan,nan"))
    assert not recording.samples.has_gyroscope
    text = write_csv(recording)
    assert text.splitlines()[1] == "0.0,0.0,0.0,9.8,nan,nan,nan"
    _assert_same(recording, read_csv(text))


@pytest.mark.parametrize(
    ("source", "expected"),
    [
        pytest.param("", ["empty file"], id="empty"),
        pytest.param("  \n\n", ["empty file"], id="blank"),
        pytest.param(b"\x89PNG\r\n\x1a\n\xff\xfe\x00\x00", ["not a CSV", "UTF-8"], id="binary"),
        pytest.param(b"t,ax\x00,ay\n", ["not a CSV", "NUL"], id="nul-bytes"),
        pytest.param(HEADER + "\n", ["no data rows"], id="header-only"),
        pytest.param(
            "0,0,0,9.8,0,0,0\n0.01,0,0,9.8,0,0,0\n", ["line 1", "not a header"], id="no-header"
        ),
        pytest.param(
            "t,ax,ay,az\n0,0,0,9.8\n",
            ["missing required columns", "wx, wy, wz"],
            id="missing-columns",
        ),
        pytest.param(
            _text("0,0,0,9.8,0,0,0", header="t,ax,ay,az,wx,wy"),
            ["missing required column", "wz"],
            id="missing-one-column",
        ),
        pytest.param("t;ax;ay;az;wx;wy;wz\n0;0;0;9.8;0;0;0\n", ["';'"], id="semicolons"),
        pytest.param(
            _text("0,0,0,9.8,0,0,0", header=HEADER + ",ax"), ["'ax'", "twice"], id="duplicate"
        ),
        pytest.param(
            _text("0,0,0,9.8,0,0,0,1", header=HEADER + ",px"),
            ["incomplete", "py, pz missing"],
            id="incomplete-group",
        ),
        pytest.param(
            _text("0,0,0,9.8,0,0,0", "0.01,0,abc,9.8,0,0,0"),
            ["line 3", "'ay'", "'abc'", "non-numeric"],
            id="non-numeric",
        ),
        pytest.param(
            _text("0,0,0,9.8,0,0,0", "0.01,0,0,,0,0,0"),
            ["line 3", "'az'", "empty"],
            id="empty-cell",
        ),
        pytest.param(
            _text("0,0,0,9.8,0,0,0", "0.01,0,0,9_8,0,0,0"),
            ["line 3", "'az'", "'9_8'"],
            id="underscore",
        ),
        pytest.param(
            _text("0,0,0,9.8,0,0,0", "0.01,nan,0,9.8,0,0,0"),
            ["line 3", "'ax'", "nan", "required"],
            id="nan-accelerometer",
        ),
        pytest.param(
            _text("0,0,0,9.8,0,0,0", "inf,0,0,9.8,0,0,0"), ["line 3", "'t'", "inf"], id="inf-time"
        ),
        pytest.param(
            _text("0,0,0,9.8,0,0,0", "0.01,0,0,9.8,0,nan,0"),
            ["line 3", "'wy'", "nan"],
            id="partial-nan-gyroscope",
        ),
        pytest.param(
            _text("0,0,0,9.8,0,0,0,1,2,inf", header=HEADER + ",px,py,pz"),
            ["line 2", "'pz'", "inf"],
            id="inf-optional",
        ),
        pytest.param(
            _text("0,0,0,9.8,0,0,0", "0.01,0,0,9.8,0,0,0", "0.01,0,0,9.8,0,0,0"),
            ["line 4", "'t'", "strictly increasing"],
            id="repeated-time",
        ),
        pytest.param(
            _text("0,0,0,9.8,0,0,0", "-0.01,0,0,9.8,0,0,0"),
            ["line 3", "strictly increasing"],
            id="decreasing-time",
        ),
        pytest.param(
            _text("0,0,0,9.8,0,0,0", "0.01,0,0,9.8,0,0"),
            ["line 3", "6 fields", "7", "ragged"],
            id="ragged",
        ),
        pytest.param(
            _text("0,0,0,9.8,0,0,0", "", "0.02,0,0,9.8,0,0,0"),
            ["line 3", "empty", "ragged"],
            id="blank-line-inside",
        ),
        pytest.param("recordings/walk.csv", ["looks like a path"], id="path-instead-of-text"),
    ],
)
def test_bad_input_raises_one_clear_line(source: str | bytes, expected: list[str]) -> None:
    with pytest.raises(CsvFormatError) as caught:
        read_csv(source)
    message = str(caught.value)
    assert "\n" not in message
    for part in expected:
        assert part in message, message
    assert isinstance(caught.value, ValueError)


def test_writer_refuses_what_the_reader_would_refuse() -> None:
    t = np.array([0.0, 0.01, 0.01])
    accelerometer = np.zeros((3, 3))
    with pytest.raises(CsvFormatError, match="strictly increasing"):
        write_csv(Recording(samples=Samples.create(t, accelerometer, np.zeros((3, 3)))))
    accelerometer[1, 2] = np.nan
    with pytest.raises(CsvFormatError, match="'az'"):
        write_csv(Recording(samples=Samples.create(np.arange(3.0), accelerometer)))


def test_large_file_round_trips() -> None:
    """A long recording (its speed is measured by `phonepose bench speed`, not here)."""
    rng = np.random.default_rng(1)
    n = LARGE_ROWS
    recording = Recording(
        samples=Samples.create(
            np.arange(n, dtype=np.float64) * 0.0035,
            rng.normal(size=(n, 3)),
            rng.normal(size=(n, 3)),
        ),
        truth=Truth(position=rng.normal(size=(n, 3)), orientation=rng.normal(size=(n, 4))),
    )
    text = write_csv(recording)
    back = read_csv(text.encode("utf-8"))
    _assert_same(recording, back)
    assert write_csv(back) == text
