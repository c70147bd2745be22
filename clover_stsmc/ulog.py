"""PX4's own flight log (ULog, written on every arming) read for `design --ulog` and `plot`: the
inner attitude loop, the estimator's position noise and, when the log has the simulator's ground
truth, the estimate's errors against it.

Read with pyulog; an `.ulg.xz` is decompressed on the fly. Everything is resampled onto uniform
grids: the position at 50 Hz (the rate the node reads LOCAL_POSITION_NED at, so the white part
is the one the observer sees), the attitude at the fit's 100 Hz. Airborne is PX4's own word for
it: armed, and the land detector neither landed, maybe landed nor in ground contact (the ground
phases of take-off and touchdown, where the attitude cannot follow its setpoint, stay out).

Pure functions on the arrays; the shell (printing, figures) is design_log.py's and plot.py's.
"""

from __future__ import annotations

import lzma
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import UserError

POSITION = "vehicle_local_position"
ATTITUDE = "vehicle_attitude"
ATTITUDE_SP = "vehicle_attitude_setpoint"
POSITION_TRUTH = "vehicle_local_position_groundtruth"
ATTITUDE_TRUTH = "vehicle_attitude_groundtruth"
POSITION_SP = "vehicle_local_position_setpoint"
STATUS = "vehicle_status"
LAND = "vehicle_land_detected"
OFFBOARD = "offboard_control_mode"
REQUIRED = (POSITION, ATTITUDE, ATTITUDE_SP)
TOPICS = REQUIRED + (POSITION_TRUTH, ATTITUDE_TRUTH, POSITION_SP, STATUS, LAND, OFFBOARD)

ULOG_MAGIC = b"ULog\x01\x12\x35"
XZ_MAGIC = b"\xfd7zXZ\x00"
POSITION_DT_S = 0.02
FIT_DT_S = 0.01
DERIVATIVE_WINDOW_S = 1.0
SKIP_S = 3.0  # after take-off, as design --log skips the climb's first seconds
ARMED = 2  # vehicle_status.arming_state


def _open(path: Path):
    with open(path, "rb") as f:
        head = f.read(8)
    return lzma.open(path, "rb") if head.startswith(XZ_MAGIC) else open(path, "rb")


def is_ulog(path) -> bool:
    """By the file's first bytes, so that a renamed log is still recognised."""
    p = Path(path)
    if p.name.endswith((".ulg", ".ulg.xz")):
        return True
    try:
        with _open(p) as f:
            return f.read(len(ULOG_MAGIC)) == ULOG_MAGIC
    except (OSError, lzma.LZMAError, EOFError):
        return False


def load(path, topics=TOPICS, required=REQUIRED) -> dict:
    """{topic: {field: array}} of the first instance of each topic the log has; a one-line
    UserError when the file is not a ULog, is cut short, or lacks a required topic."""
    p = Path(path)
    try:
        from pyulog import ULog
    except ImportError:
        raise UserError("reading a ULog needs pyulog: pip install pyulog")
    try:
        with _open(p) as f:
            if f.read(len(ULOG_MAGIC)) != ULOG_MAGIC:
                raise UserError(f"{p}: not a ULog (PX4's .ulg, optionally .xz-compressed)")
            f.seek(0)
            log = ULog(f, list(topics))
    except OSError as exc:
        raise UserError(f"{p}: cannot read the ULog ({exc.strerror or exc})")
    except (lzma.LZMAError, EOFError):
        raise UserError(f"{p}: the .xz file is damaged or cut short")
    except UserError:
        raise
    except Exception as exc:  # pyulog's parse errors have no common base class
        raise UserError(f"{p}: not a readable ULog ({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})")
    out = {}
    for d in sorted(log.data_list, key=lambda d: d.multi_id):
        if d.name not in out and len(d.data.get("timestamp", ())) > 0:
            out[d.name] = d.data
    missing = [t for t in required if t not in out]
    if missing:
        cut = " (the log may be cut short)" if log.file_corruption else ""
        raise UserError(f"{p}: the ULog has no {', '.join(missing)}{cut}; `clover-stsmc design --ulog` needs "
                        f"{', '.join(required)}")
    return out


