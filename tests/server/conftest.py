"""Server tests run trackers on the event loop unless a test asks for worker processes.

A served app's default is one tracker worker process per core beyond the first; an app per
test would start one each (about a second, and a process that outlives a TestClient that is
never closed). Tests of the worker pool set ``tracker_workers`` themselves, and the
end-to-end tests run the real server with its default.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from phonepose import tracking


@pytest.fixture(autouse=True, scope="session")
def _trackers_in_process() -> Iterator[None]:
    # Session-wide, so apps that module-scoped fixtures build are covered too.
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(tracking, "default_workers", lambda: 0)
        yield
