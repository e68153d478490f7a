"""Property-based tests of the protocol parser: whatever arrives, the answer is a typed message
or a ProtocolError with the code that names the problem; valid messages round-trip."""

from __future__ import annotations

import copy
import json
import math
from typing import Any

import pytest
from fuzzing import profile
from hypothesis import assume, given
from hypothesis import strategies as st

from phonepose import protocol
from phonepose.protocol import ProtocolError

IDENTIFIER = st.from_regex(r"\A[A-Za-z0-9_-]{1,64}\Z")
PAIR_CODE = st.from_regex(r"\A[A-HJ-NP-Z2-9]{6}\Z")
DEVICE_TOKEN = st.from_regex(r"\A[A-Za-z0-9_-]{1,128}\Z")
TEXT = st.text(max_size=40)


def _finite(limit: float) -> st.SearchStrategy[float]:
    return st.floats(-limit, limit, allow_nan=False, allow_infinity=False)


VECTOR_A = st.lists(_finite(protocol.MAX_ABS_ACCELERATION), min_size=3, max_size=3)
VECTOR_W = st.lists(_finite(protocol.MAX_ABS_ANGULAR_RATE), min_size=3, max_size=3)


@st.composite
def unit_quaternions(draw: st.DrawFn) -> list[float]:
    q = draw(st.lists(_finite(1.0), min_size=4, max_size=4))
    norm = math.sqrt(sum(v * v for v in q))
    assume(norm > 0.1)
    return [v / norm for v in q]


@st.composite
def samples(draw: st.DrawFn, t: float) -> dict[str, Any]:
    sample: dict[str, Any] = {"t": t, "a": draw(VECTOR_A)}
    if draw(st.booleans()):
        sample["w"] = draw(VECTOR_W)
    if draw(st.booleans()):
        sample["q"] = draw(unit_quaternions())
    if draw(st.booleans()):
        sample["la"] = draw(VECTOR_A)
    return sample


@st.composite
def batches(draw: st.DrawFn) -> dict[str, Any]:
    count = draw(st.integers(1, 12))
    t = draw(st.floats(0.0, 1e6))
    rows = []
    for _ in range(count):
        rows.append(draw(samples(t)))
        t += draw(st.floats(1e-3, 10.0))
    return {"type": "batch", "seq": draw(st.integers(0, 2**53)), "samples": rows}


@st.composite
def hellos(draw: st.DrawFn) -> dict[str, Any]:
    message: dict[str, Any] = {"type": "hello", "protocol": 1, "device_id": draw(IDENTIFIER)}
    if draw(st.booleans()):
        message["user_agent"] = draw(st.text(max_size=500))
    if draw(st.booleans()):
        message["label"] = draw(st.text(max_size=200))
    if draw(st.booleans()):
        message["pair"] = draw(st.none() | PAIR_CODE)
    if draw(st.booleans()):
        message["device_token"] = draw(st.none() | DEVICE_TOKEN)
    if draw(st.booleans()):
        message["trial_id"] = draw(st.none() | IDENTIFIER)
        if message["trial_id"] is not None and message.get("device_token") is None:
            message["device_token"] = draw(DEVICE_TOKEN)  # resuming needs one
    return message


TRUTH = (
    st.none()
    | st.fixed_dictionaries(
        {"kind": st.just("distance"), "distance_m": st.floats(1e-6, protocol.MAX_TRUTH_LENGTH)}
    )
    | st.fixed_dictionaries(
        {"kind": st.just("semicircle"), "radius_m": st.floats(1e-6, protocol.MAX_TRUTH_LENGTH)}
    )
)

