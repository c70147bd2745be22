"""The node's MAVLink link to PX4 (pymavlink): connection strings, identity, target selection,
telemetry it needs, commands with acknowledgements and retries, parameters, setpoints.

Non-blocking throughout: the control loop calls `poll(now)` once a tick.
"""

from __future__ import annotations

import math
import os
import struct
from collections import deque
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")  # PX4 speaks MAVLink 2; pymavlink reads this at import
from pymavlink import mavutil  # noqa: E402

from pymavlink.generator.mavcrc import x25crc  # noqa: E402

try:  # pymavlink's own fast CRC (the fastcrc wheel) when installed, else its Python one
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:  # pragma: no cover - pymavlink works without it, slower
    _mcrf4xx = None

from ..errors import UserError  # noqa: E402
from ..px4_modes import CODES  # noqa: E402
from ..px4_modes import mode_name as px4_mode_name  # noqa: E402,F401 (the node's name for it)

if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":  # imported earlier without the variable
    os.environ["MAVLINK20"] = "1"
    mavutil.set_dialect("common")
M = mavutil.mavlink


# What Link._handle reads. A listener registered with listen(fn, wants) adds its own; one appended
# to `listeners` directly (selfcheck's, which reads everything) gets every message decoded.
HANDLED = ("HEARTBEAT", "TIMESYNC", "ATTITUDE", "LOCAL_POSITION_NED", "ATTITUDE_TARGET", "EXTENDED_SYS_STATE",
           "SYS_STATUS", "STATUSTEXT", "PARAM_VALUE", "COMMAND_ACK", "ESTIMATOR_STATUS", "DISTANCE_SENSOR")
# ESTIMATOR_STATUS flags: what EKF2 has. A horizontal position it can navigate on is a relative one
# that is not the constant-position mode EKF2 falls back to with no aiding (0xc1 on a real PX4
# fusing vision before any vision arrived: attitude, vertical AGL, constant position).
EKF_VEL_VERT, EKF_POS_HORIZ_REL, EKF_POS_VERT_ABS, EKF_POS_VERT_AGL, EKF_CONST_POS = 4, 8, 32, 64, 128


def px4_position_problem(flags: int | None) -> str | None:
    """Why EKF2's flags say PX4 has no local position to fly on, or None when it has one."""
    if flags is None:
        return "PX4 has sent no ESTIMATOR_STATUS yet, so whether it has a position is unknown"
    if flags & EKF_CONST_POS:
        return f"EKF2 is in constant-position mode, no aiding (ESTIMATOR_STATUS flags 0x{flags:x})"
    if not flags & EKF_POS_HORIZ_REL:
        return f"EKF2 has no horizontal position (ESTIMATOR_STATUS flags 0x{flags:x})"
    if not flags & (EKF_POS_VERT_ABS | EKF_POS_VERT_AGL):
        return f"EKF2 has no height (ESTIMATOR_STATUS flags 0x{flags:x})"
    return None
MAGIC_V1, MAGIC_V2 = 0xFE, 0xFD
HEADER_V1, HEADER_V2, SIGNATURE_LEN = 6, 10, 13


ATTITUDE_ID = M.MAVLINK_MSG_ID_ATTITUDE
ATTITUDE_PAYLOAD = struct.Struct("<Iffffff")  # time_boot_ms, roll, pitch, yaw and the three rates
LOCAL_POSITION_ID = M.MAVLINK_MSG_ID_LOCAL_POSITION_NED
LOCAL_POSITION_PAYLOAD = struct.Struct("<Iffffff")  # time_boot_ms, x, y, z, vx, vy, vz


def payload_fields(frame, layout: struct.Struct) -> tuple:
    """The fields of a frame whose CRC take_frames checked, by its payload's `layout`: unpacked in
    place, with the zeros MAVLink 2 trims off its end put back."""
    hdr = HEADER_V2 if frame[0] == MAGIC_V2 else HEADER_V1
    payload = bytes(frame[hdr:hdr + min(frame[1], layout.size)])
    return layout.unpack(payload + bytes(layout.size - len(payload)))


