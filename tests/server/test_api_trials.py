"""The archive's REST API: listing, downloads, import, delete, runs, calibrations, refused ids,
the OpenAPI document, and storage failures seen by a phone."""

from __future__ import annotations

import errno
import io
import json
import os
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from starlette.testclient import WebSocketTestSession

from phonepose import api_trials, archive_runs
from phonepose import archive as archive_module
from phonepose.app import create_app
from phonepose.archive import SAMPLES, Archive
from phonepose.canonical_csv import write_csv
from phonepose.core import trackers
from phonepose.core.samples import Recording
from phonepose.core.simulate import simulate
from phonepose.settings import Settings

GRAVITY = 9.80665


@pytest.fixture
def client(tmp_path: Path) -> TestClient:
    settings = Settings.model_validate(
        {
            "recordings": tmp_path / "recordings",
            "state_dir": tmp_path / "state",
            "web_dist": tmp_path / "no-web",
            "https": False,
        }
    )
    return TestClient(create_app(settings))


def _archive(client: TestClient) -> Archive:
    found: Archive = client.app.state.archive  # type: ignore[attr-defined]
    return found


def _rows(recording: Recording) -> list[dict[str, Any]]:
    samples = recording.samples
    rows = []
    for k in range(len(samples)):
        row: dict[str, Any] = {
            "t": float(samples.t[k]),
            "a": [float(v) for v in samples.accelerometer[k]],
            "w": [float(v) for v in samples.gyroscope[k]],
        }
        rows.append(row)
    return rows


def _stored_trial(client: TestClient, *, batches: int = 2, close: bool = True, **meta: Any) -> str:
    archive = _archive(client)
    writer = archive.create(phone_id=meta.pop("phone_id", "phone-a"), **meta)
    for seq in range(batches):
        samples = [
            {"t": 1.0 + (3 * seq + k) / 60, "a": [0.0, 0.0, GRAVITY], "w": [0.0, 0.0, 0.0]}
            for k in range(3)
        ]
        writer.append(seq, samples, received_ms=0)
    if close:
        writer.close()
    return writer.trial_id


def _import(client: TestClient, recording: Recording, name: str = "sim") -> dict[str, Any]:
    response = client.post(f"/api/trials/import?name={name}", content=write_csv(recording))
    assert response.status_code == 201, response.text
    meta: dict[str, Any] = response.json()
    return meta


def test_list_filters_and_pages(client: TestClient) -> None:
    ids = [
        _stored_trial(client, name=f"trial {word}", phone_id=f"p{k % 3}", tracker="seed")
        for k, word in enumerate(("alpha", "bravo", "charlie", "delta", "echo"))
    ]
    measure = _stored_trial(client, name="tape", kind="measure", phone_id="p0")
    recording = _stored_trial(client, name="open", close=False, phone_id="p9")
    body = client.get("/api/trials").json()
    assert body["total"] == 7 and body["limit"] == 50 and body["offset"] == 0
    assert body["trials"][0]["trial_id"] == recording  # newest first
    page = client.get("/api/trials?limit=2&offset=1").json()
    assert [t["trial_id"] for t in page["trials"]] == [t["trial_id"] for t in body["trials"][1:3]]
    assert page["total"] == 7
    assert client.get("/api/trials?device=p0").json()["total"] == 3
    assert client.get("/api/trials?device=p0&kind=measure").json()["trials"][0]["trial_id"] == (
        measure
    )
    assert client.get("/api/trials?status=recording").json()["total"] == 1
    assert client.get("/api/trials?tracker=seed").json()["total"] == 5
    found = client.get("/api/trials?q=Trial%20DELTA").json()
    assert found["total"] == 1 and found["trials"][0]["trial_id"] == ids[3]
    assert client.get("/api/trials?has_truth=true").json()["total"] == 0
    truth = _import(client, simulate("line_30cm", seed=2, ideal=True))
    listed = client.get("/api/trials?has_truth=true").json()
    assert [t["trial_id"] for t in listed["trials"]] == [truth["trial_id"]]
    assert client.get("/api/trials?status=imported").json()["total"] == 1
    for bad in ("limit=0", "limit=501", "offset=-1", "status=lost", "kind=x", "q=" + "x" * 201):
        assert client.get(f"/api/trials?{bad}").status_code == 422, bad


