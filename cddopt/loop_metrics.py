"""Margins of the loop a drive runs: crossovers, GM, PM, delay margin, M_S, M_T.

The loop is broken at the plant input (docs/model.md §3, :mod:`cddopt.drive`)::

    sampled (T_s):   L(z) = C(z) · F(z) · z^(−d) · P_zoh(z),   z = exp(jω T_s), ω ≤ π/T_s
    continuous:      L(s) = C(s) · F(s) · G_i(s) · P(s),       s = jω

C the PID from the error to F_u (the feedback path; set-point weights do not enter),
as the sampled kernels compute it: ``C(z) = K_P + K_I T_s/(z − 1) + K_D ω_d (z − 1)/(z −
a)``, a = exp(−ω_d T_s) (:mod:`cddopt.controllers`); F the filter chain (Tustin,
prewarped); d the computation delay; P_zoh the ZOH equivalent of the current loop G_i in
series with the plant P (F_m → encoder x_m − x_c, frozen at one length).

Definitions, on a dense frequency grid (log-spaced, plus a fine band around every
lightly damped plant pole and notch), refined at each crossing by a root finder:

* **gain crossovers** ω_c,i: every frequency where |L| crosses 1; at each, the phase
  margin PM_i = 180° + ∠L (wrapped to (−180°, 180°]) and the delay margin
  DM_i = (PM_i mod 360°)/ω_c,i, the smallest extra loop delay that puts L on −1 there.
  Reported: the first and the last crossover, the smallest PM and the smallest DM.
  More than one crossover (|L| rising above 1 again at a beam or frame mode) is
  reported as such, with the margins at each.
* **phase crossovers**: where L crosses the negative real axis (∠L = −180°), including
  the Nyquist frequency of a sampled loop when L is real and negative there.
  GM = the smallest 1/|L| > 1 (the margin of a gain increase), the gain-reduction
  margin the largest 1/|L| < 1 (a PID on a double integrator is conditionally
  stable), as in :func:`cddopt.metrics.loop_margins`.
* **M_S** = max |1/(1 + L)|, **M_T** = max |L/(1 + L)|, refined around the grid peak.
* **stable**: the closed-loop poles (eigenvalues of the interconnection) inside the unit
  circle (sampled) or the open left half-plane (continuous).

References
----------
K. J. Åström, R. M. Murray, *Feedback Systems*, 2nd ed., §10.3 (stability margins,
delay margin), §12.2 (sensitivity peaks M_S, M_T); G. F. Franklin, J. D. Powell,
M. Workman, *Digital Control of Dynamic Systems*, §4.3.3 (ZOH equivalent).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cddopt.drive import (
    Drive,
    StateSpace,
    canonical_realisation,
    current_loop_ss,
    delay_ss,
    discretise_section,
    filter_sections,
    series,
)
from cddopt.errors import ParameterError
from cddopt.metrics import GM_NOISE_FLOOR

__all__ = [
    "Crossover",
    "LoopMargins",
    "MarginsOverLengths",
    "SampledLoop",
    "SensitivityPeaks",
    "loop_margins_at",
    "margins_over_lengths",
    "pid_loop_ss",
    "sampled_loop",
]

#: Lowest frequency of the grid, Hz: below every crossover of a position loop of this
#: class (|L| ≫ 1 there from the integrator and the rigid body).
F_MIN_HZ: float = 0.05
#: Highest frequency of a continuous loop's grid, Hz (20 kHz: above every mode of the
#: model and the derivative filter).
F_MAX_CONTINUOUS_HZ: float = 2e4
#: Points of the log-spaced base grid.
N_BASE: int = 900


@dataclass(frozen=True, slots=True)
class Crossover:
    """One gain crossover (|L| = 1): Hz, degrees, s."""

    freq_hz: float
    phase_margin_deg: float
    delay_margin_s: float


@dataclass(frozen=True, slots=True)
class LoopMargins:
    """Margins of the loop frozen at one length (module notes for the definitions).

    ``gain_margin`` and ``gain_reduction_margin`` are linear factors; ``inf`` / 0 when
    there is no phase crossover of that kind.  ``crossovers`` in ascending frequency;
    ``phase_margin_deg``, ``delay_margin_s`` are the smallest over them (inf if none).
    """

    length: float
    sampled: bool
    stable: bool
    crossovers: tuple[Crossover, ...]
    gain_margin: float
    gain_margin_freq_hz: float
    gain_reduction_margin: float
    phase_margin_deg: float
    delay_margin_s: float
    m_s: float
    m_s_freq_hz: float
    m_t: float

    @property
    def first_crossover_hz(self) -> float:
        return self.crossovers[0].freq_hz if self.crossovers else math.nan

    @property
    def last_crossover_hz(self) -> float:
        return self.crossovers[-1].freq_hz if self.crossovers else math.nan

    @property
    def n_crossovers(self) -> int:
        return len(self.crossovers)

    @property
    def gain_margin_db(self) -> float:
        g = self.gain_margin
        return math.inf if math.isinf(g) else 20.0 * math.log10(g)

    def as_dict(self) -> dict[str, float]:
        """Scalars for the tables and the cache (crossover lists as arrays)."""
        return {"length": self.length, "sampled": float(self.sampled),
                "stable": float(self.stable),
                "first_crossover_hz": self.first_crossover_hz,
                "last_crossover_hz": self.last_crossover_hz,
                "n_crossovers": float(self.n_crossovers),
                "gain_margin_db": self.gain_margin_db,
                "gain_margin_freq_hz": self.gain_margin_freq_hz,
                "gain_reduction_margin": self.gain_reduction_margin,
                "phase_margin_deg": self.phase_margin_deg,
                "delay_margin_s": self.delay_margin_s, "m_s": self.m_s,
                "m_s_freq_hz": self.m_s_freq_hz, "m_t": self.m_t}


# --------------------------------------------------------------------------- the loop
def pid_loop_ss(kp: float, ki: float, kd: float, derivative_omega: float,
                sample_period: float | None) -> StateSpace:
    """The PID from the error e (m) to F_u (N), continuous or as the sampled kernels run
    it (states z_i, z_d, diagonal A; module notes).  A state whose gain is zero (K_I = 0
    or K_D = 0) is left out: it is unobservable and would count as a pole on the
    stability boundary."""
    w = float(derivative_omega)
    if sample_period is None:
        a_i, a_d, b_i, b_d = 0.0, -w, 1.0, w
    else:
        a = math.exp(-w * sample_period)
        a_i, a_d, b_i, b_d = 1.0, a, sample_period, 1.0 - a
    keep = [k for k, g in ((0, ki), (1, kd)) if g != 0.0]
    A = np.diag(np.array([a_i, a_d])[keep])
    return StateSpace(A, np.array([b_i, b_d])[keep], np.array([ki, -kd * w])[keep],
                      float(kp + kd * w), sample_period)


#: Plant poles with |s| below this (rad/s) form the rigid-body block (the double
#: integrator of the moving mass, a Jordan block: not diagonalisable).
RIGID_OMEGA: float = 1e-2


@dataclass(frozen=True, slots=True)
class ModalForm:
    """A SISO realisation as a small rigid-body block plus distinct simple poles.

    ``G(λ) = c_r (λ I − A_r)⁻¹ b_r + Σ_i r_i / (λ − μ_i) + D``: evaluated in O(n) per
    frequency (the hot path of the margins).  Built from a continuous realisation by a
    sorted Schur form and a Sylvester decoupling (Golub & Van Loan §7.6); ``dt`` set:
    the ZOH equivalent of each block (``μ → exp(μ T_s)``, ``r → r (exp(μ T_s) − 1)/μ``).
    """

    A_r: np.ndarray
    b_r: np.ndarray
    c_r: np.ndarray
    mu: np.ndarray
    residue: np.ndarray
    D: complex
    dt: float | None = None

    @classmethod
    def from_ss(cls, ss: StateSpace) -> ModalForm:
        from scipy.linalg import schur, solve_sylvester

        A = np.asarray(ss.A, float)
        T, Q, k = schur(A.astype(complex), output="complex",
                        sort=lambda x: abs(x) < RIGID_OMEGA)
        b = Q.conj().T @ ss.B
        c = ss.C @ Q
        if 0 < k < A.shape[0]:
            X = solve_sylvester(T[:k, :k], -T[k:, k:], -T[:k, k:])
            c = np.concatenate([c[:k], c[:k] @ X + c[k:]])  # c S
            b = np.concatenate([b[:k] - X @ b[k:], b[k:]])  # S⁻¹ b
        mu, V = np.linalg.eig(T[k:, k:])
        if V.size and np.linalg.cond(V) > 1e8:
            raise ParameterError("the plant has repeated non-rigid poles: no modal form")
        res = (c[k:] @ V) * np.linalg.solve(V, b[k:]) if V.size else np.zeros(0, complex)
        return cls(T[:k, :k], b[:k], c[:k], mu, res, complex(ss.D), None)

    def zoh(self, ts: float) -> ModalForm:
        k = self.A_r.shape[0]
        AT = self.A_r * ts
        if k and np.max(np.abs(AT)) < 0.1:  # the rigid block: its (exact) Taylor series
            E, G, P = np.eye(k, dtype=complex), np.eye(k, dtype=complex) * ts, np.eye(k)
            for j in range(1, 12):
                P = P @ AT / j
                E = E + P
                G = G + P * ts / (j + 1)
            Er, gr = E, G @ self.b_r
        else:
            from scipy.linalg import expm

            M = np.zeros((k + 1, k + 1), complex)
            M[:k, :k] = self.A_r
            M[:k, k] = self.b_r
            X = expm(M * ts)
            Er, gr = X[:k, :k], X[:k, k]
        ez = np.exp(self.mu * ts)
        small = np.abs(self.mu) * ts < 1e-12
        gain = np.where(small, ts, (ez - 1.0) / np.where(small, 1.0, self.mu))
        return ModalForm(Er, gr, self.c_r, ez, self.residue * gain, self.D, ts)

    def lam(self, freq_hz) -> np.ndarray:
        w = 2 * math.pi * np.atleast_1d(np.asarray(freq_hz, float))
        return np.exp(1j * w * self.dt) if self.dt else 1j * w

    def response(self, freq_hz) -> np.ndarray:
        lam = self.lam(freq_hz)
        h = (self.residue[None, :] / (lam[:, None] - self.mu[None, :])).sum(axis=1) + self.D
        k = self.A_r.shape[0]
        if k == 1:
            h = h + self.c_r[0] * self.b_r[0] / (lam - self.A_r[0, 0])
        elif k == 2:  # the double integrator: (λI − A_r)⁻¹ by its adjugate
            (a, b), (c, d) = self.A_r
            p, q = lam - a, lam - d
            det = p * q - b * c
            x0 = (q * self.b_r[0] + b * self.b_r[1]) / det
            x1 = (c * self.b_r[0] + p * self.b_r[1]) / det
            h = h + self.c_r[0] * x0 + self.c_r[1] * x1
        elif k:
            M = lam[:, None, None] * np.eye(k) - self.A_r
            x = np.linalg.solve(M, np.broadcast_to(self.b_r, (lam.size, k))[..., None])
            h = h + x[..., 0] @ self.c_r
        return h

    def state_space(self) -> StateSpace:
        """A (complex) realisation: block-diagonal rigid block and poles."""
        k, n = self.A_r.shape[0], self.mu.size
        A = np.zeros((k + n, k + n), complex)
        A[:k, :k] = self.A_r
        A[k:, k:] = np.diag(self.mu)
        return StateSpace(A, np.concatenate([self.b_r, self.residue]),
                          np.concatenate([self.c_r, np.ones(n)]), self.D, self.dt)


@dataclass(frozen=True, slots=True)
class SampledLoop:
    """The broken loop at one length: its factors.

    ``controller`` (PID · filters, then the delay z^(−d) when sampled) is a realisation;
    ``plant`` (current loop · plant, ZOH when sampled) a :class:`ModalForm`; L = plant ∘
    controller.  ``resonances``: lightly damped poles and zeros (Hz, ζ) where the grid is
    refined.
    """

    length: float
    pid: StateSpace
    filters: tuple
    delay_samples: int
    plant: ModalForm
    resonances: tuple[tuple[float, float], ...]

    @property
    def dt(self) -> float | None:
        return self.plant.dt

    def response(self, freq_hz) -> np.ndarray:
        """L at ``freq_hz`` (Hz)."""
        lam = self.plant.lam(freq_hz)
        A, B, C, D = self.pid[:4]  # PID: two decoupled states (z_i, z_d), diagonal A
        h = (C * B / (lam[:, None] - np.diag(A))).sum(axis=1) + D
        for num, den in self.filters:
            h = h * np.polyval(num, lam) / np.polyval(den, lam)
        if self.delay_samples:
            h = h * lam ** (-self.delay_samples)
        return h * self.plant.response(freq_hz)

    def controller_ss(self) -> StateSpace:
        ctrl = self.pid
        for num, den in self.filters:
            ctrl = series(ctrl, canonical_realisation(np.asarray(num, float),
                                                      np.asarray(den, float), self.dt))
        if self.dt:
            ctrl = series(ctrl, delay_ss(self.delay_samples, self.dt))
        return ctrl

    def closed_loop_poles(self) -> np.ndarray:
        """Poles of the unity negative feedback around L (z or s)."""
        return np.linalg.eigvals(self.closed_loop_matrix())

    def closed_loop_matrix(self) -> np.ndarray:
        """The state matrix of the unity negative feedback around L."""
        c, p = self.controller_ss(), self.plant.state_space()
        n1, n2 = c.A.shape[0], p.A.shape[0]
        A = np.zeros((n1 + n2, n1 + n2), complex)  # L = p ∘ c, D_p = 0 (strictly proper)
        if abs(p.D) > 0:
            raise ParameterError("the plant must be strictly proper (no feedthrough)")
        A[:n1, :n1] = c.A
        A[:n1, n1:] = -np.outer(c.B, p.C)
        A[n1:, :n1] = np.outer(p.B, c.C)
        A[n1:, n1:] = p.A - c.D * np.outer(p.B, p.C)
        return A

    def stable(self) -> bool:
        p = self.closed_loop_poles()
        return bool(np.all(np.abs(p) < 1.0)) if self.dt else bool(np.all(p.real < 0.0))


def _resonances(A: np.ndarray, zeta_max: float = 0.3) -> list[tuple[float, float]]:
    ev = np.linalg.eigvals(A)
    ev = ev[ev.imag > 0]
    w = np.abs(ev)
    z = -ev.real / np.maximum(w, 1e-300)
    return [(float(wi / (2 * math.pi)), float(zi)) for wi, zi in zip(w, z, strict=True)
            if zi < zeta_max]


def sampled_loop(plant_ss: tuple, gains: Sequence[float], derivative_omega: float,
                 drive: Drive, length: float, first_mode: float | None = None
                 ) -> SampledLoop:
    """Assemble the broken loop of the drive at one length.

    Parameters
    ----------
    plant_ss : tuple (A, B, C, D)
        F_m (N) → encoder (m) frozen at ``length`` (e.g.
        :meth:`cddopt.closed_loop.ClosedLoopModel.plant_to_encoder`).
    gains : (K_P, K_I, K_D)
        At this length (N/m, N/(m s), N s/m).
    derivative_omega : float
        ω_d, rad/s.
    drive : Drive
    length : float
        m (reported).
    first_mode : float, optional
        First-mode frequency, Hz, for a scheduled notch.
    """
    A, B, C, D = (np.asarray(m, float) for m in plant_ss)
    P = StateSpace(A, B.reshape(-1), C.reshape(-1), float(np.squeeze(D)))
    P = ModalForm.from_ss(series(current_loop_ss(drive), P))
    ts = drive.sample_period
    kp, ki, kd = (float(g) for g in gains)
    sections = filter_sections(drive, first_mode)
    if ts is None:
        filt = tuple((np.asarray(s.num, float), np.asarray(s.den, float)) for s in sections)
    else:
        P = P.zoh(ts)
        filt = tuple(_tf(discretise_section(s, ts, "tustin")) for s in sections)
    res = _resonances(A) + [(s.prewarp_omega / (2 * math.pi), poly[1] / (2 * s.prewarp_omega))
                            for s in sections if s.name == "notch" for poly in (s.num, s.den)]
    return SampledLoop(float(length), pid_loop_ss(kp, ki, kd, derivative_omega, ts), filt,
                       drive.delay_samples if ts is not None else 0, P, tuple(res))


def _tf(ss: StateSpace) -> tuple[np.ndarray, np.ndarray]:
    """num, den (descending powers) of a section's canonical realisation."""
    den = np.poly(ss.A)
    n = ss.A.shape[0]
    # observable canonical form: num = D den + [0, B]
    num = ss.D * den + np.concatenate([[0.0], ss.B]) if n else np.array([ss.D])
    return num, den


