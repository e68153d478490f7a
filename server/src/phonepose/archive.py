"""The trial archive: the only code that touches recordings.

Layout under the recordings directory (format 2)::

    <trial_id>/meta.json                     metadata, replaced atomically (write, fsync, rename)
    <trial_id>/samples.jsonl                 one accepted batch per line, appended and fsynced
    <trial_id>/truth.json                    ground truth of an imported recording (evaluation)
    <trial_id>/results/<tracker>@<ver>.json  a tracker's stored output (a "run")
    <trial_id>/samples.dropped.<ms>          bytes cut off a damaged samples file (kept, not lost)
    calibrations/<calibration_id>.json       an accelerometer calibration (CalibrationSummary)
    calibrations/current.json                device_id → its current calibration_id
    index.sqlite3                            the SQLite index (WAL): a cache, rebuilt from the above

A line of ``samples.jsonl`` is ``{"seq": n, "received_ms": epoch ms, "samples": [...]}`` with
the samples exactly as the phone sent them (after validation); ``seq`` counts 0, 1, 2, … and
sample times increase strictly. A batch is on disk (fsync) before :meth:`TrialWriter.append`
returns, and the phone is acknowledged only after that, so an acknowledged sample survives a
crash of the server. A failed append is cut off again, so the file never holds half a batch
that a later batch is glued to.

Start-up (:meth:`Archive.open`): every trial is migrated to the current format, a trial still
"recording" (the server died) has its samples file checked, a torn or damaged tail cut off into
``samples.dropped.<ms>`` and reported in ``meta.recovered``, and is marked "interrupted"; the
index is brought in line with the folders. An interrupted trial can be replayed, exported, and
reopened (:meth:`Archive.reopen`) when its phone comes back.

Format versions: 1 (the walking skeleton) had no ``created_ms``, imports as ``kind: "import"``,
no ``truth``/``tags``/``calibration_id``/``hidden_intervals``/``bytes``. :func:`migrate` turns
a format-1 meta into format 2; it runs on open and whenever a meta is read.
"""

from __future__ import annotations

import calendar
import contextlib
import ctypes
import ctypes.util
import errno
import io
import json
import logging
import os
import re
import secrets
import shutil
import sqlite3
import sys
import threading
import time
import zipfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import orjson

from phonepose.archive_index import Index, Query, json_safe
from phonepose.canonical_csv import write_csv
from phonepose.core.quaternion import Array
from phonepose.core.samples import Recording, Samples, Truth

log = logging.getLogger("phonepose.archive")

FORMAT_VERSION = 2
TRIAL_ID_PATTERN = re.compile(r"^[0-9]{8}-[0-9]{6}-[0-9a-f]{6}$")
CALIBRATION_ID_PATTERN = re.compile(r"^cal-[0-9]{8}-[0-9]{6}-[0-9a-f]{6}$")
RESULT_PART_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")  # tracker and version
DEVICE_ID_MAX = 200  # characters
META = "meta.json"
SAMPLES = "samples.jsonl"
TRUTH = "truth.json"  # ground truth of an imported recording, for evaluation only
RESULTS = "results"
DROPPED_PREFIX = "samples.dropped."
CALIBRATIONS = "calibrations"
CURRENT = "current.json"
INDEX = "index.sqlite3"
IMPORT_BATCH = 60  # samples per stored batch when a CSV is imported
ID_ATTEMPTS = 20  # random suffixes tried before a new trial gives up
STATUSES = ("recording", "complete", "interrupted", "imported")
KINDS = ("trial", "calibration", "measure")

# Every TrialMeta key with the value a trial has when nobody said otherwise.
META_DEFAULTS: dict[str, Any] = {
    "name": "",
    "kind": "trial",
    "phone_id": None,
    "label": "",
    "user_agent": "",
    "tracker": None,
    "samples": 0,
    "batches": 0,
    "last_seq": -1,
    "first_t": None,
    "last_t": None,
    "duration_s": 0.0,
    "truth": None,
    "calibration_id": None,
    "hidden_intervals": [],
    "tags": [],
}


class ArchiveError(Exception):
    """Storage failed; the message is safe to show to a phone or a viewer."""


class TrialNotFound(ArchiveError):
    pass


class CalibrationNotFound(ArchiveError):
    pass


class TrialBusy(ArchiveError):
    """The trial is being recorded: it cannot be deleted or reopened twice."""


def _now_ms() -> int:
    return int(time.time() * 1000)


def _stamp(ms: int) -> str:
    return time.strftime("%Y%m%d-%H%M%S", time.gmtime(ms / 1000))


def _storage_message(what: str, error: OSError) -> str:
    """A plain sentence for a phone or viewer: what failed and the likely reason."""
    reason = error.strerror or str(error)
    if error.errno in (errno.ENOSPC, errno.EDQUOT):
        hint = "the server's disk is full"
    elif error.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        hint = "the server's recordings folder is not writable"
    else:
        hint = "the server could not write to its recordings folder"
    return f"{what}: {reason} ({hint}); nothing already stored was changed"


def _write_atomically(path: Path, data: dict[str, Any]) -> None:
    """Write JSON beside ``path``, fsync, rename over it: readers see the old or the new file.
    Non-finite numbers are written as null (JSON has none)."""
    temporary = path.with_name(f"{path.name}.{secrets.token_hex(4)}.tmp")  # one per writer
    text = json.dumps(json_safe(data), indent=2, sort_keys=True, allow_nan=False)
    try:
        with open(temporary, "w", encoding="utf-8") as handle:
            handle.write(text)
            handle.write("\n")
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    except BaseException:
        with contextlib.suppress(OSError):
            temporary.unlink()
        raise


def _read_json(path: Path) -> dict[str, Any]:
    with open(path, encoding="utf-8") as handle:
        data: dict[str, Any] = json.load(handle)
    return data


