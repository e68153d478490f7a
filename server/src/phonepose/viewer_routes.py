"""REST routes the viewer pages use beyond the archive's: the report and the pairing QR code.

- ``GET /api/report?q=&ids=&trackers=`` → the report (``report.build_report``) as JSON;
  ``/api/report.csv`` and ``/api/report.html`` the same report as a CSV file and an HTML page.
  The access key reports on every trial, a paired viewer's token on its phones' trials only (a
  trial id of another phone is answered as if it did not exist).
- ``GET /api/pair/qr.svg?data=TEXT`` → a QR code of TEXT (the phone URL with ``?pair=``) as SVG.
- ``GET /api/trials/{id}/truth`` → the true trajectory of a trial that has one, in its start
  frame (as ``bench`` compares it with a run), for the trial page's compare views.
"""

from __future__ import annotations

import io
from typing import Annotated, Any

import segno
from fastapi import APIRouter, Depends, HTTPException, Query, Request
from fastapi.responses import HTMLResponse, Response

from phonepose.archive import Archive, TrialNotFound
from phonepose.report import (
    ReportError,
    build_report,
    report_csv,
    report_html,
    truth_trajectory,
)
from phonepose.security import Access, AccessDependency, require_access

router = APIRouter()

MAX_QR_TEXT = 1000  # characters


def _archive(request: Request) -> Archive:
    archive: Archive = request.app.state.archive
    return archive


QueryText = Annotated[str, Query(max_length=500, description="words every trial must contain")]
IdsText = Annotated[str, Query(max_length=20_000, description="comma-separated trial ids")]
TrackersText = Annotated[
    str, Query(max_length=500, description="comma-separated tracker names; empty: all")
]


def _visible(request: Request, access: Access) -> set[str] | None:
    """The phones whose trials this caller may see: None for all (the access key)."""
    if access.everything:
        return None
    phones: set[str] | None = request.app.state.hub.token_phones(access.token)
    return phones or set()


def _report(request: Request, access: Access, q: str, ids: str, trackers: str) -> dict[str, Any]:
    trial_ids = [i.strip() for i in ids.split(",") if i.strip()]
    try:
        return build_report(
            _archive(request),
            query=q,
            ids=trial_ids,
            tracker=trackers or None,
            phones=_visible(request, access),
        )
    except ReportError as error:
        raise HTTPException(status_code=422, detail=str(error)) from None
    except TrialNotFound as error:
        raise HTTPException(status_code=404, detail=str(error)) from None


@router.get("/api/report")
def report_json(
    request: Request,
    access: AccessDependency,
    q: QueryText = "",
    ids: IdsText = "",
    trackers: TrackersText = "",
) -> dict[str, Any]:
    """The thesis's Tables 6.2.1–6.2.3 and figures 6.2.1–6.2.4 per tracker, for the trials with
    ground truth that match ``q`` (or exactly ``ids``). Trial data: the access key sees every
    trial, a paired viewer's token the trials of its phones."""
    return _report(request, access, q, ids, trackers)


@router.get("/api/report.csv")
def report_as_csv(
    request: Request,
    access: AccessDependency,
    q: QueryText = "",
    ids: IdsText = "",
    trackers: TrackersText = "",
) -> Response:
    text = report_csv(_report(request, access, q, ids, trackers))
    return Response(
        text,
        media_type="text/csv",
        headers={"Content-Disposition": 'attachment; filename="phonepose-report.csv"'},
    )


@router.get("/api/report.html")
def report_as_html(
    request: Request,
    access: AccessDependency,
    q: QueryText = "",
    ids: IdsText = "",
    trackers: TrackersText = "",
) -> HTMLResponse:
    return HTMLResponse(report_html(_report(request, access, q, ids, trackers)))


@router.get("/api/pair/qr.svg")
def pair_qr(data: Annotated[str, Query(min_length=1, max_length=MAX_QR_TEXT)]) -> Response:
    """A QR code of ``data`` as SVG (dark modules on white, with the quiet zone)."""
    code = segno.make(data, error="m", micro=False)
    out = io.BytesIO()
    code.save(out, kind="svg", scale=8, border=4, dark="#000", light="#fff", xmldecl=False)
    return Response(
        out.getvalue(), media_type="image/svg+xml", headers={"Cache-Control": "max-age=3600"}
    )


MAX_TRUTH_POINTS = 5000  # points of a true trajectory sent to a page (evenly thinned)


@router.get("/api/trials/{trial_id}/truth", dependencies=[Depends(require_access)])
def trial_truth(trial_id: str, request: Request) -> dict[str, Any]:
    """A trial's true trajectory (an imported recording with truth columns) in the start frame
    fixed by the truth's first pose: ``{"t": [s], "p": [[x, y, z] m]}``; 404 without one."""
    try:
        recording = _archive(request).recording(trial_id)
    except TrialNotFound as error:
        raise HTTPException(status_code=404, detail=str(error)) from None
    found = truth_trajectory(recording, MAX_TRUTH_POINTS)
    if found is None:
        raise HTTPException(status_code=404, detail="this trial has no true trajectory")
    return {"trial_id": trial_id, **found}
