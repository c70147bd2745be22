"""Gain design with the inner loop's lag and the measurement noise in.

Pure and I/O-free. Everything is per axis; arrays of shape (N,) describe N
candidates (gains, lags, seeds) at once.

The loop, per horizontal axis, as the node flies it (node/flight.py):

    plant        x'' = a + xi                 a: the acceleration the vehicle really has
    inner loop   a = G(u)                     G: PX4's attitude loop, u -> tilt -> g tan(tilt)
    measurement  y = x + n_slow + n_white     at the pose rate (EKF2: 50 Hz)
    observer     HOSMO (observer.py) on y, fed the achieved acceleration a (the node takes it
                 from the measured attitude, so the lag is no disturbance to the observer)
    controller   s = c1 (x1 - xr) + (x2 - vr)                        (27), on the estimate x1
                 u = -c1 (x2 - vr) + ar - x3 - k1 |s|^(1/2) sign(s) + w,   w' = -k2 sign(s)

With G = 1 the sliding variable obeys the ideal STA and s = s' = 0 in finite time.
With a lag it cannot: the STA with actuator dynamics has a limit cycle (Boiko &
Fridman, "Analysis of chattering in continuous sliding-mode controllers",
IEEE TAC 50(9), 2005). With the observer exact (its input is the true
acceleration), eliminating v = s jw / (jw + c1) gives the linear part seen by
the STA, from its output v_sta to s:

    W(jw) = G(jw) (jw + c1) / ( jw (jw + c1 G(jw)) )

The STA's describing function for s = A sin(wt) (Boiko & Fridman) is

    N(A, w) = 1.1128 k1 / sqrt(A) - j 4 k2 / (pi A w)

and the harmonic balance W(jw) N(A, w) = -1 gives, from its real part,
A(w) = (1.1128 k1 / Re(-1/W))^2 and, from its imaginary part, one scalar
equation in w: Im(1/W(jw)) = 4 k2 / (pi A(w) w). The 100 Hz sampling and the
anchored observer add a delay of about 1.5 control periods, which we fold into
G (``predict_cycle``). Measurement noise dithers the STA: with the EKF's noise
the cycle is quenched and a noise-driven resonance near the same frequency
remains; ``predict_chatter`` predicts both with dual-input describing
functions. docs/notes/control-lag.md has the derivation and the figures.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

G_MPS2 = 9.80665
STA_DF_K1 = 1.1128  # (4/pi) int_0^{pi/2} sin^{3/2}: the DF of |s|^(1/2) sign(s) times sqrt(A)


# ----------------------------------------------------------------------------------------- models
@dataclass(frozen=True)
class LagModel:
    """The inner attitude loop from the commanded to the achieved horizontal acceleration.

    zeta None: first order plus delay, 1/(tau s + 1) e^{-d s}. Otherwise second order
    wn^2/(s^2 + 2 zeta wn s + wn^2) e^{-d s} with wn = 1/tau_s (tau_s is then 1/wn).
    """

    tau_s: float = 0.2
    delay_s: float = 0.0
    zeta: float | None = None

    def response(self, w_rps) -> np.ndarray:
        jw = 1j * np.asarray(w_rps, dtype=float)
        if self.zeta is None:
            g = 1.0 / (1.0 + jw * self.tau_s)
        else:
            wn = 1.0 / self.tau_s
            g = wn * wn / (jw * jw + 2.0 * self.zeta * wn * jw + wn * wn)
        return g * np.exp(-jw * self.delay_s)

    @staticmethod
    def second_order_from_step(t63_s: float, overshoot: float, delay_s: float = 0.0) -> "LagModel":
        """The second-order model with a given step overshoot (fraction) and rise time to 63 %."""
        zeta = zeta_from_overshoot(overshoot)
        t63_unit = _step_t63(zeta, 1.0)
        wn = t63_unit / max(1e-6, t63_s - delay_s)
        return LagModel(1.0 / wn, delay_s, zeta)

    def step_figures(self, dt_s: float = 1e-3, t_end_s: float = 3.0) -> tuple[float, float, float]:
        """(t63, t90, overshoot) of the unit step response."""
        t, yv = _step_response(self, dt_s, t_end_s)
        return float(t[np.argmax(yv >= 0.632)]), float(t[np.argmax(yv >= 0.9)]), float(max(0.0, yv.max() - 1.0))


def zeta_from_overshoot(overshoot: float) -> float:
    if overshoot <= 0:
        return 1.0
    lo = math.log(overshoot)
    return -lo / math.sqrt(math.pi ** 2 + lo * lo)


def _step_response(lag: LagModel, dt_s: float, t_end_s: float):
    n = int(round(t_end_s / dt_s))
    t = np.arange(n + 1) * dt_s
    st = _LagState.make(lag, 1, dt_s)
    out = np.zeros(n + 1)
    u = np.ones(1)
    for k in range(1, n + 1):
        out[k] = st.step(u)[0]
    return t, out


def _step_t63(zeta: float, wn: float) -> float:
    t, yv = _step_response(LagModel(1.0 / wn, 0.0, zeta), 1e-3, 20.0 / wn)
    return float(t[np.argmax(yv >= 0.632)])


@dataclass(frozen=True)
class NoiseModel:
    """Position measurement noise per axis: a slow Gauss-Markov part and a white part, at the pose rate.

    Defaults: EKF2 on PX4 SIH, measured in flight: 0.09-0.20 m with 3-7 s correlation
    horizontally, about 7 mm white at the 50 Hz message rate."""

    white_std_m: float = 0.007
    slow_std_m: float = 0.15
    slow_tau_s: float = 5.0
    pose_rate_hz: float = 50.0
    slow_order: int = 1  # 1: first-order Gauss-Markov (rough: 1.3 cm steps at 50 Hz); 2: its smooth twin
    pose_delay_s: float = 0.0  # position age on arrival (stamped on arrival, as the node does over MAVLink)


@dataclass(frozen=True)
class AxisGains:
    """One axis's gains; fields broadcast to (N,)."""

    c1: object = 1.5
    k1: object = 1.5 * math.sqrt(2.0)
    k2: object = 1.1 * 2.0
    lambda1: object = 2.0 * 2.0 ** (1 / 3)
    lambda2: object = 2.12 * 2.0 ** (2 / 3)
    lambda3: object = 1.1 * 2.0
    eps_m: object = 4e-6
    boundary_m_s: object = 0.0
    w_max_mps2: object = 3.0
    dist_max_mps2: object = 6.0
    lead_s: object = 0.0  # the STA on s + lead s' (control/stsmc.py)

    @staticmethod
    def from_bound(L_mps3: float = 2.0, c1: float = 1.5, eps_m: float | None = None, dt_s: float = 0.01,
                   **over) -> "AxisGains":
        """The project's default design (gains.py): everything from the disturbance-rate bound L."""
        eps = 2.0 * L_mps3 * dt_s ** 3 if eps_m is None else eps_m
        g = AxisGains(c1, 1.5 * math.sqrt(L_mps3), 1.1 * L_mps3, 2.0 * L_mps3 ** (1 / 3),
                      2.12 * L_mps3 ** (2 / 3), 1.1 * L_mps3, eps)
        return replace(g, **over)

    def arrays(self, n: int) -> dict:
        return {k: np.broadcast_to(np.asarray(getattr(self, k), dtype=float), (n,)).copy()
                for k in self.__dataclass_fields__}

    def take(self, i: int) -> "AxisGains":
        """Candidate i of a vectorized set, as scalars."""
        return AxisGains(**{k: float(np.broadcast_to(np.asarray(getattr(self, k), float), (i + 1,))[i]
                                     if np.ndim(getattr(self, k)) else getattr(self, k))
                            for k in self.__dataclass_fields__})


