"""The node beside the Clover's own stack: through a real MAVLink router (MAVProxy), with a second
client playing QGroundControl on the router's other endpoint (docs/howto/beside-the-clover-stack.md, topology b).

    simulated PX4 (thread) <-> MAVProxy (process) <-> clover-stsmc fly (process)
                                                 \\-> "QGroundControl" (pymavlink, thread)
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import threading
import time
from collections import Counter

import pytest
from pymavlink import mavutil

from clover_stsmc.node.log import read_log
from clover_stsmc.node.run import UdpPorts
from tests.sitl_helpers import running_sitl

NODE = [sys.executable, "-m", "clover_stsmc", "fly"]
NODE_ID, GCS_ID = (1, 191), (255, 190)  # the node's (system, component), QGroundControl's


def mavproxy() -> list[str]:
    # The [test] extra installs it beside this interpreter; a missing router is a broken install.
    exe = shutil.which("mavproxy.py", path=str(__import__("pathlib").Path(sys.executable).parent))
    assert exe, "mavproxy.py is not installed: pip install -e '.[test]'"
    return [sys.executable, exe]


class GroundStation:
    """What QGroundControl does on a router endpoint, as far as the node can feel it: heartbeats as a
    GCS (1 Hz), asks the autopilot for AUTOPILOT_VERSION, and reads the telemetry."""

    def __init__(self, port: int):
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=GCS_ID[0],
                                               source_component=GCS_ID[1])
        self.seen: Counter = Counter()
        self.modes: set = set()
        self.armed_seen = False
        self.acks: list = []
        self.running = True
        self.th = threading.Thread(target=self._run, daemon=True)
        self.th.start()

    def _run(self):
        M = mavutil.mavlink
        next_hb = 0.0
        asked = False
        while self.running:
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + 1.0
                self.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            self.seen[msg.get_type()] += 1
            if msg.get_type() == "HEARTBEAT" and msg.autopilot == M.MAV_AUTOPILOT_PX4:
                self.modes.add(mavutil.mode_string_v10(msg))
                self.armed_seen |= bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
                if not asked:  # as QGroundControl does on connecting
                    asked = True
                    self.conn.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                                    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
            elif msg.get_type() == "COMMAND_ACK":
                self.acks.append((msg.command, msg.result, getattr(msg, "target_system", 0)))

    def close(self):
        self.running = False
        self.th.join(timeout=2)
        self.conn.close()


def count_uplink(srv) -> Counter:
    """What reaches the simulated PX4, by (message, system, component): wraps the server's handler."""
    got: Counter = Counter()
    real = srv.handle

    def handle(msg):
        got[(msg.get_type(), msg.get_srcSystem(), msg.get_srcComponent())] += 1
        real(msg)
    srv.handle = handle
    return got


def wait_listening(port: int, timeout_s: float = 30.0) -> bool:
    import socket

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return True
        time.sleep(0.2)
    return False


