"""Quaternion maths shared by every tracker, the simulator and the frame conversions.

Convention, used everywhere in phonepose:
- scalar first, ``q = [w, x, y, z]``, unit norm;
- ``q`` rotates device-frame vectors into the world frame: ``v_world = q ⊗ v_device ⊗ q*``;
- Hamilton product, right-handed frames.

Every function accepts a single quaternion of shape (4,) or a stack of shape (N, 4) and
vectors of shape (3,) or (N, 3), and broadcasts like numpy. Pure numpy, no I/O.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

IDENTITY: Array = np.array([1.0, 0.0, 0.0, 0.0])


def multiply(p: Array, q: Array) -> Array:
    """Hamilton product p ⊗ q (apply q first, then p, when both rotate vectors)."""
    pw, px, py, pz = np.moveaxis(np.asarray(p, dtype=np.float64), -1, 0)
    qw, qx, qy, qz = np.moveaxis(np.asarray(q, dtype=np.float64), -1, 0)
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def conjugate(q: Array) -> Array:
    """The inverse rotation of a unit quaternion."""
    q = np.asarray(q, dtype=np.float64)
    return np.asarray(q * np.array([1.0, -1.0, -1.0, -1.0]))


def normalize(q: Array) -> Array:
    q = np.asarray(q, dtype=np.float64)
    return np.asarray(q / np.linalg.norm(q, axis=-1, keepdims=True))


def canonical(q: Array) -> Array:
    """The same rotation with w >= 0, so that equal rotations compare equal."""
    q = np.asarray(q, dtype=np.float64)
    sign = np.where(q[..., :1] < 0.0, -1.0, 1.0)
    return q * sign


def rotate(q: Array, v: Array) -> Array:
    """Rotate vectors v by q (device → world when q is an orientation)."""
    q = np.asarray(q, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    w = q[..., :1]
    u = q[..., 1:]
    # v' = v + 2w(u × v) + 2u × (u × v), the expanded sandwich product.
    uv = _cross(u, v)
    return v + 2.0 * w * uv + 2.0 * _cross(u, uv)


def _quadratic_form() -> Array:
    """C with R[i, j] = Σ_kl C[k, l, i, j] q_k q_l for a unit quaternion q = (w, x, y, z), as
    (16, 9): a rotation matrix is then one product of q's outer product with C."""
    c = np.zeros((4, 4, 3, 3))
    w, x, y, z = range(4)
    terms = {
        (0, 0): [(1, w, w), (1, x, x), (-1, y, y), (-1, z, z)],
        (0, 1): [(2, x, y), (-2, w, z)],
        (0, 2): [(2, x, z), (2, w, y)],
        (1, 0): [(2, x, y), (2, w, z)],
        (1, 1): [(1, w, w), (-1, x, x), (1, y, y), (-1, z, z)],
        (1, 2): [(2, y, z), (-2, w, x)],
        (2, 0): [(2, x, z), (-2, w, y)],
        (2, 1): [(2, y, z), (2, w, x)],
        (2, 2): [(1, w, w), (-1, x, x), (-1, y, y), (1, z, z)],
    }
    for (i, j), products in terms.items():
        for coefficient, k, m in products:
            c[k, m, i, j] += coefficient
    return c.reshape(16, 9)


_QUADRATIC_FORM = _quadratic_form()


def rotate_each(q: Array, v: Array) -> Array:
    """Rotate v[k] by q[k] for n unit quaternions (n, 4) and vectors (n, 3): :func:`rotate`
    to rounding (1e-15 relative), in three array operations instead of a dozen, for the few
    samples of a live batch."""
    n = q.shape[0]
    rotation = ((q[:, :, None] * q[:, None, :]).reshape(n, 16) @ _QUADRATIC_FORM).reshape(n, 3, 3)
    out: Array = (rotation @ v[:, :, None])[:, :, 0]
    return out


def _cross(a: Array, b: Array) -> Array:
    """a × b over the last axis, broadcast: np.cross's arithmetic without its per-call axis
    handling, which costs more than the products for the few vectors of a live batch."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0), axis=-1)


def to_matrix(q: Array) -> Array:
    """Rotation matrix R with v_world = R @ v_device; shape (..., 3, 3)."""
    w, x, y, z = np.moveaxis(normalize(q), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def from_matrix(matrix: Array) -> Array:
    """Unit quaternion (w >= 0) of a rotation matrix of shape (3, 3) or (N, 3, 3)."""
    m = np.asarray(matrix, dtype=np.float64)
    single = m.ndim == 2
    m = m.reshape(-1, 3, 3)
    trace = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    # Shepperd's method: pick the largest of w, x, y, z to divide by.
    candidates = np.stack(
        [trace, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]],
        axis=-1,
    )
    pick = np.argmax(candidates, axis=-1)
    out = np.empty((m.shape[0], 4))
    for index in range(4):
        rows = pick == index
        if not np.any(rows):
            continue
        r = m[rows]
        if index == 0:
            s = 2.0 * np.sqrt(1.0 + r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2])
            out[rows] = np.stack(
                [
                    0.25 * s,
                    (r[:, 2, 1] - r[:, 1, 2]) / s,
                    (r[:, 0, 2] - r[:, 2, 0]) / s,
                    (r[:, 1, 0] - r[:, 0, 1]) / s,
                ],
                -1,
            )
        elif index == 1:
            s = 2.0 * np.sqrt(1.0 + r[:, 0, 0] - r[:, 1, 1] - r[:, 2, 2])
            out[rows] = np.stack(
                [
                    (r[:, 2, 1] - r[:, 1, 2]) / s,
                    0.25 * s,
                    (r[:, 0, 1] + r[:, 1, 0]) / s,
                    (r[:, 0, 2] + r[:, 2, 0]) / s,
                ],
                -1,
            )
        elif index == 2:
            s = 2.0 * np.sqrt(1.0 - r[:, 0, 0] + r[:, 1, 1] - r[:, 2, 2])
            out[rows] = np.stack(
                [
                    (r[:, 0, 2] - r[:, 2, 0]) / s,
                    (r[:, 0, 1] + r[:, 1, 0]) / s,
                    0.25 * s,
                    (r[:, 1, 2] + r[:, 2, 1]) / s,
                ],
                -1,
            )
        else:
            s = 2.0 * np.sqrt(1.0 - r[:, 0, 0] - r[:, 1, 1] + r[:, 2, 2])
            out[rows] = np.stack(
                [
                    (r[:, 1, 0] - r[:, 0, 1]) / s,
                    (r[:, 0, 2] + r[:, 2, 0]) / s,
                    (r[:, 1, 2] + r[:, 2, 1]) / s,
                    0.25 * s,
                ],
                -1,
            )
    out = canonical(normalize(out))
    return out[0] if single else out


def from_axis_angle(axis: Array, angle: Array | float) -> Array:
    """Rotation by ``angle`` (rad) about ``axis`` (any length, not zero)."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    half = 0.5 * np.asarray(angle, dtype=np.float64)[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)


