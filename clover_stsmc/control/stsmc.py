"""Super-twisting sliding-mode controller (STSMC) on the HOSMO's estimates, eqs. (10)-(14), (27)-(28).

Per axis, with the measured position y, the reference (xr, vr, ar) and the
observer's velocity x2 and disturbance x3:

    s  = c1 (y - xr) + (x2 - vr)                                  (27)
    u  = -c1 (x2 - vr) + ar - x3 - lambda2 |e|^(1/3) sign(e)      equivalent part
         - k1 |s|^(1/2) sign(s) + w                               super-twisting part (28)
    w' = -k2 sign(s)

With a boundary layer b > 0 both super-twisting terms are linear inside |s| < b: |s|^(1/2) sign(s)
becomes s / sqrt(b) (continuous at b) and sign(s) becomes s / b.

The disturbance term is the observer's own third state (ERRATA 3), not a
second integral of sign(e). The super-twisting exponent is 1/2 (ERRATA 2).

Anti-windup: w is bounded by w_max, and held while the decoupling block has
cut the axis and w' would push further into the limit. The observer is then
advanced with the acceleration that was really commanded, so a saturated
setpoint is not mistaken for a disturbance.

``frozen`` (per vehicle, bool) holds w and the disturbance estimate: on the ground
the floor's reaction is no disturbance to learn.
"""

from __future__ import annotations

import math

from .._jit import njit
from .decoupling import decouple_into
from .observer import observer_row, sat, sign, signed_cbrt


@njit
def sliding_variable(y, xr, x2, vr, c1):
    return c1 * (y - xr) + (x2 - vr)


@njit
def stsmc_law(y, xr, vr, ar, e, x2, x3, w, c1, k1, lambda2, inj, a, lead, beta, boundary):
    """Eq. (28) on one axis: returns (u_cmd, sigma). e is the observer's innovation (measured minus
    estimated position), whose injection lambda2 |e|^(1/3) sign(e) the law cancels when inj is 1.

    lead > 0: the super-twisting terms act on sigma = s + lead s', s predicted one inner-loop time
    constant ahead, with s' = c1 (x2 - vr) + (a + x3 - ar) and a the inner loop's model output:
    the applied command through a first-order lag of time constant `lead` (the law's own state,
    so neither the attitude telemetry's age nor the real loop's overshoot feeds back through it;
    the measured attitude fed back here cycled at 2 Hz on the SIH loop). Behind an inner loop
    a' = (u - a) / lead the command u reaches s' only through a, so s has relative degree two and
    the STA limit-cycles (Boiko & Fridman 2005); sigma has relative degree one again (sigma' = v +
    lead xi' + the model's error), and u's equivalent part gains -lead c1 (a + x3 - ar).

    beta > 0: the linear terms of the generalized super-twisting algorithm (Moreno & Osorio, "Strict
    Lyapunov functions for the super-twisting algorithm", IEEE TAC 57(4), 2012), phi1 = |s|^(1/2)
    sign(s) + beta s, here only beyond |s| = 1/beta^2 where they overtake the square root: near
    s = 0 it is the STA with the gains k1, k2, and a far-off vehicle (a gust, a resync) is pulled
    back as by high gains while the small gains set the chattering.

    boundary > 0: inside |s| < boundary the square root is the line s / sqrt(boundary) (and w' is
    -k2 s / boundary, super_twisting_integral): the law's small-signal gain is finite there, which
    is what a lagged inner loop needs of it (the square root's infinite slope at s = 0 sustained a
    1.8 Hz line behind the SIH loop with a perfect estimate)."""
    s = sliding_variable(y, xr, x2, vr, c1)
    injection = inj * lambda2 * signed_cbrt(e)
    u_eq = -c1 * (x2 - vr) + ar - x3 - injection
    if lead > 0.0:
        acc_err = a + x3 - ar
        s += lead * (c1 * (x2 - vr) + acc_err)
        u_eq -= lead * c1 * acc_err
    u = u_eq - k1 * (sqrt_layer(s, boundary) + beta * beyond_crossover(s, beta)) + w
    return u, s