def sample_time(d: dict) -> np.ndarray:
    """When the value held: the sample's own time where the topic has one."""
    return np.asarray(d.get("timestamp_sample", d["timestamp"]), float) * 1e-6


def _hold(t_src, v, t):
    """The value in force at each t (sample and hold): flags and states, not to be interpolated."""
    i = np.clip(np.searchsorted(t_src, t, side="right") - 1, 0, None)
    return np.asarray(v)[i]


def tilt_rad(d: dict, prefix: str = "q") -> tuple[np.ndarray, np.ndarray]:
    """The thrust axis's lean towards north and east (rad), from a w, x, y, z quaternion (FRD body
    to NED). In the world frame rather than as roll and pitch: a setpoint whose yaw differs from
    the vehicle's (PX4's AUTO.LAND) has other Euler angles for the same thrust direction."""
    w, x, y, z = (np.asarray(d[f"{prefix}[{i}]"], float) for i in range(4))
    r02, r12, r22 = 2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)
    return np.arctan2(r02, r22), np.arctan2(r12, r22)


def derivative(x, dt_s: float, window_s: float = DERIVATIVE_WINDOW_S) -> np.ndarray:
    """d/dt of a uniform series by a local quadratic fit over window_s (NaN at the ends). On a
    symmetric window the quadratic's slope at the centre is the straight line's."""
    h = max(1, int(round(window_s / 2 / dt_s)))
    k = np.arange(-h, h + 1, dtype=float)
    out = np.full(len(x), np.nan)
    if len(x) > 2 * h:
        out[h:-h] = np.convolve(np.asarray(x, float), k[::-1] / (np.dot(k, k) * dt_s), "valid")
    return out


def smooth(x, dt_s: float, window_s: float = DERIVATIVE_WINDOW_S) -> np.ndarray:
    """The local quadratic fit's value at the centre (Savitzky-Golay, order 2), NaN at the ends."""
    h = max(1, int(round(window_s / 2 / dt_s)))
    k = np.arange(-h, h + 1, dtype=float)
    m = len(k)
    s2, s4 = np.dot(k, k), np.dot(k ** 2, k ** 2)
    w = (s4 - s2 * k ** 2) / (m * s4 - s2 * s2)
    out = np.full(len(x), np.nan)
    if len(x) > 2 * h:
        out[h:-h] = np.convolve(np.asarray(x, float), w[::-1], "valid")
    return out


def airborne(log: dict, t) -> np.ndarray:
    """Armed and off the ground by PX4's land detector, at each t. A log without the topics counts
    as airborne throughout (a hand-made or trimmed log)."""
    t = np.asarray(t, float)
    ok = np.ones(t.size, bool)
    if STATUS in log:
        st = log[STATUS]
        ok &= _hold(sample_time(st), np.asarray(st["arming_state"]) == ARMED, t)
    if LAND in log:
        ld = log[LAND]
        ground = np.zeros(len(ld["timestamp"]), bool)
        for k in ("landed", "maybe_landed", "ground_contact"):
            if k in ld:
                ground |= np.asarray(ld[k]).astype(bool)
        ok &= ~_hold(sample_time(ld), ground, t)
    return ok


def flown_by_attitude_client(log: dict) -> bool | None:
    """Whether an offboard client sent attitude setpoints (the node does; a position client lets PX4's
    own position controller fly): None when the log does not say."""
    ocm = log.get(OFFBOARD)
    if ocm is None or "attitude" not in ocm:
        return None
    att = np.asarray(ocm["attitude"]).astype(bool)
    pos = np.asarray(ocm.get("position", np.zeros_like(att))).astype(bool)
    return bool(np.mean(att & ~pos) > 0.5)


# ------------------------------------------------------------------------------- position
@dataclass(frozen=True)
class EstimatorStats:
    """Per axis x, y, z over the airborne samples; the truth's figures are None without ground truth."""

    duration_s: float
    white_m: tuple  # the position noise's white part at POSITION_DT_S (lag-1 differences)
    slow_m: tuple  # the rest of its variance: the error's slow part with truth, else a lower bound
    with_truth: bool
    position_error_std_m: tuple | None = None  # position - truth
    velocity_error_rms_mps: tuple | None = None  # velocity - the truth's velocity
    rate_error_rms_mps: tuple | None = None  # d(position)/dt - d(truth)/dt
    inconsistency_rms_mps: tuple = ()  # velocity - d(position)/dt: needs no truth


