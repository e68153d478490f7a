"""The WebSocket protocol, validated here and nowhere else.

Every message a phone or a viewer sends is parsed by :func:`parse_phone_message` or
:func:`parse_viewer_message` into a typed model; anything else becomes a
:class:`ProtocolError` with a stable ``code`` and a plain-language ``message``.
Inside the server, code trusts these types.

Units on the wire (see ``shared/protocol/README.md`` for the tables):
- ``t``: seconds, the phone's event timestamp (``event.timeStamp / 1000``), monotonic per page;
- ``a``: m/s², accelerometer including gravity, device frame (face up reads z ≈ +9.81);
- ``la``: m/s², the OS's gravity-free acceleration, device frame;
- ``w``: rad/s, angular rate about device x, y, z;
- ``q``: the OS orientation, scalar first, rotating device-frame vectors into the earth frame.

The JSON Schema in ``shared/protocol/schema.json`` is generated from these models
(``phonepose schema``) and a test keeps the committed copy equal to it.
"""

from __future__ import annotations

import itertools
import json
import math
from typing import Annotated, Any, Literal

import orjson
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, field_validator

PROTOCOL_VERSION = 1

MAX_SAMPLES_PER_BATCH = 1000
MAX_ABS_ACCELERATION = 2000.0  # m/s², about 200 g: beyond any phone accelerometer's range
MAX_ABS_ANGULAR_RATE = 200.0  # rad/s, beyond any phone gyroscope's range
MAX_TIME = 1e9  # s; an event timestamp is time since page load


class ProtocolError(Exception):
    """A message that cannot be accepted; ``code`` is stable, ``message`` is for people."""

    def __init__(
        self,
        code: str,
        message: str,
        *,
        seq: int | None = None,
        extra: dict[str, Any] | None = None,
    ) -> None:
        super().__init__(message)
        self.code = code
        self.message = message
        self.seq = seq
        # Machine-readable details a client acts on (out_of_order: expected_seq).
        self.extra = dict(extra or {})

    def to_message(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            **self.extra,
            "type": "error",
            "code": self.code,
            "message": self.message,
        }
        if self.seq is not None:
            out["seq"] = self.seq
        return out


class _Message(BaseModel):
    # strict: true/false and "1.5" are not numbers here (an int is still a float).
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


Name = Annotated[str, Field(max_length=200)]
Identifier = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_-]+$")]

# The numbers of samples and times are checked by pydantic's own (compiled) constraints, not
# by a Python function per field; _describe puts what they report in this module's words.
Time = Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=MAX_TIME)]
Acceleration = Annotated[
    float, Field(allow_inf_nan=False, ge=-MAX_ABS_ACCELERATION, le=MAX_ABS_ACCELERATION)
]
AngularRate = Annotated[
    float, Field(allow_inf_nan=False, ge=-MAX_ABS_ANGULAR_RATE, le=MAX_ABS_ANGULAR_RATE)
]
Acceleration3 = Annotated[list[Acceleration], Field(min_length=3, max_length=3)]
AngularRate3 = Annotated[list[AngularRate], Field(min_length=3, max_length=3)]
FiniteQuaternion = Annotated[
    list[Annotated[float, Field(allow_inf_nan=False)]], Field(min_length=4, max_length=4)
]
TIME_RULE = "t must be a finite time in seconds, 0 <= t <= 1e9"
# field → (what it is, its limit): the words for a sample's refused number
SAMPLE_FIELDS = {
    "a": ("acceleration", MAX_ABS_ACCELERATION),
    "la": ("acceleration", MAX_ABS_ACCELERATION),
    "w": ("angular rate", MAX_ABS_ANGULAR_RATE),
    "q": ("orientation", 1.0),
}
_LIMITS = ("finite_number", "greater_than_equal", "less_than_equal")


class Sample(_Message):
    """One motion event with the latest orientation event (device frame, SI units)."""

    t: Time = Field(description="s, event timestamp / 1000, strictly increasing")
    a: Acceleration3 = Field(description="m/s², acceleration including gravity, device frame")
    la: Acceleration3 | None = Field(default=None, description="m/s², OS linear acceleration")
    w: AngularRate3 | None = Field(default=None, description="rad/s, angular rate about x, y, z")
    q: FiniteQuaternion | None = Field(
        default=None, description="OS orientation [w,x,y,z], device→earth"
    )

    @field_validator("q")
    @classmethod
    def _orientation(cls, value: list[float] | None) -> list[float] | None:
        if value is None:
            return None
        w, x, y, z = value
        norm = math.sqrt(w * w + x * x + y * y + z * z)
        if abs(norm - 1.0) > 0.01:
            raise ValueError(f"orientation quaternion must have unit norm (got {norm:.4f})")
        return value


