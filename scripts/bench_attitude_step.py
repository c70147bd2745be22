"""Attitude step of the simulated PX4, measured as on the real one: OFFBOARD over real
MAVLink, SET_ATTITUDE_TARGET at 100 Hz, ATTITUDE requested at 250 Hz, a 0.2 rad roll step and a
0.2 rad pitch step from hover; reports t63, t90 and overshoot of each.

    python scripts/bench_attitude_step.py [--airframe sih] [--speed 1]

Real PX4 v1.15.4 SIH, measured the same way: t63 0.19-0.20 s, t90 0.26 s, overshoot 8-10 %.
`measure_steps` is also what tests/test_sitl_physics.py runs in lockstep (its `sleep` steps the
simulator instead of the wall clock).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import threading
import time

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

from clover_stsmc.geometry import euler_to_quat  # noqa: E402

SETPOINT_HZ, ATTITUDE_HZ, STEP_RAD, HOLD_S = 100.0, 250.0, 0.2, 1.5


def step_figures(t_s, angle_rad, t0_s: float, amp_rad: float, base_rad: float = 0.0):
    """(t63 s, t90 s, overshoot %) of angle samples after a step of amp_rad commanded at t0_s."""
    rows = [(t - t0_s, (a - base_rad) / amp_rad) for t, a in zip(t_s, angle_rad) if t >= t0_s]
    t63 = next((t for t, x in rows if x >= 0.632), math.nan)
    t90 = next((t for t, x in rows if x >= 0.9), math.nan)
    peak = max((x for _, x in rows), default=math.nan)
    return t63, t90, (peak - 1.0) * 100.0


def measure_steps(conn, boot_s, sleep, hover_thrust: float) -> dict:
    """Fly the two steps against the autopilot behind `conn`. boot_s() is the autopilot's time now
    (ATTITUDE is stamped on it), sleep(dt) lets dt of it pass."""
    samples = []  # (boot s, roll, pitch)

    def pump():
        while (m := conn.recv_match(blocking=False)) is not None:
            if m.get_type() == "ATTITUDE":
                samples.append((m.time_boot_ms * 1e-3, m.roll, m.pitch))

    def stream(q, thrust, seconds):
        for _ in range(int(round(seconds * SETPOINT_HZ))):
            conn.mav.set_attitude_target_send(0, 1, 1, 7, list(q), 0.0, 0.0, 0.0, thrust)
            sleep(1.0 / SETPOINT_HZ)
            pump()

    def command(cmd, *p):
        conn.mav.command_long_send(1, 1, cmd, 0, *(list(p) + [0.0] * (7 - len(p))))

    level = (1.0, 0.0, 0.0, 0.0)
    command(511, 30, 1e6 / ATTITUDE_HZ)  # MAV_CMD_SET_MESSAGE_INTERVAL, ATTITUDE
    stream(level, 0.0, 1.5)  # proof of life before OFFBOARD
    command(176, 1, 6, 0)
    stream(level, 0.0, 0.3)
    command(400, 1)
    stream(level, min(1.0, hover_thrust * 1.25), 2.0)  # off the ground
    stream(level, hover_thrust, 2.0)  # settle in hover
    out = {}
    for name, euler, col in (("roll", (STEP_RAD, 0.0, 0.0), 1), ("pitch", (0.0, STEP_RAD, 0.0), 2)):
        stream(level, hover_thrust, 1.0)
        base = samples[-1][col] if samples else 0.0
        t0 = boot_s()
        first = len(samples)
        stream(euler_to_quat(*euler), hover_thrust / math.cos(STEP_RAD), HOLD_S)
        rows = samples[first:]
        out[name] = step_figures([r[0] for r in rows], [r[col] for r in rows], t0, STEP_RAD, base)
    command(400, 0, 21196)
    stream(level, 0.0, 0.1)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--airframe", default="sih", help="clover4, sih or an airframe YAML")
    p.add_argument("--speed", type=float, default=1.0, help="simulated seconds per wall second")
    args = p.parse_args(argv)
    from clover_stsmc import _jit
    _jit.configure()  # the numba cache folder and LLVM options, as the CLI sets them

    from sitl.autopilot import Autopilot
    from sitl.mavlink_server import Endpoint, SitlServer
    from sitl.physics import VehicleBatch
    from sitl.vehicle import load_airframe

    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
    vb = VehicleBatch(load_airframe(args.airframe), 1)
    srv = SitlServer(Autopilot(vb), Endpoint("127.0.0.1", 0), Endpoint("127.0.0.1", conn.port.getsockname()[1]))
    th = threading.Thread(target=srv.run, kwargs={"speed": args.speed}, daemon=True)
    th.start()
    try:
        conn.wait_heartbeat(timeout=10)
        res = measure_steps(conn, lambda: srv.boot_s, lambda dt: time.sleep(dt / args.speed),
                            vb.hover_throttle())
    finally:
        srv.running = False
        th.join(timeout=5)
        srv.close()
    for axis, (t63, t90, os_pct) in res.items():
        print(f"{args.airframe} {axis}: t63 {t63:.3f} s, t90 {t90:.3f} s, overshoot {os_pct:.1f} %")
    print("real PX4 v1.15.4 SIH: t63 0.19-0.20 s, t90 0.26 s, overshoot 8-10 %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
