"""``phonepose bench speed``: replay throughput of every tracker on one long recording, judged
per CPU second, and the CPU time per live batch (6 samples per ``update``, as the server calls
it). Timings are noisy: it prints figures and ratios, no test asserts them.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from phonepose.bench import _datasets_folder, _tracker_order, text_table
from phonepose.canonical_csv import read_csv
from phonepose.core import simulate as sim
from phonepose.core import trackers
from phonepose.core.orientation import FusedOrientation
from phonepose.core.samples import Recording, Samples
from phonepose.replay import replay

# --- Speed ---
SPEED_RUNS = 7  # best of (the machine's speed wanders by ±10 % between runs)
SPEED_REQUIREMENT = 100_000.0  # samples/s, the default tracker on one core
SPEED_SIMULATED_RATE_HZ = 1500.0  # Hz, when no BROAD file: all trajectories at this rate (~56k)
LIVE_BATCH_SAMPLES = 6  # samples per phone batch live (60 Hz, 10 batches per second)


def _with_fused_os_orientation(recording: Recording) -> Recording:
    """The same samples with the server fusion's orientation in the OS orientation column."""
    samples = recording.samples
    fused = FusedOrientation().update(samples.t, samples.gyroscope, samples.accelerometer)
    with_os = Samples.create(
        samples.t,
        samples.accelerometer,
        samples.gyroscope,
        fused.orientation,
        samples.linear_acceleration,
    )
    return Recording(samples=with_os, truth=recording.truth, metadata=recording.metadata)


def speed_recording(datasets: Path) -> tuple[Recording, str]:
    """The BROAD recording when present, else all trajectories simulated at 1 kHz, end to end."""
    broad = sorted(datasets.glob("broad_*.csv")) if datasets.is_dir() else []
    if broad:
        recording = read_csv(broad[0].read_bytes())
        return _with_fused_os_orientation(recording), (
            f"{broad[0].name} ({len(recording.samples)} samples; OS orientation column filled "
            "with the server fusion's so smoother-os runs on the same samples)"
        )
    blocks: list[Samples] = []
    offset = 0.0
    for trajectory in sim.TRAJECTORIES:
        samples = sim.simulate(trajectory, seed=0, rate_hz=SPEED_SIMULATED_RATE_HZ).samples
        blocks.append(
            Samples.create(
                samples.t - samples.t[0] + offset,
                samples.accelerometer,
                samples.gyroscope,
                samples.os_orientation,
                samples.linear_acceleration,
            )
        )
        offset = float(blocks[-1].t[-1]) + 1.0 / SPEED_SIMULATED_RATE_HZ
    joined = Samples.concatenate(blocks)
    return Recording(samples=joined), (
        f"all {len(sim.TRAJECTORIES)} simulated trajectories at {SPEED_SIMULATED_RATE_HZ:g} Hz "
        f"end to end ({len(joined)} samples)"
    )


def live_trials() -> list[Samples]:
    """Every simulated trajectory at the browser's 60 Hz, one trial each (seed 0)."""
    return [sim.simulate(trajectory, seed=0).samples for trajectory in sim.TRAJECTORIES]


def live_batch_cost(
    name: str, trials: Sequence[Samples], *, runs: int = SPEED_RUNS
) -> tuple[float, int]:
    """CPU ms per live batch: each trial fed to a new tracker in batches of
    ``LIVE_BATCH_SAMPLES``, as the live server calls ``update``; the best of ``runs``, and
    the number of batches per run."""
    best, batches = math.inf, 0
    for _ in range(runs):
        batches, cpu = 0, 0.0
        for samples in trials:
            tracker = trackers.create(name)
            started = time.process_time()
            for start in range(0, len(samples), LIVE_BATCH_SAMPLES):
                tracker.update(samples.slice(start, start + LIVE_BATCH_SAMPLES))
                batches += 1
            cpu += time.process_time() - started
        best = min(best, 1000.0 * cpu / max(batches, 1))
    return best, batches


def speed(args: argparse.Namespace) -> int:
    recording, description = speed_recording(_datasets_folder(args))
    trials = live_trials()
    n = len(recording.samples)
    default = trackers.default_name()
    rows: dict[str, dict[str, float]] = {}
    for name in _tracker_order(trackers.names()):
        best, best_cpu = math.inf, math.inf
        for _ in range(SPEED_RUNS):
            started, started_cpu = time.perf_counter(), time.process_time()
            replay(recording, name)
            best = min(best, time.perf_counter() - started)
            best_cpu = min(best_cpu, time.process_time() - started_cpu)
        live_ms, live_batches = live_batch_cost(name, trials)
        rows[name] = {
            "best_s": best,
            "samples_per_s": n / best,
            "best_cpu_s": best_cpu,
            "samples_per_cpu_s": n / best_cpu if best_cpu > 0 else math.inf,
            "live_batch_cpu_ms": live_ms,
        }
    # The requirement is per core: judged on this process's CPU time, which a machine shared
    # with other work does not inflate as it does the wall clock (both are printed).
    rate = rows[default]["samples_per_cpu_s"]
    passed = rate >= SPEED_REQUIREMENT
    verdict = (
        f"{'PASS' if passed else 'FAIL'}  {default}: {rate:,.0f} samples per CPU second "
        f"(requirement ≥ {SPEED_REQUIREMENT:,.0f} on one core; wall clock "
        f"{rows[default]['samples_per_s']:,.0f}/s with a load average of "
        f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)"
    )
    if args.json:
        sys.stdout.write(
            json.dumps(
                {
                    "recording": description,
                    "samples": n,
                    "runs": SPEED_RUNS,
                    "trackers": rows,
                    "requirement_samples_per_s": SPEED_REQUIREMENT,
                    "live_batch_samples": LIVE_BATCH_SAMPLES,
                    "live_batches": live_batches,
                    "default_tracker": default,
                    "pass": passed,
                },
                indent=1,
            )
            + "\n"
        )
    else:
        threads = os.environ.get("OPENBLAS_NUM_THREADS", "as many as cores")
        sys.stdout.write(
            f"phonepose bench speed: {description}, best of {SPEED_RUNS}; numpy's BLAS threads: "
            f"{threads} (the server's tracker workers: 1)\n\n"
        )
        sys.stdout.write(
            text_table(
                [
                    "tracker",
                    "best wall s",
                    "samples/s (wall)",
                    "best CPU s",
                    "samples/CPU s",
                    "CPU ms per live batch",
                ],
                [
                    [
                        name,
                        f"{r['best_s']:.3f}",
                        f"{r['samples_per_s']:,.0f}",
                        f"{r['best_cpu_s']:.3f}",
                        f"{r['samples_per_cpu_s']:,.0f}",
                        f"{r['live_batch_cpu_ms']:.3f}",
                    ]
                    for name, r in rows.items()
                ],
            )
            + "\n\n"
            + verdict
            + "\n"
            + f"Live batch: every simulated trajectory at 60 Hz ({live_batches} batches), fed "
            f"{LIVE_BATCH_SAMPLES} samples per update() call as the live server does (one "
            f"phone's batch, 10 per second), CPU time per call including the moves solved, "
            f"best of {SPEED_RUNS}\n"
        )
    return 0
