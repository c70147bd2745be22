"""The law on PX4's published estimate (docs/notes/law-on-px4-estimate.md): the pose as published by
default, the velocity's bias filter, an estimator's pose never taken for a clean one, and the
comparison script's fitted-helix RMS and line ratio."""

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from clover_stsmc.config import ControlConfig, NodeConfig, adaptation_ceilings
from clover_stsmc.control import adaptation as ADAPT
from clover_stsmc.node.pose import VelocityBiasBlend, VelocityBlend
from clover_stsmc.oscillation import line_ratio

ROOT = Path(__file__).resolve().parents[1]
FLIGHTS = Path("/work/shared/px4-sih-flights")
DT = 0.02


def _run(f, t, pos, vel):
    return np.array([f(ti, p, v) for ti, p, v in zip(t, pos, vel)])


def test_defaults_fly_the_position_as_published_with_a_layer_for_the_estimate():
    assert NodeConfig().pose_velocity_blend_rad_s == 0.0
    assert ControlConfig().estimate_eps_min_m == (0.1, 0.1, 0.05)


def test_a_velocity_bias_offsets_the_blend_not_the_bias_filter():
    t = np.arange(0.0, 30.0, DT)
    pos = np.stack([np.cos(0.5 * t), np.sin(0.5 * t), -0.1 * t], axis=1)
    vel = np.stack([-0.5 * np.sin(0.5 * t), 0.5 * np.cos(0.5 * t), np.full_like(t, -0.1)], axis=1)
    bias = np.array([0.2, -0.3, 0.1])  # EKF2's velocity off its own position's derivative
    blend = _run(VelocityBlend(1.0), t, pos, vel + bias) - pos
    fixed = _run(VelocityBiasBlend(1.0), t, pos, vel + bias) - pos
    late = t > 15.0
    assert np.allclose(blend[late].mean(axis=0), bias / 1.0, rtol=0.02)  # b / w (the discrete filter: 0.99 b / w)
    assert np.max(np.abs(fixed[late])) < 1e-3
    f = VelocityBiasBlend(1.0)
    _run(f, t, pos, vel + bias)
    assert np.allclose(f.bias_mps, bias, atol=1e-3)


def test_bias_filter_no_lag_and_restarts():
    t = np.arange(0.0, 10.0, DT)
    pos = np.stack([2.0 * t, np.zeros_like(t), -0.5 * t], axis=1)
    vel = np.stack([np.full_like(t, 2.0), np.zeros_like(t), np.full_like(t, -0.5)], axis=1)
    f = VelocityBiasBlend(2.0)
    assert np.max(np.abs(_run(f, t, pos, vel) - pos)) < 1e-9
    assert f(t[-1] + 0.6, (5.0, 1.0, -2.0), (0.0, 0.0, 0.0)) == (5.0, 1.0, -2.0)  # a gap restarts it
    assert f.bias_mps == (0.0, 0.0, 0.0)
    assert f(t[-1] + 0.62, (5.0, 1.0, -2.0), (math.nan, 0.0, 0.0)) == (5.0, 1.0, -2.0)


def _adapt(raw_offset, white_m, n_steps=400):
    cfg = ControlConfig()
    ceil = adaptation_ceilings(cfg, 1)
    st = ADAPT.State.zeros(1)
    rng = np.random.default_rng(1)
    prior = np.zeros((3, 1, 3))
    for k in range(n_steps):
        # a disturbance estimate moving fast (3 m/s^3): on a clean pose L rises to its ceiling
        prior[2, 0, :] = 3.0 * 0.02 * k if (k // 50) % 2 == 0 else prior[2, 0, :] - 3.0 * 0.02
        innov = rng.normal(0.0, white_m, (1, 3))
        ADAPT.step_after_measure(st, prior, np.zeros((1, 3)), innov, None if raw_offset is None else np.zeros((1, 3)),
                                 np.ones(1, dtype=bool), np.array([0.02 * k]), np.zeros(1, dtype=bool), ceil)
    return st


def test_an_estimators_pose_is_never_clean_and_has_its_layer():
    clean = _adapt(None, 1e-3)
    assert clean.level[0, 0] > 0.5  # a clean pose (1 mm, no estimator): L rises
    assert clean.eps_m[0, 0] == 0.0  # and the configured eps stands
    est = _adapt("published", 1e-3)  # PX4's LOCAL_POSITION_NED, as smooth (a real EKF2: about 1 mm)
    assert np.all(est.level == 0.0)
    assert np.allclose(est.eps_m[0], ControlConfig().estimate_eps_min_m)


def test_fitted_helix_rms_takes_out_the_centre_and_the_time_origin():
    sys.path.insert(0, str(ROOT / "scripts"))
    import compare_controllers as cc
    t = np.arange(0.0, 30.0, 0.01)

    def helix(tt):
        return np.stack([np.cos(0.5 * tt), np.sin(0.5 * tt), -2.0 - 0.05 * tt], axis=1)
    ref = helix(t)
    flown = helix(t[300:] - 0.45) + np.array([0.1, -0.2, 0.3])  # late by 0.45 s, elsewhere
    raw = float(np.sqrt(np.mean(np.sum((flown - ref[300:]) ** 2, axis=1))))
    assert raw > 0.3
    assert cc.fitted_helix_rms(t[300:], flown, t, ref) < 1e-3
    noise = np.random.default_rng(0).normal(0.0, 0.01, flown.shape)
    assert cc.fitted_helix_rms(t[300:], flown + noise, t, ref) == pytest.approx(0.01 * math.sqrt(3), rel=0.05)
    # a line at 1 Hz over a flat spectrum stands out of its neighbourhood; the flat spectrum does not
    rng = np.random.default_rng(2)
    u = rng.normal(0.0, 1.0, (2, 3000))
    _, r_flat = line_ratio(u, 0.01)
    f, r_line = line_ratio(u + 0.5 * np.sin(2 * math.pi * 1.0 * np.arange(3000) * 0.01), 0.01)
    assert r_flat < 3.0 and r_line > 10.0 and f == pytest.approx(1.0)


@pytest.mark.skipif(not (FLIGHTS / "node-gps.csv").exists(), reason="the shared real PX4 SIH flights")
def test_on_the_real_flights_the_blend_sits_off_px4s_position():
    sys.path.insert(0, str(ROOT / "scripts"))
    import replay_pose_filter as rp
    fl = rp.load(FLIGHTS / "node-gps.csv")
    a = fl["air"]
    off = {}
    for label, f in (("blend", VelocityBlend(1.0)), ("bias", VelocityBiasBlend(2.0))):
        q = rp.run_filter(f, fl["t"], fl["pos"], fl["vel"])
        off[label] = rp.rms((q - fl["pos"])[a])
        # neither is closer to the truth in 0.5-3 Hz than the position itself (y, the noisiest axis)
        assert rp.band_rms(fl["t"], q - fl["truth"], a, (0.5, 3.0))[1] >= \
            0.95 * rp.band_rms(fl["t"], fl["pos"] - fl["truth"], a, (0.5, 3.0))[1]
    assert off["blend"][1] > 0.2  # 0.27 m on y
    assert np.all(off["bias"] < 0.03)
