"""The thesis's report, made automatic: Tables 6.2.1–6.2.3 and figures 6.2.1–6.2.4 for a set of
trials with ground truth, per tracker.

The thesis (section 6.2) moved a phone along a 0.5 m semicircle 16 times and printed, per trial,
the model's final displacement (Table 6.2.1), the true final displacement (Table 6.2.2) and the
percent error E = |(s_r − s_m)/s_r|·100 on each of two horizontal axes and their average
(Table 6.2.3), with histograms of the three columns (figs. 6.2.1–6.2.3) and a column chart per
trial (fig. 6.2.4). Here every number comes from ``bench``'s own functions (replay, the truth in
the start frame, ``_evaluate_case``, ``per_axis_percent_error``, ``summarise``, the SVG charts), so
the report and ``phonepose bench`` agree on the same trials.

Truth, in the start frame (z up, x along the device's initial horizontal x axis):

- a trial with a true trajectory (an imported recording with truth columns): its last position,
  the truth's start frame fixed by the truth's first pose, exactly as ``bench`` does;
- ``{"kind": "semicircle", "radius_m": r}``: the thesis's protocol holds the device's x axis along
  the arc's tangent, so the chord is perpendicular to the initial x: the true endpoint is
  (0, ±2r, 0), on the side (sign of y) the tracker ended on;
- ``{"kind": "distance", "distance_m": d}``: only the length is known: the true endpoint is d along
  the tracker's own horizontal direction of travel (the per-axis error is then a length error).

No file I/O here beyond reading the archive through its API.
"""

from __future__ import annotations

import csv
import html
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from phonepose import bench
from phonepose.archive import Archive, ArchiveError, TrialNotFound
from phonepose.core import trackers
from phonepose.core.calibration import AccelerometerCalibration
from phonepose.core.quaternion import Array
from phonepose.core.samples import Recording
from phonepose.replay import replay

FIGURES = ("fig-6.2.1", "fig-6.2.2", "fig-6.2.3", "fig-6.2.4")
MAX_TRIALS = 200  # trials in one report
AXIS_NAMES = ("a1 (+45°)", "a2 (−45°)")


class ReportError(ValueError):
    """A report request that cannot be answered (unknown tracker, no such trial)."""


# ------------------------------------------------------------------------------------------
# Which trials
# ------------------------------------------------------------------------------------------


def has_truth(meta: dict[str, Any]) -> bool:
    """The trial carries ground truth: a true trajectory, or a semicircle / distance truth."""
    if meta.get("has_truth"):  # format 1 meta of an imported recording
        return True
    truth = meta.get("truth")
    return isinstance(truth, dict) and truth.get("kind") in ("trajectory", "semicircle", "distance")


def _searchable(meta: dict[str, Any]) -> str:
    truth = meta.get("truth")
    parts = [
        str(meta.get("trial_id", "")),
        str(meta.get("name") or ""),
        str(meta.get("label") or ""),
        " ".join(str(tag) for tag in meta.get("tags") or []),
        str(truth.get("kind", "")) if isinstance(truth, dict) else "",
    ]
    return " ".join(parts).lower()


def select_trials(
    archive: Archive,
    query: str = "",
    ids: Sequence[str] = (),
    phones: set[str] | None = None,
) -> list[str]:
    """Trial ids with ground truth whose name, label, tags, id or truth kind contain every word
    of ``query`` (case-insensitive), or exactly ``ids`` when given; oldest first. ``phones``:
    only the trials of these phones (a paired viewer), None: every trial."""
    if ids:
        for trial_id in ids:
            meta = archive.meta(trial_id)  # raises TrialNotFound
            if phones is not None and meta.get("phone_id") not in phones:
                raise TrialNotFound(f"no trial {trial_id}")  # as if absent: no hint it exists
        return list(ids)
    words = query.lower().split()
    chosen = [
        meta
        for meta in archive.trials()
        if has_truth(meta)
        and meta.get("kind") != "calibration"
        and meta.get("samples", 0) > 0
        and all(word in _searchable(meta) for word in words)
        and (phones is None or meta.get("phone_id") in phones)
    ]
    chosen.sort(
        key=lambda meta: (meta.get("created_ms") or meta.get("started_ms") or 0, meta["trial_id"])
    )
    return [meta["trial_id"] for meta in chosen[:MAX_TRIALS]]


