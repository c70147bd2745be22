"""The node against the sitl/ autopilot, in process on a virtual clock (node and simulator stepped
together over real UDP on 127.0.0.1), faster than real time."""

from dataclasses import replace

import numpy as np

from clover_stsmc.config import Config, ControlConfig, NodeConfig, with_overrides
from clover_stsmc.node import flight
from clover_stsmc.node.log import read_log
from clover_stsmc.node.mission import Mission
from clover_stsmc.node.run import lockstep
from sitl.disturbances import DisturbanceConfig
from sitl.scenario import Scenario

HELIX = Mission("helix", radius_m=1.0, pitch_m=0.1, omega_rad_s=0.5, altitude_m=2.0, duration_s=30.0)
HOVER = Mission("hover", altitude_m=1.0, duration_s=8.0)
CFG = Config(node=NodeConfig(pose="sitl"))
PAPER = Scenario(disturbance=DisturbanceConfig.paper())


def states(result):
    return [new for _, _, new, _ in result.transitions]


def test_takes_off_tracks_the_helix_lands_and_disarms(tmp_path):
    r = lockstep(CFG, HELIX, tmp_path / "f.csv")
    assert r.exit_code == 0 and r.state == flight.DONE
    assert states(r) == ["PREFLIGHT", "PREROLL", "OFFBOARD", "ARMING", "TAKEOFF", "FLY", "LANDING",
                         "LANDED_WAIT", "DONE"]
    assert r.rms_error_m < 0.04, r.rms_error_m
    ap = r.server.ap
    assert not ap.armed and ap.landed() and ap._took_off
    assert r.loop["overruns"] == 0 and abs(r.loop["rate_hz"] - 100.0) < 0.5
    log = read_log(r.log_path)
    assert len(log["t_s"]) == r.loop["ticks"]  # one row per tick
    z = np.array([float(v) for v in log["meas_z_m"] if v])
    assert z.min() < -2.5  # it climbed the helix (2 m + 0.1 m/rad x 15 rad)


def test_stsmc_beats_the_px4_baseline_under_the_papers_disturbance(tmp_path):
    cfg = replace(CFG, control=with_overrides(ControlConfig(), disturbance_rate_bound_mps3=(1.0, 1.0, 1.0)))
    st = lockstep(cfg, HELIX, tmp_path / "s.csv", "stsmc", scenario=PAPER)
    pid = lockstep(cfg, HELIX, tmp_path / "p.csv", "pid", scenario=PAPER)
    assert st.exit_code == pid.exit_code == 0
    assert pid.rms_error_m > 5 * st.rms_error_m, (st.rms_error_m, pid.rms_error_m)


def test_a_non_finite_setpoint_is_never_sent_the_node_hands_over_to_land(tmp_path, monkeypatch):
    # Fault injection into our own controller (the autopilot stays the real sitl one): from the
    # 500th step on (~4 s into the flight) its thrust is NaN.
    from clover_stsmc.control.controller import StsmcController

    real, calls = StsmcController.step, []

    def broken(self, *a, **k):
        st, out = real(self, *a, **k)
        calls.append(1)
        if len(calls) > 500:
            out.setpoint.thrust[:] = np.nan
        return st, out
    monkeypatch.setattr(StsmcController, "step", broken)
    r = lockstep(CFG, HOVER, tmp_path / "f.csv")
    assert "HANDOVER" in states(r) and r.state == flight.DONE and r.exit_code == flight.EXIT_FAILED
    why = [w for _, _, new, w in r.transitions if new == "HANDOVER"][0]
    assert "non-finite setpoint" in why
    assert r.server.setpoints_dropped == 0  # PX4 never saw a NaN: the stream went on, level
    ap = r.server.ap
    assert not ap.armed and ap.landed()


def test_refused_arm_is_reported_with_px4s_reason(tmp_path):
    r = lockstep(CFG, HOVER, tmp_path / "f.csv", scenario=Scenario(preflight_failure="Preflight Fail: baro"))
    assert r.exit_code == flight.EXIT_FAILED and r.state == flight.FAILED
    assert "arming refused" in r.reason and "TEMPORARILY_REJECTED" in r.reason and "baro" in r.reason
    assert not r.server.ap.armed


