"""Physics of the simulated vehicle, in process on the virtual clock."""

import math

import numpy as np
import pytest

from clover_stsmc.geometry import G_MPS2, euler_to_quat
from sitl.disturbances import DisturbanceConfig
from sitl.physics import VehicleBatch
from sitl.vehicle import load_airframe

AF = load_airframe("clover4")


def airborne(n=1, z=-10.0, **kw):
    vb = VehicleBatch(AF, n, **kw)
    vb.state[:, 2] = z
    h = AF.hover_throttle()
    vb.state[:, 13:17] = h  # rotors already spun up to hover
    vb.armed[:] = 1.0
    vb.thrust_sp[:] = h
    return vb


def test_hovers_at_the_hover_throttle():
    vb = airborne()
    vb.step(250 * 5)
    assert abs(vb.vel_ned_mps[0, 2]) < 1e-3 and abs(vb.pos_ned_m[0, 2] + 10.0) < 5e-3
    assert 0.45 < AF.hover_throttle() < 0.52  # near PX4 SIH's 0.49


def test_thrust_curve_makes_the_hover_throttle_nonlinear():
    # A linear map through hover would say 2x throttle = 2x thrust; the curve gives more.
    k = AF.thrust_curve_factor
    h = AF.hover_throttle()
    rel = lambda x: k * x * x + (1 - k) * x  # noqa: E731
    assert rel(min(1.0, 1.5 * h)) / rel(h) > 1.5 + 0.05


def test_free_fall_at_g_when_disarmed_in_the_air():
    vb = airborne(z=-50.0)
    vb.armed[:] = 0.0
    vb.state[:, 13:17] = 0.0
    vb.step(1)  # at rest in the air: no drag yet
    assert vb.accel_ned[0, 2] == pytest.approx(G_MPS2, rel=1e-3)
    assert np.all(np.abs(vb.accel_ned[0, :2]) < 1e-9)
    vb.step(249)  # 1 s on: drag has started to bite, and only ever slows the fall
    # Terminal speed ~13 m/s for this drag (m g = c1 v + c2 v^2): after 1 s about 8 m/s.
    assert 0.75 * G_MPS2 < vb.vel_ned_mps[0, 2] < G_MPS2


def test_attitude_step_response_has_px4s_bandwidth():
    vb = airborne()
    vb.q_sp[0] = euler_to_quat(0.2, 0.0, 0.0)
    roll = []
    for _ in range(250):
        vb.step(1)
        roll.append(vb.euler()[0])
    roll = np.array(roll)
    t = np.arange(1, 251) * vb.dt_s
    t63 = t[np.argmax(roll > 0.632 * 0.2)]
    assert 0.10 < t63 < 0.25, f"63 % rise at {t63:.3f} s; PX4's attitude time constant is ~0.15 s"
    assert roll.max() < 0.2 * 1.15 and abs(roll[-1] - 0.2) < 0.01


def test_yaw_is_tracked_after_tilt():
    vb = airborne()
    vb.q_sp[0] = euler_to_quat(0.0, 0.0, 0.5)
    yaw = []
    for _ in range(750):
        vb.step(1)
        yaw.append(vb.euler()[2])
    yaw = np.array(yaw)
    # Yaw is weighted down (MC_YAW_WEIGHT): time constant ~ 1 / (MC_YAW_P * weight) = 0.9 s.
    t63 = (np.argmax(yaw > 0.632 * 0.5) + 1) * vb.dt_s
    assert 0.6 < t63 < 1.5
    assert yaw.max() < 0.5 * 1.05 and abs(yaw[-1] - 0.5) < 0.02


def test_drag_only_removes_energy():
    vb = airborne(z=-200.0)
    vb.armed[:] = 0.0
    vb.state[:, 13:17] = 0.0
    vb.state[0, 3:6] = [8.0, -3.0, 0.0]
    m = AF.mass_kg
    energy = []
    for _ in range(500):
        vb.step(1)
        v = vb.vel_ned_mps[0]
        energy.append(0.5 * m * v @ v + m * G_MPS2 * (-vb.pos_ned_m[0, 2]))  # altitude is -z
    assert np.all(np.diff(energy) <= 1e-9)
    # Without drag the energy would be conserved; with it, the loss is the drag's work.
    assert energy[0] - energy[-1] > 1.0


def test_rests_on_the_floor_and_never_falls_through():
    vb = VehicleBatch(AF, 1)
    vb.step(500)
    assert vb.pos_ned_m[0, 2] == 0.0 and np.all(vb.vel_ned_mps == 0.0)
    vb = airborne(z=-3.0)
    vb.armed[:] = 0.0
    vb.state[:, 13:17] = 0.0
    vb.step(1000)
    assert vb.pos_ned_m[0, 2] == 0.0 and abs(vb.vel_ned_mps[0, 2]) < 1e-12


