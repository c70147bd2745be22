"""The flight core: what the node flies one vehicle with and a campaign N, per tick.

    core = start(ctrl, t_s, pos_ned_m)                                at the first pose
    measure(core, gains, t_s, pos_ned_m, valid, frozen, params)        a pose, with its capture stamp
    core, out = control(core, ctrl, now_s, ref, yaw, gating, attitude, dt_s, params)   the setpoint

Between them they hold everything between a pose and a setpoint that is not the state machine
or I/O: latency compensation, the resync gate, coasting, the hover-thrust estimate, the achieved
acceleration, the thrust ramp and the non-finite guard. Arrays are (N, .); the caller's state
machine says per vehicle whether it is on the ground (frozen), flying and since when it is armed.

Latency. The observer state is kept at the capture time of the last measurement (the anchor);
an estimate at any later time is the observer step from the anchor with that measurement's
innovation, held for at most two measurement intervals, then pure prediction, on the mean
acceleration applied since (a ring of the accelerations applied, one per control tick): the
estimate is corrected when a pose arrives, predicted in between, and latency is compensated by
construction.

Resync. The HOSMO converges for disturbances whose rate stays below the bound L it was tuned
for; a gust or a payload step far beyond it leaves the estimate metres behind and the
disturbance channel winds up. A measurement further than `resync_m` from its prediction
restarts the observer at it (velocity from the last two poses, unless that is faster than
RESYNC_MAX_SPEED_MPS: a step in the stream, whose velocity would be the step's; the observer's own
then), keeping the disturbance estimate.

Coasting. A pose older than `pose_coast_s` holds the integrators and the disturbance estimate;
once measurements are late (2.5 intervals) prediction uses the disturbance smoothed over 1 s,
since the instantaneous one carries the measurement noise and held for half a second is worth
centimetres.

The core updates its arrays in place and returns itself: the input ring alone is (512, N, 3),
and copying it every tick would cost more than the control law. Callers keep the returned core.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import NamedTuple

import numpy as np

from .._jit import njit
from ..geometry import thrust_acceleration
from . import adaptation as ADAPT
from . import hover_thrust as HTE
from .controller import ControlOutput, Reference
from .gains import ObserverGains
from .observer import ObserverState, hosmo_axis_predict, hosmo_axis_step

HISTORY = 512  # applied accelerations kept: 5 s at 100 Hz, longer than any pose timeout
THRUST_RAMP_S = 1.0  # thrust ramps in over this after arming: no jump off the ground
MAX_MEAS_PERIOD_S = 0.2  # a gap longer than this is a dropout, not the stream's rate
LATE_PERIODS = 2.5  # measurements this many intervals overdue are missing
RESYNC_VEL_WINDOW_S = (0.01, 0.3)  # two poses this far apart give a usable velocity
RESYNC_MAX_SPEED_MPS = 5.0  # and a faster one is the pose stream's step, not the vehicle's motion
# A committed correction holds the innovation for two intervals of the stream, and at most this:
# held two intervals of a 5 fps camera (0.4 s) it overshoots (fault matrix: 57 cm off, 22 cm with
# the 0.1 s cap). At 40 fps two intervals (0.05 s) and 0.1 s fly the same (occlusion row 5.7 cm
# either way, on a pose stream without 0.3 s holes).
COMMIT_CORRECTION_S = 0.1


class Params(NamedTuple):
    resync_m: float  # innovation beyond which the observer restarts at the measurement
    pose_coast_s: float  # pose older than this: coast, integrators held


class Gating(NamedTuple):
    """What the caller's state machine says, per vehicle (N,)."""

    frozen: np.ndarray  # bool: on the ground; the floor's reaction is no disturbance to learn
    flying: np.ndarray  # bool: the hover-thrust estimate may run
    t_armed_s: np.ndarray  # arming time (-inf: armed long ago, no ramp)


