"""Decoupling: virtual accelerations + desired yaw -> roll, pitch, yaw, normalized thrust.

Eq. (29) of the paper corrected for PX4's NED/FRD conventions (ERRATA):
rotor thrust pushes along -z_body, so with the commanded acceleration u
(gravity included, as in eq. 24: a = u + xi)

    a = g e3 - T R e3          ->   T R e3 = t = (-ux, -uy, g - uz)
    T     = |t|
    roll  = asin((uy cos(psi) - ux sin(psi)) / T)
    pitch = atan2(-(ux cos(psi) + uy sin(psi)), g - uz)

Limits, vertical first (as PX4's mc_pos_control does): the vertical component
of t is clamped to the thrust range, keeping a horizontal margin; the
horizontal component then gets what is left, and the tilt limit
(MPC_TILTMAX_AIR). The acceleration that the clamped setpoint really asks for
is returned as ``u_applied``: the observer must be fed that, not the wish,
and the controller freezes its integral while they differ.

PX4 takes thrust normalized to [0, 1]. The first-order map through the hover
throttle h (MPC_THR_HOVER) is thrust = h T / g: the mass cancels, and what the
map gets wrong lands in xi_z, where the observer finds it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._jit import njit
from ..geometry import G_MPS2


@dataclass(frozen=True)
class ThrustLimits:
    """Per-vehicle limits, arrays of shape (N,). Thrusts are normalized (PX4's 0..1)."""

    tilt_max_rad: np.ndarray
    thr_min: np.ndarray
    thr_max: np.ndarray
    thr_xy_margin: np.ndarray
    hover_thrust: np.ndarray

    @staticmethod
    def make(tilt_max_rad=math.radians(45.0), thr_min=0.12, thr_max=1.0, thr_xy_margin=0.3,
             hover_thrust=0.5, n: int = 1) -> "ThrustLimits":
        def col(v):
            return np.ascontiguousarray(np.broadcast_to(np.asarray(v, dtype=float), (n,))).copy()
        lim = ThrustLimits(col(tilt_max_rad), col(thr_min), col(thr_max), col(thr_xy_margin), col(hover_thrust))
        if np.any(lim.hover_thrust <= 0) or np.any(lim.hover_thrust >= 1):
            raise ValueError("hover thrust must lie in (0, 1)")
        if np.any(lim.thr_min < 0) or np.any(lim.thr_max > 1) or np.any(lim.thr_min >= lim.thr_max):
            raise ValueError("thrust limits must satisfy 0 <= thr_min < thr_max <= 1")
        if np.any(lim.tilt_max_rad <= 0) or np.any(lim.tilt_max_rad >= math.pi / 2):
            raise ValueError("tilt limit must lie in (0, 90) degrees")
        return lim

    @property
    def n(self) -> int:
        return self.hover_thrust.shape[0]


@njit
def _half_angle(c, s):
    """cos(a/2), sin(a/2) from cos a >= 0 and sin a, without trigonometry."""
    ch = math.sqrt(0.5 * (1.0 + c))
    return ch, 0.5 * s / ch


@njit
def decouple_row(ux, uy, uz, yaw, tilt_max, thr_min, thr_max, thr_xy_margin, hover):
    """Returns (ux_a, uy_a, uz_a, roll, pitch, thrust_norm, sat_xy, sat_z, qw, qx, qy, qz) for one
    vehicle; q is the ZYX quaternion of (roll, pitch, yaw), as geometry.euler_to_quat gives it."""
    scale = G_MPS2 / hover  # specific thrust (m/s^2) per unit of normalized thrust
    t_min = thr_min * scale
    t_max = thr_max * scale
    tx, ty, tz = -ux, -uy, G_MPS2 - uz
    txy = math.hypot(tx, ty)
    # Vertical first, leaving a horizontal margin.
    margin = min(txy, thr_xy_margin * scale)
    tz_max = math.sqrt(max(t_max * t_max - margin * margin, t_min * t_min))
    tz_c = min(max(tz, t_min), tz_max)
    sat_z = 1.0 if tz_c != tz else 0.0
    txy_max = min(tz_c * math.tan(tilt_max), math.sqrt(max(t_max * t_max - tz_c * tz_c, 0.0)))
    sat_xy = 0.0
    if txy > txy_max:
        k = txy_max / txy
        tx *= k
        ty *= k
        sat_xy = 1.0
    thrust = math.sqrt(tx * tx + ty * ty + tz_c * tz_c)
    # The half angles come from the thrust vector itself (tz_c > 0 keeps roll and pitch inside
    # +-90 deg, where the cosines are >= 0): two trigonometric calls per vehicle instead of eight.
    cyh, syh = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    cy, sy = 1.0 - 2.0 * syh * syh, 2.0 * syh * cyh
    s_roll = min(1.0, max(-1.0, (tx * sy - ty * cy) / thrust))
    fwd = tx * cy + ty * sy
    roll = math.asin(s_roll)
    pitch = math.atan2(fwd, tz_c)
    hp = math.hypot(fwd, tz_c)
    crh, srh = _half_angle(math.sqrt(max(0.0, 1.0 - s_roll * s_roll)), s_roll)
    cph, sph = _half_angle(tz_c / hp, fwd / hp)
    qw = crh * cph * cyh + srh * sph * syh
    qx = srh * cph * cyh - crh * sph * syh
    qy = crh * sph * cyh + srh * cph * syh
    qz = crh * cph * syh - srh * sph * cyh
    return -tx, -ty, G_MPS2 - tz_c, roll, pitch, thrust / scale, sat_xy, sat_z, qw, qx, qy, qz


@njit
def _decouple(u, yaw, tilt_max, thr_min, thr_max, margin, hover, u_out, rpy_out, q_out, thr_out, sat_out):
    for i in range(u.shape[0]):
        ax, ay, az, r, p, t, sxy, sz, w, x, y, z = decouple_row(
            u[i, 0], u[i, 1], u[i, 2], yaw[i], tilt_max[i], thr_min[i], thr_max[i], margin[i], hover[i]
        )
        u_out[i, 0], u_out[i, 1], u_out[i, 2] = ax, ay, az
        rpy_out[i, 0], rpy_out[i, 1], rpy_out[i, 2] = r, p, yaw[i]
        q_out[i, 0], q_out[i, 1], q_out[i, 2], q_out[i, 3] = w, x, y, z
        thr_out[i] = t
        sat_out[i, 0], sat_out[i, 1], sat_out[i, 2] = sxy, sxy, sz


@dataclass(frozen=True)
class AttitudeSetpoint:
    """What goes to PX4 (q, thrust) and what it means (rpy, u_applied), per vehicle."""

    q: np.ndarray  # (N, 4) w, x, y, z: body FRD -> NED
    rpy_rad: np.ndarray  # (N, 3)
    thrust: np.ndarray  # (N,) normalized 0..1
    u_applied_mps2: np.ndarray  # (N, 3) the acceleration the clamped setpoint commands
    saturated: np.ndarray  # (N, 3) 1.0 where a limit cut the axis


def decouple(u_mps2, yaw_rad, limits: ThrustLimits) -> AttitudeSetpoint:
    """Vectorized decoupling of u (N, 3) with desired yaw (N,)."""
    u = np.ascontiguousarray(np.atleast_2d(np.asarray(u_mps2, dtype=float)))
    n = u.shape[0]
    yaw = np.ascontiguousarray(np.broadcast_to(np.asarray(yaw_rad, dtype=float), (n,)))
    out = AttitudeSetpoint(np.empty((n, 4)), np.empty((n, 3)), np.empty(n), np.empty((n, 3)), np.empty((n, 3)))
    _decouple(u, yaw, limits.tilt_max_rad, limits.thr_min, limits.thr_max, limits.thr_xy_margin,
              limits.hover_thrust, out.u_applied_mps2, out.rpy_rad, out.q, out.thrust, out.saturated)
    return out


def attitude_to_acceleration(roll_rad, pitch_rad, yaw_rad, thrust_norm, hover_thrust) -> np.ndarray:
    """Forward model, eq. (25) under PX4 conventions: the acceleration an attitude + thrust produce."""
    roll, pitch, yaw = (np.asarray(v, dtype=float) for v in (roll_rad, pitch_rad, yaw_rad))
    t = np.asarray(thrust_norm, dtype=float) * G_MPS2 / np.asarray(hover_thrust, dtype=float)
    cf, sf, ct, st, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    re3 = np.stack([cp * st * cf + sp * sf, sp * st * cf - cp * sf, ct * cf], axis=-1)
    acc = -t[..., None] * re3
    acc[..., 2] += G_MPS2
    return acc
