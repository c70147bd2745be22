"""`clover-stsmc selfcheck`: is this vehicle ready for the node? One screen, OK / WARN / FAIL, a fix each.

What it checks follows the Clover's own selfcheck (FCU and firmware, estimator, board rotation,
battery, camera and calibration size, camera orientation, markers and map pose, vision fusion
parameters, vision against PX4's position, rangefinder, RC, CPU, clock), plus what this node needs:
PX4's offboard parameters, EKF2's settings for our vision pose, compiled kernels, the control
step's speed here, the map and the calibration against the frames.

Functional core, imperative shell: `gather()` talks to PX4 (pymavlink, through the node's own
`Link`), the camera and this computer, and fills a `Snapshot`; every `check_*` function is pure,
snapshot in, list of `Check` out, so each rule is tested on its own.
"""

from __future__ import annotations

import math
import os
import struct
import time
from dataclasses import dataclass, field

OK, WARN, FAIL = "OK", "WARN", "FAIL"
LEVELS = (OK, WARN, FAIL)


@dataclass(frozen=True)
class Check:
    name: str
    level: str  # OK | WARN | FAIL
    detail: str
    fix: str = ""


@dataclass
class CameraSample:
    """What the camera gave during the check, and what the estimator made of it."""

    spec: str
    error: str | None = None  # could not open, or a bad frame
    frames: int = 0
    span_s: float = 0.0
    frame_size: tuple | None = None  # (w, h) of the frames
    info_size: tuple = (0, 0)  # (w, h) of the calibration
    info_source: str = "<built-in>"
    rescale: bool = False  # vision.rescale_camera_info
    processed: int = 0  # frames given to the estimator
    ids_seen: tuple = ()  # map marker ids detected in any frame
    foreign_ids: int = 0  # detections of ids not in the map
    poses: list = field(default_factory=list)  # (pos_ned_m, rpy_ned_rad, n_markers, std_m)
    reasons: dict = field(default_factory=dict)  # why frames gave no pose
    optical_axis: str = "?"  # where the camera looks, in the body (from vision.extrinsics)
    cable: str = "?"  # where its image's y axis (the Clover's cable) points
    vision_sent: int = 0  # VISION_POSITION_ESTIMATE sent to PX4 during the check


@dataclass
class Snapshot:
    """Everything the checks read. Missing data is None (never a made-up default)."""

    connection: str = ""
    connected: bool = False
    pose: str = "mavlink"  # the node's pose source (node.pose; aruco when a camera is checked)
    mode: str = "UNKNOWN"
    armed: bool = False
    landed_state: int = 0
    sw_version: int | None = None  # AUTOPILOT_VERSION.flight_sw_version
    params: dict = field(default_factory=dict)  # name -> value (ints decoded)
    params_asked: tuple = ()
    local_rate_hz: float | None = None
    local_age_s: float | None = None
    local_pos_ned_m: tuple | None = None
    estimator_flags: int | None = None
    attitude_rad: tuple | None = None  # roll, pitch, yaw
    voltage_v: float | None = None
    battery_pct: int | None = None
    rc: tuple | None = None  # (channel count, rssi)
    distance: tuple | None = None  # (current_m, min_m, max_m, orientation)
    timesync_rtt_s: float | None = None
    timesync_answers: int = 0
    px4_uptime_s: float | None = None  # PX4's clock through TIMESYNC: since it booted
    wall_time_s: float = 0.0
    load_avg: tuple | None = None  # 1, 5, 15 min
    cpu_count: int = 1
    kernel_first_call_s: float | None = None
    kernels_compiled: int | None = None  # compiled in this run (None: unknown)
    kernels_loaded: int | None = None  # loaded from the cache
    numba: bool = True
    step_s: float | None = None  # one control step, median
    rate_hz: float = 100.0  # the configured loop rate
    map_path: str | None = None
    map_markers: int | None = None
    map_text: str = ""
    map_error: str | None = None
    camera: CameraSample | None = None
    min_battery_pct: float = 20.0


# ---------------------------------------------------------------------------------------- rules
# SENS_BOARD_ROT -> (roll, pitch, yaw) in degrees: PX4's rot_lookup (src/lib/conversion/rotation.h,
# v1.15), row for row; tests/data/px4_rotation_h.txt is the copy the test reads it against.
BOARD_ROTATIONS = {
    0: (0, 0, 0), 1: (0, 0, 45), 2: (0, 0, 90), 3: (0, 0, 135), 4: (0, 0, 180), 5: (0, 0, 225), 6: (0, 0, 270),
    7: (0, 0, 315), 8: (180, 0, 0), 9: (180, 0, 45), 10: (180, 0, 90), 11: (180, 0, 135), 12: (0, 180, 0),
    13: (180, 0, 225), 14: (180, 0, 270), 15: (180, 0, 315), 16: (90, 0, 0), 17: (90, 0, 45), 18: (90, 0, 90),
    19: (90, 0, 135), 20: (270, 0, 0), 21: (270, 0, 45), 22: (270, 0, 90), 23: (270, 0, 135), 24: (0, 90, 0),
    25: (0, 270, 0), 26: (0, 180, 90), 27: (0, 180, 270), 28: (90, 90, 0), 29: (180, 90, 0), 30: (270, 90, 0),
    31: (90, 180, 0), 32: (270, 180, 0), 33: (90, 270, 0), 34: (180, 270, 0), 35: (270, 270, 0),
    36: (90, 180, 90), 37: (90, 0, 270), 38: (90, 68, 293), 39: (0, 315, 0), 40: (90, 315, 0),
    41: (270, 0, 180), 42: (270, 0, 270), 43: (0, 90, 180), 44: (0, 9, 180), 45: (0, 45, 0),
    46: (270, 0, 225), 47: (270, 0, 315),
}


def board_rotation_text(rot: int) -> str:
    """'roll 180°, pitch 270°' for SENS_BOARD_ROT 34; 'none' for 0."""
    parts = [f"{axis} {deg}°" for axis, deg in zip(("roll", "pitch", "yaw"), BOARD_ROTATIONS[rot]) if deg]
    return ", ".join(parts) or "none"


# PX4 >= 1.14: COM_OBL_RC_ACT is the one offboard-loss action.
OBL_RC_ACT = {0: "Position", 1: "Altitude", 2: "Manual", 3: "Return", 4: "Land", 5: "Hold", 6: "Terminate",
              7: "Disarm"}
