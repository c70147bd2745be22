"""The flight: a state machine on a fixed-rate loop with an injected clock.

    WAIT_LINK -> PREFLIGHT -> PREROLL -> OFFBOARD -> ARMING -> TAKEOFF -> FLY -> LANDING -> LANDED_WAIT -> DONE

and, when PX4 refuses to land (no position of its own) or the node's estimate is garbage,
HANDOVER/LANDING -> DESCEND: PX4's own Descend failsafe flown from outside (level, heading held,
thrust under the hover estimate) until PX4's land detector says landed, then disarm.

Every transition is logged with its reason. The loop: pose in -> HOSMO ->
controller -> decoupling -> SET_ATTITUDE_TARGET out. Whatever happens, the
node never just stops streaming while it owns the vehicle in the air: it
keeps sending setpoints until PX4 confirms the mode it handed over to, or
the pilot took the vehicle (then it stops at once and never takes it back).
"""

from __future__ import annotations

import logging
import math
import signal
import threading
import time
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from .. import oscillation as OSC
from ..config import Config, build_controller, with_overrides
from ..control import flight_core as FC
from ..control import hover_thrust as HTE
from ..control.controller import Reference, StsmcController
from ..control.gains import backed_off
from ..geometry import euler_to_quat
from .link import Link
from .log import FlightLog
from .mission import FlightPlan, Mission, plan

# States
WAIT_LINK, PREFLIGHT, PREROLL, OFFBOARD, ARMING = "WAIT_LINK", "PREFLIGHT", "PREROLL", "OFFBOARD", "ARMING"
TAKEOFF, FLY, LANDING, LANDED_WAIT, DONE = "TAKEOFF", "FLY", "LANDING", "LANDED_WAIT", "DONE"
HANDOVER, FAILED, PILOT, LINK_LOST = "HANDOVER", "FAILED", "PILOT", "LINK_LOST"
DESCEND, DESCENDED = "DESCEND", "DESCENDED"
TERMINAL = (DONE, FAILED, PILOT, LINK_LOST, DESCENDED)
OWNING = (TAKEOFF, FLY)  # we fly it; LANDING/HANDOVER stream until PX4 confirms

EXIT_OK, EXIT_FAILED, EXIT_PILOT, EXIT_LINK, EXIT_INTERRUPTED = 0, 1, 3, 4, 130
EXIT_DESCENDED = 5  # landed by the node's own descent: PX4 refused its landing, or the estimate was garbage
LANDED_ON_GROUND = 1
THRUST_RAMP_S = FC.THRUST_RAMP_S
MODE_CONFIRM_S = 3.0
# PX4's "try again" (TEMPORARILY_REJECTED: its offboard stream check or its arming checks want more
# time, a slow start) is asked again while we stream, every RETRY_REJECTED_S for RETRY_REJECTED_FOR_S, as
# MAVSDK users do; only then is it a refusal.
RETRY_REJECTED_S, RETRY_REJECTED_FOR_S = 0.5, 3.0
ATTITUDE_FRESH_S = 0.1  # an attitude older than this is not the one the thrust acts along
# The summary's oscillation figures leave out the first seconds of FLY: the climb to the trajectory's
# start is a transient, not a cycle (the same cut as tests/test_limit_cycle.py).
OSC_SUMMARY_SKIP_S = 3.0
BACK_OFF_SCALE = 0.5  # the failsafe's back-off: C -> C/2, i.e. k1 / sqrt(2), k2 / 2
# A cycle still there after a back-off is backed off again while the last one helped (its band RMS
# fell below BACK_OFF_PROGRESS of what it was), down to C / 2^MAX_BACKOFFS; then AUTO.LOITER.
# With one back-off only, a link 30 ms late (fault matrix) handed over at 9.5 deg, down from 13.6.
MAX_BACKOFFS, BACK_OFF_PROGRESS = 3, 0.8
# Beyond this horizontal distance from the reference the vehicle is recovering (a gust, a resync),
# not cycling: the recovery's tilt fills the same band, and backing the gains off there slows it
# (fault matrix gust row: 15 cm off 3 s later instead of 8). A limit cycle of the field's size
# (+-25 deg at 0.8 Hz) moves the vehicle +-0.18 m.
OSC_RECOVERING_M = 0.5
# PX4's Descend (FlightTaskDescend): with a vertical velocity, down at MPC_LAND_SPEED; without one,
# a constant 0.3 m/s^2 down (level, heading held). The node does the same when PX4 refuses AUTO.LAND.
DESCEND_ACCEL_MPS2, DESCEND_SPEED_MPS, DESCEND_VEL_GAIN = 0.3, 0.7, 1.5
DESCEND_ACCEL_LIMITS_MPS2 = (-2.0, 1.0)  # up, down: the velocity loop's authority either way
HANDOVER_CONFIRM_S = 1.0
HOVER_AVG_S = 2.0  # a mode request PX4 neither confirms nor refuses in this long is refused
DISARM_RETRY_S = 0.5
TOUCHDOWN_RANGE_M = 0.05  # the rangefinder this close to its minimum: on the ground
# An observer state beyond these is not the vehicle's: it stops the law at once (a non-finite
# value is not the only garbage). A Clover flies indoors at a few m/s; PX4 caps 12 m/s horizontally.
DIVERGED_DISTANCE_M = 100.0
DIVERGED_SPEED_XY_MPS, DIVERGED_SPEED_Z_MPS = 15.0, 8.0
DIVERGED_FOR_S = 0.3
# The published pose's own speed is measured over this window (at least half of it spanned): a pose
# that moves faster than any vehicle can is a diverged estimator even while the law, chasing it,
# keeps the observer's velocity low by flying the vehicle the other way. Shorter than
# DIVERGED_FOR_S, so a single step in the pose (an EKF2 reset, a resync) is never one.
POSE_SPEED_WINDOW_S = 0.2
assert POSE_SPEED_WINDOW_S < DIVERGED_FOR_S
SIGNAL_REPEAT_S = 0.5  # a second Ctrl-C within this is the first one again
# How long the pre-flight waits for EKF2 to have a position before it refuses; and how long an
# OFFBOARD left over from the last flight is watched for another writer's setpoints.
PX4_POSITION_WAIT_S = 10.0
LEFTOVER_PROBE_S = 1.5
LEFTOVER_PROBE_PERIOD_S = 0.2

log = logging.getLogger(__name__)
_ONE = np.ones(1, dtype=bool)  # "valid" for the one vehicle's pose (read-only use)
# Shared by every tick, so nothing may write into them; left writeable all the same, since a
# read-only array is another type to the compiled kernels (a compile in flight).
_NONE = np.zeros(1, dtype=bool)
_ZERO13 = np.zeros((1, 3))
_CONTROL_KEYS = tuple(tuple(k.format(a=a) for a in "xyz") for k in (
    "ref_{a}_m", "ref_v{a}_mps", "est_{a}_m", "est_v{a}_mps", "dist_{a}_mps2", "s_{a}", "u_cmd_{a}_mps2", "u_{a}_mps2"))


