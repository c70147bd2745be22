"""Campaigns: the batch flies N vehicles as it flies one; results are the same on one process, a
pool, or Ray; an interrupted campaign resumes without repeating a flight; tuning writes a config."""

import csv
import math

import numpy as np
import pytest

from clover_stsmc.campaign.batch import FlightSet, fly
from clover_stsmc.campaign.run import COLUMNS, read_results, run_campaign, summary, tune, tuned_config_text
from clover_stsmc.campaign.spec import flight_set, load_campaign, trajectory_of
from clover_stsmc.config import ControlConfig
from clover_stsmc.control import hover_thrust as HTE
from clover_stsmc.cli import main
from clover_stsmc.config import load_config
from clover_stsmc.errors import ConfigError
from clover_stsmc.trajectories import Helix

SMALL = """
trajectory: {kind: helix, radius_m: 1.0, pitch_m: 0.1, omega_rad_s: 0.5, altitude_m: 2.0}
duration_s: 8
controllers: [stsmc, pid]
flights: 12
batch: 4
seed: 5
draw:
  disturbance_scale: {uniform: [0, 1.5]}
  gust_std_mps2: {uniform: [0, 0.3]}
  noise_m: {uniform: [0, 0.002]}
  latency_s: {choice: [0, 0.02, 0.04]}
  mass_scale: {normal: [1.0, 0.05]}
  loop_rate_hz: {choice: [50, 100]}
gains: {L: [1, 2]}
"""


