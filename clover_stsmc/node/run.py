"""Wiring the node: a real flight, the dry run against a separate sitl process, and the in-process
lockstep run on a virtual clock (node and simulator stepped together, faster than real time)."""

from __future__ import annotations

import json
import math
import signal
import socket
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

from ..clock import SimClock, VirtualClock
from ..config import Config, with_airframe_drag
from ..errors import UserError
from ..udp import UdpListener
from .flight import FlightResult, Node
from .link import Link
from .log import FlightLog
from .mission import Mission
from .pose import MavlinkPose, SitlTruthPose
from .status import Status


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A port free on loopback now: a real PX4 SITL or another test may hold 14540/14580."""
    s = socket.socket(socket.AF_INET, kind)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def free_tcp_port() -> int:
    return free_port(socket.SOCK_STREAM)


def with_sitl_vision(cfg: Config) -> Config:
    """A dry run with the camera flies the shipped 10x10 map unless told otherwise."""
    return cfg if cfg.vision.map else replace(cfg, vision=replace(cfg.vision, map="cmit"))


def map_centre_ned(map_path: str, dictionary: str | None = None, placement: str = "floor",
                   ceiling_height_m: float | None = None) -> tuple:
    """Where the simulated vehicle stands: under the middle of the map (on the floor, or under a
    ceiling map), so the camera sees it once airborne."""
    import numpy as np

    from ..vision.maps import load_map, map_frame_in_ned

    lo, hi = load_map(map_path, dictionary).bounds_m()
    R, origin = map_frame_in_ned(placement, ceiling_height_m or 0.0)
    c = R @ np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, 0.0]) + origin
    return float(c[0]), float(c[1])


def signing_key(cfg: Config) -> bytes | None:
    if not cfg.node.signing_key:
        return None
    from ..signing import load_key

    return load_key(cfg.node.signing_key)


def default_log_path(cfg: Config) -> Path:
    return Path(cfg.node.log_dir) / time.strftime("flight-%Y%m%d-%H%M%S.csv")


def free_udp_port() -> int:
    return free_port(socket.SOCK_DGRAM)


class UdpPorts:
    """n distinct free loopback UDP ports, held bound until release(): a socket binding port 0
    meanwhile (our own simulator's, its camera's) cannot be handed one of them, nor can two be
    the same. Release just before the real receivers bind."""

    def __init__(self, n: int):
        self._socks = []
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            self._socks.append(s)
        self.ports = [s.getsockname()[1] for s in self._socks]

    def release(self):
        for s in self._socks:
            s.close()
        self._socks = []


def make_pose(cfg: Config, link: Link, truth_port: int | None, clock=None, camera_spec: str | None = None):
    kind = cfg.node.pose
    if kind == "mavlink":
        return MavlinkPose(link, cfg.node.pose_velocity_blend_rad_s)
    if kind == "aruco":
        from .pose import build_aruco_pose

        # Real time: detection on a worker thread, off the 100 Hz tick. Lockstep (a virtual clock
        # that moves only when the loop sleeps) stays synchronous, so its flights are repeatable.
        return build_aruco_pose(cfg.vision, link, clock, camera_spec, threaded=not isinstance(clock, VirtualClock))
    if kind == "sitl":
        if truth_port is None:
            raise UserError("--pose sitl reads the simulator's ground truth: use it with --sitl")
        nc = cfg.node
        return SitlTruthPose(truth_port, nc.sitl_pose_noise_m, nc.sitl_pose_latency_s, nc.sitl_pose_rate_hz)
    raise UserError(f"pose source {kind!r} is not available in this version; use mavlink or sitl")


def fly(cfg: Config, mission: Mission, clock, log_path: Path, controller: str | None = None,
        quiet: bool = False, truth_port: int | None = None, status_stream=None,
        camera_spec: str | None = None) -> FlightResult:
    nc = cfg.node
    # The control loop wakes every 10 ms; a pose thread in Python code held the GIL for up to
    # Python's 5 ms switch interval before the loop got it back (on a slow CPU, the overruns).
    sys.setswitchinterval(min(sys.getswitchinterval(), 5e-4))
    link = Link(nc.connection, nc.system_id, nc.component_id, nc.target_system or None, signing_key=signing_key(cfg))
    pose = None
    log = None
    try:
        pose = make_pose(cfg, link, truth_port, clock, camera_spec)
        log = FlightLog(log_path)
        status = Status(quiet, status_stream)
        node = Node(cfg, link, pose, mission, clock, log, controller, status)
        result = node.run()
        status.done()
        return result
    finally:
        if log is not None:
            log.close()
        if pose is not None:
            pose.close()
        link.close()


def sitl_command() -> list[str]:
    """`python -m sitl`, but of the sitl package this node imports: -m looks in the current
    folder first, and a stale checkout there (a `sitl/` of another version) once answered
    "unrecognized arguments" to a fresh install."""
    import importlib.util

    root = str(Path(importlib.util.find_spec("sitl").origin).resolve().parent.parent)
    return [sys.executable, "-c", "import sys; sys.path.insert(0, sys.argv.pop(1)); "
            "from sitl.__main__ import main; sys.exit(main())", root]


def dry_run(cfg: Config, mission: Mission, log_path: Path, controller: str | None = None, quiet: bool = False,
            scenario: str | None = None, speed: float = 1.0, paper_disturbance: bool = False,
            sitl_args=()) -> FlightResult:
    """Start the simulated PX4 as its own process on free loopback ports and fly against it, on
    the simulator's clock (see SimClock): a busy machine makes the dry run slower, not worse."""
    import tempfile

    ports = UdpPorts(3)
    node_port, truth_port, clock_port = ports.ports
    cmd = sitl_command() + ["--bind", "127.0.0.1:0", "--remote", f"127.0.0.1:{node_port}",
                            "--truth-port", str(truth_port), "--clock-port", str(clock_port), "--speed", str(speed)]
    if scenario:
        cmd += ["--scenario", scenario]
    if paper_disturbance:
        cmd += ["--paper-disturbance"]
    cmd += list(sitl_args)  # e.g. --estimator px4-sih --airframe sih
    if cfg.node.signing_key:
        cmd += ["--signing-key", cfg.node.signing_key]
    camera_spec = None
    if cfg.node.pose == "aruco":
        cfg = with_sitl_vision(cfg)
        cam_port = free_tcp_port()
        cmd += ["--map", cfg.vision.map, "--camera-port", str(cam_port),
                "--spawn-ned", ",".join(f"{v:g}" for v in map_centre_ned(
                    cfg.vision.map, cfg.vision.dictionary, cfg.vision.placement, cfg.vision.ceiling_height_m))]
        if cfg.vision.dictionary:  # the node's: the simulated camera prints the same markers
            cmd += ["--dictionary", cfg.vision.dictionary]
        if cfg.vision.camera_info:
            cmd += ["--camera-info", cfg.vision.camera_info]
        camera_spec = f"sitl:127.0.0.1:{cam_port}"
    # The simulator's stderr goes to a file, not an unread pipe (which, once full, would stall it);
    # what it says while starting is passed on at once, the rest when the flight is over. Append
    # mode: our reads move no write position of the simulator's.
    sim_err = tempfile.TemporaryFile(mode="a+b")
    said = SimSaid(sim_err)
    # Its own session: a Ctrl-C at the terminal, or a SIGTERM to the process group (timeout,
    # systemd, a launcher), is the node's to land on, not the simulated vehicle's to vanish on.
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=sim_err, text=True, start_new_session=True)
    clock = None
    try:
        cfg = replace(cfg, node=replace(cfg.node, connection=f"udpin:127.0.0.1:{node_port}",
                                        preflight_timeout_s=max(cfg.node.preflight_timeout_s, 60.0)))
        ports.release()
        clock = SimClock(clock_port, speed)
        # The simulator compiles its kernels on a first run (it says so; tens of seconds, minutes on
        # a Pi). The node's link and pre-flight timeouts start once it runs, so none races a compile.
        if not clock.wait_started(lambda: proc.poll() is None, SIM_START_TIMEOUT_S, on_poll=said.relay):
            last = said.relay() or ["(nothing on stderr)"]
            if proc.poll() is not None:
                raise UserError(f"the simulator did not start: {last[-1]}")
            raise UserError(f"the simulator did not start within {SIM_START_TIMEOUT_S:.0f} s; its last words: "
                            f"{last[-1]}")
        if cfg.node.pose == "sitl":
            return fly(cfg, mission, clock, log_path, controller, quiet, truth_port, camera_spec=camera_spec)
        rec = TruthRecorder(truth_port)
        try:
            result = fly(cfg, mission, clock, log_path, controller, quiet, None, camera_spec=camera_spec)
        finally:
            rec.close()
        return score_against_truth(result, [(clock.to_node(t), p) for t, p in rec.samples],
                                   truth_offset(result, cfg.node.pose, rec.origin_ned_m))
    finally:
        ports.release()
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
        if clock is not None:
            clock.close()
        lines, unsaid = said.rest()
        sim_err.close()
        for line in unsaid:
            if line.startswith("sitl:"):
                print(line, file=sys.stderr)
        if proc.returncode not in (0, -signal.SIGTERM, None) and lines:
            print(f"sitl: exited with code {proc.returncode}: {lines[-1]}", file=sys.stderr)


