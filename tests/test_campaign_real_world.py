"""The campaign over the real world's spread : each new draw does what it says
in the flights (inner loop, estimator, link, wind), and the gain grid reaches the new controller
parameters."""

from pathlib import Path

import numpy as np
import pytest
import yaml

from clover_stsmc.campaign.batch import FlightSet, _controller, fly
from clover_stsmc.campaign.inner import gains_for, step_figures
from clover_stsmc.campaign.run import read_results, run_campaign, summary, tune, tuned_config_text
from clover_stsmc.campaign.spec import flight_set, load_campaign, parse_campaign
from clover_stsmc.config import ControlConfig, load_config
from clover_stsmc.control.gains import super_twisting_gains
from clover_stsmc.trajectories import Helix
from sitl.disturbances import DisturbanceConfig, Disturbances
from sitl.estimator import MODELS, Estimator
from sitl.inner_loop import InnerLoopGains, per_vehicle
from sitl.physics import VehicleBatch
from sitl.vehicle import load_airframe

ROOT = Path(__file__).resolve().parents[1]
SIH = load_airframe("sih")


def test_a_drawn_inner_loop_is_the_step_the_vehicle_flies():
    # Drawn in the campaign file, mapped to gains by flight_set, flown by the physics.
    c = parse_campaign({"trajectory": {"kind": "hover"}, "flights": 3, "airframe": "sih",
                        "draw": {"inner_t63_s": {"choice": [0.13, 0.28]}, "inner_overshoot": {"choice": [0.0, 0.12]}}},
                       "<t>")
    p = c.draw()
    fs = flight_set(p, 0, 3, {}, "sih")
    t63, over = step_figures(SIH, fs.inner_attitude_scale, fs.inner_rate_scale)
    np.testing.assert_allclose(t63, p["inner_t63_s"], atol=0.003)
    np.testing.assert_allclose(over, p["inner_overshoot"], atol=0.006)
    # PX4's defaults on sih, for scale: t63 0.18 s, 9 % overshoot
    t0, o0 = step_figures(SIH, [1.0], [1.0])
    assert 0.17 < t0[0] < 0.19 and 0.08 < o0[0] < 0.10


def test_slow_and_fast_corners_of_the_spread():
    att, rate, t63, over = gains_for("sih", [0.12, 0.30, 0.30, 0.12], [0.0, 0.0, 0.15, 0.15])
    np.testing.assert_allclose(t63, [0.12, 0.30, 0.30, 0.12], atol=0.003)
    np.testing.assert_allclose(over, [0.0, 0.0, 0.15, 0.15], atol=0.006)
    assert t63[1] > 2 * t63[0]
    assert rate[2] < rate[1]  # the overshoot comes from a rate loop slow for its attitude P


def test_per_vehicle_gains_at_unit_scale_fly_like_the_shared_ones():
    a, b = VehicleBatch(SIH, 3), VehicleBatch(SIH, 3)
    b.gains = per_vehicle(InnerLoopGains(), np.ones(3), np.ones(3))
    for v in (a, b):
        v.state[:, 2] = -5.0
        v.state[:, 13:17] = 0.49
        v.armed[:] = 1.0
        v.thrust_sp[:] = 0.5
        v.q_sp[:] = (0.995, 0.0998, 0.0, 0.0)
        v.step(300)
    np.testing.assert_array_equal(a.state, b.state)


def test_gust_std_per_axis_shows_in_the_wind():
    d = Disturbances(DisturbanceConfig(wind_ned_mps=(2.0, 1.0, 0.0), gust_std_mps=(1.0, 1.0, 0.5),
                                       gust_time_constant_s=1.0), 400, seed=1)
    w = []
    for k in range(2000):
        d.advance(k * 0.01, 0.01)
        w.append(d.wind.copy())
    w = np.array(w[500:])
    np.testing.assert_allclose(w.std(axis=(0, 1)), [1.0, 1.0, 0.5], rtol=0.06)
    np.testing.assert_allclose(w.mean(axis=(0, 1)), [2.0, 1.0, 0.0], atol=0.05)
    # the scalar form is the per-axis one with equal axes, draw for draw
    s = Disturbances(DisturbanceConfig(gust_std_mps=0.7), 4, seed=2)
    v = Disturbances(DisturbanceConfig(gust_std_mps=(0.7, 0.7, 0.7)), 4, seed=2)
    for k in range(10):
        s.advance(k * 0.01, 0.01)
        v.advance(k * 0.01, 0.01)
    np.testing.assert_array_equal(s.wind, v.wind)


def test_twice_the_sih_figures_doubles_the_estimate_error():
    n = 3000
    scale = np.where(np.arange(n) % 2 == 0, 1.0, 2.0)
    e = Estimator(MODELS["px4-sih"], 0.01, seed=3, n=n, scale=scale)
    for k in range(100):
        e.step(k * 0.01)
    pos_err, _ = e.errors()
    ratio = pos_err[1::2].std(axis=0) / pos_err[0::2].std(axis=0)
    np.testing.assert_allclose(ratio, 2.0, rtol=0.08)
    c = MODELS["px4-sih"]
    stated = np.array([c.horizontal_std_m, c.horizontal_std_m, c.vertical_std_m]) * np.array(c.axis_std_scale)
    np.testing.assert_allclose(pos_err[0::2].std(axis=0), stated, rtol=0.08)
    unscaled = Estimator(MODELS["px4-sih"], 0.01, seed=3, n=n)
    for k in range(100):
        unscaled.step(k * 0.01)
    np.testing.assert_array_equal(unscaled.errors()[0][0::2], pos_err[0::2])  # scale 1: the same draws


