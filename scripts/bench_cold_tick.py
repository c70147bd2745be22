"""What the same control tick costs warm and on a cold core (docs/notes/cpu-budget.md, "CPU budget").

    python scripts/bench_cold_tick.py [--ticks 600] [--idle-ms 1 3 10]

One tick of the node's control path for one vehicle (the mission's reference sampled, a pose
committed every other tick as at 40-50 Hz, the flight core's setpoint), timed in this thread's CPU
seconds (time.thread_time): back to back, then with the thread asleep between ticks for each
--idle-ms (as the node's loop sleeps out its 10 ms period), then spinning for 10 ms between ticks
(the core kept busy, on a small loop), then sweeping a 32 MB buffer between ticks (every cache
emptied, on purpose). A sleep costs nothing in thread time; what differs is what the same work
costs when its code and data are no longer in the caches. On the VM of 2026-12-24 (AMD EPYC,
Firecracker) a tick was 26 us back to back, 92 after spinning and 259-348 after a 10 ms sleep,
which is the sweep's figure: there every idle empties the caches, so a tick costs what it touches.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from clover_stsmc import _jit  # noqa: E402
from clover_stsmc.config import Config, build_controller  # noqa: E402
from clover_stsmc.control import flight_core as FC  # noqa: E402
from clover_stsmc.control.controller import Reference  # noqa: E402
from clover_stsmc.node.mission import Mission, plan  # noqa: E402

DT_S = 0.01


class Tick:
    def __init__(self):
        cfg = Config()
        self.ctrl = build_controller(cfg.control, 1, None)
        self.p = FC.params(cfg.node)
        FC.warm_up(self.ctrl, DT_S, self.p)
        self.plan = plan(Mission(), [0.0, 0.0, 0.0])
        self.core = FC.start(self.ctrl, 0.0, [[0.0, 0.0, -2.0]])
        self.yes, self.no = np.ones(1, dtype=bool), np.zeros(1, dtype=bool)
        self.att = FC.Attitude(np.array([[1.0, 0.0, 0.0, 0.0]]), self.yes)
        self.gating = FC.Gating(self.no, self.yes, np.array([-np.inf]))
        self.t, self.k = 0.0, 0

    def __call__(self):
        self.t += DT_S
        self.k += 1
        s = self.plan.sample(self.t)
        if self.k % 2 == 0:
            pos = s.pos_m + 0.003 * np.sin(37.0 * self.t)
            FC.measure(self.core, self.ctrl.observer_gains, np.array([self.t - 0.03]), pos[None], self.yes, self.no,
                       self.p)
        ref = Reference(s.pos_m[None], s.vel_mps[None], s.acc_mps2[None])
        self.core, out = FC.control(self.core, self.ctrl, self.t, ref, np.zeros(1), self.gating, self.att, DT_S,
                                    self.p)
        return out


def spin(s: float):
    end = time.perf_counter() + s
    while time.perf_counter() < end:
        pass


_SWEEP = None


def sweep(s: float):
    global _SWEEP
    if _SWEEP is None:
        _SWEEP = np.ones(4_000_000)  # 32 MB: more than any cache of the machines we run on
    end = time.perf_counter() + s
    while time.perf_counter() < end:
        _SWEEP.sum()


def timed(tick: Tick, n: int, between) -> float:
    """Median thread-CPU microseconds of one tick with `between()` run before each."""
    out = []
    for _ in range(n):
        if between is not None:
            between()
        c = time.thread_time()
        tick()
        out.append(time.thread_time() - c)
    return float(np.median(out)) * 1e6


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ticks", type=int, default=600)
    ap.add_argument("--idle-ms", type=float, nargs="+", default=[1.0, 3.0, 10.0])
    args = ap.parse_args()
    _jit.configure()
    tick = Tick()
    timed(tick, 200, None)  # warm
    rows = [("back to back", None)]
    rows += [(f"asleep {ms:g} ms between", (lambda s: (lambda: time.sleep(s)))(ms * 1e-3)) for ms in args.idle_ms]
    rows += [("spinning 10 ms between", lambda: spin(0.01)), ("32 MB swept between", lambda: sweep(0.01))]
    print(f"one control tick (reference, pose every other tick, flight core), median of {args.ticks}, "
          f"thread CPU:")
    for name, between in rows:
        print(f"  {name:<26} {timed(tick, args.ticks, between):7.0f} us")


if __name__ == "__main__":
    main()
