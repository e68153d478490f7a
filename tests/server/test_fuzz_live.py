"""Fuzzing the live path: a phone sends valid batches mixed with damaged messages (NaN, absurd
values, times backwards or repeated, gaps, duplicates, wrong types, unknown kinds, another
protocol version, junk). Whatever it sends, nothing corrupt reaches the archive, every stored
batch is one the phone was acknowledged, and the server keeps serving other phones."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from fuzzing import profile
from hypothesis import given
from hypothesis import strategies as st
from starlette.websockets import WebSocketDisconnect

from phonepose import protocol
from phonepose.app import create_app
from phonepose.archive import Archive
from phonepose.settings import Settings

DAMAGES = (
    "valid",
    "nan",
    "infinity",
    "huge",
    "time_backwards",
    "time_repeated",
    "seq_gap",
    "seq_repeat",
    "wrong_type",
    "unknown_type",
    "bad_json",
    "not_object",
    "hello_wrong_version",
    "hello_without_token",  # this phone's own device id, as another client would say it
    "hello_wrong_token",
)
# Device tokens the welcomes gave (the client is the module's: a device says hello many times).
TOKENS: dict[str, str] = {}


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> TestClient:
    root: Path = tmp_path_factory.mktemp("live-fuzz")
    settings = Settings(
        recordings=root / "recordings",
        state_dir=root / "state",
        web_dist=root / "no-web",
        https=False,
        tracker="seed",
        max_messages_per_s=10_000,  # the fuzzer sends fast; the rate limit has its own tests
    )
    return TestClient(create_app(settings))


def _message(damage: str, seq: int, t: float, draw: Any) -> tuple[str, bool]:
    """The text of one message and whether it is a batch the server should store."""
    samples: list[dict[str, Any]] = [
        {"t": t + k / 60.0, "a": [0.1, -0.2, 9.81], "w": [0.01, 0.0, -0.01]} for k in range(6)
    ]
    batch: dict[str, Any] = {"type": "batch", "seq": seq, "samples": samples}
    row = draw(st.integers(0, 5))
    if damage == "time_repeated" and seq == 0:
        row = max(row, 1)  # the first batch has no earlier sample to repeat
    if damage == "valid":
        return json.dumps(batch), True
    if damage in ("nan", "infinity", "huge"):
        value = {"nan": math.nan, "infinity": math.inf, "huge": 1e30}[damage]
        samples[row][draw(st.sampled_from(["a", "w"]))][draw(st.integers(0, 2))] = value
    elif damage == "time_backwards":
        batch["samples"] = [{**s, "t": t - 1.0 - k} for k, s in enumerate(samples)]
    elif damage == "time_repeated":
        samples[row]["t"] = samples[row - 1]["t"] if row else t - 1.0 / 60.0
    elif damage == "seq_gap":
        batch["seq"] = seq + draw(st.integers(1, 5))
    elif damage == "seq_repeat":
        batch["seq"] = max(seq - 1, 0) if seq else seq + 7
    elif damage == "wrong_type":
        samples[row]["a"] = draw(st.sampled_from(["9.81", [True, 0, 9.8], None, {"x": 1}]))
    elif damage == "unknown_type":
        batch["type"] = draw(st.sampled_from(["batches", "Batch", "", "pose", "ack"]))
    elif damage == "bad_json":
        return json.dumps(batch)[: draw(st.integers(0, 40))] + "}{", False
    elif damage == "not_object":
        return json.dumps(samples), False
    elif damage == "hello_wrong_version":
        return json.dumps({"type": "hello", "protocol": 2, "device_id": "fuzz-phone"}), False
    elif damage in ("hello_without_token", "hello_wrong_token"):
        hello: dict[str, Any] = {"type": "hello", "protocol": 1, "device_id": "fuzz-phone"}
        if draw(st.booleans()):
            hello["trial_id"] = draw(st.from_regex(r"\A[A-Za-z0-9_-]{1,64}\Z"))
        if damage == "hello_wrong_token":
            token = draw(st.from_regex(r"\A[A-Za-z0-9_-]{1,128}\Z"))
            hello["device_token"] = token if token != TOKENS.get("fuzz-phone") else token + "x"
        return json.dumps(hello), False
    return json.dumps(batch, allow_nan=True), False


def _hello(ws: Any, device_id: str) -> None:
    """hello with the device's token, once a welcome gave one; the welcome is checked."""
    hello = {"type": "hello", "protocol": 1, "device_id": device_id}
    if device_id in TOKENS:
        hello["device_token"] = TOKENS[device_id]
    ws.send_json(hello)
    welcome = _drain_to_pong_after(ws, 0)[0]
    assert welcome["type"] == "welcome", welcome
    TOKENS[device_id] = welcome["device_token"]