# ----------------------------------------------------------------------------------- simulation
@dataclass
class _LagState:
    """Exact zero-order-hold discretization of the lag's rational part; the delay as a ring buffer."""

    phi: np.ndarray  # (N, m, m)
    gam: np.ndarray  # (N, m)
    z: np.ndarray  # (N, m); output z[:, 0]
    buf: np.ndarray  # (N, nd + 1) past inputs
    nd: np.ndarray  # (N,) delay in steps
    k: int = 0

    @staticmethod
    def make(lag: LagModel, n: int, h_s: float, tau=None, zeta=None, delay=None) -> "_LagState":
        tau = np.broadcast_to(np.asarray(lag.tau_s if tau is None else tau, float), (n,))
        delay = np.broadcast_to(np.asarray(lag.delay_s if delay is None else delay, float), (n,))
        if lag.zeta is None and zeta is None:
            a = np.exp(-h_s / tau)
            phi, gam = a[:, None, None], (1.0 - a)[:, None]
        else:
            zt = np.broadcast_to(np.asarray(lag.zeta if zeta is None else zeta, float), (n,))
            wn = 1.0 / tau
            A = np.zeros((n, 3, 3))
            A[:, 0, 1] = 1.0
            A[:, 1, 0] = -wn * wn
            A[:, 1, 1] = -2.0 * zt * wn
            A[:, 1, 2] = wn * wn
            E = _expm(A * h_s)
            phi, gam = E[:, :2, :2], E[:, :2, 2]
        nd = np.rint(delay / h_s).astype(int)
        return _LagState(np.ascontiguousarray(phi), np.ascontiguousarray(gam), np.zeros((n, phi.shape[1])),
                         np.zeros((n, int(nd.max()) + 1)), nd)

    def step(self, u: np.ndarray) -> np.ndarray:
        size = self.buf.shape[1]
        self.buf[:, self.k % size] = u
        ud = self.buf[np.arange(u.shape[0]), (self.k - self.nd) % size]
        self.k += 1
        self.z = np.einsum("nij,nj->ni", self.phi, self.z) + self.gam * ud[:, None]
        return self.z[:, 0]


def _expm(A: np.ndarray) -> np.ndarray:
    """Matrix exponential of a stack (N, m, m): scaling and squaring with a Taylor series."""
    norm = np.abs(A).sum(axis=2).max()
    s = max(0, int(math.ceil(math.log2(max(norm, 1e-12)))) + 1)
    X = A / 2.0 ** s
    E = np.broadcast_to(np.eye(A.shape[1]), A.shape).copy()
    term = E.copy()
    for i in range(1, 14):
        term = term @ X / i
        E = E + term
    for _ in range(s):
        E = E @ E
    return E


def _hosmo(x1, x2, x3, y, u, dt, l1, l2, l3, eps, dmax):
    """observer.hosmo_axis_step, vectorized (tests/test_design.py checks they agree)."""
    e = y - x1
    r3 = np.cbrt(e)
    phi3 = np.where(eps > 0, np.clip(e / np.where(eps > 0, eps, 1.0), -1, 1), np.sign(e))
    n1 = x1 + dt * (x2 + l1 * r3 * np.abs(r3)) + 0.5 * dt * dt * (x3 + u)
    n2 = x2 + dt * (x3 + l2 * r3 + u)
    n3 = np.clip(x3 + dt * l3 * phi3, -dmax, dmax)
    return n1, n2, n3


