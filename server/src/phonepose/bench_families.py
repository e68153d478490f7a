"""The families benchmark: every family of motion (``core.families``) and every real recording,
the default tracker beside standing still, the thesis's method and VQF, with PASS/FAIL.

What it judges (issue "trustworthy on any motion"):
- position: over a family, the RMS of the per-trial position RMS error is at most standing
  still's, and the mean endpoint error at most standing still's plus ``ENDPOINT_SLACK_M``; the
  trials where the tracker is worse than standing still are counted too;
- honest σ: of the moves measured, 60–75 % within 1σ and ≥ 90 % within 2σ; every σ finite and
  positive. A share of ~115 moves (100 trials) has a standard error of 4 points, half the
  band's width: coverage is judged on ``COVERAGE_FACTOR`` × as many trials of each family (the
  default tracker alone on the further seeds). The moves of one trial share a phone and its
  draws, so the shares wander more than moves counted apart would: the dropped bursts' 1σ
  over four sets of 400 trials was 66, 77, 70 and 67 %; over 1,000 trials, ±2 points;
- rests: no true rest of ``LOST_REST_S`` s or more without a rest flag of the tracker in it;
- orientation: the live estimate's tilt RMS at most ``TILT_RATIO`` × VQF online's, the stored
  run's at most ``TILT_RATIO`` × offline VQF's (on the same samples).

Frames: start frame for positions (``core.trackers.base.StartFrame``). Units: m inside, cm and
degrees in the tables.
"""

from __future__ import annotations

import itertools
import math
import multiprocessing
import os
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import vqf

from phonepose import bench
from phonepose.canonical_csv import read_csv
from phonepose.core import families, trackers
from phonepose.core.orientation import FusedOrientation, OrientationSettings, sample_time_for
from phonepose.core.quaternion import Array
from phonepose.core.samples import Recording
from phonepose.core.trackers.base import StartFrame
from phonepose.replay import replay

SEEDS = 30  # per family; tuned on seeds 0–99, reported from FIRST_SEED
FIRST_SEED = 1000
QUICK_SEEDS = 4
TRACKERS = ("seed", "eskf")  # the thesis, the default; standing still is computed, not run
STILL = "still"
ENDPOINT_SLACK_M = 0.30  # m, the endpoint may be this much worse than standing still's
# m: a position held at a rest sits on the rest's mean, standing still on its first sample;
# they differ by the hand's sway (≤ 3 mm in the families), so "at most standing still's RMS"
# is judged to within this.
SWAY_TOLERANCE_M = 0.005
LOST_REST_S = 0.8  # s, a true rest this long must be found
REST_EDGE_S = 0.3  # s, a move's boundary this close to a true rest is in it
TILT_RATIO = 1.1  # –, tilt RMS against VQF's
COVERAGE_1SIGMA = bench.COVERAGE_TARGET_1SIGMA
COVERAGE_2SIGMA = bench.COVERAGE_TARGET_2SIGMA
WORKERS = bench.WORKERS
COVERAGE_FACTOR = 10  # –, coverage is judged on this many times the seeds (default only)


@dataclass(frozen=True)
class Trial:
    """One tracker on one recording (simulated or real)."""

    source: str  # family name, or the recording's name and grade
    seed: int | None
    tracker: str
    rms_m: float | None  # position RMS over the recording (start frame); None: no truth
    endpoint_m: float | None
    still_rms_m: float | None
    still_endpoint_m: float | None
    tilt_deg: float | None  # the stored run's
    live_tilt_deg: float | None  # the running estimate's (default tracker only)
    vqf_online_deg: float | None
    vqf_offline_deg: float | None
    errors: tuple[float, ...]  # distance errors of the moves measured (m)
    sigmas: tuple[float, ...]  # their 1σ (m)
    unresolved: int  # moves the tracker held and did not measure
    rests: int  # true rests of LOST_REST_S or more
    rests_lost: int
    sigma_ok: bool  # every σ it reported is finite and positive
    coverage_only: bool = False  # a further seed run for coverage: the moves' σ alone


