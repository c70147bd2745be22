"""The Clover's real take-off: no marker is in view on its legs, PX4's EKF2 has only what it is aided
by, PX4 refuses the modes its estimate cannot fly, and the node never arms on a position PX4 does
not have. The simulated PX4 over real UDP on 127.0.0.1; the camera's frames rendered from the cmit
map and decoded by OpenCV's ArUco detector."""

from __future__ import annotations

import math
import threading
import time
from dataclasses import replace

import numpy as np
import pytest
from pymavlink import mavutil

from clover_stsmc.config import Config
from clover_stsmc.node import run
from clover_stsmc.node.log import read_log
from clover_stsmc.node.mission import Mission
from clover_stsmc.vision.camera import clover_camera
from clover_stsmc.vision.estimator import PoseEstimator
from clover_stsmc.vision.maps import load_map
from sitl.autopilot import Autopilot
from sitl.camera import CameraConfig, SyntheticCamera
from sitl.estimator import MODELS
from sitl.faults import Fault
from sitl.mavlink_server import Endpoint, SitlServer
from sitl.physics import VehicleBatch
from sitl.scenario import Scenario
from sitl.vehicle import load_airframe
from tests.sitl_helpers import command

CMIT = load_map("cmit")
CENTRE = run.map_centre_ned("cmit")
M = mavutil.mavlink


def aruco_cfg(**vision):
    cfg = Config()
    return replace(cfg, node=replace(cfg.node, pose="aruco"), vision=replace(cfg.vision, map="cmit", **vision))


# ------------------------------------------------------------------------------------------ the sitl
def test_the_ground_camera_sees_no_marker_and_a_raised_one_does():
    cam = SyntheticCamera(CMIT, clover_camera())
    est = PoseEstimator(CMIT, clover_camera())
    on_legs = cam.render([CENTRE[0], CENTRE[1], 0.0], np.eye(3))
    assert est.estimate(on_legs, 0.0) is None  # as a Clover standing over its map
    pad = np.array([CENTRE[0], CENTRE[1], -1.0])
    seen = est.estimate(cam.render(pad, np.eye(3)), 0.1)
    assert seen is not None and np.linalg.norm(seen.pos_ned_m - pad) < 0.05


class Px4:
    """The simulated PX4 (sih airframe) on a thread at 4x real time, a pymavlink client beside it."""

    def __init__(self, estimator: str, spawn=(0.0, 0.0)):
        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
        vb = VehicleBatch(load_airframe("sih"), 1)
        vb.state[:, 0:2] = spawn
        self.srv = SitlServer(Autopilot(vb), Endpoint("127.0.0.1", 0),
                              Endpoint("127.0.0.1", self.conn.port.getsockname()[1]), estimator=MODELS[estimator])
        self.th = threading.Thread(target=self.srv.run, kwargs={"speed": 4.0}, daemon=True)
        self.th.start()
        assert self.conn.wait_heartbeat(timeout=10) is not None

    def latest(self, kind: str, timeout: float = 3.0):
        got, deadline = None, time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = self.conn.recv_match(blocking=True, timeout=0.1)
            if m is not None and m.get_type() == kind:
                got = m
                if self.conn.recv_match(type=kind, blocking=False) is None:
                    return got
        return got

    def set_mode(self, main: int, sub: int = 0) -> int:
        return command(self.conn, M.MAV_CMD_DO_SET_MODE, 1, main, sub)

    def close(self):
        self.srv.running = False
        self.th.join(timeout=5)
        self.srv.close()
        self.conn.close()


@pytest.fixture
def px4_on_vision():
    p = Px4("vision", spawn=CENTRE)
    yield p
    p.close()