class Attitude(NamedTuple):
    q: np.ndarray  # (N, 4) the vehicle's measured attitude, w x y z
    fresh: np.ndarray  # (N,) bool: recent enough to be the attitude the thrust acts along


@dataclass
class Core:
    """The flight core's state, N vehicles."""

    anchor_t_s: np.ndarray  # (N,) capture time of the last measurement
    anchor_meas_m: np.ndarray  # (N, 3) that measurement
    prior: np.ndarray  # (3, N, 3) the observer (x1, x2, x3) at the anchor, before that measurement
    last_meas_t_s: np.ndarray  # (N,)
    meas_period_s: np.ndarray  # (N,) the pose stream's interval, smoothed
    dist_lp_mps2: np.ndarray  # (N, 3) the disturbance estimate smoothed over DIST_SMOOTH_TAU_S
    dist_lp_set: np.ndarray  # (N,) bool
    hover_thrust: np.ndarray  # (N,) the estimate the decoupling maps thrust with
    hover_t_s: np.ndarray  # (N,) last hover-thrust update (nan: not running)
    applied_t_s: np.ndarray  # (H,) ring of control times
    applied_mps2: np.ndarray  # (H, N, 3) acceleration applied from then on
    ring: np.ndarray  # (2,) int: newest slot, entries used
    resyncs: np.ndarray  # (N,) int
    gate_innov_m: np.ndarray  # (N, 3) the last measurement minus its prediction
    law: object  # the controller's own state (its observer field is replaced every tick)
    # The observer's L raised on a clean pose whose disturbance moves fast (control/adaptation.py):
    # its state and ceilings (None: the controller has no ceilings above its gains), the controller
    # whose gain blocks it last wrote, their unadapted values and the level written.
    adapt: object = None
    adapt_ceilings: object = None
    adapt_ctrl: object = None
    adapt_base: tuple = ()
    adapt_level: object = None

    @property
    def n(self) -> int:
        return self.anchor_t_s.shape[0]


class Output(NamedTuple):
    q: np.ndarray  # (N, 4) attitude setpoint
    thrust: np.ndarray  # (N,) normalized, ramped
    finite: np.ndarray  # (N,) bool: False -> do not send; hand over
    estimate: ObserverState  # at now
    u_applied_mps2: np.ndarray  # (N, 3) what the observer is told was applied from now on
    control: ControlOutput


def params(node_cfg) -> Params:
    return Params(float(node_cfg.resync_m), float(node_cfg.pose_coast_s))


def start(ctrl, t_s, pos_ned_m, meas_period_s: float = 0.05) -> Core:
    """A core for ctrl's N vehicles at their first measurements, with ctrl's hover thrust."""
    n = ctrl.n
    t = np.broadcast_to(np.asarray(t_s, dtype=float), (n,)).copy()
    p = np.ascontiguousarray(np.broadcast_to(np.asarray(pos_ned_m, dtype=float), (n, 3))).copy()
    prior = np.zeros((3, n, 3))
    prior[0] = p
    return Core(t, p.copy(), prior, t.copy(), np.full(n, float(meas_period_s)), np.zeros((n, 3)),
                np.zeros(n, dtype=np.bool_), ctrl.limits.hover_thrust.copy(), np.full(n, np.nan), np.zeros(HISTORY),
                np.zeros((HISTORY, n, 3)), np.zeros(2, dtype=np.int64), np.zeros(n, dtype=np.int64),
                np.zeros((n, 3)), ctrl.init_state(p),
                *_adaptation(ctrl, n))


def _adaptation(ctrl, n: int) -> tuple:
    """(state, ceilings) of the adaptation for ctrl, or (None, None) without ceilings above its gains."""
    c = getattr(ctrl, "ceilings", None)
    return (ADAPT.State.zeros(n), c) if c is not None and c.active else (None, None)


