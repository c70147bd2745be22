"""Campaign files: what to fly, what to vary, how many, and the gain grid. Validated in one place."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..yamlio import Fields, load_yaml
from .batch import FlightSet

PAPER_DIRECTION = np.array([0.6, 0.4, 0.2])
PARAMS = {  # name: (default, low, high)
    "disturbance_scale": (1.0, 0.0, 20.0),  # times the paper's (0.6, 0.4, 0.2) sin(w t) m/s^2
    "disturbance_omega_rad_s": (1.0, 0.0, 50.0),
    "gust_std_mps2": (0.0, 0.0, 20.0),
    "gust_tau_s": (1.0, 0.01, 100.0),
    "noise_m": (0.0, 0.0, 0.5),
    "latency_s": (0.0, 0.0, 0.45),
    "pose_rate_hz": (50.0, 1.0, 1000.0),
    "mass_scale": (1.0, 0.5, 2.0),
    "hover_error": (0.0, -0.5, 0.5),
    "loop_rate_hz": (100.0, 10.0, 250.0),  # the controller's; at most the physics' 250 Hz
    # The real world's spread. Each left out costs no draw, so older campaigns fly as before.
    "inner_t63_s": (0.0, 0.0, 0.5),  # the attitude step's t63; 0: PX4's default gains as they are
    "inner_overshoot": (0.0, 0.0, 0.5),  # its overshoot (0.1 = 10 %), with inner_t63_s
    "estimator_scale": (0.0, 0.0, 5.0),  # times PX4 SIH's estimate error (slow, white, delay); 0: truth
    "link_delay_s": (0.0, 0.0, 0.2),  # each way: pose and attitude to the node, setpoints back
    "wind_mps": (0.0, 0.0, 15.0),  # mean wind, horizontal, in a random direction per flight
    "wind_gust_std_mps": (0.0, 0.0, 5.0),  # Dryden-like gusts' std on each horizontal axis
    "wind_gust_std_z_mps": (0.0, 0.0, 5.0),  # ... and the vertical one
    "wind_gust_tau_s": (2.0, 0.1, 100.0),  # their correlation time (Dryden's L / V)
}
SETTINGS = ("loop_rate_hz",)  # drawn from a few values, not a continuum: each value flies as its own batch
GAIN_KEYS = ("c1", "k1", "k2", "L", "eps_m", "C", "lead_s", "beta")
GAIN_ZERO_OK = ("lead_s", "beta")  # 0 is a value (no lead, the plain STA), not a missing gain
AIRFRAMES = ("clover4", "sih")
TRAJECTORIES = ("helix", "circle", "hover")


@dataclass(frozen=True)
class Dist:
    kind: str  # const, uniform, normal, loguniform, choice
    args: tuple

    def draw(self, rng: np.random.Generator, n: int) -> np.ndarray:
        a = self.args
        if self.kind == "const":
            return np.full(n, float(a[0]))
        if self.kind == "uniform":
            return rng.uniform(a[0], a[1], n)
        if self.kind == "normal":
            return rng.normal(a[0], a[1], n)
        if self.kind == "loguniform":
            return np.exp(rng.uniform(math.log(a[0]), math.log(a[1]), n))
        return rng.choice(np.asarray(a, float), n)


@dataclass(frozen=True)
class Campaign:
    trajectory: dict
    duration_s: float = 30.0
    controllers: tuple = ("stsmc", "pid")
    flights: int = 100
    seed: int = 0
    batch: int = 250
    draws: dict = field(default_factory=dict)  # name -> Dist
    gains: dict = field(default_factory=dict)  # name -> list of values (a grid, stsmc only)
    tv_max_per_s: float = math.inf  # --tune: the chattering bound
    tilt_p95_max_deg: float = math.inf  # --tune: the tilt setpoint's p95 (median over the flights)
    peak_ratio_max: float = math.inf  # --tune: u's strongest 0.5-3 Hz line over the band's median level
    map_axes: tuple = ("noise_m", "latency_s")
    airframe: str = "clover4"
    source: str = "<campaign>"

    def gain_points(self) -> list[dict]:
        if not self.gains:
            return [{}]
        keys = sorted(self.gains)
        return [dict(zip(keys, vals)) for vals in itertools.product(*(self.gains[k] for k in keys))]

    def draw(self) -> dict:
        """Every flight's parameters, drawn once: the same flights for every controller and gain."""
        rng = np.random.default_rng(self.seed)
        out = {}
        for name in PARAMS:  # fixed order: a draw does not depend on which others are given
            d = self.draws.get(name, Dist("const", (PARAMS[name][0],)))
            lo, hi = PARAMS[name][1], PARAMS[name][2]
            out[name] = np.clip(d.draw(rng, self.flights), lo, hi)
        out["disturbance_phase_rad"] = rng.uniform(0, 2 * math.pi, self.flights)
        if "wind_mps" in self.draws:  # after every older draw: those stay as they were
            out["wind_direction_rad"] = rng.uniform(0, 2 * math.pi, self.flights)
        else:
            out["wind_direction_rad"] = np.zeros(self.flights)
        return out

    def tasks(self) -> list[tuple]:
        """(task id, controller, gain point index, first flight, last flight + 1): a fixed partition,
        so results do not depend on where or in which order tasks run."""
        out, tid = [], 0
        for c in self.controllers:
            points = self.gain_points() if c == "stsmc" else [{}]
            for g in range(len(points)):
                for lo in range(0, self.flights, self.batch):
                    out.append((tid, c, g, lo, min(lo + self.batch, self.flights)))
                    tid += 1
        return out


