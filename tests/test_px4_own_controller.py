"""PX4's own position controller on the simulated PX4 flies the helix as the real one flew it in the
shared PX4 v1.15.4 SIH flights (../shared/px4-sih-flights/README.md: px4-gps 0.402 m, px4-ev 0.142 m
fitted RMS on the estimate): mc_pos_control damps on EKF2's velocity, whose own error (0.16-0.29 m/s
off its position's derivative) is most of that figure. Flown by scripts/fly_px4_own.py over real UDP
MAVLink (SET_POSITION_TARGET_LOCAL_NED at 50 Hz in OFFBOARD), in lockstep."""

import sys
from pathlib import Path

import pytest

from sitl.estimator import MODELS
from sitl.scenario import Scenario

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
import fly_px4_own  # noqa: E402

REAL_FITTED_RMS_M = {"px4-sih": 0.402, "vision": 0.142}  # the shared flights' px4-gps and px4-ev


@pytest.mark.parametrize("estimator", ["px4-sih", "vision"])
def test_px4s_own_controller_tracks_as_the_real_one_on_its_estimate(estimator):
    r = fly_px4_own.fly(Scenario(airframe="sih", estimator=MODELS[estimator]), seed=0)
    real = REAL_FITTED_RMS_M[estimator]
    print(estimator, r)
    assert 0.7 * real < r["rms_fitted_m"] < 1.3 * real, (r, real)
    assert 3.0 < r["tilt_p95_deg"] < 8.0


def test_on_the_truth_it_tracks_the_helix_closely():
    r = fly_px4_own.fly(Scenario(airframe="sih", estimator=MODELS["truth"]), seed=0)
    assert r["rms_fitted_m"] < 0.08 and abs(r["rms_truth_m"] - r["rms_given_m"]) < 0.01, r
