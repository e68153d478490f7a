"""The archive's SQLite index: a cache of every trial's metadata for listing and searching.

The trial folders are the truth; this index (``<recordings>/index.sqlite3``, WAL mode) only
makes listing fast and can always be rebuilt from them (``Archive.reindex``, ``phonepose
archive reindex``). Only :mod:`phonepose.archive` uses it.
"""

from __future__ import annotations

import json
import math
import sqlite3
import threading
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

INDEX_SCHEMA = 1  # PRAGMA user_version; another value means: rebuild

_COLUMNS = (
    "trial_id",
    "created_ms",
    "name",
    "kind",
    "status",
    "phone_id",
    "label",
    "user_agent",
    "tracker",
    "samples",
    "duration_s",
    "has_truth",
    "calibration_id",
    "tags",
    "format_version",
    "meta",
)

_SCHEMA = """
CREATE TABLE IF NOT EXISTS trials (
    trial_id TEXT PRIMARY KEY,
    created_ms INTEGER NOT NULL,
    name TEXT NOT NULL,
    kind TEXT NOT NULL,
    status TEXT NOT NULL,
    phone_id TEXT,
    label TEXT NOT NULL,
    user_agent TEXT NOT NULL,
    tracker TEXT,
    samples INTEGER NOT NULL,
    duration_s REAL,
    has_truth INTEGER NOT NULL,
    calibration_id TEXT,
    tags TEXT NOT NULL,
    format_version INTEGER NOT NULL,
    meta TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS trials_newest ON trials (created_ms DESC, trial_id DESC);
CREATE INDEX IF NOT EXISTS trials_phone ON trials (phone_id);
"""


@dataclass(frozen=True)
class Query:
    """Filters of a trial listing; None means "any"."""

    q: str | None = None  # words in name, label, id, phone, browser or tags
    device: str | None = None  # phone_id
    tracker: str | None = None
    kind: str | None = None
    status: str | None = None
    has_truth: bool | None = None
    calibration_id: str | None = None  # trials that used this calibration
    limit: int = 50
    offset: int = 0

    def matches(self, meta: dict[str, Any]) -> bool:
        """The same filter in Python, for a listing without a usable index."""
        if self.device is not None and meta.get("phone_id") != self.device:
            return False
        if self.tracker is not None and meta.get("tracker") != self.tracker:
            return False
        if self.kind is not None and meta.get("kind") != self.kind:
            return False
        if self.status is not None and meta.get("status") != self.status:
            return False
        if self.calibration_id is not None and meta.get("calibration_id") != self.calibration_id:
            return False
        if self.has_truth is not None and has_truth(meta) != self.has_truth:
            return False
        if self.q:
            haystack = " ".join(str(v) for v in _searchable(meta)).lower()
            return all(word in haystack for word in self.q.lower().split())
        return True


def json_safe(value: Any) -> Any:
    """The value as plain JSON: NaN and infinities become null, numpy arrays and scalars
    lists and numbers, tuples lists."""
    if isinstance(value, float):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, np.generic):
        return json_safe(value.item())
    return value


def has_truth(meta: dict[str, Any]) -> bool:
    return meta.get("truth") is not None


def _searchable(meta: dict[str, Any]) -> list[Any]:
    return [
        meta.get("trial_id") or "",
        meta.get("name") or "",
        meta.get("label") or "",
        meta.get("phone_id") or "",
        meta.get("user_agent") or "",
        " ".join(str(tag) for tag in meta.get("tags") or []),
    ]


def _row(meta: dict[str, Any]) -> tuple[Any, ...]:
    return (
        meta["trial_id"],
        int(meta.get("created_ms") or 0),
        str(meta.get("name") or ""),
        str(meta.get("kind") or ""),
        str(meta.get("status") or ""),
        meta.get("phone_id"),
        str(meta.get("label") or ""),
        str(meta.get("user_agent") or ""),
        meta.get("tracker"),
        int(meta.get("samples") or 0),
        meta.get("duration_s"),
        int(has_truth(meta)),
        meta.get("calibration_id"),
        " ".join(str(tag) for tag in meta.get("tags") or []),
        int(meta.get("format_version") or 1),
        json.dumps(json_safe(meta), sort_keys=True, allow_nan=False),
    )


