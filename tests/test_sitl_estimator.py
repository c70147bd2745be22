"""The simulated PX4's published estimate (sitl/estimator.py): its statistics are the stated ones and
those of real PX4 SIH flights (its velocity wrong in its own way, not the derivative of its position),
it is seeded, and it is what goes out over MAVLink."""

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from clover_stsmc.errors import ConfigError
from sitl.autopilot import Autopilot
from sitl.estimator import MODELS, Estimator
from sitl.mavlink_server import Endpoint, SitlServer
from sitl.physics import VehicleBatch
from sitl.scenario import load_scenario
from sitl.vehicle import load_airframe

DT = 1 / 250


def correlation_time_s(x, dt):
    """Lag at which the autocorrelation first falls below 1/e."""
    x = x - x.mean()
    f = np.fft.rfft(x, 2 * len(x))
    ac = np.fft.irfft(f * np.conj(f))[:len(x)]
    return np.argmax(ac / ac[0] < math.exp(-1)) * dt


def run(model, seconds, seed=1, every=5):
    e = Estimator(MODELS[model], DT, seed)
    n = int(seconds / DT)
    slow, pub_p, pub_v = np.empty((n, 3)), [], []
    z = np.zeros(3)
    for k in range(n):
        e.step(k * DT, z, z)
        slow[k] = e.slow_error_m
        if k % every == 0:  # the 50 Hz message rate
            p, v = e.output()
            pub_p.append(p)
            pub_v.append(v)
    return slow, np.array(pub_p), np.array(pub_v)


def test_px4_sih_error_has_the_figures_of_the_model():
    slow, pub, _ = run("px4-sih", 3000.0)
    std = slow.std(axis=0)
    assert 0.15 < std[0] < 0.20 and 0.20 < std[1] < 0.27  # 0.174 / 0.234: y is SIH's worst axis
    assert 0.65 < std[2] < 0.95  # 0.8
    for i in range(2):
        assert 6.0 < correlation_time_s(slow[:, i], DT) < 12.0  # 8 s, plus the smoothing
    assert 7.0 < correlation_time_s(slow[:, 2], DT) < 14.0
    fast = pub - slow[::5]
    assert np.all(np.abs(fast.std(axis=0) - 0.002) < 0.0005)  # ~2 mm at the message rate


# Real PX4 v1.15.4 SIH, the helix flown twice per estimator (px4-sih-flights' README, per axis x, y, z,
# the mean of the two flights; the drift from scripts/fit_estimator.py): EKF2's published velocity
# is off the truth by far more than the derivative of its own position is.
REAL = {
    "px4-sih": {"vel_minus_dpos_rms_mps": (0.171, 0.275, 0.163), "vel_rms_mps": (0.183, 0.296, 0.208),
                "dpos_rms_mps": (0.051, 0.086, 0.187), "pos_std_m": (0.138, 0.202, 1.165),
                "drift_mps": (0.033, 0.197, 0.136), "z_band_m": (0.0783, 0.0065)},
    "vision": {"vel_minus_dpos_rms_mps": (0.047, 0.101, 0.074), "vel_rms_mps": (0.048, 0.103, 0.076),
               "dpos_rms_mps": (0.020, 0.062, 0.050), "pos_std_m": (0.016, 0.041, 0.027),
               "drift_mps": (0.005, 0.013, 0.016), "z_band_m": (0.022, 0.0105)},
}


def helix_flights(model, n=24, seconds=40.0, seed=7):
    """n simulated 40 s airborne windows (the real flights' length) of the default helix, published
    at 50 Hz, measured as the real ones were (scripts/fit_estimator.py): the mean per-axis figures."""
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "scripts"))
    from fit_estimator import statistics

    e = Estimator(MODELS[model], DT, seed, n=n)
    every = 5
    k_all = int(seconds / DT)
    t = np.arange(k_all) * DT
    w = 0.5
    truth = np.stack([np.cos(w * t), np.sin(w * t), -2.0 - 0.05 * t], 1)
    truth_v = np.stack([-w * np.sin(w * t), w * np.cos(w * t), np.full_like(t, -0.05)], 1)
    pos, vel = [], []
    for k in range(k_all):
        e.step(t[k], np.broadcast_to(truth[k], (n, 3)), np.broadcast_to(truth_v[k], (n, 3)))
        if k % every == 0:
            p, v = e.output()
            pos.append(p)
            vel.append(v)
    pos, vel = np.array(pos), np.array(vel)
    tp, tr = t[::every], truth[::every]
    air = np.ones(len(tp), dtype=bool)
    per = [statistics(tp, pos[:, i], vel[:, i], tr, air) for i in range(n)]
    return {k: np.mean([p[k] for p in per], axis=0) for k in per[0]}