SIM_START_TIMEOUT_S = 900.0  # a hang guard, not a compile's budget: a Pi compiles for minutes


class SimSaid:
    """What the simulator wrote to its stderr file, line by line, each line once."""

    def __init__(self, f):
        self.f, self.pos, self.seen = f, 0, []

    def _new(self) -> list[str]:
        self.f.seek(self.pos)
        data = self.f.read()
        end = data.rfind(b"\n") + 1  # whole lines only; a half-written one waits
        self.pos += end
        return data[:end].decode(errors="replace").splitlines()

    def relay(self) -> list[str]:
        """Pass on what it said since the last look (its 'compiling' line); all it said so far."""
        for line in self._new():
            print(line, file=sys.stderr, flush=True)
            self.seen.append(line)
        return self.seen

    def rest(self) -> tuple[list[str], list[str]]:
        """(everything it said, what was not passed on yet), a last partial line included."""
        new = self._new()
        self.f.seek(self.pos)
        tail = self.f.read().decode(errors="replace").strip()
        new += [tail] if tail else []
        return self.seen + new, new


def lockstep(cfg: Config, mission: Mission, log_path: Path, controller: str | None = None, quiet: bool = True,
             scenario=None, on_step=None, server_hook=None) -> FlightResult:
    """Node and simulator in one process on one virtual clock, over real UDP on loopback.

    `on_step(server)` runs after every physics step (fault injection); `server_hook(server)` once at start.
    """
    from sitl.autopilot import Autopilot
    from sitl.mavlink_server import Endpoint, SitlServer
    from sitl.physics import VehicleBatch
    from sitl.scenario import Scenario
    from sitl.vehicle import load_airframe

    sc = scenario or Scenario()
    ports = UdpPorts(2)
    node_port, truth_port = ports.ports
    airframe = load_airframe(sc.airframe)
    cfg = with_airframe_drag(cfg, airframe)  # the observer's drag model, where the configuration gives none
    vb = VehicleBatch(airframe, 1, sc.rate_hz, disturbance=sc.disturbance, seed=sc.seed)
    camera_spec = None
    map_path = None
    if cfg.node.pose == "aruco":
        cfg = with_sitl_vision(cfg)
        map_path = sc.map or cfg.vision.map
        vb.state[:, 0:2] = (map_centre_ned(map_path, cfg.vision.dictionary, cfg.vision.placement,
                                           cfg.vision.ceiling_height_m) if sc.spawn_ned_m == (0.0, 0.0)
                            else sc.spawn_ned_m)
    else:
        vb.state[:, 0:2] = sc.spawn_ned_m
    ap = Autopilot(vb, preflight_failure=sc.preflight_failure)
    srv = SitlServer(ap, Endpoint("127.0.0.1", 0), Endpoint("127.0.0.1", node_port), Endpoint("127.0.0.1", truth_port),
                     position_noise_m=sc.position_noise_m, attitude_noise_rad=sc.attitude_noise_rad, seed=sc.seed,
                     signing_key=signing_key(cfg), estimator=sc.estimator, vision_feed_hz=sc.vision_feed_hz)
    if map_path is not None:
        from sitl.camera import make_camera_server

        srv.camera = make_camera_server(map_path, sc.camera_info or cfg.vision.camera_info, sc.camera, 0, sc.seed,
                                        cfg.vision.dictionary)
        camera_spec = f"sitl:127.0.0.1:{srv.camera.port}"
    if sc.faults:
        from sitl.faults import FaultInjector

        srv.faults = FaultInjector(srv, sc.faults, sc.seed)
    if server_hook is not None:
        server_hook(srv)

    truth: list = []

    def advance(t_s: float):
        while srv.t_s < t_s:
            srv.step()
            if len(truth) == 0 or srv.t_s - truth[-1][0] >= 0.01:
                truth.append((srv.t_s, srv.v.pos_ned_m[0].tolist()))
            if on_step is not None:
                on_step(srv)

    cfg = replace(cfg, node=replace(cfg.node, connection=f"udpin:127.0.0.1:{node_port}"))
    ports.release()
    try:
        result = fly(cfg, mission, VirtualClock(0.0, advance), log_path, controller, quiet, truth_port,
                     camera_spec=camera_spec)
        result = score_against_truth(result, truth, truth_offset(result, cfg.node.pose, srv.ekf.origin_ned_m.tolist()))
        result.server = srv
        return result
    finally:
        srv.close()


