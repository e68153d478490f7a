"""``phonepose bench load`` end to end on a real server process (figures checked, not timings)."""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
from pathlib import Path

from phonepose import loadbench

PHONEPOSE = (sys.executable, "-m", "phonepose.cli")


def test_bench_load_prints_the_figures_and_loses_nothing(tmp_path: Path) -> None:
    done = subprocess.run(
        [*PHONEPOSE, "bench", "load", "--phones", "2", "--seconds", "2", "--json"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)  # the only thing on stdout
    assert set(loadbench.JSON_KEYS) <= set(result)
    assert result["phones"] == 2 and result["phones_requested"] == 2
    assert result["lost"] == 0 and result["errors"] == {}
    assert result["sent"] == result["acked"] == result["archived"] > 0
    assert result["viewer_poses"] > 0  # each viewer got poses of its paired phone
    # The simulated phones yield the CPU to the server they measure.
    ours = os.getpriority(os.PRIO_PROCESS, 0)
    assert result["client_niceness"] == min(19, ours + loadbench.CLIENT_NICENESS)
    for key in ("p50_ms", "p99_ms", "cpu_percent", "peak_rss_mb", "samples_per_s"):
        assert isinstance(result[key], float) and result[key] > 0, key
    assert result["p50_ms"] <= result["p99_ms"]
    assert list(tmp_path.iterdir()) == []  # its server's archive was temporary


def test_bench_load_refuses_nonsense() -> None:
    done = subprocess.run(
        [*PHONEPOSE, "bench", "load", "--phones", "0"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 2 and "--phones" in done.stderr


def test_the_simulated_stream_goes_on_with_increasing_times() -> None:
    stream = loadbench.Stream(0)
    cycle = len(stream.rows) // loadbench.BATCH_SAMPLES + 3  # past the end of the trajectories
    times = [s["t"] for seq in range(cycle) for s in stream.batch(seq)]
    assert all(b > a for a, b in itertools.pairwise(times))
    assert all(len(stream.batch(seq)) == loadbench.BATCH_SAMPLES for seq in (0, cycle))
