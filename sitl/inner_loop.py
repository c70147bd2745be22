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
def tilt_first(S, D, red, mix):
    """First pass, every vehicle: the reduced desired attitude (the shortest rotation taking the
    body z axis onto the desired one, applied to q) into red (4, N), and the yaw rotation left
    over, q_mix = q_red^-1 q_d made canonical, into mix: (w, z, degenerate). S is the transposed
    state (17, N), D the desired attitudes (4, N)."""
    for i in range(S.shape[1]):
        qw, qx, qy, qz = S[6, i], S[7, i], S[8, i], S[9, i]
        dw, dx, dy, dz = D[0, i], D[1, i], D[2, i], D[3, i]
        ezx, ezy, ezz = 2.0 * (qx * qz + qw * qy), 2.0 * (qy * qz - qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy)
        edx, edy, edz = 2.0 * (dx * dz + dw * dy), 2.0 * (dy * dz - dw * dx), 1.0 - 2.0 * (dx * dx + dy * dy)
        dot = ezx * edx + ezy * edy + ezz * edz
        rw, rx, ry, rz = 1.0 + dot, ezy * edz - ezz * edy, ezz * edx - ezx * edz, ezx * edy - ezy * edx
        nr = math.sqrt(rw * rw + rx * rx + ry * ry + rz * rz)
        opposite = nr < 1e-9  # opposite axes: any perpendicular axis will do
        inv = 1.0 / max(nr, 1e-9)
        rw = 0.0 if opposite else rw * inv
        rx = 1.0 if opposite else rx * inv
        ry = 0.0 if opposite else ry * inv
        rz = 0.0 if opposite else rz * inv
        aw, ax, ay, az = quat_mul(rw, rx, ry, rz, qw, qx, qy, qz)
        red[0, i], red[1, i], red[2, i], red[3, i] = aw, ax, ay, az
        mw, mx, my, mz = quat_mul(aw, -ax, -ay, -az, dw, dx, dy, dz)
        sg = -1.0 if mw < 0.0 else 1.0
        mix[0, i], mix[1, i] = sg * mw, sg * mz
        mix[2, i] = 1.0 if (abs(ax) > 1.0 - 1e-5 or abs(ay) > 1.0 - 1e-5) else 0.0


@njit
def yaw_weight(mix, weight):
    """Second pass, the only one with trigonometry (so the others run 8 vehicles per instruction):
    the left-over yaw scaled by MC_YAW_WEIGHT, (w, z) -> (cos, sin) of the weighted half angle.
    PX4 writes it cos(w acos(mw)), sin(w asin(mz)); for the unit pure-yaw quaternion with mw >= 0
    both angles are atan2(mz, mw)."""
    for i in range(mix.shape[1]):
        half = math.atan2(mix[1, i], mix[0, i]) * weight
        mix[0, i], mix[1, i] = math.cos(half), math.sin(half)


@njit
def rates_and_mix(S, D, red, mix, thrust_sp, rates_in, use_rates, armed, C, rotor_gain, g, dt, M, rates_out):
    """Third pass, every vehicle: attitude P -> body-rate setpoint (or the rates given, where
    use_rates), rate PID (D on the measured rate, integrator limit), quad-X mixer, the weak-motor
    factor rotor_gain (4, N), into the motor commands M (4, N). C (6, N) holds the rate
    integrators and the previous rates; disarmed vehicles get zeros everywhere."""
    inv_dt = 1.0 / dt
    lim = g[G_INT_LIM]
    for i in range(S.shape[1]):
        qw, qx, qy, qz = S[6, i], S[7, i], S[8, i], S[9, i]
        w0, w1, w2 = S[10, i], S[11, i], S[12, i]
        fw, fx, fy, fz = quat_mul(red[0, i], red[1, i], red[2, i], red[3, i], mix[0, i], 0.0, 0.0, mix[1, i])
        degenerate = mix[2, i] != 0.0
        fw = D[0, i] if degenerate else fw
        fx = D[1, i] if degenerate else fx
        fy = D[2, i] if degenerate else fy
        fz = D[3, i] if degenerate else fz
        ew, ex, ey, ez = quat_mul(qw, -qx, -qy, -qz, fw, fx, fy, fz)
        sg = -2.0 if ew < 0.0 else 2.0
        given = use_rates[i] != 0.0
        r0 = rates_in[0, i] if given else min(g[G_RR_MAX], max(-g[G_RR_MAX], sg * ex * g[G_ROLL_P]))
        r1 = rates_in[1, i] if given else min(g[G_PR_MAX], max(-g[G_PR_MAX], sg * ey * g[G_PITCH_P]))
        r2 = rates_in[2, i] if given else min(g[G_YR_MAX], max(-g[G_YR_MAX], sg * ez * g[G_YAW_P]))
        e0, e1, e2 = r0 - w0, r1 - w1, r2 - w2
        tr = g[G_RR_P] * e0 + C[0, i] - g[G_RR_D] * (w0 - C[3, i]) * inv_dt
        tp = g[G_PR_P] * e1 + C[1, i] - g[G_PR_D] * (w1 - C[4, i]) * inv_dt
        ty = g[G_YR_P] * e2 + C[2, i] - g[G_YR_D] * (w2 - C[5, i]) * inv_dt
        i0 = min(lim, max(-lim, C[0, i] + g[G_RR_I] * e0 * dt))
        i1 = min(lim, max(-lim, C[1, i] + g[G_PR_I] * e1 * dt))
        i2 = min(lim, max(-lim, C[2, i] + g[G_YR_I] * e2 * dt))
        # Mixer (rotor positions in dynamics.py's docstring): roll/pitch first; shift the collective to fit, then
        # yaw gets what is left.
        t = min(1.0, max(0.0, thrust_sp[i]))
        v0, v1, v2, v3 = 0.5 * (-tr + tp), 0.5 * (tr - tp), 0.5 * (tr + tp), 0.5 * (-tr - tp)
        lo = min(1.0, min(min(v0, v1), min(v2, v3)))
        hi = max(0.0, max(max(v0, v1), max(v2, v3)))
        shift = 1.0 - (t + hi) if t + hi > 1.0 else 0.0
        shift = -(t + lo) if t + lo + shift < 0.0 else shift
        base = t + shift
        y = 0.5 * ty
        on = armed[i] != 0.0
        M[0, i] = min(1.0, max(0.0, v0 + base + y)) * rotor_gain[0, i] if on else 0.0
        M[1, i] = min(1.0, max(0.0, v1 + base + y)) * rotor_gain[1, i] if on else 0.0
        M[2, i] = min(1.0, max(0.0, v2 + base - y)) * rotor_gain[2, i] if on else 0.0
        M[3, i] = min(1.0, max(0.0, v3 + base - y)) * rotor_gain[3, i] if on else 0.0
        rates_out[0, i] = r0 if on else 0.0
        rates_out[1, i] = r1 if on else 0.0
        rates_out[2, i] = r2 if on else 0.0
        C[0, i] = i0 if on else 0.0
        C[1, i] = i1 if on else 0.0
        C[2, i] = i2 if on else 0.0
        C[3, i] = w0 if on else 0.0
        C[4, i] = w1 if on else 0.0
        C[5, i] = w2 if on else 0.0
