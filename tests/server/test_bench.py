"""The benchmark's metrics on hand-computed cases, and one tiny end-to-end accuracy run."""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import numpy as np
import pytest

from phonepose import bench, bench_speed, cli, tracking
from phonepose.core import quaternion as quat
from phonepose.core import simulate as sim
from phonepose.core import trackers
from phonepose.core.samples import Recording, Samples, Truth


@pytest.mark.parametrize(
    ("true", "tracked", "expected"),
    [
        # Exact: no error on either axis.
        ((1.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0)),
        # The model stayed at the start (the thesis's window): 100 % on both axes.
        ((1.0, 0.0, 0.0), (0.0, 0.0, 0.0), (100.0, 100.0)),
        # Half way along the chord: 50 % on both.
        ((1.0, 0.0, 0.0), (0.5, 0.0, 0.0), (50.0, 50.0)),
        # a1 = (√½, √½): s_r = √½, s_m = 1.3·√½ → 30 %; a2 = (√½, −√½): s_m = 1.1·√½ → 10 %.
        ((1.0, 0.0, 0.0), (1.2, 0.1, 0.0), (30.0, 10.0)),
        # Truth along y (u = (0, 1)): a1 = R(+45°)u = (−√½, √½), s_r = 2√½, s_m = 2.2√½ → 10 %;
        # a2 = (√½, √½), s_m = 2.6√½ → 30 %. The vertical component plays no part.
        ((0.0, 2.0, 0.0), (0.2, 2.4, 5.0), (10.0, 30.0)),
    ],
)
def test_per_axis_percent_error_on_the_45_degree_axes(
    true: tuple[float, float, float],
    tracked: tuple[float, float, float],
    expected: tuple[float, float],
) -> None:
    errors = bench.per_axis_percent_error(np.array(true), np.array(tracked))
    assert errors is not None
    np.testing.assert_allclose(errors, expected, atol=1e-9)


def test_per_axis_percent_error_needs_a_horizontal_displacement() -> None:
    # 3 cm horizontally (under the 5 cm floor) and 1 m up: no percentage.
    assert bench.per_axis_percent_error(np.array([0.03, 0.0, 1.0]), np.zeros(3)) is None


def test_sigma_coverage_counts_within_one_and_two_sigma() -> None:
    errors = [0.5, -1.5, 2.5, 0.1, 1.0, 2.0]
    sigmas: list[float | None] = [1.0, 1.0, 1.0, None, 1.0, math.nan]
    coverage = bench.sigma_coverage(errors, sigmas)
    # With a σ: 0.5 (≤1σ), 1.5 (≤2σ), 2.5 (neither), 1.0 (≤1σ, the edge counts).
    assert (coverage.moves, coverage.within_1sigma, coverage.within_2sigma) == (4, 2, 3)
    assert coverage.fraction_1sigma == pytest.approx(0.5)
    assert coverage.fraction_2sigma == pytest.approx(0.75)
    assert bench.sigma_coverage([], []).fraction_1sigma is None


def test_match_moves_by_time_overlap() -> None:
    moves = [(2.5, 6.5), (8.5, 11.0)]
    # A short spurious segment near the first move's end is left unmatched.
    segments = [(2.7, 6.3), (6.4, 6.6), (8.6, 10.9)]
    assert bench.match_moves(moves, segments) == [0, 2]
    # One segment across both moves (the rest between them missed) counts for one move only.
    assert bench.match_moves(moves, [(2.4, 10.0)]) == [0, None]
    assert bench.match_moves(moves, []) == [None, None]


def _recording(rate_hz: float, seconds: float) -> Recording:
    t = np.arange(0.0, seconds, 1.0 / rate_hz)
    accelerometer = np.column_stack([t, np.zeros_like(t), np.full_like(t, 9.81)])
    gyroscope = np.column_stack([np.full_like(t, 0.0123), -0.2 * t, np.zeros_like(t)])
    position = np.column_stack([t, 2.0 * t, np.zeros_like(t)])
    orientation = np.tile(quat.IDENTITY, (t.shape[0], 1))
    return Recording(
        samples=Samples.create(t, accelerometer, gyroscope),
        truth=Truth(position=position, orientation=orientation),
    )