def flight_set(params: dict, lo: int, hi: int, gains: dict, airframe: str = "clover4",
               physics_hz: float = 250.0) -> FlightSet:
    n = hi - lo
    sl = slice(lo, hi)
    g = {k: np.full(n, float(v)) for k, v in gains.items()}
    t63, over = params["inner_t63_s"][sl], params["inner_overshoot"][sl]
    att, rate = np.ones(n), np.ones(n)
    drawn = t63 > 0
    if np.any(drawn):
        from .inner import gains_for

        att[drawn], rate[drawn], _, _ = gains_for(airframe, t63[drawn], over[drawn], physics_hz)
    direction = params["wind_direction_rad"][sl]
    speed = params["wind_mps"][sl]
    gust_xy, gust_z = params["wind_gust_std_mps"][sl], params["wind_gust_std_z_mps"][sl]
    return FlightSet(
        dist_amp_mps2=params["disturbance_scale"][sl, None] * PAPER_DIRECTION[None, :],
        dist_omega_rad_s=params["disturbance_omega_rad_s"][sl].copy(),
        dist_phase_rad=params["disturbance_phase_rad"][sl].copy(),
        gust_std_mps2=params["gust_std_mps2"][sl].copy(), gust_tau_s=params["gust_tau_s"][sl].copy(),
        noise_m=params["noise_m"][sl].copy(), latency_s=params["latency_s"][sl].copy(),
        pose_rate_hz=params["pose_rate_hz"][sl].copy(), mass_scale=params["mass_scale"][sl].copy(),
        hover_error=params["hover_error"][sl].copy(), gains=g,
        wind_ned_mps=np.stack([speed * np.cos(direction), speed * np.sin(direction), np.zeros(n)], axis=1),
        wind_gust_std_mps=np.stack([gust_xy, gust_xy, gust_z], axis=1),
        wind_gust_tau_s=params["wind_gust_tau_s"][sl].copy(),
        inner_attitude_scale=att, inner_rate_scale=rate,
        estimator_scale=params["estimator_scale"][sl].copy(), link_delay_s=params["link_delay_s"][sl].copy())


def _dist(f: Fields, key: str) -> Dist:
    v = f.raw(key)
    lo, hi = PARAMS[key][1], PARAMS[key][2]

    def num(x):
        return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
    if num(v):
        if not lo <= v <= hi:
            f.fail(key, f"must lie in [{lo:g}, {hi:g}], got {v:g}")
        return Dist("const", (float(v),))
    if isinstance(v, dict) and len(v) == 1:
        kind, args = next(iter(v.items()))
        if key in SETTINGS and kind != "choice":
            f.fail(key, "is a setting, not a continuum: give a number or {choice: [a, b, ...]}")
        if kind in ("uniform", "normal", "loguniform") and isinstance(args, list) and len(args) == 2 and all(
                num(a) for a in args):
            if kind != "normal" and not args[0] <= args[1]:
                f.fail(key, f"{kind} takes [low, high] with low <= high, got {args}")
            if kind == "normal" and args[1] < 0:
                f.fail(key, "normal takes [mean, std] with std >= 0")
            if kind == "loguniform" and args[0] <= 0:
                f.fail(key, "loguniform takes positive bounds")
            return Dist(kind, tuple(float(a) for a in args))
        if kind == "choice" and isinstance(args, list) and args and all(num(a) for a in args):
            if key in SETTINGS and not all(lo <= a <= hi for a in args):
                f.fail(key, f"choices must lie in [{lo:g}, {hi:g}], got {args}")
            return Dist("choice", tuple(float(a) for a in args))
    f.fail(key, "must be a number, {uniform: [lo, hi]}, {normal: [mean, std]}, {loguniform: [lo, hi]} "
                "or {choice: [a, b, ...]}")


