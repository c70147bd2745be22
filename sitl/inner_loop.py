"""PX4-like inner loop: attitude P on the quaternion error (tilt first), rate PID, quad-X mixer.

After PX4's AttitudeControl (Brescianini et al., "Nonlinear quadrocopter
attitude control", ETH 2013): the reduced attitude that only tilts the thrust
axis is tracked first, the yaw part is weighted by MC_YAW_WEIGHT, and
rate_sp = P * 2 * imag(canonical(q^-1 q_d)), limited per axis. The rate loop
is PX4's PID on the rate error (D on the measured rate) with an integrator
limit, giving normalized torques that the mixer spreads over the rotors. The
node's attitude setpoints are so tracked with PX4's bandwidth (time constant
about 1 / MC_ROLL_P), not instantly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from clover_stsmc._jit import njit
from clover_stsmc.geometry import quat_mul


# Gains array layout (shared by all vehicles of a batch).
(G_ROLL_P, G_PITCH_P, G_YAW_P, G_YAW_WEIGHT,
 G_RR_P, G_RR_I, G_RR_D, G_PR_P, G_PR_I, G_PR_D, G_YR_P, G_YR_I, G_YR_D,
 G_RR_MAX, G_PR_MAX, G_YR_MAX, G_INT_LIM) = range(17)
N_GAINS = 17


@dataclass(frozen=True)
class InnerLoopGains:
    """PX4 parameter names; defaults from PX4 v1.15 (rate limits in deg/s at the edge)."""

    MC_ROLL_P: float = 6.5
    MC_PITCH_P: float = 6.5
    MC_YAW_P: float = 2.8
    MC_YAW_WEIGHT: float = 0.4
    MC_ROLLRATE_P: float = 0.15
    MC_ROLLRATE_I: float = 0.2
    MC_ROLLRATE_D: float = 0.003
    MC_PITCHRATE_P: float = 0.15
    MC_PITCHRATE_I: float = 0.2
    MC_PITCHRATE_D: float = 0.003
    MC_YAWRATE_P: float = 0.2
    MC_YAWRATE_I: float = 0.1
    MC_YAWRATE_D: float = 0.0
    MC_ROLLRATE_MAX: float = 220.0
    MC_PITCHRATE_MAX: float = 220.0
    MC_YAWRATE_MAX: float = 200.0
    MC_RR_INT_LIM: float = 0.3

    def packed(self) -> np.ndarray:
        g = np.array([
            self.MC_ROLL_P, self.MC_PITCH_P, self.MC_YAW_P, self.MC_YAW_WEIGHT,
            self.MC_ROLLRATE_P, self.MC_ROLLRATE_I, self.MC_ROLLRATE_D,
            self.MC_PITCHRATE_P, self.MC_PITCHRATE_I, self.MC_PITCHRATE_D,
            self.MC_YAWRATE_P, self.MC_YAWRATE_I, self.MC_YAWRATE_D,
            math.radians(self.MC_ROLLRATE_MAX), math.radians(self.MC_PITCHRATE_MAX),
            math.radians(self.MC_YAWRATE_MAX), self.MC_RR_INT_LIM,
        ])
        return g


@njit
def attitude_rate_setpoint(qw, qx, qy, qz, dw, dx, dy, dz, g):
    """PX4's attitude P controller: returns the body-rate setpoint (rad/s)."""
    # Body z axes (world frame) of the current and desired attitude.
    ezx, ezy, ezz = 2.0 * (qx * qz + qw * qy), 2.0 * (qy * qz - qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy)
    edx, edy, edz = 2.0 * (dx * dz + dw * dy), 2.0 * (dy * dz - dw * dx), 1.0 - 2.0 * (dx * dx + dy * dy)
    # Shortest rotation taking e_z onto e_z_d, applied to q: the reduced (tilt-only) desired attitude.
    dot = ezx * edx + ezy * edy + ezz * edz
    cx, cy, cz = ezy * edz - ezz * edy, ezz * edx - ezx * edz, ezx * edy - ezy * edx
    rw, rx, ry, rz = 1.0 + dot, cx, cy, cz
    nr = math.sqrt(rw * rw + rx * rx + ry * ry + rz * rz)
    if nr < 1e-9:  # opposite axes: any perpendicular axis will do
        rw, rx, ry, rz = 0.0, 1.0, 0.0, 0.0
    else:
        inv = 1.0 / nr
        rw, rx, ry, rz = rw * inv, rx * inv, ry * inv, rz * inv
    aw, ax, ay, az = quat_mul(rw, rx, ry, rz, qw, qx, qy, qz)
    if abs(ax) > 1.0 - 1e-5 or abs(ay) > 1.0 - 1e-5:
        fw, fx, fy, fz = dw, dx, dy, dz
    else:
        # q_mix = q_red^-1 q_d: the remaining yaw rotation, weighted.
        mw, mx, my, mz = quat_mul(aw, -ax, -ay, -az, dw, dx, dy, dz)
        if mw < 0.0:
            mw, mx, my, mz = -mw, -mx, -my, -mz
        # PX4 scales the yaw angle as cos(w acos(mw)), sin(w asin(mz)); for the unit pure-yaw
        # quaternion with mw >= 0 both angles are atan2(mz, mw), one call instead of two.
        half = math.atan2(mz, mw) * g[G_YAW_WEIGHT]
        fw, fx, fy, fz = quat_mul(aw, ax, ay, az, math.cos(half), 0.0, 0.0, math.sin(half))
    ew, ex, ey, ez = quat_mul(qw, -qx, -qy, -qz, fw, fx, fy, fz)
    if ew < 0.0:
        ex, ey, ez = -ex, -ey, -ez
    r0 = min(g[G_RR_MAX], max(-g[G_RR_MAX], 2.0 * ex * g[G_ROLL_P]))
    r1 = min(g[G_PR_MAX], max(-g[G_PR_MAX], 2.0 * ey * g[G_PITCH_P]))
    r2 = min(g[G_YR_MAX], max(-g[G_YR_MAX], 2.0 * ez * g[G_YAW_P] * 1.0))
    return r0, r1, r2


