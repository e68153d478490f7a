"""One settings object, validated at start-up.

Every knob can be set by an environment variable ``PHONEPOSE_<NAME>`` (upper case) or by the
matching ``phonepose serve`` flag (``--<name-with-dashes>``); flags win. The README's settings
table is this class.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any, Literal
from urllib.parse import urlsplit

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

MIB = 1024 * 1024
PROTOCOL_MAX_BATCH_SAMPLES = 1000  # protocol.MAX_SAMPLES_PER_BATCH; the wire never allows more
ACCESS_KEY_PATTERN = r"^[A-Za-z0-9_-]{16,128}$"  # URL-safe, so it fits in ?key= unescaped


class SettingsError(ValueError):
    """A setting has a value that cannot work; the message says which and why."""


class Settings(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    http_host: str = Field("127.0.0.1", description="address of the plain-HTTP server (laptop)")
    http_port: int = Field(8000, ge=0, le=65535, description="port of the plain-HTTP server")
    https: bool = Field(True, description="also serve HTTPS for phones on the LAN")
    https_host: str = Field(
        "0.0.0.0",
        description="address of the HTTPS server; 0.0.0.0 answers on the LAN and 127.0.0.1",
    )
    https_port: int = Field(8443, ge=0, le=65535, description="port of the HTTPS server")
    recordings: Path = Field(Path("recordings"), description="the trial archive folder")
    state_dir: Path = Field(
        Path(".phonepose"), description="where the TLS certificate, keys and access key are kept"
    )
    web_dist: Path | None = Field(
        None, description="the built web app; default: web/dist next to the server folder"
    )
    tracker: str | None = Field(None, description="tracker for new trials; default: the best")
    public_host: str | None = Field(
        None, description="host name or address printed in the phone URL; default: the LAN address"
    )
    log_level: str = Field("info", description="uvicorn log level")

    # -- limits: every input has one, so one client cannot starve the others ------------------
    max_message_bytes: int = Field(
        MIB,
        ge=1024,
        le=64 * MIB,
        description="bytes, the largest WebSocket message; a 60 Hz batch of 6 samples is ~1 kB, "
        "a full 1000-sample batch ~250 kB",
    )
    max_batch_samples: int = Field(
        PROTOCOL_MAX_BATCH_SAMPLES,
        ge=1,
        le=PROTOCOL_MAX_BATCH_SAMPLES,
        description="samples in one batch (the protocol allows at most 1000: 16 s at 60 Hz)",
    )
    max_messages_per_s: float = Field(
        50.0,
        gt=0,
        description="messages per second one WebSocket may send, averaged over a second; a "
        "phone sends 10 batches/s, so 50 leaves room for resends after a reconnect",
    )
    max_connections_per_client: int = Field(
        8,
        ge=1,
        description="open WebSockets from one IP address (a phone page and a few viewer tabs)",
    )
    max_phones: int = Field(
        250, ge=1, description="phones known to the server at once (a classroom is ~30)"
    )
    phone_timeout_s: float = Field(
        30.0,
        gt=0,
        description="s without any message before a phone's connection is dropped and its "
        "trial closed (a phone that vanished without closing)",
    )
    resume_window_s: float = Field(
        300.0,
        gt=0,
        description="s a disconnected phone's open trial waits for the phone to come back and "
        "resume it before the trial is closed (Wi-Fi drops, a phone put to sleep)",
    )
    commit_interval_s: float = Field(
        0.2,
        ge=0.0,
        le=5.0,
        description="s between commit rounds: each writes and fsyncs the batches every phone "
        "sent since the last, then acknowledges them (acks come only after the fsync; a phone "
        "keeps what is not acknowledged)",
    )
    commit_sync: Literal["filesystem", "file"] = Field(
        "filesystem",
        description="how a commit round makes its batches durable: filesystem, one syncfs of "
        "the archive's file system for every phone's batches (Linux; elsewhere file); file, "
        "one fsync per trial",
    )
    tracker_workers: int | None = Field(
        None,
        ge=0,
        le=64,
        description="processes that run the trackers, so they use the cores the server's "
        "networking does not; 0: in the server's own process; default: one per core beyond "
        "the first",
    )
    max_upload_bytes: int = Field(
        64 * MIB, ge=1024, description="bytes, the largest HTTP request body (a CSV import)"
    )

    # -- access -------------------------------------------------------------------------------
    access_key: str | None = Field(
        None,
        pattern=ACCESS_KEY_PATTERN,
        description="key that lets a viewer see and download every phone and trial (16-128 of "
        "A-Z a-z 0-9 _ -); default: generated at first start and kept in the state folder",
    )
    allowed_origins: list[str] = Field(
        default_factory=list,
        description="extra web origins (scheme://host:port, comma-separated) whose pages may "
        "open the WebSockets; the server's own address and loopback always may",
    )

    @field_validator("allowed_origins", mode="before")
    @classmethod
    def _split_origins(cls, value: Any) -> Any:
        if isinstance(value, str):
            return [part for part in (p.strip() for p in value.split(",")) if part]
        return value

    @field_validator("allowed_origins")
    @classmethod
    def _check_origins(cls, value: list[str]) -> list[str]:
        out = []
        for origin in value:
            parts = urlsplit(origin.lower().rstrip("/"))
            if parts.scheme not in ("http", "https") or not parts.hostname or parts.path:
                raise ValueError(f"{origin!r} is not an origin like https://host:port")
            if not re.fullmatch(r"[a-z0-9.:\[\]-]+", parts.netloc):
                raise ValueError(f"{origin!r} has characters a host name cannot have")
            out.append(f"{parts.scheme}://{parts.netloc}")
        return out

    def resolved_web_dist(self) -> Path:
        if self.web_dist is not None:
            return self.web_dist
        # server/src/phonepose/settings.py → repository root / web / dist
        return Path(__file__).resolve().parents[3] / "web" / "dist"


def load_settings(overrides: dict[str, Any] | None = None) -> Settings:
    """Settings from PHONEPOSE_* variables, then ``overrides`` (flags), validated."""
    values: dict[str, Any] = {}
    for name in Settings.model_fields:
        env = os.environ.get(f"PHONEPOSE_{name.upper()}")
        if env is not None and env != "":
            values[name] = env
    for name, value in (overrides or {}).items():
        if value is not None:
            values[name] = value
    try:
        return Settings(**values)
    except ValidationError as error:
        first = error.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        raise SettingsError(f"setting {where}: {first['msg']}") from None
