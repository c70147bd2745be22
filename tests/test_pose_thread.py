"""The camera pose source on its worker thread (real-time flights) against the synchronous one
(lockstep): the same frames give the same poses at the same stamps, a worker's error comes out of
poll() as the same error, and close() stops the worker. Frames rendered from the shipped map
into an image folder and decoded by OpenCV's detector."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from clover_stsmc.config import VisionConfig
from clover_stsmc.errors import UserError
from clover_stsmc.node.pose import ArucoPose, build_aruco_pose, build_estimator
from clover_stsmc.vision.camera import clover_camera
from clover_stsmc.vision.capture import FolderCapture
from clover_stsmc.vision.maps import load_map, rot_zyx
from sitl.camera import SyntheticCamera

FPS = 10.0
N_FRAMES = 14
OFF_MAP = 6  # a frame of bare floor: no pose, the tracking state must survive it alike


class StepClock:
    """The test's clock: moved by hand, read by the worker thread too."""

    def __init__(self):
        self.t = 0.0

    def now(self) -> float:
        return self.t


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("frames")
    cam = SyntheticCamera(load_map("cmit"), clover_camera(320, 240))
    for k in range(N_FRAMES):
        pos = [40.0, 40.0, -1.5] if k == OFF_MAP else [0.6 + 0.03 * k, 0.6 + 0.02 * k, -1.6 + 0.01 * k]
        cv2.imwrite(str(d / f"f{k:02d}.png"), cam.render(np.array(pos), rot_zyx(0.3 + 0.01 * k, 0.03, -0.02)))
    return d


def fly_frames(folder, threaded: bool) -> tuple[list, ArucoPose]:
    clock = StepClock()
    # The folder's first frame is stamped at the first look (t = 0, on either thread), frame k at k/FPS.
    vc = VisionConfig(map="cmit", camera=str(folder), fps=FPS)
    src = build_aruco_pose(vc, None, clock, threaded=threaded)
    out = []
    try:
        for k in range(N_FRAMES):
            clock.t = (k + 0.5) / FPS if k else 0.0  # frame k is due, k+1 not yet
            if threaded:  # let the worker take frame k before the clock moves on (no drops)
                deadline = time.monotonic() + 10.0
                while src.frames < k + 1 and time.monotonic() < deadline:
                    time.sleep(0.001)
                assert src.frames == k + 1, "the worker did not take the frame in 10 s"
                time.sleep(0.005)
            out += src.poll(clock.t)
    finally:
        src.close()
    return out, src


def test_the_worker_thread_gives_the_synchronous_poses_at_the_same_stamps(folder):
    sync, s_src = fly_frames(folder, threaded=False)
    threaded, t_src = fly_frames(folder, threaded=True)
    assert len(sync) >= N_FRAMES - 3  # the frames on the map give poses, the bare floor none
    assert len(threaded) == len(sync)
    assert [m.t_s for m in threaded] == pytest.approx([m.t_s for m in sync], abs=1e-9, rel=0)
    np.testing.assert_allclose([m.pos_ned_m for m in threaded], [m.pos_ned_m for m in sync], rtol=0, atol=1e-9)
    np.testing.assert_allclose([m.yaw_rad for m in threaded], [m.yaw_rad for m in sync], rtol=0, atol=1e-9)
    assert t_src.skipped == s_src.skipped == 0
    assert not t_src._thread.is_alive()  # close() stopped it


def poll_error(src: ArucoPose, clock: StepClock) -> BaseException:
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        try:
            src.poll(clock.t)
        except Exception as exc:  # noqa: BLE001 - the error under test
            return exc
        time.sleep(0.002)
    raise AssertionError("poll() never raised the worker's error")


def test_a_worker_error_comes_out_of_poll_as_the_synchronous_one(folder):
    errors = []
    for threaded in (False, True):
        clock = StepClock()
        # A calibration for 640x480 and frames of 320x240, not allowed to rescale: the size check
        # at the first frame refuses it in one line.
        est = build_estimator(VisionConfig(map="cmit", width=640, height=480))
        src = ArucoPose(FolderCapture(folder, FPS), est, None, threaded=threaded, clock=clock)
        try:
            errors.append(poll_error(src, clock))
            if threaded:
                assert not src._thread.is_alive()  # the worker ended with its error
        finally:
            src.close()
    (sync, threaded) = errors
    assert type(sync) is type(threaded) and isinstance(sync, UserError)
    assert str(threaded) == str(sync) and "640x480" in str(sync)


def test_a_loop_that_stops_polling_gets_the_newest_poses_only(folder):
    clock = StepClock()
    src = build_aruco_pose(VisionConfig(map="cmit", camera=str(folder), fps=FPS), None, clock, threaded=True)
    try:
        for k in range(N_FRAMES):  # the loop stalls through every frame: nobody polls
            clock.t = (k + 0.5) / FPS
            deadline = time.monotonic() + 10.0
            while src.frames < k + 1 and time.monotonic() < deadline:
                time.sleep(0.001)
        time.sleep(0.01)
        got = src.poll(clock.t)
    finally:
        src.close()
    assert len(got) == ArucoPose.QUEUE_LEN < N_FRAMES - 1
    assert got[-1].t_s == pytest.approx((N_FRAMES - 1) / FPS, abs=1e-9)


def test_px4s_position_stands_in_until_the_first_vision_pose_then_goes_undecoded(folder):
    # Before the camera's first pose the source listens to PX4's LOCAL_POSITION_NED (its
    # fallback); from that pose on it never uses it again, so it stops listening and the link
    # reads that message from its frame (Link._fast_local) instead of decoding it.
    from pymavlink import mavutil

    from clover_stsmc.node.link import Link, M
    from sitl_helpers import free_udp_port

    port = free_udp_port()
    link = Link(f"udpin:127.0.0.1:{port}")
    tx = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    clock = StepClock()
    src = build_aruco_pose(VisionConfig(map="cmit", camera=str(folder), fps=FPS), link, clock, threaded=False)
    try:
        def pump(t_s):
            tx.mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 1, 0, M.MAV_STATE_STANDBY)
            # EKF2 says it has a position (attitude, velocities, relative horizontal, vertical): a
            # stand-in is taken only then
            tx.mav.estimator_status_send(int(t_s * 1e6), 1 | 2 | 4 | 8 | 32, 0.1, 0.1, 0.1, 0.0, 0.0, 0.0, 0.05, 0.05)
            tx.mav.local_position_ned_send(int(t_s * 1000), 0.5, 0.5, -0.125, 0.0, 0.0, 0.0)
            deadline = time.monotonic() + 5.0
            while link.tel.local_pos_ned_m != (0.5, 0.5, -0.125) and time.monotonic() < deadline:
                link.poll(time.monotonic())
                time.sleep(0.002)
            assert link.tel.local_pos_ned_m == (0.5, 0.5, -0.125)
            link.tel.local_pos_ned_m = (0.0, 0.0, 0.0)

        pump(0.0)
        assert src._on_message in link.listeners and not link._fast_local
        assert len(src._px4) >= 1  # what poll() would hand over without a camera pose
        got = src.poll(0.0)  # the folder's first frame: on the map
        assert got and src.vision_seen and src._on_message not in link.listeners
        pump(0.1)
        assert link._fast_local and not src._px4
    finally:
        src.close()
        link.close()
        tx.close()