# --------------------------------------------------------------------------- margins
def _grid(loop: SampledLoop) -> np.ndarray:
    f_hi = 0.5 / loop.dt if loop.dt else F_MAX_CONTINUOUS_HZ
    parts = [np.geomspace(F_MIN_HZ, f_hi, N_BASE)]
    for f, z in loop.resonances:
        zz = max(z, 1e-4)
        parts.append(f * (1.0 + np.linspace(-6.0, 6.0, 61) * zz))
    g = np.unique(np.concatenate(parts))
    return g[(g >= F_MIN_HZ) & (g <= f_hi)]


def _roots(fun, a: np.ndarray, b: np.ndarray, n_iter: int = 40) -> np.ndarray:
    """Roots of ``fun`` (vectorised over frequencies) in the brackets [a_i, b_i], where
    it changes sign: the Illinois variant of regula falsi, all brackets at once, to a
    relative width of 1e-11 (each step is one call of ``fun`` on every bracket)."""
    a, b = np.array(a, float), np.array(b, float)
    fa, fb = fun(a), fun(b)
    side = np.zeros(a.shape, int)
    for _ in range(n_iter):
        if a.size == 0 or np.all(b - a <= 1e-11 * b):
            break
        c = (a * fb - b * fa) / (fb - fa)
        c = np.where(np.isfinite(c) & (c > a) & (c < b), c, 0.5 * (a + b))
        fc = fun(c)
        left = np.sign(fc) == np.sign(fa)
        # Illinois: halve the retained end's value when the same end is kept twice
        fb = np.where(left & (side == 1), 0.5 * fb, fb)
        fa = np.where(~left & (side == -1), 0.5 * fa, fa)
        a, fa = np.where(left, c, a), np.where(left, fc, fa)
        b, fb = np.where(left, b, c), np.where(left, fb, fc)
        side = np.where(left, 1, -1)
        hit = fc == 0
        a, b = np.where(hit, c, a), np.where(hit, c, b)
    return np.where(np.abs(fa) < np.abs(fb), a, b)


