"""Raising the observer's L (and the STA's C) while the pose is clean and the disturbance moves fast.

Why: one fixed L cannot serve both worlds the node flies in. On an estimate as noisy as PX4's EKF2
(white ~8 mm in the innovations, a wandering slow error) L is what transmits the noise into the
tilt (L 4: tilt p95 14.6 deg against 10.4 at L 2, docs/notes/control-lag.md, "L measured on a clean
pose"); on a clean pose (motion capture, a simulator's truth) in gusty wind, L 2 leaves the
disturbance estimate behind (13 cm RMS on the wind helix: 2, 1, 0 m/s mean, 1, 1, 0.5 m/s gusts;
4.9 cm at L 8 with C 1); and on a clean pose in calm air L 8 is worse
than L 2 (tilt 2.6 -> 6.4 deg on the clean helix: the observer's own discrete chattering).

L is by definition a bound on the disturbance's rate (gains.py). So it is measured, where it can be:

* the pose is clean when the innovations' white part, sqrt(E[(e_k - e_{k-1})^2] / 2) over
  WHITE_TAU_S, is under WHITE_CLEAN_M (PX4's EKF2 publishes 7-8 mm of it, a simulator's truth
  1-2.5 mm); on a noisy pose nothing is measured and L stays the configured one;
* on a clean pose the disturbance estimate's rate (low-passed over RATE_TAU_S) is peak-held with a
  decay over FALL_S, and L is RATE_MARGIN times it, between the configured L and its ceiling
  (a calm clean helix flies as with fixed L: the same RMS and tilt to 0.1; the wind helix,
  gusts of 1 m/s std, holds 3-5 m/s^3: L at its ceiling).

* on a noisy pose the observer's boundary layer eps (sat(e / eps) in its disturbance channel, the
  sign function's width) is sized to the noise: eps = eps_per_white x the white part, never below
  the configured eps. Inside a layer wider than the noise the channel is linear and its gain is the
  layer's, where a sign function dithered by the noise is a linear channel whose gain the noise
  sets (about lambda3 / sigma) and whose output carries it into the tilt. On PX4's EKF2 (white
  8.5-9.3 mm; eps_per_white 1: eps the noise's own std): dirty tilt 9.0 -> 7.0 deg, under the
  paper's disturbance the RMS 9.5 -> 11.6 cm (docs/notes/control-lag.md, "PX4's estimate: its
  velocity, a layer the noise's size, and the vertical axis"). A clean pose keeps its configured
  eps: a fixed 1 cm would take the wind helix from 5.6 to 15.1 cm.

Like Shtessel, Taleb and Plestan's adaptive super-twisting (Automatica 48(5), 2012) the gains rise
fast and fall slowly; unlike it the variable is the quantity L bounds, so there is no threshold on
the sliding variable to choose against the noise. The STA's C follows at the same fraction of its
own ceiling. Per vehicle and axis; pure: state in, state out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._jit import njit

WHITE_CLEAN_M = 3.5e-3  # innovation white part below which the pose counts as clean
WHITE_TAU_S = 2.0  # its averaging time
WHITE_START_M = 10e-3  # where it starts: noisy (the EKF2 figure) until the innovations show otherwise
RATE_TAU_S = 0.5  # the disturbance estimate's rate, low-passed over this
RATE_MARGIN = 3.5  # L wanted = this x the rate seen (Levant's L bounds the rate; the estimate lags it)
FALL_S = 10.0  # the rate held decays over this: a gust's L stays for the next one
EPS_STEP_M = 0.5e-3  # the noise-sized eps in steps of this (a step rewrites the gains, as the level's)
LEVEL_STEPS = 32  # the level in steps of 1/32 (L by 4.4 % at a 4x ceiling): the gains are rewritten
# only when a step is crossed, not at every pose (a campaign's N = 1000 paid 6 % of its tick for it)


@dataclass(frozen=True)
class Ceilings:
    """Per vehicle and axis (N, 3): the configured L and how far L and C may rise over the
    configured ones (ratios >= 1; 1 on an axis: no adaptation there)."""

    L_base: np.ndarray
    L_ratio: np.ndarray
    C_ratio: np.ndarray
    active: bool = False  # anything to adapt (read every tick: kept, not recomputed)
    eps_base: np.ndarray | None = None  # the configured eps (N, 3), the floor of the noise-sized one
    eps_per_white: np.ndarray | None = None  # (N, 3); 0: eps stays the configured one
    eps_estimate_min: np.ndarray | None = None  # (N, 3): the least eps on an estimator's published pose

    @staticmethod
    def make(L_base, L_max, C_base, C_max, n: int = 1, eps_base=0.0, eps_per_white=0.0,
             eps_estimate_min=0.0) -> "Ceilings":
        def per_axis(x):
            return np.ascontiguousarray(np.broadcast_to(np.asarray(x, float), (n, 3)))

        def ratio(hi, lo):
            return per_axis(np.maximum(np.asarray(hi, float) / np.asarray(lo, float), 1.0))
        L = per_axis(L_base)
        Lr, Cr = ratio(L_max, L_base), ratio(C_max, C_base)
        ew, em = per_axis(eps_per_white), per_axis(eps_estimate_min)
        return Ceilings(L, Lr, Cr, bool(np.any(Lr > 1.0) or np.any(Cr > 1.0) or np.any(ew > 0.0) or np.any(em > 0.0)),
                        per_axis(eps_base), ew, em)


@dataclass
class State:
    """Per vehicle and axis (N, 3)."""

    prev_innov_m: np.ndarray
    white_var_m2: np.ndarray
    prev_dist_mps2: np.ndarray
    rate_lp_mps3: np.ndarray  # the disturbance estimate's rate, low-passed
    rate_held_mps3: np.ndarray  # its magnitude, peak-held with a slow decay
    level: np.ndarray  # log(L / L_base) / log(L_max / L_base), in [0, 1]
    last_t_s: np.ndarray  # (N,) time of the last committed measurement (nan: none yet)
    eps_m: np.ndarray = None  # the noise-sized eps wanted (0 on a clean pose), in steps of EPS_STEP_M
    changed: bool = True  # the level moved since the gains were last written (the caller clears it)

    @staticmethod
    def zeros(n: int) -> "State":
        z = np.zeros((n, 3))
        # Pessimistic start: noisy until the innovations have shown otherwise.
        return State(z.copy(), np.full((n, 3), WHITE_START_M ** 2), z.copy(), z.copy(), z.copy(), z.copy(),
                     np.full(n, np.nan), z.copy())


def step(st: State, innov_m, dist_mps2, committed, t_s, flying, ceilings: Ceilings) -> State:
    """Fold the measurements committed now (innovations (N, 3), the disturbance estimate after them
    (N, 3), committed (N,) bool, capture times (N,), flying (N,) bool: on the ground nothing rises)
    into the statistics and the level. In place; returns st."""
    t = np.broadcast_to(np.asarray(t_s, float), committed.shape)
    if _step(st.prev_innov_m, st.white_var_m2, st.prev_dist_mps2, st.rate_lp_mps3, st.rate_held_mps3, st.level,
             st.last_t_s, np.ascontiguousarray(innov_m), np.ascontiguousarray(dist_mps2), committed,
             np.ascontiguousarray(t), np.ascontiguousarray(flying), ceilings.L_base, ceilings.L_ratio,
             st.eps_m, ceilings.eps_per_white):
        st.changed = True
    return st


def step_after_measure(st: State, prior, drag_per_s, gate_innov_m, raw_offset_m, committed, t_s, frozen,
                       ceilings: Ceilings) -> State:
    """`step` as the flight core calls it after committing measurements, in one compiled call: the
    innovations are gate_innov_m (+ raw_offset_m, or None), the disturbance the whole one the law
    cancels, prior[2] - drag_per_s x prior[1], flying = not frozen. The same arithmetic as step on
    those arrays (the same bits); one call instead of six small numpy ones, each of which costs
    10-25 us on a core whose caches the 10 ms between ticks emptied."""
    has_offset = raw_offset_m is not None
    if _step_after_measure(st.prev_innov_m, st.white_var_m2, st.prev_dist_mps2, st.rate_lp_mps3, st.rate_held_mps3,
                           st.level, st.last_t_s, prior, drag_per_s, gate_innov_m,
                           raw_offset_m if has_offset else gate_innov_m, has_offset, committed, t_s, frozen,
                           ceilings.L_base, ceilings.L_ratio, st.eps_m, ceilings.eps_per_white,
                           ceilings.eps_estimate_min if ceilings.eps_estimate_min is not None
                           else np.zeros_like(ceilings.L_base)):
        st.changed = True
    return st


@njit
def _step_after_measure(prev_innov, white_var, prev_dist, rate_lp, rate_held, level, last_t, prior, drag, gate_innov,
                        raw_offset, has_offset, committed, t, frozen, L_base, L_ratio, eps, eps_per_white,
                        eps_estimate_min):
    n = committed.shape[0]
    innov, dist, flying = np.empty((n, 3)), np.empty((n, 3)), np.empty(n, dtype=np.bool_)
    for i in range(n):
        flying[i] = not frozen[i]
        for j in range(3):
            innov[i, j] = gate_innov[i, j] + raw_offset[i, j] if has_offset else gate_innov[i, j]
            dist[i, j] = prior[2, i, j] - drag[i, j] * prior[1, i, j]
    return _step(prev_innov, white_var, prev_dist, rate_lp, rate_held, level, last_t, innov, dist, committed, t,
                 flying, L_base, L_ratio, eps, eps_per_white, has_offset, eps_estimate_min)


@njit(_nrt=False)
def noise_sized_eps(eps_per_white: float, white_std_m: float, estimate: bool = False) -> float:
    """The observer's layer the noise asks for, in steps of EPS_STEP_M: eps_per_white x the white
    part on a noisy pose (an estimator's output is one however smooth: `estimate`); 0 (the
    configured eps stands) on a clean one or with the rule off."""
    if eps_per_white <= 0.0 or (white_std_m < WHITE_CLEAN_M and not estimate):
        return 0.0
    return math.floor(eps_per_white * white_std_m / EPS_STEP_M + 0.5) * EPS_STEP_M


@njit(_nrt=False)
def _step(prev_innov, white_var, prev_dist, rate_lp, rate_held, level, last_t, innov, dist, committed, t, flying,
          L_base, L_ratio, eps, eps_per_white, estimate=False, eps_estimate_min=None):
    """step's arithmetic per vehicle and axis (a campaign's N = 1000 in numpy calls cost 12-15 % of
    its whole tick). Returns True when a level moved. `estimate`: the poses are an estimator's
    published output (PX4's LOCAL_POSITION_NED), never counted clean, whatever their white part."""
    changed = False
    clean_var = WHITE_CLEAN_M * WHITE_CLEAN_M
    for i in range(committed.shape[0]):
        if not committed[i]:
            continue
        if math.isnan(last_t[i]):
            for j in range(3):
                prev_innov[i, j] = innov[i, j]
                prev_dist[i, j] = dist[i, j]
            last_t[i] = t[i]
            continue
        dt = min(0.5, max(1e-3, t[i] - last_t[i]))
        kw = 1.0 - math.exp(-dt / WHITE_TAU_S)
        kr = 1.0 - math.exp(-dt / RATE_TAU_S)
        decay = math.exp(-dt / FALL_S)
        for j in range(3):
            d = innov[i, j] - prev_innov[i, j]
            white_var[i, j] += kw * (0.5 * d * d - white_var[i, j])
            rate_lp[i, j] += kr * ((dist[i, j] - prev_dist[i, j]) / dt - rate_lp[i, j])
            seen = abs(rate_lp[i, j]) if (white_var[i, j] < clean_var and flying[i] and not estimate) else 0.0
            rate_held[i, j] = max(seen, rate_held[i, j] * decay)
            new = 0.0
            if L_ratio[i, j] > 1.0:
                wanted = max(RATE_MARGIN * rate_held[i, j] / L_base[i, j], 1.0)
                new = min(1.0, max(0.0, math.log(wanted) / math.log(L_ratio[i, j])))
                new = math.floor(new * LEVEL_STEPS + 0.5) / LEVEL_STEPS
            if new != level[i, j]:
                level[i, j] = new
                changed = True
            e = noise_sized_eps(eps_per_white[i, j], math.sqrt(white_var[i, j]), estimate)
            if estimate and eps_estimate_min is not None:
                e = max(e, eps_estimate_min[i, j])
            if e != eps[i, j]:
                eps[i, j] = e
                changed = True
            prev_innov[i, j] = innov[i, j]
            prev_dist[i, j] = dist[i, j]
        last_t[i] = t[i]
    return changed


def scales(level, ceilings: Ceilings) -> tuple[np.ndarray, np.ndarray]:
    """(L / L_base, C / C_base) per vehicle and axis for the level."""
    return ceilings.L_ratio ** level, ceilings.C_ratio ** level


@njit(_nrt=False)
def apply_level(obs_block, sta_block, obs_base, sta_base, level, L_ratio, C_ratio, eps_base, eps) -> None:
    """Write the gains for the level into the controller's blocks (gains.Record: rows lambda1,
    lambda2, lambda3, eps_m, ... and c1, k1, k2, ...), in place, from their unadapted values: L and C
    scale by their ceiling ratios to the power level, Levant's gains as L^(1/3), L^(2/3), L, the
    STA's as sqrt(C), C; eps is the larger of the configured and the noise-sized one. A negative level
    undoes a level: the unadapted gains from adapted ones (eps: pass zeros, the configured one)."""
    for i in range(level.shape[0]):
        for j in range(3):
            obs_block[3, i, j] = max(eps_base[i, j], eps[i, j])
            lv = level[i, j]
            Ls = L_ratio[i, j] ** lv
            Cs = C_ratio[i, j] ** lv
            c = Ls ** (1.0 / 3.0)
            obs_block[0, i, j] = obs_base[0, i, j] * c
            obs_block[1, i, j] = obs_base[1, i, j] * c * c
            obs_block[2, i, j] = obs_base[2, i, j] * Ls
            sta_block[1, i, j] = sta_base[1, i, j] * math.sqrt(Cs)
            sta_block[2, i, j] = sta_base[2, i, j] * Cs


