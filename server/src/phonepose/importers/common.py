"""What every importer shares: the refusal, the result, one time base, and the sanity checks.

Frames and units of what comes out are the canonical CSV's (``canonical_csv``): device frame
(x right of the screen, y to its top, z out of it), accelerometer in m/s² *with* gravity (face
up reads az ≈ +9.81), gyroscope in rad/s (right-handed about the device axes), t in s.

The time base (:func:`on_time_base`): the gyroscope's own timestamps, cut to where the
accelerometer has samples on both sides; every other sensor (accelerometer, OS orientation,
gravity-free acceleration) is linearly interpolated onto them (quaternions component-wise in
one hemisphere, then normalised: adjacent samples differ by a fraction of a degree). t starts
at 0 at the first sample of that base; the export's wall-clock start is kept in metadata.

Pure: bytes and arrays in, arrays out; nothing here opens a file.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from phonepose.core.quaternion import Array
from phonepose.core.samples import Recording, Samples

STANDARD_GRAVITY = 9.80665  # m/s²
MIN_SAMPLES = 32  # samples on the time base, at least (a tracker needs a rest and a move)
REST_RATE_LIMIT = 0.2  # rad/s: |ω| under this counts as "at rest" for the units check
MIN_REST_SAMPLES = 10  # rest samples needed to judge |a| at rest (else every sample counts)
GRAVITY_TOLERANCE = 0.2  # –, |a| at rest must lie within ±20 % of g
NO_GRAVITY_LIMIT = 0.3 * STANDARD_GRAVITY  # m/s², |a| at rest under this: gravity was removed
G_UNITS = (0.8, 1.2)  # |a| at rest in this range: the acceleration is in g
MAX_RATE = 35.0  # rad/s (2000 °/s, a phone gyroscope's range): above, the unit is not rad/s
GAP_NOTE_S = 0.5  # s, a gap in a sensor's samples this long is mentioned in the notes


class ImportRefused(ValueError):
    """The input cannot become a trial; the message is one sentence saying what is missing
    and what to export instead."""


@dataclass(frozen=True)
class Stream:
    """One sensor's samples on its own clock, in canonical frame and units."""

    file: str  # where they came from (a zip entry or a file name)
    t: Array  # (N,) s, strictly increasing
    values: Array  # (N, k)

    def rate_hz(self) -> float:
        steps = np.diff(self.t)
        return float(1.0 / np.median(steps)) if steps.size else 0.0


@dataclass(frozen=True)
class Imported:
    """A recording read from an export, with what the export said about itself."""

    recording: Recording
    format: str  # "phyphox" | "sensor-logger" | "phonepose" | "canonical"
    name: str = ""  # a trial name from the export (may be empty)
    app: str | None = None  # "phyphox", "Sensor Logger", "phonepose"
    app_version: str | None = None
    device: str | None = None
    platform: str | None = None  # "android" | "ios" when the export says
    start_ms: int | None = None  # epoch ms of the first sample, when the export says
    rates_hz: dict[str, float] = field(default_factory=dict)  # Hz per sensor as recorded
    files: list[str] = field(default_factory=list)  # the export's files that were used
    sensors: list[str] = field(default_factory=list)  # "accelerometer", "gyroscope", …
    notes: list[str] = field(default_factory=list)  # what was assumed, dropped or changed
    time_base: str = ""
    # What the OS orientation (os_q) is: "absolute" (north), "relative", or None (none, or the
    # export does not say); a trial made from it keeps it (meta q_reference).
    q_reference: str | None = None

    @property
    def samples(self) -> int:
        return len(self.recording.samples)

    @property
    def duration_s(self) -> float:
        t = self.recording.samples.t
        return float(t[-1] - t[0]) if t.size else 0.0

    @property
    def rate_hz(self) -> float:
        n = self.samples
        return (n - 1) / self.duration_s if n > 1 and self.duration_s > 0 else 0.0

    def summary(self) -> dict[str, Any]:
        """What ``phonepose convert --json`` prints."""
        return {
            "format": self.format,
            "app": self.app,
            "app_version": self.app_version,
            "device": self.device,
            "platform": self.platform,
            "samples": self.samples,
            "rate_hz": round(self.rate_hz, 3),
            "duration_s": round(self.duration_s, 3),
            "sensors": list(self.sensors),
            "start_ms": self.start_ms,
            "files": list(self.files),
            "notes": list(self.notes),
            "q_reference": self.q_reference,
        }

    def source(self) -> dict[str, Any]:
        """What a trial keeps of its export (``meta.source``)."""
        return {
            **self.summary(),
            "rates_hz": {name: round(rate, 3) for name, rate in self.rates_hz.items()},
            "time_base": self.time_base,
        }


def first_increasing(t: Array) -> NDArray[np.bool_]:
    """A mask that keeps t strictly increasing (a repeated or earlier stamp is dropped)."""
    if t.size == 0:
        return np.ones(0, dtype=bool)
    running = np.maximum.accumulate(t)
    keep = np.ones(t.shape[0], dtype=bool)
    keep[1:] = t[1:] > running[:-1]  # above every stamp before it
    return keep


def clean_stream(file: str, t: Array, values: Array, notes: list[str]) -> Stream:
    """Rows with a missing value dropped, then rows whose time does not increase."""
    finite = np.all(np.isfinite(values), axis=1) & np.isfinite(t)
    if not bool(np.all(finite)):
        notes.append(f"{file}: {int(np.sum(~finite))} rows with missing values left out")
    t, values = t[finite], values[finite]
    kept = first_increasing(t)
    if not bool(np.all(kept)):
        dropped = int(kept.size - np.count_nonzero(kept))
        notes.append(f"{file}: {dropped} rows whose time did not increase left out")
    return Stream(file, np.ascontiguousarray(t[kept]), np.ascontiguousarray(values[kept]))


