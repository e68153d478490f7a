"""Every tracker, by name. The first listed is the default.

A tracker is made by :func:`create` with an optional accelerometer calibration
(gain matrix and bias, the model c = gain · (u − bias)).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from phonepose.core.quaternion import Array
from phonepose.core.trackers.base import Tracker
from phonepose.core.trackers.seed import SeedSettings, SeedTracker

Factory = Callable[[Array, Array], Tracker]


def _seed(gain: Array, bias: Array) -> Tracker:
    return SeedTracker(SeedSettings(gain=gain, bias=bias))


# name → (description, factory); the default tracker comes first.
_REGISTRY: dict[str, tuple[str, Factory]] = {
    SeedTracker.name: (SeedTracker.description, _seed),
}


def names() -> list[str]:
    return list(_REGISTRY)


def default_name() -> str:
    return next(iter(_REGISTRY))


def description(name: str) -> str:
    return _REGISTRY[name][0]


def create(name: str, *, gain: Array | None = None, bias: Array | None = None) -> Tracker:
    """A new tracker; raises KeyError for an unknown name."""
    factory = _REGISTRY[name][1]
    return factory(np.eye(3) if gain is None else np.asarray(gain, dtype=np.float64),
                   np.zeros(3) if bias is None else np.asarray(bias, dtype=np.float64))