def _adapt_gains(core: Core, ctrl) -> None:
    """Write the adapted L and C into ctrl's gain blocks. A controller the core has not seen (the
    node's back-off builds a new one from the gains in use) gives the unadapted values anew: its
    blocks with the level last applied undone."""
    if core.adapt is None or (not core.adapt.changed and core.adapt_ctrl is ctrl):
        return
    core.adapt.changed = False
    ceil = core.adapt_ceilings
    if core.adapt_ctrl is not ctrl:
        obs, sta = ctrl._obs_gains, ctrl._gains
        base_o, base_s = obs.copy(), sta.copy()
        if core.adapt_ctrl is not None:
            ADAPT.apply_level(base_o, base_s, obs, sta, -core.adapt_level, ceil.L_ratio, ceil.C_ratio,
                              ceil.eps_base, np.zeros_like(ceil.eps_base))
        core.adapt_base, core.adapt_ctrl = (base_o, base_s), ctrl
    core.adapt_level = core.adapt.level.copy()
    ADAPT.apply_level(ctrl._obs_gains, ctrl._gains, core.adapt_base[0], core.adapt_base[1], core.adapt_level,
                      ceil.L_ratio, ceil.C_ratio, ceil.eps_base, core.adapt.eps_m)


def take_off_from(core: Core, ctrl) -> Core:
    """Before a take-off: the observer at rest at the last measurement, the law's state new, the
    hover thrust ctrl's (the autopilot's MPC_THR_HOVER), its estimate not yet running."""
    core.prior[:] = 0.0
    core.prior[0] = core.anchor_meas_m
    core.law = ctrl.init_state(core.anchor_meas_m)
    core.hover_thrust[:] = ctrl.limits.hover_thrust
    core.hover_t_s[:] = np.nan
    return core


def _anchor(core: Core) -> tuple:
    return core.anchor_t_s, core.anchor_meas_m, core.prior


def _ring(core: Core) -> tuple:
    return core.applied_t_s, core.applied_mps2, core.ring


# ---------------------------------------------------------------------------------------- kernels
# The per-vehicle helpers run without numba's reference counting (_nrt=False: they allocate
# nothing) and take their arrays one by one, not in tuples: each array a compiled call binds costs
# an atomic reference-count update on entry and one on exit, and at a dozen arrays per helper that
# was ~250 of the ~390 ns per vehicle-pose of _measure (N = 1000). The kernels the shells call
# keep their tuples and unpack them once, outside the vehicle loop.
@njit(_nrt=False)
def mean_applied(times, acc, head, count, i, t0, t1, out):
    """Vehicle i's mean applied acceleration over [t0, t1] from the ring (times (H,), acc (H, N, 3),
    newest slot head, count entries): each entry holds until the next; the oldest is taken as held
    before it. Span 0: the newest entry."""
    h = times.shape[0]
    for j in range(3):
        out[j] = 0.0
    if count == 0:
        return
    span = t1 - t0
    if span <= 0.0:
        for j in range(3):
            out[j] = acc[head, i, j]
        return
    covered, nxt, k = 0.0, math.inf, head
    for m in range(count):
        k = (head - m) % h
        s0 = max(times[k], t0)
        w = max(0.0, min(nxt, t1) - s0)
        for j in range(3):
            out[j] += w * acc[k, i, j]
        covered += w
        nxt = s0
        if times[k] <= t0:
            break
    rest = max(0.0, span - covered)
    for j in range(3):
        out[j] = (out[j] + rest * acc[k, i, j]) / span


