"""The MAVLink side of the simulated PX4: one UDP socket like PX4 SITL's offboard link.

PX4 SITL instance i binds 14580+i and sends to 127.0.0.1:14540+i; we do the
same by default and take any ports on request. Telemetry goes out at PX4's
onboard-link rates, adjustable with MAV_CMD_SET_MESSAGE_INTERVAL. Ground
truth goes to a separate port as JSON lines: the node never reads it in flight.
"""

from __future__ import annotations

import json
import logging
import math
import socket
import struct
import time
from collections import deque
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from clover_stsmc.geometry import quat_to_euler, quat_to_rotmat

from .autopilot import ACCEPTED, FORCE_MAGIC, UNSUPPORTED, AttitudeTarget, Autopilot, PositionTarget, _given, custom_mode
from .params import INT32, decode_value, encode_value

log = logging.getLogger(__name__)

M = mavlink2
MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4 = 2, 12
MAV_STATE_STANDBY, MAV_STATE_ACTIVE, MAV_STATE_CRITICAL = 3, 4, 5
FLAG_CUSTOM, FLAG_AUTO, FLAG_GUIDED, FLAG_STABILIZE, FLAG_ARMED = 1, 4, 8, 16, 128

# PX4's onboard-link defaults (Hz).
DEFAULT_RATES_HZ = {
    "HEARTBEAT": 1.0, "ATTITUDE": 100.0, "ATTITUDE_QUATERNION": 50.0, "HIGHRES_IMU": 50.0,
    "LOCAL_POSITION_NED": 30.0, "SYS_STATUS": 5.0, "EXTENDED_SYS_STATE": 5.0, "BATTERY_STATUS": 0.5,
    "ATTITUDE_TARGET": 10.0, "HOME_POSITION": 0.0,
    # The Clover's transmitter (bound, sticks centred), its downward rangefinder, and EKF2's status:
    # what a selfcheck reads.
    "RC_CHANNELS": 20.0, "DISTANCE_SENSOR": 10.0, "ESTIMATOR_STATUS": 1.0,
}
MSG_IDS = {name: getattr(M, f"MAVLINK_MSG_ID_{name}") for name in DEFAULT_RATES_HZ}
MSG_IDS["AUTOPILOT_VERSION"] = M.MAVLINK_MSG_ID_AUTOPILOT_VERSION
NAME_BY_ID = {v: k for k, v in MSG_IDS.items()}
CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2)


@dataclass
class VisionInput:
    """What EKF2 would be fed through VISION_POSITION_ESTIMATE: checked, not fused (the
    simulator's own LOCAL_POSITION_NED is the truth plus noise). Rate, latency and position error
    against the truth at the time EKF2 would place the sample, which catches a wrong frame.

    That time is PX4 v1.15's: mavlink_receiver takes the message's TIMESYNC'd `usec` as the
    sample time, and the estimator subtracts EKF2_EV_DELAY from it again. The node's `usec` is
    the frame's capture time, so the delay must be 0; any other value shows here as a latency
    and (in motion) a position error."""

    count: int = 0
    first_t: float = math.nan
    last_t: float = math.nan
    latency_sum_s: float = 0.0
    max_latency_s: float = 0.0
    err_sum_m: float = 0.0
    max_err_m: float = 0.0
    checked: int = 0
    rejected: int = 0

    def receive(self, t_s: float, msg, truth_at, ev_delay_s: float = 0.0):
        vals = (msg.x, msg.y, msg.z, msg.roll, msg.pitch, msg.yaw)
        if not all(math.isfinite(v) for v in vals):
            self.rejected += 1
            return
        stamp = msg.usec * 1e-6 - ev_delay_s
        latency = t_s - stamp
        if not -0.05 < latency < 1.0:  # EKF2 drops what it cannot place in its buffer
            self.rejected += 1
            return
        self.count += 1
        self.first_t = t_s if self.count == 1 else self.first_t
        self.last_t = t_s
        self.latency_sum_s += latency
        self.max_latency_s = max(self.max_latency_s, latency)
        truth = truth_at(stamp)
        if truth is not None:
            err = float(np.linalg.norm(np.array(vals[:3]) - truth))
            self.checked += 1
            self.err_sum_m += err
            self.max_err_m = max(self.max_err_m, err)

    def summary(self) -> dict:
        span = self.last_t - self.first_t if self.count > 1 else math.nan
        return {"count": self.count, "rate_hz": (self.count - 1) / span if span and span > 0 else 0.0,
                "mean_latency_s": self.latency_sum_s / self.count if self.count else math.nan,
                "max_latency_s": self.max_latency_s,
                "mean_error_m": self.err_sum_m / self.checked if self.checked else math.nan,
                "max_error_m": self.max_err_m, "rejected": self.rejected}