@pytest.mark.parametrize("model", ["px4-sih", "vision"])
def test_published_velocity_has_the_real_ekf2s_own_error(model):
    # PX4's velocity is not the derivative of its position: the model's must not be either, by the
    # real flights' figures per axis (+-30 %), and position minus the integral of velocity drifts.
    got, real = helix_flights(model), REAL[model]
    for key in ("vel_minus_dpos_rms_mps", "vel_rms_mps", "dpos_rms_mps"):
        ratio = got[key] / np.array(real[key])
        assert np.all((0.7 < ratio) & (ratio < 1.3)), (key, got[key], real[key])
    pos = got["pos_std_m"] / np.array(real["pos_std_m"])
    if model == "px4-sih":
        # The vertical stays at 0.8 m (0.55-0.65 m over a 40 s window) against the real 1.1-1.2:
        # docs/notes/estimator-fit.md says why.
        assert np.all((0.7 < pos[:2]) & (pos[:2] < 1.3)) and 0.4 < got["pos_std_m"][2] < 0.8, got["pos_std_m"]
    else:
        assert np.all((0.7 < pos) & (pos < 1.3)), got["pos_std_m"]
    assert np.all(got["drift_mps"] > 0.5 * np.array(real["drift_mps"])), got["drift_mps"]
    # the slow velocity error follows the position error's swings, as EKF2's does (0.6-0.9 real)
    assert np.all(got["vel_pos_corr"][:2] > 0.5), got["vel_pos_corr"]


@pytest.mark.parametrize("model", ["px4-sih", "vision"])
def test_vertical_error_has_the_real_ekf2s_spectrum_where_the_height_loop_answers(model):
    # What the height loop follows and what it cannot is the vertical error's content at 0.1-0.5 Hz
    # and 0.5-2 Hz (z_band_m: the real flights' Welch band RMS, the mean of two). A baro-led EKF2
    # height is smoother than its horizontal position: with the horizontal's smoothing, px4-sih's
    # vertical error held 1.55x and 2.4x the real flights' in these bands, and the node's height
    # error on PX4's estimate was mostly that.
    got = helix_flights(model)["pos_band_m"][:2, 2]
    ratio = got / np.array(REAL[model]["z_band_m"])
    assert np.all((0.7 < ratio) & (ratio < 1.3)), (got, REAL[model]["z_band_m"])


def test_optical_flow_velocity_is_not_its_positions_derivative():
    # The flow's own slow error (scale, height), not white noise that integrates to nothing: over a
    # 40 s window position - integral of velocity drifts by centimetres per second.
    got = helix_flights("optical-flow", n=8)
    assert np.all(got["drift_mps"][:2] > 0.005), got["drift_mps"]


def test_slow_errors_are_what_is_published_without_the_white_part():
    # PX4's own controller flies on EKF2's position and velocity: slow_errors() is the published
    # error's slow part, its velocity EKF2's own (not the derivative of the position error).
    e = Estimator(MODELS["px4-sih"], DT, 3, n=200)
    z = np.zeros((200, 3))
    pos_s, vel_s = [], []
    for k in range(2500):
        e.step(k * DT, z, z)
        p, v = e.slow_errors()
        pos_s.append(p.copy())
        vel_s.append(v.copy())
    pos_s, vel_s = np.array(pos_s), np.array(vel_s)
    _, v_pub = e.output()
    assert np.abs(v_pub - vel_s[-1]).std(axis=0)[1] < 0.02  # the white part only
    dpos = np.diff(pos_s, axis=0) / DT
    gap = (vel_s[1:] - dpos).std(axis=(0, 1))
    assert gap[0] > 0.1 and gap[1] > 0.15, gap