@njit
def sqrt_layer(s, boundary):
    """|s|^(1/2) sign(s), linear inside |s| < boundary (boundary 0: the square root everywhere)."""
    if abs(s) < boundary:
        return s / math.sqrt(boundary)
    return math.sqrt(abs(s)) * sign(s)


@njit
def beyond_crossover(s, beta):
    """s's part beyond |s| = 1/beta^2, where beta |s| overtakes |s|^(1/2): the linear terms act only
    on a vehicle far off, so near s = 0 (where the noise is) the law is the STA's alone."""
    if beta <= 0.0:
        return 0.0
    return sign(s) * max(0.0, abs(s) - 1.0 / (beta * beta))


@njit
def lead_model_step(a, u_applied, dt, lead):
    """The inner loop's model, a' = (u - a) / lead, exactly discretized over dt (u held)."""
    if lead <= 0.0:
        return u_applied
    return u_applied + (a - u_applied) * math.exp(-dt / lead)


@njit
def super_twisting_integral(w, s, excess, saturated, hold, dt, k2, boundary, w_max, beta):
    """w' = -k2 sat(s / boundary) (sign(s) for boundary 0), bounded by w_max, held while frozen or
    while the decoupling cut the axis and w' would push further into the limit (excess = u_cmd - u_app).
    beta > 0 adds the generalized STA's linear integral term 2 beta^2 s, beyond the crossover."""
    w_dot = -k2 * ((sat(s / boundary) if boundary > 0.0 else sign(s)) + 2.0 * beta * beta * beyond_crossover(s, beta))
    if hold or (saturated and w_dot * excess > 0.0):
        return w
    return min(w_max, max(-w_max, w + dt * w_dot))


@njit
def _stsmc_step(dt, observe, have_innov, inputs, obs_gains, gains, limits, obs, law_state, results, q, thrust,
                saturated):
    """N vehicles: law -> decoupling -> integral, lead model -> observer. inputs = (y, pos_r, vel_r,
    acc_r, yaw, innovation, frozen); law_state = (w, the lead model's acceleration); results rows:
    u_cmd, sliding, u_applied, rpy, the new observer state (x1, x2, x3), the new w, the new model
    acceleration."""
    y, pos_r, vel_r, acc_r, yaw, innov, frozen = inputs
    c1, k1, k2, boundary, w_max, inj, lead, beta = (gains[0], gains[1], gains[2], gains[3], gains[4], gains[5],
                                                    gains[6], gains[7])
    lambda2 = obs_gains[1]
    x1, x2, x3 = obs
    w, a_model = law_state[0], law_state[1]
    u_cmd, s_out, u_app, rpy, new_w, new_a = results[0], results[1], results[2], results[3], results[7], results[8]
    sp = (u_app, rpy, q, thrust, saturated)
    new_obs = (results[4], results[5], results[6])
    for i in range(y.shape[0]):
        for j in range(3):
            e = innov[i, j] if have_innov else y[i, j] - x1[i, j]
            u_cmd[i, j], s_out[i, j] = stsmc_law(y[i, j], pos_r[i, j], vel_r[i, j], acc_r[i, j], e, x2[i, j],
                                                 x3[i, j], w[i, j], c1[i, j], k1[i, j], lambda2[i, j], inj[i, j],
                                                 a_model[i, j], lead[i, j], beta[i, j], boundary[i, j])
        decouple_into(i, u_cmd[i, 0], u_cmd[i, 1], u_cmd[i, 2], yaw[i], limits, sp)
        for j in range(3):
            new_w[i, j] = super_twisting_integral(w[i, j], s_out[i, j], u_cmd[i, j] - u_app[i, j],
                                                  saturated[i, j], frozen[i], dt, k2[i, j], boundary[i, j],
                                                  w_max[i, j], beta[i, j])
            new_a[i, j] = lead_model_step(a_model[i, j], u_app[i, j], dt, lead[i, j])
        observer_row(i, observe, frozen[i], y, u_app, dt, obs_gains, obs, new_obs)
