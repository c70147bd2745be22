"""node.pose_velocity_blend_rad_s: LOCAL_POSITION_NED's position blended with its own velocity
(node/pose.py VelocityBlend): no lag on a motion the velocity reports, the position's white part
removed, restarted at the position after a gap; MavlinkPose keeps the published position beside it."""

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from clover_stsmc.node.pose import MavlinkPose, VelocityBlend

DT = 0.02  # LOCAL_POSITION_NED at 50 Hz


def _run(blend, t, pos, vel):
    return np.array([blend(ti, p, v) for ti, p, v in zip(t, pos, vel)])


@pytest.mark.parametrize("crossover", [1.0, 2.0])
def test_no_lag_on_a_ramp_or_a_circle(crossover):
    t = np.arange(0.0, 20.0, DT)
    # a ramp (2 m/s north, climbing 0.5 m/s) and the helix's circle (1 m, 0.5 rad/s) east/down
    pos = np.stack([2.0 * t, np.cos(0.5 * t), -0.5 * t], axis=1)
    vel = np.stack([np.full_like(t, 2.0), -0.5 * np.sin(0.5 * t), np.full_like(t, -0.5)], axis=1)
    out = _run(VelocityBlend(crossover), t, pos, vel)
    err = out - pos
    assert np.max(np.abs(err[:, [0, 2]])) < 1e-9  # trapezoid integration is exact on a ramp
    assert np.max(np.abs(err[:, 1])) < 1e-4  # and 0.1 mm on the circle (a 1/s first-order filter: 0.5 m)


@pytest.mark.parametrize("crossover", [1.0, 2.0])
def test_white_part_removed_slow_error_kept(crossover):
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 120.0, DT)
    # a slow error consistent between position and velocity (EKF2's output predictor), plus 7 mm white
    slow = 0.15 * np.sin(0.4 * t + np.array([[0.0], [1.0], [2.0]])).T
    slow_dot = 0.06 * np.cos(0.4 * t + np.array([[0.0], [1.0], [2.0]])).T
    white = rng.normal(0.0, 0.007, slow.shape)
    out = _run(VelocityBlend(crossover), t, slow + white, slow_dot)
    resid = (out - slow)[250:]
    # the white part through a first-order low-pass at the crossover: sqrt(w dt / 2) of it
    expect = 0.007 * math.sqrt(crossover * DT / 2.0)
    assert np.std(resid) < 1.5 * expect
    assert np.std(resid) < 0.25 * 0.007
    assert abs(np.mean(resid)) < 1e-3  # the slow error is passed on, not filtered


def test_restarts_at_the_position_after_a_gap_or_a_bad_velocity():
    f = VelocityBlend(1.0)
    t = 0.0
    for k in range(100):  # a wrong velocity winds the filter 0.2 m off the position
        t = k * DT
        out = f(t, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0))
    assert out[0] > 0.1
    assert f(t + 0.6, (5.0, 1.0, -2.0), (0.0, 0.0, 0.0)) == (5.0, 1.0, -2.0)  # gap > 0.5 s
    nxt = f(t + 0.6 + DT, (5.0, 1.0, -2.0), (0.0, 0.0, 0.0))
    assert nxt == pytest.approx((5.0, 1.0, -2.0), abs=1e-12)
    assert f(t + 0.6 + 2 * DT, (5.0, 1.0, -2.0), (math.nan, 0.0, 0.0)) == (5.0, 1.0, -2.0)
    assert f(t + 0.6 + 3 * DT, (6.0, 1.0, -2.0), (9.0, 0.0, 0.0)) == (6.0, 1.0, -2.0)  # restarted
    assert f(1.0, (7.0, 1.0, -2.0), (0.0, 0.0, 0.0)) == (7.0, 1.0, -2.0)  # time went back: a reboot
    assert f(1.0, (8.0, 1.0, -2.0), (0.0, 0.0, 0.0)) == (7.0, 1.0, -2.0)  # the same stamp: the same estimate


class _Link:
    def listen(self, cb, types):
        self.cb = cb

    def px4_position_problem(self):
        return None  # EKF2 has a position


def _msg(ms, p, v):
    return M.MAVLink_local_position_ned_message(ms, *p, *v)


