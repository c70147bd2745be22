"""Decoupling (eq. 29 corrected for NED/FRD): round trips, the ERRATA's sign checks, limits."""

import math

import numpy as np
from hypothesis import given, settings, strategies as st

from clover_stsmc.control.decoupling import ThrustLimits, attitude_to_acceleration, decouple
from clover_stsmc.geometry import G_MPS2, euler_to_rotmat, quat_to_rotmat

LOOSE = ThrustLimits.make(tilt_max_rad=math.radians(89.0), thr_min=0.0, thr_max=1.0, thr_xy_margin=0.0)


@settings(max_examples=400, deadline=None)
@given(
    roll=st.floats(-1.2, 1.2), pitch=st.floats(-1.2, 1.2), yaw=st.floats(-math.pi, math.pi),
    thrust=st.floats(0.05, 0.95),
)
def test_attitude_acceleration_attitude_round_trip(roll, pitch, yaw, thrust):
    # Stay inside the loose tilt limit, where the inverse is unique.
    tilt = math.acos(math.cos(roll) * math.cos(pitch))
    if tilt > math.radians(88.0):
        return
    u = attitude_to_acceleration(roll, pitch, yaw, thrust, 0.5)
    sp = decouple(u[None], yaw, LOOSE)
    assert sp.saturated.sum() == 0
    np.testing.assert_allclose(sp.rpy_rad[0], [roll, pitch, yaw], atol=1e-9)
    assert abs(sp.thrust[0] - thrust) < 1e-9
    np.testing.assert_allclose(sp.u_applied_mps2[0], u, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(ux=st.floats(-6, 6), uy=st.floats(-6, 6), uz=st.floats(-5, 5), yaw=st.floats(-math.pi, math.pi))
def test_acceleration_attitude_acceleration_round_trip_and_quaternion(ux, uy, uz, yaw):
    sp = decouple(np.array([[ux, uy, uz]]), yaw, ThrustLimits.make(thr_max=1.0, thr_min=0.05))
    r, p, y = sp.rpy_rad[0]
    np.testing.assert_allclose(quat_to_rotmat(sp.q[0]), euler_to_rotmat(r, p, y), atol=1e-12)
    back = attitude_to_acceleration(r, p, y, sp.thrust[0], 0.5)
    np.testing.assert_allclose(back, sp.u_applied_mps2[0], atol=1e-9)
    if sp.saturated.sum() == 0:
        np.testing.assert_allclose(back, [ux, uy, uz], atol=1e-9)


def test_errata_signs_north_pitches_down_east_rolls_right():
    lim = ThrustLimits.make()
    north = decouple(np.array([[1.0, 0.0, 0.0]]), 0.0, lim)
    assert north.rpy_rad[0, 1] < 0 and abs(north.rpy_rad[0, 0]) < 1e-12
    east = decouple(np.array([[0.0, 1.0, 0.0]]), 0.0, lim)
    assert east.rpy_rad[0, 0] > 0 and abs(east.rpy_rad[0, 1]) < 1e-12
    # At yaw 90 deg (nose east) accelerating east is nose-down again.
    east90 = decouple(np.array([[0.0, 1.0, 0.0]]), math.pi / 2, lim)
    assert east90.rpy_rad[0, 1] < 0 and abs(east90.rpy_rad[0, 0]) < 1e-9


def test_hover_is_level_at_hover_thrust():
    sp = decouple(np.zeros((1, 3)), 0.3, ThrustLimits.make(hover_thrust=0.42))
    np.testing.assert_allclose(sp.rpy_rad[0, :2], 0.0, atol=1e-12)
    assert abs(sp.thrust[0] - 0.42) < 1e-12


def test_tilt_limit_keeps_vertical_component():
    lim = ThrustLimits.make(tilt_max_rad=math.radians(45))
    sp = decouple(np.array([[30.0, 0.0, 0.0]]), 0.0, lim)
    tilt = math.acos(math.cos(sp.rpy_rad[0, 0]) * math.cos(sp.rpy_rad[0, 1]))
    assert abs(tilt - math.radians(45)) < 1e-9
    assert abs(sp.u_applied_mps2[0, 2]) < 1e-9  # altitude held: vertical first
    assert sp.saturated[0, 0] == 1.0 and sp.saturated[0, 2] == 0.0
    assert abs(sp.u_applied_mps2[0, 0] - G_MPS2) < 1e-9  # g tan(45 deg)


def test_thrust_limits_clamp_and_flag():
    lim = ThrustLimits.make(thr_min=0.12, thr_max=0.9, hover_thrust=0.5)
    up = decouple(np.array([[0.0, 0.0, -50.0]]), 0.0, lim)  # climb hard
    assert up.thrust[0] <= 0.9 + 1e-12 and up.saturated[0, 2] == 1.0
    down = decouple(np.array([[0.0, 0.0, 50.0]]), 0.0, lim)  # fall faster than g
    assert abs(down.thrust[0] - 0.12) < 1e-12 and down.saturated[0, 2] == 1.0
    assert down.u_applied_mps2[0, 2] < G_MPS2


def test_vectorized_equals_row_by_row():
    rng = np.random.default_rng(1)
    u = rng.normal(0, 4, (50, 3))
    yaw = rng.uniform(-3, 3, 50)
    lim = ThrustLimits.make(n=50)
    batch = decouple(u, yaw, lim)
    for i in range(0, 50, 7):
        one = decouple(u[i:i + 1], yaw[i], ThrustLimits.make())
        np.testing.assert_allclose(batch.q[i], one.q[0], atol=1e-15)
        np.testing.assert_allclose(batch.thrust[i], one.thrust[0], atol=1e-15)
