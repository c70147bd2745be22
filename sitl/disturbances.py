"""Disturbances on the simulated vehicle, seeded and vectorized over N vehicles.

* the paper's lumped disturbance xi(t) = A sin(w t) (an acceleration, world frame);
* constant wind, and Dryden-style turbulence: each gust component is the
  first-order (Markov) form of the Dryden spectrum, an Ornstein-Uhlenbeck
  process with std sigma and correlation time L / V;
* a mass mismatch and a hover-throttle mismatch are vehicle properties
  (see physics.VehicleBatch and the autopilot's MPC_THR_HOVER).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DisturbanceConfig:
    sinusoid_amplitude_mps2: tuple = (0.0, 0.0, 0.0)
    sinusoid_omega_rad_s: float = 1.0
    wind_ned_mps: tuple = (0.0, 0.0, 0.0)  # (3,), or (N, 3): each vehicle its own mean wind
    gust_std_mps: float | tuple = 0.0  # one for all axes, per axis (3,), or per vehicle and axis (N, 3)
    gust_time_constant_s: float | tuple = 2.0  # one, or per vehicle (N,)
    mass_scale: float = 1.0
    hover_throttle_error: float = 0.0  # published MPC_THR_HOVER = true * (1 + error)

    @staticmethod
    def paper() -> "DisturbanceConfig":
        return DisturbanceConfig(sinusoid_amplitude_mps2=(0.6, 0.4, 0.2))


class Disturbances:
    """Wind (m/s) and external acceleration (m/s^2) at a time, for N vehicles."""

    def __init__(self, cfg: DisturbanceConfig, n: int, seed: int = 0):
        self.cfg, self.n = cfg, n
        self.rng = np.random.default_rng(seed)
        self.gust = np.zeros((n, 3))
        self._amp = np.asarray(cfg.sinusoid_amplitude_mps2, dtype=float)
        self._wind = np.broadcast_to(np.asarray(cfg.wind_ned_mps, dtype=float), (n, 3)).copy()
        self._has_sin = bool(np.any(self._amp != 0))
        # A scalar std and time constant stay scalars: the draws (and so a seeded flight) are
        # the same as before the per-axis form.
        std = np.asarray(cfg.gust_std_mps, dtype=float)
        self._gust_std = float(std) if std.ndim == 0 else np.broadcast_to(std, (n, 3)).copy()
        tau = np.asarray(cfg.gust_time_constant_s, dtype=float)
        self._gust_tau = float(tau) if tau.ndim == 0 else np.broadcast_to(tau, (n,))[:, None].copy()
        self._gusty = bool(np.any(std > 0))
        self.wind = self._wind.copy()
        self.acc = np.zeros((n, 3))

    @property
    def varies(self) -> bool:
        """Whether wind or acceleration change with time (else advance() is a no-op)."""
        return self._gusty or self._has_sin

    def advance(self, t_s: float, dt_s: float):
        """Update `wind` and `acc` for the step starting at t_s."""
        c = self.cfg
        if self._gusty:
            a = np.exp(-dt_s / self._gust_tau)
            self.gust *= a
            self.gust += self._gust_std * np.sqrt(1 - a * a) * self.rng.standard_normal((self.n, 3))
            np.add(self._wind, self.gust, out=self.wind)
        if self._has_sin:
            self.acc[:] = self._amp * math.sin(c.sinusoid_omega_rad_s * (t_s + 0.5 * dt_s))