@njit(_nrt=False)
def mean_applied2(times, acc, head, count, i, t0, t1, t2, out1, out2):
    """mean_applied over [t0, t1] into out1 and over [t0, t2] into out2 (t2 > t1) in one walk of
    the ring: the same sums in the same order as two calls, so the same bits."""
    h = times.shape[0]
    for j in range(3):
        out1[j] = 0.0
        out2[j] = 0.0
    if count == 0:
        return
    span1, span2 = t1 - t0, t2 - t0
    covered1, covered2, nxt, k = 0.0, 0.0, math.inf, head
    for m in range(count):
        k = (head - m) % h
        s0 = max(times[k], t0)
        w1 = max(0.0, min(nxt, t1) - s0)
        w2 = max(0.0, min(nxt, t2) - s0)
        for j in range(3):
            out1[j] += w1 * acc[k, i, j]
            out2[j] += w2 * acc[k, i, j]
        covered1 += w1
        covered2 += w2
        nxt = s0
        if times[k] <= t0:
            break
    rest1, rest2 = max(0.0, span1 - covered1), max(0.0, span2 - covered2)
    for j in range(3):
        out1[j] = acc[head, i, j] if span1 <= 0.0 else (out1[j] + rest1 * acc[k, i, j]) / span1
        out2[j] = acc[head, i, j] if span2 <= 0.0 else (out2[j] + rest2 * acc[k, i, j]) / span2


@njit(_nrt=False)
def estimate_row(i, t, t_a, meas, prior, times, acc, head, count, gains, max_corr_s, frozen, coast, coast_dist,
                 out, u):
    """Vehicle i's observer at t >= its anchor (t_a, meas, prior) into out (3, 3) rows x1, x2, x3,
    not committed.

    The anchor measurement's innovation is held for max_corr_s, then the observer coasts on
    prediction, with coast_dist (when `coast`) as the disturbance; `frozen` keeps the anchor's.
    u (2, 3) is scratch: an allocation per vehicle would cost as much as the observer step."""
    dt = max(0.0, t - t_a[i])
    for j in range(3):
        out[0, j], out[1, j], out[2, j] = prior[0, i, j], prior[1, i, j], prior[2, i, j]
    if dt == 0.0:
        return
    corr = min(dt, max_corr_s)
    u_corr, u_all = u[0], u[1]
    if dt > corr:  # both means in one walk of the ring
        mean_applied2(times, acc, head, count, i, t_a[i], t_a[i] + corr, t, u_corr, u_all)
    else:
        mean_applied(times, acc, head, count, i, t_a[i], t_a[i] + corr, u_corr)
    for j in range(3):
        # the modelled drag (gains row 5, 0 without one): the observer's input is u - drag v
        out[0, j], out[1, j], out[2, j] = hosmo_axis_step(
            prior[0, i, j], prior[1, i, j], prior[2, i, j], meas[i, j], u_corr[j] - gains[5, i, j] * prior[1, i, j], corr,
            gains[0, i, j], gains[1, i, j], gains[2, i, j], gains[3, i, j], gains[4, i, j])
    if dt > corr:
        for j in range(3):
            if coast:
                out[2, j] = coast_dist[i, j]
            out[0, j], out[1, j] = hosmo_axis_predict(out[0, j], out[1, j], out[2, j],
                                                      u_all[j] - gains[5, i, j] * out[1, j], dt - corr)
    if frozen:
        for j in range(3):
            out[2, j] = prior[2, i, j]


@njit(_nrt=False)
def _commit_row(i, t, pos, t_a, meas, prior, times, acc, head, count, gains, last_t, period, frozen, resync_m,
                est, u, gate_innov):
    """Vehicle i's measurement pos captured at t: gate, then correct or restart. Returns True on a resync.
    gate_innov[i] gets the measurement minus its prediction."""
    max_corr = 2.0 * period[i]
    estimate_row(i, t, t_a, meas, prior, times, acc, head, count, gains, max_corr, False, False, meas, est, u)
    for j in range(3):
        gate_innov[i, j] = pos[i, j] - est[0, j]
    innov = math.sqrt((pos[i, 0] - est[0, 0]) ** 2 + (pos[i, 1] - est[0, 1]) ** 2 + (pos[i, 2] - est[0, 2]) ** 2)
    resync = innov > resync_m and not frozen
    if resync:
        gap = t - last_t[i]
        use_poses = RESYNC_VEL_WINDOW_S[0] <= gap <= RESYNC_VEL_WINDOW_S[1]
        if use_poses:  # a step in the pose stream itself (a frame change) is no velocity
            v2 = 0.0
            for j in range(3):
                v2 += ((pos[i, j] - meas[i, j]) / gap) ** 2
            use_poses = v2 <= RESYNC_MAX_SPEED_MPS ** 2
        for j in range(3):
            prior[1, i, j] = (pos[i, j] - meas[i, j]) / gap if use_poses else est[1, j]
            prior[0, i, j], prior[2, i, j] = pos[i, j], est[2, j]
    else:
        commit_corr = min(max_corr, COMMIT_CORRECTION_S)
        if frozen or min(t - t_a[i], max_corr) != min(t - t_a[i], commit_corr):  # else the gate's
            estimate_row(i, t, t_a, meas, prior, times, acc, head, count, gains, commit_corr, frozen, False, meas,
                         est, u)
        for j in range(3):
            prior[0, i, j], prior[1, i, j], prior[2, i, j] = est[0, j], est[1, j], est[2, j]
    t_a[i] = t
    for j in range(3):
        meas[i, j] = pos[i, j]
    return resync