def _like(text: str) -> str:
    escaped = text.replace("\\", "\\\\").replace("%", "\\%").replace("_", "\\_")
    return f"%{escaped}%"


class Index:
    """One connection shared by the server's threads, serialized by a lock."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._lock = threading.Lock()
        self._connection = self._connect()

    def _connect(self) -> sqlite3.Connection:
        connection = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        try:
            connection.execute("PRAGMA journal_mode=WAL")
            connection.execute("PRAGMA synchronous=NORMAL")  # a cache: the folders are the truth
            version = connection.execute("PRAGMA user_version").fetchone()[0]
            if version != INDEX_SCHEMA:
                connection.execute("DROP TABLE IF EXISTS trials")
                connection.executescript(_SCHEMA)
                connection.execute(f"PRAGMA user_version={INDEX_SCHEMA}")
            else:
                connection.executescript(_SCHEMA)
        except sqlite3.Error:
            connection.close()
            raise
        return connection

    def close(self) -> None:
        with self._lock:
            self._connection.close()

    def put(self, meta: dict[str, Any]) -> None:
        placeholders = ",".join("?" * len(_COLUMNS))
        with self._lock:
            self._connection.execute(
                f"INSERT OR REPLACE INTO trials ({','.join(_COLUMNS)}) VALUES ({placeholders})",
                _row(meta),
            )

    def remove(self, trial_id: str) -> None:
        with self._lock:
            self._connection.execute("DELETE FROM trials WHERE trial_id = ?", (trial_id,))

    def replace_all(self, metas: Iterable[dict[str, Any]]) -> int:
        """The whole index from these metas, in one transaction; the number stored."""
        rows = [_row(meta) for meta in metas]
        placeholders = ",".join("?" * len(_COLUMNS))
        with self._lock:
            connection = self._connection
            connection.execute("BEGIN IMMEDIATE")
            try:
                connection.execute("DELETE FROM trials")
                connection.executemany(
                    f"INSERT INTO trials ({','.join(_COLUMNS)}) VALUES ({placeholders})", rows
                )
            except sqlite3.Error:
                connection.execute("ROLLBACK")
                raise
            connection.execute("COMMIT")
        return len(rows)

    def search(self, query: Query) -> tuple[list[dict[str, Any]], int]:
        """The matching metas, newest first, one page of them, and how many match in all."""
        where: list[str] = []
        parameters: list[Any] = []
        for column, value in (
            ("phone_id", query.device),
            ("tracker", query.tracker),
            ("kind", query.kind),
            ("status", query.status),
            ("calibration_id", query.calibration_id),
        ):
            if value is not None:
                where.append(f"{column} = ?")
                parameters.append(value)
        if query.has_truth is not None:
            where.append("has_truth = ?")
            parameters.append(int(query.has_truth))
        for word in (query.q or "").split():
            fields = ("trial_id", "name", "label", "phone_id", "user_agent", "tags")
            where.append("(" + " OR ".join(f"{f} LIKE ? ESCAPE '\\'" for f in fields) + ")")
            parameters.extend([_like(word)] * len(fields))
        clause = (" WHERE " + " AND ".join(where)) if where else ""
        with self._lock:
            total = int(
                self._connection.execute(
                    f"SELECT COUNT(*) FROM trials{clause}", parameters
                ).fetchone()[0]
            )
            rows = self._connection.execute(
                f"SELECT meta FROM trials{clause} ORDER BY created_ms DESC, trial_id DESC "
                "LIMIT ? OFFSET ?",
                [*parameters, query.limit, query.offset],
            ).fetchall()
        return [json.loads(row[0]) for row in rows], total
