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


def _gain(g, k, i):
    """Gain k for vehicle i: g is the batch's shared (N_GAINS,) vector or per-vehicle (N_GAINS, N)
    gains (a campaign's spread of inner loops). Two compiled versions, not a stride: the shared
    one must stay a scalar load for the physics' 8-wide loops."""
    return g[k] if g.ndim == 1 else g[k, i]


def _at(w, i):
    """w for vehicle i: a number shared by the batch or an (N,) array."""
    return w[i] if isinstance(w, np.ndarray) else w


try:
    from numba import types as _nt
    from numba.extending import overload as _overload

    @_overload(_gain, inline="always")
    def _gain_nb(g, k, i):
        if g.ndim == 1:
            return lambda g, k, i: g[k]
        return lambda g, k, i: g[k, i]

    @_overload(_at, inline="always")
    def _at_nb(w, i):
        if isinstance(w, _nt.Array):
            return lambda w, i: w[i]
        return lambda w, i: w
except ImportError:  # pragma: no cover - plain Python: the functions above run as they are
    pass


# Gains array layout (shared by all vehicles of a batch).
(G_ROLL_P, G_PITCH_P, G_YAW_P, G_YAW_WEIGHT,
 G_RR_P, G_RR_I, G_RR_D, G_PR_P, G_PR_I, G_PR_D, G_YR_P, G_YR_I, G_YR_D,
 G_RR_MAX, G_PR_MAX, G_YR_MAX, G_INT_LIM, G_GYRO_CUT, G_DGYRO_CUT, G_ALLOC_RP) = range(20)
N_GAINS = 20
N_CTRL = 18  # rate integrators 3, previous gyro 3, gyro low-pass 2 x 3, D-term low-pass 2 x 3

# PX4's control allocator (ControlAllocationPseudoInverse, normalize_rpy) scales the roll and pitch
# columns of a quad-X's pseudo-inverse by sqrt(|col|^2 / (n/2)): a unit roll or pitch torque then asks
# +-1/sqrt(2) of each rotor, not +-1/2.
QUAD_X_ALLOC_RP = 1.0 / math.sqrt(2.0)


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
    # sensors/vehicle_angular_velocity: the rate loop sees the gyro through a 2nd-order Butterworth
    # low-pass at IMU_GYRO_CUTOFF, and its D term the gyro's difference through one at
    # IMU_DGYRO_CUTOFF (0 disables either).
    IMU_GYRO_CUTOFF: float = 40.0
    IMU_DGYRO_CUTOFF: float = 30.0

    def packed(self) -> np.ndarray:
        g = np.array([
            self.MC_ROLL_P, self.MC_PITCH_P, self.MC_YAW_P, self.MC_YAW_WEIGHT,
            self.MC_ROLLRATE_P, self.MC_ROLLRATE_I, self.MC_ROLLRATE_D,
            self.MC_PITCHRATE_P, self.MC_PITCHRATE_I, self.MC_PITCHRATE_D,
            self.MC_YAWRATE_P, self.MC_YAWRATE_I, self.MC_YAWRATE_D,
            math.radians(self.MC_ROLLRATE_MAX), math.radians(self.MC_PITCHRATE_MAX),
            math.radians(self.MC_YAWRATE_MAX), self.MC_RR_INT_LIM,
            self.IMU_GYRO_CUTOFF, self.IMU_DGYRO_CUTOFF, QUAD_X_ALLOC_RP,
        ])
        return g


def per_vehicle(gains: "InnerLoopGains", attitude_scale, rate_scale) -> np.ndarray:
    """(N_GAINS, N) gains for a batch of N vehicles whose roll and pitch loops differ: MC_ROLL_P and
    MC_PITCH_P times attitude_scale (N,), the roll and pitch rate PIDs (P, I, D) times rate_scale
    (N,). A VehicleBatch flies them when its `gains` is set to this array (a campaign's spread of
    inner loops: the attitude P sets the speed, the rate loop's share of the bandwidth the
    overshoot)."""
    a = np.asarray(attitude_scale, dtype=float)
    r = np.broadcast_to(np.asarray(rate_scale, dtype=float), a.shape)
    g = np.repeat(gains.packed()[:, None], a.shape[0], axis=1)
    for k in (G_ROLL_P, G_PITCH_P):
        g[k] *= a
    for k in (G_RR_P, G_RR_I, G_RR_D, G_PR_P, G_PR_I, G_PR_D):
        g[k] *= r
    return np.ascontiguousarray(g)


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
        half = math.atan2(mix[1, i], mix[0, i]) * _at(weight, i)
        mix[0, i], mix[1, i] = math.cos(half), math.sin(half)


@njit(inline="always")
def butter2(fc_hz, dt):
    """PX4's LowPassFilter2p coefficients (b0, a1, a2; b1 = 2 b0, b2 = b0) at fc_hz, sampled every
    dt; fc_hz <= 0 or at/above Nyquist gives the identity (b0 = 1, a1 = a2 = 0)."""
    if fc_hz <= 0.0 or fc_hz * dt >= 0.5:
        return 1.0, 0.0, 0.0, 1.0
    ohm = math.tan(math.pi * fc_hz * dt)
    c = 1.0 + 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm
    b0 = ohm * ohm / c
    return b0, 2.0 * (ohm * ohm - 1.0) / c, (1.0 - 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm) / c, 0.0