def _flights(n=2, **kw):
    fs = FlightSet.nominal(n)
    for k, v in kw.items():
        setattr(fs, k, np.broadcast_to(np.asarray(v, float), getattr(fs, k).shape).copy())
    return fs


HELIX = Helix((0.0, 0.0, -10.0), 1.0, 0.1, 0.5)


def test_the_batch_scores_the_position_given_and_the_truth():
    clean = fly("pid", HELIX, 8.0, _flights(), airframe=SIH)
    np.testing.assert_array_equal(clean["rms_given_m"], clean["rms_error_m"])
    dirty = fly("pid", HELIX, 8.0, _flights(20, estimator_scale=2.0, pose_rate_hz=50), airframe=SIH)
    # the vehicle follows its estimate: the truth is off by the estimator's slow error (1.6 m std
    # vertically at twice SIH's), the estimate much less
    assert np.median(dirty["rms_error_m"]) > 2 * np.median(dirty["rms_given_m"])
    assert not np.any(dirty["crashed"])


def test_a_link_delay_lags_the_loop():
    base = fly("stsmc", HELIX, 12.0, _flights(), airframe=SIH)
    zero = fly("stsmc", HELIX, 12.0, _flights(link_delay_s=0.0), airframe=SIH)
    np.testing.assert_array_equal(base["rms_error_m"], zero["rms_error_m"])
    late = fly("stsmc", HELIX, 12.0, _flights(link_delay_s=0.06), airframe=SIH)
    assert np.all(late["tilt_sp_p95_deg"] > 1.2 * base["tilt_sp_p95_deg"])  # 1.36x (1.5x+ before the lead had its own model)
    assert np.all(late["rms_error_m"] > 2 * base["rms_error_m"])


def test_wind_pushes_through_the_drag():
    calm = fly("pid", HELIX, 10.0, _flights(), airframe=SIH)
    windy = fly("pid", HELIX, 10.0, _flights(wind_ned_mps=[3.0, 0.0, 0.0]), airframe=SIH)
    # 3 m/s against 1 N/(m/s) of drag on 1 kg: a 3 m/s^2 push the PID's slow integrator lags behind
    assert np.all(windy["rms_error_m"] > calm["rms_error_m"] + 0.1)
    assert np.all(windy["tilt_sp_p95_deg"] > 12.0)


def test_the_grid_sets_C_lead_and_beta_on_x_and_y_and_L_only_the_observer():
    cfg = ControlConfig()
    n = 2
    hover = np.full(n, 0.5)
    ref = _controller(cfg, "stsmc", FlightSet.nominal(n), hover)
    fs = FlightSet.nominal(n)
    fs.gains = {"L": np.full(n, 3.0)}
    only_L = _controller(cfg, "stsmc", fs, hover)
    np.testing.assert_array_equal(only_L.gains.k1, ref.gains.k1)  # k1, k2 from C, not L
    np.testing.assert_array_equal(only_L.gains.k2, ref.gains.k2)
    assert not np.allclose(only_L.observer_gains.record()[2], ref.observer_gains.record()[2])
    fs.gains = {"C": np.full(n, 0.25), "lead_s": np.zeros(n), "beta": np.full(n, 4.0)}
    g = _controller(cfg, "stsmc", fs, hover).gains
    k1, k2 = super_twisting_gains(0.25)
    np.testing.assert_allclose(g.k1[:, :2], k1)
    np.testing.assert_allclose(g.k2[:, :2], k2)
    np.testing.assert_array_equal(g.k1[:, 2], ref.gains.k1[:, 2])  # z keeps the configuration's
    np.testing.assert_array_equal(g.lead_s, [[0.0, 0.0, cfg.inner_loop_lead_s[2]]] * n)
    np.testing.assert_array_equal(g.beta, [[4.0, 4.0, cfg.sta_linear_beta[2]]] * n)


def test_real_world_campaign_at_ci_size(tmp_path):
    data = yaml.safe_load((ROOT / "scripts" / "campaigns" / "real_world.yaml").read_text())
    full = load_campaign(ROOT / "scripts" / "campaigns" / "real_world.yaml")
    assert full.flights == 1000 and full.airframe == "sih" and len(full.gain_points()) == 12
    data.update(flights=4, batch=4, duration_s=8, gains={"C": [0.25, 1.0], "lead_s": [0.15], "beta": [2.0]})
    c = parse_campaign(data, "<ci>")
    res = read_results(run_campaign(c, tmp_path / "r", workers=1))
    rows = summary(res)
    assert len(rows) == 3 and all(r["flights"] == 4 for r in rows)
    assert np.all(np.isfinite(res["rms_given_m"]) | (res["crashed"] > 0))
    best = tune(rows, tv_max=1e9)
    assert best is not None
    (tmp_path / "tuned.yaml").write_text(tuned_config_text(best, c))
    cc = load_config(tmp_path / "tuned.yaml").control
    z = ControlConfig().sta_rate_bound_mps3[2]  # the grid draws C on x, y; z stays the shipped one
    assert cc.sta_rate_bound_mps3 == pytest.approx((best["gains"]["C"], best["gains"]["C"], z))
    assert cc.inner_loop_lead_s == pytest.approx((0.15, 0.15, 0.0))
