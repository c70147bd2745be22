"""Markers on the ceiling: the camera looks up, the map frame is the Clover's flipped one (its z
points down out of the ceiling), and the node's NED stays PX4's, heights above the floor.

Frames are rendered by the simulator's camera from a true pose under the shipped 10x10 map hung
3 m up, and read by OpenCV's ArUco detector; the flight is the lockstep dry run over real UDP."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from clover_stsmc.config import Config, VisionConfig, load_config
from clover_stsmc.errors import ConfigError
from clover_stsmc.node import run
from clover_stsmc.node.mission import Mission
from clover_stsmc.vision.build import build_estimator
from clover_stsmc.vision.camera import CLOVER_EXTRINSICS, CLOVER_EXTRINSICS_UP, clover_camera, optical_axis_down
from clover_stsmc.vision.estimator import EstimatorConfig, PoseEstimator
from clover_stsmc.vision.maps import load_map, map_frame_in_ned, rot_zyx
from sitl.camera import CameraConfig, SyntheticCamera
from sitl.scenario import Scenario, load_scenario

CMIT = load_map("cmit")
CEILING_M = 3.0
# Under the map's middle: map (4.5, 4.5) on a ceiling is NED (-4.5, 4.5), the map's y pointing south.
UNDER_MIDDLE_NED = (-4.5, 4.5)


def ceiling_camera():
    return SyntheticCamera(CMIT, clover_camera(), cfg=CameraConfig(placement="ceiling", ceiling_m=CEILING_M))


def ceiling_estimator(**cfg):
    return PoseEstimator(CMIT, clover_camera(), cfg=EstimatorConfig(**cfg), placement="ceiling",
                         ceiling_height_m=CEILING_M)


def test_the_ceiling_map_frame_is_the_clovers_map_flipped():
    R_floor, o_floor = map_frame_in_ned("floor")
    R, o = map_frame_in_ned("ceiling", CEILING_M)
    # clover.launch: map_flipped is map turned by yaw pi, pitch pi (static_transform_publisher's order)
    flipped = rot_zyx(math.pi, math.pi, 0.0)
    assert np.allclose(flipped, np.diag([1.0, -1.0, -1.0]), atol=1e-12)
    assert np.allclose(R, R_floor @ flipped) and np.isclose(np.linalg.det(R), 1.0)
    # x east, y south, z down; the map's origin on the ceiling, NED's on the floor under it
    assert np.allclose(R @ [1, 0, 0], [0, 1, 0]) and np.allclose(R @ [0, 1, 0], [-1, 0, 0])
    assert np.allclose(R @ [0, 0, 1], [0, 0, 1]) and np.allclose(o, [0, 0, -CEILING_M])
    # 2 m below the ceiling (the Clover's navigate z=2 in a flipped aruco_map) is 1 m above the floor
    assert np.allclose(R @ [1.0, 1.1, 2.0] + o, [-1.1, 1.0, -1.0])
    assert np.allclose(o_floor, 0)


@pytest.mark.parametrize("known_tilt", ["never", "always"])
def test_a_rendered_ceiling_frame_gives_the_true_ned_position(known_tilt):
    cam, est = ceiling_camera(), ceiling_estimator(known_tilt=known_tilt)
    rng = np.random.default_rng(3)
    errs, att = [], []
    for k in range(12):
        pos = np.array([UNDER_MIDDLE_NED[0] + rng.uniform(-1.5, 1.5), UNDER_MIDDLE_NED[1] + rng.uniform(-1.5, 1.5),
                        -rng.uniform(0.8, 2.0)])
        rpy = (rng.uniform(-0.08, 0.08), rng.uniform(-0.08, 0.08), rng.uniform(-math.pi, math.pi))
        R = rot_zyx(rpy[2], rpy[1], rpy[0])
        # each frame on its own: no track to lean on
        pose = est.estimate(cam.render(pos, R), 10.0 * k, tilt_rad=rpy[:2])
        assert pose is not None, est.stats.last_reason
        errs.append(np.linalg.norm(pose.pos_ned_m - pos))
        att.append(np.degrees(np.abs(np.subtract(pose.rpy_ned_rad, rpy))).max())
        # in the map frame the body is (ceiling - height) below the ceiling: z points down
        assert pose.pos_map_m[2] == pytest.approx(CEILING_M + pos[2], abs=0.03)
        assert pose.pos_std_m.max() < 0.05
    print(f"ceiling, known_tilt {known_tilt}: NED error median {np.median(errs) * 1e3:.1f} mm, "
          f"max {max(errs) * 1e3:.1f} mm; attitude max {max(att):.2f} deg")
    assert max(errs) < 0.03 and np.median(errs) < 0.01
    assert max(att) < 1.0


def test_a_floor_estimator_misreads_the_ceiling():
    """Without placement: ceiling the same frame reads as a vehicle flying upside down over a
    floor, metres from the truth (or nothing)."""
    pos = np.array([*UNDER_MIDDLE_NED, -1.5])
    img = ceiling_camera().render(pos, np.eye(3))
    pose = PoseEstimator(CMIT, clover_camera(), None, placement="floor").estimate(img, 0.0)
    assert pose is None or np.linalg.norm(pose.pos_ned_m - pos) > 1.0
    assert ceiling_estimator().estimate(img, 0.0) is not None


def test_the_configuration_says_where_the_markers_are(tmp_path):
    def cfg(text):
        p = tmp_path / "c.yaml"
        p.write_text(text + "\n")
        return load_config(p).vision

    assert VisionConfig().placement == "floor" and VisionConfig().extrinsics == CLOVER_EXTRINSICS
    v = cfg("vision: {placement: ceiling, ceiling_height_m: 2.8}")
    assert (v.placement, v.ceiling_height_m, v.extrinsics) == ("ceiling", 2.8, CLOVER_EXTRINSICS_UP)
    assert optical_axis_down(v.extrinsics) < -0.99  # the Clover's direction_z: up
    assert VisionConfig(placement="ceiling").extrinsics == CLOVER_EXTRINSICS_UP
    for text, key, words in [
            ("vision: {placement: wall}", "vision.placement", "floor, ceiling"),
            ("vision: {placement: ceiling}", "vision.ceiling_height_m", "height above the floor"),
            ("vision: {placement: ceiling, ceiling_height_m: 0}", "vision.ceiling_height_m", "must lie in"),
            ("vision: {placement: ceiling, ceiling_height_m: 3, extrinsics: [0.05, 0, -0.07, -1.5707963, 0, "
             "3.1415926]}", "vision.extrinsics", "looks down"),
            ("vision: {extrinsics: [0.05, 0, 0.07, 1.5707963, 0, 0]}", "vision.extrinsics", "looks up")]:
        with pytest.raises(ConfigError) as e:
            cfg(text)
        msg = str(e.value)
        assert key in msg and words in msg and "\n" not in msg, msg
    # a camera looking sideways (markers on a wall) stays the user's to choose
    assert cfg("vision: {extrinsics: [0.03, 0, 0.05, -1.5707963, 0, -1.5707963]}").placement == "floor"
    est = build_estimator(replace(v, map="cmit"))
    assert est.placement == "ceiling" and np.allclose(est.ext.R_body_cam[:, 2], [0, 0, -1], atol=1e-6)


def test_a_scenario_hangs_the_map_on_the_ceiling(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text("camera: {map: cmit, placement: ceiling, ceiling_m: 2.5}\nspawn_ned_m: [-4.5, 4.5]\n")
    sc = load_scenario(p)
    assert (sc.camera.placement, sc.camera.ceiling_m, sc.spawn_ned_m) == ("ceiling", 2.5, (-4.5, 4.5))
    p.write_text("camera: {placement: roof}\n")
    with pytest.raises(ConfigError, match="camera.placement"):
        load_scenario(p)


def test_a_lockstep_hover_under_a_ceiling_map_flies_and_lands(tmp_path):
    cfg = Config()
    cfg = replace(cfg, node=replace(cfg.node, pose="aruco"),
                  vision=replace(cfg.vision, map="cmit", placement="ceiling", ceiling_height_m=CEILING_M))
    sc = Scenario(camera=CameraConfig(placement="ceiling", ceiling_m=CEILING_M), spawn_ned_m=UNDER_MIDDLE_NED)
    res = run.lockstep(cfg, Mission(trajectory="hover", altitude_m=1.5, duration_s=10.0), tmp_path / "f.csv",
                       scenario=sc)
    ev = res.server.vision.summary()
    print(f"ceiling hover: exit {res.exit_code}, truth RMS {res.truth_rms_error_m * 100:.2f} cm "
          f"(max {res.truth_max_error_m * 100:.2f}), tilt-setpoint p95 {res.oscillation['tilt_sp_p95_deg']:.1f} deg, "
          f"VISION_POSITION_ESTIMATE {ev['rate_hz']:.0f} Hz, {ev['mean_error_m'] * 1e3:.1f} mm from the truth")
    assert res.exit_code == 0 and res.state == "DONE", res.reason
    # what PX4 received is the true position in its own NED: the flip and the ceiling's height are right
    assert ev["rate_hz"] == pytest.approx(40, abs=2) and ev["mean_error_m"] < 0.01 and ev["rejected"] == 0
    assert res.truth_rms_error_m < 0.03


def test_the_selfcheck_reads_a_ceiling_camera_upright(tmp_path):
    """Its camera check solves the frames with the configuration's placement: a ceiling's pose is
    upright where PX4 says the vehicle is, not turned over."""
    import time

    import cv2

    from clover_stsmc.clock import MonotonicClock
    from clover_stsmc.selfcheck import _VisionSampler

    pos = np.array([*UNDER_MIDDLE_NED, -1.2])
    cam = ceiling_camera()
    for k in range(3):
        cv2.imwrite(str(tmp_path / f"f{k}.png"), cam.render(pos + [0.01 * k, 0, 0], np.eye(3)))
    vc = VisionConfig(map="cmit", placement="ceiling", ceiling_height_m=CEILING_M)
    clock = MonotonicClock()
    s = _VisionSampler(vc, str(tmp_path), CMIT, None, clock)
    deadline = time.monotonic() + 5.0
    while len(s.sample.poses) < 2 and time.monotonic() < deadline:
        s.poll(clock.now())
        time.sleep(0.01)
    s.capture.close()
    assert s.sample.poses, s.sample.reasons
    p, rpy, _, _ = s.sample.poses[-1]
    assert np.linalg.norm(np.subtract(p, pos)) < 0.05 and max(abs(rpy[0]), abs(rpy[1])) < 0.02, (p, rpy)
    assert "upward" in s.sample.optical_axis
