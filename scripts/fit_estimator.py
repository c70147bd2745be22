"""The simulated PX4's estimate (sitl/estimator.py) against real PX4 v1.15.4 SIH flights: the
statistics of LOCAL_POSITION_NED minus the truth, real and simulated, per axis and estimator.

    python scripts/fit_estimator.py [--flights /work/shared/px4-sih-flights] [--seeds 32] [--markdown]

The real flights are the CSVs of px4-sih-flights (a client's LOCAL_POSITION_NED at about 50 Hz with
the simulator's truth on the same row): the `gps` flights are EKF2 on GPS, baro and mag (our
`px4-sih`), the `ev` flights EKF2 on an external-vision position (our `vision`). Airborne is the
flights' README's: armed and the estimate more than 1 m above the estimate at arming. Derivatives are
a local quadratic fit over 1 s (the README's), taken on the whole flight and then masked.

The simulated stream is the model driven with each real flight's own truth (so the helix's speed
and the model's delay act as in the flight), stepped at 250 Hz, published at the real rows' times,
and masked by the same rows: each statistic is then measured the same way, over windows of the
same length (a 40 s window sees less of a slow error than its full std). Mean over --seeds.

Statistics per axis: position error std and its 1/e correlation time; velocity error RMS, its
part below 0.5 Hz, its correlation time and its correlation with the position error;
d(position)/dt error RMS; velocity - d(position)/dt RMS; the drift of position - integral of
velocity (least-squares slope over each contiguous airborne stretch, RMS over them); and band RMS
(square root of a Welch PSD's integral, 10 s Hann segments) of the position and the velocity error
in 0.1-0.5, 0.5-2, 2-5 and 5-25 Hz.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

FLIGHTS_DIR = Path("/work/shared/px4-sih-flights")
FLIGHTS = {"px4-sih": ("px4-gps", "node-gps"), "vision": ("px4-ev", "node-ev")}
DT_PHYSICS = 1 / 250
DDT_WINDOW_S = 1.0
LOW_HZ = 0.5
BANDS_HZ = ((0.1, 0.5), (0.5, 2.0), (2.0, 5.0), (5.0, 25.0))
FS_HZ = 50.0
SEGMENT_S = 10.24
MIN_STRETCH_S = 5.0  # a drift slope over less is noise


@dataclass
class Flight:
    name: str
    t: np.ndarray      # (k,) s, every row with a truth
    pos: np.ndarray    # (k, 3) LOCAL_POSITION_NED
    vel: np.ndarray
    truth: np.ndarray  # (k, 3) the simulator's position
    air: np.ndarray    # (k,) bool


def load_flight(path: Path, time_column: str = "t") -> Flight:
    """A shared flight's CSV, rows with a truth; `time_column` t (the recorder's) or t_boot (PX4's)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))

    def col(k):
        return np.array([float(r[k]) if r[k] not in ("", "nan") else np.nan for r in rows])
    t = col(time_column)
    pos = np.stack([col("x"), col("y"), col("z")], 1)
    vel = np.stack([col("vx"), col("vy"), col("vz")], 1)
    truth = np.stack([col("tx"), col("ty"), col("tz")], 1)
    armed = col("armed") > 0
    ok = ~np.isnan(truth).any(1) & ~np.isnan(pos).any(1) & np.isfinite(t)
    t, pos, vel, truth, armed = t[ok], pos[ok], vel[ok], truth[ok], armed[ok]
    z_takeoff = pos[np.flatnonzero(armed)[0], 2]
    air = armed & (z_takeoff - pos[:, 2] > 1.0)
    return Flight(path.stem, t, pos, vel, truth, air)


def ddt(t, x, window_s: float = DDT_WINDOW_S):
    """Slope of a least-squares quadratic over t +- window/2 at each sample; x (k, ...) or (k,).
    Irregular t is fine: sums of powers of the centred time over each window, from cumulative sums."""
    t = np.asarray(t, float)
    x = np.asarray(x, float)
    k = len(t)
    lo = np.searchsorted(t, t - window_s / 2, "left")
    hi = np.searchsorted(t, t + window_s / 2, "right")
    tc = t - t[k // 2]  # keeps the powers small
    xs = x.reshape(k, -1)

    def wsum(v):
        c = np.concatenate([np.zeros((1,) + v.shape[1:]), np.cumsum(v, axis=0)])
        return c[hi] - c[lo]
    T = [wsum(tc ** j) for j in range(5)]                       # raw moments, (k,)
    X = [wsum(xs * (tc ** j)[:, None]) for j in range(3)]       # (k, m)
    a = tc  # centre each fit on its own sample: moments of (tc - a)
    M = np.empty((k, 5))
    M[:, 0] = T[0]
    M[:, 1] = T[1] - a * T[0]
    M[:, 2] = T[2] - 2 * a * T[1] + a ** 2 * T[0]
    M[:, 3] = T[3] - 3 * a * T[2] + 3 * a ** 2 * T[1] - a ** 3 * T[0]
    M[:, 4] = T[4] - 4 * a * T[3] + 6 * a ** 2 * T[2] - 4 * a ** 3 * T[1] + a ** 4 * T[0]
    B0 = X[0]
    B1 = X[1] - a[:, None] * X[0]
    B2 = X[2] - 2 * a[:, None] * X[1] + (a ** 2)[:, None] * X[0]
    A = np.stack([np.stack([M[:, 0], M[:, 1], M[:, 2]], -1), np.stack([M[:, 1], M[:, 2], M[:, 3]], -1),
                  np.stack([M[:, 2], M[:, 3], M[:, 4]], -1)], -2)
    B = np.stack([B0, B1, B2], -2)
    coef = np.linalg.solve(A, B)
    return coef[:, 1, :].reshape(x.shape)


def _stretches(mask):
    """(start, stop) index pairs of the True runs."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def correlation_time_s(x, dt):
    """Lag where the (biased) autocorrelation of x - mean first falls below 1/e."""
    x = x - x.mean()
    f = np.fft.rfft(x, 2 * len(x))
    ac = np.fft.irfft(f * np.conj(f))[:len(x)]
    below = ac / ac[0] < math.exp(-1)
    return float(np.argmax(below) * dt) if below.any() else float(len(x) * dt)


def _uniform(t, x, stretches):
    """Each stretch resampled at FS_HZ (PSDs and low-pass want a uniform grid)."""
    out = []
    for a, b in stretches:
        if t[b - 1] - t[a] < MIN_STRETCH_S:
            continue
        tu = np.arange(t[a], t[b - 1], 1 / FS_HZ)
        out.append(np.stack([np.interp(tu, t[a:b], x[a:b, i]) for i in range(x.shape[1])], 1))
    return out


def _welch_band_rms(pieces, bands=BANDS_HZ):
    """Square root of a Welch PSD (Hann, 50 % overlap, mean removed per segment) integrated over each
    band, per axis; segments pooled over the stretches."""
    n = int(round(SEGMENT_S * FS_HZ))
    w = np.hanning(n)
    psd, count = 0.0, 0
    for x in pieces:
        for s in range(0, len(x) - n + 1, n // 2):
            seg = x[s:s + n] - x[s:s + n].mean(0)
            f = np.fft.rfft(seg * w[:, None], axis=0)
            psd = psd + np.abs(f) ** 2
            count += 1
    if count == 0:
        return np.full((len(bands), 3), np.nan)
    psd = 2 * psd / count / (FS_HZ * (w ** 2).sum())  # one-sided, units^2/Hz
    freqs = np.fft.rfftfreq(n, 1 / FS_HZ)
    df = freqs[1]
    return np.array([np.sqrt(psd[(freqs >= lo) & (freqs < hi)].sum(0) * df) for lo, hi in bands])


def _lowpass_rms(pieces, hz=LOW_HZ):
    """RMS (mean kept) of the part below hz: a brick-wall FFT low-pass per stretch."""
    acc, n = 0.0, 0
    for x in pieces:
        f = np.fft.rfft(x, axis=0)
        f[np.fft.rfftfreq(len(x), 1 / FS_HZ) > hz] = 0
        y = np.fft.irfft(f, len(x), axis=0)
        acc = acc + (y ** 2).sum(0)
        n += len(x)
    return np.sqrt(acc / n)


def statistics(t, pos, vel, truth, air) -> dict:
    """Per-axis (3,) figures of one published stream against its truth, over the airborne rows."""
    tv = ddt(t, truth)
    dp = ddt(t, pos)
    ep, ev = pos - truth, vel - tv
    st = [(a, b) for a, b in _stretches(air)]

    def rms(x):
        return np.sqrt((x[air] ** 2).mean(0))
    dt = float(np.median(np.diff(t)))
    longest = max(st, key=lambda ab: ab[1] - ab[0])
    drifts, weights = [], []
    for a, b in st:
        if t[b - 1] - t[a] < MIN_STRETCH_S:
            continue
        tt = t[a:b]
        iv = np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (vel[a + 1:b] + vel[a:b - 1]) * np.diff(tt)[:, None], 0)])
        d = pos[a:b] - pos[a] - iv
        drifts.append([np.polyfit(tt - tt[0], d[:, i], 1)[0] for i in range(3)])
        weights.append(tt[-1] - tt[0])
    drifts, weights = np.array(drifts), np.array(weights)
    ep_u, ev_u = _uniform(t, ep, st), _uniform(t, ev, st)
    return {
        "pos_std_m": ep[air].std(0),
        "pos_corr_s": np.array([correlation_time_s(ep[longest[0]:longest[1], i], dt) for i in range(3)]),
        "vel_rms_mps": rms(ev),
        "vel_corr_s": np.array([correlation_time_s(ev[longest[0]:longest[1], i], dt) for i in range(3)]),
        "vel_pos_corr": np.array([np.corrcoef(ep[air, i], ev[air, i])[0, 1] for i in range(3)]),
        "vel_low_rms_mps": _lowpass_rms(ev_u),
        "dpos_rms_mps": rms(dp - tv),
        "vel_minus_dpos_rms_mps": rms(vel - dp),
        "drift_mps": np.sqrt((drifts ** 2 * weights[:, None]).sum(0) / weights.sum()),
        "pos_band_m": _welch_band_rms(ep_u),
        "vel_band_mps": _welch_band_rms(ev_u),
    }


def simulate(cfg, flight: Flight, seeds: int, seed0: int = 0):
    """The model's published stream over the flight's armed span, driven by the flight's own truth,
    published at its rows' times: (pos, vel) each (seeds, k, 3)."""
    from sitl.estimator import Estimator

    t = flight.t
    armed = np.flatnonzero(flight.air)
    a, b = armed[0], armed[-1] + 1
    tt = t[a:b]
    grid = np.arange(tt[0] - 2.0, tt[-1] + DT_PHYSICS, DT_PHYSICS)
    truth_v = ddt(t, flight.truth)
    P = np.stack([np.interp(grid, t, flight.truth[:, i]) for i in range(3)], 1)
    V = np.stack([np.interp(grid, t, truth_v[:, i]) for i in range(3)], 1)
    est = Estimator(cfg, DT_PHYSICS, seed=seed0, n=seeds)
    k_pub = np.searchsorted(grid, tt)
    pos = np.full((seeds, len(t), 3), np.nan)
    vel = np.full((seeds, len(t), 3), np.nan)
    j = 0
    for k in range(len(grid)):
        est.step(grid[k], np.broadcast_to(P[k], (seeds, 3)), np.broadcast_to(V[k], (seeds, 3)))
        while j < len(k_pub) and k_pub[j] == k:
            p, v = est.output()
            pos[:, a + j], vel[:, a + j] = p, v
            j += 1
    return pos, vel


def simulated_statistics(cfg, flight: Flight, seeds: int) -> dict:
    pos, vel = simulate(cfg, flight, seeds)
    sl = slice(np.flatnonzero(flight.air)[0], np.flatnonzero(flight.air)[-1] + 1)
    per = [statistics(flight.t[sl], pos[s, sl], vel[s, sl], flight.truth[sl], flight.air[sl]) for s in range(seeds)]
    return {k: np.mean([p[k] for p in per], axis=0) for k in per[0]}


ROWS = (("pos_std_m", "position − truth, std (m)"), ("pos_corr_s", "its 1/e correlation time (s)"),
        ("vel_rms_mps", "velocity − truth velocity, RMS (m/s)"), ("vel_low_rms_mps", "… below 0.5 Hz (m/s)"),
        ("vel_corr_s", "its 1/e correlation time (s)"),
        ("vel_pos_corr", "its correlation with the position error"),
        ("dpos_rms_mps", "d(position)/dt − truth velocity, RMS (m/s)"),
        ("vel_minus_dpos_rms_mps", "velocity − d(position)/dt, RMS (m/s)"),
        ("drift_mps", "drift of position − ∫velocity (m/s)"))


def _fmt(v, d=3):
    return " / ".join(f"{x:.{d}f}" for x in v)


def table(results, markdown: bool) -> str:
    """results: {model: {"real": [stats per flight], "sim": [stats per flight], "flights": names}}."""
    lines = []
    if markdown:
        lines += ["| estimator | statistic (x / y / z) | real, per flight | simulated, per flight's window | sim / real |",
                  "|---|---|---|---|---|"]
    for model, r in results.items():
        for key, label in ROWS + tuple((f"{k}{i}", f"{lbl} {lo:g}-{hi:g} Hz")
                                       for k, lbl in (("pos_band_m", "position error band RMS (m)"),
                                                      ("vel_band_mps", "velocity error band RMS (m/s)"))
                                       for i, (lo, hi) in enumerate(BANDS_HZ)):
            base, idx = (key[:-1], int(key[-1])) if key[-1].isdigit() else (key, None)
            real = [x[base] if idx is None else x[base][idx] for x in r["real"]]
            sim = [x[base] if idx is None else x[base][idx] for x in r["sim"]]
            d = 1 if base in ("pos_corr_s", "vel_corr_s") else 2 if base == "vel_pos_corr" else 3
            ratio = np.mean(sim, 0) / np.mean(real, 0)
            rs = ", ".join(_fmt(v, d) for v in real)
            ss = ", ".join(_fmt(v, d) for v in sim)
            if markdown:
                lines.append(f"| {model} | {label} | {rs} | {ss} | {_fmt(ratio, 2)} |")
            else:
                lines.append(f"{model:8s} {label:48s} real {rs:40s} sim {ss:40s} x{_fmt(ratio, 2)}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=Path, default=FLIGHTS_DIR)
    ap.add_argument("--seeds", type=int, default=32, help="simulated flights per real one (the mean is shown)")
    ap.add_argument("--markdown", action="store_true")
    ap.add_argument("--models", default=",".join(FLIGHTS))
    args = ap.parse_args(argv)
    from sitl.estimator import MODELS

    results = {}
    for model in args.models.split(","):
        res = {"real": [], "sim": [], "flights": FLIGHTS[model]}
        for name in FLIGHTS[model]:
            fl = load_flight(args.flights / f"{name}.csv")
            res["real"].append(statistics(fl.t, fl.pos, fl.vel, fl.truth, fl.air))
            res["sim"].append(simulated_statistics(MODELS[model], fl, args.seeds))
        results[model] = res
    names = "; ".join(f"{m}: {' and '.join(r['flights'])}" for m, r in results.items())
    print(f"flights: {names}; simulated: mean of {args.seeds} seeds per flight")
    print(table(results, args.markdown))
    return 0


if __name__ == "__main__":
    sys.exit(main())
