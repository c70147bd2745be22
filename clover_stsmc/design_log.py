"""`clover-stsmc design --log FLIGHT.csv`: the inner loop and the position noise identified from a
flight's own log, and the super-twisting law designed for them.

From the FLY rows: the inner loop is fitted on the attitude PX4 reported (roll_rad, pitch_rad)
against the node's own setpoints (roll_sp_rad, pitch_sp_rad), first order plus delay and second
order (control/design.py fit_inner_loop); the position noise from the observer's innovations
(the pose minus the estimate on the rows a pose arrived; position_noise_from_innovations). Then
the lead is the first-order fit's time constant plus its delay, and C the largest whose predicted
oscillation of u (describing functions with the noise in, design.predict_chatter) stays under the
bound; the prediction for the gains that flew is printed beside the oscillation the log shows.

`design --ulog FLIGHT.ulg` does the same from PX4's own log (ulog.py): the inner loop on PX4's
attitude against its attitude setpoint, the noise from the estimate (against the simulator's
ground truth when the log has it), and the estimator's errors beside it.

The shell is here (read the log, print); the arithmetic is design.py's.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .control import adaptation as ADAPT
from .control import design as D
from .errors import UserError
from .oscillation import band_rms

SKIP_S = 3.0  # the climb's first seconds, as the flight summary's oscillation figures
FIT_DT_S = 0.01
NEEDED = ("roll_sp_rad", "pitch_sp_rad", "roll_rad", "pitch_rad", "u_x_mps2", "u_y_mps2")


@dataclass(frozen=True)
class LogDesign:
    first_order: D.LagFit
    second_order: D.LagFit
    noise: D.NoiseModel
    lead_s: float
    flown: D.AxisGains
    flown_prediction: D.ChatterPrediction
    design: D.Design
    measured_band_mps2: float  # u's 0.5-3 Hz RMS per horizontal axis in the log
    duration_s: float
    drag_per_s: tuple | None = None  # (x, y) the airframe's linear drag per unit mass, fitted; None: no columns


def _series(cols: dict, name: str, idx) -> np.ndarray:
    out = np.full(len(idx), np.nan)
    col = cols[name]
    for i, k in enumerate(idx):
        v = col[k]
        if v not in ("", None):
            out[i] = float(v)
    return out


def design_from_columns(cols: dict, flown: D.AxisGains, *, u_std_bound_mps2: float = 0.5,
                        eps_per_white: float = 0.0, eps_estimate_min: float = 0.0) -> LogDesign:
    """read_log's columns of a flight -> the identification and the design (pure). eps_per_white:
    the configuration's `eps_per_white_noise` on x, y, so that the prediction is of the observer's
    layer as it flew (control/adaptation.py widens it on a noisy pose), not of the configured eps;
    eps_estimate_min: the layer's floor when the flight flew on an estimator's pose (flown_eps_floor)."""
    missing = [c for c in NEEDED if c not in cols]
    if missing:
        raise UserError(f"the log has no {', '.join(missing)} column(s): it was written before the node logged "
                        "the attitude PX4 reports; fly again with this version")
    fly = [k for k, s in enumerate(cols["state"]) if s == "FLY"]
    if not fly:
        raise UserError("the log has no FLY rows: nothing was flown to identify from")
    t_all = _series(cols, "t_s", fly)
    idx = [k for k, t in zip(fly, t_all) if t >= t_all[0] + SKIP_S]
    t = _series(cols, "t_s", idx)
    if t.size < 200 or t[-1] - t[0] < 5.0:
        raise UserError(f"the flight is too short to identify from ({t[-1] - t[0] if t.size else 0:.1f} s of FLY "
                        f"after the first {SKIP_S:g} s; 5 s at least, 20 s or more is better)")
    grid = np.arange(t[0], t[-1], FIT_DT_S)

    def uniform(name):
        y = _series(cols, name, idx)
        ok = np.isfinite(y)
        return np.interp(grid, t[ok], y[ok])
    sp = np.concatenate([uniform("roll_sp_rad"), uniform("pitch_sp_rad")])
    att = np.concatenate([uniform("roll_rad"), uniform("pitch_rad")])
    tt = np.arange(sp.size) * FIT_DT_S  # roll then pitch as one series: one model for both
    delays = np.arange(0.0, 0.201, 0.01)  # the telemetry's age and the tick are in it: up to 0.2 s
    first = D.fit_inner_loop(tt, sp, att, delays_s=delays)
    second = D.fit_inner_loop(tt, sp, att, second_order=True, delays_s=delays)
    # innovations: the pose minus the estimate on the ticks a pose arrived (meas_* is blank between)
    innov, dts = [], []
    for a in ("x", "y"):
        m, e = _series(cols, f"meas_{a}_m", idx), _series(cols, f"est_{a}_m", idx)
        ok = np.isfinite(m) & np.isfinite(e)
        if ok.sum() >= 10:
            innov.append((m - e)[ok])
            dts.append(float(np.median(np.diff(t[ok]))))
    if not innov:
        raise UserError("the log has no poses in FLY to take the noise from")
    per_axis = [D.position_noise_from_innovations(e, dt) for e, dt in zip(innov, dts)]
    noise = D.NoiseModel(white_std_m=float(np.mean([n.white_std_m for n in per_axis])),
                         slow_std_m=float(np.mean([n.slow_std_m for n in per_axis])),
                         pose_rate_hz=1.0 / float(np.mean(dts)), slow_order=2)
    lead, flown, flown_pred, des = _design_for(first, second, noise, flown, u_std_bound_mps2, eps_per_white,
                                               eps_estimate_min)
    u = np.stack([_series(cols, "u_x_mps2", idx), _series(cols, "u_y_mps2", idx)])
    u = u[:, np.all(np.isfinite(u), axis=0)]
    dt = float(np.median(np.diff(t)))
    measured = float(np.mean(band_rms(u, dt)))
    return LogDesign(first, second, noise, lead, flown, flown_pred, des, measured, float(t[-1] - t[0]),
                     _fit_drag(cols, idx))


def _design_for(first: D.LagFit, second: D.LagFit, noise: D.NoiseModel, flown: D.AxisGains,
                u_std_bound_mps2: float, eps_per_white: float, eps_estimate_min: float = 0.0):
    """(lead, the flown gains with their layer as it flew, their prediction, the design) for an
    identified loop and noise: the lead is the first-order fit's tau plus its delay, the lag the
    better-fitting model."""
    lead = first.model.tau_s + first.model.delay_s
    lag = second.model if second.r2 >= first.r2 else first.model
    # The design keeps the configured layer (design_gains: eps at the discretization floor). The
    # model's noise is the published position's white part, not the slow motion of the estimate
    # that sets most of the tilt on PX4's EKF2 (docs/notes/control-lag.md): with the widened layer in it,
    # it would pass C 1.4 on the dirty dry run, where C 1 already costs 1.54x the PID's tilt.
    base = replace(flown, lead_s=lead)
    estimate = eps_estimate_min > 0.0
    eps = max(float(flown.eps_m), ADAPT.noise_sized_eps(eps_per_white, noise.white_std_m, estimate), eps_estimate_min)
    flown = replace(flown, eps_m=eps)
    flown_pred = D.predict_chatter(flown, lag, noise)
    des = D.design_gains(lag, noise, u_std_bound_mps2=u_std_bound_mps2, c1=float(flown.c1), lead_s=lead,
                         base=base)
    return lead, flown, flown_pred, des


def _fit_drag(cols: dict, idx) -> tuple | None:
    """The disturbance the law cancelled (the observer's state plus any drag modelled: the log's
    dist_*) regressed on the estimated velocity, with an intercept (a mean wind): its slope is -D.
    What else moves the disturbance (gusts, a sinusoid at another frequency than the flight's
    velocity) is uncorrelated with the velocity over a flight and averages out of the slope."""
    out = []
    for a in ("x", "y"):
        if f"dist_{a}_mps2" not in cols or f"est_v{a}_mps" not in cols:
            return None
        d, v = _series(cols, f"dist_{a}_mps2", idx), _series(cols, f"est_v{a}_mps", idx)
        ok = np.isfinite(d) & np.isfinite(v)
        if ok.sum() < 200 or np.std(v[ok]) < 0.05:  # a hover: no velocity to fit a drag on
            return None
        vv = v[ok] - v[ok].mean()
        out.append(max(0.0, -float(np.dot(vv, d[ok] - d[ok].mean()) / np.dot(vv, vv))))
    return tuple(out)


def flown_eps_per_white(cfg) -> float:
    """x's `eps_per_white_noise` when the observer's channel is sat() (a sign() has no layer)."""
    return float(cfg.control.eps_per_white_noise[0]) if cfg.control.smoothing == "sat" else 0.0


def flown_eps_floor(cfg) -> float:
    """x's `estimate_eps_min_m` when the node flew on PX4's published position (pose: mavlink) with
    a sat() channel and the layer adapting (control/adaptation.py): it never went below it there."""
    from .config import adaptation_ceilings

    adapting = adaptation_ceilings(cfg.control) is not None
    on_estimate = cfg.node.pose == "mavlink" and cfg.control.smoothing == "sat" and adapting
    return float(cfg.control.estimate_eps_min_m[0]) if on_estimate else 0.0


def flown_axis_gains(cfg) -> D.AxisGains:
    """The x axis of the configuration's STSMC as design.AxisGains (what flew, if the log is this config's)."""
    from .config import observer_gains, stsmc_gains
    og, sg = observer_gains(cfg.control), stsmc_gains(cfg.control)
    return D.AxisGains(float(sg.c1[0, 0]), float(sg.k1[0, 0]), float(sg.k2[0, 0]), float(og.lambda1[0, 0]),
                       float(og.lambda2[0, 0]), float(og.lambda3[0, 0]), float(og.eps_m[0, 0]),
                       float(sg.boundary_m_s[0, 0]), lead_s=float(sg.lead_s[0, 0]))


def report(d: LogDesign, cfg=None) -> list[str]:
    """The design as printed; cfg (default: the shipped configuration) gives z's lead and C as flown."""
    from .config import Config
    ctl = (cfg or Config()).control
    f1, f2, nz = d.first_order.model, d.second_order.model, d.noise
    t63, _, over = f2.step_figures()
    lines = [
        f"inner loop (attitude PX4 reports against the node's setpoints, {d.duration_s:.0f} s of FLY):",
        f"  first order + delay: tau {f1.tau_s:.3f} s, delay {f1.delay_s:.3f} s (R^2 {d.first_order.r2:.3f})",
        f"  second order + delay: t63 {t63:.3f} s, overshoot {100 * over:.1f} %, delay {f2.delay_s:.3f} s "
        f"(R^2 {d.second_order.r2:.3f})",
        f"position noise (observer innovations): white {1000 * nz.white_std_m:.1f} mm at {nz.pose_rate_hz:.0f} Hz, "
        f"slow part >= {100 * nz.slow_std_m:.1f} cm",
        f"flown (x, y): k1 {d.flown.k1:.2f}, k2 {d.flown.k2:.2f}, lead {d.flown.lead_s:.2f} s: predicted u "
        f"{d.flown_prediction.u_std_mps2:.2f} m/s^2 per axis, measured {d.measured_band_mps2:.2f} (0.5-3 Hz RMS)",
    ] + _design_lines(d, ctl)
    if d.drag_per_s is not None:
        dx, dy = d.drag_per_s
        lines.insert(-4, f"drag (the disturbance cancelled against the velocity): {dx:.2f}, {dy:.2f} 1/s on x, y")
        lines.append(f"    drag_per_s: [{dx:.2f}, {dy:.2f}, 0.0]")
    return lines