def test_browser_grade_resamples_to_60_hz_with_jitter_and_rounds() -> None:
    graded = bench.browser_grade(_recording(400.0, 20.0))
    t = graded.samples.t
    intervals = np.diff(t)
    assert np.all(intervals > 0.0)
    assert np.mean(intervals) == pytest.approx(1.0 / 60.0, rel=0.01)
    assert 0.002 < np.std(intervals) < 0.004  # N(0, 3 ms) jitter
    # Accelerometer: ax = t interpolated, then rounded to 0.1 m/s²; az 9.81 → 9.8.
    accelerometer = graded.samples.accelerometer
    np.testing.assert_allclose(accelerometer[:, 0], np.round(t / 0.1) * 0.1, atol=1e-9)
    np.testing.assert_allclose(accelerometer[:, 2], 9.8, atol=1e-12)
    # Gyroscope: 0.0123 rad/s = 0.7047 °/s → 0.7 °/s, rounded in deg/s and converted back.
    gyroscope_deg = graded.samples.gyroscope / (math.pi / 180.0)
    np.testing.assert_allclose(gyroscope_deg[:, 0], 0.7, atol=1e-9)
    np.testing.assert_allclose(gyroscope_deg, np.round(gyroscope_deg, 1), atol=1e-9)
    # Truth position interpolated linearly (px = t), orientation carried over.
    assert graded.truth.position is not None and graded.truth.orientation is not None
    np.testing.assert_allclose(graded.truth.position[:, 1], 2.0 * t, atol=1e-9)
    assert graded.truth.orientation.shape == (t.shape[0], 4)
    # The same draw every time: benchmarks are repeatable.
    np.testing.assert_array_equal(bench.browser_grade(_recording(400.0, 20.0)).samples.t, t)


def test_orientation_errors_remove_a_constant_yaw_only() -> None:
    rng = np.random.default_rng(1)
    truth = quat.normalize(rng.normal(size=(200, 4)))
    yaw = quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), 1.0)
    # A constant yaw offset in the world frame: no error once it is removed.
    tilt, total, count = bench.orientation_errors(quat.multiply(yaw, truth), truth)
    assert count == 200
    assert tilt == pytest.approx(0.0, abs=1e-6)
    assert total == pytest.approx(0.0, abs=1e-6)
    # Plus a 2° world tilt about x: 2° of tilt and 2° in all; NaN truth rows are left out.
    tilted = quat.multiply(
        quat.from_axis_angle(np.array([1.0, 0.0, 0.0]), math.radians(2.0)),
        quat.multiply(yaw, truth),
    )
    truth_with_gaps = truth.copy()
    truth_with_gaps[:10] = np.nan
    tilt, total, count = bench.orientation_errors(tilted, truth_with_gaps)
    assert count == 190
    assert tilt == pytest.approx(2.0, abs=1e-6)
    assert total == pytest.approx(2.0, abs=1e-6)


def test_histogram_svg_is_plain_svg_with_one_bar_per_bin() -> None:
    svg = bench.histogram_svg([1.0, 2.0, 2.5, 9.0, 19.0], title="a < b", x_label="% error")
    root = ElementTree.fromstring(svg)
    assert root.tag.endswith("svg")
    bars = [e for e in root if e.tag.endswith("rect")][1:]  # the first rect is the background
    heights = [float(b.attrib["height"]) for b in bars]
    assert len(bars) == 10  # 0–20 in bins of 2
    assert sum(h > 0 for h in heights) == 4  # bins 0–2, 2–4, 8–10, 18–20
    chart = bench.column_chart_svg(
        {"x": [1.0, 2.0], "z": [3.0, 4.0]}, title="t", x_label="trial", y_label="%"
    )
    ElementTree.fromstring(chart)


