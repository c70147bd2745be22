"""`clover-stsmc selfcheck`: the pure rules on hand-made snapshots, then the whole command against
the simulated PX4 over real UDP, well set and with one parameter set wrong at a time."""

import math
import os
import re
import socket
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from clover_stsmc import selfcheck as sc
from clover_stsmc.config import Config
from clover_stsmc.selfcheck import FAIL, OK, WARN, CameraSample, Check, Snapshot
from sitl.params import INT32, encode_value
from sitl_helpers import free_udp_port, px4_for_the_node

GOOD_PARAMS = {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0, "COM_RC_IN_MODE": 0, "EKF2_EV_CTRL": 11,
               "EKF2_HGT_REF": 3, "EKF2_EV_DELAY": 0.0, "EKF2_GPS_CTRL": 0, "EKF2_BARO_CTRL": 0,
               "SENS_BOARD_ROT": 0, "BAT1_N_CELLS": 4}


def good(**kw) -> Snapshot:
    """A snapshot of a vehicle ready to fly, camera and map included."""
    cam = CameraSample("sitl:x", frames=80, span_s=2.0, frame_size=(320, 240), info_size=(320, 240),
                       processed=40, ids_seen=(44, 45, 54, 55),
                       poses=[((4.5, 4.5, -2.5), (0.01, -0.01, 0.02), 4, (0.01, 0.01, 0.02))],
                       optical_axis="downward", cable="backward")
    s = Snapshot(connection="udpin:127.0.0.1:1", connected=True, pose="aruco", mode="AUTO.LOITER", landed_state=1,
                 sw_version=(1 << 24) | (15 << 16) | (4 << 8) | 255, params=dict(GOOD_PARAMS),
                 local_rate_hz=30.0, local_age_s=0.02, local_pos_ned_m=(4.52, 4.49, -2.48), estimator_flags=47,
                 attitude_rad=(0.0, 0.0, 0.0), voltage_v=16.4, battery_pct=90, rc=(8, 255),
                 distance=(0.05, 0.0, 4.0, 25),
                 timesync_rtt_s=0.002, timesync_answers=3, wall_time_s=1.8e9, load_avg=(0.3, 0.3, 0.3), cpu_count=4,
                 kernel_first_call_s=0.15, kernels_compiled=0, kernels_loaded=3, step_s=30e-6, rate_hz=100.0,
                 map_path="cmit", map_markers=100, map_text="cmit: 100 markers", camera=cam)
    for k, v in kw.items():
        setattr(s, k, v)
    return s


def named(checks, name) -> Check:
    hits = [c for c in checks if c.name == name]
    assert hits, f"no check named {name}: {[c.name for c in checks]}"
    return hits[0]


def with_param(**p) -> Snapshot:
    return good(params={**GOOD_PARAMS, **p})


# ------------------------------------------------------------------------------ the pure rules
def test_a_ready_vehicle_passes_every_check():
    checks = sc.run_checks(good())
    assert [c for c in checks if c.level != OK] == []
    assert sc.exit_code(checks) == 0
    names = {c.name for c in checks}
    assert {"FCU", "estimator", "SENS_BOARD_ROT", "battery", "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "RC", "EKF2_EV_CTRL",
            "EKF2_HGT_REF", "EKF2_EV_DELAY", "rangefinder", "clock", "TIMESYNC", "CPU", "kernels", "loop rate", "map",
            "camera", "camera_info", "map pose", "camera orientation", "vision vs PX4"} <= names