@dataclass(frozen=True)
class AxisRun:
    """Time series of a per-axis simulation, arrays (N, K) at the control rate."""

    t_s: np.ndarray
    u_cmd_mps2: np.ndarray
    a_mps2: np.ndarray
    x_m: np.ndarray
    x_est_m: np.ndarray
    y_m: np.ndarray
    ref_m: np.ndarray
    dist_mps2: np.ndarray
    dist_est_mps2: np.ndarray
    s: np.ndarray

    def settled(self, t0_s: float) -> slice:
        return slice(int(np.searchsorted(self.t_s, t0_s)), None)


class _PoseNoise:
    """The pose's error per axis: a slow Gauss-Markov part (first order, or the smooth model:
    two cascaded first-order stages of tau/2, correlation time about tau; the second stage halves
    the variance, hence sqrt(2)) plus white noise, drawn at each pose."""

    def __init__(self, noise: NoiseModel, n: int, t_pose_s: float, rng):
        self.noise, self.n, self.rng = noise, n, rng
        tau = noise.slow_tau_s
        self.phi1 = math.exp(-t_pose_s / tau) if tau > 0 else 0.0
        self.phi2 = math.exp(-2.0 * t_pose_s / tau) if tau > 0 else 0.0
        self.gm = rng.standard_normal(n) * noise.slow_std_m
        self.gm2 = self.gm.copy()

    def sample(self, x_true_m):
        nz, n, rng = self.noise, self.n, self.rng
        if nz.slow_order == 1:
            self.gm = self.phi1 * self.gm + math.sqrt(1.0 - self.phi1 ** 2) * nz.slow_std_m * rng.standard_normal(n)
            slow = self.gm
        else:
            self.gm = self.phi2 * self.gm + math.sqrt(1.0 - self.phi2 ** 2) * nz.slow_std_m * rng.standard_normal(n)
            self.gm2 = self.phi2 * self.gm2 + (1 - self.phi2) * self.gm
            slow = self.gm2 * math.sqrt(2.0)
        return x_true_m + slow + nz.white_std_m * rng.standard_normal(n)


class _AxisPid:
    """PX4's mc_pos_control defaults on one axis (control/pid.py), for the baseline in the same loop:
    D on the measured velocity's derivative through a 5 Hz low-pass."""

    def __init__(self, n: int, dt_s: float):
        self.i, self.d, self.v_prev, self.dt = np.zeros(n), np.zeros(n), None, dt_s
        self.a_d = 1.0 - math.exp(-2 * math.pi * 5.0 * dt_s)

    def command(self, x1, x2, xr, vr, ar):
        ev = vr + 0.95 * (xr - x1) - x2
        dv = np.zeros_like(x2) if self.v_prev is None else (x2 - self.v_prev) / self.dt
        self.v_prev = x2
        self.d = self.d + self.a_d * (dv - self.d)
        u = ar + 1.8 * ev + self.i - 0.2 * self.d
        self.i = np.clip(self.i + 0.4 * ev * self.dt, -G_MPS2, G_MPS2)
        return u


def _sqrt_layer(s, boundary):
    """control/stsmc.sqrt_layer, vectorized."""
    b = np.asarray(boundary, dtype=float)
    return np.where(np.abs(s) < b, s / np.sqrt(np.where(b > 0, b, 1.0)), np.sqrt(np.abs(s)) * np.sign(s))


def _twisting_integral(g, s, w, dt_s):
    bl = g["boundary_m_s"]
    w_dot = -g["k2"] * np.where(bl > 0, np.clip(s / np.where(bl > 0, bl, 1.0), -1, 1), np.sign(s))
    return np.clip(w + dt_s * w_dot, -g["w_max_mps2"], g["w_max_mps2"])


_RUN_KEYS = ("u", "a", "x", "xe", "y", "r", "d", "de", "s")  # AxisRun's fields after t, in order


def _estimate_now(g, anchor, y_anchor_m, u_int, span_s):
    """The estimate now: one step from the anchor with its innovation held (the flight core's)."""
    if span_s <= 0:
        return anchor
    return _hosmo(*anchor, y_anchor_m, u_int / span_s, span_s, g["lambda1"], g["lambda2"], g["lambda3"],
                  g["eps_m"], g["dist_max_mps2"])