def _design_lines(d: LogDesign, ctl) -> list[str]:
    """The designed gains and the configuration lines to paste (z's lead and C as configured)."""
    z_lead = float(ctl.inner_loop_lead_s[2])
    z_C = float((ctl.sta_rate_bound_mps3 or ctl.disturbance_rate_bound_mps3)[2])
    des = d.design
    return [
        f"designed: lead {d.lead_s:.2f} s, C {des.sta_rate_bound_mps3:.2f} m/s^3 (k1 {float(des.gains.k1):.2f}, "
        f"k2 {float(des.gains.k2):.2f}): predicted u {des.prediction.u_std_mps2:.2f} m/s^2 per axis"
        + ("" if des.feasible else " (no C meets the bound: the noise alone exceeds it)"),
        "in the configuration (x, y designed; z as flown):",
        "  control:",
        f"    inner_loop_lead_s: [{d.lead_s:.2f}, {d.lead_s:.2f}, {z_lead:g}]",
        f"    sta_rate_bound_mps3: [{des.sta_rate_bound_mps3:.2f}, {des.sta_rate_bound_mps3:.2f}, {z_C:g}]",
    ]


def main(log_path, config_path=None, u_std_bound_mps2: float = 0.5) -> int:
    from .config import load_config
    from .node.log import read_log
    cfg = load_config(config_path)
    d = design_from_columns(read_log(log_path), flown_axis_gains(cfg), u_std_bound_mps2=u_std_bound_mps2,
                            eps_per_white=flown_eps_per_white(cfg), eps_estimate_min=flown_eps_floor(cfg))
    print("\n".join(report(d, cfg)))
    return 0


