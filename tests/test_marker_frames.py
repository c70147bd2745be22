"""Flying relative to one marker: frame_id='aruco_N' is marker N's frame of the map (its centre,
its own axes: x right, y up, z out of its face), taken from the map file, so it works whether or
not the camera sees marker N. The flights are scripts on the simulated PX4, its own process over
real UDP, on the simulator's clock."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from clover_stsmc.api import Clover, frame_in_ned, marker_frame_id, yaw_from_frame, yaw_in_frame
from clover_stsmc.config import Config, VisionConfig
from clover_stsmc.errors import UserError
from clover_stsmc.vision.maps import load_map, rot_zyx

CMIT = load_map("cmit")

# A marker turned a quarter anticlockwise on the floor (its x along the map's y), one on a wall
# facing the map's -y (rolled up a quarter turn: its z out of the wall), and one flat.
MAP_YAML = """dictionary: DICT_4X4_250
markers:
  - {id: 3, length_m: 0.33, xyz_m: [2.0, 1.0, 0.0], ypr_rad: [1.5707963267948966, 0, 0]}
  - {id: 7, length_m: 0.33, xyz_m: [0.0, 3.0, 1.0], ypr_rad: [0, 0, 1.5707963267948966]}
  - {id: 8, length_m: 0.33, xyz_m: [0.0, 0.0, 0.0]}
