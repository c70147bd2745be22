"""The simulated PX4 over real UDP MAVLink on 127.0.0.1, with pymavlink as the client."""

import json
import socket
import time

import numpy as np
from pymavlink import mavutil

from sitl.autopilot import Autopilot, custom_mode, decode_custom_mode
from sitl.mavlink_server import Endpoint, SitlServer
from sitl.physics import VehicleBatch
from sitl.vehicle import load_airframe
from tests.sitl_helpers import NAN, Streamer, command, free_udp_port, run_with_one_stall, running_sitl, wait_for

M = mavutil.mavlink
ACK = M.MAV_RESULT_ACCEPTED
TEMP = M.MAV_RESULT_TEMPORARILY_REJECTED


def mode_cmd(conn, name):
    main, sub = {"OFFBOARD": (6, 0), "POSCTL": (3, 0), "AUTO.LOITER": (4, 3), "AUTO.LAND": (4, 6),
                 "AUTO.TAKEOFF": (4, 2)}[name]
    return command(conn, M.MAV_CMD_DO_SET_MODE, 1, main, sub)


def test_heartbeat_is_px4s():
    with running_sitl() as (conn, srv):
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=3)
        assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_PX4
        assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.custom_mode == (4 << 16 | 3 << 24) and decode_custom_mode(hb.custom_mode) == "AUTO.LOITER"
        assert hb.system_status == M.MAV_STATE_STANDBY
        assert conn.mavlink20()


def test_every_command_is_acknowledged_with_the_right_result():
    with running_sitl() as (conn, srv):
        assert command(conn, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1) == ACK
        assert conn.recv_match(type="AUTOPILOT_VERSION", blocking=True, timeout=2) is not None
        assert command(conn, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION, NAN, NAN) == ACK
        assert conn.recv_match(type="HOME_POSITION", blocking=True, timeout=2) is not None
        assert command(conn, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 100000) == ACK
        assert command(conn, M.MAV_CMD_SET_MESSAGE_INTERVAL, 99999, 100000) == M.MAV_RESULT_UNSUPPORTED
        assert command(conn, M.MAV_CMD_DO_SET_MODE, 1, 3, 0) == ACK  # POSCTL
        assert mode_cmd(conn, "AUTO.LOITER") == ACK
        # Unused parameters as NaN, as MAVSDK sends them.
        assert command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, NAN, NAN, NAN, NAN, NAN, NAN) == ACK
        assert wait_for(lambda: srv.ap.armed)
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=3)
        assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == M.MAV_STATE_ACTIVE
        assert mode_cmd(conn, "AUTO.TAKEOFF") == ACK
        assert command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == TEMP or not srv.ap.armed or srv.ap.landed()
        assert command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == ACK  # forced, even in the air
        assert not srv.ap.armed
        assert mode_cmd(conn, "AUTO.LAND") == ACK
        assert command(conn, M.MAV_CMD_DO_SET_MODE, 1, 5, 0) == M.MAV_RESULT_UNSUPPORTED  # ACRO not modelled
        assert command(conn, M.MAV_CMD_DO_FENCE_ENABLE, 1) == M.MAV_RESULT_UNSUPPORTED


def test_offboard_refused_without_a_stream_and_accepted_with_one():
    with running_sitl() as (conn, srv):
        assert mode_cmd(conn, "OFFBOARD") == TEMP
        st = conn.recv_match(type="STATUSTEXT", blocking=True, timeout=2)
        assert st is not None and "Offboard" in st.text
        stream = Streamer(conn, 50.0, thrust=0.0)
        try:
            time.sleep(1.0)
            assert mode_cmd(conn, "OFFBOARD") == ACK
            assert wait_for(lambda: srv.ap.mode == "OFFBOARD")
            hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=3)
            assert hb.custom_mode == custom_mode("OFFBOARD")
        finally:
            stream.stop()


def test_arming_refused_when_checks_fail_says_why():
    with running_sitl(preflight_failure="Preflight Fail: ekf2 missing data") as (conn, srv):
        assert command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == TEMP
        st = conn.recv_match(type="STATUSTEXT", blocking=True, timeout=2)
        assert "Arming denied" in st.text and "ekf2" in st.text
        assert not srv.ap.armed


def test_offboard_loss_failsafe_lands_and_disarms():
    with running_sitl() as (conn, srv):
        stream = Streamer(conn, 50.0, thrust=0.0)
        time.sleep(0.8)
        assert mode_cmd(conn, "OFFBOARD") == ACK
        assert command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACK
        with stream.lock:
            stream.thrust = 0.62  # climb
        assert wait_for(lambda: srv.ap.v.pos_ned_m[0, 2] < -1.0, timeout=8)
        stream.stop()  # the offboard client dies
        t_stop = srv.t_s
        assert wait_for(lambda: srv.ap.mode == "AUTO.LAND", timeout=4)
        assert 0.9 <= srv.t_s - t_stop <= 1.6  # COM_OF_LOSS_T = 1 s
        texts = []
        assert wait_for(lambda: not srv.ap.armed, timeout=20)
        assert srv.ap.landed() and abs(srv.ap.v.pos_ned_m[0, 2]) < 0.01
        while (m := conn.recv_match(type="STATUSTEXT", blocking=False)) is not None:
            texts.append(m.text)


