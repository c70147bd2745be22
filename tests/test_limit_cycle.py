"""The limit cycle behind a real PX4's lagged inner loop, on the simulated PX4. On a simulated PX4 as
dirty as the real one (EKF2-like estimate in LOCAL_POSITION_NED, the SIH quad and its inner loop)
the super-twisting loop with the paper's law (C = L = 2, the paper's defaults, flown on PX4's
position as published, as a real flight flies it) limit-cycles as it does on a real PX4 v1.15.4
SIH, while PX4's own PID on the same run does not; the shipped law does not either.
`limit_cycle_violations` states the property a law that does not chatter must have; the paper's law
must violate it by a wide margin (if it stops doing so, the simulator has gone clean and the test
of the shipped law proves nothing). The shipped law tracks better than half the PID's error and
holds the tilt bound, 1.5x the PID's; its strongest 0.5-3 Hz line stands under 3x its own
neighbourhood (oscillation.line_ratio), where the paper's law's cycle stands far above it, and
against the band's median it stays under a third of the paper's law's. The paper's law as the shipped defaults fails
`test_the_shipped_law_does_not_limit_cycle` (3.4x the tilt, the 91x line at 1.0 Hz); without the
drag model, the velocity blend and the observer's eps sized to the noise the law's tilt is 2.0x,
over the 1.5x bound.
"""

from dataclasses import replace

import pytest

from clover_stsmc.config import Config, ControlConfig, NodeConfig, paper_design, with_overrides
from clover_stsmc.node.mission import Mission
from clover_stsmc.node.run import lockstep
from oscillation_metrics import flight_metrics
from sitl.estimator import MODELS
from sitl.scenario import Scenario

# `clover-stsmc fly --sitl`'s mission defaults: helix r 1 m, b 0.1 m/rad, w 0.5 rad/s, 2 m up.
HELIX = Mission("helix", radius_m=1.0, pitch_m=0.1, omega_rad_s=0.5, altitude_m=2.0, duration_s=30.0)
DIRTY = Scenario(airframe="sih", estimator=MODELS["px4-sih"])
# The node flies on what PX4 publishes, as on the real vehicle; the oscillation failsafe off, since
# this measures the controller itself (tests/test_oscillation_failsafe.py flies the failsafe).
CFG = Config(node=NodeConfig(pose="mavlink", oscillation_tilt_rms_deg=0.0))
LAWS = {  # (control, node overrides)
    "paper-L2": (with_overrides(paper_design(ControlConfig()), disturbance_rate_bound_mps3=(2.0, 2.0, 2.0)),
                 {"pose_velocity_blend_rad_s": 0.0}),
    "shipped": (ControlConfig(), {}),
}

TILT_RATIO_MAX = 1.5  # stsmc tilt-setpoint p95 <= 1.5x PID's on the same run
PEAK_RATIO_MAX = 3.0  # no line in u between 0.5 and 3 Hz above 3x the band's median level
SHIPPED_TILT_RATIO_MAX = TILT_RATIO_MAX  # the same bound
SHIPPED_PEAK_SHARE_MAX = 0.3  # its band-median peak against the paper's law's
SHIPPED_PEAK_RATIO_MAX = 8.0  # and in itself: the followed slow error's slope at 0.5 Hz reads 5-7x
LINE_RATIO_MAX = 3.0  # no line in u between 0.5 and 3 Hz above 3x its neighbourhood (bins 0.15-0.55 Hz away)


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    """The default helix on the same seeded dirty simulator: PX4's PID and each law; their
    oscillation metrics (tests/oscillation_metrics.py) and RMS."""
    tmp = tmp_path_factory.mktemp("limit-cycle")
    out = {}
    for name, (control, node) in [("pid", (ControlConfig(), {}))] + list(LAWS.items()):
        cfg = replace(CFG, control=control, node=replace(CFG.node, **node))
        r = lockstep(cfg, HELIX, tmp / f"{name}.csv", "pid" if name == "pid" else "stsmc", scenario=DIRTY)
        assert r.exit_code == 0, (name, r.state, r.reason)
        m = flight_metrics(r.log_path)
        m["rms_measured_m"], m["rms_truth_m"] = r.rms_error_m, r.truth_rms_error_m
        out[name] = m
    return out


def limit_cycle_violations(st: dict, pid: dict, tilt_ratio_max: float = TILT_RATIO_MAX,
                           peak_ratio_max: float = PEAK_RATIO_MAX) -> list[str]:
    """What a controller that does not chatter on a real loop must satisfy: its tilt-setpoint p95 and u's
    strongest 0.5-3 Hz line within the bounds."""
    bad = []
    if st["tilt_sp_p95_deg"] > tilt_ratio_max * pid["tilt_sp_p95_deg"]:
        bad.append(f"tilt-setpoint p95 {st['tilt_sp_p95_deg']:.1f} deg > {tilt_ratio_max}x the PID's "
                   f"{pid['tilt_sp_p95_deg']:.1f} deg")
    if st["peak_ratio"] > peak_ratio_max:
        bad.append(f"a line in u at {st['peak_hz']:.2f} Hz, {st['peak_ratio']:.0f}x the 0.5-3 Hz median level")
    return bad


