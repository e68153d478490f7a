"""REST routes over the archive: trials (list, search, download, import, delete), tracker
runs stored beside a trial, and accelerometer calibrations.

Every id in a path is checked against its pattern before anything else happens; an id that
does not match is "not found" (404), so no request path ever reaches the file system.
Storage failures (disk full, folder not writable) answer 507 with the archive's sentence.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Body, Depends, HTTPException, Query, Request, status
from fastapi import Path as PathParameter
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse, Response
from pydantic import BaseModel, ConfigDict, Field

from phonepose import archive_runs
from phonepose.archive import (
    CALIBRATION_ID_PATTERN,
    DEVICE_ID_MAX,
    TRIAL_ID_PATTERN,
    Archive,
    ArchiveError,
    CalibrationNotFound,
    TrialBusy,
    TrialNotFound,
)
from phonepose.archive_index import Query as TrialQuery
from phonepose.core import trackers
from phonepose.importers import ImportRefused, Input, read_export
from phonepose.security import Access, AccessDependency, access_granted, require_access

MAX_IMPORT_BYTES = 64 * 1024 * 1024  # bytes, the largest file accepted for import
PAGE_MAX = 500  # trials per page at most
OFFSET_MAX = 1_000_000_000  # trials skipped at most (SQLite's integers end at 2**63)
PAGE_ALL = 1_000_000  # "every trial", for a paired viewer's listing filtered afterwards
DEVICE_HEADER = "X-Phonepose-Device"  # a phone's device token (from welcome), for its calibrations
TEXT_MAX = 200  # characters of a name or search text

router = APIRouter(tags=["archive"])


# -- models (for the OpenAPI document; extra keys are kept) -----------------------------------


class TrialMeta(BaseModel):
    """A trial's metadata (meta.json); further keys (batches, last_seq, recovered, resumed_ms,
    final_position_m, …) may be present."""

    model_config = ConfigDict(extra="allow")
    trial_id: str = Field(description="YYYYMMDD-HHMMSS-xxxxxx (UTC start, 6 hex digits)")
    name: str = ""
    kind: str = Field("trial", description='"trial" | "calibration" | "measure"')
    status: str = Field(description='"recording" | "complete" | "interrupted" | "imported"')
    phone_id: str | None = None
    label: str = ""
    user_agent: str = ""
    tracker: str | None = None
    created_ms: int = Field(0, description="epoch ms the trial was created")
    samples: int = 0
    duration_s: float | None = None
    first_t: float | None = Field(None, description="s, phone clock, first stored sample")
    last_t: float | None = Field(None, description="s, phone clock, last stored sample")
    truth: dict[str, Any] | None = Field(
        None, description='{"kind": "distance"|"semicircle"|"trajectory", …} or null'
    )
    calibration_id: str | None = None
    hidden_intervals: list[Any] = Field(default_factory=list)
    tags: list[str] = Field(default_factory=list)
    format_version: int = 2


class TrialList(BaseModel):
    trials: list[TrialMeta]
    total: int = Field(description="trials matching the filters, over all pages")
    limit: int
    offset: int


class RunBrief(BaseModel):
    tracker: str
    tracker_version: str | None
    computed_ms: int | None
    calibration_id: str | None = None
    current: bool = Field(
        description="the tracker version, calibration and samples are those of today"
    )


class RunList(BaseModel):
    runs: list[RunBrief]


class RunTrajectory(BaseModel):
    t: list[float] = Field(description="s, phone clock")
    p: list[list[float]] = Field(description="m, start frame [x, y, z]")
    q: list[list[float]] = Field(description="[w, x, y, z] device → start frame")
    rest: list[bool]


class Run(BaseModel):
    """A tracker's output over a stored trial (see phonepose.archive_runs for the figures)."""

    model_config = ConfigDict(extra="allow")
    trial_id: str
    tracker: str
    tracker_version: str
    computed_ms: int = Field(description="epoch ms the run was computed (not when served)")
    calibration_id: str | None
    trajectory: RunTrajectory
    segments: list[dict[str, Any]] = Field(description="moves between rests, Measurement-like")
    figures: dict[str, Any] = Field(
        description="endpoint_m, path_length_m, duration_s, endpoint_error_m, "
        "per_axis_error_pct, and for distance / semicircle truth distance_error_m"
    )
    heading: str | None = Field(
        default=None,
        description="where the heading came from, in words: the OS orientation (absolute: "
        "north, or relative) or the gyroscope only",
    )


