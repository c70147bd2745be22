"""Super-twisting sliding-mode controller (STSMC) on the HOSMO's estimates, eqs. (10)-(14), (27)-(28).

Per axis, with the measured position y, the reference (xr, vr, ar) and the
observer's velocity x2 and disturbance x3:

    s  = c1 (y - xr) + (x2 - vr)                                  (27)
    u  = -c1 (x2 - vr) + ar - x3 - lambda2 |e|^(1/3) sign(e)      equivalent part
         - k1 |s|^(1/2) sign(s) + w                               super-twisting part (28)
    w' = -k2 sign(s)            (or sat(s / boundary))

The disturbance term is the observer's own third state (ERRATA 3), not a
second integral of sign(e). The super-twisting exponent is 1/2 (ERRATA 2).

Anti-windup: w is bounded by w_max, and held while the decoupling block has
cut the axis and w' would push further into the limit. The observer is then
advanced with the acceleration that was really commanded, so a saturated
setpoint is not mistaken for a disturbance.

``frozen`` (per vehicle) holds w and the disturbance estimate: on the ground
the floor's reaction is no disturbance to learn.
"""

from __future__ import annotations

import math

from .._jit import njit
from .decoupling import decouple_row
from .observer import hosmo_axis_step, sat, sign


@njit
def sliding_variable(y, xr, x2, vr, c1):
    return c1 * (y - xr) + (x2 - vr)


@njit
def stsmc_axis_command(y, xr, vr, ar, x1, x2, x3, w, c1, k1, lambda2, inj):
    """Returns (u_cmd, s) for one axis; inj (0 or 1) switches the observer-injection cancellation."""
    s = sliding_variable(y, xr, x2, vr, c1)
    e = y - x1
    injection = inj * lambda2 * math.copysign(abs(e) ** (1.0 / 3.0), e)
    u = -c1 * (x2 - vr) + ar - x3 - injection - k1 * math.sqrt(abs(s)) * sign(s) + w
    return u, s


@njit
def _stsmc_step(
    y, pos_r, vel_r, acc_r, yaw_d, dt, frozen, observe,
    x1, x2, x3, w,
    c1, k1, k2, bl, w_max, inj,
    l1, l2, l3, eps, dmax,
    tilt_max, thr_min, thr_max, margin, hover,
    o_x1, o_x2, o_x3, o_w, o_u_cmd, o_u_app, o_s, o_rpy, o_q, o_thr, o_sat,
):
    for i in range(y.shape[0]):
        for j in range(3):
            u, s = stsmc_axis_command(y[i, j], pos_r[i, j], vel_r[i, j], acc_r[i, j],
                                      x1[i, j], x2[i, j], x3[i, j], w[i, j], c1[i, j], k1[i, j], l2[i, j],
                                      inj[i, j])
            o_u_cmd[i, j] = u
            o_s[i, j] = s
        ax, ay, az, roll, pitch, thr, sxy, sz, qw, qx, qy, qz = decouple_row(
            o_u_cmd[i, 0], o_u_cmd[i, 1], o_u_cmd[i, 2], yaw_d[i],
            tilt_max[i], thr_min[i], thr_max[i], margin[i], hover[i],
        )
        o_u_app[i, 0], o_u_app[i, 1], o_u_app[i, 2] = ax, ay, az
        o_sat[i, 0], o_sat[i, 1], o_sat[i, 2] = sxy, sxy, sz
        o_rpy[i, 0], o_rpy[i, 1], o_rpy[i, 2] = roll, pitch, yaw_d[i]
        o_q[i, 0], o_q[i, 1], o_q[i, 2], o_q[i, 3] = qw, qx, qy, qz
        o_thr[i] = thr
        hold = frozen[i] != 0.0
        for j in range(3):
            s = o_s[i, j]
            w_dot = -k2[i, j] * (sat(s / bl[i, j]) if bl[i, j] > 0.0 else sign(s))
            excess = o_u_cmd[i, j] - o_u_app[i, j]
            into_limit = o_sat[i, j] != 0.0 and w_dot * excess > 0.0
            if hold or into_limit:
                o_w[i, j] = w[i, j]
            else:
                o_w[i, j] = min(w_max[i, j], max(-w_max[i, j], w[i, j] + dt * w_dot))
            if observe:
                a, b, c = hosmo_axis_step(x1[i, j], x2[i, j], x3[i, j], y[i, j], o_u_app[i, j], dt,
                                          l1[i, j], l2[i, j], l3[i, j], eps[i, j], dmax[i, j])
            else:
                a, b, c = x1[i, j], x2[i, j], x3[i, j]
            o_x1[i, j] = a
            o_x2[i, j] = b
            o_x3[i, j] = x3[i, j] if hold else c
