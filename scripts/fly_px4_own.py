"""PX4's own position controller flying the node's mission on the simulated PX4, as the shared real
flights' `px4-*` rows were flown: SET_POSITION_TARGET_LOCAL_NED (position, velocity and acceleration
feed-forward) at 50 Hz in OFFBOARD, over real UDP MAVLink on loopback, in lockstep (one virtual clock,
deterministic per seed). The simulated PX4's position controller damps on its EKF2's velocity, as
mc_pos_control does, so this is the dry run's stand-in for PX4's own controller on its own estimate.

    python scripts/fly_px4_own.py [--estimator px4-sih|vision] [--seeds 0 1 2] [--airframe sih]

Prints, per seed, the helix RMS on PX4's estimate (raw and with the helix's centre and time origin
fitted), on the truth, and the tilt's p95 (PX4's attitude), over the helix after its first 3 s, as
the node's figures are taken. compare_controllers.py --controllers px4 flies it beside the node.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
from pymavlink import mavutil

sys.path.insert(0, str(Path(__file__).resolve().parent))

from clover_stsmc.node.mission import Mission, plan  # noqa: E402
from clover_stsmc.node.run import UdpPorts  # noqa: E402
from clover_stsmc.oscillation import fitted_helix_rms, tilt_rad  # noqa: E402
from clover_stsmc.px4_modes import custom_mode, split  # noqa: E402
from sitl.scenario import VISION_FEED_HZ  # noqa: E402

SETPOINT_DT_S = 0.02
SKIP_S = 3.0  # the helix's first seconds, as the node's figures skip them


def fly(scenario, mission: Mission = Mission(), seed: int = 0) -> dict:
    """One flight of `mission` by PX4's own controller on `scenario`'s simulated PX4."""
    from sitl.autopilot import Autopilot
    from sitl.mavlink_server import Endpoint, SitlServer
    from sitl.physics import VehicleBatch
    from sitl.vehicle import load_airframe

    sc = replace(scenario, seed=seed)
    ports = UdpPorts(1)
    client_port = ports.ports[0]
    vb = VehicleBatch(load_airframe(sc.airframe), 1, sc.rate_hz, disturbance=sc.disturbance, seed=sc.seed)
    vb.state[:, 0:2] = sc.spawn_ned_m
    srv = SitlServer(Autopilot(vb), Endpoint("127.0.0.1", 0), Endpoint("127.0.0.1", client_port), seed=sc.seed,
                     estimator=sc.estimator,
                     vision_feed_hz=VISION_FEED_HZ if sc.estimator is not None and sc.estimator.model == "vision"
                     else sc.vision_feed_hz)
    ports.release()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{client_port}", source_system=255, source_component=190)
    est, att, rows = None, None, []
    armed = False
    mode = ""
    try:
        def advance(dt_s):
            nonlocal est, att, armed, mode
            end = srv.t_s + dt_s
            while srv.t_s < end:
                srv.step()
            while True:
                m = conn.recv_match(blocking=False)
                if m is None:
                    break
                kind = m.get_type()
                if kind == "LOCAL_POSITION_NED":
                    est = np.array([m.x, m.y, m.z])
                elif kind == "ATTITUDE":
                    att = (m.roll, m.pitch)
                elif kind == "HEARTBEAT" and m.get_srcComponent() == 1:
                    armed = bool(m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                    mode = mavutil.mode_string_v10(m)

        def send(pos, vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0)):
            conn.mav.set_position_target_local_ned_send(int(srv.t_s * 1000) & 0xFFFFFFFF, 1, 1,
                                                        mavutil.mavlink.MAV_FRAME_LOCAL_NED, 0b0000_1100_0000_0000,
                                                        *pos, *vel, *acc, 0.0, 0.0)

        conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavutil.mavlink.MAV_AUTOPILOT_INVALID,
                                0, 0, 0)
        while est is None or srv.t_s < 3.0:  # EKF2 up (vision: its first samples fused)
            advance(SETPOINT_DT_S)
            conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                    mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        home = est.copy()
        fp = plan(mission, home)
        for _ in range(50):  # a second of setpoints before OFFBOARD, as PX4 asks
            send(home)
            advance(SETPOINT_DT_S)
        base = mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        main, sub = split(custom_mode("OFFBOARD"))
        t_cmd = srv.t_s
        while not (armed and mode == "OFFBOARD") and srv.t_s - t_cmd < 10.0:
            if mode != "OFFBOARD":
                conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0, base, main, sub, 0, 0, 0, 0)
            elif not armed:
                conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            for _ in range(10):
                send(home)
                advance(SETPOINT_DT_S)
        if not (armed and mode == "OFFBOARD"):
            raise RuntimeError(f"PX4 did not arm in OFFBOARD (mode {mode}, armed {armed})")
        t0 = srv.t_s
        total = fp.takeoff_s + fp.fly_s
        while srv.t_s - t0 < total:
            r = fp.sample(srv.t_s - t0)
            send(r.pos_m.reshape(3), r.vel_mps.reshape(3), r.acc_mps2.reshape(3))
            advance(SETPOINT_DT_S)
            if not (armed and mode == "OFFBOARD"):
                raise RuntimeError(f"PX4 left OFFBOARD mid-flight (mode {mode}, armed {armed})")
            t = srv.t_s - t0  # the estimate and the truth are now's: the reference is too
            rows.append((t, est.copy(), srv.v.pos_ned_m[0].copy(), fp.sample(t).pos_m.reshape(3).copy(), att))
    finally:
        conn.close()
        srv.close()
    return score(rows, fp, srv.ekf.origin_ned_m)


def score(rows, fp, origin_ned_m) -> dict:
    t = np.array([r[0] for r in rows])
    est = np.array([r[1] for r in rows])
    truth = np.array([r[2] for r in rows]) - np.asarray(origin_ned_m, dtype=float)
    ref = np.array([r[3] for r in rows])
    fly = t >= fp.takeoff_s + SKIP_S
    # the same rows as the node's figures: the helix after its first seconds
    att = np.array([a[:2] for (tk, *_, a) in rows if a is not None and tk >= fp.takeoff_s + SKIP_S]).reshape(-1, 2)
    tilt = np.degrees(tilt_rad(att[:, 0], att[:, 1]))
    return {"rms_given_m": float(np.sqrt(np.mean(np.sum((est[fly] - ref[fly]) ** 2, axis=1)))),
            "rms_fitted_m": fitted_helix_rms(t[fly], est[fly], t, ref),
            "rms_truth_m": float(np.sqrt(np.mean(np.sum((truth[fly] - ref[fly]) ** 2, axis=1)))),
            "tilt_p95_deg": float(np.percentile(tilt, 95)) if tilt.size else math.nan}


def main(argv=None) -> int:
    from sitl.estimator import MODELS
    from sitl.scenario import Scenario

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--estimator", default="px4-sih", choices=sorted(MODELS))
    ap.add_argument("--airframe", default="sih")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = ap.parse_args(argv)
    sc = Scenario(airframe=args.airframe, estimator=MODELS[args.estimator])
    print("| estimator | seed | RMS on the estimate, raw / fitted (cm) | RMS truth (cm) | tilt p95 (deg) |")
    print("|---|---|---|---|---|")
    for seed in args.seeds:
        r = fly(sc, seed=seed)
        print(f"| {args.estimator} | {seed} | {100 * r['rms_given_m']:.1f} / {100 * r['rms_fitted_m']:.1f} "
              f"| {100 * r['rms_truth_m']:.1f} | {r['tilt_p95_deg']:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
