"""The node's CPU cost per flight second (docs/notes/cpu-budget.md, "CPU budget").

    python scripts/bench_cpu.py [--pose sitl aruco] [--setup dry] [--runs 2] [--duration-s 30]

Flies `clover-stsmc fly` against the simulated PX4 and counts the NODE process only: utime + stime
from /proc/PID/stat, read when the node logs its transition into FLY and out of it, divided by
the flight seconds between those two transitions' stamps. The simulator (and its camera) is
another process and is not counted.

Setups:
  dry   `fly --sitl`: the node starts the simulator as its child process and flies on the
        simulator's clock; the node process also runs the dry run's clock listener (a datagram
        per physics step, 250 Hz) and, with the camera, a ground-truth recorder (50 Hz).
  wall  `clover-stsmc sitl` started here as a process of its own and `fly --connection ...` on the
        wall clock against it: what a real flight's node runs (no clock, no truth). The pose
        without a camera is then PX4's LOCAL_POSITION_NED (`--pose mavlink`, the simulator's truth
        at 30 Hz), as with motion capture.

The runs alternate between the pose sources (a loaded machine drifts; compare within one run).
Per tick = CPU s / FLY ticks. Per frame = what the camera run costs above the no-camera runs' per
tick cost (mean of this invocation's no-camera runs of the same setup and tree), over the poses it
accepted. "main thr" is the node's main thread alone (/proc/PID/task/PID/stat: the control loop and
the link), "others" the rest of the process (with the camera: the pose worker, mostly), and
"others/pose" that per accepted pose. Each command is printed before it runs.

`--idle-spinners`: a busy loop at SCHED_IDLE priority on every CPU while the runs fly. It runs
only when nothing else would, so it takes no time from the node or the simulator, but no vCPU
halts: on a VM whose idle vCPUs lose their caches (docs/notes/cpu-budget.md, "The cold tick") it shows what
the node costs on a machine whose idle cores keep them. A diagnostic, not a way to fly.

`--tree A B`: run the code of source folders A and B (copies of the repository, e.g. before and
after a change) alternately, each run importing clover_stsmc and sitl from its folder.
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from clover_stsmc.node.log import read_log  # noqa: E402
from clover_stsmc.node.run import UdpPorts, free_tcp_port, map_centre_ned  # noqa: E402

SIM_PINNED = ["--estimator", "truth", "--airframe", "clover4"]  # the same simulator whatever the defaults
TRANSITION = re.compile(r"\[\s*([-\d.]+) s\] (\w+) -> (\w+):")
CLK_TCK = os.sysconf("SC_CLK_TCK")


def _stat_cpu_s(path: str) -> float:
    with open(path) as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def cpu_s(pid: int) -> float:
    """utime + stime of the process itself (its threads; not its children)."""
    return _stat_cpu_s(f"/proc/{pid}/stat")


def main_thread_cpu_s(pid: int) -> float:
    """utime + stime of the process's main thread alone (the node's control loop and link)."""
    try:
        return _stat_cpu_s(f"/proc/{pid}/task/{pid}/stat")
    except OSError:
        return float("nan")


TREE: str | None = None  # --tree: the source folder the runs import clover_stsmc and sitl from


def cli() -> list[str]:
    if TREE is not None:
        return [sys.executable, "-c", "import sys; sys.path.insert(0, sys.argv.pop(1)); "
                "from clover_stsmc.cli import main; sys.exit(main())", TREE]
    exe = Path(sys.executable).with_name("clover-stsmc")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "clover_stsmc"]


def say(cmd: list[str]):
    print("$ " + shlex.join(cmd), flush=True)


def fly_args(args, log_path: Path) -> list[str]:
    return ["--trajectory", args.trajectory, "--duration-s", str(args.duration_s), "--rate-hz", str(args.rate_hz),
            "--log", str(log_path)]


def run_one(args, setup: str, pose: str, tmp: Path, k: int, tree: str | None = None) -> dict:
    global TREE
    TREE = tree
    log_path = tmp / f"{setup}-{pose}-{k}-{Path(tree or 'main').name}.csv"
    sim = None
    if setup == "dry":
        cmd = cli() + ["fly", "--sitl", "--pose", pose] + SIM_PINNED + fly_args(args, log_path)
    else:
        ports = UdpPorts(2)
        node_port, sim_port = ports.ports
        sim_cmd = cli() + ["sitl", "--bind", f"127.0.0.1:{sim_port}", "--remote", f"127.0.0.1:{node_port}"] + SIM_PINNED
        node_pose = "mavlink" if pose == "sitl" else pose
        cmd = cli() + ["fly", "--connection", f"udpin:127.0.0.1:{node_port}", "--pose", node_pose]
        if pose == "aruco":
            cam_port = free_tcp_port()
            n, e = map_centre_ned("cmit")
            sim_cmd += ["--map", "cmit", "--camera-port", str(cam_port), "--spawn-ned", f"{n:g},{e:g}"]
            cmd += ["--map", "cmit", "--camera", f"sitl:127.0.0.1:{cam_port}"]
        cmd += fly_args(args, log_path)
        ports.release()
        say(sim_cmd)
        sim = subprocess.Popen(sim_cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    say(cmd)
    out = open(log_path.with_suffix(".out"), "w+")
    proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.PIPE, text=True, bufsize=1)
    t_in = t_out = c_in = c_out = None
    said = []
    try:
        for line in proc.stderr:
            said.append(line)
            m = TRANSITION.search(line)
            if not m:
                continue
            t, old, new = float(m.group(1)), m.group(2), m.group(3)
            if new == "FLY":
                c_in, m_in, t_in = cpu_s(proc.pid), main_thread_cpu_s(proc.pid), t
            elif old == "FLY":
                c_out, m_out, t_out = cpu_s(proc.pid), main_thread_cpu_s(proc.pid), t
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
        if sim is not None:
            sim.terminate()
            sim.wait(timeout=10)
    if c_in is None or c_out is None:
        out.seek(0)
        raise SystemExit(f"{shlex.join(cmd)}: no FLY phase (exit {proc.returncode}); it said:\n{''.join(said)}{out.read()}")
    log = read_log(log_path)
    fly = [i for i, s in enumerate(log["state"]) if s == "FLY"]
    poses = sum(1 for i in fly if log["meas_x_m"][i] != "")
    flight_s = t_out - t_in
    cpu = c_out - c_in
    return {"tree": Path(tree).name if tree else "", "setup": setup, "pose": pose, "run": k, "flight_s": flight_s, "cpu_s": cpu, "ticks": len(fly),
            "loop_per_s": (m_out - m_in) / flight_s, "poses": poses, "rate_hz": len(fly) / flight_s, "cpu_per_s": cpu / flight_s,
            "per_tick_ms": cpu / len(fly) * 1e3, "exit": proc.returncode}


SPINNER = ("import os, sys\n"
           "os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))\n"
           "os.sched_setaffinity(0, {int(sys.argv[1])})\n"
           "while True:\n    pass\n")


def start_spinners() -> list:
    """One SCHED_IDLE busy loop pinned to each CPU this process may use (see --idle-spinners)."""
    procs = []
    for cpu in sorted(os.sched_getaffinity(0)):
        cmd = [sys.executable, "-c", SPINNER, str(cpu)]
        say(cmd)
        procs.append(subprocess.Popen(cmd))
    return procs


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pose", nargs="+", default=["sitl", "aruco"], choices=["sitl", "aruco"],
                    help="sitl: no camera (wall setup: --pose mavlink); aruco: the synthetic camera at 40 fps")
    ap.add_argument("--setup", nargs="+", default=["dry"], choices=["dry", "wall"])
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--trajectory", default="helix")
    ap.add_argument("--duration-s", type=float, default=30.0)
    ap.add_argument("--rate-hz", type=float, default=100.0)
    ap.add_argument("--tree", nargs="+", default=[None],
                    help="source folders to run (A/B of two versions, alternated run by run); default: the "
                         "installed clover-stsmc")
    ap.add_argument("--idle-spinners", action="store_true",
                    help="a SCHED_IDLE busy loop on every CPU during the runs, so no vCPU halts (a diagnostic)")
    args = ap.parse_args()
    rows = []
    spinners = start_spinners() if args.idle_spinners else []
    try:
        _runs(args, rows)
    finally:
        for p in spinners:
            p.kill()
            p.wait()
    _report(rows)


def _runs(args, rows: list):
    with tempfile.TemporaryDirectory() as d:
        for k in range(1, args.runs + 1):
            for setup in args.setup:
                for pose in args.pose:
                    for tree in args.tree:
                        r = run_one(args, setup, pose, Path(d), k, tree)
                        print(f"  {r['tree']} {setup} {pose} run {k}: {r['cpu_per_s']:.3f} CPU s per flight s, "
                              f"{r['rate_hz']:.1f} Hz, exit {r['exit']}", flush=True)
                        rows.append(r)


def _report(rows: list):
    load = os.getloadavg()
    print(f"\nload average at the end: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; {os.cpu_count()} CPUs")
    print(f"{'tree':<8} {'setup':<6} {'pose source':<12} {'run':>3} {'flight s':>8} {'loop rate':>9} {'CPU s/flight s':>14} "
          f"{'main thr':>8} {'others':>7} {'per tick':>9} {'poses/s':>7} {'per frame':>10} {'others/pose':>11}")
    for r in rows:
        base = [b["per_tick_ms"] for b in rows if b["setup"] == r["setup"] and b["pose"] == "sitl"
                and b["tree"] == r["tree"]]
        frame = ""
        if r["pose"] == "aruco" and base and r["poses"]:
            above_ms = r["cpu_s"] * 1e3 - sum(base) / len(base) * r["ticks"]
            frame = f"{above_ms / r['poses']:.2f} ms"
        pose = "mavlink" if r["setup"] == "wall" and r["pose"] == "sitl" else r["pose"]
        others = r["cpu_per_s"] - r["loop_per_s"]  # the pose worker (and any capture thread), mostly
        per_pose = f"{others * r['flight_s'] / r['poses'] * 1e3:.2f} ms" if r["pose"] == "aruco" and r["poses"] else ""
        print(f"{r['tree']:<8} {r['setup']:<6} {pose:<12} {r['run']:>3} {r['flight_s']:8.1f} {r['rate_hz']:7.1f}Hz "
              f"{r['cpu_per_s']:14.3f} {r['loop_per_s']:8.3f} {others:7.3f} {r['per_tick_ms']:6.2f} ms "
              f"{r['poses'] / r['flight_s']:7.1f} {frame:>10} {per_pose:>11}")


if __name__ == "__main__":
    main()
