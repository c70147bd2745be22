"""The estimator's CPU per frame back to back vs at the camera's cadence (docs/notes/cpu-budget.md, "CPU budget").

    python scripts/bench_vision_cadence.py [--frames 200] [--height-m 2.0 3.4] [--fps 40] [--blocks 4] [--full-dictionary]
        [--idle-spinners]

Renders a tracking path over the shipped `cmit` map (320x240, climbing from the first to the second
height, as the CPU bench's helix does), then runs the same frames through one PoseEstimator
(detect + pose, tracking) in alternating blocks: back to back (as `bench_vision.py` times it) and
one frame per camera period with the thread asleep in between (as the node's pose worker runs).
Timed in this thread's CPU seconds (time.thread_time), so a sleep costs nothing; what differs is
what the same work costs after 20-odd ms in which other threads and processes ran on the core.
Each block's time is also split into detection (PoseEstimator.detect) and the rest (the pose).
The tracking detector holds the map's codes only, as in a flight (ArucoPose sets it);
--full-dictionary keeps the map's whole dictionary (as the camera page does). --idle-spinners keeps
every CPU busy at SCHED_IDLE priority (bench_cpu.py's diagnostic: no vCPU halts between frames).
"""

from __future__ import annotations

import argparse
import math
import time

import cv2
import numpy as np

from clover_stsmc.node.run import map_centre_ned
from clover_stsmc.vision.camera import clover_camera
from clover_stsmc.vision.estimator import PoseEstimator
from clover_stsmc.vision.maps import load_map, rot_zyx
from sitl.camera import SyntheticCamera

from bench_cpu import start_spinners  # noqa: E402 (scripts/ is the script's own folder on sys.path)


def run_block(est: PoseEstimator, path, t0_s: float, period_s: float, paced: bool) -> tuple:
    """Thread CPU seconds per frame over the path, and of it in detection; `paced`: one frame per
    period_s of wall time."""
    est.last = None
    cpu = 0.0
    detect_s = [0.0]
    detect = est.detect

    def timed_detect(*a):
        c = time.thread_time()
        out = detect(*a)
        detect_s[0] += time.thread_time() - c
        return out

    est.detect = timed_detect
    next_wall = time.monotonic()
    for k, f in enumerate(path):
        if paced:
            next_wall += period_s
        c0 = time.thread_time()
        est.estimate(f, t0_s + k * period_s)
        cpu += time.thread_time() - c0
        if paced:
            time.sleep(max(0.0, next_wall - time.monotonic()))
    del est.detect
    return cpu / len(path), detect_s[0] / len(path)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--height-m", type=float, nargs=2, default=[2.0, 3.4])
    ap.add_argument("--fps", type=float, default=40.0)
    ap.add_argument("--blocks", type=int, default=4, help="pairs of blocks (back to back, paced), alternated")
    ap.add_argument("--full-dictionary", action="store_true",
                    help="the tracking detector with the map's whole dictionary (the camera page's), not its codes only")
    ap.add_argument("--idle-spinners", action="store_true",
                    help="a SCHED_IDLE busy loop on every CPU meanwhile, so no vCPU halts (a diagnostic)")
    args = ap.parse_args()
    spinners = start_spinners() if args.idle_spinners else []
    try:
        _bench(args)
    finally:
        for p in spinners:
            p.kill()
            p.wait()


def _bench(args):
    cv2.setNumThreads(1)  # as the node's pose worker
    m = load_map("cmit")
    cam = clover_camera(320, 240)
    sc = SyntheticCamera(m, cam)
    c = map_centre_ned("cmit")
    h0, h1 = args.height_m
    path = []
    for k in range(args.frames):
        a = 0.5 * k / args.fps  # the helix: 1 m radius, 0.5 rad/s
        h = h0 + (h1 - h0) * k / max(1, args.frames - 1)
        path.append(sc.render([c[0] + math.cos(a), c[1] + math.sin(a), -h], rot_zyx(a, 0.03, -0.02)))
    est = PoseEstimator(m, cam)
    est.track_map_ids_only = not args.full_dictionary  # as a flight's pose source (ArucoPose) sets it
    period_s = 1.0 / args.fps
    rows = {"back to back": [], "paced": []}
    for b in range(args.blocks):
        for name, paced in (("back to back", False), ("paced", True)):
            rows[name].append(run_block(est, path, b * 1000.0 + (500.0 if paced else 0.0), period_s, paced))
    print(f"{args.frames} frames, {h0:g}-{h1:g} m, {est.stats.poses} poses of {est.stats.frames}; "
          f"ms of thread CPU per frame, blocks alternated:")
    for name, v in rows.items():
        tot = [x[0] for x in v]
        det = [x[1] for x in v]
        print(f"  {name:<13} " + " ".join(f"{x * 1e3:.2f}" for x in tot) + f"   median {np.median(tot) * 1e3:.2f}"
              f"   (detection {np.median(det) * 1e3:.2f}, the rest {np.median(np.subtract(tot, det)) * 1e3:.2f})")


if __name__ == "__main__":
    from clover_stsmc import _jit

    _jit.configure()
    main()
