"""Configuration: defaults, validation with one-line errors naming file, line and field."""

import math

import pytest

from clover_stsmc.config import load_config
from clover_stsmc.errors import ConfigError


def write(tmp_path, text):
    p = tmp_path / "c.yaml"
    p.write_text(text)
    return p


def test_defaults_are_px4s():
    cfg = load_config(None).control
    assert cfg.limits.tilt_max_deg == 45.0 and cfg.limits.hover_thrust == 0.5
    assert cfg.pid.MPC_XY_P == 0.95 and cfg.pid.MPC_Z_VEL_I_ACC == 2.0
    assert cfg.rate_hz == 100.0


def test_values_load_and_vector_fields(tmp_path):
    p = write(tmp_path, "control:\n  rate_hz: 50\n  c1: [1, 2, 3]\n  disturbance_rate_bound_mps3: 4\n"
                        "  limits: {tilt_max_deg: 30}\n  pid: {MPC_XY_P: 1.2}\n  gains: {k1: 2.5}\n")
    c = load_config(p).control
    assert c.rate_hz == 50 and c.c1 == (1.0, 2.0, 3.0) and c.disturbance_rate_bound_mps3 == (4.0,) * 3
    assert c.limits.tilt_max_deg == 30 and c.pid.MPC_XY_P == 1.2 and c.gains["k1"] == (2.5,) * 3
    assert math.isclose(c.dt_s, 0.02)


@pytest.mark.parametrize("text, field, line", [
    ("control:\n  rate_hz: fast\n", "control.rate_hz", 2),
    ("control:\n  rate_hz: 5\n", "control.rate_hz", 2),
    ("control:\n\n  limits:\n    tilt_max_deg: 95\n", "control.limits.tilt_max_deg", 4),
    ("control:\n  c1: [1, 2]\n", "control.c1", 2),
    ("control:\n  c1: .nan\n", "control.c1", 2),
    ("control:\n  controler: pid\n", "control.controler", 2),
    ("control:\n  controller: lqr\n", "control.controller", 2),
    ("control:\n  limits: {thr_min: 0.5, thr_max: 0.4}\n", "control.limits.thr_min", 2),
    ("control:\n  pid: {MPC_XY_P: -1}\n", "control.pid.MPC_XY_P", 2),
    ("control: [1, 2]\n", "control", 1),
    ("contrl: {}\n", "contrl", 1),
])
def test_bad_values_name_file_line_and_field(tmp_path, text, field, line):
    p = write(tmp_path, text)
    with pytest.raises(ConfigError) as exc:
        load_config(p)
    msg = str(exc.value)
    assert "\n" not in msg
    assert msg.startswith(f"{p}:{line}: {field}:"), msg


def test_broken_yaml_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(write(tmp_path, "control: {rate_hz: [\n"))
    with pytest.raises(ConfigError, match="no such file"):
        load_config(tmp_path / "nope.yaml")
    with pytest.raises(ConfigError, match="duplicate key"):
        load_config(write(tmp_path, "control:\n  rate_hz: 50\n  rate_hz: 60\n"))
