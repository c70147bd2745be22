"""Flight scripts in the Clover's words, without ROS: navigate, navigate_wait, set_position,
get_telemetry, land, over this node (see docs/howto/fly-scripts.md).

    from clover_stsmc.api import Clover
    c = Clover(sitl=True)                      # or Clover(connection="udpin:0.0.0.0:14540")
    c.navigate(z=1, frame_id="body", auto_arm=True)   # arms, takes off 1 m, returns in the air
    c.navigate_wait(x=1, y=0, z=1)             # map frame (aruco_map): x right, y up, z up
    c.land()

The node's loop (node/flight.py: its state machine, failsafes, flight log, Ctrl-C landing) runs on a
background thread from the first navigate(auto_arm=True) on; the script only moves its reference
(api_trajectory.LiveReference). Frames:

    aruco_map:      the marker map's: x = map right, y = map up, z out of the markers (up from a
                    floor: NED = (y, x, -z); down from a ceiling, vision.placement: ceiling, as the
                    Clover flips it: NED = (-y, x, z - ceiling_height_m)), from the map's origin.
    aruco_N:        marker N's frame, from the map file (its centre; x right, y up, z out of its
                    face): usable whether or not the camera sees marker N.
    map:            PX4's local frame in ENU (x east, y north, z up): aruco_map on a floor map.
    ned:            the node's own frame, PX4's local NED.
    body:           relative to the vehicle now: x forward, y left, z up (at its heading).
    navigate_target: as body, but from the current navigate target (a move relative to the last one).

Yaw in telemetry: in aruco_map, map and aruco_N, from the frame's x axis towards its y (on a floor
map pi/2 - yaw_ned).
"""

from __future__ import annotations

import atexit
import math
import signal
import subprocess
import tempfile
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .api_trajectory import LiveReference
from .config import Config, load_config
from .errors import UserError
from .node import flight as F
from .node.mission import FlightPlan, Mission

FRAMES = ("aruco_map", "map", "ned", "body", "navigate_target")  # and aruco_N, a marker of the map
NAVIGATE_ACCEL_MPS2 = 1.0
SET_POSITION_SPEED_MPS, SET_POSITION_ACCEL_MPS2 = 2.0, 2.0  # set_position: a jump, smoothed only enough to fly
MIN_TAKEOFF_M = 0.3


class FlightEnded(RuntimeError):
    """The node stopped flying (a failsafe, the pilot, a lost link): the reason is PX4's or the node's."""


@dataclass(frozen=True)
class Telemetry:
    frame_id: str
    x: float
    y: float
    z: float
    vx: float
    vy: float
    vz: float
    yaw: float  # rad, in frame_id (see the module's doc)
    armed: bool
    mode: str
    state: str  # the node's state (WAIT_LINK ... FLY ... DONE)


@dataclass(frozen=True)
class _ApiMission(Mission):
    def describe(self) -> str:
        return "the script's references (clover_stsmc.api)"


def marker_frame_id(frame_id) -> int | None:
    """N for 'aruco_N' (the Clover's marker frames), else None."""
    if isinstance(frame_id, str) and frame_id.startswith("aruco_") and frame_id[6:].isdigit():
        return int(frame_id[6:])
    return None


def frame_in_ned(frame_id: str, vision, marker_map=None, map_offset_ned_m=None):
    """(R (3, 3), origin (3,)) of a map-fixed frame in the node's NED: NED = R @ p + origin; None for
    a frame that moves with the vehicle (body, navigate_target) or is NED itself.

    aruco_map is the marker map's frame where the markers are (vision.placement; the ceiling's is
    the Clover's flipped one, vision/maps.py), less the offset the camera's alignment put between it
    and the node's frame (the pose's map_offset_ned_m). aruco_N is marker N's pose in that map, as the
    Clover's aruco_map node publishes it (its x y z and yaw pitch roll: Rz Ry Rx), from the file,
    never from a detection. map is PX4's local frame in ENU."""
    from .vision.maps import map_frame_in_ned

    if frame_id == "map":
        return map_frame_in_ned("floor")
    n = marker_frame_id(frame_id)
    if frame_id != "aruco_map" and n is None:
        return None
    R, o = map_frame_in_ned(vision.placement, vision.ceiling_height_m or 0.0)
    if map_offset_ned_m is not None:
        o = o - np.asarray(map_offset_ned_m, dtype=float)
    if n is None:
        return R, o
    k = marker_map.index(n)
    if k is None:
        ids = marker_map.ids
        raise UserError(f"frame_id {frame_id!r}: marker {n} is not in the map {marker_map.source} "
                        f"({len(ids)} markers, ids {ids.min()}..{ids.max()})")
    m = marker_map.markers[k]
    return R @ m.rotation(), R @ np.asarray(m.xyz_m, dtype=float) + o