# ------------------------------------------------------------------------------ from PX4's ULog
@dataclass(frozen=True)
class ULogDesign:
    """design --ulog: the same identification and design as --log's (its measured oscillation is the
    attitude setpoint's, g tan(lean), whoever flew), and what only PX4's log shows."""

    log: LogDesign
    estimator: object  # ulog.EstimatorStats
    steps: object  # ulog.StepFigures, or None: no step in the setpoint
    dropped_s: float  # seconds per axis the fit left out (the attitude not following its setpoint)
    by_attitude_client: bool | None  # the node (attitude setpoints) flew; None: the log does not say


def design_from_ulog(log: dict, flown: D.AxisGains, *, u_std_bound_mps2: float = 0.5,
                     eps_per_white: float = 0.0, eps_estimate_min: float = 0.0) -> ULogDesign:
    """ulog.load's topics -> the identification and the design. The design's noise is the
    horizontal axes' mean: with ground truth the estimate's error itself, its slow part whole;
    without, what a 1 s quadratic does not follow, as --log's innovations a lower bound."""
    from . import ulog as U

    est = U.estimator_stats(log)
    data = U.inner_loop_data(log)
    fit = U.fit_inner_loop(data)
    noise = D.NoiseModel(white_std_m=float(np.mean(est.white_m[:2])), slow_std_m=float(np.mean(est.slow_m[:2])),
                         pose_rate_hz=1.0 / U.POSITION_DT_S, slow_order=2)
    lead, flown, flown_pred, des = _design_for(fit.first_order, fit.second_order, noise, flown, u_std_bound_mps2,
                                               eps_per_white, eps_estimate_min)
    use = np.flatnonzero(data.use)
    u = U.setpoint_acceleration(data)[:, use[0]:use[-1] + 1]
    measured = float(np.mean(band_rms(u, float(data.t[1] - data.t[0]))))
    d = LogDesign(fit.first_order, fit.second_order, noise, lead, flown, flown_pred, des, measured, fit.fitted_s)
    return ULogDesign(d, est, fit.steps, fit.dropped_s, U.flown_by_attitude_client(log))


