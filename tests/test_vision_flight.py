"""The camera in the loop: frames over TCP from the simulated autopilot, the node flying on them,
and what PX4 receives as VISION_POSITION_ESTIMATE."""

from dataclasses import replace

import cv2
import numpy as np
import pytest

from clover_stsmc.config import Config
from clover_stsmc.node import run
from clover_stsmc.node.log import read_log
from clover_stsmc.node.mission import Mission
from clover_stsmc.vision.camera import clover_camera
from clover_stsmc.vision.capture import FolderCapture, SitlCamera
from clover_stsmc.vision.estimator import PoseEstimator
from clover_stsmc.vision.maps import load_map
from sitl.camera import CameraConfig, CameraServer, SyntheticCamera
from sitl.scenario import Scenario

CMIT = load_map("cmit")


def test_frames_arrive_over_tcp_with_their_capture_time():
    cam = SyntheticCamera(CMIT, clover_camera(), cfg=CameraConfig(rate_hz=40, latency_s=0.02))
    srv = CameraServer(cam)
    client = SitlCamera("127.0.0.1", srv.port)
    est = PoseEstimator(CMIT, clover_camera())
    frames, t = [], 0.0
    try:
        client.poll(0.0)  # connects
        pos = np.array([4.5, 4.0, -1.5])
        while t < 0.5:
            t += 0.004
            srv.step(t, pos, np.eye(3))
            frames += client.poll(t)
    finally:
        client.close()
        srv.close()
    assert 17 <= len(frames) <= 21  # 40 fps over ~0.48 s after the 20 ms latency
    gaps = np.diff([f.t_s for f in frames])
    assert np.allclose(gaps, 0.025, atol=0.0041)
    # stamped at capture: delivered 20 ms later, never earlier
    assert all(0 < f.t_s <= t for f in frames)
    v = est.estimate(frames[-1].image, frames[-1].t_s)
    assert np.linalg.norm(v.pos_ned_m - pos) < 0.01


def test_folder_replay(tmp_path):
    cam = SyntheticCamera(CMIT, clover_camera())
    for k in range(3):
        cv2.imwrite(str(tmp_path / f"f{k}.png"), cam.render([4.5, 4.0 + 0.1 * k, -1.5], np.eye(3)))
    cap = FolderCapture(tmp_path, fps=10)
    got = cap.poll(0.0) + cap.poll(0.05) + cap.poll(0.1) + cap.poll(0.2) + cap.poll(0.3)
    assert [f.seq for f in got] == [0, 1, 2] and [f.t_s for f in got] == pytest.approx([0.0, 0.1, 0.2])


def aruco_cfg(**node):
    cfg = Config()
    return replace(cfg, node=replace(cfg.node, pose="aruco", **node))


def test_the_node_flies_on_the_camera_and_feeds_px4(tmp_path):
    sc = Scenario(camera=CameraConfig(rate_hz=40, latency_s=0.02))
    res = run.lockstep(aruco_cfg(), Mission(trajectory="hover", duration_s=3.0), tmp_path / "f.csv", scenario=sc)
    assert res.exit_code == 0 and res.state == "DONE"
    ev = res.server.vision.summary()
    # what EKF2 would see: 40 Hz, the camera's 20 ms plus at most a tick, in NED, at the frame's time
    assert ev["rate_hz"] == pytest.approx(40, abs=2)
    assert 0.02 <= ev["mean_latency_s"] < 0.035
    assert ev["mean_error_m"] < 0.01 and ev["rejected"] == 0
    log = read_log(res.log_path)
    ages = [float(a) for a, s in zip(log["pose_age_s"], log["state"]) if s == "FLY"]
    assert ages and max(ages) < 0.1  # a fresh camera pose all along the flight
    assert res.rms_error_m < 0.03


def test_losing_the_camera_in_flight_lands_through_px4(tmp_path):
    sc = Scenario(camera=CameraConfig())

    def blind(srv):
        if srv.t_s > 11.0 and srv.ap.armed:
            srv.camera.blackout = True

    res = run.lockstep(aruco_cfg(), Mission(trajectory="hover", duration_s=20.0), tmp_path / "f.csv",
                       scenario=sc, on_step=blind)
    kinds = [(a, b) for _, a, b, _ in res.transitions]
    assert ("FLY", "HANDOVER") in kinds or ("TAKEOFF", "HANDOVER") in kinds
    assert res.server.ap.mode == "AUTO.LAND" or not res.server.ap.armed
    assert not res.server.ap.armed and res.exit_code == 1
    reason = [r for _, a, b, r in res.transitions if b == "HANDOVER"][0]
    assert "pose lost" in reason


def test_video_file_replay(tmp_path):
    import time

    from clover_stsmc.clock import MonotonicClock
    from clover_stsmc.vision.capture import open_capture

    cam = SyntheticCamera(CMIT, clover_camera())
    path = tmp_path / "flight.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 40.0, (320, 240), isColor=False)
    if not w.isOpened():
        pytest.skip("this OpenCV build writes no MJPG")
    for k in range(5):
        w.write(cam.render([4.5, 4.0 + 0.05 * k, -1.5], np.eye(3)))
    w.release()
    clock = MonotonicClock()
    cap = open_capture(str(path), clock)
    est = PoseEstimator(CMIT, clover_camera())
    got = []
    try:
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not (cap.ended and got):
            time.sleep(0.005)
            got += cap.poll(clock.now())
    finally:
        cap.close()
    assert got, "no frame replayed"
    v = est.estimate(got[0].image, got[0].t_s)
    assert v is not None and np.linalg.norm(v.pos_ned_m[:2] - [4.5, 4.0]) < 0.05
