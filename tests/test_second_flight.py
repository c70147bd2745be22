"""Flight after flight on one PX4: PX4 v1.15 goes back to OFFBOARD by itself after an AUTO.LAND
disarm (commander's UserModeIntention::onDisarm: the last mode the user chose that it can arm in),
so the next flight finds OFFBOARD with nobody streaming. The node flies it, and still refuses an
OFFBOARD that another writer streams. Real processes, real UDP on 127.0.0.1, the simulator's clock."""

import subprocess
import sys
import time
from dataclasses import replace

from pymavlink import mavutil

from clover_stsmc.config import Config
from clover_stsmc.node import run
from clover_stsmc.node.log import read_log
from clover_stsmc.node.mission import Mission
from clover_stsmc.node.run import UdpPorts, sitl_command
from sitl.estimator import MODELS
from sitl.scenario import Scenario
from tests.sitl_helpers import Streamer

NODE = [sys.executable, "-m", "clover_stsmc", "fly"]


def test_px4_is_back_in_offboard_after_the_landing_disarm(tmp_path):
    cfg = Config()
    res = run.lockstep(replace(cfg, node=replace(cfg.node, pose="sitl")), Mission(trajectory="hover", duration_s=2.0),
                       tmp_path / "f.csv", scenario=Scenario())
    assert res.exit_code == 0 and not res.server.ap.armed
    assert res.server.ap.mode == "OFFBOARD"  # as PX4 v1.15 does, not the LOITER it booted in


def _fly(node_port, clock_port, log, timeout=180):
    return subprocess.run(NODE + ["--connection", f"udpin:127.0.0.1:{node_port}", "--pose", "mavlink",
                                  "--sim-clock", str(clock_port), "--trajectory", "hover", "--altitude-m", "1",
                                  "--duration-s", "2", "--log", str(log), "--quiet"],
                          capture_output=True, text=True, timeout=timeout)


def test_two_flights_in_a_row_land_and_a_foreign_stream_is_still_refused(tmp_path):
    ports = UdpPorts(2)
    node_port, clock_port = ports.ports
    ports.release()
    sim = subprocess.Popen(sitl_command() + ["--bind", "127.0.0.1:0", "--remote", f"127.0.0.1:{node_port}",
                                             "--clock-port", str(clock_port), "--speed", "2", "--estimator", "truth",
                                             "--airframe", "clover4"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = sim.stdout.readline()  # "sitl: ... on HOST:PORT -> ...", once its kernels are ready
        assert line.startswith("sitl:"), line + sim.stderr.read()
        bind_port = int(line.split(" on ")[1].split(" ->")[0].rsplit(":", 1)[1])
        first = _fly(node_port, clock_port, tmp_path / "1.csv")
        assert first.returncode == 0, first.stdout + first.stderr
        second = _fly(node_port, clock_port, tmp_path / "2.csv")
        said = second.stdout + second.stderr
        assert second.returncode == 0, said
        assert "OFFBOARD left over from the last flight" in ",".join(read_log(tmp_path / "2.csv")["event"])
        # A writer of its own now streams to PX4, left in OFFBOARD by the second landing.
        other = mavutil.mavlink_connection(f"udpout:127.0.0.1:{bind_port}", source_system=1, source_component=192)
        writer = Streamer(other, rate_hz=50.0, thrust=0.1)
        try:
            time.sleep(1.0)
            third = _fly(node_port, clock_port, tmp_path / "3.csv")
        finally:
            writer.stop()
            other.close()
        said = third.stdout + third.stderr
        assert third.returncode == 1, said
        result = next(ln for ln in third.stdout.splitlines() if ln.startswith("flight: FAILED"))
        assert "another offboard source" in result and "thrust 0.10, not ours" in result, said
        assert "ARMING" not in read_log(tmp_path / "3.csv")["state"]
    finally:
        sim.terminate()
        try:
            sim.wait(timeout=5)
        except subprocess.TimeoutExpired:
            sim.kill()


def test_the_take_off_point_is_the_last_pose_before_lift_off(tmp_path):
    # An estimate that wanders 0.5 m over 2 s: the pre-flight's pose is seconds old at lift-off.
    est = replace(MODELS["px4-sih"], horizontal_std_m=0.5, horizontal_tau_s=2.0, smoothing_s=0.3)
    cfg = Config()
    # the pose as published is the one the node flies on (no velocity blend), so the log shows both
    node = replace(cfg.node, pose="mavlink", pose_velocity_blend_rad_s=0.0)
    res = run.lockstep(replace(cfg, node=node), Mission(trajectory="hover", duration_s=2.0),
                       tmp_path / "f.csv", scenario=Scenario(airframe="sih", estimator=est))
    assert res.exit_code == 0, res.reason
    log = read_log(res.log_path)
    rows = [k for k, s in enumerate(log["state"]) if s == "TAKEOFF" and log["ref_x_m"][k] and log["meas_x_m"][k]]
    k = rows[0]
    ref = [float(log[f"ref_{a}_m"][k]) for a in "xy"]
    meas = [float(log[f"meas_{a}_m"][k]) for a in "xy"]
    assert max(abs(r - m) for r, m in zip(ref, meas)) < 0.03, (ref, meas)
    # where the take-off point used to be taken: the first pose once the pre-flight passed
    pre = [k2 for k2, s in enumerate(log["state"]) if s == "PREROLL" and log["meas_x_m"][k2]][0]
    moved = max(abs(float(log[f"meas_{a}_m"][pre]) - m) for a, m in zip("xy", meas))
    assert moved > 0.05, f"the estimate moved only {moved:.3f} m: the test shows nothing"
