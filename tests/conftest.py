"""Shared fixtures: repository paths and a FastAPI app on a temporary archive."""

from __future__ import annotations

from pathlib import Path

import pytest

REPOSITORY = Path(__file__).resolve().parents[1]
SHARED = REPOSITORY / "shared"


@pytest.fixture
def repository() -> Path:
    return REPOSITORY