TRIAL_STARTS = st.fixed_dictionaries(
    {"type": st.just("trial_start")},
    optional={
        "name": st.text(max_size=200),
        "kind": st.sampled_from(["trial", "calibration", "measure"]),
        "tracker": st.none() | IDENTIFIER,
        "truth": TRUTH,
        "calibration_id": st.none() | IDENTIFIER,
    },
)
OTHERS = st.one_of(
    st.just({"type": "trial_stop"}),
    st.fixed_dictionaries({"type": st.just("ping")}, optional={"id": st.integers(-(2**63), 2**63)}),
    st.fixed_dictionaries(
        {"type": st.just("visibility"), "hidden": st.booleans(), "t": st.floats(0.0, 1e9)}
    ),
)
PHONE_MESSAGES = st.one_of(batches(), hellos(), TRIAL_STARTS, OTHERS)
VIEWER_MESSAGES = st.one_of(
    st.fixed_dictionaries(
        {"type": st.just("watch")},
        optional={"phone_ids": st.lists(IDENTIFIER, max_size=12)},
    ),
    st.fixed_dictionaries({"type": st.just("ping")}, optional={"id": st.integers(-(2**63), 2**63)}),
)
JSON = st.recursive(
    st.none()
    | st.booleans()
    | st.integers()
    | st.floats()  # NaN and ±Infinity too: Python's json writes and reads them
    | st.text(max_size=20),
    lambda children: (
        st.lists(children, max_size=5) | st.dictionaries(st.text(max_size=10), children, max_size=5)
    ),
    max_leaves=20,
)


def _parse_or_error(parse: Any, text: str | bytes) -> Any:
    try:
        return parse(text)
    except ProtocolError as error:
        message = error.to_message()
        assert message["type"] == "error" and message["code"] == error.code
        assert error.message and json.dumps(message, allow_nan=False)  # sendable as it is
        return error


