"""Read what other apps export, beside the canonical CSV reader: one importer per format.

| format | what comes in | module |
|---|---|---|
| ``phyphox`` | a zip or CSV, one export or a single-sensor pair | ``phyphox`` |
| ``sensor-logger`` | a Sensor Logger zip of CSVs | ``sensor_logger`` |
| ``phonepose`` | this project's own trial ZIP (``GET /api/trials/{id}/trial.zip``) | here |
| ``canonical`` | the canonical CSV | ``phonepose.canonical_csv`` |

The format is found from the content (a zip's magic bytes, its files' headers, a CSV's first
line), never from a file name. :func:`read_export` takes one or more inputs as bytes and gives
an :class:`Imported` (the recording on one time base, canonical signs and units, and what the
export said about itself) or raises :class:`ImportRefused` with one sentence. Zips are read in
memory with limits (``zipped``); nothing here opens a file.
"""

from __future__ import annotations

import json
import posixpath
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from phonepose.canonical_csv import CsvFormatError, read_csv
from phonepose.core.orientation import q_reference_of
from phonepose.importers import phyphox, sensor_logger
from phonepose.importers.common import Imported, ImportRefused
from phonepose.importers.tables import header_line
from phonepose.importers.zipped import MAX_NESTED, Entries, is_zip, read_zip

FORMATS = ("auto", "phyphox", "sensor-logger", "phonepose", "canonical")
CANONICAL_START = ("t", "ax")  # what no app's header begins with
_LISTED = 6  # file names listed in a refusal

__all__ = ["FORMATS", "ImportRefused", "Imported", "Input", "read_export"]


@dataclass(frozen=True)
class Input:
    """One file given to an import: its bytes and, when known, its name (for the trial's
    name and for messages only: the format never depends on it)."""

    data: bytes
    name: str = ""

    @property
    def stem(self) -> str:
        base = posixpath.basename(self.name.replace("\\", "/"))
        for suffix in (".zip", ".csv"):
            if base.lower().endswith(suffix):
                return base[: -len(suffix)]
        return base


def _head(data: bytes) -> str:
    return header_line(data[:4096].decode("utf-8-sig", "replace"))


def _zip_format(entries: Entries) -> str | None:
    names = {posixpath.basename(name).lower(): name for name in entries.files}
    if "trial.csv" in names and "meta.json" in names:
        return "phonepose"
    heads = [_head(data) for name, data in entries.files.items() if name.lower().endswith(".csv")]
    if any(sensor_logger.looks_like(head) for head in heads):
        return "sensor-logger"
    if any(phyphox.looks_like(head) for head in heads):
        return "phyphox"
    return None


def _csv_format(data: bytes) -> str | None:
    head = _head(data)
    if sensor_logger.looks_like(head):
        return "sensor-logger"
    if phyphox.looks_like(head):
        return "phyphox"
    names = [name.strip() for name in head.split(",")]
    if tuple(names[: len(CANONICAL_START)]) == CANONICAL_START or "t" in names:
        return "canonical"
    return None


def _unzipped(item: Input) -> list[tuple[Input, Entries]]:
    """A zip's entries; a zip of exports (each a zip) gives each of them."""
    what = repr(item.name) if item.name else "the zip"
    entries = read_zip(item.data, what=what)
    inner = [name for name, data in entries.files.items() if is_zip(data)]
    if not inner:
        return [(item, entries)]
    if len(inner) > MAX_NESTED:
        raise ImportRefused(f"{what} holds {len(inner)} zips (at most {MAX_NESTED} exports)")
    out = []
    for name in inner:
        nested = Input(entries.files[name], name)
        found = read_zip(nested.data, what=repr(name))
        if any(is_zip(data) for data in found.files.values()):
            raise ImportRefused(f"{what}: {name!r} holds zips again (one level only)")
        out.append((nested, found))
    return out


def _listing(entries: Entries) -> str:
    names = sorted(entries.files)
    shown = ", ".join(names[:_LISTED]) + (", …" if len(names) > _LISTED else "")
    return shown or "nothing"


