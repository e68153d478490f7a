"""Trackers in worker processes: the same poses and results as on the event loop, and a
worker that dies costs its trials nothing but the poses of the batches under way."""

from __future__ import annotations

import json
import os
import signal
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import pytest
from fastapi.testclient import TestClient
from starlette.testclient import WebSocketTestSession

from phonepose.app import create_app
from phonepose.core.simulate import simulate
from phonepose.live import Hub, Viewer
from phonepose.settings import Settings
from phonepose.tracking import TrialSpec, TrialTracking, WorkerPool, samples_from_rows


def _rows(name: str, seed: int) -> list[dict[str, Any]]:
    samples = simulate(name, seed=seed).samples
    rows = []
    for k in range(len(samples)):
        row: dict[str, Any] = {"t": float(samples.t[k]), "a": samples.accelerometer[k].tolist()}
        if np.all(np.isfinite(samples.gyroscope[k])):
            row["w"] = samples.gyroscope[k].tolist()
        rows.append(row)
    return rows


def _batches(rows: list[dict[str, Any]], size: int = 6) -> list[dict[str, Any]]:
    return [
        {"type": "batch", "seq": seq, "samples": rows[start : start + size]}
        for seq, start in enumerate(range(0, len(rows), size))
    ]


def _app(tmp_path: Path, workers: int) -> TestClient:
    settings = Settings(
        recordings=tmp_path / "recordings",
        state_dir=tmp_path / "state",
        web_dist=tmp_path / "no-web",
        https=False,
        tracker_workers=workers,
        max_messages_per_s=1000,  # batches are sent as fast as the test can
    )
    return TestClient(create_app(settings))


def _stream(
    client: TestClient, batches: list[dict[str, Any]], *, kill_at: int | None = None
) -> Any:
    """Stream a trial; every pose the phone gets; the trial_stopped message."""
    poses: dict[int, dict[str, Any]] = {}

    def collect(message: dict[str, Any]) -> None:
        if message["type"] == "pose":
            poses[message["seq"]] = message

    with client.websocket_connect("/ws/phone") as phone:
        phone.send_json({"type": "hello", "protocol": 1, "device_id": "worker-phone"})
        _until(phone, "welcome")
        phone.send_json({"type": "trial_start", "name": "workers"})
        _until(phone, "trial_started")
        for batch in batches:
            if batch["seq"] == kill_at:
                phone.send_json({"type": "ping", "id": 1})  # the pong follows every ack so far
                _until(phone, "pong", collect)
                hub: Hub = client.app.state.hub  # type: ignore[attr-defined]
                pool = hub.tracking
                assert isinstance(pool, WorkerPool)
                for worker in pool._workers:  # a worker that crashes (the OOM killer, a bug)
                    assert worker.process.pid is not None
                    os.kill(worker.process.pid, signal.SIGKILL)
                    worker.process.join(10)
            phone.send_json(batch)
        phone.send_json({"type": "trial_stop"})
        stopped = _until(phone, "trial_stopped", collect)
    return poses, stopped


def _until(
    ws: WebSocketTestSession, kind: str, seen: Callable[[dict[str, Any]], None] | None = None
) -> dict[str, Any]:
    for _ in range(1000):
        message: dict[str, Any] = ws.receive_json()
        if seen is not None:
            seen(message)
        if message["type"] == kind:
            return message
    raise AssertionError(f"no {kind}")


def _measured(stopped: dict[str, Any]) -> list[dict[str, Any]]:
    return [
        {k: v for k, v in m.items() if k != "trial_id"} for m in stopped["result"]["measurements"]
    ]


@pytest.fixture(scope="module")
def line() -> list[dict[str, Any]]:
    return _batches(_rows("line_30cm", seed=11))


