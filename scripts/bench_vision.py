"""Frames per second of detect + pose (one core), on frames rendered over the 10x10 map at 1.5 m.

    python scripts/bench_vision.py [--frames 60] [--repeat 5]

Prints, per resolution: OpenCV's detector alone (the full one, three threshold windows: a frame
from scratch), the detector tracking uses alone (one window sized from the last pose), detect +
pose from scratch, detect + pose tracking (what the node runs per frame in flight: the map's codes only
while tracking, as ArucoPose sets it), and the
synthetic camera's render time (the simulator's cost, not the node's). Timed in CPU seconds of
this process (time.process_time, OpenCV on one thread): a machine shared with other work changes
wall-clock rates from run to run, far less the CPU a frame takes.
"""

from __future__ import annotations

import argparse
import math
import time

import cv2
import numpy as np

from clover_stsmc.vision.camera import clover_camera
from clover_stsmc.vision.estimator import PoseEstimator
from clover_stsmc.vision.maps import load_map, rot_zyx
from sitl.camera import SyntheticCamera


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    m = load_map("cmit")
    rng = np.random.default_rng(0)
    print(f"{'size':>8} {'detector fps':>13} {'tracking det fps':>17} {'detect+pose fps':>16} {'tracking fps':>13} "
          f"{'markers':>8} {'render ms':>10}")
    for w, h in ((320, 240), (640, 480)):
        cam = clover_camera(w, h)
        sc = SyntheticCamera(m, cam)
        sc.render([4.5, 4.5, -1.5], np.eye(3))  # builds the floor texture once
        frames = []
        t0 = time.process_time()
        for _ in range(args.frames):
            p = [rng.uniform(2, 7), rng.uniform(2, 7), -1.5]
            frames.append(sc.render(p, rot_zyx(rng.uniform(-math.pi, math.pi), 0.05, -0.05)))
        render_ms = (time.process_time() - t0) / args.frames * 1e3
        est = PoseEstimator(m, cam)
        est.estimate(frames[0], 0.0)
        n = args.frames * args.repeat
        t0 = time.process_time()
        for k in range(n):
            est.detect(frames[k % args.frames])
        det_fps = n / (time.process_time() - t0)
        markers = []
        t0 = time.process_time()
        for k in range(n):
            est.last = None  # every frame solved from scratch: the slower, honest case
            v = est.estimate(frames[k % args.frames], float(k))
            markers.append(v.n_markers if v else 0)
        fps = n / (time.process_time() - t0)
        # Tracking, as in flight: frames 25 ms apart along a 1 m/s path, each solve seeded by the last.
        path = [sc.render([4.0 + 0.025 * k, 4.5 + 0.3 * math.sin(0.05 * k), -1.5], rot_zyx(0.01 * k, 0.03, -0.02))
                for k in range(args.frames)]
        est = PoseEstimator(m, cam)
        est.track_map_ids_only = True  # as a flight's pose source (ArucoPose) sets it
        t0 = time.process_time()
        for r in range(args.repeat):
            est.last = None
            for k, f in enumerate(path):
                est.estimate(f, r * 100.0 + k * 0.025)
        track_fps = n / (time.process_time() - t0)
        # The detector tracking uses (one threshold window sized from the last pose), alone.
        tracker = est._tracking_detector()
        t0 = time.process_time()
        for k in range(n):
            est.detect(path[k % args.frames], tracker)
        track_det_fps = n / (time.process_time() - t0)
        print(f"{w}x{h:<4} {det_fps:13.0f} {track_det_fps:17.0f} {fps:16.0f} {track_fps:13.0f} {np.mean(markers):8.1f} "
              f"{render_ms:10.1f}")


if __name__ == "__main__":
    from clover_stsmc import _jit

    _jit.configure()  # the numba cache folder and LLVM's options, as the CLI sets them
    main()
