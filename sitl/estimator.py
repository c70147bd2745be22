"""What the simulated PX4 publishes as its local position: a stated error model, not the truth.

A real PX4 publishes EKF2's estimate in LOCAL_POSITION_NED. On a real PX4 v1.15.4 SIH that estimate
minus the truth is, in flight, a slow position error with a few seconds of correlation, and a
velocity error of its own: 0.18-0.33 m/s RMS per axis, almost all below 0.5 Hz, while the
derivative of the published position is within 0.05-0.09 m/s of the truth's horizontally; the
velocity follows the position error's swings (correlation 0.6-0.9) and position - integral of
velocity drifts by up to 0.2 m/s. A model whose velocity error is the derivative of its position
error hands a controller a velocity EKF2 never gives it. Per axis i (x, y, z):

  e_i   = s_i + w                                 (position error, published)
  e'_i  = alpha_i ds_i/dt + g_i + v               (velocity error, published)
  s_i   = b_i through a first-order low-pass of time constant smoothing_s (vertical_smoothing_s
          on z where it is set), b_i first-order
          Gauss-Markov (Ornstein-Uhlenbeck) with correlation time tau (horizontal or vertical) and
          its std raised by sqrt((tau + smoothing) / tau) so that s_i has std_i = horizontal or
          vertical std times axis_std_scale_i (SIH's accelerometer noise differs by axis: y worst)
  g_i   = vel_std_i (rho_i s_i / std_i + sqrt(1 - rho_i^2) u_i): the velocity's own slow part,
          rho_i = vel_pos_corr_i of it shared with the position error, u_i a unit Gauss-Markov
          process of its own (vel_tau_s_i) through the same low-pass
  w, v  = white, drawn once per published message (v per axis: white_vel_axis_scale)

and the truth it is added to is `delay_s` old (EKF2's output predictor and the uORB-to-MAVLink
path). Optionally the slow parts are refreshed only at `update_hz` and held between (external
vision: corrections land at the camera's rate).

Models (`estimator:` in a scenario), fitted to real PX4 v1.15.4 SIH flights of the helix by
scripts/fit_estimator.py (figures real against simulated: docs/notes/estimator-fit.md):
* truth: the true position and velocity;
* px4-sih: EKF2 on SIH's GPS, baro and mag. Position 0.174 / 0.234 / 0.8 m over 8 s (10 s
  vertical), 1.3 s smoothing (2.8 s vertical: a baro-led height is smoother; with 1.3 s its
  0.1-0.5 Hz and 0.5-2 Hz bands held 1.55x and 2.4x the real ones), 2 mm white, 20 ms delay; velocity's own part 0.20 / 0.32 / 0.16 m/s
  over 4 / 3 / 8 s, 0.85 / 0.88 / 0.8 of it shared with the position error, ds/dt weighted
  1 / 1 / 0.55, white 2.4 / 10 / 8 mm/s. The vertical position error is left at 0.8 m where the
  flights show 1.1-1.2 m over 40 s (the note says why);
* optical-flow: a Clover on PX4's flow + rangefinder, no GPS: horizontal position drifts more
  and slower (0.25 m / 10 s, 5 mm white), the velocity the flow's own error (0.05 m/s over 1 s,
  its scale and the height it is scaled by) plus 0.05 m/s white, height from the rangefinder good
  (0.02 m / 1 s), 50 ms delay (EKF2_OF_DELAY plus the flow's integration interval).
  Order-of-magnitude figures, not measured;
* vision: EKF2 on an external-vision position at 30 Hz (VISION_POSITION_ESTIMATE, 5 mm of noise,
  30 ms late): position 0.013 / 0.042 / 0.03 m over 0.6 s (0.4 s vertical), 0.2 s smoothing,
  2 mm white, 30 ms residual delay, corrections at 30 Hz; velocity's own part 0.04 / 0.085 / 0.06
  m/s over 0.5 s, 0.9 / 0.9 / 0.8 shared with the position error, ds/dt weighted 0.3, white 1.8 /
  7.5 / 6 mm/s.

Pure and seeded: the same seed gives the same errors; no I/O.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, replace

import numpy as np


@dataclass(frozen=True)
class EstimatorConfig:
    model: str = "truth"
    horizontal_std_m: float = 0.0  # the position's slow error; x and y are this times axis_std_scale
    horizontal_tau_s: float = 5.0
    vertical_std_m: float = 0.0
    vertical_tau_s: float = 10.0
    smoothing_s: float = 1.0
    white_pos_std_m: float = 0.0
    white_vel_std_mps: float = 0.0
    delay_s: float = 0.0
    update_hz: float = 0.0  # 0: the slow part moves every physics step
    # Per axis (x, y, z) from here on; the defaults are a velocity error that is the position
    # error's derivative and nothing else.
    axis_std_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)  # times horizontal, horizontal, vertical std
    vel_std_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the velocity error's own slow part
    vel_tau_s: tuple[float, float, float] = (1.0, 1.0, 1.0)
    vel_pos_corr: tuple[float, float, float] = (0.0, 0.0, 0.0)  # its share of the position error's slow part
    vel_deriv_gain: tuple[float, float, float] = (1.0, 1.0, 1.0)  # how much of ds/dt the velocity carries
    white_vel_axis_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    vertical_smoothing_s: float = 0.0  # z's own low-pass; 0: smoothing_s (px4-sih sets its own: a scenario's smoothing_s leaves it)

    @property
    def is_truth(self) -> bool:
        return (self.horizontal_std_m == 0 and self.vertical_std_m == 0 and self.white_pos_std_m == 0
                and self.white_vel_std_mps == 0 and self.delay_s == 0 and not any(self.vel_std_mps))


MODELS = {
    "truth": EstimatorConfig("truth"),
    "px4-sih": EstimatorConfig("px4-sih", 0.205, 8.0, 0.8, 10.0, 1.3, 0.002, 0.008, 0.02, 0.0, vertical_smoothing_s=2.8,
                               axis_std_scale=(0.85, 1.14, 1.0), vel_std_mps=(0.20, 0.32, 0.16),
                               vel_tau_s=(4.0, 3.0, 8.0), vel_pos_corr=(0.85, 0.88, 0.8),
                               vel_deriv_gain=(1.0, 1.0, 0.55), white_vel_axis_scale=(0.3, 1.25, 1.0)),
    "optical-flow": EstimatorConfig("optical-flow", 0.25, 10.0, 0.02, 1.0, 0.3, 0.005, 0.05, 0.05, 0.0,
                                    vel_std_mps=(0.05, 0.05, 0.02), vel_tau_s=(1.0, 1.0, 1.0)),
    "vision": EstimatorConfig("vision", 0.031, 0.6, 0.03, 0.4, 0.2, 0.002, 0.006, 0.03, 30.0,
                              axis_std_scale=(0.42, 1.35, 1.0), vel_std_mps=(0.04, 0.085, 0.06),
                              vel_tau_s=(0.5, 0.5, 0.5), vel_pos_corr=(0.9, 0.9, 0.8), vel_deriv_gain=(0.3, 0.3, 0.3),
                              white_vel_axis_scale=(0.3, 1.25, 1.0)),
}
NAMES = tuple(MODELS)


def estimator_model(name: str, **overrides) -> EstimatorConfig:
    return replace(MODELS[name], **overrides)


# Below this many vertical stds above the take-off point, say so. px4-sih (0.8 m), 30 s hovers on
# seeds 0-5: 1.5 m up touched the ground on two (0 and 4), 2 m up came within 0.40-2.74 m of it at
# the lowest.
LOW_FLIGHT_SIGMAS = 2.5


def low_altitude_note(cfg: EstimatorConfig, altitude_m: float | None) -> str | None:
    """One line for a flight planned closer to the ground than the estimate's vertical error allows,
    or None. The node follows PX4's estimate, so the vehicle's true height wanders with that error:
    on px4-sih (0.8 m, 10 s) a 30 s hover 1 m up touched the ground on one seed of four and came
    within 8 cm of it on another (the lockstep dry run, tests/test_api.py)."""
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
        # A stream of its own: switching the estimator on must not shift other noise draws. The
        # velocity's own part has a second one, so the position's draws are those of a model without it.
        self.rng = np.random.default_rng([seed, 0x1E57])
        self._rng_v = np.random.default_rng([seed, 0x1E57, 1])
        tau = np.array([cfg.horizontal_tau_s, cfg.horizontal_tau_s, cfg.vertical_tau_s])
        std = np.array([cfg.horizontal_std_m, cfg.horizontal_std_m, cfg.vertical_std_m]) * np.asarray(cfg.axis_std_scale)
        sm = np.full(3, max(cfg.smoothing_s, 1e-6))
        if cfg.vertical_smoothing_s > 0:
            sm[2] = max(cfg.vertical_smoothing_s, 1e-6)
        self._a = np.exp(-dt_s / tau)
        self._sig_b = std * np.sqrt((tau + sm) / tau)
        self._drive = self._sig_b * np.sqrt(1.0 - self._a ** 2)
        self._f = 1.0 - np.exp(-dt_s / sm)
        self._sm = sm
        # Start in the stationary distribution: the error is there from the first message.
        # (s, b - s) are independent in the stationary state, var(s) = std^2, var(b) = sig_b^2.
        self.s = std * self.rng.standard_normal(self._shape)
        self.b = self.s + np.sqrt(self._sig_b ** 2 - std ** 2) * self.rng.standard_normal(self._shape)
        self.s_dot = np.zeros(self._shape)
        # The velocity's slow part g = vel_std (rho s / std + sqrt(1 - rho^2) u), u a unit
        # Gauss-Markov process of its own: EKF2's velocity follows the position error's swings
        # (correlation 0.8-0.9 horizontally on SIH) without being its derivative.
        vstd = np.asarray(cfg.vel_std_mps, dtype=float)
        rho = np.where(std > 0, np.asarray(cfg.vel_pos_corr, dtype=float), 0.0)
        self._g_s = np.divide(vstd * rho, std, out=np.zeros(3), where=std > 0)
        self._g_u = vstd * np.sqrt(1.0 - rho ** 2)
        # u is built as s is (a Gauss-Markov process through the same smoothing), so the velocity
        # error is as smooth as the position's: EKF2's velocity is no whiter than its position.
        tau_u = np.asarray(cfg.vel_tau_s, dtype=float)
        self._a_u = np.exp(-dt_s / tau_u)
        self._sig_bu = np.sqrt((tau_u + sm) / tau_u)
        self._drive_u = self._sig_bu * np.sqrt(1.0 - self._a_u ** 2)
        self._alpha = np.asarray(cfg.vel_deriv_gain, dtype=float)
        self._white_v = cfg.white_vel_std_mps * np.asarray(cfg.white_vel_axis_scale, dtype=float)
        self._own_v = bool(np.any(vstd > 0))
        self.u = self._rng_v.standard_normal(self._shape) if self._own_v else np.zeros(self._shape)
        self.bu = self.u + np.sqrt(self._sig_bu ** 2 - 1.0) * self._rng_v.standard_normal(self._shape) \
            if self._own_v else np.zeros(self._shape)
        self._held = (self.s.copy(), self._vel_slow())
        self._next_update = 0.0
        n_delay = int(round(cfg.delay_s / dt_s))
        self._hist: deque = deque(maxlen=n_delay + 1)
        self.t_s = 0.0

    def _vel_slow(self):
        return self._alpha * self.s_dot + self._g_s * self.s + self._g_u * self.u

    def step(self, t_s: float, pos_ned_m=None, vel_ned_mps=None):
        self.t_s = t_s
        if pos_ned_m is not None:  # None: the caller delays the truth itself (errors())
            self._hist.append((np.asarray(pos_ned_m, dtype=float).copy(), np.asarray(vel_ned_mps, dtype=float).copy()))
        self.b = self._a * self.b + self._drive * self.rng.standard_normal(self._shape)
        self.s_dot = (self.b - self.s) / self._sm
        self.s = self.s + (self.b - self.s) * self._f
        if self._own_v:
            self.bu = self._a_u * self.bu + self._drive_u * self._rng_v.standard_normal(self._shape)
            self.u = self.u + (self.bu - self.u) * self._f
        if self.cfg.update_hz <= 0 or t_s >= self._next_update:
            self._held = (self.s.copy(), self._vel_slow())
            if self.cfg.update_hz > 0:
                self._next_update = max(self._next_update + 1.0 / self.cfg.update_hz, t_s)

    @property
    def slow_error_m(self) -> np.ndarray:
        return self._held[0] * self._scale

    def slow_errors(self):
        """(position, velocity) error of the estimate now without its white part or its delay: what
        PX4's own controller flies on (its output predictor is current; the white part is the
        message's). The velocity error is EKF2's, its own slow part included: PX4's controller
        damps on EKF2's velocity, not on the derivative of the position."""
        s, v = self._held
        return s * self._scale, v * self._scale

    def _white(self):
        c = self.cfg
        wp = c.white_pos_std_m * self.rng.standard_normal(self._shape) if c.white_pos_std_m > 0 else 0.0
        wv = self._white_v * self.rng.standard_normal(self._shape) if c.white_vel_std_mps > 0 else 0.0
        return wp, wv

    def output(self):
        """(position NED m, velocity NED m/s) as published now: the delayed truth, the slow error and
        a fresh draw of the fast part."""
        if not self._hist:
            return np.zeros(self._shape), np.zeros(self._shape)
        pos, vel = self._hist[0]
        s, v = self._held
        wp, wv = self._white()
        if self._scaled:
            return pos + self._scale * (s + wp), vel + self._scale * (v + wv)
        return pos + s + wp, vel + v + wv

    def errors(self):
        """The published estimate minus the truth it is built on, now: (position (n, 3), velocity
        (n, 3)), a fresh draw of the white parts; for a caller that delays the truth itself."""
        s, v = self._held
        wp, wv = self._white()
        return self._scale * (s + wp), self._scale * (v + wv)