def _grid(t0, t1, dt):
    return np.arange(t0, t1, dt)


def position_series(log: dict, dt_s: float = POSITION_DT_S):
    """(t, p (3, K), v (3, K), truth p or None, truth v or None, airborne (K,)) on one uniform grid."""
    lp = log[POSITION]
    tp = sample_time(lp)
    gt = log.get(POSITION_TRUTH)
    t0, t1 = tp[0], tp[-1]
    if gt is not None:
        tg = sample_time(gt)
        t0, t1 = max(t0, tg[0]), min(t1, tg[-1])
    t = _grid(t0, t1, dt_s)
    if t.size < 2:
        raise UserError("the ULog's position and its ground truth do not overlap in time")
    p = np.stack([np.interp(t, tp, np.asarray(lp[a], float)) for a in "xyz"])
    v = np.stack([np.interp(t, tp, np.asarray(lp[f"v{a}"], float)) for a in "xyz"])
    pt = vt = None
    if gt is not None:
        pt = np.stack([np.interp(t, tg, np.asarray(gt[a], float)) for a in "xyz"])
        vt = np.stack([np.interp(t, tg, np.asarray(gt[f"v{a}"], float)) for a in "xyz"])
    return t, p, v, pt, vt, airborne(log, t)


def estimator_stats(log: dict, dt_s: float = POSITION_DT_S) -> EstimatorStats:
    t, p, v, pt, vt, air = position_series(log, dt_s)
    dp = np.stack([derivative(a, dt_s) for a in p])
    ok = air & np.all(np.isfinite(dp), axis=0)
    if ok.sum() * dt_s < 5.0:
        raise UserError(f"the ULog has {ok.sum() * dt_s:.1f} s airborne; 5 s at least are needed to "
                        "identify the estimator")

    def rms(e):
        return tuple(float(x) for x in np.sqrt(np.mean(e[:, ok] ** 2, axis=1)))
    if pt is not None:
        # the error itself: its lag-1 differences are the white part, the rest of its variance the slow
        err = p - pt
        dpt = np.stack([derivative(a, dt_s) for a in pt])
        ok &= np.all(np.isfinite(dpt), axis=0)
    else:
        # no truth: what a 1 s quadratic does not follow is noise, and its slow part a lower bound
        err = p - np.stack([smooth(a, dt_s) for a in p])
    noise = [_noise_on(err[i], ok) for i in range(3)]
    kw = {}
    if pt is not None:
        kw = dict(position_error_std_m=tuple(float(x) for x in np.std(err[:, ok], axis=1)),
                  velocity_error_rms_mps=rms(v - vt), rate_error_rms_mps=rms(dp - dpt))
    return EstimatorStats(float(ok.sum() * dt_s), tuple(n[0] for n in noise), tuple(n[1] for n in noise),
                          pt is not None,
                          inconsistency_rms_mps=rms(v - dp), **kw)


def _noise_on(e, ok):
    """(white, slow) of one axis as design.position_noise_from_innovations splits them (var(diff) =
    2 white^2, the slow part the rest of the variance), over the airborne runs: differences only within
    a run, never across a gap between two flights of one log."""
    e = np.where(ok, e, np.nan)
    d = np.diff(e)
    d, x = d[np.isfinite(d)], e[np.isfinite(e)]
    white = float(np.sqrt(np.mean(d ** 2) / 2.0)) if d.size else 0.0
    return white, (float(np.sqrt(max(0.0, np.var(x) - white ** 2))) if x.size else 0.0)


# ---------------------------------------------------------------------------- inner loop
@dataclass(frozen=True)
class StepFigures:
    count: int
    t63_s: float
    t90_s: float
    overshoot: float


