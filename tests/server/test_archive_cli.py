"""``phonepose archive reindex | recover``: JSON on stdout, exit 2 for a folder that is not."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from phonepose.archive import INDEX, SAMPLES, Archive
from phonepose.archive_index import Query
from phonepose.cli import main

GRAVITY = 9.80665


def _trials(root: Path, count: int) -> list[str]:
    archive = Archive(root)
    ids = []
    for k in range(count):
        writer = archive.create(phone_id=f"p{k}")
        writer.append(0, [{"t": 1.0, "a": [0, 0, GRAVITY]}], received_ms=0)
        writer.append(1, [{"t": 2.0, "a": [0, 0, GRAVITY]}], received_ms=0)
        if k:
            writer.close()
        ids.append(writer.trial_id)
    archive.close()
    return ids


def test_reindex_rebuilds_a_lost_index(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = tmp_path / "recordings"
    _trials(root, 3)
    for name in (INDEX, f"{INDEX}-wal", f"{INDEX}-shm"):
        (root / name).unlink(missing_ok=True)
    assert main(["archive", "reindex", "--recordings", str(root)]) == 0
    assert json.loads(capsys.readouterr().out)["indexed"] == 3
    assert (root / INDEX).is_file()


def test_recover_reports_interrupted_and_repaired_trials(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = tmp_path / "recordings"
    crashed, damaged, _ = _trials(root, 3)
    path = root / damaged / SAMPLES
    path.write_bytes(path.read_bytes().replace(b'"seq":1', b'"seq":7'))  # same length
    assert main(["archive", "recover", "--recordings", str(root)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["trials"] == 3
    by_id = {item["trial_id"]: item for item in out["recovered"]}
    assert set(by_id) == {crashed, damaged}
    assert by_id[crashed]["status"] == "interrupted" and by_id[crashed]["samples"] == 2
    assert by_id[damaged]["status"] == "complete" and by_id[damaged]["samples"] == 1
    assert "seq 7 after 0" in by_id[damaged]["repair"]["reason"]
    assert Archive(root).search(Query(status="interrupted"))[1] == 1
    assert main(["archive", "recover", "--recordings", str(root)]) == 0
    assert json.loads(capsys.readouterr().out)["recovered"] == []  # nothing left to do


def test_a_missing_folder_is_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["archive", "reindex", "--recordings", str(tmp_path / "none")]) == 2
    assert "is not a folder" in capsys.readouterr().err
