"""PX4's flight modes, arming, offboard rules and failsafes (v1.15 semantics), with time injected.

Pure logic over a VehicleBatch of one vehicle: the MAVLink server feeds it
commands and setpoints with their arrival time and calls `tick(t)` before
every physics step. What PX4 would say goes to `statustext` as
(severity, text) pairs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from pymavlink import mavutil

from clover_stsmc.config import ControlConfig, build_controller, with_overrides
from clover_stsmc.control.controller import Reference
from clover_stsmc.geometry import quat_to_euler
from clover_stsmc.px4_modes import custom_mode, mode_of  # noqa: F401 (custom_mode: the server's)
from clover_stsmc.px4_modes import mode_name as decode_custom_mode  # noqa: F401

from .dynamics import on_ground
from .params import default_params, inner_loop_gains, pid_gains
from .physics import VehicleBatch

SUPPORTED = ("OFFBOARD", "POSCTL", "AUTO.LOITER", "AUTO.LAND", "AUTO.TAKEOFF")
# What each mode needs of the estimator (PX4 v1.15, commander/ModeUtil/mode_requirements.cpp, rotary
# wing): "local" a local position (the relaxed one for LAND and POSCTL: the same here), "global" a
# global one too. Altitude goes with the local position here. OFFBOARD needs an attitude only.
MODE_NEEDS = {"AUTO.LAND": ("local",), "POSCTL": ("local",), "AUTO.TAKEOFF": ("local",),
              "AUTO.LOITER": ("local", "global"), "OFFBOARD": ()}
# Modes the pilot can arm in: PX4 returns to the last of them the user chose after a disarm
# (commander's UserModeIntention::onDisarm), e.g. OFFBOARD after an AUTO.LAND that the node asked for.
ARMABLE = ("OFFBOARD", "POSCTL", "AUTO.LOITER", "AUTO.TAKEOFF")
DESCEND_ACCEL_MPS2 = 0.3  # PX4's Descend without a vertical velocity (FlightTaskDescend): a crash landing

_M = mavutil.mavlink
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = (
    _M.MAV_RESULT_ACCEPTED, _M.MAV_RESULT_TEMPORARILY_REJECTED, _M.MAV_RESULT_DENIED, _M.MAV_RESULT_UNSUPPORTED,
    _M.MAV_RESULT_FAILED)
ON_GROUND, IN_AIR, TAKEOFF, LANDING = (_M.MAV_LANDED_STATE_ON_GROUND, _M.MAV_LANDED_STATE_IN_AIR,
                                       _M.MAV_LANDED_STATE_TAKEOFF, _M.MAV_LANDED_STATE_LANDING)
CRITICAL, ERROR, WARNING, INFO = (_M.MAV_SEVERITY_CRITICAL, _M.MAV_SEVERITY_ERROR, _M.MAV_SEVERITY_WARNING,
                                   _M.MAV_SEVERITY_INFO)

FORCE_MAGIC = 21196
OFFBOARD_PREROLL_S = 0.5  # setpoints must have streamed this long before OFFBOARD is accepted
OFFBOARD_ALIVE_S = 0.5  # and the last one be this recent


def _given(x) -> bool:
    return x is not None and not (isinstance(x, float) and math.isnan(x))


@dataclass
class AttitudeTarget:
    q: np.ndarray
    thrust: float
    rates: np.ndarray
    ignore_attitude: bool
    ignore_rates: bool
    ignore_thrust: bool


@dataclass
class PositionTarget:
    pos: np.ndarray  # NaN where ignored
    vel: np.ndarray
    acc: np.ndarray
    yaw: float


class Autopilot:
    def __init__(self, vehicle: VehicleBatch, params: dict | None = None, preflight_failure: str | None = None):
        if vehicle.n != 1:
            raise ValueError("one autopilot flies one vehicle")
        self.v = vehicle
        true_hover = vehicle.hover_throttle()
        self.params = params or default_params(true_hover * (1.0 + vehicle.dist_cfg.hover_throttle_error))
        self.preflight_failure = preflight_failure
        self.mode = "AUTO.LOITER"
        self.armed = False
        self.failsafe = False
        self.statustext: list[tuple[int, str]] = []
        self.landed_state = ON_GROUND
        self._ground_since = 0.0
        self._armed_at = None
        self._took_off = False
        self._sp_last = -math.inf
        self._sp_stream_start = -math.inf
        self.att_target: AttitudeTarget | None = None
        self.pos_target: PositionTarget | None = None
        self._hold_pos = np.zeros(3)
        self._hold_yaw = 0.0
        self._land_z0 = 0.0
        self._ctrl = None
        self._ctrl_state = None
        self._ctrl_cfg = None
        # Requests still to answer "try again" (faults offboard_reject, arm_reject): a slow start.
        self.reject_offboard = 0
        self.reject_arm = 0
        # PX4 flies its own modes on its estimate, not on the truth: a callable giving (position,
        # velocity) error NED of the estimate it publishes (mavlink_server sets it from its
        # estimator); None: the truth.
        self.estimate_error = None
        # What EKF2 has (sitl/ekf.py Aiding; the server sets it): None, always a position.
        self.ekf = None
        self.mode_after_disarm = "AUTO.LOITER"
        self.descending = False  # in AUTO.LAND without a position: PX4's Descend, reported as LAND
        self.refuse_land = False  # fault land_refused: AUTO.LAND denied as without a local position
        self.apply_params()

    # ----------------------------------------------------------------- parameters
    def apply_params(self):
        self.v.gains[:] = inner_loop_gains(self.params).packed()
        p = self.params
        self.v.set_mass_scale(0, p["SIM_MASS_SCALE"][0] * self.v.dist_cfg.mass_scale)
        self.v.disturbances._wind[:] = np.asarray(self.v.dist_cfg.wind_ned_mps) + np.array(
            [p["SIM_WIND_N"][0], p["SIM_WIND_E"][0], p["SIM_WIND_D"][0]])
        self.v.disturbances.wind[:] = self.v.disturbances._wind
        cfg = ControlConfig()
        lim = cfg.limits
        self._ctrl_cfg = with_overrides(cfg, pid=pid_gains(p), rate_hz=1.0 / self.v.dt_s,
                                        limits=type(lim)(p["MPC_TILTMAX_AIR"][0], p["MPC_THR_MIN"][0],
                                                         max(p["MPC_THR_MAX"][0], p["MPC_THR_MIN"][0] + 0.05),
                                                         lim.thr_xy_margin, p["MPC_THR_HOVER"][0]))
        self._ctrl = build_controller(self._ctrl_cfg, 1, "pid")
        self._ctrl_state = None

    def warm_up(self):
        """Compile (or load) PX4's position controller and the physics now: done on the first AUTO
        mode mid-flight or the first step, a fresh install's compile stalls the simulator for
        seconds, which the node rightly takes for a dead link."""
        st = self._ctrl.init_state(self.pos[None], np.zeros((1, 3)))
        z = np.zeros((1, 3))
        self._ctrl.step(st, self.pos[None].copy(), Reference(self.pos[None].copy(), z, z), np.zeros(1), self.v.dt_s,
                        np.zeros(1))
        self.v.warm_up()
        # Small kernels first called mid-flight otherwise: the landed detector and the attitude
        # PX4 reports (each ~60-190 ms to compile cold here, a stall of the stream).
        on_ground(self.v.state, 0)
        quat_to_euler(1.0, 0.0, 0.0, 0.0)

    def pilot_mode(self, t: float, mode: str):
        """The pilot flips the RC mode switch: PX4 leaves OFFBOARD at once and holds in that mode."""
        if mode in ARMABLE:
            self.mode_after_disarm = mode
        self._set_mode(mode, f"RC: pilot selected {mode}")

    def reset_after_reboot(self, t: float):
        """Power cycle: motors stop, modes and setpoints are forgotten."""
        self.armed = False
        self.v.armed[0] = 0.0
        self.v.thrust_sp[0] = 0.0
        self.failsafe = False
        self.mode = "AUTO.LOITER"
        self.mode_after_disarm = "AUTO.LOITER"
        self.descending = False
        self._armed_at = None
        self._took_off = False
        self._sp_last = -math.inf
        self._sp_stream_start = -math.inf
        self.att_target = None
        self.pos_target = None
        self._ctrl = None
        self.statustext.append((6, "[boot] PX4 restarted"))

    def set_param(self, name: str, value) -> bool:
        if name not in self.params:
            return False
        self.params[name][0] = value
        self.apply_params()
        return True

    # ----------------------------------------------------------------- helpers
    def say(self, severity: int, text: str):
        self.statustext.append((severity, text[:50]))

    @property
    def pos(self):
        """Where PX4 believes it is: what its own modes hold, climb to and land from."""
        if self.estimate_error is None:
            return self.v.pos_ned_m[0]
        return self.v.pos_ned_m[0] + self.estimate_error()[0]

    @property
    def vel(self):
        if self.estimate_error is None:
            return self.v.vel_ned_mps[0]
        return self.v.vel_ned_mps[0] + self.estimate_error()[1]

    @property
    def yaw(self) -> float:
        return quat_to_euler(*self.v.quat[0])[2]

    def landed(self) -> bool:
        return self.landed_state == ON_GROUND

    def offboard_alive(self, t: float) -> bool:
        return t - self._sp_last <= OFFBOARD_ALIVE_S

    def _hold_here(self):
        self._hold_pos = self.pos.copy()
        self._hold_yaw = self.yaw
        self._ctrl_state = None

    def _set_mode(self, name: str, reason: str | None = None):
        if name != self.mode:
            self.mode = name
            self.descending = False
            if name in ("AUTO.LOITER", "POSCTL", "AUTO.LAND", "AUTO.TAKEOFF"):
                self._hold_here()
            if name == "AUTO.LAND":
                self._land_z0 = self.pos[2]
            if reason:
                self.say(INFO, reason)

    # ----------------------------------------------------------------- inputs
    def on_setpoint(self, t: float, att: AttitudeTarget | None = None, pos: PositionTarget | None = None):
        """Any setpoint is proof of life for offboard."""
        if t - self._sp_last > self.params["COM_OF_LOSS_T"][0]:
            self._sp_stream_start = t
        self._sp_last = t
        if att is not None:
            self.att_target, self.pos_target = att, None
        if pos is not None:
            self.pos_target, self.att_target = pos, None

    def arm(self, t: float, force: bool = False) -> int:
        if self.armed:
            return ACCEPTED
        reason = None
        if self.reject_arm > 0:
            self.reject_arm -= 1
            reason = "system not ready yet, try again"
        elif self.preflight_failure:
            reason = self.preflight_failure
        elif not self.landed() and not force:
            reason = "vehicle not landed"
        elif self.mode in ("AUTO.LAND", "AUTO.RTL"):
            reason = f"{self.mode} is not an arming mode"
        elif self.mode == "OFFBOARD" and not self.offboard_alive(t):
            reason = "no offboard signal"
        if reason is not None:
            self.say(CRITICAL, f"Arming denied: {reason}")
            return TEMPORARILY_REJECTED
        self.armed = True
        self.failsafe = False
        self._armed_at = t
        self._took_off = False
        self._ground_since = t
        self._hold_here()
        self.v.armed[0] = 1.0
        self.say(INFO, "Armed by external command")
        return ACCEPTED

    def disarm(self, t: float, force: bool = False, reason: str = "external command") -> int:
        if not self.armed:
            return ACCEPTED
        if not self.landed() and not force:
            self.say(CRITICAL, "Disarming denied: not landed")
            return TEMPORARILY_REJECTED
        self.armed = False
        self.v.armed[0] = 0.0
        self.v.thrust_sp[0] = 0.0
        self.say(INFO, f"Disarmed by {reason}")
        return ACCEPTED

    def set_mode(self, t: float, main: int, sub: int) -> int:
        name = mode_of(main, sub)
        if (main, sub) == (mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, 0):
            name = "AUTO.LOITER"  # AUTO without a sub mode: PX4 holds
        if name not in SUPPORTED:
            self.say(WARNING, f"Mode {name} not supported here")
            return UNSUPPORTED
        if name == "OFFBOARD":
            slow = self.reject_offboard > 0
            self.reject_offboard = max(0, self.reject_offboard - 1)
            if slow or not self.offboard_alive(t) or t - self._sp_stream_start < OFFBOARD_PREROLL_S:
                self.say(CRITICAL, "Switching to Offboard is currently not possible")
                return TEMPORARILY_REJECTED
        if name == "AUTO.TAKEOFF" and not self.armed:
            self.say(CRITICAL, "Takeoff denied: disarmed")
            return TEMPORARILY_REJECTED
        missing = self.missing_for(name) or ("local" if name == "AUTO.LAND" and self.refuse_land else None)
        if missing:
            # PX4's commander: "Switching to <mode> is currently not possible" and a DENIED ack; QGC
            # shows "No valid local position".
            self.say(CRITICAL, f"No valid {missing} position: {name} denied")
            return DENIED
        self.failsafe = False
        if name in ARMABLE:
            self.mode_after_disarm = name
        self._set_mode(name)
        return ACCEPTED

    def missing_for(self, name: str) -> str | None:
        """The estimate `name` needs and PX4 does not have ("local", "global"), or None."""
        if self.ekf is None:
            return None
        for need in MODE_NEEDS.get(name, ()):
            if need == "local" and not self.ekf.has_local_position:
                return "local"
            if need == "global" and not self.ekf.has_global_position:
                return "global"
        return None

    # ----------------------------------------------------------------- the loop
    def tick(self, t: float):
        """Run PX4's logic for the physics step that starts at t; sets the inner loop's setpoints."""
        self._update_landed(t)
        if self.armed:
            self._auto_disarm(t)
        if self.armed and self.mode == "OFFBOARD" and t - self._sp_last > self.params["COM_OF_LOSS_T"][0]:
            self._offboard_failsafe(t)
        if not self.armed:
            self.v.thrust_sp[0] = 0.0
            self._ctrl_state = None
            return
        if self.mode == "OFFBOARD":
            if self.att_target is not None:
                a = self.att_target
                self.v.use_rates[0] = 0.0 if not a.ignore_attitude else 1.0
                if not a.ignore_attitude:
                    self.v.q_sp[0] = a.q
                self.v.rates_sp[0] = a.rates if not a.ignore_rates else 0.0
                if not a.ignore_thrust:
                    self.v.thrust_sp[0] = a.thrust
                self._ctrl_state = None
                return
            if self.pos_target is not None:
                p = self.pos_target
                # the setpoint is in PX4's local frame, whose origin EKF2 put where it started
                origin = self.ekf.origin_ned_m if self.ekf is not None else 0.0
                pos = np.where(np.isnan(p.pos), self.pos, p.pos + origin)
                vel = np.where(np.isnan(p.vel), 0.0, p.vel)
                acc = np.where(np.isnan(p.acc), 0.0, p.acc)
                self._fly_to(pos, vel, acc, p.yaw if _given(p.yaw) else self.yaw, t)
                return
        if self.mode == "AUTO.LAND" and not self.descending and self.missing_for("AUTO.LAND"):
            self.descending = True  # the position went while landing: PX4's failsafe descends
            self.say(CRITICAL, "Failsafe activated: Descend")
        if self.mode == "AUTO.LAND" and self.descending:
            self._descend()
            return
        if self.mode == "AUTO.LAND":
            # Descend at MPC_LAND_SPEED; the setpoint runs a little below the floor so touchdown is firm.
            speed = self.params["MPC_LAND_SPEED"][0]
            self._land_z0 = min(0.5, self._land_z0 + speed * self.v.dt_s)
            self._fly_to(np.array([self._hold_pos[0], self._hold_pos[1], self._land_z0]),
                         np.array([0.0, 0.0, speed if self._land_z0 < 0.5 else 0.0]), np.zeros(3),
                         self._hold_yaw, t)
            return
        if self.mode == "AUTO.TAKEOFF":
            target = -self.params["MIS_TAKEOFF_ALT"][0]
            self._hold_pos[2] = max(target, self._hold_pos[2] - self.params["MPC_TKO_SPEED"][0] * self.v.dt_s)
            self._fly_to(self._hold_pos.copy(), np.zeros(3), np.zeros(3), self._hold_yaw, t)
            if abs(self.pos[2] - target) < 0.1:
                self._set_mode("AUTO.LOITER", "Takeoff finished")
            return
        # POSCTL with centred sticks (no RC here), AUTO.LOITER: hold where we are.
        self._fly_to(self._hold_pos.copy(), np.zeros(3), np.zeros(3), self._hold_yaw, t)

    def _fly_to(self, pos, vel, acc, yaw, t):
        """PX4's own position controller (mc_pos_control) on the EKF's estimate (`pos`)."""
        est_pos, est_vel = self.pos, self.vel  # the estimate now, read once
        if self._ctrl_state is None:
            self._ctrl_state = self._ctrl.init_state(est_pos[None], est_vel[None].copy())
        ref = Reference(pos[None], vel[None], acc[None])
        frozen = np.array([1.0 if self.landed() and pos[2] >= est_pos[2] - 0.05 else 0.0])
        # mc_pos_control damps on EKF2's velocity, not on its position's derivative: the velocity
        # loop is handed the estimate's velocity (its own error included, sitl/estimator.py)
        st = self._ctrl_state
        st = replace(st, observer=replace(st.observer, vel_mps=est_vel[None].copy()))
        self._ctrl_state, out = self._ctrl.step(st, est_pos[None].copy(), ref, np.array([yaw]),
                                                self.v.dt_s, frozen)
        self.v.use_rates[0] = 0.0
        self.v.q_sp[0] = out.setpoint.q[0]
        self.v.thrust_sp[0] = out.setpoint.thrust[0]
        if self.mode == "AUTO.LAND" and self.landed():
            self.v.thrust_sp[0] = self.params["MPC_THR_MIN"][0]

    def _descend(self):
        """PX4's Descend failsafe without a position: level, heading held, a constant acceleration down."""
        from clover_stsmc.geometry import euler_to_quat
        self.v.use_rates[0] = 0.0
        self.v.q_sp[0] = euler_to_quat(0.0, 0.0, self._hold_yaw)
        hover = self.params["MPC_THR_HOVER"][0]
        self.v.thrust_sp[0] = self.params["MPC_THR_MIN"][0] if self.landed() else \
            hover * (1.0 - DESCEND_ACCEL_MPS2 / 9.80665)

    def _update_landed(self, t: float):
        grounded = on_ground(self.v.state, 0) and abs(self.v.vel_ned_mps[0, 2]) < 0.05
        if not grounded:
            self._ground_since = None
            if self.landed_state == ON_GROUND:
                self.landed_state = IN_AIR
                if self.armed:
                    self._took_off = True
            if self.mode == "AUTO.LAND":
                self.landed_state = LANDING
            elif self.landed_state == LANDING:
                self.landed_state = IN_AIR
            return
        if self._ground_since is None:
            self._ground_since = t
        # PX4's land detector wants low thrust on the ground for a while.
        if t - self._ground_since > 0.3 or not self.armed:
            if self.landed_state != ON_GROUND:
                self.landed_state = ON_GROUND
                if self.armed:
                    self.say(INFO, "Landing detected")

    def _auto_disarm(self, t: float):
        if self.landed_state != ON_GROUND or self._ground_since is None:
            return
        on_ground_for = t - self._ground_since
        if self._took_off and on_ground_for > self.params["COM_DISARM_LAND"][0]:
            self.disarm(t, reason="auto disarm on land")
            if self.mode == "AUTO.LAND":
                self._set_mode(self.mode_after_disarm)
        elif not self._took_off and t - self._armed_at > self.params["COM_DISARM_PRFLT"][0]:
            self.disarm(t, reason="auto preflight disarming")

    def _offboard_failsafe(self, t: float):
        self.failsafe = True
        act = int(self.params["COM_OBL_RC_ACT"][0])
        self.say(CRITICAL, "Failsafe: offboard signal lost")
        if act in (6, 7):  # terminate, disarm
            self.disarm(t, force=True, reason="failsafe")
        elif act == 5 and not self.missing_for("AUTO.LOITER"):
            self._set_mode("AUTO.LOITER", "Failsafe activated: Hold")
        else:
            # Position/Altitude/Manual need RC and Return needs a home we do not model:
            # without RC, PX4 ends in Land.
            if self.missing_for("AUTO.LAND"):
                self._set_mode("AUTO.LAND", "Failsafe activated: Descend")
                self.descending = True
            else:
                self._set_mode("AUTO.LAND", "Failsafe activated: Land")