def test_pose_dropout_coasts_then_hands_over_to_land(tmp_path):
    truth = {}

    def hook(srv):
        truth["addr"] = srv.truth

    def drop(srv):  # the camera goes dark 12 s in, for good
        srv.truth = None if srv.t_s > 12.0 else truth["addr"]
    r = lockstep(CFG, HOVER, tmp_path / "f.csv", server_hook=hook, on_step=drop)
    assert "HANDOVER" in states(r) and r.state == flight.DONE
    assert r.exit_code == flight.EXIT_FAILED  # landed safely, but the mission was not flown
    handover = [t for t, _, new, why in r.transitions if new == "HANDOVER"][0]
    assert 12.9 < handover < 13.5  # pose_timeout_s = 1 s after the last pose
    ap = r.server.ap
    assert not ap.armed and ap.landed()


def test_short_dropout_coasts_and_holds(tmp_path):
    truth = {}

    def hook(srv):
        truth["addr"] = srv.truth
    lost_pos = {}

    def drop(srv):
        srv.truth = None if 12.0 < srv.t_s < 12.5 else truth["addr"]
        if 12.0 < srv.t_s < 12.7:
            lost_pos.setdefault("p0", srv.v.pos_ned_m[0].copy())
            lost_pos["max"] = max(lost_pos.get("max", 0.0), float(np.linalg.norm(srv.v.pos_ned_m[0] - lost_pos["p0"])))
    r = lockstep(CFG, HOVER, tmp_path / "f.csv", server_hook=hook, on_step=drop)
    assert r.exit_code == 0 and "HANDOVER" not in states(r)
    assert lost_pos["max"] < 0.10  # held within 10 cm while blind for 0.5 s


def test_pilot_takeover_stops_the_stream_and_never_fights(tmp_path):
    seen = {"commands": [], "setpoints": []}

    def hook(srv):
        real = srv.command

        def command(cmd, p):
            seen["commands"].append((srv.t_s, cmd, list(p)))
            return real(cmd, p)
        srv.command = command

    def takeover(srv):
        if srv.t_s > 10.0 and "t" not in seen:
            seen["t"] = srv.t_s
            srv.ap._set_mode("POSCTL", "RC takeover")
        seen["setpoints"].append((srv.t_s, srv.setpoints))
    r = lockstep(CFG, HOVER, tmp_path / "f.csv", server_hook=hook, on_step=takeover)
    assert r.exit_code == flight.EXIT_PILOT and r.state == flight.PILOT
    t_pilot = [t for t, _, new, _ in r.transitions if new == "PILOT"][0]
    assert t_pilot - seen["t"] <= 1.1  # PX4 heartbeats at 1 Hz: noticed at the next one
    assert not [c for c in seen["commands"] if c[0] > seen["t"]]  # never asked for the vehicle back
    last = max(n for t, n in seen["setpoints"])
    at_notice = max(n for t, n in seen["setpoints"] if t <= t_pilot + 0.005)
    assert last - at_notice <= 1  # the stream stopped when it noticed


def test_lost_heartbeat_stops_commanding_and_px4_fails_safe(tmp_path):
    def silence(srv):
        if srv.t_s > 10.0:
            srv.rates["HEARTBEAT"] = 0.0
    # Telemetry still flows: the link is alive, but without heartbeats the node cannot see PX4's
    # mode; after three heartbeat timeouts (6 s) it stops.
    r = lockstep(CFG, Mission("hover", altitude_m=1.0, duration_s=20.0), tmp_path / "f.csv", on_step=silence)
    assert r.exit_code == flight.EXIT_LINK and r.state == flight.LINK_LOST
    t_lost = [t for t, _, new, _ in r.transitions if new == "LINK_LOST"][0]
    assert 15.5 < t_lost < 17.5


def test_controller_interface_makes_pid_one_word_away(tmp_path):
    r = lockstep(CFG, HOVER, tmp_path / "f.csv", "pid")
    assert r.exit_code == 0 and r.rms_error_m < 0.05