def _drain_to_pong(ws: Any, ping_id: int) -> list[dict[str, Any]]:
    out = []
    while True:
        message: dict[str, Any] = ws.receive_json()
        out.append(message)
        if message["type"] == "pong" and message["id"] == ping_id:
            return out


def _check_archive(archive: Archive, trial_id: str, acked: int) -> None:
    meta = archive.meta(trial_id)
    batches = list(archive.batches(trial_id))
    stored = [s for b in batches for s in b["samples"]]
    assert len(stored) == meta["samples"] == acked
    assert [b["seq"] for b in batches] == list(range(len(batches)))
    times = [s["t"] for s in stored]
    assert all(b > a for a, b in itertools.pairwise(times))
    for sample in stored:
        protocol.Sample.model_validate(sample)  # every stored value is one the protocol allows


@profile(0.5)
@given(st.lists(st.sampled_from(DAMAGES), min_size=1, max_size=25), st.data())
def test_damaged_messages_never_reach_the_archive(
    client: TestClient, damages: list[str], data: st.DataObject
) -> None:
    archive: Archive = client.app.state.archive  # type: ignore[attr-defined]
    acked = 0
    trial_id = ""
    try:
        with client.websocket_connect("/ws/phone") as ws:
            _hello(ws, "fuzz-phone")
            ws.send_json({"type": "trial_start", "name": "fuzz"})
            trial_id = next(
                m["trial_id"] for m in _drain_to_pong_after(ws, 1) if m["type"] == "trial_started"
            )
            seq, t = 0, 10.0
            for number, damage in enumerate(damages, start=2):
                text, good = _message(damage, seq, t, data.draw)
                ws.send_text(text)
                answers = _drain_to_pong_after(ws, number)
                acks = [m for m in answers if m["type"] == "ack"]
                errors = [m for m in answers if m["type"] == "error"]
                if good:
                    assert acks and acks[-1]["seq"] == seq and not errors, answers
                    acked, seq, t = acks[-1]["samples"], seq + 1, t + 0.1
                else:
                    assert not acks or damage == "seq_repeat", answers
                    assert errors or damage == "seq_repeat", answers
                    if damage.startswith("hello_") and damage != "hello_wrong_version":
                        assert [e["code"] for e in errors] == ["bad_device_token"], answers
            ws.send_json({"type": "trial_stop"})
            _drain_to_pong_after(ws, 999)
    except WebSocketDisconnect as closed:
        # protocol version, five refused tokens, too many errors
        assert closed.code in (4002, 4003, 4008), closed.code
    if trial_id:
        _check_archive(archive, trial_id, acked)
    # The server goes on serving another phone.
    with client.websocket_connect("/ws/phone") as other:
        _hello(other, "other-phone")


def _drain_to_pong_after(ws: Any, ping_id: int) -> list[dict[str, Any]]:
    """Everything the server answered to what was sent, up to the pong of a ping sent now."""
    ws.send_json({"type": "ping", "id": ping_id})
    return _drain_to_pong(ws, ping_id)
