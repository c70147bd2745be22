"""`clover-stsmc design --log`: the inner loop and the noise identified from a flight's own log, against
what the simulated PX4 really has (the sih airframe's attitude step: t63 0.183 s, 9.1 % overshoot,
docs/explanation/simulated-px4.md; the px4-sih estimate's white part 7 mm), and the design's prediction of the
oscillation against the one the flight shows."""

import pytest

from clover_stsmc.cli import main
from clover_stsmc.config import Config, NodeConfig
from clover_stsmc.design_log import design_from_columns, flown_axis_gains, flown_eps_floor, flown_eps_per_white
from clover_stsmc.errors import UserError
from clover_stsmc.node.log import read_log
from clover_stsmc.node.mission import Mission
from clover_stsmc.node.run import lockstep
from sitl.scenario import DRY_RUN

HELIX = Mission("helix", radius_m=1.0, pitch_m=0.1, omega_rad_s=0.5, altitude_m=2.0, duration_s=30.0)


@pytest.fixture(scope="module")
def dirty_log(tmp_path_factory):
    cfg = Config(node=NodeConfig(pose="mavlink"))
    r = lockstep(cfg, HELIX, tmp_path_factory.mktemp("design") / "f.csv", scenario=DRY_RUN)
    assert r.exit_code == 0
    return r.log_path


def test_the_log_identifies_the_simulated_inner_loop_and_noise(dirty_log):
    cfg = Config(node=NodeConfig(pose="mavlink"))
    d = design_from_columns(read_log(dirty_log), flown_axis_gains(cfg), eps_per_white=flown_eps_per_white(cfg),
                            eps_estimate_min=flown_eps_floor(cfg))
    t63, _, overshoot = d.second_order.model.step_figures()
    print(d.first_order, d.second_order, t63, overshoot, d.noise, d.flown_prediction.u_std_mps2, d.measured_band_mps2)
    assert d.second_order.r2 > 0.95
    assert 0.15 < t63 < 0.25 and 0.04 < overshoot < 0.16  # the sitl's step, plus the telemetry's age
    # px4-sih's 2 mm white, plus what the identification's high-pass leaves of the slow error
    assert 0.0015 < d.noise.white_std_m < 0.006
    assert 0.1 < d.lead_s < 0.3
    # the describing functions' oscillation of u for the gains that flew (the observer's layer as
    # wide as it flew: the estimator's 10 cm floor on x, y), against the log's. The model sees the
    # published position's white part but not the estimate's slow motion, which the innovations
    # do not show, so it is held to 40 % of the log's figure
    assert d.flown.eps_m == pytest.approx(0.1)  # the estimator's floor, as it flew
    assert abs(d.flown_prediction.u_std_mps2 - d.measured_band_mps2) < 0.4 * d.measured_band_mps2
    assert d.design.feasible and 0.1 < d.design.sta_rate_bound_mps3 < 2.0
    # the sih airframe's drag, SIH_KDV / SIH_MASS = 1 /s (the observer modelled it in this dry run;
    # the fit is on the whole disturbance the law cancelled, so it reads the same without the model)
    assert d.drag_per_s is not None and all(0.75 < x < 1.25 for x in d.drag_per_s), d.drag_per_s


def test_design_cli_prints_the_configuration(dirty_log, capsys):
    assert main(["design", "--log", str(dirty_log)]) == 0
    out = capsys.readouterr().out
    assert "inner_loop_lead_s:" in out and "sta_rate_bound_mps3:" in out and "measured" in out
    assert "drag_per_s: [" in out


def test_an_old_log_is_one_line(tmp_path, capsys):
    f = tmp_path / "old.csv"
    f.write_text("t_s,state,roll_sp_rad,pitch_sp_rad\n0,FLY,0,0\n")
    with pytest.raises(UserError, match="roll_rad"):
        design_from_columns(read_log(f), flown_axis_gains(Config()))
    assert main(["design", "--log", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