def test_px4_on_vision_alone_dead_reckons_until_vision_and_says_so(px4_on_vision):
    p = px4_on_vision
    status = p.latest("ESTIMATOR_STATUS")
    assert status is not None and status.flags == 0xC1  # attitude, vertical AGL, constant-position mode
    first = p.latest("LOCAL_POSITION_NED")
    t0 = p.srv.t_s
    while p.srv.t_s < t0 + 10.0:  # 10 simulated seconds, however busy the machine
        time.sleep(0.05)
    later = p.latest("LOCAL_POSITION_NED")
    assert first is not None and later is not None  # still sent, as a real PX4 sends it
    drift = math.hypot(later.x - first.x, later.y - first.y)
    assert drift > 0.1, f"dead reckoning moved only {drift:.3f} m in 10 s"
    # nowhere near the vehicle, which stands at the map's centre
    assert math.hypot(later.x - CENTRE[0], later.y - CENTRE[1]) > 1.0
    # PX4 v1.15's mode requirements: LAND wants a local position, LOITER a local and a global one
    assert p.set_mode(4, 6) == M.MAV_RESULT_DENIED
    assert p.set_mode(4, 3) == M.MAV_RESULT_DENIED
    assert p.set_mode(3) == M.MAV_RESULT_DENIED  # POSCTL
    assert p.srv.ap.mode == "AUTO.LOITER"  # unchanged since boot


def test_vision_gives_px4_its_position_in_the_map_frame(px4_on_vision):
    p = px4_on_vision
    boot_ms = p.latest("ATTITUDE").time_boot_ms
    t_end = time.monotonic() + 1.0
    while time.monotonic() < t_end:  # 30 Hz of the true pose, stamped in PX4's boot clock
        boot_ms = p.latest("ATTITUDE", 0.2).time_boot_ms
        p.conn.mav.vision_position_estimate_send(boot_ms * 1000, CENTRE[0], CENTRE[1], 0.0, 0.0, 0.0, 0.0)
        time.sleep(0.008)
    status = p.latest("ESTIMATOR_STATUS", 2.0)
    pos = p.latest("LOCAL_POSITION_NED")
    assert status.flags & 8 and not status.flags & 128, hex(status.flags)
    assert math.hypot(pos.x - CENTRE[0], pos.y - CENTRE[1]) < 0.2
    assert p.set_mode(4, 6) == M.MAV_RESULT_ACCEPTED  # LAND: a local position now
    assert p.set_mode(4, 3) == M.MAV_RESULT_DENIED  # LOITER: still no global one indoors


def test_px4_on_optical_flow_starts_at_the_take_off_point():
    p = Px4("optical-flow", spawn=CENTRE)
    try:
        status = p.latest("ESTIMATOR_STATUS")
        pos = p.latest("LOCAL_POSITION_NED")
        assert status.flags & 8 and not status.flags & 128
        assert math.hypot(pos.x, pos.y) < 1.0, (pos.x, pos.y)  # PX4's origin where EKF2 started, not the map's
        assert abs(pos.z) < 0.1
        assert p.set_mode(4, 6) == M.MAV_RESULT_ACCEPTED
        assert p.set_mode(4, 3) == M.MAV_RESULT_DENIED  # no GPS, no global position
    finally:
        p.close()


# ------------------------------------------------------------------------------------------ the node
def test_no_marker_in_view_and_no_px4_position_refuses_to_arm(tmp_path):
    sc = Scenario(airframe="sih", estimator=MODELS["vision"], camera=CameraConfig())
    res = run.lockstep(aruco_cfg(), Mission(trajectory="hover", duration_s=5.0), tmp_path / "f.csv", scenario=sc)
    assert res.state == "FAILED" and res.exit_code == 1
    assert res.reason.startswith("pre-flight: no marker in view and PX4 has no position of its own")
    assert "Not arming" in res.reason and "\n" not in res.reason
    assert "ARMING" not in [b for _, _, b, _ in res.transitions]
    log = read_log(res.log_path)
    assert set(log["armed"]) == {"0"}  # never armed, from the first row to the last


