"""`clover-stsmc plot LOG`: the paper-style figures of a flight, from its CSV log; or, from PX4's ULog,
position against its setpoint, attitude against its setpoint and the estimate against the truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import UserError
from .node.log import read_log


# An install without them (pip --no-deps beside Debian's packages, docs/howto/install-on-the-pi.md) still flies.
PLOTS_MISSING = ("{what} need matplotlib and Pillow, not installed here: pip install matplotlib pillow "
                 "(Debian: sudo apt install python3-matplotlib python3-pil)")


def require_plots(what: str = "figures"):
    """Fail now, in one line, when matplotlib is missing: before a flight or a simulation whose
    figures would otherwise fail at its end."""
    import importlib.util

    for module in ("matplotlib", "PIL"):
        try:
            found = importlib.util.find_spec(module) is not None
        except (ImportError, ValueError):
            found = False
        if not found:
            raise UserError(PLOTS_MISSING.format(what=what))


def new_figure(**kw):
    """A matplotlib Figure of its own, outside pyplot: nothing process-wide (no backend chosen, no
    figure registry to close), and savefig picks the renderer by the file's suffix."""
    try:
        from matplotlib.figure import Figure
    except ImportError:
        raise UserError(PLOTS_MISSING.format(what="figures"))
    return Figure(**kw)


def subplots(nrows: int = 1, ncols: int = 1, figsize=None, **kw):
    """pyplot.subplots on a figure of its own."""
    fig = new_figure(figsize=figsize)
    return fig, fig.subplots(nrows, ncols, **kw)


def _num(cols, name):
    out = []
    for v in cols.get(name, []):
        try:
            out.append(float(v))
        except ValueError:
            out.append(np.nan)
    return np.asarray(out)


def _out_dir(out_dir) -> Path:
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"cannot write figures to {out} ({exc.strerror}); choose another --out")
    return out


def plot_log(log_path, out_dir) -> list[Path]:
    from .ulog import is_ulog

    if is_ulog(log_path):
        return plot_ulog(log_path, out_dir)
    cols = read_log(log_path)
    t = _num(cols, "t_s")
    if len(t) < 2:
        raise UserError(f"{log_path}: the flight log has fewer than two rows to plot")
    out = _out_dir(out_dir)
    state = np.asarray(cols.get("state", [""] * len(t)))
    flying = np.isin(state, ["TAKEOFF", "FLY", "LANDING", "HANDOVER"])
    t0 = t[0]
    tt = t - t0
    paths = []
    names = ("north x", "east y", "down z")

    fig, axs = subplots(3, 1, figsize=(9, 7), sharex=True)
    for k, a in enumerate("xyz"):
        ref, meas, est = _num(cols, f"ref_{a}_m"), _num(cols, f"meas_{a}_m"), _num(cols, f"est_{a}_m")
        axs[k].plot(tt, np.where(flying, ref, np.nan), "-", lw=1.5, label="reference")
        axs[k].plot(tt, meas, ".", ms=1.5, label="measured")
        axs[k].plot(tt, np.where(flying, est, np.nan), "--", lw=1.0, label="HOSMO estimate")
        axs[k].set_ylabel(f"{names[k]} [m]")
        axs[k].grid(alpha=0.3)
    axs[0].legend(loc="upper right")
    axs[0].set_title("Position tracking")
    axs[-1].set_xlabel("time [s]")
    fig.tight_layout()
    paths.append(out / "tracking.png")
    fig.savefig(paths[-1], dpi=110)

    fig = new_figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    m = flying
    ax.plot(_num(cols, "ref_x_m")[m], _num(cols, "ref_y_m")[m], -_num(cols, "ref_z_m")[m], "-", label="reference")
    # the measured position is logged only on ticks that bring a pose: a line through the others breaks at each gap
    mx, my, mz = (_num(cols, f"meas_{a}_m") for a in "xyz")
    m = flying & np.isfinite(mx) & np.isfinite(my) & np.isfinite(mz)
    ax.plot(mx[m], my[m], -mz[m], "--", label="flown")
    ax.set_xlabel("north [m]")
    ax.set_ylabel("east [m]")
    ax.set_zlabel("altitude [m]")
    ax.legend()
    fig.tight_layout()
    paths.append(out / "trajectory_3d.png")
    fig.savefig(paths[-1], dpi=110)

    fig, axs = subplots(3, 1, figsize=(9, 7), sharex=True)
    for k, a in enumerate("xyz"):
        axs[k].plot(tt, np.where(flying, _num(cols, f"dist_{a}_mps2"), np.nan), lw=1.0)
        axs[k].set_ylabel(f"ξ̂ {a} [m/s²]")
        axs[k].grid(alpha=0.3)
    axs[0].set_title("Lumped disturbance estimated by the HOSMO")
    axs[-1].set_xlabel("time [s]")
    fig.tight_layout()
    paths.append(out / "disturbance.png")
    fig.savefig(paths[-1], dpi=110)

    fig, axs = subplots(4, 1, figsize=(9, 8), sharex=True)
    for k, a in enumerate("xyz"):
        axs[k].plot(tt, np.where(flying, _num(cols, f"u_{a}_mps2"), np.nan), lw=0.8, label="u applied")
        axs[k].plot(tt, np.where(flying, _num(cols, f"s_{a}"), np.nan), lw=0.8, label="s")
        axs[k].set_ylabel(a)
        axs[k].grid(alpha=0.3)
    axs[0].legend(loc="upper right")
    axs[0].set_title("Virtual control and sliding variable")
    axs[3].plot(tt, _num(cols, "thrust_sp"), lw=0.8)
    axs[3].set_ylabel("thrust")
    axs[3].set_xlabel("time [s]")
    fig.tight_layout()
    paths.append(out / "control.png")
    fig.savefig(paths[-1], dpi=110)
    return paths