# ------------------------------------------------------------------------------------------
# One trial, one tracker
# ------------------------------------------------------------------------------------------


def true_endpoint(recording: Recording, tracked_endpoint: Array) -> tuple[Array, Array] | None:
    """(truth in the start frame as an (N, 3) or (2, 3) array, its final point), or None.

    See the module docstring for the three kinds of truth.
    """
    truth = recording.truth
    if truth.position is not None and truth.orientation is not None:
        truth_sf = bench.truth_in_start_frame(truth)
        return truth_sf, truth_sf[-1]
    declared = recording.metadata.get("truth")
    if not isinstance(declared, dict):
        return None
    end = np.zeros(3)
    if declared.get("kind") == "semicircle":
        chord = 2.0 * float(declared["radius_m"])
        end[1] = chord if tracked_endpoint[1] >= 0.0 else -chord
    elif declared.get("kind") == "distance":
        distance = float(declared["distance_m"])
        horizontal = np.asarray(tracked_endpoint[:2], dtype=np.float64)
        length = float(np.linalg.norm(horizontal))
        direction = horizontal / length if length > 0.0 else np.array([1.0, 0.0])
        end[:2] = distance * direction
    else:
        return None
    return np.vstack([np.zeros(3), end]), end


def truth_trajectory(recording: Recording, max_points: int) -> dict[str, Any] | None:
    """The true positions in the start frame (``bench.truth_in_start_frame``), at most
    ``max_points`` of them (every k-th, and the last), times from the first sample; None when
    the recording has no true trajectory."""
    truth = recording.truth
    if truth.position is None or truth.orientation is None or len(recording.samples) == 0:
        return None
    positions = bench.truth_in_start_frame(truth)
    t = recording.samples.t - recording.samples.t[0]
    keep = np.flatnonzero(np.all(np.isfinite(positions), axis=1))
    if len(keep) == 0:
        return None
    step = max(1, math.ceil(len(keep) / max(2, max_points - 1)))
    chosen = np.unique(np.append(keep[::step], keep[-1]))
    return {
        "t": [float(v) for v in t[chosen]],
        "p": [[float(v) for v in row] for row in positions[chosen]],
    }


def calibration_of(archive: Archive, meta: dict[str, Any]) -> AccelerometerCalibration | None:
    """The trial's accelerometer calibration (its calibration_id in the archive), if any."""
    calibration_id = meta.get("calibration_id")
    lookup = getattr(archive, "calibration", None)
    if not calibration_id or calibration_id == "none" or lookup is None:
        return None
    try:
        summary = lookup(calibration_id)
    except (ArchiveError, KeyError, OSError):
        return None
    if not isinstance(summary, dict) or "gain" not in summary or "bias" not in summary:
        return None
    return AccelerometerCalibration(
        gain=np.asarray(summary["gain"], dtype=np.float64),
        bias=np.asarray(summary["bias"], dtype=np.float64),
        method=str(summary.get("method", "identity")),
    )


@dataclass(frozen=True)
class TrialFigures:
    """One tracker on one trial: the rows of Tables 6.2.1–6.2.3 and bench's Case."""

    trial_id: str
    name: str
    truth_kind: str
    model_endpoint_m: list[float]  # Table 6.2.1
    true_endpoint_m: list[float]  # Table 6.2.2
    per_axis_percent: tuple[float, float] | None  # Table 6.2.3 (a1, a2)
    endpoint_error_m: float
    length_error_m: float
    path_length_m: float
    calibration: str
    case: bench.Case