def simulate_axis(gains: AxisGains, lag: LagModel = LagModel(), noise: NoiseModel = NoiseModel(), *,
                  n: int = 1, duration_s: float = 30.0, rate_hz: float = 100.0, substeps: int = 5,
                  helix_radius_m: float = 1.0, helix_rate_rps: float = 0.5, phase_rad=0.0,
                  dist_amp_mps2=0.0, dist_rate_rps: float = 1.0, seed: int = 0,
                  observer_input: str = "achieved", u_max_mps2: float = G_MPS2,
                  tau=None, zeta=None, delay=None, controller: str = "stsmc") -> AxisRun:
    """One horizontal axis of the node's loop (module docstring), N candidates at once.

    The reference is one axis of the helix, r cos(w t + phase); the disturbance amp sin(t).
    observer_input: 'achieved' (the node: the measured attitude's acceleration) or 'commanded'
    (the paper's eq. 26: the setpoint's). u is clamped to g tan(45 deg), PX4's tilt limit.
    controller 'pid': the baseline (control/pid.py, PX4's mc_pos_control defaults) on the same
    observer's position and velocity, for comparisons in the same loop.
    """
    dt = 1.0 / rate_hz
    h = dt / substeps
    K = int(round(duration_s * rate_hz))
    g = gains.arrays(n)
    rng = np.random.default_rng(seed)
    lagst = _LagState.make(lag, n, h, tau, zeta, delay)
    phase = np.broadcast_to(np.asarray(phase_rad, float), (n,))
    damp = np.broadcast_to(np.asarray(dist_amp_mps2, float), (n,))
    wr, r = helix_rate_rps, helix_radius_m

    def ref(t):
        a = wr * t + phase
        return r * np.cos(a), -r * wr * np.sin(a), -r * wr * wr * np.cos(a)

    lead = g["lead_s"]
    a_model = np.zeros(n)  # the law's inner-loop model (control/stsmc.py lead_model_step)

    pose_every = max(1, int(round(rate_hz / noise.pose_rate_hz)))
    pose_noise = _PoseNoise(noise, n, pose_every * dt, rng)
    n_delay = int(round(noise.pose_delay_s * rate_hz))
    x_hist = np.zeros((n, n_delay + 1))

    x0, v0, _ = ref(0.0)
    x, v = x0.copy(), v0.copy()
    a = np.zeros(n)
    # the anchored observer (as in flight_core.py): the state at the last measurement's time
    ax1, ax2, ax3 = x0.copy(), v0.copy(), np.zeros(n)
    ay = x0.copy()
    ta = 0.0
    u_int = np.zeros(n)  # integral of the observer's input since the anchor
    u_obs = np.zeros(n)
    w = np.zeros(n)
    pid = _AxisPid(n, dt)
    out = {key: np.empty((n, K)) for key in _RUN_KEYS}
    y_meas = ay.copy()
    for k in range(K):
        t = k * dt
        if n_delay:
            x_hist[:, k % (n_delay + 1)] = x
        if k % pose_every == 0 and k > 0:  # a pose arrives, captured now: commit the anchor
            span = t - ta
            um = u_int / span
            ax1, ax2, ax3 = _hosmo(ax1, ax2, ax3, ay, um, span, g["lambda1"], g["lambda2"], g["lambda3"],
                                   g["eps_m"], g["dist_max_mps2"])
            y_meas = pose_noise.sample(x_hist[:, (k - n_delay) % (n_delay + 1)] if n_delay else x)
            ay, ta, u_int = y_meas, t, np.zeros(n)
        x1, x2, x3 = _estimate_now(g, (ax1, ax2, ax3), ay, u_int, t - ta)
        xr, vr, ar = ref(t)
        jr = r * wr ** 3 * np.sin(wr * t + phase)
        s = g["c1"] * (x1 - xr) + (x2 - vr)
        acc_err = a_model + x3 - ar
        s = s + lead * (g["c1"] * (x2 - vr) + acc_err)
        if controller == "pid":
            u = pid.command(x1, x2, xr, vr, ar)
        else:
            u = (-g["c1"] * (x2 - vr) + ar - x3 - lead * g["c1"] * acc_err + lead * jr
                 - g["k1"] * _sqrt_layer(s, g["boundary_m_s"]) + w)
        u = np.clip(u, -u_max_mps2, u_max_mps2)
        w = _twisting_integral(g, s, w, dt)
        a_model = np.where(lead > 0, u + (a_model - u) * np.exp(-dt / np.where(lead > 0, lead, 1.0)), u)
        d = damp * math.sin(dist_rate_rps * t)
        a_now = a  # what the measured attitude says now: the observer's input from now on
        for _ in range(substeps):
            a = lagst.step(u)
            v_new = v + h * (a + d)
            x = x + 0.5 * h * (v + v_new)
            v = v_new
        u_obs = a_now if observer_input == "achieved" else u
        u_int = u_int + dt * u_obs
        for key, val in zip(_RUN_KEYS, (u, a, x, x1, y_meas, xr, d, x3, s)):
            out[key][:, k] = val
    return AxisRun(np.arange(K) * dt, *(out[key] for key in _RUN_KEYS))


# ------------------------------------------------------------------------- describing functions
def sta_df(A, w, k1, k2):
    """Boiko & Fridman's describing function of the STA, v = -N s, for s = A sin(w t)."""
    return STA_DF_K1 * k1 / np.sqrt(A) - 1j * 4.0 * k2 / (math.pi * A * w)


def sta_incremental_gain(A, w, k1, k2):
    """The STA's gain for a small signal riding on a cycle of amplitude A (the mean slope of each
    nonlinearity over the cycle): 0.8346 k1/sqrt(A) for |s|^(1/2) sign(s) and 2/(pi A) for sign(s)."""
    return 0.8346 * k1 / np.sqrt(A) + 2.0 * k2 / (math.pi * A * 1j * w)


def _sample_delay_s(rate_hz: float, pose_rate_hz: float) -> float:
    """The control's zero-order hold (half a period) plus the anchored estimate's mean age (half a
    pose period): the discrete loop's extra delay over the continuous model."""
    return 0.5 / rate_hz + 0.5 / pose_rate_hz


def _lead_loop(jw, G, c1: float, lead_s: float):
    """The loop's pieces with the lead (control/stsmc.py): M = 1/(1 + tau jw) the law's inner-loop
    model, D = jw (1 + tau c1 M) + G c1, S = c1 + jw (1 + tau c1): x = G v / (jw D (1 + ...)) etc."""
    M = 1.0 / (1.0 + lead_s * jw)
    D = jw * (1.0 + lead_s * c1 * M) + G * c1
    return M, D, c1 + jw * (1.0 + lead_s * c1)


