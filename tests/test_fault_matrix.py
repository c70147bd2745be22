"""The fault matrix: each row flies node and simulated PX4 together (lockstep, real UDP on loopback)
with one fault injected by the simulator, and checks the outcome written beside it. The table of
what was observed prints at the end of the run (tests/conftest.py).

Every row flies the dirty default: the `sih` airframe, and PX4 publishing an estimate
on LOCAL_POSITION_NED, not the truth. The node flies on the px4-sih estimate (`pose="mavlink"`, as
a real Clover on EKF2) unless the camera is the point of the row (`pose="aruco"`, the sitl camera;
PX4 still publishes its estimate, optical-flow there, see CAMERA). A bound on a deviation is scored on the
position the node is given, as PX4 scores its own controller: the estimate's slow error (0.15 m
horizontal, 0.8 m vertical std) is common to every controller and no controller can see it. The
true deviation is shown beside it. Where a fault-free flight on the estimate already wanders
more than the fault's effect, the row compares with the same flight without the fault (same seed,
so the same estimate error)."""

import math
import os
import signal
from dataclasses import replace

import numpy as np
import pytest

from clover_stsmc.config import Config
from clover_stsmc.node import run
from clover_stsmc.node.log import read_log
from clover_stsmc.node.mission import Mission
from sitl.camera import CameraConfig
from sitl.faults import Fault
from sitl.estimator import MODELS
from sitl.scenario import DRY_RUN
from tests.fault_matrix import flown, record

HOVER = Mission(trajectory="hover", altitude_m=1.5, duration_s=6.0)
HELIX = Mission(trajectory="helix", radius_m=1.0, pitch_m=0.05, omega_rad_s=0.6, altitude_m=1.5, duration_s=12.0)
T_FAULT = 11.0  # about 2 s into FLY for these missions
# The bounds were set at 1.5x the worst of seeds 0 and 1: FAULT_MATRIX_SEED=1 flies the other one.
SEED = int(os.environ.get("FAULT_MATRIX_SEED", "0"))
# The camera rows: the camera is the node's pose, but before its first frame the node stands in
# PX4's local position (node/pose.py: on the ground the camera sees no whole marker), and its home,
# so the mission's frame, comes from there. A Clover flying on its camera has PX4 on optical flow +
# rangefinder, not the GPS-and-baro-like px4-sih estimate: with px4-sih's 0.8 m vertical error the
# node took off up to 1 m off in height and its pose jumped by that at the first camera frame (seed
# 3: 1.4 m, the hover flown at 2.0 m; seed 2: pose lost 0.7 s into FLY, exit 1), which is no part of
# what these rows test. PX4's estimate stays dirty (0.25 m horizontal error) and stays in the loop.
CAMERA = dict(pose="aruco", camera=CameraConfig(), estimator=MODELS["optical-flow"])