class CalibrationSummary(BaseModel):
    model_config = ConfigDict(extra="allow")
    calibration_id: str
    device_id: str
    created_ms: int
    method: str | None = None
    bias: list[float] | None = Field(None, description="m/s²")
    gain: list[list[float]] | None = None
    poses: list[dict[str, Any]] = Field(default_factory=list)
    verdict: str | None = None
    verdict_text: str | None = None


class CalibrationList(BaseModel):
    calibrations: list[CalibrationSummary]
    current: dict[str, str] = Field(description="device_id → its current calibration_id")


class ChooseCalibration(BaseModel):
    model_config = ConfigDict(extra="forbid")
    calibration_id: str | None = Field(description="a stored calibration, or null for none")


class DeviceCalibration(BaseModel):
    device_id: str
    calibration_id: str | None
    calibration: CalibrationSummary | None


# -- dependencies ------------------------------------------------------------------------------


def _archive(request: Request) -> Archive:
    archive: Archive = request.app.state.archive
    return archive


def _trial_id(
    trial_id: Annotated[
        str,
        PathParameter(description="a trial id, YYYYMMDD-HHMMSS-xxxxxx", max_length=64),
    ],
) -> str:
    if not TRIAL_ID_PATTERN.fullmatch(trial_id):
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"{trial_id[:40]!r} is not a trial id")
    return trial_id


def _calibration_id(
    calibration_id: Annotated[
        str, PathParameter(description="cal-YYYYMMDD-HHMMSS-xxxxxx", max_length=64)
    ],
) -> str:
    if not CALIBRATION_ID_PATTERN.fullmatch(calibration_id):
        raise HTTPException(
            status.HTTP_404_NOT_FOUND, f"{calibration_id[:40]!r} is not a calibration id"
        )
    return calibration_id


ArchiveDependency = Annotated[Archive, Depends(_archive)]
TrialId = Annotated[str, Depends(_trial_id)]
CalibrationId = Annotated[str, Depends(_calibration_id)]
TrackerName = Annotated[str, PathParameter(max_length=64, description="a tracker name")]

Responses = dict[int | str, dict[str, Any]]
NOT_FOUND: Responses = {404: {"description": "no such trial (or not a trial id)"}}
STORAGE: Responses = {
    507: {"description": "the server could not write (disk full, folder not writable)"}
}


@contextmanager
def _http_errors() -> Iterator[None]:
    """Archive errors → HTTP: not found 404, busy 409, run impossible 422, storage 507."""
    try:
        yield
    except (TrialNotFound, CalibrationNotFound) as error:
        raise HTTPException(status.HTTP_404_NOT_FOUND, str(error)) from None
    except TrialBusy as error:
        raise HTTPException(status.HTTP_409_CONFLICT, str(error)) from None
    except archive_runs.RunError as error:
        raise HTTPException(422, str(error)) from None
    except ArchiveError as error:
        raise HTTPException(status.HTTP_507_INSUFFICIENT_STORAGE, str(error)) from None


def _attachment(name: str) -> dict[str, str]:
    return {"Content-Disposition": f'attachment; filename="{name}"'}


def _need_everything(access: Access) -> None:
    if not access.everything:
        raise HTTPException(status.HTTP_403_FORBIDDEN, "this needs the access key (?key=)")


def _device_access(
    request: Request,
    key: Annotated[str | None, Query(max_length=256, description="the access key")] = None,
    device_token: Annotated[
        str | None, Query(max_length=256, description="a phone's device token (welcome)")
    ] = None,
) -> str | None:
    """Calibrations: the access key sees every device's (None), a phone only its own (its id).

    With no access key configured the server is open (None). The device token comes from
    ``?device_token=`` or the X-Phonepose-Device header; its device is checked by the route.
    """
    settings = request.app.state.settings
    if settings.access_key is None:
        return None
    presented = key if key is not None else request.headers.get("X-Phonepose-Key")
    if access_granted(presented, settings):
        return None
    token = device_token if device_token is not None else request.headers.get(DEVICE_HEADER)
    if token:
        return str(token)
    raise HTTPException(
        status.HTTP_403_FORBIDDEN,
        f"calibrations need the access key or the phone's device token ({DEVICE_HEADER})",
    )


