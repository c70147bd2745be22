"""The default helix flown by the STSMC (two gain sets) and by PX4's PID on the simulated PX4, and
the law's targets against the PID (tilt, the 0.5-3 Hz line, RMS; `check`) checked against the figures.

    python scripts/compare_controllers.py [--seeds 0 1 2] [--cases dirty,paper,wind,clean] [--out DIR]
                                          [--estimator px4-sih,vision]

Every flight is `clover-stsmc fly --sitl --speed max` (node and simulator in one process on one
virtual clock over real UDP: run.lockstep, what the CLI calls), the `fly --sitl` default helix
(r 1 m, b 0.1 m/rad, w 0.5 rad/s, 2 m up, 30 s). The script prints, for each flight, the CLI command
that flies it (the gain sets go through a --config YAML written into --out; the wind case's scenario
is printed at the end). Cases:

* dirty:  --estimator px4-sih --airframe sih (the node flies on the estimate, --pose mavlink);
          `--estimator vision` flies it (and paper) on EKF2 on external vision instead, fed the truth
          at 30 Hz as motion capture would (what `fly --sitl --estimator vision` does); a list flies
          each, the case then named dirty-vision etc.;
* paper:  the same with --paper-disturbance;
* wind:   --estimator truth --airframe sih, wind (2, 1, 0) m/s, gusts std (1, 1, 0.5) m/s;
* clean:  plain `fly --sitl` (truth, clover4: the default dry run).

`--controllers px4` adds PX4's own position controller on the dirty and paper cases
(scripts/fly_px4_own.py: SET_POSITION_TARGET_LOCAL_NED with the helix's feed-forward, the simulated
PX4 damping on its EKF2's velocity as mc_pos_control does), and the STSMC's ratios to it.

Per flight (FLY rows after 3 s of climb-in, as tests/test_limit_cycle.py): RMS on the position the
node was given and on the truth; the 3-D RMS of PX4's published position (the log's meas_*) against
the reference with the helix's centre and time origin fitted per flight (as the shared real PX4 SIH
flights' figures are: where each client anchored its helix does not count), and the median and p95
distance between the position the node reports (its observer's estimate, est_*) and PX4's; from clover_stsmc/oscillation.summary the tilt-setpoint p95, the
horizontal u's total variation and its strongest 0.5-3 Hz line against the band's median level;
the loop's overruns, and the lockstep's speed (simulated s per wall s; lockstep has no real-time
deadline, so this is what the flight cost this machine).
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from clover_stsmc.config import load_config
from clover_stsmc.node.log import read_log
from clover_stsmc.node.mission import Mission
from clover_stsmc.node.run import lockstep
from clover_stsmc.oscillation import fitted_helix_rms, line_ratio, summary
from sitl.disturbances import DisturbanceConfig
from sitl.estimator import MODELS
from sitl.scenario import VISION_FEED_HZ, Scenario

SKIP_S = 3.0  # the climb's first seconds are a transient
# Gain sets, as a user writes them in --config (control: gains:, each (x, y, z)). Explicit, so the
# table means the same thing whatever the shipped defaults are.
GAIN_SETS = {
    # the paper's design at L = 2: k1 = 1.5 sqrt(L), k2 = 1.1 L, no lead, no linear terms (the paper's defaults)
    "L2": {"k1": [2.1213203, 2.1213203, 2.1213203], "k2": [2.2, 2.2, 2.2], "lead": [0.0, 0.0, 0.0], "beta": [0, 0, 0],
           "boundary_m_s": [0, 0, 0]},
    # docs/notes/control-lag.md's first design (C = 0.27 on x, y, from the describing function without a lead)
    "C0.27": {"k1": [0.78, 0.78, 2.12], "k2": [0.30, 0.30, 2.2], "lead": [0.0, 0.0, 0.0], "beta": [0, 0, 0],
              "boundary_m_s": [0, 0, 0]},
    # the shipped law's parts one at a time: the lead alone at L2's gains; C = 0.5 with the lead
    "L2-lead": {"k1": [2.1213203, 2.1213203, 2.1213203], "k2": [2.2, 2.2, 2.2], "lead": [0.15, 0.15, 0.0],
                "beta": [0, 0, 0], "boundary_m_s": [0, 0, 0]},
    "C0.5-lead": {"k1": [1.06, 1.06, 2.12], "k2": [0.55, 0.55, 2.2], "lead": [0.15, 0.15, 0.0], "beta": [0, 0, 0],
                  "boundary_m_s": [0, 0, 0]},
    # the shipped law's first parts alone: C 0.5, lead, beta 2, no boundary layer, fixed L and C (explicit k1, k2)
    "C0.5-lead-beta": {"k1": [1.06, 1.06, 2.12], "k2": [0.55, 0.55, 2.2], "lead": [0.15, 0.15, 0.0],
                       "beta": [2, 2, 0], "boundary_m_s": [0, 0, 0]},
    # the shipped law with fixed L and C (no adaptation): what the boundary layer alone does
    "shipped-fixed": {"adaptL": None, "adaptC": None},
    # the shipped law with lower gains: the dirty case's tilt against the tracking and the paper's disturbance
    "C0.25": {"C": [0.25, 0.25, 2.0]},
    "C0.25-c1": {"C": [0.25, 0.25, 2.0], "c1": [1.0, 1.0, 1.5]},
    "C0.25-L1": {"C": [0.25, 0.25, 2.0], "L": [1.0, 1.0, 2.0]},
    "L1": {"L": [1.0, 1.0, 2.0]},
    # the observer predicting with the airframe's linear drag (SIH: 1/s) on x, y and on z too
    "drag1": {"drag": [1.0, 1.0, 0.0]},
    "drag1z": {"drag": [1.0, 1.0, 1.0]},
    # the drag model, the velocity blend and the vertical law one part at a time, from a law without them
    # (no drag model, no blend, z with x and y's c1 and C, the observer's eps fixed); +z is the shipped
    # law but the observer's eps fixed
    "before-drag": {"drag": [0.0, 0.0, 0.0], "vblend": 0.0, "c1": [1.5, 1.5, 1.5], "C": [0.5, 0.5, 2.0],
                    "adaptC": [1.0, 1.0, 2.0], "boundary": [0.1, 0.1, 0.0], "epsw": [0, 0, 0], "epsmin": [0, 0, 0]},
    "+drag": {"drag": None, "vblend": 0.0, "c1": [1.5, 1.5, 1.5], "C": [0.5, 0.5, 2.0],
              "adaptC": [1.0, 1.0, 2.0], "boundary": [0.1, 0.1, 0.0], "epsw": [0, 0, 0], "epsmin": [0, 0, 0]},
    "+blend": {"drag": None, "vblend": 1.0, "c1": [1.5, 1.5, 1.5], "C": [0.5, 0.5, 2.0],
               "adaptC": [1.0, 1.0, 2.0], "boundary": [0.1, 0.1, 0.0], "epsw": [0, 0, 0], "epsmin": [0, 0, 0]},
    "+z": {"epsw": [0, 0, 0]},  # the shipped law but the observer's eps fixed
    "lead0.2": {"lead": [0.2, 0.2, 0.0]},
    "lead0.25": {"lead": [0.25, 0.25, 0.0]},
    "lead0.3": {"lead": [0.3, 0.3, 0.0]},
    # the campaign's --tune pick on seed 2028 (docs/campaigns.md): C 1 on x, y, its ceiling twice that
    "C1": {"C": [1.0, 1.0, 16.0], "adaptC": [2.0, 2.0, 16.0]},
    # the observer's layer at 1 and 2 x the white part on x, y (1.5 shipped: the paper case against the
    # dirty tilt, docs/notes/control-lag.md, "A wider layer for the tilt's margin")
    "epsw1": {"epsw": [1.0, 1.0, 1.0]},
    "epsw2": {"epsw": [2.0, 2.0, 1.0]},
    # PX4's position alone (no velocity blend) and the blend's crossover
    "blend0": {"vblend": 0.0},
    "blend2": {"vblend": 2.0},
    # on PX4's position alone: the observer's layer on an estimator's pose, L and C
    "b0-e5": {"vblend": 0.0, "epsest": [0.005, 0.005, 0.0]},
    "b0-e10": {"vblend": 0.0, "epsest": [0.01, 0.01, 0.0]},
    "b0-e20": {"vblend": 0.0, "epsest": [0.02, 0.02, 0.0]},
    "b0-e10-z": {"vblend": 0.0, "epsest": [0.01, 0.01, 0.03]},
    "b0-C0.35": {"vblend": 0.0, "C": [0.35, 0.35, 16.0]},
    "b0-L1": {"vblend": 0.0, "L": [1.0, 1.0, 2.0]},
    "shipped": None,  # no --config: whatever config.py ships (docs/explanation/control-design.md, "The shipped law")
}
# set keys outside control.gains
CONTROL_KEYS = {"lead": "inner_loop_lead_s", "L": "disturbance_rate_bound_mps3", "c1": "c1", "beta": "sta_linear_beta",
                "C": "sta_rate_bound_mps3", "adaptL": "adaptive_rate_bound_max_mps3",
                "adaptC": "adaptive_sta_rate_bound_max_mps3", "drag": "drag_per_s", "boundary": "sta_boundary_m_s",
                "epsw": "eps_per_white_noise", "epsmin": "smoothing_min_m",
                "epsest": "estimate_eps_min_m"}
NODE_KEYS = {"vblend": "pose_velocity_blend_rad_s"}  # set keys under node:
WIND = DisturbanceConfig(wind_ned_mps=(2.0, 1.0, 0.0), gust_std_mps=(1.0, 1.0, 0.5))  # gusts: per-axis std
CASES = {
    # name: (scenario, pose, CLI flags)
    "dirty": (Scenario(airframe="sih", estimator=MODELS["px4-sih"]), "mavlink",
              "--estimator px4-sih --airframe sih"),
    "paper": (Scenario(airframe="sih", estimator=MODELS["px4-sih"], disturbance=DisturbanceConfig.paper()),
              "mavlink", "--estimator px4-sih --airframe sih --paper-disturbance"),
    "wind": (Scenario(airframe="sih", disturbance=WIND), "sitl",
             "--estimator truth --airframe sih --sitl-scenario wind.yaml"),
    "clean": (Scenario(), "sitl", ""),
}


def _fly_columns(cols: dict, names, skip_s: float) -> dict:
    """fly_columns with an empty cell as NaN (a row before the first pose has no meas_*)."""
    fly = [k for k, s in enumerate(cols["state"]) if s == "FLY"]
    if not fly:
        return {name: np.empty(0) for name in ("t_s", *names)}
    t0 = float(cols["t_s"][fly[0]])
    idx = [k for k in fly if float(cols["t_s"][k]) >= t0 + skip_s]
    return {name: np.array([float(cols[name][k]) if cols[name][k] not in ("", None) else math.nan for k in idx])
            for name in ("t_s", *names)}


def log_metrics(log_path, skip_s: float = SKIP_S) -> dict:
    log = read_log(log_path)
    names = ("roll_sp_rad", "pitch_sp_rad", "u_x_mps2", "u_y_mps2", "meas_x_m", "meas_y_m", "meas_z_m",
             "est_x_m", "est_y_m", "est_z_m", "ref_x_m", "ref_y_m", "ref_z_m")
    c = _fly_columns(log, names, skip_s)
    dt = float(np.median(np.diff(c["t_s"])))
    u_xy = np.stack([c["u_x_mps2"], c["u_y_mps2"]])
    m = summary(c["roll_sp_rad"], c["pitch_sp_rad"], u_xy, dt)
    out = {k: float(v) for k, v in m.items()}
    out["line_hz"], out["line_ratio"] = line_ratio(u_xy, dt)
    whole = _fly_columns(log, names, 0.0)  # the reference over the whole of FLY, for the time shift
    meas = np.stack([c[f"meas_{a}_m"] for a in "xyz"], axis=1)
    ok = np.all(np.isfinite(meas), axis=1)
    out["rms_fitted_m"] = fitted_helix_rms(c["t_s"][ok], meas[ok], whole["t_s"],
                                           np.stack([whole[f"ref_{a}_m"] for a in "xyz"], axis=1))
    # the position the node reports (its estimate) against PX4's as published
    est = np.stack([c[f"est_{a}_m"] for a in "xyz"], axis=1)
    d = np.linalg.norm(est - meas, axis=1)
    d = d[np.isfinite(d)]
    out["est_px4_median_m"] = float(np.median(d)) if d.size else math.nan
    out["est_px4_p95_m"] = float(np.percentile(d, 95)) if d.size else math.nan
    all_t = [float(x) for x in log["t_s"] if x not in ("", None)]
    out["sim_s"] = all_t[-1] - all_t[0]
    return out


ESTIMATORS = ("px4-sih", "vision")


def case_spec(case: str, estimator: str = "px4-sih") -> tuple:
    """(scenario, pose, CLI flags) of a case on an estimator (dirty and paper only; the others fly
    their own)."""
    sc, pose, flags = CASES[case]
    if estimator != "px4-sih" and case in ("dirty", "paper"):
        sc = replace(sc, estimator=MODELS[estimator], vision_feed_hz=VISION_FEED_HZ if estimator == "vision" else 0.0)
        flags = flags.replace("--estimator px4-sih", f"--estimator {estimator}")
    return sc, pose, flags


def case_name(case: str, estimator: str) -> str:
    return case if estimator == "px4-sih" or case not in ("dirty", "paper") else f"{case}-{estimator}"


def fly_one(case: str, controller: str, gains: str | None, seed: int, out: Path, failsafe: bool = True,
            estimator: str = "px4-sih") -> dict:
    sc, pose, flags = case_spec(case, estimator)
    case = case_name(case, estimator)
    sc = replace(sc, seed=seed)
    cfg_path = None
    if gains is not None and GAIN_SETS[gains] is not None:
        cfg_path = out / f"gains-{gains}.yaml"
        if not cfg_path.exists():
            g = GAIN_SETS[gains]
            ctl = {k: v for k, v in g.items() if k not in NODE_KEYS}
            node = {NODE_KEYS[k]: v for k, v in g.items() if k in NODE_KEYS}
            cfg_path.write_text(("control:\n" if ctl else "")
                                + "".join(f"  {CONTROL_KEYS[k]}: {'null' if v is None else v}\n"
                                          for k, v in ctl.items() if k in CONTROL_KEYS)
                                + ("  gains:\n" if any(k not in CONTROL_KEYS for k in ctl) else "")
                                + "".join(f"    {k}: {v}\n" for k, v in ctl.items() if k not in CONTROL_KEYS)
                                + ("node:\n" if node else "") + "".join(f"  {k}: {v}\n" for k, v in node.items()))
    cfg = load_config(cfg_path)
    cfg = replace(cfg, node=replace(cfg.node, pose=pose))
    if not failsafe:  # the gains as they are, not as the node's oscillation failsafe backs them off
        cfg = replace(cfg, node=replace(cfg.node, oscillation_tilt_rms_deg=0.0))
    tag = f"{case}-{controller}{'-' + gains if gains else ''}-s{seed}{'' if failsafe else '-nofs'}"
    log_path = out / f"{tag}.csv"
    t0 = time.perf_counter()
    r = lockstep(cfg, Mission(), log_path, controller, quiet=True, scenario=sc)
    wall = time.perf_counter() - t0
    row = {"case": case, "controller": controller + (f" {gains}" if gains else ""), "seed": seed,
           "exit": r.exit_code, "state": r.state,
           "rms_given_m": r.rms_error_m, "rms_truth_m": r.truth_rms_error_m,
           "backoffs": getattr(r, "oscillation", {}).get("backoffs", 0),  # the node's oscillation failsafe
           "overruns": r.loop.get("overruns"), "ticks": r.loop.get("ticks"), "wall_s": wall}
    row.update(log_metrics(log_path))
    row["speed_x"] = row["sim_s"] / wall
    cli = f"clover-stsmc fly --sitl --speed max {flags} --controller {controller}".replace("  ", " ")
    if cfg_path is not None:
        cli += f" --config {cfg_path}"
    if not failsafe:
        cli += "  (config node: {oscillation_tilt_rms_deg: 0})"
    row["cli"] = cli + f" --log {log_path}"
    return row


def fly_px4(case: str, seed: int, estimator: str = "px4-sih") -> dict:
    """PX4's own position controller on the same case (scripts/fly_px4_own.py): the shared real
    flights' `px4-*` rows, its tilt PX4's attitude (it sends no attitude setpoint to take it from)."""
    import fly_px4_own

    sc, _, flags = case_spec(case, estimator)
    t0 = time.perf_counter()
    r = fly_px4_own.fly(sc, Mission(), seed)
    wall = time.perf_counter() - t0
    nan = math.nan
    return {"case": case_name(case, estimator), "controller": "px4", "seed": seed, "exit": 0, "state": "DONE",
            "rms_given_m": r["rms_given_m"], "rms_fitted_m": r["rms_fitted_m"], "rms_truth_m": r["rms_truth_m"],
            "tilt_sp_p95_deg": r["tilt_p95_deg"], "u_tv_per_s": nan, "peak_hz": nan, "peak_ratio": nan,
            "line_hz": nan, "line_ratio": nan, "est_px4_median_m": nan, "est_px4_p95_m": nan, "backoffs": 0,
            "overruns": 0, "ticks": 0, "wall_s": wall, "sim_s": nan, "speed_x": nan,
            "cli": f"python scripts/fly_px4_own.py --estimator {estimator} --seeds {seed}"}


def cm(x):
    return "-" if x is None or not math.isfinite(x) else f"{100 * x:.1f}"


def print_table(rows):
    print("| case | controller | seed | RMS given (cm) | fitted (cm) | RMS truth (cm) | tilt-sp p95 (deg) "
          "| u TV (m/s^2/s) | u peak 0.5-3 Hz (Hz, x median) | line (Hz, x neighbours) "
          "| est - PX4 median / p95 (cm) | back-offs | overruns | lockstep speed |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['case']} | {r['controller']} | {r['seed']} | {cm(r['rms_given_m'])} | {cm(r['rms_fitted_m'])} "
              f"| {cm(r['rms_truth_m'])} | {r['tilt_sp_p95_deg']:.1f} | {r['u_tv_per_s']:.1f} "
              f"| {r['peak_hz']:.2f}, {r['peak_ratio']:.1f}x | {r['line_hz']:.2f}, {r['line_ratio']:.1f}x "
              f"| {cm(r['est_px4_median_m'])} / {cm(r['est_px4_p95_m'])} "
              f"| {r['backoffs']} | {r['overruns']}/{r['ticks']} | {r['speed_x']:.1f}x |")


def mean(rows, case, ctrl, key):
    v = [r[key] for r in rows if r["case"] == case and r["controller"] == ctrl and r[key] is not None]
    return float(np.mean(v)) if v else math.nan


def check(rows, sets):
    """The law's targets against the PID (tilt, the 0.5-3 Hz line, RMS), on the seed-mean figures."""
    lines = []

    def verdict(ok):
        return "met" if ok else "NOT met"
    for g in sets:
        st = f"stsmc {g}"
        for dc in sorted({r["case"] for r in rows if r["case"].startswith("dirty")}):
            tp, tq = mean(rows, dc, st, "tilt_sp_p95_deg"), mean(rows, dc, "pid", "tilt_sp_p95_deg")
            pk = max((r["line_ratio"] for r in rows if r["case"] == dc and r["controller"] == st), default=math.nan)
            rp, rq = mean(rows, dc, st, "rms_fitted_m"), mean(rows, dc, "pid", "rms_fitted_m")
            rx = mean(rows, dc, "px4", "rms_fitted_m")
            ed = max((r["est_px4_median_m"] for r in rows if r["case"] == dc and r["controller"] == st),
                     default=math.nan)
            lines += [f"{dc} {g}: tilt p95 {tp:.1f} / PID {tq:.1f} = {tp / tq:.2f}x (<= 1.3x): {verdict(tp <= 1.3 * tq)}",
                      f"{dc} {g}: strongest 0.5-3 Hz line {pk:.1f}x its neighbourhood, worst seed (<= 3x): "
                      f"{verdict(pk <= 3)}",
                      f"{dc} {g}: fitted RMS on the estimate {cm(rp)} / PID {cm(rq)} cm = {rp / rq:.2f}x (<= 0.5x): "
                      f"{verdict(rp <= 0.5 * rq)}",
                      f"{dc} {g}: the node's estimate from PX4's position, median {cm(ed)} cm, worst seed "
                      f"(reported position: see api.py)"]
            if math.isfinite(rx):
                tx = mean(rows, dc, "px4", "tilt_sp_p95_deg")
                lines += [f"{dc} {g}: fitted RMS on the estimate {cm(rp)} / PX4's own {cm(rx)} cm = {rp / rx:.2f}x "
                          f"(<= 0.5x): {verdict(rp <= 0.5 * rx)}",
                          f"{dc} {g}: tilt p95 (the node's setpoint) {tp:.1f} / PX4's own (its attitude) {tx:.1f} "
                          f"= {tp / tx:.2f}x"]
        if any(r["case"] == "paper" for r in rows):
            rp, rq = mean(rows, "paper", st, "rms_given_m"), mean(rows, "paper", "pid", "rms_given_m")
            lines.append(f"paper {g}: RMS given {cm(rp)} / PID {cm(rq)} cm = {rp / rq:.2f}x (<= 0.2x): "
                         f"{verdict(rp <= 0.2 * rq)}")
        if any(r["case"] == "wind" for r in rows):
            rp = mean(rows, "wind", st, "rms_given_m")
            tp, tq = mean(rows, "wind", st, "tilt_sp_p95_deg"), mean(rows, "wind", "pid", "tilt_sp_p95_deg")
            lines += [f"wind {g}: RMS given {cm(rp)} cm (<= 5.5): {verdict(rp <= 0.055)}",
                      f"wind {g}: tilt p95 {tp:.1f} / PID {tq:.1f} = {tp / tq:.2f}x (<= 1.13x): {verdict(tp <= 1.13 * tq)}"]
        if any(r["case"] == "clean" for r in rows):
            rp = mean(rows, "clean", st, "rms_given_m")
            lines.append(f"clean {g}: RMS given {cm(rp)} cm (<= 1.2 x 2.1 = 2.52): {verdict(rp <= 0.0252)}")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--cases", default="dirty,paper,wind,clean", help=f"comma-separated: {', '.join(CASES)}")
    ap.add_argument("--gains", default="L2,shipped", help=f"comma-separated: {', '.join(GAIN_SETS)}")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=JSON",
                    help='a gain set of your own, e.g. b0-e30=\'{"vblend": 0, "epsest": [0.03, 0.03, 0]}\' '
                         f"(keys: {', '.join([*CONTROL_KEYS, *NODE_KEYS])}, or control.gains' own); then --gains NAME")
    ap.add_argument("--estimator", default="px4-sih",
                    help=f"comma-separated: the simulated EKF2 the dirty and paper cases fly on ({', '.join(ESTIMATORS)})")
    ap.add_argument("--controllers", default="stsmc,pid",
                    help="comma-separated: stsmc (each --gains set), pid, px4 (PX4's own position controller on "
                         "SET_POSITION_TARGET_LOCAL_NED, the dirty and paper cases: scripts/fly_px4_own.py)")
    ap.add_argument("--out", type=Path, default=None, help="logs and gain YAMLs (default: a temporary folder)")
    ap.add_argument("--json", type=Path, default=None, help="write every flight's row here")
    ap.add_argument("--no-failsafe", action="store_true",
                    help="turn the node's oscillation failsafe off (node: oscillation_tilt_rms_deg: 0), to "
                         "measure the gains themselves rather than their backed-off values")
    args = ap.parse_args(argv)
    import json
    for item in args.set:
        name, _, js = item.partition("=")
        GAIN_SETS[name] = json.loads(js)
    cases = args.cases.split(",")
    sets = args.gains.split(",")
    ests = args.estimator.split(",")
    ctrls = args.controllers.split(",")
    bad = ([c for c in cases if c not in CASES] + [g for g in sets if g not in GAIN_SETS]
           + [e for e in ests if e not in ESTIMATORS] + [c for c in ctrls if c not in ("stsmc", "pid", "px4")])
    if bad:
        print(f"compare_controllers: unknown case or gain set {bad[0]!r}; cases: {', '.join(CASES)}; "
              f"gain sets: {', '.join(GAIN_SETS)}", file=sys.stderr)
        return 2
    out = args.out or Path(tempfile.mkdtemp(prefix="compare-controllers-"))
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    flights = [(case, est) for case in cases for est in (ests if case in ("dirty", "paper") else ["px4-sih"])]
    for case, est in flights:
        for seed in args.seeds:
            for ctrl, g in ([("stsmc", g) for g in sets] if "stsmc" in ctrls else []) + (
                    [("pid", None)] if "pid" in ctrls else []):
                r = fly_one(case, ctrl, g, seed, out, failsafe=not args.no_failsafe, estimator=est)
                rows.append(r)
                print(f"# {r['cli']}   ({r['state']}, {r['wall_s']:.0f} s)", flush=True)
            if "px4" in ctrls and case in ("dirty", "paper"):
                r = fly_px4(case, seed, est)
                rows.append(r)
                print(f"# {r['cli']}   ({r['state']}, {r['wall_s']:.0f} s)", flush=True)
    if args.json is not None:
        import json
        args.json.write_text(json.dumps(rows, indent=1))
    print()
    print_table(rows)
    print()
    for line in check(rows, sets):
        print(line)
    if "wind" in cases:
        print("\nwind.yaml for the CLI:\n  estimator: truth\n  disturbance: {wind_ned_mps: [2, 1, 0], gust_std_mps: [1, 1, 0.5]}")
    return 0 if all(r["exit"] == 0 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