def _tilt(estimate: Array, truth: Array | None) -> float | None:
    if truth is None:
        return None
    value = bench.orientation_errors(estimate, truth)[0]
    return None if math.isnan(value) else value


def vqf_tilts(recording: Recording) -> tuple[float | None, float | None]:
    """Tilt RMS of VQF online and offline (6D, the ``vqf`` package) on the same samples."""
    samples, truth = recording.samples, recording.truth.orientation
    if truth is None or len(samples) < 2:
        return None, None
    period = float(np.median(np.diff(samples.t)))
    gyroscope = np.ascontiguousarray(np.nan_to_num(samples.gyroscope))
    accelerometer = np.ascontiguousarray(samples.accelerometer)
    online = vqf.VQF(period).updateBatch(gyroscope, accelerometer)["quat6D"]
    offline = vqf.offlineVQF(gyroscope, accelerometer, None, period)["quat6D"]
    return _tilt(online, truth), _tilt(offline, truth)


def _live_tilt(recording: Recording) -> float | None:
    """The default tracker's live orientation is its running filter's (VQF, project settings,
    anchored by the OS orientation when the samples carry it)."""
    samples = recording.samples
    settings = OrientationSettings(sample_time=sample_time_for(samples.t))
    running = FusedOrientation(settings).update(
        samples.t, samples.gyroscope, samples.accelerometer, samples.os_orientation
    )
    return _tilt(running.orientation, recording.truth.orientation)


def _rests_found(
    recording: Recording, rest_flags: Array, segments: Sequence[dict[str, Any]]
) -> tuple[int, int]:
    """(true rests of LOST_REST_S or more, those the tracker did not find).

    A rest is found when a live rest flag lies in it, when a move the tracker measured begins
    or ends within ``REST_EDGE_S`` of it, or when the tracker's rests (what lies between its
    moves, before the first and after the last) cover half of it: a rest confirmed when the
    trial stops flags no live pose, and a boundary put a few tenths of a second early or late
    is still the same rest."""
    rests = recording.metadata.get("rests")
    if not isinstance(rests, list):
        return 0, 0
    t = recording.samples.t
    start, end = float(t[0]), float(t[-1])
    edges = [(float(s["start_s"]) + start, float(s["end_s"]) + start) for s in segments]
    tracked = (
        [(start, edges[0][0])]
        + [(a[1], b[0]) for a, b in itertools.pairwise(edges)]
        + [(edges[-1][1], end)]
        if edges
        else []
    )
    count = lost = 0
    for first, last in rests:
        first, last = float(first), float(last)
        if last - first < LOST_REST_S:
            continue
        count += 1
        inside = (t >= first) & (t <= last)
        covered = sum(max(0.0, min(last, b) - max(first, a)) for a, b in tracked)
        near = any(first - REST_EDGE_S <= e <= last + REST_EDGE_S for pair in edges for e in pair)
        if not (np.any(rest_flags[inside]) or near or covered >= 0.5 * (last - first)):
            lost += 1
    return count, lost


