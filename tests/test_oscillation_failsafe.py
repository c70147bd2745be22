"""The oscillation failsafe, flown: node and simulated PX4 in lockstep over real
UDP. On the dirty sitl (px4-sih estimate, sih airframe) the super-twisting loop limit-cycles; the
node must notice it in flight, back its gains off, and if the cycle survives that, hand the vehicle
to PX4's AUTO.LOITER with the reason, streaming until PX4 confirms. A clean flight must never trip it.
"""

from dataclasses import replace

import numpy as np
import pytest

from clover_stsmc.config import Config, ControlConfig, NodeConfig, paper_design, with_overrides
from clover_stsmc.control.gains import StsmcGains, backed_off
from clover_stsmc.node.flight import EXIT_FAILED
from clover_stsmc.node.log import read_log, summary_path
from clover_stsmc.node.mission import Mission
from clover_stsmc.node.run import lockstep
from sitl.estimator import MODELS
from sitl.scenario import Scenario

HELIX = Mission("helix", radius_m=1.0, pitch_m=0.1, omega_rad_s=0.5, altitude_m=2.0, duration_s=30.0)
DIRTY = Scenario(airframe="sih", estimator=MODELS["px4-sih"])
THRESHOLD_DEG = NodeConfig().oscillation_tilt_rms_deg


def fly(tmp_path, name, L=2.0, scenario=DIRTY, failsafe=True):
    """L: the paper's law (C = L, no lead, no linear terms) for that bound, which limit-cycles on the
    dirty sitl; None: the shipped law."""
    # PX4's position as published (no velocity blend, as a real flight flies it), whose noise keeps the
    # paper's law cycling; blended, its band RMS dips under the limit between bursts
    node = NodeConfig(pose="mavlink", oscillation_tilt_rms_deg=THRESHOLD_DEG if failsafe else 0.0,
                      pose_velocity_blend_rad_s=0.0)
    control = ControlConfig() if L is None else with_overrides(paper_design(ControlConfig()),
                                                                disturbance_rate_bound_mps3=(L, L, L))
    cfg = replace(Config(node=node), control=control)
    r = lockstep(cfg, HELIX, tmp_path / f"{name}.csv", "stsmc", scenario=scenario)
    return r, read_log(r.log_path)


def events(log) -> list[str]:
    return [e for e in log["event"] if e]


def test_back_off_is_halving_the_perturbation_bound():
    g = StsmcGains.make(1.5, [2.0, 3.0, 4.0], [1.0, 2.0, 3.0], 0.1, 5.0, 1.0, n=2)
    b = backed_off(g)
    np.testing.assert_allclose(b.k1, g.k1 / np.sqrt(2))
    np.testing.assert_allclose(b.k2, g.k2 / 2)
    for k in ("c1", "boundary_m_s", "w_max_mps2", "injection"):
        np.testing.assert_array_equal(getattr(b, k), getattr(g, k))
    assert g.k1[0, 0] == 2.0  # pure: the gains it was given are untouched
    with pytest.raises(ValueError):
        backed_off(g, 0.0)


def test_the_nodes_one_vehicle_detector_is_the_array_detector():
    """The node steps the float form (oscillation.detector_step_one) on its hot path: the same levels and
    band RMS as the array form over a series that goes ok -> back_off -> ok -> back_off -> hand_over."""
    from clover_stsmc import oscillation as O

    cfg = O.DetectorConfig()
    t = np.arange(0, 30, cfg.dt_s)
    amp = np.where((t > 2) & (t < 6), 0.3, 0.0) + np.where(t > 12, 0.3, 0.0)
    rng = np.random.default_rng(1)
    x = np.stack([amp * np.sin(2 * np.pi * 0.9 * t) + 0.01 * rng.standard_normal(t.size) + 0.05 * np.sin(0.5 * t),
                  amp * np.cos(2 * np.pi * 0.9 * t)], axis=1)
    levels, rms = O.detector_run(x, cfg)
    st, c = O.OneState.zeros(2), O.detector_coeffs(cfg)
    mine_l, mine_rms = [], []
    for row in x:
        st = O.detector_step_one(st, tuple(row), cfg, c)
        mine_l.append(st.level)
        mine_rms.append(np.sqrt(st.ms))
    np.testing.assert_array_equal(mine_l, levels[0])
    np.testing.assert_allclose(mine_rms, rms[0], rtol=1e-12, atol=1e-15)
    seen = [lv for k, lv in enumerate(mine_l) if k == 0 or lv != mine_l[k - 1]]
    assert seen == [O.OK, O.BACK_OFF, O.OK, O.BACK_OFF, O.HAND_OVER], seen


