"""Tables and figures of docs/notes/control-lag.md: describing-function predictions beside the per-axis simulation.

    python scripts/design_report.py [--figures docs/control-lag]

Pure computation (control/design.py) plus printing; about a minute on one core.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
import math
import sys

import numpy as np

from clover_stsmc.control.design import (
    AxisGains, LagModel, NoiseModel, design_gains, loop_w, predict_chatter, predict_cycle, simulate_axis, sta_df,
)
from clover_stsmc.oscillation import band_rms, spectral_peak

G = 9.80665
PX4_LAG = LagModel.second_order_from_step(0.195, 0.09)
NOISES = {
    "clean": NoiseModel(0.0, 0.0, 5.0),
    "white 7 mm": NoiseModel(0.007, 0.0, 5.0),
    "EKF2, GM 1st order (rough)": NoiseModel(),
    "EKF2, GM smooth + 20 ms": NoiseModel(slow_order=2, pose_delay_s=0.02),
}


def sta(C, c1=1.5):
    return AxisGains.from_bound(2.0, c1=c1, k1=1.5 * math.sqrt(C), k2=1.1 * C)


def fly(Cs, lag, noise, dist=(0.0, 0.0), seed=3, c1=1.5, leads=0.0):
    """x and y of the helix for each C: u band RMS per axis (mean), tilt p95, peak, est and true RMS."""
    Cs = np.asarray(Cs, float)
    n = 2 * Cs.size
    CC = np.repeat(Cs, 2)
    g = AxisGains.from_bound(2.0, c1=c1, k1=1.5 * np.sqrt(CC), k2=1.1 * CC,
                             lead_s=np.repeat(np.broadcast_to(np.asarray(leads, float), Cs.shape), 2))
    run = simulate_axis(g, lag, noise, n=n, seed=seed, phase_rad=np.tile([0.0, -math.pi / 2], Cs.size),
                        dist_amp_mps2=np.tile(dist, Cs.size))
    sl = run.settled(5.0)
    u = run.u_cmd_mps2[:, sl].reshape(Cs.size, 2, -1)
    tilt = np.degrees(np.arctan(np.hypot(u[:, 0], u[:, 1]) / G))
    est = np.sqrt((((run.x_est_m - run.ref_m)[:, sl]) ** 2).reshape(Cs.size, 2, -1).sum(1).mean(-1))
    true = np.sqrt((((run.x_m - run.ref_m)[:, sl]) ** 2).reshape(Cs.size, 2, -1).sum(1).mean(-1))
    pk = spectral_peak(u, 0.01)
    return dict(band=band_rms(u).mean(1), std=u.std(-1).mean(1), tilt95=np.percentile(tilt, 95, axis=-1),
                peak=pk.freq_hz.mean(1), ratio=pk.ratio.min(1), est=est, true=true, u=u)


def table_clean():
    print("\n### Clean loop: the STA's own cycle, DF against simulation (default gains, L = 2)\n")
    print("| inner loop | DF f (Hz) | sim f (Hz) | DF u std (m/s²) | sim u std | DF tilt amp (°) |")
    print("|---|---|---|---|---|---|")
    lags = [("1st order, tau 0.20 s", LagModel(0.2)), ("1st order, tau 0.166 s (project sitl)", LagModel(0.166)),
            ("2nd order, t63 0.195 s, 9 % (PX4 SIH)", PX4_LAG),
            ("2nd order + 30 ms delay", LagModel.second_order_from_step(0.225, 0.09, 0.03)),
            ("1st order, tau 0.30 s", LagModel(0.3))]
    g = sta(2.0)
    for name, lag in lags:
        p = predict_cycle(g.k1, g.k2, g.c1, lag)
        r = fly([2.0], lag, NOISES["clean"])
        print(f"| {name} | {p.freq_hz:.2f} | {r['peak'][0]:.2f} | {p.u_amp_mps2 / math.sqrt(2):.2f} | "
              f"{r['std'][0]:.2f} | {p.tilt_amp_deg:.1f} |")


def table_noise(Cs=(2.0, 0.5, 0.2, 0.1)):
    print("\n### With noise: predicted u oscillation (0.5-3 Hz) beside the simulated one, PX4 SIH lag\n")
    print("| noise | C | k1 | k2 | predicted u (m/s²) / peak (Hz) | simulated u band RMS / peak | sim tilt p95 (°) |")
    print("|---|---|---|---|---|---|---|")
    for name, nz in NOISES.items():
        r = fly(Cs, PX4_LAG, nz)
        for i, C in enumerate(Cs):
            p = predict_chatter(sta(C), PX4_LAG, nz)
            print(f"| {name} | {C} | {1.5 * math.sqrt(C):.2f} | {1.1 * C:.2f} | {p.u_std_mps2:.2f} / {p.peak_hz:.2f} | "
                  f"{r['band'][i]:.2f} / {r['peak'][i]:.2f} | {r['tilt95'][i]:.1f} |")


def fly_pid(lag, noise, dist, seed=3):
    run = simulate_axis(sta(2.0), lag, noise, n=2, seed=seed, phase_rad=np.array([0.0, -math.pi / 2]),
                        dist_amp_mps2=np.array(dist), controller="pid")
    sl = run.settled(5.0)
    u = run.u_cmd_mps2[:, sl]
    tilt = np.degrees(np.arctan(np.hypot(u[0], u[1]) / G))
    est = np.sqrt((((run.x_est_m - run.ref_m)[:, sl]) ** 2).sum(0).mean())
    true = np.sqrt((((run.x_m - run.ref_m)[:, sl]) ** 2).sum(0).mean())
    return dict(band=band_rms(u).mean(), tilt95=np.percentile(tilt, 95), est=est, true=true)


def table_tracking(Cs=(2.0, 0.5, 0.27, 0.2)):
    print("\n### Helix, without and with the paper's disturbance (0.6, 0.4) sin t m/s², PX4 SIH lag\n")
    print("| noise | disturbance | controller | u band RMS (m/s²) | tilt p95 (°) | RMS on the estimate (m) "
          "| true RMS (m) |")
    print("|---|---|---|---|---|---|---|")
    for name in ("clean", "EKF2, GM 1st order (rough)", "EKF2, GM smooth + 20 ms"):
        for dist in ((0.0, 0.0), (0.6, 0.4)):
            dl = "paper's" if dist[0] else "none"
            q = fly_pid(PX4_LAG, NOISES[name], dist)
            print(f"| {name} | {dl} | PID (PX4 defaults) | {q['band']:.2f} | {q['tilt95']:.1f} | {q['est']:.3f} "
                  f"| {q['true']:.3f} |")
            r = fly(Cs, PX4_LAG, NOISES[name], dist=dist)
            for i, C in enumerate(Cs):
                print(f"| {name} | {dl} | STSMC C = {C} | {r['band'][i]:.2f} | {r['tilt95'][i]:.1f} "
                      f"| {r['est'][i]:.3f} | {r['true'][i]:.3f} |")


def table_spread():
    print("\n### Over the real world's spread: predicted u oscillation (m/s²), "
          "the paper's law (C = L = 2) against the shipped one (C = 0.5, lead 0.15 s)\n")
    print("| inner loop | noise x1 paper's | x1 shipped | x2 paper's | x2 shipped |")
    print("|---|---|---|---|---|")
    laws = (sta(2.0), replace(sta(0.5), lead_s=0.15))
    for t63 in (0.12, 0.20, 0.30):
        for over in (0.0, 0.15):
            for d in (0.0, 0.06):
                lag = LagModel.second_order_from_step(t63 + d, over, d) if over > 0 else LagModel(t63, d)
                cells = []
                for k in (1.0, 2.0):
                    nz = NoiseModel(0.007 * k, 0.15 * k, 5.0, slow_order=2, pose_delay_s=0.02)
                    cells += [predict_chatter(g, lag, nz).u_std_mps2 for g in laws]
                print(f"| t63 {t63 + d:.2f} s, overshoot {over:.0%}, delay {d * 1000:.0f} ms | "
                      + " | ".join(f"{c:.2f}" for c in cells) + " |")


def table_lead(leads=(0.0, 0.1, 0.15, 0.2)):
    print("\n### The lead: the STA on s + tau s' (control/stsmc.py), DF against simulation, clean and with "
          "the smooth EKF2 noise\n")
    print("| inner loop | C | lead (s) | DF f (Hz) | DF u std | sim u band RMS / peak (Hz) | "
          "noisy: predicted u | simulated u band RMS |")
    print("|---|---|---|---|---|---|---|---|")
    smooth = NOISES["EKF2, GM smooth + 20 ms"]
    for name, lag in (("2nd order, t63 0.195 s, 9 % (PX4 SIH)", PX4_LAG),
                      ("2nd order + 30 ms delay", LagModel.second_order_from_step(0.225, 0.09, 0.03)),
                      ("1st order, tau 0.20 s", LagModel(0.2))):
        for C in (2.0, 0.5):
            for lead in leads:
                g = replace(sta(C), lead_s=lead)
                cyc = predict_cycle(g.k1, g.k2, g.c1, lag, lead_s=lead)
                run = simulate_axis(g, lag, NOISES["clean"], seed=3)
                sl = run.settled(5.0)
                u = run.u_cmd_mps2[:, sl]
                pk = spectral_peak(u, 0.01)
                noisy = simulate_axis(g, lag, smooth, seed=3).u_cmd_mps2[:, sl]
                df = (f"{cyc.freq_hz:.2f} | {cyc.u_amp_mps2 / math.sqrt(2):.2f}" if cyc.exists else "none | 0")
                print(f"| {name} | {C:g} | {lead:g} | {df} | {band_rms(u)[0]:.2f} / {pk.freq_hz[0]:.2f} | "
                      f"{predict_chatter(g, lag, smooth).u_std_mps2:.2f} | {band_rms(noisy)[0]:.2f} |")


def table_design():
    print("\n### design_gains (observer L = 2, c1 = 1.5): the largest C under the bound\n")
    print("| noise | bound (m/s²) | C | k1 | k2 | predicted u | feasible |")
    print("|---|---|---|---|---|---|---|")
    for name in ("white 7 mm", "EKF2, GM 1st order (rough)", "EKF2, GM smooth + 20 ms"):
        for bound in (0.35, 0.5):
            d = design_gains(PX4_LAG, NOISES[name], u_std_bound_mps2=bound)
            print(f"| {name} | {bound} | {d.sta_rate_bound_mps3:.3f} | {float(d.gains.k1):.2f} | "
                  f"{float(d.gains.k2):.3f} | {d.prediction.u_std_mps2:.2f} | {d.feasible} |")


def figures(folder: str):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = sta(2.0)
    p = predict_cycle(g.k1, g.k2, g.c1, PX4_LAG)
    w = np.geomspace(1.0, 40.0, 400)
    W = loop_w(w, PX4_LAG, g.c1, 0.015)
    fig, ax = plt.subplots(figsize=(6, 5))
    ax.plot(W.real, W.imag, label="W(jω), PX4 SIH lag, c1 1.5")
    for A in (0.05, 0.15, 0.3, 0.6):
        loc = -1.0 / sta_df(A, w, g.k1, g.k2)
        ax.plot(loc.real, loc.imag, "--", lw=0.8, label=f"-1/N(A={A}, ω)")
    Wc = loop_w(2 * math.pi * p.freq_hz, PX4_LAG, g.c1, 0.015)
    ax.plot(Wc.real, Wc.imag, "ko", label=f"cycle: {p.freq_hz:.2f} Hz, |s| {p.s_amp:.2f}")
    ax.set_xlim(-0.6, 0.1)
    ax.set_ylim(-0.6, 0.1)
    ax.set_xlabel("Re")
    ax.set_ylabel("Im")
    ax.legend(fontsize=7)
    ax.set_title("Harmonic balance W N = -1 (default gains)")
    fig.tight_layout()
    fig.savefig(f"{folder}/harmonic-balance.png", dpi=110)

    r = fly([2.0, 0.5], PX4_LAG, NOISES["EKF2, GM smooth + 20 ms"], dist=(0.6, 0.4), leads=[0.0, 0.15])
    t = np.arange(r["u"].shape[-1]) * 0.01 + 5.0
    fig, axs = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for i, (lab, C) in enumerate((("the paper's law: C = L = 2", 2.0), ("shipped: C = 0.5, lead 0.15 s", 0.5))):
        axs[i].plot(t, r["u"][i, 0], lw=0.7, label="u_x")
        axs[i].plot(t, r["u"][i, 1], lw=0.7, label="u_y")
        axs[i].set_ylabel("u (m/s²)")
        axs[i].set_title(f"{lab}: tilt p95 {r['tilt95'][i]:.1f}°, band RMS {r['band'][i]:.2f} m/s²", fontsize=9)
        axs[i].set_ylim(-8, 8)
    axs[1].set_xlabel("t (s)")
    axs[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(f"{folder}/u-default-vs-designed.png", dpi=110)

    Cs = np.geomspace(0.05, 4.0, 9)
    fig, ax = plt.subplots(figsize=(6, 4))
    for name in ("clean", "EKF2, GM 1st order (rough)", "EKF2, GM smooth + 20 ms"):
        nz = NOISES[name]
        pred = [predict_chatter(sta(C), PX4_LAG, nz).u_std_mps2 for C in Cs]
        sim = fly(Cs, PX4_LAG, nz)["band"]
        line, = ax.plot(Cs, pred, label=f"DF: {name}")
        ax.plot(Cs, sim, "o", color=line.get_color(), ms=4)
    ax.set_xscale("log")
    ax.set_xlabel("STA rate bound C (k1 = 1.5√C, k2 = 1.1C)")
    ax.set_ylabel("u oscillation, 0.5-3 Hz (m/s²)")
    ax.set_title("Predicted (lines) and simulated (dots), PX4 SIH lag", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(f"{folder}/prediction-vs-simulation.png", dpi=110)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--figures", default=None, help="folder for the PNG figures")
    a = ap.parse_args(argv)
    table_clean()
    table_noise(Cs=(2.0, 0.5, 0.27, 0.1))
    table_tracking()
    table_design()
    table_lead()
    table_spread()
    if a.figures:
        figures(a.figures)
    return 0


if __name__ == "__main__":
    sys.exit(main())
