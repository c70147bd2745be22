"""One interface for every position controller: measured position + reference -> attitude setpoint.

Both controllers carry the same HOSMO as their velocity source, so a
comparison is the same run with one name changed. Everything is explicit
state in, new state out; arrays are (N, 3) so one call steps N vehicles.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, Union

import numpy as np

from .decoupling import AttitudeSetpoint, ThrustLimits
from .gains import ObserverGains, StsmcGains
from .observer import ObserverState
from .pid import PidGains, _pid_step
from .stsmc import _stsmc_step


@dataclass(frozen=True)
class Reference:
    """Desired position, velocity and acceleration in NED, (N, 3) each."""

    pos_m: np.ndarray
    vel_mps: np.ndarray
    acc_mps2: np.ndarray


@dataclass(frozen=True)
class ControlOutput:
    setpoint: AttitudeSetpoint
    u_cmd_mps2: np.ndarray  # (N, 3) what the control law asked for, before limits
    sliding: np.ndarray  # (N, 3) s for the STSMC; the velocity error for the PID


@dataclass(frozen=True)
class StsmcState:
    observer: ObserverState
    w_mps2: np.ndarray  # super-twisting integral state


@dataclass(frozen=True)
class PidState:
    observer: ObserverState
    vel_int_mps2: np.ndarray
    vel_dot_mps2: np.ndarray
    vel_prev_mps: np.ndarray


State = Union[StsmcState, PidState]


class PositionController(Protocol):
    name: str
    limits: ThrustLimits

    def init_state(self, pos_meas_m, vel_mps=None) -> State: ...

    def step(self, state, pos_meas_m, ref: Reference, yaw_rad, dt_s: float, frozen=None,
             observe: bool = True) -> tuple: ...


def _c(x, shape) -> np.ndarray:
    """x as a C-contiguous float64 array of `shape`; no copy when it already is one (the hot path)."""
    if type(x) is np.ndarray and x.shape == shape and x.dtype == np.float64 and x.flags.c_contiguous:
        return x
    return np.ascontiguousarray(np.broadcast_to(np.asarray(x, dtype=float), shape))


_OUT3 = ("u_cmd", "u_app", "s", "rpy", "sat", "x1", "x2", "x3")


def _outputs(n: int):
    """All per-step outputs from one allocation; each (n, 3) slab is a contiguous view."""
    block = np.empty((len(_OUT3), n, 3))
    out = dict(zip(_OUT3, block))
    out["q"] = np.empty((n, 4))
    out["thr"] = np.empty(n)
    return out


def _pack(o) -> tuple[ObserverState, ControlOutput]:
    sp = AttitudeSetpoint(o["q"], o["rpy"], o["thr"], o["u_app"], o["sat"])
    return ObserverState(o["x1"], o["x2"], o["x3"]), ControlOutput(sp, o["u_cmd"], o["s"])


class StsmcController:
    """HOSMO + super-twisting controller + decoupling (the paper's design)."""

    name = "stsmc"

    def __init__(self, observer_gains: ObserverGains, gains: StsmcGains, limits: ThrustLimits):
        if not (observer_gains.n == gains.n == limits.n):
            raise ValueError("observer gains, controller gains and limits must describe the same N vehicles")
        self.observer_gains, self.gains, self.limits = observer_gains, gains, limits
        self.n = limits.n
        self._not_frozen = np.zeros(self.n)

    def init_state(self, pos_meas_m, vel_mps=None) -> StsmcState:
        obs = ObserverState.at(_c(pos_meas_m, (self.n, 3)), None if vel_mps is None else _c(vel_mps, (self.n, 3)))
        return StsmcState(obs, np.zeros((self.n, 3)))

    def step(self, state: StsmcState, pos_meas_m, ref: Reference, yaw_rad, dt_s: float, frozen=None,
             observe: bool = True):
        """One control step. observe=False leaves the observer as it came: for callers that run
        their own (the node's anchored observer, the campaign's delay-compensated one)."""
        n, og, g, lim = self.n, self.observer_gains, self.gains, self.limits
        o = _outputs(n)
        w = np.empty((n, 3))
        fz = self._not_frozen if frozen is None else _c(frozen, (n,))
        _stsmc_step(
            _c(pos_meas_m, (n, 3)), _c(ref.pos_m, (n, 3)), _c(ref.vel_mps, (n, 3)), _c(ref.acc_mps2, (n, 3)),
            _c(yaw_rad, (n,)), float(dt_s), fz, bool(observe),
            state.observer.pos_m, state.observer.vel_mps, state.observer.dist_mps2, state.w_mps2,
            g.c1, g.k1, g.k2, g.boundary_m_s, g.w_max_mps2, g.injection,
            og.lambda1, og.lambda2, og.lambda3, og.eps_m, og.dist_max_mps2,
            lim.tilt_max_rad, lim.thr_min, lim.thr_max, lim.thr_xy_margin, lim.hover_thrust,
            o["x1"], o["x2"], o["x3"], w, o["u_cmd"], o["u_app"], o["s"], o["rpy"], o["q"], o["thr"], o["sat"],
        )
        obs, out = _pack(o)
        return StsmcState(obs, w), out


class PidController:
    """PX4's cascaded P/PID position controller with PX4's default gains."""

    name = "pid"

    def __init__(self, observer_gains: ObserverGains, gains: PidGains, limits: ThrustLimits):
        if observer_gains.n != limits.n:
            raise ValueError("observer gains and limits must describe the same N vehicles")
        self.observer_gains, self.gains, self.limits = observer_gains, gains, limits
        self.n = limits.n
        self._not_frozen = np.zeros(self.n)
        self._arrays = gains.arrays()

    def init_state(self, pos_meas_m, vel_mps=None) -> PidState:
        obs = ObserverState.at(_c(pos_meas_m, (self.n, 3)), None if vel_mps is None else _c(vel_mps, (self.n, 3)))
        z = np.zeros((self.n, 3))
        return PidState(obs, z, z.copy(), obs.vel_mps.copy())

    def step(self, state: PidState, pos_meas_m, ref: Reference, yaw_rad, dt_s: float, frozen=None,
             observe: bool = True):
        n, og, lim = self.n, self.observer_gains, self.limits
        kp, kv, ki, kd, vlim = self._arrays
        o = _outputs(n)
        vint, vdot, vprev = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
        fz = self._not_frozen if frozen is None else _c(frozen, (n,))
        _pid_step(
            _c(pos_meas_m, (n, 3)), _c(ref.pos_m, (n, 3)), _c(ref.vel_mps, (n, 3)), _c(ref.acc_mps2, (n, 3)),
            _c(yaw_rad, (n,)), float(dt_s), fz, bool(observe),
            state.observer.pos_m, state.observer.vel_mps, state.observer.dist_mps2,
            state.vel_int_mps2, state.vel_dot_mps2, state.vel_prev_mps,
            kp, kv, ki, kd, vlim,
            og.lambda1, og.lambda2, og.lambda3, og.eps_m, og.dist_max_mps2,
            lim.tilt_max_rad, lim.thr_min, lim.thr_max, lim.thr_xy_margin, lim.hover_thrust,
            o["x1"], o["x2"], o["x3"], vint, vdot, vprev,
            o["u_cmd"], o["u_app"], o["s"], o["rpy"], o["q"], o["thr"], o["sat"],
        )
        obs, out = _pack(o)
        return PidState(obs, vint, vdot, vprev), out