PairCode = Annotated[str, Field(pattern=r"^[A-HJ-NP-Z2-9]{6}$")]
# The phone's credential, as welcome gave it (the server's are 36 hex digits).
DeviceToken = Annotated[str, Field(min_length=1, max_length=128, pattern=r"^[A-Za-z0-9_-]+$")]
# The refusal of a hello that does not show the named device's token (see Hello.device_token).
BAD_DEVICE_TOKEN = "bad_device_token"
MAX_TRUTH_LENGTH = 1000.0  # m; a hand-held move is metres, not kilometres


class Hello(_Message):
    type: Literal["hello"]
    protocol: int
    device_id: Identifier = Field(description="kept by the phone across reloads")
    user_agent: Annotated[str, Field(max_length=500)] = ""
    label: Name = ""
    pair: PairCode | None = Field(default=None, description="a viewer's pair code")
    trial_id: Identifier | None = Field(
        default=None, description="the trial this phone still holds open (resumed if it can be)"
    )
    device_token: DeviceToken | None = Field(
        default=None,
        description="the token welcome gave this device; required with trial_id and for a "
        "device the server knows",
    )


class DistanceTruth(_Message):
    """The phone was moved this far, in a straight line, from rest to rest."""

    kind: Literal["distance"]
    distance_m: float = Field(gt=0.0, le=MAX_TRUTH_LENGTH, description="m")


class SemicircleTruth(_Message):
    """The thesis's experiment: half a circle of this radius, rest to rest."""

    kind: Literal["semicircle"]
    radius_m: float = Field(gt=0.0, le=MAX_TRUTH_LENGTH, description="m")


Truth = Annotated[DistanceTruth | SemicircleTruth, Field(discriminator="kind")]


class TrialStart(_Message):
    type: Literal["trial_start"]
    name: Name = ""
    kind: Literal["trial", "calibration", "measure", "lever_arm"] = "trial"
    tracker: Identifier | None = None
    truth: Truth | None = Field(default=None, description="ground truth the user states")
    calibration_id: Identifier | None = Field(
        default=None, description='null: the device\'s current calibration; "none": no calibration'
    )
    phone_width_m: float | None = Field(
        default=None,
        gt=0.0,
        le=0.3,
        description="m, kind lever_arm: the phone's width as the user gave it (checked against "
        "the distance between the two corners turned about)",
    )
    q_reference: Literal["absolute", "relative"] | None = Field(
        default=None,
        description="what the samples' q is, for the whole trial: absolute (the earth frame's y "
        "is north: deviceorientationabsolute, or iOS's webkitCompassHeading), relative (the "
        "yaw origin is arbitrary: deviceorientation), or null (not said, or no q)",
    )


class Batch(_Message):
    type: Literal["batch"]
    seq: int = Field(ge=0, description="numbered from 0 within a trial, no gaps")
    samples: Annotated[list[Sample], Field(min_length=1, max_length=MAX_SAMPLES_PER_BATCH)]

    @field_validator("samples")
    @classmethod
    def _increasing(cls, samples: list[Sample]) -> list[Sample]:
        for earlier, later in itertools.pairwise(samples):
            if later.t <= earlier.t:
                raise ValueError("sample times must increase strictly within a batch")
        return samples


class TrialStop(_Message):
    type: Literal["trial_stop"]


class Ping(_Message):
    type: Literal["ping"]
    id: int = 0


class Visibility(_Message):
    """The page was hidden or shown (events may pause while hidden): marked on the trial."""

    type: Literal["visibility"]
    hidden: bool
    t: Time = Field(description="s, the same clock as sample times")


PhoneMessageTypes = Hello | TrialStart | Batch | TrialStop | Ping | Visibility
PhoneMessage = Annotated[PhoneMessageTypes, Field(discriminator="type")]


class Watch(_Message):
    """A viewer names the phones it wants poses of; an empty list means all it may see."""

    type: Literal["watch"]
    phone_ids: Annotated[list[Identifier], Field(max_length=100)] = []


ViewerMessage = Annotated[Watch | Ping, Field(discriminator="type")]

_phone_adapter: TypeAdapter[PhoneMessageTypes] = TypeAdapter(PhoneMessage)
_viewer_adapter: TypeAdapter[Watch | Ping] = TypeAdapter(ViewerMessage)

