"""Every tracker, by name. The first listed is the default.

A tracker is made by :func:`create` with an optional accelerometer calibration
(gain matrix and bias, the model c = gain · (u − bias)).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from phonepose.core.bounds import BoundSettings
from phonepose.core.gait import GaitSettings
from phonepose.core.move_smoother import SmootherSettings
from phonepose.core.orientation import NOMINAL_SAMPLE_TIME
from phonepose.core.quaternion import Array
from phonepose.core.rest import RestSettings
from phonepose.core.trackers.base import Tracker
from phonepose.core.trackers.seed import SeedSettings, SeedTracker
from phonepose.core.trackers.strapdown import StrapdownSettings, StrapdownTracker

# (gain, bias, sample time, how the calibration was fitted: "four-pose", "six-face", … or "")
Factory = Callable[[Array, Array, float, str], Tracker]


def _seed(gain: Array, bias: Array, sample_time: float, method: str) -> Tracker:
    return SeedTracker(SeedSettings(gain=gain, bias=bias))


def _strapdown(name: str, version: str = "1", **options: object) -> Factory:
    # The smoother a tracker takes when no calibration was fitted (if it has one of its own).
    uncalibrated_smoother = options.pop("uncalibrated_smoother", None)
    assert uncalibrated_smoother is None or isinstance(uncalibrated_smoother, SmootherSettings)
    # The one a four-pose fit takes: it trusts the phone to sit exactly on each face.
    four_pose_smoother = options.pop("four_pose_smoother", None)
    assert four_pose_smoother is None or isinstance(four_pose_smoother, SmootherSettings)

    def factory(gain: Array, bias: Array, sample_time: float, method: str) -> Tracker:
        settings = StrapdownSettings(gain=gain, bias=bias, **options)  # type: ignore[arg-type]
        if four_pose_smoother is not None and method == "four-pose":
            # Its residual is a phone's own error and more: priors and bounds as without one.
            settings = replace(settings, smoother=four_pose_smoother)
        elif not (np.array_equal(gain, np.eye(3)) and not np.any(bias)):  # a fit that holds
            if settings.bounds is not None:
                settings = replace(settings, bounds=settings.bounds.calibrated())
        elif uncalibrated_smoother is not None:
            settings = replace(settings, smoother=uncalibrated_smoother)
        if sample_time != settings.vqf.sample_time:
            settings = replace(settings, vqf=replace(settings.vqf, sample_time=sample_time))
        return StrapdownTracker(settings, name=name, version=version)

    return factory


# Rests held by a hand sway more than a table's: wider than the defaults of ``core.rest``.
HAND_RESTS = RestSettings(
    accelerometer_std=0.4,
    horizontal_acceleration=0.12,
    vertical_acceleration=0.12,
    gyroscope_std=0.12,
    smoothness_frame="device",
)

# The hand's sway, 0.7–2.8× the generic 1.3 mm, weighed by how well each level explains the
# rests (a flat prior), and a gap in the samples (a dropped burst) widens the σ as a jerk of
# 1 m/s^2.5 across it would: the moves with a gap of 0.1 s or more were covered as the others
# (seeds 0–99 of six families: 64 / 93 % within 1σ / 2σ, against 63 / 90 % before). With the
# bounds' scale 0.87, tremor 59 / 89 → 63 / 91 %, dropped bursts 62 / 88 → 62 / 91 %. Where
# the acceleration bends across the gap, twice the velocity error a linear bridge leaves
# (a'' g³/12) is added too: a fast push that loses a quarter of a second was 8σ off (seeds
# 0–399 of the fast family, with the bounds' yaw term 0.002: 71.0 / 90.9 → 72.3 / 91.7 %).
SWAY_LEVELS = (0.7, 1.0, 1.4, 2.0, 2.8)
# A white acceleration error of 0.0085 m/s²/√Hz besides the rounding's (generic 0.0045: the
# sensor's noise) keeps the 1σ honest over every simulated move (tuned on seeds 0–99).
ESKF_SMOOTHER = SmootherSettings(
    noise_density=0.0085,
    gap_jerk=1.0,
    gap_curvature=2.0,
    sway_scales=SWAY_LEVELS,
    sway_log_prior=(0.0,) * len(SWAY_LEVELS),
    relinearise=True,
)
# With no fitted calibration the accelerometer's bias is the phone's own, tenths of m/s², and
# the levelling takes it for a tilt of degrees: the priors say so (0.3 m/s², 0.035 rad), and a
# move whose first pass finds more than 0.1 m/s² or 0.02 rad is smoothed again about it. Seeds
# 0–99 of six families (no calibration): median move error 1.00 → 0.85 cm, p90 14.1 → 6.3 cm;
# a rotation in place of a phone with a 0.5 m/s² bias came out 12 cm off, now held.
ESKF_UNCALIBRATED = replace(ESKF_SMOOTHER, accelerometer_bias_sigma=0.3, tilt_sigma=0.035)
# The thesis's four-pose fit takes each pose as exact: a phone on its edge leans, and what it
# leaves is worse than the phone's own error (seeds 0–7 of the simulator: biases 0.1–0.97 m/s²
# off, gains 1–10 %, where the phones' own are within 0.39 m/s² and 2 %). With the priors of
# a calibrated phone its moves were 25 % within 1σ (seeds 0–99 of the accuracy moves); with
# these (bias 0.4 m/s², gain 0.05, tilt 0.045 rad, and the bounds of an uncalibrated phone)
# 67 / 93 %, and the semicircle 22.2 / 59.1 → 6.2 / 15.9 cm (0.3, 0.03, 0.035: 53 / 85 %).
ESKF_FOUR_POSE = replace(
    ESKF_UNCALIBRATED,
    accelerometer_bias_sigma=0.4,
    accelerometer_gain_sigma=0.05,
    tilt_sigma=0.045,
)

# A foot's swing turns the sensor by 10 rad/s and shakes it by 40 m/s²: the gyro's scale and
# the accelerometer's gain count there as they never do in a hand's move, and a stance's
# fraction of a second cannot tell an uncalibrated accelerometer's bias from tilt, so a
# stride's smoother lets them err more (fitted on the x-io walk and on simulated walks,
# seeds 0–99).
ESKF_STRIDES = replace(
    ESKF_SMOOTHER,
    accelerometer_gain_sigma=0.05,
    gyroscope_matrix_sigma=0.02,
    accelerometer_bias_sigma=0.3,
)

# x-io Gait-Tracking's way, for a hand (``xio``) and a foot (``xio-foot``): Fusion AHRS, its
# stationary rule, linear velocity de-drift, no two-sided attitude and no velocity gates.
XIO: dict[str, object] = {
    "orientation": "imufusion",
    "correction": "linear",
    "rest_detector": "xio",
    "two_sided_attitude": False,
    "gates": False,
}

# name → (description, factory); the default tracker comes first.
_REGISTRY: dict[str, tuple[str, Factory]] = {
    "eskf": (
        "default: error-state smoother. Hand-robust rests; each move re-propagated from the raw "
        "gyro at the real sample times and smoothed between its two rests (constant error "
        "states: attitude, gyro bias and 3×3 matrix error, accelerometer bias and gain, "
        "velocity; velocity random walk; each rest's position pinned, the hand swaying about "
        "it), rest to rest, with the displacement's 1σ; a foot's stance phases are rests "
        "too, so a walk is solved stride by stride. VQF for the live estimate, its heading and "
        "tilt anchored by the phone OS's orientation when the samples carry it",
        _strapdown(
            "eskf",
            version="eskf-12",
            orientation="vqf",
            correction="error_state",
            rest=HAND_RESTS,
            smoother=ESKF_SMOOTHER,
            uncalibrated_smoother=ESKF_UNCALIBRATED,
            four_pose_smoother=ESKF_FOUR_POSE,
            bounds=BoundSettings(),
            end_rest=0.3,
            # Hand-held rests of half a second keep a window: 0.08 s trimmed at each end, not
            # the generic 0.15 (seeds 0–99: semicircle p90 17.1 → 11.8 cm, 1 m p90 5.9 → 4.6 cm).
            edge_margin=0.08,
            # A refused short rest the smoothed move crosses slower than this is a rest (seeds
            # 0–99: 0.05 lost two of the dropped family's pauses and an L-shape's; 0.1 none).
            split_speed=0.1,
            # The rests' mean rate is the gyro bias, off by what the hand turned them: its σ
            # grows with the rests' turning (seeds 0–39 with twice the sway: 60 / 87 → 62 / 90 %
            # within 1σ / 2σ, median endpoint 4.9 → 4.5 cm; six families on seeds 0–399 move
            # by less than a point, tremor up 0.7).
            gyro_sway_factor=4.0,
            offline_tilt=True,
            gait=GaitSettings(),
            gait_edge_margin=0.1,
            gait_smoother=ESKF_STRIDES,
        ),
    ),
    "smoother": (
        "VQF orientation from gyro and accelerometer, hand-robust rests, each move "
        "corrected by a MAP drift model (accelerometer bias, tilt, noise) with 1σ",
        _strapdown("smoother", version="2", orientation="vqf", correction="map"),
    ),
    "smoother-os": (
        "the same with the phone OS's orientation instead of the server's fusion",
        _strapdown("smoother-os", orientation="os", correction="map"),
    ),
    "xio": (
        "x-io Gait-Tracking style: Fusion AHRS, smoothed |linear acceleration| under a hand-sized "
        "threshold (0.3 m/s², x-io's foot uses 3) held 0.5 s for stationary, linear velocity "
        "de-drift between stationary periods",
        _strapdown("xio", version="2", **XIO),
    ),
    "xio-foot": (
        "x-io Gait-Tracking's own method for a foot, to compare on walks: Fusion AHRS, "
        "|linear acceleration| over 3 m/s² is moving, widened by 0.1 s on both sides, every "
        "stationary period a rest, linear velocity de-drift between them",
        _strapdown(
            "xio-foot",
            version="1",
            **XIO,
            xio_threshold=3.0,
            xio_margin=0.1,
            xio_smoothing=0.0,
            xio_minimum_rest=0.0,
            xio_acceleration_rejection=10.0,
            xio_rejection_timeout=5.0,
            minimum_move=0.0,
        ),
    ),
    SeedTracker.name: (SeedTracker.description, _seed),
}


def names() -> list[str]:
    return list(_REGISTRY)


def default_name() -> str:
    return next(iter(_REGISTRY))


def description(name: str) -> str:
    return _REGISTRY[name][0]


def version(name: str) -> str:
    """The tracker's version: stored results of an older version are computed again."""
    return create(name).version


def create(
    name: str,
    *,
    gain: Array | None = None,
    bias: Array | None = None,
    sample_time: float = NOMINAL_SAMPLE_TIME,
    calibration_method: str | None = None,
) -> Tracker:
    """A new tracker; raises KeyError for an unknown name. ``sample_time`` (s) is the Ts its
    orientation filter is built with (``core.orientation.sample_time_for``);
    ``calibration_method`` is how ``gain`` and ``bias`` were fitted (``"four-pose"``,
    ``"six-face"``; None: not said, taken as a fit that holds)."""
    factory = _REGISTRY[name][1]
    return factory(
        np.eye(3) if gain is None else np.asarray(gain, dtype=np.float64),
        np.zeros(3) if bias is None else np.asarray(bias, dtype=np.float64),
        sample_time,
        calibration_method or "",
    )