def test_worker_processes_give_the_same_poses_and_result_as_the_event_loop(
    tmp_path: Path, line: list[dict[str, Any]]
) -> None:
    with _app(tmp_path / "loop", 0) as client:
        expected_poses, expected = _stream(client, line)
    with _app(tmp_path / "workers", 2) as client:
        hub: Hub = client.app.state.hub  # type: ignore[attr-defined]
        assert isinstance(hub.tracking, WorkerPool) and hub.tracking.workers == 2
        poses, stopped = _stream(client, line)
    assert sorted(poses) == sorted(expected_poses) and len(poses) == len(line)
    for seq, pose in poses.items():
        want = expected_poses[seq]
        assert pose["p"] == want["p"] and pose["q"] == want["q"] and pose["path"] == want["path"]
    assert stopped["result"]["distance_m"] == expected["result"]["distance_m"]
    assert _measured(stopped) == _measured(expected)
    assert abs(stopped["result"]["measurements"][0]["distance_m"] - 0.30) < 0.05


def test_a_killed_worker_is_replaced_and_its_trial_rebuilt_from_storage(
    tmp_path: Path, line: list[dict[str, Any]]
) -> None:
    with _app(tmp_path / "loop", 0) as client:
        _, expected = _stream(client, line)
    with _app(tmp_path / "workers", 1) as client:
        kill_at = len(line) // 3  # during the first rest, before the move
        poses, stopped = _stream(client, line, kill_at=kill_at)
        trial = client.get(f"/api/trials/{stopped['trial_id']}").json()
    # Every batch stored and acknowledged; only the batch that met the dead worker has no pose.
    assert stopped["samples"] == sum(len(b["samples"]) for b in line) == trial["samples"]
    assert set(range(len(line))) - set(poses) == {kill_at}
    # The new worker replayed what was stored: the trial ends as if nothing had happened.
    assert _measured(stopped) == _measured(expected)
    assert stopped["result"]["distance_m"] == pytest.approx(expected["result"]["distance_m"])


def test_tracking_in_a_worker_equals_tracking_here() -> None:
    rows = _rows("l_shape", seed=3)
    spec = TrialSpec(trial_id="t", phone_id="p", tracker_name="eskf")
    here = TrialTracking(spec)
    outputs = [
        here.update(samples_from_rows(rows[k : k + 6]), seq=k // 6, received_ms=1.0)
        for k in range(0, len(rows), 6)
    ]
    final = here.finish()
    assert all(o.failed is None for o in outputs) and final.failed is None
    assert sum(1 for o in outputs if o.pose is not None) == len(outputs)
    assert final.measurements and final.result["measurements"] == final.measurements
    # A replay (no seq) gives the same revisions and result without poses.
    again = TrialTracking(spec)
    replayed = again.update(samples_from_rows(rows))
    assert replayed.pose is None
    assert again.finish().result["distance_m"] == pytest.approx(final.result["distance_m"], 1e-6)


def test_a_viewer_that_fell_behind_gets_one_pose_with_every_point() -> None:
    viewer = Viewer(socket=None, session=None, sees_all=True)  # type: ignore[arg-type]
    for seq in range(3):
        pose = {
            "type": "pose",
            "phone_id": "p",
            "trial_id": "t",
            "seq": seq,
            "path": [[seq + k / 10, 0.0, 0.0, 0.0] for k in range(2)],
            "series": {"t": [seq, seq + 0.1], "rest": [True, False]},
        }
        viewer.post_pose("p", "t", orjson.dumps(pose).decode())
    viewer.post_event({"type": "correction", "phone_id": "p", "trial_id": "t", "path": []})
    sent = [json.loads(text) for text in viewer._events]
    assert [m["type"] for m in sent] == ["pose", "correction"]  # the poses first, as one
    merged = sent[0]
    assert merged["seq"] == 2
    assert [p[0] for p in merged["path"]] == [0, 0.1, 1, 1.1, 2, 2.1]
    assert merged["series"]["rest"] == [True, False] * 3
    # A new trial's pose replaces an old trial's that was still waiting.
    viewer.post_pose("p", "t", "{}")
    viewer.post_pose("p", "t2", '{"trial_id":"t2"}')
    assert viewer._take_pose("p") == '{"trial_id":"t2"}'
