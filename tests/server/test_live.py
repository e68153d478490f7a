"""The WebSocket round trip: phone client → server → viewer client, with bad input on the way."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from starlette.testclient import WebSocketTestSession

from phonepose.app import create_app
from phonepose.archive import Archive
from phonepose.settings import Settings

GRAVITY = 9.80665


@pytest.fixture
def client(tmp_path: Path) -> TestClient:
    settings = Settings(
        recordings=tmp_path / "recordings", web_dist=tmp_path / "no-web", https=False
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


def _open_trial(ws: WebSocketTestSession, device_id: str = "phone-1") -> str:
    ws.send_json({"type": "hello", "protocol": 1, "device_id": device_id, "user_agent": "test"})
    welcome = _receive_until(ws, "welcome")
    assert welcome["phone_id"] == device_id and "seed" in welcome["trackers"]
    ws.send_json({"type": "trial_start", "name": "round trip"})
    started = _receive_until(ws, "trial_started")
    trial_id: str = started["trial_id"]
    return trial_id


def test_phone_to_viewer_round_trip(client: TestClient, tmp_path: Path) -> None:
    with client.websocket_connect("/ws/viewer") as viewer:
        assert viewer.receive_json() == {"type": "phones", "phones": []}
        viewer.send_json({"type": "watch", "phone_ids": []})
        with client.websocket_connect("/ws/phone") as phone:
            trial_id = _open_trial(phone)
            phone.send_json(_batch(0, 0))
            assert _receive_until(phone, "ack") == {"type": "ack", "seq": 0, "samples": 3}
            own_pose = _receive_until(phone, "pose")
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
    assert meta["status"] == "complete" and meta["samples"] == 3 and meta["tracker"] == "smoother"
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
        trial_id = _open_trial(phone, "phone-2")
        phone.send_json(_batch(0, 0))
        _receive_until(phone, "ack")
    with client.websocket_connect("/ws/phone") as phone:
        phone.send_json({"type": "hello", "protocol": 1, "device_id": "phone-2"})
        welcome = _receive_until(phone, "welcome")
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
    assert client.get("/api/trackers").json()["default"] == "smoother"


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