def loop_w(w_rps, lag: LagModel, c1: float, extra_delay_s: float = 0.0, lead_s: float = 0.0):
    """W(jw) from the STA's output v to its sliding variable (module docstring), the observer exact.

    With a lead tau the STA acts on sigma = s + tau (c1 v_err + a_m + x3 - ar) and u's equivalent
    part has -tau c1 (a_m + x3 - ar), a_m = M u the law's model of the inner loop (control/stsmc.py).
    Then x = G v / (jw D (1 + tau c1 M)) ... and W = [S G (1 + tau c1 M) + tau M jw D - tau M c1 jw G]
    / (jw D (1 + tau c1 M)), which is 1/(jw), the ideal STA, when G = M; tau = 0 gives the
    lead-free G (c1 + jw) / (jw (jw + c1 G))."""
    w = np.asarray(w_rps, dtype=float)
    jw = 1j * w
    G = lag.response(w) * np.exp(-jw * extra_delay_s)
    M, D, S = _lead_loop(jw, G, c1, lead_s)
    k = 1.0 + lead_s * c1 * M
    return (S * G * k + lead_s * M * jw * D - lead_s * M * c1 * jw * G) / (jw * D * k)


@dataclass(frozen=True)
class CyclePrediction:
    """The harmonic-balance solution: the STA's limit cycle."""

    freq_hz: float
    s_amp: float  # amplitude of s, m/s
    u_amp_mps2: float  # amplitude of the commanded acceleration u
    x_amp_m: float  # amplitude of the position
    tilt_amp_deg: float  # atan(u_amp / g)
    exists: bool = True


def predict_cycle(k1: float, k2: float, c1: float, lag: LagModel, *, rate_hz: float = 100.0,
                  pose_rate_hz: float = 50.0, pose_delay_s: float = 0.0, w_lo: float = 0.3,
                  w_hi: float = 150.0, lead_s: float = 0.0) -> CyclePrediction:
    """Frequency and amplitude of the STA's limit cycle with the lag in (Boiko & Fridman 2005).

    Harmonic balance W N = -1: from the real part A(w) = (1.1128 k1 / Re(-1/W))^2, then the root in w
    of Im(1/W) - 4 k2 / (pi A(w) w), bracketed on a log grid and refined by bisection. Of several
    roots the stable (outermost, lowest-frequency) one is taken."""
    d_extra = _sample_delay_s(rate_hz, pose_rate_hz) + pose_delay_s  # a late pose: the estimate lags

    def resid(w):
        W = loop_w(w, lag, c1, d_extra, lead_s)
        inv = 1.0 / W
        alpha = np.real(-inv)
        A = np.where(alpha > 0, (STA_DF_K1 * k1 / np.where(alpha > 0, alpha, 1.0)) ** 2, np.nan)
        return np.imag(inv) - 4.0 * k2 / (math.pi * A * w), A

    ws = np.geomspace(w_lo, w_hi, 4000)
    r, _ = resid(ws)
    ok = np.isfinite(r[:-1]) & np.isfinite(r[1:]) & (np.sign(r[:-1]) != np.sign(r[1:]))
    idx = np.nonzero(ok)[0]
    if idx.size == 0:
        return CyclePrediction(float("nan"), 0.0, 0.0, 0.0, 0.0, exists=False)
    lo, hi = ws[idx[0]], ws[idx[0] + 1]
    for _ in range(60):
        mid = math.sqrt(lo * hi)
        if np.sign(resid(np.array([mid]))[0][0]) == np.sign(resid(np.array([lo]))[0][0]):
            lo = mid
        else:
            hi = mid
    w = math.sqrt(lo * hi)
    A = float(resid(np.array([w]))[1][0])
    jw = 1j * w
    # x'' = G u (the observer exact): x / sigma = x / (W v) with x / v = G / (jw D (1 + tau c1 M))
    G = lag.response(w) * np.exp(-jw * d_extra)
    M, D, _ = _lead_loop(jw, G, c1, lead_s)
    x_over_s = G / (jw * D * (1.0 + lead_s * c1 * M) * loop_w(w, lag, c1, d_extra, lead_s))
    u_over_s = jw ** 2 * x_over_s / G
    u_amp = abs(u_over_s) * A
    return CyclePrediction(w / (2 * math.pi), A, float(u_amp), float(abs(x_over_s) * A),
                           math.degrees(math.atan(u_amp / G_MPS2)))


# ------------------------------------------- noise: the cycle and the noise, each the other's dither
_GH_X, _GH_W = np.polynomial.hermite_e.hermegauss(40)  # E[f(xi)], xi ~ N(0, 1)
_GH_W = _GH_W / _GH_W.sum()
_TH = (np.arange(128) + 0.5) * (2 * math.pi / 128)


def _didf_direct(p: float, A, sigma):
    A = np.asarray(A, float)[..., None, None]
    sg = np.asarray(sigma, float)[..., None, None]
    xi = _GH_X[None, :]
    x = A * np.sin(_TH)[:, None] + sg * xi
    f = np.abs(x) ** p * np.sign(x)
    wq = _GH_W[None, :]
    nA = 2.0 * ((f * wq).sum(-1) * np.sin(_TH)).mean(-1) / A[..., 0, 0]
    nS = ((f * xi * wq).sum(-1)).mean(-1) / sg[..., 0, 0]
    return nA, nS


_RHO = np.geomspace(1e-4, 1e4, 241)
_TABLES: dict = {}


