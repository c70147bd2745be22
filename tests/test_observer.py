"""HOSMO: finite-time convergence, the discrete error orders, smoothing, prediction."""

import numpy as np
import pytest

from clover_stsmc.control.gains import ObserverGains, levant_observer_gains
from clover_stsmc.control.observer import ObserverState, hosmo_axis_step, hosmo_predict, hosmo_update


def fly_known_signal(dt, T=20.0, eps=0.0, L=1.5):
    """y = sin t with no input: the observer must find v = cos t and xi = -sin t (|xi'| <= 1 < L)."""
    l1, l2, l3 = levant_observer_gains(L)
    x1 = x2 = x3 = 0.0
    out = []
    for k in range(int(round(T / dt))):
        t = k * dt
        x1, x2, x3 = hosmo_axis_step(x1, x2, x3, np.sin(t), 0.0, dt, l1, l2, l3, eps, 100.0)
        tn = t + dt
        out.append((tn, x1 - np.sin(tn), x2 - np.cos(tn), x3 + np.sin(tn)))
    return np.array(out)


def test_errors_fall_below_bounds_in_finite_time():
    r = fly_known_signal(0.01)
    t, ep, ev, ed = r.T
    bound_v, bound_d = 2e-3, 0.1
    inside = (np.abs(ev) < bound_v) & (np.abs(ed) < bound_d)
    last_out = np.nonzero(~inside)[0][-1]
    assert t[last_out] < 8.0, f"still outside the bounds at t = {t[last_out]:.2f} s"
    assert np.abs(ep[t > 10]).max() < 5e-5


def test_velocity_error_is_second_order_in_dt():
    def steady(dt):
        r = fly_known_signal(dt)
        m = r[:, 0] >= 10.0
        return np.abs(r[m, 1]).max(), np.abs(r[m, 2]).max(), np.abs(r[m, 3]).max()

    p1, v1, d1 = steady(0.01)
    p2, v2, d2 = steady(0.005)
    assert 3.3 < v1 / v2 < 4.7, f"velocity error ratio {v1 / v2:.2f}, expected ~4 (O(dt^2))"
    assert 6.0 < p1 / p2 < 10.0, f"position error ratio {p1 / p2:.2f}, expected ~8 (O(dt^3))"
    assert 1.6 < d1 / d2 < 2.5, f"disturbance error ratio {d1 / d2:.2f}, expected ~2 (O(dt))"


def test_sat_smoothing_reduces_switching_of_disturbance_estimate():
    sign = fly_known_signal(0.01, eps=0.0)
    smooth = fly_known_signal(0.01, eps=1e-5)
    m = sign[:, 0] > 10
    tv_sign = np.abs(np.diff(sign[m, 3])).sum()
    tv_sat = np.abs(np.diff(smooth[m, 3])).sum()
    assert tv_sat < 0.5 * tv_sign


def test_vectorized_update_matches_scalar_axis_step():
    rng = np.random.default_rng(0)
    n = 20
    st = ObserverState(rng.normal(size=(n, 3)), rng.normal(size=(n, 3)), rng.normal(size=(n, 3)))
    y, u = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    g = ObserverGains.make(*levant_observer_gains(np.array([1.0, 2.0, 0.5])), eps_m=1e-3, dist_max_mps2=5.0, n=n)
    new = hosmo_update(st, y, u, 0.01, g)
    for i in (0, 7, 19):
        for j in range(3):
            ref = hosmo_axis_step(st.pos_m[i, j], st.vel_mps[i, j], st.dist_mps2[i, j], y[i, j], u[i, j], 0.01,
                                  g.lambda1[i, j], g.lambda2[i, j], g.lambda3[i, j], 1e-3, 5.0)
            assert (new.pos_m[i, j], new.vel_mps[i, j], new.dist_mps2[i, j]) == pytest.approx(ref, abs=1e-15)


def test_disturbance_estimate_is_bounded():
    g = ObserverGains.make(1.0, 1.0, 1000.0, dist_max_mps2=2.0)
    st = ObserverState.zeros()
    for _ in range(100):
        st = hosmo_update(st, np.full((1, 3), 10.0), np.zeros((1, 3)), 0.01, g)
    assert np.all(np.abs(st.dist_mps2) <= 2.0)


def test_predict_is_exact_for_constant_acceleration_and_holds_disturbance():
    st = ObserverState(np.zeros((1, 3)), np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 0.5, 0.0]]))
    p = hosmo_predict(st, np.array([[0.0, 0.0, 2.0]]), 0.5)
    np.testing.assert_allclose(p.pos_m[0], [0.5, 0.0625, 0.25])
    np.testing.assert_allclose(p.vel_mps[0], [1.0, 0.25, 1.0])
    np.testing.assert_allclose(p.dist_mps2, st.dist_mps2)


def test_variable_time_step_converges():
    rng = np.random.default_rng(3)
    l1, l2, l3 = levant_observer_gains(1.5)
    x1 = x2 = x3 = 0.0
    t = 0.0
    errs = []
    while t < 20.0:
        dt = rng.uniform(0.005, 0.03)  # a jittery camera
        x1, x2, x3 = hosmo_axis_step(x1, x2, x3, np.sin(t), 0.0, dt, l1, l2, l3, 0.0, 100.0)
        t += dt
        if t > 10:
            errs.append(abs(x2 - np.cos(t)))
    assert max(errs) < 0.02
