"""What EKF2 *has*, beside how wrong it is: which aiding source is active, where its local frame's
origin lies, whether it has a local, vertical and global position, and ESTIMATOR_STATUS's flags.

sitl/estimator.py states how far the published estimate is from the truth while EKF2 is aided.
This module says whether it is aided at all, which is what PX4's mode requirements, its arming
checks and a careful client read:

* ``truth``: always aided, in the simulator's own frame (the tests' clean world);
* ``px4-sih`` (GPS, baro, mag) and ``optical-flow`` (a Clover's flow and rangefinder): aided from
  boot, in a local frame whose origin is where the vehicle stood when EKF2 started (PX4's local
  origin), not the map's origin. Only GPS gives a global position;
* ``vision`` (EKF2_EV_CTRL 11, EKF2_HGT_REF 3, nothing else): no position until the first
  external-vision samples arrive. Until then EKF2 dead-reckons on its IMU: LOCAL_POSITION_NED is
  still sent, drifting (a real PX4 v1.15.4 SIH drifted to (10, -54) m at about 0.6 m/s), with
  ESTIMATOR_STATUS flags 0xc1 (attitude, vertical AGL, constant-position mode). Vision samples
  reset the position to the vision frame (the map's); without them for EKF2_NOAID_TOUT (5 s)
  the position is invalid again and drifts.

Pure and seeded; no I/O.
"""

from __future__ import annotations

import math

import numpy as np

# ESTIMATOR_STATUS flags (MAVLink ESTIMATOR_STATUS_FLAGS)
ATTITUDE, VEL_HORIZ, VEL_VERT, POS_HORIZ_REL, POS_HORIZ_ABS = 1, 2, 4, 8, 16
POS_VERT_ABS, POS_VERT_AGL, CONST_POS_MODE, PRED_POS_HORIZ_REL, PRED_POS_HORIZ_ABS = 32, 64, 128, 256, 512
GPS_GLITCH, ACCEL_ERROR = 1024, 2048

AIDED_FLAGS = ATTITUDE | VEL_HORIZ | VEL_VERT | POS_HORIZ_REL | POS_VERT_ABS | PRED_POS_HORIZ_REL
UNAIDED_FLAGS = ATTITUDE | POS_VERT_AGL | CONST_POS_MODE  # 0xc1, as a real EKF2 without vision said

NOAID_TIMEOUT_S = 5.0  # EKF2_NOAID_TOUT: dead reckoning stays "valid" this long
VISION_CURRENT_S = 0.3  # a vision sample younger than this keeps the fusion going
VISION_START_SAMPLES = 3  # EKF2 starts fusing once a few samples have passed its checks
# The unaided drift: a random walk of the velocity, about 0.6 m/s after 10 s horizontally (the
# field's figure), a tenth of that vertically.
DRIFT_ACCEL_STD = (0.2, 0.2, 0.02)  # m/s^2 per sqrt(s)

SOURCES = {"truth": "truth", "px4-sih": "gps", "optical-flow": "flow", "vision": "vision"}


class Aiding:
    """One vehicle's EKF2 aiding. step() after every physics step; publish() maps the error
    model's estimate (in the truth's frame) to what LOCAL_POSITION_NED carries."""

    def __init__(self, model: str, spawn_ned_m=(0.0, 0.0, 0.0), seed: int = 0, vision_feed_hz: float = 0.0):
        """`vision_feed_hz` > 0: an external-vision system of its own (motion capture, or the real
        flights' recorder: the truth at that rate) feeds EKF2 from boot, with no node camera."""
        self.model = model
        self.vision_feed_hz = float(vision_feed_hz)
        self._feed_next = 0.0
        self.source = SOURCES.get(model, "gps")
        spawn = np.zeros(3)
        spawn[: len(spawn_ned_m)] = spawn_ned_m
        # PX4's local origin in the truth frame: where EKF2 started, on the ground.
        self.origin_ned_m = np.zeros(3) if self.source in ("truth", "vision") else np.array([spawn[0], spawn[1], 0.0])
        self.rng = np.random.default_rng([seed, 0xEFF2])
        self.vision_count = 0
        self.vision_t = -math.inf
        self.fused_t = -math.inf  # last time the position was aided
        self.ever_aided = self.source != "vision"
        self.t_s = 0.0
        self._dr_pos = np.zeros(3)  # the dead-reckoned position published while unaided
        self._dr_vel = np.zeros(3)
        self._last_pub = None  # (pos, vel) last published while aided: dead reckoning starts there
        self.resets = 0

    # ------------------------------------------------------------------ inputs
    def on_vision(self, t_s: float):
        """An external-vision sample EKF2 accepted (sitl's VisionInput checked it)."""
        if t_s - self.vision_t > VISION_CURRENT_S:
            self.vision_count = 0
        self.vision_count += 1
        self.vision_t = t_s

    def step(self, t_s: float, dt_s: float):
        self.t_s = t_s
        if self.vision_feed_hz > 0 and t_s >= self._feed_next:
            self._feed_next = max(self._feed_next + 1.0 / self.vision_feed_hz, t_s)
            self.on_vision(t_s)
        if self.aided:
            self.fused_t = t_s
            if not self.ever_aided:
                self.ever_aided = True
            return
        # Unaided: the IMU's integration wanders.
        std = np.asarray(DRIFT_ACCEL_STD) * math.sqrt(dt_s)
        self._dr_vel = self._dr_vel + std * self.rng.standard_normal(3)
        self._dr_pos = self._dr_pos + self._dr_vel * dt_s

    # ------------------------------------------------------------------ state
    @property
    def vision_fusing(self) -> bool:
        return self.vision_count >= VISION_START_SAMPLES and self.t_s - self.vision_t <= VISION_CURRENT_S

    @property
    def aided(self) -> bool:
        return self.source != "vision" or self.vision_fusing

    @property
    def has_local_position(self) -> bool:
        """PX4's local position (and altitude) valid: aided now, or dead-reckoning within EKF2_NOAID_TOUT."""
        return self.aided or (self.ever_aided and self.t_s - self.fused_t <= NOAID_TIMEOUT_S)

    @property
    def has_global_position(self) -> bool:
        """Only GPS gives EKF2 a global position (an indoor Clover has no EKF origin)."""
        return self.source in ("gps", "truth") and self.has_local_position

    def flags(self) -> int:
        if self.has_local_position:
            f = AIDED_FLAGS
            if self.has_global_position:
                f |= POS_HORIZ_ABS | PRED_POS_HORIZ_ABS
            return f
        return UNAIDED_FLAGS

    def publish(self, pos_ned_m, vel_ned_mps):
        """What LOCAL_POSITION_NED carries, given the error model's estimate in the truth frame."""
        if self.aided:
            if self._last_pub is None and self.source == "vision":
                self.resets += 1  # the first fusion: EKF2 resets its position to the vision frame's
            pos = np.asarray(pos_ned_m, dtype=float) - self.origin_ned_m
            vel = np.asarray(vel_ned_mps, dtype=float)
            self._last_pub = (pos.copy(), vel.copy())
            self._dr_pos, self._dr_vel = pos.copy(), vel.copy()
            return pos, vel
        if self._last_pub is not None:
            # Aiding lost: dead reckoning goes on from the last aided estimate (_dr_* start there).
            self._last_pub = None
        return self._dr_pos.copy(), self._dr_vel.copy()
