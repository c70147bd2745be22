"""Simulator scenarios in YAML: airframe, rates, disturbances, the estimator PX4 publishes, sensor noise,
injected failures."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from clover_stsmc.yamlio import Fields, load_yaml

from .camera import CameraConfig
from .disturbances import DisturbanceConfig
from .estimator import MODELS, NAMES, EstimatorConfig


@dataclass(frozen=True)
class Scenario:
    airframe: str = "clover4"
    rate_hz: float = 250.0
    seed: int = 0
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)
    position_noise_m: float = 0.0
    attitude_noise_rad: float = 0.0
    preflight_failure: str | None = None
    spawn_ned_m: tuple = (0.0, 0.0)  # where the vehicle stands at start (north, east)
    map: str | None = None  # marker map the synthetic camera renders (None: no camera)
    camera_info: str | None = None  # the camera's calibration (default: the Clover 4.2 camera)
    camera: CameraConfig = field(default_factory=CameraConfig)
    faults: tuple = ()  # sitl.faults.Fault, on a schedule
    estimator: EstimatorConfig = field(default_factory=lambda: MODELS["truth"])  # what LOCAL_POSITION_NED carries
    # An external-vision feed of EKF2's own (motion capture: the truth at this rate, Hz) for the
    # `vision` estimator when no node camera feeds it; 0: none (sitl/ekf.py).
    vision_feed_hz: float = 0.0


# A simulator nobody said anything about is as dirty as a real PX4 SIH: the node's field
# failure showed only there. Scenario() itself stays the truth on the clover4 airframe, for the
# tests that need it; this is what `clover-stsmc fly --sitl`, `clover-stsmc sitl` and a scenario
# file without `airframe:` / `estimator:` get.
DRY_RUN = Scenario(airframe="sih", estimator=MODELS["px4-sih"])
# What the simulated EKF2 on vision alone is fed when no camera feeds it: an external vision system
# (motion capture: the truth at this rate, 5 mm of noise), as `fly --sitl --estimator vision` does.
VISION_FEED_HZ = 30.0


def parse_estimator(f: Fields, key: str = "estimator", default: str = "truth") -> EstimatorConfig:
    """`estimator: px4-sih`, or a mapping `{model: px4-sih, horizontal_std_m: 0.3, ...}` overriding
    the model's figures (sitl/estimator.py states them)."""
    v = f.raw(key, default)
    if isinstance(v, str):
        if v not in MODELS:
            f.fail(key, f"must be one of {', '.join(NAMES)}; got {v!r}")
        return MODELS[v]
    ef = f.sub(key)
    base = MODELS[ef.choice("model", "truth", NAMES)]
    kw = {}
    for name, hi in (("horizontal_std_m", 10), ("vertical_std_m", 10), ("white_pos_std_m", 1),
                     ("white_vel_std_mps", 5), ("delay_s", 1), ("update_hz", 1000)):
        kw[name] = ef.number(name, getattr(base, name), 0, hi)
    for name in ("horizontal_tau_s", "vertical_tau_s", "smoothing_s"):
        kw[name] = ef.number(name, getattr(base, name), 0, 1000, lo_open=True)
    kw["vertical_smoothing_s"] = ef.number("vertical_smoothing_s", base.vertical_smoothing_s, 0, 1000)  # 0: smoothing_s
    ef.done()
    from dataclasses import replace
    return replace(base, **kw)


def load_scenario(path: str | Path | None) -> Scenario:
    if path is None:
        return DRY_RUN
    src = str(path)
    f = Fields(load_yaml(path, "scenario"), src, "")
    d = DRY_RUN
    df = f.sub("disturbance")
    dd = DisturbanceConfig()
    dist = DisturbanceConfig(
        sinusoid_amplitude_mps2=df.vector3("sinusoid_amplitude_mps2", dd.sinusoid_amplitude_mps2, -20, 20),
        sinusoid_omega_rad_s=df.number("sinusoid_omega_rad_s", dd.sinusoid_omega_rad_s, 0, 100),
        wind_ned_mps=df.vector3("wind_ned_mps", dd.wind_ned_mps, -30, 30),
        # one std for all axes, or [north, east, down]
        gust_std_mps=(df.vector3("gust_std_mps", dd.gust_std_mps, 0, 20)
                      if isinstance(df.data.get("gust_std_mps"), list) else df.number("gust_std_mps", dd.gust_std_mps, 0, 20)),
        gust_time_constant_s=df.number("gust_time_constant_s", dd.gust_time_constant_s, 0, 100, lo_open=True),
        mass_scale=df.number("mass_scale", dd.mass_scale, 0.3, 3.0),
        hover_throttle_error=df.number("hover_throttle_error", dd.hover_throttle_error, -0.5, 0.5),
    )
    df.done()
    nf = f.sub("noise")
    sc = Scenario(
        airframe=f.text("airframe", d.airframe),
        rate_hz=f.number("rate_hz", d.rate_hz, 100, 2000),
        seed=f.number("seed", d.seed, 0, 2**31, integer=True),
        disturbance=dist,
        position_noise_m=nf.number("position_m", d.position_noise_m, 0, 1),
        attitude_noise_rad=nf.number("attitude_rad", d.attitude_noise_rad, 0, 0.5),
        preflight_failure=f.text("preflight_failure", None),
        vision_feed_hz=f.number("vision_feed_hz", d.vision_feed_hz, 0, 500),
    )
    nf.done()
    cf = f.sub("camera")
    dc = CameraConfig()

    def ids(key):
        v = cf.raw(key, [])
        if not isinstance(v, list) or not all(isinstance(i, int) and not isinstance(i, bool) and i >= 0 for i in v):
            cf.fail(key, "must be a list of marker ids")
        return tuple(v)
    cam = CameraConfig(
        rate_hz=cf.number("rate_hz", dc.rate_hz, 0.5, 500),
        latency_s=cf.number("latency_s", dc.latency_s, 0, 2),
        latency_jitter_s=cf.number("latency_jitter_s", dc.latency_jitter_s, 0, 2),
        blur_sigma_px=cf.number("blur_sigma_px", dc.blur_sigma_px, 0, 20),
        noise_std=cf.number("noise_std", dc.noise_std, 0, 100),
        exposure=cf.number("exposure", dc.exposure, 0.05, 5),
        occluded_ids=ids("occluded_ids"),
        ghost_ids=ids("ghost_ids"),
        width=cf.number("width", dc.width, 16, 4096, integer=True),
        height=cf.number("height", dc.height, 16, 4096, integer=True),
        raised_m=cf.number("raised_m", dc.raised_m, 0, 5),
        placement=cf.choice("placement", dc.placement, ("floor", "ceiling")),
        ceiling_m=cf.number("ceiling_m", dc.ceiling_m, 0.5, 100, lo_open=True),
    )
    map_path = cf.text("map", None)
    cam_info = cf.text("camera_info", None)
    cf.done()
    from .faults import parse_faults
    faults = parse_faults(f.raw("faults", None), f)
    estimator = parse_estimator(f, default=d.estimator.model)
    spawn = f.raw("spawn_ned_m", [0.0, 0.0])
    if not isinstance(spawn, list) or len(spawn) != 2 or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and abs(v) < 1e4 for v in spawn):
        f.fail("spawn_ned_m", "must be [north, east] in metres")
    f.done()
    from dataclasses import replace
    return replace(sc, camera=cam, map=map_path, camera_info=cam_info, spawn_ned_m=tuple(map(float, spawn)),
                   faults=faults, estimator=estimator)