class PoseSpeed:
    """The speed of the published pose over the last POSE_SPEED_WINDOW_S of its own stamps; zero
    until the window is half spanned, after a gap, and once the newest pose arrived more than a
    window ago (a step before a blackout must not read as a speed through it)."""

    def __init__(self):
        self._recent = deque()  # (stamp s, position as published)
        self._speed = (0.0, 0.0)
        self._arrived_s = -math.inf

    def update(self, t_s: float, pos, now_s: float):
        recent = self._recent
        if recent and not 0.0 <= t_s - recent[-1][0] <= POSE_SPEED_WINDOW_S:
            recent.clear()  # a gap, or a stamp going back: the speed starts again
        recent.append((t_s, tuple(pos)))
        while t_s - recent[0][0] > POSE_SPEED_WINDOW_S:
            recent.popleft()
        self._arrived_s = now_s
        t0, p0 = recent[0]
        span = t_s - t0
        if span >= 0.5 * POSE_SPEED_WINDOW_S and all(math.isfinite(v) for v in (*pos, *p0)):
            self._speed = (math.hypot(pos[0] - p0[0], pos[1] - p0[1]) / span, abs(pos[2] - p0[2]) / span)
        else:
            self._speed = (0.0, 0.0)

    def speed_mps(self, now_s: float) -> tuple:
        """(horizontal, vertical) m/s, now."""
        return self._speed if now_s - self._arrived_s <= POSE_SPEED_WINDOW_S else (0.0, 0.0)


@dataclass
class LoopStats:
    period_s: float
    ticks: int = 0
    overruns: int = 0
    starts: list = field(default_factory=list)

    def summary(self) -> dict:
        if len(self.starts) < 3:
            return {"ticks": self.ticks, "overruns": self.overruns}
        d = np.diff(np.asarray(self.starts))
        err = np.abs(d - self.period_s)
        return {
            "ticks": self.ticks, "overruns": self.overruns,
            "rate_hz": float(1.0 / d.mean()),
            "period_error_p50_ms": float(np.percentile(err, 50) * 1e3),
            "period_error_p99_ms": float(np.percentile(err, 99) * 1e3),
        }


@dataclass
class FlightResult:
    exit_code: int
    state: str
    reason: str
    log_path: str
    loop: dict
    transitions: list
    rms_error_m: float | None = None  # measured position (what the node saw) against the reference
    max_error_m: float | None = None
    truth_rms_error_m: float | None = None  # the simulator's true position against it (dry runs)
    truth_max_error_m: float | None = None
    # oscillation.summary over FLY (tilt_sp_p95_deg, u_tv_per_s, peak_hz, peak_ratio) and the
    # failsafe's back-offs; see OSC_SUMMARY_SKIP_S
    oscillation: dict = field(default_factory=dict)
    # With the camera after a take-off on PX4's position: the map frame's alignment at the camera's
    # first pose, {"t_s", "offset_ned_m" (map minus the node's frame), "residual_m" (median |camera -
    # PX4| over the next half second), "height_m"}; None when the camera gave the first pose.
    switch: dict | None = None