@dataclass(frozen=True)
class InnerLoopData:
    t: np.ndarray  # (K,) uniform, FIT_DT_S
    setpoint_rad: np.ndarray  # (2, K) lean towards north, east: the setpoint
    attitude_rad: np.ndarray  # (2, K) the same of PX4's attitude estimate
    use: np.ndarray  # (K,) airborne, after the take-off's first seconds


def inner_loop_data(log: dict, dt_s: float = FIT_DT_S) -> InnerLoopData:
    at, sp = log[ATTITUDE], log[ATTITUDE_SP]
    if "q_d[0]" not in sp:
        raise UserError("the ULog's vehicle_attitude_setpoint has no q_d: a PX4 older than 1.9")
    ta, ts = sample_time(at), sample_time(sp)
    t = _grid(max(ta[0], ts[0]), min(ta[-1], ts[-1]), dt_s)
    if t.size < 2:
        raise UserError("the ULog's attitude and its setpoint do not overlap in time")
    air = airborne(log, t)
    if not air.any():
        raise UserError("the ULog has no airborne samples with an attitude setpoint (armed, off the ground)")
    # the minutes on the ground before arming cost the fit's time and tell nothing
    i0, i1 = np.flatnonzero(air)[[0, -1]]
    t, air = t[max(0, i0 - int(1.0 / dt_s)):i1 + 1], air[max(0, i0 - int(1.0 / dt_s)):i1 + 1]
    na, ea = tilt_rad(at)
    ns, es = tilt_rad(sp, "q_d")
    # the logger keeps the setpoint at about 20 Hz: between its samples a line, not a hold (a hold adds
    # half a sample, 25 ms, to the delay)
    s = np.stack([np.interp(t, ts, ns), np.interp(t, ts, es)])
    a = np.stack([np.interp(t, ta, na), np.interp(t, ta, ea)])
    use = air.copy()
    # the take-off's first seconds after each lift-off: the climb's transient and the integrators' wind-up
    starts = np.flatnonzero(air & ~np.r_[False, air[:-1]])
    for k in starts:
        use[k:k + int(round(SKIP_S / dt_s))] = False
    return InnerLoopData(t, s, a, use)


def _masked_fit(t, sp, att, mask, second_order: bool, delays_s, taus_s=np.geomspace(0.03, 0.6, 40),
                zetas=np.linspace(0.35, 1.0, 14), chunk: int = 1500):
    """design.fit_inner_loop's grid search, its residual taken only where mask holds: the model runs
    through the whole series (its state carries across the ground phases and the dropped seconds),
    so the kept stretches need not be joined end to end."""
    from .control import design as D

    zs = np.asarray(zetas, float) if second_order else np.array([np.nan])
    Dl, Z, TAU = (x.ravel() for x in np.meshgrid(np.asarray(delays_s, float), zs, np.asarray(taus_s, float),
                                                   indexing="ij"))
    proto = D.LagModel(0.1, 0.0, 0.7 if second_order else None)
    rms = np.empty(TAU.size)
    for c in range(0, TAU.size, chunk):
        sl = slice(c, c + chunk)
        yhat = D.simulate_lag(proto, t, sp, tau=TAU[sl], zeta=Z[sl] if second_order else None, delay=Dl[sl])
        rms[sl] = np.sqrt(np.mean((yhat[:, mask] - att[None, mask]) ** 2, axis=1))
    i = int(np.argmin(rms))
    lag = D.LagModel(float(TAU[i]), float(Dl[i]), float(Z[i]) if second_order else None)
    r = float(rms[i])
    return D.LagFit(lag, r, 1.0 - r ** 2 / max(1e-18, float(np.var(att[mask]))))


@dataclass(frozen=True)
class InnerLoopFit:
    first_order: object  # design.LagFit
    second_order: object
    fitted_s: float  # seconds of each axis in the fit
    dropped_s: float  # seconds left out where the attitude did not follow its setpoint
    steps: StepFigures | None


DELAYS_S = np.arange(0.0, 0.201, 0.01)


