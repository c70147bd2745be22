import numpy as np
import pytest

from clover_stsmc.config import ControlConfig, observer_gains, stsmc_gains, with_overrides
from clover_stsmc.control.gains import levant_observer_gains, smoothing_width_m, super_twisting_gains


def test_levant_gains_values_and_scaling():
    l1, l2, l3 = levant_observer_gains(1.0)
    assert (l1, l2, l3) == pytest.approx((2.0, 2.12, 1.1))
    m1, m2, m3 = levant_observer_gains(8.0)
    assert (m1 / l1, m2 / l2, m3 / l3) == pytest.approx((2.0, 4.0, 8.0))  # L^(1/3), L^(2/3), L


def test_super_twisting_gains():
    assert super_twisting_gains(4.0) == pytest.approx((3.0, 4.4))


def test_gains_reject_non_positive_bounds():
    with pytest.raises(ValueError):
        levant_observer_gains(0.0)
    with pytest.raises(ValueError):
        super_twisting_gains(-1.0)


def test_smoothing_width_follows_noise_and_rate():
    assert smoothing_width_m(1.0, 0.01, 0.0) == pytest.approx(2e-6)
    assert smoothing_width_m(1.0, 0.01, 0.003) == pytest.approx(0.003)


def test_explicit_gains_override_designed_ones_per_axis():
    cfg = with_overrides(ControlConfig(), gains={"k1": (1.0, 2.0, 3.0), "lambda3": (9.0, 9.0, 9.0)})
    assert stsmc_gains(cfg).k1[0].tolist() == [1.0, 2.0, 3.0]
    assert observer_gains(cfg).lambda3[0].tolist() == [9.0, 9.0, 9.0]
    designed = observer_gains(cfg).lambda1[0]
    np.testing.assert_allclose(designed, levant_observer_gains(2.0)[0])


def test_sign_smoothing_sets_eps_zero():
    assert np.all(observer_gains(with_overrides(ControlConfig(), smoothing="sign")).eps_m == 0.0)
