"""The WebSocket round trip: phone client → server → viewer client, with bad input on the way."""

from __future__ import annotations

import asyncio
import json
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from starlette.testclient import WebSocketTestSession

from phonepose.app import create_app
from phonepose.archive import Archive
from phonepose.core import trackers
from phonepose.core.samples import Recording
from phonepose.core.simulate import simulate, simulate_calibration
from phonepose.live import Hub, LiveLimits
from phonepose.replay import replay
from phonepose.settings import Settings

GRAVITY = 9.80665


@pytest.fixture
def client(tmp_path: Path) -> TestClient:
    settings = Settings(
        recordings=tmp_path / "recordings",
        state_dir=tmp_path / "state",
        web_dist=tmp_path / "no-web",
        https=False,
    )
    return TestClient(create_app(settings))


def _batch(seq: int, start: int, count: int = 3) -> dict[str, Any]:
    samples = [
        {
            "t": 10.0 + (start + k) / 60,
            "a": [0.0, 0.0, GRAVITY],
            "w": [0.0, 0.0, 0.0],
            "q": [1.0, 0.0, 0.0, 0.0],
        }
        for k in range(count)
    ]
    return {"type": "batch", "seq": seq, "samples": samples}


def _receive_until(ws: WebSocketTestSession, kind: str) -> dict[str, Any]:
    for _ in range(20):
        message: dict[str, Any] = ws.receive_json()
        if message["type"] == kind:
            return message
    raise AssertionError(f"no {kind} message")


def _receive_kinds(ws: WebSocketTestSession, *kinds: str) -> dict[str, dict[str, Any]]:
    """The first message of each kind, in whatever order they come (a pose does not wait
    for its batch's fsync; the ack does)."""
    found: dict[str, dict[str, Any]] = {}
    for _ in range(40):
        message: dict[str, Any] = ws.receive_json()
        found.setdefault(message["type"], message)
        if all(kind in found for kind in kinds):
            return found
    raise AssertionError(f"not all of {kinds}: {sorted(found)}")


def _hello(ws: WebSocketTestSession, device_id: str, **fields: Any) -> dict[str, Any]:
    """hello (with these fields) and its welcome."""
    hello = {"type": "hello", "protocol": 1, "device_id": device_id, "user_agent": "test"}
    ws.send_json({**hello, **fields})
    return _receive_until(ws, "welcome")


def _open_trial(ws: WebSocketTestSession, device_id: str = "phone-1") -> str:
    welcome = _hello(ws, device_id)
    assert welcome["phone_id"] == device_id and "seed" in welcome["trackers"]
    ws.send_json({"type": "trial_start", "name": "round trip"})
    started = _receive_until(ws, "trial_started")
    trial_id: str = started["trial_id"]
    return trial_id


def test_phone_to_viewer_round_trip(client: TestClient, tmp_path: Path) -> None:
    with client.websocket_connect("/ws/viewer") as viewer:
        welcome = viewer.receive_json()
        assert welcome["type"] == "viewer_welcome" and welcome["access"] == "all"
        assert viewer.receive_json() == {"type": "phones", "phones": []}
        viewer.send_json({"type": "watch", "phone_ids": []})
        with client.websocket_connect("/ws/phone") as phone:
            trial_id = _open_trial(phone)
            phone.send_json(_batch(0, 0))
            answers = _receive_kinds(phone, "ack", "pose")
            assert answers["ack"] == {"type": "ack", "seq": 0, "samples": 3}
            own_pose = answers["pose"]
            assert own_pose["trial_id"] == trial_id
            pose = _receive_until(viewer, "pose")
            assert pose["phone_id"] == "phone-1" and pose["seq"] == 0
            assert len(pose["path"]) == 3
            assert pose["q"] == pytest.approx([1.0, 0.0, 0.0, 0.0])
            assert pose["p"] == pytest.approx([0.0, 0.0, 0.0], abs=1e-9)
            phone.send_json({"type": "trial_stop"})
            stopped = _receive_until(phone, "trial_stopped")
            assert stopped["samples"] == 3
    archive = Archive(tmp_path / "recordings")
    meta = archive.meta(trial_id)
    assert (
        meta["status"] == "complete"
        and meta["samples"] == 3
        and meta["tracker"] == trackers.default_name()
    )
    assert meta["user_agent"] == "test" and meta["name"] == "round trip"
    assert [s["t"] for s in archive.samples(trial_id)] == [s["t"] for s in _batch(0, 0)["samples"]]


