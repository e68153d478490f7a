"""The families benchmark judges coverage on more trials than it shows, and counts them apart."""

from __future__ import annotations

from phonepose import bench_families
from phonepose.bench_families import COVERAGE_FACTOR, Trial, coverage_seeds, summarise


def _trial(seed: int, errors: tuple[float, ...], *, coverage_only: bool) -> Trial:
    shown = not coverage_only
    return Trial(
        source="tremor",
        seed=seed,
        tracker="eskf",
        rms_m=0.1 if shown else None,
        endpoint_m=0.1 if shown else None,
        still_rms_m=0.2 if shown else None,
        still_endpoint_m=0.2 if shown else None,
        tilt_deg=None,
        live_tilt_deg=None,
        vqf_online_deg=None,
        vqf_offline_deg=None,
        errors=errors,
        sigmas=(0.01,) * len(errors),
        unresolved=1,
        rests=2 if shown else 0,
        rests_lost=0,
        sigma_ok=True,
        coverage_only=coverage_only,
    )


def test_the_further_seeds_follow_the_shown_ones() -> None:
    seeds = list(range(1000, 1100))
    further = coverage_seeds(seeds)
    assert further == list(range(1100, 1000 + COVERAGE_FACTOR * 100))
    assert not set(further) & set(seeds)
    assert coverage_seeds([]) == []


def test_coverage_counts_every_trial_and_the_rest_only_the_shown_ones() -> None:
    # Ten shown trials whose moves are all within 1σ, thirty further ones all beyond 2σ.
    shown = [_trial(s, (0.005, 0.005), coverage_only=False) for s in range(10)]
    further = [_trial(s, (0.03, 0.03), coverage_only=True) for s in range(10, 40)]
    out = summarise(shown + further)
    assert out["trials"] == 10 and out["coverage_trials"] == 40
    assert out["moves_measured"] == 80 and out["moves_unresolved"] == 40
    assert out["within_1sigma"] == 0.25 and out["within_2sigma"] == 0.25
    assert out["coverage_pass"] is False
    assert out["rests"] == 20 and abs(out["rms_cm"] - 10.0) < 1e-9 and out["position_pass"]
    # Without the further trials the same shown ones are over-covered (all within 1σ).
    assert summarise(shown)["within_1sigma"] == 1.0


def test_a_coverage_job_runs_the_default_alone() -> None:
    (trial,) = bench_families.coverage_job("short_rests", 3)
    assert trial.coverage_only and trial.tracker == "eskf" and trial.rms_m is None
    assert trial.errors and len(trial.errors) == len(trial.sigmas)
    assert all(s > 0 for s in trial.sigmas) and trial.sigma_ok
