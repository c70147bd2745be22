"""The position the scripting API reports against PX4's own, on a dry run.

    python scripts/reported_position.py [--estimator px4-sih] [--airframe sih] [--speed 2] [--seconds 20]

Flies `Clover(sitl=True)` (the simulated PX4 on its own process, --pose mavlink: PX4's estimate as the
pose), takes off to 1.5 m, then circles a 0.8 m square with navigate() while sampling, every 50 ms of
the script's clock, get_telemetry(frame_id="ned") against the LOCAL_POSITION_NED the node's link
last received (link.tel.local_pos_ned_m). Prints the median, p95 and max distance between the two, and
navigate_wait's arrival position against PX4's at that moment.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from clover_stsmc.api import Clover


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--estimator", default="px4-sih")
    ap.add_argument("--airframe", default="sih")
    ap.add_argument("--speed", type=float, default=2.0)
    ap.add_argument("--seconds", type=float, default=20.0)
    args = ap.parse_args(argv)
    c = Clover(sitl=True, speed=args.speed, sitl_estimator=args.estimator, sitl_airframe=args.airframe)
    d, arrivals = [], []
    try:
        c.navigate(z=1.5, frame_id="body", auto_arm=True)
        g = c.get_telemetry()
        corners = [(g.x + 0.8, g.y, 1.5), (g.x + 0.8, g.y + 0.8, 1.5), (g.x, g.y + 0.8, 1.5), (g.x, g.y, 1.5)]
        k = 0
        t_end = c.clock.now() + args.seconds / 1.0
        while c.clock.now() < t_end:
            t = c.navigate_wait(*corners[k % 4], speed=0.5, tolerance=0.15)
            px4 = np.asarray(c.node.link.tel.local_pos_ned_m, float)
            arrivals.append(float(np.linalg.norm(np.array([t.y, t.x, -t.z]) - px4)))
            k += 1
            c.navigate(*corners[k % 4], speed=0.5)
            for _ in range(20):
                ned = c.get_telemetry(frame_id="ned")
                px4 = np.asarray(c.node.link.tel.local_pos_ned_m, float)
                d.append(float(np.linalg.norm(np.array([ned.x, ned.y, ned.z]) - px4)))
                c.wait(0.05)
        c.land()
    finally:
        c.close()
    d = np.asarray(d)
    print(f"get_telemetry - PX4's LOCAL_POSITION_NED over {d.size} samples: median {100 * np.median(d):.2f} cm, "
          f"p95 {100 * np.percentile(d, 95):.2f} cm, max {100 * d.max():.2f} cm")
    print(f"navigate_wait's arrivals ({len(arrivals)}): " + ", ".join(f"{100 * a:.2f}" for a in arrivals) + " cm from PX4's")
    return 0


if __name__ == "__main__":
    sys.exit(main())