# PX4 <= 1.13 also had COM_OBL_ACT, the action when no RC is there.
OBL_ACT_OLD = {0: "Land", 1: "Hold", 2: "Return", 3: "Terminate", 4: "Lockdown"}
RC_IN_MODE = {0: "RC only", 1: "MAVLink joystick only", 2: "RC or joystick, with fallback",
              3: "RC or joystick, first kept", 4: "no manual control"}
HGT_REF = {0: "barometer", 1: "GNSS", 2: "rangefinder", 3: "vision"}
EV_CTRL_BITS = ((1, "horizontal position"), (2, "vertical position"), (4, "velocity"), (8, "yaw"))
EKF_FLAGS = ((1, "attitude"), (2, "horizontal velocity"), (4, "vertical velocity"), (8, "relative position"),
             (32, "vertical position"))
EKF_CONST_POS_MODE = 128

# Parameters read from PX4 (older names too: the ones absent on the autopilot are left out).
PARAMS = ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_OBL_ACT", "COM_RC_IN_MODE", "EKF2_EV_CTRL", "EKF2_HGT_REF",
          "EKF2_EV_DELAY", "EKF2_GPS_CTRL", "EKF2_BARO_CTRL", "SENS_BOARD_ROT", "BAT1_N_CELLS", "MPC_THR_HOVER")

MAX_EV_DELAY_WARN_MS = 0.5  # above: not "about 0"
MAX_EV_DELAY_FAIL_MS = 5.0  # above: a visible lag of the fused position at flight speeds
CELL_V_MIN, CELL_V_MAX, CELL_V_LOW = 3.0, 4.35, 3.6
LOCAL_FRESH_S = 1.0  # PX4 sends it at 30 Hz while it has a local position
MAX_LEVEL_TILT_DEG = 5.0  # on the ground, standing level
UPSIDE_DOWN_TILT_DEG = 30.0
MAX_VISION_TILT_DEG = 10.0  # the camera's tilt against PX4's
MAX_VISION_HORIZ_M, MAX_VISION_VERT_M, MAX_VISION_YAW_DEG = 0.5, 0.5, 8.0
SANE_YEAR = 2024


def _p(s: Snapshot, name: str):
    return s.params.get(name)


def _missing(name: str, why: str) -> Check:
    return Check(name, WARN, "not reported by PX4",
                 f"read it in QGroundControl ({why}); an older PX4 may name it otherwise")


def px4_version(v: int) -> tuple:
    """flight_sw_version: major << 24 | minor << 16 | patch << 8 | type (255 = release)."""
    return (v >> 24) & 0xFF, (v >> 16) & 0xFF, (v >> 8) & 0xFF, v & 0xFF


def check_fcu(s: Snapshot) -> list[Check]:
    if not s.connected:
        return [Check("FCU", FAIL, f"no PX4 heartbeat on {s.connection}",
                      "check the wiring/port and --connection (serial:/dev/ttyAMA0:921600, or the router's "
                      "udpin:HOST:PORT); is MAVROS holding the port? sudo systemctl stop clover")]
    state = f"{s.mode}, {'armed' if s.armed else 'disarmed'}"
    if s.sw_version is None:
        return [Check("FCU", WARN, f"connected ({state}), no AUTOPILOT_VERSION",
                      "the firmware did not answer REQUEST_MESSAGE 148; update PX4 to v1.14 or newer")]
    major, minor, patch, kind = px4_version(s.sw_version)
    ver = f"PX4 v{major}.{minor}.{patch}" + ("" if kind == 255 else f" (type {kind}, not a release)")
    if (major, minor) < (1, 14):
        return [Check("FCU", WARN, f"connected ({state}), {ver}",
                      "the EKF2 checks name v1.14+ parameters (EKF2_EV_CTRL, EKF2_HGT_REF); update PX4 or set "
                      "EKF2_AID_MASK / EKF2_HGT_MODE by hand")]
    return [Check("FCU", OK, f"connected ({state}), {ver}")]


def check_estimator(s: Snapshot) -> list[Check]:
    if not s.connected:
        return []
    if s.estimator_flags is not None:
        f = s.estimator_flags
        lacking = [name for bit, name in EKF_FLAGS if not f & bit]
        if f & EKF_CONST_POS_MODE or lacking:
            what = ", ".join(lacking) or "position (constant-position mode)"
            return [Check("estimator", WARN, f"EKF2 lacks {what}",
                          "normal before the vision pose is fed (the node feeds it; selfcheck does with --camera); "
                          "otherwise check EKF2_EV_CTRL and the camera")]
        return [Check("estimator", OK, f"EKF2 flags 0x{f:x}: attitude, velocity, position")]
    if s.local_rate_hz is None or s.local_age_s is None or s.local_age_s > LOCAL_FRESH_S:
        return [Check("estimator", WARN, "no fresh LOCAL_POSITION_NED: PX4 has no local position",
                      "normal before the vision pose is fed (selfcheck feeds it with --camera); otherwise check "
                      "EKF2_EV_CTRL and the estimator in QGroundControl")]
    return [Check("estimator", OK, f"LOCAL_POSITION_NED at {s.local_rate_hz:.0f} Hz (no ESTIMATOR_STATUS)")]


def check_board_rotation(s: Snapshot) -> list[Check]:
    if not s.connected:
        return []
    rot = _p(s, "SENS_BOARD_ROT")
    if rot is None:
        return [_missing("SENS_BOARD_ROT", "Sensors > board orientation")]
    rot = int(rot)
    if rot not in BOARD_ROTATIONS:
        return [Check("SENS_BOARD_ROT", FAIL, f"{rot}: no such board rotation",
                      "set SENS_BOARD_ROT to how the flight controller is mounted (0 = arrow forward, on top)")]
    out = []
    if s.attitude_rad is not None and s.landed_state in (0, 1) and not s.armed:
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, math.cos(s.attitude_rad[0]) * math.cos(s.attitude_rad[1])))))
        if tilt > UPSIDE_DOWN_TILT_DEG:
            return [Check("SENS_BOARD_ROT", FAIL, f"{rot} ({board_rotation_text(rot)}) but PX4 reads the standing "
                          f"vehicle tilted {tilt:.0f}°", "set SENS_BOARD_ROT to the board's real mounting, then "
                          "calibrate the level horizon")]
        if tilt > MAX_LEVEL_TILT_DEG:
            out.append(Check("level", WARN, f"PX4 reads the standing vehicle tilted {tilt:.1f}°",
                             "stand it on level ground, or redo the level-horizon calibration in QGroundControl"))
    if rot != 0:
        out.insert(0, Check("SENS_BOARD_ROT", WARN, f"{rot} ({board_rotation_text(rot)})",
                            "right only if the board is mounted so; the Clover 4.2 mounts it arrow forward: "
                            "SENS_BOARD_ROT 0"))
    else:
        out.insert(0, Check("SENS_BOARD_ROT", OK, "0 (arrow forward)"))
    return out