def test_meta_and_downloads(client: TestClient) -> None:
    trial_id = _stored_trial(client, batches=3, name="downloads")
    meta = client.get(f"/api/trials/{trial_id}").json()
    assert meta["samples"] == 9 and meta["status"] == "complete" and meta["format_version"] == 2
    lines = client.get(f"/api/trials/{trial_id}/samples.jsonl").text.splitlines()
    assert [json.loads(line)["seq"] for line in lines] == [0, 1, 2]
    csv = client.get(f"/api/trials/{trial_id}/trial.csv")
    assert csv.headers["content-type"].startswith("text/csv")
    assert csv.text == _archive(client).export_csv(trial_id)
    empty = _stored_trial(client, batches=0)
    assert client.get(f"/api/trials/{empty}/trial.csv").status_code == 409


def test_zip_holds_csv_jsonl_meta_calibration_and_results(client: TestClient) -> None:
    archive = _archive(client)
    calibration_id = archive.save_calibration(
        "phone-a",
        {"method": "six_face", "bias": [0, 0, 0], "gain": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]},
    )
    imported = _import(client, simulate("line_30cm", seed=3))
    trial_id = imported["trial_id"]
    archive.update_meta(trial_id, calibration_id=calibration_id)
    assert client.post(f"/api/trials/{trial_id}/runs?tracker=seed").status_code == 200
    response = client.get(f"/api/trials/{trial_id}/trial.zip")
    assert response.status_code == 200 and response.headers["content-type"] == "application/zip"
    with zipfile.ZipFile(io.BytesIO(response.content)) as bundle:
        names = set(bundle.namelist())
        version = trackers.version("seed")
        assert names == {
            f"{trial_id}/{name}"
            for name in (
                "trial.csv",
                "samples.jsonl",
                "meta.json",
                "truth.json",
                "calibration.json",
                f"results/seed@{version}.json",
            )
        }
        assert bundle.read(f"{trial_id}/trial.csv").decode() == archive.export_csv(trial_id)
        assert (
            bundle.read(f"{trial_id}/samples.jsonl")
            == (archive.folder(trial_id) / SAMPLES).read_bytes()
        )
        stored = json.loads(bundle.read(f"{trial_id}/calibration.json"))
        assert stored["calibration_id"] == calibration_id