def test_bad_messages_get_errors_and_keep_the_trial(client: TestClient, tmp_path: Path) -> None:
    with client.websocket_connect("/ws/phone") as phone:
        phone.send_json(_batch(0, 0))
        assert phone.receive_json()["code"] == "not_ready"  # before hello
        trial_id = _open_trial(phone)
        phone.send_json(_batch(0, 0))
        _receive_until(phone, "ack")
        phone.send_text("{not json")
        assert _receive_until(phone, "error")["code"] == "bad_json"
        phone.send_json({"type": "batch", "seq": 1, "samples": [{"t": 11, "a": [0, 0, "x"]}]})
        error = _receive_until(phone, "error")
        assert error["code"] == "invalid" and error["seq"] == 1
        phone.send_json(_batch(5, 3))
        error = _receive_until(phone, "error")
        assert error["code"] == "out_of_order" and "expected batch 1" in error["message"]
        assert error["seq"] == 5 and error["expected_seq"] == 1
        phone.send_json(_batch(1, 1))  # overlaps the stored samples in time
        assert _receive_until(phone, "error")["code"] == "time_backwards"
        phone.send_json(_batch(0, 0))  # a resend of an acknowledged batch
        assert _receive_until(phone, "ack") == {"type": "ack", "seq": 0, "samples": 3}
        phone.send_json(_batch(1, 3))
        assert _receive_until(phone, "ack") == {"type": "ack", "seq": 1, "samples": 6}
        phone.send_json({"type": "trial_start", "tracker": "no-such-tracker"})
        assert _receive_until(phone, "error")["code"] == "unknown_tracker"
    archive = Archive(tmp_path / "recordings")
    assert len(archive.samples(trial_id)) == 6  # nothing twice, nothing bad, nothing lost


def test_wrong_protocol_version_closes(client: TestClient) -> None:
    with client.websocket_connect("/ws/phone") as phone:
        phone.send_json({"type": "hello", "protocol": 2, "device_id": "x"})
        assert phone.receive_json()["code"] == "protocol_version"
        close = phone.receive()
        assert close["type"] == "websocket.close" and close["code"] == 4002


def test_reconnecting_phone_resumes_its_trial(client: TestClient, tmp_path: Path) -> None:
    with client.websocket_connect("/ws/phone") as phone:
        token = _hello(phone, "phone-2")["device_token"]
        phone.send_json({"type": "trial_start"})
        trial_id = _receive_until(phone, "trial_started")["trial_id"]
        phone.send_json(_batch(0, 0))
        _receive_until(phone, "ack")
    with client.websocket_connect("/ws/phone") as phone:
        welcome = _hello(phone, "phone-2", device_token=token)
        assert welcome["trial"] == {"trial_id": trial_id, "next_seq": 1, "kind": "trial"}
        phone.send_json(_batch(1, 3))
        assert _receive_until(phone, "ack")["samples"] == 6
    assert len(Archive(tmp_path / "recordings").samples(trial_id)) == 6


def test_rest_api_lists_and_serves_trials(client: TestClient) -> None:
    with client.websocket_connect("/ws/phone") as phone:
        trial_id = _open_trial(phone, "phone-3")
        phone.send_json(_batch(0, 0))
        _receive_until(phone, "ack")
        phone.send_json({"type": "trial_stop"})
        _receive_until(phone, "trial_stopped")
    trials = client.get("/api/trials").json()["trials"]
    assert [t["trial_id"] for t in trials] == [trial_id]
    assert client.get(f"/api/trials/{trial_id}").json()["samples"] == 3
    lines = client.get(f"/api/trials/{trial_id}/samples.jsonl").text.splitlines()
    assert len(lines) == 1
    assert client.get("/api/trials/..%2F..%2Fetc").status_code == 404
    assert client.get("/api/trials/20260101-000000-zzzzzz").status_code == 404
    assert client.get("/api/trackers").json()["default"] == trackers.default_name()


def test_export_import_export_is_byte_identical(client: TestClient) -> None:
    with client.websocket_connect("/ws/phone") as phone:
        trial_id = _open_trial(phone, "phone-4")
        for seq in range(3):
            phone.send_json(_batch(seq, 3 * seq))
            _receive_until(phone, "ack")
        phone.send_json({"type": "trial_stop"})
        _receive_until(phone, "trial_stopped")
    first = client.get(f"/api/trials/{trial_id}/trial.csv")
    assert first.status_code == 200 and first.text.startswith("t,ax,ay,az,wx,wy,wz")
    assert first.text.count("\n") == 1 + 9
    imported = client.post("/api/trials/import?name=again", content=first.content)
    assert imported.status_code == 201, imported.text
    again = client.get(f"/api/trials/{imported.json()['trial_id']}/trial.csv")
    assert again.content == first.content


def test_import_refuses_a_bad_csv_with_the_reason(client: TestClient) -> None:
    response = client.post("/api/trials/import", content=b"t,ax\n0,1\n")
    assert response.status_code == 422
    assert "missing" in response.json()["detail"]


# -- the live retro-correction, the tape measure and trial results ---------------------------


def _wire_batches(recording: Recording, size: int = 6) -> list[dict[str, Any]]:
    """A simulated recording as the phone page sends it (null where a sensor gave nothing)."""
    samples = recording.samples
    rows = []
    for k in range(len(samples)):
        row: dict[str, Any] = {"t": float(samples.t[k]), "a": samples.accelerometer[k].tolist()}
        if np.all(np.isfinite(samples.gyroscope[k])):
            row["w"] = samples.gyroscope[k].tolist()
        if np.all(np.isfinite(samples.os_orientation[k])):
            row["q"] = samples.os_orientation[k].tolist()
        rows.append(row)
    return [
        {"type": "batch", "seq": seq, "samples": rows[start : start + size]}
        for seq, start in enumerate(range(0, len(rows), size))
    ]