def test_tiny_accuracy_run_through_main_prints_one_json_object(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = cli.build_parser().parse_args(
        [
            "bench",
            "accuracy",
            "--json",
            "--seeds",
            "1",
            "--datasets",
            str(tmp_path / "none"),
            "--report",
            str(tmp_path / "report"),
        ]
    )
    args.trajectories = ["line_30cm"]  # one trajectory and one thesis trial keep this fast
    args.thesis_seeds = [1000]
    assert bench.main(args) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["seeds"] == [1000]
    assert set(data["simulated"]) == {"line_30cm"}
    figures = data["simulated"]["line_30cm"]["six-face"][data["default_tracker"]]
    for key in (
        "endpoint_median_cm",
        "endpoint_p90_cm",
        "length_error_median_cm",
        "per_axis_mean_percent",
        "coverage",
        "moves",
    ):
        assert key in figures
    assert set(data["simulated"]["line_30cm"]) == set(bench.CALIBRATIONS)
    assert {r["requirement"].split(" ≤")[0] for r in data["requirements"]} >= {
        "30 cm endpoint median"
    }
    assert data["thesis"]["thesis_means"]["average_percent"] == pytest.approx(91.3, abs=0.01)
    assert len(data["window_investigation"]) == len(bench.WINDOW_VARIANTS)
    assert data["datasets"]["absent"] is True
    report = (tmp_path / "report" / "accuracy.md").read_text(encoding="utf-8")
    assert "![fig-6.2.1" in report
    assert (tmp_path / "report" / "accuracy.json").exists()
    assert list((tmp_path / "report").glob("*.svg"))


def test_live_batch_cost_feeds_batches_of_six_samples() -> None:
    samples = sim.simulate("line_30cm", seed=1).samples.slice(0, 100)
    cost, batches = bench_speed.live_batch_cost("eskf", [samples, samples.slice(0, 12)], runs=1)
    assert batches == 17 + 2  # ceil(100 / 6) and 12 / 6
    assert math.isfinite(cost) and cost >= 0.0


def test_bench_load_is_not_implemented_yet(capsys: pytest.CaptureFixture[str]) -> None:
    args = cli.build_parser().parse_args(["bench", "load"])
    assert bench.main(args) == bench.EXIT_NOT_IMPLEMENTED
    assert "not implemented" in capsys.readouterr().err


def test_a_walks_verdict_at_browser_grade_weighs_every_timing_draw() -> None:
    """One timing draw can go either way: the browser-grade verdict compares the means over
    every draw, and says how many the default won; as recorded, the one run decides."""
    from types import SimpleNamespace

    default = "eskf"

    def job(
        grade: str, ours: float, theirs: float, draws: dict[str, list[float]] | None
    ) -> dict[str, object]:
        out: dict[str, object] = {
            "recording": "walk",
            "grade": grade,
            "trackers": {
                default: {"loop_closure_percent": ours},
                "xio-foot": {"loop_closure_percent": theirs},
            },
        }
        if draws is not None:
            out["walk_draws"] = draws
        return out

    draws = {default: [1.9, 1.0, 1.1, 0.9], "xio-foot": [1.2, 1.6, 1.7, 1.8]}
    result = SimpleNamespace(
        default_tracker=default,
        datasets={
            "recordings": [
                job("recorded", 0.3, 0.5, None),
                job("browser", 1.9, 1.2, draws),
                job("browser", 1.0, 1.5, {default: [1.0, 2.0], "xio-foot": [1.5, 1.0]}),
            ]
        },
    )
    lines = bench.walk_verdicts(result)  # type: ignore[arg-type]
    assert lines[0].startswith("- PASS: walk (recorded) loop closes to 0.30 %")
    assert lines[1].startswith("- PASS: walk (browser, mean over 4 timing draws)")
    assert "1.23 % with eskf (0.90–1.90)" in lines[1] and "better in 3 of 4" in lines[1]
    assert "the tables' draw: 1.90 / 1.20 %" in lines[1]
    assert lines[2].startswith("- FAIL: walk (browser, mean over 2")  # 1.5 against 1.25


def test_bench_speed_runs_with_blas_on_one_thread(monkeypatch: pytest.MonkeyPatch) -> None:
    """Measured as the server's tracker workers run: `bench speed` starts again with numpy's
    BLAS on one thread unless every variable already says so."""
    for name in tracking.BLAS_THREAD_VARIABLES:
        monkeypatch.setenv(name, "1")
    assert not cli._blas_threads_left()
    monkeypatch.delenv("OMP_NUM_THREADS")
    assert cli._blas_threads_left()
    monkeypatch.setenv("OMP_NUM_THREADS", "4")
    assert cli._blas_threads_left()


def test_the_targets_are_judged_on_the_further_seeds_beside_the_shown_ones() -> None:
    # 1 m line: ten shown phones at 1 cm; thirty further ones at 6 cm (beyond the 5 cm p90).
    default = trackers.default_name()

    def case(seed: int, endpoint: float) -> bench.Case:
        return bench.Case(
            "line_1m",
            default,
            bench.REQUIREMENT_CALIBRATION,
            seed,
            endpoint,
            0.001,
            (1.0, 1.0),
            (bench.MoveCheck(0.001, 0.01),),
            0,
        )

    shown = [case(s, 0.01) for s in range(10)]
    further = [case(s, 0.06) for s in bench.judged_seeds(range(10))]
    assert len(further) == (bench.JUDGED_FACTOR - 1) * 10 and further[0].seed == 10
    rows = {
        r["requirement"].split(" ≤")[0]: r
        for r in bench._requirements([*shown, *further], shown, default)
    }
    p90 = rows["1 m endpoint p90"]
    assert p90["shown"] == pytest.approx(1.0) and p90["value"] == pytest.approx(6.0)
    assert p90["seeds"] == 10 * bench.JUDGED_FACTOR and p90["pass"] is False
    assert bench._requirements(shown, shown, default)[4]["pass"] is True
