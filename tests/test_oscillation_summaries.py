"""Oscillation as a first-class metric in the campaign: its CSV and summary table
report the tilt-setpoint p95, the control's total variation and u's strongest 0.5-3 Hz line per
flight, computed over all flights of a batch at once, and `--tune` bounds them."""

import math

import numpy as np
import pytest

from clover_stsmc import oscillation as O
from clover_stsmc.campaign.run import COLUMNS, read_results, run_campaign, summary, summary_table, tune
from clover_stsmc.campaign.spec import load_campaign
from clover_stsmc.cli import main
from clover_stsmc.errors import ConfigError

# Noisy, late poses: the loop's lag and noise that make high super-twisting gains cycle.
CAMPAIGN = """
trajectory: {kind: helix, radius_m: 1.0, pitch_m: 0.1, omega_rad_s: 0.5, altitude_m: 2.0}
duration_s: 15
controllers: [stsmc, pid]
flights: 4
batch: 4
seed: 3
draw:
  noise_m: {uniform: [0.005, 0.01]}
  latency_s: {choice: [0.03]}
gains: {C: [0.25, 32], lead_s: [0]}   # the paper's law (no lead): a calm C and one that cycles
"""


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    d = tmp_path_factory.mktemp("osc")
    (d / "c.yaml").write_text(CAMPAIGN)
    c = load_campaign(d / "c.yaml")
    res = read_results(run_campaign(c, d / "out", workers=1))
    return d, c, res, {(r["controller"], r["gains"].get("C")): r for r in summary(res)}


def test_every_flight_has_its_oscillation_figures(flown):
    _, _, res, rows = flown
    for k in ("tilt_sp_p95_deg", "peak_hz", "peak_ratio"):
        assert k in COLUMNS and np.all(np.isfinite(res[k])), k
    assert np.all((res["peak_hz"] >= 0.5) & (res["peak_hz"] <= 3.0))
    calm, hot = rows[("stsmc", 0.25)], rows[("stsmc", 32.0)]
    print({k: (calm[k], hot[k]) for k in ("tilt_p95_deg", "median_tv", "peak_ratio", "peak_hz", "p95_cm")},
          rows[("pid", None)]["tilt_p95_deg"])
    # super-twisting gains for 128x the rate: a limit cycle at the tilt limit, with a line in the band
    # (TV 4x, not 5x: the vertical law's thrust noise moves the calm flights' horizontal acceleration
    # too, calm TV 48 /s on this lead-less law against 37 without it, hot 217 against 194)
    assert hot["tilt_p95_deg"] > 3 * calm["tilt_p95_deg"] and hot["median_tv"] > 4 * calm["median_tv"]
    assert hot["peak_ratio"] > 10
    text = summary_table(list(rows.values()))
    assert "tilt95" in text and f"{hot['tilt_p95_deg']:.1f}deg" in text and f"{hot['peak_hz']:.2f}Hz" in text


def test_the_batch_figures_are_oscillation_summary_of_each_flight():
    """Vectorized over flights, one flight's figures are what the function gives for it alone."""
    from clover_stsmc.campaign.batch import FlightSet, fly
    from clover_stsmc.trajectories import Helix

    helix = Helix((0.0, 0.0, -2.0), 1.0, 0.1, 0.5)

    fs = FlightSet.nominal(3)
    fs.noise_m[:] = (0.0, 0.005, 0.01)
    fs.latency_s[:] = 0.03
    m = fly("stsmc", helix, 10.0, fs, seed=2)
    one = fly("stsmc", helix, 10.0, fs.take([0]), seed=2)  # noise-free: the same flight alone
    for k in ("tilt_sp_p95_deg", "peak_hz", "peak_ratio", "control_tv_per_s"):
        assert one[k][0] == pytest.approx(m[k][0], rel=1e-9), k
    assert np.all(np.diff(m["tilt_sp_p95_deg"]) > 0)  # more noise, more tilt


def test_tune_bounds_tilt_and_peak_besides_tv(flown):
    _, _, res, rows = flown
    r = list(rows.values())
    calm, hot = rows[("stsmc", 0.25)], rows[("stsmc", 32.0)]
    # without bounds, p95 alone; each bound can exclude the cycling point, or every point
    best = tune(r, math.inf)
    assert best is min((calm, hot), key=lambda x: x["p95_cm"])
    assert tune(r, math.inf, tilt_p95_max_deg=(calm["tilt_p95_deg"] + hot["tilt_p95_deg"]) / 2) is calm
    # (the ratio is to the band's own level: a cycle at the tilt limit is broadband and can rank lower)
    lo, hi = sorted((calm, hot), key=lambda x: x["peak_ratio"])
    assert tune(r, math.inf, peak_ratio_max=(lo["peak_ratio"] + hi["peak_ratio"]) / 2) is lo
    assert tune(r, math.inf, tilt_p95_max_deg=0.5 * min(calm["tilt_p95_deg"], hot["tilt_p95_deg"])) is None
    assert tune(r, math.inf, peak_ratio_max=1.0) is None