def check_battery(s: Snapshot) -> list[Check]:
    if not s.connected:
        return []
    n = _p(s, "BAT1_N_CELLS")
    v = s.voltage_v
    if v is None or not v > 0:
        return [Check("battery", WARN, "no voltage in SYS_STATUS", "connect the power module; check BAT1_V_CHANNEL")]
    if n is None:
        return [Check("battery", WARN, f"{v:.2f} V, BAT1_N_CELLS not reported", "set BAT1_N_CELLS to the pack's cells")]
    n = int(n)
    guess = max(1, round(v / 3.85))
    if n < 1 or not CELL_V_MIN <= v / n <= CELL_V_MAX:
        per = v / n if n >= 1 else math.inf
        return [Check("BAT1_N_CELLS", FAIL, f"{n} cells but the pack reads {v:.2f} V ({per:.2f} V a cell)",
                      f"set BAT1_N_CELLS to the pack's cell count ({guess}S reads right): PX4's remaining charge "
                      f"and low-battery failsafe depend on it")]
    per = v / n
    pct = "" if s.battery_pct is None or s.battery_pct < 0 else f", {s.battery_pct} %"
    if per < CELL_V_LOW or (s.battery_pct is not None and 0 <= s.battery_pct < s.min_battery_pct):
        return [Check("battery", FAIL, f"{n}S at {v:.2f} V ({per:.2f} V a cell{pct})",
                      f"charge the pack: the node refuses to take off below {s.min_battery_pct:g} %")]
    return [Check("battery", OK, f"{n}S at {v:.2f} V ({per:.2f} V a cell{pct})")]


def check_offboard(s: Snapshot) -> list[Check]:
    """The node streams SET_ATTITUDE_TARGET: PX4's reaction when that stream stops is the safety net."""
    if not s.connected:
        return []
    out = []
    t = _p(s, "COM_OF_LOSS_T")
    if t is None:
        out.append(_missing("COM_OF_LOSS_T", "Safety > offboard loss timeout"))
    elif t > 3.0 or t < 0.2:
        out.append(Check("COM_OF_LOSS_T", FAIL, f"{t:g} s", "set COM_OF_LOSS_T to 1.0 s: " + (
            "the vehicle flies on the node's last attitude setpoint that long after the node dies" if t > 3.0 else
            "one slow tick of the companion computer would trigger the failsafe")))
    elif t > 1.5 or t < 0.5:
        out.append(Check("COM_OF_LOSS_T", WARN, f"{t:g} s", "set COM_OF_LOSS_T to 1.0 s (PX4's default): it suits "
                             "the node's 100 Hz stream"))
    else:
        out.append(Check("COM_OF_LOSS_T", OK, f"{t:g} s"))
    act = _p(s, "COM_OBL_RC_ACT")
    old = _p(s, "COM_OBL_ACT")
    if act is None and old is None:
        out.append(_missing("COM_OBL_RC_ACT", "Safety > offboard loss failsafe"))
    if act is not None:
        a = int(act)
        name = OBL_RC_ACT.get(a)
        if name is None or a in (6, 7):
            out.append(Check("COM_OBL_RC_ACT", FAIL, f"{a} ({name or 'unknown'})",
                             "set COM_OBL_RC_ACT to 4 (Land) or 0 (Position, with a pilot): a node that dies in the "
                             "air must not stop the motors"))
        elif a in (1, 2, 3):
            out.append(Check("COM_OBL_RC_ACT", WARN, f"{a} ({name})",
                             "set COM_OBL_RC_ACT to 4 (Land) or 0 (Position): Return needs a home and GPS, "
                             "Altitude and Manual a pilot on the sticks"))
        else:
            out.append(Check("COM_OBL_RC_ACT", OK, f"{a} ({name})"))
    if old is not None:
        a = int(old)
        name = OBL_ACT_OLD.get(a)
        if name is None or a >= 3:
            out.append(Check("COM_OBL_ACT", FAIL, f"{a} ({name or 'unknown'})",
                             "set COM_OBL_ACT to 0 (Land): a node that dies in the air must not stop the motors"))
        elif a == 2:
            out.append(Check("COM_OBL_ACT", WARN, f"{a} ({name})", "set COM_OBL_ACT to 0 (Land): Return needs a home "
                             "and GPS"))
        else:
            out.append(Check("COM_OBL_ACT", OK, f"{a} ({name})"))
    return out


def check_rc(s: Snapshot) -> list[Check]:
    if not s.connected:
        return []
    mode = _p(s, "COM_RC_IN_MODE")
    if mode is None:
        return [_missing("COM_RC_IN_MODE", "Radio > RC input mode")]
    mode = int(mode)
    name = RC_IN_MODE.get(mode, "unknown")
    rc = s.rc is not None and s.rc[0] > 0 and s.rc[1] != 0
    seen = f"RC seen ({s.rc[0]} channels, RSSI {s.rc[1]})" if rc else "no RC seen"
    if mode not in RC_IN_MODE:
        return [Check("COM_RC_IN_MODE", FAIL, f"{mode}: unknown", "set COM_RC_IN_MODE to 0 (RC)")]
    if mode == 4:
        return [Check("COM_RC_IN_MODE", WARN, f"4 ({name}), {seen}",
                      "nobody can take over from the node: set COM_RC_IN_MODE to 0 and fly with a safety pilot")]
    if mode == 1:
        return [Check("COM_RC_IN_MODE", WARN, f"1 ({name}), {seen}",
                      "the RC transmitter is ignored: set COM_RC_IN_MODE to 0 (RC) for a safety pilot")]
    if not rc:
        return [Check("RC", WARN, f"COM_RC_IN_MODE {mode} ({name}), {seen}",
                      "switch the transmitter on and bind it: without it PX4 fails safe when manual control is lost")]
    return [Check("RC", OK, f"COM_RC_IN_MODE {mode} ({name}), {seen}")]