def evaluate(
    recording: Recording,
    tracker: str,
    *,
    trial_id: str = "",
    name: str = "",
    calibration: AccelerometerCalibration | None = None,
) -> TrialFigures | None:
    """Replay one trial through one tracker and judge it as ``bench`` does; None: no truth."""
    result = replay(recording, tracker, calibration=calibration)
    positions = result.trajectory.position
    truth = true_endpoint(recording, positions[-1])
    if truth is None:
        return None
    truth_sf, end = truth
    summary = result.summary()
    endpoint, length, per_axis, checks, extra = bench._evaluate_case(
        recording, summary, positions, truth_sf
    )
    declared = recording.metadata.get("truth")
    kind = (
        "trajectory"
        if recording.truth.position is not None
        else str(declared.get("kind"))
        if isinstance(declared, dict)
        else "?"
    )
    case = bench.Case(
        trajectory=kind,
        tracker=tracker,
        calibration="none" if calibration is None else calibration.method,
        seed=0,
        endpoint_error_m=endpoint,
        length_error_m=length,
        per_axis_percent=per_axis,
        moves=checks,
        extra_segments=extra,
    )
    return TrialFigures(
        trial_id=trial_id,
        name=name,
        truth_kind=kind,
        model_endpoint_m=[float(v) for v in positions[-1]],
        true_endpoint_m=[float(v) for v in end],
        per_axis_percent=per_axis,
        endpoint_error_m=endpoint,
        length_error_m=length,
        path_length_m=float(summary["path_length_m"]),
        calibration=case.calibration,
        case=case,
    )


# ------------------------------------------------------------------------------------------
# The report
# ------------------------------------------------------------------------------------------


def tracker_names(requested: str | Sequence[str] | None) -> list[str]:
    """The trackers to report: comma-separated or a list; every registered one when empty."""
    if requested is None or requested == "":
        return bench._tracker_order(trackers.names())
    names = (
        [n.strip() for n in requested.split(",") if n.strip()]
        if isinstance(requested, str)
        else list(requested)
    )
    known = trackers.names()
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ReportError(f"unknown tracker(s) {', '.join(unknown)}; known: {', '.join(known)}")
    return names


def _finite(value: float | None) -> float | None:
    return None if value is None or not math.isfinite(value) else float(value)


def _tracker_section(name: str, rows: list[TrialFigures]) -> dict[str, Any]:
    per_axis = [r.per_axis_percent for r in rows if r.per_axis_percent is not None]
    table = [
        {
            "trial": k + 1,
            "trial_id": r.trial_id,
            "name": r.name,
            "truth_kind": r.truth_kind,
            "calibration": r.calibration,
            "model_endpoint_m": r.model_endpoint_m,
            "true_endpoint_m": r.true_endpoint_m,
            "a1_percent": None if r.per_axis_percent is None else r.per_axis_percent[0],
            "a2_percent": None if r.per_axis_percent is None else r.per_axis_percent[1],
            "average_percent": (
                None
                if r.per_axis_percent is None
                else 0.5 * (r.per_axis_percent[0] + r.per_axis_percent[1])
            ),
            "endpoint_error_m": r.endpoint_error_m,
            "length_error_m": r.length_error_m,
            "path_length_m": r.path_length_m,
        }
        for k, r in enumerate(rows)
    ]
    a1 = [p[0] for p in per_axis]
    a2 = [p[1] for p in per_axis]
    average = [0.5 * (p[0] + p[1]) for p in per_axis]
    figures = {
        "fig-6.2.1": bench.histogram_svg(
            a1, title=f"{AXIS_NAMES[0]} % error: {name}", x_label="% error"
        ),
        "fig-6.2.2": bench.histogram_svg(
            a2, title=f"{AXIS_NAMES[1]} % error: {name}", x_label="% error"
        ),
        "fig-6.2.3": bench.histogram_svg(
            average, title=f"average % error: {name}", x_label="% error"
        ),
        "fig-6.2.4": bench.column_chart_svg(
            {AXIS_NAMES[0]: a1, AXIS_NAMES[1]: a2, "average": average},
            title=f"% error per trial: {name}",
            x_label="trial",
            y_label="% error",
        ),
    }
    summary = bench.summarise([r.case for r in rows]) if rows else None
    return {
        "tracker": name,
        "version": trackers.version(name),
        "trials": table,
        "means": {
            "a1_percent": _finite(bench._mean(a1)),
            "a2_percent": _finite(bench._mean(a2)),
            "average_percent": _finite(bench._mean(average)),
            "endpoint_error_median_cm": None if summary is None else summary["endpoint_median_cm"],
            "endpoint_error_p90_cm": None if summary is None else summary["endpoint_p90_cm"],
        },
        "summary": summary,
        "figures": figures,
    }