@pytest.mark.parametrize("name,value,level", [
    ("EKF2_EV_DELAY", 25.0, FAIL), ("EKF2_EV_DELAY", 2.0, WARN), ("EKF2_EV_CTRL", 0, FAIL), ("EKF2_EV_CTRL", 3, WARN),
    ("EKF2_HGT_REF", 0, FAIL), ("EKF2_HGT_REF", 2, WARN), ("COM_OF_LOSS_T", 10.0, FAIL), ("COM_OF_LOSS_T", 0.05, FAIL),
    ("COM_OF_LOSS_T", 2.5, WARN), ("COM_OBL_RC_ACT", 7, FAIL), ("COM_OBL_RC_ACT", 6, FAIL), ("COM_OBL_RC_ACT", 3, WARN),
    ("COM_RC_IN_MODE", 4, WARN), ("COM_RC_IN_MODE", 1, WARN), ("COM_RC_IN_MODE", 9, FAIL),
    ("SENS_BOARD_ROT", 99, FAIL), ("SENS_BOARD_ROT", 4, WARN), ("BAT1_N_CELLS", 3, FAIL), ("BAT1_N_CELLS", 6, FAIL),
    ("EKF2_GPS_CTRL", 7, WARN), ("EKF2_BARO_CTRL", 1, WARN),
])
def test_a_wrong_parameter_is_named_with_its_fix(name, value, level):
    checks = sc.run_checks(with_param(**{name: value}))
    c = named(checks, name)
    assert c.level == level, c
    assert name in c.fix
    others = [x for x in checks if x.level != OK and x.name != name]
    assert others == [], others  # one wrong parameter, one finding
    assert sc.exit_code(checks) == (1 if level == FAIL else 0)


def test_ev_delay_fix_says_why_it_must_be_zero():
    c = named(sc.run_checks(with_param(EKF2_EV_DELAY=25.0)), "EKF2_EV_DELAY")
    assert "25 ms" in c.detail and "capture time" in c.fix and "TIMESYNC" in c.fix
    assert named(sc.run_checks(with_param(EKF2_EV_DELAY=0.2)), "EKF2_EV_DELAY").level == OK


@pytest.mark.parametrize("pose", ["mavlink", "sitl"])
@pytest.mark.parametrize("hgt", [0, 1, 2, 3])
def test_the_height_reference_of_a_vehicle_not_on_our_camera_is_px4s_choice(pose, hgt):
    """On PX4's own position (GNSS, motion capture) or the simulator's truth the node sends no
    vision pose: whatever height PX4 fuses passes."""
    checks = sc.run_checks(good(pose=pose, camera=None, params={**GOOD_PARAMS, "EKF2_HGT_REF": hgt}))
    c = named(checks, "EKF2_HGT_REF")
    assert c.level in (OK, WARN) and c.detail.startswith(f"{hgt} "), c
    assert sc.exit_code(checks) == 0


@pytest.mark.parametrize("hgt,level", [(3, OK), (2, WARN), (1, FAIL), (0, FAIL)])
def test_the_height_reference_on_our_camera_is_vision_or_a_clovers_rangefinder(hgt, level):
    c = named(sc.run_checks(with_param(EKF2_HGT_REF=hgt)), "EKF2_HGT_REF")
    assert c.level == level, c
    if level != OK:
        assert "EKF2_HGT_REF" in c.fix and "reboot" in c.fix, c  # PX4 reads it at boot only


def test_vision_height_without_vision_height_fusion_fails():
    c = named(sc.run_checks(with_param(EKF2_EV_CTRL=1 | 8)), "EKF2_EV_CTRL")
    assert c.level == FAIL and "EKF2_HGT_REF" in c.fix


def test_the_cell_count_is_read_against_the_voltage():
    c = named(sc.run_checks(with_param(BAT1_N_CELLS=3)), "BAT1_N_CELLS")
    assert "16.40 V" in c.detail and "5.47 V a cell" in c.detail and "4S" in c.fix
    flat = named(sc.run_checks(good(voltage_v=13.9, battery_pct=10)), "battery")
    assert flat.level == FAIL and "charge" in flat.fix


def test_older_px4_offboard_loss_action():
    params = {k: v for k, v in GOOD_PARAMS.items() if k != "COM_OBL_RC_ACT"}
    assert named(sc.run_checks(good(params={**params, "COM_OBL_ACT": 0})), "COM_OBL_ACT").level == OK
    assert named(sc.run_checks(good(params={**params, "COM_OBL_ACT": 3})), "COM_OBL_ACT").level == FAIL
    none = named(sc.run_checks(good(params=params)), "COM_OBL_RC_ACT")
    assert none.level == WARN and "not reported" in none.detail


PX4_ROTATION_H = Path(__file__).parent / "data" / "px4_rotation_h.txt"