PHONE_TYPES = ("hello", "trial_start", "batch", "trial_stop", "ping", "visibility")
VIEWER_TYPES = ("watch", "ping")


def _describe(error: ValidationError) -> str:
    parts: list[str] = []
    for item in error.errors():
        loc = item["loc"][1:]
        rule = _rule(loc, item["type"])
        if rule is not None and loc[0] == "samples":  # said of the field, as the phone page does
            loc = loc[:3]
        text = rule or str(item["msg"]).removeprefix("Value error, ")
        part = f"{'.'.join(str(p) for p in loc) or 'message'}: {text}"
        if part not in parts:
            parts.append(part)
            if len(parts) == 3:
                break
    return "; ".join(parts)


def _rule(loc: tuple[Any, ...], kind: str) -> str | None:
    """The words for a time, or a sample's number, that a constraint refused (None:
    pydantic's own words)."""
    if kind not in _LIMITS:
        return None
    if loc == ("t",) or (len(loc) == 3 and loc[0] == "samples" and loc[2] == "t"):
        return TIME_RULE
    if len(loc) != 4 or loc[0] != "samples" or loc[2] not in SAMPLE_FIELDS:
        return None  # a sample's number is at (samples, k, field, axis)
    what, limit = SAMPLE_FIELDS[loc[2]]
    if kind == "finite_number":
        return f"{what} has a value that is not a finite number"
    return f"{what} has |value| > {limit:g}, beyond any phone sensor"


def _decode(text: str | bytes, types: tuple[str, ...]) -> dict[str, Any]:
    try:
        # orjson first (several times faster); what it refuses, the standard parser reads again
        # so odd input gets the same answer either way (NaN literals, huge integers, ...).
        data = orjson.loads(text)
    except orjson.JSONDecodeError:
        data = _decode_slowly(text)
    if not isinstance(data, dict):
        raise ProtocolError("bad_message", "a message must be a JSON object")
    kind = data.get("type")
    if kind not in types:
        raise ProtocolError(
            "unknown_type",
            f"unknown message type {kind!r}; expected one of {', '.join(types)}",
            seq=_seq_of(data),
        )
    return data


def _decode_slowly(text: str | bytes) -> Any:
    try:
        return json.loads(text)
    except (ValueError, UnicodeDecodeError):
        raise ProtocolError("bad_json", "the message is not valid JSON") from None
    except RecursionError:  # thousands of nested brackets: no message of ours looks like that
        raise ProtocolError("bad_json", "the message is nested too deeply") from None


def _seq_of(data: dict[str, Any]) -> int | None:
    seq = data.get("seq")
    return seq if isinstance(seq, int) and not isinstance(seq, bool) else None


def parse_phone_message(text: str | bytes) -> PhoneMessageTypes:
    return parse_phone_message_and_data(text)[0]


def parse_phone_message_and_data(text: str | bytes) -> tuple[PhoneMessageTypes, dict[str, Any]]:
    """The typed message, and the JSON object it was validated from (what the phone sent, so a
    batch's samples can be stored exactly as received without encoding the model again)."""
    data = _decode(text, PHONE_TYPES)
    if data["type"] == "hello" and data.get("protocol") != PROTOCOL_VERSION:
        raise ProtocolError(
            "protocol_version",
            f"this server speaks protocol {PROTOCOL_VERSION}, the phone sent "
            f"{data.get('protocol')!r}; reload the phone page",
        )
    try:
        message = _phone_adapter.validate_python(data)
    except ValidationError as error:
        raise ProtocolError("invalid", _describe(error), seq=_seq_of(data)) from None
    if isinstance(message, Hello) and message.trial_id is not None and message.device_token is None:
        # Whether a device without trial_id must show its token is the hub's to say (it knows
        # which devices it has seen); resuming a trial always needs it.
        raise ProtocolError(
            BAD_DEVICE_TOKEN,
            "a hello that resumes a trial must carry the device_token its welcome gave; "
            "without it, say hello as a new device",
        )
    return message, data


def parse_viewer_message(text: str | bytes) -> Watch | Ping:
    data = _decode(text, VIEWER_TYPES)
    try:
        return _viewer_adapter.validate_python(data)
    except ValidationError as error:
        raise ProtocolError("invalid", _describe(error)) from None


def json_schema() -> dict[str, Any]:
    """The JSON Schema of every message a client may send, for shared/protocol/schema.json."""
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "phonepose protocol",
        "version": PROTOCOL_VERSION,
        "phone": _phone_adapter.json_schema(),
        "viewer": _viewer_adapter.json_schema(),
    }
