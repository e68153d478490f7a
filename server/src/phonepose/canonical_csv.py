"""Read and write the canonical recording CSV (``shared/datasets/README.md``).

One header row, then one row per IMU sample, comma-separated, ``nan`` where a value is missing.

| columns | unit | frame | goes to | required |
|---|---|---|---|---|
| ``t`` | s | – | ``samples.t``, finite, strictly increasing | yes |
| ``ax, ay, az`` | m/s² | device, with gravity (face up: az ≈ +9.81) | ``accelerometer`` | yes |
| ``wx, wy, wz`` | rad/s | device | ``gyroscope``, finite or all NaN (no gyro) | yes |
| ``px, py, pz`` | m | world, z up | ``truth.position`` | no |
| ``qw, qx, qy, qz`` | – | device → world, z up | ``truth.orientation`` | no |
| ``os_qw … os_qz`` | – | device → OS earth, z up, any yaw | ``os_orientation`` | no |
| ``lax, lay, laz`` | m/s² | device, gravity removed by the OS | ``linear_acceleration`` | no |

Optional groups must be complete (all their columns or none) and may hold NaN; a group that is
absent or all NaN reads as "no data" (``None`` for truth, NaN arrays in :class:`Samples`).
Other columns are ignored and listed in ``metadata["ignored_columns"]``.

The writer emits the required columns and every optional group that has data, each value as the
shortest text that parses back to the same float64 (``repr``), so a written file re-reads to
exactly the same arrays and a read → write → read → write cycle is byte-identical.

Only text, bytes and file-like objects come in or go out: this module opens no files.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from typing import IO

import numpy as np

from phonepose.core.quaternion import Array
from phonepose.core.samples import Recording, Samples, Truth

TIME_COLUMN = "t"
ACCELEROMETER_COLUMNS = ("ax", "ay", "az")  # m/s², device frame, including gravity
GYROSCOPE_COLUMNS = ("wx", "wy", "wz")  # rad/s, device frame
REQUIRED_COLUMNS = (TIME_COLUMN, *ACCELEROMETER_COLUMNS, *GYROSCOPE_COLUMNS)
POSITION_COLUMNS = ("px", "py", "pz")  # m, world frame (z up)
ORIENTATION_COLUMNS = ("qw", "qx", "qy", "qz")  # device → world, scalar first
OS_ORIENTATION_COLUMNS = ("os_qw", "os_qx", "os_qy", "os_qz")  # device → OS earth (z up)
LINEAR_ACCELERATION_COLUMNS = ("lax", "lay", "laz")  # m/s², device frame, gravity removed
OPTIONAL_GROUPS = (
    POSITION_COLUMNS,
    ORIENTATION_COLUMNS,
    OS_ORIENTATION_COLUMNS,
    LINEAR_ACCELERATION_COLUMNS,
)
KNOWN_COLUMNS = frozenset(REQUIRED_COLUMNS).union(*OPTIONAL_GROUPS)
_VALUE_PREVIEW = 40  # characters of an offending value or line shown in an error
_HEADER_LINE = 1  # line numbers count the header as line 1
_NO_GYROSCOPE_HINT = ", or nan in every row of wx, wy, wz for a phone without gyroscope"

Source = str | bytes | bytearray | memoryview | IO[str] | IO[bytes]


class CsvFormatError(ValueError):
    """The input is not a canonical CSV; the message is one line naming problem, line, column."""


def _preview(text: str) -> str:
    return repr(text if len(text) <= _VALUE_PREVIEW else text[:_VALUE_PREVIEW] + "…")


def _line_of(row_index: int) -> int:
    """File line number (header = 1) of data row ``row_index`` (0-based)."""
    return _HEADER_LINE + 1 + row_index


def _decode(source: Source) -> str:
    if isinstance(source, str):
        text = source
    elif isinstance(source, bytes | bytearray | memoryview):
        raw = bytes(source)
        try:
            text = raw.decode("utf-8-sig")
        except UnicodeDecodeError as error:
            raise CsvFormatError(
                f"not a CSV text file: invalid UTF-8 at byte {error.start}"
            ) from None
    elif hasattr(source, "read"):
        return _decode(source.read())
    else:
        raise TypeError(f"read_csv expects text, bytes or a file-like object, not {type(source)}")
    if text.startswith("\ufeff"):
        text = text[1:]
    if "\x00" in text:
        raise CsvFormatError("not a CSV text file: it contains NUL bytes (binary data?)")
    return text


def _csv_rows(lines: list[str], first_line_number: int) -> list[list[str]]:
    """csv.reader over lines; its own errors (e.g. a field over its size limit) say the line."""
    reader = csv.reader(lines)
    try:
        return list(reader)
    except csv.Error as error:
        line = first_line_number + reader.line_num - 1
        raise CsvFormatError(f"line {line}: {error}") from None


def _parse_header(first_line: str) -> list[str]:
    names = [name.strip() for name in _csv_rows([first_line], 1)[0]]
    if not any(names):
        raise CsvFormatError("line 1: the header row is empty")
    if len(names) == 1 and ";" in first_line:
        raise CsvFormatError("line 1: the header has no commas but ';': use comma separators")
    try:
        [float(name) for name in names]
    except ValueError:
        pass
    else:
        raise CsvFormatError(
            f"line 1 is not a header (it looks like data: {_preview(first_line)}); the first "
            f"line must name the columns {', '.join(REQUIRED_COLUMNS)}, …"
        )
    for index, name in enumerate(names):
        if not name:
            raise CsvFormatError(f"line 1: column {index + 1} has an empty name")
    seen: set[str] = set()
    for name in names:
        if name in seen:
            raise CsvFormatError(f"line 1: column {name!r} appears twice")
        seen.add(name)
    missing = [name for name in REQUIRED_COLUMNS if name not in seen]
    if missing:
        raise CsvFormatError(
            f"line 1: missing required column{'s' if len(missing) > 1 else ''} "
            f"{', '.join(missing)} (header: {_preview(first_line)})"
        )
    for group in OPTIONAL_GROUPS:
        present = [name for name in group if name in seen]
        if present and len(present) != len(group):
            absent = [name for name in group if name not in seen]
            raise CsvFormatError(
                f"line 1: incomplete column group {', '.join(group)}: {', '.join(absent)} missing"
            )
    return names


def _to_float(rows: list[list[str]], names: Sequence[str], has_underscore: bool) -> Array:
    """Vectorised conversion, with a cell-by-cell search for a clear error when it fails.

    ``has_underscore``: the data contain "_", which float() would accept ("1_000") but the
    format does not, so the slow search runs to report it.
    """
    if not has_underscore:
        try:
            return np.array(rows, dtype=np.float64)  # float() per cell, in C
        except ValueError:
            pass
    for row_index, row in enumerate(rows):
        for column_index, cell in enumerate(row):
            stripped = cell.strip()
            problem = "empty cell" if not stripped else "non-numeric value " + _preview(cell)
            try:
                if "_" in stripped:
                    raise ValueError
                float(stripped)
            except ValueError:
                raise CsvFormatError(
                    f"line {_line_of(row_index)}, column {names[column_index]!r}: {problem}"
                ) from None
    raise AssertionError("unreachable: conversion failed but every cell parses")


def _check_finite(
    values: Array, names: Sequence[str], columns: Sequence[str], hint: str = ""
) -> None:
    for name in columns:
        column = values[:, names.index(name)]
        bad = np.flatnonzero(~np.isfinite(column))
        if bad.size:
            row = int(bad[0])
            raise CsvFormatError(
                f"line {_line_of(row)}, column {name!r}: {float(column[row])!r} in a required "
                f"column (values must be finite{hint})"
            )


def _check_no_infinity(values: Array, names: Sequence[str]) -> None:
    bad_rows, bad_columns = np.nonzero(np.isinf(values))
    if bad_rows.size:
        row, column = int(bad_rows[0]), int(bad_columns[0])
        raise CsvFormatError(
            f"line {_line_of(row)}, column {names[column]!r}: {float(values[row, column])!r} "
            f"(infinite values are not allowed; use nan for missing)"
        )


def _first_not_increasing(t: Array) -> int | None:
    """Index of the first sample whose t is not above its predecessor's, if any."""
    bad = np.flatnonzero(~(np.diff(t) > 0.0))
    return int(bad[0]) + 1 if bad.size else None


