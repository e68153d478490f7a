"""Hypothesis budgets of the fuzz tests, chosen by ``PHONEPOSE_FUZZ``.

- ``ci`` (the default, what ``make test`` runs): a few seconds in all, the same examples every
  run (derandomized), no example database;
- ``long`` (``make fuzz``): many random examples, failures kept in ``.hypothesis/`` and tried
  first next time.
"""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

PROFILES = {
    "ci": settings(
        max_examples=40,
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
    ),
    "long": settings(
        max_examples=3000,
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
    ),
}


def profile(scale: float = 1.0) -> settings:
    """The selected profile, with ``scale`` × its examples (slow targets take fewer)."""
    name = os.environ.get("PHONEPOSE_FUZZ", "ci")
    if name not in PROFILES:
        raise ValueError(f"PHONEPOSE_FUZZ={name!r}: expected one of {', '.join(PROFILES)}")
    chosen = PROFILES[name]
    return settings(chosen, max_examples=max(5, int(chosen.max_examples * scale)))