def _splice(path: dict[float, list[float]], message: dict[str, Any]) -> None:
    """What a viewer does: a correction replaces every point from its from_t on."""
    for t in [t for t in path if t >= message["from_t"]]:
        del path[t]
    for t, *p in message["path"]:
        path[t] = p


def test_live_corrected_path_equals_replay(client: TestClient) -> None:
    recording = simulate("line_30cm", seed=7)
    messages: list[dict[str, Any]] = []
    with client.websocket_connect("/ws/viewer") as viewer:
        _receive_until(viewer, "phones")
        with client.websocket_connect("/ws/phone") as phone:
            _open_trial(phone, "phone-live")
            for batch in _wire_batches(recording):
                phone.send_json(batch)
                _receive_until(phone, "ack")
            phone.send_json({"type": "trial_stop"})
            stopped = _receive_until(phone, "trial_stopped")
        viewer.send_json({"type": "ping", "id": 99})
        while True:
            message = viewer.receive_json()
            if message["type"] == "pong":
                break
            messages.append(message)
    path: dict[float, list[float]] = {}
    for message in messages:
        if message["type"] == "pose":
            for t, *p in message["path"]:
                path[t] = p
        elif message["type"] == "correction":
            _splice(path, message)
    kinds = {m["type"] for m in messages}
    assert {"pose", "correction", "measurement"} <= kinds, kinds
    expected = replay(recording, trackers.default_name())
    live = np.array([path[t] for t in sorted(path)])
    assert live.shape == expected.trajectory.position.shape
    # 0.1 mm: the wire rounds to 0.01 mm, and the tracker's sums differ in the last bits by batch.
    np.testing.assert_allclose(live, expected.trajectory.position, atol=1e-4)
    # The tape measure: one measurement per move, the same as replay's segments.
    measured = [m for m in messages if m["type"] == "measurement"]
    # The wire rounds distances to 0.01 mm: compare within that, not by rounding both (a value
    # on a rounding boundary, 0.30155 on the wire against 0.3015502, differs in the 4th place).
    np.testing.assert_allclose(
        [m["distance_m"] for m in measured], [s["distance_m"] for s in expected.segments], atol=1e-5
    )
    assert all(m["distance_sigma_m"] is not None and m["distance_sigma_m"] > 0 for m in measured)
    assert abs(measured[0]["distance_m"] - 0.30) < 0.05
    result = stopped["result"]
    assert result["measurements"] == [
        {k: v for k, v in m.items() if k != "phone_id"} for m in measured
    ]
    assert result["distance_m"] == pytest.approx(expected.summary()["path_length_m"], abs=1e-3)


def test_pose_carries_series_for_plots(client: TestClient) -> None:
    with client.websocket_connect("/ws/phone") as phone:
        _open_trial(phone, "phone-series")
        phone.send_json(_batch(0, 0, count=4))
        pose = _receive_until(phone, "pose")
    series = pose["series"]
    assert len(series["t"]) == len(series["a"]) == len(series["a_world"]) == 4
    assert series["a"][0] == pytest.approx([0.0, 0.0, GRAVITY], abs=1e-3)
    assert series["a_world"][0] == pytest.approx([0.0, 0.0, 0.0], abs=1e-3)  # gravity removed
    assert len(series["w"]) == len(series["v"]) == len(series["rest"]) == 4


def test_truth_gives_an_error_and_is_kept(client: TestClient, tmp_path: Path) -> None:
    recording = simulate("line_1m", seed=3)
    with client.websocket_connect("/ws/phone") as phone:
        phone.send_json({"type": "hello", "protocol": 1, "device_id": "phone-truth"})
        _receive_until(phone, "welcome")
        phone.send_json({"type": "trial_start", "truth": {"kind": "distance", "distance_m": 1.0}})
        trial_id = _receive_until(phone, "trial_started")["trial_id"]
        for batch in _wire_batches(recording, size=30):
            phone.send_json(batch)
            _receive_until(phone, "ack")
        phone.send_json({"type": "trial_stop"})
        result = _receive_until(phone, "trial_stopped")["result"]
    moved = float(np.linalg.norm(result["displacement_m"]))
    assert result["truth"] == {"kind": "distance", "distance_m": 1.0}
    assert result["error_m"] == pytest.approx(abs(moved - 1.0), abs=1e-4)
    assert result["error_m"] < 0.15
    meta = Archive(tmp_path / "recordings").meta(trial_id)
    assert meta["truth"] == {"kind": "distance", "distance_m": 1.0}
    assert meta["result"]["error_m"] == result["error_m"]


