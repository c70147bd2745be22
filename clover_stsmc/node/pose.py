"""Pose sources behind one small interface: timestamped positions in NED, never velocities.

* ``mavlink``: PX4's LOCAL_POSITION_NED (motion capture or EKF position), optionally its position
  blended with the message's own velocity (``VelocityBlend``, node.pose_velocity_blend_rad_s);
* ``sitl``: the simulated autopilot's ground truth (its JSON channel), with
  configurable noise, latency and rate, for dry runs;
* ``aruco``: the downward camera over a marker map (``ArucoPose``).

Each measurement carries its capture time on the node's clock, so the observer
can place it in the past.
"""

from __future__ import annotations

import json
import math
import socket
import threading
from collections import deque
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..geometry import quat_yaw_np
from ..vision.build import build_estimator  # noqa: F401 - its old home; callers import it from here too


@dataclass(frozen=True)
class PoseMeasurement:
    t_s: float  # capture time, node clock
    pos_ned_m: tuple
    yaw_rad: float = math.nan
    # The position as published when pos_ned_m is a filtered one (MavlinkPose's velocity blend): the
    # flight log and the tracking score keep this one, the observer takes pos_ned_m. None: the same.
    raw_ned_m: tuple | None = None

    @property
    def published_ned_m(self) -> tuple:
        return self.pos_ned_m if self.raw_ned_m is None else self.raw_ned_m


class VelocityBlend:
    """A complementary filter of a position with a velocity from the same estimator, crossing over at
    `crossover_rad_s`: below it the position, above it the integrated velocity (trapezoid between
    samples). EKF2 publishes position and velocity from one output predictor, so their slow errors
    agree (the velocity's is the position's derivative) and the blend neither lags a motion nor moves
    the slow error; what it takes out is the position's white part (about 7 mm at 50 Hz on PX4 SIH),
    whose part above the crossover the observer would otherwise see. t_s is the estimator's own
    stamp; a gap longer than `max_gap_s`, a stamp older than the last (a reboot) or a non-finite
    velocity restarts it at the position."""

    def __init__(self, crossover_rad_s: float, max_gap_s: float = 0.5):
        if not crossover_rad_s > 0.0:
            raise ValueError("the crossover must be > 0 rad/s")
        self.crossover_rad_s, self.max_gap_s = float(crossover_rad_s), float(max_gap_s)
        self._state = None  # (t, filtered position (3,), last velocity (3,))

    def reset(self):
        self._state = None

    def __call__(self, t_s: float, pos, vel) -> tuple:
        pos = tuple(float(x) for x in pos)
        if not all(math.isfinite(x) and abs(x) < 1e3 for x in vel):
            self._state = None
            return pos
        vel = tuple(float(x) for x in vel)
        if self._state is not None and t_s == self._state[0]:
            return self._state[1]  # the same estimate again
        if self._state is None or not 0.0 < t_s - self._state[0] <= self.max_gap_s:
            self._state = self._start(t_s, pos, vel)
            return pos
        self._state = self._advance(t_s, pos, vel)
        return self._state[1]

    def _start(self, t_s, pos, vel) -> tuple:
        return (t_s, pos, vel)

    def _advance(self, t_s, pos, vel) -> tuple:
        t0, q, v0 = self._state
        dt = t_s - t0
        k = 1.0 - math.exp(-self.crossover_rad_s * dt)
        q = tuple(qi + 0.5 * dt * (a + b) for qi, a, b in zip(q, v0, vel))  # the velocity integrated
        q = tuple(qi + k * (pi - qi) for qi, pi in zip(q, pos))  # pulled towards the position
        return (t_s, q, vel)


