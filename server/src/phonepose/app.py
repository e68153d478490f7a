"""The FastAPI application: thin routes over the hub and the archive."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Annotated, Any

from fastapi import Depends, FastAPI, HTTPException, Request, WebSocket
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse
from fastapi.staticfiles import StaticFiles

from phonepose import __version__, api_trials, security, tracking, viewer_routes
from phonepose.archive import Archive, ArchiveError
from phonepose.core import trackers
from phonepose.live import Hub, LiveLimits
from phonepose.pairing import Pairings
from phonepose.settings import Settings

NOT_BUILT = """<!doctype html><html><head><meta charset="utf-8"><title>phonepose</title></head>
<body><h1>phonepose</h1><p>The web app is not built. Run <code>make run</code> (it builds it) or
<code>cd web && npm ci && npm run build</code>.</p></body></html>"""


def _hub(request: Request) -> Hub:
    hub: Hub = request.app.state.hub
    return hub


def _archive(request: Request) -> Archive:
    archive: Archive = request.app.state.archive
    return archive


HubDependency = Annotated[Hub, Depends(_hub)]
ArchiveDependency = Annotated[Archive, Depends(_archive)]


def phone_url(settings: Settings) -> str:
    """The phone page's address as a phone on the LAN reaches it (HTTPS: motion needs it)."""
    from phonepose.netinfo import lan_addresses

    if settings.public_host:
        host = settings.public_host
    else:
        lan = lan_addresses() if settings.https_host not in ("127.0.0.1", "localhost") else []
        host = lan[0] if lan else "127.0.0.1"
    if settings.https:
        return f"https://{host}:{settings.https_port}/phone/"
    return f"http://{settings.http_host}:{settings.http_port}/phone/"


def _limits(settings: Settings) -> LiveLimits:
    return LiveLimits(
        max_messages_per_s=settings.max_messages_per_s,
        max_phones=settings.max_phones,
        phone_timeout_s=settings.phone_timeout_s,
        resume_window_s=settings.resume_window_s,
        max_batch_samples=settings.max_batch_samples,
        commit_interval_s=settings.commit_interval_s,
        commit_sync=settings.commit_sync,
    )


def create_app(settings: Settings, *, ca_certificate: Path | None = None) -> FastAPI:
    archive = Archive(settings.recordings)
    archive.open()  # migrate, recover trials a crash left open (→ interrupted), index
    hub = Hub(
        archive,
        default_tracker=settings.tracker,
        pairings=Pairings(settings.state_dir / "pairings.json"),
        access_key=settings.access_key,
        phone_url=phone_url(settings),
        limits=_limits(settings),
        tracking=tracking.make(
            tracking.default_workers()
            if settings.tracker_workers is None
            else settings.tracker_workers
        ),
    )

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        hub.start()
        reaper = asyncio.create_task(hub.run_reaper())
        yield
        reaper.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await reaper
        await hub.close_all(status="interrupted")

    app = FastAPI(title="phonepose", version=__version__, lifespan=lifespan)
    app.state.settings = settings
    app.state.archive = archive
    app.state.hub = hub
    security.install(app, settings)  # headers, origins, size and connection limits

    def viewer_may_see(token: str, trial_id: str | None) -> bool:
        if trial_id is None:
            return hub.pairings.may_see(token, None)
        try:
            phone_id = archive.meta(trial_id).get("phone_id")
        except ArchiveError:
            return False
        return isinstance(phone_id, str) and hub.pairings.may_see(token, phone_id)

    security.set_token_checker(app, viewer_may_see)
    app.include_router(viewer_routes.router)  # the report and the pairing QR code
    app.include_router(api_trials.router)  # trials, runs, calibrations (the archive)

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

    @app.get("/api/live/latency")
    def live_latency(
        hub: HubDependency, access: security.AccessDependency, since_ms: float = 0.0
    ) -> dict[str, Any]:
        """How long batches took from arrival to the pose written to their phone's connection
        (ms; the batches since ``since_ms``, server clock, of the last 200 000)."""
        if not access.everything:
            raise HTTPException(status_code=403, detail="needs the access key (?key=)")
        return hub.latency(since_ms)

    @app.get("/api/phones")
    def list_phones(hub: HubDependency, access: security.AccessDependency) -> dict[str, Any]:
        """The phones connected or holding a trial (a paired viewer: its phones only)."""
        message = hub.phones_message()
        if not access.everything:
            visible = hub.token_phones(access.token) or set()
            message["phones"] = [p for p in message["phones"] if p["phone_id"] in visible]
        return message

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