@pytest.mark.parametrize(
    ("reference", "said"),
    [("absolute", "heading: OS absolute (north)"), (None, "heading: OS orientation")],
)
def test_the_trial_says_where_its_heading_came_from(
    client: TestClient, tmp_path: Path, reference: str | None, said: str
) -> None:
    recording = simulate("line_1m", seed=4)  # its samples carry the OS orientation (q)
    start: dict[str, Any] = {"type": "trial_start"}
    if reference is not None:
        start["q_reference"] = reference
    with client.websocket_connect("/ws/phone") as phone:
        _hello(phone, f"phone-heading-{reference}")
        phone.send_json(start)
        trial_id = _receive_until(phone, "trial_started")["trial_id"]
        for batch in _wire_batches(recording, size=30):
            phone.send_json(batch)
            _receive_until(phone, "ack")
        phone.send_json({"type": "trial_stop"})
        result = _receive_until(phone, "trial_stopped")["result"]
    assert result["heading"].startswith(said)
    archive = Archive(tmp_path / "recordings")
    assert archive.meta(trial_id).get("q_reference") == reference
    stored = client.get(f"/api/trials/{trial_id}/runs/{trackers.default_name()}").json()
    assert stored["heading"].startswith(said)


def test_a_trial_start_with_an_unknown_q_reference_is_refused(client: TestClient) -> None:
    with client.websocket_connect("/ws/phone") as phone:
        _hello(phone, "phone-bad-reference")
        phone.send_json({"type": "trial_start", "q_reference": "north"})
        error = _receive_until(phone, "error")
    assert error["code"] == "invalid"
    assert "q_reference" in error["message"] and "'absolute' or 'relative'" in error["message"]


def test_visibility_marks_the_trial(client: TestClient, tmp_path: Path) -> None:
    with client.websocket_connect("/ws/phone") as phone:
        trial_id = _open_trial(phone, "phone-hidden")
        phone.send_json({"type": "visibility", "hidden": True, "t": 10.5})
        phone.send_json({"type": "visibility", "hidden": False, "t": 12.0})
        phone.send_json({"type": "ping", "id": 1})
        _receive_until(phone, "pong")
    meta = Archive(tmp_path / "recordings").meta(trial_id)
    assert meta["was_hidden"] is True and meta["hidden_intervals"] == [[10.5, 12.0]]


# -- limits and pairing ------------------------------------------------------------------------


def _settings(tmp_path: Path, **fields: Any) -> Settings:
    return Settings(
        recordings=tmp_path / "recordings",
        state_dir=tmp_path / "state",
        web_dist=tmp_path / "no-web",
        https=False,
        **fields,
    )


def _client(tmp_path: Path, **settings: Any) -> TestClient:
    base = _settings(tmp_path)
    app = create_app(base)
    hub: Hub = app.state.hub
    for name, value in settings.items():
        setattr(hub, name, value)
    return TestClient(app)


def test_pairing_decides_who_sees_a_phone(tmp_path: Path) -> None:
    client = _client(tmp_path, access_key="k" * 32)
    with (
        client.websocket_connect("/ws/viewer") as paired,
        client.websocket_connect("/ws/viewer") as stranger,
        client.websocket_connect("/ws/viewer?key=" + "k" * 32) as owner,
    ):
        code = paired.receive_json()["pair_code"]
        assert stranger.receive_json()["access"] == "paired"
        assert owner.receive_json()["access"] == "all"
        for viewer in (paired, stranger, owner):
            _receive_until(viewer, "phones")
        with client.websocket_connect("/ws/phone") as phone:
            phone.send_json({"type": "hello", "protocol": 1, "device_id": "p-1", "pair": code})
            assert _receive_until(phone, "welcome")["paired"] is True
            phone.send_json({"type": "trial_start"})
            _receive_until(phone, "trial_started")
            phone.send_json(_batch(0, 0))
            _receive_until(phone, "ack")
            assert _receive_until(paired, "pose")["phone_id"] == "p-1"
            assert _receive_until(owner, "pose")["phone_id"] == "p-1"
            stranger.send_json({"type": "ping", "id": 5})
            seen = []
            while (message := stranger.receive_json())["type"] != "pong":
                seen.append(message)
            assert all(m["type"] == "phones" and m["phones"] == [] for m in seen), seen
    # The pairing is kept: a reloaded viewer with its token sees the phone again.
    token_client = _client(tmp_path, access_key="k" * 32)
    with token_client.websocket_connect("/ws/viewer") as other:
        assert other.receive_json()["pair_code"] != code
    hub_token = None
    for session in token_client.app.state.hub.pairings._by_token.values():  # type: ignore[attr-defined]
        if session.code == code:
            hub_token = session.token
    assert hub_token is not None
    with token_client.websocket_connect(f"/ws/viewer?token={hub_token}") as again:
        assert again.receive_json()["pair_code"] == code
        assert [p["phone_id"] for p in _receive_until(again, "phones")["phones"]] == []  # gone
    assert token_client.app.state.hub.token_phones(hub_token) == {"p-1"}  # type: ignore[attr-defined]


def test_wrong_pair_code_and_wrong_key(tmp_path: Path) -> None:
    client = _client(tmp_path, access_key="right-key")
    with client.websocket_connect("/ws/viewer?key=wrong") as viewer:
        assert viewer.receive_json()["code"] == "bad_key"
        assert viewer.receive()["code"] == 4003
    with client.websocket_connect("/ws/phone") as phone:
        phone.send_json({"type": "hello", "protocol": 1, "device_id": "p-2", "pair": "AAAAAA"})
        assert _receive_until(phone, "welcome")["paired"] is False
        assert _receive_until(phone, "error")["code"] == "unknown_pair_code"


