"""Faults the simulator can inject, on a schedule, seeded: what real flights meet.

Each fault has a kind, a start (`at_s`, simulator time), an optional length (`for_s`; none: until
the end) and a value. In a scenario YAML::

    faults:
      - {kind: camera_blackout, at_s: 12, for_s: 0.5}
      - {kind: link_loss, at_s: 12, for_s: 5, value: 0.3}

or on the command line: ``--fault link_loss@12+5=0.3`` (KIND[@AT[+FOR]][=VALUE]).

vision:   camera_blackout, camera_fps (value fps), camera_latency (s; jitter: s), camera_blur (px),
          camera_exposure (gain), camera_occlude (ids), camera_ghosts (ids)
link:     link_loss (fraction, both ways), link_latency (s; jitter: s), link_outage, link_duplicate
          (fraction), link_reorder (fraction), reboot (the autopilot restarts: silent for for_s,
          then back disarmed with a new boot time)
vehicle:  gust (m/s^2 [n, e, d], an acceleration well above the disturbance bound), mass_scale,
          weak_motor (value: fraction of thrust left; rotor: 0..3), hover_error (MPC_THR_HOVER
          published off by this fraction)
operator: pilot_takeover (mode: POSCTL by default; an RC switch)
autopilot: offboard_reject, arm_reject (value: how many requests PX4 answers TEMPORARILY_REJECTED
          first, default 1: a slow start, its offboard stream check or its arming checks not settled),
          land_refused (PX4 denies AUTO.LAND, as without a local position), estimate_runaway (value
          m/s, default 20: EKF2's published position runs away north at that speed, a diverged filter)
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field, replace

import numpy as np

from clover_stsmc.errors import UserError

KINDS = ("camera_blackout", "camera_fps", "camera_latency", "camera_blur", "camera_exposure", "camera_occlude",
         "camera_ghosts", "link_loss", "link_latency", "link_outage", "link_duplicate", "link_reorder", "reboot",
         "gust", "mass_scale", "weak_motor", "hover_error", "pilot_takeover", "offboard_reject", "arm_reject",
         "land_refused", "estimate_runaway")


@dataclass(frozen=True)
class Fault:
    kind: str
    at_s: float = 0.0
    for_s: float = math.inf
    value: object = None
    jitter_s: float = 0.0
    rotor: int = 0
    mode: str = "POSCTL"

    def active(self, t_s: float) -> bool:
        return self.at_s <= t_s < self.at_s + self.for_s

    def describe(self) -> str:
        when = f"at {self.at_s:g} s" + ("" if math.isinf(self.for_s) else f" for {self.for_s:g} s")
        return f"{self.kind}{'' if self.value is None else f'={self.value}'} {when}"


def parse_fault_flag(text: str) -> Fault:
    """KIND[@AT[+FOR]][=VALUE]; VALUE a number or comma-separated numbers."""
    kind, _, value = text.partition("=")
    kind, _, when = kind.partition("@")
    at, _, dur = when.partition("+")
    if kind not in KINDS:
        raise UserError(f"--fault {text!r}: unknown kind {kind!r}; one of {', '.join(KINDS)}")
    try:
        at_s = float(at) if at else 0.0
        for_s = float(dur) if dur else math.inf
        val = None
        if value:
            parts = [float(v) for v in value.split(",")]
            val = parts[0] if len(parts) == 1 else tuple(parts)
    except ValueError:
        raise UserError(f"--fault {text!r}: use KIND[@AT[+FOR]][=VALUE], e.g. link_loss@12+5=0.3")
    return check(Fault(kind, at_s, for_s, val), f"--fault {text!r}")


def check(f: Fault, where: str) -> Fault:
    def bad(why):
        raise UserError(f"{where}: {why}")
    if not (math.isfinite(f.at_s) and f.at_s >= 0) or not f.for_s > 0:
        bad("at_s must be >= 0 and for_s > 0")
    v = f.value
    num = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    if f.kind in ("link_loss", "link_duplicate", "link_reorder") and not (num and 0 <= v <= 1):
        bad(f"{f.kind} takes a fraction in [0, 1]")
    if f.kind in ("camera_fps",) and not (num and 0.5 <= v <= 500):
        bad("camera_fps takes frames per second in [0.5, 500]")
    if f.kind in ("camera_latency", "link_latency") and not (num and 0 <= v <= 5):
        bad(f"{f.kind} takes seconds in [0, 5]")
    if f.kind in ("camera_blur",) and not (num and 0 <= v <= 20):
        bad("camera_blur takes a sigma in px, [0, 20]")
    if f.kind in ("camera_exposure", "mass_scale") and not (num and 0.05 <= v <= 5):
        bad(f"{f.kind} takes a factor in [0.05, 5]")
    if f.kind == "weak_motor" and not (num and 0 <= v <= 1 and 0 <= f.rotor <= 3):
        bad("weak_motor takes the fraction of thrust left, [0, 1], and rotor 0..3")
    if f.kind == "hover_error" and not (num and -0.6 <= v <= 0.6):
        bad("hover_error takes a fraction in [-0.6, 0.6]")
    if f.kind == "gust":
        vec = v if isinstance(v, (tuple, list)) else None
        if vec is None or len(vec) != 3 or not all(math.isfinite(x) and abs(x) <= 50 for x in vec):
            bad("gust takes an acceleration [n, e, d] in m/s^2, each within 50")
    if f.kind in ("camera_occlude", "camera_ghosts"):
        ids = v if isinstance(v, (tuple, list)) else (v,)
        if not all(isinstance(i, (int, float)) and float(i).is_integer() and i >= 0 for i in ids):
            bad(f"{f.kind} takes marker ids")
    if f.kind == "estimate_runaway" and v is not None and not (num and 0 < v <= 1000):
        bad("estimate_runaway takes a speed in m/s, (0, 1000]")
    if f.kind in ("offboard_reject", "arm_reject") and v is not None and not (
            num and float(v).is_integer() and 1 <= v <= 1000):
        bad(f"{f.kind} takes how many requests to refuse, 1..1000")
    if f.kind == "pilot_takeover" and f.mode not in ("POSCTL", "ALTCTL", "MANUAL", "STABILIZED", "AUTO.LOITER"):
        bad("pilot_takeover's mode is POSCTL, ALTCTL, MANUAL, STABILIZED or AUTO.LOITER")
    return f


def parse_faults(raw, fields) -> tuple:
    if raw is None:
        return ()
    if not isinstance(raw, list):
        fields.fail("faults", "must be a list of {kind, at_s, for_s, value}")
    out = []
    for k, item in enumerate(raw):
        if not isinstance(item, dict):
            fields.fail("faults", f"item {k} must be a mapping {{kind, at_s, for_s, value}}")
        unknown = set(item) - {"kind", "at_s", "for_s", "value", "jitter_s", "rotor", "mode"}
        if unknown:
            fields.fail("faults", f"item {k}: unknown keys {sorted(unknown)}")
        if item.get("kind") not in KINDS:
            fields.fail("faults", f"item {k}: kind must be one of {', '.join(KINDS)}")
        v = item.get("value")
        if isinstance(v, list):
            v = tuple(v)
        try:
            f = Fault(item["kind"], float(item.get("at_s", 0.0)), float(item.get("for_s", math.inf)), v,
                      float(item.get("jitter_s", 0.0)), int(item.get("rotor", 0)), str(item.get("mode", "POSCTL")))
            out.append(check(f, f"{fields.source}: faults[{k}]"))
        except (TypeError, ValueError):
            fields.fail("faults", f"item {k}: at_s, for_s, jitter_s and rotor must be numbers")
    return tuple(out)


@dataclass
class LinkImpairment:
    """Loss, latency with jitter, outages, duplicates and reordering on UDP datagrams, one
    direction. Datagrams due later wait in a heap ordered by delivery time."""

    rng: np.random.Generator
    loss: float = 0.0
    latency_s: float = 0.0
    jitter_s: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    outage: bool = False
    _heap: list = field(default_factory=list)
    _seq: int = 0

    @property
    def clean(self) -> bool:
        return not (self.loss or self.latency_s or self.jitter_s or self.duplicate or self.reorder or self.outage
                    or self._heap)

    def push(self, t_s: float, data: bytes):
        if self.outage or (self.loss and self.rng.random() < self.loss):
            return
        copies = 2 if self.duplicate and self.rng.random() < self.duplicate else 1
        for _ in range(copies):
            d = self.latency_s + (self.rng.uniform(0, self.jitter_s) if self.jitter_s else 0.0)
            if self.reorder and self.rng.random() < self.reorder:
                d += 0.03  # held back past its successors
            self._seq += 1
            heapq.heappush(self._heap, (t_s + d, self._seq, data))

    def due(self, t_s: float) -> list:
        out = []
        while self._heap and self._heap[0][0] <= t_s:
            out.append(heapq.heappop(self._heap)[2])
        return out


class FaultInjector:
    """Applies the schedule to a SitlServer each step; what is active is recomputed from scratch,
    so overlapping faults and their ends need no bookkeeping."""

    def __init__(self, server, faults: tuple, seed: int = 0):
        self.srv, self.faults = server, tuple(faults)
        self.up = LinkImpairment(np.random.default_rng(seed + 1))  # autopilot -> node
        self.down = LinkImpairment(np.random.default_rng(seed + 2))  # node -> autopilot
        self._cam_base = server.camera.camera.cfg if server.camera is not None else None
        self._mass0 = 1.0
        self._done_once: set = set()
        self.log: list = []  # (t, text) when a fault starts or ends
        self._was_active: set = set()

    def step(self, t_s: float):
        srv = self.srv
        active = [f for f in self.faults if f.active(t_s)]
        names = {f.describe() for f in active}
        for n in names - self._was_active:
            self.log.append((t_s, f"start {n}"))
        for n in self._was_active - names:
            self.log.append((t_s, f"end {n}"))
        self._was_active = names
        by = {}
        for f in active:
            by.setdefault(f.kind, f)
        # link
        for imp in (self.up, self.down):
            imp.loss = by["link_loss"].value if "link_loss" in by else 0.0
            imp.latency_s = by["link_latency"].value if "link_latency" in by else 0.0
            imp.jitter_s = by["link_latency"].jitter_s if "link_latency" in by else 0.0
            imp.duplicate = by["link_duplicate"].value if "link_duplicate" in by else 0.0
            imp.reorder = by["link_reorder"].value if "link_reorder" in by else 0.0
            imp.outage = "link_outage" in by or "reboot" in by
        if "reboot" in by and ("reboot", by["reboot"].at_s) not in self._done_once:
            self._done_once.add(("reboot", by["reboot"].at_s))
            srv.reboot()
        # vehicle
        v = srv.v
        v.extra_acc[0] = by["gust"].value if "gust" in by else 0.0
        scale = by["mass_scale"].value if "mass_scale" in by else 1.0
        if scale != self._mass0:
            v.set_mass_scale(0, scale * v.dist_cfg.mass_scale)
            self._mass0 = scale
        gain = np.ones(4)
        if "weak_motor" in by:
            gain[by["weak_motor"].rotor] = by["weak_motor"].value
        v.rotor_gain[0] = gain
        if "hover_error" in by and ("hover_error", by["hover_error"].at_s) not in self._done_once:
            self._done_once.add(("hover_error", by["hover_error"].at_s))
            srv.ap.set_param("MPC_THR_HOVER", srv.ap.params["MPC_THR_HOVER"][0] * (1 + by["hover_error"].value))
        # operator
        if "pilot_takeover" in by and ("pilot", by["pilot_takeover"].at_s) not in self._done_once:
            self._done_once.add(("pilot", by["pilot_takeover"].at_s))
            srv.ap.pilot_mode(t_s, by["pilot_takeover"].mode)
        # autopilot
        for kind, counter in (("offboard_reject", "reject_offboard"), ("arm_reject", "reject_arm")):
            if kind in by and (kind, by[kind].at_s) not in self._done_once:
                self._done_once.add((kind, by[kind].at_s))
                setattr(srv.ap, counter, 1 if by[kind].value is None else int(by[kind].value))
        srv.ap.refuse_land = "land_refused" in by
        if "estimate_runaway" in by:
            f = by["estimate_runaway"]
            srv.runaway = (f.at_s, 20.0 if f.value is None else float(f.value))
        else:
            srv.runaway = None
        # camera
        if srv.camera is not None and self._cam_base is not None:
            cfg = self._cam_base
            if "camera_fps" in by:
                cfg = replace(cfg, rate_hz=by["camera_fps"].value)
            if "camera_latency" in by:
                cfg = replace(cfg, latency_s=by["camera_latency"].value, latency_jitter_s=by["camera_latency"].jitter_s)
            if "camera_blur" in by:
                cfg = replace(cfg, blur_sigma_px=by["camera_blur"].value)
            if "camera_exposure" in by:
                cfg = replace(cfg, exposure=by["camera_exposure"].value)
            if "camera_occlude" in by:
                ids = by["camera_occlude"].value
                cfg = replace(cfg, occluded_ids=tuple(int(i) for i in (ids if isinstance(ids, tuple) else (ids,))))
            if "camera_ghosts" in by:
                ids = by["camera_ghosts"].value
                cfg = replace(cfg, ghost_ids=tuple(int(i) for i in (ids if isinstance(ids, tuple) else (ids,))))
            srv.camera.camera.set_config(cfg)
            srv.camera.blackout = "camera_blackout" in by or "reboot" in by
