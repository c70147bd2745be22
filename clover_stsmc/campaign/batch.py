"""N flights at once: the control core and the 6-DOF model over arrays of shape (N, 3), one
virtual clock, no MAVLink (that path is the node's, tested on its own).

The controller runs at cfg.control.rate_hz for all N (a campaign flies each loop rate it draws as
its own batch), the physics and PX4's inner loop at physics_hz.

Per flight: its own disturbance (sinusoid amplitude, rate and phase; acceleration gusts), wind
(a mean and Dryden-like gusts per axis, through the airframe's drag), position noise, pose
latency and rate, mass and hover-throttle error, its inner loop (PX4's attitude and rate gains
scaled per vehicle, campaign/inner.py), its estimator (PX4 SIH's error model scaled per vehicle),
its link delay, and optionally its own gains. The same flight core the node flies one vehicle
with (control/flight_core.py) flies N here: latency compensation, resync, coasting, the
hover-thrust estimate, the achieved acceleration.

A vehicle's pose is its true position `latency_s` + `link_delay_s` + the estimator's delay ago,
plus the estimator's error and white noise, at its own rate. Only `latency_s` is stamped (a
camera's capture time, which the flight core compensates); the link and the estimator's delay are
not (LOCAL_POSITION_NED, stamped on arrival, as the node does). The link also delays the
attitude the node reads (ATTITUDE) and the setpoints the vehicle gets, by the same time each way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..config import (ControlConfig, NodeConfig, adaptation_ceilings, build_controller, observer_gains, stsmc_gains,
                      with_airframe_drag)
from ..control import flight_core as FC
from ..control import hover_thrust as HTE
from ..control.controller import Reference, StsmcController
from ..control.gains import ObserverGains, StsmcGains, levant_observer_gains, super_twisting_gains
from ..oscillation import summary as oscillation_summary
from .._jit import njit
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
    gains: dict = field(default_factory=dict)  # optional per-flight c1, k1, k2, L, eps_m, C, lead_s, beta: (N,)
    # None: the default (no wind, PX4's own inner-loop gains, the true position, no link delay)
    wind_ned_mps: np.ndarray | None = None  # (N, 3) mean wind
    wind_gust_std_mps: np.ndarray | None = None  # (N, 3) Dryden-like gusts' std per axis
    wind_gust_tau_s: np.ndarray | None = None  # their correlation time
    inner_attitude_scale: np.ndarray | None = None  # MC_ROLL_P, MC_PITCH_P times this
    inner_rate_scale: np.ndarray | None = None  # the roll and pitch rate PIDs times this
    estimator_scale: np.ndarray | None = None  # times PX4 SIH's estimate error (and its delay); 0: the truth
    link_delay_s: np.ndarray | None = None  # each way: pose and attitude to the node, setpoints back

    OPTIONAL = {"wind_ned_mps": (0.0, 3), "wind_gust_std_mps": (0.0, 3), "wind_gust_tau_s": (2.0, 0),
                "inner_attitude_scale": (1.0, 0), "inner_rate_scale": (1.0, 0), "estimator_scale": (0.0, 0),
                "link_delay_s": (0.0, 0)}

    def __post_init__(self):
        n = self.noise_m.shape[0]
        for f, (default, width) in FlightSet.OPTIONAL.items():
            if getattr(self, f) is None:
                setattr(self, f, np.full((n, width) if width else n, default))

    @property
    def n(self) -> int:
        return self.noise_m.shape[0]

    def take(self, idx) -> "FlightSet":
        """The flights at idx (an index array or a mask), gains included."""
        arrays = {f: getattr(self, f)[idx].copy() for f in (
            "dist_amp_mps2", "dist_omega_rad_s", "dist_phase_rad", "gust_std_mps2", "gust_tau_s", "noise_m",
            "latency_s", "pose_rate_hz", "mass_scale", "hover_error", *FlightSet.OPTIONAL)}
        return FlightSet(**arrays, gains={k: np.asarray(v)[idx].copy() for k, v in self.gains.items()})

    @staticmethod
    def nominal(n: int) -> "FlightSet":
        z, o = np.zeros(n), np.ones(n)
        return FlightSet(np.zeros((n, 3)), o.copy(), z.copy(), z.copy(), o.copy(), z.copy(), z.copy(),
                         np.full(n, 50.0), o.copy(), z.copy())


XY_ONLY = ("C", "lead_s", "beta")  # grid keys on x and y only; z keeps the configuration's


def _controller(cfg: ControlConfig, name: str, fs: FlightSet, hover_believed: np.ndarray):
    """The controller with the flights' own gains: L sets the observer only; the super-twisting
    k1, k2 come from C (the configuration's sta_rate_bound_mps3, C = L where that is None,
    or the grid's C on x and y), unless k1 or k2 are given themselves."""
    n = fs.n
    ctrl = build_controller(cfg, n, name, hover_thrust=hover_believed)
    g = fs.gains
    if not g:
        return ctrl

    def grid(key):
        return np.asarray(g.get(key, np.full(n, np.nan)), float)

    def pick(key, default):  # all three axes
        v = grid(key)
        return np.where(np.isnan(v)[:, None], default, v[:, None])

    def pick_xy(key, default):
        v = grid(key)
        out = np.array(np.broadcast_to(default, (n, 3)), dtype=float)
        out[:, :2] = np.where(np.isnan(v)[:, None], out[:, :2], v[:, None])
        return out

    base_L = np.broadcast_to(np.asarray(cfg.disturbance_rate_bound_mps3, float), (n, 3))
    L3 = pick("L", base_L)
    l1, l2, l3 = levant_observer_gains(L3)
    og = observer_gains(cfg, n)
    og = ObserverGains.make(l1, l2, l3, pick("eps_m", og.eps_m), og.dist_max_mps2, n, drag_per_s=og.drag_per_s)
    if isinstance(ctrl, StsmcController):
        sg = stsmc_gains(cfg, n)
        base_C = L3 if cfg.sta_rate_bound_mps3 is None else np.broadcast_to(
            np.asarray(cfg.sta_rate_bound_mps3, float), (n, 3))
        C3 = pick_xy("C", base_C)
        k1d, k2d = super_twisting_gains(C3)
        if "k1" in cfg.gains or "k2" in cfg.gains:  # the configuration's own k1, k2 stand unless C is drawn
            C_given = ~np.isnan(grid("C"))[:, None]
            k1d, k2d = np.where(C_given, k1d, sg.k1), np.where(C_given, k2d, sg.k2)
        sg = StsmcGains.make(pick_xy("c1", sg.c1), pick("k1", k1d), pick("k2", k2d), sg.boundary_m_s, sg.w_max_mps2,
                             sg.injection, pick_xy("lead_s", sg.lead_s), pick_xy("beta", sg.beta), n=n)
        new = StsmcController(og, sg, ctrl.limits)
        if ctrl.ceilings is not None:  # the same ceilings over the drawn L and C
            new.ceilings = adaptation_ceilings(cfg, n, L3, C3, og.eps_m)
        return new
    return type(ctrl)(og, ctrl.gains, ctrl.limits)


@njit
def _sense(k, dt, gust, gust_a, gust_b, normals, dist_amp, dist_omega, dist_phase, extra_acc):
    """The world's disturbance for tick k: the sinusoid plus Ornstein-Uhlenbeck gusts."""
    t = k * dt
    for i in range(gust.shape[0]):
        s = math.sin(dist_omega[i] * t + dist_phase[i])
        for j in range(3):
            gust[i, j] = gust[i, j] * gust_a[i] + gust_b[i] * normals[i, j]
            extra_acc[i, j] = dist_amp[i, j] * s + gust[i, j]


@njit
def _poses(k, dt, head, state, hist, delay, known, next_pose, period, noise_m, normals, est_err, meas_t, meas,
           due):
    """After the physics of tick k: record the true positions (hist is a ring, head its newest slot)
    and take the poses that are due: each vehicle's position `delay` ticks ago, plus the
    estimator's error est_err and white noise, stamped `known` ticks back (its capture time as far
    as the node can tell: the link's and the estimator's delays are not in the stamp)."""
    t_next = (k + 1) * dt
    hl = hist.shape[0]
    for i in range(state.shape[0]):
        for j in range(3):
            hist[head, i, j] = state[i, j]
        due[i] = t_next >= next_pose[i]
        if due[i]:
            back = (head - delay[i]) % hl
            for j in range(3):
                meas[i, j] = hist[back, i, j] + noise_m[i] * normals[i, j] + est_err[i, j]
            meas_t[i] = t_next - known[i] * dt
            next_pose[i] += period[i]


@njit
def _link_attitude(head, ring, delay, att_now, att_out):
    """The attitude the node reads (ATTITUDE), `delay` ticks old per vehicle. ring (H, N, 9):
    columns 0-3 the attitude, 4-7 the setpoint's quaternion, 8 its thrust; head is this tick's slot."""
    hl = ring.shape[0]
    for i in range(att_now.shape[0]):
        for c in range(4):
            ring[head, i, c] = att_now[i, c]
        back = (head - delay[i]) % hl
        for c in range(4):
            att_out[i, c] = ring[back, i, c]


@njit
def _link_setpoint(head, ring, delay, q_now, thrust_now, q_out, thrust_out):
    """The setpoints the vehicle gets, `delay` ticks after the node sent them."""
    hl = ring.shape[0]
    for i in range(q_now.shape[0]):
        for c in range(4):
            ring[head, i, 4 + c] = q_now[i, c]
        ring[head, i, 8] = thrust_now[i]
        back = (head - delay[i]) % hl
        for c in range(4):
            q_out[i, c] = ring[back, i, 4 + c]
        thrust_out[i] = ring[back, i, 8]


class Fleet:
    """N vehicles' flight core and controller, ticked like the node's: the campaign's gating is
    "airborne, armed long ago, flying unless crashed"; a caller may give its own (a replay)."""

    def __init__(self, ctrl, start_pos_m, dt_s: float, t0_s: float = 0.0, node_cfg: NodeConfig = NodeConfig()):
        self.ctrl, self.n, self.dt_s = ctrl, ctrl.n, dt_s
        self.params = FC.params(node_cfg)
        self.core = FC.start(ctrl, t0_s, start_pos_m)
        self._no = np.zeros(self.n, dtype=np.bool_)
        self._armed_long_ago = np.full(self.n, -np.inf)

    def measure(self, t_s, pos_m, valid, frozen=None):
        FC.measure(self.core, self.ctrl.observer_gains, t_s, pos_m, valid,
                   self._no if frozen is None else frozen, self.params)

    def control(self, now_s, ref: Reference, yaw, attitude_q, attitude_fresh=True, crashed=None,
                gating=None) -> FC.Output:
        if gating is None:
            flying = ~crashed if crashed is not None else ~self._no
            gating = FC.Gating(self._no, flying, self._armed_long_ago)
        self.core, out = FC.control(self.core, self.ctrl, now_s, ref, yaw, gating,
                                    FC.Attitude(attitude_q, attitude_fresh), self.dt_s, self.params)
        return out


@njit
def _score(k, dt, scored, state, est_err, p_ref, u_cmd, last_u, sp_q, sp_thrust, q_sp, thrust_sp, thrust,
           err_sq, given_sq, err_max, tv, settle, crashed, crash_m, settled_m):
    """Hand the setpoints to the vehicles and score tick k (from `scored` on): the error of the true
    position, and of the position the node is given (the truth plus the estimator's error: how PX4
    scores its own controller; the estimator's slow error no controller can see). Off track is
    judged on the latter, floor contact on the truth."""
    t_next = (k + 1) * dt
    for i in range(state.shape[0]):
        for j in range(4):
            q_sp[i, j] = sp_q[i, j]
        thrust[i] = sp_thrust[i]
        thrust_sp[i] = sp_thrust[i]
        ex, ey, ez = state[i, 0] - p_ref[0], state[i, 1] - p_ref[1], state[i, 2] - p_ref[2]
        e = math.sqrt(ex * ex + ey * ey + ez * ez)
        gx, gy, gz = ex + est_err[i, 0], ey + est_err[i, 1], ez + est_err[i, 2]
        eg = math.sqrt(gx * gx + gy * gy + gz * gz)
        if not math.isfinite(e) or eg > crash_m or state[i, 2] > -0.02:
            crashed[i] = True
        if scored:
            if not crashed[i]:
                err_sq[i] += e * e
                given_sq[i] += eg * eg
            err_max[i] = max(err_max[i], e if math.isfinite(e) else math.inf)
            if k > 0:
                for j in range(3):
                    tv[i] += abs(u_cmd[i, j] - last_u[i, j])
        for j in range(3):
            last_u[i, j] = u_cmd[i, j]
        if e > settled_m:
            settle[i] = t_next


def fly(controller: str, traj: Trajectory, duration_s: float, fs: FlightSet, cfg: ControlConfig = ControlConfig(),
        physics_hz: float = 250.0, seed: int = 0, airframe=None) -> dict:
    """Fly N flights; returns per-flight metrics as arrays (N,)."""
    from dataclasses import replace as _replace

    from sitl.disturbances import DisturbanceConfig, Disturbances
    from sitl.estimator import MODELS, Estimator
    from sitl.inner_loop import InnerLoopGains, per_vehicle
    from sitl.physics import VehicleBatch
    from sitl.vehicle import load_airframe

    af = airframe or load_airframe("clover4")
    cfg = with_airframe_drag(cfg, af)  # the drag the observer predicts with, where none was given
    n = fs.n
    rng = np.random.default_rng(seed)
    v = VehicleBatch(af, n, physics_hz, seed=seed, mass_scale=fs.mass_scale)
    if np.any(fs.inner_attitude_scale != 1.0) or np.any(fs.inner_rate_scale != 1.0):
        v.gains = per_vehicle(InnerLoopGains(), fs.inner_attitude_scale, fs.inner_rate_scale)
    true_hover = np.array([af.hover_throttle(m) for m in fs.mass_scale])
    # PX4 maps normalized thrust to motor command linearly; the vehicle's true hover is where the
    # thrust curve gives m g. The controller only knows its (possibly wrong) belief of it, which
    # the flight core's estimator refines in flight.
    believed = np.clip(true_hover * (1.0 + fs.hover_error), HTE.HOVER_MIN, HTE.HOVER_MAX)
    ctrl = _controller(cfg, controller, fs, believed)
    dt = 1.0 / cfg.rate_hz
    est_model = MODELS["px4-sih"]
    est = Estimator(_replace(est_model, delay_s=0.0), dt, seed=seed, n=n, scale=fs.estimator_scale) \
        if np.any(fs.estimator_scale > 0) else None
    start = traj.sample(0.0).pos_m
    # On the trajectory as far as its estimate can tell, as a vehicle that has been flying it: the
    # truth is off by the estimator's slow error (stationary from the start), not the estimate.
    true_start = start - (est.slow_error_m if est is not None else 0.0)
    v.state[:, 0:3] = true_start
    v.state[:, 13:17] = true_hover[:, None]  # motors spinning at hover: the flight starts airborne
    v.armed[:] = 1.0
    v.thrust_sp[:] = true_hover
    fleet = Fleet(ctrl, start, dt)
    ticks = int(round(duration_s / dt))
    # Seeded streams of their own (the wind, the estimate), each drawn only where it is used, so a
    # campaign without them flies as it did before they existed.
    windy = bool(np.any(fs.wind_ned_mps != 0) or np.any(fs.wind_gust_std_mps > 0))
    wind = Disturbances(DisturbanceConfig(wind_ned_mps=fs.wind_ned_mps, gust_std_mps=fs.wind_gust_std_mps,
                                          gust_time_constant_s=fs.wind_gust_tau_s), n, seed=[seed, 0x3D1]) \
        if windy else None
    no_error = np.zeros((n, 3))
    known = np.rint(fs.latency_s / dt).astype(np.int64)  # the part of the pose's age in its stamp
    unknown = np.rint((fs.link_delay_s + fs.estimator_scale * est_model.delay_s) / dt).astype(np.int64)
    delay = known + unknown
    hist_len = int(max(math.ceil(0.5 / dt), delay.max())) + 2
    hist = np.repeat(np.broadcast_to(true_start, (n, 3))[None], hist_len, axis=0)  # (H, N, 3) true positions
    link = np.rint(fs.link_delay_s / dt).astype(np.int64)
    linked = bool(np.any(link > 0))
    link_len = int(link.max()) + 1
    link_ring = np.zeros((link_len, n, 9))
    link_ring[:, :, 0] = 1.0  # level, at hover, before the first tick
    link_ring[:, :, 4] = 1.0
    link_ring[:, :, 8] = true_hover
    att_seen, q_got, thrust_got = np.empty((n, 4)), np.empty((n, 4)), np.empty(n)
    period = 1.0 / fs.pose_rate_hz
    next_pose = np.zeros(n)
    meas, meas_t, due = np.repeat(start[None], n, axis=0), np.zeros(n), np.zeros(n, dtype=np.bool_)
    gust = np.zeros((n, 3))
    gust_a = np.exp(-dt / fs.gust_tau_s)
    gust_b = fs.gust_std_mps2 * np.sqrt(1 - gust_a ** 2)
    dist_amp = np.ascontiguousarray(fs.dist_amp_mps2, dtype=float)
    thrust = true_hover.copy()
    err_sq, given_sq, err_max, tv, settle = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
    last_u = np.zeros((n, 3))
    crashed = np.zeros(n, dtype=bool)
    yaw = np.zeros(n)
    samples = traj.sample(np.arange(1, ticks + 1) * dt)  # the whole reference at once
    ref_pos, ref_vel, ref_acc = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    ref = Reference(ref_pos, ref_vel, ref_acc)
    first_scored = int(math.ceil(METRIC_FROM_S / dt - 1e-9)) - 1  # the first tick ending at or after it
    head = 0
    physics_steps = 0
    # The scored ticks' roll and pitch setpoints and horizontal u (what the node logs), for the
    # oscillation figures over all flights at once after the flight: (K, N, .), filled in place.
    scored_ticks = max(ticks - max(first_scored, 0), 0)  # none for a flight shorter than the warm-up (a compile run)
    rp_sp = np.empty((scored_ticks, n, 2))
    u_xy = np.empty((scored_ticks, n, 2))
    calm = np.zeros((n, 3))  # no flight has gusts: no draws for them
    gusty = bool(np.any(gust_b > 0))
    # No white noise on any pose: no draws for it either, unless the gusts share the stream (their
    # draws must stay where they were); 3,000 normals a tick are 5-7 % of a tick at N = 1000.
    noisy = gusty or bool(np.any(fs.noise_m != 0))
    for k in range(ticks):
        _sense(k, dt, gust, gust_a, gust_b, rng.standard_normal((n, 3)) if gusty else calm, dist_amp,
               fs.dist_omega_rad_s, fs.dist_phase_rad, v.extra_acc)
        if wind is not None:  # the wind over this tick, through the airframe's drag
            wind.advance(k * dt, dt)
            v.disturbances.wind[:] = wind.wind
        # physics up to t + dt: as many steps of the vehicle's own rate as fit
        due_steps = int(math.ceil((k + 1) * dt / v.dt_s - 1e-9))
        v.step(due_steps - physics_steps)
        physics_steps = due_steps
        head = (head + 1) % hist_len  # a ring: hist[(head - d) % H] is the position d ticks ago
        if est is not None:
            est.step((k + 1) * dt)
            est_err = est.errors()[0]
        else:
            est_err = no_error
        _poses(k, dt, head, v.state, hist, delay, known, next_pose, period, fs.noise_m,
               rng.standard_normal((n, 3)) if noisy else calm, est_err, meas_t, meas, due)
        fleet.measure(meas_t, meas, due)
        ref_pos[:] = samples.pos_m[k]
        ref_vel[:] = samples.vel_mps[k]
        ref_acc[:] = samples.acc_mps2[k]
        if linked:
            _link_attitude(k % link_len, link_ring, link, v.state[:, 6:10], att_seen)
        out = fleet.control((k + 1) * dt, ref, yaw, att_seen if linked else v.state[:, 6:10], crashed=crashed)
        crashed |= ~out.finite
        if k >= first_scored:
            rp_sp[k - first_scored] = out.control.setpoint.rpy_rad[:, :2]
            u_xy[k - first_scored] = out.u_applied_mps2[:, :2]
        if linked:
            _link_setpoint(k % link_len, link_ring, link, out.q, out.thrust, q_got, thrust_got)
        _score(k, dt, k >= first_scored, v.state, est_err, samples.pos_m[k], out.control.u_cmd_mps2, last_u,
               q_got if linked else out.q, thrust_got if linked else out.thrust, v.q_sp, v.thrust_sp, thrust,
               err_sq, given_sq, err_max, tv, settle, crashed, CRASH_M, SETTLED_M)
    span = max(duration_s - METRIC_FROM_S, dt)
    counted = max(ticks - first_scored, 1)
    rms = np.sqrt(err_sq / counted)
    rms_given = np.sqrt(given_sq / counted)
    with np.errstate(invalid="ignore", over="ignore"):  # a crashed flight's inf/NaN stays in its own row
        osc = oscillation_summary(rp_sp[:, :, 0].T, rp_sp[:, :, 1].T, u_xy.transpose(1, 2, 0), dt)
    return {"rms_error_m": np.where(crashed, np.inf, rms), "rms_given_m": np.where(crashed, np.inf, rms_given),
            "max_error_m": np.where(crashed, np.inf, err_max),
            "settling_time_s": np.where(settle >= duration_s - dt, np.inf, settle),
            "control_tv_per_s": tv / span, "crashed": crashed,
            # a crashed flight's oscillation figures say nothing (NaN), as its RMS is inf
            "tilt_sp_p95_deg": np.where(crashed, np.nan, osc["tilt_sp_p95_deg"]),
            "peak_hz": np.where(crashed, np.nan, osc["peak_hz"]),
            "peak_ratio": np.where(crashed, np.nan, osc["peak_ratio"])}