def test_message_rate_is_limited_per_connection(tmp_path: Path) -> None:
    client = _client(tmp_path, limits=LiveLimits(max_messages_per_s=5.0))
    with client.websocket_connect("/ws/phone") as phone:
        for k in range(15):
            phone.send_json({"type": "ping", "id": k})
        replies = [phone.receive_json() for _ in range(15)]
    codes = [r.get("code") for r in replies if r["type"] == "error"]
    assert "rate_limited" in codes and sum(r["type"] == "pong" for r in replies) >= 10


def test_server_full_refuses_new_phones(tmp_path: Path) -> None:
    client = _client(tmp_path, limits=LiveLimits(max_phones=1))
    with client.websocket_connect("/ws/phone") as first:
        first.send_json({"type": "hello", "protocol": 1, "device_id": "first"})
        _receive_until(first, "welcome")
        with client.websocket_connect("/ws/phone") as second:
            second.send_json({"type": "hello", "protocol": 1, "device_id": "second"})
            assert second.receive_json()["code"] == "server_full"
            assert second.receive()["code"] == 4013


def test_silent_phone_is_timed_out_and_its_trial_closed_later(tmp_path: Path) -> None:
    client = _client(tmp_path, limits=LiveLimits(phone_timeout_s=0.3, resume_window_s=0.0))
    with client.websocket_connect("/ws/phone") as phone:
        trial_id = _open_trial(phone, "silent")
        phone.send_json(_batch(0, 0))
        _receive_until(phone, "ack")
        while (message := phone.receive())["type"] != "websocket.close":
            pass
        assert message["code"] == 4010
    hub: Hub = client.app.state.hub  # type: ignore[attr-defined]
    # On a thread of its own: in a full run the browser tests hold this thread's event loop.
    reaper = threading.Thread(target=lambda: asyncio.run(hub.reap()))
    reaper.start()
    reaper.join(30)
    assert "silent" not in hub.phones
    assert Archive(tmp_path / "recordings").meta(trial_id)["status"] == "complete"


# -- calibration and resumption ------------------------------------------------------------------


def test_calibration_trial_fits_stores_and_is_used(client: TestClient, tmp_path: Path) -> None:
    recording = simulate_calibration("six-face", seed=4)
    with client.websocket_connect("/ws/phone") as phone:
        first = _hello(phone, "phone-cal")
        assert first["calibration"] is None
        phone.send_json({"type": "trial_start", "kind": "calibration"})
        _receive_until(phone, "trial_started")
        for batch in _wire_batches(recording, size=60):
            phone.send_json(batch)
            _receive_until(phone, "ack")
        phone.send_json({"type": "trial_stop"})
        stopped = _receive_until(phone, "trial_stopped")
    calibration = stopped["calibration"]
    assert stopped["calibration_error"] is None and calibration["method"] == "six-face"
    truth = recording.metadata["errors"]
    assert calibration["bias"] == pytest.approx(truth["accelerometer_bias"], abs=0.02)
    assert len(calibration["poses"]) >= 6 and calibration["verdict"] in ("good", "fair")
    with client.websocket_connect("/ws/phone") as phone:
        welcome = _hello(phone, "phone-cal", device_token=first["device_token"])
        assert welcome["calibration"]["calibration_id"] == calibration["calibration_id"]
        phone.send_json({"type": "trial_start"})
        started = _receive_until(phone, "trial_started")
        assert started["calibration_id"] == calibration["calibration_id"]
        phone.send_json({"type": "trial_start", "calibration_id": "none"})
        assert _receive_until(phone, "trial_started")["calibration_id"] is None
        phone.send_json({"type": "trial_start", "calibration_id": "cal-nope"})
        assert _receive_until(phone, "error")["code"] == "unknown_calibration"
    meta = Archive(tmp_path / "recordings").meta(started["trial_id"])
    assert meta["calibration_id"] == calibration["calibration_id"]


def test_calibration_trial_without_poses_says_what_is_missing(client: TestClient) -> None:
    with client.websocket_connect("/ws/phone") as phone:
        phone.send_json({"type": "hello", "protocol": 1, "device_id": "phone-cal-2"})
        _receive_until(phone, "welcome")
        phone.send_json({"type": "trial_start", "kind": "calibration"})
        _receive_until(phone, "trial_started")
        phone.send_json(_batch(0, 0, count=30))
        _receive_until(phone, "ack")
        phone.send_json({"type": "trial_stop"})
        stopped = _receive_until(phone, "trial_stopped")
    assert stopped["calibration"] is None
    assert "pose" in stopped["calibration_error"]


