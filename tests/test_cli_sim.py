"""`clover-stsmc sim` as a user runs it: a real process, real files."""

import json
import subprocess
import sys


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "clover_stsmc", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=300)


def test_sim_writes_figures_and_metrics(tmp_path):
    out, js = tmp_path / "figs", tmp_path / "m.json"
    r = run("sim", "--scenario", "paper-helix", "--out", str(out), "--json", str(js), "--duration-s", "30")
    assert r.returncode == 0, r.stderr
    m = json.loads(js.read_text())
    for key in ("rms_position_error_m", "max_position_error_m", "rms_disturbance_error_mps2",
                "settling_time_s", "control_total_variation"):
        assert key in m
    assert m["rms_position_error_m"] < 1e-3 and m["controller"] == "stsmc"
    assert set(m["by_smoothing"]) == {"sat", "sign"}
    names = {p.name for p in out.iterdir()}
    assert {"fig2_position_tracking.png", "fig3_helix_3d.png", "fig4_disturbance_sign.png",
            "fig5_disturbance_sat.png", "control_input.png"} <= names
    assert all((out / n).stat().st_size > 10_000 for n in names)
    assert "rms" in r.stdout


def test_pid_is_one_word_away(tmp_path):
    js = tmp_path / "m.json"
    r = run("sim", "--controller", "pid", "--no-figures", "--json", str(js), "--duration-s", "20")
    assert r.returncode == 0, r.stderr
    assert json.loads(js.read_text())["controller"] == "pid"


def test_bad_flags_and_files_give_one_line_and_exit_2(tmp_path):
    for args in (["sim", "--rate-hz", "5"], ["sim", "--noise-m", "nan"], ["sim", "--duration-s", "-1"],
                 ["sim", "--config", str(tmp_path / "missing.yaml")]):
        r = run(*args)
        assert r.returncode == 2, args
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert "Traceback" not in r.stderr
    bad = tmp_path / "bad.yaml"
    bad.write_text("control:\n  rate_hz: -3\n")
    r = run("sim", "--config", str(bad), "--no-figures")
    assert r.returncode == 2 and f"{bad}:2: control.rate_hz" in r.stderr
    assert not (tmp_path / "sim-out").exists()
