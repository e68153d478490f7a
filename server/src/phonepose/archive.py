"""The trial archive: the only code that touches recordings.

Layout, one folder per trial under the recordings directory::

    <recordings>/<trial_id>/meta.json      metadata, replaced atomically (write, fsync, rename)
    <recordings>/<trial_id>/samples.jsonl  one accepted batch per line, appended and fsynced

A line of ``samples.jsonl`` is ``{"seq": n, "received_ms": epoch ms, "samples": [...]}`` with
the samples exactly as the phone sent them (after validation). A batch is on disk before the
phone is acknowledged, so an acknowledged sample survives a crash of the server.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from phonepose.canonical_csv import write_csv
from phonepose.core.quaternion import Array
from phonepose.core.samples import Recording, Samples, Truth

FORMAT_VERSION = 1
TRIAL_ID_PATTERN = re.compile(r"^[0-9]{8}-[0-9]{6}-[0-9a-f]{6}$")
META = "meta.json"
SAMPLES = "samples.jsonl"
TRUTH = "truth.json"  # ground truth of an imported recording, for evaluation only
IMPORT_BATCH = 60  # samples per stored batch when a CSV is imported


class ArchiveError(Exception):
    """Storage failed; the message is safe to show to a phone or a viewer."""


class TrialNotFound(ArchiveError):
    pass


def _now_ms() -> int:
    return int(time.time() * 1000)


def _write_atomically(path: Path, data: dict[str, Any]) -> None:
    temporary = path.with_name(path.name + ".tmp")
    with open(temporary, "w", encoding="utf-8") as handle:
        json.dump(data, handle, indent=2, sort_keys=True)
        handle.write("\n")
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(temporary, path)


def _fsync_directory(path: Path) -> None:
    descriptor = os.open(path, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


@dataclass
class TrialWriter:
    """An open trial: batches are appended durably, metadata kept current."""

    archive: Archive
    trial_id: str
    meta: dict[str, Any]
    _handle: Any = None

    @property
    def folder(self) -> Path:
        return self.archive.folder(self.trial_id)

    def append(self, seq: int, samples: list[dict[str, Any]], *, received_ms: int) -> None:
        """Write one batch and fsync it; raises ArchiveError if that fails."""
        line = json.dumps(
            {"seq": seq, "received_ms": received_ms, "samples": samples},
            separators=(",", ":"),
            allow_nan=False,
        )
        try:
            if self._handle is None:
                # Kept open for the trial's life and closed by close(): not a `with` block.
                self._handle = open(self.folder / SAMPLES, "a", encoding="utf-8")  # noqa: SIM115
            self._handle.write(line + "\n")
            self._handle.flush()
            os.fsync(self._handle.fileno())
        except OSError as error:
            raise ArchiveError(f"could not store the batch: {error.strerror}") from error
        self.meta["samples"] = int(self.meta.get("samples", 0)) + len(samples)
        self.meta["batches"] = int(self.meta.get("batches", 0)) + 1
        self.meta["last_seq"] = seq
        if self.meta.get("first_t") is None:
            self.meta["first_t"] = samples[0]["t"]
        self.meta["last_t"] = samples[-1]["t"]

    def update_meta(self, **fields: Any) -> None:
        self.meta.update(fields)
        self._save()

    def close(self, *, status: str = "complete", **fields: Any) -> dict[str, Any]:
        if self._handle is not None:
            self._handle.close()
            self._handle = None
        self.meta.update(fields)
        self.meta["status"] = status
        self.meta["stopped_ms"] = _now_ms()
        self._save()
        return dict(self.meta)

    def _save(self) -> None:
        try:
            _write_atomically(self.folder / META, self.meta)
        except OSError as error:
            raise ArchiveError(f"could not write the trial metadata: {error.strerror}") from error


class Archive:
    def __init__(self, root: Path) -> None:
        self.root = Path(root)

    def folder(self, trial_id: str) -> Path:
        """The folder of a trial; the id is checked so no request path reaches the disk."""
        if not TRIAL_ID_PATTERN.fullmatch(trial_id):
            raise TrialNotFound(f"{trial_id!r} is not a trial id")
        return self.root / trial_id

    def create(self, **meta: Any) -> TrialWriter:
        """Open a new trial with this metadata (phone, browser, tracker, kind, name…)."""
        started = _now_ms()
        stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime(started / 1000))
        trial_id = f"{stamp}-{secrets.token_hex(3)}"
        full = {
            "format_version": FORMAT_VERSION,
            "trial_id": trial_id,
            "status": "recording",
            "started_ms": started,
            "samples": 0,
            "batches": 0,
            "last_seq": -1,
            "first_t": None,
            "last_t": None,
            **meta,
        }
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            folder = self.folder(trial_id)
            folder.mkdir()
            _write_atomically(folder / META, full)
            (folder / SAMPLES).touch()
            _fsync_directory(folder)
        except OSError as error:
            raise ArchiveError(f"could not create the trial: {error.strerror}") from error
        return TrialWriter(self, trial_id, full)

    def meta(self, trial_id: str) -> dict[str, Any]:
        path = self.folder(trial_id) / META
        try:
            with open(path, encoding="utf-8") as handle:
                data: dict[str, Any] = json.load(handle)
        except FileNotFoundError:
            raise TrialNotFound(f"no trial {trial_id}") from None
        return data

    def trials(self) -> list[dict[str, Any]]:
        """Every trial's metadata, newest first."""
        if not self.root.is_dir():
            return []
        out = []
        for folder in self.root.iterdir():
            if TRIAL_ID_PATTERN.fullmatch(folder.name) and (folder / META).is_file():
                out.append(self.meta(folder.name))
        return sorted(out, key=lambda m: m["trial_id"], reverse=True)

    def batches(self, trial_id: str) -> Iterator[dict[str, Any]]:
        """The stored batches in order; a torn last line (a crash mid-write) is skipped."""
        path = self.folder(trial_id) / SAMPLES
        if not path.exists():
            raise TrialNotFound(f"no trial {trial_id}")
        with open(path, encoding="utf-8") as handle:
            for line in handle:
                if not line.endswith("\n"):
                    break
                yield json.loads(line)

    def samples(self, trial_id: str) -> list[dict[str, Any]]:
        return [sample for batch in self.batches(trial_id) for sample in batch["samples"]]

    def raw_path(self, trial_id: str) -> Path:
        self.meta(trial_id)
        return self.folder(trial_id) / SAMPLES

    # -- the canonical CSV ---------------------------------------------------------------

    def recording(self, trial_id: str) -> Recording:
        """A stored trial as the tracker core sees it (NaN where the phone sent null)."""
        rows = self.samples(trial_id)
        nan3, nan4 = [np.nan] * 3, [np.nan] * 4

        def column(key: str, empty: list[float]) -> Array:
            return np.array([row.get(key) or empty for row in rows], dtype=np.float64)

        t = np.array([row["t"] for row in rows], dtype=np.float64)
        samples = Samples.create(
            t=t,
            accelerometer=column("a", nan3).reshape(-1, 3),
            gyroscope=column("w", nan3).reshape(-1, 3),
            os_orientation=column("q", nan4).reshape(-1, 4),
            linear_acceleration=column("la", nan3).reshape(-1, 3),
        )
        truth = Truth()
        path = self.folder(trial_id) / TRUTH
        if path.is_file():
            with open(path, encoding="utf-8") as handle:
                stored = json.load(handle)
            position = stored.get("position_m")
            orientation = stored.get("orientation")
            truth = Truth(
                position=None if position is None else np.array(position, dtype=np.float64),
                orientation=None if orientation is None else np.array(orientation, np.float64),
            )
        return Recording(samples=samples, truth=truth, metadata=self.meta(trial_id))

    def export_csv(self, trial_id: str) -> str:
        """The trial in the canonical CSV (its time origin moved to the first sample)."""
        recording = self.recording(trial_id)
        samples = recording.samples
        if len(samples) == 0:
            raise ArchiveError(f"trial {trial_id} has no samples to export")
        shifted = Samples(
            samples.t - samples.t[0],
            samples.accelerometer,
            samples.gyroscope,
            samples.os_orientation,
            samples.linear_acceleration,
        )
        return write_csv(Recording(samples=shifted, truth=recording.truth))

    def import_recording(self, recording: Recording, **meta: Any) -> str:
        """Store a recording (a canonical CSV read by the caller) as a new trial; its id."""
        samples = recording.samples
        writer = self.create(kind="import", **meta)
        rows: list[dict[str, Any]] = []
        for k in range(len(samples)):
            row: dict[str, Any] = {
                "t": float(samples.t[k]),
                "a": [float(v) for v in samples.accelerometer[k]],
            }
            for key, block in (
                ("la", samples.linear_acceleration),
                ("w", samples.gyroscope),
                ("q", samples.os_orientation),
            ):
                if np.all(np.isfinite(block[k])):
                    row[key] = [float(v) for v in block[k]]
            rows.append(row)
        for seq, start in enumerate(range(0, len(rows), IMPORT_BATCH)):
            writer.append(
                seq, rows[start : start + IMPORT_BATCH], received_ms=writer.meta["started_ms"]
            )
        truth: dict[str, Any] = {}
        if recording.truth.position is not None:
            truth["position_m"] = recording.truth.position.tolist()
        if recording.truth.orientation is not None:
            truth["orientation"] = recording.truth.orientation.tolist()
        first = float(samples.t[0]) if len(samples) else 0.0
        last = float(samples.t[-1]) if len(samples) else 0.0
        writer.close(status="complete", duration_s=last - first, has_truth=bool(truth))
        if truth:
            with open(writer.folder / TRUTH, "w", encoding="utf-8") as handle:
                json.dump(truth, handle)
        return writer.trial_id
