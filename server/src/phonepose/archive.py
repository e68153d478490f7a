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

FORMAT_VERSION = 1
TRIAL_ID_PATTERN = re.compile(r"^[0-9]{8}-[0-9]{6}-[0-9a-f]{6}$")
META = "meta.json"
SAMPLES = "samples.jsonl"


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
