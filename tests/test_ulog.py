"""`clover-stsmc design --ulog` and `plot FLIGHT.ulg`: PX4's own flight log read with pyulog.

A tiny ULog is built here byte by byte (the format's header, formats, subscriptions and data
messages), with an inner loop of known dynamics and a position of known noise, so the reader, the
identification and the error paths are tested without any shared data. The four real PX4 v1.15.4
SIH flights of ../shared/px4-sih-flights (beside the repository; skipped when absent) are held to
the figures of that folder's README."""

import lzma
import math
import struct
from pathlib import Path

import numpy as np
import pytest

from clover_stsmc import ulog as U
from clover_stsmc.cli import main
from clover_stsmc.config import Config
from clover_stsmc.control.design import LagModel, simulate_lag
from clover_stsmc.design_log import design_from_ulog, flown_axis_gains, flown_eps_per_white

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "px4-sih-flights"


# ------------------------------------------------------------------------------ a ULog by hand
_TYPES = {"uint64_t": "Q", "float": "f", "uint8_t": "B", "bool": "?"}


def _msg(kind: str, body: bytes) -> bytes:
    return struct.pack("<HB", len(body), ord(kind)) + body


def ulog_bytes(topics: dict) -> bytes:
    """{name: (fields [(type, name, array size or 0)], rows [tuple of values, arrays flattened])} ->
    a ULog file (version 1): the header, the flag bits, one format and one subscription per topic,
    then the data messages."""
    out = bytearray(b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", 0))
    out += _msg("B", bytes(16) + struct.pack("<3Q", 0, 0, 0))
    for name, (fields, _) in topics.items():
        spec = "".join(f"{t}[{n}] {f};" if n else f"{t} {f};" for t, f, n in fields)
        out += _msg("F", f"{name}:{spec}".encode())
    for msg_id, (name, (fields, rows)) in enumerate(topics.items()):
        out += _msg("A", struct.pack("<BH", 0, msg_id) + name.encode())
        fmt = "<" + "".join(_TYPES[t] * max(1, n) for t, _, n in fields)
        for row in rows:
            out += _msg("D", struct.pack("<H", msg_id) + struct.pack(fmt, *row))
    return bytes(out)


LAG = LagModel.second_order_from_step(0.19, 0.09, delay_s=0.03)  # PX4 SIH's attitude step, plus a delay
WHITE_M = 0.004


def _quat(roll, pitch):
    cr, sr, cp, sp = np.cos(roll / 2), np.sin(roll / 2), np.cos(pitch / 2), np.sin(pitch / 2)
    return np.stack([cr * cp, sr * cp, cr * sp, -sr * sp])


def synthetic_topics(duration_s: float = 40.0, truth: bool = True) -> dict:
    """Armed and airborne from 2 s to the end. Pitch setpoint steps of 0.1 rad held 2 s (a step test),
    roll a 0.7 Hz sine; the attitude is LAG's response at 250 Hz. The position is a slow circle, the
    estimate the truth plus white noise with its velocity exact."""
    us = lambda t: (np.asarray(t) * 1e6).astype(np.uint64)
    ta = np.arange(0.0, duration_s, 0.004)
    pitch_sp = np.where((ta // 2.0) % 2 == 1, 0.1, -0.05) * (ta > 4.0)
    roll_sp = 0.05 * np.sin(2 * math.pi * 0.7 * ta)
    att = _quat(simulate_lag(LAG, ta, roll_sp), simulate_lag(LAG, ta, pitch_sp))
    qsp = _quat(roll_sp, pitch_sp)
    sp_rows = [(int(us(t)), *qsp[:, k]) for k, t in enumerate(ta) if k % 5 == 0]  # 50 Hz
    att_rows = [(int(us(t)), int(us(t)), *att[:, k]) for k, t in enumerate(ta)]
    tp = np.arange(0.0, duration_s, U.POSITION_DT_S)  # on the reader's grid: the noise stays white there
    w = 0.5
    p = np.stack([np.cos(w * tp), np.sin(w * tp), -1.5 + 0 * tp])
    v = np.stack([-w * np.sin(w * tp), w * np.cos(w * tp), 0 * tp])
    noise = np.random.default_rng(1).normal(0, WHITE_M, p.shape)
    pos = [("uint64_t", "timestamp", 0), ("uint64_t", "timestamp_sample", 0)] + [
        ("float", f, 0) for f in ("x", "y", "z", "vx", "vy", "vz")]
    quat = [("uint64_t", "timestamp", 0), ("uint64_t", "timestamp_sample", 0), ("float", "q", 4)]
    tt = np.arange(0.0, duration_s, 0.5)
    topics = {
        "vehicle_status": ([("uint64_t", "timestamp", 0), ("uint8_t", "arming_state", 0), ("uint8_t", "nav_state", 0)],
                           [(int(us(t)), 2 if t >= 1.0 else 1, 14) for t in tt]),
        "vehicle_land_detected": ([("uint64_t", "timestamp", 0), ("bool", "landed", 0), ("bool", "maybe_landed", 0),
                                   ("bool", "ground_contact", 0)],
                                  [(int(us(t)), t < 2.0, t < 2.0, t < 2.0) for t in tt]),
        "vehicle_attitude": (quat, att_rows),
        "vehicle_attitude_setpoint": ([("uint64_t", "timestamp", 0), ("float", "q_d", 4)], sp_rows),
        "vehicle_local_position": (pos, [(int(us(t)), int(us(t)), *(p[:, k] + noise[:, k]), *v[:, k])
                                         for k, t in enumerate(tp)]),
    }
    if truth:
        topics["vehicle_local_position_groundtruth"] = (pos, [(int(us(t)), int(us(t)), *p[:, k], *v[:, k])
                                                              for k, t in enumerate(tp)])
    return topics


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    d = tmp_path_factory.mktemp("ulog")
    (d / "flight.ulg").write_bytes(ulog_bytes(synthetic_topics()))
    with lzma.open(d / "flight.ulg.xz", "wb") as f:
        f.write(ulog_bytes(synthetic_topics(truth=False)))
    return d


def test_a_hand_built_ulog_gives_back_its_inner_loop_and_noise(tiny):
    u = design_from_ulog(U.load(tiny / "flight.ulg"), flown_axis_gains(Config()),
                         eps_per_white=flown_eps_per_white(Config()))
    d = u.log
    t63, t90, over = d.second_order.model.step_figures()
    want63, want90, want_over = LAG.step_figures()
    assert d.second_order.r2 > 0.99
    assert t63 == pytest.approx(want63, abs=0.015) and t90 == pytest.approx(want90, abs=0.02)
    assert over == pytest.approx(want_over, abs=0.03)
    assert d.second_order.model.delay_s == pytest.approx(LAG.delay_s, abs=0.02)
    # the steps measured on the attitude itself
    assert u.steps is not None and u.steps.count >= 5
    assert u.steps.t63_s == pytest.approx(want63, abs=0.02) and u.steps.overshoot == pytest.approx(want_over, abs=0.03)
    e = u.estimator
    assert e.with_truth and all(x == pytest.approx(WHITE_M, rel=0.15) for x in e.white_m)
    assert all(x == pytest.approx(WHITE_M, rel=0.15) for x in e.position_error_std_m)
    assert all(x < 0.002 for x in e.velocity_error_rms_mps)  # the estimate's velocity is the truth's
    assert u.by_attitude_client is None  # no offboard_control_mode in this log
    assert d.design.sta_rate_bound_mps3 > 0


def test_an_xz_ulog_without_truth_is_read_and_designed_from(tiny, capsys):
    assert main(["design", "--ulog", str(tiny / "flight.ulg.xz")]) == 0
    out = capsys.readouterr().out
    assert "no ground truth in the log" in out and "position - truth" not in out
    assert "inner_loop_lead_s: [" in out and "sta_rate_bound_mps3: [" in out
    assert "measured at" in out  # the step test is found


def test_plot_draws_a_ulogs_figures(tiny, tmp_path, capsys):
    assert main(["plot", str(tiny / "flight.ulg"), "--out", str(tmp_path / "figs")]) == 0
    assert {p.name for p in (tmp_path / "figs").iterdir()} == {"position.png", "attitude.png", "estimate_vs_truth.png"}
    assert main(["plot", str(tiny / "flight.ulg.xz"), "--out", str(tmp_path / "nt")]) == 0
    assert {p.name for p in (tmp_path / "nt").iterdir()} == {"position.png", "attitude.png"}


def _one_line_error(argv, capsys, *words):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for w in words:
        assert w in err, err


def test_a_wrong_file_is_one_line_exit_2(tiny, tmp_path, capsys):
    csv = tmp_path / "notes.ulg"
    csv.write_text("t_s,x\n0,1\n")
    _one_line_error(["design", "--ulog", str(csv)], capsys, "not a ULog")
    _one_line_error(["plot", str(csv), "--out", str(tmp_path / "o")], capsys, "not a ULog")
    full = (tiny / "flight.ulg").read_bytes()
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(full[:200])  # the formats only: no data
    _one_line_error(["design", "--ulog", str(cut)], capsys, "vehicle_local_position", "vehicle_attitude")
    bad_xz = tmp_path / "bad.ulg.xz"
    bad_xz.write_bytes((tiny / "flight.ulg.xz").read_bytes()[:5000])
    _one_line_error(["design", "--ulog", str(bad_xz)], capsys, "cut short")
    topics = synthetic_topics(duration_s=12.0)
    del topics["vehicle_attitude_setpoint"]
    no_sp = tmp_path / "no-setpoint.ulg"
    no_sp.write_bytes(ulog_bytes(topics))
    _one_line_error(["design", "--ulog", str(no_sp)], capsys, "no vehicle_attitude_setpoint")
    _one_line_error(["design", "--ulog", str(tmp_path / "absent.ulg")], capsys, "cannot read")


# ------------------------------------------------------------------ the shared real PX4 flights
FLIGHTS = ("px4-gps", "node-gps", "px4-ev", "node-ev")
# ../shared/px4-sih-flights/README.md, "What the estimate does", per axis x / y / z: position - truth
# std (m); velocity - truth velocity, d(position)/dt - truth velocity, velocity - d(position)/dt, RMS (m/s)
README = {
    "px4-gps": ((0.143, 0.192, 1.131), (0.194, 0.281, 0.198), (0.053, 0.087, 0.182), (0.180, 0.258, 0.160)),
    "node-gps": ((0.132, 0.211, 1.198), (0.172, 0.310, 0.218), (0.049, 0.085, 0.192), (0.162, 0.291, 0.165)),
    "px4-ev": ((0.015, 0.042, 0.029), (0.043, 0.096, 0.069), (0.021, 0.062, 0.053), (0.041, 0.090, 0.063)),
    "node-ev": ((0.016, 0.039, 0.025), (0.053, 0.110, 0.082), (0.019, 0.062, 0.047), (0.053, 0.111, 0.084)),
}
needs_shared = pytest.mark.skipif(not SHARED.is_dir(), reason=f"the shared PX4 SIH flights are not at {SHARED}")
_designs = {}


def shared_design(name):
    if name not in _designs:
        _designs[name] = design_from_ulog(U.load(SHARED / f"{name}.ulg.xz"), flown_axis_gains(Config()),
                                          eps_per_white=flown_eps_per_white(Config()))
    return _designs[name]


def _within(got, want, rel):
    return all(abs(g - w) <= rel * w for g, w in zip(got, want))


@needs_shared
@pytest.mark.parametrize("name", FLIGHTS)
def test_the_estimators_errors_match_the_shared_readme(name):
    e = shared_design(name).estimator
    pos, vel, rate, incons = README[name]
    print(name, e)
    assert e.with_truth
    assert _within(e.inconsistency_rms_mps, incons, 0.20), (e.inconsistency_rms_mps, incons)
    assert _within(e.position_error_std_m, pos, 0.20), (e.position_error_std_m, pos)
    assert _within(e.rate_error_rms_mps, rate, 0.20), (e.rate_error_rms_mps, rate)
    # the README's truth velocity is the 1 s fit's derivative of the truth's position (its CSVs have no
    # velocity of the truth), which smooths away the node's 1-2 Hz motion the velocity estimate follows;
    # here it is the simulator's own velocity: 26 % lower on node-ev's x, the same elsewhere
    assert _within(e.velocity_error_rms_mps, vel, 0.30), (e.velocity_error_rms_mps, vel)
    # the estimate's y is its worst horizontal axis in every flight (SIH's accelerometer noise)
    assert e.inconsistency_rms_mps[1] > e.inconsistency_rms_mps[0]


@needs_shared
@pytest.mark.parametrize("name", FLIGHTS)
def test_the_inner_loop_matches_px4s_attitude_step(name):
    """The shared README's 0.2 rad step in OFFBOARD on the same PX4: t63 0.187-0.195 s, t90
    0.253-0.259 s, overshoot 8.5-10.1 %. The flights have no step; the fitted model's step stands in."""
    u = shared_design(name)
    d = u.log
    t63, t90, over = d.second_order.model.step_figures()
    print(name, d.first_order, d.second_order, t63, t90, over, u.dropped_s)
    assert d.second_order.r2 > 0.95 and d.first_order.r2 > 0.93
    assert 0.17 < t63 < 0.21 and 0.22 < t90 < 0.28 and 0.04 < over < 0.14
    assert 0.15 <= d.lead_s <= 0.21  # tau + delay of the first-order fit
    assert u.steps is None
    assert u.by_attitude_client is name.startswith("node-")
    assert d.design.sta_rate_bound_mps3 > 0.1


@needs_shared
def test_design_and_plot_on_a_shared_ulog(tmp_path, capsys):
    path = SHARED / "node-ev.ulg.xz"
    assert main(["design", "--ulog", str(path)]) == 0
    out = capsys.readouterr().out
    assert "velocity - d(position)/dt, RMS:" in out and "an attitude client flew it" in out
    assert "inner_loop_lead_s: [" in out
    assert main(["plot", str(path), "--out", str(tmp_path)]) == 0
    assert {p.name for p in tmp_path.iterdir()} == {"position.png", "attitude.png", "estimate_vs_truth.png"}