def _phonepose(item: Input, entries: Entries) -> Imported:
    names = {posixpath.basename(name).lower(): name for name in entries.files}
    try:
        recording = read_csv(entries.files[names["trial.csv"]])
    except CsvFormatError as error:
        raise ImportRefused(f"{names['trial.csv']}: {error}") from None
    try:
        meta = json.loads(entries.files[names["meta.json"]])
    except ValueError:
        meta = {}
    meta = meta if isinstance(meta, dict) else {}
    trial_id = str(meta.get("trial_id", ""))[:64]
    name = meta.get("name")
    return Imported(
        recording=recording,
        format="phonepose",
        name=name if isinstance(name, str) and name else item.stem,
        app="phonepose",
        device=(str(meta.get("label") or meta.get("phone_id") or "")[:120] or None),
        start_ms=meta.get("started_ms") if isinstance(meta.get("started_ms"), int) else None,
        files=[names["trial.csv"], names["meta.json"]],
        sensors=["accelerometer", "gyroscope"]
        if recording.samples.has_gyroscope
        else ["accelerometer"],
        notes=[f"from trial {trial_id}"] if trial_id else [],
        time_base="as recorded (the trial's canonical CSV)",
        q_reference=q_reference_of(meta),
    )


def _canonical(item: Input) -> Imported:
    try:
        recording = read_csv(item.data)
    except CsvFormatError as error:
        raise ImportRefused(str(error)) from None
    samples = recording.samples
    sensors = ["accelerometer"] + (["gyroscope"] if samples.has_gyroscope else [])
    notes = []
    if bool(np.any(np.isfinite(samples.os_orientation[:, 0]))):
        sensors.append("orientation")
        notes.append(
            "os_q is the OS's orientation; the canonical CSV does not say whether its yaw is "
            "north-referenced (absolute) or arbitrary (relative): not stated"
        )
    return Imported(
        recording=recording,
        format="canonical",
        name="",
        files=[item.name] if item.name else [],
        sensors=sensors,
        notes=notes,
        time_base="as written",
    )


def _detected(items: Sequence[Input]) -> list[tuple[str, Input, Entries | None]]:
    found: list[tuple[str, Input, Entries | None]] = []
    for item in items:
        label = repr(item.name) if item.name else "the file"
        if is_zip(item.data):
            for export, entries in _unzipped(item):
                if entries.skipped:
                    raise ImportRefused(
                        f"{label} has entries with a path outside it "
                        f"({entries.skipped[0][:60]!r}): import the export as the app wrote it"
                    )
                kind = _zip_format(entries)
                if kind is None:
                    raise ImportRefused(
                        f"{label} is a zip of something else ({_listing(entries)}): import a "
                        "phyphox or Sensor Logger export zip, a trial ZIP of this project or "
                        "a canonical CSV"
                    )
                found.append((kind, export, entries))
            continue
        kind = _csv_format(item.data)
        if kind is None:
            # Not an app's header: the canonical reader says best what a CSV lacks.
            try:
                read_csv(item.data)
            except CsvFormatError as error:
                raise ImportRefused(
                    f"{label} is not a phyphox or Sensor Logger export, nor a canonical CSV: "
                    f"{error}"
                ) from None
            kind = "canonical"
        found.append((kind, item, None))
    return found


def read_export(items: Sequence[Input], *, format: str = "auto") -> Imported:
    """Read one export (or a phyphox pair) into one recording; see the module's docstring."""
    return _read(items, format)


def _read(items: Sequence[Input], format: str) -> Imported:
    if format not in FORMATS:
        raise ImportRefused(f"unknown format {format!r}; known: {', '.join(FORMATS)}")
    if not items or not any(item.data.strip() for item in items):
        raise ImportRefused("nothing to import: the file is empty")
    found = _detected(items)
    kinds = {kind for kind, _, _ in found}
    if format != "auto" and kinds != {format}:
        raise ImportRefused(
            f"this is {' and '.join(sorted(kinds))}, not {format}: "
            "use --format auto or the export's own format"
        )
    if len(kinds) > 1:
        raise ImportRefused(f"these files are of different formats ({', '.join(sorted(kinds))})")
    kind = kinds.pop()
    if kind != "phyphox" and len(found) > 1:
        raise ImportRefused(f"{len(found)} {kind} files: import one at a time")
    first_kind, item, entries = found[0]
    if kind == "phyphox":
        exports = [
            phyphox.Export(
                export.stem,
                entries.files if entries is not None else {export.name or "data.csv": export.data},
                entries.skipped if entries is not None else [],
            )
            for _, export, entries in found
        ]
        return phyphox.read(exports)
    if kind == "sensor-logger":
        if entries is None:
            raise ImportRefused(
                "a single Sensor Logger CSV cannot be told apart (Accelerometer, Gyroscope and "
                "Gravity share one header): import the whole export zip"
            )
        return sensor_logger.read(entries, item.stem)
    if kind == "phonepose":
        assert entries is not None
        return _phonepose(item, entries)
    assert first_kind == "canonical"
    return _canonical(item)
