"""Oscillation as a first-class metric and a failsafe. Pure, numpy, no I/O.

Offline metrics take series of shape (K,) or (N, K) (N flights, K samples at a fixed step):

* ``tilt_p95_rad``: the 95th percentile of the tilt setpoint from roll and pitch setpoints;
* ``total_variation_per_s``: sum |u[k+1] - u[k]| / duration, per axis (what a chattering u costs);
* ``spectral_peak``: the strongest peak of u in a band (default 0.5-3 Hz), its frequency and its
  ratio to the median spectral level in that band, from a Welch estimate (detrended Hann segments,
  half overlap); a window shorter than one segment is one segment.

The online detector (``detector_step``) is O(1) per tick: the roll and pitch setpoints (or the
horizontal u, any components) are each band-passed (a one-pole high-pass and two one-pole
low-passes), their summed square (the tilt setpoint's power in the band) is kept by an
exponential average over ``window_s`` (no buffer), and a level is raised when that RMS has stayed
above the threshold for ``hold_s``: ok -> back_off (the node lowers its gains) -> hand_over (the
same condition persists ``hand_over_s`` more after the back-off). A helix's slow tilt sits below the
band; white noise of a realistic size sits far under the threshold.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

OK, BACK_OFF, HAND_OVER = 0, 1, 2
LEVELS = ("ok", "back_off", "hand_over")


def tilt_rad(roll_rad, pitch_rad) -> np.ndarray:
    """The tilt of the thrust axis for roll and pitch (ZYX Euler): acos(cos(roll) cos(pitch))."""
    c = np.cos(np.asarray(roll_rad, float)) * np.cos(np.asarray(pitch_rad, float))
    return np.arccos(np.clip(c, -1.0, 1.0))


def tilt_p95_rad(roll_sp_rad, pitch_sp_rad) -> np.ndarray:
    """95th percentile of the tilt setpoint along the last axis."""
    return np.percentile(tilt_rad(roll_sp_rad, pitch_sp_rad), 95, axis=-1)


def total_variation_per_s(u, dt_s: float) -> np.ndarray:
    """sum |du| over the series divided by its duration (units of u per second), along the last axis."""
    u = np.asarray(u, float)
    if u.shape[-1] < 2:
        raise ValueError("total variation needs at least two samples")
    return np.abs(np.diff(u, axis=-1)).sum(axis=-1) / (dt_s * (u.shape[-1] - 1))


def welch_psd(u, dt_s: float, segment_s: float = 10.0):
    """(freq_hz, psd) of u along the last axis: Hann segments of segment_s (or the whole series
    if shorter), half overlap, each detrended linearly. psd has shape (..., F), one-sided."""
    u = np.asarray(u, float)
    K = u.shape[-1]
    if K < 8:
        raise ValueError("a spectrum needs at least 8 samples")
    m = min(K, max(8, int(round(segment_s / dt_s))))
    step = max(1, m // 2)
    starts = range(0, K - m + 1, step)
    win = np.hanning(m)
    t = np.arange(m) - (m - 1) / 2.0
    acc = 0.0
    n = 0
    for s0 in starts:
        seg = u[..., s0:s0 + m]
        mean = seg.mean(axis=-1, keepdims=True)
        slope = (seg * t).sum(axis=-1, keepdims=True) / (t * t).sum()
        seg = seg - mean - slope * t
        acc = acc + np.abs(np.fft.rfft(seg * win, axis=-1)) ** 2
        n += 1
    psd = acc / n * (2.0 * dt_s / (win * win).sum())
    return np.fft.rfftfreq(m, dt_s), psd


@dataclass(frozen=True)
class SpectralPeak:
    freq_hz: np.ndarray  # (...,) where the band's strongest line is
    ratio: np.ndarray  # its level over the band's median level
    level: np.ndarray  # its PSD value, (units)^2 / Hz


def spectral_peak(u, dt_s: float, band_hz=(0.5, 3.0), segment_s: float = 10.0) -> SpectralPeak:
    """The strongest spectral line of u in the band, against the band's median level."""
    f, P = welch_psd(u, dt_s, segment_s)
    return _band_peak(f, P, band_hz)