def evaluate(recording: Recording, source: str, seed: int | None) -> list[Trial]:
    """Every tracker of :data:`TRACKERS` and standing still on one recording."""
    truth = recording.truth
    first = bench._first_valid_truth(truth)
    truth_sf: Array | None = None
    valid: Array | None = None
    if first is not None and truth.position is not None and truth.orientation is not None:
        frame = StartFrame()
        frame.fix(truth.orientation[first], truth.position[first])
        truth_sf = frame.position(truth.position)
        valid = np.all(np.isfinite(truth_sf), axis=1)
    online, offline = vqf_tilts(recording)
    still_rms = still_end = None
    if truth_sf is not None and valid is not None:
        relative = truth_sf[valid] - truth_sf[first]
        still_rms = float(np.sqrt(np.mean(np.sum(relative**2, axis=1))))
        still_end = float(np.linalg.norm(relative[-1]))
    default = trackers.default_name()
    out: list[Trial] = []
    for name in TRACKERS:
        result = replay(recording, name)
        positions = result.trajectory.position
        rms = end = None
        if truth_sf is not None and valid is not None:
            error = (positions - positions[first])[valid] - (truth_sf[valid] - truth_sf[first])
            rms = float(np.sqrt(np.mean(np.sum(error**2, axis=1))))
            end = float(np.linalg.norm(error[-1]))
        # Coverage is of the moves measured: a held (unresolved) move gives no reading.
        measured = [segment for segment in result.segments if "unresolved" not in segment]
        unresolved = len(result.segments) - len(measured)
        errors, sigmas = _measured_only(recording, measured, positions, truth_sf)
        sigma_ok = name != default or _sigmas_ok(result.segments)
        rests, lost = (
            (0, 0)
            if name == "seed"
            else _rests_found(recording, result.trajectory.rest, result.segments)
        )
        out.append(
            Trial(
                source=source,
                seed=seed,
                tracker=name,
                rms_m=rms,
                endpoint_m=end,
                still_rms_m=still_rms,
                still_endpoint_m=still_end,
                tilt_deg=_tilt(result.trajectory.orientation, truth.orientation),
                live_tilt_deg=_live_tilt(recording) if name == default else None,
                vqf_online_deg=online,
                vqf_offline_deg=offline,
                errors=tuple(errors),
                sigmas=tuple(sigmas),
                unresolved=unresolved,
                rests=rests,
                rests_lost=lost,
                sigma_ok=sigma_ok,
            )
        )
    return out


def _sigmas_ok(segments: Sequence[dict[str, Any]]) -> bool:
    """Every segment reports a σ per axis, each finite and positive."""
    return all(
        segment.get("displacement_sigma_m") is not None
        and all(math.isfinite(v) and v > 0 for v in segment["displacement_sigma_m"])
        for segment in segments
    )


def _measured_only(
    recording: Recording,
    segments: list[dict[str, Any]],
    positions: Array,
    truth_sf: Array | None,
) -> tuple[list[float], list[float]]:
    if truth_sf is None or not isinstance(recording.metadata.get("moves"), list):
        return [], []
    summary = {"segments": segments}
    _, _, _, checks, _ = bench._evaluate_case(recording, summary, positions, truth_sf)
    pairs = [
        (c.distance_error_m, c.distance_sigma_m)
        for c in checks
        if c.distance_error_m is not None and c.distance_sigma_m is not None
    ]
    return [p[0] for p in pairs], [p[1] for p in pairs]


def family_job(family: str, seed: int) -> list[Trial]:
    member = families.draw(family, seed)
    return evaluate(families.simulate(member), family, seed)


def coverage_job(family: str, seed: int) -> list[Trial]:
    """The default tracker alone on one further seed: its moves' errors and σ."""
    recording = families.simulate(families.draw(family, seed))
    default = trackers.default_name()
    result = replay(recording, default)
    measured = [segment for segment in result.segments if "unresolved" not in segment]
    truth_sf = bench.truth_in_start_frame(recording.truth)
    errors, sigmas = _measured_only(recording, measured, result.trajectory.position, truth_sf)
    return [
        Trial(
            source=family,
            seed=seed,
            tracker=default,
            rms_m=None,
            endpoint_m=None,
            still_rms_m=None,
            still_endpoint_m=None,
            tilt_deg=None,
            live_tilt_deg=None,
            vqf_online_deg=None,
            vqf_offline_deg=None,
            errors=tuple(errors),
            sigmas=tuple(sigmas),
            unresolved=len(result.segments) - len(measured),
            rests=0,
            rests_lost=0,
            sigma_ok=_sigmas_ok(result.segments),
            coverage_only=True,
        )
    ]


def coverage_seeds(seeds: Sequence[int]) -> list[int]:
    """The further seeds whose moves count for coverage alone: after the last of ``seeds``."""
    if not seeds:
        return []
    return list(range(max(seeds) + 1, max(seeds) + 1 + (COVERAGE_FACTOR - 1) * len(seeds)))


def recording_job(path_text: str, grade: str) -> list[Trial]:
    path = Path(path_text)
    recording = read_csv(path.read_bytes())
    if grade == "browser":
        recording = bench.browser_grade(recording)
    return evaluate(recording, f"{path.stem} ({grade})", None)