@njit(inline="always")
def _lp2(x, C, r, i, b0, a1, a2, bypass):
    """One sample through the biquad whose delay elements are C[r, i], C[r + 1, i] (direct form II,
    as PX4's LowPassFilter2p); bypass returns x and keeps the elements at x's steady state."""
    d0 = x - C[r, i] * a1 - C[r + 1, i] * a2
    y = b0 * (d0 + 2.0 * C[r, i] + C[r + 1, i])
    C[r + 1, i] = C[r, i]
    C[r, i] = d0
    return x if bypass != 0.0 else y


@njit
def rates_and_mix(S, D, red, mix, thrust_sp, rates_in, use_rates, armed, C, rotor_gain, g, dt, M, rates_out):
    """Third pass, every vehicle: attitude P -> body-rate setpoint (or the rates given, where
    use_rates), rate PID on the low-passed gyro (D on the low-passed difference of the gyro, as
    PX4's angular acceleration), integrator limit, PX4's normalized quad-X allocation, the
    weak-motor factor rotor_gain (4, N), into the motor commands M (4, N). C (N_CTRL, N) holds the
    rate integrators, the previous gyro and the filters' delay elements; disarmed vehicles get
    zeros everywhere."""
    inv_dt = 1.0 / dt
    # The filters' cutoffs and the allocation are the batch's (vehicle 0's): what varies per
    # vehicle in a campaign is the loops' gains.
    gb0, ga1, ga2, gby = butter2(_gain(g, G_GYRO_CUT, 0), dt)
    db0, da1, da2, dby = butter2(_gain(g, G_DGYRO_CUT, 0), dt)
    alloc = _gain(g, G_ALLOC_RP, 0)
    for i in range(S.shape[1]):
        lim = _gain(g, G_INT_LIM, i)
        qw, qx, qy, qz = S[6, i], S[7, i], S[8, i], S[9, i]
        w0, w1, w2 = S[10, i], S[11, i], S[12, i]
        on = armed[i] != 0.0
        # Disarmed, the filters sit at the gyro's value (zero): no transient at arming.
        f0 = _lp2(w0, C, 6, i, gb0, ga1, ga2, gby)
        f1 = _lp2(w1, C, 8, i, gb0, ga1, ga2, gby)
        f2 = _lp2(w2, C, 10, i, gb0, ga1, ga2, gby)
        a0 = _lp2((w0 - C[3, i]) * inv_dt, C, 12, i, db0, da1, da2, dby)
        a1 = _lp2((w1 - C[4, i]) * inv_dt, C, 14, i, db0, da1, da2, dby)
        a2 = _lp2((w2 - C[5, i]) * inv_dt, C, 16, i, db0, da1, da2, dby)
        fw, fx, fy, fz = quat_mul(red[0, i], red[1, i], red[2, i], red[3, i], mix[0, i], 0.0, 0.0, mix[1, i])
        degenerate = mix[2, i] != 0.0
        fw = D[0, i] if degenerate else fw
        fx = D[1, i] if degenerate else fx
        fy = D[2, i] if degenerate else fy
        fz = D[3, i] if degenerate else fz
        ew, ex, ey, ez = quat_mul(qw, -qx, -qy, -qz, fw, fx, fy, fz)
        sg = -2.0 if ew < 0.0 else 2.0
        given = use_rates[i] != 0.0
        rm0, rm1, rm2 = _gain(g, G_RR_MAX, i), _gain(g, G_PR_MAX, i), _gain(g, G_YR_MAX, i)
        r0 = rates_in[0, i] if given else min(rm0, max(-rm0, sg * ex * _gain(g, G_ROLL_P, i)))
        r1 = rates_in[1, i] if given else min(rm1, max(-rm1, sg * ey * _gain(g, G_PITCH_P, i)))
        r2 = rates_in[2, i] if given else min(rm2, max(-rm2, sg * ez * _gain(g, G_YAW_P, i)))
        e0, e1, e2 = r0 - f0, r1 - f1, r2 - f2
        tr = _gain(g, G_RR_P, i) * e0 + C[0, i] - _gain(g, G_RR_D, i) * a0
        tp = _gain(g, G_PR_P, i) * e1 + C[1, i] - _gain(g, G_PR_D, i) * a1
        ty = _gain(g, G_YR_P, i) * e2 + C[2, i] - _gain(g, G_YR_D, i) * a2
        i0 = min(lim, max(-lim, C[0, i] + _gain(g, G_RR_I, i) * e0 * dt))
        i1 = min(lim, max(-lim, C[1, i] + _gain(g, G_PR_I, i) * e1 * dt))
        i2 = min(lim, max(-lim, C[2, i] + _gain(g, G_YR_I, i) * e2 * dt))
        # Mixer (rotor positions in dynamics.py's docstring): roll/pitch first; shift the collective to fit, then
        # yaw gets what is left.
        t = min(1.0, max(0.0, thrust_sp[i]))
        v0, v1, v2, v3 = alloc * (-tr + tp), alloc * (tr - tp), alloc * (tr + tp), alloc * (-tr - tp)
        lo = min(1.0, min(min(v0, v1), min(v2, v3)))
        hi = max(0.0, max(max(v0, v1), max(v2, v3)))
        shift = 1.0 - (t + hi) if t + hi > 1.0 else 0.0
        shift = -(t + lo) if t + lo + shift < 0.0 else shift
        base = t + shift
        y = 0.5 * ty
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
        C[3, i] = w0
        C[4, i] = w1
        C[5, i] = w2