def _band_peak(f, P, band_hz) -> SpectralPeak:
    m = (f >= band_hz[0]) & (f <= band_hz[1])
    if m.sum() < 3:
        raise ValueError(f"the window is too short to resolve {band_hz[0]}-{band_hz[1]} Hz: "
                         f"use at least {3.0 / (band_hz[1] - band_hz[0]):.1f} s of data")
    Pb = P[..., m]
    i = np.argmax(Pb, axis=-1)
    peak = np.take_along_axis(Pb, i[..., None], axis=-1)[..., 0]
    med = np.median(Pb, axis=-1)
    return SpectralPeak(f[m][i], np.where(med > 0, peak / np.maximum(med, 1e-300), np.inf), peak)


def horizontal_peak(u, dt_s: float, band_hz=(0.5, 3.0), segment_s: float = 10.0) -> SpectralPeak:
    """The strongest line in the band of a vector signal u (..., C, K), e.g. the horizontal u
    (..., 2, K): the components' Welch spectra summed, so a cycle in any direction counts once
    (a circular cycle is not split between x and y)."""
    f, P = welch_psd(u, dt_s, segment_s)
    return _band_peak(f, P.sum(axis=-2), band_hz)


def line_ratio(u_xy, dt_s: float, band_hz=(0.5, 3.0), near_hz=(0.15, 0.55), segment_s: float = 10.0) -> tuple:
    """(frequency, ratio) of the strongest line of the horizontal u (2, K) in the band against its own
    neighbourhood: each bin's level (x plus y Welch spectra, as horizontal_peak) over the median of
    the bins near_hz away either side; the largest such ratio in the band. Against the band's median
    (horizontal_peak) the slope of an estimate's slow error at the band's lower edge reads as a
    peak; against its neighbours only a line stands out."""
    f, P = welch_psd(np.asarray(u_xy, float), dt_s, segment_s)
    P = P.sum(axis=0)
    best = (math.nan, math.nan)
    for i in np.nonzero((f >= band_hz[0] - 1e-9) & (f <= band_hz[1] + 1e-9))[0]:
        d = np.abs(f - f[i])
        near = (d >= near_hz[0] - 1e-9) & (d <= near_hz[1] + 1e-9)
        if near.sum() < 2:
            continue
        r = P[i] / max(float(np.median(P[near])), 1e-300)
        if not r <= best[1]:
            best = (float(f[i]), float(r))
    return best


def fitted_helix_rms(t_s, pos_m, ref_t_s, ref_m, max_shift_s: float = 2.0) -> float:
    """3-D RMS of pos (K, 3) at t_s against the reference (ref_t_s, ref_m (R, 3)) shifted in time by
    t0 and in space by a constant c, both chosen to minimize it (c is the mean residual for each t0;
    t0 by a grid then golden-section search within +-max_shift_s): where a client anchored its helix
    and when it started it do not count, as in the shared real flights' figures. Rows whose shifted
    time falls outside the reference are left out."""
    t_s, pos_m, ref_t_s, ref_m = (np.asarray(a, float) for a in (t_s, pos_m, ref_t_s, ref_m))

    def cost(t0):
        tt = t_s - t0
        ok = (tt >= ref_t_s[0]) & (tt <= ref_t_s[-1])
        if ok.sum() < 10:
            return math.inf
        r = np.stack([np.interp(tt[ok], ref_t_s, ref_m[:, j]) for j in range(3)], axis=1)
        d = pos_m[ok] - r
        d -= d.mean(axis=0)
        return float(np.sqrt((d * d).sum(axis=1).mean()))
    grid = np.linspace(-max_shift_s, max_shift_s, 81)
    c = [cost(g) for g in grid]
    k = int(np.argmin(c))
    a, b = grid[max(0, k - 1)], grid[min(len(grid) - 1, k + 1)]
    g = (math.sqrt(5) - 1) / 2
    x1, x2 = b - g * (b - a), a + g * (b - a)
    f1, f2 = cost(x1), cost(x2)
    for _ in range(40):
        if f1 < f2:
            b, x2, f2 = x2, x1, f1
            x1 = b - g * (b - a)
            f1 = cost(x1)
        else:
            a, x1, f1 = x1, x2, f2
            x2 = a + g * (b - a)
            f2 = cost(x2)
    return min(f1, f2, c[k])


