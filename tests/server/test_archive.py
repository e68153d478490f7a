"""The archive on its own: durable appends, recovery of damaged files, migration, the index,
results and calibrations, and storage failures that leave every trial whole."""

from __future__ import annotations

import ctypes
import errno
import io
import json
import os
import sqlite3
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from phonepose import archive as archive_module
from phonepose.archive import (
    FORMAT_VERSION,
    INDEX,
    META,
    SAMPLES,
    Archive,
    ArchiveError,
    CalibrationNotFound,
    TrialBusy,
    TrialNotFound,
    TrialWriter,
    commit,
    commit_mode_available,
    scan_samples,
)
from phonepose.archive_index import Query

GRAVITY = 9.80665


def _samples(start: int, count: int = 4) -> list[dict[str, Any]]:
    return [
        {"t": 5.0 + (start + k) / 50, "a": [0.0, 0.1, GRAVITY], "w": [0.0, 0.0, 0.01]}
        for k in range(count)
    ]


def _record(archive: Archive, batches: int, **meta: Any) -> TrialWriter:
    writer = archive.create(phone_id=meta.pop("phone_id", "phone-a"), **meta)
    for seq in range(batches):
        writer.append(seq, _samples(4 * seq), received_ms=1000 + seq)
    return writer


@pytest.fixture
def archive(tmp_path: Path) -> Archive:
    found = Archive(tmp_path / "recordings")
    found.open()
    return found


def test_batches_are_stored_exactly_as_received_and_meta_is_complete(archive: Archive) -> None:
    writer = _record(archive, 3, name="first", kind="trial", tracker="seed")
    meta = writer.close()
    lines = (writer.folder / SAMPLES).read_text().splitlines()
    assert [json.loads(line)["samples"] for line in lines] == [
        _samples(0),
        _samples(4),
        _samples(8),
    ]
    assert meta["status"] == "complete" and meta["samples"] == 12 and meta["batches"] == 3
    assert meta["format_version"] == FORMAT_VERSION and meta["bytes"] == sum(
        len(line) + 1 for line in lines
    )
    stored = json.loads((writer.folder / META).read_text())
    trial_meta_keys = {
        *("trial_id", "name", "kind", "status", "phone_id", "label", "user_agent", "tracker"),
        *("created_ms", "samples", "duration_s", "first_t", "last_t", "truth"),
        *("calibration_id", "hidden_intervals", "tags", "format_version"),
    }
    assert trial_meta_keys <= set(stored)
    assert stored["duration_s"] == pytest.approx(11 / 50)


def test_a_batch_out_of_sequence_or_back_in_time_is_refused(archive: Archive) -> None:
    writer = _record(archive, 1)
    with pytest.raises(ArchiveError, match="expects batch 1"):
        writer.append(2, _samples(8), received_ms=0)
    with pytest.raises(ArchiveError, match="does not start after"):
        writer.append(1, _samples(0), received_ms=0)
    writer.append(1, _samples(4), received_ms=0)
    assert len(archive.samples(writer.trial_id)) == 8


def test_a_crash_leaves_a_recording_trial_that_open_marks_interrupted(tmp_path: Path) -> None:
    first = Archive(tmp_path / "recordings")
    writer = _record(first, 5, name="crashed")
    # A crash: no close(); meta.json still says "recording" with no samples counted.
    assert json.loads((writer.folder / META).read_text())["samples"] == 0
    again = Archive(tmp_path / "recordings")
    recovered = again.open()
    assert [m["trial_id"] for m in recovered] == [writer.trial_id]
    meta = again.meta(writer.trial_id)
    assert meta["status"] == "interrupted" and meta["samples"] == 20 and meta["last_seq"] == 4
    assert "recovered" not in meta  # nothing was damaged
    assert len(again.recording(writer.trial_id).samples) == 20  # replayable
    assert again.open_trials()[0]["trial_id"] == writer.trial_id
    resumable = again.resumable_trial("phone-a")
    assert resumable is not None and resumable["trial_id"] == writer.trial_id


