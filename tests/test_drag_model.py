"""control.drag_per_s: the flight core's observer predicts with the airframe's linear drag, so its
disturbance state holds only what is left, and the law still cancels drag and disturbance together.

A point mass with linear drag (x'' = u - D x' + d), flown by the core at 100 Hz on poses at 50 Hz
along a reference moving at 0.5 m/s: without the model the disturbance state learns -D v (a
disturbance that follows the vehicle's own velocity, which the clean camera pose's fast observer
then chases inside the loop: docs/notes/control-lag.md, "Drag and the camera's 1.6 Hz line"); with it
the state holds the disturbance alone, and the estimate handed to the law is the same total. Zero
drag (the default) leaves the core as it was."""

from dataclasses import replace

import numpy as np
import pytest

from clover_stsmc.config import ControlConfig, build_controller, load_config
from clover_stsmc.control import flight_core as FC
from clover_stsmc.control.controller import Reference

D = 1.0  # PX4 SIH: SIH_KDV 1 N/(m/s) on its 1 kg
V0 = 0.5
DIST = 0.3  # a constant disturbance on x, m/s^2


def fly_point_mass(drag_model: float, t_end_s: float = 12.0):
    cc = replace(load_config(None).control, drag_per_s=(drag_model, drag_model, 0.0),
                 adaptive_rate_bound_max_mps3=None, adaptive_sta_rate_bound_max_mps3=None)
    ctrl = build_controller(cc, 1)
    p = FC.Params(0.25, 0.25)
    x, v = np.zeros(3), np.array([V0, 0.0, 0.0])
    core = FC.start(ctrl, 0.0, [x])
    dt, h = 0.01, 0.001
    n = int(t_end_s / dt)
    gating = FC.Gating(np.zeros(1, bool), np.ones(1, bool), np.full(1, -np.inf))
    att = FC.Attitude(np.array([[1.0, 0, 0, 0]]), np.zeros(1, bool))  # not fresh: the core takes the setpoint's u
    u = np.zeros(3)
    out = None
    for k in range(1, n):
        for _ in range(int(round(dt / h))):  # the plant, between ticks, under the last command
            a = u - D * v + np.array([DIST, 0.0, 0.0])
            a[2] = 0.0  # horizontal only
            v = v + h * a
            x = x + h * v
        t = k * dt
        if k % 2 == 0:  # poses at 50 Hz, stamped when taken
            FC.measure(core, ctrl.observer_gains, t, x[None, :], np.ones(1, bool), np.zeros(1, bool), p)
        ref = Reference(np.array([[V0 * t, 0.0, 0.0]]), np.array([[V0, 0.0, 0.0]]), np.zeros((1, 3)))
        core, out = FC.control(core, ctrl, t, ref, np.zeros(1), gating, att, dt, p)
        u = out.u_applied_mps2[0].copy()
        u[2] = 0.0
    return core, out, x, v


def test_a_real_flight_models_no_drag_unless_told_and_a_dry_run_takes_the_simulated_airframes(tmp_path):
    from clover_stsmc.config import with_airframe_drag
    from clover_stsmc.errors import ConfigError
    from sitl.vehicle import load_airframe

    assert ControlConfig().drag_per_s is None  # not given
    assert np.all(build_controller(ControlConfig(), 1).observer_gains.drag_per_s == 0.0)  # a real flight: none
    # the dry run's and the campaign's: SIH_KDV / SIH_MASS on x, y; the clover4 model's 0.1 N s/m on 1 kg
    assert with_airframe_drag(ControlConfig(), load_airframe("sih")).drag_per_s == (1.0, 1.0, 0.0)
    assert with_airframe_drag(load_config(None), load_airframe("clover4")).control.drag_per_s == pytest.approx(
        (0.1, 0.1, 0.0))
    # a value the user gives, 0 included, wins over the airframe's
    for text, want in (("[0, 0, 0]", (0.0, 0.0, 0.0)), ("[0.4, 0.4, 0]", (0.4, 0.4, 0.0)), ("null", None)):
        (tmp_path / "c.yaml").write_text(f"control:\n  drag_per_s: {text}\n")
        cfg = load_config(tmp_path / "c.yaml")
        assert cfg.control.drag_per_s == want
        if want is not None:
            assert with_airframe_drag(cfg, load_airframe("sih")).control.drag_per_s == want
    (tmp_path / "c.yaml").write_text("control:\n  drag_per_s: [-1, 0, 0]\n")
    with pytest.raises(ConfigError, match="drag_per_s"):
        load_config(tmp_path / "c.yaml")


@pytest.mark.parametrize("drag_model", [0.0, D])
def test_the_disturbance_state_holds_what_the_drag_model_leaves(drag_model):
    core, out, x, v = fly_point_mass(drag_model)
    state_x = core.prior[2][0, 0]  # the observer's own disturbance state at the last pose
    total_x = out.estimate.dist_mps2[0, 0]  # what the law cancels
    truth_total = DIST - D * v[0]
    assert abs(v[0] - V0) < 0.05
    assert total_x == pytest.approx(truth_total, abs=0.05)  # either way the law sees the same total
    expected_state = DIST if drag_model else truth_total
    assert state_x == pytest.approx(expected_state, abs=0.05)