DeviceAccess = Annotated[str | None, Depends(_device_access)]


def _check_device(request: Request, token: str | None, device_id: str | None) -> None:
    if token is None:
        return
    if device_id is None or not request.app.state.hub.pairings.device_token_valid(device_id, token):
        raise HTTPException(status.HTTP_403_FORBIDDEN, "this device token is not for that device")


# -- trials ------------------------------------------------------------------------------------


@router.get(
    "/api/trials",
    summary="List and search trials, newest first",
    response_model=TrialList,
)
def list_trials(
    archive: ArchiveDependency,
    access: AccessDependency,
    request: Request,
    q: Annotated[
        str | None,
        Query(max_length=TEXT_MAX, description="words in name, label, id, phone, tags"),
    ] = None,
    device: Annotated[str | None, Query(max_length=DEVICE_ID_MAX, description="phone_id")] = None,
    tracker: Annotated[str | None, Query(max_length=64)] = None,
    kind: Literal["trial", "calibration", "measure"] | None = None,
    status_: Annotated[
        Literal["recording", "complete", "interrupted", "imported"] | None,
        Query(alias="status"),
    ] = None,
    has_truth: bool | None = None,
    calibration: Annotated[
        str | None, Query(max_length=64, description="trials that used this calibration_id")
    ] = None,
    limit: Annotated[int, Query(ge=1, le=PAGE_MAX)] = 50,
    offset: Annotated[int, Query(ge=0, le=OFFSET_MAX)] = 0,
) -> dict[str, Any]:
    """One page of the trials matching every filter given, and the total that match."""
    query = TrialQuery(
        q=q or None,
        device=device,
        tracker=tracker,
        kind=kind,
        status=status_,
        has_truth=has_truth,
        calibration_id=calibration,
        limit=limit,
        offset=offset,
    )
    if access.everything:
        found, total = archive.search(query)
        return {"trials": found, "total": total, "limit": limit, "offset": offset}
    # A paired viewer: the trials of its phones only (few, so filtered here, then paged).
    visible = request.app.state.hub.token_phones(access.token) or set()
    every, _ = archive.search(dataclasses.replace(query, limit=PAGE_ALL, offset=0))
    mine = [meta for meta in every if meta.get("phone_id") in visible]
    page = mine[offset : offset + limit]
    return {"trials": page, "total": len(mine), "limit": limit, "offset": offset}


@router.post(
    "/api/trials/import",
    status_code=status.HTTP_201_CREATED,
    summary="Import a recording (phyphox or Sensor Logger export, trial ZIP, canonical CSV)",
    response_model=TrialMeta,
    responses={
        413: {"description": "larger than 64 MiB"},
        422: {
            "description": "not an export this server reads: one sentence says what is "
            "missing and what to export instead"
        },
        **STORAGE,
    },
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {
                "text/csv": {"schema": {"type": "string"}},
                "application/zip": {"schema": {"type": "string", "format": "binary"}},
            },
        }
    },
)
async def import_trial(
    request: Request,
    archive: ArchiveDependency,
    access: AccessDependency,
    name: Annotated[
        str, Query(max_length=TEXT_MAX, description="the trial's name (default: the export's)")
    ] = "",
    filename: Annotated[
        str, Query(max_length=TEXT_MAX, description="the uploaded file's name, for the name")
    ] = "",
    format_: Annotated[
        Literal["auto", "phyphox", "sensor-logger", "phonepose", "canonical"],
        Query(alias="format", description="found from the content when auto"),
    ] = "auto",
) -> dict[str, Any]:
    """The request body is the file: a phyphox export (zip or one of its CSVs; a zip of two
    single-sensor exports), a Sensor Logger zip, a trial ZIP of this server, or a canonical
    CSV (t, ax..az, wx..wz, optional os_q*, la*, truth px..pz and qw..qz). What the export
    said about itself (app, device, start, rates, files, notes) is in ``meta.source``; a truth
    trajectory is stored beside the trial (meta.truth.kind "trajectory")."""
    _need_everything(access)
    body = await request.body()
    if len(body) > MAX_IMPORT_BYTES:
        raise HTTPException(413, "the file is over 64 MiB")
    if not body.strip():
        raise HTTPException(422, "the request body is empty")
    try:
        imported = await run_in_threadpool(read_export, [Input(body, filename)], format=format_)
    except ImportRefused as error:
        raise HTTPException(422, str(error)) from None

    def store() -> dict[str, Any]:
        with _http_errors():
            trial_id = archive.import_recording(
                imported.recording,
                name=name or imported.name,
                tracker=None,
                phone_id=None,
                user_agent=" ".join(filter(None, (imported.app, imported.app_version))) or "import",
                label=imported.device or "",
                source=imported.source(),
                q_reference=imported.q_reference,
            )
            return archive.meta(trial_id)

    return await run_in_threadpool(store)


