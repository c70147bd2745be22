"""Vehicle-seconds simulated per wall second by the campaign batch (inner loop 250 Hz, controller
100 Hz), for N = 1, 10, 100, 1000 on one core, and a campaign on 1 and 2 worker processes.

    python scripts/bench_campaign.py

The one-core rows also give vehicle-seconds per CPU second of the process (process_time): on a
machine other jobs share, the wall figure moves 2x run to run and the CPU one ~10 %.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from clover_stsmc.campaign.batch import FlightSet, fly
from clover_stsmc.campaign.run import run_campaign
from clover_stsmc.campaign.spec import parse_campaign
from clover_stsmc.trajectories import Helix


def main():
    traj = Helix((0, 0, -2.0), 1.0, 0.1, 0.5)
    fly("stsmc", traj, 1.0, FlightSet.nominal(2))  # compile
    print(f"{'N':>6} {'vehicle-s / s':>14} {'per CPU s':>10}   (one core)")
    for n in (1, 10, 100, 1000):
        fs = FlightSet.nominal(n)
        fs.dist_amp_mps2[:] = (0.6, 0.4, 0.2)
        fs.noise_m[:] = 0.002
        dur = 10.0 if n >= 100 else 20.0
        t0, c0 = time.perf_counter(), time.process_time()
        fly("stsmc", traj, dur, fs)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        print(f"{n:>6} {n * dur / wall:>14,.0f} {n * dur / cpu:>10,.0f}")
    spec = """
trajectory: {kind: helix}
duration_s: 10
controllers: [stsmc]
flights: 2000
batch: 500
draw: {noise_m: {uniform: [0, 0.003]}, disturbance_scale: {uniform: [0.5, 1.5]}}
"""
    c = parse_campaign(__import__("yaml").safe_load(spec), "<bench>")
    print(f"{'workers':>8} {'vehicle-s / s':>14}   (2,000 flights of 10 s, batches of 500)")
    for w in (1, 2):
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            run_campaign(c, Path(d), workers=w)
            print(f"{w:>8} {c.flights * c.duration_s / (time.perf_counter() - t0):>14,.0f}")


if __name__ == "__main__":
    from clover_stsmc import _jit

    _jit.configure()  # the numba cache folder and LLVM's options, as the CLI sets them
    main()