class TruthRecorder:
    """The simulator's ground truth, kept beside the flight only to score it afterwards (the
    node never sees it): (simulated time, position) as the simulator stamped them."""

    def __init__(self, port: int):
        self.samples: list = []
        self.origin_ned_m = [0.0, 0.0, 0.0]  # PX4's local origin in the truth's frame
        self._rx = UdpListener(port, self._on_datagram, "truth")

    def _on_datagram(self, data: bytes):
        try:
            rec = json.loads(data)
            self.samples.append((float(rec["t_s"]), rec["pos_ned_m"]))
            self.origin_ned_m = rec.get("px4_origin_ned_m", self.origin_ned_m)
        except (ValueError, KeyError, TypeError):
            pass

    def close(self):
        self._rx.close()


def truth_offset(result: FlightResult, pose: str, px4_origin_ned_m) -> list:
    """Where the node's frame's origin lies in the simulator's: the map's offset the camera aligned
    at its first pose; PX4's local origin for a flight on PX4's position; else none (the camera's
    map frame, which is the simulator's)."""
    if result.switch is not None:
        return list(result.switch["offset_ned_m"])
    return list(px4_origin_ned_m) if pose == "mavlink" else [0.0, 0.0, 0.0]


def score_against_truth(result: FlightResult, samples: list, offset_ned_m=(0.0, 0.0, 0.0)) -> FlightResult:
    """RMS and max of |true position - reference| over the FLY rows of the log, the truth taken
    into the node's frame (minus `offset_ned_m`)."""
    import numpy as np

    from .log import read_log

    if len(samples) < 2:
        return result
    log = read_log(result.log_path)
    t_truth = np.array([s[0] for s in samples])
    p_truth = np.array([s[1] for s in samples], dtype=float) - np.asarray(offset_ned_m, dtype=float)
    errs = []
    for k, state in enumerate(log["state"]):
        if state != "FLY":
            continue
        try:
            t = float(log["t_s"][k])
            ref = np.array([float(log[f"ref_{a}_m"][k]) for a in "xyz"])
        except ValueError:
            continue
        if not t_truth[0] <= t <= t_truth[-1]:
            continue
        truth = np.array([np.interp(t, t_truth, p_truth[:, i]) for i in range(3)])
        errs.append(float(np.linalg.norm(truth - ref)))
    if errs:
        from .log import write_summary

        result.truth_rms_error_m = float(np.sqrt(np.mean(np.square(errs))))
        result.truth_max_error_m = float(np.max(errs))
        write_summary(result.log_path, result)  # the summary JSON with the true-position figures too
    return result