def check_ev_fusion(s: Snapshot) -> list[Check]:
    """EKF2 settings for the node's VISION_POSITION_ESTIMATE (PX4 >= 1.14 names)."""
    if not s.connected:
        return []
    out = []
    ctrl = _p(s, "EKF2_EV_CTRL")
    hgt = _p(s, "EKF2_HGT_REF")
    if ctrl is None:
        out.append(_missing("EKF2_EV_CTRL", "EKF2 > external vision control"))
    else:
        c = int(ctrl)
        on = [name for bit, name in EV_CTRL_BITS if c & bit]
        desc = f"{c} ({', '.join(on) or 'nothing'})"
        if not c & 1:
            out.append(Check("EKF2_EV_CTRL", FAIL, desc, "set EKF2_EV_CTRL to 11 (horizontal + vertical position + "
                             "yaw): PX4 ignores the vision pose now, and has no position after a hand-over"))
        elif hgt is not None and int(hgt) == 3 and not c & 2:
            out.append(Check("EKF2_EV_CTRL", FAIL, desc, "set EKF2_EV_CTRL to 11: EKF2_HGT_REF is vision but "
                             "vision height is not fused"))
        elif not c & 8:
            out.append(Check("EKF2_EV_CTRL", WARN, desc, "set EKF2_EV_CTRL to 11: without vision yaw PX4's heading "
                             "(magnetometer) and the map's drift apart indoors"))
        else:
            out.append(Check("EKF2_EV_CTRL", OK, desc))
    if hgt is None:
        out.append(_missing("EKF2_HGT_REF", "EKF2 > height reference"))
    else:
        out.append(_check_height_reference(s, int(hgt)))
    d = _p(s, "EKF2_EV_DELAY")
    if d is None:
        out.append(_missing("EKF2_EV_DELAY", "EKF2 > vision delay"))
    else:
        fix = ("set EKF2_EV_DELAY to 0: the node stamps each vision pose with its capture time through TIMESYNC, "
               "and PX4 subtracts EKF2_EV_DELAY from that stamp again")
        if abs(d) > MAX_EV_DELAY_FAIL_MS:
            out.append(Check("EKF2_EV_DELAY", FAIL, f"{d:g} ms: PX4 places each pose {d:g} ms before it was taken",
                             fix))
        elif abs(d) > MAX_EV_DELAY_WARN_MS:
            out.append(Check("EKF2_EV_DELAY", WARN, f"{d:g} ms", fix))
        else:
            out.append(Check("EKF2_EV_DELAY", OK, f"{d:g} ms (the stamp is the capture time)"))
    for name, why in (("EKF2_GPS_CTRL", "GNSS fusion may suppress vision aiding indoors"),
                      ("EKF2_BARO_CTRL", "the barometer drifts indoors and pulls PX4's height from the camera's")):
        v = _p(s, name)
        if v is not None and int(v) != 0:
            out.append(Check(name, WARN, f"{int(v)}", f"set {name} to 0 to fly on the camera: {why}"))
    return out


def _check_height_reference(s: Snapshot, h: int) -> Check:
    name = HGT_REF.get(h, "unknown")
    if s.pose != "aruco":
        # The node sends no vision pose: PX4 holds its height on whatever the vehicle carries
        # (GNSS outdoors, motion capture as vision), which is its integrator's choice, not ours.
        if h in HGT_REF:
            return Check("EKF2_HGT_REF", OK, f"{h} ({name}; PX4's own on pose {s.pose})")
        return Check("EKF2_HGT_REF", WARN, f"{h} (unknown)", "set EKF2_HGT_REF to the height source the vehicle "
                     "carries (0 barometer, 1 GNSS, 2 rangefinder, 3 vision), then reboot PX4: it reads it at boot")
    reboot = "; reboot PX4 after setting it (it reads the height reference at boot only)"
    if h == 3:
        return Check("EKF2_HGT_REF", OK, f"3 ({name})")
    if h == 2:
        return Check("EKF2_HGT_REF", WARN, f"2 ({name})", "on a Clover's rangefinder it flies; set EKF2_HGT_REF to "
                     "3 (vision) for PX4's height to be the map's (the rangefinder's differs over anything on the "
                     "floor)" + reboot)
    return Check("EKF2_HGT_REF", FAIL, f"{h} ({name})", "set EKF2_HGT_REF to 3 (vision): indoors the barometer "
                 "drifts and there is no GNSS, so PX4's height leaves the camera's" + reboot)


def check_rangefinder(s: Snapshot) -> list[Check]:
    if not s.connected:
        return []
    if s.distance is None:
        return [Check("rangefinder", WARN, "no DISTANCE_SENSOR", "connect the VL53L1X (optional for this node; "
                      "the Clover uses it for height near the floor)")]
    cur, lo, hi, orient = s.distance
    if orient != 25:
        return [Check("rangefinder", WARN, f"{cur:.2f} m, orientation {orient} (not downward)",
                      "a downward rangefinder reports orientation 25 (PITCH_270); check SENS_*_ROT")]
    if not lo <= cur <= hi:
        return [Check("rangefinder", WARN, f"{cur:.2f} m, outside its {lo:.2f}..{hi:.2f} m", "clean the sensor; "
                      "on the ground some read out of range")]
    return [Check("rangefinder", OK, f"{cur:.2f} m downward ({lo:.2f}..{hi:.2f} m)")]


def check_clock(s: Snapshot) -> list[Check]:
    out = []
    year = time.gmtime(s.wall_time_s).tm_year
    if year < SANE_YEAR:
        out.append(Check("clock", WARN, f"system time is {time.strftime('%Y-%m-%d %H:%M', time.gmtime(s.wall_time_s))}",
                         "set the date (NTP: a network, or `sudo date -s`): flight logs are named by it"))
    if s.connected:
        if s.timesync_answers == 0 or s.timesync_rtt_s is None:
            out.append(Check("TIMESYNC", FAIL, "PX4 did not answer TIMESYNC", "the vision stamps need it: check the "
                             "router forwards TIMESYNC both ways (mavlink-router/MAVProxy), or update PX4"))
        elif s.timesync_rtt_s > 0.05:
            out.append(Check("TIMESYNC", WARN, f"round trip {s.timesync_rtt_s * 1e3:.0f} ms",
                             "a slow link: a serial port at 921600 baud, or a router on this computer"))
        else:
            up = "" if s.px4_uptime_s is None else f", PX4 up {s.px4_uptime_s:.0f} s"
            out.append(Check("TIMESYNC", OK, f"round trip {s.timesync_rtt_s * 1e3:.1f} ms, "
                             f"{s.timesync_answers} answers{up}"))
    if year >= SANE_YEAR and not out:
        out.append(Check("clock", OK, time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(s.wall_time_s))))
    elif year >= SANE_YEAR:
        out.insert(0, Check("clock", OK, time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(s.wall_time_s))))
    return out