def from_rotation_vector(rotation_vector: Array) -> Array:
    """exp map: the rotation of angle |r| (rad) about r / |r|; identity for r = 0."""
    r = np.asarray(rotation_vector, dtype=np.float64)
    angle = np.linalg.norm(r, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(|r|/2)/|r| → 1/2 as |r| → 0; the series keeps small angles exact.
    small = angle < 1e-8
    safe = np.where(small, 1.0, angle)
    scale = np.where(small, 0.5 - angle * angle / 48.0, np.sin(half) / safe)
    return np.concatenate([np.cos(half), scale * r], axis=-1)


def to_rotation_vector(q: Array) -> Array:
    """log map: the rotation vector (rad) of q, with angle in [0, π]."""
    q = canonical(normalize(q))
    w = np.clip(q[..., :1], -1.0, 1.0)
    u = q[..., 1:]
    sin_half = np.linalg.norm(u, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(sin_half, w)
    small = sin_half < 1e-12
    scale = np.where(small, 2.0, angle / np.where(small, 1.0, sin_half))
    return scale * u


def angle_between(p: Array, q: Array) -> Array:
    """The angle (rad, in [0, π]) of the rotation that takes p to q."""
    d = np.abs(np.sum(normalize(p) * normalize(q), axis=-1))
    return np.asarray(2.0 * np.arccos(np.clip(d, -1.0, 1.0)))


def tilt_angle_between(p: Array, q: Array) -> Array:
    """The angle (rad) between the world z axis seen in the device frames of p and q.

    This is the orientation error that gravity can reveal; heading is ignored.
    """
    z = np.array([0.0, 0.0, 1.0])
    up_p = rotate(conjugate(p), z)
    up_q = rotate(conjugate(q), z)
    cos = np.clip(np.sum(up_p * up_q, axis=-1), -1.0, 1.0)
    return np.asarray(np.arccos(cos))


def yaw(q: Array) -> Array:
    """Heading (rad) of the device's x axis projected on the world horizontal plane."""
    x_world = rotate(q, np.array([1.0, 0.0, 0.0]))
    return np.arctan2(x_world[..., 1], x_world[..., 0])


def from_two_vectors(a: Array, b: Array) -> Array:
    """The shortest rotation that turns direction a into direction b (single vectors)."""
    a = np.asarray(a, dtype=np.float64) / np.linalg.norm(a)
    b = np.asarray(b, dtype=np.float64) / np.linalg.norm(b)
    cross = np.cross(a, b)
    dot = float(np.dot(a, b))
    if dot < -1.0 + 1e-12:
        # Opposite directions: turn by π about any axis perpendicular to a.
        helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        axis = np.cross(a, helper)
        return from_axis_angle(axis, np.pi)
    return normalize(np.concatenate([[1.0 + dot], cross]))


def slerp(p: Array, q: Array, fraction: Array | float) -> Array:
    """Spherical interpolation from p (fraction 0) to q (fraction 1)."""
    p = normalize(p)
    q = normalize(q)
    f = np.asarray(fraction, dtype=np.float64)[..., None]
    dot = np.sum(p * q, axis=-1, keepdims=True)
    q = np.where(dot < 0.0, -q, q)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_theta = np.sin(theta)
    near = sin_theta < 1e-9
    safe = np.where(near, 1.0, sin_theta)
    a = np.where(near, 1.0 - f, np.sin((1.0 - f) * theta) / safe)
    b = np.where(near, f, np.sin(f * theta) / safe)
    return normalize(a * p + b * q)


def integrate_gyroscope(q0: Array, gyroscope_device: Array, dt: Array) -> Array:
    """Orientations after each step of body rates (rad/s, device frame) held for dt (s).

    Returns shape (N, 4): entry k is the orientation after applying sample k.
    A Python loop over samples; the rotation of each step is exact for a constant rate.
    """
    steps = from_rotation_vector(np.asarray(gyroscope_device) * np.asarray(dt)[:, None])
    out = np.empty((steps.shape[0], 4))
    q = normalize(np.asarray(q0, dtype=np.float64))
    for k in range(steps.shape[0]):
        q = multiply(q, steps[k])
        out[k] = q
    return normalize(out)