def test_a_torn_last_line_is_cut_off_kept_aside_and_reported(tmp_path: Path) -> None:
    writer = _record(Archive(tmp_path / "recordings"), 3)
    torn = b'{"seq":3,"received_ms":1,"samples":[{"t":9'
    with open(writer.folder / SAMPLES, "ab") as handle:
        handle.write(torn)
    archive = Archive(tmp_path / "recordings")
    archive.open()
    meta = archive.meta(writer.trial_id)
    recovered = meta["recovered"]
    assert recovered["kept_batches"] == 3 and recovered["kept_samples"] == 12
    assert recovered["dropped_bytes"] == len(torn) and "torn" in recovered["reason"]
    assert (writer.folder / recovered["dropped_file"]).read_bytes() == torn  # nothing lost
    assert scan_samples(writer.folder / SAMPLES).problem is None
    assert meta["samples"] == 12 and meta["status"] == "interrupted"
    with zipfile.ZipFile(io.BytesIO(archive.zip_bytes(writer.trial_id))) as bundle:
        assert bundle.read(f"{writer.trial_id}/{recovered['dropped_file']}") == torn


def test_a_corrupted_middle_record_keeps_what_came_before(tmp_path: Path) -> None:
    writer = _record(Archive(tmp_path / "recordings"), 4)
    path = writer.folder / SAMPLES
    lines = path.read_bytes().splitlines(keepends=True)
    damaged = lines[0] + b"\x00garbage that is not json\n" + lines[2] + lines[3]
    path.write_bytes(damaged)
    archive = Archive(tmp_path / "recordings")
    archive.open()
    meta = archive.meta(writer.trial_id)
    assert meta["samples"] == 4 and meta["recovered"]["kept_batches"] == 1
    assert meta["recovered"]["dropped_bytes"] == len(damaged) - len(lines[0])
    assert "record 2" in meta["recovered"]["reason"]
    assert path.read_bytes() == lines[0]


def test_a_complete_trial_whose_file_was_truncated_is_found_at_start(tmp_path: Path) -> None:
    archive = Archive(tmp_path / "recordings")
    writer = _record(archive, 3)
    writer.close()
    path = writer.folder / SAMPLES
    data = path.read_bytes()
    path.write_bytes(data[:-10])  # e.g. a copy cut short
    again = Archive(tmp_path / "recordings")
    found = again.open()
    assert [m["trial_id"] for m in found] == [writer.trial_id]
    meta = again.meta(writer.trial_id)
    assert meta["status"] == "complete" and meta["samples"] == 8
    assert meta["recovered"]["dropped_bytes"] == len(data) - 10 - meta["bytes"]


def test_reopen_continues_where_the_file_ends(tmp_path: Path) -> None:
    writer = _record(Archive(tmp_path / "recordings"), 2)
    with open(writer.folder / SAMPLES, "ab") as handle:
        handle.write(b'{"seq":2,')
    archive = Archive(tmp_path / "recordings")
    archive.open()
    resumed = archive.reopen(writer.trial_id)
    assert resumed.next_seq == 2 and resumed.last_t == _samples(4)[-1]["t"]
    assert archive.meta(writer.trial_id)["status"] == "recording"
    with pytest.raises(TrialBusy):
        archive.reopen(writer.trial_id)
    resumed.append(2, _samples(8), received_ms=0)
    meta = resumed.close()
    assert meta["samples"] == 12 and len(meta["resumed_ms"]) == 1
    assert scan_samples(writer.folder / SAMPLES).samples == 12
    with pytest.raises(ArchiveError, match="not interrupted"):
        archive.reopen(writer.trial_id)


def _failing_samples_write(monkeypatch: pytest.MonkeyPatch, *, partial: int) -> list[int]:
    """os.write on a samples file writes ``partial`` bytes then fails as a full disk does."""
    real_write: Callable[[int, Any], int] = os.write
    calls: list[int] = []

    def write(descriptor: int, data: Any) -> int:
        if os.readlink(f"/proc/self/fd/{descriptor}").endswith(SAMPLES):
            calls.append(descriptor)
            if len(calls) == 1 and partial:
                return real_write(descriptor, bytes(data)[:partial])
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_write(descriptor, data)

    monkeypatch.setattr(archive_module.os, "write", write)
    return calls


def test_a_full_disk_refuses_the_batch_and_leaves_the_file_whole(
    archive: Archive, monkeypatch: pytest.MonkeyPatch
) -> None:
    writer = _record(archive, 2)
    before = (writer.folder / SAMPLES).read_bytes()
    with monkeypatch.context() as patch:
        _failing_samples_write(patch, partial=17)  # half a line reaches the disk, then ENOSPC
        with pytest.raises(ArchiveError, match="disk is full") as caught:
            writer.append(2, _samples(8), received_ms=0)
    assert "nothing already stored was changed" in str(caught.value)
    assert (writer.folder / SAMPLES).read_bytes() == before
    assert writer.next_seq == 2 and writer.samples == 8
    writer.append(2, _samples(8), received_ms=0)  # the same batch again, once there is room
    writer.close()
    assert scan_samples(writer.folder / SAMPLES).problem is None
    assert len(archive.samples(writer.trial_id)) == 12