def _axes(v, scale: float = 1.0, fmt: str = "{:.3f}") -> str:
    return " / ".join(fmt.format(scale * x) for x in v)


def report_ulog(u: ULogDesign, cfg=None) -> list[str]:
    from .config import Config
    from .ulog import POSITION_DT_S

    ctl = (cfg or Config()).control
    d, e = u.log, u.estimator
    f1, f2, nz = d.first_order.model, d.second_order.model, d.noise
    t63, t90, over = f2.step_figures()
    left = f"; {u.dropped_s:.1f} s left out where it did not follow" if u.dropped_s > 0 else ""
    lines = [
        f"inner loop (PX4's attitude against its attitude setpoint, {d.duration_s:.0f} s airborne{left}):",
        f"  first order + delay: tau {f1.tau_s:.3f} s, delay {f1.delay_s:.3f} s (R^2 {d.first_order.r2:.3f})",
        f"  second order + delay: t63 {t63:.3f} s, t90 {t90:.3f} s, overshoot {100 * over:.1f} %, "
        f"delay {f2.delay_s:.3f} s (R^2 {d.second_order.r2:.3f}; the model's step)",
        ("  no step in the setpoint: the step figures are the fitted model's" if u.steps is None else
         f"  measured at {u.steps.count} step(s) of the setpoint: t63 {u.steps.t63_s:.3f} s, t90 {u.steps.t90_s:.3f} s, "
         f"overshoot {100 * u.steps.overshoot:.1f} %"),
        f"estimator (vehicle_local_position at {1 / POSITION_DT_S:.0f} Hz, {e.duration_s:.0f} s airborne), x / y / z:",
    ]
    if e.with_truth:
        lines += [
            f"  position noise against the truth: white {_axes(e.white_m, 1000, '{:.1f}')} mm, "
            f"slow {_axes(e.slow_m, 100, '{:.1f}')} cm",
            f"  position - truth, std: {_axes(e.position_error_std_m)} m",
            f"  velocity - truth velocity, RMS: {_axes(e.velocity_error_rms_mps)} m/s",
            f"  d(position)/dt - d(truth)/dt, RMS: {_axes(e.rate_error_rms_mps)} m/s",
        ]
    else:
        lines.append(f"  position noise (what a 1 s quadratic does not follow; no ground truth in the log): white "
                     f"{_axes(e.white_m, 1000, '{:.1f}')} mm, slow part >= {_axes(e.slow_m, 100, '{:.1f}')} cm")
    lines.append(f"  velocity - d(position)/dt, RMS: {_axes(e.inconsistency_rms_mps)} m/s (d/dt: a 1 s local "
                 "quadratic fit)")
    who = {True: "an attitude client flew it (the node)", False: "PX4's position controller flew it, not this law",
           None: "who flew it the log does not say"}[u.by_attitude_client]
    lines += [
        f"position noise for the design (x, y): white {1000 * nz.white_std_m:.1f} mm at {nz.pose_rate_hz:.0f} Hz, "
        f"slow part {'' if e.with_truth else '>= '}{100 * nz.slow_std_m:.1f} cm",
        f"configured (x, y): k1 {d.flown.k1:.2f}, k2 {d.flown.k2:.2f}, lead {d.flown.lead_s:.2f} s: predicted u "
        f"{d.flown_prediction.u_std_mps2:.2f} m/s^2 per axis; the flight's setpoints {d.measured_band_mps2:.2f} "
        f"(g tan(tilt), 0.5-3 Hz RMS; {who})",
    ]
    if u.by_attitude_client and d.measured_band_mps2 > 1.5 * d.flown_prediction.u_std_mps2:
        # the model's noise is the position's; the velocity the node blends in carries errors it lacks
        lines.append(f"  the flight oscillated {d.measured_band_mps2 / max(1e-9, d.flown_prediction.u_std_mps2):.1f}x "
                     "more than predicted: take the designed C as an upper bound")
    return lines + _design_lines(d, ctl)


def main_ulog(ulog_path, config_path=None, u_std_bound_mps2: float = 0.5) -> int:
    from . import ulog as U
    from .config import load_config

    cfg = load_config(config_path)
    u = design_from_ulog(U.load(ulog_path), flown_axis_gains(cfg), u_std_bound_mps2=u_std_bound_mps2,
                         eps_per_white=flown_eps_per_white(cfg), eps_estimate_min=flown_eps_floor(cfg))
    print("\n".join(report_ulog(u, cfg)))
    return 0