@njit
def _measure(t_s, pos, valid, frozen, resync_m, anchor, ring, gains, stream, smooth, resyncs, gate_innov, committed):
    last_t, period = stream
    dist_lp, dist_set = smooth
    t_a, meas, prior = anchor
    times, acc, state = ring
    head, count = state[0], state[1]  # the ring does not move while poses are committed
    est, u = np.empty((3, 3)), np.empty((2, 3))
    for i in range(t_s.shape[0]):
        t = t_s[i]
        if not valid[i] or t <= last_t[i]:
            continue
        if t > t_a[i]:
            if _commit_row(i, t, pos, t_a, meas, prior, times, acc, head, count, gains, last_t, period, frozen[i],
                           resync_m, est, u, gate_innov):
                resyncs[i] += 1
            else:
                committed[i] = True
            k = HTE.smoothing_gain(min(MAX_MEAS_PERIOD_S, t - last_t[i]), HTE.DIST_SMOOTH_TAU_S)
            for j in range(3):
                d = prior[2, i, j]
                dist_lp[i, j] = d if not dist_set[i] else dist_lp[i, j] + k * (d - dist_lp[i, j])
            dist_set[i] = True
        period[i] = 0.9 * period[i] + 0.1 * min(MAX_MEAS_PERIOD_S, t - last_t[i])
        last_t[i] = t


@njit
def _prepare(now, frozen, flying, pose_coast_s, anchor, ring, gains, stream, smooth, hover, est, innov,
             hold):
    """Hover-thrust estimate, then the observer at now and the innovation it applies, per vehicle."""
    dist_lp, dist_set = smooth
    hover_thrust, hover_t = hover
    last_t, period = stream
    t_a, meas, prior = anchor
    times, acc, state = ring
    head, count = state[0], state[1]
    out, u = np.empty((3, 3)), np.empty((2, 3))
    for i in range(frozen.shape[0]):
        age = now - last_t[i]
        coasting = age > pose_coast_s
        hold[i] = frozen[i] or coasting
        if hold[i] or not dist_set[i] or not flying[i]:
            hover_t[i] = np.nan
        elif math.isnan(hover_t[i]):
            hover_t[i] = now
        else:
            k = HTE.smoothing_gain(now - hover_t[i], HTE.HOVER_THRUST_TAU_S)
            hover_thrust[i] = HTE.hover_thrust_step(hover_thrust[i], dist_lp[i, 2], k)
            hover_t[i] = now
        max_corr = 2.0 * period[i]
        late = age > LATE_PERIODS * period[i] and dist_set[i]
        estimate_row(i, now, t_a, meas, prior, times, acc, head, count, gains, max_corr, hold[i], late, dist_lp,
                     out, u)
        correcting = now - t_a[i] < max_corr and not coasting
        for j in range(3):
            # The law cancels everything that is not the command: the disturbance state and the
            # modelled drag.
            est[0, i, j], est[1, i, j], est[2, i, j] = out[0, j], out[1, j], out[2, j] - gains[5, i, j] * out[1, j]
            innov[i, j] = meas[i, j] - prior[0, i, j] if correcting else 0.0