def test_queued_batches_are_written_by_sync_and_dropped_whole_when_the_disk_is_full(
    archive: Archive, monkeypatch: pytest.MonkeyPatch
) -> None:
    writer = _record(archive, 2)
    before = (writer.folder / SAMPLES).read_bytes()
    for seq in (2, 3, 4):  # the live path: queued, counted, not yet in the file
        writer.append(seq, _samples(4 * seq), received_ms=0, sync=False)
    assert writer.next_seq == 5 and writer.samples == 20
    assert (writer.folder / SAMPLES).read_bytes() == before
    with monkeypatch.context() as patch:
        _failing_samples_write(patch, partial=30)  # part of the first line, then ENOSPC
        with pytest.raises(ArchiveError, match=r"batch 2 and later ones.*disk is full"):
            writer.sync()
    # None of the three is in the file, and the trial is back at the last batch that is.
    assert (writer.folder / SAMPLES).read_bytes() == before
    assert writer.next_seq == 2 and writer.samples == 8 and writer.last_t == _samples(4, 4)[-1]["t"]
    for seq in (2, 3):  # sent again once there is room: one write and one fsync for both
        writer.append(seq, _samples(4 * seq), received_ms=0, sync=False)
    writer.sync()
    assert [json.loads(line)["seq"] for line in (writer.folder / SAMPLES).read_text().split()] == [
        0,
        1,
        2,
        3,
    ]
    writer.close()
    assert scan_samples(writer.folder / SAMPLES).problem is None
    assert archive.meta(writer.trial_id)["samples"] == 16


def test_an_unwritable_folder_gives_a_clear_error_and_no_trial(
    archive: Archive, monkeypatch: pytest.MonkeyPatch
) -> None:
    def refuse(path: Any, *args: Any, **kwargs: Any) -> None:
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES))

    with monkeypatch.context() as patch:
        patch.setattr(Path, "mkdir", refuse)
        with pytest.raises(ArchiveError, match="recordings folder is not writable"):
            archive.create(phone_id="p")
    assert archive.trials() == []
    assert archive.create(phone_id="p").trial_id  # and it works again afterwards


def test_a_failed_meta_write_keeps_the_old_meta(
    archive: Archive, monkeypatch: pytest.MonkeyPatch
) -> None:
    writer = _record(archive, 1, name="kept")
    writer.update_meta(tags=["a"])
    before = (writer.folder / META).read_bytes()
    real_fsync = os.fsync

    def fsync(descriptor: int) -> None:
        if os.readlink(f"/proc/self/fd/{descriptor}").endswith(".tmp"):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real_fsync(descriptor)

    with monkeypatch.context() as patch:
        patch.setattr(archive_module.os, "fsync", fsync)
        with pytest.raises(ArchiveError, match="disk is full"):
            writer.update_meta(tags=["b"])
    assert (writer.folder / META).read_bytes() == before
    assert not any(p.name.endswith(".tmp") for p in writer.folder.iterdir())


def test_format_1_trials_are_migrated_on_open(tmp_path: Path) -> None:
    root = tmp_path / "recordings"
    folder = root / "20250102-030405-abcdef"
    folder.mkdir(parents=True)
    old = {
        "format_version": 1,
        "trial_id": folder.name,
        "status": "complete",
        "kind": "import",
        "started_ms": 1735787045000,
        "samples": 4,
        "batches": 1,
        "last_seq": 0,
        "first_t": 5.0,
        "last_t": 5.06,
        "has_truth": True,
        "name": "old import",
    }
    (folder / META).write_text(json.dumps(old))
    (folder / SAMPLES).write_text(json.dumps({"seq": 0, "samples": _samples(0)}) + "\n")
    (folder / "truth.json").write_text(json.dumps({"position_m": [[0, 0, 0]] * 4}))
    legacy = root / "20250101-000000-000001"
    legacy.mkdir()
    (legacy / META).write_text(json.dumps({"trial_id": legacy.name, "status": "complete"}))
    (legacy / SAMPLES).write_text("")
    archive = Archive(root)
    archive.open()
    meta = json.loads((folder / META).read_text())  # written back in format 2
    assert meta["format_version"] == 2 and meta["migrated_from"] == 1
    assert meta["kind"] == "trial" and meta["status"] == "imported"
    assert meta["truth"] == {"kind": "trajectory"} and meta["created_ms"] == 1735787045000
    assert meta["tags"] == [] and meta["calibration_id"] is None
    assert archive.meta(legacy.name)["created_ms"] == 1735689600000  # from the id's timestamp
    found, total = archive.search(Query(has_truth=True))
    assert total == 1 and found[0]["trial_id"] == folder.name


