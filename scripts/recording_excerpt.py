"""Cut a short excerpt of a canonical recording (``shared/datasets/README.md``) and resample it to
the browser's 60 Hz, for a test that plays it through the phone page.

    .venv/bin/python scripts/recording_excerpt.py DATASET.csv --start 111.0 --stop 135.5 \\
        --out tests/data/broad_14_excerpt.csv

What it does, in order:
- keeps the recording's samples between ``--start`` and ``--stop`` (s, the recording's own t);
- resamples them onto a uniform grid of ``--rate`` Hz (t = 0, 1/rate, … from ``--start``):
  accelerometer and gyroscope as the mean over each grid step (a box of one step centred on the
  grid time, as a sensor's low-pass would; the mean keeps the integral, so velocity is not biased);
  true position interpolated linearly, true orientation taken from the nearest sample;
- moves the true position's origin to the excerpt's first grid sample (world frame unchanged:
  z up, as in the recording);
- writes the canonical CSV's columns t, ax..az, wx..wz, px..pz, qw..qz with fixed decimals
  (finer than Chromium's own rounding of 0.1 m/s² and 0.1 deg/s, so nothing the page sees is lost).

Frames and units are the canonical CSV's: device frame for the sensors (m/s² with gravity, rad/s),
world frame (z up) for the truth (m; quaternion device → world, scalar first).

The excerpt's licence is the recording's: the attribution goes into the README beside it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

COLUMNS = ("t", "ax", "ay", "az", "wx", "wy", "wz", "px", "py", "pz", "qw", "qx", "qy", "qz")
DEFAULT_RATE_HZ = 60.0  # Hz, what Chromium asks its motion sensors for
# Decimals written per column group: time 1 µs, acceleration 1 mm/s², angular rate 0.1 mrad/s,
# position 0.1 mm, quaternion 1e-5.
DECIMALS = {"t": 6, "a": 3, "w": 4, "p": 4, "q": 5}


def _columns(table: np.ndarray, names: tuple[str, ...], header: list[str]) -> np.ndarray:
    return np.column_stack([table[:, header.index(name)] for name in names])


def excerpt(
    table: np.ndarray, header: list[str], *, start: float, stop: float, rate_hz: float
) -> np.ndarray:
    """(N, 14) rows in COLUMNS order on a uniform grid from ``start`` to ``stop``."""
    t = table[:, header.index("t")]
    accelerometer = _columns(table, ("ax", "ay", "az"), header)  # m/s², device
    gyroscope = _columns(table, ("wx", "wy", "wz"), header)  # rad/s, device
    position = _columns(table, ("px", "py", "pz"), header)  # m, world
    orientation = _columns(table, ("qw", "qx", "qy", "qz"), header)  # device → world
    step = 1.0 / rate_hz  # s
    count = int(np.floor((stop - start) * rate_hz + 1e-9)) + 1
    grid = start + step * np.arange(count)

    # Box means: cumulative sums over the recording, differenced at the step edges.
    edges = np.concatenate([grid - step / 2, [grid[-1] + step / 2]])
    edge_index = np.searchsorted(t, edges)
    if np.any(np.diff(edge_index) == 0):
        raise SystemExit("the recording is sparser than the grid: no sample in some step")

    def box_mean(values: np.ndarray) -> np.ndarray:
        sums = np.vstack([np.zeros(values.shape[1]), np.cumsum(values, axis=0)])
        counts = np.diff(edge_index)[:, None]
        return (sums[edge_index[1:]] - sums[edge_index[:-1]]) / counts

    position_grid = np.column_stack([np.interp(grid, t, position[:, i]) for i in range(3)])
    if not np.all(np.isfinite(position_grid)):
        raise SystemExit("the truth's position has gaps inside the excerpt")
    position_grid -= position_grid[0]
    nearest = np.clip(np.searchsorted(t, grid), 1, len(t) - 1)
    nearest -= (grid - t[nearest - 1]) < (t[nearest] - grid)
    orientation_grid = orientation[nearest]
    if not np.all(np.isfinite(orientation_grid)):
        raise SystemExit("the truth's orientation has gaps inside the excerpt")
    # One sign for the whole excerpt (q and -q are the same rotation): w ≥ 0 at the start, then
    # continuous, so a reader interpolating them sees no jump.
    signs = np.sign(np.sum(orientation_grid[1:] * orientation_grid[:-1], axis=1))
    signs = np.concatenate([[1.0], np.cumprod(np.where(signs == 0, 1.0, signs))])
    orientation_grid *= signs[:, None] * (1.0 if orientation_grid[0, 0] >= 0 else -1.0)
    return np.column_stack(
        [
            grid - start,
            box_mean(accelerometer),
            box_mean(gyroscope),
            position_grid,
            orientation_grid,
        ]
    )


def write(rows: np.ndarray, out: Path) -> None:
    groups = "t" + "aaa" + "www" + "ppp" + "qqqq"  # the decimals group of each column
    lines = [",".join(COLUMNS)]
    for row in rows:
        lines.append(
            ",".join(
                f"{value:.{DECIMALS[group]}f}" for value, group in zip(row, groups, strict=True)
            )
        )
    out.write_text("\n".join(lines) + "\n", encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recording", type=Path, help="a canonical CSV with truth px..qz")
    parser.add_argument("--start", type=float, required=True, help="s, recording time")
    parser.add_argument("--stop", type=float, required=True, help="s, recording time")
    parser.add_argument("--rate", type=float, default=DEFAULT_RATE_HZ, help="Hz")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    with args.recording.open(encoding="utf-8") as source:
        header = source.readline().strip().split(",")
    missing = [name for name in COLUMNS if name not in header]
    if missing:
        raise SystemExit(f"{args.recording}: no column {', '.join(missing)}")
    table = np.genfromtxt(args.recording, delimiter=",", skip_header=1, dtype=np.float64)
    rows = excerpt(table, header, start=args.start, stop=args.stop, rate_hz=args.rate)
    write(rows, args.out)
    size = args.out.stat().st_size
    print(f"{args.out}: {len(rows)} rows, {rows[-1, 0]:.3f} s, {size / 1000:.0f} kB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