def yaw_in_frame(R_ned_frame, yaw_ned: float) -> float:
    """The heading in a frame: from its x axis towards its y, of the body's forward axis."""
    f = np.asarray(R_ned_frame).T @ [math.cos(yaw_ned), math.sin(yaw_ned), 0.0]
    return math.atan2(f[1], f[0])


def yaw_from_frame(R_ned_frame, yaw: float) -> float:
    """The NED heading of forward pointing `yaw` from a frame's x axis towards its y."""
    f = np.asarray(R_ned_frame) @ [math.cos(yaw), math.sin(yaw), 0.0]
    return math.atan2(f[1], f[0])


class ApiNode(F.Node):
    """The node with the script's live reference in place of a mission's trajectory."""

    def __init__(self, *a, reference: LiveReference, first_target_ned_m, **kw):
        super().__init__(*a, **kw)
        self.reference = reference
        self.first_target = np.asarray(first_target_ned_m, dtype=float)
        self.land_requested = False
        self.snapshot_lock = threading.Lock()
        self.snapshot = None  # (pos_ned, vel_ned, yaw_ned, armed, mode, state), written each tick

    def _setup_flight(self, now: float):
        home = self.core.anchor_meas_m[0]
        up = max(MIN_TAKEOFF_M, float(home[2] - self.first_target[2]))
        self.mission = replace(self.mission, altitude_m=up)
        super()._setup_flight(now)
        self._script_plan()

    def _script_plan(self):
        """The take-off the node planned, then the script's live reference instead of its trajectory."""
        top = self.plan.takeoff.sample(self.plan.takeoff.duration_s).pos_m
        self.reference.reset(top)
        self.plan = FlightPlan(self.plan.home_ned_m, self.plan.takeoff, self.plan.takeoff_s, self.reference, math.inf)

    def _anchor_take_off(self, reset_observer: bool = False):
        # The node plans the take-off again from the latest pose until lift-off, from the mission:
        # the script's reference goes back in after it, or the flight would hover out the mission.
        before = self.plan
        super()._anchor_take_off(reset_observer)
        if self.plan is not before:
            self._script_plan()

    def _s_fly(self, now: float):
        if self.land_requested:
            if not self._owning_checks(now):  # a failsafe or Ctrl-C came first: it took over
                return
            self.handover_mode = "AUTO.LAND"
            self._request_handover(now)
            self.goto(now, F.LANDING, "land() asked; PX4 lands")
            self._control(now, hold=True)
            return
        super()._s_fly(now)

    def tick(self, now: float):
        super().tick(now)
        r, tel = self.row, self.link.tel
        if self.core is None:
            return
        # The position reported is the last pose as its source published it (on --pose mavlink PX4's
        # own LOCAL_POSITION_NED, as the log's meas_*), not the observer's estimate, which may sit
        # off it (a filtered pose); the velocity is the observer's.
        pos = (self.core.anchor_meas_m[0] + self.published_offset_m).tolist()
        vel = [r[f"est_v{a}_mps"] for a in "xyz"] if "est_vx_mps" in r else [0.0, 0.0, 0.0]
        with self.snapshot_lock:
            self.snapshot = (np.array(pos, float), np.array(vel, float), tel.yaw_rad, tel.armed, tel.mode, self.state)


