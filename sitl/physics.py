"""VehicleBatch: the inner loop and the 6-DOF model stepped together for N vehicles.

One implementation: the MAVLink autopilot flies N = 1 of these, a campaign
flies N = 1000 with the same kernels.
"""

from __future__ import annotations

import numpy as np

from clover_stsmc._jit import njit
from clover_stsmc.geometry import quat_to_euler

from .disturbances import DisturbanceConfig, Disturbances
from .dynamics import dynamics_row, initial_state
from .inner_loop import InnerLoopGains, inner_loop_row
from .vehicle import Airframe


@njit
def advance(state, q_sp, thrust_sp, rates_sp, use_rates, armed, ctrl, gains, params, rotor_gain, wind, ext_acc,
            dt, steps, motor, rate_sp_out, accel_out):
    """`steps` steps of inner loop + motors + 6-DOF for every vehicle, setpoints and disturbance held.

    Vehicle by vehicle, all its steps at once: its state stays in cache, and there is one call
    per controller tick, not one per physics step. accel_out gets the last step's mean acceleration.
    """
    for i in range(state.shape[0]):
        for _ in range(steps):
            v0, v1, v2 = state[i, 3], state[i, 4], state[i, 5]
            inner_loop_row(state, q_sp, thrust_sp, rates_sp, use_rates, armed, ctrl, gains, dt, motor, rate_sp_out, i)
            for r in range(4):
                motor[i, r] *= rotor_gain[i, r]
            dynamics_row(state, motor, params, wind, ext_acc, i, dt)
            accel_out[i, 0] = (state[i, 3] - v0) / dt
            accel_out[i, 1] = (state[i, 4] - v1) / dt
            accel_out[i, 2] = (state[i, 5] - v2) / dt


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
                    self.motor, self.rate_sp_out, self.accel_ned)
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