def run(
    seeds: Sequence[int], datasets: Path | None, family_names: Sequence[str] = families.FAMILIES
) -> list[Trial]:
    jobs: list[tuple[str, Any]] = [("family", (f, s)) for f in family_names for s in seeds]
    jobs += [("coverage", (f, s)) for f in family_names for s in coverage_seeds(seeds)]
    if datasets is not None and datasets.is_dir():
        for path in sorted(datasets.glob("*.csv")):
            if bench._is_calibration_recording(path):
                continue
            jobs += [("recording", (str(path), grade)) for grade in bench.GRADES]
    workers = min(WORKERS, os.cpu_count() or 1, len(jobs))
    if workers <= 1:
        return [t for job in jobs for t in _job(job)]
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        return [t for result in pool.map(_job, jobs) for t in result]


def _job(job: tuple[str, Any]) -> list[Trial]:
    kind, arguments = job
    if kind == "coverage":
        return coverage_job(*arguments)
    return family_job(*arguments) if kind == "family" else recording_job(*arguments)


# ------------------------------------------------------------------------------------------
# Verdicts
# ------------------------------------------------------------------------------------------


def _rms(values: Sequence[float]) -> float:
    return float(math.sqrt(sum(v * v for v in values) / len(values)))


def summarise(trials: Sequence[Trial]) -> dict[str, Any]:
    """Figures and verdicts of one (source, tracker) group: coverage over all its trials,
    the rest over those not run for coverage alone."""
    everything = trials
    trials = [t for t in everything if not t.coverage_only]
    with_truth = [t for t in trials if t.rms_m is not None and t.still_rms_m is not None]
    out: dict[str, Any] = {"trials": len(trials), "coverage_trials": len(everything)}
    if with_truth:
        rms = _rms([t.rms_m for t in with_truth if t.rms_m is not None])
        still = _rms([t.still_rms_m for t in with_truth if t.still_rms_m is not None])
        end = float(np.mean([t.endpoint_m for t in with_truth]))
        still_end = float(np.mean([t.still_endpoint_m for t in with_truth]))
        worse = sum(
            1
            for t in with_truth
            if t.rms_m is not None
            and t.still_rms_m is not None
            and t.endpoint_m is not None
            and t.still_endpoint_m is not None
            and (
                t.rms_m > t.still_rms_m + SWAY_TOLERANCE_M
                or t.endpoint_m > t.still_endpoint_m + ENDPOINT_SLACK_M
            )
        )
        out.update(
            rms_cm=rms * bench.CM,
            still_rms_cm=still * bench.CM,
            endpoint_mean_cm=end * bench.CM,
            still_endpoint_mean_cm=still_end * bench.CM,
            endpoint_median_cm=float(np.median([t.endpoint_m for t in with_truth])) * bench.CM,
            trials_worse_than_still=worse,
            position_pass=rms <= still + SWAY_TOLERANCE_M and end <= still_end + ENDPOINT_SLACK_M,
        )
    errors = [e for t in everything for e in t.errors]
    sigmas: list[float | None] = [s for t in everything for s in t.sigmas]
    coverage = bench.sigma_coverage(errors, sigmas)
    out["moves_measured"] = coverage.moves
    out["moves_unresolved"] = sum(t.unresolved for t in everything)
    out["within_1sigma"] = coverage.fraction_1sigma
    out["within_2sigma"] = coverage.fraction_2sigma
    if coverage.moves >= 10 and coverage.fraction_1sigma is not None:
        low, high = COVERAGE_1SIGMA
        out["coverage_pass"] = (
            low <= coverage.fraction_1sigma <= high
            and (coverage.fraction_2sigma or 0.0) >= COVERAGE_2SIGMA
        )
    out["sigma_pass"] = all(t.sigma_ok for t in everything)
    out["rests"] = sum(t.rests for t in trials)
    out["rests_lost"] = sum(t.rests_lost for t in trials)
    tilts = [t for t in trials if t.tilt_deg is not None and t.vqf_offline_deg is not None]
    if tilts:
        out["tilt_deg"] = _rms([t.tilt_deg for t in tilts if t.tilt_deg is not None])
        out["vqf_offline_deg"] = _rms([t.vqf_offline_deg for t in tilts if t.vqf_offline_deg])
        out["vqf_online_deg"] = _rms([t.vqf_online_deg for t in tilts if t.vqf_online_deg])
        live = [t.live_tilt_deg for t in tilts if t.live_tilt_deg is not None]
        if live:
            out["live_tilt_deg"] = _rms(live)
            out["live_tilt_pass"] = out["live_tilt_deg"] <= TILT_RATIO * out["vqf_online_deg"]
            out["tilt_pass"] = out["tilt_deg"] <= TILT_RATIO * out["vqf_offline_deg"]
    return out


