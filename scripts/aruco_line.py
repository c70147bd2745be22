"""The camera-pose dry run's 1.6 Hz line (docs/notes/control-lag.md, "Drag and the camera's 1.6 Hz line"):
lockstep flights of the Quick start's case (sih airframe, vision estimate, --pose aruco, the paper's
disturbance), with variants: a name from VARIANTS or a JSON object {"name", "pose", "node", "control",
"cam"} (node/control: config fields; cam: the simulated camera's, a diagnosis of the simulator only).

    python scripts/aruco_line.py --seeds 0 1 2 --variant base --variant '{"name": "drag1", "control": {"drag_per_s": [1, 1, 0]}}'
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from compare_controllers import log_metrics  # noqa: E402

from clover_stsmc.config import load_config  # noqa: E402
from clover_stsmc.node.mission import Mission  # noqa: E402
from clover_stsmc.node.run import lockstep  # noqa: E402
from sitl.disturbances import DisturbanceConfig  # noqa: E402
from sitl.estimator import MODELS  # noqa: E402
from sitl.scenario import Scenario  # noqa: E402


def scenario(seed, airframe="sih", paper=True, cam=None):
    sc = Scenario(airframe=airframe, estimator=MODELS["vision"],
                  disturbance=DisturbanceConfig.paper() if paper else DisturbanceConfig(), seed=seed)
    if cam:
        sc = replace(sc, camera=replace(sc.camera, **cam))
    return sc


def fly(seed, out: Path, tag: str, pose="aruco", cam=None, node=None, control=None, airframe="sih", paper=True,
        cfg_yaml=None, failsafe=True):
    cfg = load_config(cfg_yaml)
    nkw = dict(pose=pose)
    nkw.update(node or {})
    if not failsafe:
        nkw["oscillation_tilt_rms_deg"] = 0.0
    cfg = replace(cfg, node=replace(cfg.node, **nkw))
    if control:
        control = {k: (tuple(v) if isinstance(v, list) else v) for k, v in control.items()}
        cfg = replace(cfg, control=replace(cfg.control, **control))
    log_path = out / f"{tag}-s{seed}.csv"
    t0 = time.perf_counter()
    r = lockstep(cfg, Mission(), log_path, None, quiet=True, scenario=scenario(seed, airframe, paper, cam))
    row = {"tag": tag, "seed": seed, "state": r.state, "rms_given_cm": 100 * r.rms_error_m,
           "rms_truth_cm": 100 * r.truth_rms_error_m, "wall_s": time.perf_counter() - t0,
           "backoffs": r.oscillation.get("backoffs", 0), "overruns": r.loop.get("overruns")}
    row.update(log_metrics(log_path))
    row.update({"node_" + k: v for k, v in r.oscillation.items()})
    return row


VARIANTS = {
    "base": {},
    "fixedL": {"control": {"adaptive_rate_bound_max_mps3": None, "adaptive_sta_rate_bound_max_mps3": None}},
    "cam-lat0": {"cam": {"latency_s": 0.0}},
    "cam-100": {"cam": {"rate_hz": 100.0}},
    "cam-100-lat0": {"cam": {"rate_hz": 100.0, "latency_s": 0.0}},
    "truth50": {"pose": "sitl"},
    "truth40-lat25": {"pose": "sitl", "node": {"sitl_pose_rate_hz": 40.0, "sitl_pose_latency_s": 0.025}},
    "truth40": {"pose": "sitl", "node": {"sitl_pose_rate_hz": 40.0}},
    "truth100": {"pose": "sitl", "node": {"sitl_pose_rate_hz": 100.0}},
    "truth50-lat25": {"pose": "sitl", "node": {"sitl_pose_latency_s": 0.025}},
    "truth40-n2mm": {"pose": "sitl", "node": {"sitl_pose_rate_hz": 40.0, "sitl_pose_noise_m": 0.002}},
}


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--variant", action="append", default=None)
    ap.add_argument("--out", type=Path, default=Path(tempfile.mkdtemp(prefix="aruco-line-")))
    ap.add_argument("--no-failsafe", action="store_true")
    ap.add_argument("--clean", action="store_true", help="clover4 airframe")
    ap.add_argument("--airframe", default=None, help="an airframe name or YAML (diagnosis)")
    ap.add_argument("--no-paper", action="store_true")
    ap.add_argument("--config", default=None)
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for v in a.variant or ["base"]:
        if v.startswith("{"):
            kw = json.loads(v)
            v = kw.pop("name")
        else:
            kw = dict(VARIANTS[v])
        for s in a.seeds:
            r = fly(s, a.out, v + ("-clean" if a.clean else ""), airframe=a.airframe or ("clover4" if a.clean else "sih"),
                    paper=not a.no_paper, cfg_yaml=a.config, failsafe=not a.no_failsafe, **kw)
            rows.append(r)
            print(f"{v:16s} s{s} {r['state']:5s} RMS {r['rms_given_cm']:.2f}/{r['rms_truth_cm']:.2f} cm "
                  f"tilt {r['tilt_sp_p95_deg']:.1f} TV {r['u_tv_per_s']:.1f} line {r['peak_hz']:.2f} Hz "
                  f"{r['peak_ratio']:.1f}x | node {r.get('node_peak_hz', float('nan')):.2f} Hz "
                  f"{r.get('node_peak_ratio', float('nan')):.1f}x tilt {r.get('node_tilt_sp_p95_deg', float('nan')):.1f} "
                  f"bo {r['backoffs']} ovr {r['overruns']} ({r['wall_s']:.0f} s)", flush=True)
        sub = [r for r in rows if r["tag"] == v + ("-clean" if a.clean else "")]
        if len(sub) > 1:
            m = {k: np.mean([r[k] for r in sub]) for k in ("rms_given_cm", "rms_truth_cm", "tilt_sp_p95_deg",
                                                          "u_tv_per_s", "peak_ratio", "node_peak_ratio")}
            print(f"{v:16s} mean  RMS {m['rms_given_cm']:.2f}/{m['rms_truth_cm']:.2f} tilt {m['tilt_sp_p95_deg']:.1f} "
                  f"TV {m['u_tv_per_s']:.1f} line {m['peak_ratio']:.1f}x (node {m['node_peak_ratio']:.1f}x)", flush=True)
    (a.out / "rows.json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