@pytest.fixture()
def small(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text(SMALL)
    return load_campaign(p)


def rows(path):
    with open(path) as fh:
        r = list(csv.reader(fh))
    assert r[0] == COLUMNS
    return sorted(r[1:], key=lambda x: (int(x[0]), int(x[1])))


def test_n_vehicles_fly_exactly_like_one():
    # 19: the physics runs 8 vehicles per instruction and the rest one by one; both paths must agree
    traj = Helix((0, 0, -2.0), 1.0, 0.1, 0.5)
    rng = np.random.default_rng(3)
    fs = FlightSet.nominal(19)
    fs.dist_amp_mps2[:] = rng.uniform(0, 1.2, (19, 3))
    fs.mass_scale[:] = rng.uniform(0.9, 1.15, 19)
    fs.latency_s[:] = rng.choice([0.0, 0.02, 0.04], 19)
    fs.hover_error[:] = rng.uniform(-0.1, 0.1, 19)
    together = fly("stsmc", traj, 6.0, fs)
    assert len(set(together["rms_error_m"])) == 19  # 19 different flights
    for i in (0, 7, 8, 15, 16, 18):
        alone = fly("stsmc", traj, 6.0, fs.take([i]))
        for k in ("rms_error_m", "max_error_m", "control_tv_per_s"):
            assert alone[k][0] == pytest.approx(together[k][i], rel=1e-12), (i, k)


def test_each_flight_flies_at_its_own_loop_rate(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text(SMALL.replace("flights: 12", "flights: 6").replace("controllers: [stsmc, pid]", "controllers: [pid]")
                 .replace("  noise_m: {uniform: [0, 0.002]}\n", "").replace("  gust_std_mps2: {uniform: [0, 0.3]}\n", ""))
    c = load_campaign(p)
    res = read_results(run_campaign(c, tmp_path / "out", workers=1))
    assert set(res["loop_rate_hz"]) == {50.0, 100.0}
    params = c.draw()
    for f in range(6):  # no noise, no gusts: a flight alone at its rate is the flight in the campaign
        alone = fly("pid", trajectory_of(c), c.duration_s, flight_set(params, f, f + 1, {}),
                    ControlConfig(rate_hz=float(params["loop_rate_hz"][f])))
        assert alone["rms_error_m"][0] == pytest.approx(res["rms_error_m"][list(res["flight"]).index(f)], rel=1e-9)


def test_the_hover_thrust_estimate_absorbs_a_wrong_hover_throttle():
    traj = Helix((0, 0, -2.0), 1.0, 0.1, 0.5)
    fs = FlightSet.nominal(3)
    fs.hover_error[:] = [-0.3, 0.0, 0.3]
    m = fly("stsmc", traj, 20.0, fs)
    assert m["rms_error_m"].max() < 0.06  # a fixed 30 % error alone would cost 25 cm at +30 %


def test_hover_thrust_estimator_moves_towards_the_true_hover():
    k = HTE.smoothing_gain(0.5, HTE.HOVER_THRUST_TAU_S)
    # believed too low: the vehicle sinks, xi_z > 0 (NED down); too high: it climbs
    assert HTE.hover_thrust_step(0.4, 2.0, k) > 0.4
    assert HTE.hover_thrust_step(0.5, 0.0, k) == 0.5
    assert HTE.hover_thrust_step(0.6, -2.0, k) < 0.6
    assert HTE.hover_thrust_step(0.89, 9.0, 1.0) == HTE.HOVER_MAX
    assert HTE.smoothing_gain(1.0, 1.0) == pytest.approx(1 - np.exp(-1.0)) and HTE.smoothing_gain(-1.0, 1.0) == 0.0


def test_stsmc_beats_pid_under_the_papers_disturbance():
    traj = Helix((0, 0, -2.0), 1.0, 0.1, 0.5)
    fs = FlightSet.nominal(2)
    fs.dist_amp_mps2[:] = [0.6, 0.4, 0.2]
    s, p = fly("stsmc", traj, 15.0, fs), fly("pid", traj, 15.0, fs)
    assert s["rms_error_m"].max() < 0.05 and p["rms_error_m"].min() > 5 * s["rms_error_m"].max()


def test_same_results_serial_and_pool(small, tmp_path):
    a = run_campaign(small, tmp_path / "serial", workers=1)
    b = run_campaign(small, tmp_path / "pool", workers=2)
    assert rows(a) == rows(b) and len(rows(a)) == 12 * 3  # stsmc x 2 gain points + pid


def test_same_results_on_ray(small, tmp_path):
    pytest.importorskip("ray")
    a = run_campaign(small, tmp_path / "local", workers=1)
    b = run_campaign(small, tmp_path / "ray", backend="ray")
    assert rows(a) == rows(b)


def test_an_interrupted_campaign_resumes_without_repeating(small, tmp_path):
    full = rows(run_campaign(small, tmp_path / "full", workers=1))
    part = tmp_path / "part"
    path = run_campaign(small, part, workers=1)
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[:1 + 8]) + lines[9][:20])  # two tasks done, a third cut mid-line
    ran = []
    run_campaign(small, part, workers=1, progress=ran.append)
    again = rows(path)
    keys = [(r[0], r[1]) for r in again]
    assert len(keys) == len(set(keys)) == len(full)  # nothing twice, nothing missing
    assert again == full and sum(ran) == len(full) - 8


def test_tune_writes_a_config_the_node_reads(small, tmp_path):
    res = read_results(run_campaign(small, tmp_path / "r", workers=1))
    best = tune(summary(res), tv_max=1e9)
    assert best is not None and best["controller"] == "stsmc"
    (tmp_path / "tuned.yaml").write_text(tuned_config_text(best, small))
    cfg = load_config(tmp_path / "tuned.yaml")
    assert cfg.control.disturbance_rate_bound_mps3 == pytest.approx((best["gains"]["L"],) * 3)


def test_cli_campaign(tmp_path, capsys):
    p = tmp_path / "c.yaml"
    p.write_text(SMALL.replace("flights: 12", "flights: 4"))
    assert main(["campaign", str(p), "--quiet", "--workers", "1", "--tune"]) == 0
    out = capsys.readouterr().out
    assert "stsmc" in out and "pid" in out and "tuned:" in out
    for f in ("flights.csv", "summary.txt", "error_distribution.png", "robustness_map.png", "pareto_gains.png",
              "tuned.yaml"):
        assert (tmp_path / "c" / f).exists(), f


