"""VehicleBatch: the inner loop and the 6-DOF model stepped together for N vehicles.

One implementation: the MAVLink autopilot flies N = 1 of these, a campaign
flies N = 1000 with the same kernels.
"""

from __future__ import annotations

import numpy as np

from clover_stsmc._jit import njit
from clover_stsmc.geometry import quat_to_euler

from .disturbances import DisturbanceConfig, Disturbances
from .dynamics import floor_soa, initial_state, motor_lag, rk4_soa
from .inner_loop import InnerLoopGains, inner_loop_vehicle
from .vehicle import Airframe


@njit
def _inner_loops(S, q_sp, thrust_sp, rates_sp, use_rates, armed, ctrl, gains, rotor_gain, dt, M, rate_sp_out):
    """PX4's inner loop for every vehicle: S (17, N) in, motor commands M (4, N) out."""
    for i in range(S.shape[1]):
        o = inner_loop_vehicle(S[6, i], S[7, i], S[8, i], S[9, i], S[10, i], S[11, i], S[12, i],
                               q_sp[i, 0], q_sp[i, 1], q_sp[i, 2], q_sp[i, 3], thrust_sp[i],
                               rates_sp[i, 0], rates_sp[i, 1], rates_sp[i, 2], use_rates[i], armed[i],
                               ctrl[i, 0], ctrl[i, 1], ctrl[i, 2], ctrl[i, 3], ctrl[i, 4], ctrl[i, 5], gains, dt)
        for r in range(4):
            M[r, i] = o[r] * rotor_gain[i, r]  # a weak motor delivers a fraction of its command
        rate_sp_out[i, 0], rate_sp_out[i, 1], rate_sp_out[i, 2] = o[4], o[5], o[6]
        for j in range(6):
            ctrl[i, j] = o[7 + j]


@njit
def advance(state, q_sp, thrust_sp, rates_sp, use_rates, armed, ctrl, gains, params, rotor_gain, wind, ext_acc,
            dt, steps, motor, rate_sp_out, accel_out, soa):
    """`steps` steps of inner loop + motors + 6-DOF for every vehicle, setpoints and disturbance held.

    One call per controller tick, not one per physics step; the dynamics run on the transposed
    state (dynamics.py: 8 vehicles per instruction) in `soa`, a (39, N) scratch array: state,
    parameters, wind, acceleration, motors, motor lag, velocity. accel_out gets the last step's
    mean acceleration.
    """
    S, P, W, A, M = soa[0:17], soa[17:28], soa[28:31], soa[31:34], soa[34:38]
    S[:] = state.T
    P[:] = params.T
    W[:] = wind.T
    A[:] = ext_acc.T
    alpha = soa[38]
    motor_lag(P, dt, alpha)
    v0 = soa[3:6].copy()
    for k in range(steps):
        if k == steps - 1:
            v0[:] = S[3:6]
        _inner_loops(S, q_sp, thrust_sp, rates_sp, use_rates, armed, ctrl, gains, rotor_gain, dt, M, rate_sp_out)
        rk4_soa(S, M, P, W, A, alpha, dt)
        floor_soa(S, P, A)
    state[:] = S.T
    motor[:] = M.T
    accel_out[:] = ((S[3:6] - v0) / dt).T


class VehicleBatch:
    def __init__(self, airframe: Airframe, n: int = 1, rate_hz: float = 250.0,
                 gains: InnerLoopGains | None = None, disturbance: DisturbanceConfig | None = None,
                 seed: int = 0, mass_scale=None):
        if rate_hz < 100:
            raise ValueError("the physics and inner loop need at least 100 Hz")
        self.airframe, self.n, self.dt_s = airframe, n, 1.0 / rate_hz
        self.dist_cfg = disturbance or DisturbanceConfig()
        scale = self.dist_cfg.mass_scale if mass_scale is None else mass_scale
        scales = np.broadcast_to(np.asarray(scale, dtype=float), (n,))
        self.params = np.stack([airframe.packed(s) for s in scales])
        self.gains = (gains or InnerLoopGains()).packed()
        self.disturbances = Disturbances(self.dist_cfg, n, seed)
        self.state = initial_state(n)
        self.ctrl = np.zeros((n, 6))
        self.motor = np.zeros((n, 4))
        self.armed = np.zeros(n)
        self.q_sp = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
        self.thrust_sp = np.zeros(n)
        self.rates_sp = np.zeros((n, 3))
        self.use_rates = np.zeros(n)
        self.rate_sp_out = np.zeros((n, 3))
        self.t_s = 0.0
        self.accel_ned = np.zeros((n, 3))  # last step's mean acceleration (for the IMU)
        self.extra_acc = np.zeros((n, 3))  # injected: a gust beyond the disturbance model (m/s^2, NED)
        self.rotor_gain = np.ones((n, 4))  # injected: a weak motor delivers a fraction of its command
        self._acc = np.zeros((n, 3))
        self._soa = np.zeros((39, n))  # the kernels' transposed scratch (physics.advance)

    def set_mass_scale(self, i: int, scale: float):
        self.params[i] = self.airframe.packed(scale)

    def step(self, steps: int = 1):
        if steps <= 0:
            return
        dt = self.dt_s
        # A disturbance that changes from step to step (gusts, the sinusoid) is drawn step by step;
        # a steady one lets every vehicle take all its steps in one call.
        chunk = 1 if self.disturbances.varies else steps
        for _ in range(0, steps, chunk):
            self.disturbances.advance(self.t_s, dt)
            np.add(self.disturbances.acc, self.extra_acc, out=self._acc)
            advance(self.state, self.q_sp, self.thrust_sp, self.rates_sp, self.use_rates, self.armed, self.ctrl,
                    self.gains, self.params, self.rotor_gain, self.disturbances.wind, self._acc, dt, chunk,
                    self.motor, self.rate_sp_out, self.accel_ned, self._soa)
            self.t_s += dt * chunk

    # Views, for readers.
    @property
    def pos_ned_m(self):
        return self.state[:, 0:3]

    @property
    def vel_ned_mps(self):
        return self.state[:, 3:6]

    @property
    def quat(self):
        return self.state[:, 6:10]

    @property
    def rates_frd_rad_s(self):
        return self.state[:, 10:13]

    def euler(self, i: int = 0):
        return quat_to_euler(*self.state[i, 6:10])

    def hover_throttle(self, i: int = 0) -> float:
        return self.airframe.hover_throttle(self.params[i, 0] / self.airframe.mass_kg)