def _gain_crossovers(loop: SampledLoop, f: np.ndarray, Lf: np.ndarray
                     ) -> tuple[Crossover, ...]:
    lm = np.log(np.abs(Lf))
    idx = np.nonzero(np.sign(lm[:-1]) * np.sign(lm[1:]) < 0)[0]
    fc = _roots(lambda x: np.log(np.abs(loop.response(x))), f[idx], f[idx + 1])
    pm = 180.0 + np.degrees(np.angle(loop.response(fc))) if fc.size else fc
    pm = (pm + 180.0) % 360.0 - 180.0  # [−180°, 180°), as python-control
    dm = np.radians(pm % 360.0) / (2 * math.pi * fc)
    return tuple(Crossover(float(x), float(p), float(d)) for x, p, d in zip(fc, pm, dm,
                                                                           strict=True))


def _phase_crossovers(loop: SampledLoop, f: np.ndarray, Lf: np.ndarray
                      ) -> list[tuple[float, float]]:
    """``(freq_hz, |L|)`` where L crosses the negative real axis."""
    im = Lf.imag
    idx = np.nonzero((np.sign(im[:-1]) * np.sign(im[1:]) < 0)
                     & ((Lf[:-1].real < 0) | (Lf[1:].real < 0)))[0]
    fp = _roots(lambda x: loop.response(x).imag, f[idx], f[idx + 1])
    Lp = loop.response(fp) if fp.size else np.zeros(0, complex)
    out = [(float(x), float(abs(v))) for x, v in zip(fp, Lp, strict=True) if v.real < 0]
    if loop.dt and Lf[-1].real < 0:  # at Nyquist a sampled L is real
        out.append((float(f[-1]), abs(Lf[-1])))
    return out