"""


@pytest.fixture()
def turned_map(tmp_path):
    p = tmp_path / "turned.yaml"
    p.write_text(MAP_YAML)
    return str(p)


def test_marker_frame_ids():
    assert [marker_frame_id(f) for f in ("aruco_5", "aruco_91", "aruco_map", "aruco_", "aruco_x", "map", 5)] == [
        5, 91, None, None, None, None, None]


def test_a_marker_frame_is_the_markers_pose_in_the_map(turned_map):
    m = load_map(turned_map)
    floor = VisionConfig(map=turned_map)
    # marker 3: its x is the map's y, so 0.5 m along it is map (2, 1.5); 1 m out of its face is up
    R, o = frame_in_ned("aruco_3", floor, m)
    assert np.allclose(R @ [0.5, 0.0, 1.0] + o, [1.5, 2.0, -1.0])
    # marker 7 on the wall: 1 m out of its face is 1 m towards the map's -y (south), at its height
    R, o = frame_in_ned("aruco_7", floor, m)
    assert np.allclose(R @ [0.0, 0.0, 1.0] + o, [2.0, 0.0, -1.0])
    # the Clover's aruco_5 example: 1 m above a flat marker's centre is its map position plus 1 m up
    R, o = frame_in_ned("aruco_91", VisionConfig(map="cmit"), CMIT)
    x, y, _ = CMIT.markers[CMIT.index(91)].xyz_m
    assert np.allclose(R @ [0, 0, 1] + o, [y, x, -1.0])
    # the camera's alignment moves aruco_map against the node's frame, and every marker with it
    Ra, oa = frame_in_ned("aruco_91", VisionConfig(map="cmit"), CMIT, map_offset_ned_m=[0.1, -0.2, 0.3])
    assert np.allclose(Ra, R) and np.allclose(oa, o - [0.1, -0.2, 0.3])
    # map is PX4's frame in ENU: the camera's offset does not move it
    Rm, om = frame_in_ned("map", VisionConfig(), None, map_offset_ned_m=[1, 1, 1])
    assert np.allclose(Rm @ [1, 2, 3] + om, [2, 1, -3])


def test_on_a_ceiling_a_markers_z_points_down_into_the_room():
    ceiling = VisionConfig(map="cmit", placement="ceiling", ceiling_height_m=3.0)
    R, o = frame_in_ned("aruco_91", ceiling, CMIT)
    x, y, _ = CMIT.markers[CMIT.index(91)].xyz_m
    # 1 m out of the marker's face is 1 m below the ceiling: 2 m above the floor, y flipped south
    assert np.allclose(R @ [0, 0, 1] + o, [-y, x, -2.0])


def test_a_marker_not_in_the_map_is_one_line(turned_map):
    with pytest.raises(UserError) as e:
        frame_in_ned("aruco_999", VisionConfig(map=turned_map), load_map(turned_map))
    msg = str(e.value)
    assert "marker 999 is not in the map" in msg and "3 markers, ids 3..8" in msg and "\n" not in msg


def test_yaw_in_a_frame_and_back():
    R_floor, _ = frame_in_ned("aruco_map", VisionConfig())
    for yaw_ned in (0.0, 0.7, -2.5, math.pi):
        assert math.isclose(math.cos(yaw_in_frame(R_floor, yaw_ned) - (math.pi / 2 - yaw_ned)), 1.0, abs_tol=1e-12)
    R = rot_zyx(1.1, 0.0, 0.0)
    for yaw in (0.0, 1.0, -3.0):
        back = yaw_in_frame(R, yaw_from_frame(R, yaw))
        assert math.isclose(math.cos(back - yaw), 1.0, abs_tol=1e-12)


def test_navigate_to_a_marker_ends_over_its_true_position(tmp_path, turned_map):
    cfg = Config()
    cfg = replace(cfg, vision=replace(cfg.vision, map=turned_map))
    m = load_map(turned_map)
    # marker 3's true centre in the simulator's world, which is PX4's local NED here; PX4's estimate is
    # the truth, so the telemetry is checked against the truth and not PX4's estimator's drift
    true_centre = np.array([m.markers[0].xyz_m[1], m.markers[0].xyz_m[0], -m.markers[0].xyz_m[2]])
    c = Clover(config=cfg, sitl=True, speed=2.0, log_path=tmp_path / "f.csv", sitl_estimator="truth")
    try:
        with pytest.raises(UserError, match="marker 999 is not in the map"):
            c.get_telemetry(frame_id="aruco_999")
        with pytest.raises(UserError, match="marker 999 is not in the map"):
            c.navigate(z=1.0, frame_id="aruco_999", auto_arm=True)
        c.navigate(z=1.0, frame_id="body", auto_arm=True)
        # 1 m over marker 3 (it is never seen: this flight's pose is PX4's own), facing its x axis
        c.navigate_wait(x=0.0, y=0.0, z=1.0, frame_id="aruco_3", speed=0.8, tolerance=0.1, yaw=0.0)
        c.wait(6.0)
        t = c.get_telemetry(frame_id="aruco_3")
        truth = c.sim_truth(frame_id="ned")
        over = float(np.linalg.norm(truth - (true_centre + [0, 0, -1.0])))
        in_marker = c.sim_truth(frame_id="aruco_3")
        print(f"1 m over marker 3: {over * 100:.1f} cm from the true point; telemetry in aruco_3 "
              f"({t.x:.3f}, {t.y:.3f}, {t.z:.3f}), yaw {t.yaw:.3f} rad; truth there ({in_marker[0]:.3f}, "
              f"{in_marker[1]:.3f}, {in_marker[2]:.3f})")
        assert over < 0.1
        assert np.linalg.norm(np.array([t.x, t.y, t.z]) - in_marker) < 0.05
        assert math.dist((t.x, t.y, t.z), (0.0, 0.0, 1.0)) < 0.1
        # facing the marker's x, which is the map's y: north, PX4's heading 0
        assert abs(t.yaw) < 0.1 and abs(c.get_telemetry(frame_id="ned").yaw) < 0.1
        # the same point in aruco_map: marker 3's centre, 1 m up
        a = c.get_telemetry()
        assert math.dist((a.x, a.y, a.z), (2.0, 1.0, 1.0)) < 0.1
        # half a metre along marker 3's x is half a metre north in the map
        t = c.navigate_wait(x=0.5, y=0.0, z=1.0, frame_id="aruco_3", speed=0.8, tolerance=0.1)
        a = c.get_telemetry()
        assert math.dist((a.x, a.y, a.z), (2.0, 1.5, 1.0)) < 0.12
        result = c.land()
        assert result.state == "DONE" and result.exit_code == 0
    finally:
        c.close()