def _didf(p: float, A, sigma):
    """Dual-input describing function of f(x) = |x|^p sign(x) for x = A sin(th) + sigma xi, xi ~ N(0,1):
    (gain to the sinusoid, gain to the Gaussian part). By homogeneity each is a power of one input
    times a function of their ratio, tabulated once."""
    if p not in _TABLES:
        phi = _didf_direct(p, np.ones_like(_RHO), _RHO)[0]  # nA(1, rho)
        psi = _didf_direct(p, _RHO, np.ones_like(_RHO))[1]  # nS(r, 1)
        _TABLES[p] = (np.log(_RHO), phi, psi)
    lr, phi, psi = _TABLES[p]
    A = np.asarray(A, float)
    sg = np.asarray(sigma, float)
    Asafe, ssafe = np.maximum(A, 1e-12), np.maximum(sg, 1e-12)
    nA = Asafe ** (p - 1) * np.interp(np.log(ssafe / Asafe), lr, phi)
    nS = ssafe ** (p - 1) * np.interp(np.log(Asafe / ssafe), lr, psi)
    return nA, nS


def noise_psd(noise: NoiseModel, w_rps) -> np.ndarray:
    """One-sided PSD of the position noise per rad/s (its integral over [0, inf) is the variance)."""
    w = np.asarray(w_rps, float)
    w_nyq = math.pi * noise.pose_rate_hz
    white = np.where(w < w_nyq, noise.white_std_m ** 2 / w_nyq, 0.0)
    T = noise.slow_tau_s
    if noise.slow_order == 1:
        slow = 2 * noise.slow_std_m ** 2 * T / math.pi / (1 + (w * T) ** 2)
    else:
        h = T / 2
        slow = 2 * 2 * noise.slow_std_m ** 2 * h / math.pi / (1 + (w * h) ** 2) ** 2
    return white + slow


@dataclass(frozen=True)
class ChatterPrediction:
    """Limit cycle and noise response together, per axis."""

    cycle: CyclePrediction
    u_noise_std_mps2: float  # the noise-driven part of u
    u_std_mps2: float  # sqrt(cycle^2 / 2 + noise^2)
    s_noise_std: float
    e_std_m: float  # the observer's innovation
    peak_hz: float  # where u's spectrum peaks in 0.5-3 Hz: the cycle's line, or the noise's resonance


def _observer_error_tf(w, l1, l2, l3, eps, sigma_e, noise_std_floor):
    """(x1 - x)/n, (x2 - v)/n, (x3 - xi)/n, e/n for the observer quasi-linearized at innovation std sigma_e."""
    s_e = max(sigma_e, 1e-6)
    g1 = _didf(2 / 3, 0.0, s_e)[1]
    g2 = _didf(1 / 3, 0.0, s_e)[1]
    g3 = float(_didf(0.0, 0.0, s_e)[1]) if eps <= s_e * 0.05 else _sat_gauss_gain(eps, s_e)
    a1, a2, a3 = l1 * g1, l2 * g2, l3 * g3
    jw = 1j * np.asarray(w, float)
    # e1' = e2 + a1 (n - e1), e2' = e3 + a2 (n - e1), e3' = a3 (n - e1)
    den = jw ** 3 + a1 * jw ** 2 + a2 * jw + a3
    E1 = (a1 * jw ** 2 + a2 * jw + a3) / den
    E3 = a3 * (1 - E1) / jw
    E2 = (a2 * (1 - E1) + E3) / jw
    return E1, E2, E3, 1 - E1


def _sat_gauss_gain(eps, sigma):
    x = sigma * _GH_X
    return float((np.clip(x / eps, -1, 1) * _GH_X * _GH_W).sum() / sigma)