def test_trial_resumes_after_a_server_restart(tmp_path: Path) -> None:
    recording = simulate("line_30cm", seed=2)
    batches = _wire_batches(recording)
    half = len(batches) // 2
    settings = Settings(
        recordings=tmp_path / "recordings",
        state_dir=tmp_path / "state",
        web_dist=tmp_path / "no-web",
        https=False,
    )
    with TestClient(create_app(settings)) as first, first.websocket_connect("/ws/phone") as phone:
        token = _hello(phone, "phone-restart")["device_token"]
        phone.send_json({"type": "trial_start"})
        trial_id = _receive_until(phone, "trial_started")["trial_id"]
        for batch in batches[:half]:
            phone.send_json(batch)
            _receive_until(phone, "ack")
    assert Archive(tmp_path / "recordings").meta(trial_id)["status"] == "interrupted"
    with TestClient(create_app(settings)) as second, second.websocket_connect("/ws/phone") as phone:
        # The restarted server knows the device from its archive, and its token (state_dir).
        phone.send_json({"type": "hello", "protocol": 1, "device_id": "phone-restart"})
        assert _receive_until(phone, "error")["code"] == "bad_device_token"
        welcome = _hello(phone, "phone-restart", trial_id=trial_id, device_token=token)
        assert welcome["trial"] == {"trial_id": trial_id, "next_seq": half, "kind": "trial"}
        for batch in batches[half:]:
            phone.send_json(batch)
            _receive_until(phone, "ack")
        phone.send_json({"type": "trial_stop"})
        result = _receive_until(phone, "trial_stopped")["result"]
    meta = Archive(tmp_path / "recordings").meta(trial_id)
    assert meta["status"] == "complete" and meta["samples"] == len(recording.samples)
    expected = replay(recording, trackers.default_name())
    assert result["distance_m"] == pytest.approx(expected.summary()["path_length_m"], abs=1e-3)
    assert len(result["measurements"]) == len(expected.segments)


def test_a_phone_without_a_trial_leaves_the_list_when_it_disconnects(client: TestClient) -> None:
    with client.websocket_connect("/ws/phone") as phone:
        phone.send_json({"type": "hello", "protocol": 1, "device_id": "passing-by"})
        _receive_until(phone, "welcome")
        assert [p["phone_id"] for p in client.get("/api/phones").json()["phones"]] == ["passing-by"]
    with client.websocket_connect("/ws/phone") as phone:
        trial_id = _open_trial(phone, "recording-one")
    listed = client.get("/api/phones").json()["phones"]
    # Gone without a trial: forgotten. Gone mid-trial: kept, so it can resume.
    assert [(p["phone_id"], p["trial_id"], p["connected"]) for p in listed] == [
        ("recording-one", trial_id, False)
    ]


def test_a_batch_over_the_servers_limit_is_refused_and_nothing_stored(tmp_path: Path) -> None:
    client = _client(tmp_path, limits=LiveLimits(max_batch_samples=4))
    with client.websocket_connect("/ws/phone") as phone:
        trial_id = _open_trial(phone, "big-batches")
        phone.send_json(_batch(0, 0, count=5))
        error = _receive_until(phone, "error")
        assert error["code"] == "batch_too_large" and error["seq"] == 0
        phone.send_json(_batch(0, 0, count=4))
        assert _receive_until(phone, "ack")["samples"] == 4
    assert len(Archive(tmp_path / "recordings").samples(trial_id)) == 4


def test_batches_that_come_together_share_one_commit_and_a_ping_waits_for_it(
    client: TestClient,
) -> None:
    with client.websocket_connect("/ws/phone") as phone:
        _open_trial(phone, "phone-commit")
        for seq in range(10):  # faster than the commit interval (0.2 s)
            phone.send_json(_batch(seq, 3 * seq))
        phone.send_json({"type": "ping", "id": 7})
        acks = []
        while (message := phone.receive_json())["type"] != "pong":
            if message["type"] == "ack":
                acks.append(message)
        # Every batch acknowledged before the pong, by a few cumulative acks, not ten.
        assert acks[-1]["seq"] == 9 and acks[-1]["samples"] == 30
        assert 1 <= len(acks) <= 3
        assert [a["seq"] for a in acks] == sorted(a["seq"] for a in acks)


def test_a_paired_viewer_lists_its_phones_in_the_order_they_came(tmp_path: Path) -> None:
    client = _client(tmp_path, access_key="k" * 32)
    with client.websocket_connect("/ws/viewer") as viewer:
        code = viewer.receive_json()["pair_code"]
        with (
            client.websocket_connect("/ws/phone") as first,
            client.websocket_connect("/ws/phone") as stranger,
            client.websocket_connect("/ws/phone") as second,
        ):
            for ws, device, pair in (
                (first, "z-1", code),
                (stranger, "m-2", None),
                (second, "a-3", code),
            ):
                hello = {"type": "hello", "protocol": 1, "device_id": device}
                ws.send_json(hello if pair is None else {**hello, "pair": pair})
                _receive_until(ws, "welcome")
            second.send_json({"type": "trial_start"})  # announces every phone list again
            _receive_until(second, "trial_started")
            listed = []
            while len(listed) < 2:
                listed = [p["phone_id"] for p in _receive_until(viewer, "phones")["phones"]]
            assert listed == ["z-1", "a-3"]