def check_cpu(s: Snapshot) -> list[Check]:
    if s.load_avg is None:
        return [Check("CPU", WARN, "no load average on this system", "")]
    per = s.load_avg[0] / max(1, s.cpu_count)
    detail = f"load {s.load_avg[0]:.2f} on {s.cpu_count} cores (1 min)"
    if per > 0.9:
        # Never a FAIL: a moment's load says little, but the loop's timing will show it.
        return [Check("CPU", WARN, detail, "other processes compete with the loop: `top`, and stop what the "
                      "flight does not need (on the Clover's image: sudo systemctl stop clover)")]
    return [Check("CPU", OK, detail)]


def check_kernels(s: Snapshot) -> list[Check]:
    if not s.numba:
        return [Check("kernels", WARN, "numba is not installed: the loop runs as plain Python",
                      "pip install numba (aarch64 wheels need a 64-bit OS)")]
    if s.kernel_first_call_s is None:
        return []
    if s.kernels_compiled:
        return [Check("kernels", WARN, f"{s.kernels_compiled} compiled now ({s.kernel_first_call_s:.1f} s)",
                      "run `clover-stsmc warm-up` once after installing; they are cached now")]
    if s.kernels_compiled is None and s.kernel_first_call_s > 2.0:
        return [Check("kernels", WARN, f"the first control step took {s.kernel_first_call_s:.1f} s (compiling)",
                      "run `clover-stsmc warm-up` once after installing; they are cached now")]
    loaded = "" if s.kernels_loaded is None else f"{s.kernels_loaded} loaded, "
    return [Check("kernels", OK, f"cached ({loaded}ready in {s.kernel_first_call_s * 1e3:.0f} ms)")]


def check_loop(s: Snapshot) -> list[Check]:
    if s.step_s is None:
        return []
    budget = 1.0 / s.rate_hz
    share = s.step_s / budget
    detail = (f"control step {s.step_s * 1e6:.0f} µs: {1 / s.step_s:,.0f} Hz possible, {s.rate_hz:g} Hz configured "
              f"({share:.1%} of the period)")
    if share > 0.5:
        return [Check("loop rate", FAIL, detail, "lower control.rate_hz, or stop other load: the step, the camera "
                      "and the link must fit in one period")]
    if share > 0.1:
        return [Check("loop rate", WARN, detail, "little room for the camera: lower control.rate_hz or the load")]
    return [Check("loop rate", OK, detail)]


def check_map(s: Snapshot) -> list[Check]:
    if s.map_path is None:
        return [Check("map", WARN, "not checked", "give --map (the one `fly --map` will use)")]
    if s.map_error:
        return [Check("map", FAIL, s.map_error, "fix the map file: `clover-stsmc map check FILE` says more")]
    return [Check("map", OK, s.map_text)]


def check_camera(s: Snapshot) -> list[Check]:
    c = s.camera
    if c is None:
        return [Check("camera", WARN, "not checked", "give --camera (and --camera-info) as for `fly`")]
    if c.error:
        return [Check("camera", FAIL, c.error, "check the device (`v4l2-ctl --list-devices`) and that no other "
                      "process holds it (the Clover's camera node: sudo systemctl stop clover)")]
    if c.frames == 0 or c.frame_size is None:
        return [Check("camera", FAIL, f"no frames from {c.spec}", "check the cable and the device; on the Clover's "
                      "image another process may hold the camera")]
    fps = (c.frames - 1) / c.span_s if c.frames > 1 and c.span_s > 0 else 0.0
    out = [Check("camera", OK, f"{c.frames} frames at {fps:.0f} fps, {c.frame_size[0]}x{c.frame_size[1]}")]
    fw, fh = c.frame_size
    iw, ih = c.info_size
    if (fw, fh) != (iw, ih):
        same_aspect = iw > 0 and ih > 0 and abs(fw / iw - fh / ih) < 1e-3
        if c.rescale and same_aspect:
            out.append(Check("camera_info", WARN, f"{c.info_source} is {iw}x{ih}, frames {fw}x{fh}: rescaled",
                             "calibrate at the frames' size for the best accuracy (`clover-stsmc calibrate`)"))
        else:
            out.append(Check("camera_info", FAIL, f"{c.info_source} is calibrated at {iw}x{ih}, the frames are "
                             f"{fw}x{fh}", "give the calibration for that size (--camera-info), or set "
                             "vision.rescale_camera_info: true" + ("" if same_aspect else " (needs the same aspect)")))
    else:
        out.append(Check("camera_info", OK, f"{c.info_source}: {iw}x{ih}, matches the frames"))
    return out


def _rot_tilt_deg(rpy) -> float:
    return math.degrees(math.acos(max(-1.0, min(1.0, math.cos(rpy[0]) * math.cos(rpy[1])))))


def _angle_deg(a: float) -> float:
    return (math.degrees(a) + 180.0) % 360.0 - 180.0


def check_vision(s: Snapshot) -> list[Check]:
    """Markers and map pose, the camera's orientation, and the pose against PX4's."""
    c = s.camera
    if c is None or c.error or c.frames == 0 or (c.frame_size and c.frame_size != c.info_size and not c.rescale):
        return []
    out = []
    seen = len(c.ids_seen)
    reasons = ", ".join(f"{k} ×{v}" for k, v in sorted(c.reasons.items(), key=lambda kv: -kv[1])) or "none"
    if seen == 0:
        foreign = f" ({c.foreign_ids} markers not in the map: wrong map or dictionary?)" if c.foreign_ids else ""
        lvl = FAIL if c.foreign_ids else WARN
        out.append(Check("markers", lvl, f"no map markers in {c.processed} frames{foreign}",
                         "hold the vehicle 0.5 m or more above the map (on the ground the camera is too close), "
                         "in light" if not c.foreign_ids else "give the map and --dictionary the markers were "
                         "printed with"))
        return out
    if not c.poses:
        out.append(Check("map pose", FAIL, f"{seen} map markers seen, no pose in {c.processed} frames ({reasons})",
                         "check the map's marker positions and sizes against the print, and the calibration"))
        return out
    pos, rpy, n, std = c.poses[-1]
    sigma = "" if std is None else f", σ {max(std) * 100:.1f} cm"
    out.append(Check("map pose", OK, f"{len(c.poses)} poses of {c.processed} frames, {seen} markers seen, the "
                     f"last from {n} at N {pos[0]:.2f} E {pos[1]:.2f} D {pos[2]:.2f} m{sigma}"))
    tilt_v = _rot_tilt_deg(rpy)
    where = f"camera looks {c.optical_axis}, cable {c.cable}"
    if s.attitude_rad is not None:
        tilt_px4 = _rot_tilt_deg(s.attitude_rad)
        off = max(abs(_angle_deg(rpy[0] - s.attitude_rad[0])), abs(_angle_deg(rpy[1] - s.attitude_rad[1])))
        if off > MAX_VISION_TILT_DEG:
            out.append(Check("camera orientation", FAIL, f"{where}; the pose is tilted {tilt_v:.0f}°, PX4 says "
                             f"{tilt_px4:.0f}°", "vision.extrinsics do not match how the camera is mounted "
                             "(facing down, cable backward: 0.05 0 -0.07 -1.5708 0 3.1416)"))
        else:
            out.append(Check("camera orientation", OK, f"{where}; pose upright ({off:.1f}° from PX4's tilt)"))
    elif tilt_v > MAX_VISION_TILT_DEG:
        out.append(Check("camera orientation", WARN, f"{where}; the pose is tilted {tilt_v:.0f}°",
                         "stand the vehicle level; if it is, vision.extrinsics do not match the mounting"))
    else:
        out.append(Check("camera orientation", OK, f"{where}; pose upright ({tilt_v:.1f}°)"))
    if s.connected:
        out += _vision_vs_px4(s, pos, rpy)
    return out