def parse_campaign(data, source: str) -> Campaign:
    f = Fields(data, source, "")
    tf = f.sub("trajectory")
    kind = tf.choice("kind", "helix", TRAJECTORIES)
    traj = {"kind": kind, "radius_m": tf.number("radius_m", 1.0, 0, 50), "pitch_m": tf.number("pitch_m", 0.1, -5, 5),
            "omega_rad_s": tf.number("omega_rad_s", 0.5, 0, 10), "altitude_m": tf.number("altitude_m", 2.0, 0.2, 50)}
    tf.done()
    ctrls = f.raw("controllers", ["stsmc", "pid"])
    if not isinstance(ctrls, list) or not ctrls or any(c not in ("stsmc", "pid") for c in ctrls):
        f.fail("controllers", "must be a list of stsmc and/or pid")
    df = f.sub("draw")
    draws = {k: _dist(df, k) for k in list(df.data) if k in PARAMS}
    df.done()
    gf = f.sub("gains")
    gains = {}
    for k in list(gf.data):
        v = gf.raw(k)
        if k not in GAIN_KEYS:
            continue
        low_ok = (lambda x: x >= 0) if k in GAIN_ZERO_OK else (lambda x: x > 0)
        if not isinstance(v, list) or not v or not all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and low_ok(x) for x in v):
            gf.fail(k, "must be a list of " + ("non-negative" if k in GAIN_ZERO_OK else "positive")
                    + " numbers (the grid's values)")
        gains[k] = [float(x) for x in v]
    gf.done()
    axes = f.raw("map", ["noise_m", "latency_s"])
    if not isinstance(axes, list) or len(axes) != 2 or any(a not in PARAMS for a in axes):
        f.fail("map", f"must name two of {', '.join(PARAMS)}")
    c = Campaign(
        trajectory=traj,
        duration_s=f.number("duration_s", 30.0, 6.0, 3600.0),
        controllers=tuple(ctrls),
        flights=f.number("flights", 100, 1, 10_000_000, integer=True),
        seed=f.number("seed", 0, 0, 2**31, integer=True),
        batch=f.number("batch", 250, 1, 100_000, integer=True),
        draws=draws, gains=gains,
        tv_max_per_s=f.number("tv_max_per_s", math.inf, 0, math.inf, lo_open=True) if f.has("tv_max_per_s") else math.inf,
        tilt_p95_max_deg=f.number("tilt_p95_max_deg", math.inf, 0, 90, lo_open=True) if f.has("tilt_p95_max_deg")
        else math.inf,
        peak_ratio_max=f.number("peak_ratio_max", math.inf, 1, math.inf) if f.has("peak_ratio_max") else math.inf,
        map_axes=tuple(axes), airframe=f.choice("airframe", "clover4", AIRFRAMES), source=source,
    )
    f.done()
    npoints = len(c.gain_points())
    if npoints > 10_000:
        raise ConfigError(source, "gains", f"the grid has {npoints} points; keep it under 10,000")
    return c


def load_campaign(path: str | Path) -> Campaign:
    return parse_campaign(load_yaml(path, "campaign"), str(path))


def trajectory_of(c: Campaign):
    from ..trajectories import Helix, Hover

    t = c.trajectory
    centre = (0.0, 0.0, -t["altitude_m"])
    if t["kind"] == "hover":
        return Hover(centre)
    return Helix(centre, t["radius_m"], t["pitch_m"] if t["kind"] == "helix" else 0.0, t["omega_rad_s"])