def test_truth_stays_exact_and_a_zero_scale_is_the_truth():
    e = Estimator(MODELS["truth"], DT, 1)
    e.step(0.0, np.array([1.0, 2.0, -3.0]), np.array([0.5, 0.0, 0.1]))
    p, v = e.output()
    assert np.array_equal(p, [1.0, 2.0, -3.0]) and np.array_equal(v, [0.5, 0.0, 0.1])
    assert not any(np.any(x) for x in e.slow_errors())
    b = Estimator(MODELS["px4-sih"], DT, 1, n=3, scale=[0.0, 1.0, 2.0])
    for k in range(50):
        b.step(k * DT, np.zeros((3, 3)), np.zeros((3, 3)))
    pe, ve = b.errors()
    assert not np.any(pe[0]) and not np.any(ve[0]) and np.any(ve[1])
    a = Estimator(MODELS["px4-sih"], DT, 1, n=3)  # the scale multiplies the same draws
    for k in range(50):
        a.step(k * DT, np.zeros((3, 3)), np.zeros((3, 3)))
    assert np.allclose(b.slow_errors()[1][2], 2 * a.slow_errors()[1][2])


def test_the_estimate_is_seeded():
    a, b, c = run("px4-sih", 5.0, seed=3), run("px4-sih", 5.0, seed=3), run("px4-sih", 5.0, seed=4)
    assert np.array_equal(a[1], b[1]) and not np.allclose(a[1], c[1])


def test_vision_corrections_land_at_the_camera_rate():
    slow, _, _ = run("vision", 4.0)
    changes = np.count_nonzero(np.any(np.diff(slow, axis=0) != 0, axis=1))
    assert 4.0 * 30 - 3 <= changes <= 4.0 * 30 + 1


def test_delay_is_the_stated_one():
    e = Estimator(MODELS["px4-sih"], DT, 0)
    for k in range(100):
        e.step(k * DT, np.array([k * DT, 0.0, 0.0]), np.zeros(3))
    p, _ = e.output()
    assert p[0] - e.slow_error_m[0] == pytest.approx(99 * DT - 0.02, abs=0.03)  # 7 mm white on top


