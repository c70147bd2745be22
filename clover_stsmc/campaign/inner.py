"""A campaign's spread of inner loops: a drawn attitude step (t63, overshoot) as per-vehicle PX4 gains.

The simulated PX4's roll/pitch step is set by two knobs (sitl/inner_loop.per_vehicle): MC_ROLL_P /
MC_PITCH_P times `attitude_scale` sets the speed, the roll/pitch rate PIDs (P, I, D) times
`rate_scale` the rate loop's share of the bandwidth and so the overshoot (a slow rate loop under
a fast attitude P overshoots). On the `sih` airframe at 250 Hz, scales (1, 1) are PX4 v1.15's
defaults: t63 0.18 s, 9 % overshoot. The map from scales to figures is measured, not modelled:
a 0.2 rad roll step from hover, physics level (the setpoint applied at the simulator's step),
nominal mass, the figures read off the roll angle at every physics step (t63 interpolated between
samples). `gains_for` inverts it: the nearest point of a measured grid, then Newton steps
measured on the vehicles themselves.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

STEP_RAD = 0.2
STEP_S = 1.5
ATT_RANGE = (0.3, 3.2)  # the grid's scales: t63 0.09-0.5 s, overshoot -2 to 80 % on sih
RATE_RANGE = (0.25, 4.0)
GRID = 48
# Newton's distance: 1 ms of t63 weighs as 0.2 % of overshoot (what each is drawn over: 0.18 s, 15 %)
T63_UNIT_S, OS_UNIT = 0.012, 0.01


def step_figures(airframe, attitude_scale, rate_scale, physics_hz: float = 250.0) -> tuple[np.ndarray, np.ndarray]:
    """(t63 s, overshoot as a fraction) of each vehicle's roll step, all vehicles at once."""
    from sitl.inner_loop import InnerLoopGains, per_vehicle
    from sitl.physics import VehicleBatch

    from ..geometry import euler_to_quat

    a = np.atleast_1d(np.asarray(attitude_scale, dtype=float))
    n = a.shape[0]
    v = VehicleBatch(airframe, n, physics_hz)
    v.gains = per_vehicle(InnerLoopGains(), a, np.broadcast_to(np.asarray(rate_scale, dtype=float), (n,)))
    h = airframe.hover_throttle(1.0)
    v.state[:, 2] = -10.0
    v.state[:, 13:17] = h
    v.armed[:] = 1.0
    v.q_sp[:] = euler_to_quat(STEP_RAD, 0.0, 0.0)
    v.thrust_sp[:] = h / math.cos(STEP_RAD)
    k_max = int(round(STEP_S * physics_hz))
    x = np.empty((k_max + 1, n))
    x[0] = 0.0
    for k in range(1, k_max + 1):
        v.step(1)
        qw, qx, qy, qz = v.state[:, 6], v.state[:, 7], v.state[:, 8], v.state[:, 9]
        x[k] = np.arctan2(2 * (qw * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy)) / STEP_RAD
    first = np.argmax(x >= 0.632, axis=0)  # the first sample at or past 63.2 %
    cols = np.arange(n)
    lo, hi = x[first - 1, cols], x[first, cols]
    t63 = (first - 1 + (0.632 - lo) / np.maximum(hi - lo, 1e-12)) / physics_hz
    t63 = np.where(first > 0, t63, np.nan)
    return t63, x.max(axis=0) - 1.0


@lru_cache(maxsize=8)
def _grid(airframe_name: str, physics_hz: float):
    from sitl.vehicle import load_airframe

    la = np.linspace(math.log(ATT_RANGE[0]), math.log(ATT_RANGE[1]), GRID)
    lr = np.linspace(math.log(RATE_RANGE[0]), math.log(RATE_RANGE[1]), GRID)
    A, R = np.meshgrid(la, lr, indexing="ij")
    t63, os_ = step_figures(load_airframe(airframe_name), np.exp(A.ravel()), np.exp(R.ravel()), physics_hz)
    return la, lr, t63.reshape(A.shape), os_.reshape(A.shape)


def _jacobian(la, lr, T, O, i, j):
    """d(t63, os) / d(log att, log rate) at grid point (i, j), one-sided at the edges."""
    i0, i1 = max(i - 1, 0), min(i + 1, len(la) - 1)
    j0, j1 = max(j - 1, 0), min(j + 1, len(lr) - 1)
    da, dr = la[i1] - la[i0], lr[j1] - lr[j0]
    return np.array([[(T[i1, j] - T[i0, j]) / da, (T[i, j1] - T[i, j0]) / dr],
                     [(O[i1, j] - O[i0, j]) / da, (O[i, j1] - O[i, j0]) / dr]])


def gains_for(airframe_name: str, t63_s, overshoot, physics_hz: float = 250.0, iterations: int = 2):
    """(attitude_scale, rate_scale, achieved t63, achieved overshoot), arrays (N,), for drawn step
    figures; the achieved ones measured on the returned scales."""
    from sitl.vehicle import load_airframe

    la, lr, T, O = _grid(airframe_name, float(physics_hz))
    t = np.atleast_1d(np.asarray(t63_s, dtype=float))
    o = np.broadcast_to(np.asarray(overshoot, dtype=float), t.shape)
    d = ((T.ravel()[None, :] - t[:, None]) / T63_UNIT_S) ** 2 + ((O.ravel()[None, :] - o[:, None]) / OS_UNIT) ** 2
    best = np.nanargmin(d, axis=1)
    ii, jj = np.unravel_index(best, T.shape)
    x = np.stack([la[ii], lr[jj]], axis=1)
    jac = np.stack([_jacobian(la, lr, T, O, i, j) for i, j in zip(ii, jj)])
    inv = np.linalg.pinv(jac)
    af = load_airframe(airframe_name)
    got_t, got_o = T[ii, jj].copy(), O[ii, jj].copy()
    step = la[1] - la[0]

    def miss(gt, go):
        return ((gt - t) / T63_UNIT_S) ** 2 + ((go - o) / OS_UNIT) ** 2
    err = miss(got_t, got_o)
    for _ in range(iterations):
        r = np.stack([t - got_t, o - got_o], axis=1)
        dx = np.einsum("nij,nj->ni", inv, r)
        # Within the grid's local linearity; the overdamped corner is flat in overshoot (about
        # -1 %), where a step can go astray: a vehicle keeps the better of its two points.
        xn = x + np.clip(dx, -2 * step, 2 * step)
        xn[:, 0] = np.clip(xn[:, 0], la[0], la[-1])
        xn[:, 1] = np.clip(xn[:, 1], lr[0], lr[-1])
        nt, no = step_figures(af, np.exp(xn[:, 0]), np.exp(xn[:, 1]), physics_hz)
        better = miss(nt, no) < err
        x[better], got_t[better], got_o[better] = xn[better], nt[better], no[better]
        err = np.minimum(err, miss(nt, no))
    return np.exp(x[:, 0]), np.exp(x[:, 1]), got_t, got_o
