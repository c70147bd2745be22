"""Gain design from physical bounds.

Users state what they know about the vehicle's world, not sliding-mode gains:

* ``L``  (``disturbance_rate_bound_mps3``): a bound on |d xi / dt|, the rate of
  change of the lumped disturbance acceleration per axis.
* ``D``  (``disturbance_bound_mps2``): a bound on |xi| itself, used only to
  bound the integral states (anti-windup).
* the loop rate and the position noise, which set the smoothing widths.

Observer (HOSMO, eq. 8 of the paper) is Levant's second-order robust exact
differentiator in non-recursive form, with the disturbance as its top state.
Its error dynamics (eq. 9) are driven by d xi / dt, so L is the Lipschitz
constant of Levant's theory. The standard gains (Levant, "Homogeneity approach
to high-order sliding mode design", Automatica 41(5), 2005; recursive
parameters (1.1, 1.5, 2.0), converted to the non-recursive form with
lambda~_n = lambda_n, lambda~_{n-j} = lambda_{n-j} lambda~_{n-j+1}^{(n-j)/(n-j+1)}):

    lambda1 = 2.0  L^(1/3)     lambda2 = 2.12 L^(2/3)     lambda3 = 1.1 L

Controller (STA in the sliding variable, eqs. 12-14): once the observer has
converged the residual perturbation of s' is the disturbance-estimate error,
whose rate is bounded by the same L. Levant's classical super-twisting gains
for a perturbation of rate C (Levant, "Robust exact differentiation via
sliding mode technique", Automatica 34(3), 1998; Shtessel et al., "Sliding
Mode Control and Observation", 2014, sec. 4.3) are

    k1 = 1.5 sqrt(C)           k2 = 1.1 C,       C = L.

Discrete time. With sampling step dt the discrete differentiator's position
estimate is accurate to about L dt^3 (Livne & Levant, "Proper discretization of
homogeneous differentiators", Automatica 50, 2014), which is why the paper's
eps = 1e-6 m at 100 Hz is still a sign function. The smoothing width of the
disturbance channel is chosen above both that floor and the position noise:

    eps = max(sigma_pos, 2 L dt^3)

Measured on the paper's helix (README, "Smoothing and chattering"): a wider
eps biases the disturbance state, because the innovation then settles at a
finite size and the velocity channel's lambda2 |e|^(1/3) term carries part of
the disturbance; below the discretization floor sat() is sign(). The
chattering that position noise causes comes instead through the observer's
injection term when the law cancels it (``cancel_observer_injection``, fed the
innovation the flight core's observer applies). Off by default: in a lockstep
helix (sitl pose at 40 Hz, 30 ms late) it takes the RMS error from 2.46 to 2.22
cm without noise and from 2.79 to 2.44 cm with 3 mm, for 1.9x and 2.5x the
control's total variation (21 -> 39 and 27 -> 67 m/s^2 per s); in the helix
campaign, 3.30 -> 2.54 cm at the median for 25 -> 65 /s, over its bound of 25.
The sliding slope c1 is
the closed-loop bandwidth once s = 0; on a vehicle it must stay well below
the inner attitude loop's bandwidth (PX4: ~1/0.15 s = 6.7 rad/s), hence the
default c1 = 1.5 rad/s.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np


def _positive(x, what: str) -> np.ndarray:
    arr = np.asarray(x, dtype=float)
    if not np.all(arr > 0):
        raise ValueError(f"{what} must be > 0, got {x}")
    return arr


def levant_observer_gains(L_mps3):
    """(lambda1, lambda2, lambda3) of the non-recursive 2nd-order differentiator (scalar or per axis)."""
    L = _positive(L_mps3, "disturbance rate bound")
    return 2.0 * np.cbrt(L), 2.12 * np.cbrt(L) ** 2, 1.1 * L


def super_twisting_gains(C_mps3):
    """(k1, k2) of Levant's super-twisting algorithm for a perturbation rate bound C (scalar or per axis)."""
    C = _positive(C_mps3, "perturbation rate bound")
    return 1.5 * np.sqrt(C), 1.1 * C


def smoothing_width_m(L_mps3, dt_s: float, noise_std_m: float):
    """Width eps of sat(e/eps) in the observer's disturbance channel."""
    return np.maximum(noise_std_m, 2.0 * np.asarray(L_mps3, dtype=float) * dt_s**3)


