"""Who may read what over REST once the server has an access key: the key sees everything, a
paired viewer's token the trials of its phones, a phone's device token its own calibrations."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from starlette.testclient import WebSocketTestSession

from phonepose.app import create_app
from phonepose.settings import Settings

KEY = "the-access-key-0123456789"
GRAVITY = 9.80665


@pytest.fixture
def client(tmp_path: Path) -> TestClient:
    settings = Settings(
        recordings=tmp_path / "recordings",
        state_dir=tmp_path / "state",
        web_dist=tmp_path / "no-web",
        https=False,
        access_key=KEY,
    )
    return TestClient(create_app(settings))


def _until(ws: WebSocketTestSession, kind: str) -> dict[str, Any]:
    for _ in range(20):
        message: dict[str, Any] = ws.receive_json()
        if message["type"] == kind:
            return message
    raise AssertionError(f"no {kind} message")


def _record(client: TestClient, device_id: str, pair: str | None) -> tuple[str, str]:
    """A short trial of this phone: (trial_id, its device token)."""
    with client.websocket_connect("/ws/phone") as phone:
        hello: dict[str, Any] = {"type": "hello", "protocol": 1, "device_id": device_id}
        if pair is not None:
            hello["pair"] = pair
        phone.send_json(hello)
        welcome = _until(phone, "welcome")
        truth = {"kind": "distance", "distance_m": 0.3}  # so that the report takes it
        phone.send_json({"type": "trial_start", "truth": truth})
        trial_id: str = _until(phone, "trial_started")["trial_id"]
        samples = [{"t": 1.0 + k / 60, "a": [0.0, 0.0, GRAVITY]} for k in range(6)]
        phone.send_json({"type": "batch", "seq": 0, "samples": samples})
        _until(phone, "ack")
        phone.send_json({"type": "trial_stop"})
        _until(phone, "trial_stopped")
    return trial_id, str(welcome["device_token"])


def test_trial_data_needs_the_key_or_a_pairing(client: TestClient) -> None:
    with client.websocket_connect("/ws/viewer") as viewer:
        welcome = viewer.receive_json()
    token, code = welcome["viewer_token"], welcome["pair_code"]
    mine, mine_token = _record(client, "paired-phone", code)
    other, other_token = _record(client, "other-phone", None)

    assert client.get("/api/trials").status_code == 403
    assert client.get(f"/api/trials/{mine}/trial.csv").status_code == 403
    assert client.get("/api/trials?key=wrong").status_code == 403
    everything = client.get(f"/api/trials?key={KEY}").json()
    assert {t["trial_id"] for t in everything["trials"]} == {mine, other}
    assert client.get("/api/trials", headers={"X-Phonepose-Key": KEY}).status_code == 200

    paired = client.get(f"/api/trials?token={token}").json()
    assert [t["trial_id"] for t in paired["trials"]] == [mine] and paired["total"] == 1
    assert client.get(f"/api/trials/{mine}/trial.csv?token={token}").status_code == 200
    assert client.get(f"/api/trials/{other}/trial.csv?token={token}").status_code == 403
    assert client.delete(f"/api/trials/{other}?token={token}").status_code == 403
    with (
        client.websocket_connect("/ws/phone") as paired_phone,
        client.websocket_connect("/ws/phone") as other_phone,
    ):
        for ws, device, device_token in (
            (paired_phone, "paired-phone", mine_token),
            (other_phone, "other-phone", other_token),
        ):
            hello = {"type": "hello", "protocol": 1, "device_id": device}
            ws.send_json({**hello, "device_token": device_token})
            _until(ws, "welcome")
        phones = client.get(f"/api/phones?token={token}").json()["phones"]
        assert [p["phone_id"] for p in phones] == ["paired-phone"]
        every = client.get(f"/api/phones?key={KEY}").json()["phones"]
        assert sorted(p["phone_id"] for p in every) == ["other-phone", "paired-phone"]
    # The report: a paired viewer's covers its phone's trials only, the key's every trial.
    reported = client.get(f"/api/report?token={token}&trackers=seed")
    assert reported.status_code == 200, reported.text
    assert reported.json()["trial_ids"] == [mine]
    every_report = client.get(f"/api/report?key={KEY}&trackers=seed").json()
    assert sorted(every_report["trial_ids"]) == sorted([mine, other])
    assert client.get(f"/api/report?ids={other}&token={token}").status_code == 404
    assert client.get(f"/api/report.csv?ids={other}&token={token}").status_code == 404
    assert client.get(f"/api/report.html?ids={mine}&token={token}").status_code == 200
    assert client.get("/api/report").status_code == 403
    csv = client.get(f"/api/trials/{mine}/trial.csv?key={KEY}").content
    assert client.post(f"/api/trials/import?token={token}", content=csv).status_code == 403
    assert client.post(f"/api/trials/import?key={KEY}", content=csv).status_code == 201


def test_a_phone_reads_only_its_own_calibrations(client: TestClient) -> None:
    _, token = _record(client, "phone-a", None)
    _, other_token = _record(client, "phone-b", None)
    assert client.get("/api/calibrations?device=phone-a").status_code == 403
    own = client.get("/api/calibrations?device=phone-a", headers={"X-Phonepose-Device": token})
    assert own.status_code == 200 and own.json()["calibrations"] == []
    assert (
        client.get(f"/api/calibrations?device=phone-a&device_token={other_token}").status_code
        == 403
    )
    assert client.get(f"/api/calibrations?device_token={token}").status_code == 403  # all devices
    choose = client.put(
        "/api/devices/phone-b/calibration",
        json={"calibration_id": None},
        headers={"X-Phonepose-Device": token},
    )
    assert choose.status_code == 403
    assert client.get(f"/api/calibrations?key={KEY}").status_code == 200