def test_parameters_read_set_list_with_px4_encoding():
    with running_sitl() as (conn, srv):
        conn.mav.param_request_read_send(1, 1, b"MPC_THR_HOVER", -1)
        pv = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=2)
        assert pv.param_id == "MPC_THR_HOVER" and pv.param_type == M.MAV_PARAM_TYPE_REAL32
        assert abs(pv.param_value - srv.ap.v.hover_throttle()) < 1e-6
        conn.mav.param_set_send(1, 1, b"MPC_TILTMAX_AIR", 30.0, M.MAV_PARAM_TYPE_REAL32)
        pv = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=2)
        assert pv.param_id == "MPC_TILTMAX_AIR" and pv.param_value == 30.0
        assert srv.ap.params["MPC_TILTMAX_AIR"][0] == 30.0
        conn.mav.param_request_read_send(1, 1, b"COM_OBL_RC_ACT", -1)
        pv = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=2)
        assert pv.param_type == M.MAV_PARAM_TYPE_INT32
        assert np.frombuffer(np.float32(pv.param_value).tobytes(), np.int32)[0] == 0  # bytewise INT32
        conn.mav.param_request_list_send(1, 1)
        names = set()
        deadline = time.monotonic() + 3
        while time.monotonic() < deadline and len(names) < len(srv.ap.params):
            m = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
            if m is not None:
                names.add(m.param_id)
                count = m.param_count
        assert len(names) == count == len(srv.ap.params)
        assert {"COM_OF_LOSS_T", "MC_ROLL_P", "MPC_XY_P", "SIM_MASS_SCALE"} <= names


def test_telemetry_set_and_message_interval():
    with running_sitl() as (conn, srv):
        seen = {}
        t_end = time.monotonic() + 2.0
        while time.monotonic() < t_end:
            m = conn.recv_match(blocking=True, timeout=0.1)
            if m is not None:
                seen[m.get_type()] = seen.get(m.get_type(), 0) + 1
        for name in ("ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "HIGHRES_IMU", "SYS_STATUS",
                     "EXTENDED_SYS_STATE", "BATTERY_STATUS", "HEARTBEAT"):
            assert seen.get(name, 0) > 0, name
        # Ratios, not timings: ATTITUDE at 100 Hz, LOCAL_POSITION_NED at 30 Hz.
        assert 2.0 < seen["ATTITUDE"] / seen["LOCAL_POSITION_NED"] < 4.5
        assert command(conn, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10000) == ACK
        seen = {}
        t_end = time.monotonic() + 1.5
        while time.monotonic() < t_end:
            m = conn.recv_match(blocking=True, timeout=0.1)
            if m is not None:
                seen[m.get_type()] = seen.get(m.get_type(), 0) + 1
        assert 0.6 < seen["ATTITUDE"] / seen["LOCAL_POSITION_NED"] < 1.6  # both near 100 Hz now
        imu = conn.recv_match(type="HIGHRES_IMU", blocking=True, timeout=1)
        assert abs(imu.zacc + 9.80665) < 0.05  # at rest the accelerometer reads -g on z (FRD)


def test_position_setpoints_fly_px4s_position_controller_and_truth_channel():
    truth_port = free_udp_port()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", truth_port))
    sock.settimeout(2)
    try:
        with running_sitl(truth_port=truth_port) as (conn, srv):
            def send_pos():
                conn.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b0000111111111000,
                                                            1.0, 0.5, -1.5, 0, 0, 0, 0, 0, 0, 0, 0)
            for _ in range(40):
                send_pos()
                time.sleep(0.02)
            assert mode_cmd(conn, "OFFBOARD") == ACK
            assert command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACK
            t0 = time.monotonic()
            while time.monotonic() - t0 < 7.0:
                send_pos()
                time.sleep(0.02)
            np.testing.assert_allclose(srv.ap.v.pos_ned_m[0], [1.0, 0.5, -1.5], atol=0.1)
            sock.setblocking(False)
            records = []
            while True:  # the newest record: older ones queued up since boot
                try:
                    records.append(json.loads(sock.recv(65535)))
                except BlockingIOError:
                    break
            rec = records[-1]
            assert len(records) > 100 and all(b["t_s"] > a["t_s"] for a, b in zip(records, records[1:]))
            assert rec["armed"] is True and rec["mode"] == "OFFBOARD" and len(rec["pos_ned_m"]) == 3
    finally:
        sock.close()


def test_garbage_and_foreign_messages_do_not_crash_it():
    with running_sitl() as (conn, srv):
        rng = np.random.default_rng(0)
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for k in range(300):
            junk = rng.bytes(int(rng.integers(1, 300)))
            if k % 3 == 0:  # a truncated MAVLink 2 frame: magic, a long length, and nothing after
                junk = b"\xfd\xff" + junk[:5]
            raw.sendto(junk, ("127.0.0.1", srv.bind.port))
        raw.close()
        conn.mav.set_attitude_target_send(0, 7, 1, 7, [1.0, 0, 0, 0], 0, 0, 0, 0.9)  # another system
        conn.mav.set_attitude_target_send(0, 1, 1, 7, [float("nan"), 0, 0, 0], 0, 0, 0, 0.5)  # NaN
        time.sleep(0.3)
        assert srv.setpoints == 0
        assert srv.bad_packets > 0
        for _ in range(5):  # each good frame after the junk still gets through
            assert command(conn, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1) == ACK


def test_a_stalled_simulator_slips_its_clock_instead_of_bursting(caplog):
    # A stall (an overloaded machine, a kernel compiling) must not be made up for by a burst of
    # physics: a real vehicle's time does not run ahead, so the clock slips and the sim goes on.
    vb = VehicleBatch(load_airframe("clover4"), 1)
    srv = SitlServer(Autopilot(vb), Endpoint("127.0.0.1", 0), Endpoint("127.0.0.1", free_udp_port()))
    run_with_one_stall(srv, at_s=0.2, stall_s=1.0, duration_s=0.5)
    said = [r.levelname for r in caplog.records if r.name == "sitl.mavlink_server" and "behind real time" in r.message]
    assert srv.slips == 1 and said == ["WARNING"]