def band_rms(u, dt_s: float = 0.01, band_hz=(0.5, 3.0)):
    """RMS of u's (..., K) content in the band (one periodogram over the whole window, mean
    removed): the amplitude the describing-function design predicts (control/design.py)."""
    u = u - u.mean(axis=-1, keepdims=True)
    f = np.fft.rfftfreq(u.shape[-1], dt_s)
    U = np.fft.rfft(u, axis=-1)
    m = (f >= band_hz[0]) & (f <= band_hz[1])
    return np.sqrt(2 * (np.abs(U[..., m]) ** 2).sum(-1)) / u.shape[-1]


METRIC_KEYS = ("tilt_sp_p95_deg", "u_tv_per_s", "peak_hz", "peak_ratio")


def summary(roll_sp_rad, pitch_sp_rad, u_xy_mps2, dt_s: float, band_hz=(0.5, 3.0)) -> dict:
    """What every summary reports, for N flights at once: roll and pitch setpoints (..., K), the
    horizontal u (..., 2, K) at step dt_s. tilt_sp_p95_deg (degrees: the user's edge), u_tv_per_s
    (x plus y, m/s^2 per s), peak_hz and peak_ratio (horizontal_peak). Arrays of shape (...,);
    a window too short for the band gives a NaN peak, not an error (a flight cut short)."""
    u = np.asarray(u_xy_mps2, float)
    if u.shape[-1] == 0:  # nothing scored (a flight shorter than the scoring's start)
        return {key: np.full(u.shape[:-2], np.nan) for key in METRIC_KEYS}
    out = {"tilt_sp_p95_deg": np.degrees(tilt_p95_rad(roll_sp_rad, pitch_sp_rad)),
           # One scored sample (a flight cut a tick after the scoring's start) has no variation.
           "u_tv_per_s": (total_variation_per_s(u, dt_s).sum(axis=-1) if u.shape[-1] >= 2
                          else np.full(u.shape[:-2], np.nan))}
    try:
        pk = horizontal_peak(u, dt_s, band_hz)
        out["peak_hz"], out["peak_ratio"] = pk.freq_hz, pk.ratio
    except ValueError:
        nan = np.full(u.shape[:-2], np.nan)
        out["peak_hz"], out["peak_ratio"] = nan, nan.copy()
    return out


# --------------------------------------------------------------------------------- the detector
@dataclass(frozen=True)
class DetectorConfig:
    dt_s: float = 0.01
    band_hz: tuple = (0.5, 3.0)
    window_s: float = 0.5  # time constant of the mean square
    threshold_rad: float = math.radians(7.0)  # band-passed tilt-setpoint RMS that counts as oscillation
    hold_s: float = 2.0  # sustained this long -> back_off
    hand_over_s: float = 3.0  # still sustained this long after the back-off -> hand_over
    release_s: float = 5.0  # below threshold this long after a back-off -> ok again


@dataclass(frozen=True)
class DetectorState:
    """Per vehicle: the band-pass sections (N, C) per component, the mean square, the timers and
    the level (N,)."""

    hp_y: np.ndarray
    hp_x: np.ndarray
    lp1: np.ndarray
    lp2: np.ndarray
    ms: np.ndarray
    above_s: np.ndarray
    below_s: np.ndarray
    level: np.ndarray  # OK, BACK_OFF or HAND_OVER

    @staticmethod
    def zeros(n: int = 1, components: int = 2) -> "DetectorState":
        z, c = np.zeros(n), np.zeros((n, components))
        return DetectorState(c, c, c, c, z, z, z, np.zeros(n, dtype=int))


def _coeffs(cfg: DetectorConfig):
    a_hp = 1.0 / (1.0 + 2 * math.pi * cfg.band_hz[0] * cfg.dt_s)  # one-pole high-pass
    a_lp = 1.0 - math.exp(-2 * math.pi * cfg.band_hz[1] * cfg.dt_s)  # one-pole low-pass, used twice
    a_ms = 1.0 - math.exp(-cfg.dt_s / cfg.window_s)
    return a_hp, a_lp, a_ms


