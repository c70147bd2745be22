"""Start the sitl/ autopilot on free loopback ports with a pymavlink client wired to it."""

from __future__ import annotations

import contextlib
import math
import threading
import time

from pymavlink import mavutil

from sitl.autopilot import Autopilot
from sitl.disturbances import DisturbanceConfig
from sitl.mavlink_server import Endpoint, SitlServer
from sitl.physics import VehicleBatch
from sitl.vehicle import load_airframe


from clover_stsmc.node.run import free_udp_port  # noqa: E402  (one implementation, re-exported)


@contextlib.contextmanager
def running_sitl(remote_port: int | None = None, speed: float = 1.0, preflight_failure=None,
                 disturbance: DisturbanceConfig | None = None, truth_port=None, client: bool = True,
                 signing_key: bytes | None = None, system_id: int = 1, camera: bool = False):
    """Yields (client or None, server). The server runs in a thread, over real UDP on 127.0.0.1, as
    MAVLink system `system_id`; `camera`: over the cmit map's middle with its synthetic camera."""
    conn = None
    if client:
        conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
        remote_port = conn.port.getsockname()[1]
    vb = VehicleBatch(load_airframe("clover4"), 1, disturbance=disturbance)
    if camera:
        from clover_stsmc.node.run import map_centre_ned

        vb.state[:, 0:2] = map_centre_ned("cmit")
    ap = Autopilot(vb, preflight_failure=preflight_failure)
    truth = Endpoint("127.0.0.1", truth_port) if truth_port else None
    srv = SitlServer(ap, Endpoint("127.0.0.1", 0), Endpoint("127.0.0.1", remote_port), truth, signing_key=signing_key,
                     system_id=system_id)
    if camera:
        from sitl.camera import CameraConfig, make_camera_server

        srv.camera = make_camera_server("cmit", None, CameraConfig(), 0, 0)
    th = threading.Thread(target=srv.run, kwargs={"speed": speed}, daemon=True)
    th.start()
    try:
        if conn is not None:
            assert conn.wait_heartbeat(timeout=10) is not None, "no heartbeat from the simulated PX4"
        yield conn, srv
    finally:
        srv.running = False
        th.join(timeout=5)
        srv.close()
        if conn is not None:
            conn.close()


@contextlib.contextmanager
def px4_for_the_node(system_id: int = 1, camera: bool = False):
    """The simulated PX4 in a thread over real UDP, sending to a free port the node listens on, as
    MAVLink system `system_id`; `camera`: over the cmit map's middle with its synthetic camera.
    Yields (server, the node's port)."""
    port = free_udp_port()
    with running_sitl(port, client=False, system_id=system_id, camera=camera) as (_, srv):
        yield srv, port


def command(conn, cmd, *params, timeout=3.0, retry_s=0.5):
    """COMMAND_LONG until acknowledged, resent every retry_s with the confirmation counted up, as
    the MAVLink command protocol and MAVSDK do. A client that has not read for a while has a full
    socket buffer (the autopilot streams ~380 datagrams/s), and the kernel drops an ACK that
    arrives before the backlog is drained: on a loaded machine one try in ten was lost that way."""
    p = list(params) + [0.0] * (7 - len(params))
    deadline = time.monotonic() + timeout
    confirmation = 0
    while time.monotonic() < deadline:
        conn.mav.command_long_send(1, 1, cmd, confirmation, *p)
        resend = min(deadline, time.monotonic() + retry_s)
        while time.monotonic() < resend:
            msg = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.1)
            if msg is not None and msg.command == cmd:
                return msg.result
        confirmation = min(confirmation + 1, 255)
    raise AssertionError(f"no COMMAND_ACK for command {cmd}")


def wait_for(pred, timeout=10.0, conn=None, step=0.05):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if conn is not None:
            while conn.recv_match(blocking=False) is not None:
                pass
        if pred():
            return True
        time.sleep(step)
    return False


def send_attitude(conn, thrust, q=(1.0, 0.0, 0.0, 0.0)):
    conn.mav.set_attitude_target_send(0, 1, 1, 7, list(q), 0.0, 0.0, 0.0, thrust)


class Streamer:
    """Streams SET_ATTITUDE_TARGET at a rate from a thread, like an offboard client."""

    def __init__(self, conn, rate_hz=50.0, thrust=0.0):
        self.conn, self.dt, self.thrust = conn, 1.0 / rate_hz, thrust
        self.q = (1.0, 0.0, 0.0, 0.0)
        self.lock = threading.Lock()
        self.running = True
        self.th = threading.Thread(target=self._run, daemon=True)
        self.th.start()

    def _run(self):
        while self.running:
            with self.lock:
                send_attitude(self.conn, self.thrust, self.q)
            time.sleep(self.dt)

    def stop(self):
        self.running = False
        self.th.join(timeout=2)


def run_with_one_stall(srv, at_s: float, stall_s: float, duration_s: float, speed: float = 1.0):
    """srv.run() in real time, with one step taking stall_s of wall time once the clock passes
    at_s (an overloaded machine, a kernel compiling)."""
    real_step, stalled = srv.step, []

    def step():
        if srv.t_s > at_s and not stalled:
            stalled.append(1)
            time.sleep(stall_s)
        real_step()
    srv.step = step
    try:
        srv.run(duration_s=duration_s, speed=speed)
    finally:
        srv.close()


NAN = math.nan