def px4_rotations() -> dict:
    """SENS_BOARD_ROT value -> (enum name, (roll, pitch, yaw) degrees), from the copy of PX4's
    rotation.h: the enum gives each value its name, rot_lookup its angles in the enum's order."""
    text = PX4_ROTATION_H.read_text()
    enum = text[text.index("enum Rotation {"):text.index("};")]
    names = {int(v): n for n, v in re.findall(r"(ROTATION_\w+)\s*=\s*(\d+)", enum)}
    table = text[text.index("rot_lookup[] = {"):]
    rows = [tuple(int(v) for v in row) for row in re.findall(r"\{\s*(\d+),\s*(\d+),\s*(\d+)\s*\}", table)]
    assert sorted(names) == list(range(len(rows))), "the enum and rot_lookup differ in length"
    return {k: (names[k], rows[k]) for k in names}


def angles_in(text: str) -> tuple:
    """'roll 180°, pitch 270°' -> (180, 270, 0); 'none' -> (0, 0, 0)."""
    found = dict(re.findall(r"(roll|pitch|yaw) (\d+)°", text))
    return tuple(int(found.get(axis, 0)) for axis in ("roll", "pitch", "yaw"))


def test_the_copy_of_px4s_rotation_table_agrees_with_its_own_names():
    rows = px4_rotations()
    assert len(rows) == 48  # PX4 v1.15: ROTATION_NONE .. ROTATION_ROLL_270_YAW_315
    for k, (name, rpy) in rows.items():
        said = dict(re.findall(r"(ROLL|PITCH|YAW)_(\d+)", name))
        assert tuple(int(said.get(a, 0)) for a in ("ROLL", "PITCH", "YAW")) == rpy, (k, name, rpy)


def test_every_board_rotation_is_px4s_row_by_row():
    rows = px4_rotations()
    assert sorted(sc.BOARD_ROTATIONS) == sorted(rows)
    for k, (name, rpy) in rows.items():
        assert sc.BOARD_ROTATIONS[k] == rpy, (k, name)
        c = named(sc.run_checks(with_param(SENS_BOARD_ROT=k)), "SENS_BOARD_ROT")
        assert c.level == (OK if k == 0 else WARN), (k, name, c)
        assert c.detail.startswith(f"{k} "), c
        assert angles_in(c.detail) == rpy, (k, name, c.detail)
    c = named(sc.run_checks(with_param(SENS_BOARD_ROT=len(rows))), "SENS_BOARD_ROT")  # ROTATION_MAX
    assert c.level == FAIL and "no such board rotation" in c.detail


def test_no_rc_seen_warns_and_an_upside_down_board_fails():
    c = named(sc.run_checks(good(rc=None)), "RC")
    assert c.level == WARN and "no RC seen" in c.detail
    flipped = named(sc.run_checks(good(attitude_rad=(math.pi, 0.0, 0.0))), "SENS_BOARD_ROT")
    assert flipped.level == FAIL and "180°" in flipped.detail
    tilted = named(sc.run_checks(good(attitude_rad=(math.radians(8), 0.0, 0.0))), "level")
    assert tilted.level == WARN


def test_no_heartbeat_is_one_fail_and_the_local_checks_still_run():
    checks = sc.run_checks(good(connected=False))
    fails = [c for c in checks if c.level == FAIL]
    assert [c.name for c in fails] == ["FCU"] and "--connection" in fails[0].fix
    assert {"CPU", "loop rate", "map", "camera"} <= {c.name for c in checks}
    assert "EKF2_EV_DELAY" not in {c.name for c in checks}
    assert sc.exit_code(checks) == 1


def test_old_or_silent_firmware_warns():
    assert named(sc.run_checks(good(sw_version=None)), "FCU").level == WARN
    old = named(sc.run_checks(good(sw_version=(1 << 24) | (13 << 16) | 255)), "FCU")
    assert old.level == WARN and "v1.13" in old.detail


def test_camera_calibration_size_and_rescale():
    cam = replace(good().camera, info_size=(640, 480), info_source="cam640.yaml")
    c = named(sc.run_checks(good(camera=cam)), "camera_info")
    assert c.level == FAIL and "640x480" in c.detail and "320x240" in c.detail and "rescale_camera_info" in c.fix
    assert "map pose" not in {x.name for x in sc.run_checks(good(camera=cam))}  # no pose from the wrong size
    c = named(sc.run_checks(good(camera=replace(cam, rescale=True))), "camera_info")
    assert c.level == WARN
    wide = replace(cam, info_size=(640, 360), rescale=True)
    assert named(sc.run_checks(good(camera=wide)), "camera_info").level == FAIL  # another aspect


