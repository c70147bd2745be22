"""The HOSMO fed by a slow, late, jittery position stream.

The loop runs at its own rate; positions arrive at the camera's or EKF's rate,
stamped with their capture time and some time after it. The observer state is
kept at the capture time of the last measurement (the anchor); an estimate at
any later time is the discrete observer step from the anchor with that
measurement's innovation and the mean acceleration applied since, so the
estimate is corrected when a measurement arrives and predicted in between,
and latency is compensated by construction. Pure: state in, state out.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .gains import ObserverGains
from .observer import ObserverState, hosmo_predict, hosmo_update


@dataclass(frozen=True)
class Anchor:
    t_s: float
    pos_meas_m: np.ndarray  # (N, 3) measured at t_s
    state: ObserverState  # prior at t_s
    inputs: tuple = ()  # (t_s, u (N, 3)) applied since, oldest first: each holds until the next


def start(t_s: float, pos_meas_m) -> Anchor:
    p = np.atleast_2d(np.asarray(pos_meas_m, dtype=float))
    return Anchor(t_s, p, ObserverState.at(p), ())


def applied(a: Anchor, t_s: float, u_mps2) -> Anchor:
    """Record that u is applied from t_s on."""
    inputs = a.inputs + ((t_s, np.array(u_mps2, dtype=float)),)
    return replace(a, inputs=inputs[-512:])


def _mean_input(a: Anchor, t_s: float) -> np.ndarray:
    """Mean applied acceleration over [a.t_s, t_s]."""
    span = t_s - a.t_s
    total = np.zeros_like(a.pos_meas_m)
    if span <= 0 or not a.inputs:
        return a.inputs[-1][1] if a.inputs else total
    starts = [max(t, a.t_s) for t, _ in a.inputs]
    ends = starts[1:] + [t_s]
    covered = 0.0
    for (t0, u), s0, e0 in zip(a.inputs, starts, ends):
        w = max(0.0, min(e0, t_s) - s0)
        total = total + w * u
        covered += w
    if covered < span and a.inputs:  # before the first recorded input: the earliest one held
        total = total + (span - covered) * a.inputs[0][1]
    return total / span


def estimate(a: Anchor, t_s: float, gains: ObserverGains, frozen: bool = False,
             max_correction_s: float = 0.1, coast_dist_mps2=None) -> ObserverState:
    """The observer's estimate at t_s >= anchor time, without committing it.

    The last innovation is held for at most `max_correction_s` (a measurement
    interval); beyond that the observer coasts on pure prediction, so a lost
    pose does not let a held innovation grow without bound. `coast_dist_mps2`
    replaces the disturbance estimate for that prediction: the instantaneous
    one carries the measurement noise, and held for half a second it is worth
    centimetres, so a caller passes a smoothed one.
    """
    dt = max(0.0, t_s - a.t_s)
    if dt == 0.0:
        return a.state
    corr = min(dt, max_correction_s)
    new = hosmo_update(a.state, a.pos_meas_m, _mean_input(a, a.t_s + corr), corr, gains)
    if dt > corr:
        if coast_dist_mps2 is not None:
            new = replace(new, dist_mps2=np.array(coast_dist_mps2, dtype=float).reshape(new.dist_mps2.shape))
        new = hosmo_predict(new, _mean_input(a, t_s), dt - corr)
    return replace(new, dist_mps2=a.state.dist_mps2.copy()) if frozen else new


def measure(a: Anchor, t_s: float, pos_meas_m, gains: ObserverGains, frozen: bool = False) -> Anchor:
    """Commit a new measurement captured at t_s (ignored if older than the anchor)."""
    if t_s <= a.t_s:
        return a
    st = estimate(a, t_s, gains, frozen)
    keep = [(t, u) for t, u in a.inputs if t >= t_s]
    before = [(t, u) for t, u in a.inputs if t < t_s]
    if before:
        keep = [(t_s, before[-1][1])] + keep
    return Anchor(t_s, np.atleast_2d(np.asarray(pos_meas_m, dtype=float)), st, tuple(keep))


def innovation(a: Anchor, t_s: float, pos_meas_m, gains: ObserverGains, max_correction_s: float = 0.1) -> np.ndarray:
    """(N,) distance between a measurement captured at t_s and the observer's prediction for it."""
    pred = estimate(a, t_s, gains, max_correction_s=max_correction_s)
    return np.linalg.norm(np.atleast_2d(np.asarray(pos_meas_m, dtype=float)) - pred.pos_m, axis=1)


def resync(a: Anchor, t_s: float, pos_meas_m, vel_mps, gains: ObserverGains) -> Anchor:
    """Restart the observer at a measurement, keeping its disturbance estimate.

    The HOSMO converges for disturbances whose rate stays below the bound L it was tuned for; a
    gust or a payload step far beyond it leaves the estimate metres behind, and the disturbance
    channel then winds up and throws the vehicle back when the cause is gone. Far outside the
    envelope, starting again from the measurement is the robust answer.
    """
    pred = estimate(a, t_s, gains)
    p = np.atleast_2d(np.asarray(pos_meas_m, dtype=float))
    st = ObserverState(p.copy(), np.atleast_2d(np.asarray(vel_mps, dtype=float)).copy(), pred.dist_mps2.copy())
    keep = [(t, u) for t, u in a.inputs if t >= t_s]
    before = [(t, u) for t, u in a.inputs if t < t_s]
    if before:
        keep = [(t_s, before[-1][1])] + keep
    return Anchor(t_s, p, st, tuple(keep))