@pytest.mark.parametrize("mode", ["filesystem", "file"])
def test_each_commit_mode_acknowledges_what_it_stored(tmp_path: Path, mode: str) -> None:
    client = TestClient(create_app(_settings(tmp_path, commit_sync=mode)))
    with client, client.websocket_connect("/ws/phone") as phone:
        trial_id = _open_trial(phone)
        for seq in range(3):
            phone.send_json(_batch(seq, 6 * seq, 6))
        acked = -1
        while acked < 2:
            acked = _receive_until(phone, "ack")["seq"]
        phone.send_json({"type": "trial_stop"})
        _receive_until(phone, "trial_stopped")
    stored = (tmp_path / "recordings" / trial_id / "samples.jsonl").read_text().splitlines()
    assert [json.loads(line)["seq"] for line in stored] == [0, 1, 2]


def test_lever_arm_trial_fits_stores_and_moves_the_tracked_point(client: TestClient) -> None:
    """Corner turns as a lever_arm trial: the fit is stored with the device's calibration, and
    the next trial's poses and result are of the reference point; without a fit, of the sensor."""
    from phonepose.core.simulate_lever_arm import simulate_corner_turns

    turns = simulate_corner_turns(seed=7)
    with client.websocket_connect("/ws/phone") as phone:
        phone.send_json({"type": "hello", "protocol": 1, "device_id": "phone-arm"})
        _receive_until(phone, "welcome")
        phone.send_json({"type": "trial_start"})
        assert _receive_until(phone, "trial_started")["point"] == "accelerometer"
        phone.send_json({"type": "trial_start", "kind": "lever_arm", "phone_width_m": 0.072})
        _receive_until(phone, "trial_started")
        for batch in _wire_batches(turns.recording, size=60):
            phone.send_json(batch)
            _receive_until(phone, "ack")
        phone.send_json({"type": "trial_stop"})
        stopped = _receive_until(phone, "trial_stopped")
        assert stopped["calibration_error"] is None
        arm = stopped["calibration"]["lever_arm"]
        assert arm["offset_m"] == pytest.approx(turns.lever_arm.tolist(), abs=0.004)
        assert arm["stated_width_m"] == 0.072 and "mm from" in arm["text"]
        phone.send_json({"type": "trial_start"})
        started = _receive_until(phone, "trial_started")
        assert started["point"] == "bottom_edge_middle"
        assert started["calibration_id"] == stopped["calibration"]["calibration_id"]
        phone.send_json(_batch(0, 0, count=6))
        assert _receive_until(phone, "pose")["point"] == "bottom_edge_middle"
        phone.send_json({"type": "trial_stop"})
        result = _receive_until(phone, "trial_stopped")["result"]
    assert result["point"] == "bottom_edge_middle"
    assert result["lever_arm_m"] == pytest.approx(arm["offset_m"])


# -- the device token: a phone's session and trial are its own -----------------------------------


