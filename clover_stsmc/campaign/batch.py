"""N flights at once: the control core and the 6-DOF model over arrays of shape (N, 3), one
virtual clock, no MAVLink (that path is the node's, tested on its own).

Per flight: its own disturbance (sinusoid amplitude, rate and phase; gusts), position noise,
pose latency and rate, mass and hover-throttle error, and optionally its own gains. The same
controller objects and kernels the node flies one vehicle with run here over N; the observer is
fed, as in the node, the acceleration of the vehicle's attitude (not of the setpoint); each
vehicle's pose is its delayed, noisy true position at its own rate, carried to the present by the
observer's own estimate since the capture (the node's observer corrects at the capture time and
predicts since, to the same effect).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ..config import ControlConfig, build_controller, observer_gains, stsmc_gains
from ..control.controller import Reference, StsmcController
from ..control.gains import ObserverGains, StsmcGains, levant_observer_gains, super_twisting_gains
from ..control.observer import ObserverState, hosmo_update
from ..geometry import G_MPS2
from ..trajectories import Trajectory

METRIC_FROM_S = 5.0  # metrics over the flight after the start-up transient
SETTLED_M = 0.05
CRASH_M = 3.0


@dataclass
class FlightSet:
    """What varies between the N flights (arrays of shape (N,) unless noted)."""

    dist_amp_mps2: np.ndarray  # (N, 3) sinusoid amplitude
    dist_omega_rad_s: np.ndarray
    dist_phase_rad: np.ndarray
    gust_std_mps2: np.ndarray  # Ornstein-Uhlenbeck acceleration gusts
    gust_tau_s: np.ndarray
    noise_m: np.ndarray
    latency_s: np.ndarray
    pose_rate_hz: np.ndarray
    mass_scale: np.ndarray
    hover_error: np.ndarray  # the controller believes hover = true * (1 + error)
    gains: dict = field(default_factory=dict)  # optional per-flight c1, k1, k2, L, eps_m: (N,) arrays

    @property
    def n(self) -> int:
        return self.noise_m.shape[0]

    @staticmethod
    def nominal(n: int) -> "FlightSet":
        z, o = np.zeros(n), np.ones(n)
        return FlightSet(np.zeros((n, 3)), o.copy(), z.copy(), z.copy(), o.copy(), z.copy(), z.copy(),
                         np.full(n, 50.0), o.copy(), z.copy())


def _controller(cfg: ControlConfig, name: str, fs: FlightSet, hover_believed: np.ndarray):
    n = fs.n
    ctrl = build_controller(cfg, n, name, hover_thrust=hover_believed)
    g = fs.gains
    if not g:
        return ctrl
    L = np.asarray(g.get("L", np.full(n, np.nan)), float)
    base_L = np.broadcast_to(np.asarray(cfg.disturbance_rate_bound_mps3, float), (n, 3))
    L3 = np.where(np.isnan(L)[:, None], base_L, L[:, None])
    l1, l2, l3 = levant_observer_gains(L3)
    og = observer_gains(cfg, n)
    eps = np.asarray(g.get("eps_m", np.full(n, np.nan)), float)
    og = ObserverGains.make(l1, l2, l3, np.where(np.isnan(eps)[:, None], og.eps_m, eps[:, None]), og.dist_max_mps2, n)
    if isinstance(ctrl, StsmcController):
        sg = stsmc_gains(cfg, n)
        k1d, k2d = super_twisting_gains(L3)

        def pick(key, default):
            v = np.asarray(g.get(key, np.full(n, np.nan)), float)
            return np.where(np.isnan(v)[:, None], default, v[:, None])
        sg = StsmcGains.make(pick("c1", sg.c1), pick("k1", k1d), pick("k2", k2d), sg.boundary_m_s, sg.w_max_mps2,
                             sg.injection, n)
        return StsmcController(og, sg, ctrl.limits)
    return type(ctrl)(og, ctrl.gains, ctrl.limits)


def fly(controller: str, traj: Trajectory, duration_s: float, fs: FlightSet, cfg: ControlConfig = ControlConfig(),
        physics_hz: float = 250.0, seed: int = 0, airframe=None) -> dict:
    """Fly N flights; returns per-flight metrics as arrays (N,)."""
    from sitl.physics import VehicleBatch
    from sitl.vehicle import load_airframe

    af = airframe or load_airframe("clover4")
    n = fs.n
    rng = np.random.default_rng(seed)
    v = VehicleBatch(af, n, physics_hz, seed=seed, mass_scale=fs.mass_scale)
    true_hover = np.array([af.hover_throttle(m) for m in fs.mass_scale])
    # PX4 maps normalized thrust to motor command linearly; the vehicle's true hover is where the
    # thrust curve gives m g. The controller only knows its (possibly wrong) belief of it.
    believed = np.clip(true_hover * (1.0 + fs.hover_error), 0.05, 0.95)
    ctrl = _controller(cfg, controller, fs, believed)
    start = traj.sample(0.0).pos_m
    v.state[:, 0:3] = start
    v.state[:, 13:17] = true_hover[:, None]  # motors spinning at hover: the flight starts airborne
    v.armed[:] = 1.0
    v.thrust_sp[:] = true_hover
    dt = 1.0 / cfg.rate_hz
    ticks = int(round(duration_s / dt))
    hist_len = int(math.ceil(0.5 / dt)) + 2
    hist = np.repeat(start[None, None, :], hist_len, axis=0).repeat(n, axis=1)  # (H, N, 3) true positions
    delay = np.clip(np.rint(fs.latency_s / dt).astype(int), 0, hist_len - 1)
    period = 1.0 / fs.pose_rate_hz
    next_pose = np.zeros(n)
    meas = np.repeat(start[None], n, axis=0)
    obs = ObserverState.at(meas)
    # The observer's own past estimates: a pose captured d ticks ago is carried to now by what the
    # observer believes happened since (the node's anchor-and-predict observer does the same),
    # and so is a held pose between frames.
    phat = np.repeat(start[None, None, :], hist_len, axis=0).repeat(n, axis=1)
    cap_phat = meas.copy()
    st = ctrl.init_state(meas)
    gust = np.zeros((n, 3))
    u_app = np.zeros((n, 3))
    thrust = true_hover.copy()
    err_sq = np.zeros(n)
    err_max = np.zeros(n)
    tv = np.zeros(n)
    last_out = None
    settle = np.zeros(n)
    crashed = np.zeros(n, dtype=bool)
    counted = 0
    yaw = np.zeros(n)
    t_phys = 0.0
    idx = np.arange(n)
    head = 0
    samples = traj.sample(np.arange(1, ticks + 1) * dt)  # the whole reference at once
    ones = np.ones((n, 1))
    for k in range(ticks):
        t = k * dt
        # the world: disturbance for this tick, then physics up to t + dt
        a_gust = np.exp(-dt / fs.gust_tau_s)[:, None]
        gust = gust * a_gust + fs.gust_std_mps2[:, None] * np.sqrt(1 - a_gust ** 2) * rng.standard_normal((n, 3))
        v.extra_acc[:] = fs.dist_amp_mps2 * np.sin(fs.dist_omega_rad_s * t + fs.dist_phase_rad)[:, None] + gust
        while t_phys < t + dt - 1e-12:
            v.step(1)
            t_phys += v.dt_s
        pos = v.state[:, 0:3]
        head = (head + 1) % hist_len  # a ring: hist[(head - d) % H] is the position d ticks ago
        hist[head] = pos
        phat[head] = obs.pos_m
        # the pose: delayed, noisy, at its own rate, held in between
        due = t + dt >= next_pose
        if due.any():
            back = (head - delay) % hist_len
            fresh = hist[back, idx] + fs.noise_m[:, None] * rng.standard_normal((n, 3))
            meas = np.where(due[:, None], fresh, meas)
            cap_phat = np.where(due[:, None], phat[back, idx], cap_phat)
            next_pose = np.where(due, next_pose + period, next_pose)
        # what the vehicle accelerated with: its attitude's thrust axis
        q = v.state[:, 6:10]
        w_, x_, y_, z_ = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
        re3 = np.stack([2 * (x_ * z_ + w_ * y_), 2 * (y_ * z_ - w_ * x_), 1 - 2 * (x_ * x_ + y_ * y_)], axis=1)
        u_app = -(thrust * G_MPS2 / believed)[:, None] * re3
        u_app[:, 2] += G_MPS2
        obs = hosmo_update(obs, meas + (obs.pos_m - cap_phat), u_app, dt, ctrl.observer_gains)
        p_ref = samples.pos_m[k]
        ref = Reference(ones * p_ref, ones * samples.vel_mps[k], ones * samples.acc_mps2[k])
        st, out = ctrl.step(replace(st, observer=obs), obs.pos_m, ref, yaw, dt)
        sp = out.setpoint
        thrust = sp.thrust.copy()
        v.q_sp[:] = sp.q
        v.thrust_sp[:] = thrust
        e = np.linalg.norm(pos - p_ref, axis=1)
        bad = ~np.isfinite(e) | (e > CRASH_M) | (pos[:, 2] > -0.02)
        crashed |= bad
        if t + dt >= METRIC_FROM_S:
            err_sq += np.where(crashed, 0.0, e * e)
            err_max = np.maximum(err_max, np.where(np.isfinite(e), e, np.inf))
            if last_out is not None:
                tv += np.sum(np.abs(out.u_cmd_mps2 - last_out), axis=1)
            counted += 1
        last_out = out.u_cmd_mps2.copy()
        settle = np.where(e > SETTLED_M, t + dt, settle)
    span = max(duration_s - METRIC_FROM_S, dt)
    rms = np.sqrt(err_sq / max(counted, 1))
    return {"rms_error_m": np.where(crashed, np.inf, rms), "max_error_m": np.where(crashed, np.inf, err_max),
            "settling_time_s": np.where(settle >= duration_s - dt, np.inf, settle),
            "control_tv_per_s": tv / span, "crashed": crashed}