def test_the_index_lists_filters_pages_and_is_rebuilt_from_the_folders(tmp_path: Path) -> None:
    root = tmp_path / "recordings"
    archive = Archive(root)
    archive.open()
    ids = []
    for k in range(7):
        writer = _record(
            archive,
            1,
            phone_id=f"phone-{k % 2}",
            name=f"walk {k}" if k % 3 else f"table 100% {k}",
            tracker="seed" if k < 4 else "smoother",
            kind="measure" if k == 6 else "trial",
        )
        writer.close()
        ids.append(writer.trial_id)
    newest_first = sorted(ids, key=lambda i: (archive.meta(i)["created_ms"], i), reverse=True)
    page, total = archive.search(Query(limit=3, offset=2))
    assert total == 7 and [m["trial_id"] for m in page] == newest_first[2:5]
    assert archive.search(Query(device="phone-1"))[1] == 3
    assert archive.search(Query(tracker="smoother", device="phone-0"))[1] == 2
    assert archive.search(Query(kind="measure"))[1] == 1
    assert archive.search(Query(q="TABLE 100%"))[1] == 3  # case-insensitive, % is literal
    assert archive.search(Query(q="100_"))[1] == 0  # _ is literal too
    assert archive.search(Query(status="recording"))[1] == 0
    archive.close()
    (root / INDEX).unlink()
    for suffix in ("-wal", "-shm"):
        (root / f"{INDEX}{suffix}").unlink(missing_ok=True)
    rebuilt = Archive(root)
    assert rebuilt.search(Query(device="phone-1"))[1] == 3
    assert rebuilt.reindex() == 7
    rebuilt.close()
    with sqlite3.connect(root / INDEX) as connection:
        assert connection.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    (root / INDEX).write_bytes(b"this is not a database" * 100)
    for suffix in ("-wal", "-shm"):
        (root / f"{INDEX}{suffix}").unlink(missing_ok=True)
    broken = Archive(root)
    broken.open()
    assert broken.search(Query())[1] == 7


def test_a_trial_being_recorded_is_listed_with_its_live_counts(archive: Archive) -> None:
    writer = _record(archive, 2)
    [listed], total = archive.search(Query())
    assert total == 1 and listed["samples"] == 8 and listed["status"] == "recording"
    with pytest.raises(TrialBusy):
        archive.delete(writer.trial_id)


def test_delete_removes_the_trial_and_its_index_row(archive: Archive) -> None:
    writer = _record(archive, 1)
    writer.close()
    archive.save_result(writer.trial_id, {"tracker": "seed", "tracker_version": "1", "x": 1})
    archive.delete(writer.trial_id)
    assert not writer.folder.exists() and archive.trials() == []
    with pytest.raises(TrialNotFound):
        archive.delete(writer.trial_id)
    assert [p.name for p in archive.root.iterdir() if not p.name.startswith(INDEX)] == []


def test_ids_that_are_not_trial_ids_never_reach_the_disk(archive: Archive) -> None:
    for bad in ("..", "../etc", "/etc/passwd", "20260101-000000-zzzzzz", "x" * 500, ""):
        with pytest.raises(TrialNotFound):
            archive.meta(bad)
        with pytest.raises(TrialNotFound):
            archive.delete(bad)
    for bad in ("../x", "cal-../../etc", "/tmp/x"):
        with pytest.raises(CalibrationNotFound):
            archive.calibration(bad)
    writer = _record(archive, 1)
    for tracker, version in (("../seed", "1"), ("seed", "../../x"), ("seed", "")):
        with pytest.raises(ArchiveError):
            archive.result(writer.trial_id, tracker, version)


def test_results_are_stored_per_tracker_and_version(archive: Archive) -> None:
    writer = _record(archive, 1)
    archive.save_result(writer.trial_id, {"tracker": "seed", "tracker_version": "1", "n": 1})
    archive.save_result(writer.trial_id, {"tracker": "seed", "tracker_version": "2", "n": 2})
    assert archive.result(writer.trial_id, "seed", "2") == {
        "tracker": "seed",
        "tracker_version": "2",
        "n": 2,
    }
    assert archive.result(writer.trial_id, "smoother", "1") is None
    assert sorted(p.name for p in (writer.folder / "results").iterdir()) == [
        "seed@1.json",
        "seed@2.json",
    ]
    assert len(archive.results(writer.trial_id)) == 2