class VelocityBiasBlend(VelocityBlend):
    """VelocityBlend with the velocity's bias estimated and taken out: per axis

        q' = (v - b) + k1 (p - q),     b' = -k2 (p - q),     k1 = 2 w, k2 = w^2

    a second-order complementary filter (position p below w, the velocity v integrated above it)
    whose integral channel b follows the part of v that the position's derivative does not confirm.
    A real EKF2's velocity is off its own position's derivative by 0.16-0.30 m/s RMS per axis over
    seconds (PX4 v1.15.4 SIH, GPS); VelocityBlend integrates that into an offset of b / w from PX4's
    position (0.13 / 0.32 / 0.08 m RMS at 1 rad/s on the real flights), this filter into one of about
    b' / w^2. t_s is the estimator's own stamp; a gap longer than `max_gap_s`, a stamp older than the
    last or a non-finite velocity restarts it at the position with b = 0."""

    def __init__(self, crossover_rad_s: float, max_gap_s: float = 0.5, bias_max_mps: float = 2.0):
        super().__init__(crossover_rad_s, max_gap_s)
        self.bias_max_mps = float(bias_max_mps)  # the state carries the bias (3,) last

    @property
    def bias_mps(self) -> tuple:
        return (0.0, 0.0, 0.0) if self._state is None else self._state[3]

    def _start(self, t_s, pos, vel) -> tuple:
        return (t_s, pos, vel, (0.0, 0.0, 0.0))

    def _advance(self, t_s, pos, vel) -> tuple:
        t0, q, v0, b = self._state
        dt = t_s - t0
        w = self.crossover_rad_s
        k1, k2 = 2.0 * w, w * w
        q = tuple(qi + dt * (0.5 * (a + c) - bi) for qi, a, c, bi in zip(q, v0, vel, b))  # predicted
        e = tuple(pi - qi for pi, qi in zip(pos, q))
        g = 1.0 - math.exp(-k1 * dt)
        q = tuple(qi + g * ei for qi, ei in zip(q, e))
        bm = self.bias_max_mps
        b = tuple(min(bm, max(-bm, bi - k2 * dt * ei)) for bi, ei in zip(b, e))
        return (t_s, q, vel, b)


class PoseSource(Protocol):
    name: str

    def poll(self, now: float) -> list[PoseMeasurement]:
        """Measurements that became available since the last call, oldest first."""

    def close(self) -> None: ...


class MavlinkPose:
    """LOCAL_POSITION_NED from PX4, stamped on arrival (PX4 publishes its newest estimate).
    Every measurement carries the position as published in raw_ned_m, filtered or not: it is an
    estimator's output, which the flight core's adaptation never takes for a clean pose however
    smooth it is (EKF2's white part is 1-2 mm; its error is slow, not white).
    velocity_blend_rad_s > 0: the position blended with the message's velocity (VelocityBlend)."""

    name = "mavlink"

    def __init__(self, link, velocity_blend_rad_s: float = 0.0):
        self._new: list[PoseMeasurement] = []
        self.blend = VelocityBlend(velocity_blend_rad_s) if velocity_blend_rad_s > 0.0 else None
        self.link = link
        link.listen(self._on_message, ("LOCAL_POSITION_NED",))

    def _on_message(self, msg, now: float):
        if msg.get_type() == "LOCAL_POSITION_NED":
            if self.link.px4_position_problem() is not None:
                # EKF2 says it has no position (dead reckoning, constant-position mode): what it
                # publishes is no pose, however smooth it looks.
                if self.blend is not None:
                    self.blend.reset()
                return
            p = (msg.x, msg.y, msg.z)
            if all(math.isfinite(v) and abs(v) < 1e4 for v in p):
                if self.blend is None:
                    self._new.append(PoseMeasurement(now, p, raw_ned_m=p))
                else:
                    # the filter steps on PX4's own stamps (two messages can arrive in one tick)
                    t_src = getattr(msg, "time_boot_ms", None)
                    t_src = now if t_src is None else 1e-3 * t_src
                    self._new.append(PoseMeasurement(now, self.blend(t_src, p, (msg.vx, msg.vy, msg.vz)), raw_ned_m=p))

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
            yaw = float(quat_yaw_np(w, x, y, z))
            self._queue.append(PoseMeasurement(now, tuple(pos), yaw))
        out = []
        while self._queue and self._queue[0].t_s + self.latency_s <= now:
            out.append(self._queue.popleft())
        return out

    def close(self):
        self.sock.close()