def test_mavlink_pose_keeps_the_published_position():
    link = _Link()
    pose = MavlinkPose(link, velocity_blend_rad_s=1.0)
    # arrival stamps bunched (two in one tick); the filter steps on PX4's own time_boot_ms
    link.cb(_msg(1000, (0.0, 0.0, -1.0), (1.0, 0.0, 0.0)), 10.0)
    link.cb(_msg(1020, (0.03, 0.0, -1.0), (1.0, 0.0, 0.0)), 10.03)
    link.cb(_msg(1040, (0.04, 0.0, -1.0), (1.0, 0.0, 0.0)), 10.03)
    out = pose.poll(10.03)
    assert [m.t_s for m in out] == [10.0, 10.03, 10.03]
    assert [m.raw_ned_m for m in out] == [(0.0, 0.0, -1.0), (0.03, 0.0, -1.0), (0.04, 0.0, -1.0)]
    assert [m.published_ned_m for m in out] == [m.raw_ned_m for m in out]
    assert out[0].pos_ned_m == (0.0, 0.0, -1.0)
    # the integrated velocity (0.02, then 0.04) pulled by 1 - exp(-0.02) towards the position
    k = 1.0 - math.exp(-0.02)
    x1 = 0.02 + k * (0.03 - 0.02)
    assert out[1].pos_ned_m[0] == pytest.approx(x1)
    assert out[2].pos_ned_m[0] == pytest.approx(x1 + 0.02 + k * (0.04 - x1 - 0.02))
    plain = MavlinkPose(link)  # no blend: the message as it is, marked as an estimator's published output
    link.cb(_msg(1060, (0.05, 0.0, -1.0), (1.0, 0.0, 0.0)), 10.05)
    (m,) = plain.poll(10.05)
    assert m.pos_ned_m == (0.05, 0.0, -1.0) and m.raw_ned_m == m.pos_ned_m and m.published_ned_m == m.pos_ned_m


def test_a_blended_flight_logs_and_scores_the_published_position(tmp_path):
    """A lockstep flight on the simulated PX4's EKF2-like estimate (--pose mavlink) with the blend:
    the observer's estimate loses the position's white part, the log's meas_* and the tracking
    score keep the position PX4 published."""
    from dataclasses import replace

    from clover_stsmc.config import Config, NodeConfig
    from clover_stsmc.node.log import read_log
    from clover_stsmc.node.mission import Mission
    from clover_stsmc.node.run import lockstep
    from sitl.estimator import MODELS
    from sitl.scenario import Scenario

    cfg = Config(node=replace(NodeConfig(), pose="mavlink", pose_velocity_blend_rad_s=1.0))
    mission = Mission("helix", radius_m=0.5, pitch_m=0.05, omega_rad_s=0.6, altitude_m=1.5, duration_s=8.0)
    r = lockstep(cfg, mission, tmp_path / "f.csv", scenario=Scenario(airframe="sih", estimator=MODELS["px4-sih"]))
    assert r.exit_code == 0, r.reason
    log = read_log(tmp_path / "f.csv")

    def col(name, fly_only=False):
        return np.array([float(v) for v, s in zip(log[name], log["state"])
                         if v not in ("", None) and (s == "FLY" or not fly_only)])

    def white_mm(x):  # the white part's std from the second difference
        return 1e3 * np.std(np.diff(x, 2)) / math.sqrt(6.0)

    assert 1.5 < white_mm(col("meas_x_m")) < 3.0  # 2 mm, as published (the model fitted to real PX4 SIH)
    assert white_mm(col("est_x_m")[::2]) < 0.5  # the observer's, on the blended pose
    # the score: every FLY tick's distance from the last published position (held) to the reference
    # (a row logs the state its tick ended in: a tick flown in FLY follows a FLY row)
    held, err = None, []
    for k, s in enumerate(log["state"]):
        if log["meas_x_m"][k] not in ("", None):
            held = np.array([float(log[f"meas_{a}_m"][k]) for a in "xyz"])
        if k > 0 and log["state"][k - 1] == "FLY":
            err.append(np.linalg.norm(held - np.array([float(log[f"ref_{a}_m"][k]) for a in "xyz"])))
    assert r.rms_error_m == pytest.approx(float(np.sqrt(np.mean(np.square(err)))), rel=1e-4)
