"""Quaternion helpers: the batch rotation the live pose uses agrees with the sandwich product."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from phonepose.core import quaternion as quat

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)


@settings(max_examples=200, deadline=None)
@given(
    q=arrays(np.float64, (7, 4), elements=st.floats(-1.0, 1.0)),
    v=arrays(np.float64, (7, 3), elements=finite),
)
def test_rotate_each_is_the_sandwich_product_to_rounding(q: np.ndarray, v: np.ndarray) -> None:
    norms = np.linalg.norm(q, axis=1)
    q = np.where(norms[:, None] > 1e-3, q / np.maximum(norms, 1e-3)[:, None], [1.0, 0, 0, 0])
    expected = quat.rotate(q, v)
    scale = max(1.0, float(np.abs(v).max()))
    assert np.allclose(quat.rotate_each(q, v), expected, rtol=0, atol=1e-13 * scale)


def test_rotate_each_turns_x_into_y_a_quarter_turn_about_z() -> None:
    half = math.pi / 4
    q = np.array([[math.cos(half), 0.0, 0.0, math.sin(half)], [1.0, 0.0, 0.0, 0.0]])
    v = np.array([[1.0, 0.0, 0.0], [0.1, 0.2, 0.3]])
    assert np.allclose(quat.rotate_each(q, v), [[0.0, 1.0, 0.0], [0.1, 0.2, 0.3]], atol=1e-15)