def test_take_off_on_px4s_flow_then_the_camera_takes_over_in_the_air(tmp_path):
    sc = Scenario(airframe="sih", estimator=MODELS["optical-flow"], camera=CameraConfig())
    res = run.lockstep(aruco_cfg(), Mission(duration_s=12.0), tmp_path / "f.csv", scenario=sc)
    assert res.exit_code == 0 and res.state == "DONE", res.reason
    sw = res.switch
    assert sw is not None, "the camera never took over"
    assert sw["height_m"] > 0.2  # in the air: no marker is in view from the ground
    # the map frame's offset is where PX4's frame started: the take-off point, 6.4 m from the map's origin
    assert math.hypot(sw["offset_ned_m"][0] - CENTRE[0], sw["offset_ned_m"][1] - CENTRE[1]) < 1.0
    log = read_log(res.log_path)
    t = np.array([float(v) for v in log["t_s"]])
    meas = np.array([[float(v) if v else np.nan for v in log[f"meas_{a}_m"]] for a in "xyz"]).T
    k = [i for i, e in enumerate(log["event"]) if e.startswith("camera took over")][0]
    ok = [i for i in range(k - 30, k + 30) if np.isfinite(meas[i]).all()]
    before = [i for i in ok if i < k][-4:]
    after = [i for i in ok if i >= k][:4]
    # the jump across the switch, the motion between the rows taken out by a line fit on each side
    fit_b = np.polyfit(t[before], meas[before], 1)
    fit_a = np.polyfit(t[after], meas[after], 1)
    tk = t[k]
    jump = np.linalg.norm(np.polyval(fit_a, tk) - np.polyval(fit_b, tk)) if fit_a.ndim == 1 else \
        np.linalg.norm([np.polyval(fit_a[:, j], tk) - np.polyval(fit_b[:, j], tk) for j in range(3)])
    print(f"switch at {sw['height_m']:.2f} m, map offset {math.hypot(*sw['offset_ned_m'][:2]):.3f} m, "
          f"jump {jump * 100:.2f} cm; true RMS {res.truth_rms_error_m * 100:.2f} cm")
    assert jump < 0.05, f"the node's position jumped {jump * 100:.1f} cm at the switch"
    assert res.truth_rms_error_m < 0.15


def test_px4_refusing_to_land_gets_a_blind_descent_that_lands_and_disarms(tmp_path):
    # Markers in view from a take-off pad, but the node keeps its pose to itself: PX4's EKF2 on
    # vision alone never has a position, so it refuses AUTO.LAND at the end of the flight.
    sc = Scenario(airframe="sih", estimator=MODELS["vision"], camera=CameraConfig(raised_m=1.0))
    truth = []

    def record(srv):
        truth.append((srv.t_s, float(srv.v.pos_ned_m[0, 2]), srv.ap.armed, srv.ap.landed_state))

    res = run.lockstep(aruco_cfg(forward_to_px4=False), Mission(trajectory="hover", duration_s=3.0),
                       tmp_path / "f.csv", scenario=sc, on_step=record)
    assert res.state == "DESCENDED" and res.exit_code == 5, res.reason
    said = [r for _, a, b, r in res.transitions if b == "DESCEND"][0]
    assert said.startswith("PX4 refused AUTO.LAND")
    assert not res.server.ap.armed
    t0 = [t for t, a, b, _ in res.transitions if b == "DESCEND"][0]
    tr = np.array([(t, z) for t, z, armed, _ in truth])
    # the node's clock is the simulator's in lockstep
    start = tr[np.searchsorted(tr[:, 0], t0)]
    down = tr[(tr[:, 0] >= t0) & (tr[:, 1] > -0.01)]
    assert len(down), "never touched the ground"
    touchdown_s = down[0, 0] - t0
    rate = -start[1] / touchdown_s
    print(f"blind descent from {-start[1]:.2f} m: touchdown after {touchdown_s:.2f} s, {rate:.2f} m/s on average")
    assert start[1] < -1.0  # it started from the hover height
    assert 0.2 < rate < 2.0 and touchdown_s < 15.0, (rate, touchdown_s)
    # level all the way down
    log = read_log(res.log_path)
    rows = [i for i, s in enumerate(log["state"]) if s == "DESCEND"]
    assert max(abs(float(log["roll_sp_rad"][i])) + abs(float(log["pitch_sp_rad"][i])) for i in rows) == 0.0


