"""Property-based tests of the canonical CSV: any input reads or raises CsvFormatError (never
anything else), and a written recording reads back to the same arrays and the same bytes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fuzzing import profile
from hypothesis import given
from hypothesis import strategies as st

from phonepose.canonical_csv import (
    KNOWN_COLUMNS,
    OPTIONAL_GROUPS,
    REQUIRED_COLUMNS,
    CsvFormatError,
    read_csv,
    write_csv,
)
from phonepose.core.samples import Recording, Samples, Truth

FLOATS = st.floats(allow_nan=False, allow_infinity=False)
CELLS = st.one_of(
    FLOATS.map(repr),
    st.integers(-(10**6), 10**6).map(str),
    st.sampled_from(["nan", "NaN", "inf", "-inf", "", " ", "1_0", "1e999", "0x10", "-0", "+1"]),
    st.text(alphabet=" ,\"'\t;x0.e-\r\n\ufeff", max_size=6),
    st.text(max_size=6),
)
NAMES = st.one_of(st.sampled_from(sorted(KNOWN_COLUMNS)), st.text(max_size=6))


def _read_or_error(source: str | bytes) -> Recording | CsvFormatError:
    try:
        return read_csv(source)
    except CsvFormatError as error:
        text = str(error)
        assert text and "\n" not in text  # one line saying what is wrong
        return error


@st.composite
def csv_like(draw: st.DrawFn) -> str:
    """Header of known and odd names, rows of numbers and junk, sometimes ragged."""
    names = draw(st.lists(NAMES, min_size=1, max_size=12))
    if draw(st.booleans()):
        names = list(REQUIRED_COLUMNS) + names[: draw(st.integers(0, len(names)))]
    rows = draw(st.integers(0, 8))
    lines = [",".join(names)]
    for _ in range(rows):
        width = len(names) if draw(st.integers(0, 4)) else draw(st.integers(0, len(names) + 2))
        lines.append(",".join(draw(st.lists(CELLS, min_size=width, max_size=width))))
    ending = draw(st.sampled_from(["\n", "\r\n", "\r"]))
    return ending.join(lines) + draw(st.sampled_from(["", ending, ending * 3]))


@profile()
@given(st.text(max_size=300) | st.binary(max_size=300))
def test_any_text_or_bytes_reads_or_raises_csv_format_error(data: str | bytes) -> None:
    _read_or_error(data)


@profile()
@given(csv_like())
def test_csv_like_text_reads_or_raises_csv_format_error(text: str) -> None:
    result = _read_or_error(text)
    if isinstance(result, Recording):
        # What reads is valid: strictly increasing finite t, finite accelerometer.
        t = result.samples.t
        assert np.all(np.isfinite(t)) and np.all(np.diff(t) > 0)
        assert np.all(np.isfinite(result.samples.accelerometer))
        _write_read_is_stable(result)


@st.composite
def recordings(draw: st.DrawFn) -> Recording:
    n = draw(st.integers(1, 25))
    start = draw(st.floats(-1e6, 1e6))
    steps = draw(st.lists(st.floats(1e-6, 1e3), min_size=n, max_size=n))
    t = start + np.cumsum(steps)
    if not np.all(np.diff(t) > 0):
        t = np.arange(n, dtype=float)  # rounding ate a step: any increasing times will do

    def block(width: int, *, missing: bool) -> np.ndarray:
        values = st.floats(allow_nan=missing, allow_infinity=False)
        rows = draw(st.lists(st.lists(values, min_size=width, max_size=width), min_size=n))
        return np.array(rows[:n], dtype=float).reshape(n, width)

    accelerometer = block(3, missing=False)
    gyroscope = block(3, missing=False) if draw(st.booleans()) else np.full((n, 3), np.nan)
    optional = {
        name: (block(width, missing=True) if draw(st.booleans()) else None)
        for name, width in (("p", 3), ("q", 4), ("os", 4), ("la", 3))
    }
    samples = Samples.create(
        t=t,
        accelerometer=accelerometer,
        gyroscope=gyroscope,
        os_orientation=optional["os"],
        linear_acceleration=optional["la"],
    )
    return Recording(samples, Truth(position=optional["p"], orientation=optional["q"]))


def _same(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    """Equal arrays (NaN equal to NaN); a missing block equals one that is all NaN."""
    if a is None:
        return b is None or bool(np.all(np.isnan(b)))
    if b is None:
        return bool(np.all(np.isnan(a)))
    return a.shape == b.shape and bool(np.array_equal(a, b, equal_nan=True))


def _write_read_is_stable(recording: Recording) -> None:
    text = write_csv(recording)
    again = read_csv(text)
    assert write_csv(again) == text  # byte-identical on the second cycle
    for name in ("t", "accelerometer", "gyroscope", "os_orientation", "linear_acceleration"):
        assert _same(getattr(recording.samples, name), getattr(again.samples, name)), name
    assert _same(recording.truth.position, again.truth.position)
    assert _same(recording.truth.orientation, again.truth.orientation)


@profile()
@given(recordings())
def test_a_written_recording_reads_back_exactly(recording: Recording) -> None:
    _write_read_is_stable(recording)


@profile(0.5)
@given(recordings(), st.data())
def test_a_damaged_file_reads_or_raises_csv_format_error(
    recording: Recording, data: st.DataObject
) -> None:
    text = write_csv(recording)
    at = data.draw(st.integers(0, len(text)))
    damage = data.draw(
        st.sampled_from(["", ",", '"', "\n", "\x00", "\ufeff", "inf", "x", "1e999", ";"])
    )
    cut = data.draw(st.integers(0, 3))
    result = _read_or_error(text[:at] + damage + text[at + cut :])
    if isinstance(result, Recording):
        _write_read_is_stable(result)


def test_every_optional_group_is_covered() -> None:
    # The generator above writes each optional group; this keeps it in step with the module.
    assert {len(group) for group in OPTIONAL_GROUPS} == {3, 4}
    assert math.isnan(
        read_csv("t,ax,ay,az,wx,wy,wz\n0,0,0,9.8,nan,nan,nan\n").samples.gyroscope[0, 0]
    )


def test_a_huge_field_is_a_csv_format_error() -> None:
    with pytest.raises(CsvFormatError):
        read_csv("t,ax,ay,az,wx,wy,wz\n" + "1" * 200_000 + ",0,0,9.8,0,0,0\n")
