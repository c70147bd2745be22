"""The simulated PX4's published estimate (sitl/estimator.py): its statistics are the stated ones, its
velocity is consistent with its position, it is seeded, and it is what goes out over MAVLink."""

import math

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


def test_px4_sih_error_has_the_figures_measured_on_px4():
    slow, pub, _ = run("px4-sih", 3000.0)
    std = slow.std(axis=0)
    assert 0.12 < std[0] < 0.18 and 0.12 < std[1] < 0.18  # issue 12: 0.09-0.20 m, ~0.15 taken
    assert 0.65 < std[2] < 0.95  # 0.7-1.0 m
    for i in range(2):
        assert 3.0 < correlation_time_s(slow[:, i], DT) < 7.0
    assert 7.0 < correlation_time_s(slow[:, 2], DT) < 12.0
    fast = pub - slow[::5]
    assert np.all(np.abs(fast.std(axis=0) - 0.007) < 0.001)  # ~7 mm at the message rate


def test_published_velocity_is_the_derivative_of_the_published_error():
    # Consistency, not truth: integrating the published velocity error gives back the slow position
    # error's change (the white parts average out).
    slow, _, vel = run("px4-sih", 200.0, every=1)
    integrated = np.cumsum(vel, axis=0) * DT
    drift = slow - slow[0]
    err = np.abs(integrated[:-1] - drift[1:])
    assert err.max() < 0.05 * np.abs(drift).max() + 0.01
    assert np.abs(vel).std(axis=0)[0] > 0.03  # and the velocity is not the truth's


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
    assert 0.12 < p[:, 0].std() < 0.18 and 0.65 < p[:, 2].std() < 0.95  # across vehicles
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