def test_a_take_over_without_the_token_is_refused_and_the_phone_goes_on(
    client: TestClient, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """The issue's scenario: a second client says hello with a streaming phone's device id and
    trial id (both visible to others). It is refused; the phone's acks and poses go on."""
    with client.websocket_connect("/ws/viewer") as viewer:
        _receive_until(viewer, "viewer_welcome")
        viewer.send_json({"type": "watch", "phone_ids": []})
        with (
            client.websocket_connect("/ws/phone") as phone,
            client.websocket_connect("/ws/phone") as intruder,
        ):
            token = _hello(phone, "victim")["device_token"]
            phone.send_json({"type": "trial_start"})
            trial_id = _receive_until(phone, "trial_started")["trial_id"]
            phone.send_json(_batch(0, 0))
            assert _receive_until(phone, "ack")["seq"] == 0
            wrong = "0" * len(token)
            for attempt in (
                {"trial_id": trial_id},  # the parser's refusal: resuming needs a token
                {"trial_id": trial_id, "device_token": wrong},
                {},  # a device the server knows
                {"device_token": wrong},
            ):
                intruder.send_json(
                    {"type": "hello", "protocol": 1, "device_id": "victim", **attempt}
                )
                error = intruder.receive_json()  # one line; no welcome, no trial
                assert error["type"] == "error" and error["code"] == "bad_device_token", error
            intruder.send_json(_batch(1, 3))  # the victim's next batch, from the intruder
            assert _receive_until(intruder, "error")["code"] == "not_ready"
            phone.send_json(_batch(1, 3))
            answers = _receive_kinds(phone, "ack", "pose")
            assert answers["ack"] == {"type": "ack", "seq": 1, "samples": 6}
            assert answers["pose"]["trial_id"] == trial_id and answers["pose"]["seq"] == 1
            seqs = [_receive_until(viewer, "pose")["seq"]]
            while seqs[-1] != 1:
                seqs.append(_receive_until(viewer, "pose")["seq"])
            listed = client.get("/api/phones").json()["phones"]
            assert [(p["phone_id"], p["connected"], p["trial_id"]) for p in listed] == [
                ("victim", True, trial_id)
            ]
            assert listed[0]["user_agent"] == "test"  # not the intruder's hello's
            phone.send_json({"type": "trial_stop"})
            assert _receive_until(phone, "trial_stopped")["samples"] == 6
    stored = Archive(tmp_path / "recordings").samples(trial_id)
    assert [s["t"] for s in stored] == [
        s["t"] for s in _batch(0, 0)["samples"] + _batch(1, 3)["samples"]
    ]
    # The token is the phone's alone: not in the REST answers, not in the log.
    for path in ("/api/phones", "/api/trials", f"/api/trials/{trial_id}"):
        assert token not in client.get(path).text
    assert token not in caplog.text and "victim" in caplog.text


def test_a_batch_for_another_phones_trial_is_never_stored(
    client: TestClient, tmp_path: Path
) -> None:
    """A client with a token of its own names another phone's trial: not resumed, and its
    batches go nowhere."""
    with client.websocket_connect("/ws/phone") as phone:
        trial_id = _open_trial(phone, "owner")
        phone.send_json(_batch(0, 0))
        _receive_until(phone, "ack")
        with client.websocket_connect("/ws/phone") as intruder:
            own = _hello(intruder, "intruder")["device_token"]
            welcome = _hello(intruder, "intruder", trial_id=trial_id, device_token=own)
            assert welcome["trial"] is None
            intruder.send_json(_batch(1, 3))
            assert _receive_until(intruder, "error")["code"] == "not_ready"
            # Its token is not the owner's.
            intruder.send_json(
                {"type": "hello", "protocol": 1, "device_id": "owner", "device_token": own}
            )
            assert _receive_until(intruder, "error")["code"] == "bad_device_token"
            intruder.send_json(_batch(1, 3))
            assert _receive_until(intruder, "error")["code"] == "not_ready"
        phone.send_json({"type": "trial_stop"})
        assert _receive_until(phone, "trial_stopped")["samples"] == 3
    assert len(Archive(tmp_path / "recordings").samples(trial_id)) == 3
    assert [t["phone_id"] for t in client.get("/api/trials").json()["trials"]] == ["owner"]


def test_a_reload_with_the_token_resumes_and_replaces_the_old_connection(
    client: TestClient, tmp_path: Path
) -> None:
    with client.websocket_connect("/ws/phone") as old:
        token = _hello(old, "reloaded")["device_token"]
        old.send_json({"type": "trial_start"})
        trial_id = _receive_until(old, "trial_started")["trial_id"]
        old.send_json(_batch(0, 0))
        _receive_until(old, "ack")
        with client.websocket_connect("/ws/phone") as new:  # the old page is not gone yet
            welcome = _hello(new, "reloaded", trial_id=trial_id, device_token=token)
            assert welcome["trial"] == {"trial_id": trial_id, "next_seq": 1, "kind": "trial"}
            assert welcome["device_token"] == token
            old.close()
            new.send_json(_batch(1, 3))
            assert _receive_kinds(new, "ack", "pose")["ack"] == {
                "type": "ack",
                "seq": 1,
                "samples": 6,
            }
            new.send_json({"type": "ping", "id": 1})
            _receive_until(new, "pong")  # the old connection's end is handled by now
            listed = client.get("/api/phones").json()["phones"]
            assert [(p["phone_id"], p["connected"]) for p in listed] == [("reloaded", True)]
            new.send_json({"type": "trial_stop"})
            assert _receive_until(new, "trial_stopped")["samples"] == 6
    assert len(Archive(tmp_path / "recordings").samples(trial_id)) == 6


def test_a_phone_that_lost_its_token_starts_as_a_new_device(tmp_path: Path) -> None:
    """Its hello is refused; as a new device it gets a new token, and its old trial is closed
    by the resume window as any abandoned trial."""
    client = _client(tmp_path, limits=LiveLimits(resume_window_s=0.0))
    with client.websocket_connect("/ws/phone") as phone:
        trial_id = _open_trial(phone, "forgetful")
        phone.send_json(_batch(0, 0))
        _receive_until(phone, "ack")
    with client.websocket_connect("/ws/phone") as phone:
        phone.send_json({"type": "hello", "protocol": 1, "device_id": "forgetful"})
        assert _receive_until(phone, "error")["code"] == "bad_device_token"
        welcome = _hello(phone, "forgetful-2")
        assert welcome["trial"] is None and welcome["device_token"]
    hub: Hub = client.app.state.hub  # type: ignore[attr-defined]
    reaper = threading.Thread(target=lambda: asyncio.run(hub.reap()))
    reaper.start()
    reaper.join(30)
    meta = Archive(tmp_path / "recordings").meta(trial_id)
    assert meta["status"] == "complete" and meta["samples"] == 3


def test_five_refused_tokens_close_the_connection(client: TestClient) -> None:
    with client.websocket_connect("/ws/phone") as phone:
        _hello(phone, "guarded")
        with client.websocket_connect("/ws/phone") as guesser:
            for k in range(5):
                hello = {"type": "hello", "protocol": 1, "device_id": "guarded"}
                guesser.send_json({**hello, "device_token": f"guess{k}"})
                assert guesser.receive_json()["code"] == "bad_device_token"
            close = guesser.receive()
            assert close["type"] == "websocket.close" and close["code"] == 4003
        phone.send_json({"type": "ping", "id": 3})
        assert _receive_until(phone, "pong")["id"] == 3