class Flight:
    def __init__(self, tmp_path, faults=(), pose="mavlink", mission=HOVER, on_step=None, node=None, **sc):
        cfg = Config()
        cfg = replace(cfg, node=replace(cfg.node, pose=pose, **(node or {})))
        scenario = replace(DRY_RUN, faults=tuple(faults), **{"seed": SEED, **sc})
        self.trace = []  # (t, pos, armed, mode, setpoints received)

        def hook(srv):
            if not self.trace or srv.t_s - self.trace[-1][0] >= 0.02:
                self.trace.append((srv.t_s, srv.v.pos_ned_m[0].copy(), srv.ap.armed, srv.ap.mode, srv.setpoints))
            if on_step is not None:
                on_step(srv)
        self.res = run.lockstep(cfg, mission, tmp_path / "f.csv", scenario=scenario, on_step=hook)
        self.srv = self.res.server
        # the node's frame in the simulator's: PX4's origin, or the map offset the camera aligned
        self.offset = np.asarray(run.truth_offset(self.res, pose, self.srv.ekf.origin_ned_m), dtype=float)
        self.log = read_log(self.res.log_path)
        flown(self.res.oscillation)  # the matrix's row shows this flight's oscillation figures

    def settle(self, seconds: float):
        """Let the simulated PX4 go on alone after the node has stopped (its failsafes, a landing)."""
        end = self.srv.t_s + seconds
        while self.srv.t_s < end:
            self.srv.step()
            if self.srv.t_s - self.trace[-1][0] >= 0.02:
                s = self.srv
                self.trace.append((s.t_s, s.v.pos_ned_m[0].copy(), s.ap.armed, s.ap.mode, s.setpoints))

    def truth_at(self, t):
        ts = np.array([r[0] for r in self.trace])
        ps = np.array([r[1] for r in self.trace]) - self.offset
        return np.array([np.interp(t, ts, ps[:, i]) for i in range(3)])

    def errors(self, t0, t1, axes="xyz"):
        """(t, |position given - reference|, |true position - reference|) over the log rows in [t0, t1]
        that brought a pose (the estimate or the camera's), on the given axes."""
        out = []
        idx = ["xyz".index(a) for a in axes]
        for k, t in enumerate(self.log["t_s"]):
            t = float(t)
            if t0 <= t <= t1 and self.log["ref_x_m"][k] and self.log["meas_x_m"][k]:
                ref = np.array([float(self.log[f"ref_{a}_m"][k]) for a in axes])
                meas = np.array([float(self.log[f"meas_{a}_m"][k]) for a in axes])
                out.append((t, float(np.linalg.norm(meas - ref)), float(np.linalg.norm(self.truth_at(t)[idx] - ref))))
        return out

    def given_at(self, t):
        """The position the node was given, interpolated between the log rows that brought one."""
        rows = [(float(t), [float(self.log[f"meas_{a}_m"][k]) for a in "xyz"])
                for k, t in enumerate(self.log["t_s"]) if self.log["meas_x_m"][k]]
        ts, ps = np.array([r[0] for r in rows]), np.array([r[1] for r in rows])
        return np.array([np.interp(t, ts, ps[:, i]) for i in range(3)])

    def apart(self, other, t0, t1):
        """max |position given here - position given in the other flight| over [t0, t1]: on the same
        seed both were given the same estimate error, so this is what the fault itself did."""
        return max(float(np.linalg.norm(self.given_at(t) - other.given_at(t))) for t in np.arange(t0, t1, 0.02))

    def deviation(self, t0, t1, axes="xyz"):
        """(max |position given - reference|, max |true position - reference|) over [t0, t1]."""
        e = self.errors(t0, t1, axes)
        return (max(r[1] for r in e), max(r[2] for r in e)) if e else (math.inf, math.inf)

    def transitions(self):
        return [(a, b, r) for _, a, b, r in self.res.transitions]

    def landed_disarmed(self):
        t, p, armed, mode, _ = self.trace[-1]
        return (not armed) and p[2] > -0.05

    def rearmed_after(self, t0):
        was = [armed for t, _, armed, _, _ in self.trace if t >= t0]
        return any(b and not a for a, b in zip(was, was[1:]))


def cm(x):
    return f"{x * 100:.1f} cm"


def given_and_true(dev):
    """"3.2 cm (true 41.0 cm)": the bound is on the first, the position the node is given."""
    return f"{cm(dev[0])} (true {cm(dev[1])})"


def rms_text(res):
    return f"{cm(res.rms_error_m)} (true {cm(res.truth_rms_error_m)})"


# ----------------------------------------------------------------------------- vision
def test_pose_lost_half_a_second_coasts_and_holds(tmp_path):
    f = Flight(tmp_path, [Fault("camera_blackout", T_FAULT, 0.5)], **CAMERA)
    dev = f.deviation(T_FAULT, T_FAULT + 2.0)  # the coasting error shows in the first pose after it
    handed = any(b == "HANDOVER" for _, b, _ in f.transitions())
    ok = dev[0] < 0.10 and not handed and f.res.exit_code == 0
    assert record("camera blackout 0.5 s", "observer coasts, holds within 10 cm, mission goes on",
                  f"max deviation {given_and_true(dev)}, exit {f.res.exit_code}", ok)