@router.get(
    "/api/trials/{trial_id}",
    dependencies=[Depends(require_access)],
    summary="A trial's metadata",
    response_model=TrialMeta,
    responses=NOT_FOUND,
)
def trial_meta(trial_id: TrialId, archive: ArchiveDependency) -> dict[str, Any]:
    with _http_errors():
        return archive.meta(trial_id)


@router.delete(
    "/api/trials/{trial_id}",
    dependencies=[Depends(require_access)],
    status_code=status.HTTP_204_NO_CONTENT,
    summary="Delete a trial with its results",
    responses={**NOT_FOUND, 409: {"description": "the trial is being recorded"}},
)
def delete_trial(trial_id: TrialId, archive: ArchiveDependency) -> Response:
    with _http_errors():
        archive.delete(trial_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.get(
    "/api/trials/{trial_id}/samples.jsonl",
    dependencies=[Depends(require_access)],
    summary="The stored batches, exactly as received (JSON lines)",
    response_class=FileResponse,
    responses={**NOT_FOUND, 200: {"content": {"application/x-ndjson": {}}}},
)
def trial_samples(trial_id: TrialId, archive: ArchiveDependency) -> FileResponse:
    """One line per batch: {"seq", "received_ms", "samples": [...]}."""
    with _http_errors():
        path = archive.raw_path(trial_id)
    return FileResponse(path, media_type="application/x-ndjson", filename=f"{trial_id}.jsonl")


@router.get(
    "/api/trials/{trial_id}/trial.csv",
    dependencies=[Depends(require_access)],
    summary="The trial as a canonical CSV",
    response_class=Response,
    responses={
        **NOT_FOUND,
        200: {"content": {"text/csv": {}}},
        409: {"description": "the trial has no samples"},
    },
)
def trial_csv(trial_id: TrialId, archive: ArchiveDependency) -> Response:
    """t from the first sample; OS orientation as os_q*; truth px..qz for imported trials."""
    with _http_errors():
        if not archive.meta(trial_id).get("samples"):
            raise HTTPException(status.HTTP_409_CONFLICT, f"trial {trial_id} has no samples")
        text = archive.export_csv(trial_id)
    return Response(text, media_type="text/csv", headers=_attachment(f"{trial_id}.csv"))


@router.get(
    "/api/trials/{trial_id}/trial.zip",
    dependencies=[Depends(require_access)],
    summary="Everything of a trial as a ZIP",
    response_class=Response,
    responses={**NOT_FOUND, 200: {"content": {"application/zip": {}}}},
)
def trial_zip(trial_id: TrialId, archive: ArchiveDependency) -> Response:
    """<id>/trial.csv, samples.jsonl, meta.json, truth.json, calibration.json (the one the
    trial used) and results/<tracker>@<version>.json."""
    with _http_errors():
        data = archive.zip_bytes(trial_id)
    return Response(data, media_type="application/zip", headers=_attachment(f"{trial_id}.zip"))


# -- runs --------------------------------------------------------------------------------------


@router.get(
    "/api/trials/{trial_id}/runs",
    dependencies=[Depends(require_access)],
    summary="The tracker runs stored for a trial",
    response_model=RunList,
    responses=NOT_FOUND,
)
def list_runs(trial_id: TrialId, archive: ArchiveDependency) -> dict[str, Any]:
    with _http_errors():
        return {"runs": archive_runs.run_list(archive, trial_id=trial_id)}


def _known_tracker(name: str) -> str:
    if name not in trackers.names():
        raise HTTPException(
            422,
            f"no tracker {name!r}; known: {', '.join(trackers.names())}",
        )
    return name


RUN_RESPONSES: Responses = {
    **NOT_FOUND,
    422: {"description": "unknown tracker, or a trial it cannot run on"},
    **STORAGE,
}


@router.post(
    "/api/trials/{trial_id}/runs",
    dependencies=[Depends(require_access)],
    summary="Run a tracker over a trial (stored; computed only when needed)",
    response_model=Run,
    responses=RUN_RESPONSES,
)
def create_run(
    trial_id: TrialId,
    archive: ArchiveDependency,
    tracker: Annotated[str, Query(max_length=64, description="tracker name")],
    force: Annotated[bool, Query(description="compute again even if stored")] = False,
) -> dict[str, Any]:
    """Served from storage when a run of this tracker version with the same calibration and
    samples exists (``computed_ms`` then stays that of the first computation)."""
    with _http_errors():
        run, _ = archive_runs.get_run(
            archive, trial_id=trial_id, tracker=_known_tracker(tracker), force=force
        )
    return run


@router.get(
    "/api/trials/{trial_id}/runs/{tracker}",
    dependencies=[Depends(require_access)],
    summary="A tracker's run over a trial (computed and stored on first request)",
    response_model=Run,
    responses=RUN_RESPONSES,
)
def get_run(trial_id: TrialId, tracker: TrackerName, archive: ArchiveDependency) -> dict[str, Any]:
    with _http_errors():
        run, _ = archive_runs.get_run(archive, trial_id=trial_id, tracker=_known_tracker(tracker))
    return run


# -- calibrations ------------------------------------------------------------------------------


@router.get(
    "/api/calibrations",
    summary="Stored accelerometer calibrations, newest first",
    response_model=CalibrationList,
)
def list_calibrations(
    request: Request,
    archive: ArchiveDependency,
    token: DeviceAccess,
    device: Annotated[str | None, Query(max_length=DEVICE_ID_MAX, description="device_id")] = None,
) -> dict[str, Any]:
    _check_device(request, token, device)
    with _http_errors():
        current = archive.current_calibrations()
        if device is not None:
            current = {k: v for k, v in current.items() if k == device}
        return {"calibrations": archive.calibrations(device), "current": current}


@router.get(
    "/api/calibrations/{calibration_id}",
    summary="One calibration",
    response_model=CalibrationSummary,
    responses={404: {"description": "no such calibration"}},
)
def get_calibration(
    request: Request, calibration_id: CalibrationId, archive: ArchiveDependency, token: DeviceAccess
) -> dict[str, Any]:
    with _http_errors():
        found = archive.calibration(calibration_id)
    _check_device(request, token, found.get("device_id"))
    return found


@router.put(
    "/api/devices/{device_id}/calibration",
    summary="Choose a device's current calibration",
    response_model=DeviceCalibration,
    responses={404: {"description": "no such calibration"}, **STORAGE},
)
def choose_calibration(
    device_id: Annotated[str, PathParameter(min_length=1, max_length=DEVICE_ID_MAX)],
    choice: Annotated[ChooseCalibration, Body()],
    archive: ArchiveDependency,
    request: Request,
    token: DeviceAccess,
) -> dict[str, Any]:
    """The device's next trials use it (a phone's trial_start may still name another)."""
    _check_device(request, token, device_id)
    if choice.calibration_id is not None and not CALIBRATION_ID_PATTERN.fullmatch(
        choice.calibration_id
    ):
        raise HTTPException(
            status.HTTP_404_NOT_FOUND, f"{choice.calibration_id[:40]!r} is not a calibration id"
        )
    with _http_errors():
        archive.set_current_calibration(device_id, choice.calibration_id)
        return {
            "device_id": device_id,
            "calibration_id": choice.calibration_id,
            "calibration": archive.current_calibration(device_id),
        }