def _vision_vs_px4(s: Snapshot, pos, rpy) -> list[Check]:
    if s.local_pos_ned_m is None or s.local_age_s is None or s.local_age_s > LOCAL_FRESH_S:
        return [Check("vision vs PX4", FAIL, "PX4 has no local position while fed the vision pose",
                      "set EKF2_EV_CTRL 11 and EKF2_HGT_REF 3, then reboot PX4")]
    lp = s.local_pos_ned_m
    horiz = math.hypot(pos[0] - lp[0], pos[1] - lp[1])
    vert = pos[2] - lp[2]
    yaw = None if s.attitude_rad is None else _angle_deg(rpy[2] - s.attitude_rad[2])
    detail = f"{horiz:.2f} m apart horizontally, {vert:+.2f} m vertically" + (
        "" if yaw is None else f", yaw {yaw:+.1f}°")
    if horiz > MAX_VISION_HORIZ_M or abs(vert) > MAX_VISION_VERT_M:
        return [Check("vision vs PX4", FAIL, detail, "PX4 does not fuse the vision pose: EKF2_EV_CTRL 11, "
                      "EKF2_HGT_REF 3, EKF2_EV_DELAY 0, and no GNSS/baro fusion (EKF2_GPS_CTRL/EKF2_BARO_CTRL 0)")]
    if yaw is not None and abs(yaw) > MAX_VISION_YAW_DEG:
        return [Check("vision vs PX4", FAIL, detail, "PX4's heading is not the map's: EKF2_EV_CTRL 11 (vision "
                      "yaw); or vision.extrinsics' yaw is wrong (cable forward: yaw +1.5708)")]
    return [Check("vision vs PX4", OK, detail)]


CHECKS = (check_fcu, check_estimator, check_board_rotation, check_battery, check_offboard, check_rc, check_ev_fusion,
          check_rangefinder, check_clock, check_cpu, check_kernels, check_loop, check_map, check_camera, check_vision)


def run_checks(s: Snapshot) -> list[Check]:
    out = []
    for fn in CHECKS:
        out += fn(s)
    return out


def exit_code(checks: list[Check]) -> int:
    """0 when nothing failed (warnings alone pass), 1 on any FAIL."""
    return 1 if any(c.level == FAIL for c in checks) else 0


def format_report(checks: list[Check], title: str = "") -> list[str]:
    w = max([len(c.name) for c in checks] + [8])
    lines = [title] if title else []
    for c in checks:
        lines.append(f"{c.level:<4}  {c.name:<{w}}  {c.detail}")
        if c.fix and c.level != OK:
            lines.append(f"{'':<4}  {'':<{w}}  fix: {c.fix}")
    n = {lvl: sum(c.level == lvl for c in checks) for lvl in LEVELS}
    lines.append(f"{n[OK]} OK, {n[WARN]} WARN, {n[FAIL]} FAIL")
    return lines


# ---------------------------------------------------------------------------------- the shell
INT_TYPES = (1, 2, 3, 4, 5, 6)  # MAV_PARAM_TYPE u/int 8..32, sent bytewise by PX4


def decode_param(value: float, ptype: int):
    if ptype in INT_TYPES:
        return struct.unpack("<i", struct.pack("<f", value))[0]
    return float(value)


def _camera_error(spec: str, text: str) -> str:
    """The finding of the check named "camera": the device first, not the word again (the
    capture's own errors start "camera SPEC: ...", for the command line)."""
    for prefix in (f"camera {spec!r}", f"camera {spec}", "camera"):
        if text.startswith(prefix):
            text = text[len(prefix):].lstrip(": ")
            break
    return f"{spec}: {text}"


def _direction(v) -> str:
    """A body FRD vector in the Clover's words."""
    names = (("forward", "backward"), ("right", "left"), ("downward", "upward"))
    k = max(range(3), key=lambda i: abs(v[i]))
    if abs(v[k]) < 0.9:
        return "custom"
    return names[k][0 if v[k] > 0 else 1]


def _sample_control(cfg, snap: Snapshot, n_steps: int = 2000):
    """The node's kernels on their first call (cached or compiled), then N control steps timed."""
    import numpy as np

    from . import _jit
    from .config import build_controller
    from .control.controller import Reference

    snap.numba = _numba_present() and os.environ.get("NUMBA_DISABLE_JIT", "0") in ("", "0")
    ctrl = build_controller(cfg.control, 1)
    z = np.zeros((1, 3))

    def first():
        st = ctrl.init_state(z)
        ctrl.step(st, z, Reference(z, z, z), np.zeros(1), cfg.control.dt_s, np.zeros(1))

    try:  # every kernel the node's loop calls, as `clover-stsmc warm-up` compiles them
        from .warmup import warm_kernels
    except ImportError:
        warm_kernels = None
    report = getattr(_jit, "compile_report", None)
    if warm_kernels is not None:
        snap.kernel_first_call_s, snap.kernels_compiled, snap.kernels_loaded = warm_kernels(
            cfg, [cfg.control.controller])
        first()
    elif report is not None:
        snap.kernel_first_call_s, snap.kernels_compiled, snap.kernels_loaded = report(first)
    else:
        t0 = time.perf_counter()
        first()
        snap.kernel_first_call_s = time.perf_counter() - t0
    st = ctrl.init_state(z)
    ref = Reference(z.copy(), z.copy(), z.copy())
    pos = np.array([[0.01, -0.02, -1.0]])
    times = []
    for k in range(n_steps):
        t0 = time.perf_counter()
        st, _ = ctrl.step(st, pos, ref, np.zeros(1), cfg.control.dt_s, np.zeros(1))
        times.append(time.perf_counter() - t0)
    snap.step_s = float(np.median(times))
    snap.rate_hz = cfg.control.rate_hz


