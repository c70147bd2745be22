"""The lag-and-noise design (control/design.py) against its own per-axis simulation of the node's loop."""

import math

import numpy as np
import pytest

from clover_stsmc.control.design import (
    AxisGains, LagModel, NoiseModel, _hosmo, design_gains, fit_inner_loop, position_noise_from_innovations,
    predict_chatter, predict_cycle, simulate_axis, simulate_lag,
)
from clover_stsmc.control.gains import ObserverGains
from clover_stsmc.control.observer import ObserverState, hosmo_update
from clover_stsmc.oscillation import band_rms, spectral_peak

G = 9.80665
DEFAULT = AxisGains.from_bound(2.0)  # the paper's design at L = 2: every gain from the bound (gains.py)
PX4_LAG = LagModel.second_order_from_step(0.195, 0.09)  # real SIH: t63 0.19-0.20 s, 8-10 % overshoot
PX4_NOISE = NoiseModel()  # EKF2: 0.15 m / 5 s Gauss-Markov + 7 mm white at 50 Hz, as measured on PX4 SIH
SMOOTH_NOISE = NoiseModel(slow_order=2, pose_delay_s=0.02)  # an EKF's error is smooth below ~1 s
CLEAN = NoiseModel(0.0, 0.0, 5.0)
RECOMMENDED = design_gains(PX4_LAG, SMOOTH_NOISE).gains  # docs/notes/control-lag.md: C = 0.27, k1 0.78, k2 0.30


def fly(gains, lag=PX4_LAG, noise=PX4_NOISE, dist=(0.0, 0.0), seed=3):
    """The x and y axes of the default helix; returns u (2, K), tilt (K,), est and true errors."""
    run = simulate_axis(gains, lag, noise, n=2, seed=seed, phase_rad=np.array([0.0, -math.pi / 2]),
                        dist_amp_mps2=np.array(dist))
    sl = run.settled(5.0)
    u = run.u_cmd_mps2[:, sl]
    tilt = np.arctan(np.hypot(u[0], u[1]) / G)
    est = np.sqrt(((run.x_est_m - run.ref_m)[:, sl] ** 2).sum(0).mean())
    true = np.sqrt(((run.x_m - run.ref_m)[:, sl] ** 2).sum(0).mean())
    return u, tilt, est, true


def test_lag_model_reproduces_the_px4_step():
    t63, t90, over = PX4_LAG.step_figures()
    assert t63 == pytest.approx(0.195, abs=0.005)
    assert over == pytest.approx(0.09, abs=0.005)
    assert 0.24 <= t90 <= 0.30  # measured 0.26 s: the second-order shape fits the third figure too


def test_vectorized_observer_matches_the_project_kernel():
    rng = np.random.default_rng(0)
    og = ObserverGains.make(2.52, 3.37, 2.2, 4e-6, 6.0)
    st = ObserverState(rng.normal(size=(1, 3)), rng.normal(size=(1, 3)), rng.normal(size=(1, 3)))
    y, u = rng.normal(size=(1, 3)), rng.normal(size=(1, 3))
    ref = hosmo_update(st, y, u, 0.013, og)
    mine = _hosmo(st.pos_m[0], st.vel_mps[0], st.dist_mps2[0], y[0], u[0], 0.013, 2.52, 3.37, 2.2, 4e-6, 6.0)
    np.testing.assert_allclose(np.stack(mine), np.stack([ref.pos_m[0], ref.vel_mps[0], ref.dist_mps2[0]]),
                               rtol=1e-12, atol=1e-12)


def test_default_gains_limit_cycle_like_the_real_px4():
    u, tilt, _, _ = fly(DEFAULT)
    pk = spectral_peak(u, 0.01)
    # real PX4 SIH: setpoints +-25 deg at 0.80-0.84 Hz, u std 3.1 m/s^2 (horizontal vector)
    assert np.all((pk.freq_hz > 0.6) & (pk.freq_hz < 1.0)) and np.all(pk.ratio > 30)
    assert 20.0 < math.degrees(np.percentile(tilt, 95)) < 32.0
    assert 2.5 < math.hypot(*u.std(axis=1)) < 4.0


def test_describing_function_matches_the_simulated_cycle_clean():
    # without noise the cycle is the STA's own: the harmonic balance of Boiko & Fridman
    for lag in (PX4_LAG, LagModel(0.2)):
        p = predict_cycle(DEFAULT.k1, DEFAULT.k2, DEFAULT.c1, lag)
        u, _, _, _ = fly(DEFAULT, lag, CLEAN)
        pk = spectral_peak(u, 0.01)
        sim_std = float(u.std(axis=1).mean())
        assert p.freq_hz == pytest.approx(float(pk.freq_hz.mean()), rel=0.2)
        assert p.u_amp_mps2 / math.sqrt(2) == pytest.approx(sim_std, rel=0.3)


def test_prediction_with_noise_matches_the_simulation():
    for gains in (DEFAULT, RECOMMENDED):
        p = predict_chatter(gains, PX4_LAG, PX4_NOISE)
        u, _, _, _ = fly(gains)
        assert p.u_std_mps2 == pytest.approx(float(band_rms(u).mean()), rel=0.3)