@dataclass
class Endpoint:
    host: str
    port: int

    @staticmethod
    def parse(text: str, default_host: str = "127.0.0.1") -> "Endpoint":
        host, _, port = text.rpartition(":")
        return Endpoint(host or default_host, int(port))


# What goes to --clock-port after every physics step: magic, simulated seconds. The wire format,
# written out on both sides like the camera's frames (clover_stsmc.clock reads it).
CLOCK_PACKET, CLOCK_MAGIC = "!4sd", b"CLK1"


class SitlServer:
    def __init__(self, autopilot: Autopilot, bind: Endpoint = Endpoint("127.0.0.1", 14580),
                 remote: Endpoint = Endpoint("127.0.0.1", 14540), truth: Endpoint | None = None,
                 system_id: int = 1, component_id: int = 1, position_noise_m: float = 0.0,
                 attitude_noise_rad: float = 0.0, seed: int = 0, signing_key: bytes | None = None,
                 clock: Endpoint | None = None, estimator=None, vision_feed_hz: float = 0.0):
        self.ap, self.v = autopilot, autopilot.v
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((bind.host, bind.port))
        self.sock.setblocking(False)
        self.bind = Endpoint(*self.sock.getsockname())
        self.remote = (remote.host, remote.port)
        self.truth = (truth.host, truth.port) if truth else None
        # Where the simulated time goes after every step, for a client that follows it
        # (clover_stsmc.clock.SimClock). Such a client waits for us when we are late, so run() slips
        # after FOLLOWED_MAX_LAG_S rather than catching up in a burst it would feel as delay.
        self.clock = (clock.host, clock.port) if clock else None
        self.mav = M.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        if signing_key is not None:
            # Like PX4 >= 1.17 with a key: everything sent is signed, and unsigned or wrongly
            # signed commands and setpoints are dropped (counted in bad_packets).
            from clover_stsmc.signing import enable
            enable(self.mav, signing_key, link_id=0)
        self.sysid, self.compid = system_id, component_id
        self.rates = dict(DEFAULT_RATES_HZ)
        self.next_due = {k: 0.0 for k in self.rates}
        self.rng = np.random.default_rng(seed)
        self.pos_noise, self.att_noise = position_noise_m, attitude_noise_rad
        # What LOCAL_POSITION_NED carries: EKF2's estimate as a stated error model (sitl/estimator.py),
        # or the truth (None, or the `truth` model).
        self.estimator = None
        if estimator is not None and not estimator.is_truth:
            from .estimator import Estimator
            self.estimator = Estimator(estimator, self.v.dt_s, seed)
            self.ap.estimate_error = self.estimator.slow_errors
        # What EKF2 has: aided or dead-reckoning, its local frame's origin, ESTIMATOR_STATUS's flags.
        from .ekf import Aiding
        self.runaway = None  # (since, m/s): the fault estimate_runaway
        self.ekf = Aiding(estimator.model if estimator is not None else "truth", tuple(self.v.pos_ned_m[0]), seed,
                          vision_feed_hz)
        self.ap.ekf = self.ekf
        self.boot_wall = time.monotonic()
        self.t_s = 0.0
        self.received = 0
        self.bad_packets = 0
        self.setpoints = 0
        self.setpoints_dropped = 0  # non-finite or non-unit attitude targets, dropped as PX4 does
        self._truth_next = 0.0
        self.battery_used_mah = 0.0
        self.running = True
        self._after_ack: list = []
        self.vision = VisionInput()
        self._truth_hist: deque = deque(maxlen=1000)  # (t, pos_ned): what EKF2 would fuse against
        self.camera = None  # a CameraServer, when the scenario has a camera
        autopilot.warm_up()
        self.faults = None  # a FaultInjector, when the scenario has faults
        self.boot_t0 = 0.0
        self.reboots = 0
        self.slips = 0  # times run() fell behind real time and slipped its clock
        self.slipped_s = 0.0  # simulated seconds that slipped
        self.speed_achieved = None  # simulated / wall seconds over the last run()

    # ------------------------------------------------------------------ I/O
    def send(self, msg):
        data = msg.pack(self.mav)
        if self.faults is not None:
            self.faults.up.push(self.t_s, data)
            return
        self._sendto(data)

    def _sendto(self, data: bytes):
        try:
            self.sock.sendto(data, self.remote)
        except OSError:
            pass  # nobody listening yet: UDP, like PX4

    @property
    def boot_s(self) -> float:
        """Time since this autopilot booted (a reboot starts it again)."""
        return self.t_s - self.boot_t0

    def reboot(self):
        """The flight controller restarts: motors stop, state is lost; while the fault lasts it is
        silent (the injector holds the link down), then it is back, disarmed, with a new boot time."""
        self.ap.reset_after_reboot(self.t_s)
        self.boot_t0 = self.t_s
        self.rates = dict(DEFAULT_RATES_HZ)
        self.next_due = {k: self.t_s for k in self.rates}
        self.reboots += 1

    def poll(self):
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            if self.faults is not None:
                self.faults.down.push(self.t_s, data)
                continue
            self._handle_datagram(data)

    def _handle_datagram(self, data: bytes):
        self._reset_parser()
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception:  # a malformed datagram must never stop the autopilot
            self.bad_packets += 1
            return
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self.bad_packets += 1
                continue
            self.received += 1
            try:
                self.handle(msg)
            except (ValueError, TypeError, OverflowError):
                self.bad_packets += 1

    def _reset_parser(self):
        """UDP datagrams carry whole frames: a garbage datagram must not leave a partial frame behind
        to swallow the next good one (pymavlink's parser is stream-oriented)."""
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = M.HEADER_LEN_V1 + 2
        self.mav.have_prefix_error = False

    def _for_us(self, msg) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.sysid) and tc in (0, self.compid)

    # ------------------------------------------------------------------ inputs
    def handle(self, msg):
        kind = msg.get_type()
        t = self.t_s
        if kind == "COMMAND_LONG" and self._for_us(msg):
            p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
            self._after_ack = []
            result = self.command(msg.command, p)
            self.send(M.MAVLink_command_ack_message(msg.command, result, 0, 0, msg.get_srcSystem(),
                                                    msg.get_srcComponent()))
            for name in self._after_ack:  # requested messages follow their ACK, as PX4 sends them
                self.emit(name)
        elif kind == "SET_ATTITUDE_TARGET" and self._for_us(msg):
            q = np.array(msg.q, dtype=float)
            vals = [*q, msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate, msg.thrust]
            if not all(math.isfinite(x) for x in vals) or abs(np.linalg.norm(q) - 1.0) > 0.1:
                self.setpoints_dropped += 1
                return  # PX4 drops non-finite or non-unit setpoints
            mask = msg.type_mask
            att = AttitudeTarget(q / np.linalg.norm(q), min(1.0, max(0.0, msg.thrust)),
                                 np.array([msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate]),
                                 bool(mask & 128), bool(mask & 7 == 7), bool(mask & 64))
            self.setpoints += 1
            self.ap.on_setpoint(t, att=att)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED" and self._for_us(msg):
            if msg.coordinate_frame != M.MAV_FRAME_LOCAL_NED:
                return
            mask = msg.type_mask

            def pick(bits, vals):
                return np.array([np.nan if mask & b else v for b, v in zip(bits, vals)], dtype=float)
            pos = pick((1, 2, 4), (msg.x, msg.y, msg.z))
            vel = pick((8, 16, 32), (msg.vx, msg.vy, msg.vz))
            acc = pick((64, 128, 256), (msg.afx, msg.afy, msg.afz))
            yaw = float("nan") if mask & 1024 else msg.yaw
            self.setpoints += 1
            self.ap.on_setpoint(t, pos=PositionTarget(pos, vel, acc, yaw))
        elif kind == "PARAM_REQUEST_LIST" and self._for_us(msg):
            for i, name in enumerate(self.ap.params):
                self.send_param(name, i)
        elif kind == "PARAM_REQUEST_READ" and self._for_us(msg):
            names = list(self.ap.params)
            pid = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id
            if msg.param_index >= 0 and msg.param_index < len(names):
                self.send_param(names[msg.param_index], msg.param_index)
            elif pid in self.ap.params:
                self.send_param(pid, names.index(pid))
        elif kind == "PARAM_SET" and self._for_us(msg):
            pid = msg.param_id.rstrip("\x00")
            if pid in self.ap.params:
                ptype = self.ap.params[pid][1]
                value = decode_value(msg.param_value, ptype)
                if ptype != INT32 and not math.isfinite(value):
                    return
                self.ap.set_param(pid, value)
                self.send_param(pid, list(self.ap.params).index(pid))
        elif kind == "VISION_POSITION_ESTIMATE":
            before = self.vision.count
            self.vision.receive(self.boot_s, msg, lambda s: self._truth_at(s + self.boot_t0),
                                self.ap.params["EKF2_EV_DELAY"][0] * 1e-3)
            if self.vision.count > before:
                self.ekf.on_vision(self.t_s)
        elif kind == "TIMESYNC" and msg.tc1 == 0:
            self.send(M.MAVLink_timesync_message(int(self.boot_s * 1e9), msg.ts1))

    def send_param(self, name: str, index: int):
        value, ptype = self.ap.params[name]
        self.send(M.MAVLink_param_value_message(name.encode(), encode_value(value, ptype), ptype,
                                                len(self.ap.params), index))

    def command(self, cmd: int, p: list) -> int:
        t = self.t_s
        p = [x if _given(x) else None for x in p]
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            force = p[1] is not None and int(p[1]) == FORCE_MAGIC
            return self.ap.arm(t, force) if (p[0] or 0) >= 0.5 else self.ap.disarm(t, force)
        if cmd == M.MAV_CMD_DO_SET_MODE:
            if p[0] is None or not (int(p[0]) & FLAG_CUSTOM):
                return UNSUPPORTED
            return self.ap.set_mode(t, int(p[1] or 0), int(p[2] or 0))
        if cmd == M.MAV_CMD_NAV_LAND:
            return self.ap.set_mode(t, 4, 6)
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            return self.ap.set_mode(t, 4, 2)
        if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            name = NAME_BY_ID.get(-1 if p[0] is None else int(p[0]))
            if name is None or name == "AUTOPILOT_VERSION":
                return UNSUPPORTED
            interval_us = p[1] if p[1] is not None else 0
            if interval_us == -1:
                self.rates[name] = 0.0
            elif interval_us == 0:
                self.rates[name] = DEFAULT_RATES_HZ[name]
            elif interval_us > 0:
                self.rates[name] = 1e6 / interval_us
            else:
                return M.MAV_RESULT_DENIED
            self.next_due[name] = self.t_s
            return ACCEPTED
        if cmd == M.MAV_CMD_REQUEST_MESSAGE:
            name = NAME_BY_ID.get(-1 if p[0] is None else int(p[0]))
            if name is None:
                return UNSUPPORTED
            self._after_ack.append(name)
            return ACCEPTED
        if cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._after_ack.append("AUTOPILOT_VERSION")
            return ACCEPTED
        return UNSUPPORTED

    # ------------------------------------------------------------------ outputs
    def heartbeat(self):
        ap = self.ap
        base = FLAG_CUSTOM | FLAG_STABILIZE
        if ap.mode.startswith("AUTO"):
            base |= FLAG_AUTO | FLAG_GUIDED
        elif ap.mode == "OFFBOARD":
            base |= FLAG_GUIDED
        if ap.armed:
            base |= FLAG_ARMED
        status = MAV_STATE_CRITICAL if ap.failsafe else (MAV_STATE_ACTIVE if ap.armed else MAV_STATE_STANDBY)
        return M.MAVLink_heartbeat_message(MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, base, custom_mode(ap.mode),
                                           status, 3)

    def _battery(self):
        cells = self.v.airframe.battery_cells
        cap = self.v.airframe.battery_capacity_mah
        remaining = max(0.0, 1.0 - self.battery_used_mah / cap)
        volts = cells * (3.5 + 0.7 * remaining)
        current = self.v.airframe.hover_current_a * (float(self.v.thrust_sp[0]) / 0.5) ** 1.5 if self.ap.armed else 0.3
        return volts, current, remaining

    def emit(self, name: str):
        v, ap = self.v, self.ap
        ms = int(self.boot_s * 1000) & 0xFFFFFFFF
        q = v.quat[0]
        if name in ("ATTITUDE", "ATTITUDE_QUATERNION", "HIGHRES_IMU") and self.att_noise > 0:
            dq = np.concatenate([[1.0], 0.5 * self.rng.normal(0, self.att_noise, 3)])
            q = np.array([q[0] * dq[0] - q[1:] @ dq[1:], *(q[0] * dq[1:] + dq[0] * q[1:] + np.cross(q[1:], dq[1:]))])
            q /= np.linalg.norm(q)
        rates = v.rates_frd_rad_s[0]
        if name == "HEARTBEAT":
            msg = self.heartbeat()
        elif name == "ATTITUDE":
            r, p, y = quat_to_euler(*q)
            msg = M.MAVLink_attitude_message(ms, r, p, y, *rates)
        elif name == "ATTITUDE_QUATERNION":
            msg = M.MAVLink_attitude_quaternion_message(ms, *q, *rates, [0.0, 0.0, 0.0, 0.0])
        elif name == "LOCAL_POSITION_NED":
            pos, vel = (v.pos_ned_m[0], v.vel_ned_mps[0]) if self.estimator is None else self.estimator.output()
            pos, vel = self.ekf.publish(pos, vel)
            if self.runaway is not None:
                since, speed = self.runaway
                pos = pos + np.array([speed * max(0.0, self.t_s - since), 0.0, 0.0])
                vel = vel + np.array([speed, 0.0, 0.0])
            pos = pos + (self.rng.normal(0, self.pos_noise, 3) if self.pos_noise > 0 else 0.0)
            msg = M.MAVLink_local_position_ned_message(ms, *pos, *vel)
        elif name == "HIGHRES_IMU":
            r_bw = quat_to_rotmat(q).T
            specific = r_bw @ (v.accel_ned[0] - np.array([0.0, 0.0, 9.80665]))
            alt = -v.pos_ned_m[0, 2]
            msg = M.MAVLink_highres_imu_message(int(self.boot_s * 1e6), *specific, *rates, 0.2, 0.0, 0.4,
                                                1013.25 - alt * 0.12, 0.0, alt, 25.0, 0x1FFF, 0)
        elif name == "SYS_STATUS":
            volts, cur, rem = self._battery()
            sensors = 0b1111111  # gyro, accel, mag, abs pressure, diff pressure, gps, optical flow
            msg = M.MAVLink_sys_status_message(sensors, sensors, sensors, 200, int(volts * 1000), int(cur * 100),
                                               int(rem * 100), 0, 0, 0, 0, 0, 0)
        elif name == "EXTENDED_SYS_STATE":
            msg = M.MAVLink_extended_sys_state_message(0, ap.landed_state)
        elif name == "BATTERY_STATUS":
            volts, cur, rem = self._battery()
            cells = [int(volts / v.airframe.battery_cells * 1000)] * v.airframe.battery_cells
            cells += [65535] * (10 - len(cells))
            msg = M.MAVLink_battery_status_message(0, 1, 3, 2500, cells, int(cur * 100), int(self.battery_used_mah),
                                                   -1, int(rem * 100))
        elif name == "ATTITUDE_TARGET":
            a = ap.att_target
            if ap.mode == "OFFBOARD" and a is not None and not a.ignore_attitude:
                # PX4 in OFFBOARD publishes the last SET_ATTITUDE_TARGET accepted, from whichever
                # sender, armed or not: what shows another writer on the link.
                msg = M.MAVLink_attitude_target_message(ms, 7, list(a.q), 0.0, 0.0, 0.0, float(a.thrust))
            else:
                msg = M.MAVLink_attitude_target_message(ms, 7, list(v.q_sp[0]), *v.rate_sp_out[0],
                                                        float(v.thrust_sp[0]))
        elif name == "HOME_POSITION":
            msg = M.MAVLink_home_position_message(473977420, 85455940, 488000, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                                                  0.0, 0.0, 0.0, int(self.boot_s * 1e6))
        elif name == "RC_CHANNELS":
            chans = [1500, 1500, 1000, 1500] + [1000] * 4 + [0] * 10  # throttle low, switches off
            msg = M.MAVLink_rc_channels_message(ms, 8, *chans, 255)
        elif name == "DISTANCE_SENSOR":
            # A VL53L1X under the frame, looking down (PITCH_270), 0-4 m.
            tilt_cos = max(0.2, float(quat_to_rotmat(q)[2, 2]))
            height_cm = int(round(max(0.0, -float(v.pos_ned_m[0, 2])) / tilt_cos * 100))
            msg = M.MAVLink_distance_sensor_message(ms, 0, 400, min(height_cm, 400), 0, 0, 25, 0)
        elif name == "ESTIMATOR_STATUS":
            # What EKF2 has (sitl/ekf.py): aided, or dead-reckoning with 0xc1 as a real EKF2 says it.
            msg = M.MAVLink_estimator_status_message(int(self.boot_s * 1e6), self.ekf.flags(), 0.1, 0.1, 0.1, 0.0,
                                                     0.0, 0.0, 0.05, 0.05)
        elif name == "AUTOPILOT_VERSION":
            msg = M.MAVLink_autopilot_version_message(CAPABILITIES, (1 << 24) | (15 << 16) | (4 << 8) | 255, 0, 0,
                                                      0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0x5157AB1E)
        else:
            return
        self.send(msg)

    def publish(self):
        for name, hz in self.rates.items():
            if hz <= 0 or self.t_s < self.next_due[name]:
                continue
            self.next_due[name] = max(self.next_due[name] + 1.0 / hz, self.t_s)
            self.emit(name)
        while self.ap.statustext:
            sev, text = self.ap.statustext.pop(0)
            self.send(M.MAVLink_statustext_message(sev, text.encode()))
        if self.truth is not None and self.t_s >= self._truth_next:
            self._truth_next = self.t_s + 0.02
            rec = {"t_s": round(self.t_s, 6), "pos_ned_m": self.v.pos_ned_m[0].tolist(),
                   "vel_ned_mps": self.v.vel_ned_mps[0].tolist(), "q": self.v.quat[0].tolist(),
                   "armed": self.ap.armed, "mode": self.ap.mode, "landed_state": self.ap.landed_state,
                   "wind_ned_mps": self.v.disturbances.wind[0].tolist(),
                   # PX4's local origin in this frame: a client's position in PX4's frame is pos - origin
                   "px4_origin_ned_m": self.ekf.origin_ned_m.tolist()}
            try:
                self.sock.sendto(json.dumps(rec).encode(), self.truth)
            except OSError:
                pass

    # ------------------------------------------------------------------ the loop
    def step(self):
        """One physics step: inputs, PX4 logic, physics, outputs."""
        if self.faults is not None:
            self.faults.step(self.t_s)
        self.poll()
        if self.faults is not None:
            for data in self.faults.down.due(self.t_s):
                self._handle_datagram(data)
        self.ap.tick(self.t_s)
        self.v.step(1)
        self.t_s = self.v.t_s
        self._truth_hist.append((self.t_s, self.v.pos_ned_m[0].copy()))
        if self.estimator is not None:
            self.estimator.step(self.t_s, self.v.pos_ned_m[0], self.v.vel_ned_mps[0])
        self.ekf.step(self.t_s, self.v.dt_s)
        if self.camera is not None:
            self.camera.step(self.t_s, self.v.pos_ned_m[0], quat_to_rotmat(self.v.quat[0]))
        if self.ap.armed:
            self.battery_used_mah += self._battery()[1] * self.v.dt_s / 3.6
        self.publish()
        if self.clock is not None:
            try:
                self.sock.sendto(struct.pack(CLOCK_PACKET, CLOCK_MAGIC, self.t_s), self.clock)
            except OSError:
                pass
        if self.faults is not None:
            for data in self.faults.up.due(self.t_s):
                self._sendto(data)

    MAX_LAG_S = 0.5  # behind real time by more than this (simulated seconds), the clock slips
    FOLLOWED_MAX_LAG_S = 0.02  # the same, when a client follows our clock (two control periods)

    def run(self, duration_s: float | None = None, speed: float = 1.0):
        """Real time (speed 1), faster (speed k), or as fast as the CPU allows (speed inf)."""
        wall0, sim0 = time.monotonic(), self.t_s
        start_wall, start_sim = wall0, sim0
        max_lag_s = self.FOLLOWED_MAX_LAG_S if self.clock is not None else self.MAX_LAG_S
        try:
            while self.running and (duration_s is None or self.t_s - start_sim < duration_s):
                if math.isinf(speed):
                    self.step()
                    continue
                target = sim0 + (time.monotonic() - wall0) * speed
                lag = target - self.t_s
                if lag > max_lag_s:
                    # Stalled (overloaded, or compiling): a real vehicle's time does not jump ahead
                    # in a burst of physics, so slip the clock and go on from now.
                    if lag > self.MAX_LAG_S:
                        log.warning("%.1f s behind real time; going on from now", lag)
                    self.slips += 1
                    self.slipped_s += lag
                    wall0, sim0 = time.monotonic(), self.t_s
                    continue
                steps = 0
                while self.t_s < target and steps < 50:
                    self.step()
                    steps += 1
                if steps == 0:
                    time.sleep(min(self.v.dt_s / speed, max(0.0, (self.t_s - target) / speed)))
        finally:
            wall_s = time.monotonic() - start_wall
            if not math.isinf(speed) and wall_s > 1.0:
                self.speed_achieved = (self.t_s - start_sim) / wall_s
                if self.speed_achieved < 0.9 * speed:
                    log.warning("ran at %.2fx real time, not %gx: the machine was busy (%d slips)",
                                self.speed_achieved, speed, self.slips)

    def _truth_at(self, t_s: float):
        best = None
        for t, p in reversed(self._truth_hist):
            if best is None or abs(t - t_s) < abs(best[0] - t_s):
                best = (t, p)
            if t < t_s:
                break
        return None if best is None or abs(best[0] - t_s) > 0.05 else best[1]

    def close(self):
        self.running = False
        if self.camera is not None:
            self.camera.close()
        self.sock.close()