def summary_lines(result: FlightResult, controller: str) -> list[str]:
    lines = [f"flight: {result.state} ({result.reason}); exit {result.exit_code}"]
    if result.rms_error_m is not None:
        lines.append(f"tracking ({controller}): RMS {result.rms_error_m * 100:.2f} cm, max {result.max_error_m * 100:.2f} cm"
                     " (measured position)")
    if result.truth_rms_error_m is not None:
        lines.append(f"tracking, true position: RMS {result.truth_rms_error_m * 100:.2f} cm, "
                     f"max {result.truth_max_error_m * 100:.2f} cm")
    sw = result.switch
    if sw is not None:
        d = sw["offset_ned_m"]
        res = "" if sw["residual_m"] is None else f"; camera vs PX4 after it {sw['residual_m'] * 100:.1f} cm (median)"
        lines.append(f"camera took over from PX4's position at {sw['height_m'] or 0:.2f} m: map frame offset "
                     f"{math.hypot(*d) :.3f} m{res}")
    o = result.oscillation
    if "tilt_sp_p95_deg" in o:
        peak = (f"strongest 0.5-3 Hz line in u {o['peak_hz']:.2f} Hz at {o['peak_ratio']:.1f}x the band's median"
                if o["peak_ratio"] == o["peak_ratio"] else "flight too short for a 0.5-3 Hz spectrum")
        lines.append(f"oscillation: tilt setpoint p95 {o['tilt_sp_p95_deg']:.1f} deg, u total variation "
                     f"{o['u_tv_per_s']:.1f} m/s^2 per s, {peak}")
    if o.get("backoffs"):
        lines.append(f"oscillation failsafe: super-twisting gains backed off {o['backoffs']} time(s)")
    lp = result.loop
    if "rate_hz" in lp:
        lines.append(f"loop: {lp['rate_hz']:.1f} Hz, period error p50 {lp['period_error_p50_ms']:.2f} ms, "
                     f"p99 {lp['period_error_p99_ms']:.2f} ms, overruns {lp['overruns']} of {lp['ticks']}")
    lines.append(f"log: {result.log_path}")
    from .log import summary_path

    if summary_path(result.log_path).exists():
        lines.append(f"summary: {summary_path(result.log_path)}")
    return lines
