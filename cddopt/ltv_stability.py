"""Stability of the LPV loop while the length moves: a rate bound from a
parameter-dependent Lyapunov function.

Frozen-length stability (every A_cl(l) Hurwitz) does not make ẋ = A_cl(l(t)) x stable
when l moves fast.  A sufficient condition (the frozen-time argument of Desoer 1969 in
its Lyapunov form; Khalil, *Nonlinear Systems*, 3rd ed., §9.6): if P(l) ≻ 0 is C¹ in l
and N(l) = −(A(l)ᵀ P(l) + P(l) A(l)) ≻ 0, then along any trajectory V = xᵀ P(l) x has

    V̇ = −xᵀ N x + l̇ xᵀ P'(l) x ≤ −(1 − |l̇| / ρ(l)) xᵀ N x,
    ρ(l) = 1 / max |λ(P'(l), N(l))|      (generalised eigenvalues of the pencil),

so the loop is exponentially stable for every length trajectory with

    |l̇(t)| < ρ* = min_l ρ(l).

The Lyapunov function is built from the frozen modes: with the real modal basis T(l)
of A(l) (one unit-norm eigenvector per real pole, [Re v, Im v] per complex pair, each
aligned in phase with its neighbour in l so that T is smooth),
``P(l) = T⁻ᵀ diag(1/(2|σ_i|)) T⁻¹`` (σ_i the real parts; the states first scaled by
the diagonal balancing of the mid-grid A, ``scipy.linalg.matrix_balance``, one fixed
change of coordinates), which gives
``N = T⁻ᵀ T⁻¹``: each mode's energy in its own coordinates, decaying at its own rate.
A fixed quadratic form cannot do this for the beam's lightly damped modes (σ ≈ 3 s⁻¹)
whose frequency moves by a factor 2 with l; in modal coordinates the bound is of the
order of σ/|d ln ω/dl|, the adiabatic limit.  P' is a central difference of P(l).  The
minimum over l is taken on a grid (the study's frozen grid refined 4×); the condition
is sufficient, not necessary: a loop that fails it may still be stable, and the tables
say "not proven", not "unstable".
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from cddopt.errors import ParameterError

__all__ = ["RateBound", "lyapunov_rate_bound", "max_length_rate"]


@dataclass(frozen=True, slots=True)
class RateBound:
    """Outcome of :func:`lyapunov_rate_bound`.

    Attributes
    ----------
    rate_bound : float
        ρ*, m/s (0 when a frozen loop is unstable: nothing is proven).
    worst_length : float
        Where ‖P'(l)‖ is largest, m.
    frozen_stable : bool
        Every frozen A(l) on the grid is Hurwitz.
    """

    rate_bound: float
    worst_length: float
    frozen_stable: bool

    def proves(self, rate: float) -> bool:
        """Whether the bound covers length trajectories with |l̇| ≤ ``rate`` (m/s)."""
        return bool(self.frozen_stable and rate < self.rate_bound)


def _modal_basis(A: np.ndarray, ref: np.ndarray | None) -> tuple[np.ndarray, np.ndarray,
                                                                    np.ndarray]:
    """Eigenvalues (one per real pole or complex pair, by frequency), their unit
    eigenvectors (aligned in phase with ``ref``), and the real modal basis T."""
    w, V = np.linalg.eig(A)
    keep = w.imag >= 0
    w, V = w[keep], V[:, keep]
    order = np.lexsort((w.real, np.abs(w)))
    w, V = w[order], V[:, order] / np.linalg.norm(V[:, order], axis=0)
    if ref is not None:
        c = np.sum(V.conj() * ref, axis=0)  # v ← v·c/|c|: closest to the neighbour
        V = V * np.where(np.abs(c) > 0, c / np.abs(c), 1.0)
    else:  # a fixed phase: the largest component real and positive
        k = np.argmax(np.abs(V), axis=0)
        ph = V[k, np.arange(V.shape[1])]
        V = V * (ph.conj() / np.abs(ph))
    cols = []
    for wi, vi in zip(w, V.T, strict=True):
        cols += [vi.real, vi.imag] if wi.imag > 0 else [vi.real]
    return w, V, np.array(cols).T


def _lyapunov(A: np.ndarray, ref: np.ndarray | None):
    """``P``, ``N`` of the module notes at one length, and the aligned eigenvectors."""
    w, V, T = _modal_basis(A, ref)
    if T.shape[1] != A.shape[0]:
        raise ParameterError("repeated poles: no modal Lyapunov function")
    sig = np.concatenate([[-wi.real] * (2 if wi.imag > 0 else 1) for wi in w])
    Ti = np.linalg.inv(T)
    P = Ti.T @ np.diag(1.0 / (2.0 * sig)) @ Ti
    return P, Ti.T @ Ti, V


def lyapunov_rate_bound(A_of_length: Callable[[float], np.ndarray],
                        lengths: Sequence[float]) -> RateBound:
    """ρ* of the module notes for ẋ = A(l) x over the grid ``lengths`` (m).

    Parameters
    ----------
    A_of_length : callable
        l (m) → A(l), shape (n, n), real with distinct poles; called at the grid lengths
        and ± a small step.
    lengths : sequence of float
        Increasing grid, m (at least 2 points).

    Examples
    --------
    ẋ = −a(l) x with a = 1 + l: P = 1/(2a), N = 1, P' = −1/(2a²), so ρ* = min 2a² = 2
    (at l = 0):

    >>> r = lyapunov_rate_bound(lambda l: np.array([[-(1.0 + l)]]), np.linspace(0, 1, 11))
    >>> round(r.rate_bound, 6), r.worst_length
    (2.0, 0.0)
    """
    from scipy.linalg import eigh, matrix_balance

    ls = np.asarray(lengths, dtype=float)
    if ls.ndim != 1 or ls.size < 2 or np.any(np.diff(ls) <= 0):
        raise ParameterError(f"lengths must be an increasing grid of >= 2 lengths, got "
                             f"{lengths!r}")
    _, (scale, _) = matrix_balance(np.asarray(A_of_length(float(ls[ls.size // 2])), float),
                                   permute=False, separate=True)
    raw = A_of_length

    def A_of_length(l: float) -> np.ndarray:  # noqa: F811 - D⁻¹ A D, one fixed scaling
        return np.asarray(raw(l), float) * scale[None, :] / scale[:, None]

    h = 1e-5 * float(ls[-1] - ls[0])
    best, where = math.inf, float(ls[0])
    for l in ls:
        A = np.asarray(A_of_length(float(l)), float)
        if np.max(np.linalg.eigvals(A).real) >= 0:
            return RateBound(0.0, float(l), False)
        P, N, V = _lyapunov(A, None)
        # central difference inside, second-order one-sided at the ends of the grid
        off = (-h, h) if ls[0] < l < ls[-1] else ((h, 2 * h) if l == ls[0] else (-h, -2 * h))
        P1, P2 = (_lyapunov(np.asarray(A_of_length(float(l + o)), float), V)[0] for o in off)
        dP = ((P2 - P1) / (2 * h) if off[0] == -h and off[1] == h
              else (4 * P1 - P2 - 3 * P) / (2 * off[0]))
        lam = eigh(0.5 * (dP + dP.T), 0.5 * (N + N.T), eigvals_only=True)
        g = float(np.max(np.abs(lam)))
        rho = math.inf if g == 0 else 1.0 / g
        if rho < best:
            best, where = rho, float(l)
    return RateBound(best, where, True)


def max_length_rate(times: np.ndarray, values: np.ndarray) -> float:
    """Largest |dl/dt| (m/s) of a piecewise-linear length trajectory (breakpoints in s
    and m)."""
    t = np.asarray(times, float)
    v = np.asarray(values, float)
    if t.size < 2:
        return 0.0
    dt = np.diff(t)
    ok = dt > 0
    return float(np.max(np.abs(np.diff(v)[ok] / dt[ok]))) if np.any(ok) else 0.0