@njit
def _apply(now, frozen, t_armed, att_q, att_fresh, sp_q, sp_thrust, sp_u, hover, ring, thrust, u_app, finite):
    """Guard, ramp and the achieved acceleration per vehicle; the accelerations into the ring."""
    times, acc, state = ring
    h = times.shape[0]
    head = (state[0] + 1) % h
    prev = state[0]
    for i in range(frozen.shape[0]):
        ok = math.isfinite(sp_thrust[i])
        for c in range(4):
            ok = ok and math.isfinite(sp_q[i, c])
        finite[i] = ok
        ramp = min(1.0, (now - t_armed[i]) / THRUST_RAMP_S) if math.isfinite(t_armed[i]) else 1.0
        thrust[i] = sp_thrust[i] * ramp
        if frozen[i]:
            u_app[i, 0], u_app[i, 1], u_app[i, 2] = 0.0, 0.0, 0.0
        elif not ok:  # never into the observer's history; the caller hands over
            u_app[i, 0], u_app[i, 1], u_app[i, 2] = acc[prev, i, 0], acc[prev, i, 1], acc[prev, i, 2]
        elif att_fresh[i]:
            # What the vehicle accelerates with: its measured attitude's thrust axis, not the
            # setpoint's. PX4's attitude loop takes ~0.15 s to follow; fed the setpoint, the
            # observer would take that lag for a disturbance and the cancellation limit-cycle.
            u_app[i, 0], u_app[i, 1], u_app[i, 2] = thrust_acceleration(
                att_q[i, 0], att_q[i, 1], att_q[i, 2], att_q[i, 3], thrust[i], hover[i])
        else:
            u_app[i, 0], u_app[i, 1], u_app[i, 2] = sp_u[i, 0], sp_u[i, 1], sp_u[i, 2]
        for j in range(3):
            acc[head, i, j] = u_app[i, j]
    times[head] = now
    state[0] = head
    state[1] = min(state[1] + 1, h)


def _with_observer(law, obs):
    """The law's state with the observer replaced: its class called on its fields (dataclasses.replace
    looks the fields up anew every call, ~10 us a tick)."""
    names = _LAW_FIELDS.get(type(law))
    if names is None:
        names = _LAW_FIELDS[type(law)] = _later_fields(law)
    return type(law)(obs, *[getattr(law, f) for f in names])


_LAW_FIELDS: dict = {}


def _later_fields(law) -> tuple:
    names = tuple(f.name for f in fields(law))
    if names[0] != "observer":
        raise TypeError(f"{type(law).__name__}: the observer must be its first field")
    return names[1:]


def _vec(x, n: int, dtype) -> np.ndarray:
    """x as an (n,) C-contiguous writeable array of dtype: the node's (1,) arrays as they come
    (np.broadcast_to(np.asarray()) costs ~6 us a call, five calls a tick), anything else copied into
    one. Always that one array type: a read-only or strided array is another type to the kernels,
    compiled on its first call, which the warm-up would not have made."""
    if type(x) is np.ndarray and x.shape == (n,) and x.dtype == dtype and x.flags.c_contiguous and x.flags.writeable:
        return x
    return np.array(np.broadcast_to(np.asarray(x, dtype), (n,)))