def _fsync_directory(path: Path) -> None:
    descriptor = os.open(path, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


def _write_all(descriptor: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        written = os.write(descriptor, view)
        view = view[written:]


def migrate(meta: dict[str, Any], *, has_truth_file: bool = False) -> bool:
    """Bring a meta to :data:`FORMAT_VERSION` in place; True if anything changed."""
    version = int(meta.get("format_version") or 1)
    if version >= FORMAT_VERSION:
        return False
    if version == 1:
        # 1 → 2: TrialMeta keys; imports become status "imported" of kind "trial".
        trial_id = str(meta.get("trial_id", ""))
        if "created_ms" not in meta:
            started = meta.get("started_ms")
            if started is None and TRIAL_ID_PATTERN.fullmatch(trial_id):
                started = 1000 * calendar.timegm(time.strptime(trial_id[:15], "%Y%m%d-%H%M%S"))
            meta["created_ms"] = int(started or 0)
        if meta.get("kind") == "import":
            meta["kind"] = "trial"
            if meta.get("status") == "complete":
                meta["status"] = "imported"
        if "truth" not in meta:
            meta["truth"] = {"kind": "trajectory"} if has_truth_file else None
        meta.pop("has_truth", None)
        for key, value in META_DEFAULTS.items():
            meta.setdefault(key, value if not isinstance(value, list) else [])
        meta["migrated_from"] = 1
        meta["format_version"] = 2
    return True


@dataclass(frozen=True)
class Scan:
    """What a check of a samples file found: the good prefix and what follows it."""

    good_bytes: int
    total_bytes: int
    batches: int
    samples: int
    last_seq: int
    first_t: float | None
    last_t: float | None
    problem: str | None  # why the rest was not kept; None: the whole file is good


def scan_samples(path: Path, *, first_seq: int | None = None) -> Scan:
    """Read a samples file record by record; stop at the first record that is not a whole,
    well-formed batch following the one before it (torn line, bad JSON, seq gap, time going
    back). ``first_seq`` is the seq the first record must have (None: any)."""
    good = batches = samples = 0
    last_seq = -1 if first_seq is None else first_seq - 1
    first_t: float | None = None
    last_t: float | None = None
    problem: str | None = None
    with open(path, "rb") as handle:
        data = handle.read()
    position = 0
    while position < len(data):
        end = data.find(b"\n", position)
        if end < 0:
            problem = f"the last record is torn ({len(data) - position} bytes without a newline)"
            break
        line = data[position:end]
        record: Any = None
        with contextlib.suppress(ValueError):
            record = json.loads(line)
        reason = _bad_record(record, last_seq, last_t, any_seq=batches == 0 and first_seq is None)
        if reason is not None:
            problem = f"record {batches + 1} (byte {position}) {reason}"
            break
        batch = record["samples"]
        if first_t is None:
            first_t = float(batch[0]["t"])
        last_t = float(batch[-1]["t"])
        last_seq = int(record["seq"])
        batches += 1
        samples += len(batch)
        position = good = end + 1
    return Scan(good, len(data), batches, samples, last_seq, first_t, last_t, problem)


def _bad_record(record: Any, last_seq: int, last_t: float | None, *, any_seq: bool) -> str | None:
    if not isinstance(record, dict):
        return "is not a JSON object"
    seq = record.get("seq")
    if not isinstance(seq, int) or isinstance(seq, bool) or seq < 0:
        return "has no seq"
    if not any_seq and seq != last_seq + 1:
        return f"has seq {seq} after {last_seq}"
    batch = record.get("samples")
    if not isinstance(batch, list) or not batch:
        return "has no samples"
    previous = last_t
    for sample in batch:
        if not isinstance(sample, dict):
            return "has a sample that is not an object"
        t = sample.get("t")
        if not isinstance(t, int | float) or isinstance(t, bool):
            return "has a sample without a time"
        if previous is not None and t <= previous:
            return f"has a sample at t={t} s, not after t={previous} s"
        accelerometer = sample.get("a")
        if not isinstance(accelerometer, list) or len(accelerometer) != 3:
            return "has a sample without an accelerometer reading"
        previous = float(t)
    return None


class TrialWriter:
    """An open trial: batches are appended durably, metadata kept current."""

    def __init__(self, archive: Archive, trial_id: str, meta: dict[str, Any], size: int) -> None:
        self.archive = archive
        self.trial_id = trial_id
        self.meta = meta
        self._size = size  # bytes of whole batches in the samples file
        self._descriptor: int | None = None
        self._device: int | None = None  # the file system of the samples file, once opened
        self._closed = False
        self._broken: str | None = None  # set when a failed append could not be cut off
        # Batches accepted with sync=False and not yet written: (line, seq, samples, last_t
        # before the batch). The event loop adds to it; sync(), on a storage thread, writes.
        self._pending: list[tuple[bytes, int, int, float | None]] = []
        self._lock = threading.Lock()

    @property
    def folder(self) -> Path:
        return self.archive.folder(self.trial_id)

    @property
    def next_seq(self) -> int:
        """The seq the next batch must have."""
        return int(self.meta["last_seq"]) + 1

    @property
    def last_t(self) -> float | None:
        """Time of the last stored sample (s, the phone's clock), None before the first."""
        value = self.meta.get("last_t")
        return None if value is None else float(value)

    @property
    def samples(self) -> int:
        return int(self.meta["samples"])

    @property
    def closed(self) -> bool:
        return self._closed

    def append(
        self, seq: int, samples: list[dict[str, Any]], *, received_ms: int, sync: bool = True
    ) -> None:
        """Write one batch and fsync it; raises ArchiveError if that fails (then nothing of
        this batch is in the file, and the batch may be sent again with the same seq).

        ``sync=False`` only queues the batch (the metadata counts it at once): a later
        :meth:`sync`, on a storage thread, writes every queued batch and fsyncs them together
        (the live path acknowledges them then: group commit), so the event loop never waits
        for the disk. If that write fails, the queued batches are dropped and the metadata
        goes back to the last batch in the file (:meth:`sync` says so)."""
        if self._closed:
            raise ArchiveError(f"trial {self.trial_id} is closed")
        if self._broken is not None:
            raise ArchiveError(self._broken)
        if seq != self.next_seq:
            raise ArchiveError(f"trial {self.trial_id} expects batch {self.next_seq}, not {seq}")
        if not samples:
            raise ArchiveError("a batch has at least one sample")
        last_t = self.last_t
        if last_t is not None and samples[0]["t"] <= last_t:
            raise ArchiveError(f"batch {seq} does not start after t={last_t} s")
        # The samples are validated (the protocol, the CSV reader): finite numbers. orjson
        # writes the same compact JSON as the standard encoder, several times faster.
        line = orjson.dumps({"seq": seq, "received_ms": received_ms, "samples": samples})
        if not sync:
            with self._lock:
                self._pending.append((line + b"\n", seq, len(samples), last_t))
                self._count(seq, samples)
            return
        self._write_pending()
        try:
            descriptor = self._samples_file()
            _write_all(descriptor, line + b"\n")
            os.fsync(descriptor)
        except OSError as error:
            self._cut_back()
            raise ArchiveError(_storage_message("could not store the batch", error)) from error
        self._size += len(line) + 1
        self._count(seq, samples)

    def _count(self, seq: int, samples: list[dict[str, Any]]) -> None:
        meta = self.meta
        meta["samples"] = int(meta["samples"]) + len(samples)
        meta["batches"] = int(meta["batches"]) + 1
        meta["last_seq"] = seq
        if meta.get("first_t") is None:
            meta["first_t"] = samples[0]["t"]
        meta["last_t"] = samples[-1]["t"]
        meta["duration_s"] = float(meta["last_t"]) - float(meta["first_t"])

    def _cut_back(self) -> None:
        """After a failed write: remove whatever part of the batch reached the file."""
        try:
            if self._descriptor is None:
                return
            if os.fstat(self._descriptor).st_size != self._size:
                os.ftruncate(self._descriptor, self._size)
                os.fsync(self._descriptor)
        except OSError as error:
            self._broken = _storage_message(
                f"trial {self.trial_id} cannot take more batches", error
            )
            log.error("%s", self._broken)

    def _abandon(self) -> None:
        """Close without writing anything (the trial is about to be removed)."""
        if self._descriptor is not None:
            with contextlib.suppress(OSError):
                os.close(self._descriptor)
            self._descriptor = None
        self._closed = True
        self.archive._forget(self)

    def update_meta(self, **fields: Any) -> None:
        """Change metadata fields and write meta.json atomically (and the index)."""
        for key in ("trial_id", "format_version"):
            if key in fields and fields[key] != self.meta.get(key):
                raise ValueError(f"{key} cannot change")
        self.meta.update(json_safe(fields))
        self._save()

    def _samples_file(self) -> int:
        """The samples file's descriptor, opened for appending on first use."""
        if self._descriptor is None:
            descriptor = os.open(
                self.folder / SAMPLES, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644
            )
            try:
                self._device = os.fstat(descriptor).st_dev
            except OSError:
                os.close(descriptor)
                raise
            self._descriptor = descriptor
        return self._descriptor

    def _write_pending(self) -> None:
        """Write the queued batches (in one write); ArchiveError if the disk refuses: then
        none of them is in the file, and the metadata is back at the last batch that is."""
        with self._lock:
            pending, self._pending = self._pending, []
        if not pending:
            return
        data = b"".join(line for line, _, _, _ in pending)
        try:
            _write_all(self._samples_file(), data)
        except OSError as error:
            self._cut_back()
            with self._lock:
                dropped = pending + self._pending  # and what came meanwhile: seqs follow on
                self._pending = []
                meta = self.meta
                meta["samples"] = int(meta["samples"]) - sum(n for _, _, n, _ in dropped)
                meta["batches"] = int(meta["batches"]) - len(dropped)
                meta["last_seq"] = dropped[0][1] - 1
                meta["last_t"] = dropped[0][3]
                if meta["last_t"] is None:
                    meta["first_t"] = None
                    meta["duration_s"] = 0.0
                else:
                    meta["duration_s"] = float(meta["last_t"]) - float(meta["first_t"])
            raise ArchiveError(
                _storage_message(f"could not store batch {dropped[0][1]} and later ones", error)
            ) from error
        self._size += len(data)

    def flush(self) -> None:
        """Write what is queued now (before reading the trial back while it is open)."""
        if not self._closed:
            self._write_pending()

    def sync(self) -> None:
        """Write the queued batches and fsync every batch written so far; ArchiveError if the
        disk refuses (a failed write drops the queued batches, which may be sent again; a
        failed fsync means the trial takes no more: what was acknowledged is safe)."""
        if self._closed:
            return
        self._write_pending()
        descriptor = self._descriptor
        if descriptor is None:
            return
        try:
            os.fsync(descriptor)
        except OSError as error:
            self._broken = _storage_message("could not store the batch", error)
            raise ArchiveError(self._broken) from error

    def _write_for_commit(self) -> int | None:
        """Write the queued batches (not fsynced); the file system they are on, None if the
        trial has no samples file or is closed (a close fsyncs its own)."""
        if self._closed:
            return None
        self._write_pending()
        return self._device if self._descriptor is not None else None

    def close(self, *, status: str = "complete", **fields: Any) -> dict[str, Any]:
        if status not in STATUSES:
            raise ValueError(f"unknown status {status!r}")
        with contextlib.suppress(ArchiveError):
            self._write_pending()  # (a failure put the metadata back at what the file holds)
        if self._descriptor is not None:
            with contextlib.suppress(OSError):
                os.fsync(self._descriptor)  # batches written without their own fsync
            with contextlib.suppress(OSError):
                os.close(self._descriptor)
            self._descriptor = None
        self._closed = True
        self.archive._forget(self)
        self.meta.update(json_safe(fields))
        self.meta["status"] = status
        self.meta["stopped_ms"] = _now_ms()
        self.meta["bytes"] = self._size
        self._save()
        return dict(self.meta)

    def _save(self) -> None:
        try:
            _write_atomically(self.folder / META, self.meta)
        except OSError as error:
            raise ArchiveError(
                _storage_message("could not write the trial metadata", error)
            ) from error
        self.archive._index_put(self.meta)


def _load_syncfs() -> Callable[[int], int] | None:
    """The C library's syncfs(2), where there is one (Linux)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        function = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True).syncfs
    except (OSError, AttributeError):
        return None
    function.argtypes = [ctypes.c_int]
    function.restype = ctypes.c_int
    return function


_SYNCFS = _load_syncfs()
COMMIT_MODES = ("filesystem", "file")


def commit_mode_available(mode: str) -> bool:
    """Can a commit round here make its batches durable the way ``mode`` says?"""
    if mode not in COMMIT_MODES:
        raise ValueError(f"unknown commit mode {mode!r}; known: {', '.join(COMMIT_MODES)}")
    return mode == "file" or _SYNCFS is not None


def _sync_filesystem(path: Path) -> None:
    """Every write on the file system that holds ``path`` made durable: syncfs(2)."""
    if _SYNCFS is None:
        raise OSError(errno.ENOSYS, "syncfs is not available here")
    descriptor = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        if _SYNCFS(descriptor) != 0:
            number = ctypes.get_errno()
            raise OSError(number, os.strerror(number))
    finally:
        os.close(descriptor)


def commit(archive: Archive, writers: list[TrialWriter], mode: str = "file") -> dict[int, str]:
    """On a storage thread: make the batches each writer queued durable; what failed (by
    writer id) and why.

    ``file``: each writer writes and fsyncs its own file. ``filesystem``: every writer writes,
    then one syncfs of the archive's file system makes them all durable at once (one journal
    commit for a hundred trials, where a hundred fsyncs each forced their own and their I/O
    completions took the cores from the trackers). A trial on another file system, or every
    trial when the syncfs fails or is not available here, is fsynced on its own, which also
    says whose batches are not safe."""
    problems: dict[int, str] = {}
    separately: list[TrialWriter] = []
    if mode == "filesystem" and _SYNCFS is not None:
        try:
            device = os.stat(archive.root).st_dev
        except OSError:
            device = None
        together: list[TrialWriter] = []
        for writer in writers:
            try:
                on = writer._write_for_commit()
            except ArchiveError as error:
                problems[id(writer)] = str(error)
                continue
            if on is not None:
                (together if on == device else separately).append(writer)
        if together:
            try:
                _sync_filesystem(archive.root)
            except OSError:
                separately += together
    else:
        separately = writers
    for writer in separately:
        try:
            writer.sync()
        except ArchiveError as error:
            problems[id(writer)] = str(error)
    return problems


class Archive:
    """The recordings folder. One per server; its methods may be called from any thread."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self._lock = threading.RLock()
        self._writers: dict[str, TrialWriter] = {}
        self._index: Index | None = None
        self._index_failed = False

    # -- paths ---------------------------------------------------------------------------

    def folder(self, trial_id: str) -> Path:
        """The folder of a trial; the id is checked so no request path reaches the disk."""
        if not isinstance(trial_id, str) or not TRIAL_ID_PATTERN.fullmatch(trial_id):
            raise TrialNotFound(f"{str(trial_id)[:40]!r} is not a trial id")
        return self.root / trial_id

    def _calibrations_folder(self) -> Path:
        return self.root / CALIBRATIONS

    def _trial_ids(self) -> list[str]:
        if not self.root.is_dir():
            return []
        return sorted(
            entry.name
            for entry in self.root.iterdir()
            if TRIAL_ID_PATTERN.fullmatch(entry.name) and (entry / META).is_file()
        )

    # -- the index -----------------------------------------------------------------------

    def _get_index(self) -> Index | None:
        """The index, opened (and rebuilt if new or unreadable) on first use; None if SQLite
        cannot work here (then listings read the folders)."""
        with self._lock:
            if self._index is not None or self._index_failed:
                return self._index
            path = self.root / INDEX
            try:
                self.root.mkdir(parents=True, exist_ok=True)
                fresh = not path.exists()
                try:
                    index = Index(path)
                except sqlite3.DatabaseError:
                    log.warning("the index %s is unreadable: rebuilding it", path)
                    for suffix in ("", "-wal", "-shm"):
                        with contextlib.suppress(FileNotFoundError):
                            os.replace(f"{path}{suffix}", f"{path}{suffix}.broken")
                    index, fresh = Index(path), True
            except (OSError, sqlite3.Error) as error:
                log.error("no trial index (%s): listings read the folders", error)
                self._index_failed = True
                return None
            self._index = index
            if fresh:
                self._rebuild(index)
            return index

    def _rebuild(self, index: Index) -> int:
        metas = []
        for trial_id in self._trial_ids():
            with contextlib.suppress(ArchiveError, ValueError):
                metas.append(self.meta(trial_id))
        return index.replace_all(metas)

    def _index_put(self, meta: dict[str, Any]) -> None:
        index = self._get_index()
        if index is None:
            return
        try:
            index.put(meta)
        except sqlite3.Error as error:
            # The trial folder is written; the index is only a cache and is rebuilt on start.
            log.error("could not index trial %s: %s", meta.get("trial_id"), error)

    def reindex(self) -> int:
        """Rebuild the index from the trial folders; the number of trials indexed."""
        index = self._get_index()
        if index is None:
            raise ArchiveError(f"cannot open the trial index in {self.root}")
        return self._rebuild(index)

    def close(self) -> None:
        with self._lock:
            if self._index is not None:
                self._index.close()
                self._index = None

    # -- start-up ------------------------------------------------------------------------

    def open(self) -> list[dict[str, Any]]:
        """Server start-up: migrate every trial, recover trials a crash left "recording"
        (marked "interrupted"), check samples files against their recorded length, and bring
        the index in line with the folders. Returns the metas of the trials it recovered."""
        try:
            self.root.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            log.error("%s", _storage_message(f"cannot create {self.root}", error))
            return []
        recovered: list[dict[str, Any]] = []
        metas: list[dict[str, Any]] = []
        for trial_id in self._trial_ids():
            if trial_id in self._writers:
                metas.append(self.meta(trial_id))
                continue
            try:
                meta = self.meta(trial_id)
                size = (self.folder(trial_id) / SAMPLES).stat().st_size
                if meta.get("status") == "recording":
                    meta = self._recover(trial_id, meta, status="interrupted")
                    recovered.append(meta)
                elif meta.get("bytes") is not None and meta["bytes"] != size:
                    meta = self._recover(trial_id, meta, status=str(meta["status"]))
                    recovered.append(meta)
            except (ArchiveError, OSError, ValueError) as error:
                log.error("trial %s cannot be read: %s", trial_id, error)
                continue
            metas.append(meta)
        index = self._get_index()
        if index is not None:
            try:
                index.replace_all(metas)
            except sqlite3.Error as error:
                log.error("could not index the trials: %s", error)
        for meta in recovered:
            log.warning(
                "trial %s recovered as %s: %s samples kept%s",
                meta["trial_id"],
                meta["status"],
                meta["samples"],
                f", {meta['recovered']['dropped_bytes']} bytes cut off"
                if meta.get("recovered", {}).get("dropped_bytes")
                else "",
            )
        return recovered

    def verify(self, trial_id: str) -> dict[str, Any]:
        """Check a closed trial's samples file record by record and repair it if needed."""
        with self._lock:
            if trial_id in self._writers:
                raise TrialBusy(f"trial {trial_id} is being recorded")
            meta = self.meta(trial_id)
            status = str(meta["status"])
            if status == "recording":
                status = "interrupted"
            return self._recover(trial_id, meta, status=status, strict=True)

    def _recover(
        self, trial_id: str, meta: dict[str, Any], *, status: str, strict: bool = False
    ) -> dict[str, Any]:
        """Counts from the samples file itself; a damaged tail moved aside and reported.
        A repair that fails is logged and leaves the files as they were (``strict``: raised)."""
        folder = self.folder(trial_id)
        path = folder / SAMPLES
        try:
            scan = scan_samples(path)
        except OSError as error:
            raise ArchiveError(f"trial {trial_id}: cannot read its samples: {error}") from error
        if scan.problem is not None:
            now = _now_ms()
            dropped = folder / f"{DROPPED_PREFIX}{now}"
            try:
                with open(path, "rb") as source:
                    source.seek(scan.good_bytes)
                    tail = source.read()
                with open(dropped, "wb") as handle:
                    handle.write(tail)
                    handle.flush()
                    os.fsync(handle.fileno())
                with open(path, "r+b") as handle:
                    handle.truncate(scan.good_bytes)
                    handle.flush()
                    os.fsync(handle.fileno())
                _fsync_directory(folder)
            except OSError as error:
                message = _storage_message(f"could not repair trial {trial_id}", error)
                if strict:
                    raise ArchiveError(message) from error
                log.error("%s", message)
                return meta
            meta["recovered"] = {
                "recovered_ms": now,
                "kept_batches": scan.batches,
                "kept_samples": scan.samples,
                "dropped_bytes": scan.total_bytes - scan.good_bytes,
                "dropped_file": dropped.name,
                "reason": scan.problem,
            }
        meta.update(
            samples=scan.samples,
            batches=scan.batches,
            last_seq=scan.last_seq,
            first_t=scan.first_t,
            last_t=scan.last_t,
            duration_s=(
                scan.last_t - scan.first_t
                if scan.first_t is not None and scan.last_t is not None
                else 0.0
            ),
            bytes=scan.good_bytes,
        )
        if status == "interrupted" and meta.get("status") == "recording":
            meta["interrupted_ms"] = _now_ms()
        meta["status"] = status
        try:
            _write_atomically(folder / META, meta)
        except OSError as error:
            message = _storage_message(f"could not write the metadata of {trial_id}", error)
            if strict:
                raise ArchiveError(message) from error
            log.error("%s", message)
        self._index_put(meta)
        return meta

    # -- trials ---------------------------------------------------------------------------

    def create(self, **meta: Any) -> TrialWriter:
        """Open a new trial with this metadata (phone, browser, tracker, kind, name…)."""
        created = _now_ms()
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            for _ in range(ID_ATTEMPTS):
                trial_id = f"{_stamp(created)}-{secrets.token_hex(3)}"
                folder = self.folder(trial_id)
                try:
                    folder.mkdir()
                    break
                except FileExistsError:
                    continue
            else:
                raise ArchiveError("could not find a free trial id")
        except OSError as error:
            raise ArchiveError(_storage_message("could not create the trial", error)) from error
        full: dict[str, Any] = {
            **META_DEFAULTS,
            "hidden_intervals": [],
            "tags": [],
            **meta,
            "format_version": FORMAT_VERSION,
            "trial_id": trial_id,
            "status": "recording",
            "created_ms": created,
            "started_ms": created,
            "samples": 0,
            "batches": 0,
            "last_seq": -1,
            "first_t": None,
            "last_t": None,
        }
        full = json_safe(full)
        try:
            (folder / SAMPLES).touch()
            _write_atomically(folder / META, full)
            _fsync_directory(folder)
            _fsync_directory(self.root)
        except (OSError, ValueError) as error:
            shutil.rmtree(folder, ignore_errors=True)  # this call made it: nothing else inside
            if isinstance(error, ValueError):
                raise ArchiveError(f"the trial metadata is not JSON: {error}") from error
            raise ArchiveError(_storage_message("could not create the trial", error)) from error
        writer = TrialWriter(self, trial_id, full, size=0)
        with self._lock:
            self._writers[trial_id] = writer
        self._index_put(full)
        return writer

    def _forget(self, writer: TrialWriter) -> None:
        with self._lock:
            if self._writers.get(writer.trial_id) is writer:
                del self._writers[writer.trial_id]

    def writer(self, trial_id: str) -> TrialWriter | None:
        """The open writer of a trial being recorded by this process, if any."""
        with self._lock:
            return self._writers.get(trial_id)

    def open_trials(self) -> list[dict[str, Any]]:
        """Interrupted trials (a crash or a shutdown stopped them), newest first: each can be
        continued with :meth:`reopen` when its phone reconnects."""
        found, _ = self.search(Query(status="interrupted", limit=1_000_000))
        return found

    def resumable_trial(self, phone_id: str) -> dict[str, Any] | None:
        """The phone's newest trial if it was interrupted (not if a later one exists)."""
        found, _ = self.search(Query(device=phone_id, limit=1))
        if found and found[0].get("status") == "interrupted":
            return found[0]
        return None

    def knows_device(self, device_id: str) -> bool:
        """Has this device a trial here, or a current calibration? (Its hello must then show
        the device's token.)"""
        _, trials = self.search(Query(device=device_id, limit=1))
        return trials > 0 or device_id in self.current_calibrations()

    def reopen(self, trial_id: str) -> TrialWriter:
        """Continue an interrupted trial: its file checked (a torn tail cut off), status back
        to "recording"; the writer's ``next_seq`` and ``last_t`` say where the phone resumes."""
        with self._lock:
            if trial_id in self._writers:
                raise TrialBusy(f"trial {trial_id} is already open")
            meta = self.meta(trial_id)
            if meta.get("status") not in ("interrupted", "recording"):
                raise ArchiveError(f"trial {trial_id} is {meta.get('status')}, not interrupted")
            meta = self._recover(trial_id, meta, status="interrupted", strict=True)
            resumes = [*meta.get("resumed_ms", []), _now_ms()]
            writer = TrialWriter(self, trial_id, meta, size=int(meta["bytes"]))
            meta.update(status="recording", resumed_ms=resumes)
            meta.pop("stopped_ms", None)
            writer._save()
            self._writers[trial_id] = writer
            return writer

    def meta(self, trial_id: str) -> dict[str, Any]:
        """A trial's metadata (the live one while it is being recorded)."""
        folder = self.folder(trial_id)
        with self._lock:
            writer = self._writers.get(trial_id)
            if writer is not None:
                return dict(writer.meta)
        try:
            data = _read_json(folder / META)
        except (FileNotFoundError, NotADirectoryError):
            raise TrialNotFound(f"no trial {trial_id}") from None
        except (OSError, ValueError) as error:
            raise ArchiveError(f"trial {trial_id} has unreadable metadata: {error}") from None
        if migrate(data, has_truth_file=(folder / TRUTH).is_file()):
            with contextlib.suppress(OSError):
                _write_atomically(folder / META, data)
        return data

    def update_meta(self, trial_id: str, **fields: Any) -> dict[str, Any]:
        """Change metadata fields of any trial (name, tags, calibration_id…), atomically."""
        for key in ("trial_id", "format_version", "status"):
            if key in fields:
                raise ValueError(f"{key} cannot be changed this way")
        with self._lock:
            writer = self._writers.get(trial_id)
            if writer is not None:
                writer.update_meta(**fields)
                return dict(writer.meta)
            meta = self.meta(trial_id)
            meta.update(json_safe(fields))
            try:
                _write_atomically(self.folder(trial_id) / META, meta)
            except OSError as error:
                raise ArchiveError(
                    _storage_message("could not write the trial metadata", error)
                ) from error
        self._index_put(meta)
        return meta

    def trials(self) -> list[dict[str, Any]]:
        """Every trial's metadata, newest first."""
        found, _ = self.search(Query(limit=1_000_000))
        return found

    def search(self, query: Query) -> tuple[list[dict[str, Any]], int]:
        """One page of matching trials, newest first, and how many match in all."""
        index = self._get_index()
        found: list[dict[str, Any]] | None = None
        total = 0
        if index is not None:
            try:
                found, total = index.search(query)
            except sqlite3.Error as error:
                log.error("trial index failed (%s): reading the folders", error)
        if found is None:
            every = []
            for trial_id in self._trial_ids():
                with contextlib.suppress(ArchiveError):
                    every.append(self.meta(trial_id))
            matching = [m for m in every if query.matches(m)]
            matching.sort(key=lambda m: (m.get("created_ms", 0), m["trial_id"]), reverse=True)
            total = len(matching)
            found = matching[query.offset : query.offset + query.limit]
        with self._lock:
            return [
                dict(self._writers[m["trial_id"]].meta) if m["trial_id"] in self._writers else m
                for m in found
            ], total

    def delete(self, trial_id: str) -> None:
        """Remove a trial with everything stored beside it (not a trial being recorded)."""
        folder = self.folder(trial_id)
        with self._lock:
            if trial_id in self._writers:
                raise TrialBusy(f"trial {trial_id} is being recorded; stop it first")
            if not (folder / META).is_file():
                raise TrialNotFound(f"no trial {trial_id}")
            doomed = self.root / f".deleting-{trial_id}-{secrets.token_hex(3)}"
            try:
                os.replace(folder, doomed)  # atomic: the trial is gone or still whole
            except OSError as error:
                raise ArchiveError(_storage_message("could not delete the trial", error)) from error
            index = self._get_index()
            if index is not None:
                with contextlib.suppress(sqlite3.Error):
                    index.remove(trial_id)
        shutil.rmtree(doomed, ignore_errors=True)

    def batches(self, trial_id: str) -> Iterator[dict[str, Any]]:
        """The stored batches in order, up to the first record that is not whole and valid
        (a torn last line after a crash mid-write is never returned)."""
        path = self.folder(trial_id) / SAMPLES
        if not path.exists():
            raise TrialNotFound(f"no trial {trial_id}")
        last_seq = -1
        last_t: float | None = None
        try:
            handle = open(path, "rb")  # noqa: SIM115 - closed by the with below
        except OSError as error:
            raise ArchiveError(f"the samples of trial {trial_id} are unreadable: {error}") from None
        with handle:
            for number, line in enumerate(handle):
                if not line.endswith(b"\n"):
                    break
                record: Any = None
                with contextlib.suppress(ValueError):
                    record = json.loads(line)
                if _bad_record(record, last_seq, last_t, any_seq=number == 0) is not None:
                    break
                last_seq = int(record["seq"])
                last_t = float(record["samples"][-1]["t"])
                yield record

    def samples(self, trial_id: str) -> list[dict[str, Any]]:
        return [sample for batch in self.batches(trial_id) for sample in batch["samples"]]

    def raw_path(self, trial_id: str) -> Path:
        self.meta(trial_id)
        return self.folder(trial_id) / SAMPLES

    def truth(self, trial_id: str) -> dict[str, Any] | None:
        """The stored ground truth of an imported recording (positions, orientations)."""
        path = self.folder(trial_id) / TRUTH
        if not path.is_file():
            return None
        try:
            return _read_json(path)
        except (OSError, ValueError) as error:
            raise ArchiveError(f"the truth of trial {trial_id} is unreadable: {error}") from None

    # -- the canonical CSV ---------------------------------------------------------------

    def recording(self, trial_id: str) -> Recording:
        """A stored trial as the tracker core sees it (NaN where the phone sent null)."""
        meta = self.meta(trial_id)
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
        stored = self.truth(trial_id)
        if stored is not None:
            position = stored.get("position_m")
            orientation = stored.get("orientation")
            truth = Truth(
                position=None if position is None else np.array(position, dtype=np.float64),
                orientation=None if orientation is None else np.array(orientation, np.float64),
            )
        return Recording(samples=samples, truth=truth, metadata=meta)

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
        """Store a recording (a canonical CSV read by the caller) as a new trial; its id.
        Its status is "imported"; a truth trajectory goes to truth.json (meta.truth says so)."""
        samples = recording.samples
        truth: dict[str, Any] = {}
        if recording.truth.position is not None:
            truth["position_m"] = recording.truth.position.tolist()
        if recording.truth.orientation is not None:
            truth["orientation"] = recording.truth.orientation.tolist()
        meta.setdefault("kind", "trial")
        writer = self.create(**meta, truth={"kind": "trajectory"} if truth else None)
        try:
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
            if truth:
                try:
                    with open(writer.folder / TRUTH, "w", encoding="utf-8") as handle:
                        json.dump(truth, handle, allow_nan=False)
                        handle.flush()
                        os.fsync(handle.fileno())
                except OSError as error:
                    raise ArchiveError(
                        _storage_message("could not store the truth", error)
                    ) from error
        except BaseException:
            # A half-imported trial is not kept: the CSV is still with the caller.
            writer._abandon()
            with contextlib.suppress(ArchiveError):
                self.delete(writer.trial_id)
            raise
        writer.close(status="imported")
        return writer.trial_id

    def zip_bytes(self, trial_id: str) -> bytes:
        """The trial as a ZIP: trial.csv, samples.jsonl, meta.json, truth.json, the
        calibration it used, every stored result and any bytes a recovery cut off, all under
        ``<trial_id>/``."""
        meta = self.meta(trial_id)
        folder = self.folder(trial_id)
        buffer = io.BytesIO()
        with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as archive:
            prefix = f"{trial_id}/"
            archive.writestr(prefix + META, json.dumps(meta, indent=2, sort_keys=True) + "\n")
            archive.write(folder / SAMPLES, prefix + SAMPLES)
            if meta.get("samples"):
                archive.writestr(prefix + "trial.csv", self.export_csv(trial_id))
            if (folder / TRUTH).is_file():
                archive.write(folder / TRUTH, prefix + TRUTH)
            calibration_id = meta.get("calibration_id")
            if isinstance(calibration_id, str) and calibration_id != "none":
                with contextlib.suppress(ArchiveError):
                    summary = self.calibration(calibration_id)
                    archive.writestr(
                        prefix + "calibration.json", json.dumps(summary, indent=2) + "\n"
                    )
            for dropped in sorted(folder.glob(f"{DROPPED_PREFIX}*")):
                archive.write(dropped, prefix + dropped.name)  # what a recovery cut off
            results = folder / RESULTS
            if results.is_dir():
                for path in sorted(results.glob("*.json")):
                    archive.write(path, f"{prefix}{RESULTS}/{path.name}")
        return buffer.getvalue()

    # -- results (tracker runs) ----------------------------------------------------------

    def _result_path(self, trial_id: str, tracker: str, version: str) -> Path:
        if not RESULT_PART_PATTERN.fullmatch(tracker) or not RESULT_PART_PATTERN.fullmatch(version):
            raise ArchiveError(f"{tracker!r}@{version!r} cannot name a stored result")
        return self.folder(trial_id) / RESULTS / f"{tracker}@{version}.json"

    def save_result(self, trial_id: str, run: dict[str, Any]) -> None:
        """Store a run (keys tracker, tracker_version, …) beside the trial, atomically."""
        self.meta(trial_id)
        path = self._result_path(trial_id, str(run["tracker"]), str(run["tracker_version"]))
        try:
            path.parent.mkdir(exist_ok=True)
            _write_atomically(path, run)
        except OSError as error:
            raise ArchiveError(_storage_message("could not store the result", error)) from error

    def result(self, trial_id: str, tracker: str, version: str) -> dict[str, Any] | None:
        """The stored run of this tracker version, or None."""
        self.meta(trial_id)
        path = self._result_path(trial_id, tracker, version)
        try:
            return _read_json(path)
        except (FileNotFoundError, NotADirectoryError):
            return None
        except (OSError, ValueError) as error:
            log.error("stored result %s is unreadable (%s): it will be computed again", path, error)
            return None

    def results(self, trial_id: str) -> list[dict[str, Any]]:
        """Every stored run of the trial (whole), by tracker and version."""
        self.meta(trial_id)
        folder = self.folder(trial_id) / RESULTS
        if not folder.is_dir():
            return []
        out = []
        for path in sorted(folder.glob("*.json")):
            with contextlib.suppress(OSError, ValueError):
                out.append(_read_json(path))
        return out

    # -- calibrations --------------------------------------------------------------------

    def _calibration_path(self, calibration_id: str) -> Path:
        if not isinstance(calibration_id, str) or not CALIBRATION_ID_PATTERN.fullmatch(
            calibration_id
        ):
            raise CalibrationNotFound(f"{str(calibration_id)[:40]!r} is not a calibration id")
        return self._calibrations_folder() / f"{calibration_id}.json"

    @staticmethod
    def _check_device(device_id: str) -> None:
        if not isinstance(device_id, str) or not device_id or len(device_id) > DEVICE_ID_MAX:
            raise ArchiveError(f"a device id has 1 to {DEVICE_ID_MAX} characters")

    def _current_map(self) -> dict[str, str]:
        try:
            data = _read_json(self._calibrations_folder() / CURRENT)
        except (FileNotFoundError, NotADirectoryError):
            return {}
        except (OSError, ValueError) as error:
            raise ArchiveError(f"the current calibrations file is unreadable: {error}") from None
        return {str(k): str(v) for k, v in data.items()}

    def save_calibration(self, device_id: str, summary: dict[str, Any]) -> str:
        """Store a CalibrationSummary (given a new calibration_id, this device_id and
        created_ms if it has none) and make it the device's current one; its id."""
        self._check_device(device_id)
        created = int(summary.get("created_ms") or _now_ms())
        calibration_id = f"cal-{_stamp(created)}-{secrets.token_hex(3)}"
        stored = {**summary, "calibration_id": calibration_id, "device_id": device_id}
        stored["created_ms"] = created
        folder = self._calibrations_folder()
        try:
            folder.mkdir(parents=True, exist_ok=True)
            _write_atomically(self._calibration_path(calibration_id), stored)
        except (OSError, ValueError) as error:
            message = (
                _storage_message("could not store the calibration", error)
                if isinstance(error, OSError)
                else f"the calibration cannot be stored as JSON: {error}"
            )
            raise ArchiveError(message) from error
        self.set_current_calibration(device_id, calibration_id)
        return calibration_id

    def calibration(self, calibration_id: str) -> dict[str, Any]:
        path = self._calibration_path(calibration_id)
        try:
            return _read_json(path)
        except (FileNotFoundError, NotADirectoryError):
            raise CalibrationNotFound(f"no calibration {calibration_id}") from None
        except (OSError, ValueError) as error:
            raise ArchiveError(f"calibration {calibration_id} is unreadable: {error}") from None

    def calibrations(self, device_id: str | None = None) -> list[dict[str, Any]]:
        """Stored calibrations, newest first, of one device or of all."""
        folder = self._calibrations_folder()
        if not folder.is_dir():
            return []
        out = []
        for path in folder.iterdir():
            if path.suffix == ".json" and CALIBRATION_ID_PATTERN.fullmatch(path.stem):
                with contextlib.suppress(OSError, ValueError):
                    summary = _read_json(path)
                    if device_id is None or summary.get("device_id") == device_id:
                        out.append(summary)
        return sorted(
            out, key=lambda s: (s.get("created_ms", 0), s["calibration_id"]), reverse=True
        )

    def current_calibrations(self) -> dict[str, str]:
        """device_id → its current calibration_id."""
        with self._lock:
            return self._current_map()

    def current_calibration(self, device_id: str) -> dict[str, Any] | None:
        calibration_id = self.current_calibrations().get(device_id)
        if calibration_id is None:
            return None
        try:
            return self.calibration(calibration_id)
        except CalibrationNotFound:
            return None

    def set_current_calibration(self, device_id: str, calibration_id: str | None) -> None:
        """Choose a stored calibration as the device's current (None: no current one)."""
        self._check_device(device_id)
        if calibration_id is not None:
            self.calibration(calibration_id)
        with self._lock:
            current = self._current_map()
            if calibration_id is None:
                current.pop(device_id, None)
            else:
                current[device_id] = calibration_id
            try:
                self._calibrations_folder().mkdir(parents=True, exist_ok=True)
                _write_atomically(self._calibrations_folder() / CURRENT, current)
            except OSError as error:
                raise ArchiveError(
                    _storage_message("could not choose the calibration", error)
                ) from error
