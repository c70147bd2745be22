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
def _derivs(pos, vel, q, w, thrust_n, torque, p, wind, ext_acc, out):
    """Time derivative of (pos, vel, q, w) into out[0:13]."""
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    # Body z axis in NED: third column of R(q).
    bzx = 2.0 * (qx * qz + qw * qy)
    bzy = 2.0 * (qy * qz - qw * qx)
    bzz = 1.0 - 2.0 * (qx * qx + qy * qy)
    m = p[P_MASS]
    rx, ry, rz = vel[0] - wind[0], vel[1] - wind[1], vel[2] - wind[2]
    speed = math.sqrt(rx * rx + ry * ry + rz * rz)
    cd = p[P_CLIN] + p[P_CQUAD] * speed
    out[0], out[1], out[2] = vel[0], vel[1], vel[2]
    out[3] = (-thrust_n * bzx - cd * rx) / m + ext_acc[0]
    out[4] = (-thrust_n * bzy - cd * ry) / m + ext_acc[1]
    out[5] = (-thrust_n * bzz - cd * rz) / m + ext_acc[2] + G_MPS2
    # q' = 0.5 q (x) (0, w)
    out[6] = 0.5 * (-qx * w[0] - qy * w[1] - qz * w[2])
    out[7] = 0.5 * (qw * w[0] + qy * w[2] - qz * w[1])
    out[8] = 0.5 * (qw * w[1] - qx * w[2] + qz * w[0])
    out[9] = 0.5 * (qw * w[2] + qx * w[1] - qy * w[0])
    ixx, iyy, izz = p[P_IXX], p[P_IYY], p[P_IZZ]
    out[10] = (torque[0] - (izz - iyy) * w[1] * w[2]) / ixx
    out[11] = (torque[1] - (ixx - izz) * w[0] * w[2]) / iyy
    out[12] = (torque[2] - (iyy - ixx) * w[0] * w[1]) / izz


@njit
def step_dynamics(state, motor_cmd, params, wind, ext_acc, dt):
    """Advance every vehicle by dt in place. motor_cmd (N, 4) in [0, 1]; params (N, 11)."""
    k1 = np.empty(13)
    k2 = np.empty(13)
    k3 = np.empty(13)
    k4 = np.empty(13)
    y = np.empty(13)
    torque = np.empty(3)
    for i in range(state.shape[0]):
        p = params[i]
        # Motor lag, exact for a held command; then the curve.
        a = math.exp(-dt / p[P_TAU])
        fac = p[P_FAC]
        thrust = 0.0
        torque[0] = 0.0
        torque[1] = 0.0
        torque[2] = 0.0
        d = p[P_ARM] * 0.7071067811865476
        for r in range(4):
            c = min(1.0, max(0.0, motor_cmd[i, r]))
            f = c + (state[i, 13 + r] - c) * a
            state[i, 13 + r] = f
            t_r = p[P_TMAX] * (fac * f * f + (1.0 - fac) * f)
            thrust += t_r
            torque[0] += -ROTOR_Y[r] * d * t_r
            torque[1] += ROTOR_X[r] * d * t_r
            torque[2] += ROTOR_YAW[r] * p[P_KM] * t_r
        s = state[i]
        _derivs(s[0:3], s[3:6], s[6:10], s[10:13], thrust, torque, p, wind[i], ext_acc[i], k1)
        for j in range(13):
            y[j] = s[j] + 0.5 * dt * k1[j]
        _derivs(y[0:3], y[3:6], y[6:10], y[10:13], thrust, torque, p, wind[i], ext_acc[i], k2)
        for j in range(13):
            y[j] = s[j] + 0.5 * dt * k2[j]
        _derivs(y[0:3], y[3:6], y[6:10], y[10:13], thrust, torque, p, wind[i], ext_acc[i], k3)
        for j in range(13):
            y[j] = s[j] + dt * k3[j]
        _derivs(y[0:3], y[3:6], y[6:10], y[10:13], thrust, torque, p, wind[i], ext_acc[i], k4)
        for j in range(13):
            s[j] += dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
        nq = math.sqrt(s[6] * s[6] + s[7] * s[7] + s[8] * s[8] + s[9] * s[9])
        for j in range(6, 10):
            s[j] /= nq
        # The floor (z = 0 in NED, z down): the legs hold the vehicle up.
        if s[2] >= 0.0:
            s[2] = 0.0
            qw, qx, qy, qz = s[6], s[7], s[8], s[9]
            lift = thrust * (1.0 - 2.0 * (qx * qx + qy * qy))
            if s[5] > 0.0:
                s[5] = 0.0
            if lift < p[P_MASS] * (G_MPS2 + ext_acc[i, 2]):
                # Resting: no sliding, no tipping; keep the heading.
                s[3] = 0.0
                s[4] = 0.0
                s[5] = 0.0
                yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
                s[6] = math.cos(0.5 * yaw)
                s[7] = 0.0
                s[8] = 0.0
                s[9] = math.sin(0.5 * yaw)
                s[10] = 0.0
                s[11] = 0.0
                s[12] = 0.0


@njit
def on_ground(state, i) -> bool:
    return state[i, 2] >= -1e-6