def test_calibrations_are_stored_with_a_current_one_per_device(archive: Archive) -> None:
    summary = {
        "method": "four_pose",
        "bias": [0.1, 0, 0],
        "gain": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
    }
    first = archive.save_calibration("phone-a", {**summary, "created_ms": 1000})
    second = archive.save_calibration("phone-a", {**summary, "created_ms": 2000})
    other = archive.save_calibration("phone-b", summary)
    current = archive.current_calibration("phone-a")
    assert current is not None and current["calibration_id"] == second
    assert current["device_id"] == "phone-a" and current["bias"] == [0.1, 0, 0]
    assert [c["calibration_id"] for c in archive.calibrations("phone-a")] == [second, first]
    assert len(archive.calibrations()) == 3
    archive.set_current_calibration("phone-a", first)
    assert archive.current_calibrations() == {"phone-a": first, "phone-b": other}
    archive.set_current_calibration("phone-a", None)
    assert archive.current_calibration("phone-a") is None
    with pytest.raises(CalibrationNotFound):
        archive.set_current_calibration("phone-a", "cal-20200101-000000-000000")
    with pytest.raises(ArchiveError):
        archive.save_calibration("", summary)
    again = Archive(archive.root)
    assert again.calibration(first)["created_ms"] == 1000


def test_an_import_that_fails_half_way_leaves_nothing(
    archive: Archive, monkeypatch: pytest.MonkeyPatch
) -> None:
    from phonepose.core.simulate import simulate

    recording = simulate("line_30cm", seed=1)
    with monkeypatch.context() as patch:
        calls = _failing_samples_write(patch, partial=0)
        with pytest.raises(ArchiveError, match="disk is full"):
            archive.import_recording(recording, name="x")
    assert calls and archive.trials() == []
    assert [p for p in archive.root.iterdir() if p.is_dir()] == []