def test_a_limit_cycle_is_backed_off_in_flight(tmp_path):
    """The paper's law at L = 2 (the paper's defaults) limit-cycles on the dirty sitl: the node backs off
    and the flight ends as planned, with less tilt than the same flight without the failsafe."""
    r, log = fly(tmp_path, "on")
    off, off_log = fly(tmp_path, "off", failsafe=False)
    o, o_off = r.oscillation, off.oscillation
    backs = [e for e in events(log) if "backing the super-twisting gains off" in e]
    print(f"back-off: {o['backoffs']} time(s), tilt-setpoint p95 {o_off['tilt_sp_p95_deg']:.1f} -> "
          f"{o['tilt_sp_p95_deg']:.1f} deg, TV {o_off['u_tv_per_s']:.1f} -> {o['u_tv_per_s']:.1f}/s, peak "
          f"{o_off['peak_ratio']:.0f}x -> {o['peak_ratio']:.0f}x, RMS {off.rms_error_m * 100:.1f} -> "
          f"{r.rms_error_m * 100:.1f} cm; {backs}")
    assert off.oscillation["backoffs"] == 0 and not any(off_log["osc_level"])  # off: no detector at all
    assert r.exit_code == 0 and r.state == "DONE", (r.state, r.reason)
    assert o["backoffs"] >= 1 and len(backs) == o["backoffs"], events(log)
    # the warning says with what figures: the band RMS over the limit, and the gains before and after
    assert f"(limit {THRESHOLD_DEG:.1f} deg)" in backs[0] and "k1 (2.12, 2.12, 2.12) -> (1.5, 1.5, 1.5)" in backs[0]
    # the detector runs in FLY only (a row says the state at the tick's end: FLY's first tick was
    # TAKEOFF's, its last one says LANDING), and backs off a hold (2 s) after the band RMS went over
    rms = np.array([float(v) if v else np.nan for v in log["osc_rms_rad"]])
    states = np.array(log["state"])
    fly_rows = np.flatnonzero(states == "FLY")
    assert np.all(np.isnan(rms[:fly_rows[0] + 1])) and np.all(np.isfinite(rms[fly_rows[1:]]))
    assert np.all(np.isnan(rms[fly_rows[-1] + 2:]))
    t = np.array([float(v) for v in log["t_s"]])
    k_back = next(k for k, e in enumerate(log["event"]) if "backing the super-twisting gains off" in e)
    over = np.flatnonzero(np.degrees(rms) > THRESHOLD_DEG)
    assert over[0] < k_back and abs((t[k_back] - t[over[0]]) - 2.0) < 0.05
    assert o["tilt_sp_p95_deg"] < 0.8 * o_off["tilt_sp_p95_deg"], (o, o_off)
    assert o["u_tv_per_s"] < 0.8 * o_off["u_tv_per_s"], (o, o_off)


def test_a_back_off_that_helps_is_taken_again(tmp_path):
    """Gains for four times the paper's perturbation bound (L = 8): each halving lowers the cycle
    but not under the limit, so the node halves again (at most MAX_BACKOFFS times) and flies on."""
    import re

    from clover_stsmc.node.flight import BACK_OFF_PROGRESS, MAX_BACKOFFS

    r, log = fly(tmp_path, "warm", L=8.0)
    backs = [e for e in events(log) if "backing the super-twisting gains off" in e]
    rms = [float(re.search(r"oscillating: ([0-9.]+) deg RMS", e).group(1)) for e in backs]
    print(f"{r.state}, exit {r.exit_code}; band RMS at each back-off {rms} deg; {r.oscillation}")
    assert r.exit_code == 0 and r.state == "DONE", (r.state, r.reason)
    assert 2 <= len(backs) == r.oscillation["backoffs"] <= MAX_BACKOFFS
    assert all(b < BACK_OFF_PROGRESS * a + 0.05 for a, b in zip(rms, rms[1:])), rms  # each one helped
    assert "k2 (8.8, 8.8, 8.8) -> (4.4, 4.4, 4.4)" in backs[0] and "k2 (4.4, 4.4, 4.4) -> (2.2, 2.2, 2.2)" in backs[1]