def test_camera_frames_and_markers():
    assert named(sc.run_checks(good(camera=None)), "camera").level == WARN
    none = replace(good().camera, frames=0, frame_size=None)
    assert named(sc.run_checks(good(camera=none)), "camera").level == FAIL
    blind = replace(good().camera, ids_seen=(), poses=[])
    assert named(sc.run_checks(good(camera=blind)), "markers").level == WARN
    foreign = replace(blind, foreign_ids=12)
    c = named(sc.run_checks(good(camera=foreign)), "markers")
    assert c.level == FAIL and "dictionary" in c.fix
    rejected = replace(good().camera, poses=[], reasons={"reprojection": 9})
    c = named(sc.run_checks(good(camera=rejected)), "map pose")
    assert c.level == FAIL and "reprojection ×9" in c.detail


def test_camera_orientation_and_vision_against_px4():
    upside = replace(good().camera, poses=[((4.5, 4.5, -2.5), (math.pi, 0.0, 0.0), 4, None)])
    c = named(sc.run_checks(good(camera=upside)), "camera orientation")
    assert c.level == FAIL and "extrinsics" in c.fix
    far = named(sc.run_checks(good(local_pos_ned_m=(3.5, 4.5, -2.5))), "vision vs PX4")
    assert far.level == FAIL and "1.00 m apart" in far.detail and "EKF2_EV_CTRL" in far.fix
    turned = named(sc.run_checks(good(attitude_rad=(0.0, 0.0, math.radians(180)))), "vision vs PX4")
    assert turned.level == FAIL and "yaw" in turned.detail
    lost = named(sc.run_checks(good(local_age_s=5.0)), "vision vs PX4")
    assert lost.level == FAIL


def test_local_checks():
    assert named(sc.run_checks(good(load_avg=(9.0, 9.0, 9.0))), "CPU").level == WARN
    assert named(sc.run_checks(good(step_s=0.008)), "loop rate").level == FAIL
    assert named(sc.run_checks(good(step_s=0.002)), "loop rate").level == WARN
    c = named(sc.run_checks(good(kernels_compiled=5, kernel_first_call_s=40.0)), "kernels")
    assert c.level == WARN and "warm-up" in c.fix
    assert named(sc.run_checks(good(numba=False)), "kernels").level == WARN
    assert named(sc.run_checks(good(map_error="x.yaml: markers: 3 overlaps")), "map").level == FAIL
    assert named(sc.run_checks(good(wall_time_s=0.0)), "clock").level == WARN  # 1970: a Pi without its clock
    assert named(sc.run_checks(good(timesync_answers=0, timesync_rtt_s=None)), "TIMESYNC").level == FAIL


def test_report_is_one_line_a_check_and_one_a_fix():
    checks = sc.run_checks(with_param(EKF2_EV_DELAY=25.0))
    lines = sc.format_report(checks)
    i = next(k for k, line in enumerate(lines) if "EKF2_EV_DELAY" in line and line.startswith("FAIL"))
    assert lines[i + 1].strip().startswith("fix: set EKF2_EV_DELAY to 0")
    assert lines[-1] == f"{len(checks) - 1} OK, 0 WARN, 1 FAIL"
    assert len(lines) == len(checks) + 2


def test_int_parameters_are_read_bytewise_as_px4_sends_them():
    assert sc.decode_param(encode_value(11, INT32), INT32) == 11
    assert sc.decode_param(encode_value(-1, INT32), INT32) == -1
    assert sc.decode_param(25.0, 9) == 25.0


# ------------------------------------------------------------------------ against the sitl
def config(port: int, **vision) -> Config:
    """The node on its camera's pose (a Clover on ArUco markers), on the simulator at `port`."""
    c = Config()
    return replace(c, node=replace(c.node, connection=f"udpin:127.0.0.1:{port}", pose="aruco"),
                   vision=replace(c.vision, **vision))


