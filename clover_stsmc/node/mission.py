"""Missions: take off, fly one trajectory, land. From a YAML file or from flags.

Positions in files are in the **map frame** (the Clover's aruco_map: x to the
map's right, y to its top, z up, metres, origin at the map's origin). We take
the map's x as east and its y as north, so

    NED = (y_map, x_map, -z_map)

which is how PX4's local frame lines up with an external-vision frame given
in ENU (as the Clover's stack sends it). Trajectories built from flags (the
helix, circle, figure-eight, hover) are centred on the take-off point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..trajectories import FigureEight, Helix, Hover, RampIn, Trajectory, Waypoints
from ..yamlio import Fields, load_yaml

TRAJECTORIES = ("helix", "circle", "figure8", "hover", "waypoints")


def map_to_ned(p_map) -> np.ndarray:
    p = np.asarray(p_map, dtype=float)
    return np.stack([p[..., 1], p[..., 0], -p[..., 2]], axis=-1)


def ned_to_map(p_ned) -> np.ndarray:
    p = np.asarray(p_ned, dtype=float)
    return np.stack([p[..., 1], p[..., 0], -p[..., 2]], axis=-1)


@dataclass(frozen=True)
class Mission:
    trajectory: str = "helix"
    radius_m: float = 1.0
    pitch_m: float = 0.1  # climb per radian (eq. 30's b)
    omega_rad_s: float = 0.5
    altitude_m: float = 2.0  # above the take-off point, where the trajectory starts
    duration_s: float = 30.0
    waypoints_map_m: tuple = ()  # for "waypoints": [[x, y, z], ...] in the map frame
    speed_mps: float = 0.5  # waypoints' cruise speed (the Clover's navigate default)
    accel_mps2: float = 0.5
    takeoff_speed_mps: float = 0.5
    ramp_speed_mps: float = 0.5  # how fast the reference may move to join the trajectory
    hover_after_takeoff_s: float = 1.0

    def describe(self) -> str:
        if self.trajectory == "waypoints":
            return f"waypoints ({len(self.waypoints_map_m)}) at {self.speed_mps:g} m/s"
        if self.trajectory == "hover":
            return f"hover {self.duration_s:g} s at {self.altitude_m:g} m"
        return (f"{self.trajectory} r={self.radius_m:g} m, b={self.pitch_m:g} m/rad, w={self.omega_rad_s:g} rad/s, "
                f"{self.altitude_m:g} m up, {self.duration_s:g} s")


@dataclass
class FlightPlan:
    """The whole reference in NED, as functions of time since take-off started."""

    home_ned_m: np.ndarray
    takeoff: Trajectory
    takeoff_s: float
    fly: Trajectory
    fly_s: float

    def sample(self, t_s: float):
        if t_s < self.takeoff_s:
            return self.takeoff.sample(t_s)
        return self.fly.sample(min(t_s - self.takeoff_s, self.fly_s))


def plan(m: Mission, home_ned_m, map_offset_ned_m=None) -> FlightPlan:
    """The plan from the take-off point `home_ned_m` in the node's frame. `map_offset_ned_m`: the map
    frame minus the node's (the camera's alignment at its first pose, when PX4's position stood in
    before it); waypoints, given in the map frame, are shifted by it."""
    home = np.asarray(home_ned_m, dtype=float).reshape(3)
    top = home + np.array([0.0, 0.0, -m.altitude_m])
    shift = np.zeros(3) if map_offset_ned_m is None else np.asarray(map_offset_ned_m, dtype=float).reshape(3)
    if m.trajectory == "waypoints":
        first = map_to_ned(m.waypoints_map_m[0]) - shift
        top = np.array([home[0], home[1], first[2]])
    climb = Waypoints([home, top], speed_mps=m.takeoff_speed_mps, accel_mps2=0.5)
    takeoff_s = climb.duration_s + m.hover_after_takeoff_s
    centre = (float(top[0]), float(top[1]), float(top[2]))
    if m.trajectory in ("helix", "circle"):
        inner: Trajectory = Helix(centre, m.radius_m, m.pitch_m if m.trajectory == "helix" else 0.0, m.omega_rad_s,
                                  duration_s=m.duration_s)
    elif m.trajectory == "figure8":
        inner = FigureEight(centre, m.radius_m, m.omega_rad_s, duration_s=m.duration_s)
    elif m.trajectory == "hover":
        inner = Hover(centre, duration_s=m.duration_s)
    else:
        inner = Waypoints(map_to_ned(np.asarray(m.waypoints_map_m)) - shift, m.speed_mps, m.accel_mps2)
    fly = RampIn(inner, top, max_speed_mps=m.ramp_speed_mps, max_accel_mps2=0.5)
    fly_s = inner.duration_s if m.trajectory == "waypoints" else m.duration_s
    return FlightPlan(home, climb, takeoff_s, fly, float(fly_s))


def load_mission(path: str | Path, base: Mission = Mission()) -> Mission:
    src = str(path)
    f = Fields(load_yaml(path, "mission"), src, "")
    kind = f.choice("trajectory", base.trajectory, TRAJECTORIES)
    wps = ()
    if kind == "waypoints":
        raw = f.raw("waypoints_map_m", None)
        if not isinstance(raw, list) or not raw:
            f.fail("waypoints_map_m", "waypoints need a list of [x, y, z] points in the map frame")
        pts = []
        for k, p in enumerate(raw):
            ok = isinstance(p, list) and len(p) == 3 and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in p)
            if not ok:
                f.fail("waypoints_map_m", f"point {k} must be [x, y, z] in metres, got {p!r}")
            if p[2] <= 0.2:
                f.fail("waypoints_map_m", f"point {k} is at z = {p[2]} m: keep waypoints above 0.2 m")
            pts.append(tuple(float(v) for v in p))
        wps = tuple(pts)
    m = Mission(
        trajectory=kind,
        radius_m=f.number("radius_m", base.radius_m, 0, 50),
        pitch_m=f.number("pitch_m", base.pitch_m, -5, 5),
        omega_rad_s=f.number("omega_rad_s", base.omega_rad_s, 0, 10, lo_open=True),
        altitude_m=f.number("altitude_m", base.altitude_m, 0.2, 50),
        duration_s=f.number("duration_s", base.duration_s, 0, 3600, lo_open=True),
        waypoints_map_m=wps,
        speed_mps=f.number("speed_mps", base.speed_mps, 0, 10, lo_open=True),
        accel_mps2=f.number("accel_mps2", base.accel_mps2, 0, 10, lo_open=True),
        takeoff_speed_mps=f.number("takeoff_speed_mps", base.takeoff_speed_mps, 0, 3, lo_open=True),
        ramp_speed_mps=f.number("ramp_speed_mps", base.ramp_speed_mps, 0, 5, lo_open=True),
        hover_after_takeoff_s=f.number("hover_after_takeoff_s", base.hover_after_takeoff_s, 0, 60),
    )
    f.done()
    return m
