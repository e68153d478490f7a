"""schemathesis against the served OpenAPI: every REST operation, with generated parameters
and bodies (valid and invalid), answers without a server error, with a JSON error body when it
refuses, and with the security headers.

schemathesis's own pytest plugin does not run on this pytest; its hypothesis strategies
(``operation.as_strategy()``) do, one test per operation of the schema the app serves.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Any

import pytest
import schemathesis
from fastapi import FastAPI
from fastapi.testclient import TestClient
from fuzzing import profile
from hypothesis import given
from schemathesis.checks import not_a_server_error

from phonepose.app import create_app
from phonepose.archive import Archive
from phonepose.core import simulate
from phonepose.settings import Settings

# Operations that compute over every stored trial are slow per call; they get fewer examples.
SLOW = ("/api/report",)


def _settings(root: Path) -> Settings:
    return Settings(
        recordings=root / "recordings",
        state_dir=root / "state",
        web_dist=root / "no-web",
        https=False,
    )


def _operations() -> list[tuple[str, str]]:
    """(method, path) of every operation in the OpenAPI (the schema needs no data)."""
    with tempfile.TemporaryDirectory() as folder:
        spec = create_app(_settings(Path(folder))).openapi()
    return sorted(
        (method, path)
        for path, item in spec["paths"].items()
        for method in item
        if method in ("get", "put", "post", "delete", "patch")
    )


OPERATIONS = _operations()


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory) -> FastAPI:
    app = create_app(_settings(tmp_path_factory.mktemp("api")))
    archive: Archive = app.state.archive
    # One stored trial, so that some generated requests reach real data.
    archive.import_recording(
        simulate.simulate("line_30cm", seed=1),
        name="fuzz",
        tracker=None,
        phone_id=None,
        user_agent="import",
    )
    return app


@pytest.fixture(scope="module")
def api_schema(app: FastAPI) -> Any:
    return schemathesis.openapi.from_asgi("/openapi.json", app)


def _header(response: Any, name: str) -> str:
    for key, value in response.headers.items():
        if key.lower() == name:
            return str(value[0] if isinstance(value, list) else value)
    return ""


def _check(case: Any) -> None:
    response = case.call()
    case.validate_response(response, checks=[not_a_server_error])
    if response.status_code >= 400:
        content_type = _header(response, "content-type")
        assert content_type.startswith("application/json"), (response.status_code, content_type)
        body = json.loads(response.content)
        assert isinstance(body, dict) and "detail" in body, body
    assert _header(response, "content-security-policy").startswith("default-src 'self'")
    assert _header(response, "x-content-type-options") == "nosniff"


def test_the_schema_lists_the_trial_routes() -> None:
    paths = {path for _, path in OPERATIONS}
    assert "/api/trials" in paths and "/api/trials/{trial_id}" in paths
    assert len(OPERATIONS) >= 10


@pytest.mark.parametrize(("method", "path"), OPERATIONS, ids=[f"{m} {p}" for m, p in OPERATIONS])
def test_no_operation_answers_with_a_server_error(api_schema: Any, method: str, path: str) -> None:
    operation = api_schema[path][method]

    @profile(0.1 if path.startswith(SLOW) else 0.3)
    @given(operation.as_strategy())
    def run(case: Any) -> None:
        _check(case)

    run()


def test_an_offset_beyond_any_integer_is_refused(app: FastAPI) -> None:
    client = TestClient(app, raise_server_exceptions=False)
    assert client.get("/api/trials", params={"offset": 2**63}).status_code == 422