def test_no_nan_over_long_random_inputs():
    rng = np.random.default_rng(7)
    vb = airborne(20, z=-30.0, disturbance=DisturbanceConfig(sinusoid_amplitude_mps2=(2, 2, 1), gust_std_mps=3.0))
    for _ in range(60):  # 60 s of random attitude and thrust commands, changed every second
        q = np.array([euler_to_quat(*rng.uniform(-1.2, 1.2, 2), rng.uniform(-3, 3)) for _ in range(20)])
        vb.q_sp[:] = q
        vb.thrust_sp[:] = rng.uniform(0, 1, 20)
        vb.step(250)
        assert np.all(np.isfinite(vb.state))
        np.testing.assert_allclose(np.linalg.norm(vb.quat, axis=1), 1.0, atol=1e-9)


def test_n_vehicles_step_like_one_and_gusts_are_reproducible():
    d = DisturbanceConfig(gust_std_mps=2.0, sinusoid_amplitude_mps2=(0.6, 0.4, 0.2))
    many = airborne(5, disturbance=d, seed=3)
    many.q_sp[:] = euler_to_quat(0.1, -0.1, 0.3)
    many.step(500)
    again = airborne(5, disturbance=d, seed=3)
    again.q_sp[:] = euler_to_quat(0.1, -0.1, 0.3)
    again.step(500)
    np.testing.assert_array_equal(many.state, again.state)
    calm = airborne(3)
    calm.q_sp[:] = euler_to_quat(0.1, -0.1, 0.3)
    calm.step(500)
    assert np.all(calm.state[0] == calm.state[1]) and np.all(calm.state[1] == calm.state[2])


def step_figures_of(af, axis=0, amp=0.2, rate_hz=250.0):
    """t63 (s), t90 (s), overshoot (%) of a 0.2 rad roll or pitch step from hover, in lockstep."""
    vb = VehicleBatch(af, 1, rate_hz)
    vb.state[:, 2] = -10.0
    h = af.hover_throttle()
    vb.state[:, 13:17] = h
    vb.armed[:] = 1.0
    vb.thrust_sp[:] = h
    vb.step(int(2 * rate_hz))
    e = [0.0, 0.0, 0.0]
    e[axis] = amp
    vb.q_sp[0] = euler_to_quat(*e)
    vb.thrust_sp[:] = h / math.cos(amp)
    n = int(1.5 * rate_hz)
    a = np.empty(n)
    for k in range(n):
        vb.step(1)
        a[k] = vb.euler()[axis]
    t = np.arange(1, n + 1) / rate_hz
    return t[np.argmax(a >= 0.632 * amp)], t[np.argmax(a >= 0.9 * amp)], (a.max() - amp) / amp * 100


@pytest.mark.parametrize("axis", [0, 1])
def test_sih_attitude_step_matches_the_real_px4_sih(axis):
    # Real PX4 v1.15.4 SIH, over MAVLink: t63 0.19-0.20 s, t90 0.26 s, overshoot 8-10 %.
    # Here the step starts exactly at the simulator's step; the real measurement's t0 was the
    # client's send time and ATTITUDE came at 175 Hz, which adds up to ~10 ms to its rise times.
    t63, t90, over = step_figures_of(load_airframe("sih"), axis)
    assert 0.175 <= t63 <= 0.20 and 0.23 <= t90 <= 0.265 and 8.0 <= over <= 10.5, (t63, t90, over)


def test_sih_step_needs_px4s_allocation_filters_and_rotor_lag():
    # What makes the difference (sitl/inner_loop.py): without PX4's quad-X allocation scale (1/sqrt 2
    # per rotor, not 1/2) the rate loop is too soft and overshoots ~19 %; with a rotor as quick as
    # the clover4's (30 ms) there is no overshoot to speak of.
    from dataclasses import replace

    import sitl.inner_loop as il
    sih = load_airframe("sih")
    _, _, base = step_figures_of(sih)
    _, _, quick = step_figures_of(replace(sih, motor_time_constant_s=0.02))
    assert quick < base - 4.0, (quick, base)
    old = il.QUAD_X_ALLOC_RP
    il.QUAD_X_ALLOC_RP = 0.5
    try:
        _, _, soft = step_figures_of(sih)
    finally:
        il.QUAD_X_ALLOC_RP = old
    assert soft > base + 5.0, (soft, base)


def test_step_over_mavlink_in_lockstep_reports_the_same_figures():
    # scripts/bench_attitude_step.py's measurement (SET_ATTITUDE_TARGET at 100 Hz, ATTITUDE at
    # 250 Hz over real UDP), on the simulator's clock.
    import sys
    from pathlib import Path

    from pymavlink import mavutil

    from sitl.autopilot import Autopilot
    from sitl.mavlink_server import Endpoint, SitlServer
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "scripts"))
    from bench_attitude_step import measure_steps

    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
    vb = VehicleBatch(load_airframe("sih"), 1)
    srv = SitlServer(Autopilot(vb), Endpoint("127.0.0.1", 0), Endpoint("127.0.0.1", conn.port.getsockname()[1]))

    def sleep(dt):
        end = srv.t_s + dt - 1e-9
        while srv.t_s < end:
            srv.step()
    try:
        res = measure_steps(conn, lambda: srv.boot_s, sleep, vb.hover_throttle())
    finally:
        srv.close()
        conn.close()
    for axis in ("roll", "pitch"):
        t63, t90, over = res[axis]
        assert 0.175 <= t63 <= 0.205 and 0.23 <= t90 <= 0.27 and 7.0 <= over <= 11.0, (axis, res[axis])