# udp: a router's UDP endpoint (MAVProxy's --out, mavlink-router's UdpEndpoint); tcp: a TCP server
# endpoint, as MAVROS's GCS bridge offers by default (tcp-l://), the node its client.
@pytest.mark.timeout(240)
@pytest.mark.parametrize("transport", ["udp", "tcp"])
def test_fly_through_mavproxy_beside_a_ground_station(tmp_path, transport):
    from clover_stsmc.node.run import free_tcp_port

    ports = UdpPorts(3)
    router_in, node_port, gcs_port = ports.ports
    ports.release()
    if transport == "tcp":
        node_port = free_tcp_port()
    out, conn = {"udp": (f"udp:127.0.0.1:{node_port}", f"udpin:127.0.0.1:{node_port}"),
                 "tcp": (f"tcpin:127.0.0.1:{node_port}", f"tcp:127.0.0.1:{node_port}")}[transport]
    log = tmp_path / "f.csv"
    router_log = tmp_path / "mavproxy.txt"  # a file, not an unread pipe that could fill and stall it
    with running_sitl(remote_port=router_in, client=False) as (_, srv), open(router_log, "w") as router_said:
        uplink = count_uplink(srv)
        router = subprocess.Popen(
            mavproxy() + [f"--master=udpin:127.0.0.1:{router_in}", f"--out={out}",
                          f"--out=udp:127.0.0.1:{gcs_port}", "--daemon", "--non-interactive", "--no-state",
                          "--streamrate=-1"],
            stdin=subprocess.DEVNULL, stdout=router_said, stderr=subprocess.STDOUT, cwd=tmp_path)
        gcs = GroundStation(gcs_port)
        try:
            assert transport == "udp" or wait_listening(node_port), "MAVProxy never listened on its TCP endpoint"
            node = subprocess.run(NODE + ["--connection", conn, "--pose", "mavlink",
                                          "--trajectory", "hover", "--altitude-m", "1", "--duration-s", "3",
                                          "--log", str(log), "--quiet"],
                                  capture_output=True, text=True, timeout=180)
            time.sleep(1.5)  # the ground station keeps reading after the landing
        finally:
            gcs.close()
            router.terminate()
            try:
                router.wait(timeout=10)
            except subprocess.TimeoutExpired:
                router.kill()
                router.wait()
        router_out = router_log.read_text()
        said = node.stdout + node.stderr
        assert node.returncode == 0, said + "\n--- mavproxy:\n" + router_out[-2000:]
        assert "flight: DONE" in node.stdout, said
        cols = read_log(log)
        z = [float(v) for v in cols["meas_z_m"] if v not in ("", "nan")]
        assert min(z) < -0.9, f"never reached 1 m: highest {-min(z):.2f} m"
        assert not srv.ap.armed and srv.ap.landed_state == mavutil.mavlink.MAV_LANDED_STATE_ON_GROUND
        # Uplink: everything the node sends reached PX4 through the router, from the node's own id.
        for kind in ("HEARTBEAT", "SET_ATTITUDE_TARGET", "COMMAND_LONG", "PARAM_REQUEST_READ", "TIMESYNC"):
            assert uplink[(kind, *NODE_ID)] > 0, f"{kind} from the node never reached PX4: {dict(uplink)}"
        flight_s = float(cols["t_s"][-1]) - float(cols["t_s"][0])
        assert uplink[("SET_ATTITUDE_TARGET", *NODE_ID)] > 50 * flight_s, "setpoints lost on the way"
        assert uplink[("HEARTBEAT", *GCS_ID)] > 0, "the ground station's heartbeat never reached PX4"
        # Downlink, to the ground station beside the node: PX4's telemetry, its view of the flight,
        # and the answer to its own command (which the node did not take for one of its own).
        assert gcs.seen["HEARTBEAT"] > 3 and gcs.seen["ATTITUDE"] > 100, dict(gcs.seen)
        assert {"OFFBOARD", "LAND"} <= gcs.modes and gcs.armed_seen, gcs.modes
        assert any(c == mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE for c, _, _ in gcs.acks), gcs.acks
        assert gcs.seen["AUTOPILOT_VERSION"] >= 1
        print(f"router flight ({transport}): {node.stdout.strip().splitlines()[0]}; gcs saw {dict(gcs.seen)}; "
              f"uplink {dict(uplink)}")


def test_serial_connection_strings():
    from clover_stsmc.errors import UserError
    from clover_stsmc.node.link import parse_connection

    assert parse_connection("serial:/dev/ttyAMA0:921600") == ("/dev/ttyAMA0", 921600)
    assert parse_connection("serial:/dev/serial/by-id/usb-PX4_FMU_v5.x_0-if00:57600") == (
        "/dev/serial/by-id/usb-PX4_FMU_v5.x_0-if00", 57600)
    assert parse_connection("/dev/ttyACM0") == ("/dev/ttyACM0", 57600)
    with pytest.raises(UserError, match="serial:DEVICE:BAUD"):
        parse_connection("serial:/dev/ttyAMA0")