def param_set(srv, name: str, value, ptype: int):
    """PARAM_SET over MAVLink from a ground station's socket, as QGroundControl would."""
    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.sendto(mavlink2.MAVLink_param_set_message(1, 1, name.encode(), encode_value(value, ptype),
                                                    ptype).pack(mav), (srv.bind.host, srv.bind.port))
    finally:
        s.close()
    deadline = time.monotonic() + 3
    while time.monotonic() < deadline and srv.ap.params[name][0] != value:
        time.sleep(0.02)
    assert srv.ap.params[name][0] == value


@pytest.fixture(scope="module")
def px4():
    with px4_for_the_node() as (srv, port):
        yield srv, port


def test_a_well_set_sitl_passes(px4):
    srv, port = px4
    snap = sc.gather(config(port), listen_s=2.0)
    checks = sc.run_checks(snap)
    assert [c for c in checks if c.level == FAIL] == []
    ok = {c.name for c in checks if c.level == OK}
    assert {"FCU", "estimator", "SENS_BOARD_ROT", "battery", "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "RC", "EKF2_EV_CTRL",
            "EKF2_HGT_REF", "EKF2_EV_DELAY", "rangefinder", "TIMESYNC", "loop rate"} <= ok
    assert "v1.15.4" in named(checks, "FCU").detail
    assert 0 < snap.px4_uptime_s < srv.boot_s + 1.0  # PX4's clock through TIMESYNC
    assert snap.params["EKF2_EV_CTRL"] == 11 and snap.params["BAT1_N_CELLS"] == 4  # INT32 decoded
    assert snap.step_s is not None and snap.step_s < 1.0 / snap.rate_hz


# Each row: what a PX4 owner gets wrong, and how the check must grade it.
WRONG = [("EKF2_EV_DELAY", 25.0, FAIL), ("EKF2_EV_CTRL", 0, FAIL), ("EKF2_HGT_REF", 0, FAIL),
         ("EKF2_HGT_REF", 2, WARN), ("COM_OF_LOSS_T", 10.0, FAIL), ("COM_OBL_RC_ACT", 7, FAIL),
         ("COM_RC_IN_MODE", 4, WARN), ("SENS_BOARD_ROT", 99, FAIL), ("BAT1_N_CELLS", 3, FAIL),
         ("EKF2_GPS_CTRL", 7, WARN)]


@pytest.mark.parametrize("name,value,level", WRONG)
def test_each_wrong_parameter_on_the_sitl_is_named_with_its_fix(px4, name, value, level):
    srv, port = px4
    old, ptype = srv.ap.params[name]
    param_set(srv, name, value, ptype)
    try:
        checks = sc.run_checks(sc.gather(config(port), listen_s=1.2, local=False))
    finally:
        param_set(srv, name, old, ptype)
    c = named(checks, name)
    assert c.level == level and name in c.fix, c
    assert [x for x in checks if x.level == FAIL and x.name != name] == []
    assert sc.exit_code(checks) == (1 if level == FAIL else 0)


def test_a_gnss_height_reference_on_the_sitl_passes_on_px4s_pose_and_fails_on_the_camera(px4):
    srv, port = px4
    old, ptype = srv.ap.params["EKF2_HGT_REF"]
    param_set(srv, "EKF2_HGT_REF", 1, ptype)
    try:
        c = config(port)
        on_px4 = sc.run_checks(sc.gather(replace(c, node=replace(c.node, pose="mavlink")), listen_s=1.2,
                                         local=False))
        on_camera = sc.run_checks(sc.gather(replace(c, node=replace(c.node, pose="aruco")), listen_s=1.2,
                                            local=False))
    finally:
        param_set(srv, "EKF2_HGT_REF", old, ptype)
    gnss = named(on_px4, "EKF2_HGT_REF")
    assert gnss.level in (OK, WARN) and gnss.detail.startswith("1 (GNSS"), gnss
    assert sc.exit_code(on_px4) == 0, [x for x in on_px4 if x.level == FAIL]
    vision = named(on_camera, "EKF2_HGT_REF")
    assert vision.level == FAIL and "reboot" in vision.fix, vision
    assert sc.exit_code(on_camera) == 1