def _per_axis(value, n: int) -> np.ndarray:
    """Broadcast a scalar, a 3-vector or an (n, 3) array to a contiguous (n, 3) array."""
    arr = np.asarray(value, dtype=float)
    return np.ascontiguousarray(np.broadcast_to(arr, (n, 3)), dtype=float).copy()


class Record:
    """A frozen dataclass of same-shaped arrays, kept as views into one block (field k is block[k]).

    A kernel takes the block, one array, and names its rows (`c1, k1 = gains[0], gains[1]`):
    every array handed to numba costs ~0.1 us to unbox, which at N = 1 is most of a control step
    (42 arrays one by one before). Fields stay writable views, so a hover-thrust estimate written
    into `limits.hover_thrust` reaches the next step.
    """

    def __post_init__(self):
        names = [f.name for f in fields(self)]
        block = np.ascontiguousarray(np.stack([np.asarray(getattr(self, k), dtype=float) for k in names]))
        object.__setattr__(self, "_block", block)
        for k, view in zip(names, block):
            object.__setattr__(self, k, view)

    def record(self) -> np.ndarray:
        return self._block


@dataclass(frozen=True)
class ObserverGains(Record):
    """HOSMO gains per vehicle and axis, arrays of shape (N, 3)."""

    lambda1: np.ndarray
    lambda2: np.ndarray
    lambda3: np.ndarray
    eps_m: np.ndarray  # 0 selects sign(.) in the disturbance channel, > 0 sat(./eps)
    dist_max_mps2: np.ndarray  # bound on the disturbance estimate
    # The airframe's linear drag per unit mass (1/s): the flight core's observer predicts with
    # u - drag v, so its disturbance state is what is left (control/flight_core.py). 0: none.
    drag_per_s: np.ndarray

    @property
    def n(self) -> int:
        return self.lambda1.shape[0]

    @staticmethod
    def make(lambda1, lambda2, lambda3, eps_m=0.0, dist_max_mps2=np.inf, n: int = 1,
             drag_per_s=0.0) -> "ObserverGains":
        return ObserverGains(
            _per_axis(lambda1, n), _per_axis(lambda2, n), _per_axis(lambda3, n),
            _per_axis(eps_m, n), _per_axis(dist_max_mps2, n), _per_axis(drag_per_s, n),
        )


@dataclass(frozen=True)
class StsmcGains(Record):
    """STSMC gains per vehicle and axis, arrays of shape (N, 3)."""

    c1: np.ndarray  # sliding slope, 1/s
    k1: np.ndarray  # super-twisting proportional gain
    k2: np.ndarray  # super-twisting integral gain
    boundary_m_s: np.ndarray  # 0: sign(s) in w' ; > 0: sat(s / boundary)
    w_max_mps2: np.ndarray  # anti-windup bound on the integral state w
    injection: np.ndarray  # 1: cancel the observer's injection term (eq. 28); 0: leave it out
    lead_s: np.ndarray  # > 0: the STA acts on s predicted this far ahead (the inner loop's lag)
    beta: np.ndarray  # > 0: generalized STA, linear terms beyond |s| = 1 / beta^2 (stsmc.stsmc_law)

    @property
    def n(self) -> int:
        return self.c1.shape[0]

    @staticmethod
    def make(c1, k1, k2, boundary_m_s=0.0, w_max_mps2=np.inf, injection=1.0, lead_s=0.0, beta=0.0,
             n: int = 1) -> "StsmcGains":
        return StsmcGains(
            _per_axis(c1, n), _per_axis(k1, n), _per_axis(k2, n),
            _per_axis(boundary_m_s, n), _per_axis(w_max_mps2, n), _per_axis(injection, n), _per_axis(lead_s, n),
            _per_axis(beta, n),
        )


def backed_off(g: StsmcGains, scale: float = 0.5) -> StsmcGains:
    """The super-twisting gains for a perturbation rate bound scale * C (the oscillation failsafe's
    back-off): k1 = 1.5 sqrt(C) and k2 = 1.1 C, so k1 by sqrt(scale), k2 by scale. A limit cycle's
    amplitude grows with the gains (Boiko & Fridman 2005: ~ k1^2 and k2 against the loop's lag);
    halving C takes the amplitude down without changing c1, the law's bandwidth."""
    if not 0.0 < scale <= 1.0:
        raise ValueError(f"a back-off scale is in (0, 1], got {scale}")
    return StsmcGains.make(g.c1, g.k1 * np.sqrt(scale), g.k2 * scale, g.boundary_m_s, g.w_max_mps2, g.injection,
                           g.lead_s, g.beta, n=g.n)