class _Sitl:
    """The simulated PX4 as its own process on free loopback ports, as `fly --sitl` starts it
    (node/run.py dry_run), with its ground truth recorded for tests."""

    def __init__(self, speed: float, extra_args=()):
        from .node import run

        ports = run.UdpPorts(3)
        self.node_port, self.truth_port, clock_port = ports.ports
        cmd = run.sitl_command() + ["--bind", "127.0.0.1:0", "--remote", f"127.0.0.1:{self.node_port}",
                                    "--truth-port", str(self.truth_port), "--clock-port", str(clock_port),
                                    "--speed", str(speed), *extra_args]
        self._err = tempfile.TemporaryFile(mode="a+b")
        self._said = run.SimSaid(self._err)
        self.proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=self._err)
        ports.release()
        self.clock = run.SimClock(clock_port, speed)
        self.truth = None
        try:
            if not self.clock.wait_started(lambda: self.proc.poll() is None, run.SIM_START_TIMEOUT_S,
                                           on_poll=self._said.relay):
                last = self._said.relay() or ["(nothing on stderr)"]
                raise UserError(f"the simulator did not start: {last[-1]}")
            self.truth = run.TruthRecorder(self.truth_port)
        except BaseException:
            self.close()
            raise

    def truth_ned_m(self):
        """(simulated time, NED position) of the latest truth sample, or None."""
        s = self.truth.samples if self.truth is not None else []
        return (s[-1][0], np.asarray(s[-1][1], float)) if s else None

    def close(self):
        if self.truth is not None:
            self.truth.close()
        self.proc.terminate()
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        self.clock.close()
        self._err.close()


# What PX4 publishes in Clover(sitl=True): a Clover's EKF2 on its optical flow and rangefinder (height
# within 2 cm), not the dry run's px4-sih (EKF2 on SIH's baro and GPS, 0.8 m of vertical error over
# 10 s). A Clover script flies at 1 m; on px4-sih a 30 s hover there touched the ground on seed 0
# of four and came within 8 cm of it on seed 2 (the true height 0-3.1 m: tests/test_api.py), on
# optical-flow it stays within 0.88-1.13 m. `sitl_estimator="px4-sih"` flies the other.
SITL_ESTIMATOR = "optical-flow"


