"""The node as users run it: real processes, real time, real UDP on 127.0.0.1."""

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time

from clover_stsmc.node.log import read_log
from tests.fault_matrix import record
from clover_stsmc.node.run import UdpPorts, sitl_command

NODE = [sys.executable, "-m", "clover_stsmc", "fly"]


def wait_log_state(path, state, proc, timeout=60):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else "node exited"
        if path.exists():
            cols = read_log(path)
            if state in cols.get("state", []):
                return True
        time.sleep(0.2)
    return False


def test_dry_run_sigint_mid_flight_lands_then_exits_0(tmp_path):
    log = tmp_path / "f.csv"
    proc = subprocess.Popen(NODE + ["--sitl", "--trajectory", "hover", "--altitude-m", "1", "--duration-s", "60",
                                    "--log", str(log)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert wait_log_state(log, "FLY", proc), "never reached FLY"
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "FLY -> LANDING: interrupted" in err and "LANDED_WAIT -> DONE" in err
    assert "Traceback" not in err
    cols = read_log(log)
    assert cols["state"][-1] == "DONE" and cols["armed"][-1] == "0"


def test_sigterm_to_the_process_group_lands_a_dry_run(tmp_path):
    """As a launcher, systemd or `timeout -s TERM` stops it: the signal goes to the whole process
    group, the node's simulator included, and the node must still land."""
    import shutil

    log = tmp_path / "f.csv"
    launcher = ["timeout", "-s", "TERM", "600"] if shutil.which("timeout") else []
    proc = subprocess.Popen(launcher + NODE + ["--sitl", "--trajectory", "hover", "--altitude-m", "1",
                                               "--duration-s", "60", "--log", str(log)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        assert wait_log_state(log, "FLY", proc), "never reached FLY"
        os.killpg(proc.pid, signal.SIGTERM)  # what timeout does when it fires, to its whole group
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert "FLY -> LANDING: interrupted" in err and "LANDED_WAIT -> DONE" in err, err[-2000:]
    assert "LINK_LOST" not in err and "Traceback" not in err
    cols = read_log(log)
    assert cols["state"][-1] == "DONE" and cols["armed"][-1] == "0"
    summary = json.loads((tmp_path / "f.summary.json").read_text())
    assert summary["exit_code"] == 0 and summary["state"] == "DONE"


def test_node_killed_in_flight_px4_failsafe_lands_it(tmp_path):
    ports = UdpPorts(2)
    node_port, truth_port = ports.ports
    ports.release()
    truth = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    truth.bind(("127.0.0.1", truth_port))
    truth.settimeout(0.5)
    sim = subprocess.Popen([sys.executable, "-m", "sitl", "--bind", "127.0.0.1:0", "--remote",
                            f"127.0.0.1:{node_port}", "--truth-port", str(truth_port)],
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    node = subprocess.Popen(NODE + ["--connection", f"udpin:127.0.0.1:{node_port}", "--pose", "mavlink",
                                    "--trajectory", "hover", "--altitude-m", "1", "--duration-s", "60",
                                    "--log", str(tmp_path / "f.csv"), "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)

    def latest():
        rec = None
        while True:
            try:
                rec = json.loads(truth.recv(65535))
            except (socket.timeout, BlockingIOError):
                return rec
            truth.settimeout(0.0)

    try:
        deadline = time.monotonic() + 60
        rec = None
        while time.monotonic() < deadline:
            truth.settimeout(0.5)
            rec = latest() or rec
            if rec and rec["mode"] == "OFFBOARD" and rec["pos_ned_m"][2] < -0.9:
                break
        assert rec and rec["pos_ned_m"][2] < -0.9, "never got airborne"
        node.send_signal(signal.SIGKILL)
        t_kill = rec["t_s"]
        modes = []
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            truth.settimeout(0.5)
            rec = latest() or rec
            modes.append((rec["t_s"], rec["mode"]))
            if not rec["armed"]:
                break
        landed = not rec["armed"] and abs(rec["pos_ned_m"][2]) < 0.02
        t_land = min((t for t, m in modes if m == "AUTO.LAND"), default=math.inf)
        ok = landed and 0.8 < t_land - t_kill < 1.8  # COM_OF_LOSS_T = 1 s
        assert record("SIGKILL of the node in flight", "PX4's offboard-loss failsafe lands it",
                      f"AUTO.LAND {t_land - t_kill:.2f} s after the kill; landed {landed}", ok), rec
    finally:
        for p in (node, sim):
            if p.poll() is None:
                p.kill()
        truth.close()


def test_dry_run_on_the_camera_flies_and_lands(tmp_path):
    # The whole product path as the README's main command runs it: a separate simulator process
    # rendering the map, frames over TCP, MAVLink over UDP, here twice as fast as real time, and
    # as on a fresh install: an empty numba cache, so every kernel compiles in these processes (a
    # kernel first compiled mid-flight once stalled the simulator past the link timeout). The first
    # run says it compiles; the node waits for the simulator to be running, however long a compile
    # takes (the timeout below only guards against a hang), and the simulator counts the kernels
    # that compiled after it started: none. The node runs on the simulator's clock, so a busy CI machine
    # makes this slower, not worse: on this 2-core machine with two busy loops beside it,
    # 2.0-2.3 cm (on a wall clock it was 3.8-37 cm).
    log = tmp_path / "f.csv"
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba-cache"))
    out = subprocess.run(NODE + ["--sitl", "--pose", "aruco", "--speed", "2", "--trajectory", "hover",
                                 "--altitude-m", "1.5", "--duration-s", "2", "--log", str(log), "--quiet"],
                         capture_output=True, text=True, timeout=1800, env=env)
    said = out.stdout + out.stderr
    assert out.returncode == 0, said
    assert "flight: DONE" in out.stdout and "true position" in out.stdout, said
    assert "compiling" in out.stderr and "kernels ready" in out.stderr, said  # said before, not during, the flight
    assert "in flight" not in out.stderr, said
    true_rms_cm = float(out.stdout.split("true position: RMS ")[1].split(" cm")[0])
    assert true_rms_cm < 4.0, said


def test_the_dry_run_starts_its_own_sitl_even_beside_a_stale_one(tmp_path):
    # `python -m sitl` looks in the current folder first: run from a folder holding another
    # version's sitl/ (an old checkout), it would start that one.
    stale = tmp_path / "sitl"
    stale.mkdir()
    (stale / "__init__.py").write_text("")
    (stale / "__main__.py").write_text("import sys\nprint('stale sitl', file=sys.stderr)\nsys.exit(2)\n")
    plain = subprocess.run([sys.executable, "-m", "sitl", "--help"], cwd=tmp_path, capture_output=True,
                           text=True, timeout=60)
    assert "stale sitl" in plain.stderr  # the hazard is real
    ours = subprocess.run(sitl_command() + ["--help"], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert ours.returncode == 0 and "--clock-port" in ours.stdout, ours.stderr


def test_a_node_on_the_clock_of_a_simulator_started_by_hand(tmp_path):
    # Two terminals: `clover-stsmc sitl --clock-port P` and `clover-stsmc fly --sim-clock P`. The
    # simulator is frozen (SIGSTOP) for half a second in flight, as a busy machine would stall it:
    # on its clock the node waits with it, so no pose ever looks older than a few ticks (on the
    # wall clock the pose would age the whole half second while the vehicle stood still).
    ports = UdpPorts(2)
    node_port, clock_port = ports.ports
    ports.release()
    sim = subprocess.Popen(sitl_command() + ["--bind", "127.0.0.1:0", "--remote", f"127.0.0.1:{node_port}",
                                             "--clock-port", str(clock_port)],
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    log = tmp_path / "f.csv"
    node = subprocess.Popen(NODE + ["--connection", f"udpin:127.0.0.1:{node_port}", "--pose", "mavlink",
                                    "--sim-clock", str(clock_port), "--trajectory", "hover", "--altitude-m", "1",
                                    "--duration-s", "3", "--log", str(log), "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert wait_log_state(log, "FLY", node, timeout=90)
        time.sleep(0.5)
        sim.send_signal(signal.SIGSTOP)
        time.sleep(0.5)
        sim.send_signal(signal.SIGCONT)
        out, err = node.communicate(timeout=90)
    finally:
        for p in (node, sim):
            if p.poll() is None:
                p.kill()
    assert node.returncode == 0, out + err
    cols = read_log(log)
    ages = [float(a) for a, s in zip(cols["pose_age_s"], cols["state"]) if s == "FLY"]
    assert len(ages) > 250 and max(ages) < 0.15, max(ages)
    # And the flag is refused where it makes no sense, in one line.
    r = subprocess.run(NODE + ["--sitl", "--sim-clock", str(clock_port)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "--sim-clock" in r.stderr


KERNELS_FIRST_CALLED_LATE = '''
import json, sys
from numba.core.registry import CPUDispatcher
from clover_stsmc.node import flight


def overloads():
    out = {}
    for name, mod in list(sys.modules.items()):
        if name.split(".")[0] in ("clover_stsmc", "sitl"):
            for obj in list(vars(mod).values()):
                if isinstance(obj, CPUDispatcher):
                    out[obj.py_func.__module__ + "." + obj.py_func.__qualname__] = len(obj.overloads)
    return out


ready = {}
warm_up = flight.Node._warm_up
def recording_warm_up(self):
    warm_up(self)
    ready.update(overloads())
flight.Node._warm_up = recording_warm_up
from clover_stsmc.cli import main
rc = main(sys.argv[1:])
print(json.dumps({"rc": rc, "late": sorted(k for k, n in overloads().items() if n > ready.get(k, 0))}))
'''


def test_no_kernel_is_first_called_in_flight(tmp_path):
    # A kernel's first call in a process compiles it (cold: 60-190 ms each here, more on a Pi) or
    # loads it from the cache (~150 ms): in a control tick that stops the setpoint stream, and
    # PX4 fails safe after COM_OF_LOSS_T = 1 s. The hover-thrust estimator once did at take-off.
    # So: fly (lockstep, node and simulator in this process) and list every kernel that gained a
    # compiled version after the node's warm-up, on each path a flight takes.
    script = tmp_path / "probe.py"
    script.write_text(KERNELS_FIRST_CALLED_LATE)
    for extra in (["--pose", "sitl"], ["--controller", "pid"], ["--pose", "aruco"]):
        r = subprocess.run([sys.executable, str(script), "fly", "--sitl", "--speed", "max", "--trajectory", "hover",
                            "--duration-s", "2", "--log", str(tmp_path / "f.csv"), "--quiet", *extra],
                           capture_output=True, text=True, timeout=300, cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        res = json.loads(r.stdout.strip().splitlines()[-1])
        assert res["rc"] == 0 and res["late"] == [], (extra, res)