def detector_step(st: DetectorState, tilt_sp_rad, cfg: DetectorConfig = DetectorConfig()) -> DetectorState:
    """One tick: feed the setpoint's tilt components (N, C), e.g. (roll, pitch), and get the new
    state; st.level says what to do. The magnitude alone would fold a cycle to twice its frequency
    and hide most of its power in the mean.

    A hand_over is latched (the node has left OFFBOARD); a back_off returns to ok after release_s
    below the threshold."""
    x = np.asarray(tilt_sp_rad, float).reshape(st.hp_x.shape)
    a_hp, a_lp, a_ms = _coeffs(cfg)
    hp = a_hp * (st.hp_y + x - st.hp_x)  # removes the slow tilt a trajectory needs
    lp1 = st.lp1 + a_lp * (hp - st.lp1)
    lp2 = st.lp2 + a_lp * (lp1 - st.lp2)
    ms = st.ms + a_ms * ((lp2 * lp2).sum(axis=1) - st.ms)
    high = ms > cfg.threshold_rad ** 2
    above = np.where(high, st.above_s + cfg.dt_s, 0.0)
    below = np.where(high, 0.0, st.below_s + cfg.dt_s)
    level = st.level.copy()
    level = np.where((level == OK) & (above >= cfg.hold_s), BACK_OFF, level)
    escalate = (st.level == BACK_OFF) & (above >= cfg.hold_s + cfg.hand_over_s)
    level = np.where(escalate, HAND_OVER, level)
    level = np.where((level == BACK_OFF) & (below >= cfg.release_s), OK, level)
    return DetectorState(hp, x, lp1, lp2, ms, above, below, level)


def detector_run(tilt_sp_rad, cfg: DetectorConfig = DetectorConfig()):
    """The detector over whole series (N, K, C) (or (K, C), or (K,) for one component): levels and
    the band RMS, (N, K) each."""
    x = np.asarray(tilt_sp_rad, float)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim == 2:
        x = x[None]
    st = DetectorState.zeros(x.shape[0], x.shape[2])
    levels = np.empty(x.shape[:2], dtype=int)
    rms = np.empty(x.shape[:2])
    for k in range(x.shape[1]):
        st = detector_step(st, x[:, k], cfg)
        levels[:, k] = st.level
        rms[:, k] = np.sqrt(st.ms)
    return levels, rms


# ------------------------------------------------------------------ one vehicle, on the hot path
class OneState(NamedTuple):
    """detector_step's state for one vehicle as Python floats (tuples over the components): the
    node's 100 Hz loop steps it in ~5 us where the array form costs ~90 us at N = 1."""

    hp_y: tuple
    hp_x: tuple
    lp1: tuple
    lp2: tuple
    ms: float
    above_s: float
    below_s: float
    level: int

    @staticmethod
    def zeros(components: int = 2) -> "OneState":
        z = (0.0,) * components
        return OneState(z, z, z, z, 0.0, 0.0, 0.0, OK)


def detector_coeffs(cfg: DetectorConfig) -> tuple:
    """The filters' coefficients, computed once per configuration (detector_step_one takes them)."""
    return _coeffs(cfg)


def detector_step_one(st: OneState, x: tuple, cfg: DetectorConfig, coeffs: tuple) -> OneState:
    """detector_step for one vehicle, the same arithmetic on floats (tests check they agree)."""
    a_hp, a_lp, a_ms = coeffs
    hp = tuple(a_hp * (y + xi - xp) for y, xi, xp in zip(st.hp_y, x, st.hp_x))
    lp1 = tuple(a + a_lp * (h - a) for a, h in zip(st.lp1, hp))
    lp2 = tuple(b + a_lp * (a - b) for b, a in zip(st.lp2, lp1))
    ms = st.ms + a_ms * (sum(v * v for v in lp2) - st.ms)
    high = ms > cfg.threshold_rad ** 2
    above = st.above_s + cfg.dt_s if high else 0.0
    below = 0.0 if high else st.below_s + cfg.dt_s
    level = st.level
    if level == OK and above >= cfg.hold_s:
        level = BACK_OFF
    if st.level == BACK_OFF and above >= cfg.hold_s + cfg.hand_over_s:
        level = HAND_OVER
    if level == BACK_OFF and below >= cfg.release_s:
        level = OK
    return OneState(hp, tuple(x), lp1, lp2, ms, above, below, level)