def fit_inner_loop(data: InnerLoopData, delays_s=DELAYS_S) -> InnerLoopFit:
    """First order plus delay and second order plus delay on both axes at once (one model for the
    two: the Clover is symmetric enough), then again without the seconds where the attitude strays
    from the first fit by more than 3x the typical second (a ground contact the land detector has not
    seen yet, an estimator reset): those are not the loop's dynamics."""
    dt = float(data.t[1] - data.t[0])
    k = data.t.size
    t2 = np.arange(2 * k) * dt
    sp, att = data.setpoint_rad.ravel(), data.attitude_rad.ravel()
    use = np.concatenate([data.use, data.use])
    use[k:k + int(round(1.0 / dt))] = False  # the east series starts from the north's end state
    if use.sum() * dt < 10.0:
        raise UserError(f"the ULog has {use.sum() * dt / 2:.1f} s airborne after the take-off's first "
                        f"{SKIP_S:g} s; 5 s at least are needed to identify the inner loop")
    if np.ptp(sp[use]) < 1e-3:
        raise UserError("the attitude setpoint does not move in flight: nothing to identify the inner loop from")
    first = _masked_fit(t2, sp, att, use, False, delays_s)
    from .control.design import simulate_lag
    resid = att - simulate_lag(first.model, t2, sp)
    win = int(round(1.0 / dt))
    keep = use.copy()
    n_win = (2 * k) // win
    w_rms = np.full(n_win, np.nan)
    for j in range(n_win):
        m = use[j * win:(j + 1) * win]
        if m.sum() > win // 2:
            w_rms[j] = np.sqrt(np.mean(resid[j * win:(j + 1) * win][m] ** 2))
    typical = np.nanmedian(w_rms)
    bad = np.flatnonzero(np.isfinite(w_rms) & (w_rms > 3.0 * typical))
    for j in bad:
        keep[j * win:(j + 1) * win] = False
    if bad.size:
        first = _masked_fit(t2, sp, att, keep, False, delays_s)
    second = _masked_fit(t2, sp, att, keep, True, delays_s)
    return InnerLoopFit(first, second, float(keep.sum() * dt / 2), float((use.sum() - keep.sum()) * dt / 2),
                        find_steps(data))


def find_steps(data: InnerLoopData, min_step_rad: float = 0.05, rise_s: float = 0.1, hold_s: float = 0.6,
               before_s: float = 0.3) -> StepFigures | None:
    """The attitude's own t63, t90 and overshoot at each step of the setpoint (a change of at least
    min_step_rad within rise_s, steady for before_s before and hold_s after: a step test in flight),
    their medians; None when the flight has none (a trajectory's setpoints are no steps)."""
    dt = float(data.t[1] - data.t[0])
    r, h, b = int(round(rise_s / dt)), int(round(hold_s / dt)), int(round(before_s / dt))
    t63, t90, over = [], [], []
    for s, a in zip(data.setpoint_rad, data.attitude_rad):
        k = b
        while k + r + h < s.size:
            jump = s[k + r] - s[k]
            if abs(jump) >= min_step_rad and data.use[k - b:k + r + h].all():
                pre, post = s[k - b:k + 1], s[k + r:k + r + h]
                tol = 0.1 * abs(jump)
                if np.ptp(pre) < tol and np.ptp(post) < tol:
                    onset = k + int(np.argmax(np.abs(s[k:k + r + 1] - s[k]) > tol))
                    a0, a1 = float(np.mean(a[k - b:k + 1])), float(np.mean(post))
                    y = (a[onset:k + r + h] - a0) / (a1 - a0)
                    if np.any(y >= 0.9):
                        t63.append(float(np.argmax(y >= 0.632)) * dt)
                        t90.append(float(np.argmax(y >= 0.9)) * dt)
                        over.append(max(0.0, float(y.max()) - 1.0))
                    k += r + h
                    continue
            k += 1
    if not t63:
        return None
    return StepFigures(len(t63), float(np.median(t63)), float(np.median(t90)), float(np.median(over)))


def setpoint_acceleration(data: InnerLoopData) -> np.ndarray:
    """(2, K) the horizontal acceleration the attitude setpoint commands, g tan(lean): the u of the law
    that flew, whichever it was."""
    from .control.design import G_MPS2

    return G_MPS2 * np.tan(data.setpoint_rad)