def test_tune_bounds_from_the_file_and_the_command_line(flown, tmp_path, capsys):
    d, _, _, rows = flown
    tight = 0.5 * min(r["tilt_p95_deg"] for r in rows.values())
    (tmp_path / "c.yaml").write_text(CAMPAIGN + f"tilt_p95_max_deg: {tight:.3f}\npeak_ratio_max: 1000000\n")
    c = load_campaign(tmp_path / "c.yaml")
    assert c.tilt_p95_max_deg == pytest.approx(tight, abs=1e-3) and c.peak_ratio_max == 1e6
    out = tmp_path / "out"
    out.mkdir()
    (out / "flights.csv").write_text((d / "out" / "flights.csv").read_text())  # the same flights, not flown again
    # the file's bound excludes every point: one line, exit 2
    assert main(["campaign", str(tmp_path / "c.yaml"), "--out", str(out), "--quiet", "--tune"]) == 2
    err = capsys.readouterr().err
    assert f"tilt-setpoint p95 <= {c.tilt_p95_max_deg:g} deg" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    # the command line's bound wins over the file's
    assert main(["campaign", str(tmp_path / "c.yaml"), "--out", str(out), "--quiet", "--tune",
                 "--tilt-p95-max", "90"]) == 0
    said = capsys.readouterr().out
    # with the tilt left free, the lower p95 of the two (they are within 0.5 cm of each other here)
    best = min(rows[("stsmc", 0.25)], rows[("stsmc", 32.0)], key=lambda x: x["p95_cm"])
    C = f"{best['gains']['C']:g}"
    assert f"sta_rate_bound_mps3: [{C}, {C}, 16]\n" in (out / "tuned.yaml").read_text() and "tilt p95" in said
    (tmp_path / "bad.yaml").write_text(CAMPAIGN + "peak_ratio_max: 0.5\n")
    with pytest.raises(ConfigError):
        load_campaign(tmp_path / "bad.yaml")


def test_horizontal_peak_counts_a_circular_cycle_once():
    """A circle in x, y at 1 Hz: one line, the sum of both components' power (no split)."""
    dt = 0.01
    t = np.arange(0, 30, dt)
    rng = np.random.default_rng(0)
    u = np.stack([np.cos(2 * np.pi * t), np.sin(2 * np.pi * t)]) + 0.05 * rng.standard_normal((2, t.size))
    pk = O.horizontal_peak(u, dt)
    each = O.spectral_peak(u, dt)
    assert pk.freq_hz == pytest.approx(1.0, abs=0.1)
    assert pk.level == pytest.approx(each.level.sum(), rel=1e-9)
    s = O.summary(np.zeros((2, 5)), np.zeros((2, 5)), np.zeros((2, 2, 5)), dt)  # too short for the band
    assert np.all(np.isnan(s["peak_ratio"])) and s["tilt_sp_p95_deg"].shape == (2,)
    # One scored sample (a flight cut a tick after the scoring starts) raised from the total variation.
    one = O.summary(np.full((2, 1), 0.1), np.zeros((2, 1)), np.zeros((2, 2, 1)), dt)
    assert np.all(np.isnan(one["u_tv_per_s"])) and np.all(np.isnan(one["peak_ratio"]))
    assert one["tilt_sp_p95_deg"] == pytest.approx(np.degrees(0.1))


def test_a_flight_shorter_than_the_scoring_start_has_no_oscillation_figures_and_no_crash():
    # scripts/bench_campaign.py compiles with a 1 s flight, before the scored window opens: the
    # scored ticks' arrays were allocated with a negative length and the benchmark died.
    from clover_stsmc.campaign.batch import FlightSet, fly
    from clover_stsmc.trajectories import Helix

    r = fly("stsmc", Helix((0, 0, -2.0), 1.0, 0.1, 0.5), 1.0, FlightSet.nominal(2))
    assert all(np.isnan(r[key]).all() for key in ("tilt_sp_p95_deg", "peak_hz", "peak_ratio"))
    assert np.isfinite(r["rms_error_m"]).all()
