"""control/adaptation.py: the observer's L rises on a clean pose whose disturbance moves fast, and only
there; and the wind helix (truth estimate, SIH, 2/1/0 m/s with 1/1/0.5 m/s gusts) holds its RMS to
6 cm because of it."""

from dataclasses import replace

import numpy as np
import pytest

from clover_stsmc.config import Config, ControlConfig, NodeConfig, adaptation_ceilings
from clover_stsmc.control import adaptation as A
from clover_stsmc.node.mission import Mission
from clover_stsmc.node.run import lockstep
from oscillation_metrics import flight_metrics
from sitl.disturbances import DisturbanceConfig
from sitl.scenario import Scenario

CEIL = A.Ceilings.make((2.0, 2.0, 2.0), (8.0, 8.0, 2.0), (0.5, 0.5, 2.0), (1.0, 1.0, 2.0))


def run(white_m: float, dist_rate_mps3: float, seconds: float = 10.0, rate_hz: float = 30.0, seed: int = 0,
        flying: bool = True, ceilings=CEIL):
    """Feed the statistics innovations of white_m and a disturbance estimate that moves at
    dist_rate_mps3 (a triangle wave of 1 s legs, so its sign turns)."""
    rng = np.random.default_rng(seed)
    st = A.State.zeros(1)
    levels = []
    for k in range(int(seconds * rate_hz)):
        t = k / rate_hz
        leg = (t % 2.0) - 1.0
        dist = np.full((1, 3), dist_rate_mps3 * (1.0 - abs(leg)))
        A.step(st, white_m * rng.standard_normal((1, 3)), dist, np.array([True]), np.array([t]),
               np.array([flying]), ceilings)
        levels.append(st.level[0].copy())
    return st, np.array(levels)


def test_a_clean_pose_and_a_fast_disturbance_raise_l_to_its_ceiling():
    st, lv = run(1e-3, 6.0)
    assert lv[-1, 0] == pytest.approx(1.0) and lv[-1, 1] == pytest.approx(1.0)
    assert lv[-1, 2] == 0.0  # z has no ceiling above its L
    L, C = A.scales(st.level, CEIL)
    assert L[0, 0] == pytest.approx(4.0 ** 1.0) and C[0, 0] == pytest.approx(2.0)


def test_a_noisy_pose_never_raises_l():
    _, lv = run(8e-3, 3.0)  # PX4's EKF2: ~8 mm white in the innovations
    assert lv.max() == 0.0


def test_the_observers_layer_is_the_noise_on_a_noisy_pose_and_the_configured_one_on_a_clean_pose():
    """eps_per_white_noise: sat(e / eps) in the observer's disturbance channel as wide as the
    innovations' white part (in 0.5 mm steps), written into the controller's gains with the level,
    never under the configured eps; a clean pose keeps the configured one, and a back-off's undo
    gives it back."""
    from clover_stsmc.config import build_controller
    from clover_stsmc.control import flight_core as FC

    ceil = A.Ceilings.make((2.0, 2.0, 2.0), (8.0, 8.0, 2.0), (0.5, 0.5, 2.0), (1.0, 1.0, 2.0),
                           eps_base=(4e-6, 4e-6, 0.02), eps_per_white=(1.0, 1.0, 1.0))
    assert ceil.active
    noisy, _ = run(9e-3, 0.0, seconds=20.0, ceilings=ceil)
    clean, _ = run(1e-3, 0.0, seconds=20.0, ceilings=ceil)
    assert noisy.eps_m[0, :2] == pytest.approx([9e-3, 9e-3], abs=1.5e-3)  # the noise's own std
    assert np.all(np.round(noisy.eps_m / A.EPS_STEP_M, 9) % 1 == 0)
    assert np.all(clean.eps_m == 0.0)  # clean: none wanted
    # into the gains: the larger of the configured and the wanted, per axis (z: its 2 cm floor)
    ctrl = build_controller(ControlConfig(), 1)
    core = FC.start(ctrl, 0.0, np.zeros((1, 3)))
    core.adapt.eps_m[:] = [[9e-3, 9e-3, 9e-3]]
    core.adapt.changed = True
    FC._adapt_gains(core, ctrl)
    eps_in_use = ctrl.observer_gains.eps_m[0]
    assert eps_in_use[:2] == pytest.approx([9e-3, 9e-3]) and eps_in_use[2] == pytest.approx(0.02)
    # a back-off builds a controller from the gains in use: the core gives it the configured eps back
    fresh = build_controller(ControlConfig(), 1)
    fresh._obs_gains[:] = ctrl._obs_gains
    core.adapt.eps_m[:] = 0.0
    core.adapt.changed = True
    FC._adapt_gains(core, fresh)
    assert fresh.observer_gains.eps_m[0, 2] == pytest.approx(0.02)
    assert fresh.observer_gains.eps_m[0, 0] == pytest.approx(build_controller(ControlConfig(), 1).observer_gains.eps_m[0, 0])


def test_a_calm_clean_flight_keeps_the_configured_l():
    _, lv = run(1e-3, 0.2)  # a helix's drag turning: 0.25 m/s^3
    assert lv.max() == 0.0


def test_on_the_ground_nothing_rises():
    _, lv = run(1e-3, 3.0, flying=False)
    assert lv.max() == 0.0