def test_pose_lost_beyond_the_limit_lands_through_px4(tmp_path):
    f = Flight(tmp_path, [Fault("camera_blackout", T_FAULT, 30.0)], **CAMERA)
    f.settle(10.0)
    reasons = [r for _, b, r in f.transitions() if b == "HANDOVER"]
    ok = bool(reasons) and "pose lost" in reasons[0] and f.landed_disarmed() and f.res.exit_code == 1
    assert record("camera blackout > pose_timeout_s (1 s)", "AUTO.LAND through PX4, touchdown, exit 1",
                  f"{reasons[0] if reasons else 'no handover'}; landed {f.landed_disarmed()}", ok)


CAMERA_ROWS = [  # (fault, injected, bound on the deviation from the reference, known limit?)
    ("camera 40 -> 5 fps", [Fault("camera_fps", T_FAULT, value=5.0)], 0.30, True),
    ("camera latency 80 ms + 0-30 ms jitter", [Fault("camera_latency", T_FAULT, value=0.08, jitter_s=0.03)],
     0.10, False),
    ("camera blur 1.5 px + exposure x0.5",
     [Fault("camera_blur", T_FAULT, value=1.5), Fault("camera_exposure", T_FAULT, value=0.5)], 0.25, True),
    ("4 markers under the vehicle occluded", [Fault("camera_occlude", T_FAULT, value=(44, 45, 54, 55))], 0.22, False),
]


@pytest.mark.parametrize("name,faults,bound_m,limit", CAMERA_ROWS, ids=[r[0] for r in CAMERA_ROWS])
def test_degraded_camera_keeps_flying(tmp_path, name, faults, bound_m, limit):
    f = Flight(tmp_path, faults, **CAMERA)
    dev = f.deviation(T_FAULT, T_FAULT + 4.0)
    ok = f.res.exit_code == 0 and dev[0] < bound_m
    expected = f"flight completes, holds within {bound_m * 100:.0f} cm" + (" (known limit)" if limit else "")
    assert record(name, expected, f"exit {f.res.exit_code}, max deviation {given_and_true(dev)}", ok)


def test_ghost_markers_never_move_the_pose(tmp_path):
    def reset(srv):
        if abs(srv.t_s - T_FAULT) < 0.003:
            srv.vision = type(srv.vision)()  # score only the poses sent while ghosts are in view
    f = Flight(tmp_path, [Fault("camera_ghosts", T_FAULT, value=(200, 201, 44, 55))], on_step=reset, **CAMERA)
    ev = f.srv.vision.summary()
    ok = f.res.exit_code == 0 and ev["count"] > 50 and ev["max_error_m"] < 0.08
    assert record("ghosts: foreign ids and map ids printed twice", "rejected, no position jump over 8 cm",
                  f"{ev['count']} poses, worst {cm(ev['max_error_m'])} from truth", ok)


@pytest.fixture(scope="module")
def clean_helix(tmp_path_factory):
    """The helix without a fault, the same seed: what the link rows and the hover-thrust row compare with."""
    return Flight(tmp_path_factory.mktemp("clean-helix"), mission=HELIX)


@pytest.fixture(scope="module")
def calm_hover(tmp_path_factory):
    """The hover without a fault, the same seed: on the estimate a fault-free hover already wanders
    (the node follows the estimate's slow error), so a row's figure is shown against this one."""
    return Flight(tmp_path_factory.mktemp("calm-hover"))


# ----------------------------------------------------------------------------- link
def test_packet_loss_30_percent(tmp_path, clean_helix):
    clean = clean_helix
    lossy = Flight(tmp_path / "l", [Fault("link_loss", 0.0, value=0.3)], mission=HELIX)
    ratio = lossy.res.rms_error_m / clean.res.rms_error_m
    ok = lossy.res.exit_code == 0 and ratio < 2.0
    assert record("MAVLink loss 30 % both ways, whole flight", "completes; RMS within 2x of clean",
                  f"RMS {rms_text(lossy.res)} vs {rms_text(clean.res)} ({ratio:.2f}x)", ok)


