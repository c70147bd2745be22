"""Higher-order sliding-mode observer (HOSMO), eq. (8)/(26) of the paper, in discrete time.

Per axis, with the measured position y and the applied virtual acceleration u:

    x1' = x2 + lambda1 |e|^(2/3) sign(e)           e = y - x1
    x2' = x3 + lambda2 |e|^(1/3) sign(e) + u
    x3' = lambda3 sign(e)          (or sat(e / eps), Section VI.B)

x1, x2, x3 estimate position, velocity and the lumped disturbance xi. The
exponents are 2/3, 1/3, 0 (ERRATA 1: the extracted eq. 26 misprints 1/3).

Discretization (Livne & Levant 2014): explicit Euler with the real step of
each call, plus the Taylor term dt^2/2 (x3 + u) in the position channel. With
it the velocity error is O(dt^2) instead of O(dt) (tests/test_observer.py).

The state is the estimate at the time of the measurement y; one call advances
it to t + dt using the innovation at t held over the step, so a late or slow
measurement stream is handled by choosing dt, and `predict` extrapolates to
any time in between without committing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._jit import njit
from .gains import ObserverGains


@dataclass(frozen=True)
class ObserverState:
    """Estimates per vehicle and axis, arrays of shape (N, 3), NED, SI units."""

    pos_m: np.ndarray
    vel_mps: np.ndarray
    dist_mps2: np.ndarray

    @staticmethod
    def zeros(n: int = 1) -> "ObserverState":
        return ObserverState(np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)))

    @staticmethod
    def at(pos_m, vel_mps=None) -> "ObserverState":
        """Start at a measured position (velocity given or zero, disturbance zero)."""
        p = np.atleast_2d(np.asarray(pos_m, dtype=float)).copy()
        v = np.zeros_like(p) if vel_mps is None else np.atleast_2d(np.asarray(vel_mps, float)).copy()
        return ObserverState(p, v, np.zeros_like(p))


@njit
def sat(x: float) -> float:
    return min(1.0, max(-1.0, x))


@njit
def sign(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


@njit
def signed_cbrt(e: float) -> float:
    """|e|^(1/3) sign(e): the observer's injection into its velocity channel, per unit of lambda2."""
    return np.cbrt(e)  # a third of pow's cost, and the sign comes with it


@njit
def hosmo_axis_step(x1, x2, x3, y, u, dt, lambda1, lambda2, lambda3, eps, dist_max):
    """One observer step on one axis; returns the new (x1, x2, x3)."""
    e = y - x1
    root3 = signed_cbrt(e)
    phi1 = root3 * abs(root3)  # |e|^(2/3) sign(e)
    phi3 = sat(e / eps) if eps > 0.0 else sign(e)
    x1_new = x1 + dt * (x2 + lambda1 * phi1) + 0.5 * dt * dt * (x3 + u)
    x2_new = x2 + dt * (x3 + lambda2 * root3 + u)
    x3_new = x3 + dt * lambda3 * phi3
    x3_new = min(dist_max, max(-dist_max, x3_new))
    return x1_new, x2_new, x3_new


@njit
def hosmo_axis_predict(x1, x2, x3, u, dt):
    """Extrapolate one axis with no measurement; the disturbance estimate is held."""
    acc = x3 + u
    return x1 + dt * x2 + 0.5 * dt * dt * acc, x2 + dt * acc


@njit
def observer_row(i, observe, hold, y, u_app, dt, gains, obs, new_obs):
    """Vehicle i's observer step on the applied acceleration (or the state passed on when the caller
    runs its own observer); `hold` keeps the disturbance estimate."""
    x1, x2, x3 = obs
    o1, o2, o3 = new_obs
    for j in range(3):
        if observe:
            # gains rows: lambda1, lambda2, lambda3, eps, dist_max (indexed, not sliced: a view
            # per vehicle costs more than the step)
            a, b, c = hosmo_axis_step(x1[i, j], x2[i, j], x3[i, j], y[i, j], u_app[i, j], dt,
                                      gains[0, i, j], gains[1, i, j], gains[2, i, j], gains[3, i, j],
                                      gains[4, i, j])
        else:
            a, b, c = x1[i, j], x2[i, j], x3[i, j]
        o1[i, j] = a
        o2[i, j] = b
        o3[i, j] = x3[i, j] if hold else c


@njit
def _hosmo_update(obs, y, u, dt, gains, new_obs):
    for i in range(y.shape[0]):
        observer_row(i, True, False, y, u, dt, gains, obs, new_obs)


@njit
def _hosmo_predict(obs, u, dt, out_pos, out_vel):
    pos, vel, dist = obs
    for i in range(pos.shape[0]):
        for j in range(3):
            out_pos[i, j], out_vel[i, j] = hosmo_axis_predict(pos[i, j], vel[i, j], dist[i, j], u[i, j], dt)


def _as_n3(x, n: int) -> np.ndarray:
    return np.ascontiguousarray(np.broadcast_to(np.asarray(x, dtype=float), (n, 3)))


def _record(state: ObserverState) -> tuple:
    return state.pos_m, state.vel_mps, state.dist_mps2


def hosmo_update(state: ObserverState, pos_meas_m, u_mps2, dt_s: float, gains: ObserverGains) -> ObserverState:
    """Advance the observer by dt_s with the measurement taken at the state's time."""
    n = state.pos_m.shape[0]
    out = ObserverState(np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3)))
    _hosmo_update(_record(state), _as_n3(pos_meas_m, n), _as_n3(u_mps2, n), float(dt_s), gains.record(),
                  _record(out))
    return out


def hosmo_predict(state: ObserverState, u_mps2, dt_s: float) -> ObserverState:
    """Extrapolate with no measurement (pose late or lost): the disturbance estimate is held."""
    n = state.pos_m.shape[0]
    pos, vel = np.empty((n, 3)), np.empty((n, 3))
    _hosmo_predict(_record(state), _as_n3(u_mps2, n), float(dt_s), pos, vel)
    return ObserverState(pos, vel, state.dist_mps2.copy())
