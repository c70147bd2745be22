"""STSMC on the HOSMO: the paper's helix, sliding accuracy, hover-throttle error, anti-windup, baseline."""

import numpy as np
import pytest

from clover_stsmc.config import ControlConfig, build_controller, paper_design, with_overrides
from clover_stsmc.control.controller import Reference
from clover_stsmc.sim import paper

SCENARIO = paper.PaperScenario()
# The paper's law (C = L, no lead, no linear terms), as `clover-stsmc sim` flies it without --config.
CFG = with_overrides(paper_design(ControlConfig()), disturbance_rate_bound_mps3=SCENARIO.disturbance_rate_bound_mps3())


@pytest.fixture(scope="module")
def helix_runs():
    return {name: paper.run(SCENARIO, CFG, name) for name in ("stsmc", "pid")}


def test_paper_helix_at_100hz_tracks_to_a_millimetre(helix_runs):
    m = paper.metrics(helix_runs["stsmc"])
    assert m["rms_position_error_m"] <= 1e-3
    assert m["rms_disturbance_error_mps2"] <= 0.02
    assert m["settling_time_s"] is not None and m["settling_time_s"] < 10.0


def test_both_starts_of_the_paper_converge():
    for start in ("zero", "on-trajectory"):
        m = paper.metrics(paper.run(paper.PaperScenario(start=start), CFG))
        assert m["rms_position_error_m"] <= 1e-3, start


def test_stsmc_beats_px4_baseline_tenfold_on_the_same_run(helix_runs):
    e_st = paper.metrics(helix_runs["stsmc"])["rms_position_error_m"]
    e_pid = paper.metrics(helix_runs["pid"])["rms_position_error_m"]
    assert e_pid >= 10 * e_st, f"pid {e_pid:.4f} m vs stsmc {e_st:.6f} m"


def test_sliding_variable_reaches_a_band_of_order_dt_squared():
    bands = {}
    for rate in (100.0, 200.0):
        res = paper.run(SCENARIO, with_overrides(CFG, rate_hz=rate))
        s = np.abs(res.sliding).max(axis=1)
        steady = s[res.t_s >= 10.0].max()
        bands[rate] = steady
        # Finite time: inside the band well before the end and for good.
        outside = np.nonzero(s > steady * 1.0001)[0]
        assert res.t_s[outside[-1]] < 10.0 if len(outside) else True
    ratio = bands[100.0] / bands[200.0]
    assert 2.8 < ratio < 6.0, f"|s| band ratio {ratio:.2f} for halved dt, expected ~4 (O(dt^2))"


@pytest.mark.parametrize("hover_error", [0.2, -0.2])
def test_altitude_converges_with_hover_throttle_20_percent_off(hover_error):
    # The vehicle's default bounds (L = 2 m/s^3): a thrust-map error is a step in
    # xi_z at t = 0, which the paper scenario's tight L_z = 0.25 would absorb only slowly.
    res = paper.run(paper.PaperScenario(hover_error=hover_error), ControlConfig())
    z_err = np.abs(res.pos_m[:, 2] - res.ref_pos_m[:, 2])
    assert z_err.max() < 0.5
    # Within 5 mm: the shipped law's 2 cm sat() floor on z (smoothing_min_m, for the rotors' lag on
    # a real loop) makes the z observer a linear channel there; the paper's law (paper_design) holds
    # the noiseless helix to a millimetre (test_paper_helix_at_100hz_tracks_to_a_millimetre).
    assert z_err[res.t_s >= 10.0].max() < 5e-3
    # The observer found the thrust-map error: about 1/6 of g along z.
    late = res.t_s >= 10.0
    xi_z = res.dist_est_mps2[late, 2] - SCENARIO.disturbance.at(res.t_s[late])[:, 2]
    # Too much thrust (node hover throttle high) pushes up: xi_z < 0 in NED.
    assert np.median(xi_z) == pytest.approx(-np.sign(hover_error) * 9.80665 * abs(hover_error) / (1 + hover_error), rel=0.05)


def _far_reference(n=1):
    z = np.zeros((n, 3))
    return Reference(np.tile([100.0, 0.0, 0.0], (n, 1)), z, z)


def test_integral_is_bounded_and_frozen_while_saturated():
    ctrl = build_controller(ControlConfig())
    st = ctrl.init_state(np.zeros((1, 3)))
    pos = np.zeros((1, 3))
    ws = []
    for _ in range(500):
        st, out = ctrl.step(st, pos, _far_reference(), 0.0, 0.01)
        ws.append(st.w_mps2[0, 0])
        assert out.setpoint.saturated[0, 0] == 1.0
    assert np.all(np.abs(ws) <= ControlConfig().disturbance_bound_mps2 + 1e-12)
    assert ws[-1] == ws[100], "w kept integrating into the tilt limit"


def test_frozen_holds_integrals_on_the_ground():
    ctrl = build_controller(ControlConfig())
    st = ctrl.init_state(np.zeros((1, 3)))
    ref = Reference(np.array([[0.0, 0.0, -1.0]]), np.zeros((1, 3)), np.zeros((1, 3)))
    for _ in range(200):  # the floor holds the vehicle at z = 0 while it is asked to climb
        st, _ = ctrl.step(st, np.zeros((1, 3)), ref, 0.0, 0.01, frozen=np.ones(1))
    assert np.all(st.w_mps2 == 0.0) and np.all(st.observer.dist_mps2 == 0.0)


@pytest.mark.parametrize("name", ["stsmc", "pid"])
def test_n_vehicles_in_one_call_equal_one_at_a_time(name):
    rng = np.random.default_rng(5)
    n = 8
    cfg = ControlConfig()
    many = build_controller(cfg, n, name)
    pos = rng.normal(0, 1, (n, 3))
    ref = Reference(rng.normal(0, 1, (n, 3)), rng.normal(0, 1, (n, 3)), rng.normal(0, 1, (n, 3)))
    yaw = rng.uniform(-3, 3, n)
    st_many = many.init_state(pos)
    for _ in range(5):
        st_many, out_many = many.step(st_many, pos, ref, yaw, 0.01)
    for i in range(n):
        one = build_controller(cfg, 1, name)
        st = one.init_state(pos[i:i + 1])
        r = Reference(ref.pos_m[i:i + 1], ref.vel_mps[i:i + 1], ref.acc_mps2[i:i + 1])
        for _ in range(5):
            st, out = one.step(st, pos[i:i + 1], r, yaw[i], 0.01)
        np.testing.assert_allclose(out.setpoint.q[0], out_many.setpoint.q[i], atol=1e-14)
        np.testing.assert_allclose(out.setpoint.thrust[0], out_many.setpoint.thrust[i], atol=1e-14)