def _group(values: Array, names: Sequence[str], columns: Sequence[str]) -> Array | None:
    if columns[0] not in names:
        return None
    block = values[:, [names.index(name) for name in columns]]
    return None if bool(np.all(np.isnan(block))) else np.ascontiguousarray(block)


def read_csv(source: Source) -> Recording:
    """Parse a canonical CSV (text, UTF-8 bytes, or a text/binary file-like object).

    A ``str`` is the CSV's content, not a path. Raises :class:`CsvFormatError` on bad input.
    ``metadata`` holds ``columns`` (as in the header) and ``ignored_columns`` (unknown ones).
    """
    text = _decode(source)
    if not text.strip():
        raise CsvFormatError("empty file: expected a header row and data rows")
    lines = text.splitlines()
    if len(lines) == 1 and text.strip().endswith(".csv") and "," not in text:
        raise CsvFormatError(
            f"got {_preview(text.strip())}, which looks like a path: pass the file's contents "
            "or an open file"
        )
    names = _parse_header(lines[0])
    while lines and not lines[-1].strip():
        lines.pop()  # trailing blank lines
    rows = _csv_rows(lines[1:], 2)
    if not rows:
        raise CsvFormatError("no data rows after the header")
    width = len(names)
    for row_index, row in enumerate(rows):
        if len(row) != width:
            what = "is empty" if not row else f"has {len(row)} fields"
            raise CsvFormatError(
                f"line {_line_of(row_index)} {what}, the header has {width} (ragged rows)"
            )
    values = _to_float(rows, names, has_underscore="_" in text[len(lines[0]) :])
    _check_no_infinity(values, names)
    _check_finite(values, names, (TIME_COLUMN, *ACCELEROMETER_COLUMNS))
    gyroscope = values[:, [names.index(name) for name in GYROSCOPE_COLUMNS]]
    if not bool(np.all(np.isnan(gyroscope))):  # all NaN means a phone without a gyroscope
        _check_finite(values, names, GYROSCOPE_COLUMNS, _NO_GYROSCOPE_HINT)
    t = np.ascontiguousarray(values[:, names.index(TIME_COLUMN)])
    late = _first_not_increasing(t)
    if late is not None:
        raise CsvFormatError(
            f"line {_line_of(late)}, column 't': {float(t[late])!r} after "
            f"{float(t[late - 1])!r} (t must be strictly increasing)"
        )
    samples = Samples.create(
        t=t,
        accelerometer=np.ascontiguousarray(
            values[:, [names.index(name) for name in ACCELEROMETER_COLUMNS]]
        ),
        gyroscope=np.ascontiguousarray(gyroscope),
        os_orientation=_group(values, names, OS_ORIENTATION_COLUMNS),
        linear_acceleration=_group(values, names, LINEAR_ACCELERATION_COLUMNS),
    )
    truth = Truth(
        position=_group(values, names, POSITION_COLUMNS),
        orientation=_group(values, names, ORIENTATION_COLUMNS),
    )
    metadata: dict[str, object] = {
        "columns": list(names),
        "ignored_columns": [name for name in names if name not in KNOWN_COLUMNS],
    }
    return Recording(samples=samples, truth=truth, metadata=metadata)