def test_papers_law_limit_cycles_on_the_dirty_sitl(flights):
    st, pid = flights["paper-L2"], flights["pid"]
    bad = limit_cycle_violations(st, pid)
    # Like the real PX4 (stsmc tilt p95 33 deg vs PID 5.3-6.2 deg, 0.80-0.84 Hz): both properties broken,
    # by a wide margin, and the cycle is a horizontal one in the band.
    assert len(bad) == 2, (bad, flights)
    assert st["tilt_sp_p95_deg"] > 2.5 * pid["tilt_sp_p95_deg"], flights
    assert 0.5 <= st["peak_hz"] <= 3.0 and st["peak_ratio"] > 30, flights
    assert st["u_tv_per_s"] > 4 * pid["u_tv_per_s"], flights  # the control works hard for nothing
    assert st["u_xy_std_mps2"] > 1.0, flights  # the helix needs ~0.25 m/s^2
    assert st["line_ratio"] > 3 * LINE_RATIO_MAX, flights  # a cycle stands out of its neighbourhood too


def test_the_shipped_law_does_not_limit_cycle(flights):
    st, pid, paper = flights["shipped"], flights["pid"], flights["paper-L2"]
    # Any loop following the estimate transmits its slow error: below 0.5 Hz u carries 6-8x the
    # level of the band's 0.5 Hz bins, so against the band's median the band's lower edge reads 5-7x
    # with no line there (PX4's own PID: 7-10x on the published position). Against the band's median
    # the bound is a share of the paper's law's cycle and 8x; a line is judged against its neighbours.
    bad = limit_cycle_violations(st, pid, SHIPPED_TILT_RATIO_MAX,
                                 min(SHIPPED_PEAK_SHARE_MAX * paper["peak_ratio"], SHIPPED_PEAK_RATIO_MAX))
    assert not bad, (bad, flights)
    assert st["line_ratio"] <= LINE_RATIO_MAX, (st["line_hz"], st["line_ratio"], flights)
    assert st["rms_measured_m"] < 0.5 * pid["rms_measured_m"], flights  # it still tracks
    assert st["rms_measured_m"] < 1.1 * paper["rms_measured_m"], flights  # as well as the paper's law
    assert st["tilt_sp_p95_deg"] < 0.65 * paper["tilt_sp_p95_deg"], flights
    assert st["u_tv_per_s"] < 0.6 * paper["u_tv_per_s"], flights


# The SIH quad and its inner loop (t63 0.18 s, 9.5 % overshoot) with PX4 publishing the truth: no
# noise at all, so a line here is the law's own cycle with the loop's lag, not a noise response.
SIH_TRUTH = Scenario(airframe="sih", estimator=MODELS["truth"])
SIH_TRUTH_TILT_RATIO_MAX = 1.5
SIH_TRUTH_PEAK_RATIO_MAX = 12.0


def test_no_cycle_behind_the_sih_loop_on_a_perfect_estimate(tmp_path):
    """Without the boundary layer (`sta_boundary_m_s: [0, 0, 0]`) this failed: a 1.8 Hz line at 24x
    the band's median and a tilt p95 1.7x the PID's (6.0 vs 3.5 deg), the square root's infinite
    slope at sigma = 0 against the loop's second-order phase; with it: 6x and 1.3x (4.7 deg).
    On seed 0: neither layer nor drag model 13.5x at 1.9 Hz, 5.9 deg (1.69x); the layer alone
    4.3x, 4.9 deg; the drag model alone 11.3x, 5.0 deg; both (shipped) 9.6x at 1.6 Hz, 4.4 deg
    (1.26x), u TV 1.2 /s against 1.9 with the layer alone: less in the band, on a lower floor."""
    m = {}
    for name, control in (("pid", ControlConfig()), ("shipped", ControlConfig()),
                          # the law the layer was made for: no drag model either (that alone takes the
                          # line to 11x and the tilt to 1.42x, under the bounds: ControlConfig(sta_boundary_m_s=0))
                          ("no-layer", ControlConfig(sta_boundary_m_s=(0.0, 0.0, 0.0), drag_per_s=(0.0, 0.0, 0.0)))):
        r = lockstep(replace(CFG, control=control), HELIX, tmp_path / f"{name}.csv",
                     "pid" if name == "pid" else "stsmc", scenario=SIH_TRUTH)
        assert r.exit_code == 0, (name, r.state, r.reason)
        m[name] = flight_metrics(r.log_path)
        m[name]["rms_truth_m"] = r.truth_rms_error_m
    assert not limit_cycle_violations(m["shipped"], m["pid"], SIH_TRUTH_TILT_RATIO_MAX, SIH_TRUTH_PEAK_RATIO_MAX), m
    assert m["shipped"]["rms_truth_m"] < 0.025, m  # the layer costs no tracking: 1.7 cm (PID 24)
    # The square root alone keeps the line: the layer is what removes it.
    assert limit_cycle_violations(m["no-layer"], m["pid"], SIH_TRUTH_TILT_RATIO_MAX, SIH_TRUTH_PEAK_RATIO_MAX), m