def build_report(
    archive: Archive,
    *,
    query: str = "",
    ids: Sequence[str] = (),
    tracker: str | Sequence[str] | None = None,
    phones: set[str] | None = None,
) -> dict[str, Any]:
    """The report as JSON-ready data: per tracker the three tables, the means and the figures
    (``phones``: only the trials of these phones; None: every trial)."""
    names = tracker_names(tracker)
    chosen = select_trials(archive, query, ids, phones)
    loaded: list[tuple[str, dict[str, Any], Recording]] = []
    for trial_id in chosen:
        recording = archive.recording(trial_id)
        if len(recording.samples) < 2:
            continue
        loaded.append((trial_id, recording.metadata, recording))
    sections = []
    skipped: list[dict[str, str]] = []
    for name in names:
        rows: list[TrialFigures] = []
        for trial_id, meta, recording in loaded:
            if name.endswith("-os") and not recording.samples.has_os_orientation:
                skipped.append(
                    {"trial_id": trial_id, "tracker": name, "reason": "no OS orientation"}
                )
                continue
            try:
                figures = evaluate(
                    recording,
                    name,
                    trial_id=trial_id,
                    name=str(meta.get("name") or ""),
                    calibration=calibration_of(archive, meta),
                )
            except ValueError as error:
                skipped.append({"trial_id": trial_id, "tracker": name, "reason": str(error)})
                continue
            if figures is None:
                skipped.append({"trial_id": trial_id, "tracker": name, "reason": "no truth"})
                continue
            rows.append(figures)
        sections.append(_tracker_section(name, rows))
    return {
        "query": query,
        "trial_ids": [trial_id for trial_id, _, _ in loaded],
        "trackers": sections,
        "skipped": skipped,
        "thesis": {
            "trials": bench.THESIS_TRIALS,
            "means": {
                "a1_percent": bench.THESIS_MEAN_X_PERCENT,
                "a2_percent": bench.THESIS_MEAN_Z_PERCENT,
                "average_percent": bench.THESIS_MEAN_PERCENT,
            },
        },
        "method": (
            "Per trial and tracker: the tracker's final position in the start frame (Table 6.2.1), "
            "the true one (Table 6.2.2) and the thesis's E = |(s_r − s_m)/s_r|·100 on two "
            "horizontal axes at ±45° to the true displacement and their average (Table 6.2.3); "
            "figures 6.2.1–6.2.3 are histograms of those three columns, 6.2.4 the columns per "
            "trial. Computed with phonepose bench's own functions."
        ),
    }


# ------------------------------------------------------------------------------------------
# Exports
# ------------------------------------------------------------------------------------------

CSV_HEADERS = (
    "tracker",
    "trial",
    "trial_id",
    "name",
    "truth_kind",
    "calibration",
    "model_x_m",
    "model_y_m",
    "model_z_m",
    "true_x_m",
    "true_y_m",
    "true_z_m",
    "a1_percent",
    "a2_percent",
    "average_percent",
    "endpoint_error_m",
    "path_length_m",
)


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    return str(value)