class Node:
    def __init__(self, cfg: Config, link: Link, pose, mission: Mission, clock, log: FlightLog,
                 controller: str | None = None, status=None):
        self.cfg, self.link, self.pose, self.mission, self.clock, self.log = cfg, link, pose, mission, clock, log
        self.controller_name = controller or cfg.control.controller
        self.status = status
        self.state = WAIT_LINK
        self.reason = "starting"
        self.exit_code = EXIT_OK
        self.transitions: list[tuple[float, str, str, str]] = []
        self.t0 = None
        self.t_state = 0.0
        self.core: FC.Core | None = None  # the flight core (control/flight_core.py), from the first pose on
        self.fc_params = FC.params(cfg.node)
        self.ctrl = None
        self.plan: FlightPlan | None = None
        self.t_armed = None
        self._t_armed_arr = np.array([-math.inf])  # (1,) for the core's gating; rebuilt when t_armed moves
        self.home_yaw = 0.0
        self.yaw_sp_rad: float | None = None  # NED heading to hold in flight; None: the take-off heading
        self.hover_thrust = cfg.control.limits.hover_thrust
        self.tilt_max_deg = cfg.control.limits.tilt_max_deg
        self.params_asked_t = -math.inf
        self.handover_mode = "AUTO.LAND"
        self.handover_asked_t = -math.inf
        self.interrupts = 0
        self.reboots_seen = 0
        self.rejected_tries = 0  # TEMPORARILY_REJECTED requests asked again, in this state
        self._last_emergency = ""
        self.last_sp = None
        self.errors_m: list[float] = []
        self.published_offset_m = np.zeros(3)  # the last committed pose as published minus as filtered
        self.stats = LoopStats(1.0 / cfg.control.rate_hz)
        self.row: dict = {}
        # The oscillation failsafe: the detector is O(1) a tick, fed in FLY only; the FLY series
        # (roll and pitch setpoints, horizontal u) are kept for the summary's figures.
        thr = cfg.node.oscillation_tilt_rms_deg
        self.osc_cfg = OSC.DetectorConfig(dt_s=self.stats.period_s, threshold_rad=math.radians(thr)) if thr > 0 \
            else None
        self.osc_coeffs = OSC.detector_coeffs(self.osc_cfg) if self.osc_cfg is not None else None
        self.osc = OSC.OneState.zeros(2)
        self.osc_series: list[tuple[float, float, float, float]] = []
        self.backoffs = 0
        self._rms_backed_off = math.inf  # the band RMS when the gains were last backed off
        # The law stopped (a garbage estimate, an internal error): hand-overs stream the descent's
        # level setpoint, never the law's.
        self.law_stopped = False
        self.descend_why = ""
        self.descend_yaw = 0.0
        self._disarm_asked_t = -math.inf
        self._touchdown_t = None
        self.paused_s = 0.0  # time the plan stood still at the take-off height, waiting for the map
        self._leftover_probe_t = None  # when the watch of a leftover OFFBOARD began
        self._leftover_ok = False
        self._leftover_probe_sent_t = -math.inf
        self._switch_said = False
        self._switch_height_m = None
        self.ground_range_m = math.nan  # the rangefinder on the ground at arming: touchdown's reading
        self._signal_t = -math.inf
        self._fast_since = None  # when the observer's speed went beyond the limits (_check_estimate)
        self.pose_speed = PoseSpeed()  # the published pose's own speed (_check_estimate)
        self._held_thrust = math.nan  # the law's thrust setpoints' vertical part, averaged (_descent_hover)

    # ------------------------------------------------------------------ bookkeeping
    def goto(self, now: float, state: str, reason: str, exit_code: int | None = None):
        if exit_code is not None:
            self.exit_code = exit_code
        self.row["event"] = f"{self.state} -> {state}: {reason}"  # the reason in the flight log too
        self.transitions.append((now, self.state, state, reason))
        if self.status is not None:
            self.status.transition(now, self.state, state, reason)
        self.state, self.reason, self.t_state = state, reason, now
        self.log.flush(now)

    def in_state_for(self, now: float) -> float:
        return now - self.t_state

    def pose_age(self, now: float) -> float:
        return now - self.core.last_meas_t_s[0] if self.core is not None else math.inf

    @property
    def resyncs(self) -> int:
        """Observer restarts after an innovation beyond node.resync_m."""
        return int(self.core.resyncs[0]) if self.core is not None else 0

    # ------------------------------------------------------------------ the loop
    def _warm_up(self):
        # Every kernel the loop calls, called once before it starts (a test flies and checks that
        # no kernel is first called after this); the hand-over's level quaternion too.
        FC.warm_up(build_controller(self.cfg.control, 1, self.controller_name), self.stats.period_s, self.fc_params)
        euler_to_quat(0.0, 0.0, 0.0)
        # The pose estimator's (vision/kernels.py): a lockstep flight estimates in the tick, a
        # real-time one on its worker, and `clover-stsmc warm-up` compiles what this calls.
        from ..vision import kernels as VK
        VK.warm_up()

    def run(self) -> FlightResult:
        handlers = self._install_signals()
        self._warm_up()
        try:
            period = self.stats.period_s
            next_t = self.clock.now()
            while self.state not in TERMINAL:
                start = self.clock.now()
                self.stats.starts.append(start)
                self.stats.ticks += 1
                self.tick(start)
                next_t += period
                late = self.clock.now() - next_t
                if late > 0:
                    self.stats.overruns += 1  # counted, never absorbed silently
                    next_t = self.clock.now()
                self.clock.sleep_until(next_t)
            self.log.flush(self.clock.now())
        finally:
            self._restore_signals(handlers)
        result = FlightResult(self.exit_code, self.state, self.reason, str(self.log.path), self.stats.summary(),
                              self.transitions,
                              float(np.sqrt(np.mean(np.square(self.errors_m)))) if self.errors_m else None,
                              float(np.max(self.errors_m)) if self.errors_m else None,
                              oscillation=self.oscillation_summary(), switch=self.switch_summary())
        self.log.write_summary(result)
        return result

    def switch_summary(self) -> dict | None:
        sw = getattr(self.pose, "switch", None)
        if sw is None:
            return None
        res = getattr(self.pose, "switch_residuals_m", [])
        return {"t_s": float(sw[0]), "offset_ned_m": [float(v) for v in sw[1]],
                "residual_m": float(np.median(res)) if res else None, "height_m": self._switch_height_m}

    def oscillation_summary(self) -> dict:
        """The FLY rows' oscillation figures (oscillation.summary), past OSC_SUMMARY_SKIP_S when the
        flight is long enough to leave that out; {} for a flight that never flew."""
        n = len(self.osc_series)
        if n < 2:
            return {"backoffs": self.backoffs} if self.backoffs else {}
        skip = int(round(OSC_SUMMARY_SKIP_S / self.stats.period_s))
        x = np.asarray(self.osc_series[skip:] if n - skip >= 2 * skip else self.osc_series).T
        m = OSC.summary(x[0], x[1], x[2:4], self.stats.period_s)
        out = {k: float(v) for k, v in m.items()}
        out["backoffs"] = self.backoffs
        return out

    def _install_signals(self):
        if threading.current_thread() is not threading.main_thread():
            return None
        def on_signal(signum, frame):
            # One stop, however many copies of it arrive: `timeout -s TERM` sends its child the
            # signal it got itself, and a group's SIGTERM reaches timeout and the node both.
            t = time.monotonic()
            if t - self._signal_t >= SIGNAL_REPEAT_S:
                self.interrupts += 1
            self._signal_t = t
        return {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}

    def _restore_signals(self, handlers):
        if handlers:
            for s, h in handlers.items():
                signal.signal(s, h)

    def tick(self, now: float):
        if self.t0 is None:
            self.t0 = now
        dt_loop = self.stats.period_s
        self.row = {"t_s": now, "state": self.state, "overrun": self.stats.overruns,
                    "loop_dt_s": (now - self.stats.starts[-2]) if len(self.stats.starts) > 1 else dt_loop}
        try:
            self.link.poll(now)
            self._take_measurements(now)
            self._step_state(now)
        except EstimateDiverged as exc:
            self._emergency(now, str(exc))
        except Exception as exc:  # noqa: BLE001 - a bug must not end the stream while we own the vehicle
            self._emergency(now, f"internal error: {type(exc).__name__}: {exc}")
        tel = self.link.tel
        self.row.update(state=self.state, mode=tel.mode, armed=tel.armed, pose_age_s=min(self.pose_age(now), 1e3))
        self.log.write(self.row, now)
        if self.status is not None:
            self.status.update(now, self)

    def _take_measurements(self, now: float):
        frozen = None  # most ticks bring no pose: the flag array only for one, once a tick as before
        for m in self.pose.poll(now):
            if self.core is None:
                self.ctrl = build_controller(self.cfg.control, 1, self.controller_name)
                self.core = FC.start(self.ctrl, m.t_s, [m.pos_ned_m])
            else:
                if frozen is None:
                    frozen = _ONE if self._frozen() else _NONE
                pos = np.array([m.pos_ned_m], dtype=float)
                t_s = np.array([m.t_s])  # (1,) as the core takes it: a float is broadcast, at twice the cost
                if m.raw_ned_m is None:
                    FC.measure(self.core, self.ctrl.observer_gains, t_s, pos, _ONE, frozen, self.fc_params)
                else:  # a filtered pose (the velocity blend): the adaptation's clean-pose test on the published one
                    FC.measure(self.core, self.ctrl.observer_gains, t_s, pos, _ONE, frozen, self.fc_params,
                               raw_offset_m=np.array([m.raw_ned_m], dtype=float) - pos)
            if m.raw_ned_m is not None and self.core.last_meas_t_s[0] == m.t_s:  # committed
                # the tracking score on the position as published, not on the node's filtering of it
                self.published_offset_m = np.subtract(m.raw_ned_m, m.pos_ned_m)
            published = m.published_ned_m
            self.pose_speed.update(m.t_s, published, now)
            self.row.update({f"meas_{a}_m": v for a, v in zip("xyz", published)})  # as published
        if self.resyncs:
            self.row["resyncs"] = self.resyncs

    # ------------------------------------------------------------------ states
    def _step_state(self, now: float):
        tel, nc = self.link.tel, self.cfg.node
        hb_age = self.link.link_age(now)
        s = self.state
        if tel.reboots > self.reboots_seen and s not in TERMINAL:
            # Whatever it was doing, PX4 has forgotten it; arming again is the pilot's decision.
            self.reboots_seen = tel.reboots
            if s != WAIT_LINK:
                self.goto(now, LINK_LOST, "PX4 rebooted (its boot time went back); stopped, will not re-arm",
                          EXIT_LINK)
                return
        beat_age = self.link.heartbeat_age(now)
        if s != WAIT_LINK and s not in TERMINAL and (hb_age > nc.heartbeat_timeout_s
                                                     or beat_age > 3 * nc.heartbeat_timeout_s):
            # Silence is a lost link; telemetry without heartbeats (which carry mode and armed
            # state) is one too, given three timeouts, since a lossy link drops single heartbeats.
            what = f"nothing from PX4 for {hb_age:.1f} s" if hb_age > nc.heartbeat_timeout_s else \
                f"no heartbeat from PX4 for {beat_age:.1f} s"
            self.goto(now, LINK_LOST, f"{what}; stopped commanding", EXIT_LINK)
            return
        if self.interrupts and s in (WAIT_LINK, PREFLIGHT, PREROLL, OFFBOARD, ARMING):
            if tel.armed:
                self.link.arm(now, False)
            self.goto(now, FAILED, "interrupted before take-off", EXIT_INTERRUPTED)
            return
        if self.interrupts > 1 and s in (LANDING, HANDOVER, LANDED_WAIT):
            self.link.set_mode(now, "AUTO.LAND")
            self.goto(now, FAILED, "interrupted again: left PX4 landing", EXIT_INTERRUPTED)
            return
        getattr(self, f"_s_{s.lower()}")(now)

    def _s_wait_link(self, now: float):
        nc = self.cfg.node
        if self.link.heartbeat_age(now) < nc.heartbeat_timeout_s:
            M = _mav()
            self.link.set_message_interval(now, M.MAVLINK_MSG_ID_ATTITUDE, 100.0)
            self._ask_params(now)
            self.goto(now, PREFLIGHT, f"PX4 system {self.link.target_system} on {self.link.url}")
        elif now - self.t0 > nc.preflight_timeout_s:
            self.goto(now, FAILED, f"no heartbeat from a PX4 autopilot on {self.link.url}; check the connection",
                      EXIT_FAILED)

    def _ask_params(self, now: float):
        self.params_asked_t = now
        for p in ("MPC_THR_HOVER", "MPC_TILTMAX_AIR"):
            self.link.request_param(p)

    def px4_position_refusal(self) -> str | None:
        """The pre-flight's line when the pose the node would take off on is a position PX4 does not
        have (EKF2's flags), or None."""
        why = self.link.px4_position_problem()
        if why is None:
            return None
        if self.pose.name == "aruco" and not getattr(self.pose, "vision_seen", False):
            return (f"no marker in view and PX4 has no position of its own ({why}): put the vehicle where the "
                    f"camera sees the map (a take-off pad), or give PX4 a position of its own "
                    f"(a Clover's optical flow and rangefinder: EKF2_OF_CTRL 1, EKF2_RNG_CTRL 1)")
        if self.pose.name == "mavlink":
            return (f"PX4 has no position ({why}): check EKF2's aiding (vision, optical flow, GPS) with "
                    f"clover-stsmc selfcheck")
        return None

    def preflight_problems(self, now: float) -> list[str]:
        tel, nc = self.link.tel, self.cfg.node
        problems = []
        refusal = self.px4_position_refusal()
        if refusal is not None:
            problems.append(refusal)
        elif self.pose_age(now) > nc.pose_coast_s:
            problems.append(f"no fresh pose from '{self.pose.name}'"
                            + ("" if math.isinf(self.pose_age(now)) else f" (last {self.pose_age(now):.2f} s ago)"))
        if now - tel.attitude_t > 1.0:
            problems.append("no attitude from PX4")
        elif max(abs(tel.roll_rad), abs(tel.pitch_rad)) > math.radians(nc.max_preflight_tilt_deg):
            problems.append(f"vehicle tilted {math.degrees(max(abs(tel.roll_rad), abs(tel.pitch_rad))):.0f} deg")
        if 0 <= tel.battery_pct < nc.min_battery_pct:
            problems.append(f"battery at {tel.battery_pct} %")
        if tel.armed:
            problems.append("already armed")
        if tel.landed_state not in (0, LANDED_ON_GROUND):
            problems.append("PX4 says it is not on the ground")
        return problems

    def _another_writer(self, now: float) -> bool:
        """PX4 in OFFBOARD before we asked for it: another offboard source may stream setpoints (a
        second node, MAVROS's setpoint topics), and arming would put two writers on one vehicle. Or
        nobody does: PX4 v1.15 goes back to the last mode it could arm in (OFFBOARD) by itself
        after an AUTO.LAND disarm (commander's UserModeIntention::onDisarm), so the last flight
        left it there. Tell them apart by streaming our own idle setpoint for LEFTOVER_PROBE_S and
        watching what PX4 echoes (ATTITUDE_TARGET): only ours, it is a leftover; any other, a
        writer. True when it refused (the state changed)."""
        tel = self.link.tel
        if tel.mode != "OFFBOARD" or self._leftover_ok:
            self._leftover_probe_t = None
            return False
        echo = tel.setpoint_echo
        ours = self.last_sp is not None and echo is not None and abs(echo[2] - self.last_sp[1]) < 0.01 and \
            abs(float(np.dot(echo[1], self.last_sp[0]))) > 0.9999
        foreign = echo is not None and not ours and self._leftover_probe_t is not None and \
            echo[0] > self._leftover_probe_t + 0.3  # an echo PX4 sent after it had ours to echo
        if not tel.armed and not foreign:
            if self._leftover_probe_t is None:
                self._leftover_probe_t = now
                self.home_yaw = tel.yaw_rad
            # Ours a few times a second only: another writer's stream (PX4 needs 2 Hz at least)
            # then wins most of PX4's echoes, where at our 100 Hz it would hide behind ours.
            if now - self._leftover_probe_sent_t >= LEFTOVER_PROBE_PERIOD_S:
                self._leftover_probe_sent_t = now
                self._idle_setpoint(now)
            if now - self._leftover_probe_t < LEFTOVER_PROBE_S:
                return False  # still watching; the state's own checks wait meanwhile
            if ours:
                self._leftover_ok = True
                log.info("PX4 is in OFFBOARD from the last flight and no other source streams setpoints; flying")
                self.row["event"] = "OFFBOARD left over from the last flight: no other writer"
                return False
        seen = f" (PX4 echoes a setpoint at thrust {echo[2]:.2f}, not ours)" if echo and now - echo[0] < 1.0 and \
            not ours else ""
        self.goto(now, FAILED, f"PX4 is in OFFBOARD before we asked: another offboard source has it{seen}; stop it "
                               f"(a second node, MAVROS setpoints) and switch PX4 out of OFFBOARD, then fly. Not arming",
                  EXIT_FAILED)
        return True

    def _s_preflight(self, now: float):
        if self._another_writer(now) or self._leftover_probe_t is not None:
            return
        tel, nc = self.link.tel, self.cfg.node
        have_params = "MPC_THR_HOVER" in tel.params
        if not have_params and now - self.params_asked_t > 1.0 and self.in_state_for(now) < 3.0:
            self._ask_params(now)
        problems = self.preflight_problems(now)
        waiting_params = not have_params and self.in_state_for(now) < 3.0
        refusal = self.px4_position_refusal()
        if not problems and not waiting_params:
            self._setup_flight(now)
            self.goto(now, PREROLL, "pre-flight checks passed; streaming setpoints")
        elif refusal is not None and self.in_state_for(now) > min(PX4_POSITION_WAIT_S, nc.preflight_timeout_s):
            # EKF2 got this long to find its aiding; one line that says what to do, nothing armed.
            self.goto(now, FAILED, f"pre-flight: {refusal}. Not arming", EXIT_FAILED)
        elif now - self.t0 > nc.preflight_timeout_s:
            self.goto(now, FAILED, "pre-flight checks failed: " + "; ".join(problems or ["parameters"]), EXIT_FAILED)

    def _setup_flight(self, now: float):
        tel, cc = self.link.tel, self.cfg.control
        h = tel.params.get("MPC_THR_HOVER")
        if h is not None and HTE.HOVER_MIN <= h <= HTE.HOVER_MAX:
            self.hover_thrust = float(h)
        tilt = tel.params.get("MPC_TILTMAX_AIR")
        if tilt is not None and 5.0 <= tilt <= 89.0:
            self.tilt_max_deg = float(tilt)
        ctrl_cfg = with_overrides(cc, limits=replace(cc.limits, tilt_max_deg=self.tilt_max_deg))
        self.ctrl = build_controller(ctrl_cfg, 1, self.controller_name, hover_thrust=self.hover_thrust)
        home = self.core.anchor_meas_m[0].copy()
        self.home_yaw = tel.yaw_rad
        self.plan = plan(self.mission, home)
        FC.take_off_from(self.core, self.ctrl)

    def _idle_setpoint(self, now: float):
        """Level at the current heading, no thrust: proof of life while disarmed."""
        q = euler_to_quat(0.0, 0.0, self.home_yaw)
        self._send(now, q, 0.0)

    def _s_preroll(self, now: float):
        if self._another_writer(now) or self._leftover_probe_t is not None:
            return
        self._idle_setpoint(now)
        if self.in_state_for(now) >= self.cfg.node.preroll_s:
            self.link.set_mode(now, "OFFBOARD")
            self.goto(now, OFFBOARD, "requested OFFBOARD")

    def _s_offboard(self, now: float):
        self._idle_setpoint(now)
        M = _mav()
        res = self.link.result(M.MAV_CMD_DO_SET_MODE)
        if self.link.tel.mode == "OFFBOARD":
            self.link.arm(now, True)
            self.goto(now, ARMING, f"PX4 in OFFBOARD{self._tries_said()}; arming")
        elif self._retry_rejected(now, M.MAV_CMD_DO_SET_MODE, lambda: self.link.set_mode(now, "OFFBOARD")):
            pass
        elif res is not None and res != M.MAV_RESULT_ACCEPTED:
            self.goto(now, FAILED, f"OFFBOARD refused: {self.link.describe_result(M.MAV_CMD_DO_SET_MODE)}"
                      f"{self._tries_said()}", EXIT_FAILED)
        elif self.in_state_for(now) > MODE_CONFIRM_S + (RETRY_REJECTED_FOR_S if self.rejected_tries else 0.0):
            self.goto(now, FAILED, "PX4 did not enter OFFBOARD", EXIT_FAILED)

    def _s_arming(self, now: float):
        M = _mav()
        res = self.link.result(M.MAV_CMD_COMPONENT_ARM_DISARM)
        if self.link.tel.armed:
            self.t_armed = now
            # The take-off point is where the vehicle is now, not where it was at the pre-flight
            # (PX4's estimate moves 0.3-0.5 m in those seconds); it follows the pose until lift-off.
            self._anchor_take_off(reset_observer=True)
            tel = self.link.tel
            self.ground_range_m = tel.range_m if now - tel.range_t < 1.0 else math.nan
            self.goto(now, TAKEOFF, f"armed{self._tries_said()}; taking off to {self.mission.altitude_m:g} m")
            self._control(now)
            return
        self._idle_setpoint(now)
        if self._retry_rejected(now, M.MAV_CMD_COMPONENT_ARM_DISARM, lambda: self.link.arm(now, True)):
            return
        if res is not None and res != M.MAV_RESULT_ACCEPTED:
            self.goto(now, FAILED, f"arming refused: {self.link.describe_result(M.MAV_CMD_COMPONENT_ARM_DISARM)}"
                      f"{self._tries_said()}", EXIT_FAILED)
        elif self.in_state_for(now) > MODE_CONFIRM_S + (RETRY_REJECTED_FOR_S if self.rejected_tries else 0.0):
            self.goto(now, FAILED, "PX4 did not arm", EXIT_FAILED)

    def _retry_rejected(self, now: float, command: int, ask) -> bool:
        """True while a TEMPORARILY_REJECTED `command` is being asked again (see RETRY_REJECTED_S)."""
        M = _mav()
        if self.link.result(command) != M.MAV_RESULT_TEMPORARILY_REJECTED:
            return False
        if self.in_state_for(now) >= RETRY_REJECTED_FOR_S:
            return False
        if now - self.link.done[command].sent_t >= RETRY_REJECTED_S:
            self.rejected_tries += 1
            ask()
        return True

    def _tries_said(self) -> str:
        n, self.rejected_tries = self.rejected_tries, 0
        return f" (asked {n + 1} times)" if n else ""

    def _owning_checks(self, now: float) -> bool:
        """False when the vehicle is no longer ours to fly (and the state changed)."""
        tel, nc = self.link.tel, self.cfg.node
        if tel.mode != "OFFBOARD":
            self.goto(now, PILOT, f"PX4 left OFFBOARD for {tel.mode} (pilot or failsafe); stopped streaming",
                      EXIT_PILOT)
            return False
        if not tel.armed:
            self.goto(now, FAILED, "PX4 disarmed the vehicle", EXIT_FAILED)
            return False
        if self.pose_age(now) > nc.pose_timeout_s:
            self.handover_mode = "AUTO.LAND" if nc.on_pose_loss == "land" else "AUTO.LOITER"
            self.exit_code = EXIT_FAILED
            self._request_handover(now)
            self.goto(now, HANDOVER, f"pose lost for {self.pose_age(now):.2f} s; handing over to {self.handover_mode}")
            self._control(now)
            return False
        if self.interrupts:
            self.handover_mode = "AUTO.LAND"
            self._request_handover(now)
            self.goto(now, LANDING, "interrupted: landing")
            self._control(now)
            return False
        return True

    def _flight_time(self, now: float) -> float:
        return max(0.0, now - self.t_armed - THRUST_RAMP_S - self.paused_s)

    def _anchor_take_off(self, reset_observer: bool = False):
        home = self.core.anchor_meas_m[0].copy()
        if self.plan is None or not np.array_equal(home, self.plan.home_ned_m):
            self.plan = plan(self.mission, home, self._map_offset())
        if reset_observer:
            FC.take_off_from(self.core, self.ctrl)

    def _map_offset(self):
        """The map frame minus the node's (NED m), once the camera has aligned them; None before."""
        d = getattr(self.pose, "map_offset_ned_m", None)
        return None if d is None or getattr(self.pose, "switch", None) is None else d

    def _waiting_for_map(self) -> bool:
        """With the camera, the trajectory starts on the camera: a take-off on PX4's position holds
        at the take-off height until the map is in view (the pose's stand-in times out otherwise)."""
        return self.pose.name == "aruco" and not getattr(self.pose, "vision_seen", True)

    def _note_switch(self, now: float):
        sw = getattr(self.pose, "switch", None)
        if sw is None or self._switch_said:
            return
        self._switch_said = True
        d = sw[1]
        self._switch_height_m = self.mission_height(now)
        said = (f"camera took over from PX4's position at {self._switch_height_m:.2f} m: map frame offset "
                f"({d[0]:.3f}, {d[1]:.3f}, {d[2]:.3f}) m NED, |{float(np.linalg.norm(d)):.3f}| m")
        log.info("%s", said)
        self.row["event"] = said
        if self.mission.trajectory == "waypoints":  # waypoints are in the map frame: into ours
            self.plan = plan(self.mission, self.plan.home_ned_m, d)

    def mission_height(self, now: float) -> float:
        return float(self.plan.home_ned_m[2] - self.core.anchor_meas_m[0, 2]) if self.plan is not None else math.nan

    def _s_takeoff(self, now: float):
        if not self._owning_checks(now):
            return
        if self._flight_time(now) <= 0.0 and self.link.tel.landed_state in (0, LANDED_ON_GROUND):
            self._anchor_take_off()  # still on the ground: the take-off point is the latest pose
        self._note_switch(now)
        if self._flight_time(now) >= self.plan.takeoff_s and self._waiting_for_map():
            self.paused_s += self.stats.period_s
            self._control(now, hold=True)
            return
        self._control(now)
        if self._flight_time(now) >= self.plan.takeoff_s:
            self.goto(now, FLY, f"flying {self.mission.describe()}")

    def _s_fly(self, now: float):
        if not self._owning_checks(now):
            return
        self._note_switch(now)
        self._control(now)
        if self._watch_oscillation(now):
            return
        if self._flight_time(now) >= self.plan.takeoff_s + self.plan.fly_s:
            self.handover_mode = "AUTO.LAND"
            self._request_handover(now)
            self.goto(now, LANDING, "trajectory done; PX4 lands")

    def _watch_oscillation(self, now: float) -> bool:
        """The oscillation failsafe, after this tick's setpoint went out: a sustained tilt-setpoint
        cycle backs the super-twisting gains off; still there after the back-off, PX4 holds the
        vehicle in AUTO.LOITER (streaming until it confirms). True when it handed over."""
        r = self.row
        roll, pitch = r["roll_sp_rad"], r["pitch_sp_rad"]
        self.osc_series.append((roll, pitch, r["u_x_mps2"], r["u_y_mps2"]))
        if self.osc_cfg is None:
            return False
        before = self.osc.level
        self.osc = OSC.detector_step_one(self.osc, (float(roll), float(pitch)), self.osc_cfg, self.osc_coeffs)
        if math.hypot(r["est_x_m"] - r["ref_x_m"], r["est_y_m"] - r["ref_y_m"]) > OSC_RECOVERING_M:
            self.osc = self.osc._replace(above_s=0.0, level=before)
        level = self.osc.level
        rms_rad = math.sqrt(self.osc.ms)
        rms_deg = math.degrees(rms_rad)
        r["osc_rms_rad"], r["osc_level"] = rms_rad, level
        if level == before:
            return False
        c = self.osc_cfg
        said = (f"tilt setpoint oscillating: {rms_deg:.1f} deg RMS in {c.band_hz[0]:g}-{c.band_hz[1]:g} Hz "
                f"(limit {math.degrees(c.threshold_rad):.1f} deg)")
        stsmc = isinstance(self.ctrl, StsmcController)
        again = level == OSC.HAND_OVER and stsmc and self.backoffs < MAX_BACKOFFS and \
            rms_rad < BACK_OFF_PROGRESS * self._rms_backed_off
        if again:  # the back-off helped but not enough: once more, with another hand_over_s to show it
            self.osc = self.osc._replace(level=OSC.BACK_OFF, above_s=c.hold_s)
        if level == OSC.BACK_OFF or again:
            if stsmc:
                g = self.ctrl.gains
                new = backed_off(g, BACK_OFF_SCALE)
                ceilings = self.ctrl.ceilings
                self.ctrl = StsmcController(self.ctrl.observer_gains, new, self.ctrl.limits)
                self.ctrl.ceilings = ceilings
                self.backoffs += 1
                self._rms_backed_off = rms_rad
                what = (f"backing the super-twisting gains off: k1 {_axes(g.k1)} -> {_axes(new.k1)}, "
                        f"k2 {_axes(g.k2)} -> {_axes(new.k2)}")
            else:
                what = f"the {self.controller_name} controller has no super-twisting gains to back off"
            held = c.hand_over_s if again else c.hold_s
            log.warning("%s for %.1f s; %s", said, held, what)
            r["event"] = f"oscillation: {said}; {what}"
            return False
        if level == OSC.HAND_OVER:
            self.handover_mode = "AUTO.LOITER"
            self.exit_code = EXIT_FAILED
            self._request_handover(now)
            self.goto(now, HANDOVER, f"{said} for {c.hand_over_s:g} s after backing off; handing over to AUTO.LOITER")
            return True
        log.info("tilt setpoint calm again (%.1f deg RMS in band); keeping the backed-off gains", rms_deg)
        return False

    def _request_handover(self, now: float):
        self.handover_asked_t = now
        self.link.set_mode(now, self.handover_mode)

    def _s_landing(self, now: float):
        self._handing_over(now, then=LANDED_WAIT)

    def _s_handover(self, now: float):
        if self.handover_mode == "AUTO.LOITER":
            self._handing_over(now, then=FAILED)
        else:
            self._handing_over(now, then=LANDED_WAIT)

    def _handing_over(self, now: float, then: str):
        tel = self.link.tel
        if tel.mode == self.handover_mode:
            reason = f"PX4 in {tel.mode}; stopped streaming"
            self.goto(now, then, reason, self.exit_code if then != FAILED else EXIT_FAILED)
            return
        if tel.mode != "OFFBOARD":
            self.goto(now, PILOT, f"PX4 went to {tel.mode} instead of {self.handover_mode}; stopped streaming",
                      EXIT_PILOT)
            return
        # keep the stream until PX4 confirms: the law's hold, or the descent's level setpoint once
        # the law has stopped
        if self.law_stopped:
            self._descent_setpoint(now)
        else:
            self._control(now, hold=True)
        M = _mav()
        res = self.link.result(M.MAV_CMD_DO_SET_MODE)
        refused = res is not None and res not in (M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_IN_PROGRESS)
        # PX4 answers a mode request at once and shows the mode in its next heartbeat (1 Hz): no
        # answer in HANDOVER_CONFIRM_S is a refusal, an acceptance gets MODE_CONFIRM_S to show.
        ignored = self.in_state_for(now) > (MODE_CONFIRM_S if res == M.MAV_RESULT_ACCEPTED else HANDOVER_CONFIRM_S)
        if refused or ignored:
            what = (f"PX4 refused {self.handover_mode} ({self.link.describe_result(M.MAV_CMD_DO_SET_MODE)})"
                    if refused else f"PX4 did not take {self.handover_mode} in {self.in_state_for(now):.1f} s")
            if self.handover_mode != "AUTO.LAND":
                # PX4's hold needs a global position too: indoors, without an EKF origin, it refuses it
                self.handover_mode = "AUTO.LAND"
                self.exit_code = EXIT_FAILED
                self._request_handover(now)
                self.goto(now, HANDOVER, f"{what}; handing over to AUTO.LAND")
                return
            self._start_descent(now, what)
            return

    # ------------------------------------------------------------------ the blind descent
    def _start_descent(self, now: float, why: str):
        tel = self.link.tel
        self.descend_why = why
        self.descend_yaw = tel.yaw_rad if now - tel.attitude_t <= 1.0 else self.home_yaw
        self.law_stopped = True
        self._touchdown_t = None
        self.goto(now, DESCEND, f"{why}; descending blind as PX4's Descend does (level, heading held, thrust under "
                                f"the hover estimate) until PX4 says landed", EXIT_DESCENDED)
        log.warning("%s", self.reason)
        self._descent_setpoint(now)

    def _descent_hover(self) -> float:
        """The thrust that held the vehicle up: the flight's own (its setpoints' vertical part,
        averaged over HOVER_AVG_S while the law flew; the observer's disturbance folded in), else the
        hover-thrust estimate, else MPC_THR_HOVER."""
        h = self._held_thrust
        if math.isfinite(h) and HTE.HOVER_MIN <= h <= HTE.HOVER_MAX:
            return h
        h = float(self.core.hover_thrust[0]) if self.core is not None else math.nan
        return h if math.isfinite(h) and HTE.HOVER_MIN <= h <= HTE.HOVER_MAX else float(self.hover_thrust)

    def _touched_down(self, now: float) -> bool:
        tel = self.link.tel
        if tel.landed_state == LANDED_ON_GROUND:
            return True
        ground = self.ground_range_m
        return now - tel.range_t < 0.5 and math.isfinite(ground) and tel.range_m <= ground + TOUCHDOWN_RANGE_M

    def _descent_setpoint(self, now: float):
        """Level, heading held, thrust under the hover estimate: down at PX4's land speed on PX4's
        vertical velocity when EKF2 has one, else at a constant 0.3 m/s^2 (PX4's own Descend)."""
        from .link import EKF_CONST_POS, EKF_VEL_VERT

        tel = self.link.tel
        hover = self._descent_hover()
        flags = tel.estimator_flags or 0
        vz = tel.local_vel_ned_mps[2]
        vel_ok = bool(flags & EKF_VEL_VERT) and not flags & EKF_CONST_POS and now - tel.local_pos_t < 0.3 and \
            math.isfinite(vz) and abs(vz) < 20.0
        if vel_ok:
            lo, hi = DESCEND_ACCEL_LIMITS_MPS2
            a_down = min(hi, max(lo, DESCEND_VEL_GAIN * (DESCEND_SPEED_MPS - vz)))
        else:
            a_down = DESCEND_ACCEL_MPS2
        thrust = min(1.0, max(0.0, hover * (1.0 - a_down / 9.80665)))
        if self.state == DESCEND and self._touched_down(now):
            thrust = 0.0
        self._send(now, euler_to_quat(0.0, 0.0, self.descend_yaw if self.state == DESCEND else self.home_yaw), thrust)
        r = self.row
        r["roll_sp_rad"], r["pitch_sp_rad"] = 0.0, 0.0
        r["yaw_sp_rad"], r["thrust_sp"] = self.descend_yaw, thrust

    def _s_descend(self, now: float):
        tel = self.link.tel
        if tel.mode == "AUTO.LAND" and tel.armed:  # its answer was late, not a refusal: PX4 lands
            self.goto(now, LANDED_WAIT, "PX4 in AUTO.LAND after all; stopped streaming", EXIT_FAILED)
            return
        if not tel.armed:
            self.goto(now, DESCENDED, f"landed and disarmed after a blind descent ({self.descend_why})",
                      EXIT_DESCENDED)
            return
        if tel.mode != "OFFBOARD":
            self.goto(now, PILOT, f"PX4 went to {tel.mode} during the blind descent; stopped streaming", EXIT_PILOT)
            return
        self._descent_setpoint(now)
        if not self._touched_down(now):
            self._touchdown_t = None
            return
        if self._touchdown_t is None:
            self._touchdown_t = now
            self.row["event"] = "blind descent: touchdown; disarming"
        if now - self._disarm_asked_t >= DISARM_RETRY_S:
            self._disarm_asked_t = now
            # PX4 disarms on the ground when asked; forced once it has been down a second and still
            # refuses (its land detector lagging the contact)
            self.link.arm(now, False, force=now - self._touchdown_t > 1.0)

    def _s_landed_wait(self, now: float):
        tel = self.link.tel
        if not tel.armed:
            self.goto(now, DONE, "landed and disarmed", self.exit_code)
        elif tel.mode not in ("AUTO.LAND",):
            self.goto(now, PILOT, f"PX4 left AUTO.LAND for {tel.mode} during the landing", EXIT_PILOT)
        elif self.in_state_for(now) > self.cfg.node.land_timeout_s:
            self.goto(now, FAILED, "landing took too long; PX4 still has the vehicle", EXIT_FAILED)

    # ------------------------------------------------------------------ control
    def _frozen(self) -> bool:
        """Hold the integrators before lift-off: the floor's reaction is no disturbance to learn."""
        if self.state in (FLY, LANDING, HANDOVER):
            return False
        if self.state != TAKEOFF:
            return True
        landed = self.link.tel.landed_state
        if landed:  # PX4's land detector, when it reports one
            return landed == LANDED_ON_GROUND
        return self.core.anchor_meas_m[0, 2] > self.plan.home_ned_m[2] - 0.05

    def _control(self, now: float, hold: bool = False):
        # One vehicle's (1, .) arrays are built from constants where they can be: each small numpy
        # call costs 10-25 us on a core whose caches the idle between ticks emptied
        # (docs/notes/cpu-budget.md, "CPU budget").
        frozen = self._frozen()
        if hold and self.last_sp is not None:
            t_plan = self._hold_t
        else:
            t_plan = self._flight_time(now)
            self._hold_t = t_plan
        ref_s = self.plan.sample(t_plan)
        ref = Reference(ref_s.pos_m[None], _ZERO13 if hold else ref_s.vel_mps[None],
                        _ZERO13 if hold else ref_s.acc_mps2[None])
        tel = self.link.tel
        attitude = FC.Attitude(np.array([euler_to_quat(tel.roll_rad, tel.pitch_rad, tel.yaw_rad)]),
                               _ONE if now - tel.attitude_t <= ATTITUDE_FRESH_S else _NONE)
        # the attitude PX4 reports beside the setpoints: what `clover-stsmc design` fits the inner loop on
        row = self.row
        row["roll_rad"], row["pitch_rad"] = tel.roll_rad, tel.pitch_rad
        row["attitude_age_s"] = now - tel.attitude_t
        t_armed = -math.inf if self.t_armed is None else self.t_armed
        if self._t_armed_arr[0] != t_armed:
            self._t_armed_arr = np.array([t_armed])
        gating = FC.Gating(_ONE if frozen else _NONE, _ONE if self.state in OWNING else _NONE, self._t_armed_arr)
        yaw = self.home_yaw if self.yaw_sp_rad is None else self.yaw_sp_rad
        self.core, out = FC.control(self.core, self.ctrl, now, ref, np.array([yaw]), gating, attitude,
                                    self.stats.period_s, self.fc_params)
        est, thrust = out.estimate, float(out.thrust[0])
        if not out.finite[0]:
            # PX4 would drop it and fail over to its offboard-loss action a second later; hand
            # over now instead (the caller's handler streams a level descent into AUTO.LAND).
            raise FloatingPointError(f"the controller gave a non-finite setpoint (thrust {thrust}, estimate "
                                     f"{np.round(est.pos_m[0], 3).tolist()} m)")
        self._check_estimate(est, now)
        self._send(now, out.q[0], thrust)
        if self.state in OWNING and self._flight_time(now) > 0.0 and not frozen:
            qx, qy = float(out.q[0][1]), float(out.q[0][2])
            lift = thrust * (1.0 - 2.0 * (qx * qx + qy * qy))  # the body z axis' cosine to the vertical
            k = self.stats.period_s / HOVER_AVG_S
            self._held_thrust = lift if not math.isfinite(self._held_thrust) else self._held_thrust + k * (
                lift - self._held_thrust)
        ref_pos = ref_s.pos_m.tolist()
        if self.state == FLY:
            given = (self.core.anchor_meas_m[0] + self.published_offset_m).tolist()  # the pose as published
            self.errors_m.append(math.dist(given, ref_pos))
        self._log_control(ref_pos, ref_s, out, thrust)

    def _check_estimate(self, est, now: float):
        """An observer state no vehicle can be in is a fault: raised before its setpoint goes out.
        A speed beyond the limits must last DIVERGED_FOR_S: the observer's velocity spikes for a
        few ticks when it restarts at a measurement after a blackout (a resync), and recovers."""
        p, v = est.pos_m[0], est.vel_mps[0]
        home = self.plan.home_ned_m
        far = math.dist(p.tolist(), home.tolist())
        vxy, vz = math.hypot(v[0], v[1]), abs(float(v[2]))
        pxy, pz = self.pose_speed.speed_mps(now)
        vxy, vz = max(vxy, pxy), max(vz, pz)  # the pose itself may run faster than the observer that flies on it
        fast = vxy > DIVERGED_SPEED_XY_MPS or vz > DIVERGED_SPEED_Z_MPS
        if not fast:
            self._fast_since = None
        elif self._fast_since is None:
            self._fast_since = now
        if far > DIVERGED_DISTANCE_M or (fast and now - self._fast_since >= DIVERGED_FOR_S):
            raise EstimateDiverged(f"the position estimate diverged ({far:.0f} m from the take-off point, "
                                   f"{vxy:.1f} m/s horizontally, {vz:.1f} m/s vertically; limits "
                                   f"{DIVERGED_DISTANCE_M:g} m, {DIVERGED_SPEED_XY_MPS:g} and "
                                   f"{DIVERGED_SPEED_Z_MPS:g} m/s): the control law stopped")

    def _log_control(self, ref_pos: list, ref_s, out: FC.Output, thrust: float):
        r, est, c = self.row, out.estimate, out.control
        # Python floats from one tolist() per array: a numpy scalar per item costs more to take and to format.
        values = (ref_pos, ref_s.vel_mps.tolist(), est.pos_m[0].tolist(), est.vel_mps[0].tolist(),
                  est.dist_mps2[0].tolist(), c.sliding[0].tolist(), c.u_cmd_mps2[0].tolist(),
                  out.u_applied_mps2[0].tolist())
        for keys, v in zip(_CONTROL_KEYS, values):
            r[keys[0]], r[keys[1]], r[keys[2]] = v
        r["roll_sp_rad"], r["pitch_sp_rad"], r["yaw_sp_rad"] = c.setpoint.rpy_rad[0].tolist()
        r["thrust_sp"] = thrust
        r["hover_thrust"] = float(self.core.hover_thrust[0])
        r["est_error_m"] = math.dist(values[2], ref_pos)

    def _send(self, now: float, q, thrust: float):
        self.last_sp = (tuple(float(x) for x in q), float(thrust))
        self.link.send_attitude_target(now, q, thrust)
        self.row["streaming"] = 1

    def _emergency(self, now: float, why: str):
        """Something broke inside the node, or its estimate is garbage: the law stops at once; PX4's
        AUTO.LAND is asked for while the descent's level setpoint streams; refused, the node descends
        blind (_handing_over)."""
        if why != self._last_emergency:  # once per cause, not once per tick until PX4 confirms
            log.error("%s", why)
            self._last_emergency = why
        if self.state in OWNING or self.state in (LANDING, HANDOVER):
            self.law_stopped = True
            self.exit_code = EXIT_FAILED
            try:
                self._descent_setpoint(now)
            except Exception:  # noqa: BLE001 - the stream must go on: a plain level setpoint
                q = euler_to_quat(0.0, 0.0, self.home_yaw)
                self.link.send_attitude_target(now, q, self.hover_thrust * (1.0 - DESCEND_ACCEL_MPS2 / 9.80665))
            if self.state in OWNING or self.handover_mode != "AUTO.LAND":
                self.handover_mode = "AUTO.LAND"
                self._request_handover(now)
                self.goto(now, HANDOVER, why, EXIT_FAILED)
        elif self.state == DESCEND:
            q = euler_to_quat(0.0, 0.0, self.descend_yaw)
            self.link.send_attitude_target(now, q, self.hover_thrust * (1.0 - DESCEND_ACCEL_MPS2 / 9.80665))
        elif self.state not in TERMINAL:
            self.goto(now, FAILED, why, EXIT_FAILED)


class EstimateDiverged(ValueError):
    """The observer's state is outside what the vehicle can do (far away, too fast)."""


def _axes(v) -> str:
    """(x, y, z) gains of vehicle 0, for a log line."""
    return "(" + ", ".join(f"{float(a):.3g}" for a in v[0]) + ")"


def _mav():
    from .link import M
    return M
