"""The scripting API (clover_stsmc/api.py): scripts fly the simulated PX4 as its own process over
real UDP on free loopback ports, on the simulator's clock (twice real time)."""

import math
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from clover_stsmc.api import Clover
from clover_stsmc.api_trajectory import LiveReference, Quintic
from clover_stsmc.errors import UserError
from clover_stsmc.node.log import read_log
from clover_stsmc.node.mission import ned_to_map
from sitl_helpers import px4_for_the_node

ROOT = Path(__file__).resolve().parent.parent
SPEED = "2"


def test_quintic_meets_its_ends_and_a_mid_segment_change_is_continuous():
    q = Quintic([0, 0, -1], [0.3, 0, 0], [0.1, 0, 0], [2, 1, -1.5], 4.0)
    p, v, a = q.at(0.0)
    assert np.allclose(p, [0, 0, -1]) and np.allclose(v, [0.3, 0, 0]) and np.allclose(a, [0.1, 0, 0])
    p, v, a = q.at(4.0 - 1e-9)
    assert np.allclose(p, [2, 1, -1.5], atol=1e-6) and np.allclose(v, 0, atol=1e-6) and np.allclose(a, 0, atol=1e-5)
    ref = LiveReference([0, 0, -1])
    ref.sample(0.0)
    t0, t1 = ref.go_to([3, 0, -1], speed_mps=0.5, accel_mps2=1.0)
    ts = np.arange(0.0, t1, 0.01)
    speeds = np.linalg.norm(ref.sample(ts).vel_mps, axis=1)
    assert speeds.max() <= 0.5 + 1e-9 and speeds.max() > 0.45  # as fast as asked, never faster
    ref.sample(t0 + 2.0)  # the node is mid-segment when the script changes its mind
    before = ref.sample(np.array([t0 + 2.0 + 0.02]))
    ref.go_to([0, 2, -1], speed_mps=0.5, accel_mps2=1.0)
    after = ref.sample(np.array([t0 + 2.0 + 0.02]))
    for x, y in zip((before.pos_m, before.vel_mps, before.acc_mps2), (after.pos_m, after.vel_mps, after.acc_mps2)):
        assert np.allclose(x, y, atol=1e-9)
    assert np.allclose(ref.sample(1e3).pos_m, [0, 2, -1])


def test_navigate_wait_arrives_telemetry_matches_truth_and_land_disarms(tmp_path):
    log = tmp_path / "api.csv"
    # the truth estimator: the telemetry (PX4's estimate) is checked against the simulator's truth
    c = Clover(sitl=True, speed=float(SPEED), log_path=log, sitl_estimator="truth")
    try:
        with pytest.raises(UserError, match="auto_arm"):
            c.navigate(x=1, z=1)
        with pytest.raises(UserError, match="frame_id"):
            c.navigate(z=1, frame_id="base_link", auto_arm=True)
        ground = c.get_telemetry()
        assert not ground.armed and abs(ground.z) < 0.05
        c.navigate(z=1.0, frame_id="body", auto_arm=True)
        up = c.get_telemetry()
        assert up.armed and up.mode == "OFFBOARD" and abs(up.z - 1.0) < 0.15
        target = (ground.x + 1.2, ground.y - 0.6, 1.2)
        t = c.navigate_wait(*target, speed=0.6)
        assert math.dist((t.x, t.y, t.z), target) < 0.2
        c.wait(2.0)
        t = c.get_telemetry()
        truth = c.sim_truth()
        assert math.dist((t.x, t.y, t.z), target) < 0.1
        assert np.linalg.norm(np.array([t.x, t.y, t.z]) - truth) < 0.05, (t, truth)
        ned = c.get_telemetry(frame_id="ned")  # the node's frame: NED = (y, x, -z) of aruco_map
        assert np.allclose([ned.x, ned.y, ned.z], [t.y, t.x, -t.z], atol=0.05)
        c.set_position(x=target[0], y=target[1] + 0.5, z=1.2)
        c.wait(3.0)
        t = c.get_telemetry()
        assert math.dist((t.x, t.y, t.z), (target[0], target[1] + 0.5, 1.2)) < 0.1
        # navigate_target: forward (x) from the last target, at the heading (PX4's sitl faces north =
        # the map's +y); only the new target is checked, the landing below cuts the move short
        c.navigate(x=0.4, frame_id="navigate_target")
        assert np.allclose(ned_to_map(c.reference.target()), (target[0], target[1] + 0.9, 1.2), atol=0.05)
        # yaw, in the Clover's words: 0 faces the map's x axis (the sitl took off facing +y, pi/2)
        assert abs(c.get_telemetry().yaw - math.pi / 2) < 0.1
        t = c.navigate_wait(target[0], target[1], 1.2, speed=0.6, yaw=0.0)
        c.wait(6.0)  # the simulated PX4 slews a quarter turn in ~2 s and settles its 10 deg overshoot in ~6
        t = c.get_telemetry()
        assert abs(t.yaw) < 0.05 and math.dist((t.x, t.y, t.z), (target[0], target[1], 1.2)) < 0.1, t
        c.set_position(0.0, 0.0, 0.0, frame_id="body", yaw=math.pi / 2)  # here, a quarter turn left
        c.wait(6.0)
        t = c.get_telemetry()
        assert abs(t.yaw - math.pi / 2) < 0.05, t
        with pytest.raises(UserError, match="yaw"):
            c.navigate(target[0], target[1], 1.2, yaw=math.inf)
        result = c.land()
        assert result.state == "DONE" and result.exit_code == 0
        t = c.get_telemetry()
        assert not t.armed and c.sim_truth()[2] < 0.05
    finally:
        c.close()
    cols = read_log(log)
    assert "FLY -> LANDING: land() asked; PX4 lands" in cols["event"]
    assert cols["state"][-1] == "DONE" and cols["armed"][-1] == "0"