def predict_chatter(gains: AxisGains, lag: LagModel, noise: NoiseModel, *, rate_hz: float = 100.0,
                    iterations: int = 30) -> ChatterPrediction:
    """The STA's limit cycle with the measurement noise in (dual-input describing functions).

    The observer, fed the true acceleration, is driven by the noise alone: its error filter is
    quasi-linearized at the innovation's std (Gaussian describing functions of |e|^(2/3), |e|^(1/3),
    sat), a fixed point. Its errors enter s (c1 e1 + e2) and u (-c1 e2 - e3). In the loop the STA
    sees the cycle plus that noise: each input is the other's dither, so the cycle's harmonic
    balance uses the STA's gain to the sinusoid in the presence of the noise, and the noise's
    closed loop the STA's gain to the noise in the presence of the cycle; iterated to a fixed point."""
    k1, k2, c1, tau = float(gains.k1), float(gains.k2), float(gains.c1), float(gains.lead_s)
    l1, l2, l3, eps = float(gains.lambda1), float(gains.lambda2), float(gains.lambda3), float(gains.eps_m)
    d_extra = _sample_delay_s(rate_hz, noise.pose_rate_hz) + noise.pose_delay_s
    w = np.geomspace(0.01, math.pi * noise.pose_rate_hz, 3000)
    dw = np.gradient(w)
    S = noise_psd(noise, w)
    sig_e = max(noise.white_std_m, 1e-4)
    for _ in range(40):
        E1, E2, E3, Ee = _observer_error_tf(w, l1, l2, l3, eps, sig_e, noise.white_std_m)
        new = math.sqrt(float((np.abs(Ee) ** 2 * S * dw).sum()))
        if abs(new - sig_e) < 1e-4 * sig_e:
            break
        sig_e = 0.5 * (sig_e + new)
    Q = c1 * E1 + E2 + tau * (c1 * E2 + E3)  # noise part of sigma before the loop acts
    R = -c1 * E2 - E3 - tau * c1 * E3  # noise part of u's equivalent control
    jw = 1j * w
    G = lag.response(w) * np.exp(-jw * d_extra)
    cyc = predict_cycle(k1, k2, c1, lag, rate_hz=rate_hz, pose_rate_hz=noise.pose_rate_hz,
                        pose_delay_s=noise.pose_delay_s, lead_s=tau)
    A = cyc.s_amp if cyc.exists else 0.0
    sig_s = 0.0
    wc = 2 * math.pi * cyc.freq_hz if cyc.exists else 1.0
    u_noise = 0.0
    for _ in range(iterations):
        n1A, n1S = _didf(0.5, A, sig_s)
        n0A, n0S = _didf(0.0, A, sig_s)
        K = k1 * float(n1S) + k2 * float(n0S) / jw if sig_s > 0 else (
            sta_incremental_gain(max(A, 1e-9), w, k1, k2))
        # with the law's model a_m = M u: x [(jw)^2 (1 + tau c1 M + K tau M) + G c1 jw + G K S] =
        # G (R - K Q) n;  sigma = S x + tau M (jw)^2 x / G + Q n;  u = (jw)^2 x / G
        M, _, S_ = _lead_loop(jw, G, c1, tau)
        D = jw ** 2 * (1.0 + tau * c1 * M + K * tau * M) + G * c1 * jw + G * K * S_
        X = G * (R - K * Q) / D
        Sn = S_ * X + tau * M * jw ** 2 * X / G + Q
        U = jw ** 2 * X / G
        sig_s_new = math.sqrt(float((np.abs(Sn) ** 2 * S * dw).sum()))
        u_noise = math.sqrt(float((np.abs(U) ** 2 * S * dw).sum()))
        sig_s = 0.5 * (sig_s + sig_s_new) if sig_s > 0 else sig_s_new
        A, wc = _cycle_with_dither(k1, k2, c1, lag, d_extra, sig_s, A, wc, tau)
    if A > 1e-9:
        jwc = 1j * wc
        Gc = lag.response(wc) * np.exp(-jwc * d_extra)
        Mc, Dc, _ = _lead_loop(jwc, Gc, c1, tau)
        x_amp = A * abs(Gc / (jwc * Dc * (1.0 + tau * c1 * Mc) * loop_w(wc, lag, c1, d_extra, tau)))
        u_amp = float(abs(jwc ** 2 / Gc) * x_amp)
        cyc = CyclePrediction(wc / (2 * math.pi), A, u_amp, float(x_amp), math.degrees(math.atan(u_amp / G_MPS2)))
    else:
        cyc = CyclePrediction(float("nan"), 0.0, 0.0, 0.0, 0.0, exists=False)
    if cyc.exists and cyc.u_amp_mps2 < 0.05 * u_noise:  # the noise has quenched it (dither)
        cyc = CyclePrediction(float("nan"), 0.0, 0.0, 0.0, 0.0, exists=False)
    u_std = math.sqrt(cyc.u_amp_mps2 ** 2 / 2 + u_noise ** 2)
    band = (w > 2 * math.pi * 0.5) & (w < 2 * math.pi * 3.0)
    peak = float(w[band][np.argmax((np.abs(U) ** 2 * S)[band])] / (2 * math.pi))
    if cyc.exists and cyc.u_amp_mps2 ** 2 / 2 > u_noise ** 2:
        peak = cyc.freq_hz
    return ChatterPrediction(cyc, u_noise, u_std, sig_s, sig_e, peak)


def _cycle_with_dither(k1, k2, c1, lag, d_extra, sig_s, A0, w0, lead_s=0.0):
    """Harmonic balance with the noise as dither: (A, w), or (0, w0) when no cycle survives it."""
    ws = np.geomspace(0.3, 150.0, 600)
    W = loop_w(ws, lag, c1, d_extra, lead_s)
    target = -1.0 / W  # = N(A, w) = k1 n1A(A) - j k2 n0A(A) / w
    alpha, beta = np.real(target), -np.imag(target)
    As = np.geomspace(1e-6, 100.0, 300)
    n1A, _ = _didf(0.5, As, sig_s)
    n0A, _ = _didf(0.0, As, sig_s)
    re = k1 * n1A  # decreasing in A
    best = None
    # A(w) from the real part (interpolate the monotone table), then the imaginary residual
    order = np.argsort(re)
    Aw = np.interp(alpha, re[order], As[order], left=np.nan, right=np.nan)
    n0w = np.interp(Aw, As, n0A)
    res = beta - k2 * n0w / ws
    ok = np.isfinite(res[:-1]) & np.isfinite(res[1:]) & (np.sign(res[:-1]) != np.sign(res[1:])) & (alpha[:-1] > 0)
    idx = np.nonzero(ok)[0]
    if idx.size == 0:
        return 0.0, w0
    i = idx[0]
    f = res[i] / (res[i] - res[i + 1])
    wv = ws[i] * (ws[i + 1] / ws[i]) ** f
    Av = Aw[i] * (Aw[i + 1] / Aw[i]) ** f
    best = (float(Av), float(wv))
    return best


# ------------------------------------------------------------------------------ gain selection
@dataclass(frozen=True)
class Design:
    gains: AxisGains
    sta_rate_bound_mps3: float  # C: k1 = 1.5 sqrt(C), k2 = 1.1 C
    observer_rate_bound_mps3: float  # L of the observer's lambdas
    prediction: ChatterPrediction
    feasible: bool