def _without_none(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _without_none(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_without_none(v) for v in value]
    return value


def _same(parsed: Any, sent: dict[str, Any]) -> None:
    """Every field sent comes back unchanged (defaults fill the rest; null is absent)."""
    dumped = parsed.model_dump(mode="json", exclude_none=True)
    for key, value in _without_none(sent).items():
        assert dumped[key] == value, key


# -- never anything but ProtocolError ------------------------------------------------------


@profile()
@given(st.text(max_size=200) | st.binary(max_size=200))
def test_any_text_or_bytes_gives_a_message_or_a_protocol_error(data: str | bytes) -> None:
    _parse_or_error(protocol.parse_phone_message, data)
    _parse_or_error(protocol.parse_viewer_message, data)


@profile()
@given(JSON)
def test_any_json_value_gives_a_message_or_a_protocol_error(value: Any) -> None:
    text = json.dumps(value)
    _parse_or_error(protocol.parse_phone_message, text)
    _parse_or_error(protocol.parse_viewer_message, text)


@st.composite
def mutated(draw: st.DrawFn) -> dict[str, Any]:
    """A valid phone message with one value somewhere replaced by any JSON value."""
    message = copy.deepcopy(draw(PHONE_MESSAGES))  # st.just gives the same object each time
    node: Any = message
    while True:
        keys = list(node) if isinstance(node, dict) else list(range(len(node)))
        key = draw(st.sampled_from(keys))
        child = node[key]
        if isinstance(child, dict | list) and child and draw(st.booleans()):
            node = child
            continue
        node[key] = draw(JSON)
        out: dict[str, Any] = message
        return out


@profile()
@given(mutated())
def test_a_mutated_message_gives_a_message_or_a_protocol_error(message: dict[str, Any]) -> None:
    result = _parse_or_error(protocol.parse_phone_message, json.dumps(message))
    seq = message.get("seq")
    if isinstance(result, ProtocolError) and isinstance(seq, int) and not isinstance(seq, bool):
        assert result.seq == seq  # the phone learns which batch was refused


# -- valid messages round-trip -------------------------------------------------------------


@profile()
@given(PHONE_MESSAGES)
def test_a_valid_phone_message_round_trips(message: dict[str, Any]) -> None:
    parsed = protocol.parse_phone_message(json.dumps(message))
    assert parsed.type == message["type"]
    _same(parsed, message)
    again = protocol.parse_phone_message(json.dumps(parsed.model_dump(mode="json")))
    assert again == parsed


@profile()
@given(VIEWER_MESSAGES)
def test_a_valid_viewer_message_round_trips(message: dict[str, Any]) -> None:
    parsed = protocol.parse_viewer_message(json.dumps(message).encode("utf-8"))
    _same(parsed, message)
    assert protocol.parse_viewer_message(json.dumps(parsed.model_dump(mode="json"))) == parsed


# -- each problem its own code -------------------------------------------------------------


def _error(message: Any) -> ProtocolError:
    with pytest.raises(ProtocolError) as caught:
        protocol.parse_phone_message(json.dumps(message))
    return caught.value


FIELDS = st.sampled_from([("a", 0), ("a", 2), ("w", 1), ("la", 0), ("q", 3)])


@profile(0.5)
@given(batches(), st.data(), FIELDS, st.sampled_from([math.nan, math.inf, -math.inf]))
def test_nan_and_infinity_are_refused_as_not_finite(
    batch: dict[str, Any], data: st.DataObject, where: tuple[str, int], bad: float
) -> None:
    row = data.draw(st.integers(0, len(batch["samples"]) - 1))
    sample = batch["samples"][row]
    name, axis = where
    sample.setdefault(name, [0.0, 0.0, 0.0, 1.0] if name == "q" else [0.0, 0.0, 0.0])
    sample[name][axis] = bad
    error = _error(batch)
    assert error.code == "invalid" and "finite" in error.message
    assert error.seq == batch["seq"] and f"samples.{row}.{name}" in error.message


@profile(0.5)
@given(batches(), st.data())
def test_a_non_finite_time_is_refused(batch: dict[str, Any], data: st.DataObject) -> None:
    row = data.draw(st.integers(0, len(batch["samples"]) - 1))
    batch["samples"][row]["t"] = data.draw(st.sampled_from([math.nan, math.inf, -1.0, 2e9]))
    error = _error(batch)
    assert error.code == "invalid" and f"samples.{row}.t" in error.message


@profile(0.5)
@given(
    batches(),
    st.data(),
    st.sampled_from(
        [
            ("a", protocol.MAX_ABS_ACCELERATION),
            ("la", protocol.MAX_ABS_ACCELERATION),
            ("w", protocol.MAX_ABS_ANGULAR_RATE),
        ]
    ),
    st.floats(1.0001, 1e300),
    st.booleans(),
)
def test_absurd_magnitudes_are_refused_as_beyond_any_sensor(
    batch: dict[str, Any],
    data: st.DataObject,
    where: tuple[str, float],
    factor: float,
    negative: bool,
) -> None:
    name, limit = where
    row = data.draw(st.integers(0, len(batch["samples"]) - 1))
    vector = batch["samples"][row].setdefault(name, [0.0, 0.0, 0.0])
    vector[data.draw(st.integers(0, 2))] = (-1 if negative else 1) * limit * factor
    error = _error(batch)
    assert error.code == "invalid" and "beyond any phone sensor" in error.message


@profile(0.5)
@given(unit_quaternions(), st.floats(1.02, 1e6) | st.floats(0.0, 0.98))
def test_a_quaternion_that_is_not_unit_is_refused(q: list[float], scale: float) -> None:
    sample: dict[str, Any] = {"t": 1.0, "a": [0, 0, 9.8], "q": [v * scale for v in q]}
    batch = {"type": "batch", "seq": 0, "samples": [sample]}
    error = _error(batch)
    assert error.code == "invalid" and "unit norm" in error.message


@profile(0.5)
@given(batches(), st.data(), st.booleans())
def test_times_that_go_backwards_or_repeat_within_a_batch_are_refused(
    batch: dict[str, Any], data: st.DataObject, repeat: bool
) -> None:
    rows = batch["samples"]
    assume(len(rows) >= 2)
    k = data.draw(st.integers(1, len(rows) - 1))
    earlier = rows[k - 1]["t"]
    rows[k]["t"] = earlier if repeat else data.draw(st.floats(0.0, earlier))
    error = _error(batch)
    assert error.code == "invalid" and "increase strictly" in error.message
    assert error.seq == batch["seq"]


# Values no JSON number reading could turn into the field's type.
WRONG_TYPES: dict[str, st.SearchStrategy[Any]] = {
    "number": st.text(alphabet="abcxyz ", max_size=5)
    | st.lists(st.integers(), max_size=2)
    | st.none()
    | st.dictionaries(TEXT, TEXT, max_size=2),
    "vector": st.text(max_size=5) | st.integers() | st.none() | st.lists(st.floats(), max_size=2),
    "integer": st.text(alphabet="abcxyz ", max_size=5) | st.floats(0.5, 0.9) | st.none(),
}


@profile(0.5)
@given(batches(), st.data(), st.sampled_from(["t", "a", "seq", "samples"]))
def test_wrong_types_are_refused_as_invalid(
    batch: dict[str, Any], data: st.DataObject, name: str
) -> None:
    if name == "seq":
        batch["seq"] = data.draw(WRONG_TYPES["integer"])
    elif name == "samples":
        batch["samples"] = data.draw(
            st.text(max_size=5) | st.just([]) | st.dictionaries(TEXT, TEXT)
        )
    else:
        kind = "number" if name == "t" else "vector"
        batch["samples"][0][name] = data.draw(WRONG_TYPES[kind])
    error = _error(batch)
    assert error.code == "invalid"
    assert name in error.message


@pytest.mark.parametrize(
    ("name", "value"),
    [("t", True), ("t", "1.5"), ("a", [True, 0.0, 9.8]), ("a", ["1", 0.0, 9.8]), ("seq", "3")],
)
def test_booleans_and_numeric_strings_are_refused_as_numbers(name: str, value: Any) -> None:
    batch: dict[str, Any] = {"type": "batch", "seq": 0, "samples": [{"t": 1.0, "a": [0, 0, 9.8]}]}
    if name == "seq":
        batch["seq"] = value
    else:
        batch["samples"][0][name] = value
    assert _error(batch).code == "invalid"


@profile(0.5)
@given(JSON.filter(lambda v: v not in protocol.PHONE_TYPES), st.dictionaries(TEXT, JSON))
def test_unknown_message_kinds_are_refused_as_unknown_type(kind: Any, rest: dict[str, Any]) -> None:
    error = _error({**rest, "type": kind})
    assert error.code == "unknown_type" and "expected one of" in error.message


@profile(0.5)
@given(hellos(), JSON.filter(lambda v: v != 1))
def test_another_protocol_version_is_refused_as_protocol_version(
    hello: dict[str, Any], version: Any
) -> None:
    error = _error({**hello, "protocol": version})
    assert error.code == "protocol_version" and "reload the phone page" in error.message


@profile(0.5)
@given(hellos().filter(lambda h: h.get("trial_id") is not None))
def test_resuming_without_a_device_token_is_refused_as_bad_device_token(
    hello: dict[str, Any],
) -> None:
    for without in (
        {k: v for k, v in hello.items() if k != "device_token"},
        {**hello, "device_token": None},
    ):
        assert _error(without).code == "bad_device_token"


@profile(0.5)
@given(hellos(), st.one_of(st.just(""), JSON.filter(lambda v: not isinstance(v, str | None))))
def test_a_device_token_that_is_not_a_token_is_refused_as_invalid(
    hello: dict[str, Any], token: Any
) -> None:
    error = _error({**hello, "device_token": token})
    assert error.code == "invalid" and "device_token" in error.message


@profile(0.5)
@given(JSON.filter(lambda v: not isinstance(v, dict)))
def test_json_that_is_not_an_object_is_refused_as_bad_message(value: Any) -> None:
    assert _error(value).code == "bad_message"


@profile(0.5)
@given(st.text(max_size=50))
def test_text_that_is_not_json_is_refused_as_bad_json(text: str) -> None:
    try:
        json.loads(text)
    except ValueError:
        pass
    else:
        assume(False)
    with pytest.raises(ProtocolError) as caught:
        protocol.parse_phone_message(text)
    assert caught.value.code == "bad_json"


@pytest.mark.parametrize("parse", [protocol.parse_phone_message, protocol.parse_viewer_message])
def test_deeply_nested_json_is_refused_as_bad_json(parse: Any) -> None:
    depth = 100_000  # 200 kB: well inside max_message_bytes
    with pytest.raises(ProtocolError) as caught:
        parse("[" * depth + "]" * depth)
    assert caught.value.code == "bad_json"
