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
