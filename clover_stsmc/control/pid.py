"""The cascaded position controller PX4 flies today (mc_pos_control, v1.15), as a baseline.

Written from PX4's documented algorithm (../shared/reference/PX4.md):

* position P:   v_sp = MPC_XY_P (p_sp - p) + v_ff, horizontal speed and
  vertical up/down limits;
* velocity PID: a_sp = K_p e_v + I - K_d dv/dt + a_ff, D on the measured
  velocity's derivative through a 5 Hz low-pass;
* acceleration -> thrust: body_z = normalize(-ax, -ay, g), tilt limited,
  collective = (a_z h/g - h) / cos(tilt), at least MPC_THR_MIN; vertical
  priority with the MPC_THR_XY_MARG margin; horizontal tracking anti-windup
  (gain 2 / K_p), vertical integral frozen at the thrust limits and clamped
  to +-g;
* thrust -> attitude: body z along -thr, x from the desired yaw.

Its velocity comes from the same HOSMO the STSMC uses (PX4 would use its
EKF's), so a comparison changes the control law and nothing else. The
observer's disturbance estimate is not used by this controller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._jit import njit
from ..geometry import G_MPS2, rotmat_to_quat, quat_to_euler
from .observer import observer_row

D_CUTOFF_HZ = 5.0


@dataclass(frozen=True)
class PidGains:
    """PX4 parameter names and defaults (v1.15)."""

    MPC_XY_P: float = 0.95
    MPC_Z_P: float = 1.0
    MPC_XY_VEL_P_ACC: float = 1.8
    MPC_XY_VEL_I_ACC: float = 0.4
    MPC_XY_VEL_D_ACC: float = 0.2
    MPC_Z_VEL_P_ACC: float = 4.0
    MPC_Z_VEL_I_ACC: float = 2.0
    MPC_Z_VEL_D_ACC: float = 0.0
    MPC_XY_VEL_MAX: float = 12.0
    MPC_Z_VEL_MAX_UP: float = 3.0
    MPC_Z_VEL_MAX_DN: float = 1.5

    def record(self) -> np.ndarray:
        """The kernel's block, rows (kp, kv, ki, kd, vlim) per axis."""
        return np.array(self.arrays())

    def arrays(self):
        kp = np.array([self.MPC_XY_P, self.MPC_XY_P, self.MPC_Z_P])
        kv = np.array([self.MPC_XY_VEL_P_ACC, self.MPC_XY_VEL_P_ACC, self.MPC_Z_VEL_P_ACC])
        ki = np.array([self.MPC_XY_VEL_I_ACC, self.MPC_XY_VEL_I_ACC, self.MPC_Z_VEL_I_ACC])
        kd = np.array([self.MPC_XY_VEL_D_ACC, self.MPC_XY_VEL_D_ACC, self.MPC_Z_VEL_D_ACC])
        vlim = np.array([self.MPC_XY_VEL_MAX, self.MPC_Z_VEL_MAX_UP, self.MPC_Z_VEL_MAX_DN])
        return kp, kv, ki, kd, vlim


@njit
def pid_velocity_setpoint(i, y, pos_r, vel_r, kp, vlim, vsp):
    """Position P with PX4's horizontal speed and vertical up/down limits."""
    for j in range(3):
        vsp[j] = kp[j] * (pos_r[i, j] - y[i, j]) + vel_r[i, j]
    vxy = math.hypot(vsp[0], vsp[1])
    if vxy > vlim[0]:
        vsp[0] *= vlim[0] / vxy
        vsp[1] *= vlim[0] / vxy
    vsp[2] = min(max(vsp[2], -vlim[1]), vlim[2])


@njit
def px4_thrust_vector(acc, h, tilt_max, thr_min, thr_max, margin, err, thr):
    """Acceleration -> normalized thrust vector (NED; z < 0 pushes up) with the tilt limit and vertical
    priority; the vertical error is zeroed at a thrust limit (anti-windup). Returns (sat_xy, sat_z)."""
    bx, by, bz = -acc[0], -acc[1], G_MPS2
    nb = math.sqrt(bx * bx + by * by + bz * bz)
    bx, by, bz = bx / nb, by / nb, bz / nb
    if bz < math.cos(tilt_max):
        hxy = math.hypot(bx, by)
        st, ct = math.sin(tilt_max), math.cos(tilt_max)
        bx, by, bz = bx / hxy * st, by / hxy * st, ct
    coll = min((acc[2] * h / G_MPS2 - h) / bz, -thr_min)
    thr[0], thr[1], thr[2] = bx * coll, by * coll, bz * coll
    if (thr[2] >= -thr_min and err[2] >= 0.0) or (thr[2] <= -thr_max and err[2] <= 0.0):
        err[2] = 0.0
    thr_xy = math.hypot(thr[0], thr[1])
    alloc = min(thr_xy, margin)
    thr_z_floor = -math.sqrt(max(thr_max ** 2 - alloc * alloc, 0.0))
    sat_z = thr[2] < thr_z_floor
    thr[2] = max(thr[2], thr_z_floor)
    thr_xy_max = math.sqrt(max(thr_max ** 2 - thr[2] ** 2, 0.0))
    sat_xy = thr_xy > thr_xy_max
    if sat_xy:
        thr[0] *= thr_xy_max / thr_xy
        thr[1] *= thr_xy_max / thr_xy
    return sat_xy, sat_z