def attitude_fields(frame) -> tuple:
    """(time_boot_ms, roll, pitch, yaw, ...) of an ATTITUDE frame."""
    return payload_fields(frame, ATTITUDE_PAYLOAD)


FRAME_HEADER_V2 = struct.Struct("<BBBBBBBHB")  # magic, length, flags, seq, system, component, id
FRAME_CRC = struct.Struct("<H")


def frame_v2(mav, cls, payload: bytes) -> bytes:
    """The unsigned MAVLink 2 frame of a message of class `cls` whose wire-order fields are packed
    in `payload` (cls.unpacker), with `mav`'s sequence number and ids: what pymavlink's pack
    writes (trailing zero bytes trimmed, one kept), without building its message object, header
    object and CRC object (~50 us a message on a cold core, 100 a second; docs/notes/cpu-budget.md)."""
    p = payload.rstrip(b"\0") or payload[:1]
    body = FRAME_HEADER_V2.pack(MAGIC_V2, len(p), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                                cls.id & 0xFFFF, cls.id >> 16) + p
    return body + FRAME_CRC.pack(_mcrf4xx(bytes((cls.crc_extra,)), _mcrf4xx(body[1:], 0xFFFF)))


def msg_ids(names) -> frozenset:
    return frozenset(getattr(M, f"MAVLINK_MSG_ID_{n}") for n in names)


def take_frames(buf: bytearray) -> list[tuple[int, int, bytearray | None]]:
    """Whole MAVLink frames off the front of `buf` (consumed; a partial frame stays for the next
    bytes): (msg id, system id, the frame), the frame None where its CRC is unknown (a message
    this dialect does not define). Bytes before a start marker, and a marker whose frame fails
    its CRC (a marker byte inside other data), are dropped a byte at a time, as pymavlink's
    robust parser does. Only the header and the CRC are read: what the node does not use is
    dropped here without being decoded (pymavlink's decode costs ~90 us a message here)."""
    out = []
    i, n = 0, len(buf)
    while i < n:
        magic = buf[i]
        if magic != MAGIC_V2 and magic != MAGIC_V1:
            a, b = buf.find(MAGIC_V2, i), buf.find(MAGIC_V1, i)
            i = n if a < 0 and b < 0 else (b if a < 0 else a if b < 0 else min(a, b))
            continue
        hdr = HEADER_V2 if magic == MAGIC_V2 else HEADER_V1
        if n - i < hdr:
            break
        length = buf[i + 1]
        if magic == MAGIC_V2:
            flags = buf[i + 2]
            if flags & ~M.MAVLINK_IFLAG_SIGNED:  # no such frame: a marker byte in other data
                i += 1
                continue
            msg_id = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
            sysid = buf[i + 5]
            total = hdr + length + 2 + (SIGNATURE_LEN if flags & M.MAVLINK_IFLAG_SIGNED else 0)
        else:
            msg_id, sysid = buf[i + 5], buf[i + 3]
            total = hdr + length + 2
        if n - i < total:
            break
        kind = M.mavlink_map.get(msg_id)
        if kind is None:
            out.append((msg_id, sysid, None))
            i += total
            continue
        end = i + hdr + length
        if _mcrf4xx is not None:
            crc = _mcrf4xx(bytes((kind.crc_extra,)), _mcrf4xx(bytes(buf[i + 1:end]), 0xFFFF))
        else:
            c = x25crc(buf[i + 1:end])
            c.accumulate(bytes((kind.crc_extra,)))
            crc = c.crc
        if crc != buf[end] | (buf[end + 1] << 8):
            i += 1
            continue
        out.append((msg_id, sysid, buf[i:i + total]))
        i += total
    del buf[:i]
    return out