class SerialRelay:
    """The flight controller's UART, made of a pseudo-terminal: what the simulated PX4 sends over UDP
    comes out of the pty's master, what the node writes to the pty (its /dev/ttyAMA0) goes to PX4. A
    UART with nobody reading drops bytes; so does this (a full pty buffer)."""

    def __init__(self, sitl_port_fn):
        import os
        import socket
        import tty

        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        self.device = os.ttyname(self.slave)
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.udp.bind(("127.0.0.1", 0))
        self.udp.settimeout(0.005)
        self.port = self.udp.getsockname()[1]
        self.sitl_port_fn = sitl_port_fn
        self.bytes_down = self.bytes_up = 0
        self.running = True
        self.th = threading.Thread(target=self._run, daemon=True)
        self.th.start()

    def _run(self):
        import os
        import socket

        while self.running:
            try:
                data = self.udp.recv(65535)
                os.write(self.master, data)
                self.bytes_down += len(data)
            except (socket.timeout, BlockingIOError):
                pass
            except OSError:
                pass
            try:
                data = os.read(self.master, 65535)
            except (BlockingIOError, OSError):
                continue
            if data and self.sitl_port_fn() is not None:
                self.udp.sendto(data, ("127.0.0.1", self.sitl_port_fn()))
                self.bytes_up += len(data)

    def close(self):
        import os

        self.running = False
        self.th.join(timeout=2)
        self.udp.close()
        os.close(self.master)
        os.close(self.slave)


@pytest.mark.timeout(240)
def test_fly_over_a_serial_port(tmp_path):
    """Topology a: the Clover's stack stopped, the node on the flight controller's UART
    (serial:DEVICE:BAUD through pymavlink's and pyserial's serial path), here a pty bridged to the
    simulated PX4."""
    box = {}
    relay = SerialRelay(lambda: box["srv"].bind.port if "srv" in box else None)
    log = tmp_path / "f.csv"
    try:
        with running_sitl(remote_port=relay.port, client=False) as (_, srv):
            box["srv"] = srv
            node = subprocess.run(NODE + ["--connection", f"serial:{relay.device}:921600", "--pose", "mavlink",
                                          "--trajectory", "hover", "--altitude-m", "1", "--duration-s", "2",
                                          "--log", str(log), "--quiet"],
                                  capture_output=True, text=True, timeout=180)
            said = node.stdout + node.stderr
            assert node.returncode == 0, said
            assert "flight: DONE" in node.stdout, said
            assert srv.setpoints > 100 and not srv.ap.armed
        z = [float(v) for v in read_log(log)["meas_z_m"] if v not in ("", "nan")]
        assert min(z) < -0.9, f"never reached 1 m: highest {-min(z):.2f} m"
        assert relay.bytes_up > 10_000 and relay.bytes_down > 100_000
        print(f"serial flight: {node.stdout.strip().splitlines()[0]}; {relay.bytes_down} B down, "
              f"{relay.bytes_up} B up over {relay.device}")
    finally:
        relay.close()


def test_an_acknowledgement_for_another_client_is_not_taken_for_ours(tmp_path):
    """Behind a router the node receives every COMMAND_ACK, also those PX4 addressed to another
    client. A ground station asking for a mode PX4 does not have (UNSUPPORTED), every physics step,
    while the node asks for OFFBOARD: the node must wait for the answer addressed to it."""
    from clover_stsmc.config import Config, NodeConfig
    from clover_stsmc.node import flight
    from clover_stsmc.node.mission import Mission
    from clover_stsmc.node.run import lockstep

    M = mavutil.mavlink
    box = {}

    def hook(srv):
        box["gcs"] = mavutil.mavlink_connection(f"udpout:127.0.0.1:{srv.bind.port}", source_system=GCS_ID[0],
                                                source_component=GCS_ID[1])
        box["acks"] = 0

    def on_step(srv):
        if srv.ap.mode != "OFFBOARD" and not srv.ap.armed:
            box["gcs"].mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                             99, 0, 0, 0, 0, 0)
            box["acks"] += 1
    try:
        r = lockstep(Config(node=NodeConfig(pose="sitl")), Mission("hover", altitude_m=1.0, duration_s=1.0),
                     tmp_path / "f.csv", server_hook=hook, on_step=on_step)
    finally:
        if "gcs" in box:
            box["gcs"].close()
    assert box["acks"] > 100  # the ground station's requests went on through the node's
    assert r.exit_code == flight.EXIT_OK and r.state == flight.DONE, r.reason
