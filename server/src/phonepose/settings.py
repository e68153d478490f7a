"""One settings object, validated at start-up.

Every knob can be set by an environment variable ``PHONEPOSE_<NAME>`` (upper case) or by the
matching ``phonepose serve`` flag (``--<name-with-dashes>``); flags win. The README's settings
table is this class.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError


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
        Path(".phonepose"), description="where the TLS certificate and key are kept"
    )
    web_dist: Path | None = Field(
        None, description="the built web app; default: web/dist next to the server folder"
    )
    tracker: str | None = Field(None, description="tracker for new trials; default: the best")
    public_host: str | None = Field(
        None, description="host name or address printed in the phone URL; default: the LAN address"
    )
    log_level: str = Field("info", description="uvicorn log level")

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