def stepped_clock(step_s: float = 0.05):
    """A clock that moves in steps, as a simulator's clock read from its datagrams does."""
    return lambda: math.floor(time.monotonic() / step_s) * step_s


def test_the_timesync_round_trip_is_measured_from_the_send_to_the_answer(px4):
    """The round trip is the real time from our TIMESYNC request to PX4's answer to it, whatever
    clock the check runs on: not the poll's start against itself (0.0 ms)."""
    srv, port = px4
    quick = sc.gather(config(port), listen_s=1.5, local=False, clock=stepped_clock())
    assert quick.timesync_answers >= 2
    assert 20e-6 < quick.timesync_rtt_s < 0.02, quick.timesync_rtt_s  # loopback: well under a step
    # PX4 (the simulator's own server) answers each request 25 ms late: 25 ms and a little is read.
    late_s = 0.025
    handle = srv.handle

    def slow_timesync(msg):
        if msg.get_type() == "TIMESYNC" and msg.tc1 == 0:
            time.sleep(late_s)
        handle(msg)

    srv.handle = slow_timesync
    try:
        snap = sc.gather(config(port), listen_s=1.5, local=False, clock=stepped_clock())
    finally:
        srv.handle = handle
    assert snap.timesync_answers >= 2
    assert late_s <= snap.timesync_rtt_s < late_s + 0.02, snap.timesync_rtt_s
    c = named(sc.run_checks(snap), "TIMESYNC")
    assert c.level == OK and f"round trip {snap.timesync_rtt_s * 1e3:.1f} ms" in c.detail, c


def test_a_camera_that_does_not_open_is_named_once(px4, tmp_path):
    srv, port = px4
    for spec, said in (("/dev/video99", "/dev/video99: no such device"), (str(tmp_path), f"{tmp_path}: no images")):
        checks = sc.run_checks(sc.gather(config(port, camera=spec), listen_s=0.5, local=False))
        c = named(checks, "camera")
        assert c.level == FAIL and c.detail.startswith(said), c
        line = next(x for x in sc.format_report(checks) if x.startswith("FAIL") and " camera " in x)
        assert line.split().count("camera") == 1, line


def test_the_sitl_places_a_vision_sample_where_ekf2_would(px4):
    """PX4 subtracts EKF2_EV_DELAY from the stamp it already TIMESYNC'd: a non-zero delay makes a
    capture-time stamp look that much older (and, in motion, wrong)."""
    srv, _ = px4

    def latency(delay_ms):
        param_set(srv, "EKF2_EV_DELAY", delay_ms, 9)
        srv.vision = type(srv.vision)()
        mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            for _ in range(10):
                p = srv.v.pos_ned_m[0]
                msg = mavlink2.MAVLink_vision_position_estimate_message(int(srv.boot_s * 1e6), *p, 0.0, 0.0, 0.0)
                s.sendto(msg.pack(mav), (srv.bind.host, srv.bind.port))
                time.sleep(0.02)
        finally:
            s.close()
        time.sleep(0.1)
        return srv.vision.summary()

    try:
        zero, late = latency(0.0), latency(150.0)
    finally:
        param_set(srv, "EKF2_EV_DELAY", 0.0, 9)
    assert zero["count"] >= 8 and late["count"] >= 8
    assert zero["mean_latency_s"] < 0.03
    assert 0.14 < late["mean_latency_s"] - zero["mean_latency_s"] < 0.17
    assert zero["mean_error_m"] < 1e-3  # at rest, the truth at either time


def hover(srv, alt_m: float = 2.5, timeout_s: float = 30.0):
    """Take off with PX4's own AUTO.TAKEOFF and wait for the hover (AUTO.LOITER)."""
    srv.ap.set_param("MIS_TAKEOFF_ALT", alt_m)
    assert srv.ap.arm(srv.t_s) == 0
    assert srv.ap.set_mode(srv.t_s, 4, 2) == 0
    deadline = time.monotonic() + timeout_s
    def there():
        return srv.ap.mode == "AUTO.LOITER" and abs(srv.v.pos_ned_m[0, 2] + alt_m) < 0.15
    while time.monotonic() < deadline and not there():
        time.sleep(0.1)
    assert srv.ap.mode == "AUTO.LOITER", srv.ap.mode
    time.sleep(1.0)  # settle