def _numba_present() -> bool:
    try:
        import numba  # noqa: F401
        return True
    except ImportError:
        return False


def _load_map(path: str, snap: Snapshot):
    from .errors import UserError
    from .vision.maps import load_map

    snap.map_path = path
    try:
        m = load_map(path)
    except UserError as exc:
        snap.map_error = str(exc)
        return None
    lo, hi = m.bounds_m()
    snap.map_markers = len(m.markers)
    snap.map_text = (f"{path}: {len(m.markers)} markers, {m.dictionary}, x {lo[0]:.2f}..{hi[0]:.2f} m, "
                     f"y {lo[1]:.2f}..{hi[1]:.2f} m")
    return m


class _Listener:
    """What the Link does not keep: parameter types, versions, RC, rangefinder, EKF flags, rates."""

    def __init__(self):
        self.params: dict = {}
        self.sw_version = None
        self.rc = None
        self.distance = None
        self.flags = None
        self.voltage_v = None
        self.battery_pct = None
        self.landed_state = 0
        self.local_times: list = []
        self.local_pos_ned_m = None
        self.attitude_rad = None
        self.rtts: list = []
        self.timesync_sent: set = set()  # ts1 of our own requests (time.monotonic_ns at the send)

    def __call__(self, msg, now: float):
        kind = msg.get_type()
        if kind == "PARAM_VALUE":
            self.params[msg.param_id] = decode_param(msg.param_value, msg.param_type)
        elif kind == "AUTOPILOT_VERSION":
            self.sw_version = msg.flight_sw_version
        elif kind == "RC_CHANNELS":
            self.rc = (msg.chancount, msg.rssi)
        elif kind == "DISTANCE_SENSOR":
            self.distance = (msg.current_distance / 100, msg.min_distance / 100, msg.max_distance / 100,
                             msg.orientation)
        elif kind == "ESTIMATOR_STATUS":
            self.flags = msg.flags
        elif kind == "SYS_STATUS":
            if msg.voltage_battery not in (0, 65535):
                self.voltage_v = msg.voltage_battery / 1000
            self.battery_pct = msg.battery_remaining if msg.battery_remaining >= 0 else None
        elif kind == "EXTENDED_SYS_STATE":
            self.landed_state = msg.landed_state
        elif kind == "LOCAL_POSITION_NED":
            p = (msg.x, msg.y, msg.z)
            if all(math.isfinite(v) for v in p):
                self.local_times.append(now)
                self.local_pos_ned_m = p
        elif kind == "ATTITUDE":
            a = (msg.roll, msg.pitch, msg.yaw)
            if all(math.isfinite(v) for v in a):
                self.attitude_rad = a
        elif kind == "TIMESYNC" and msg.tc1 != 0 and msg.ts1 in self.timesync_sent:
            # The real clock at the answer's arrival against ours at the send: `now` is the poll's
            # start (an answer within the same poll read 0.0 ms) and may be a simulator's clock.
            self.timesync_sent.discard(msg.ts1)
            rtt = (time.monotonic_ns() - msg.ts1) * 1e-9
            if 0 <= rtt < 5.0:
                self.rtts.append(rtt)


TIMESYNC_WAIT_S = 0.1  # polled tightly this long for the answer; a later one still counts


def _timesync_probe(link, lis: _Listener, clock):
    """One TIMESYNC request of our own, stamped with the real clock, and a tight wait for its
    answer (the listen loop's sleep would otherwise be part of the round trip)."""
    ts1 = time.monotonic_ns()
    lis.timesync_sent.add(ts1)
    link.conn.mav.timesync_send(0, ts1)
    deadline = time.monotonic() + TIMESYNC_WAIT_S
    while ts1 in lis.timesync_sent and time.monotonic() < deadline:
        link.poll(clock())
        time.sleep(0.0002)


class _VisionSampler:
    """Frames through the node's own estimator; poses go to PX4 as the node sends them."""

    def __init__(self, vision_cfg, camera_spec: str, marker_map, link, clock, forward: bool = True):
        from .errors import UserError
        from .vision.camera import Extrinsics, clover_camera, load_camera_info
        from .vision.capture import open_capture
        from .vision.estimator import DetectorConfig, EstimatorConfig, PoseEstimator

        vc = vision_cfg
        self.sample = c = CameraSample(camera_spec, rescale=vc.rescale_camera_info)
        self.link, self.forward = link, forward
        self.est = None
        self.capture = None
        self.t_first = self.t_last = None
        self._ids: set = set()
        try:
            cam = load_camera_info(vc.camera_info) if vc.camera_info else clover_camera(vc.width, vc.height)
        except UserError as exc:
            c.error = str(exc)
            return
        c.info_size, c.info_source = (cam.width, cam.height), cam.source
        self.cam = cam
        ext = Extrinsics.from_clover(*vc.extrinsics)
        c.optical_axis = _direction(ext.R_body_cam[:, 2])
        c.cable = _direction(ext.R_body_cam[:, 1])
        if marker_map is not None:
            # The camera's own tilt is what is checked: never PX4's in its place.
            self.est = PoseEstimator(marker_map, cam, ext, DetectorConfig(corner_refinement=vc.corner_refinement),
                                     EstimatorConfig(known_tilt="never", max_reprojection_px=vc.max_reprojection_px,
                                                     max_speed_mps=vc.max_speed_mps),
                                     placement=vc.placement, ceiling_height_m=vc.ceiling_height_m or 0.0)
        try:
            self.capture = open_capture(camera_spec, clock, vc.fps, cam.width, cam.height)
        except UserError as exc:
            c.error = _camera_error(camera_spec, str(exc))

    def poll(self, now: float):
        import numpy as np

        c = self.sample
        if self.capture is None or c.error:
            return
        try:
            frames = self.capture.poll(now)
        except Exception as exc:  # a broken device is a finding here, not a crash
            c.error = _camera_error(c.spec, str(exc))
            return
        if not frames:
            return
        for f in frames:
            self.t_first = f.t_s if self.t_first is None else self.t_first
            self.t_last = f.t_s
        c.frames += len(frames)
        c.span_s = (self.t_last - self.t_first) if c.frames > 1 else 0.0
        f = frames[-1]
        img = f.image
        if not isinstance(img, np.ndarray) or img.dtype != np.uint8 or img.ndim not in (2, 3):
            c.error = f"{c.spec}: frames of {getattr(img, 'dtype', type(img))}, expected 8-bit images"
            return
        h, w = img.shape[:2]
        c.frame_size = (w, h)
        if self.est is None:
            return
        if (w, h) != c.info_size:
            if not c.rescale or abs(w / c.info_size[0] - h / c.info_size[1]) > 1e-3:
                return
            if (self.est.cam.width, self.est.cam.height) != (w, h):
                self.est.set_camera(self.cam.rescaled(w, h))
        import cv2

        gray = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        corners, ids = self.est.detect(gray)
        c.processed += 1
        known = [int(i) for i in ids if self.est.map.index(i) is not None]
        self._ids.update(known)
        c.foreign_ids += len(ids) - len(known)
        c.ids_seen = tuple(sorted(self._ids))
        self.est.stats.frames += 1
        pose = self.est.solve(corners, ids, f.t_s, None)
        c.reasons = dict(self.est.stats.reasons)
        if pose is None:
            return
        std = None if pose.pos_std_m is None else tuple(float(v) for v in pose.pos_std_m)
        c.poses.append((tuple(float(v) for v in pose.pos_ned_m), pose.rpy_ned_rad, pose.n_markers, std))
        if self.forward and self.link is not None and self.link.px4_offset_s is not None:
            self.link.send_vision_position(f.t_s, pose.pos_ned_m, pose.rpy_ned_rad, pose.pos_std_m)
            c.vision_sent += 1

    def close(self):
        if self.capture is not None:
            self.capture.close()


