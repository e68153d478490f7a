"""Trackers in worker processes: the same poses and results as on the event loop, and a
worker that dies costs its trials nothing but the poses of the batches under way."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import pytest
from fastapi.testclient import TestClient
from starlette.testclient import WebSocketTestSession

from phonepose import tracking
from phonepose.app import create_app
from phonepose.core.simulate import simulate
from phonepose.live import Hub
from phonepose.live_viewers import Viewer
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
    """Stream a trial; every pose the phone gets; the trial_stopped message; the corrections
    and measurements the phone got, each with the seq of the last pose before it."""
    poses: dict[int, dict[str, Any]] = {}
    revisions: list[tuple[int, dict[str, Any]]] = []

    def collect(message: dict[str, Any]) -> None:
        if message["type"] == "pose":
            poses[message["seq"]] = message
        elif message["type"] in ("correction", "measurement"):
            after = max(poses) if poses else -1
            revisions.append((after, {k: v for k, v in message.items() if k != "trial_id"}))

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
    return poses, stopped, revisions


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
        expected_poses, expected, expected_order = _stream(client, line)
    with _app(tmp_path / "workers", 2) as client:
        hub: Hub = client.app.state.hub  # type: ignore[attr-defined]
        assert isinstance(hub.tracking, WorkerPool) and hub.tracking.workers == 2
        poses, stopped, order = _stream(client, line)
    assert sorted(poses) == sorted(expected_poses) and len(poses) == len(line)
    # A worker solves a move after the pose of the batch that ended it went out, when it has
    # time: the phone gets the same measurements, and corrections that cover the same poses
    # and those sent meanwhile (the latest of which may have moved since), never before that
    # pose.
    assert [m["type"] for _, m in order] == [m["type"] for _, m in expected_order]
    assert {m["type"] for _, m in order} == {"correction", "measurement"}
    waited: set[int] = set()  # poses sent while a revision waited (provisional, then revised)
    for (after, message), (expected_after, wanted) in zip(order, expected_order, strict=True):
        assert after >= expected_after
        waited |= set(range(expected_after + 1, after + 1))
        if message["type"] == "measurement":
            assert message == wanted
        else:
            assert message["from_t"] == wanted["from_t"]
            path, wanted_path = np.array(message["path"]), np.array(wanted["path"])
            assert len(path) >= len(wanted_path)
            np.testing.assert_allclose(path[: len(wanted_path)], wanted_path, atol=1e-3)
    for seq, pose in poses.items():
        want = expected_poses[seq]
        assert pose["q"] == want["q"]
        if seq not in waited:
            assert pose["p"] == want["p"] and pose["path"] == want["path"]
    assert stopped["result"]["distance_m"] == expected["result"]["distance_m"]
    assert _measured(stopped) == _measured(expected)
    assert abs(stopped["result"]["measurements"][0]["distance_m"] - 0.30) < 0.05


def test_a_killed_worker_is_replaced_and_its_trial_rebuilt_from_storage(
    tmp_path: Path, line: list[dict[str, Any]]
) -> None:
    with _app(tmp_path / "loop", 0) as client:
        _, expected, _ = _stream(client, line)
    with _app(tmp_path / "workers", 1) as client:
        kill_at = len(line) // 3  # during the first rest, before the move
        poses, stopped, _ = _stream(client, line, kill_at=kill_at)
        trial = client.get(f"/api/trials/{stopped['trial_id']}").json()
    # Every batch stored and acknowledged; only the batch that met the dead worker has no pose.
    assert stopped["samples"] == sum(len(b["samples"]) for b in line) == trial["samples"]
    assert set(range(len(line))) - set(poses) == {kill_at}
    # The new worker replayed what was stored: the trial ends as if nothing had happened.
    assert _measured(stopped) == _measured(expected)
    assert stopped["result"]["distance_m"] == pytest.approx(expected["result"]["distance_m"])


def test_a_revision_covers_every_pose_sent_before_it_and_measures_what_the_loop_does() -> None:
    # Batches as fast as they come: the worker answers every pose first and solves each move
    # when it has time. Whenever that is, a move's correction reaches the last pose sent.
    rows = _rows("l_shape", seed=3)
    batches = [rows[k : k + 6] for k in range(0, len(rows), 6)]
    spec = TrialSpec(trial_id="t", phone_id="p", tracker_name="eskf")
    here = TrialTracking(spec)
    expected = [m for k, rows_k in enumerate(batches) for m in _in_process(here, rows_k, k)]
    expected_final = here.finish()

    async def stream() -> tuple[list[tuple[str, Any]], Any]:
        pool = WorkerPool(1)
        pool.start()
        try:
            pool.open(spec)
            seen: list[tuple[str, Any]] = []  # in the order they resolved

            async def one(seq: int, rows_k: list[dict[str, Any]]) -> None:
                output = await pool.update("t", rows_k, seq=seq, received_ms=1.0)
                seen.append(("pose", orjson.loads(output.pose or "null")))
                if output.revision is not None:
                    output.revision.add_done_callback(
                        lambda done: seen.append(("revision", done.result()))
                    )

            await asyncio.gather(*(one(k, rows_k) for k, rows_k in enumerate(batches)))
            final = await pool.finish("t")
            return seen, final
        finally:
            pool.close()

    # On a thread of its own: in a full run the browser tests hold this thread's event loop.
    with ThreadPoolExecutor(1) as thread:
        seen, final = thread.submit(asyncio.run, stream()).result()
    revisions = [i for i, (kind, _) in enumerate(seen) if kind == "revision"]
    assert revisions and final.failed is None
    for i in revisions:
        last_pose = max(v["t"] for kind, v in seen[:i] if kind == "pose")
        corrections = [m for m in seen[i][1] if m["type"] == "correction"]
        assert corrections and corrections[-1]["path"][-1][0] == round(last_pose, 4)
    measured = [m for i in revisions for m in seen[i][1] if m["type"] == "measurement"]
    assert measured == [m for m in expected if m["type"] == "measurement"]
    assert final.result == expected_final.result


def test_trials_sharing_a_worker_measure_what_the_loop_does_while_revisions_run_beside_them() -> (
    None
):
    # One worker, two trials, their batches interleaved and sent at once: one trial's move is
    # solved on the worker's revision thread while the other's batches are tracked, and a
    # batch of the trial under revision waits for its revision, in order.
    streams = {"a": _rows("l_shape", seed=3), "b": _rows("line_30cm", seed=11)}
    batches = {
        name: [rows[k : k + 6] for k in range(0, len(rows), 6)] for name, rows in streams.items()
    }
    specs = {name: TrialSpec(trial_id=name, phone_id=name, tracker_name="eskf") for name in streams}
    expected: dict[str, tuple[list[Any], Any]] = {}
    for name, spec in specs.items():
        here = TrialTracking(spec)
        measured = [
            m for k, rows_k in enumerate(batches[name]) for m in _in_process(here, rows_k, k)
        ]
        final = here.finish()
        measured += final.events
        expected[name] = ([m for m in measured if m["type"] == "measurement"], final.result)

    async def stream() -> dict[str, tuple[list[Any], Any]]:
        pool = WorkerPool(1)
        pool.start()
        try:
            seen: dict[str, list[tuple[int, list[Any]]]] = {name: [] for name in specs}
            for spec in specs.values():
                pool.open(spec)

            async def one(name: str, seq: int, rows_k: list[dict[str, Any]]) -> None:
                output = await pool.update(name, rows_k, seq=seq, received_ms=1.0)
                assert output.pose is not None and orjson.loads(output.pose)["seq"] == seq
                if output.revision is not None:
                    seen[name].append((seq, await output.revision))

            longest = max(len(b) for b in batches.values())
            calls = [
                one(name, k, batches[name][k])
                for k in range(longest)
                for name in specs
                if k < len(batches[name])
            ]
            await asyncio.gather(*calls)
            finals = {name: await pool.finish(name) for name in specs}
            return {
                name: (
                    [m for _, ms in sorted(seen[name], key=lambda x: x[0]) for m in ms],
                    finals[name],
                )
                for name in specs
            }
        finally:
            pool.close()

    with ThreadPoolExecutor(1) as thread:  # (the browser tests hold this thread's loop)
        got = thread.submit(asyncio.run, stream()).result()
    for name, (messages, final) in got.items():
        measured = [m for m in messages + final.events if m["type"] == "measurement"]
        assert measured and measured == expected[name][0], name
        assert final.failed is None and final.result == expected[name][1], name


def _in_process(here: TrialTracking, rows: list[dict[str, Any]], seq: int) -> list[Any]:
    output = here.update(samples_from_rows(rows), seq=seq, received_ms=1.0)
    return output.events + (here.revise() if output.revising else [])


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


@pytest.mark.parametrize("cut", [1, 3, 4, 5, 1000, 70_000])
def test_the_worker_channel_reads_frames_whatever_the_reads_cut_them_into(cut: int) -> None:
    """Frames of every size (one larger than the reader's first buffer) come out whole and in
    order, however the socket splits the bytes; the bytes read are reused, not kept."""
    values: list[Any] = [
        None,
        (1, "ok", "x" * 10),
        (2, "update", "t", list(range(30_000))),  # about 100 kB pickled
        *[(n, "ok", {"seq": n}) for n in range(3, 200)],
    ]
    data = b"".join(tracking._frame(v) for v in values)
    ours, theirs = socket.socketpair()
    reader = tracking._FrameReader()
    got: list[Any] = []
    with ours, theirs:
        for at in range(0, len(data), cut):
            theirs.sendall(data[at : at + cut])
            while len(got) < len(values):
                ours.setblocking(False)
                try:
                    if not reader.receive(ours):
                        break
                except BlockingIOError:
                    break
                got.extend(reader.frames())
    assert got == values
    assert reader._start == reader._end == 0  # everything read: the buffer starts over