def report_csv(report: dict[str, Any]) -> str:
    """One row per tracker and trial (full precision), then one ``mean`` row per tracker."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(CSV_HEADERS)
    for section in report["trackers"]:
        for row in section["trials"]:
            writer.writerow(
                [
                    _cell(v)
                    for v in (
                        section["tracker"],
                        row["trial"],
                        row["trial_id"],
                        row["name"],
                        row["truth_kind"],
                        row["calibration"],
                        *row["model_endpoint_m"],
                        *row["true_endpoint_m"],
                        row["a1_percent"],
                        row["a2_percent"],
                        row["average_percent"],
                        row["endpoint_error_m"],
                        row["path_length_m"],
                    )
                ]
            )
        means = section["means"]
        writer.writerow(
            [
                section["tracker"],
                "mean",
                *([""] * 10),
                _cell(means["a1_percent"]),
                _cell(means["a2_percent"]),
                _cell(means["average_percent"]),
                "",
                "",
            ]
        )
    return out.getvalue()


def _number(value: float | None, digits: int = 2) -> str:
    return "–" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def _html_table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in headers)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in row) + "</tr>" for row in rows
    )
    return (
        "<table border='1' cellpadding='4' cellspacing='0'>"
        f"<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"
    )


def report_html(report: dict[str, Any]) -> str:
    """A self-contained HTML page: per tracker the three tables and the four figures."""
    # No <style>: the server's Content-Security-Policy allows no inline style, so the tables
    # are laid out with plain HTML attributes (which also survive the file being saved).
    parts = [
        "<!doctype html><html lang='en'><head><meta charset='utf-8'>",
        "<title>phonepose report</title><link rel='icon' href='data:,'>",
        "</head><body><h1>phonepose report</h1>",
        f"<p>Query: <code>{html.escape(report['query'] or '(all trials with truth)')}</code>; "
        f"{len(report['trial_ids'])} trials.</p><p>{html.escape(report['method'])}</p>",
    ]
    thesis = report["thesis"]["means"]
    for section in report["trackers"]:
        name = section["tracker"]
        rows = section["trials"]
        parts.append(f"<h2>Tracker {html.escape(name)} ({html.escape(section['version'])})</h2>")
        parts.append("<h3>Table 6.2.1: model final displacement per trial (m, start frame)</h3>")
        parts.append(
            _html_table(
                ["trial", "trial id", "x", "y", "z"],
                [
                    [
                        str(r["trial"]),
                        r["trial_id"],
                        *(_number(v, 4) for v in r["model_endpoint_m"]),
                    ]
                    for r in rows
                ],
            )
        )
        parts.append("<h3>Table 6.2.2: true final displacement per trial (m, start frame)</h3>")
        parts.append(
            _html_table(
                ["trial", "truth", "x", "y", "z"],
                [
                    [
                        str(r["trial"]),
                        r["truth_kind"],
                        *(_number(v, 4) for v in r["true_endpoint_m"]),
                    ]
                    for r in rows
                ],
            )
        )
        parts.append("<h3>Table 6.2.3: percent error by trial</h3>")
        means = section["means"]
        parts.append(
            _html_table(
                ["trial", *AXIS_NAMES, "average %", "endpoint error cm"],
                [
                    [
                        str(r["trial"]),
                        _number(r["a1_percent"]),
                        _number(r["a2_percent"]),
                        _number(r["average_percent"]),
                        _number(r["endpoint_error_m"] * bench.CM, 1),
                    ]
                    for r in rows
                ]
                + [
                    [
                        "mean",
                        _number(means["a1_percent"]),
                        _number(means["a2_percent"]),
                        _number(means["average_percent"]),
                        _number(means["endpoint_error_median_cm"], 1) + " (median)",
                    ],
                    [
                        "thesis",
                        _number(thesis["a1_percent"]),
                        _number(thesis["a2_percent"]),
                        _number(thesis["average_percent"]),
                        "",
                    ],
                ],
            )
        )
        parts.append("<p>")
        parts += [section["figures"][figure] for figure in FIGURES]
        parts.append("</p>")
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"