def test_a_cycle_that_survives_the_back_off_hands_over_to_loiter(tmp_path):
    """Gains for 16 times the paper's perturbation bound (L = 32): the cycle runs at the tilt limit
    and halving the gains hardly lowers it, so the node hands over to AUTO.LOITER with the reason,
    keeps streaming until PX4 confirms, and exits 1 (docs/reference/failsafes.md: a hand-over)."""
    r, log = fly(tmp_path, "hot", L=32.0)
    srv = r.server
    ev = events(log)
    print(f"{r.state} ({r.reason}), exit {r.exit_code}; {ev[-3:]}; sitl {srv.ap.mode}, "
          f"altitude {-srv.v.pos_ned_m[0, 2]:.2f} m; {r.oscillation}")
    assert r.exit_code == EXIT_FAILED and r.state == "FAILED", (r.state, r.reason)
    assert r.oscillation["backoffs"] == 1
    to_handover = [t for t in r.transitions if t[2] == "HANDOVER"]
    assert len(to_handover) == 1 and to_handover[0][1] == "FLY", r.transitions
    reason = to_handover[0][3]
    assert "oscillating" in reason and "after backing off" in reason and "AUTO.LOITER" in reason, reason
    assert any(reason in e for e in ev), ev  # the reason is in the flight log
    assert ev.index(next(e for e in ev if "backing the super-twisting gains off" in e)) < \
        ev.index(next(e for e in ev if reason in e))
    # PX4 holds it in the air: AUTO.LOITER, armed, well off the ground
    assert srv.ap.mode == "AUTO.LOITER" and srv.ap.armed and -srv.v.pos_ned_m[0, 2] > 1.0
    # never a silent end: every row from take-off until PX4 confirmed AUTO.LOITER streamed a setpoint
    states = log["state"]
    first = states.index("TAKEOFF")
    last = max(k for k, s in enumerate(states) if s == "HANDOVER")
    assert all(log["streaming"][k] == "1" for k in range(first, last + 1))
    assert r.transitions[-1][3] == "PX4 in AUTO.LOITER; stopped streaming"
    # the closing summary's JSON beside the log says the same
    import json
    s = json.loads(summary_path(r.log_path).read_text())
    assert s["exit_code"] == EXIT_FAILED and s["oscillation"]["backoffs"] == 1
    assert s["oscillation"]["tilt_sp_p95_deg"] > 3 * THRESHOLD_DEG


@pytest.mark.parametrize("case,scenario,margin", [("clean", Scenario(), 0.8), ("dirty", DIRTY, 1.0)])
def test_the_shipped_law_never_trips_it(tmp_path, case, scenario, margin):
    """The shipped law (lead, C = 0.5 on x and y, linear terms), on the clean dry run (truth
    estimator, clover4) and on the dirty sitl where the paper's law trips it within 3 s: the
    detector's band RMS stays under its limit the whole flight."""
    r, log = fly(tmp_path, case, L=None, scenario=scenario)
    rms = np.array([float(v) for v in log["osc_rms_rad"] if v])
    peak_deg = float(np.degrees(rms.max()))
    print(f"{case}: band RMS max {peak_deg:.1f} deg (limit {THRESHOLD_DEG:g}); {r.oscillation}; "
          f"RMS {r.rms_error_m * 100:.2f} cm")
    assert r.exit_code == 0 and r.state == "DONE", (r.state, r.reason)
    assert r.oscillation["backoffs"] == 0 and set(v for v in log["osc_level"] if v) == {"0"}
    assert not [e for e in events(log) if "oscillat" in e]
    assert rms.size > 2500 and peak_deg < margin * THRESHOLD_DEG