def test_an_id_collision_never_touches_the_existing_trial(
    archive: Archive, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(archive_module.secrets, "token_hex", lambda n: "abcdef")
    monkeypatch.setattr(archive_module, "_now_ms", lambda: 1_800_000_000_000)
    writer = _record(archive, 2)
    with pytest.raises(ArchiveError, match="free trial id"):
        archive.create(phone_id="other")
    assert len(archive.samples(writer.trial_id)) == 8
    assert (writer.folder / META).is_file()


def test_metadata_with_nan_and_numpy_values_is_stored_as_plain_json(archive: Archive) -> None:
    writer = _record(archive, 1)
    writer.update_meta(result={"error_m": float("nan"), "p": np.array([1.0, np.inf])})
    writer.close(final=np.float64(1.5), rest=np.bool_(True))
    stored = json.loads((writer.folder / META).read_text())
    assert stored["result"] == {"error_m": None, "p": [1.0, None]}
    assert stored["final"] == 1.5 and stored["rest"] is True
    [listed], _ = archive.search(Query())
    json.dumps(listed, allow_nan=False)
    assert listed["result"] == stored["result"]


# -- commit rounds: the live path's batches made durable many trials at a time -----------------


def _queued(archive: Archive, phone_id: str) -> TrialWriter:
    """A trial with one stored batch and two queued by the live path (written by a commit)."""
    writer = _record(archive, 1, phone_id=phone_id)
    for seq in (1, 2):
        writer.append(seq, _samples(4 * seq), received_ms=0, sync=False)
    return writer


def _stored_seqs(writer: TrialWriter) -> list[int]:
    return [json.loads(line)["seq"] for line in (writer.folder / SAMPLES).read_text().split()]


def _count_fsyncs(
    monkeypatch: pytest.MonkeyPatch, fail_for: TrialWriter | None = None
) -> list[str]:
    """Record the samples files os.fsync is called on; fail the one of ``fail_for``."""
    real_fsync = os.fsync
    synced: list[str] = []

    def fsync(descriptor: int) -> None:
        path = os.readlink(f"/proc/self/fd/{descriptor}")
        if path.endswith(SAMPLES):
            synced.append(path)
            if fail_for is not None and path == str(fail_for.folder / SAMPLES):
                raise OSError(errno.EIO, os.strerror(errno.EIO))
        real_fsync(descriptor)

    monkeypatch.setattr(archive_module.os, "fsync", fsync)
    return synced


@pytest.mark.skipif(not commit_mode_available("filesystem"), reason="no syncfs here")
def test_a_filesystem_commit_writes_every_trial_and_syncs_once(
    archive: Archive, monkeypatch: pytest.MonkeyPatch
) -> None:
    writers = [_queued(archive, f"phone-{k}") for k in range(3)]
    real_syncfs = archive_module._SYNCFS
    assert real_syncfs is not None
    calls: list[int] = []

    def syncfs(descriptor: int) -> int:
        calls.append(descriptor)
        return real_syncfs(descriptor)

    with monkeypatch.context() as patch:
        patch.setattr(archive_module, "_SYNCFS", syncfs)
        synced = _count_fsyncs(patch)
        assert commit(archive, writers, "filesystem") == {}
    assert len(calls) == 1 and synced == []  # one syncfs, no fsync per trial
    for writer in writers:
        assert _stored_seqs(writer) == [0, 1, 2]
        writer.close()
        assert archive.meta(writer.trial_id)["samples"] == 12


def test_a_file_commit_fsyncs_each_trial(archive: Archive, monkeypatch: pytest.MonkeyPatch) -> None:
    writers = [_queued(archive, f"phone-{k}") for k in range(2)]
    with monkeypatch.context() as patch:
        synced = _count_fsyncs(patch)
        assert commit(archive, writers, "file") == {}
    assert sorted(synced) == sorted(str(w.folder / SAMPLES) for w in writers)
    assert all(_stored_seqs(w) == [0, 1, 2] for w in writers)


@pytest.mark.skipif(not commit_mode_available("filesystem"), reason="no syncfs here")
def test_a_failed_syncfs_falls_back_to_fsyncs_that_say_whose_batches_are_not_safe(
    archive: Archive, monkeypatch: pytest.MonkeyPatch
) -> None:
    good, bad = _queued(archive, "phone-good"), _queued(archive, "phone-bad")

    def refuse(descriptor: int) -> int:
        ctypes.set_errno(errno.EIO)
        return -1

    with monkeypatch.context() as patch:
        patch.setattr(archive_module, "_SYNCFS", refuse)
        synced = _count_fsyncs(patch, fail_for=bad)
        problems = commit(archive, [good, bad], "filesystem")
    assert list(problems) == [id(bad)] and "could not store" in problems[id(bad)]
    assert len(synced) == 2  # each trial's own fsync, after the syncfs failed
    with pytest.raises(ArchiveError):  # a trial whose fsync failed takes no more batches
        bad.append(3, _samples(12), received_ms=0)
    good.append(3, _samples(12), received_ms=0)


@pytest.mark.skipif(not commit_mode_available("filesystem"), reason="no syncfs here")
def test_a_filesystem_commit_keeps_a_full_disk_to_the_trial_it_hit(
    archive: Archive, monkeypatch: pytest.MonkeyPatch
) -> None:
    first, second = _queued(archive, "phone-1"), _queued(archive, "phone-2")
    real_write = os.write
    target = str(first.folder / SAMPLES)

    def write(descriptor: int, data: Any) -> int:
        if os.readlink(f"/proc/self/fd/{descriptor}") == target:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_write(descriptor, data)

    with monkeypatch.context() as patch:
        patch.setattr(archive_module.os, "write", write)
        problems = commit(archive, [first, second], "filesystem")
    assert list(problems) == [id(first)] and "disk is full" in problems[id(first)]
    assert _stored_seqs(first) == [0] and first.next_seq == 1  # back at what the file holds
    assert _stored_seqs(second) == [0, 1, 2]


@pytest.mark.skipif(not commit_mode_available("filesystem"), reason="no syncfs here")
def test_a_trial_on_another_file_system_is_fsynced_on_its_own(
    archive: Archive, monkeypatch: pytest.MonkeyPatch
) -> None:
    here, elsewhere = _queued(archive, "phone-here"), _queued(archive, "phone-elsewhere")
    elsewhere._samples_file()
    elsewhere._device = -1  # as if its folder were a mount point of another file system
    with monkeypatch.context() as patch:
        synced = _count_fsyncs(patch)
        assert commit(archive, [here, elsewhere], "filesystem") == {}
    assert synced == [str(elsewhere.folder / SAMPLES)]
    assert _stored_seqs(here) == _stored_seqs(elsewhere) == [0, 1, 2]


def test_an_unknown_commit_mode_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown commit mode 'sometimes'"):
        commit_mode_available("sometimes")