def _peak(fun, f: np.ndarray, values: np.ndarray, sub_grid=None) -> tuple[float, float]:
    """The maximum of ``fun`` (vectorised) near the grid maximum: two rounds of a
    41-point sub-grid between the neighbours of the best point.  ``sub_grid(lo, hi)``:
    the sub-grid (default ``np.linspace(lo, hi, 41)``)."""
    i = int(np.argmax(values))
    best, fbest = float(values[i]), float(f[i])
    lo, hi = f[max(i - 1, 0)], f[min(i + 1, f.size - 1)]
    for _ in range(3):
        if hi <= lo:
            break
        sub = np.linspace(lo, hi, 41) if sub_grid is None else sub_grid(lo, hi)
        v = fun(sub)
        j = int(np.argmax(v))
        if v[j] > best:
            best, fbest = float(v[j]), float(sub[j])
        lo, hi = sub[max(j - 1, 0)], sub[min(j + 1, 40)]
    return best, fbest


def _peaks(fun, grids: list[np.ndarray], values: list[np.ndarray]) -> np.ndarray:
    """:func:`_peak` of K functions at once, bit for bit: ``fun`` maps (K, 41) frequencies
    to (K, 41) values (row k the k-th function's)."""
    n = len(grids)
    if n == 1:  # every fixed-length tuning's penalty: the same rounds and sub-grids as
        # the rows below (not numpy's scalar linspace: its last bits differ), on scalars
        return np.array([_peak(lambda x: fun(x[None])[0], grids[0], values[0],
                               lambda lo, hi: _linspace_rows(np.array([lo]),
                                                             np.array([hi]))[0])[0]])
    i = [int(np.argmax(v)) for v in values]
    best = np.array([float(v[j]) for v, j in zip(values, i, strict=True)])
    lo = np.array([f[max(j - 1, 0)] for f, j in zip(grids, i, strict=True)])
    hi = np.array([f[min(j + 1, f.size - 1)] for f, j in zip(grids, i, strict=True)])
    live = np.ones(n, dtype=bool)
    for _ in range(3):
        live &= hi > lo
        if not live.any():
            break
        # one linspace over all rows is the rows' own linspace while no step is zero
        sub = _linspace_rows(lo, hi) if live.all() else \
            np.array([np.linspace(a, b, 41) for a, b in zip(lo, hi, strict=True)])
        v = fun(sub)
        j = np.argmax(v, axis=1)
        r = np.arange(n)
        better = live & (v[r, j] > best)
        best = np.where(better, v[r, j], best)
        lo = np.where(live, sub[r, np.maximum(j - 1, 0)], lo)
        hi = np.where(live, sub[r, np.minimum(j + 1, 40)], hi)
    return best