@njit
def px4_attitude_into(i, thr, yaw, q, rpy):
    """Thrust vector -> attitude: body z along -thr, x from the desired yaw; returns |thr|."""
    tn = math.sqrt(thr[0] ** 2 + thr[1] ** 2 + thr[2] ** 2)
    zx, zy, zz = -thr[0] / tn, -thr[1] / tn, -thr[2] / tn
    ycx, ycy = -math.sin(yaw), math.cos(yaw)
    xx, xy_, xz = ycy * zz, -ycx * zz, ycx * zy - ycy * zx  # y_C x z
    nx = math.sqrt(xx * xx + xy_ * xy_ + xz * xz)
    xx, xy_, xz = xx / nx, xy_ / nx, xz / nx
    yx, yy, yz = zy * xz - zz * xy_, zz * xx - zx * xz, zx * xy_ - zy * xx
    qw, qx, qy, qz = rotmat_to_quat(xx, yx, zx, xy_, yy, zy, xz, yz, zz)
    q[i, 0], q[i, 1], q[i, 2], q[i, 3] = qw, qx, qy, qz
    rpy[i, 0], rpy[i, 1], rpy[i, 2] = quat_to_euler(qw, qx, qy, qz)
    return tn


@njit
def pid_integral_into(i, hold, acc, thr, h, err, ki, kv, dt, vel_int, o_int):
    """Horizontal tracking anti-windup (gain 2 / K_p), the integral held while frozen, vertical clamped to +-g."""
    px, py = thr[0] * G_MPS2 / h, thr[1] * G_MPS2 / h
    if acc[0] * acc[0] + acc[1] * acc[1] > px * px + py * py:
        lx, ly = px, py
    else:
        lx, ly = acc[0], acc[1]
    arw = 2.0 / kv[0]
    err[0] -= arw * (acc[0] - lx)
    err[1] -= arw * (acc[1] - ly)
    for j in range(3):
        o_int[i, j] = vel_int[i, j] if hold else vel_int[i, j] + ki[j] * err[j] * dt
    o_int[i, 2] = min(abs(o_int[i, 2]), G_MPS2) * (1.0 if o_int[i, 2] >= 0.0 else -1.0)


@njit
def _pid_step(dt, observe, have_innov, inputs, obs_gains, gains, limits, obs, pid_state, results, q, o_thr,
              o_sat):
    """N vehicles: position P -> velocity PID -> PX4's thrust and attitude -> integral -> observer.
    results rows: u_cmd, velocity error, u_applied, rpy, the new observer state (x1, x2, x3), the new
    PID state (integral, filtered velocity derivative, previous velocity)."""
    y, pos_r, vel_r, acc_r, yaw, _innov, frozen = inputs
    kp, kv, ki, kd, vlim = gains[0], gains[1], gains[2], gains[3], gains[4]
    tilt_max, thr_min, thr_max, margin, hover = limits[0], limits[1], limits[2], limits[3], limits[4]
    vel_int, vel_dot, vel_prev = pid_state
    u_cmd, o_err, u_app, rpy = results[0], results[1], results[2], results[3]
    new_obs = (results[4], results[5], results[6])
    o_int, o_vdot, o_vprev = results[7], results[8], results[9]
    x2 = obs[1]
    alpha = dt / (dt + 1.0 / (2.0 * math.pi * D_CUTOFF_HZ))
    vsp, err, acc, thr = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    for i in range(y.shape[0]):
        h = hover[i]
        pid_velocity_setpoint(i, y, pos_r, vel_r, kp, vlim, vsp)
        for j in range(3):
            v = x2[i, j]
            raw = (v - vel_prev[i, j]) / dt if dt > 0.0 else 0.0
            o_vdot[i, j] = vel_dot[i, j] + alpha * (raw - vel_dot[i, j])
            o_vprev[i, j] = v
            err[j] = vsp[j] - v
            acc[j] = kv[j] * err[j] + vel_int[i, j] - kd[j] * o_vdot[i, j] + acc_r[i, j]
            u_cmd[i, j] = acc[j]
            o_err[i, j] = err[j]
        sat_xy, sat_z = px4_thrust_vector(acc, h, tilt_max[i], thr_min[i], thr_max[i], margin[i], err, thr)
        pid_integral_into(i, frozen[i], acc, thr, h, err, ki, kv, dt, vel_int, o_int)
        o_thr[i] = px4_attitude_into(i, thr, yaw[i], q, rpy)
        o_sat[i, 0], o_sat[i, 1], o_sat[i, 2] = sat_xy, sat_xy, sat_z
        for j in range(3):
            u_app[i, j] = thr[j] * G_MPS2 / h
        u_app[i, 2] += G_MPS2
        observer_row(i, observe, frozen[i], y, u_app, dt, obs_gains, obs, new_obs)
