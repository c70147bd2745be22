"""Every trajectory's velocity and acceleration are the derivatives of its position."""

import math

import numpy as np
import pytest

from clover_stsmc.trajectories import Circle, FigureEight, Helix, Hover, RampIn, Waypoints

TRAJS = {
    "helix": Helix((1.0, 2.0, -1.0), 1.0, 0.1, 0.5),
    "circle": Circle((0.0, 0.0, -1.5), 1.5, 0.7),
    "figure8": FigureEight((0.0, 0.0, -1.0), 1.2, 0.6),
    "waypoints": Waypoints([[0, 0, -1], [2, 0, -1], [2, 1, -2], [0, 0, -1]], speed_mps=0.8, accel_mps2=1.2),
    "hover": Hover((0.5, 0.5, -1.0)),
}


@pytest.mark.parametrize("name", sorted(TRAJS))
def test_derivatives_match_finite_differences(name):
    tr = TRAJS[name]
    t = np.linspace(0.3, min(tr.duration_s, 12.0) - 0.3, 400)
    h = 1e-5
    s, sp, sm = tr.sample(t), tr.sample(t + h), tr.sample(t - h)
    np.testing.assert_allclose(s.vel_mps, (sp.pos_m - sm.pos_m) / (2 * h), atol=2e-5)
    if name != "waypoints":  # a trapezoid's acceleration jumps at its corners
        np.testing.assert_allclose(s.acc_mps2, (sp.vel_mps - sm.vel_mps) / (2 * h), atol=2e-4)


def test_scalar_and_vector_sampling_agree():
    tr = TRAJS["helix"]
    many = tr.sample(np.array([0.0, 1.0, 2.0]))
    one = tr.sample(1.0)
    assert one.pos_m.shape == (3,)
    np.testing.assert_allclose(many.pos_m[1], one.pos_m)


def test_paper_helix_climbs_up_in_ned():
    h = Helix(radius_m=5.0, pitch_m=0.4, omega_rad_s=1.0)
    s0, s1 = h.sample(0.0), h.sample(2 * math.pi)
    np.testing.assert_allclose(s0.pos_m, [5.0, 0.0, 0.0], atol=1e-12)
    assert s1.pos_m[2] == pytest.approx(-0.4 * 2 * math.pi)  # one turn, 2 pi b higher


def test_waypoints_visit_every_point_and_respect_limits():
    tr = TRAJS["waypoints"]
    t = np.linspace(0, tr.duration_s, 5000)
    s = tr.sample(t)
    assert np.linalg.norm(s.vel_mps, axis=1).max() <= 0.8 + 1e-9
    assert np.linalg.norm(s.acc_mps2, axis=1).max() <= 1.2 + 1e-9
    for k, start in enumerate(tr.starts):
        np.testing.assert_allclose(tr.sample(start).pos_m, tr.points[k], atol=1e-9)
    np.testing.assert_allclose(tr.sample(tr.duration_s + 5).pos_m, tr.points[-1])


def test_ramp_in_starts_at_the_vehicle_at_rest_and_joins_smoothly():
    inner = Helix((0.0, 0.0, -1.0), 1.0, 0.1, 0.5)
    ramp = RampIn(inner, [3.0, -2.0, 0.0], max_speed_mps=1.0, max_accel_mps2=1.0)
    s0 = ramp.sample(0.0)
    np.testing.assert_allclose(s0.pos_m, [3.0, -2.0, 0.0])
    np.testing.assert_allclose(s0.vel_mps, 0.0, atol=1e-12)
    np.testing.assert_allclose(s0.acc_mps2, 0.0, atol=1e-12)
    after = ramp.ramp_s + 0.5
    np.testing.assert_allclose(ramp.sample(after).pos_m, inner.sample(after).pos_m)
    t = np.linspace(0, ramp.ramp_s + 1, 3000)
    s = ramp.sample(t)
    assert np.abs(np.diff(s.pos_m, axis=0)).max() < 0.01  # no step
    h = 1e-5
    np.testing.assert_allclose(s.vel_mps[1:-1], (ramp.sample(t[1:-1] + h).pos_m - ramp.sample(t[1:-1] - h).pos_m) / (2 * h), atol=1e-4)