_SUB_INDEX = np.arange(41, dtype=float).reshape(-1, 1)


def _linspace_rows(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``np.linspace(lo, hi, 41, axis=1)`` (K, 41): numpy's own steps (the 41 indices
    times (hi − lo)/40, plus lo, the last set to hi, the same (41, K) array transposed),
    without its argument handling — three of them per refinement, ~50 µs each against
    a refinement of ~0.3 ms on one length (measured: with the (1, ·) bookkeeping it was
    as costly as the three evaluations).  numpy's own call where a step is zero
    (its denormal branch); tests/test_tuning.py checks the two are the same."""
    step = (hi - lo) / 40
    if np.any(step == 0):
        return np.linspace(lo, hi, 41, axis=1)
    y = _SUB_INDEX * step
    y += lo
    y[-1, ...] = hi
    return y.T


def _batchable(loops: list[SampledLoop]) -> bool:
    """Whether :func:`_batched_s_abs` computes these loops' |S| (a sampled drive, the
    same filters and delay, plants with a double-integrator block and equal pole counts)."""
    a = loops[0]
    return a.dt is not None and all(
        lp.dt == a.dt and lp.delay_samples == a.delay_samples and lp.plant.A_r.shape == (2, 2)
        and lp.plant.mu.shape == a.plant.mu.shape and len(lp.filters) == len(a.filters)
        and all(np.array_equal(n1, n2) and np.array_equal(d1, d2)
                for (n1, d1), (n2, d2) in zip(lp.filters, a.filters, strict=True))
        for lp in loops)


def _stacked_plants(loops: list[SampledLoop]) -> dict[str, np.ndarray]:
    """The plants of :func:`_batchable` loops as arrays over the loops."""
    P = [lp.plant for lp in loops]
    Ar, br, cr = (np.array([p.A_r for p in P]), np.array([p.b_r for p in P]),
                  np.array([p.c_r for p in P]))
    ra, rb, rc, rd = (Ar[:, i, j][:, None] for i, j in ((0, 0), (0, 1), (1, 0), (1, 1)))
    # the frequency-independent factors of :func:`_batched_s_abs`, (K, 1) columns, once
    # here instead of at every round of every refinement (the same numbers: the same
    # elements, the same products)
    return {"res": np.array([p.residue for p in P])[:, None, :],
            "mu": np.array([p.mu for p in P])[:, None, :],
            "D": np.array([p.D for p in P])[:, None], "ra": ra, "rb": rb, "rc": rc, "rd": rd,
            "rbrc": rb * rc, "br0": br[:, 0:1], "br1": br[:, 1:2], "cr0": cr[:, 0:1],
            "cr1": cr[:, 1:2]}


def _batched_s_abs(a: SampledLoop, pid_a: np.ndarray, CB: np.ndarray, D: np.ndarray,
                   plants: dict[str, np.ndarray], F: np.ndarray) -> np.ndarray:
    """|S| = |1/(1 + L)| of K loops (:func:`_batchable`; ``a`` one of them, for the
    filters and delay) at frequencies F (K, m), Hz, with PID poles ``pid_a`` (2,),
    ``C · B`` (K, 2), ``D`` (K,) and the stacked plants: the operations of
    :meth:`SampledLoop.response` and :meth:`ModalForm.response`, row by row, so the
    same numbers."""
    lam = np.exp(1j * (2 * math.pi * F) * a.dt)
    h = (CB[:, None, :] / (lam[..., None] - pid_a[None, None, :])).sum(axis=2) + D[:, None]
    for num, den in a.filters:
        h = h * np.polyval(num, lam) / np.polyval(den, lam)
    if a.delay_samples:
        h = h * lam ** (-a.delay_samples)
    P = plants  # :func:`_stacked_plants`
    g = (P["res"] / (lam[..., None] - P["mu"])).sum(axis=2) + P["D"]
    rb, rc, br0, br1 = P["rb"], P["rc"], P["br0"], P["br1"]
    p_, q_ = lam - P["ra"], lam - P["rd"]
    det = p_ * q_ - P["rbrc"]
    x0 = (q_ * br0 + rb * br1) / det
    x1 = (rc * br0 + p_ * br1) / det
    g = g + P["cr0"] * x0 + P["cr1"] * x1
    return np.abs(1.0 / (1.0 + h * g))


def loop_margins_at(loop: SampledLoop, freq_hz: np.ndarray | None = None) -> LoopMargins:
    """All margins of a broken loop (module notes for the definitions)."""
    f = _grid(loop) if freq_hz is None else np.asarray(freq_hz, float)
    Lf = loop.response(f)
    cross = _gain_crossovers(loop, f, Lf)
    gms = [(1.0 / a, fp) for fp, a in _phase_crossovers(loop, f, Lf) if a > 0]
    gms = [(g, fp) for g, fp in gms if g < GM_NOISE_FLOOR]
    up = [(g, fp) for g, fp in gms if g > 1.0]
    down = [g for g, _ in gms if g < 1.0]
    gm, f_gm = min(up) if up else (math.inf, math.nan)

    def s_abs(x):
        return np.abs(1.0 / (1.0 + loop.response(x)))

    def t_abs(x):
        L = loop.response(x)
        return np.abs(L / (1.0 + L))

    m_s, f_ms = _peak(s_abs, f, np.abs(1.0 / (1.0 + Lf)))
    m_t, _ = _peak(t_abs, f, np.abs(Lf / (1.0 + Lf)))
    return LoopMargins(
        length=loop.length, sampled=loop.dt is not None, stable=loop.stable(),
        crossovers=cross, gain_margin=float(gm), gain_margin_freq_hz=float(f_gm),
        gain_reduction_margin=float(max(down)) if down else 0.0,
        phase_margin_deg=min((c.phase_margin_deg for c in cross), key=abs, default=math.inf),
        delay_margin_s=min((c.delay_margin_s for c in cross), default=math.inf),
        m_s=m_s, m_s_freq_hz=f_ms, m_t=m_t)


# --------------------------------------------------------------------------- over lengths
#: Worst value of each margin over a length grid: (field, "min" | "max").
WORST: tuple[tuple[str, str], ...] = (
    ("gain_margin_db", "min"), ("phase_margin_deg", "min"), ("delay_margin_s", "min"),
    ("m_s", "max"), ("m_t", "max"), ("first_crossover_hz", "min"),
    ("last_crossover_hz", "max"), ("n_crossovers", "max"))


@dataclass(frozen=True, slots=True)
class MarginsOverLengths:
    """Margins at every length of a frozen grid, and the worst of each with its length."""

    lengths: np.ndarray
    margins: tuple[LoopMargins, ...]

    @property
    def stable(self) -> bool:
        return all(m.stable for m in self.margins)

    def column(self, name: str) -> np.ndarray:
        return np.array([m.as_dict()[name] for m in self.margins], dtype=float)

    def worst(self) -> dict[str, float]:
        """``{name: worst value, name + "_length": where}`` for every :data:`WORST`
        field (NaN, e.g. no crossover, ignored), plus ``stable_all``."""
        out: dict[str, float] = {"stable_all": float(self.stable)}
        for name, kind in WORST:
            v = self.column(name)
            ok = ~np.isnan(v)
            if not np.any(ok):
                out[name], out[name + "_length"] = math.nan, math.nan
                continue
            i = int(np.nanargmin(v) if kind == "min" else np.nanargmax(v))
            out[name], out[name + "_length"] = float(v[i]), float(self.lengths[i])
        return out


def margins_over_lengths(model, gains, drive: Drive, lengths: Sequence[float],
                         first_mode=None) -> MarginsOverLengths:
    """:func:`loop_margins_at` at each length with the design's (scheduled) gains.

    Parameters
    ----------
    model : cddopt.closed_loop.ClosedLoopModel
        Its controller gives the kind (LTI/LPV) and ω_d; its plant the frozen loops.
    gains : array_like
        3 (LTI) or 6 (LPV) gains.
    drive : Drive
    lengths : sequence of float
        m, inside the model's range.
    first_mode : callable, optional
        l (m) → first-mode frequency (Hz) for a scheduled notch
        (e.g. ``lambda l: cddopt.drive.first_mode_hz(beam, l)``).
    """
    from cddopt.controllers import expand_gains, gains_at_length

    g6 = expand_gains(gains, model.controller.kind)
    ls = np.asarray(model.check_lengths(np.asarray(lengths, float)), float)
    if drive.scheduled_notch and first_mode is None:
        raise ParameterError("a scheduled notch needs first_mode (l → Hz)")
    out = []
    for length in ls:
        fm = first_mode(float(length)) if drive.scheduled_notch else None
        loop = sampled_loop(model.plant_to_encoder(float(length)),
                            gains_at_length(g6, float(length)),
                            model.controller.derivative_omega, drive, float(length), fm)
        out.append(loop_margins_at(loop))
    ls.setflags(write=False)
    return MarginsOverLengths(ls, tuple(out))


# --------------------------------------------------------------------------- tuning
#: Largest imaginary part, relative to the entry's real part, that the real form of a
#: closed-loop basis matrix (:func:`_real_basis`) may drop.  Where a mode's conjugate
#: partner carries its residue's conjugate to rounding, as a real plant's does, the
#: parts left are ≤ 5e-12 (the shipped drive and tests/test_loop_metrics.py's 8 and 10 kHz
#: drives, r = 10-20 mm, 21 lengths); a modal form
#: whose eigenvectors are ill-conditioned has residues conjugate only to ~1e-6 (a
#: second-order current loop at 4 kHz), and there the complex basis is kept.
REAL_FORM_RTOL: float = 1e-10


def _real_basis(basis: np.ndarray, plants: Sequence[ModalForm]) -> np.ndarray | None:
    """The closed-loop basis (4, K, n, n) in real coordinates, or None if it has none.

    The plant's modal states come in conjugate pairs (x_j, x_k = x̄_j, μ_k = μ̄_j):
    x_j = y_j + i y_k, x_k = y_j − i y_k makes each pair's block, its input and output
    rows real (y_j = Re x_j, y_k = Im x_j); the controller's states and the rigid block
    are real already.  A similarity, applied to each of the four affine terms, so every
    gain set's closed loop has the complex one's poles (to rounding) — and LAPACK's real
    eigenvalue solver (dgeev) takes a third of the complex one's time on these 14 × 14
    matrices (0.49 against 1.55 ms for 21 lengths; the penalty's largest single cost).
    None — the complex basis is kept — when a mode has no conjugate partner or the
    transformed matrices keep an imaginary part above :data:`REAL_FORM_RTOL`."""
    n = basis.shape[-1]
    out = np.empty(basis.shape, float)
    for i, p in enumerate(plants):
        mu = np.asarray(p.mu)
        off = n - mu.size  # the controller's states and the rigid block come first
        T, Tinv = np.eye(n, dtype=complex), np.eye(n, dtype=complex)
        free = set(range(mu.size))
        for j in range(mu.size):
            if j not in free or mu[j].imag == 0.0:
                continue
            free.discard(j)
            cands = [k for k in free if mu[k].imag * mu[j].imag < 0.0]
            if not cands:
                return None
            k = min(cands, key=lambda c: abs(mu[c] - np.conj(mu[j])))
            if abs(mu[k] - np.conj(mu[j])) > 1e-9 * abs(mu[j]):
                return None
            free.discard(k)
            a, b = off + j, off + k
            T[np.ix_([a, b], [a, b])] = [[1.0, 1j], [1.0, -1j]]
            Tinv[np.ix_([a, b], [a, b])] = [[0.5, 0.5], [-0.5j, 0.5j]]
        R = Tinv @ basis[:, i] @ T  # (4, n, n)
        if np.any(np.abs(R.imag) > REAL_FORM_RTOL * np.abs(R.real)):
            return None
        out[:, i] = R.real
    return out


class SensitivityPeaks:
    """M_S of the drive's loop at every length of a grid, for any gains: the tuner's
    robustness penalty (:class:`cddopt.tuning.RobustnessPenalty`).

    Everything but the PID is gain-independent: the product F · z^(−d) · P of each
    length is evaluated once on that length's grid (:func:`loop_margins_at`'s grid), so
    a gain set costs one PID response per length, a maximum and its refinement (as
    :func:`loop_margins_at`: the same M_S as the verdict's).
    A length whose frozen loop (closed-loop poles) is unstable reports ``inf``.

    Parameters
    ----------
    model : cddopt.closed_loop.ClosedLoopModel
    drive : Drive
    lengths : sequence of float
        m.
    first_mode : callable, optional
        l → first-mode frequency (Hz), for a scheduled notch.
    """

    def __init__(self, model, drive: Drive, lengths: Sequence[float], first_mode=None) -> None:
        self.kind = model.controller.kind
        self.wd = float(model.controller.derivative_omega)
        self.ts = drive.sample_period
        self.lengths = np.asarray(model.check_lengths(np.asarray(lengths, float)), float)
        self._loops, self._f, self._lam, self._rest = [], [], [], []
        for length in self.lengths:
            fm = first_mode(float(length)) if drive.scheduled_notch else None
            loop = sampled_loop(model.plant_to_encoder(float(length)), (1.0, 0.0, 0.0),
                                self.wd, drive, float(length), fm)
            f = _grid(loop)
            self._loops.append(loop)
            self._f.append(f)
            self._lam.append(loop.plant.lam(f))
            self._rest.append(loop.response(f))  # K_P = 1: F · delay · P
        self._cl = self._closed_loop_basis()
        self._plants = _stacked_plants(self._loops) if _batchable(self._loops) else None
        # z (or s) and F · delay · P of every length as (K, m) arrays when the grids have
        # one size: |S| of all lengths in one pass per operation (:meth:`profile`), the
        # same element-wise operations as length by length, so the same numbers; the
        # length-by-length loop was most of the penalty's time outside the eigenvalues
        # (21 lengths: ~10 numpy calls each per gain set)
        one_size = len({f.size for f in self._f}) == 1
        pid = pid_loop_ss(1.0, 1.0, 1.0, self.wd, self.ts)  # the PID's B and poles
        self._pid_unit = (pid.B, np.diag(pid.A))
        self._plants_cache: dict[tuple[int, ...], dict[str, np.ndarray]] = {}
        # (the PID's gain-independent differences of z (or s), F · delay · P)
        self._stack = (*self._pid_terms(np.array(self._lam)), np.array(self._rest)
                       ) if one_size else None

    def _closed_loop_basis(self) -> np.ndarray | None:
        """(4, K, n, n): the closed-loop matrix of every length as ``A_0 + K_P A_P + K_I
        A_I + K_D A_D`` (:meth:`SampledLoop.closed_loop_poles`'s matrix is affine in the
        gains: they enter the PID's C and D only, each once), from four gain sets with
        both PID states kept; None when the lengths' matrices differ in size."""
        mats = []
        for g in ((1.0, 1.0, 1.0), (2.0, 1.0, 1.0), (1.0, 2.0, 1.0), (1.0, 1.0, 2.0)):
            mats.append([self._at(i, *g)[0].closed_loop_matrix()
                         for i in range(self.lengths.size)])
        if len({m.shape for row in mats for m in row}) != 1:
            return None
        m = np.array(mats)  # (4, K, n, n)
        d = m[1:] - m[0]  # A_P, A_I, A_D
        basis = np.concatenate([(m[0] - d.sum(axis=0))[None], d])
        real = _real_basis(basis, [lp.plant for lp in self._loops])
        return basis if real is None else real

    def _stable(self, gains: np.ndarray) -> np.ndarray:
        """Frozen-loop stability at every length for per-length gains (K, 3) > 0: the
        poles of all lengths in one batched eigenvalue call (bool per length), of the
        real form of the closed loop where it has one (:func:`_real_basis`)."""
        cl = self._cl
        A = cl[0] + np.einsum("kg,gknm->knm", gains, cl[1:])
        p = np.linalg.eigvals(A)
        return np.all(np.abs(p) < 1.0, axis=1) if self.ts else np.all(p.real < 0.0, axis=1)

    def _pid_terms(self, lam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The gain-independent differences of :meth:`_pid_of`: (λ − 1, λ − a) sampled,
        (λ, λ + ω_d) continuous."""
        if self.ts is None:
            return lam, lam + self.wd
        return lam - 1.0, lam - math.exp(-self.wd * self.ts)

    def _pid_of(self, u: np.ndarray, v: np.ndarray, kp, ki, kd) -> np.ndarray:
        """The PID's response from :meth:`_pid_terms` ``(u, v)``: kp + ki T_s / (λ − 1) +
        kd ω_d (λ − 1) / (λ − a) sampled, kp + ki / λ + kd ω_d λ / (λ + ω_d) continuous —
        the operations in that order, the sums in place (the same numbers)."""
        h = (ki / u) if self.ts is None else (ki * self.ts) / u
        d = (kd * self.wd) * u
        h += kp
        d /= v
        h += d
        return h

    def _pid(self, lam: np.ndarray, kp: float, ki: float, kd: float) -> np.ndarray:
        return self._pid_of(*self._pid_terms(lam), kp, ki, kd)

    def _at(self, i: int, kp: float, ki: float, kd: float) -> tuple[SampledLoop, np.ndarray]:
        """The loop of length ``i`` with these gains and |S| on its grid."""
        L = self._pid(self._lam[i], kp, ki, kd) * self._rest[i]
        base = self._loops[i]
        loop = SampledLoop(base.length, pid_loop_ss(kp, ki, kd, self.wd, self.ts),
                           base.filters, base.delay_samples, base.plant, base.resonances)
        return loop, np.abs(1.0 / (1.0 + L))

    def profile(self, gains, refine_above: float = 0.0
                ) -> tuple[np.ndarray, list[np.ndarray]]:
        """M_S at each length (inf where the frozen loop is unstable) and |S| on each
        length's grid (NaN where unstable: the same sizes for every gain set).  M_S is
        the grid peak refined as :func:`loop_margins_at` refines it: the verdict's
        value, not the grid's (which lies up to 0.3 % below it on 40 random gain sets × 5
        lengths, r = 12 mm, the paper's drive, and up to 1.4 % near the penalty's hinge
        in a pick-place run: :data:`cddopt.study.design.PENALTY_REFINE_FRACTION`) —
        where the grid peak is at least
        ``refine_above``; below it the grid peak is returned (the penalty's use: far
        below its hinge the refinement cannot change its excess, 0)."""
        from cddopt.controllers import expand_gains, gains_at_length

        g6 = expand_gains(gains, self.kind)
        k = np.array([gains_at_length(g6, float(length)) for length in self.lengths], float)
        batched = self._cl is not None and bool(np.all(k[:, 1:] != 0.0))
        if batched and self._stack is not None:
            return self._profile_stacked(k, refine_above)
        return self._profile_by_length(k, refine_above, batched)

    def _profile_by_length(self, k: np.ndarray, refine_above: float, batched: bool
                           ) -> tuple[np.ndarray, list[np.ndarray]]:
        """:meth:`profile` of the per-length gains ``k`` (K, 3), length by length."""
        stable = self._stable(k) if batched else None
        ms, prof, refine = np.empty(self.lengths.size), [], []
        for i, (kp, ki, kd) in enumerate(k):
            s_abs = np.abs(1.0 / (1.0 + self._pid(self._lam[i], kp, ki, kd) * self._rest[i]))
            loop = None if batched else self._at(i, kp, ki, kd)[0]
            if not (stable[i] if batched else loop.stable()):
                ms[i] = math.inf
                prof.append(np.full(s_abs.size, math.nan))
                continue
            if np.max(s_abs) >= refine_above:
                refine.append(i)
            ms[i] = float(np.max(s_abs))
            prof.append(s_abs)
        if refine:
            ms[refine] = self._refined(refine, k[refine], [prof[i] for i in refine])
        return ms, prof

    def _profile_stacked(self, k: np.ndarray, refine_above: float
                         ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`profile` of the per-length gains ``k`` (K, 3) > 0 on grids of one size:
        |S| as a (K, m) array (row i length i's; NaN where unstable), every operation
        over all lengths at once — :meth:`_profile_by_length`'s numbers bit for bit
        (tests/test_tuning.py)."""
        s_abs = self._s_abs_stacked(k)
        stable = self._stable(k)
        s_abs[~stable] = math.nan
        ms = np.where(stable, np.max(s_abs, axis=1), math.inf)
        refine = [i for i in range(ms.size) if stable[i] and ms[i] >= refine_above]
        if refine:
            ms[refine] = self._refined(refine, k[refine], [s_abs[i] for i in refine])
        return ms, s_abs

    def _s_abs_stacked(self, k: np.ndarray) -> np.ndarray:
        """|S| = |1/(1 + PID · rest)| of every length (K, m) on the stacked grids, with
        the PID's gain-independent differences taken once in ``__init__`` and the rest
        in place (the same IEEE operations, so the same numbers; ~30 % of this step's
        time)."""
        u, v, rest = self._stack
        h = self._pid_of(u, v, k[:, 0:1], k[:, 1:2], k[:, 2:3])
        h *= rest
        h += 1.0
        np.divide(1.0, h, out=h)
        return np.abs(h)

    def _refined(self, idx: list[int], k: np.ndarray, values: list[np.ndarray]) -> np.ndarray:
        """:func:`_peak` of |S| at the lengths ``idx`` (gains ``k``, grid values
        ``values``): every length's sub-grids in one evaluation per round when their
        loops share the batched form (:func:`_batched_s_abs`), each on its own otherwise."""
        if self._plants is None:
            loops = [self._at(i, *g)[0] for i, g in zip(idx, k, strict=True)]
            return np.array([_peak(lambda x, lp=lp: np.abs(1.0 / (1.0 + lp.response(x))),
                                   self._f[i], v)[0]
                             for i, lp, v in zip(idx, loops, values, strict=True)])
        pid_b, pid_a = self._pid_unit
        w = self.wd
        # pid_loop_ss's C * B and D, gain by gain (both states kept: K_I, K_D ≠ 0)
        CB = np.stack([k[:, 1] * pid_b[0], (-k[:, 2] * w) * pid_b[1]], axis=1)
        D = k[:, 0] + k[:, 2] * w
        plants = self._plants_at(idx)
        return _peaks(lambda F: _batched_s_abs(self._loops[0], pid_a, CB, D, plants, F),
                      [self._f[i] for i in idx], values)

    def _plants_at(self, idx: list[int]) -> dict[str, np.ndarray]:
        """The stacked plants of the lengths ``idx`` (kept for the last few index sets:
        near the hinge the same lengths are refined gain set after gain set)."""
        key = tuple(idx)
        hit = self._plants_cache.get(key)
        if hit is None:
            if len(self._plants_cache) >= 64:
                self._plants_cache.clear()
            hit = self._plants_cache[key] = {k: v[idx] for k, v in self._plants.items()}
        return hit

    def m_s(self, gains) -> np.ndarray:
        """M_S at each length (inf where the frozen loop is unstable)."""
        return self.profile(gains)[0]