def test_import_refuses_bad_input_with_what_is_wrong(
    client: TestClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    cases = {
        b"": "empty",
        b"t,ax\n0,1\n": "missing required columns",
        b"t,ax,ay,az,wx,wy,wz\n": "no data rows",
        b"t,ax,ay,az,wx,wy,wz\n0,0,0,9.8,0,0,0\n0,0,0,9.8,0,0,0\n": "increasing",
        b"\x00\x01binary": "NUL",
    }
    for body, reason in cases.items():
        response = client.post("/api/trials/import", content=body)
        assert response.status_code == 422, body
        assert reason in response.json()["detail"], response.json()
    monkeypatch.setattr(api_trials, "MAX_IMPORT_BYTES", 10)
    assert client.post("/api/trials/import", content=b"t" * 11).status_code == 413
    assert client.post("/api/trials/import?name=" + "n" * 201, content=b"x").status_code == 422
    assert client.get("/api/trials").json()["total"] == 0


def test_export_import_export_is_byte_identical_with_truth(client: TestClient) -> None:
    recording = simulate("l_shape", seed=4)
    first = _import(client, recording, name="first")
    exported = client.get(f"/api/trials/{first['trial_id']}/trial.csv").content
    second = _import(client, Recording(samples=recording.samples, truth=recording.truth))
    again = client.post("/api/trials/import?name=again", content=exported).json()
    assert client.get(f"/api/trials/{again['trial_id']}/trial.csv").content == exported
    assert client.get(f"/api/trials/{second['trial_id']}/trial.csv").content == exported
    assert first["truth"] == {"kind": "trajectory"} and first["status"] == "imported"


def test_delete(client: TestClient) -> None:
    trial_id = _stored_trial(client)
    open_trial = _stored_trial(client, close=False)
    assert client.delete(f"/api/trials/{open_trial}").status_code == 409
    assert client.delete(f"/api/trials/{trial_id}").status_code == 204
    assert client.get(f"/api/trials/{trial_id}").status_code == 404
    assert client.delete(f"/api/trials/{trial_id}").status_code == 404
    assert [t["trial_id"] for t in client.get("/api/trials").json()["trials"]] == [open_trial]


def test_bad_ids_and_traversal_are_refused(client: TestClient, tmp_path: Path) -> None:
    secret = tmp_path / "secret.txt"
    secret.write_text("do not serve me")
    (tmp_path / "recordings" / "secret.txt").write_text("do not serve me")
    trial_id = _stored_trial(client)
    probes = [
        "/api/trials/..%2F..%2Fsecret.txt",
        "/api/trials/..%2Fsecret.txt/trial.csv",
        f"/api/trials/..%2F{trial_id}/samples.jsonl",
        f"/api/trials/{trial_id}%2F..%2F..%2Fsecret.txt",
        "/api/trials/%2Fetc%2Fpasswd",
        f"/api/trials/{'%2F'.join(str(secret).split('/'))}/samples.jsonl",
        "/api/trials/" + "2" * 300,
        "/api/trials/20260101-000000-zzzzzz",
        "/api/trials/20260101-000000-abcdef",  # well formed, absent
        "/api/trials/secret.txt/trial.zip",
        f"/api/trials/{trial_id}/runs/..%2F..%2Fsecret.txt",
        "/api/calibrations/..%2Fsecret.txt",
        "/api/calibrations/cal-..%2F..%2Fsecret",
        "/api/calibrations/" + "c" * 300,
    ]
    for probe in probes:
        response = client.get(probe)
        assert response.status_code in (404, 422), (probe, response.status_code)
        assert "do not serve me" not in response.text
    for probe in probes[:4]:
        assert client.delete(probe).status_code in (404, 405, 422), probe
    assert secret.exists()
    put = client.put("/api/devices/" + "d" * 201 + "/calibration", json={"calibration_id": None})
    assert put.status_code == 422
    put = client.put("/api/devices/p/calibration", json={"calibration_id": "../../secret"})
    assert put.status_code == 404


def _counting_replay(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    calls: list[str] = []
    real: Callable[..., Any] = archive_runs.replay

    def counting(recording: Recording, tracker_name: str | None = None, **kwargs: Any) -> Any:
        calls.append(str(tracker_name))
        return real(recording, tracker_name, **kwargs)

    monkeypatch.setattr(archive_runs, "replay", counting)
    return calls


def test_runs_are_computed_once_per_tracker_and_version(
    client: TestClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls = _counting_replay(monkeypatch)
    trial_id = _import(client, simulate("line_30cm", seed=5))["trial_id"]
    assert client.get(f"/api/trials/{trial_id}/runs").json() == {"runs": []}
    first = client.post(f"/api/trials/{trial_id}/runs?tracker=seed")
    assert first.status_code == 200, first.text
    run = first.json()
    assert run["tracker"] == "seed" and run["tracker_version"] == trackers.version("seed")
    trajectory = run["trajectory"]
    n = len(trajectory["t"])
    assert n == _archive(client).meta(trial_id)["samples"]
    assert len(trajectory["p"]) == len(trajectory["q"]) == len(trajectory["rest"]) == n
    assert trajectory["p"][0] == pytest.approx([0.0, 0.0, 0.0], abs=1e-6)
    second = client.post(f"/api/trials/{trial_id}/runs?tracker=seed").json()
    got = client.get(f"/api/trials/{trial_id}/runs/seed").json()
    assert second == run and got == run and calls == ["seed"]  # served from storage
    stored = _archive(client).folder(trial_id) / "results" / f"seed@{run['tracker_version']}.json"
    assert json.loads(stored.read_text()) == run
    listed = client.get(f"/api/trials/{trial_id}/runs").json()["runs"]
    assert listed == [
        {
            "tracker": "seed",
            "tracker_version": run["tracker_version"],
            "computed_ms": run["computed_ms"],
            "calibration_id": None,
            "current": True,
        }
    ]
    client.post(f"/api/trials/{trial_id}/runs?tracker=seed&force=true")
    assert calls == ["seed", "seed"]
    monkeypatch.setattr(archive_runs.trackers, "version", lambda name: "999")
    newer = client.get(f"/api/trials/{trial_id}/runs/seed").json()
    assert newer["tracker_version"] == "999" and calls == ["seed"] * 3
    assert stored.exists() and stored.with_name("seed@999.json").exists()
    assert client.post(f"/api/trials/{trial_id}/runs?tracker=nope").status_code == 422
    assert client.get(f"/api/trials/{trial_id}/runs/nope").status_code == 422
    empty = _stored_trial(client, batches=0)
    assert client.post(f"/api/trials/{empty}/runs?tracker=seed").status_code == 422


def test_run_figures_against_a_truth_trajectory(client: TestClient) -> None:
    recording = simulate("line_30cm", seed=6, ideal=True)
    trial_id = _import(client, recording)["trial_id"]
    figures = client.post(f"/api/trials/{trial_id}/runs?tracker=smoother").json()["figures"]
    assert figures["truth_distance_m"] == pytest.approx(0.3, abs=0.01)
    assert figures["endpoint_error_m"] is not None and figures["endpoint_error_m"] < 0.05
    assert len(figures["per_axis_error_pct"]) == 3
    assert figures["path_length_m"] >= 0.25 and figures["duration_s"] > 1
    tracked = sum(v * v for v in figures["endpoint_m"]) ** 0.5
    assert tracked == pytest.approx(0.3, abs=0.05)


def test_run_figures_for_stated_distance_and_semicircle_truth(client: TestClient) -> None:
    recording = simulate("line_30cm", seed=7, ideal=True)
    archive = _archive(client)
    ids = {}
    for kind, truth in (
        ("distance", {"kind": "distance", "distance_m": 0.5}),
        ("semicircle", {"kind": "semicircle", "radius_m": 0.25}),
    ):
        writer = archive.create(phone_id="p", truth=truth)
        rows = _rows(recording)
        for seq, start in enumerate(range(0, len(rows), 30)):
            writer.append(seq, rows[start : start + 30], received_ms=0)
        writer.close()
        ids[kind] = writer.trial_id
    distance = client.post(f"/api/trials/{ids['distance']}/runs?tracker=smoother").json()
    figures = distance["figures"]
    tracked = sum(v * v for v in figures["endpoint_m"]) ** 0.5
    assert figures["endpoint_error_m"] is None and figures["truth_distance_m"] == 0.5
    assert figures["distance_error_m"] == pytest.approx(abs(tracked - 0.5))
    semicircle = client.post(f"/api/trials/{ids['semicircle']}/runs?tracker=smoother").json()
    figures = semicircle["figures"]
    assert figures["truth_distance_m"] == 0.5
    assert figures["truth_path_length_m"] == pytest.approx(0.785398, abs=1e-6)
    assert figures["distance_error_m"] == pytest.approx(abs(tracked - 0.5), abs=1e-9)


def test_a_run_uses_the_trials_calibration(client: TestClient) -> None:
    archive = _archive(client)
    calibration_id = archive.save_calibration(
        "p", {"method": "six_face", "bias": [0.5, 0, 0], "gain": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}
    )
    recording = simulate("line_30cm", seed=8, ideal=True)
    ids = []
    for chosen in (None, calibration_id):
        writer = archive.create(phone_id="p", calibration_id=chosen)
        for seq, start in enumerate(range(0, len(recording.samples), 40)):
            writer.append(seq, _rows(recording)[start : start + 40], received_ms=0)
        writer.close()
        ids.append(writer.trial_id)
    used = client.get(f"/api/trials?calibration={calibration_id}").json()["trials"]
    assert [t["trial_id"] for t in used] == [ids[1]]  # the calibration's trials
    plain = client.post(f"/api/trials/{ids[0]}/runs?tracker=seed").json()
    calibrated = client.post(f"/api/trials/{ids[1]}/runs?tracker=seed").json()
    assert plain["calibration_id"] is None and calibrated["calibration_id"] == calibration_id
    # A 0.5 m/s² bias removed over the whole trial moves the seed tracker's end point.
    assert plain["figures"]["endpoint_m"] != pytest.approx(calibrated["figures"]["endpoint_m"])


def test_calibration_routes(client: TestClient) -> None:
    archive = _archive(client)
    summary = {
        "method": "four_pose",
        "bias": [0.01, 0.02, 0.03],
        "gain": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
        "poses": [{"label": "face up", "residual_mg": 1.0, "samples": 100}],
        "verdict": "good",
        "verdict_text": "good",
    }
    first = archive.save_calibration("phone-a", {**summary, "created_ms": 1})
    second = archive.save_calibration("phone-a", {**summary, "created_ms": 2})
    other = archive.save_calibration("phone-b", summary)
    listed = client.get("/api/calibrations?device=phone-a").json()
    assert [c["calibration_id"] for c in listed["calibrations"]] == [second, first]
    assert listed["current"] == {"phone-a": second}
    assert len(client.get("/api/calibrations").json()["calibrations"]) == 3
    one = client.get(f"/api/calibrations/{first}").json()
    assert one["bias"] == summary["bias"] and one["device_id"] == "phone-a"
    assert client.get("/api/calibrations/cal-20200101-000000-000000").status_code == 404
    chosen = client.put("/api/devices/phone-a/calibration", json={"calibration_id": first})
    assert chosen.status_code == 200 and chosen.json()["calibration"]["calibration_id"] == first
    assert archive.current_calibration("phone-a")["calibration_id"] == first  # type: ignore[index]
    missing = {"calibration_id": "cal-20200101-000000-000000"}
    assert client.put("/api/devices/phone-a/calibration", json=missing).status_code == 404
    extra = {"calibration_id": first, "x": 1}
    assert client.put("/api/devices/phone-a/calibration", json=extra).status_code == 422
    cleared = client.put("/api/devices/phone-b/calibration", json={"calibration_id": None})
    assert cleared.json() == {"device_id": "phone-b", "calibration_id": None, "calibration": None}
    assert archive.calibration(other)["device_id"] == "phone-b"  # kept, just not current


def test_every_archive_route_is_documented(client: TestClient) -> None:
    schema = client.get("/openapi.json").json()
    expected = {
        ("get", "/api/trials"),
        ("post", "/api/trials/import"),
        ("get", "/api/trials/{trial_id}"),
        ("delete", "/api/trials/{trial_id}"),
        ("get", "/api/trials/{trial_id}/trial.csv"),
        ("get", "/api/trials/{trial_id}/samples.jsonl"),
        ("get", "/api/trials/{trial_id}/trial.zip"),
        ("get", "/api/trials/{trial_id}/runs"),
        ("post", "/api/trials/{trial_id}/runs"),
        ("get", "/api/trials/{trial_id}/runs/{tracker}"),
        ("get", "/api/calibrations"),
        ("get", "/api/calibrations/{calibration_id}"),
        ("put", "/api/devices/{device_id}/calibration"),
    }
    found = {(m, p) for p, item in schema["paths"].items() for m in item}
    assert expected <= found
    for method, path in expected:
        operation = schema["paths"][path][method]
        assert operation.get("summary"), (method, path)
        assert (
            "200" in operation["responses"]
            or "201" in operation["responses"]
            or ("204" in operation["responses"])
        )
    assert "TrialMeta" in schema["components"]["schemas"]
    assert "Run" in schema["components"]["schemas"]


# -- through the phone's WebSocket -----------------------------------------------------------


def _receive_until(ws: WebSocketTestSession, kind: str) -> dict[str, Any]:
    for _ in range(50):
        message: dict[str, Any] = ws.receive_json()
        if message["type"] == kind:
            return message
    raise AssertionError(f"no {kind} message")


def _batch(seq: int, start: int, count: int = 3) -> dict[str, Any]:
    samples = [
        {"t": 10.0 + (start + k) / 60, "a": [0.0, 0.0, GRAVITY], "w": [0.0, 0.0, 0.0]}
        for k in range(count)
    ]
    return {"type": "batch", "seq": seq, "samples": samples}


def _start(ws: WebSocketTestSession, device_id: str) -> str:
    ws.send_json({"type": "hello", "protocol": 1, "device_id": device_id, "user_agent": "t"})
    _receive_until(ws, "welcome")
    ws.send_json({"type": "trial_start", "name": device_id, "calibration_id": "none"})
    trial_id: str = _receive_until(ws, "trial_started")["trial_id"]
    return trial_id


def test_a_full_disk_gives_the_phone_a_storage_error_and_the_server_keeps_serving(
    client: TestClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    real_write = os.write

    def full(descriptor: int, data: Any) -> int:
        if os.readlink(f"/proc/self/fd/{descriptor}").endswith(SAMPLES):
            real_write(descriptor, bytes(data)[:10])  # part of the line, then the disk is full
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_write(descriptor, data)

    with client.websocket_connect("/ws/phone") as phone:
        trial_id = _start(phone, "phone-full")
        phone.send_json(_batch(0, 0))
        _receive_until(phone, "ack")
        with monkeypatch.context() as patch:
            patch.setattr(archive_module.os, "write", full)
            phone.send_json(_batch(1, 3))
            error = _receive_until(phone, "error")
            assert error["code"] == "storage" and error["seq"] == 1
            assert "disk is full" in error["message"]
            assert client.get("/api/health").status_code == 200
            assert client.get(f"/api/trials/{trial_id}").json()["samples"] == 3
        phone.send_json(_batch(1, 3))  # the phone sends it again once there is room
        assert _receive_until(phone, "ack")["seq"] == 1
        phone.send_json({"type": "trial_stop"})
        _receive_until(phone, "trial_stopped")
    lines = (_archive(client).folder(trial_id) / SAMPLES).read_text().splitlines()
    assert [json.loads(line)["seq"] for line in lines] == [0, 1]  # no torn half line between


def test_many_phones_record_at_once(client: TestClient) -> None:
    phones = 8
    batches = 6
    sockets: list[WebSocketTestSession] = []
    ids: list[str] = []
    try:
        for k in range(phones):
            socket = client.websocket_connect("/ws/phone").__enter__()
            sockets.append(socket)
            ids.append(_start(socket, f"phone-{k}"))
        for seq in range(batches):  # interleaved: every phone's trial is open at once
            for socket in sockets:
                socket.send_json(_batch(seq, 3 * seq))
            for socket in sockets:
                assert _receive_until(socket, "ack")["seq"] == seq
        for socket in sockets:
            socket.send_json({"type": "trial_stop"})
            _receive_until(socket, "trial_stopped")
    finally:
        for socket in sockets:
            socket.__exit__(None, None, None)
    archive = _archive(client)
    assert len(set(ids)) == phones
    for k, trial_id in enumerate(ids):
        meta = archive.meta(trial_id)
        assert meta["phone_id"] == f"phone-{k}" and meta["samples"] == 3 * batches
        assert [s["t"] for s in archive.samples(trial_id)] == [
            s["t"] for seq in range(batches) for s in _batch(seq, 3 * seq)["samples"]
        ]
    assert client.get("/api/trials?status=complete").json()["total"] == phones


def test_an_unusable_recordings_folder_still_serves_and_tells_the_phone(tmp_path: Path) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    settings = Settings.model_validate(
        {
            "recordings": blocker / "recordings",  # cannot be created: its parent is a file
            "state_dir": tmp_path / "state",
            "web_dist": tmp_path / "no-web",
            "https": False,
        }
    )
    client = TestClient(create_app(settings))
    assert client.get("/api/health").status_code == 200
    assert client.get("/api/trials").json()["total"] == 0
    with client.websocket_connect("/ws/phone") as phone:
        phone.send_json({"type": "hello", "protocol": 1, "device_id": "p", "user_agent": "t"})
        _receive_until(phone, "welcome")
        phone.send_json({"type": "trial_start", "calibration_id": "none"})
        error = _receive_until(phone, "error")
        assert error["code"] == "storage"
        assert error["message"].startswith("could not create the trial")
    assert client.get("/api/health").status_code == 200


# -- imports of the apps' exports ------------------------------------------------------------


def test_an_app_export_imports_with_its_source_kept(client: TestClient) -> None:
    from exports import sensor_logger, source

    poses = source("four-pose", seed=9)
    response = client.post(
        "/api/trials/import?filename=2026-01-01_00-00-00.zip",
        content=sensor_logger(poses, platform="ios"),
        headers={"Content-Type": "application/zip"},
    )
    assert response.status_code == 201, response.text
    meta = response.json()
    assert meta["name"] == "2026-01-01_00-00-00" and meta["label"] == "iPhone 13"
    assert meta["status"] == "imported" and meta["user_agent"] == "Sensor Logger 1.40.1"
    found = meta["source"]
    assert found["format"] == "sensor-logger" and found["platform"] == "ios"
    assert found["sensors"] == ["accelerometer", "gyroscope", "orientation", "linear acceleration"]
    assert found["rates_hz"]["gyroscope"] == pytest.approx(50.0, rel=1e-3)
    assert "Gyroscope.csv" in found["files"] and found["start_ms"] > 1_700_000_000_000
    assert "gyroscope's timestamps" in found["time_base"]

    # Round trip: the trial's CSV imported again gives the same bytes; so does its trial ZIP.
    exported = client.get(f"/api/trials/{meta['trial_id']}/trial.csv").content
    again = client.post("/api/trials/import?name=again", content=exported).json()
    assert client.get(f"/api/trials/{again['trial_id']}/trial.csv").content == exported
    bundle = client.get(f"/api/trials/{meta['trial_id']}/trial.zip").content
    reimported = client.post("/api/trials/import", content=bundle).json()
    assert reimported["name"] == meta["name"] and reimported["source"]["format"] == "phonepose"
    assert client.get(f"/api/trials/{reimported['trial_id']}/trial.csv").content == exported

    run = client.post(f"/api/trials/{meta['trial_id']}/runs?tracker=smoother-os")
    assert run.status_code == 200, run.text  # the OS orientation came from Orientation.csv


def test_a_refused_export_says_why_and_stores_nothing(client: TestClient) -> None:
    from exports import phyphox_raw_acceleration, sensor_logger, source, zipped

    poses = source("four-pose", seed=9)
    cases = {
        sensor_logger(poses, total=False, gravity=False): "no gravity",
        phyphox_raw_acceleration(poses): "no gyroscope",
        zipped({"readme.txt": b"hello"}): "zip of something else",
    }
    for body, reason in cases.items():
        response = client.post("/api/trials/import", content=body)
        assert response.status_code == 422
        assert reason in response.json()["detail"]
    forced = client.post("/api/trials/import?format=phyphox", content=sensor_logger(poses))
    assert forced.status_code == 422 and "not phyphox" in forced.json()["detail"]
    assert client.get("/api/trials").json()["total"] == 0
    assert list((_archive(client).root).glob("2*")) == []
