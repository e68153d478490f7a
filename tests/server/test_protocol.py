"""The protocol parser against the shared example messages, and the committed schema."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from phonepose import protocol
from phonepose.protocol import Batch, ProtocolError

EXAMPLES = Path(__file__).resolve().parents[2] / "shared" / "protocol" / "examples"
GOOD = sorted((EXAMPLES / "good").glob("*.json"))
BAD = sorted((EXAMPLES / "bad").glob("*.json"))


def test_examples_exist() -> None:
    assert len(GOOD) >= 5 and len(BAD) >= 10


@pytest.mark.parametrize("path", GOOD, ids=lambda p: p.stem)
def test_good_examples_are_accepted(path: Path) -> None:
    message = protocol.parse_phone_message(path.read_text())
    assert message.type == json.loads(path.read_text())["type"]


@pytest.mark.parametrize("path", BAD, ids=lambda p: p.stem)
def test_bad_examples_get_their_error_code(path: Path) -> None:
    case = json.loads(path.read_text())
    with pytest.raises(ProtocolError) as caught:
        protocol.parse_phone_message(case["message"])
    assert caught.value.code == case["expect"]
    assert caught.value.message  # a sentence for people, never empty
    assert "Traceback" not in caught.value.message


def test_batch_keeps_values_and_nulls() -> None:
    message = protocol.parse_phone_message((EXAMPLES / "good" / "batch.json").read_text())
    assert isinstance(message, Batch)
    assert message.samples[0].a == [0.1, -0.2, 9.8]
    assert message.samples[2].w is None and message.samples[2].q is None


def test_error_carries_the_batch_seq() -> None:
    text = json.dumps({"type": "batch", "seq": 4, "samples": [{"t": 1, "a": [0, 0, float("inf")]}]})
    with pytest.raises(ProtocolError) as caught:
        protocol.parse_phone_message(text)
    assert caught.value.seq == 4
    assert caught.value.to_message() == {
        "type": "error",
        "code": "invalid",
        "seq": 4,
        "message": caught.value.message,
    }


def test_viewer_messages() -> None:
    assert protocol.parse_viewer_message('{"type": "watch", "phone_ids": ["a1"]}').type == "watch"
    with pytest.raises(ProtocolError) as caught:
        protocol.parse_viewer_message('{"type": "batch"}')
    assert caught.value.code == "unknown_type"


def test_committed_schema_is_generated_from_the_models() -> None:
    committed = json.loads((EXAMPLES.parent / "schema.json").read_text())
    assert committed == json.loads(json.dumps(protocol.json_schema())), (
        "shared/protocol/schema.json is stale: run `.venv/bin/phonepose schema --write`"
    )