@njit
def inner_loop_vehicle(qw, qx, qy, qz, w0, w1, w2, dw, dx, dy, dz, thrust_sp, r0_in, r1_in, r2_in, use_rates, armed,
                       i0, i1, i2, p0, p1, p2, g, dt):
    """Attitude + rate control and mixing for one vehicle, scalars in and out.

    In: attitude q, body rates w, the setpoint (attitude d, thrust, rates and whether to use
    them), armed, the rate integrators i and previous rates p. Out: the four motor commands, the
    rate setpoint, the new integrators and previous rates (13 values).
    """
    if armed == 0.0:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    if use_rates != 0.0:
        r0, r1, r2 = r0_in, r1_in, r2_in
    else:
        r0, r1, r2 = attitude_rate_setpoint(qw, qx, qy, qz, dw, dx, dy, dz, g)
    e0, e1, e2 = r0 - w0, r1 - w1, r2 - w2
    inv_dt = 1.0 / dt
    tr = g[G_RR_P] * e0 + i0 - g[G_RR_D] * (w0 - p0) * inv_dt
    tp = g[G_PR_P] * e1 + i1 - g[G_PR_D] * (w1 - p1) * inv_dt
    ty = g[G_YR_P] * e2 + i2 - g[G_YR_D] * (w2 - p2) * inv_dt
    lim = g[G_INT_LIM]
    i0 = min(lim, max(-lim, i0 + g[G_RR_I] * e0 * dt))
    i1 = min(lim, max(-lim, i1 + g[G_PR_I] * e1 * dt))
    i2 = min(lim, max(-lim, i2 + g[G_YR_I] * e2 * dt))
    # Mixer (rotors as in dynamics.py: ROTOR_X, ROTOR_Y, ROTOR_YAW): roll/pitch first; shift the
    # collective to fit, then yaw gets what is left.
    t = min(1.0, max(0.0, thrust_sp))
    v0 = 0.5 * (-tr + tp)
    v1 = 0.5 * (tr - tp)
    v2 = 0.5 * (tr + tp)
    v3 = 0.5 * (-tr - tp)
    lo = min(1.0, v0, v1, v2, v3)
    hi = max(0.0, v0, v1, v2, v3)
    shift = 0.0
    if t + hi > 1.0:
        shift = 1.0 - (t + hi)
    if t + lo + shift < 0.0:
        shift = -(t + lo)
    base = t + shift
    y = 0.5 * ty
    m0 = min(1.0, max(0.0, v0 + base + y))
    m1 = min(1.0, max(0.0, v1 + base + y))
    m2 = min(1.0, max(0.0, v2 + base - y))
    m3 = min(1.0, max(0.0, v3 + base - y))
    return m0, m1, m2, m3, r0, r1, r2, i0, i1, i2, w0, w1, w2
