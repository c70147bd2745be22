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
from .gains import ObserverGains
from .observer import ObserverState
from .pid import _pid_step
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
    a_model_mps2: np.ndarray  # the lead's inner-loop model: the applied acceleration through its lag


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
             observe: bool = True, innovation_m=None) -> tuple: ...


def _c(x, shape) -> np.ndarray:
    """x as a C-contiguous float64 array of `shape`; no copy when it already is one (the hot path)."""
    if type(x) is np.ndarray and x.shape == shape and x.dtype == np.float64 and x.flags.c_contiguous:
        return x
    return np.ascontiguousarray(np.broadcast_to(np.asarray(x, dtype=float), shape))


def _flags(x, n: int) -> np.ndarray:
    if type(x) is np.ndarray and x.shape == (n,) and x.dtype == np.bool_:
        return x
    return np.ascontiguousarray(np.broadcast_to(np.asarray(x, dtype=bool), (n,)))


def _step(kernel, ctrl, law_state, pos_meas_m, ref: Reference, yaw_rad, dt_s, frozen, observe, innovation_m):
    """Run a controller kernel; returns (new observer, new law state arrays, output)."""
    n = ctrl.n
    results = np.empty((6 + len(law_state), n, 3))  # every (n, 3) result from one allocation
    sp = AttitudeSetpoint(np.empty((n, 4)), results[3], np.empty(n), results[2], np.empty((n, 3), dtype=np.bool_))
    y = _c(pos_meas_m, (n, 3))
    inputs = (y, _c(ref.pos_m, (n, 3)), _c(ref.vel_mps, (n, 3)), _c(ref.acc_mps2, (n, 3)), _c(yaw_rad, (n,)),
              y if innovation_m is None else _c(innovation_m, (n, 3)),
              ctrl._not_frozen if frozen is None else _flags(frozen, n))
    obs = law_state[0]
    kernel(float(dt_s), bool(observe), innovation_m is not None, inputs, ctrl._obs_gains, ctrl._gains,
           ctrl._limits, (obs.pos_m, obs.vel_mps, obs.dist_mps2), law_state[1:], results, sp.q, sp.thrust,
           sp.saturated)
    new_obs = ObserverState(results[4], results[5], results[6])
    return new_obs, tuple(results[7:]), ControlOutput(sp, results[0], results[1])


class _Controller:
    name = ""

    def __init__(self, observer_gains: ObserverGains, gains, limits: ThrustLimits):
        if observer_gains.n != limits.n or getattr(gains, "n", limits.n) != limits.n:
            raise ValueError("observer gains, controller gains and limits must describe the same N vehicles")
        self.observer_gains, self.gains, self.limits = observer_gains, gains, limits
        self.n = limits.n
        self._not_frozen = np.zeros(self.n, dtype=np.bool_)
        # The kernels' blocks (gains.Record): the limits' fields are views into theirs, so a hover
        # thrust written into limits.hover_thrust reaches the next step.
        self._obs_gains, self._limits = observer_gains.record(), limits.record()
        self._gains = gains.record()
        self.ceilings = None  # control/adaptation.py's, set by config.build_controller

    def init_state(self, pos_meas_m, vel_mps=None):
        obs = ObserverState.at(_c(pos_meas_m, (self.n, 3)), None if vel_mps is None else _c(vel_mps, (self.n, 3)))
        return self._initial(obs)


class StsmcController(_Controller):
    """HOSMO + super-twisting controller + decoupling (the paper's design)."""

    name = "stsmc"

    def _initial(self, obs: ObserverState) -> StsmcState:
        return StsmcState(obs, np.zeros((self.n, 3)), np.zeros((self.n, 3)))

    def step(self, state: StsmcState, pos_meas_m, ref: Reference, yaw_rad, dt_s: float, frozen=None,
             observe: bool = True, innovation_m=None):
        """One control step. observe=False leaves the observer as it came, for a caller that runs
        its own (the flight core's anchored observer), which then passes the innovation its
        observer applies; observe=True uses pos_meas_m - x1."""
        obs, (w, a_model), out = _step(_stsmc_step, self, (state.observer, state.w_mps2, state.a_model_mps2),
                                       pos_meas_m, ref, yaw_rad, dt_s, frozen, observe, innovation_m)
        return StsmcState(obs, w, a_model), out


class PidController(_Controller):
    """PX4's cascaded P/PID position controller with PX4's default gains."""

    name = "pid"

    def _initial(self, obs: ObserverState) -> PidState:
        z = np.zeros((self.n, 3))
        return PidState(obs, z, z.copy(), obs.vel_mps.copy())

    def step(self, state: PidState, pos_meas_m, ref: Reference, yaw_rad, dt_s: float, frozen=None,
             observe: bool = True, innovation_m=None):
        obs, (vint, vdot, vprev), out = _step(
            _pid_step, self, (state.observer, state.vel_int_mps2, state.vel_dot_mps2, state.vel_prev_mps),
            pos_meas_m, ref, yaw_rad, dt_s, frozen, observe, innovation_m)
        return PidState(obs, vint, vdot, vprev), out
