"""The FastAPI application: thin routes over the hub and the archive."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Annotated, Any

from fastapi import Depends, FastAPI, HTTPException, Request, WebSocket
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles

from phonepose import __version__, viewer_routes
from phonepose.archive import Archive, ArchiveError, TrialNotFound
from phonepose.canonical_csv import CsvFormatError, read_csv
from phonepose.core import trackers
from phonepose.live import Hub
from phonepose.settings import Settings

NOT_BUILT = """<!doctype html><html><head><meta charset="utf-8"><title>phonepose</title></head>
<body><h1>phonepose</h1><p>The web app is not built. Run <code>make run</code> (it builds it) or
<code>cd web && npm ci && npm run build</code>.</p></body></html>"""


MAX_IMPORT_BYTES = 64 * 1024 * 1024  # bytes, the largest CSV accepted for import


def _hub(request: Request) -> Hub:
    hub: Hub = request.app.state.hub
    return hub


def _archive(request: Request) -> Archive:
    archive: Archive = request.app.state.archive
    return archive


HubDependency = Annotated[Hub, Depends(_hub)]
ArchiveDependency = Annotated[Archive, Depends(_archive)]


def create_app(settings: Settings, *, ca_certificate: Path | None = None) -> FastAPI:
    archive = Archive(settings.recordings)
    hub = Hub(archive, default_tracker=settings.tracker)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        yield
        hub.close_all(status="interrupted")

    app = FastAPI(title="phonepose", version=__version__, lifespan=lifespan)
    app.state.settings = settings
    app.state.archive = archive
    app.state.hub = hub
    app.include_router(viewer_routes.router)  # the report and the pairing QR code

    @app.get("/api/health")
    def health() -> dict[str, Any]:
        return {"status": "ok", "version": __version__}

    @app.get("/api/trackers")
    def list_trackers() -> dict[str, Any]:
        return {
            "default": hub.default_tracker,
            "trackers": [
                {"name": n, "description": trackers.description(n)} for n in trackers.names()
            ],
        }

    @app.get("/api/phones")
    def list_phones(hub: HubDependency) -> dict[str, Any]:
        return hub.phones_message()

    @app.get("/api/trials")
    def list_trials(archive: ArchiveDependency) -> dict[str, Any]:
        return {"trials": archive.trials()}

    @app.get("/api/trials/{trial_id}")
    def trial_meta(trial_id: str, archive: ArchiveDependency) -> dict[str, Any]:
        try:
            return archive.meta(trial_id)
        except TrialNotFound as error:
            raise HTTPException(status_code=404, detail=str(error)) from None

    @app.get("/api/trials/{trial_id}/samples.jsonl")
    def trial_samples(trial_id: str, archive: ArchiveDependency) -> FileResponse:
        try:
            path = archive.raw_path(trial_id)
        except TrialNotFound as error:
            raise HTTPException(status_code=404, detail=str(error)) from None
        return FileResponse(path, media_type="application/x-ndjson", filename=f"{trial_id}.jsonl")

    @app.get("/api/trials/{trial_id}/trial.csv")
    def trial_csv(trial_id: str, archive: ArchiveDependency) -> Response:
        """The trial as a canonical CSV (t from its first sample; OS orientation as os_q*)."""
        try:
            text = archive.export_csv(trial_id)
        except TrialNotFound as error:
            raise HTTPException(status_code=404, detail=str(error)) from None
        except ArchiveError as error:
            raise HTTPException(status_code=409, detail=str(error)) from None
        return Response(
            text,
            media_type="text/csv",
            headers={"Content-Disposition": f'attachment; filename="{trial_id}.csv"'},
        )

    @app.post("/api/trials/import", status_code=201)
    async def import_trial(
        request: Request, archive: ArchiveDependency, name: str = ""
    ) -> dict[str, Any]:
        """Import a canonical CSV (the request body) as a new trial."""
        body = await request.body()
        if len(body) > MAX_IMPORT_BYTES:
            raise HTTPException(status_code=413, detail="the CSV is larger than 64 MiB")
        try:
            recording = read_csv(body)
        except CsvFormatError as error:
            raise HTTPException(status_code=422, detail=str(error)) from None
        try:
            trial_id = archive.import_recording(
                recording, name=name[:200], tracker=None, phone_id=None, user_agent="import"
            )
        except ArchiveError as error:
            raise HTTPException(status_code=507, detail=str(error)) from None
        return archive.meta(trial_id)

    if ca_certificate is not None:
        certificate = ca_certificate

        @app.get("/phonepose-ca.pem", include_in_schema=False)
        def ca() -> FileResponse:
            return FileResponse(
                certificate, media_type="application/x-pem-file", filename="phonepose-ca.pem"
            )

    @app.websocket("/ws/phone")
    async def phone_socket(websocket: WebSocket) -> None:
        await hub.serve_phone(websocket)

    @app.websocket("/ws/viewer")
    async def viewer_socket(websocket: WebSocket) -> None:
        await hub.serve_viewer(websocket)

    @app.exception_handler(404)
    async def not_found(request: Request, exc: Exception) -> JSONResponse:
        detail = getattr(exc, "detail", "not found")
        return JSONResponse({"detail": detail}, status_code=404)

    dist = settings.resolved_web_dist()
    if (dist / "index.html").is_file():
        app.mount("/", StaticFiles(directory=dist, html=True), name="web")
    else:

        @app.get("/", include_in_schema=False)
        def not_built() -> HTMLResponse:
            return HTMLResponse(NOT_BUILT, status_code=503)

    return app
