"""What the simulated PX4 publishes as its local position: a stated error model, not the truth.

A real PX4 publishes EKF2's estimate in LOCAL_POSITION_NED, and on a real PX4 v1.15.4 SIH
(issue 12) that estimate minus the truth had, in flight, a slow part of 0.09-0.20 m std
horizontally with 3-7 s correlation and 0.7-1.0 m vertically with 7-12 s, and a fast part of
about 7 mm std at the message rate. This module reproduces those statistics per axis:

  e(t)  = s(t - 0) + w_k                      (position error, published)
  e'(t) = s'(t)    + v_k                      (velocity error, published: s's own derivative)
  b     = first-order Gauss-Markov (Ornstein-Uhlenbeck) with correlation time tau
  s     = b through a first-order low-pass of time constant smoothing_s (EKF2's output predictor
          folds each correction in over EKF2_TAU_POS / its fusion gains, so the error it
          publishes is smooth: s' = (b - s) / smoothing_s is finite and is exactly what the
          published velocity is off by, so position and velocity stay consistent)
  w_k, v_k = white, drawn once per published message (the fast part)

and the truth it is added to is `delay_s` old (EKF2's output predictor and the uORB-to-MAVLink
path). b's std is raised by sqrt((tau + smoothing) / tau) so that s has the stated std; s's
correlation time stays within a few % of tau for smoothing << tau. Optionally the slow part is
refreshed only at `update_hz` and held between (external vision: corrections land at the
camera's rate).

Models (`estimator:` in a scenario):
* truth: the true position and velocity (the project's sitl before issue 12);
* px4-sih: the figures above, measured on PX4 v1.15.4 SIH (EKF2 on simulated GPS, baro, mag):
  horizontal 0.15 m / 5 s, vertical 0.8 m / 10 s, 7 mm white, 20 ms delay;
* optical-flow: a Clover on PX4's flow + rangefinder, no GPS: horizontal position drifts more
  and slower (0.25 m / 10 s, 5 mm white, velocity white 0.05 m/s from the flow), height from
  the rangefinder is good (0.02 m / 1 s), 50 ms delay (EKF2_OF_DELAY plus the flow's integration
  interval). Order-of-magnitude figures, not measured;
* vision: EKF2 fusing an external pose (ArUco, VISION_POSITION_ESTIMATE) at 30 Hz: 0.02 m / 2 s
  on all axes, 3 mm white, 30 ms residual delay after EKF2_EV_DELAY, corrections at 30 Hz.
  Order-of-magnitude figures from this project's own vision accuracy (scripts/vision_accuracy.py),
  not measured on a PX4.

Pure and seeded: the same seed gives the same errors; no I/O.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace

import numpy as np


@dataclass(frozen=True)
class EstimatorConfig:
    model: str = "truth"
    horizontal_std_m: float = 0.0
    horizontal_tau_s: float = 5.0
    vertical_std_m: float = 0.0
    vertical_tau_s: float = 10.0
    smoothing_s: float = 1.0
    white_pos_std_m: float = 0.0
    white_vel_std_mps: float = 0.0
    delay_s: float = 0.0
    update_hz: float = 0.0  # 0: the slow part moves every physics step

    @property
    def is_truth(self) -> bool:
        return (self.horizontal_std_m == 0 and self.vertical_std_m == 0 and self.white_pos_std_m == 0
                and self.white_vel_std_mps == 0 and self.delay_s == 0)


MODELS = {
    "truth": EstimatorConfig("truth"),
    "px4-sih": EstimatorConfig("px4-sih", 0.15, 5.0, 0.8, 10.0, 1.0, 0.007, 0.02, 0.02, 0.0),
    "optical-flow": EstimatorConfig("optical-flow", 0.25, 10.0, 0.02, 1.0, 0.3, 0.005, 0.05, 0.05, 0.0),
    "vision": EstimatorConfig("vision", 0.02, 2.0, 0.02, 2.0, 0.2, 0.003, 0.01, 0.03, 30.0),
}
NAMES = tuple(MODELS)


def estimator_model(name: str, **overrides) -> EstimatorConfig:
    return replace(MODELS[name], **overrides)


# Below this many vertical stds above the take-off point, say so. px4-sih (0.8 m), 30 s hovers on
# seeds 0-5: 1.5 m up touched the ground on two, 2 m up came within 0.15-2.18 m of it at the lowest.
LOW_FLIGHT_SIGMAS = 2.5


def low_altitude_note(cfg: EstimatorConfig, altitude_m: float | None) -> str | None:
    """One line for a flight planned closer to the ground than the estimate's vertical error allows,
    or None. The node follows PX4's estimate, so the vehicle's true height wanders with that error:
    on px4-sih (0.8 m, 10 s) a 30 s hover 1 m up touched the ground on two seeds of four (the
    lockstep dry run, tests/test_api.py)."""
    if altitude_m is None or cfg.vertical_std_m <= 0 or altitude_m >= LOW_FLIGHT_SIGMAS * cfg.vertical_std_m:
        return None
    return (f"{cfg.model}'s vertical error is {cfg.vertical_std_m:g} m (std, over {cfg.vertical_tau_s:g} s) and the "
            f"node follows it: {altitude_m:g} m up, the vehicle may touch down; fly at "
            f"--altitude-m {LOW_FLIGHT_SIGMAS * cfg.vertical_std_m:g} or more, or on a Clover's height source "
            f"(--estimator optical-flow)")


class Estimator:
    """The published estimate: call step() after every physics step with the truth, output() when
    LOCAL_POSITION_NED goes out. One vehicle (arrays (3,)) or, with n, a batch of n (arrays (n, 3),
    each vehicle its own errors: what a campaign draws). `scale` (n,) multiplies each vehicle's
    error, slow and white parts alike (every part is linear in its std): 0 is the truth, 2 twice
    the model's figures; the delay is the model's for all (a campaign delays its poses itself)."""

    def __init__(self, cfg: EstimatorConfig, dt_s: float, seed: int = 0, n: int | None = None, scale=None):
        self.cfg, self.dt_s = cfg, dt_s
        self._shape = (3,) if n is None else (n, 3)
        if scale is not None and n is None:
            raise ValueError("a per-vehicle scale needs a batch (n)")
        # Applied to the errors as they are published, so the draws are the same with or without it.
        self._scale = 1.0 if scale is None else np.broadcast_to(np.asarray(scale, dtype=float), (n,))[:, None].copy()
        self._scaled = scale is not None
        # A stream of its own: switching the estimator on must not shift other noise draws.
        self.rng = np.random.default_rng([seed, 0x1E57])
        tau = np.array([cfg.horizontal_tau_s, cfg.horizontal_tau_s, cfg.vertical_tau_s])
        std = np.array([cfg.horizontal_std_m, cfg.horizontal_std_m, cfg.vertical_std_m])
        sm = max(cfg.smoothing_s, 1e-6)
        self._a = np.exp(-dt_s / tau)
        self._sig_b = std * np.sqrt((tau + sm) / tau)
        self._drive = self._sig_b * np.sqrt(1.0 - self._a ** 2)
        self._f = 1.0 - math.exp(-dt_s / sm)
        self._sm = sm
        # Start in the stationary distribution: the error is there from the first message.
        # (s, b - s) are independent in the stationary state, var(s) = std^2, var(b) = sig_b^2.
        self.s = std * self.rng.standard_normal(self._shape)
        self.b = self.s + np.sqrt(self._sig_b ** 2 - std ** 2) * self.rng.standard_normal(self._shape)
        self.s_dot = np.zeros(self._shape)
        self._held = (self.s.copy(), self.s_dot.copy())
        self._next_update = 0.0
        n_delay = int(round(cfg.delay_s / dt_s))
        self._hist: deque = deque(maxlen=n_delay + 1)
        self.t_s = 0.0

    def step(self, t_s: float, pos_ned_m=None, vel_ned_mps=None):
        self.t_s = t_s
        if pos_ned_m is not None:  # None: the caller delays the truth itself (errors())
            self._hist.append((np.asarray(pos_ned_m, dtype=float).copy(), np.asarray(vel_ned_mps, dtype=float).copy()))
        self.b = self._a * self.b + self._drive * self.rng.standard_normal(self._shape)
        self.s_dot = (self.b - self.s) / self._sm
        self.s = self.s + (self.b - self.s) * self._f
        if self.cfg.update_hz <= 0 or t_s >= self._next_update:
            self._held = (self.s.copy(), self.s_dot.copy())
            if self.cfg.update_hz > 0:
                self._next_update = max(self._next_update + 1.0 / self.cfg.update_hz, t_s)

    @property
    def slow_error_m(self) -> np.ndarray:
        return self._held[0] * self._scale

    def slow_errors(self):
        """(position, velocity) error of the estimate now without its white part or its delay: what
        PX4's own controller flies on (its output predictor is current; the white part is the
        message's)."""
        s, s_dot = self._held
        return s * self._scale, s_dot * self._scale

    def output(self):
        """(position NED m, velocity NED m/s) as published now: the delayed truth, the slow error and
        a fresh draw of the fast part."""
        if not self._hist:
            return np.zeros(self._shape), np.zeros(self._shape)
        pos, vel = self._hist[0]
        s, s_dot = self._held
        c = self.cfg
        wp = c.white_pos_std_m * self.rng.standard_normal(self._shape) if c.white_pos_std_m > 0 else 0.0
        wv = c.white_vel_std_mps * self.rng.standard_normal(self._shape) if c.white_vel_std_mps > 0 else 0.0
        if self._scaled:
            return pos + self._scale * (s + wp), vel + self._scale * (s_dot + wv)
        return pos + s + wp, vel + s_dot + wv

    def errors(self):
        """The published estimate minus the truth it is built on, now: (position (n, 3), velocity
        (n, 3)), a fresh draw of the white parts; for a caller that delays the truth itself."""
        s, s_dot = self._held
        c = self.cfg
        wp = c.white_pos_std_m * self.rng.standard_normal(self._shape) if c.white_pos_std_m > 0 else 0.0
        wv = c.white_vel_std_mps * self.rng.standard_normal(self._shape) if c.white_vel_std_mps > 0 else 0.0
        return self._scale * (s + wp), self._scale * (s_dot + wv)