def _group(trials: Sequence[Trial]) -> dict[tuple[str, str], list[Trial]]:
    out: dict[tuple[str, str], list[Trial]] = {}
    for trial in trials:
        out.setdefault((trial.source, trial.tracker), []).append(trial)
    return out


def _cell(value: float | None, digits: int = 1) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def _verdict(value: object) -> str:
    return "–" if value is None else ("PASS" if value else "FAIL")


def table(trials: Sequence[Trial]) -> tuple[list[str], list[list[str]]]:
    """One row per source: standing still, the thesis and the default side by side."""
    groups = _group(trials)
    default = trackers.default_name()
    headers = [
        "source",
        "still RMS / end cm",
        "seed RMS / end cm",
        f"{default} RMS / end cm",
        "worse",
        "position",
        f"1σ / 2σ (moves, held; {COVERAGE_FACTOR}× seeds)",
        "coverage",
        "rests lost",
        "tilt live / VQF on °",
        "tilt run / VQF off °",
        "tilt",
    ]
    rows: list[list[str]] = []
    sources = list(dict.fromkeys(t.source for t in trials))
    for source in sources:
        mine = summarise(groups.get((source, default), []))
        seed = summarise(groups.get((source, "seed"), []))
        if "rms_cm" in mine:
            still = f"{_cell(mine['still_rms_cm'])} / {_cell(mine['still_endpoint_mean_cm'])}"
            thesis = f"{_cell(seed.get('rms_cm'))} / {_cell(seed.get('endpoint_mean_cm'))}"
            own = f"{_cell(mine['rms_cm'])} / {_cell(mine['endpoint_mean_cm'])}"
            worse = f"{mine['trials_worse_than_still']} of {mine['trials']}"
        else:
            still = thesis = own = worse = "–"
        one, two = mine.get("within_1sigma"), mine.get("within_2sigma")
        coverage = (
            f"{_cell(None if one is None else 100 * one, 0)} / "
            f"{_cell(None if two is None else 100 * two, 0)} % "
            f"({mine['moves_measured']}, {mine['moves_unresolved']})"
        )
        rows.append(
            [
                source,
                still,
                thesis,
                own,
                worse,
                _verdict(mine.get("position_pass")),
                coverage,
                _verdict(mine.get("coverage_pass")),
                f"{mine['rests_lost']} of {mine['rests']}",
                f"{_cell(mine.get('live_tilt_deg'), 2)} / {_cell(mine.get('vqf_online_deg'), 2)}",
                f"{_cell(mine.get('tilt_deg'), 2)} / {_cell(mine.get('vqf_offline_deg'), 2)}",
                _verdict(
                    None
                    if "tilt_pass" not in mine
                    else mine["tilt_pass"] and mine["live_tilt_pass"]
                ),
            ]
        )
    return headers, rows


def report(trials: Sequence[Trial]) -> dict[str, Any]:
    groups = _group(trials)
    return {
        "trials": [asdict(t) for t in trials],
        "summary": {f"{s} / {k}": summarise(v) for (s, k), v in groups.items()},
    }


def seeds_for(quick: bool, first: int | None, count: int | None) -> list[int]:
    start = FIRST_SEED if first is None else first
    n = count or (QUICK_SEEDS if quick else SEEDS)
    return list(range(start, start + n))