def result_name(result: int) -> str:
    """MAV_RESULT by pymavlink's enum table: 1 -> TEMPORARILY_REJECTED."""
    entry = M.enums["MAV_RESULT"].get(result)
    return entry.name.removeprefix("MAV_RESULT_") if entry is not None else str(result)


def parse_connection(url: str) -> tuple[str, int | None]:
    """PX4 users' connection strings -> (pymavlink device, baud)."""
    u = url.strip()
    if u.startswith("serial:"):
        rest = u[len("serial:"):]
        dev, _, baud = rest.rpartition(":")
        if not dev or not baud.isdigit():
            raise UserError(f"connection {url!r}: serial takes serial:DEVICE:BAUD, e.g. serial:/dev/ttyAMA0:921600")
        return dev, int(baud)
    if u.startswith("/dev/"):
        dev, _, baud = u.partition(":")
        return dev, int(baud) if baud.isdigit() else 57600
    for scheme in ("udpin:", "udpout:", "tcp:", "udp:"):
        if u.startswith(scheme):
            host, _, port = u[len(scheme):].rpartition(":")
            if not port.isdigit() or not (0 <= int(port) <= 65535):
                raise UserError(f"connection {url!r}: expected {scheme}HOST:PORT, e.g. {scheme}127.0.0.1:14540")
            if scheme == "udpin:" and not host:
                host = "127.0.0.1"  # loopback unless the user names another address
            return f"{scheme}{host}:{port}", None
    raise UserError(f"connection {url!r}: use udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, "
                    f"serial:DEVICE:BAUD or /dev/ttyACM0")


@dataclass
class Telemetry:
    """What the node knows of the autopilot, with the node-clock time each item arrived."""

    heartbeat_t: float = -math.inf
    rx_t: float = -math.inf  # anything from the autopilot we fly: the link is alive
    armed: bool = False
    mode: str = "UNKNOWN"
    system_status: int = 0
    landed_state: int = 0  # MAV_LANDED_STATE, 0 = undefined
    attitude_t: float = -math.inf
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    local_pos_ned_m: tuple = (0.0, 0.0, 0.0)  # PX4's own estimate (selfcheck compares the vision pose)
    local_vel_ned_mps: tuple = (math.nan, math.nan, math.nan)
    local_pos_t: float = -math.inf
    estimator_flags: int | None = None  # ESTIMATOR_STATUS's flags: what EKF2 has (px4_position_problem)
    estimator_t: float = -math.inf
    range_m: float = math.nan  # the downward rangefinder (DISTANCE_SENSOR), m
    range_min_m: float = math.nan
    range_t: float = -math.inf
    battery_pct: int = -1
    setpoint_echo: tuple | None = None  # (t, q, thrust) of PX4's ATTITUDE_TARGET: in OFFBOARD, the last accepted
    params: dict = field(default_factory=dict)
    statustext: list = field(default_factory=list)
    boot_ms: int = 0
    reboots: int = 0


@dataclass
class PendingCommand:
    command: int
    params: list
    sent_t: float
    tries: int = 1
    result: int | None = None