def test_latency_duplicates_and_reordering(tmp_path, clean_helix):
    clean = clean_helix
    bad = Flight(tmp_path / "b", [Fault("link_latency", 0.0, value=0.03, jitter_s=0.02),
                                  Fault("link_duplicate", 0.0, value=0.1), Fault("link_reorder", 0.0, value=0.1)],
                 mission=HELIX)
    ratio = bad.res.rms_error_m / clean.res.rms_error_m
    ok = bad.res.exit_code == 0 and ratio < 10.0
    assert record("link +30 ms (0-20 ms jitter), 10 % duplicated, 10 % reordered",
                  "completes; RMS within 10x (known limit: delay margin)",
                  f"RMS {rms_text(bad.res)} vs {rms_text(clean.res)} ({ratio:.2f}x)", ok)


def test_outage_longer_than_com_of_loss_t(tmp_path):
    f = Flight(tmp_path, [Fault("link_outage", T_FAULT, 4.0)])
    f.settle(15.0)
    modes = {m for t, _, _, m, _ in f.trace if t > T_FAULT}
    ok = f.res.exit_code == 4 and "AUTO.LAND" in modes and f.landed_disarmed()
    assert record("link outage 4 s (> COM_OF_LOSS_T 1 s)", "PX4 failsafe lands; node reports, stops (exit 4)",
                  f"exit {f.res.exit_code} ({f.res.reason}); PX4 {sorted(modes)}; landed {f.landed_disarmed()}", ok)


def test_autopilot_reboot_is_noticed_and_never_rearmed(tmp_path):
    f = Flight(tmp_path, [Fault("reboot", T_FAULT, 1.0)])
    f.settle(5.0)
    reason = f.res.reason
    ok = f.res.exit_code == 4 and "rebooted" in reason and not f.rearmed_after(T_FAULT)
    assert record("autopilot reboots mid-flight (silent 1 s)", "node notices, reports, never re-arms",
                  f"exit {f.res.exit_code}: {reason}; re-armed {f.rearmed_after(T_FAULT)}", ok)


def test_garbage_and_foreign_systems_on_the_nodes_link(tmp_path, calm_hover):
    from pymavlink.dialects.v20 import common as mavlink2

    rng = np.random.default_rng(3)
    foreign = mavlink2.MAVLink(None, srcSystem=42, srcComponent=1)
    own = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)

    def spam(srv):
        if T_FAULT < srv.t_s < T_FAULT + 3 and int(srv.t_s * 250) % 5 == 0:
            junk = [rng.integers(0, 256, rng.integers(1, 300), dtype=np.uint8).tobytes(),
                    mavlink2.MAVLink_heartbeat_message(2, 12, 128 | 1, 6 << 16, 4, 3).pack(foreign),
                    mavlink2.MAVLink_attitude_message(0, math.nan, math.nan, math.nan, 0, 0, 0).pack(own),
                    mavlink2.MAVLink_local_position_ned_message(0, 1e9, math.inf, 0, 0, 0, 0).pack(own)]
            for j in junk:
                srv.sock.sendto(j, srv.remote)
    f = Flight(tmp_path, on_step=spam)
    # On the estimate a fault-free hover wanders by more than the old 5 cm bound (the node follows
    # the estimate's slow error): "unaffected" is against the same flight without the junk.
    apart = f.apart(calm_hover, T_FAULT, T_FAULT + 3.0)
    dev, calm = f.deviation(T_FAULT, T_FAULT + 3.0), calm_hover.deviation(T_FAULT, T_FAULT + 3.0)
    # not 0: on the estimate the loop is sensitive enough that any perturbation moves it a few cm
    ok = f.res.exit_code == 0 and apart < 0.08
    assert record("random bytes, another system, NaN attitude, absurd position",
                  "ignored; within 8 cm of the same flight without them",
                  f"exit {f.res.exit_code}, {cm(apart)} apart; max deviation {given_and_true(dev)}, "
                  f"without them {given_and_true(calm)}", ok)


