"""6-DOF rigid-body dynamics of a quad-X, eqs. (1)-(6) of the paper in NED/FRD, over N vehicles.

State per vehicle (columns of an (N, 17) array):
  0:3 position NED (m), 3:6 velocity NED (m/s), 6:10 quaternion body->NED (w, x, y, z),
  10:13 body rates FRD (rad/s), 13:17 rotor thrust fractions (0..1, after the motor lag).

Beyond the paper: each rotor's thrust follows its command through a first-order
lag and a THR_MDL_FAC-style curve (k x^2 + (1-k) x), linear and quadratic drag
against the air (wind), an external acceleration (the lumped disturbance), and
a floor at z = 0 the vehicle rests on. RK4 with the rotor thrusts held over
the step; the lag itself is integrated exactly.

Rotors (PX4 quad_x order): 1 front-right, 2 rear-left, 3 front-left, 4 rear-right;
1 and 2 spin CCW, 3 and 4 CW. Thrust pushes along -z_body.
"""

from __future__ import annotations

import math

import numpy as np

from clover_stsmc._jit import njit
from clover_stsmc.geometry import G_MPS2

from .vehicle import P_ARM, P_CLIN, P_CQUAD, P_FAC, P_IXX, P_IYY, P_IZZ, P_KM, P_MASS, P_TAU, P_TMAX

N_STATE = 17
POS, VEL, QUAT, RATES, ROTORS = slice(0, 3), slice(3, 6), slice(6, 10), slice(10, 13), slice(13, 17)

# Rotor x, y in units of arm/sqrt(2), and yaw-torque sign (reaction of a CCW rotor is +yaw in FRD).
ROTOR_X = np.array([1.0, -1.0, 1.0, -1.0])
ROTOR_Y = np.array([1.0, -1.0, -1.0, 1.0])
ROTOR_YAW = np.array([1.0, 1.0, -1.0, -1.0])


def initial_state(n: int = 1, pos_ned_m=(0.0, 0.0, 0.0), yaw_rad: float = 0.0) -> np.ndarray:
    s = np.zeros((n, N_STATE))
    s[:, POS] = pos_ned_m
    s[:, 6] = math.cos(yaw_rad / 2)
    s[:, 9] = math.sin(yaw_rad / 2)
    return s


@njit
def _derivs(x, thrust_n, tq0, tq1, tq2, m, ixx, iyy, izz, clin, cquad, wx, wy, wz, ax, ay, az, out):
    """Time derivative of x = (pos, vel, q, w) (13 values) into out; scalars in, no views."""
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    w0, w1, w2 = x[10], x[11], x[12]
    # Body z axis in NED: third column of R(q).
    bzx = 2.0 * (qx * qz + qw * qy)
    bzy = 2.0 * (qy * qz - qw * qx)
    bzz = 1.0 - 2.0 * (qx * qx + qy * qy)
    rx, ry, rz = x[3] - wx, x[4] - wy, x[5] - wz
    cd = clin + cquad * math.sqrt(rx * rx + ry * ry + rz * rz)
    out[0], out[1], out[2] = x[3], x[4], x[5]
    out[3] = (-thrust_n * bzx - cd * rx) / m + ax
    out[4] = (-thrust_n * bzy - cd * ry) / m + ay
    out[5] = (-thrust_n * bzz - cd * rz) / m + az + G_MPS2
    # q' = 0.5 q (x) (0, w)
    out[6] = 0.5 * (-qx * w0 - qy * w1 - qz * w2)
    out[7] = 0.5 * (qw * w0 + qy * w2 - qz * w1)
    out[8] = 0.5 * (qw * w1 - qx * w2 + qz * w0)
    out[9] = 0.5 * (qw * w2 + qx * w1 - qy * w0)
    out[10] = (tq0 - (izz - iyy) * w1 * w2) / ixx
    out[11] = (tq1 - (ixx - izz) * w0 * w2) / iyy
    out[12] = (tq2 - (iyy - ixx) * w0 * w1) / izz


