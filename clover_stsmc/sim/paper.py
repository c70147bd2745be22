"""The paper's Section VII case: a helix under (0.6, 0.4, 0.2) sin t disturbances, and its metrics."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..config import ControlConfig, build_controller
from ..control.controller import Reference
from ..trajectories import Helix
from .translational import SinusoidalDisturbance, step, thrust_acceleration

SETTLE_BAND_M = 0.05
METRIC_WINDOW_START_S = 10.0


@dataclass(frozen=True)
class PaperScenario:
    radius_m: float = 5.0
    pitch_m: float = 0.4
    omega_rad_s: float = 1.0
    disturbance: SinusoidalDisturbance = field(default_factory=SinusoidalDisturbance)
    duration_s: float = 60.0
    start: str = "zero"  # "zero": vehicle and observer at rest at 0; "on-trajectory": at the helix start
    hover_error: float = 0.0  # node's hover throttle = true one * (1 + hover_error)
    noise_m: float = 0.0  # position measurement noise, std
    seed: int = 0

    def disturbance_rate_bound_mps3(self, margin: float = 1.25) -> tuple:
        """The bound L a user would state for this scenario: the peak |d xi/dt| per axis, with a margin."""
        amp = np.abs(np.asarray(self.disturbance.amplitude_mps2, dtype=float)) * self.disturbance.omega_rad_s
        return tuple(float(v) for v in np.maximum(margin * amp, 0.05))

    def trajectory(self) -> Helix:
        return Helix((0.0, 0.0, 0.0), self.radius_m, self.pitch_m, self.omega_rad_s)


@dataclass
class SimResult:
    controller: str
    smoothing: str
    rate_hz: float
    t_s: np.ndarray
    ref_pos_m: np.ndarray
    pos_m: np.ndarray
    meas_m: np.ndarray
    est_pos_m: np.ndarray
    est_vel_mps: np.ndarray
    vel_mps: np.ndarray
    dist_true_mps2: np.ndarray
    dist_est_mps2: np.ndarray
    u_cmd_mps2: np.ndarray
    u_applied_mps2: np.ndarray
    sliding: np.ndarray
    thrust: np.ndarray
    rpy_rad: np.ndarray


def run(scenario: PaperScenario, cfg: ControlConfig, controller: str | None = None, progress=None) -> SimResult:
    """Fly the scenario with the named controller; `progress(k, n)` is called now and then."""
    hover_true = cfg.limits.hover_thrust
    hover_node = hover_true * (1.0 + scenario.hover_error)
    ctrl = build_controller(cfg, 1, controller, hover_thrust=hover_node)
    dt = cfg.dt_s
    n = int(round(scenario.duration_s / dt)) + 1
    t = np.arange(n) * dt
    traj = scenario.trajectory()
    ref = traj.sample(t)
    xi = scenario.disturbance
    rng = np.random.default_rng(scenario.seed)
    noise = rng.normal(0.0, scenario.noise_m, (n, 3)) if scenario.noise_m > 0 else np.zeros((n, 3))
    pos = np.zeros((1, 3)) if scenario.start == "zero" else ref.pos_m[:1].copy()
    vel = np.zeros((1, 3))
    state = ctrl.init_state(pos + noise[0])
    rec = {k: np.zeros((n, 3)) for k in ("pos", "meas", "est_pos", "est_vel", "vel", "dist_true", "dist_est",
                                          "u_cmd", "u_app", "s", "rpy")}
    thrust_rec = np.zeros(n)
    acc_thr = np.empty((1, 3))
    hover_arr = np.array([hover_true])
    zero_yaw = np.zeros(1)
    every = max(1, n // 100)
    for k in range(n):
        y = pos + noise[k]
        r = Reference(ref.pos_m[k:k + 1], ref.vel_mps[k:k + 1], ref.acc_mps2[k:k + 1])
        rec["est_pos"][k], rec["est_vel"][k], rec["dist_est"][k] = (
            state.observer.pos_m[0], state.observer.vel_mps[0], state.observer.dist_mps2[0])
        state, out = ctrl.step(state, y, r, zero_yaw, dt)
        sp = out.setpoint
        thrust_acceleration(sp.q, sp.thrust, hover_arr, acc_thr)
        tk = t[k]
        xi0 = xi.at(tk)
        rec["pos"][k], rec["meas"][k], rec["vel"][k] = pos[0], y[0], vel[0]
        rec["dist_true"][k] = xi0 + acc_thr[0] - sp.u_applied_mps2[0]
        rec["u_cmd"][k], rec["u_app"][k], rec["s"][k], rec["rpy"][k] = (
            out.u_cmd_mps2[0], sp.u_applied_mps2[0], out.sliding[0], sp.rpy_rad[0])
        thrust_rec[k] = sp.thrust[0]
        pos, vel = step(pos, vel, acc_thr, xi0, xi.at(tk + 0.5 * dt), xi.at(tk + dt), dt)
        if progress is not None and k % every == 0:
            progress(k, n)
    if progress is not None:
        progress(n, n)
    return SimResult(
        ctrl.name, cfg.smoothing, cfg.rate_hz, t, ref.pos_m, rec["pos"], rec["meas"], rec["est_pos"],
        rec["est_vel"], rec["vel"], rec["dist_true"], rec["dist_est"], rec["u_cmd"], rec["u_app"], rec["s"],
        thrust_rec, rec["rpy"],
    )


def settling_time_s(t_s: np.ndarray, err_m: np.ndarray, band_m: float = SETTLE_BAND_M) -> float | None:
    """First time after which the error stays inside the band to the end; None if it never does."""
    outside = np.nonzero(err_m >= band_m)[0]
    if len(outside) == 0:
        return float(t_s[0])
    last = outside[-1]
    return None if last == len(t_s) - 1 else float(t_s[last + 1])


def metrics(res: SimResult, window_start_s: float = METRIC_WINDOW_START_S) -> dict:
    """The issue's metrics; all over t >= window_start_s except the settling time."""
    err = np.linalg.norm(res.pos_m - res.ref_pos_m, axis=1)
    m = res.t_s >= window_start_s
    if not m.any():
        raise ValueError(f"the run is shorter than the metric window start ({window_start_s} s)")
    derr = np.linalg.norm(res.dist_est_mps2 - res.dist_true_mps2, axis=1)
    u = res.u_applied_mps2[m]
    span = res.t_s[m][-1] - res.t_s[m][0]
    tv = float(np.abs(np.diff(u, axis=0)).sum() / span) if span > 0 else 0.0
    return {
        "controller": res.controller,
        "smoothing": res.smoothing,
        "rate_hz": res.rate_hz,
        "rms_position_error_m": float(np.sqrt(np.mean(err[m] ** 2))),
        "max_position_error_m": float(err[m].max()),
        "rms_disturbance_error_mps2": float(np.sqrt(np.mean(derr[m] ** 2))),
        "settling_time_s": settling_time_s(res.t_s, err),
        "control_total_variation": tv,
    }