class ArucoPose:
    """The downward camera over the marker map: frames -> PoseEstimator -> NED positions at the
    frames' capture times; each pose also goes to PX4 as VISION_POSITION_ESTIMATE.

    `threaded`: capture and estimation run on a worker thread (real-time flights). Detection costs
    a few ms a frame (~10 ms on a slow CPU), a whole 100 Hz period if done inside the tick; OpenCV
    releases the GIL meanwhile, and the flight core places each pose at its capture stamp, so the
    pose arriving a tick later costs nothing. The worker takes the newest frame and drops older
    ones when it falls behind; the estimator (tracking, jump gate) is touched by the worker only;
    an error there is raised by the next poll(). Lockstep flights stay synchronous: on a virtual
    clock a thread would only make them nondeterministic."""

    name = "aruco"

    # On the ground a Clover's camera is too close to the floor to see a whole marker. Until the
    # first accepted frame, PX4's own local position (optical flow + rangefinder on the Clover)
    # stands in, for pre-flight and the climb, never longer than this after arming, and only
    # while EKF2 says it has a position. That position is in PX4's frame (origin where EKF2
    # started), not the map's: at the first camera pose the map frame is aligned to it (the
    # offset, map minus PX4, is kept and subtracted from every camera pose), as the Clover's
    # aruco_map frame appears where the drone is when it first sees the markers.
    PX4_FALLBACK_AFTER_ARMING_S = 10.0
    SWITCH_WATCH_S = 0.5
    # Worker: a live camera (capture.wait) wakes it when bytes or a frame arrive, at the latest
    # after WAIT_S (to notice close()); a source without wait() (an image folder on the node's
    # clock) is looked at every IDLE_S (small against a 25 ms frame period). Polling a live camera
    # every 2 ms cost 460 wake-ups a second. It keeps QUEUE_LEN poses for poll() (a stalled loop
    # loses the oldest, never grows memory).
    IDLE_S = 0.002
    WAIT_S = 0.05
    QUEUE_LEN = 8

    def __init__(self, capture, estimator, link=None, forward_to_px4: bool = True, rescale: bool = False,
                 threaded: bool = False, clock=None):
        self.capture, self.est, self.link = capture, estimator, link
        self.forward = forward_to_px4 and link is not None
        self.rescale = rescale
        self._checked = False
        self.frames = 0
        self.skipped = 0  # frames not processed because a newer one was waiting
        self.last_pose = None
        self.vision_seen = False
        from ..vision.page import serving
        self.page = serving()  # the camera page of `fly --http`: handed every frame, never waited for
        # A flight with no page to show foreign markers: while tracking, the detector looks for the
        # map's codes only (the same poses; PoseEstimator._map_codes).
        if link is not None and self.page is None:
            self.est.track_map_ids_only = True
        self._armed_t = None
        self._px4: list[PoseMeasurement] = []
        self._px4_recent: deque = deque(maxlen=64)  # (t, pos) PX4 stand-ins, to align the map frame
        self.fallback_used = False  # PX4's position stood in for a pose the node flew on
        self._watching = False
        # map frame minus the node's frame, NED m: zero when the camera gave the first pose
        self.map_offset_ned_m = np.zeros(3)
        self.switch = None  # (t_s, offset (3,)) once the camera took over from PX4's position
        # |aligned camera pose - PX4's position at its capture time| over SWITCH_WATCH_S after the
        # switch: how far apart the two sources are where the observer crosses from one to the other
        self.switch_residuals_m: list[float] = []
        if link is not None:
            link.listen(self._on_message, ("LOCAL_POSITION_NED",))
        self._thread = None
        # Detection runs on one thread: OpenCV's own pool (a thread per core) bought no time per
        # frame here and spent 0.016 core on its hand-offs, on the cores the loop needs.
        import cv2
        cv2.setNumThreads(1)
        if threaded:
            if clock is None:
                raise ValueError("a threaded ArucoPose reads the clock itself: pass clock=")
            self._clock = clock
            self._lock = threading.Lock()
            self._ready: deque = deque(maxlen=self.QUEUE_LEN)  # (frame time, VisionPose)
            self._error: BaseException | None = None
            self._stop = threading.Event()
            self._thread = threading.Thread(target=self._work, name="aruco-pose", daemon=True)
            self._thread.start()

    def _on_message(self, msg, now: float):
        if msg.get_type() == "LOCAL_POSITION_NED":
            p = (msg.x, msg.y, msg.z)
            if all(math.isfinite(v) and abs(v) < 1e4 for v in p) and self.link.px4_position_problem() is None:
                if not self.vision_seen:
                    self._px4.append(PoseMeasurement(now, p))
                self._px4_recent.append((now, p))

    def _fallback(self, now: float) -> list[PoseMeasurement]:
        out, self._px4 = self._px4, []
        armed = self.link is not None and self.link.tel.armed
        if armed and self._armed_t is None:
            self._armed_t = now
        if armed and now - self._armed_t > self.PX4_FALLBACK_AFTER_ARMING_S:
            return []
        self.fallback_used = self.fallback_used or bool(out)
        return out

    def _px4_at(self, t_s: float):
        """PX4's stand-in position at t_s, interpolated between the two around it (the nearest end
        outside them), or None without one."""
        h = self._px4_recent
        if not h:
            return None
        if t_s <= h[0][0]:
            return np.asarray(h[0][1])
        for (t0, p0), (t1, p1) in zip(h, list(h)[1:]):
            if t0 <= t_s <= t1:
                w = 0.0 if t1 == t0 else (t_s - t0) / (t1 - t0)
                return np.asarray(p0) + w * (np.asarray(p1) - np.asarray(p0))
        return np.asarray(h[-1][1])

    def _align(self, vision: list[PoseMeasurement]) -> list[PoseMeasurement]:
        """Camera poses in the node's frame: at the first one after PX4's stood in, the map frame is
        aligned so that pose lands where PX4's position was at its capture time."""
        if not self.vision_seen and self.fallback_used:
            first = vision[0]
            px4 = self._px4_at(first.t_s)
            if px4 is not None:
                self.map_offset_ned_m = np.asarray(first.pos_ned_m) - px4
                self.switch = (first.t_s, self.map_offset_ned_m.copy())
        if not self.map_offset_ned_m.any():
            return vision
        d = self.map_offset_ned_m
        out = [PoseMeasurement(m.t_s, (m.pos_ned_m[0] - d[0], m.pos_ned_m[1] - d[1], m.pos_ned_m[2] - d[2]),
                               m.yaw_rad) for m in vision]
        if self.switch is not None and self._watching:
            for m in out:
                if m.t_s - self.switch[0] > self.SWITCH_WATCH_S:
                    self._watching = False
                    if self.link is not None:  # the comparison is over: LOCAL_POSITION_NED needs no decode
                        self.link.unlisten(self._on_message)
                    break
                px4 = self._px4_at(m.t_s)
                if px4 is not None and self._px4_recent[-1][0] >= m.t_s:
                    self.switch_residuals_m.append(float(np.linalg.norm(np.asarray(m.pos_ned_m) - px4)))
        return out

    def _check_size(self, img):
        h, w = img.shape[:2]
        cam = self.est.cam
        if (w, h) != (cam.width, cam.height):
            if not self.rescale:
                cam.check_size(w, h)  # raises the one-line error
            self.est.set_camera(cam.rescaled(w, h))
        self._checked = True

    def poll(self, now: float) -> list[PoseMeasurement]:
        vision = self._vision(now) if self._thread is None else self._take()
        if vision:
            vision = self._align(vision)
            if not self.vision_seen:
                self._px4 = []
                self._watching = self.switch is not None
                if self.link is not None and not self._watching:  # LOCAL_POSITION_NED needs no decode
                    self.link.unlisten(self._on_message)
            self.vision_seen = True
            return vision
        return [] if self.vision_seen else self._fallback(now)

    def _estimate(self, now: float):
        """The newest frame's (frame, pose or None), or None without a frame."""
        frames = self.capture.poll(now)
        if not frames:
            return None
        self.skipped += len(frames) - 1
        f = frames[-1]  # the newest: an old frame is worth less than the time it costs
        self.frames += 1
        if not self._checked:
            self._check_size(f.image)
        tilt = self._tilt_at(f.t_s)
        pose = self.est.estimate(f.image, f.t_s, tilt)
        if self.page is not None:
            self.page.offer(f, pose, self.est)
        return f, pose

    def _tilt_at(self, t_s: float):
        if self.link is None:
            return None
        if self._thread is None:
            return self.link.tilt_at(t_s)
        # The loop appends to the attitude history while the worker reads it: read a copy (one C
        # call, atomic under the GIL) rather than iterate the live deque.
        from types import SimpleNamespace
        snapshot = SimpleNamespace(attitude_history=tuple(self.link.attitude_history))
        return type(self.link).tilt_at(snapshot, t_s)

    def _accept(self, t_s: float, pose) -> list[PoseMeasurement]:
        # On the loop's thread: the link (MAVLink sequence numbers, signing) has one writer.
        self.last_pose = pose
        if self.forward:
            self.link.send_vision_position(t_s, pose.pos_ned_m, pose.rpy_ned_rad, pose.pos_std_m)
        return [PoseMeasurement(t_s, tuple(pose.pos_ned_m.tolist()), pose.yaw_ned_rad)]

    def _vision(self, now: float) -> list[PoseMeasurement]:
        got = self._estimate(now)
        if got is None or got[1] is None:
            return []
        return self._accept(got[0].t_s, got[1])

    def _work(self):
        wait = getattr(self.capture, "wait", None)
        try:
            while not self._stop.is_set():
                got = self._estimate(self._clock.now())
                if got is None:
                    if wait is not None:
                        wait(self.WAIT_S)
                    else:
                        self._stop.wait(self.IDLE_S)
                elif got[1] is not None:
                    with self._lock:
                        self._ready.append((got[0].t_s, got[1]))
        except BaseException as exc:  # noqa: BLE001 - carried to poll(), raised on the loop's thread
            with self._lock:
                self._error = exc

    def _take(self) -> list[PoseMeasurement]:
        if not self._ready and self._error is None:  # most ticks (100 Hz against 40 fps): no lock to take
            return []
        with self._lock:
            ready, error = list(self._ready), self._error
            self._ready.clear()
        out = []
        for t_s, pose in ready:
            out += self._accept(t_s, pose)
        if error is not None and not ready:
            raise error
        return out

    def close(self):
        if self._thread is not None:
            self._stop.set()
            self._thread.join(timeout=2.0)
        self.capture.close()


def build_aruco_pose(vision_cfg, link, clock, camera_spec: str | None = None, threaded: bool = False) -> ArucoPose:
    """From the configuration: map, calibration, extrinsics, detector, capture backend;
    `threaded` for real-time flights (see ArucoPose)."""
    from ..errors import UserError
    from ..vision.build import camera_spec_or_refuse, open_camera

    vc = vision_cfg
    if vc.map is None:
        raise UserError("--pose aruco needs a marker map: --map aruco.yaml (or a Clover map.txt, or 'cmit')")
    camera_spec_or_refuse(vc, camera_spec)  # said before the map is read
    est = build_estimator(vc)
    capture = open_camera(vc, clock, est, camera_spec)
    return ArucoPose(capture, est, link, vc.forward_to_px4, vc.rescale_camera_info, threaded, clock)