CTRL_C_SCRIPT = textwrap.dedent("""
    import sys
    from clover_stsmc.api import Clover
    c = Clover(sitl=True, speed={speed}, log_path=sys.argv[1])
    c.navigate(z=1.0, frame_id="body", auto_arm=True)
    c.navigate(x=0.5, y=0.0, z=1.0)
    print("flying", flush=True)
    c.wait(120.0)  # Ctrl-C comes in here; no `with`: the landing is waited for at exit
    print("never here", flush=True)
""")


def test_ctrl_c_in_a_script_lands_and_disarms(tmp_path):
    log = tmp_path / "ctrlc.csv"
    script = tmp_path / "script.py"
    script.write_text(CTRL_C_SCRIPT.format(speed=SPEED))
    proc = subprocess.Popen([sys.executable, str(script), str(log)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        assert proc.stdout.readline().strip() == "flying", proc.stderr.read()
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert "never here" not in out
    assert "KeyboardInterrupt" in err  # the script stops as Python scripts do on Ctrl-C ...
    cols = read_log(log)  # ... and the node landed the vehicle before the process went
    assert "FLY -> LANDING: interrupted: landing" in cols["event"]
    assert cols["state"][-1] == "DONE" and cols["armed"][-1] == "0"
    assert float(cols["meas_z_m"][[k for k, v in enumerate(cols["meas_z_m"]) if v][-1]]) > -0.1


@pytest.mark.parametrize("example, expect", [
    ("flight.py", "landed: landed and disarmed"),
    ("flight_marker.py", "landed at x="),
])
def test_examples_fly_the_sitl(tmp_path, example, expect):
    log = tmp_path / "ex.csv"
    proc = subprocess.run([sys.executable, str(ROOT / "examples" / example), "--sitl", "--speed", SPEED,
                           "--log", str(log)], capture_output=True, text=True, timeout=240, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    assert expect in proc.stdout
    cols = read_log(log)
    assert cols["state"][-1] == "DONE" and cols["armed"][-1] == "0"
    if example == "flight.py":  # four corners of the 1 m square from the take-off point, each within 0.2 m
        def xyz(prefix):  # on the dirty default PX4's estimate starts some 0.1-0.3 m off the truth
            return [tuple(map(float, ln.split("x=")[1].split("(")[0].replace("y=", "").replace("z=", "").split()))
                    for ln in proc.stdout.splitlines() if ln.startswith(prefix)]
        (x0, y0, _), corners = xyz("took off:")[0], xyz("corner:")
        assert len(corners) == 4
        for (x, y, _), (cx, cy) in zip(corners, ((1, 0), (1, 1), (0, 1), (0, 0))):
            assert math.hypot(x - x0 - cx, y - y0 - cy) < 0.21
    else:  # over marker 91 of the shipped map, at (1, 0), then PX4's AUTO.LAND there
        def xy(prefix):
            line = [ln for ln in proc.stdout.splitlines() if ln.startswith(prefix)][0]
            return [float(v.split("=")[1].rstrip(":")) for v in line.split() if v[:2] in ("x=", "y=")]
        x, y = xy("over marker")
        assert math.hypot(x - 1.0, y - 0.0) < 0.2  # the node's navigate_wait: 0.10-0.12 m measured
        # PX4 lands on its own estimate, which on the dirty default wanders 0.15 m (std, 5 s) while
        # it descends and sits on the ground: 0.15-0.25 m from the marker measured, read after the disarm.
        x, y = xy("landed at")
        assert math.hypot(x - 1.0, y - 0.0) < 0.45


def test_example_bad_marker_is_one_line_exit_2():
    proc = subprocess.run([sys.executable, str(ROOT / "examples" / "flight_marker.py"), "--marker-id", "999"],
                          capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "marker 999 is not in cmit" in proc.stderr


def _true_height_range_m(estimator: str, seed: int, tmp_path) -> tuple:
    """A 30 s hover 1 m up on the simulated PX4 (lockstep, sih airframe) with PX4's estimate from
    `estimator`: the true height's (min, max) while the node flew."""
    from dataclasses import replace

    from clover_stsmc.config import Config, NodeConfig
    from clover_stsmc.node.mission import Mission
    from clover_stsmc.node.run import lockstep
    from sitl.estimator import MODELS
    from sitl.scenario import DRY_RUN

    truth = []
    r = lockstep(Config(node=NodeConfig(pose="mavlink")), Mission("hover", altitude_m=1.0, duration_s=30.0),
                 tmp_path / f"{estimator}-{seed}.csv", "stsmc", quiet=True,
                 scenario=replace(DRY_RUN, seed=seed, estimator=MODELS[estimator]),
                 on_step=lambda srv: truth.append((srv.t_s, -float(srv.v.pos_ned_m[0, 2]))))
    cols = read_log(r.log_path)
    fly_t = [float(t) for t, s in zip(cols["t_s"], cols["state"]) if s == "FLY"]
    h = [z for t, z in truth if fly_t[0] + 1.0 < t < fly_t[-1]]
    return min(h), max(h)


def test_the_api_sitl_flies_a_clovers_height_source(tmp_path):
    """Clover(sitl=True)'s PX4 estimate is a Clover's (optical flow and rangefinder), not the dry
    run's baro-based px4-sih: a script's 1 m hover stays 1 m up. CI once lost examples/flight.py to
    px4-sih's 0.8 m vertical error ("PX4 disarmed the vehicle": it had touched down); on px4-sih
    seed 0 touches down (true height 0.0 m) and seed 2 comes within 8 cm of the ground, on the
    Clover's estimate the height stays within 0.88-1.13 m."""
    import clover_stsmc.api as API

    assert API.SITL_ESTIMATOR == "optical-flow"
    for seed in (0, 2):
        lo, hi = _true_height_range_m(API.SITL_ESTIMATOR, seed, tmp_path)
        assert 0.8 < lo and hi < 1.2, (seed, lo, hi)
    lo, _ = _true_height_range_m("px4-sih", 2, tmp_path)  # the estimate the dry run flies
    assert lo < 0.2


def test_telemetry_and_navigate_wait_report_px4s_own_position(tmp_path):
    """On the dirty estimate (px4-sih: EKF2's position and a velocity off its derivative), what a
    script reads is PX4's own LOCAL_POSITION_NED: get_telemetry(frame_id='ned') against the last
    message PX4 sent, sampled through a flight, and navigate_wait returns within its tolerance of the
    target on PX4's position, not on a filtered one."""
    c = Clover(sitl=True, speed=float(SPEED), log_path=tmp_path / "api.csv", sitl_estimator="px4-sih")
    gaps, arrivals = [], []
    try:
        c.navigate_wait(z=1.0, frame_id="body", auto_arm=True)
        start = c.get_telemetry(frame_id="ned")
        for dx, dy in ((1.0, 0.0), (1.0, 1.0), (0.0, 1.0), (0.0, 0.0)):
            target = np.array([start.x + dx, start.y + dy, start.z])
            c.navigate(x=target[0], y=target[1], z=target[2], speed=0.5, frame_id="ned")
            t_end = time.monotonic() + 60.0
            while time.monotonic() < t_end:
                t = c.get_telemetry(frame_id="ned")
                gaps.append(math.dist((t.x, t.y, t.z), c.link.tel.local_pos_ned_m))
                if math.dist((t.x, t.y, t.z), target) < 0.2:
                    break
                time.sleep(0.05)
            c.navigate_wait(x=target[0], y=target[1], z=target[2], speed=0.5, frame_id="ned", tolerance=0.1)
            arrivals.append(math.dist(c.link.tel.local_pos_ned_m, target))
        c.land()
    finally:
        c.close()
    gaps = np.array(gaps)
    print(f"reported - PX4 median {100 * np.median(gaps):.2f} cm, p95 {100 * np.percentile(gaps, 95):.2f} cm, "
          f"max {100 * gaps.max():.2f} cm over {gaps.size} samples; navigate_wait returned "
          f"{', '.join(f'{100 * a:.1f}' for a in arrivals)} cm from the targets on PX4's position")
    assert gaps.size > 50
    # the only gap is a message PX4 sent after the node's last tick: one message's motion (0.5 m/s
    # over PX4's 30 Hz: 1.7 cm); a filtered position would sit centimetres off on every sample
    assert np.median(gaps) < 0.005 and np.percentile(gaps, 95) < 0.025
    assert max(arrivals) < 0.1 + 0.02


# ---------------------------------------------------------------- before take-off, on a given PX4
def _heartbeat_every(srv, seconds: float):
    """PX4 beats that slowly from now on, beating once at once (what SET_MESSAGE_INTERVAL does; the
    simulator refuses it for HEARTBEAT, message id 0, so its rate is set on the server)."""
    srv.rates["HEARTBEAT"] = 1.0 / seconds
    srv.next_due["HEARTBEAT"] = srv.t_s


def test_telemetry_before_take_off_reports_the_mode_px4_beats():
    """The pose (PX4's LOCAL_POSITION_NED, 30 a second) comes before the first HEARTBEAT (here one
    in 3 s, PX4's is 1 a second): the telemetry waits for it, and says PX4's mode and armed state."""
    with px4_for_the_node() as (srv, port):
        _heartbeat_every(srv, 3.0)
        time.sleep(0.1)  # the beat SET_MESSAGE_INTERVAL gives at once went to nobody
        c = Clover(connection=f"udpin:127.0.0.1:{port}", target_system=1)
        try:
            t = c.get_telemetry()
            assert t.mode == srv.ap.mode != "UNKNOWN", (t.mode, srv.ap.mode)
            assert t.armed is False and t.state == "IDLE"
        finally:
            c.close()


def test_target_system_picks_the_px4_to_fly():
    with px4_for_the_node(system_id=7) as (srv, port):
        c = Clover(connection=f"udpin:127.0.0.1:{port}", target_system=7)
        try:
            assert c.cfg.node.target_system == 7 and c.link.target_system == 7  # before any message
            t = c.get_telemetry()
            assert t.mode == srv.ap.mode and c.link.target_system == 7
        finally:
            c.close()
    for bad in (0, 256, "7", 7.0, True):
        with pytest.raises(UserError, match="target_system"):
            Clover(connection="udpin:127.0.0.1:14540", target_system=bad)


STARTUP_SCRIPT = textwrap.dedent("""
    import sys, time
    t0 = time.monotonic()
    from clover_stsmc.api import Clover
    c = Clover(connection=sys.argv[1])
    print(f"{time.monotonic() - t0:.2f}", flush=True)
    c.close()
""")


def test_clover_says_in_one_line_while_it_compiles(tmp_path):
    """Clover() on an empty kernel cache compiles the node's kernels (tens of seconds): a script
    has no log handler, so the one line goes to stderr; on the cache it says nothing."""
    import os

    from clover_stsmc.node.run import free_udp_port

    script = tmp_path / "start.py"
    script.write_text(STARTUP_SCRIPT)
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba"), "PYTHONPATH": str(ROOT)}
    runs = []
    for _ in range(2):
        r = subprocess.run([sys.executable, str(script), f"udpin:127.0.0.1:{free_udp_port()}"], capture_output=True,
                           text=True, env=env, timeout=600, cwd=tmp_path)
        assert r.returncode == 0, r.stderr[-2000:]
        runs.append((float(r.stdout.split()[-1]), r.stderr.strip().splitlines()))
    (cold_s, cold_err), (warm_s, warm_err) = runs
    said = [x for x in cold_err if "compiling the flight kernels" in x]
    assert len(said) == 1 and "clover-stsmc warm-up" in said[0], cold_err
    assert not [x for x in warm_err if "compiling" in x], warm_err
    assert warm_s < cold_s, runs