class Link:
    RETRY_S = 0.5
    MAX_TRIES = 4

    def __init__(self, url: str, system_id: int = 1, component_id: int = 191, target_system: int | None = None,
                 heartbeat_hz: float = 1.0, signing_key: bytes | None = None):
        device, baud = parse_connection(url)
        try:
            kw = {"baud": baud} if baud else {}
            self.conn = mavutil.mavlink_connection(device, source_system=system_id, source_component=component_id,
                                                   autoreconnect=True, **kw)
        except OSError as exc:
            raise UserError(f"connection {url!r}: {exc.strerror or exc}; is the port free and the device there?")
        self.conn.mav.robust_parsing = True
        if signing_key is not None:
            # Signed both ways; unsigned or wrongly signed traffic from anyone is dropped (no
            # allow_unsigned_callback). The timestamp starts at now, in MAVLink's 10 us units.
            self.conn.setup_signing(signing_key, sign_outgoing=True, link_id=1)
        self.url = url
        self.target_system = target_system
        self.target_component = 1
        self.tel = Telemetry()
        self.pending: dict[int, PendingCommand] = {}
        self.done: dict[int, PendingCommand] = {}
        self._hb_next = -math.inf
        self._hb_period = 1.0 / heartbeat_hz
        self.listeners = []  # callables(msg, now) for pose sources that read MAVLink
        self._listener_wants: dict = {}  # listener -> the message ids it reads (see listen)
        self._wanted: frozenset | None = None  # ids decoded; None: every message
        self._wanted_for = None  # the listeners _wanted was worked out for
        self._fast_attitude = False  # ATTITUDE read from its frame (see poll); set with _wanted
        self._fast_local = False  # LOCAL_POSITION_NED too
        self._signed = signing_key is not None
        self._rx = bytearray()  # received bytes not yet framed (a serial or TCP read ends anywhere)
        self.skipped = 0  # frames dropped undecoded: nobody reads them
        # TIMESYNC: PX4's clock = ours + offset, so the vision estimates carry PX4's time base.
        self.px4_offset_s: float | None = None
        self._ts_next = -math.inf
        self._ts_sent: dict = {}
        self.attitude_history: deque = deque(maxlen=200)  # (t, roll, pitch) for known tilt

    # ------------------------------------------------------------------ receive
    def poll(self, now: float):
        if now >= self._hb_next:
            self._hb_next = now + self._hb_period
            self.conn.mav.heartbeat_send(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                         M.MAV_STATE_ACTIVE)
        if now >= self._ts_next and self.target_system is not None:
            self._ts_next = now + 1.0
            ts1 = int(now * 1e9)
            self._ts_sent[ts1] = now
            self.conn.mav.timesync_send(0, ts1)
        wanted = self._wanted_ids()
        # ATTITUDE, 100 a second, is read straight from its frame when no listener wants it: its
        # decode into a pymavlink message cost ~90 us a message here (docs/notes/cpu-budget.md, "CPU budget").
        fast_attitude, fast_local = self._fast_attitude, self._fast_local
        mav = self.conn.mav
        for _ in range(2000):  # reads: a datagram each on UDP, what is waiting on serial and TCP
            try:
                data = self.conn.recv(4096)
            except OSError:
                break
            if not data:
                break
            self._rx += data
            for msg_id, sysid, frame in take_frames(self._rx):
                if frame is None:
                    continue
                if fast_attitude and msg_id == ATTITUDE_ID:
                    if sysid == self.target_system:
                        self.tel.rx_t = now
                        t_ms, roll, pitch, yaw = attitude_fields(frame)[:4]
                        self._on_attitude(t_ms, roll, pitch, yaw, now)
                    continue
                if fast_local and msg_id == LOCAL_POSITION_ID:  # 30 a second, likewise
                    if sysid == self.target_system:
                        self.tel.rx_t = now
                        self._on_local_position(*payload_fields(frame, LOCAL_POSITION_PAYLOAD)[1:7], now=now)
                    continue
                if wanted is not None and msg_id not in wanted:
                    # Still proof the autopilot is there (its CRC held; unsigned links only).
                    self.skipped += 1
                    if sysid == self.target_system:
                        self.tel.rx_t = now
                    continue
                try:
                    msg = mav.decode(frame)
                except (M.MAVError, ValueError, IndexError, TypeError, struct.error):
                    continue  # a frame pymavlink refuses (a bad signature, a malformed payload)
                self._handle(msg, now)
        self._retry(now)

    def listen(self, listener, wants):
        """Hand `listener(msg, now)` every message of the types named in `wants` (besides what
        Link reads itself); the others are dropped undecoded while every listener said what it
        wants. Signed links decode everything: the signature is checked in the decode."""
        self._listener_wants[listener] = msg_ids(wants)
        self.listeners.append(listener)

    def unlisten(self, listener):
        """Stop handing `listener` messages (on the thread that polls)."""
        if listener in self.listeners:
            self.listeners.remove(listener)
        self._listener_wants.pop(listener, None)

    def _wanted_ids(self) -> frozenset | None:
        if self._wanted_for != self.listeners:
            self._wanted_for = list(self.listeners)
            wants = [self._listener_wants.get(fn) for fn in self.listeners]
            self._wanted = None if self._signed or any(w is None for w in wants) else \
                msg_ids(HANDLED).union(*wants)
            self._fast_attitude = self._wanted is not None and not any(ATTITUDE_ID in w for w in wants)
            self._fast_local = self._wanted is not None and not any(LOCAL_POSITION_ID in w for w in wants)
        return self._wanted

    def _handle(self, msg, now: float):
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return
        src = msg.get_srcSystem()
        if kind == "HEARTBEAT":
            if self.target_system is None:
                if msg.autopilot != M.MAV_AUTOPILOT_PX4 or msg.type in (M.MAV_TYPE_GCS, M.MAV_TYPE_ONBOARD_CONTROLLER):
                    return
                self.target_system, self.target_component = src, msg.get_srcComponent()
            if src != self.target_system or msg.autopilot != M.MAV_AUTOPILOT_PX4:
                return
            self.tel.heartbeat_t = now
            self.tel.rx_t = now
            self.tel.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            self.tel.mode = px4_mode_name(msg.custom_mode) if msg.base_mode & 1 else "UNKNOWN"
            self.tel.system_status = msg.system_status
            return
        if self.target_system is None or src != self.target_system:
            return  # only the autopilot we fly
        self.tel.rx_t = now
        for listener in self.listeners:
            listener(msg, now)
        if kind == "TIMESYNC":
            sent = self._ts_sent.pop(msg.ts1, None)
            if msg.tc1 != 0 and sent is not None and now - sent < 0.5:
                off = msg.tc1 * 1e-9 - (sent + now) / 2
                # smooth, but take the first one whole and jump on a reboot
                if self.px4_offset_s is None or abs(off - self.px4_offset_s) > 0.5:
                    self.px4_offset_s = off
                else:
                    self.px4_offset_s += 0.2 * (off - self.px4_offset_s)
            if len(self._ts_sent) > 20:
                self._ts_sent.clear()
            return
        if kind == "ATTITUDE":
            self._on_attitude(msg.time_boot_ms, msg.roll, msg.pitch, msg.yaw, now)
        elif kind == "LOCAL_POSITION_NED":
            self._on_local_position(msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, now=now)
        elif kind == "ESTIMATOR_STATUS":
            self.tel.estimator_flags, self.tel.estimator_t = int(msg.flags), now
        elif kind == "DISTANCE_SENSOR":
            if msg.orientation == M.MAV_SENSOR_ROTATION_PITCH_270 and msg.current_distance > 0:
                self.tel.range_m, self.tel.range_min_m = msg.current_distance * 0.01, msg.min_distance * 0.01
                self.tel.range_t = now
        elif kind == "ATTITUDE_TARGET":
            self.tel.setpoint_echo = (now, tuple(msg.q), msg.thrust)
        elif kind == "EXTENDED_SYS_STATE":
            self.tel.landed_state = msg.landed_state
        elif kind == "SYS_STATUS":
            self.tel.battery_pct = msg.battery_remaining
        elif kind == "STATUSTEXT":
            self.tel.statustext.append((now, msg.severity, msg.text))
            self.tel.statustext[:] = self.tel.statustext[-50:]
        elif kind == "PARAM_VALUE":
            self.tel.params[msg.param_id] = msg.param_value
        elif kind == "COMMAND_ACK":
            # Behind a router every endpoint gets every acknowledgement: one addressed to another
            # client (QGroundControl's own mode change) is not the answer to ours.
            if getattr(msg, "target_system", 0) not in (0, self.conn.mav.srcSystem) or \
                    getattr(msg, "target_component", 0) not in (0, self.conn.mav.srcComponent):
                return
            pc = self.pending.get(msg.command)
            if pc is not None and msg.result != M.MAV_RESULT_IN_PROGRESS:
                pc.result = msg.result
                self.done[msg.command] = self.pending.pop(msg.command)

    def _on_local_position(self, x: float, y: float, z: float, vx: float = math.nan, vy: float = math.nan,
                           vz: float = math.nan, now: float = -math.inf):
        if math.isfinite(x) and math.isfinite(y) and math.isfinite(z):
            self.tel.local_pos_ned_m = (x, y, z)
            self.tel.local_vel_ned_mps = (vx, vy, vz)
            self.tel.local_pos_t = now

    def px4_position_problem(self) -> str | None:
        """Why PX4 has no local position of its own to fly on now, or None (px4_position_problem)."""
        return px4_position_problem(self.tel.estimator_flags)

    def _on_attitude(self, time_boot_ms: int, roll: float, pitch: float, yaw: float, now: float):
        if not (math.isfinite(roll) and math.isfinite(pitch) and math.isfinite(yaw)):
            return
        if time_boot_ms + 5000 < self.tel.boot_ms:  # time went backwards: it rebooted
            self.tel.reboots += 1
        elif time_boot_ms <= self.tel.boot_ms:
            return  # a duplicate, or overtaken on the way: the newer one is already in
        # Stamped by its own clock (PX4's boot time through TIMESYNC) when we have it,
        # so link latency does not age the attitude the observer's input is built from.
        t_att = now
        if self.px4_offset_s is not None:
            t_att = min(now, time_boot_ms * 1e-3 - self.px4_offset_s)
        self.attitude_history.append((t_att, roll, pitch))
        self.tel.attitude_t = now
        self.tel.roll_rad, self.tel.pitch_rad, self.tel.yaw_rad = roll, pitch, yaw
        self.tel.boot_ms = time_boot_ms

    # ------------------------------------------------------------------ send
    def command(self, now: float, command: int, *params):
        """Send a COMMAND_LONG; `result(command)` tells how it went. Replaces a pending one."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self.done.pop(command, None)
        self.pending[command] = PendingCommand(command, p, now)
        self._send_command(command, p, 0)

    def _send_command(self, command, p, confirmation):
        if self.target_system is None:
            return
        self.conn.mav.command_long_send(self.target_system, self.target_component, command, confirmation, *p)

    def _retry(self, now: float):
        for cmd, pc in list(self.pending.items()):
            if now - pc.sent_t >= self.RETRY_S:
                if pc.tries >= self.MAX_TRIES:
                    pc.result = -1  # no answer
                    self.done[cmd] = self.pending.pop(cmd)
                    continue
                pc.tries += 1
                pc.sent_t = now
                self._send_command(cmd, pc.params, pc.tries - 1)

    def result(self, command: int) -> int | None:
        """None while waiting; MAV_RESULT when answered; -1 when it never was."""
        pc = self.done.get(command)
        return None if pc is None else pc.result

    def describe_result(self, command: int) -> str:
        r = self.result(command)
        if r is None:
            return "waiting"
        if r == -1:
            return "no acknowledgement"
        text = result_name(r)
        recent = [t for _, sev, t in self.tel.statustext[-3:] if sev <= M.MAV_SEVERITY_WARNING]
        return f"{text}" + (f" ({recent[-1]})" if recent else "")

    def arm(self, now: float, arm: bool = True, force: bool = False):
        self.command(now, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0, 21196.0 if force else 0.0)

    def set_mode(self, now: float, name: str):
        main, sub = CODES[name]
        self.command(now, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)

    def set_message_interval(self, now: float, msg_id: int, rate_hz: float):
        self.command(now, M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / rate_hz)

    def request_param(self, name: str):
        if self.target_system is not None:
            self.conn.mav.param_request_read_send(self.target_system, self.target_component, name.encode(), -1)

    def send_attitude_target(self, now: float, q, thrust: float):
        """Attitude + normalized thrust, body rates ignored (type_mask 7, as MAVSDK sends)."""
        if self.target_system is None:
            return
        t_ms = int(now * 1000) & 0xFFFFFFFF
        q0, q1, q2, q3 = (float(x) for x in q)
        cls = M.MAVLink_set_attitude_target_message
        self._send(cls, cls.unpacker.pack(t_ms, q0, q1, q2, q3, 0.0, 0.0, 0.0, float(thrust), self.target_system,
                                          self.target_component, 7),
                   lambda: cls(t_ms, self.target_system, self.target_component, 7, [q0, q1, q2, q3], 0.0, 0.0,
                               0.0, float(thrust)))

    def _send(self, cls, payload: bytes, message):
        """Send the message whose wire-order fields `payload` packs (frame_v2), or pymavlink's
        `message()` where the frame is not the plain unsigned MAVLink 2 one: a signed link, a
        MAVLink 1 dialect, a send callback, no fastcrc."""
        mav = self.conn.mav
        if mav.signing.sign_outgoing or _mcrf4xx is None or mav.send_callback is not None or \
                M.WIRE_PROTOCOL_VERSION != "2.0":
            mav.send(message())
            return
        buf = frame_v2(mav, cls, payload)
        mav.file.write(buf)
        mav.seq = (mav.seq + 1) % 256  # pymavlink's own bookkeeping of a send (MAVLink.send)
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(buf)

    def tilt_at(self, t_s: float, max_gap_s: float = 0.1):
        """(roll, pitch) from PX4's ATTITUDE nearest t_s, or None when there is none that close."""
        best = None
        for t, r, p in reversed(self.attitude_history):
            if best is None or abs(t - t_s) < abs(best[0] - t_s):
                best = (t, r, p)
            if t < t_s - max_gap_s:
                break
        if best is None or abs(best[0] - t_s) > max_gap_s:
            return None
        return best[1], best[2]

    def send_vision_position(self, t_capture_s: float, pos_ned_m, rpy_rad, pos_std_m=None, yaw_std_rad=0.05):
        """VISION_POSITION_ESTIMATE in PX4's local NED, stamped with the frame's capture time in
        PX4's time base (TIMESYNC), as the Clover's vpe_publisher does through MAVROS."""
        if self.target_system is None:
            return
        off = self.px4_offset_s if self.px4_offset_s is not None else 0.0
        usec = max(0, int((t_capture_s + off) * 1e6))
        cov = [float("nan")] * 21
        if pos_std_m is not None and all(math.isfinite(v) for v in pos_std_m):
            cov = [0.0] * 21
            cov[0], cov[6], cov[11] = (float(v) ** 2 for v in pos_std_m)  # upper triangle: xx, yy, zz
            cov[15] = cov[18] = 0.01
            cov[20] = yaw_std_rad ** 2
        xyz = [float(v) for v in pos_ned_m]
        rpy = [float(v) for v in rpy_rad]
        cls = M.MAVLink_vision_position_estimate_message
        self._send(cls, cls.unpacker.pack(usec, *xyz, *rpy, *cov, 0), lambda: cls(usec, *xyz, *rpy, cov, 0))

    def heartbeat_age(self, now: float) -> float:
        return now - self.tel.heartbeat_t

    def link_age(self, now: float) -> float:
        """Since anything last came from our autopilot. A lossy link drops heartbeats (1 Hz) long
        before it drops everything: liveness is judged on all traffic, like PX4's own datalink check."""
        return now - self.tel.rx_t

    def close(self):
        try:
            self.conn.close()
        except OSError:
            pass
