"""What a pose filter would have given the node on the real PX4 v1.15.4 SIH flights, against the truth.

    python scripts/replay_pose_filter.py [--flights DIR] [--ulog]

Each flight's LOCAL_POSITION_NED rows (the shared recorder's CSVs, /work/shared/px4-sih-flights) are
replayed through the pose filters the node can fly on, stepped on PX4's own stamps (t_boot) as
node/pose.py MavlinkPose steps them:

* `position`: PX4's position as published (node.pose_velocity_blend_rad_s 0);
* `blend W`: VelocityBlend at W rad/s (position below W, PX4's velocity integrated above);
* `bias W`: VelocityBiasBlend at W rad/s (the same, with the velocity's bias estimated against the
  position and taken out).

Per flight, airborne rows (armed, more than 1 m above the take-off point: the flights' README), per
axis x / y / z: the filtered pose minus PX4's own position (RMS, m: what the node flies on that is
not PX4's estimate and so shows as error on it), minus the truth (RMS), and the filtered pose's
content in 0.5-3 Hz and 3-25 Hz (band RMS of the pose minus the truth, m: what the observer's
derivatives turn into tilt). The CSV's truth is resolved to about 1.1 cm north and 0.75 cm east (its
lat/lon encoding), so the 3-25 Hz figures have a floor of a few mm that is the truth's, not the
estimate's; compare the filters against each other, not against zero. `--ulog` replays PX4's own
log instead (vehicle_local_position at 100 Hz on its timestamp_sample, against
vehicle_local_position_groundtruth interpolated to it: no such floor; airborne: the estimate more
than 1 m above its first sample).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from clover_stsmc.node.pose import VelocityBiasBlend, VelocityBlend

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fit_estimator import load_flight  # noqa: E402

FLIGHTS = ("px4-gps", "node-gps", "px4-ev", "node-ev")
BANDS_HZ = ((0.5, 3.0), (3.0, 25.0))


def load(path: Path) -> dict:
    """A shared flight's CSV on PX4's own stamps (t_boot), as MavlinkPose steps its filters."""
    fl = load_flight(path, "t_boot")
    return {"t": fl.t, "pos": fl.pos, "vel": fl.vel, "truth": fl.truth, "air": fl.air}


def load_ulog(path: Path) -> dict:
    import lzma

    from pyulog import ULog
    with lzma.open(path) as fh:
        u = ULog(fh, ["vehicle_local_position", "vehicle_local_position_groundtruth"])
    d = {x.name: x.data for x in u.data_list}
    lp, gt = d["vehicle_local_position"], d["vehicle_local_position_groundtruth"]
    t = 1e-6 * lp["timestamp_sample"].astype(float)
    pos = np.stack([lp["x"], lp["y"], lp["z"]], 1).astype(float)
    vel = np.stack([lp["vx"], lp["vy"], lp["vz"]], 1).astype(float)
    tg = 1e-6 * gt["timestamp"].astype(float)
    truth = np.stack([np.interp(t, tg, gt[k].astype(float)) for k in "xyz"], 1)
    # the truth in the estimate's frame: both start at the vehicle's position at boot
    air = (pos[0, 2] - pos[:, 2] > 1.0) & (t > tg[0]) & (t < tg[-1])
    return {"t": t, "pos": pos, "vel": vel, "truth": truth, "air": air}


def run_filter(f, t, pos, vel) -> np.ndarray:
    if f is None:
        return pos.copy()
    f.reset()
    return np.array([f(float(ti), p, v) for ti, p, v in zip(t, pos, vel)])


def band_rms(t, x, air, band) -> np.ndarray:
    """Per axis: x's (K, 3) RMS in the band over the longest airborne stretch, resampled at 50 Hz."""
    d = np.diff(np.concatenate([[0], air.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    k = int(np.argmax(stops - starts))
    s = slice(starts[k], stops[k])
    tu = np.arange(t[s][0], t[s][-1], 0.02)
    xu = np.stack([np.interp(tu, t[s], x[s][:, j]) for j in range(3)], 1)
    xu = xu - xu.mean(0)
    X = np.fft.rfft(xu, axis=0)
    fr = np.fft.rfftfreq(len(tu), 0.02)
    m = (fr >= band[0]) & (fr < band[1])
    return np.sqrt(2 * (np.abs(X[m]) ** 2).sum(0)) / len(tu)


def rms(x):
    return np.sqrt(np.mean(x * x, axis=0))


def filters():
    out = [("position", None)]
    for w in (0.5, 1.0, 2.0):
        out.append((f"blend {w:g}", VelocityBlend(w)))
    for w in (0.5, 1.0, 2.0, 3.0):
        out.append((f"bias {w:g}", VelocityBiasBlend(w)))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=Path, default=Path("/work/shared/px4-sih-flights"))
    ap.add_argument("--ulog", action="store_true", help="replay the ULogs (*.ulg.xz) rather than the CSVs")
    args = ap.parse_args(argv)

    def fmt(v, scale=100.0, d=1):
        return " / ".join(f"{scale * x:.{d}f}" for x in v)
    print("| flight | pose filter | - PX4's position, RMS (cm) | - truth, RMS (cm) | - truth 0.5-3 Hz (mm) "
          "| - truth 3-25 Hz (mm) |")
    print("|---|---|---|---|---|---|")
    for name in FLIGHTS:
        p = args.flights / (f"{name}.ulg.xz" if args.ulog else f"{name}.csv")
        if not p.exists():
            continue
        fl = load_ulog(p) if args.ulog else load(p)
        a = fl["air"]
        for label, f in filters():
            q = run_filter(f, fl["t"], fl["pos"], fl["vel"])
            e_px4, e_true = (q - fl["pos"])[a], (q - fl["truth"])[a]
            b1 = band_rms(fl["t"], q - fl["truth"], a, BANDS_HZ[0])
            b2 = band_rms(fl["t"], q - fl["truth"], a, BANDS_HZ[1])
            print(f"| {name} | {label} | {fmt(rms(e_px4))} | {fmt(rms(e_true))} | {fmt(b1, 1000)} | {fmt(b2, 1000)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