def test_camera_map_and_vision_on_a_hovering_sitl(tmp_path):
    with px4_for_the_node(camera=True) as (srv, port):
        hover(srv)
        cam = f"sitl:127.0.0.1:{srv.camera.port}"
        snap = sc.gather(config(port, camera=cam, map="cmit"), listen_s=2.5, local=False)
        checks = sc.run_checks(snap)
        for name in ("camera", "camera_info", "map", "map pose", "camera orientation", "vision vs PX4"):
            assert named(checks, name).level == OK, named(checks, name)
        assert [c for c in checks if c.level == FAIL] == []
        assert snap.camera.frames > 40 and len(snap.camera.ids_seen) >= 4
        assert "looks downward, cable backward" in named(checks, "camera orientation").detail
        # The poses went to PX4 as the node sends them, and the simulator found them where it is.
        # (Those it drops are stamped off its clock: a simulator slowed by a busy machine runs
        # behind the TIMESYNC offset, which a real autopilot's clock does not.)
        assert snap.camera.vision_sent > 10 and srv.vision.count + srv.vision.rejected > 10
        assert srv.vision.count >= 1 and srv.vision.summary()["mean_error_m"] < 0.05

        # A calibration of another size is named; a camera mounted otherwise than configured too.
        cal = tmp_path / "cam640.yaml"
        from clover_stsmc.vision.camera import camera_info_text, clover_camera
        cal.write_text(camera_info_text(clover_camera(640, 480)))
        checks = sc.run_checks(sc.gather(config(port, camera=cam, map="cmit", camera_info=str(cal)),
                                         listen_s=1.0, local=False))
        c = named(checks, "camera_info")
        assert c.level == FAIL and "640x480" in c.detail and "320x240" in c.detail
        forward = (0.05, 0.0, -0.07, math.pi / 2, 0.0, math.pi)  # cable forward: the image turned 180°
        checks = sc.run_checks(sc.gather(config(port, camera=cam, map="cmit", extrinsics=forward),
                                         listen_s=1.5, local=False))
        c = named(checks, "vision vs PX4")
        assert c.level == FAIL and "yaw" in c.detail, c


def test_the_command_exits_1_on_a_fail_and_prints_the_fix(px4):
    srv, port = px4
    param_set(srv, "EKF2_EV_DELAY", 25.0, 9)
    try:
        env = {**os.environ, "PYTHONPATH": os.getcwd()}
        out = subprocess.run([sys.executable, "-m", "clover_stsmc", "selfcheck", "--connection",
                              f"udpin:127.0.0.1:{port}", "--listen-s", "1.5"], capture_output=True, text=True,
                             timeout=120, env=env)
    finally:
        param_set(srv, "EKF2_EV_DELAY", 0.0, 9)
    assert out.returncode == 1, out.stdout + out.stderr
    lines = out.stdout.splitlines()
    i = next((k for k, line in enumerate(lines) if line.startswith("FAIL") and "EKF2_EV_DELAY" in line), None)
    assert i is not None, out.stdout
    assert "fix: set EKF2_EV_DELAY to 0" in lines[i + 1]
    assert lines[-1].endswith("1 FAIL")
    assert "Traceback" not in out.stderr


def test_the_command_without_px4_says_so_in_one_fail():
    port = free_udp_port()
    out = subprocess.run([sys.executable, "-m", "clover_stsmc", "selfcheck", "--connection",
                          f"udpin:127.0.0.1:{port}", "--listen-s", "0.5"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 1
    fails = [line for line in out.stdout.splitlines() if line.startswith("FAIL")]
    assert len(fails) == 1 and "no PX4 heartbeat" in fails[0]


def test_bad_input_is_one_line_and_exit_2():
    for argv, said in ((["--connection", "bogus"], "connection 'bogus'"), (["--listen-s", "0"], "--listen-s"),
                       (["--config", "/nonexistent.yaml"], "no such file")):
        out = subprocess.run([sys.executable, "-m", "clover_stsmc", "selfcheck", *argv], capture_output=True,
                             text=True, timeout=120)
        assert out.returncode == 2 and said in out.stderr, out.stderr
        assert len(out.stderr.strip().splitlines()) == 1 and out.stdout == ""
