"""Pairing: which viewer may see which phone.

A viewer gets a session: an unguessable token (kept by the viewer in localStorage, 192 random
bits) and a short pair code (6 characters from 32 unambiguous ones, about 30 bits, shown as a QR
code and as text). A phone that says hello with a pair code joins that session, and only viewers
of that session (or one holding the server's access key) see it. Codes are for people to type,
so they are only ever compared to existing sessions, never trusted as secrets on their own: a
wrong code gets an error and too many wrong codes close the connection.

Sessions are kept in a JSON file in the server's state folder, so a pairing survives a reload of
either page and a restart of the server.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
import os
import secrets
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

log = logging.getLogger("phonepose.pairing")

CODE_ALPHABET = "ABCDEFGHJKLMNPQRSTUVWXYZ23456789"  # no I, O, 0, 1: read aloud without doubt
CODE_LENGTH = 6
TOKEN_BYTES = 24
MAX_SESSIONS = 10_000  # oldest sessions are forgotten beyond this


@dataclass
class ViewerSession:
    token: str
    code: str
    created_ms: int
    phones: set[str] = field(default_factory=set)

    def to_json(self) -> dict[str, Any]:
        return {
            "token": self.token,
            "code": self.code,
            "created_ms": self.created_ms,
            "phones": sorted(self.phones),
        }


class Pairings:
    """Viewer sessions by token and by code; persisted to ``path`` when one is given."""

    def __init__(self, path: Path | None = None) -> None:
        self.path = path
        self._by_token: dict[str, ViewerSession] = {}
        self._by_code: dict[str, ViewerSession] = {}
        self._secret = secrets.token_bytes(32)  # signs device tokens; kept with the sessions
        self._load()
        if self.path is not None and not self.path.is_file():
            self._save()  # keep the secret, so device tokens survive a restart

    def device_token(self, device_id: str) -> str:
        """A phone's own credential for its calibrations over REST (given in ``welcome``)."""
        digest = hmac.new(self._secret, device_id.encode("utf-8"), hashlib.sha256).digest()
        return digest[:18].hex()

    def device_token_valid(self, device_id: str, token: str | None) -> bool:
        return bool(token) and hmac.compare_digest(self.device_token(device_id), str(token))

    def may_see(self, token: str, phone_id: str | None) -> bool:
        """May this viewer token see this phone's data (None: is the token known at all)?"""
        session = self._by_token.get(token)
        if session is None or not secrets.compare_digest(session.token, token):
            return False
        return phone_id is None or phone_id in session.phones

    def session(self, token: str | None) -> ViewerSession:
        """The session of this token, or a new one when the token is unknown or absent."""
        if token:
            known = self._by_token.get(token)
            if known is not None and secrets.compare_digest(known.token, token):
                return known
        return self._new()

    def by_token(self, token: str) -> ViewerSession | None:
        return self._by_token.get(token)

    def join(self, code: str, phone_id: str) -> ViewerSession | None:
        """Pair a phone with the session of this code; None when no session has it."""
        session = self._by_code.get(code)
        if session is None:
            return None
        if phone_id not in session.phones:
            session.phones.add(phone_id)
            self._save()
        return session

    def paired(self, phone_id: str) -> bool:
        return any(phone_id in s.phones for s in self._by_token.values())

    def _new(self) -> ViewerSession:
        while True:
            code = "".join(secrets.choice(CODE_ALPHABET) for _ in range(CODE_LENGTH))
            if code not in self._by_code:
                break
        session = ViewerSession(
            token=secrets.token_urlsafe(TOKEN_BYTES), code=code, created_ms=int(time.time() * 1000)
        )
        self._add(session)
        while len(self._by_token) > MAX_SESSIONS:
            oldest = min(self._by_token.values(), key=lambda s: s.created_ms)
            del self._by_token[oldest.token]
            del self._by_code[oldest.code]
        self._save()
        return session

    def _add(self, session: ViewerSession) -> None:
        self._by_token[session.token] = session
        self._by_code[session.code] = session

    def _load(self) -> None:
        if self.path is None or not self.path.is_file():
            return
        try:
            data = json.loads(self.path.read_text(encoding="utf-8"))
            if isinstance(data.get("secret"), str):
                self._secret = bytes.fromhex(data["secret"])
            for item in data["sessions"]:
                self._add(
                    ViewerSession(
                        token=str(item["token"]),
                        code=str(item["code"]),
                        created_ms=int(item["created_ms"]),
                        phones={str(p) for p in item["phones"]},
                    )
                )
        except (OSError, ValueError, KeyError, TypeError) as error:
            # A damaged file costs the pairings, never the server: viewers pair again.
            log.warning("pairings in %s not read (%s); starting without them", self.path, error)
            self._by_token.clear()
            self._by_code.clear()

    def _save(self) -> None:
        if self.path is None:
            return
        data = {
            "secret": self._secret.hex(),
            "sessions": [s.to_json() for s in self._by_token.values()],
        }
        temporary = self.path.with_name(self.path.name + ".tmp")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            descriptor = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            with os.fdopen(descriptor, "w", encoding="utf-8") as handle:
                json.dump(data, handle)
            os.replace(temporary, self.path)
        except OSError as error:
            log.warning("pairings not saved to %s: %s", self.path, error)