def _interpolate(stream: Stream, t: Array) -> Array:
    return np.stack(
        [np.interp(t, stream.t, stream.values[:, k]) for k in range(stream.values.shape[1])],
        axis=1,
    )


def _interpolate_quaternions(stream: Stream, t: Array) -> Array:
    q = stream.values / np.linalg.norm(stream.values, axis=1, keepdims=True)
    # Each sample in the hemisphere of the one before, so neighbours average sensibly.
    flips = np.cumsum(np.sum(q[1:] * q[:-1], axis=1) < 0.0) % 2
    q[1:] *= np.where(flips == 1, -1.0, 1.0)[:, None]
    out = _interpolate(Stream(stream.file, stream.t, q), t)
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    return np.where(out[:, :1] < 0.0, -out, out)  # w >= 0, as the phone page sends


def on_time_base(
    *,
    gyroscope: Stream,
    accelerometer: Stream,
    os_orientation: Stream | None = None,
    linear_acceleration: Stream | None = None,
    notes: list[str],
) -> tuple[Samples, float]:
    """The samples on the gyroscope's timestamps (see the module's docstring) and the
    original time of the base's first sample (s, the export's clock)."""
    for stream in (gyroscope, accelerometer):
        if stream.t.size < 2:
            raise ImportRefused(
                f"{stream.file} has {stream.t.size} usable sample(s): record for a few seconds"
            )
    inside = (gyroscope.t >= accelerometer.t[0]) & (gyroscope.t <= accelerometer.t[-1])
    t = gyroscope.t[inside]
    if t.size < MIN_SAMPLES:
        raise ImportRefused(
            f"the accelerometer and gyroscope share {t.size} samples of time "
            f"(at least {MIN_SAMPLES} needed): export both sensors of the same recording"
        )
    if t.size < gyroscope.t.size:
        notes.append(
            f"{gyroscope.t.size - t.size} gyroscope samples outside the accelerometer's time "
            "left out"
        )
    for stream in (accelerometer, gyroscope):
        gaps = np.diff(stream.t)
        if gaps.size and float(gaps.max()) > GAP_NOTE_S:
            notes.append(f"{stream.file}: a gap of {float(gaps.max()):.2f} s in its samples")
    extra: dict[str, Array | None] = {"os": None, "linear": None}
    for key, optional in (("os", os_orientation), ("linear", linear_acceleration)):
        if optional is None or optional.t.size < 2:
            continue
        stream = optional
        # np.interp holds the first and last value beyond the stream's ends.
        uncovered = int(np.sum((t < stream.t[0]) | (t > stream.t[-1])))
        if uncovered:
            notes.append(f"{stream.file}: its first or last value held over {uncovered} samples")
        extra[key] = _interpolate_quaternions(stream, t) if key == "os" else _interpolate(stream, t)
    origin = float(t[0])
    samples = Samples.create(
        t=t - origin,
        accelerometer=_interpolate(accelerometer, t),
        gyroscope=np.ascontiguousarray(gyroscope.values[inside]),
        os_orientation=extra["os"],
        linear_acceleration=extra["linear"],
    )
    return samples, origin


def check_plausible(samples: Samples, *, accelerometer_file: str, gravity_hint: str) -> None:
    """Refuse samples whose units or content cannot be right (one sentence each)."""
    if len(samples) < MIN_SAMPLES:
        raise ImportRefused(
            f"only {len(samples)} samples (at least {MIN_SAMPLES} needed): record for longer"
        )
    rate = np.linalg.norm(samples.gyroscope, axis=1)
    if float(np.max(rate)) > MAX_RATE:
        raise ImportRefused(
            f"the gyroscope reaches {float(np.max(rate)):.0f}, beyond a phone's 35 rad/s: "
            "it is not in rad/s; export the rotation rate in rad/s"
        )
    magnitude = np.linalg.norm(samples.accelerometer, axis=1)
    resting = rate < REST_RATE_LIMIT
    at_rest = float(
        np.median(magnitude[resting] if np.sum(resting) >= MIN_REST_SAMPLES else magnitude)
    )
    if G_UNITS[0] < at_rest < G_UNITS[1]:
        raise ImportRefused(
            f"{accelerometer_file} reads |a| ≈ {at_rest:.2f} at rest: it is in g, not m/s²; "
            "export the acceleration in m/s²"
        )
    if at_rest < NO_GRAVITY_LIMIT:
        raise ImportRefused(
            f"{accelerometer_file} reads |a| ≈ {at_rest:.2f} m/s² at rest: it is acceleration "
            f"without gravity; {gravity_hint}"
        )
    if abs(at_rest - STANDARD_GRAVITY) > GRAVITY_TOLERANCE * STANDARD_GRAVITY:
        raise ImportRefused(
            f"{accelerometer_file} reads |a| ≈ {at_rest:.2f} at rest, not ≈ 9.81 m/s²: "
            "export the acceleration with gravity in m/s²"
        )


def finish(samples: Samples, **fields: Any) -> Imported:
    """An :class:`Imported` with the sensors it holds listed."""
    sensors = ["accelerometer", "gyroscope"]
    if bool(np.any(np.isfinite(samples.os_orientation[:, 0]))):
        sensors.append("orientation")
    if bool(np.any(np.isfinite(samples.linear_acceleration[:, 0]))):
        sensors.append("linear acceleration")
    return Imported(recording=Recording(samples=samples), sensors=sensors, **fields)