def gather(cfg, camera: str | None = None, map_path: str | None = None, listen_s: float = 3.0,
           heartbeat_timeout_s: float = 5.0, local: bool = True, clock=time.monotonic) -> Snapshot:
    """Talk to PX4 for `listen_s` (parameters, versions, telemetry rates, TIMESYNC), feed it the
    camera's poses meanwhile, and measure this computer. Nothing here decides anything."""
    from .clock import MonotonicClock
    from .node.link import M, Link

    nc = cfg.node
    spec = camera or cfg.vision.camera
    # A camera checked here feeds PX4 its pose as the node would: PX4 must fuse it as on pose aruco.
    snap = Snapshot(connection=nc.connection, wall_time_s=time.time(), cpu_count=os.cpu_count() or 1,
                    min_battery_pct=nc.min_battery_pct, rate_hz=cfg.control.rate_hz,
                    pose="aruco" if spec else nc.pose)
    try:
        snap.load_avg = os.getloadavg()
    except (OSError, AttributeError):
        snap.load_avg = None
    map_path = map_path or cfg.vision.map
    marker_map = _load_map(map_path, snap) if map_path else None
    if local:
        _sample_control(cfg, snap)
    key = None
    if nc.signing_key:
        from .signing import load_key
        key = load_key(nc.signing_key)
    link = Link(nc.connection, nc.system_id, nc.component_id, nc.target_system or None, signing_key=key)
    lis = _Listener()
    link.listeners.append(lis)
    sampler = None
    try:
        if spec:
            sampler = _VisionSampler(cfg.vision, spec, marker_map, link, MonotonicClock(),
                                     forward=cfg.vision.forward_to_px4)
        deadline = clock() + heartbeat_timeout_s
        while clock() < deadline and link.target_system is None:
            link.poll(clock())
            if sampler is not None:
                sampler.poll(clock())
            time.sleep(0.01)
        snap.connected = link.target_system is not None
        if snap.connected:
            now = clock()
            link.command(now, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            link.command(now, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_ESTIMATOR_STATUS)
            end = now + listen_s
            next_ask = last_poll = now
            while clock() < end:
                now = last_poll = clock()
                if now >= next_ask:
                    next_ask = now + 0.5
                    for name in PARAMS:
                        if name not in lis.params:
                            link.request_param(name)
                    _timesync_probe(link, lis, clock)
                link.poll(now)
                if sampler is not None:
                    sampler.poll(now)
                time.sleep(0.005)
            if lis.sw_version is None:  # older firmware: the capabilities request
                link.command(clock(), M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
                end = clock() + 0.5
                while clock() < end and lis.sw_version is None:
                    link.poll(clock())
                    time.sleep(0.01)
            tel = link.tel
            snap.mode, snap.armed, snap.landed_state = tel.mode, tel.armed, lis.landed_state
            snap.params = dict(lis.params)
            snap.params_asked = PARAMS
            snap.sw_version = lis.sw_version
            snap.estimator_flags = lis.flags
            snap.voltage_v = lis.voltage_v
            snap.battery_pct = lis.battery_pct
            snap.rc, snap.distance = lis.rc, lis.distance
            snap.attitude_rad = lis.attitude_rad
            ts = lis.local_times
            if len(ts) > 1:
                snap.local_rate_hz = (len(ts) - 1) / (ts[-1] - ts[0]) if ts[-1] > ts[0] else None
                snap.local_age_s = last_poll - ts[-1]  # at the last look, not after the slow parts
                snap.local_pos_ned_m = lis.local_pos_ned_m
            snap.timesync_answers = len(lis.rtts)
            # The fastest: an answer read late (past the tight wait) waited for this loop too.
            snap.timesync_rtt_s = min(lis.rtts) if lis.rtts else None
            if link.px4_offset_s is not None:
                snap.px4_uptime_s = last_poll + link.px4_offset_s
    finally:
        if sampler is not None:
            sampler.close()
            snap.camera = sampler.sample
        link.close()
    return snap


def main(args) -> int:
    """The CLI's `selfcheck`: gather, check, print one screen; exit 1 on any FAIL."""
    from dataclasses import replace

    from .config import load_config
    from .node.link import parse_connection

    cfg = load_config(args.config)
    node_kw = {k: v for k, v in dict(connection=args.connection, signing_key=args.signing_key).items() if v}
    vis_kw = {k: v for k, v in dict(camera=args.camera, camera_info=args.camera_info, map=args.map).items() if v}
    cfg = replace(cfg, node=replace(cfg.node, **node_kw), vision=replace(cfg.vision, **vis_kw))
    parse_connection(cfg.node.connection)  # a bad string is bad input (exit 2), before anything runs
    snap = gather(cfg, listen_s=args.listen_s)
    checks = run_checks(snap)
    for line in format_report(checks, f"clover-stsmc selfcheck: {cfg.node.connection}"):
        print(line)
    return exit_code(checks)