def design_gains(lag: LagModel, noise: NoiseModel, *, u_std_bound_mps2: float = 0.5,
                 observer_rate_bound_mps3: float = 2.0, c1: float = 1.5, rate_hz: float = 100.0,
                 sta_grid=None, lead_s: float = 0.0, base: AxisGains | None = None) -> Design:
    """Gains for a loop with this lag and this noise: the observer from the disturbance-rate bound
    it must follow (its lambdas, Levant's formulas), eps from the noise, and the largest
    super-twisting rate bound C whose predicted oscillation of u (cycle and noise, per axis) stays
    under the bound.

    The trade-off: the STA's C is the rate of the perturbation that s still rejects in finite time
    once the observer has left it behind (an unmodelled gust, a disturbance faster than the
    observer's L); the cycle's amplitude grows linearly with C (homogeneity: the frequency depends
    on k1^2/k2, c1 and the lag only) and the noise response with it. So C is as large as the
    bound allows, and the steady disturbance is left to the observer, whose input is the true
    acceleration and which is therefore lag-free."""
    Lo = float(observer_rate_bound_mps3)
    # eps stays at the discretization floor: a sat() as wide as the noise makes the disturbance
    # estimate lag (0.29 vs 0.04 m/s^2 RMS on the paper's disturbance) and removes no chattering
    if base is None:
        base = AxisGains.from_bound(Lo, c1=c1, dt_s=1.0 / rate_hz, lead_s=lead_s)
    else:
        Lo = float(base.lambda3) / 1.1
    grid = np.geomspace(4.0, 0.01, 41) if sta_grid is None else np.asarray(sta_grid, float)
    last = None
    for C in grid:
        g = replace(base, k1=1.5 * math.sqrt(C), k2=1.1 * C, w_max_mps2=base.w_max_mps2)
        p = predict_chatter(g, lag, noise, rate_hz=rate_hz)
        last = Design(g, float(C), Lo, p, p.u_std_mps2 <= u_std_bound_mps2)
        if last.feasible:
            return last
    return last


# ------------------------------------------------------------------------------ identification
@dataclass(frozen=True)
class LagFit:
    model: LagModel
    rms_rad: float  # residual of the fit
    r2: float


def simulate_lag(lag: LagModel, t_s, u, *, tau=None, zeta=None, delay=None) -> np.ndarray:
    """The lag's response to the input u sampled at t_s (held between samples); with tau, zeta,
    delay arrays of shape (N,), N candidate models at once: (N, K)."""
    t = np.asarray(t_s, float)
    u = np.asarray(u, float)
    dt = float(np.median(np.diff(t)))
    n = 1 if tau is None else int(np.size(tau))
    st = _LagState.make(lag, n, dt, tau, zeta, delay)
    y = np.empty((n, u.size))
    for k in range(u.size):
        y[:, k] = st.z[:, 0]
        st.step(np.full(n, u[k]))
    return y[0] if tau is None else y


def fit_inner_loop(t_s, setpoint_rad, attitude_rad, *, second_order: bool = False,
                   delays_s=np.arange(0.0, 0.101, 0.01), taus_s=np.geomspace(0.03, 0.6, 40),
                   zetas=np.linspace(0.35, 1.0, 14)) -> LagFit:
    """Least-squares fit of the inner loop from logged (t, tilt setpoint, attitude), a grid over
    the delay, the time constant (and the damping), all candidates simulated at once. Resample the
    log to a uniform step first; the setpoint must move (a flight's own setpoints do; a hover alone
    identifies nothing)."""
    t = np.asarray(t_s, float)
    sp = np.asarray(setpoint_rad, float)
    att = np.asarray(attitude_rad, float)
    if t.ndim != 1 or t.size < 20 or sp.shape != t.shape or att.shape != t.shape:
        raise ValueError("fit_inner_loop needs three equal 1-D series of at least 20 samples")
    if np.ptp(sp) < 1e-3:
        raise ValueError("the tilt setpoint does not move: nothing to identify from")
    dt = np.diff(t)
    if np.any(dt <= 0) or np.ptp(dt) > 0.05 * np.median(dt):
        raise ValueError("resample the log to a uniform, increasing time step before fitting")
    zs = np.asarray(zetas, float) if second_order else np.array([np.nan])
    D, Z, TAU = (a.ravel() for a in np.meshgrid(np.asarray(delays_s, float), zs, np.asarray(taus_s, float),
                                                  indexing="ij"))
    proto = LagModel(0.1, 0.0, 0.7 if second_order else None)
    yhat = simulate_lag(proto, t, sp, tau=TAU, zeta=None if not second_order else Z, delay=D)
    rms = np.sqrt(np.mean((yhat - att[None]) ** 2, axis=1))
    i = int(np.argmin(rms))
    lag = LagModel(float(TAU[i]), float(D[i]), float(Z[i]) if second_order else None)
    r = float(rms[i])
    r2 = 1.0 - r ** 2 / max(1e-18, float(np.var(att)))
    return LagFit(lag, r, r2)


def position_noise_from_innovations(innovation_m, dt_s: float, *, slow_tau_s: float = 5.0) -> NoiseModel:
    """The white part of the position noise from the observer's innovations (measurement minus the
    prediction for it, one axis, in flight): their lag-1 differences are dominated by the white
    part, var(diff) = 2 sigma_w^2 (the slow part moves little in one step). The slow part's std is
    what remains of the innovations' variance, a lower bound: the observer tracks most of it."""
    e = np.asarray(innovation_m, float)
    if e.ndim != 1 or e.size < 10:
        raise ValueError("innovations: a 1-D series of at least 10 samples")
    e = e - e.mean()
    d = np.diff(e)
    white = float(np.sqrt(max(0.0, np.mean(d ** 2) / 2.0)))
    slow = float(np.sqrt(max(0.0, np.var(e) - white ** 2)))
    return NoiseModel(white_std_m=white, slow_std_m=slow, slow_tau_s=slow_tau_s, pose_rate_hz=1.0 / dt_s)
