"""Conversions between the browser's conventions and phonepose's, and the start frame.

The phone page converts browser events once, at its boundary (``web/src/phone/sensors.ts``);
this module is the Python twin of those conversions, used to make the shared test vectors
(``shared/vectors/frames.json``) that both sides check, and by the simulator to produce what a
browser would report.

Browser conventions (W3C DeviceOrientation, see shared/protocol/README.md):
- ``deviceorientation`` alpha, beta, gamma in degrees, intrinsic Z-X'-Y'': the device-to-earth
  rotation is R = Rz(alpha) · Rx(beta) · Ry(gamma), earth x east, y north, z up;
- ``rotationRate`` alpha, beta, gamma in deg/s are rates about device x, y, z.
"""

from __future__ import annotations

import numpy as np

from phonepose.core import quaternion as quat
from phonepose.core.quaternion import Array

DEG = np.pi / 180.0
HORIZONTAL_AXIS_LIMIT = 30.0 * DEG  # rad; device x closer than this to vertical is not used
GIMBAL_LOCK_COS_BETA = 1e-12  # |cos beta| below this is beta = ±90°: gamma is set to 0


def orientation_from_w3c_angles(alpha_deg: Array, beta_deg: Array, gamma_deg: Array) -> Array:
    """Quaternion [w, x, y, z] (device → earth) of ``deviceorientation`` angles in degrees."""
    alpha = np.asarray(alpha_deg, dtype=np.float64) * DEG
    beta = np.asarray(beta_deg, dtype=np.float64) * DEG
    gamma = np.asarray(gamma_deg, dtype=np.float64) * DEG
    q_alpha = quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), alpha)  # about earth z
    q_beta = quat.from_axis_angle(np.array([1.0, 0.0, 0.0]), beta)  # then about the new x'
    q_gamma = quat.from_axis_angle(np.array([0.0, 1.0, 0.0]), gamma)  # then about the new y''
    # Intrinsic rotations compose left to right: R = Rz(alpha) Rx(beta) Ry(gamma).
    return quat.canonical(quat.multiply(quat.multiply(q_alpha, q_beta), q_gamma))


def w3c_angles_from_orientation(q: Array) -> Array:
    """(alpha, beta, gamma) in degrees, in the W3C ranges, of a device → earth quaternion.

    alpha ∈ [0, 360), beta ∈ [-180, 180), gamma ∈ [-90, 90), as Chromium reports them.
    At gimbal lock (beta = ±90°, the phone upright) alpha and gamma are not separable; gamma is
    then 0 and alpha carries the whole heading. Returns shape (..., 3).
    """
    r = quat.to_matrix(q)
    # R = Rz(a) Rx(b) Ry(g): R[2,0] = -cos b sin g, R[2,1] = sin b, R[2,2] = cos b cos g.
    # gamma ∈ [-90°, 90°] means cos g >= 0, so sign(cos b) = sign(R[2,2]); where R[2,2] = 0
    # (gamma = ±90°) pick the sign that gives gamma = -90°, inside the half-open range.
    r20 = r[..., 2, 0]
    r22 = r[..., 2, 2]
    sign = np.where(r22 > 0.0, 1.0, np.where(r22 < 0.0, -1.0, np.where(r20 < 0.0, -1.0, 1.0)))
    cos_beta_abs = np.hypot(r20, r22)
    locked = cos_beta_abs < GIMBAL_LOCK_COS_BETA
    gamma = np.where(locked, 0.0, np.arctan2(-sign * r20, sign * r22))
    # M = R · Ry(g)ᵀ = Rz(a) Rx(b) has first column (cos a, sin a, 0) and M[2,2] = cos b: both
    # well conditioned even near gimbal lock, unlike dividing R[0,1], R[1,1] by cos b.
    cos_gamma = np.cos(gamma)
    sin_gamma = np.sin(gamma)
    m00 = r[..., 0, 0] * cos_gamma + r[..., 0, 2] * sin_gamma
    m10 = r[..., 1, 0] * cos_gamma + r[..., 1, 2] * sin_gamma
    m22 = -r20 * sin_gamma + r22 * cos_gamma
    alpha = np.arctan2(m10, m00)
    beta = np.arctan2(r[..., 2, 1], m22)
    alpha_deg = np.mod(alpha / DEG, 360.0)
    alpha_deg = np.where(alpha_deg >= 360.0, 0.0, alpha_deg)  # mod of -tiny rounds to 360
    beta_deg = beta / DEG
    beta_deg = np.where(beta_deg >= 180.0, beta_deg - 360.0, beta_deg)
    gamma_deg = gamma / DEG + 0.0  # + 0.0 turns -0.0 into 0.0
    return np.stack([alpha_deg, beta_deg, gamma_deg], axis=-1)


def angular_rate_from_w3c(rotation_rate_deg_s: Array) -> Array:
    """rotationRate [alpha, beta, gamma] in deg/s → [x, y, z] rad/s (alpha is about x)."""
    return np.asarray(rotation_rate_deg_s, dtype=np.float64) * DEG


def start_frame_rotation(first_orientation: Array) -> Array:
    """The rotation (quaternion) from a tracker's world frame into the start frame.

    Start frame: z up, x along the horizontal projection of the device x axis at the first
    sample, or, when that axis is within 30° of vertical, along (projection of device y) × z;
    y = z × x. The result is a pure rotation about world z, since both frames are z up.
    """
    x_world = quat.rotate(first_orientation, np.array([1.0, 0.0, 0.0]))
    if np.arcsin(min(1.0, abs(float(x_world[2])))) > np.pi / 2 - HORIZONTAL_AXIS_LIMIT:
        y_world = quat.rotate(first_orientation, np.array([0.0, 1.0, 0.0]))
        y_horizontal = np.array([y_world[0], y_world[1], 0.0])
        x_axis = np.cross(y_horizontal, np.array([0.0, 0.0, 1.0]))
    else:
        x_axis = np.array([x_world[0], x_world[1], 0.0])
    heading = float(np.arctan2(x_axis[1], x_axis[0]))
    return quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), -heading)
