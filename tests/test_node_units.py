"""Node pieces without a flight: missions, frames, connection strings, modes, the log and its plots."""

import subprocess
import sys

import numpy as np
import pytest

from clover_stsmc.errors import ConfigError, UserError
from clover_stsmc.node.link import parse_connection, px4_mode_name
from clover_stsmc.node.log import COLUMNS, FlightLog, read_log
from clover_stsmc.node.mission import Mission, load_mission, map_to_ned, ned_to_map, plan
from clover_stsmc.plot import plot_log


def test_map_frame_to_ned_and_back():
    # Map x (right) is east, map y (top) is north, map z is up.
    np.testing.assert_allclose(map_to_ned([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])
    p = np.random.default_rng(0).normal(size=(10, 3))
    np.testing.assert_allclose(ned_to_map(map_to_ned(p)), p)


def test_helix_plan_is_centred_on_take_off_and_starts_at_altitude():
    home = np.array([0.5, -0.3, 0.0])
    fp = plan(Mission("helix", radius_m=1.0, pitch_m=0.1, omega_rad_s=0.5, altitude_m=2.0, duration_s=30), home)
    np.testing.assert_allclose(fp.sample(0.0).pos_m, home)
    top = fp.sample(fp.takeoff_s - 0.01).pos_m
    np.testing.assert_allclose(top, home + [0, 0, -2.0], atol=1e-6)
    late = fp.sample(fp.takeoff_s + 20.0)  # past the ramp-in: on the helix
    r = np.hypot(late.pos_m[0] - home[0], late.pos_m[1] - home[1])
    assert r == pytest.approx(1.0, abs=1e-6)
    assert late.pos_m[2] == pytest.approx(-2.0 - 0.1 * 0.5 * 20.0, abs=1e-6)
    np.testing.assert_allclose(fp.sample(0.0).vel_mps, 0.0)  # no step at take-off


def test_mission_yaml_loads_and_validates(tmp_path):
    p = tmp_path / "m.yaml"
    p.write_text("trajectory: waypoints\nwaypoints_map_m: [[0, 0, 1], [1, 0, 1], [1, 1, 1.5]]\nspeed_mps: 0.4\n")
    m = load_mission(p)
    assert m.trajectory == "waypoints" and m.waypoints_map_m[2] == (1.0, 1.0, 1.5)
    fp = plan(m, np.zeros(3))
    np.testing.assert_allclose(fp.fly.sample(1e3).pos_m, map_to_ned([1, 1, 1.5]))
    for text, field in (("trajectory: spiral\n", "trajectory"), ("radius_m: -1\n", "radius_m"),
                        ("trajectory: waypoints\n", "waypoints_map_m"),
                        ("trajectory: waypoints\nwaypoints_map_m: [[0, 0, 0.1]]\n", "waypoints_map_m"),
                        ("duration_s: .inf\n", "duration_s"), ("altitude: 3\n", "altitude")):
        p.write_text(text)
        with pytest.raises(ConfigError) as exc:
            load_mission(p)
        assert f": {field}:" in str(exc.value) and str(p) in str(exc.value)


@pytest.mark.parametrize("url, expect", [
    ("udpin:127.0.0.1:14540", ("udpin:127.0.0.1:14540", None)),
    ("udpin::14540", ("udpin:127.0.0.1:14540", None)),  # loopback unless another address is named
    ("udpout:10.0.0.2:14550", ("udpout:10.0.0.2:14550", None)),
    ("tcp:127.0.0.1:5760", ("tcp:127.0.0.1:5760", None)),
    ("serial:/dev/ttyAMA0:921600", ("/dev/ttyAMA0", 921600)),
    ("/dev/ttyACM0", ("/dev/ttyACM0", 57600)),
])
def test_connection_strings(url, expect):
    assert parse_connection(url) == expect


@pytest.mark.parametrize("url", ["udp:nowhere", "bluetooth:1", "serial:/dev/ttyAMA0", "udpin:1.2.3.4:99999"])
def test_bad_connection_strings_are_user_errors(url):
    with pytest.raises(UserError):
        parse_connection(url)


def test_px4_mode_names():
    assert px4_mode_name(6 << 16) == "OFFBOARD"
    assert px4_mode_name(4 << 16 | 6 << 24) == "AUTO.LAND"
    assert px4_mode_name(4 << 16 | 3 << 24) == "AUTO.LOITER"
    assert px4_mode_name(3 << 16) == "POSCTL"


def _write_log(path, n=300, cut=False):
    log = FlightLog(path)
    for k in range(n):
        t = k * 0.01
        row = {c: 0.0 for c in COLUMNS}
        row.update(t_s=t, state="FLY" if k > 20 else "TAKEOFF", mode="OFFBOARD", armed=True,
                   ref_x_m=np.cos(t), meas_x_m=np.cos(t) + 0.01, est_x_m=np.cos(t))
        log.write(row, t)
    log.close()
    if cut:
        with open(path, "a") as f:
            f.write("3.01,FLY,OFFB")  # killed mid-line


def test_log_flushes_every_second_and_reads_back(tmp_path):
    p = tmp_path / "f.csv"
    log = FlightLog(p)
    row = {c: 1.0 for c in COLUMNS}
    for k in range(250):
        log.write(dict(row, t_s=k * 0.01), k * 0.01)
        if k == 150:  # past the 1 s mark: what is on disk now is complete to the last flush
            on_disk = read_log(p)
            assert len(on_disk["t_s"]) >= 100
    log.close()
    assert len(read_log(p)["t_s"]) == 250


def test_plot_draws_from_a_log_even_when_cut_mid_line(tmp_path):
    p = tmp_path / "f.csv"
    _write_log(p, cut=True)
    assert len(read_log(p)["t_s"]) == 300
    figs = plot_log(p, tmp_path / "figs")
    assert [f.name for f in figs] == ["tracking.png", "trajectory_3d.png", "disturbance.png", "control.png"]
    assert all(f.stat().st_size > 5000 for f in figs)
    r = subprocess.run([sys.executable, "-m", "clover_stsmc", "plot", str(p), "--out", str(tmp_path / "f2")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and (tmp_path / "f2" / "tracking.png").exists()


def test_fly_bad_input_is_one_line_and_exit_2(tmp_path):
    bad_mission = tmp_path / "m.yaml"
    bad_mission.write_text("trajectory: helix\nradius_m: lots\n")
    cases = [["--rate-hz", "0"], ["--connection", "bluetooth:1"], ["--pose", "sitl"], ["--mission", str(bad_mission)],
             ["--sitl", "--speed", "0"], ["--altitude-m", "nan"]]
    for args in cases:
        r = subprocess.run([sys.executable, "-m", "clover_stsmc", "fly", *args, "--log", str(tmp_path / "x.csv")],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 2, (args, r.stdout, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr, (args, r.stderr)
        assert not (tmp_path / "x.csv").exists(), args  # nothing written