# ----------------------------------------------------------------------------- vehicle
HOVER_LONG = replace(HOVER, duration_s=10.0)  # the payload row's recovery needs more than 4 s after it


def test_mass_plus_30_percent(tmp_path):
    # Flown on the truth (sih airframe): the row times how fast the observer takes the payload in,
    # down to 2 cm; on the px4-sih estimate a fault-free hover already wanders 15-27 cm vertically
    # on the estimate itself (the node follows its 0.8 m slow error), so "back within 2 cm" never
    # happens there and the row would time the estimate, not the observer. The pose is PX4's
    # LOCAL_POSITION_NED, an estimator's, so the observer's z layer is the estimator's 5 cm: linear,
    # it takes the payload in within 2 cm after 6.7 s.
    f = Flight(tmp_path, [Fault("mass_scale", T_FAULT, value=1.3)], mission=HOVER_LONG, estimator=MODELS["truth"])
    t_end = T_FAULT + 8.0
    errs = f.errors(T_FAULT, t_end, axes="z")
    peak = max(e for _, e, _ in errs)
    late = [t for t, e, _ in errs if e > 0.02]
    recover_s = (max(late) - T_FAULT) if late else 0.0
    recovered = not late or max(late) < errs[-1][0]
    ok = f.res.exit_code == 0 and recovered and recover_s < 7.5 and peak < 0.60
    assert record("payload: mass +30 % mid-flight", "dip < 60 cm, back within 2 cm in < 7.5 s (L = 2)",
                  f"dip {cm(peak)}, within 2 cm after {recover_s:.2f} s" + ("" if recovered else " (not back)"), ok)


def test_gust_well_above_the_bound(tmp_path):
    f = Flight(tmp_path, [Fault("gust", T_FAULT, 1.0, value=(6.0, -4.0, 0.0))])
    # A horizontal gust, scored horizontally: the estimate's vertical wander is no part of it. The
    # slow return (49-50 cm 3 s later, 11.5 cm on clover4) is the sih airframe's: on sih with the
    # truth as the pose it is 48 cm too, the tilt held at the 45 deg limit.
    dev = f.deviation(T_FAULT, T_FAULT + 4.0, axes="xy")
    back = f.deviation(T_FAULT + 3.0, T_FAULT + 4.0, axes="xy")
    ok = f.res.exit_code == 0 and dev[0] < 2.8 and back[0] < 0.80
    assert record("gust 7.2 m/s^2 for 1 s (2.4x the bound D)", "pushed < 2.8 m, within 80 cm 3 s later (known limit)",
                  f"pushed {given_and_true(dev)}, {given_and_true(back)} after 3 s", ok)


def test_weak_motor(tmp_path, calm_hover):
    f = Flight(tmp_path, [Fault("weak_motor", T_FAULT, value=0.8, rotor=0)])
    dev = f.deviation(T_FAULT + 1.0, T_FAULT + 4.0)
    calm = calm_hover.deviation(T_FAULT + 1.0, T_FAULT + 4.0)
    apart = f.apart(calm_hover, T_FAULT, T_FAULT + 4.0)
    # scored against the same hover without the fault: on the estimate that one already wanders 14-25 cm
    ok = f.res.exit_code == 0 and apart < 0.27
    assert record("one motor at 80 % thrust", "holds within 27 cm of the same hover without it, lands",
                  f"max deviation {given_and_true(dev)}; without the fault {given_and_true(calm)}; "
                  f"{cm(apart)} apart", ok)


