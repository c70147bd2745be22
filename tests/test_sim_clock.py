"""The dry run's clock follows the simulator's published time (ROS's use_sim_time), over real UDP."""

import socket
import struct
import threading
import time

from clover_stsmc.clock import SIM_CLOCK_MAGIC, SIM_CLOCK_PACKET, SimClock
from sitl.autopilot import Autopilot
from sitl.mavlink_server import Endpoint, SitlServer
from sitl.physics import VehicleBatch
from sitl.vehicle import load_airframe
from tests.sitl_helpers import free_udp_port, run_with_one_stall


def _sender(port):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    return lambda t: s.sendto(struct.pack(SIM_CLOCK_PACKET, SIM_CLOCK_MAGIC, t), ("127.0.0.1", port))


def _wait(cond, timeout_s=2.0):
    deadline = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < deadline:
        time.sleep(0.005)
    return cond()


def test_the_clock_waits_for_a_late_simulator_and_runs_on_without_a_dead_one():
    clock = SimClock(0, speed=1.0)
    send = _sender(clock.port)
    try:
        send(1.0)
        assert _wait(lambda: clock.packets == 1)
        t0 = clock.now()
        # Silent for a while (but less than STALL_S): the clock holds within LEAD_S of the last time.
        time.sleep(0.15)
        assert t0 <= clock.now() <= clock.to_node(1.0) + clock.LEAD_S + 1e-9
        woke = threading.Event()
        sleeper = threading.Thread(target=lambda: (clock.sleep_until(clock.to_node(1.05)), woke.set()))
        sleeper.start()
        assert not woke.wait(0.1)  # the simulator is late: the loop waits for it ...
        send(1.05)
        assert woke.wait(1.0)  # ... and goes on as soon as it comes
        sleeper.join()
        # Packets from the past (reordered) do not move the clock back.
        before = clock.now()
        send(0.5)
        time.sleep(0.05)
        assert clock.now() >= before
        # A simulator silent for longer than STALL_S no longer holds the clock: watchdogs can fire.
        time.sleep(clock.STALL_S + 0.2)
        assert clock.now() > clock.to_node(1.05) + clock.LEAD_S + 0.1
    finally:
        clock.close()


def test_the_simulator_publishes_its_time_and_the_clock_follows_it():
    clock = SimClock(0, speed=1.0)
    srv = SitlServer(Autopilot(VehicleBatch(load_airframe("clover4"), 1)), Endpoint("127.0.0.1", 0),
                     Endpoint("127.0.0.1", free_udp_port()), clock=Endpoint("127.0.0.1", clock.port))
    try:
        srv.run(duration_s=2.4, speed=2.0)
        assert _wait(lambda: clock.packets >= 2.4 * 250 * 0.9)  # one per physics step, at 250 Hz
        # Between packets it runs at the rate the simulator showed (nobody told it the speed).
        assert 0.5 < clock.rate / srv.speed_achieved < 1.5, (clock.rate, srv.speed_achieved)
        # Once it stops, the clock stands within LEAD_S of the simulator's last time.
        time.sleep(0.05)
        assert abs(clock.now() - clock.to_node(srv.t_s)) <= clock.LEAD_S + 1e-6
    finally:
        srv.close()
        clock.close()


def test_a_followed_simulator_slips_rather_than_catching_up_in_a_burst(capsys):
    # With a client on its clock, falling behind is harmless (the client waits), but a burst of
    # physics to catch up is not: setpoints sent during it arrive late. So a stall of 60 ms slips.
    srv = SitlServer(Autopilot(VehicleBatch(load_airframe("clover4"), 1)), Endpoint("127.0.0.1", 0),
                     Endpoint("127.0.0.1", free_udp_port()), clock=Endpoint("127.0.0.1", free_udp_port()))
    run_with_one_stall(srv, at_s=0.1, stall_s=0.06, duration_s=0.3)
    assert srv.slips >= 1 and srv.slipped_s >= 0.04
    assert "behind real time" not in capsys.readouterr().err  # under MAX_LAG_S: not worth a line
