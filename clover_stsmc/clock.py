"""Injected clocks: the same loop runs in real time on the Pi and faster than real time in simulation."""

from __future__ import annotations

import time
from typing import Callable, Protocol


class Clock(Protocol):
    def now(self) -> float: ...

    def sleep_until(self, t_s: float) -> None: ...


class MonotonicClock:
    """Wall time (time.monotonic), optionally sped up for a simulator running k times faster."""

    def __init__(self, speed: float = 1.0):
        self.speed = speed
        self._t0 = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._t0) * self.speed

    def sleep_until(self, t_s: float) -> None:
        dt = (t_s - self.now()) / self.speed
        if dt > 0:
            time.sleep(dt)


class VirtualClock:
    """Time that moves only when the loop sleeps; `on_advance(t)` runs whatever must catch up (a simulator)."""

    def __init__(self, t0_s: float = 0.0, on_advance: Callable[[float], None] | None = None):
        self._t = t0_s
        self.on_advance = on_advance

    def now(self) -> float:
        return self._t

    def sleep_until(self, t_s: float) -> None:
        if t_s > self._t:
            if self.on_advance is not None:
                self.on_advance(t_s)
            self._t = t_s