class Clover:
    """Blocking flight verbs over the node. One Clover per process (it owns Ctrl-C while flying)."""

    def __init__(self, connection: str | None = None, config: Config | str | Path | None = None,
                 sitl: bool = False, speed: float = 1.0, log_path: str | Path | None = None,
                 controller: str | None = None, quiet: bool = True, takeoff_speed_mps: float = 0.5,
                 sitl_estimator: str | None = None, sitl_airframe: str | None = None,
                 target_system: int | None = None):
        from .warmup import say_on_stderr, warm_kernels
        from .node import run
        from .node.link import Link, parse_connection
        from .node.log import FlightLog

        cfg = config if isinstance(config, Config) else load_config(config)
        if connection:
            cfg = replace(cfg, node=replace(cfg.node, connection=connection))
        if target_system is not None:
            if isinstance(target_system, bool) or not isinstance(target_system, int) or not 1 <= target_system <= 255:
                raise UserError(f"target_system is PX4's MAVLink system id, 1..255 (MAV_SYS_ID), got {target_system!r}")
            cfg = replace(cfg, node=replace(cfg.node, target_system=target_system))
        self.sitl = None
        if sitl:
            # PX4's LOCAL_POSITION_NED as the pose, so the simulator's truth stays an independent check.
            cfg = replace(cfg, node=replace(cfg.node, pose="mavlink", preflight_timeout_s=max(
                cfg.node.preflight_timeout_s, 60.0)))
        elif cfg.node.pose == "sitl":
            raise UserError("pose 'sitl' reads the simulator's ground truth: use Clover(sitl=True)")
        parse_connection(cfg.node.connection)
        self.controller = controller or cfg.control.controller
        # A script has no log handler: a cold compile (10-60 s after an install) says so on stderr.
        warm_kernels(cfg, [self.controller], sitl=sitl, camera=cfg.node.pose == "aruco", say=say_on_stderr)
        if sitl:
            # The simulated PX4 with a Clover's height source unless told (SITL_ESTIMATOR), sih's airframe.
            self.sitl = _Sitl(speed, [a for k, v in (("--estimator", sitl_estimator or SITL_ESTIMATOR),
                                                     ("--airframe", sitl_airframe)) if v for a in (k, v)])
            cfg = replace(cfg, node=replace(cfg.node, connection=f"udpin:127.0.0.1:{self.sitl.node_port}"))
            self.clock = self.sitl.clock
        else:
            from .clock import MonotonicClock
            self.clock = MonotonicClock()
        self.cfg, self.quiet, self.takeoff_speed_mps = cfg, quiet, takeoff_speed_mps
        self.log_path = Path(log_path) if log_path else run.default_log_path(cfg)
        self.link = Link(cfg.node.connection, cfg.node.system_id, cfg.node.component_id,
                         cfg.node.target_system or None, signing_key=run.signing_key(cfg))
        self.pose = run.make_pose(cfg, self.link, None, self.clock, cfg.vision.camera)
        self.log = FlightLog(self.log_path)
        self.node: ApiNode | None = None
        self.thread: threading.Thread | None = None
        self.result = None
        self.reference: LiveReference | None = None
        self._last_pose = None
        self._closed = False
        self._old_sigint = None
        atexit.register(self.close)

    # ------------------------------------------------------------------ the node's thread
    def _start(self, first_target_ned):
        from .node.status import Status

        self.reference = LiveReference(first_target_ned)
        mission = _ApiMission(trajectory="hover", takeoff_speed_mps=self.takeoff_speed_mps,
                              hover_after_takeoff_s=0.5)
        self.node = ApiNode(self.cfg, self.link, self.pose, mission, self.clock, self.log, self.controller,
                            Status(self.quiet), reference=self.reference, first_target_ned_m=first_target_ned)
        if threading.current_thread() is threading.main_thread():
            # Ctrl-C: the node lands (as `fly` does), the script gets its KeyboardInterrupt, and
            # close() (at exit at the latest) waits for the landing. A second one leaves PX4 landing.
            def on_sigint(signum, frame):
                self.node.interrupts += 1
                raise KeyboardInterrupt

            self._old_sigint = signal.signal(signal.SIGINT, on_sigint)
        self.thread = threading.Thread(target=self._run, name="clover-stsmc-node", daemon=True)
        self.thread.start()

    def _run(self):
        try:
            self.result = self.node.run()
        except BaseException as exc:  # noqa: BLE001 - said to the script, which is waiting on us
            self.result = exc

    def _alive(self) -> bool:
        return self.thread is not None and self.thread.is_alive()

    def _check_flying(self):
        if self.node is None:
            raise UserError("not flying: start with navigate(..., auto_arm=True)")
        if not self._alive() or self.node.state in F.TERMINAL:
            raise FlightEnded(f"the flight ended: {self.node.state} ({self.node.reason})")

    def _sleep(self):
        time.sleep(0.02)

    # ------------------------------------------------------------------ frames
    def _pos_yaw_ned(self):
        t = self._snapshot()
        return t[0], t[2]

    def _marker_map(self):
        """The map the aruco_N frames come from: the configuration's (the dry run's cmit without one)."""
        if getattr(self, "_map", None) is None:
            from .vision.maps import load_map

            path = self.cfg.vision.map or ("cmit" if self.sitl is not None else None)
            if path is None:
                raise UserError("frame_id aruco_N is marker N of the map: give the map (vision.map in the "
                                "configuration, or config=...)")
            self._map = load_map(path, self.cfg.vision.dictionary)
        return self._map

    def _frame(self, frame_id: str):
        """frame_in_ned for this flight's map and camera alignment; a frame not known: one line."""
        if frame_id not in FRAMES and marker_frame_id(frame_id) is None:
            raise UserError(f"frame_id {frame_id!r} is not one of {', '.join(FRAMES)} or aruco_N (a marker of "
                            f"the map)")
        offset = getattr(self.pose, "map_offset_ned_m", None)
        return frame_in_ned(frame_id, self.cfg.vision, self._marker_map() if marker_frame_id(frame_id) is not None
                            else None, offset)

    def _to_ned(self, x, y, z, frame_id: str) -> np.ndarray:
        fixed = self._frame(frame_id)
        if fixed is not None:
            return fixed[0] @ np.array([x, y, z], dtype=float) + fixed[1]
        if frame_id == "ned":
            return np.array([x, y, z], dtype=float)
        pos, yaw = self._pos_yaw_ned()
        base = self.reference.target() if frame_id == "navigate_target" and self.reference is not None else pos
        c, s = math.cos(yaw), math.sin(yaw)
        # body FLU: forward along the heading, left 90 deg anticlockwise seen from above (NED: -90 deg)
        return base + np.array([c * x + s * y, s * x - c * y, -z])

    def _set_yaw(self, yaw, frame_id: str) -> None:
        """The heading the node holds from now on: yaw in frame_id (aruco_map/map: from the map's x axis
        anticlockwise; ned: PX4's heading; body, navigate_target: relative to the heading now)."""
        if not isinstance(yaw, (int, float)) or math.isinf(yaw):
            raise UserError(f"yaw is an angle in radians or NaN (keep the heading), got {yaw!r}")
        if math.isnan(yaw):
            return
        fixed = self._frame(frame_id)
        if fixed is not None:
            ned = yaw_from_frame(fixed[0], yaw)
        elif frame_id == "ned":
            ned = float(yaw)
        else:
            now = self.node.yaw_sp_rad if self.node.yaw_sp_rad is not None else self.node.home_yaw
            ned = now - yaw  # FLU: positive to the left, anticlockwise from above
        self.node.yaw_sp_rad = math.atan2(math.sin(ned), math.cos(ned))

    def _from_ned(self, p, frame_id: str, velocity: bool = False) -> np.ndarray:
        fixed = self._frame(frame_id) if frame_id not in ("body", "navigate_target") else None
        if fixed is not None:
            return fixed[0].T @ (np.asarray(p, float) - (0.0 if velocity else fixed[1]))
        if frame_id == "ned":
            return np.asarray(p, float)
        raise UserError(f"get_telemetry's frame_id is one of aruco_map, map, ned, aruco_N; got {frame_id!r}")

    # ------------------------------------------------------------------ telemetry
    def _snapshot(self):
        if self.node is not None and self.node.snapshot is not None:
            with self.node.snapshot_lock:
                return self.node.snapshot
        if self.node is None:  # before the node runs, the script reads the link itself
            deadline = time.monotonic() + 30.0
            while True:
                now = self.clock.now()
                self.link.poll(now)
                for m in self.pose.poll(now):
                    self._last_pose = np.asarray(m.pos_ned_m, float)
                tel = self.link.tel
                # Armed and the mode are the last HEARTBEAT's: a pose (the camera's, or PX4's own at
                # 30 Hz against its 1 Hz heartbeat) may come first, and 'UNKNOWN' is no answer.
                if self._last_pose is not None and math.isfinite(tel.heartbeat_t):
                    return self._last_pose, np.zeros(3), tel.yaw_rad, tel.armed, tel.mode, "IDLE"
                if time.monotonic() > deadline:
                    if self._last_pose is not None:
                        raise FlightEnded(f"no HEARTBEAT from PX4{self._system()} on {self.cfg.node.connection}")
                    raise FlightEnded(f"no pose from '{self.pose.name}' on {self.cfg.node.connection}")
                self._sleep()
        while self.node.snapshot is None:
            if not self._alive():
                raise FlightEnded(f"the flight ended: {self.node.state} ({self.node.reason})")
            self._sleep()
        with self.node.snapshot_lock:
            return self.node.snapshot

    def _system(self) -> str:
        ts = self.cfg.node.target_system
        return f" (system {ts})" if ts else ""

    def get_telemetry(self, frame_id: str = "aruco_map") -> Telemetry:
        p = self._from_ned(np.zeros(3), frame_id)  # the frame_id's one-line error before any wait
        pos, vel, yaw, armed, mode, state = self._snapshot()
        p, v = self._from_ned(pos, frame_id), self._from_ned(vel, frame_id, velocity=True)
        if frame_id != "ned":
            yaw = yaw_in_frame(self._frame(frame_id)[0], yaw)
        return Telemetry(frame_id, *map(float, p), *map(float, v), float(yaw), bool(armed), str(mode), state)

    # ------------------------------------------------------------------ the verbs
    def navigate(self, x: float = 0.0, y: float = 0.0, z: float = 0.0, speed: float = 0.5,
                 frame_id: str = "aruco_map", auto_arm: bool = False, yaw: float = math.nan) -> None:
        """Fly a straight line to (x, y, z), the reference never faster than `speed` (m/s); returns at
        once. The first call needs auto_arm=True: it arms, climbs straight up to the target's
        height and returns once airborne (in FLY); the line to the target starts then. yaw (rad,
        in frame_id; NaN, the default: keep the heading) turns the vehicle, PX4 slewing to it."""
        if not (isinstance(speed, (int, float)) and 0 < speed <= 5):
            raise UserError(f"speed must be in (0, 5] m/s, got {speed!r}")
        target = self._to_ned(x, y, z, frame_id)
        if not np.all(np.isfinite(target)):
            raise UserError(f"navigate needs finite x, y, z, got {(x, y, z)}")
        if self.node is None:
            if not auto_arm:
                raise UserError("the vehicle is on the ground: the first navigate needs auto_arm=True")
            self._start(target)
            while self.node.state != F.FLY:
                self._check_flying()
                self._sleep()
        self._check_flying()
        self._set_yaw(yaw, frame_id)
        self.reference.go_to(target, float(speed), NAVIGATE_ACCEL_MPS2)

    def set_position(self, x: float = 0.0, y: float = 0.0, z: float = 0.0, frame_id: str = "aruco_map",
                     yaw: float = math.nan) -> None:
        """Move the reference to (x, y, z) as fast as the node flies a jump (2 m/s, 2 m/s^2), smoothly;
        yaw as navigate's."""
        self._check_flying()
        self._set_yaw(yaw, frame_id)
        self.reference.go_to(self._to_ned(x, y, z, frame_id), SET_POSITION_SPEED_MPS, SET_POSITION_ACCEL_MPS2)

    def navigate_wait(self, x: float = 0.0, y: float = 0.0, z: float = 0.0, speed: float = 0.5,
                      frame_id: str = "aruco_map", auto_arm: bool = False, tolerance: float = 0.2,
                      timeout_s: float = 60.0, yaw: float = math.nan) -> Telemetry:
        """navigate, then wait (node clock, i.e. simulated time in a dry run) until within tolerance
        (m) of the target; TimeoutError after timeout_s."""
        self.navigate(x, y, z, speed, frame_id, auto_arm, yaw)
        target = self.reference.target()
        t_end = self.clock.now() + timeout_s
        while True:
            self._check_flying()
            pos = self._snapshot()[0]
            if np.linalg.norm(pos - target) < tolerance:
                return self.get_telemetry()
            if self.clock.now() > t_end:
                raise TimeoutError(f"not within {tolerance:g} m of the target after {timeout_s:g} s "
                                   f"({np.linalg.norm(pos - target):.2f} m away)")
            self._sleep()

    def wait(self, seconds: float) -> None:
        """Sleep on the node's clock (simulated seconds in a dry run), failing if the flight ends."""
        t_end = self.clock.now() + seconds
        while self.clock.now() < t_end:
            if self.node is not None:
                self._check_flying()
            self._sleep()

    def land(self, timeout_s: float = 120.0):
        """Hand over to PX4's AUTO.LAND and wait for the disarm; the node's FlightResult."""
        self._check_flying()
        self.node.land_requested = True
        self.thread.join(timeout_s)
        if self._alive():
            raise TimeoutError(f"still {self.node.state} after {timeout_s:g} s")
        return self._finish()

    def _finish(self):
        if isinstance(self.result, BaseException):
            raise FlightEnded(f"the node failed: {self.result!r}")
        if self.result.state != F.DONE:
            raise FlightEnded(f"the flight ended: {self.result.state} ({self.result.reason})")
        return self.result

    def sim_truth(self, frame_id: str = "aruco_map"):
        """The simulator's true position (dry runs only), in frame_id; None before the first sample."""
        if self.sitl is None:
            raise UserError("sim_truth is the simulator's: use Clover(sitl=True)")
        s = self.sitl.truth_ned_m()
        return None if s is None else self._from_ned(s[1], frame_id)

    def close(self):
        """Land if flying (as Ctrl-C would), wait for the node, free the ports. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._alive():
                if self.node.state in F.OWNING:
                    self.node.land_requested = True
                elif self.node.state not in F.TERMINAL and self.node.state not in (F.LANDING, F.HANDOVER,
                                                                                    F.LANDED_WAIT):
                    self.node.interrupts += 1
                self.thread.join(self.cfg.node.land_timeout_s + 30.0)
        finally:
            if self._old_sigint is not None and threading.current_thread() is threading.main_thread():
                signal.signal(signal.SIGINT, self._old_sigint)
            self.log.close()
            self.pose.close()
            self.link.close()
            if self.sitl is not None:
                self.sitl.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