@njit
def step_dynamics(state, motor_cmd, params, wind, ext_acc, dt):
    """Advance every vehicle by dt in place. motor_cmd (N, 4) in [0, 1]; params (N, 11)."""
    k1 = np.empty(13)
    k2 = np.empty(13)
    k3 = np.empty(13)
    k4 = np.empty(13)
    x = np.empty(13)
    y = np.empty(13)
    for i in range(state.shape[0]):
        m, ixx, iyy, izz = params[i, P_MASS], params[i, P_IXX], params[i, P_IYY], params[i, P_IZZ]
        clin, cquad, tmax, km = params[i, P_CLIN], params[i, P_CQUAD], params[i, P_TMAX], params[i, P_KM]
        wx, wy, wz = wind[i, 0], wind[i, 1], wind[i, 2]
        ax, ay, az = ext_acc[i, 0], ext_acc[i, 1], ext_acc[i, 2]
        # Motor lag, exact for a held command; then the curve.
        a = math.exp(-dt / params[i, P_TAU])
        fac = params[i, P_FAC]
        d = params[i, P_ARM] * 0.7071067811865476
        thrust = 0.0
        tq0 = 0.0
        tq1 = 0.0
        tq2 = 0.0
        for r in range(4):
            c = min(1.0, max(0.0, motor_cmd[i, r]))
            f = c + (state[i, 13 + r] - c) * a
            state[i, 13 + r] = f
            t_r = tmax * (fac * f * f + (1.0 - fac) * f)
            thrust += t_r
            tq0 += -ROTOR_Y[r] * d * t_r
            tq1 += ROTOR_X[r] * d * t_r
            tq2 += ROTOR_YAW[r] * km * t_r
        for j in range(13):
            x[j] = state[i, j]
        _derivs(x, thrust, tq0, tq1, tq2, m, ixx, iyy, izz, clin, cquad, wx, wy, wz, ax, ay, az, k1)
        for j in range(13):
            y[j] = x[j] + 0.5 * dt * k1[j]
        _derivs(y, thrust, tq0, tq1, tq2, m, ixx, iyy, izz, clin, cquad, wx, wy, wz, ax, ay, az, k2)
        for j in range(13):
            y[j] = x[j] + 0.5 * dt * k2[j]
        _derivs(y, thrust, tq0, tq1, tq2, m, ixx, iyy, izz, clin, cquad, wx, wy, wz, ax, ay, az, k3)
        for j in range(13):
            y[j] = x[j] + dt * k3[j]
        _derivs(y, thrust, tq0, tq1, tq2, m, ixx, iyy, izz, clin, cquad, wx, wy, wz, ax, ay, az, k4)
        for j in range(13):
            x[j] += dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
        nq = math.sqrt(x[6] * x[6] + x[7] * x[7] + x[8] * x[8] + x[9] * x[9])
        for j in range(6, 10):
            x[j] /= nq
        # The floor (z = 0 in NED, z down): the legs hold the vehicle up.
        if x[2] >= 0.0:
            x[2] = 0.0
            qw, qx, qy, qz = x[6], x[7], x[8], x[9]
            lift = thrust * (1.0 - 2.0 * (qx * qx + qy * qy))
            if x[5] > 0.0:
                x[5] = 0.0
            if lift < m * (G_MPS2 + az):
                # Resting: no sliding, no tipping; keep the heading.
                yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
                x[3] = 0.0
                x[4] = 0.0
                x[5] = 0.0
                x[6] = math.cos(0.5 * yaw)
                x[7] = 0.0
                x[8] = 0.0
                x[9] = math.sin(0.5 * yaw)
                x[10] = 0.0
                x[11] = 0.0
                x[12] = 0.0
        for j in range(13):
            state[i, j] = x[j]


@njit
def on_ground(state, i) -> bool:
    return state[i, 2] >= -1e-6