def _has_data(block: Array | None) -> bool:
    return block is not None and not bool(np.all(np.isnan(block)))


def _format(value: float) -> str:
    """Shortest text that parses back to the same float64; ``nan`` for missing."""
    return "nan" if value != value else repr(value)


def write_csv(recording: Recording) -> str:
    """The canonical CSV text of a recording (``\\n`` line ends, header first).

    Raises :class:`CsvFormatError` if the recording could not be read back (non-finite t or
    accelerometer, t not strictly increasing, a gyroscope partly NaN, shapes that disagree).
    """
    samples, truth = recording.samples, recording.truth
    n = len(samples)
    names: list[str] = list(REQUIRED_COLUMNS)
    blocks: list[Array] = [
        samples.t.reshape(n, 1),
        samples.accelerometer,
        samples.gyroscope,
    ]
    for columns, block in (
        (POSITION_COLUMNS, truth.position),
        (ORIENTATION_COLUMNS, truth.orientation),
        (OS_ORIENTATION_COLUMNS, samples.os_orientation),
        (LINEAR_ACCELERATION_COLUMNS, samples.linear_acceleration),
    ):
        if block is not None and _has_data(block):
            if block.shape != (n, len(columns)):
                raise CsvFormatError(
                    f"cannot write {', '.join(columns)}: shape {block.shape}, expected "
                    f"{(n, len(columns))}"
                )
            names.extend(columns)
            blocks.append(block)
    table = np.concatenate([np.asarray(b, dtype=np.float64) for b in blocks], axis=1)
    _validate_for_writing(names, table)
    return _format_table(names, table)


def _validate_for_writing(names: Sequence[str], table: Array) -> None:
    """Refuse to write what read_csv would refuse to read."""
    if table.shape[0] == 0:
        raise CsvFormatError("cannot write a recording without samples")
    _check_no_infinity(table, names)
    _check_finite(table, names, (TIME_COLUMN, *ACCELEROMETER_COLUMNS))
    gyroscope = table[:, [names.index(name) for name in GYROSCOPE_COLUMNS]]
    if not bool(np.all(np.isnan(gyroscope))):
        _check_finite(table, names, GYROSCOPE_COLUMNS, _NO_GYROSCOPE_HINT)
    t = table[:, 0]
    late = _first_not_increasing(t)
    if late is not None:
        raise CsvFormatError(
            f"sample {late}: t = {float(t[late])!r} after {float(t[late - 1])!r} "
            "(t must be strictly increasing)"
        )


def _format_table(names: Sequence[str], table: Array) -> str:
    out = io.StringIO()
    out.write(",".join(names))
    out.write("\n")
    for row in table.tolist():
        out.write(",".join([_format(value) for value in row]))
        out.write("\n")
    return out.getvalue()
