"""Delimited text tables as the apps write them: the separator (comma, tab or semicolon) and
the decimal mark (point or comma) found from the text, quoted headers, ``NaN`` or empty cells
for missing values. Numbers such as ``9.927505646E0`` read as floats.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass

import numpy as np

from phonepose.core.quaternion import Array
from phonepose.importers.common import ImportRefused

MAX_FIELD = 1 << 16  # characters in one cell, at most


@dataclass(frozen=True)
class Table:
    file: str
    names: list[str]  # header cells, stripped
    values: Array  # (rows, columns) float64, NaN where a cell is missing
    separator: str
    decimal_comma: bool
    first_column: list[str]  # the first column's cells as written (exact integer times)

    def column(self, index: int) -> Array:
        return np.ascontiguousarray(self.values[:, index])


def decode(data: bytes, file: str) -> str:
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as error:
        raise ImportRefused(f"{file} is not UTF-8 text (byte {error.start})") from None
    if "\x00" in text:
        raise ImportRefused(f"{file} is not a text file (it holds NUL bytes)")
    return text


def header_line(text: str) -> str:
    return text.split("\n", 1)[0].rstrip("\r")


def separator_of(header: str) -> str:
    """Tab or semicolon when the header has one (they never appear in a column name)."""
    if "\t" in header:
        return "\t"
    if ";" in header:
        return ";"
    return ","


def _number(cell: str, decimal_comma: bool) -> float:
    cell = cell.strip()
    if not cell:
        return float("nan")
    if decimal_comma:
        cell = cell.replace(",", ".")
    if "_" in cell:
        raise ValueError(cell)
    return float(cell)


def read_table(data: bytes, file: str) -> Table:
    """A header row and numeric rows; raises :class:`ImportRefused` on anything else."""
    text = decode(data, file)
    lines = [line for line in text.splitlines() if line.strip()]
    if not lines:
        raise ImportRefused(f"{file} is empty")
    separator = separator_of(lines[0])
    reader = csv.reader(lines, delimiter=separator)
    previous = csv.field_size_limit(MAX_FIELD)
    try:
        rows = list(reader)
    except csv.Error as error:
        raise ImportRefused(f"{file}, line {reader.line_num}: {error}") from None
    finally:
        csv.field_size_limit(previous)
    names = [name.strip().strip('"').strip() for name in rows[0]]
    body = rows[1:]
    decimal_comma = separator != "," and any("," in cell for row in body[:50] for cell in row)
    width = len(names)
    values = np.full((len(body), width), np.nan)
    for row_index, row in enumerate(body):
        if len(row) != width:
            raise ImportRefused(
                f"{file}, line {row_index + 2}: {len(row)} fields, the header has {width}"
            )
        try:
            values[row_index] = [_number(cell, decimal_comma) for cell in row]
        except ValueError:
            raise ImportRefused(
                f"{file}, line {row_index + 2}: a value that is not a number"
            ) from None
    values[np.isinf(values)] = np.nan
    first = [row[0].strip() for row in body] if width else []
    return Table(file, names, values, separator, decimal_comma, first)
