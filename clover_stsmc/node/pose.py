"""Pose sources behind one small interface: timestamped positions in NED, never velocities.

* ``mavlink``: PX4's LOCAL_POSITION_NED (motion capture or EKF position);
* ``sitl``: the simulated autopilot's ground truth (its JSON channel), with
  configurable noise, latency and rate, for dry runs;
* ``aruco``: the downward camera over a marker map (the vision issue).

Each measurement carries its capture time on the node's clock, so the observer
can place it in the past.
"""

from __future__ import annotations

import json
import math
import socket
from collections import deque
from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class PoseMeasurement:
    t_s: float  # capture time, node clock
    pos_ned_m: tuple
    yaw_rad: float = math.nan


class PoseSource(Protocol):
    name: str

    def poll(self, now: float) -> list[PoseMeasurement]:
        """Measurements that became available since the last call, oldest first."""

    def close(self) -> None: ...


class MavlinkPose:
    """LOCAL_POSITION_NED from PX4, stamped on arrival (PX4 publishes its newest estimate)."""

    name = "mavlink"

    def __init__(self, link):
        self._new: list[PoseMeasurement] = []
        link.listeners.append(self._on_message)

    def _on_message(self, msg, now: float):
        if msg.get_type() == "LOCAL_POSITION_NED":
            p = (msg.x, msg.y, msg.z)
            if all(math.isfinite(v) and abs(v) < 1e4 for v in p):
                self._new.append(PoseMeasurement(now, p))

    def poll(self, now: float) -> list[PoseMeasurement]:
        out, self._new = self._new, []
        return out

    def close(self):
        pass


class SitlTruthPose:
    """The simulator's ground truth as a pose sensor: noise (std, m), latency (s) and a rate limit."""

    name = "sitl"

    def __init__(self, port: int, noise_m: float = 0.0, latency_s: float = 0.0, rate_hz: float = 50.0,
                 seed: int = 0, host: str = "127.0.0.1"):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.noise_m, self.latency_s, self.period_s = noise_m, latency_s, 1.0 / rate_hz
        self.rng = np.random.default_rng(seed)
        self._queue: deque = deque()
        self._last_capture = -math.inf

    def poll(self, now: float) -> list[PoseMeasurement]:
        while True:
            try:
                data = self.sock.recv(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            try:
                rec = json.loads(data)
                pos = [float(v) for v in rec["pos_ned_m"]]
                q = [float(v) for v in rec["q"]]
            except (ValueError, KeyError, TypeError):
                continue
            if now - self._last_capture < self.period_s * 0.999:
                continue
            self._last_capture = now
            if self.noise_m > 0:
                pos = (np.asarray(pos) + self.rng.normal(0.0, self.noise_m, 3)).tolist()
            w, x, y, z = q
            yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
            self._queue.append(PoseMeasurement(now, tuple(pos), yaw))
        out = []
        while self._queue and self._queue[0].t_s + self.latency_s <= now:
            out.append(self._queue.popleft())
        return out

    def close(self):
        self.sock.close()