@pytest.mark.parametrize("patch,problem", [
    ("controllers: [lqr]", "controllers"),
    ("flights: 0", "flights"),
    ("draw: {noise_m: {uniform: [2, 1]}}", "low <= high"),
    ("draw: {noise_m: 5}", "must lie in"),
    ("draw: {wind: 3}", "unknown setting"),
    ("gains: {k1: [-1]}", "positive"),
    ("map: [noise_m]", "two of"),
    ("draw: {loop_rate_hz: {uniform: [50, 100]}}", "a setting"),
    ("draw: {loop_rate_hz: {choice: [50, 400]}}", "choices must lie"),
])
def test_campaign_file_errors(tmp_path, patch, problem):
    key = patch.split(":")[0]
    text = "\n".join(ln for ln in SMALL.splitlines() if not ln.startswith(key + ":") and
                     not (key == "draw" and ln.startswith("  "))) + "\n" + patch + "\n"
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=problem):
        load_campaign(p)


def test_the_shipped_and_documented_campaigns_load(tmp_path):
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    c = load_campaign(root / "scripts" / "campaigns" / "clover_helix.yaml")
    assert c.flights == 1000 and len(c.gain_points()) == 9
    block = re.search(r"```yaml\n(.*?)```", (root / "docs" / "campaigns.md").read_text().split("Campaigns:", 1)[1],
                      re.S)
    (tmp_path / "r.yaml").write_text(block.group(1))
    assert load_campaign(tmp_path / "r.yaml").controllers == ("stsmc", "pid")


def _two_points(rng, n, shift_m, tilt):
    """Results of two STSMC gain points over the same n drawn flights: point 1's errors are point
    0's with a per-flight scatter, offset so that its p95 is shift_m above point 0's; tilts
    (point 0, point 1)."""
    base = 0.2 + 0.1 * rng.standard_normal(n) ** 2
    other = base + 0.03 * rng.standard_normal(n)
    other += np.percentile(base, 95) + shift_m - np.percentile(other, 95)
    err = np.concatenate([base, other])
    res = {"controller": np.array(["stsmc"] * (2 * n)), "gain_point": np.repeat([0, 1], n),
           "flight": np.tile(np.arange(n), 2), "rms_error_m": err, "rms_given_m": err.copy(),
           "control_tv_per_s": np.full(2 * n, 10.0), "tilt_sp_p95_deg": np.repeat(tilt, n).astype(float),
           "peak_hz": np.full(2 * n, 1.0), "peak_ratio": np.full(2 * n, 5.0)}
    for k in ("c1", "k1", "k2", "L", "eps_m", "lead_s", "beta"):
        res[f"gain_{k}"] = np.full(2 * n, np.nan)
    res["gain_C"] = np.repeat([1.0, 0.5], n)
    return res


def test_tune_takes_the_calmest_within_one_standard_error_of_the_best():
    """A p95 from 1,000 drawn flights has a sampling error: a point a hair better at p95 and more
    tilted loses to the calmer one within one paired standard error; one clearly better wins."""
    rng = np.random.default_rng(1)
    close = _two_points(rng, 1000, 0.004, (25.0, 24.0))  # point 1 (C 0.5) 4 mm worse, 1 deg calmer
    rows = summary(close)
    assert min(rows, key=lambda r: r["p95_given_cm"])["gains"]["C"] == 1.0
    assert tune(rows, math.inf)["gains"]["C"] == 1.0  # without the flights: p95 alone
    pick = tune(rows, math.inf, res=close)
    assert pick["gains"]["C"] == 0.5 and pick["tied_with"]["gains"]["C"] == 1.0
    assert 0.1 < pick["tie_se_cm"] < 3.0 and pick["p95_given_cm"] - pick["tied_with"]["p95_given_cm"] < pick["tie_se_cm"]
    far = _two_points(rng, 1000, 0.05, (25.0, 24.0))  # 5 cm worse: a real difference
    pick = tune(summary(far), math.inf, res=far)
    assert pick["gains"]["C"] == 1.0 and pick["tied_with"] is None