def _airborne_spans(ax, t, air):
    """Shade where PX4 counted the vehicle airborne: the stretch the figures' statistics are taken on."""
    edges = np.flatnonzero(np.diff(np.r_[0, air.astype(int), 0]))
    for a, b in zip(edges[::2], edges[1::2]):
        ax.axvspan(t[a], t[b - 1], color="0.92", zorder=0)


def plot_ulog(path, out_dir) -> list[Path]:
    """position.png (estimate, setpoint where the log has one, truth where it has one), attitude.png
    (the thrust axis's lean, attitude against setpoint) and, with ground truth, estimate_vs_truth.png."""
    from . import ulog as U

    log = U.load(path, required=(U.POSITION, U.ATTITUDE, U.ATTITUDE_SP))
    out = _out_dir(out_dir)
    t0 = U.sample_time(log[U.POSITION])[0]
    t, p, v, pt, vt, air = U.position_series(log)
    tt = t - t0
    paths = []
    names = ("north x", "east y", "down z")

    fig, axs = subplots(3, 1, figsize=(10, 7), sharex=True)
    sp = log.get(U.POSITION_SP)
    for k, a in enumerate("xyz"):
        _airborne_spans(axs[k], tt, air)
        if sp is not None:
            ts = U.sample_time(sp) - t0
            axs[k].plot(ts, np.asarray(sp[a], float), "-", lw=1.5, label="setpoint")
        axs[k].plot(tt, p[k], "-", lw=1.0, label="estimate")
        if pt is not None:
            axs[k].plot(tt, pt[k], "--", lw=1.0, label="truth")
        axs[k].set_ylabel(f"{names[k]} [m]")
        axs[k].grid(alpha=0.3)
    axs[0].legend(loc="upper right")
    axs[0].set_title("Position (vehicle_local_position" + (", its setpoint" if sp is not None else "")
                     + (", ground truth" if pt is not None else "") + "); shaded: airborne")
    axs[-1].set_xlabel("time since the log's start [s]")
    fig.tight_layout()
    paths.append(out / "position.png")
    fig.savefig(paths[-1], dpi=110)

    at, asp = log[U.ATTITUDE], log[U.ATTITUDE_SP]
    truth = log.get(U.ATTITUDE_TRUTH)
    fig, axs = subplots(2, 1, figsize=(10, 6), sharex=True)
    lean = U.tilt_rad(at)
    lean_sp = U.tilt_rad(asp, "q_d")
    lean_truth = U.tilt_rad(truth) if truth is not None else None
    for k, name in enumerate(("north", "east")):
        _airborne_spans(axs[k], tt, air)
        axs[k].plot(U.sample_time(asp) - t0, np.degrees(lean_sp[k]), "-", lw=1.2, label="setpoint")
        axs[k].plot(U.sample_time(at) - t0, np.degrees(lean[k]), "-", lw=0.8, label="attitude (estimate)")
        if lean_truth is not None:
            axs[k].plot(U.sample_time(truth) - t0, np.degrees(lean_truth[k]), "--", lw=0.8, label="attitude (truth)")
        axs[k].set_ylabel(f"lean {name} [°]")
        axs[k].grid(alpha=0.3)
    axs[0].legend(loc="upper right")
    axs[0].set_title("Attitude against its setpoint: the thrust axis's lean; shaded: airborne")
    axs[-1].set_xlabel("time since the log's start [s]")
    fig.tight_layout()
    paths.append(out / "attitude.png")
    fig.savefig(paths[-1], dpi=110)

    if pt is not None:
        dt = float(t[1] - t[0])
        dp = np.stack([U.derivative(a, dt) for a in p])
        fig, axs = subplots(3, 1, figsize=(10, 8), sharex=True)
        m = np.where(air, 1.0, np.nan)
        for k, a in enumerate("xyz"):
            axs[0].plot(tt, m * (p[k] - pt[k]), lw=0.8, label=a)
            axs[1].plot(tt, m * (v[k] - vt[k]), lw=0.8, label=a)
            axs[2].plot(tt, m * (v[k] - dp[k]), lw=0.8, label=a)
        for ax, label in zip(axs, ("position − truth [m]", "velocity − truth [m/s]", "velocity − d(position)/dt [m/s]")):
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
        axs[0].legend(loc="upper right")
        axs[0].set_title("The estimate against the truth, airborne (d/dt: a 1 s local quadratic fit)")
        axs[-1].set_xlabel("time since the log's start [s]")
        fig.tight_layout()
        paths.append(out / "estimate_vs_truth.png")
        fig.savefig(paths[-1], dpi=110)
    return paths