def test_cycle_amplitude_scales_with_the_sta_rate_bound_and_frequency_does_not():
    a = predict_cycle(1.5 * math.sqrt(2.0), 2.2, 1.5, PX4_LAG)
    b = predict_cycle(1.5 * math.sqrt(0.5), 0.55, 1.5, PX4_LAG)
    assert b.freq_hz == pytest.approx(a.freq_hz, rel=1e-3)
    assert b.u_amp_mps2 == pytest.approx(a.u_amp_mps2 / 4, rel=1e-3)


@pytest.mark.parametrize("noise, factor, tilt_factor", [(PX4_NOISE, 0.55, 0.7), (SMOOTH_NOISE, 0.35, 0.5)])
def test_recommended_gains_remove_the_cycle_and_keep_tracking(noise, factor, tilt_factor):
    u0, tilt0, est0, _ = fly(DEFAULT, noise=noise, dist=(0.6, 0.4))
    u1, tilt1, est1, _ = fly(RECOMMENDED, noise=noise, dist=(0.6, 0.4))
    # the rough first-order Gauss-Markov noise keeps a floor any tracking loop transmits
    assert band_rms(u1).max() < factor * band_rms(u0).min()
    assert math.degrees(np.percentile(tilt1, 95)) < tilt_factor * math.degrees(np.percentile(tilt0, 95))
    assert est1 < 1.5 * est0  # the paper's disturbance, scored on the estimate, noise in


def test_recommended_gains_track_better_on_a_clean_loop():
    # clean loop (truth, the lag alone): the cycle was the tracking error, so it gets better
    _, _, c0, _ = fly(DEFAULT, noise=CLEAN, dist=(0.6, 0.4))
    _, _, c1, _ = fly(RECOMMENDED, noise=CLEAN, dist=(0.6, 0.4))
    assert c1 < 0.5 * c0 and c1 < 0.02


@pytest.mark.parametrize("bound", [0.35, 0.5])
def test_design_meets_its_bound_in_simulation(bound):
    d = design_gains(PX4_LAG, SMOOTH_NOISE, u_std_bound_mps2=bound)
    assert d.feasible and 0.05 < d.sta_rate_bound_mps3 < 1.0
    assert float(d.gains.lambda3) == pytest.approx(2.2)  # the observer keeps its L = 2
    u, _, _, _ = fly(d.gains, noise=SMOOTH_NOISE)
    assert band_rms(u).max() < 1.2 * bound


def test_design_says_when_no_gains_meet_the_bound():
    # the rough noise's floor: any loop that follows the estimate transmits it
    d = design_gains(PX4_LAG, PX4_NOISE, u_std_bound_mps2=0.35)
    assert not d.feasible and d.prediction.u_std_mps2 > 0.35


def test_fit_inner_loop_recovers_lag_and_delay():
    t = np.arange(0, 20, 0.01)
    rng = np.random.default_rng(1)
    sp = np.radians(10) * np.sign(np.sin(2 * math.pi * 0.3 * t)) + np.radians(3) * np.sin(2.1 * t)
    truth = LagModel(0.17, 0.03)
    att = simulate_lag(truth, t, sp) + np.radians(0.2) * rng.standard_normal(t.size)
    fit = fit_inner_loop(t, sp, att)
    assert fit.model.tau_s == pytest.approx(0.17, rel=0.1)
    assert fit.model.delay_s == pytest.approx(0.03, abs=0.011)
    assert fit.r2 > 0.99
    att2 = simulate_lag(PX4_LAG, t, sp)
    fit2 = fit_inner_loop(t, sp, att2, second_order=True)
    assert fit2.model.zeta == pytest.approx(PX4_LAG.zeta, abs=0.06)
    assert fit2.rms_rad < fit_inner_loop(t, sp, att2).rms_rad  # the overshoot needs the 2nd order


def test_fit_inner_loop_refuses_a_flat_setpoint():
    t = np.arange(0, 5, 0.01)
    with pytest.raises(ValueError, match="does not move"):
        fit_inner_loop(t, np.zeros_like(t), np.zeros_like(t))


def test_noise_from_innovations():
    rng = np.random.default_rng(2)
    slow = np.cumsum(rng.standard_normal(3000)) * 1e-4
    e = slow + 0.007 * rng.standard_normal(3000)
    nm = position_noise_from_innovations(e, 0.02)
    assert nm.white_std_m == pytest.approx(0.007, rel=0.1)
    assert nm.pose_rate_hz == pytest.approx(50.0)


def test_pid_in_the_same_loop_does_not_cycle():
    # as on the real PX4: same plumbing, --controller pid, no oscillation
    run = simulate_axis(DEFAULT, PX4_LAG, PX4_NOISE, n=2, seed=3, phase_rad=np.array([0.0, -math.pi / 2]),
                        controller="pid")
    u_pid = run.u_cmd_mps2[:, run.settled(5.0)]
    u_sta, _, _, _ = fly(DEFAULT)
    assert band_rms(u_pid).max() < 0.3 * band_rms(u_sta).min()