def test_hover_throttle_30_percent_off(tmp_path, clean_helix):
    # On the estimate the fault-free helix is 11-14 cm RMS (the old bound was 6 cm on the truth):
    # "absorbed" is against that helix, same seed.
    f = Flight(tmp_path, mission=HELIX, disturbance=replace(DRY_RUN.disturbance, hover_throttle_error=0.3))
    ratio = f.res.rms_error_m / clean_helix.res.rms_error_m
    ok = f.res.exit_code == 0 and ratio < 1.4
    assert record("MPC_THR_HOVER 30 % off", "observer absorbs it; helix RMS within 1.4x of the exact one",
                  f"RMS {rms_text(f.res)} vs {rms_text(clean_helix.res)} ({ratio:.2f}x)", ok)


# ----------------------------------------------------------------------------- operator
def test_pilot_takeover_stops_the_stream_and_is_never_fought(tmp_path):
    f = Flight(tmp_path, [Fault("pilot_takeover", T_FAULT, mode="POSCTL")])
    f.settle(5.0)
    sp = [(t, n) for t, _, _, _, n in f.trace]
    last_change = max(t for (t, n), (_, n0) in zip(sp[1:], sp) if n != n0)
    modes_after = {m for t, _, _, m, _ in f.trace if t > T_FAULT + 0.1}
    stop_s = last_change - T_FAULT
    ok = f.res.exit_code == 3 and stop_s <= 1.1 and modes_after == {"POSCTL"}
    assert record("pilot flips RC to POSCTL", "node stops streaming within one heartbeat, never takes it back",
                  f"last setpoint {stop_s:.2f} s after; PX4 stayed in {sorted(modes_after)}; exit {f.res.exit_code}", ok)


# ----------------------------------------------------------------------------- estimate and landing
def test_px4_refusing_auto_land_gets_the_nodes_blind_descent(tmp_path):
    f = Flight(tmp_path, [Fault("land_refused", T_FAULT)])
    said = [r for _, b, r in f.transitions() if b == "DESCEND"]
    down = [(t, p[2]) for t, p, *_ in f.trace if t >= f.res.transitions[-2][0]] if said else []
    ok = bool(said) and f.res.state == "DESCENDED" and f.res.exit_code == 5 and f.landed_disarmed()
    assert record("PX4 refuses AUTO.LAND (no local position)", "blind descent, level, until landed; disarm, exit 5",
                  f"{said[0][:40] if said else 'no descent'}...; landed {f.landed_disarmed()}, exit {f.res.exit_code}",
                  ok), (f.res.state, f.res.reason, len(down))


def test_a_runaway_estimate_stops_the_law(tmp_path):
    f = Flight(tmp_path, [Fault("estimate_runaway", T_FAULT, value=30.0)])
    f.settle(15.0)
    said = [r for _, b, r in f.transitions() if "diverged" in r]
    ok = bool(said) and f.res.exit_code == 1 and f.landed_disarmed()
    assert record("EKF2's position runs away at 30 m/s", "law stops at once, level, AUTO.LAND, exit 1",
                  f"{said[0][:45] if said else 'not caught'}...; landed {f.landed_disarmed()}", ok)


def test_no_marker_and_px4_on_vision_alone_never_arms(tmp_path):
    f = Flight(tmp_path, pose="aruco", camera=CameraConfig(), estimator=MODELS["vision"])
    armed = any(a for _, _, a, _, _ in f.trace)
    ok = f.res.state == "FAILED" and not armed and "no marker in view" in f.res.reason
    assert record("no marker from the ground, EKF2 on vision alone", "pre-flight refuses in one line, never arms",
                  f"{f.res.reason[:60]}...; armed {armed}", ok)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signals_land_then_exit_0(tmp_path, sig):
    sent = []

    def send(srv):
        if srv.t_s > T_FAULT and not sent:
            sent.append(srv.t_s)
            os.kill(os.getpid(), sig)
    f = Flight(tmp_path, on_step=send)
    kinds = [(a, b) for a, b, _ in f.transitions()]
    ok = f.res.exit_code == 0 and ("FLY", "LANDING") in kinds and f.landed_disarmed()
    name = signal.Signals(sig).name
    assert record(f"{name} in flight", "lands through AUTO.LAND, then exits 0",
                  f"exit {f.res.exit_code}, landed {f.landed_disarmed()}", ok)
