"""The one typed configuration of clover-stsmc, loaded and validated from YAML here only.

Degrees appear only at this edge (``tilt_max_deg``); everything built from the
configuration is in SI units and radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from .control.controller import PidController, PositionController, StsmcController
from .control.adaptation import Ceilings
from .control.decoupling import ThrustLimits
from .control.gains import (
    ObserverGains, StsmcGains, levant_observer_gains, smoothing_width_m, super_twisting_gains,
)
from .control.pid import PidGains
from .yamlio import Fields, load_yaml

CONTROLLERS = ("stsmc", "pid")
PLACEMENTS = ("floor", "ceiling")  # vision.placement, as the Clover's aruco.launch
SMOOTHING = ("sat", "sign")
GAIN_KEYS = ("lambda1", "lambda2", "lambda3", "k1", "k2", "eps_m", "boundary_m_s")


@dataclass(frozen=True)
class LimitsConfig:
    tilt_max_deg: float = 45.0  # MPC_TILTMAX_AIR
    thr_min: float = 0.12  # MPC_THR_MIN
    thr_max: float = 1.0  # MPC_THR_MAX
    thr_xy_margin: float = 0.3  # MPC_THR_XY_MARG
    hover_thrust: float = 0.5  # MPC_THR_HOVER fallback when the autopilot does not say


@dataclass(frozen=True)
class ControlConfig:
    controller: str = "stsmc"
    rate_hz: float = 100.0
    disturbance_rate_bound_mps3: tuple = (2.0, 2.0, 2.0)  # L per axis
    disturbance_bound_mps2: float = 3.0  # D
    position_noise_m: float = 0.0  # expected std of the position measurement
    smoothing: str = "sat"  # observer disturbance channel: sat(e/eps) or sign(e)
    # The paper's eq. (28) cancels the observer's injection lambda2 |e|^(1/3) sign(e) in the
    # control, e the innovation the flight core's observer applies. Off by default: it buys
    # 10-25 % of tracking error for 2-2.6x the control's total variation (the chattering PX4's
    # attitude loop has to follow), measured in control/gains.py.
    cancel_observer_injection: bool = False
    c1: tuple = (1.5, 1.5, 3.0)
    # C per axis: the perturbation rate the super-twisting terms are sized for (k1 = 1.5 sqrt(C),
    # k2 = 1.1 C). The paper takes C = L; behind a lagged inner loop and a noisy estimate the cycle's
    # amplitude grows with C (docs/explanation/control-design.md, "Behind a real PX4"), so x and y
    # ship lower. z has no attitude loop behind it and tilts nothing: C 16 and c1 3 hold its sliding
    # variable against PX4's estimate's vertical wander (0.8 m, 10 s), which C 2 leaves at 0.2 m/s:
    # its error there 9.8 -> 6.5 cm.
    # None: C = L.
    sta_rate_bound_mps3: tuple | None = (0.5, 0.5, 16.0)
    # The inner loop's lag the super-twisting terms look ahead by (control/stsmc.py); 0 on an axis:
    # eq. (28) as the paper has it. PX4's attitude loop: t63 0.15-0.2 s; the thrust is direct.
    inner_loop_lead_s: tuple = (0.15, 0.15, 0.0)
    # The generalized STA's linear terms beyond |s| = 1 / beta^2 (control/stsmc.py), per axis,
    # (m/s)^(-1/2); 0: the plain STA. They give the low-C law back a far-off vehicle's pull (a gust).
    sta_linear_beta: tuple = (2.0, 2.0, 0.0)
    # Per axis, m/s: inside |sigma| < boundary both super-twisting terms are linear (sqrt|sigma| ->
    # sigma / sqrt(boundary), sign -> sigma / boundary), so their small-signal gain is finite. The
    # square root's infinite slope at 0 is what kept a 1.8 Hz line on the SIH loop with a perfect
    # estimate (docs/notes/control-lag.md, "The boundary layer"); 0: the plain STA.
    sta_boundary_m_s: tuple = (0.1, 0.1, 0.1)
    # Ceilings per axis for the observer's L and the STA's C while the pose is clean and the
    # observer falls behind (control/adaptation.py): gusts on a motion-capture pose. Equal to L
    # and C (or null): fixed gains. Never above L, C on a pose as noisy as PX4's EKF2.
    adaptive_rate_bound_max_mps3: tuple | None = (8.0, 8.0, 2.0)
    adaptive_sta_rate_bound_max_mps3: tuple | None = (1.0, 1.0, 16.0)
    # The airframe's linear drag per unit mass, 1/s per axis (PX4 SIH: SIH_KDV / SIH_MASS = 1): the
    # observer predicts with it, so it does not have to learn a disturbance that follows the vehicle's
    # own velocity, which put a 1.6 Hz line in the camera dry run (docs/notes/control-lag.md). 0: the drag
    # is left to the disturbance estimate. None (not given): a dry run and a campaign take the
    # simulated airframe's on x, y (with_airframe_drag); a real flight 0 (`clover-stsmc design` fits it).
    drag_per_s: tuple | None = None
    # The observer's boundary layer (sat(e / eps) in its disturbance channel) on a noisy pose: eps =
    # this x the innovations' white part, per axis, never below the configured eps (a clean pose
    # keeps that: control/adaptation.py). 0: the configured eps always. 1.5 on x, y: the dirty
    # tilt's margin (1.51 -> 1.42x the PID's over seeds 0-6) bought with the paper case's RMS
    # (11.6 -> 13.5 cm), whose 0.2x target no width reaches (docs/notes/control-lag.md).
    eps_per_white_noise: tuple = (1.5, 1.5, 1.0)
    # Per axis, m: the least eps the observer's disturbance channel takes (L's own width, a few um,
    # where this is smaller). z: 2 cm, with which the vertical law's higher C (16) does not chatter
    # on the rotors' lag (a 1.56 Hz line in the thrust on the clean helix without it).
    smoothing_min_m: tuple = (0.0, 0.0, 0.02)
    # Per axis, m: the least eps on an estimator's published pose (--pose mavlink: PX4's EKF2). Its
    # error is slow, not white, and its white part (1 mm on a real PX4 SIH, 2 mm simulated) sizes no
    # layer: on it the observer's disturbance channel is a linear one of gain lambda3 / eps, slow
    # enough not to hand the estimate's 0.3-3 Hz wander to the tilt. 10 cm on x, y: tilt p95 7.2 ->
    # 5.5 deg (px4-sih), 10.6 -> 6.7 (vision); 5 cm on z: the vertical 0.5-3 Hz motion 4 -> 2.5 cm,
    # where 10 cm buys 0.1-0.3 cm of helix RMS but takes a payload in 1 s slower
    # (docs/notes/law-on-px4-estimate.md). A clean pose (motion capture to the node, a simulator's
    # truth) keeps smoothing_min_m.
    estimate_eps_min_m: tuple = (0.1, 0.1, 0.05)
    gains: dict = field(default_factory=dict)  # explicit overrides, each (x, y, z)
    limits: LimitsConfig = LimitsConfig()
    pid: PidGains = PidGains()

    @property
    def dt_s(self) -> float:
        return 1.0 / self.rate_hz


POSE_SOURCES = ("mavlink", "sitl", "aruco")


@dataclass(frozen=True)
class NodeConfig:
    connection: str = "udpin:127.0.0.1:14540"  # PX4 SITL's offboard port; the Clover: serial:/dev/ttyAMA0:921600
    system_id: int = 1
    component_id: int = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
    target_system: int = 0  # 0: the first PX4 that heartbeats
    pose: str = "mavlink"
    pose_coast_s: float = 0.25  # pose older than this: the observer coasts, integrators held
    pose_timeout_s: float = 1.0  # older than this: hand over to PX4 (on_pose_loss)
    on_pose_loss: str = "land"  # land (AUTO.LAND) or hold (AUTO.LOITER)
    resync_m: float = 0.25  # innovation beyond which the observer restarts at the measurement
    # pose mavlink: > 0 blends LOCAL_POSITION_NED's position with its own velocity, a complementary
    # filter crossing over here (rad/s; node/pose.py VelocityBlend); 0: the position as published.
    # Off: a real EKF2's velocity is off its own position's derivative by 0.16-0.30 m/s RMS over
    # seconds, which the blend integrates into 0.13-0.32 m of offset from PX4's position, and it is no
    # closer to the truth in 0.5-25 Hz than the position is (docs/notes/law-on-px4-estimate.md).
    pose_velocity_blend_rad_s: float = 0.0
    # Oscillation failsafe (oscillation.py): a tilt setpoint whose 0.5-3 Hz RMS stays above this for 2 s
    # backs the super-twisting gains off, 3 s more hands over to AUTO.LOITER. 0 turns it off.
    oscillation_tilt_rms_deg: float = 7.0
    heartbeat_timeout_s: float = 2.0
    preflight_timeout_s: float = 15.0
    min_battery_pct: float = 20.0
    max_preflight_tilt_deg: float = 20.0
    preroll_s: float = 1.0  # setpoints streamed before asking for OFFBOARD
    land_timeout_s: float = 90.0
    log_dir: str = "flight-logs"
    signing_key: str | None = None  # MAVLink 2 signing key file (chmod 600)
    sitl_pose_noise_m: float = 0.0
    sitl_pose_latency_s: float = 0.0
    sitl_pose_rate_hz: float = 50.0


@dataclass(frozen=True)
class VisionConfig:
    map: str | None = None  # .yaml or Clover .txt; shipped: map, cmit
    dictionary: str | None = None  # for a Clover .txt map, which cannot name it (default DICT_4X4_250)
    camera: str | None = None  # /dev/video0, gst:..., file, folder, sitl:HOST:PORT
    camera_info: str | None = None  # ROS camera_info YAML; default: the Clover 4.2 camera
    rescale_camera_info: bool = False  # fit the calibration to the frames' size (same aspect)
    width: int = 320
    height: int = 240
    fps: float = 40.0
    # base_link (FLU) -> camera optical, as the Clover's launch files: x y z yaw pitch roll. The
    # default follows `placement`: looking down, or up at a ceiling (vision/camera.py).
    extrinsics: tuple = (0.05, 0.0, -0.07, -math.pi / 2, 0.0, math.pi)
    # floor | ceiling: where the markers are. On a ceiling the map frame's z points down, as the
    # Clover's placement: ceiling flips aruco_map; ceiling_height_m is the map's height above the
    # floor (the node's NED origin stays on the floor, its heights above it).
    placement: str = "floor"
    ceiling_height_m: float | None = None
    known_tilt: str = "auto"  # auto | always | never
    max_reprojection_px: float = 2.0
    max_speed_mps: float = 5.0
    corner_refinement: str = "contour"
    forward_to_px4: bool = True  # VISION_POSITION_ESTIMATE, for PX4's own modes after a handover

    def __post_init__(self):
        # The Clover's mounting for the placement, where the other placement's default was left:
        # a camera looking down cannot see a ceiling's markers, nor one looking up a floor's.
        from .vision.camera import CLOVER_EXTRINSICS, CLOVER_EXTRINSICS_UP

        want, other = ((CLOVER_EXTRINSICS_UP, CLOVER_EXTRINSICS) if self.placement == "ceiling"
                       else (CLOVER_EXTRINSICS, CLOVER_EXTRINSICS_UP))
        if tuple(self.extrinsics) == other:
            object.__setattr__(self, "extrinsics", want)


@dataclass(frozen=True)
class Config:
    control: ControlConfig = ControlConfig()
    node: NodeConfig = NodeConfig()
    vision: VisionConfig = VisionConfig()
    source: str = "<defaults>"


def parse_vision(f: Fields) -> VisionConfig:
    d = VisionConfig()
    ext = f.raw("extrinsics", list(d.extrinsics))
    if not isinstance(ext, list) or len(ext) != 6 or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in ext):
        f.fail("extrinsics", "must be [x, y, z, yaw, pitch, roll] (m, rad) of base_link -> camera optical frame")
    cfg = VisionConfig(
        map=f.text("map", d.map),
        dictionary=f.text("dictionary", d.dictionary),
        camera=f.text("camera", d.camera),
        camera_info=f.text("camera_info", d.camera_info),
        rescale_camera_info=f.boolean("rescale_camera_info", d.rescale_camera_info),
        width=f.number("width", d.width, 16, 8192, integer=True),
        height=f.number("height", d.height, 16, 8192, integer=True),
        fps=f.number("fps", d.fps, 0.5, 1000),
        extrinsics=tuple(float(v) for v in ext),
        known_tilt=f.choice("known_tilt", d.known_tilt, ("auto", "always", "never")),
        max_reprojection_px=f.number("max_reprojection_px", d.max_reprojection_px, 0.1, 50),
        max_speed_mps=f.number("max_speed_mps", d.max_speed_mps, 0.1, 50),
        corner_refinement=f.choice("corner_refinement", d.corner_refinement, ("contour", "subpix", "none", "apriltag")),
        forward_to_px4=f.boolean("forward_to_px4", d.forward_to_px4),
        placement=f.choice("placement", d.placement, PLACEMENTS),
        ceiling_height_m=(f.number("ceiling_height_m", 0.0, 0.5, 100.0, lo_open=True)
                          if f.has("ceiling_height_m") else None),
    )
    if cfg.placement == "ceiling" and cfg.ceiling_height_m is None:
        f.fail("ceiling_height_m", "placement: ceiling needs the ceiling's height above the floor in metres "
               "(e.g. ceiling_height_m: 3.0)")
    from .vision.camera import optical_axis_down

    down = optical_axis_down(tuple(float(v) for v in ext)) if f.has("extrinsics") else None
    # A camera looking sideways (at markers on a wall) is either's; straight away from the markers, neither's.
    if down is not None and (cfg.placement == "ceiling" and down > 0.5 or cfg.placement == "floor" and down < -0.5):
        looks = "down" if down > 0.5 else "up"
        f.fail("extrinsics", f"the camera looks {looks} but the markers are on the {cfg.placement}: point it "
               f"{'up' if cfg.placement == 'ceiling' else 'down'} (omit extrinsics for the Clover's), or set "
               f"placement to where the markers are")
    f.done()
    return cfg


def parse_node(f: Fields) -> NodeConfig:
    d = NodeConfig()
    cfg = NodeConfig(
        connection=f.text("connection", d.connection),
        system_id=f.number("system_id", d.system_id, 1, 255, integer=True),
        component_id=f.number("component_id", d.component_id, 1, 255, integer=True),
        target_system=f.number("target_system", d.target_system, 0, 255, integer=True),
        pose=f.choice("pose", d.pose, POSE_SOURCES),
        pose_coast_s=f.number("pose_coast_s", d.pose_coast_s, 0.0, 10.0, lo_open=True),
        pose_timeout_s=f.number("pose_timeout_s", d.pose_timeout_s, 0.05, 30.0),
        on_pose_loss=f.choice("on_pose_loss", d.on_pose_loss, ("land", "hold")),
        resync_m=f.number("resync_m", d.resync_m, 0.02, 100.0),
        pose_velocity_blend_rad_s=f.number("pose_velocity_blend_rad_s", d.pose_velocity_blend_rad_s, 0.0, 1000.0),
        oscillation_tilt_rms_deg=f.number("oscillation_tilt_rms_deg", d.oscillation_tilt_rms_deg, 0.0, 90.0),
        heartbeat_timeout_s=f.number("heartbeat_timeout_s", d.heartbeat_timeout_s, 0.5, 30.0),
        preflight_timeout_s=f.number("preflight_timeout_s", d.preflight_timeout_s, 1.0, 600.0),
        min_battery_pct=f.number("min_battery_pct", d.min_battery_pct, 0.0, 100.0),
        max_preflight_tilt_deg=f.number("max_preflight_tilt_deg", d.max_preflight_tilt_deg, 1.0, 60.0),
        preroll_s=f.number("preroll_s", d.preroll_s, 0.2, 10.0),
        land_timeout_s=f.number("land_timeout_s", d.land_timeout_s, 5.0, 3600.0),
        log_dir=f.text("log_dir", d.log_dir),
        signing_key=f.text("signing_key", d.signing_key),
        sitl_pose_noise_m=f.number("sitl_pose_noise_m", d.sitl_pose_noise_m, 0.0, 1.0),
        sitl_pose_latency_s=f.number("sitl_pose_latency_s", d.sitl_pose_latency_s, 0.0, 1.0),
        sitl_pose_rate_hz=f.number("sitl_pose_rate_hz", d.sitl_pose_rate_hz, 1.0, 1000.0),
    )
    f.done()
    if cfg.pose_coast_s >= cfg.pose_timeout_s:
        f.fail("pose_coast_s", f"must be below pose_timeout_s ({cfg.pose_timeout_s:g}), got {cfg.pose_coast_s:g}")
    return cfg


def parse_control(f: Fields) -> ControlConfig:
    d = ControlConfig()
    lim_f = f.sub("limits")
    lim = LimitsConfig(
        tilt_max_deg=lim_f.number("tilt_max_deg", d.limits.tilt_max_deg, 0, 89, lo_open=True),
        thr_min=lim_f.number("thr_min", d.limits.thr_min, 0, 0.9),
        thr_max=lim_f.number("thr_max", d.limits.thr_max, 0.1, 1.0),
        thr_xy_margin=lim_f.number("thr_xy_margin", d.limits.thr_xy_margin, 0, 1),
        hover_thrust=lim_f.number("hover_thrust", d.limits.hover_thrust, 0.05, 0.95),
    )
    lim_f.done()
    if lim.thr_min >= lim.thr_max:
        lim_f.fail("thr_min", f"must be below thr_max ({lim.thr_max:g}), got {lim.thr_min:g}")
    if not lim.thr_min < lim.hover_thrust < lim.thr_max:
        lim_f.fail("hover_thrust", f"must lie between thr_min and thr_max, got {lim.hover_thrust:g}")
    g_f = f.sub("gains")
    gains = {k: g_f.vector3(k, None, 0.0) for k in GAIN_KEYS if g_f.has(k)}
    g_f.done()
    pid_f = f.sub("pid")
    pid = PidGains(**{fl.name: pid_f.number(fl.name, fl.default, 0.0) for fl in fields(PidGains)})
    pid_f.done()
    cfg = ControlConfig(
        controller=f.choice("controller", d.controller, CONTROLLERS),
        rate_hz=f.number("rate_hz", d.rate_hz, 10, 1000),
        disturbance_rate_bound_mps3=f.vector3("disturbance_rate_bound_mps3", d.disturbance_rate_bound_mps3, 0, 1000, lo_open=True),
        disturbance_bound_mps2=f.number("disturbance_bound_mps2", d.disturbance_bound_mps2, 0, 100, lo_open=True),
        position_noise_m=f.number("position_noise_m", d.position_noise_m, 0, 1),
        smoothing=f.choice("smoothing", d.smoothing, SMOOTHING),
        cancel_observer_injection=f.boolean("cancel_observer_injection", d.cancel_observer_injection),
        c1=f.vector3("c1", d.c1, 0, 50, lo_open=True),
        sta_rate_bound_mps3=(None if f.has("sta_rate_bound_mps3") and f.raw("sta_rate_bound_mps3") is None
                             else f.vector3("sta_rate_bound_mps3", d.sta_rate_bound_mps3, 0, 1000, lo_open=True)),
        inner_loop_lead_s=f.vector3("inner_loop_lead_s", d.inner_loop_lead_s, 0, 1),
        sta_linear_beta=f.vector3("sta_linear_beta", d.sta_linear_beta, 0, 100),
        sta_boundary_m_s=f.vector3("sta_boundary_m_s", d.sta_boundary_m_s, 0, 10),
        eps_per_white_noise=f.vector3("eps_per_white_noise", d.eps_per_white_noise, 0, 10),
        smoothing_min_m=f.vector3("smoothing_min_m", d.smoothing_min_m, 0, 1),
        estimate_eps_min_m=f.vector3("estimate_eps_min_m", d.estimate_eps_min_m, 0, 1),
        drag_per_s=(None if not f.has("drag_per_s") or f.raw("drag_per_s") is None
                    else f.vector3("drag_per_s", (0.0, 0.0, 0.0), 0, 100)),
        adaptive_rate_bound_max_mps3=_optional_vector3(f, "adaptive_rate_bound_max_mps3", d.adaptive_rate_bound_max_mps3),
        adaptive_sta_rate_bound_max_mps3=_optional_vector3(f, "adaptive_sta_rate_bound_max_mps3",
                                                           d.adaptive_sta_rate_bound_max_mps3),
        gains=gains, limits=lim, pid=pid,
    )
    f.done()
    return cfg


def airframe_drag_per_s(airframe) -> tuple:
    """A simulated airframe's linear drag per unit mass on x, y (1/s); z left to the disturbance
    estimate (modelled on z too, the vertical error on PX4's estimate grew: 11.0 -> 13.1 cm)."""
    d = float(airframe.drag_linear_n_s_per_m) / float(airframe.mass_kg)
    return (d, d, 0.0)


def with_airframe_drag(cfg, airframe):
    """cfg (a Config or a ControlConfig) with the airframe's drag where drag_per_s was not given."""
    cc = cfg.control if isinstance(cfg, Config) else cfg
    if cc.drag_per_s is not None:
        return cfg
    cc = replace(cc, drag_per_s=airframe_drag_per_s(airframe))
    return replace(cfg, control=cc) if isinstance(cfg, Config) else cc


def _optional_vector3(f, key: str, default):
    """A per-axis bound that null switches off."""
    if f.has(key) and f.raw(key) is None:
        return None
    return f.vector3(key, default, 0, 1000, lo_open=True)


def load_config(path: str | Path | None) -> Config:
    """Load and validate a configuration file; None gives the defaults."""
    if path is None:
        return Config()
    src = str(path)
    root = Fields(load_yaml(path, "configuration"), src, "")
    control = parse_control(root.sub("control"))
    node = parse_node(root.sub("node"))
    vision = parse_vision(root.sub("vision"))
    root.done()
    return Config(control=control, node=node, vision=vision, source=src)


def paper_design(cfg: ControlConfig) -> ControlConfig:
    """The paper's own law: C = L, no lead, no linear terms, no boundary layer (its simulation has no
    inner-loop lag), one c1 on every axis, the observer's eps L's own (no floor, not sized to a
    noise) and no drag model."""
    return replace(cfg, sta_rate_bound_mps3=None, inner_loop_lead_s=(0.0, 0.0, 0.0), sta_linear_beta=(0.0, 0.0, 0.0),
                   sta_boundary_m_s=(0.0, 0.0, 0.0), adaptive_rate_bound_max_mps3=None,
                   adaptive_sta_rate_bound_max_mps3=None, c1=(cfg.c1[0],) * 3, smoothing_min_m=(0.0, 0.0, 0.0),
                   eps_per_white_noise=(0.0, 0.0, 0.0), drag_per_s=(0.0, 0.0, 0.0))


def with_overrides(cfg: ControlConfig, **kw) -> ControlConfig:
    """Command-line flags win over the file; None means 'not given'."""
    return replace(cfg, **{k: v for k, v in kw.items() if v is not None})


def observer_gains(cfg: ControlConfig, n: int = 1) -> ObserverGains:
    L = cfg.disturbance_rate_bound_mps3
    l1, l2, l3 = levant_observer_gains(L)
    eps = smoothing_width_m(L, cfg.dt_s, cfg.position_noise_m) if cfg.smoothing == "sat" else 0.0
    if cfg.smoothing == "sat":
        eps = np.maximum(eps, np.asarray(cfg.smoothing_min_m, float))
    g = cfg.gains
    return ObserverGains.make(
        g.get("lambda1", l1), g.get("lambda2", l2), g.get("lambda3", l3),
        g.get("eps_m", eps) if cfg.smoothing == "sat" else 0.0,
        2.0 * cfg.disturbance_bound_mps2, n=n, drag_per_s=cfg.drag_per_s or 0.0,
    )


def stsmc_gains(cfg: ControlConfig, n: int = 1) -> StsmcGains:
    C = cfg.disturbance_rate_bound_mps3 if cfg.sta_rate_bound_mps3 is None else cfg.sta_rate_bound_mps3
    k1, k2 = super_twisting_gains(C)
    g = cfg.gains
    return StsmcGains.make(cfg.c1, g.get("k1", k1), g.get("k2", k2), g.get("boundary_m_s", cfg.sta_boundary_m_s),
                           cfg.disturbance_bound_mps2, 1.0 if cfg.cancel_observer_injection else 0.0,
                           cfg.inner_loop_lead_s, cfg.sta_linear_beta, n=n)


def adaptation_ceilings(cfg: ControlConfig, n: int = 1, L=None, C=None, eps_m=None):
    """control/adaptation.py's ceilings over cfg's L and C (or the L and C given, (n, 3): a
    campaign's drawn ones), or None: no ceiling given, or gains set explicitly (an explicit k1 or
    lambda means those gains, not a range)."""
    if cfg.adaptive_rate_bound_max_mps3 is None and cfg.adaptive_sta_rate_bound_max_mps3 is None:
        return None
    if any(k in cfg.gains for k in ("lambda1", "lambda2", "lambda3", "k1", "k2")):
        return None
    if L is None:
        L = np.asarray(cfg.disturbance_rate_bound_mps3, float)
    if C is None:
        C = L if cfg.sta_rate_bound_mps3 is None else np.asarray(cfg.sta_rate_bound_mps3, float)
    L_max = L if cfg.adaptive_rate_bound_max_mps3 is None else cfg.adaptive_rate_bound_max_mps3
    C_max = C if cfg.adaptive_sta_rate_bound_max_mps3 is None else cfg.adaptive_sta_rate_bound_max_mps3
    if eps_m is None:
        eps_m = observer_gains(cfg, n).eps_m
    c = Ceilings.make(L, L_max, C, C_max, n, eps_base=eps_m,
                      eps_per_white=cfg.eps_per_white_noise if cfg.smoothing == "sat" else 0.0,
                      eps_estimate_min=cfg.estimate_eps_min_m if cfg.smoothing == "sat" else 0.0)
    return c if c.active else None


def thrust_limits(cfg: ControlConfig, n: int = 1, hover_thrust: float | np.ndarray | None = None) -> ThrustLimits:
    lim = cfg.limits
    return ThrustLimits.make(math.radians(lim.tilt_max_deg), lim.thr_min, lim.thr_max, lim.thr_xy_margin,
                             lim.hover_thrust if hover_thrust is None else hover_thrust, n=n)


def build_controller(cfg: ControlConfig, n: int = 1, name: str | None = None,
                     hover_thrust=None) -> PositionController:
    """The controller the configuration names (or `name`), for n vehicles."""
    name = name or cfg.controller
    obs, lim = observer_gains(cfg, n), thrust_limits(cfg, n, hover_thrust)
    if name == "stsmc":
        ctrl = StsmcController(obs, stsmc_gains(cfg, n), lim)
        ctrl.ceilings = adaptation_ceilings(cfg, n)
        return ctrl
    if name == "pid":
        return PidController(obs, cfg.pid, lim)
    raise ValueError(f"unknown controller {name!r}; choose one of {', '.join(CONTROLLERS)}")