# ---------------------------------------------------------------------------------------- shell
def measure(core: Core, gains: ObserverGains, t_s, pos_ned_m, valid, frozen, p: Params, raw_offset_m=None) -> Core:
    """Commit at most one measurement per vehicle: capture times (N,), positions (N, 3), valid (N,)
    bool; a stamp not newer than the vehicle's last is ignored. raw_offset_m (N, 3) or None: the pose
    as published minus pos_ned_m when the pose source filtered it (MavlinkPose's velocity blend): the
    adaptation's clean-pose test then sees the published pose's white part, not the filter's."""
    n = core.n
    committed = np.zeros(n, dtype=np.bool_)
    t_s, frozen = _vec(t_s, n, np.float64), _vec(frozen, n, np.bool_)
    _measure(t_s, np.ascontiguousarray(pos_ned_m, dtype=float), _vec(valid, n, np.bool_), frozen,
             p.resync_m, _anchor(core), _ring(core), gains.record(), (core.last_meas_t_s, core.meas_period_s),
             (core.dist_lp_mps2, core.dist_lp_set), core.resyncs, core.gate_innov_m, committed)
    if core.adapt is not None:
        # The rate of the whole disturbance the law cancels (the state plus the modelled drag): a gust
        # moves both; with the drag modelled the state alone moves less and L would rise less.
        ADAPT.step_after_measure(core.adapt, core.prior, gains.drag_per_s, core.gate_innov_m,
                                 None if raw_offset_m is None else np.ascontiguousarray(raw_offset_m, dtype=float),
                                 committed, t_s, frozen, core.adapt_ceilings)
    return core


def control(core: Core, ctrl, now_s: float, ref: Reference, yaw_rad, gating: Gating, attitude: Attitude,
            dt_s: float, p: Params) -> tuple[Core, Output]:
    """The setpoint for now; the acceleration it applies goes into the core's history."""
    n = core.n
    _adapt_gains(core, ctrl)
    frozen = _vec(gating.frozen, n, np.bool_)
    est = np.empty((3, n, 3))
    innov = np.empty((n, 3))
    hold = np.empty(n, dtype=np.bool_)
    _prepare(float(now_s), frozen, _vec(gating.flying, n, np.bool_), p.pose_coast_s,
             _anchor(core), _ring(core), ctrl.observer_gains.record(), (core.last_meas_t_s, core.meas_period_s),
             (core.dist_lp_mps2, core.dist_lp_set), (core.hover_thrust, core.hover_t_s), est, innov, hold)
    ctrl.limits.hover_thrust[:] = core.hover_thrust
    obs = ObserverState(est[0], est[1], est[2])
    law, out = ctrl.step(_with_observer(core.law, obs), obs.pos_m, ref, yaw_rad, dt_s, hold, observe=False,
                         innovation_m=innov)
    core.law = law
    sp = out.setpoint
    thrust, u_app, finite = np.empty(n), np.empty((n, 3)), np.empty(n, dtype=np.bool_)
    _apply(float(now_s), frozen, _vec(gating.t_armed_s, n, np.float64),
           np.ascontiguousarray(attitude.q, dtype=float), _vec(attitude.fresh, n, np.bool_),
           sp.q, sp.thrust, sp.u_applied_mps2, core.hover_thrust, _ring(core), thrust, u_app, finite)
    return core, Output(sp.q, thrust, finite, obs, u_app, out)


def warm_up(ctrl, dt_s: float, p: Params):
    """Every kernel of a tick, once, on a throw-away core: loading one from the cache costs
    ~150 ms on its first call and compiling it far more; neither may land in a control tick."""
    n = ctrl.n
    z = np.zeros((n, 3))
    # The throw-away core may adapt the gains (control/adaptation.py): they are put back after.
    saved = (ctrl._obs_gains.copy(), ctrl._gains.copy())
    core = start(ctrl, 0.0, z)
    gains = ctrl.observer_gains
    no, yes = np.zeros(n, dtype=np.bool_), np.ones(n, dtype=np.bool_)
    att = Attitude(np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)), yes)
    ref = Reference(z, z, z)
    for t, frozen in ((0.01, yes), (0.02, no), (0.03, no), (1.0, no)):  # ground, flight, hover estimate, coast
        measure(core, gains, t if t < 1.0 else 0.5, z + t, yes, frozen, p)
        control(core, ctrl, t, ref, np.zeros(n), Gating(frozen, yes, np.full(n, -np.inf)), att, dt_s, p)
    ctrl._obs_gains[:], ctrl._gains[:] = saved