def test_the_level_follows_the_rate_and_decays_after_it():
    st, _ = run(1e-3, 1.0)
    mid = st.level[0, 0]
    assert 0.0 < mid < 1.0  # 3.5 x ~1 m/s^3 over L = 2: part of the way to 8
    # the disturbance stops: the held rate decays over FALL_S
    for k in range(int(3 * A.FALL_S * 30)):
        t = 10.0 + k / 30.0
        A.step(st, 1e-3 * np.ones((1, 3)) * ((-1) ** k), np.zeros((1, 3)) + st.prev_dist_mps2, np.array([True]),
               np.array([t]), np.array([True]), CEIL)
    assert st.level[0, 0] == 0.0


def test_explicit_gains_or_null_ceilings_switch_it_off():
    assert adaptation_ceilings(ControlConfig()) is not None
    assert adaptation_ceilings(ControlConfig(gains={"k1": (1, 1, 1)})) is None
    assert adaptation_ceilings(ControlConfig(adaptive_rate_bound_max_mps3=None,
                                             adaptive_sta_rate_bound_max_mps3=None)) is None


HELIX = Mission("helix", radius_m=1.0, pitch_m=0.1, omega_rad_s=0.5, altitude_m=2.0, duration_s=30.0)
WIND = Scenario(airframe="sih", disturbance=DisturbanceConfig(wind_ned_mps=(2.0, 1.0, 0.0),
                                                              gust_std_mps=(1.0, 1.0, 0.5)))
# The node on the simulator's truth (--pose sitl), as the wind case of scripts/compare_controllers.py
# and docs/notes/control-lag.md's table fly it. On PX4's LOCAL_POSITION_NED of the truth at 30 Hz
# (--pose mavlink) the same helix is 0.3-1 cm worse: seeds 0-2 6.05 / 7.15 / 6.49 cm with the drag
# model, 5.92 / 6.57 / 6.22 without.
CFG = Config(node=NodeConfig(pose="sitl", oscillation_tilt_rms_deg=0.0))
FIXED = ControlConfig(adaptive_rate_bound_max_mps3=None, adaptive_sta_rate_bound_max_mps3=None)


def test_the_wind_helix_tracks_within_6_cm(tmp_path):
    """The helix in wind on the truth estimate: RMS <= 6 cm and tilt p95 <= 1.3x the PID's. The
    adaptation buys it: with fixed gains the RMS is 13.1 cm (seeds 0-1: 13.1, the tilt 1.2x);
    adapted 5.1 cm. On the truth at the simulator's rate, seed 0: 5.17 cm shipped
    (5.13 without the drag model), 12.3 with fixed gains."""
    m = {}
    for name, control, law in (("pid", ControlConfig(), "pid"), ("shipped", ControlConfig(), "stsmc"),
                                ("fixed", FIXED, "stsmc")):
        r = lockstep(replace(CFG, control=control), HELIX, tmp_path / f"{name}.csv", law, scenario=WIND)
        assert r.exit_code == 0, (name, r.state, r.reason)
        m[name] = flight_metrics(r.log_path)
        m[name]["rms_m"] = r.rms_error_m
    assert m["shipped"]["rms_m"] <= 0.06, m
    assert m["shipped"]["tilt_sp_p95_deg"] <= 1.3 * m["pid"]["tilt_sp_p95_deg"], m
    assert m["fixed"]["rms_m"] > 0.10, m  # what the adaptation buys


def test_a_backed_off_controller_keeps_the_level_over_its_own_gains():
    """The node's oscillation back-off builds a new controller from the gains in use (adapted ones):
    the core takes that controller's unadapted gains as the back-off of the unadapted ones."""
    from clover_stsmc.config import build_controller
    from clover_stsmc.control import flight_core as FC
    from clover_stsmc.control.controller import StsmcController
    from clover_stsmc.control.gains import StsmcGains, backed_off

    ctrl = build_controller(ControlConfig())
    base_obs, base_sta = ctrl._obs_gains.copy(), ctrl._gains.copy()
    core = FC.start(ctrl, 0.0, np.zeros((1, 3)))
    core.adapt.level[:] = [[0.5, 1.0, 0.0]]
    core.adapt.changed = True
    FC._adapt_gains(core, ctrl)
    L, C = A.scales(core.adapt.level, ctrl.ceilings)
    assert np.allclose(ctrl._obs_gains[2], base_obs[2] * L) and np.allclose(ctrl._gains[2], base_sta[2] * C)
    new = StsmcController(ctrl.observer_gains, backed_off(ctrl.gains, 0.5), ctrl.limits)
    new.ceilings = ctrl.ceilings
    FC._adapt_gains(core, new)  # same level: the back-off's gains stand, over its own unadapted ones
    assert np.allclose(core.adapt_base[1][2], 0.5 * base_sta[2]) and np.allclose(core.adapt_base[0], base_obs)
    assert np.allclose(new._gains[2], 0.5 * base_sta[2] * C)
    core.adapt.level[:] = 0.0
    core.adapt.changed = True
    FC._adapt_gains(core, new)
    assert np.allclose(new._gains[1:3], backed_off(StsmcGains(*base_sta), 0.5).record()[1:3])
    assert np.allclose(new._obs_gains, base_obs)