def test_scenario_selects_the_estimator_and_refuses_an_unknown_one(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text("estimator: px4-sih\nairframe: sih\n")
    assert load_scenario(f).estimator == MODELS["px4-sih"]
    f.write_text("estimator: {model: vision, delay_s: 0.05}\n")
    sc = load_scenario(f)
    assert sc.estimator.model == "vision" and sc.estimator.delay_s == 0.05
    assert sc.estimator.update_hz == MODELS["vision"].update_hz
    f.write_text("estimator: ekf3\n")
    with pytest.raises(ConfigError, match="estimator.*px4-sih"):
        load_scenario(f)
    # the default is as dirty as PX4's SIH (a dry run with nothing said), the truth one word away
    assert load_scenario(None).estimator == MODELS["px4-sih"] and load_scenario(None).airframe == "sih"
    f.write_text("seed: 3\n")
    assert load_scenario(f).estimator == MODELS["px4-sih"] and load_scenario(f).airframe == "sih"
    f.write_text("estimator: truth\nairframe: clover4\n")
    assert load_scenario(f).estimator.is_truth and load_scenario(f).airframe == "clover4"


@pytest.mark.parametrize("model", ["truth", "px4-sih"])
def test_local_position_ned_over_udp_carries_the_estimate(model):
    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
    vb = VehicleBatch(load_airframe("sih"), 1)
    srv = SitlServer(Autopilot(vb), Endpoint("127.0.0.1", 0), Endpoint("127.0.0.1", conn.port.getsockname()[1]),
                     estimator=MODELS[model], seed=2)
    srv.rates["LOCAL_POSITION_NED"] = 50.0
    errs, vels = [], []
    try:
        for _ in range(250 * 4):  # lockstep: step, then read what went out
            srv.step()
            while (m := conn.recv_match(type="LOCAL_POSITION_NED", blocking=False)) is not None:
                errs.append(np.array([m.x, m.y, m.z]) - vb.pos_ned_m[0])
                vels.append([m.vx, m.vy, m.vz])
    finally:
        srv.close()
        conn.close()
    errs, vels = np.array(errs), np.array(vels)
    assert len(errs) > 150
    if model == "truth":
        assert np.abs(errs).max() < 1e-4 and np.abs(vels).max() < 1e-4
    else:  # a vehicle at rest on the floor is reported off by the slow error, moving by its derivative
        assert np.abs(errs).max() > 0.01 and np.abs(vels).max() > 0.01


def test_an_unknown_estimator_flag_is_one_line_and_exit_2():
    import subprocess
    import sys
    for cmd in ([sys.executable, "-m", "sitl", "--estimator", "ekf3"],
                [sys.executable, "-m", "clover_stsmc", "fly", "--sitl", "--estimator", "ekf3"]):
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert "px4-sih" in r.stderr and "Traceback" not in r.stderr


def test_dry_run_on_the_dirty_sitl_is_one_flag_away(tmp_path):
    # fly --sitl --estimator px4-sih --airframe sih: the node flies on LOCAL_POSITION_NED (the
    # estimate), the truth scores it; the estimate's slow error shows as a gap between the two.
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-m", "clover_stsmc", "fly", "--sitl", "--speed", "max", "--estimator",
                        "px4-sih", "--airframe", "sih", "--trajectory", "hover", "--altitude-m", "1.5",
                        "--duration-s", "4", "--log", str(tmp_path / "f.csv"), "--quiet"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    measured = float(r.stdout.split("RMS ")[1].split(" cm")[0])
    truth = float(r.stdout.split("true position: RMS ")[1].split(" cm")[0])
    assert abs(truth - measured) > 2.0, r.stdout  # the node did not fly on the truth


def test_a_batch_draws_independent_errors_with_the_same_statistics():
    e = Estimator(MODELS["px4-sih"], DT, 5, n=400)
    z = np.zeros((400, 3))
    for k in range(250):
        e.step(k * DT, z, z)
    p, v = e.output()
    assert p.shape == v.shape == (400, 3)
    assert 0.14 < p[:, 0].std() < 0.21 and 0.65 < p[:, 2].std() < 0.95  # across vehicles
    assert abs(np.corrcoef(p[:, 0], p[:, 1])[0, 1]) < 0.15


def test_scenario_takes_a_gust_std_per_axis(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text("disturbance: {wind_ned_mps: [2, 1, 0], gust_std_mps: [1, 1, 0.5]}\n")
    assert load_scenario(f).disturbance.gust_std_mps == (1.0, 1.0, 0.5)
    f.write_text("disturbance: {gust_std_mps: 0.3}\n")
    assert load_scenario(f).disturbance.gust_std_mps == 0.3
    f.write_text("disturbance: {gust_std_mps: [1, -1, 0]}\n")
    with pytest.raises(ConfigError, match="gust_std_mps"):
        load_scenario(f)


def test_a_flight_too_low_for_the_estimates_vertical_error_is_told():
    from sitl.estimator import low_altitude_note

    note = low_altitude_note(MODELS["px4-sih"], 1.0)  # 1 m on 0.8 m of vertical error: touched down
    assert note is not None and "0.8 m" in note and "--altitude-m 2" in note and "optical-flow" in note
    assert "\n" not in note
    assert low_altitude_note(MODELS["px4-sih"], 2.0) is None  # the dry run's default helix
    assert low_altitude_note(MODELS["optical-flow"], 1.0) is None  # a Clover's rangefinder height
    assert low_altitude_note(MODELS["truth"], 0.5) is None and low_altitude_note(MODELS["px4-sih"], None) is None


def test_fly_sitl_says_so_for_a_low_flight(tmp_path, capsys):
    from clover_stsmc.cli import main

    assert main(["fly", "--sitl", "--speed", "max", "--trajectory", "hover", "--altitude-m", "1",
                 "--duration-s", "2", "--log", str(tmp_path / "f.csv"), "--quiet"]) in (0, 1)
    err = capsys.readouterr().err
    assert "px4-sih's vertical error is 0.8 m" in err and "may touch down" in err