def test_a_diverged_estimate_stops_the_law_at_once(tmp_path):
    cfg = Config()
    cfg = replace(cfg, node=replace(cfg.node, pose="mavlink"))
    sc = Scenario(airframe="sih", estimator=MODELS["px4-sih"], faults=(Fault("estimate_runaway", 12.0, value=30.0),))
    res = run.lockstep(cfg, Mission(trajectory="hover", altitude_m=2.0, duration_s=20.0), tmp_path / "f.csv",
                       scenario=sc)
    reasons = " | ".join(r for *_, r in res.transitions)
    assert "diverged" in reasons, reasons
    assert res.exit_code != 0 and not res.server.ap.armed
    log = read_log(res.log_path)
    k = [i for i, e in enumerate(log["event"]) if "diverged" in e][0]
    tilt = [abs(float(log["roll_sp_rad"][i])) + abs(float(log["pitch_sp_rad"][i])) for i in range(k + 1, len(log["t_s"]))
            if log["roll_sp_rad"][i] and log["streaming"][i] == "1"]
    assert tilt and max(tilt) == 0.0  # level from the fault on: no command from the garbage


def test_the_pose_speed_sees_a_run_not_a_step_or_a_gap():
    from clover_stsmc.node.flight import DIVERGED_FOR_S, PoseSpeed

    ps, dt = PoseSpeed(), 1.0 / 30.0
    # a 3.5 m step (an EKF2 reset) in a steady stream: fast for less than the window, then still
    t = [k * dt for k in range(30)]
    fast = []
    for k, tk in enumerate(t):
        ps.update(tk, (3.5 if k >= 10 else 0.0, 0.0, -1.0), tk + 0.01)
        fast.append(ps.speed_mps(tk + 0.01)[0] > 15.0)
    assert sum(fast) * dt < DIVERGED_FOR_S and not fast[-1]
    # the same step, then the poses stop: the last speed is not held through the gap
    ps = PoseSpeed()
    for k in range(12):
        ps.update(k * dt, (3.5 if k >= 10 else 0.0, 0.0, -1.0), k * dt)
    assert ps.speed_mps(11 * dt)[0] > 15.0
    assert ps.speed_mps(11 * dt + 0.25) == (0.0, 0.0)
    # a pose that runs at 30 m/s reads 30 m/s, for as long as it runs
    ps = PoseSpeed()
    for k in range(20):
        ps.update(k * dt, (30.0 * k * dt, 0.0, -1.0), k * dt)
    assert abs(ps.speed_mps(19 * dt)[0] - 30.0) < 0.5
    # bursts with one stamp, and NaN, never raise nor read as speed
    ps = PoseSpeed()
    for _ in range(5):
        ps.update(1.0, (0.0, 0.0, -1.0), 1.0)
    ps.update(1.2, (float("nan"), 0.0, -1.0), 1.2)
    assert ps.speed_mps(1.2) == (0.0, 0.0)


def test_a_map_that_never_comes_into_view_waits_at_the_take_off_height_then_lands(tmp_path):
    sc = Scenario(airframe="sih", estimator=MODELS["optical-flow"], camera=CameraConfig(),
                  faults=(Fault("camera_blackout", 0.0),))
    res = run.lockstep(aruco_cfg(), Mission(trajectory="helix", duration_s=10.0), tmp_path / "f.csv", scenario=sc)
    kinds = [b for _, _, b, _ in res.transitions]
    assert "FLY" not in kinds  # the trajectory starts on the camera, and the camera never came
    reason = [r for _, _, b, r in res.transitions if b == "HANDOVER"][0]
    assert "pose lost" in reason and "AUTO.LAND" in reason
    assert res.exit_code == 1 and not res.server.ap.armed and res.switch is None
    log = read_log(res.log_path)
    ref_z = [float(z) for z, s in zip(log["ref_z_m"], log["state"]) if s == "TAKEOFF" and z]
    assert min(ref_z) == pytest.approx(ref_z[0] - 2.0, abs=0.05)  # held at the take-off height, 2 m up
