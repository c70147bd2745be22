"""Reference trajectories with position, velocity and acceleration (NED, SI).

Every trajectory is a pure function of time since its start: ``sample(t)``
takes a float or an array of shape (K,) and returns a `Sample` whose arrays
are (3,) or (K, 3). The controller needs all three: the sliding surface uses
position and velocity, the equivalent control the acceleration.

NED: z is down, so climbing means z decreasing. The paper's helix
(eq. 30: x = a cos t, y = a sin t, z = b t) is flown upward here, z = -b t.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Sample:
    pos_m: np.ndarray
    vel_mps: np.ndarray
    acc_mps2: np.ndarray


def _t(t):
    """(t, scalar): a float for one time, else an array. The node samples one time a tick, 10 ms
    apart, and each numpy call on a 0-d array costs ~1 us warm but 10-25 us on a core whose caches
    the idle between ticks emptied (docs/notes/cpu-budget.md, "CPU budget"): one time is computed in floats."""
    if isinstance(t, (float, int)):
        return float(t), True
    arr = np.asarray(t, dtype=float)
    if arr.ndim == 0:
        return float(arr), True
    return arr, False


def _stack(x, y, z, scalar):
    if scalar:  # the node's per-tick call: one small array, not stack + broadcast (~25 us each)
        return np.array((x, y, z), dtype=float)
    out = np.stack(np.broadcast_arrays(x, y, z), axis=-1).astype(float)
    return out.reshape(3) if scalar else out


class Trajectory:
    duration_s: float = math.inf

    def sample(self, t) -> Sample:  # pragma: no cover - interface
        raise NotImplementedError

    def start(self) -> np.ndarray:
        return self.sample(0.0).pos_m


@dataclass(frozen=True)
class Hover(Trajectory):
    point_ned_m: tuple
    duration_s: float = math.inf

    def sample(self, t) -> Sample:
        t, scalar = _t(t)
        if scalar:
            return Sample(np.array(self.point_ned_m, dtype=float), np.zeros(3), np.zeros(3))
        p = np.broadcast_to(np.asarray(self.point_ned_m, float), t.shape + (3,)).copy()
        return Sample(p, np.zeros_like(p), np.zeros_like(p))


@dataclass(frozen=True)
class Helix(Trajectory):
    """x = cx + a cos(w t + phase), y = cy + a sin(w t + phase), z = cz - b w t (climbs b per radian)."""

    center_ned_m: tuple = (0.0, 0.0, 0.0)
    radius_m: float = 5.0
    pitch_m: float = 0.4
    omega_rad_s: float = 1.0
    phase_rad: float = 0.0
    duration_s: float = math.inf

    def sample(self, t) -> Sample:
        t, scalar = _t(t)
        a, b, w = self.radius_m, self.pitch_m, self.omega_rad_s
        th = w * t + self.phase_rad
        cx, cy, cz = self.center_ned_m
        if scalar:  # the node's tick: floats, one array per output (see _scalar)
            c, s = math.cos(th), math.sin(th)
            return Sample(np.array((cx + a * c, cy + a * s, cz - b * w * t)),
                          np.array((-a * w * s, a * w * c, -b * w)), np.array((-a * w * w * c, -a * w * w * s, 0.0)))
        c, s = np.cos(th), np.sin(th)
        zero = np.zeros_like(t)
        pos = _stack(cx + a * c, cy + a * s, cz - b * w * t, scalar)
        vel = _stack(-a * w * s, a * w * c, -b * w + zero, scalar)
        acc = _stack(-a * w * w * c, -a * w * w * s, zero, scalar)
        return Sample(pos, vel, acc)


def Circle(center_ned_m=(0.0, 0.0, 0.0), radius_m=1.0, omega_rad_s=0.5, phase_rad=0.0, duration_s=math.inf):
    return Helix(tuple(center_ned_m), radius_m, 0.0, omega_rad_s, phase_rad, duration_s)


@dataclass(frozen=True)
class FigureEight(Trajectory):
    """Lemniscate of Gerono: x = cx + a sin(w t), y = cy + (a/2) sin(2 w t), at constant altitude."""

    center_ned_m: tuple = (0.0, 0.0, 0.0)
    half_width_m: float = 1.0
    omega_rad_s: float = 0.5
    duration_s: float = math.inf

    def sample(self, t) -> Sample:
        t, scalar = _t(t)
        a, w = self.half_width_m, self.omega_rad_s
        cx, cy, cz = self.center_ned_m
        if scalar:
            s1, c1 = math.sin(w * t), math.cos(w * t)
            s2, c2 = math.sin(2 * w * t), math.cos(2 * w * t)
            return Sample(np.array((cx + a * s1, cy + 0.5 * a * s2, cz)), np.array((a * w * c1, a * w * c2, 0.0)),
                          np.array((-a * w * w * s1, -2 * a * w * w * s2, 0.0)))
        s1, c1 = np.sin(w * t), np.cos(w * t)
        s2, c2 = np.sin(2 * w * t), np.cos(2 * w * t)
        zero = np.zeros_like(t)
        pos = _stack(cx + a * s1, cy + 0.5 * a * s2, cz + zero, scalar)
        vel = _stack(a * w * c1, a * w * c2, zero, scalar)
        acc = _stack(-a * w * w * s1, -2 * a * w * w * s2, zero, scalar)
        return Sample(pos, vel, acc)


class Waypoints(Trajectory):
    """Straight lines through points, stopping at each, with a trapezoidal speed profile."""

    def __init__(self, points_ned_m, speed_mps: float = 0.5, accel_mps2: float = 1.0):
        pts = np.asarray(points_ned_m, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 1:
            raise ValueError("waypoints must be a list of [x, y, z] points")
        if not (speed_mps > 0 and accel_mps2 > 0):
            raise ValueError("waypoint speed and acceleration must be > 0")
        self.points, self.speed, self.accel = pts, float(speed_mps), float(accel_mps2)
        seg = np.diff(pts, axis=0)
        self.lengths = np.linalg.norm(seg, axis=1)
        self.dirs = np.divide(seg, self.lengths[:, None], out=np.zeros_like(seg), where=self.lengths[:, None] > 0)
        self.durations = np.array([self._profile_duration(d) for d in self.lengths])
        self.starts = np.concatenate([[0.0], np.cumsum(self.durations)])
        self.duration_s = float(self.starts[-1])

    def _profile_duration(self, d: float) -> float:
        v, a = self.speed, self.accel
        if d <= v * v / a:  # triangular: never reaches cruise speed
            return 2.0 * math.sqrt(d / a)
        return d / v + v / a

    def _along(self, d: float, tau):
        """Distance, speed and acceleration along one segment at time tau into it."""
        a = self.accel
        v = min(self.speed, math.sqrt(d * a)) if d > 0 else 0.0
        t_acc = v / a if a > 0 else 0.0
        T = 2 * t_acc + (d - v * t_acc) / v if v > 0 else 0.0
        tau = np.clip(tau, 0.0, T)
        s = np.where(tau < t_acc, 0.5 * a * tau**2,
                     np.where(tau < T - t_acc, 0.5 * a * t_acc**2 + v * (tau - t_acc),
                              d - 0.5 * a * (T - tau) ** 2))
        sd = np.where(tau < t_acc, a * tau, np.where(tau < T - t_acc, v, a * (T - tau)))
        sdd = np.where(tau < t_acc, a, np.where(tau < T - t_acc, 0.0, -a))
        return s, sd, sdd

    def sample(self, t) -> Sample:
        t, scalar = _t(t)
        tt = np.atleast_1d(t)
        pos = np.repeat(self.points[-1][None], len(tt), axis=0)
        vel = np.zeros_like(pos)
        acc = np.zeros_like(pos)
        for k, d in enumerate(self.lengths):
            m = (tt >= self.starts[k]) & (tt < self.starts[k + 1])
            if not m.any():
                continue
            s, sd, sdd = self._along(d, tt[m] - self.starts[k])
            pos[m] = self.points[k] + s[:, None] * self.dirs[k]
            vel[m] = sd[:, None] * self.dirs[k]
            acc[m] = sdd[:, None] * self.dirs[k]
        if scalar:
            return Sample(pos[0], vel[0], acc[0])
        return Sample(pos.reshape(t.shape + (3,)), vel.reshape(t.shape + (3,)), acc.reshape(t.shape + (3,)))


def _smoothstep5(tau):
    tau = min(max(tau, 0.0), 1.0) if isinstance(tau, float) else np.clip(tau, 0.0, 1.0)
    s = tau**3 * (10 - 15 * tau + 6 * tau**2)
    ds = 30 * tau**2 * (1 - tau) ** 2
    dds = 60 * tau * (1 - tau) * (1 - 2 * tau)
    return s, ds, dds


class RampIn(Trajectory):
    """Blend from where the vehicle is into a trajectory, with continuous position, velocity, acceleration.

    p(t) = p0 + sigma(t/T) (p_traj(t) - p0) with a quintic sigma, so a trajectory
    that starts away from the vehicle never asks for a step.
    """

    def __init__(self, inner: Trajectory, start_ned_m, max_speed_mps: float = 1.0,
                 max_accel_mps2: float = 1.0, min_duration_s: float = 2.0):
        self.inner = inner
        self.p0 = np.asarray(start_ned_m, dtype=float).reshape(3)
        gap = float(np.linalg.norm(inner.sample(0.0).pos_m - self.p0))
        v0 = float(np.linalg.norm(inner.sample(0.0).vel_mps))
        # A quintic blend peaks at 1.875 d/T in speed and 5.77 d/T^2 in acceleration.
        self.ramp_s = max(min_duration_s, 1.875 * gap / max_speed_mps, math.sqrt(5.77 * gap / max_accel_mps2),
                          2.0 * v0 / max_accel_mps2)
        self.duration_s = inner.duration_s

    def sample(self, t) -> Sample:
        t, scalar = _t(t)
        inner = self.inner.sample(t)
        s, ds, dds = _smoothstep5(t / self.ramp_s)
        T = self.ramp_s
        if scalar and s == 1.0:  # joined: the inner trajectory as it is (ds = dds = 0 there)
            return inner
        if not scalar:
            s, ds, dds = (np.asarray(x)[..., None] for x in (s, ds, dds))
        d = inner.pos_m - self.p0
        pos = self.p0 + s * d
        vel = ds / T * d + s * inner.vel_mps
        acc = dds / T**2 * d + 2 * ds / T * inner.vel_mps + s * inner.acc_mps2
        if scalar:
            return Sample(pos.reshape(3), vel.reshape(3), acc.reshape(3))
        return Sample(pos, vel, acc)
