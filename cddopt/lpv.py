"""Stages 3–4 — poles, zeros and gain of the SISO models, their affine fit, the LPV model.

What is extracted (per SISO model ``a_g/F_m`` or ``a_m/F_m``, at every grid length)
----------------------------------------------------------------------------------
Poles are the eigenvalues of A; zeros the eigenvalues of ``A − B D⁻¹ C`` when D ≠ 0
(the acceleration outputs), else the finite generalised eigenvalues of the balanced
Rosenbrock pencil ``([[A, B], [C, 0]], [[I, 0], [0, 0]])``; the gain ``k`` the first
non-zero Markov parameter (``D`` for the acceleration outputs), so that
``G(s) = k Π(s − z_j) / Π(s − p_i)``.  The rigid mode gives a double pole at s = 0
which, for an acceleration output, is cancelled by a double zero at s = 0 (the
rigid states are unobservable in ``a``); coincident pole/zero pairs within
``1e-6·max|p|`` are cancelled, leaving the flexible poles and the zeros of the
"elastic" part.  The gripper path is non-collocated: its zeros are real, in pairs
±σ (one in each half-plane), not complex.

What is fitted, and why
-----------------------
Roots are grouped into *units*: a complex-conjugate pair (stored by its upper
root) or one real root.  A complex unit is fitted by its natural frequency
ω_n = |p| (rad/s) and damping ratio ζ = −Re p/|p|, a real unit by its value (rad/s),
the gain by its value.  ω_n and ζ are what an engineer reads and what the
realisation needs (``p + p̄ = −2ζω_n``, ``p p̄ = ω_n²``); ζ of the poles is constant
by construction (modal damping), so fitting it is exact, and a fitted pair can
never split into two real roots or lose its conjugate symmetry, as an independent
fit of real and imaginary parts could for small ζ.

Gain.  Two choices (``gain_kind``): ``"low-frequency"`` (default) fits the rigid-body
gain ``G(0) = k Π(−z)/Π(−p)`` — for an acceleration output ``1/m_total``, the same for
a_g and a_m and independent of l — and recovers ``k(l) = G(0)(l) Π(−p(l))/Π(−z(l))``
from the fitted roots; ``"high-frequency"`` fits ``k`` itself.  Fitting ``k`` lets the
interpolation error of the roots leak into ``G(0)``, so that a_g and a_m no longer
carry the same rigid-body mass: with the paper's affine law the gripper then settles
several % away from the motor in closed loop (a modelling artefact, not physics).
The low-frequency form keeps that invariant exactly, whatever the basis.

Each quantity is fitted by least squares as ``q(l) = Σ_j c_j f(l)^j``, j = 0…degree,
with the basis ``f(l) = l`` (the paper, degree 1: ``q = q_0 + q_1 l``, eq. 11) or a
power law ``f(l) = l^k``.  The fit is done in a scaled variable (numpy
``Polynomial.fit``) so that high degrees stay well conditioned.

Choosing f (``basis: auto``).  The paper's eq. 11 leaves f open ("an analytical
function of the scheduling parameter").  :func:`select_basis` fits every candidate
of :data:`AUTO_EXPONENTS` at the given degree and keeps the one with the smallest
*off-grid* natural-frequency error — against reduced models computed afresh at the
grid midpoints, so a basis is judged where it interpolates, not where it was fitted.
The candidates bracket the physics: a clamped–free beam has ω ∝ l⁻² (bare beam,
ω = (βl)²√(EI/ρA)/l²); a tip mass M that dominates the beam's mass gives
ω₁ ≈ √(3EI/(M l³)) ∝ l⁻¹·⁵; the 1.2 kg gripper on a 0.3–1.3 kg free length is in
between.  −1 and −2.5, −3 sit outside that bracket on either side, so a minimum at
an end of the list is visible as such; 1 is the paper's law.

Tracking
--------
Units are ordered at the first grid length by kind and magnitude.  At each next
length the position of each branch is predicted by linear extrapolation from the
two previous lengths, and the new roots are assigned to the predictions by a
minimum-cost matching (Hungarian algorithm, cost = relative distance).  Two
branches that *cross* (different slopes) therefore keep their identity through
the crossing, because each follows its own extrapolated line.  Two branches that
*collide* and change kind — two real zeros meeting and leaving the axis as a
complex pair, or the reverse — cannot be fitted by one smooth law per unit; that
raises :class:`~cddopt.errors.ModelError` naming the length, and the remedy is a
narrower length range or a grid split there.

Realisation (paper eqs. 12–14)
------------------------------
Each pole unit becomes a section; zeros are given to sections in order of
magnitude (complex zero pairs to complex pole pairs first, real zeros fill the
remaining slots).  A second-order section with poles p, p̄ and zeros z₁, z₂ is
``A = [[p+p̄, −pp̄], [1, 0]]``, ``B = [1, 0]ᵀ``, ``C = [−(z₁+z₂)+(p+p̄), z₁z₂−pp̄]``,
``D = 1`` (eq. 12); with one zero ``C = [1, −z₁], D = 0``; with none
``C = [0, 1], D = 0``.  First-order sections follow eq. 13.  Sections are chained by
eq. 14 and the gain multiplies the output.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import scipy.linalg as sla
from numpy.polynomial import Polynomial
from scipy.optimize import linear_sum_assignment

from cddopt.errors import ModelError, ParameterError
from cddopt.reduction import CBModel

__all__ = [
    "AUTO_EXPONENTS",
    "AffineLPV",
    "Basis",
    "BasisChoice",
    "FitQuality",
    "PoleZeroGain",
    "auto_candidates",
    "fit_affine_lpv",
    "fit_pole_zero_gain",
    "fit_quality",
    "fit_quality_table",
    "pole_zero_gain",
    "select_basis",
    "select_basis_from_roots",
    "track_roots",
]

UnitForm = Literal["complex", "real"]
BasisName = Literal["l", "power"]
GainKind = Literal["low-frequency", "high-frequency"]
GAIN_KINDS: tuple[str, ...] = ("low-frequency", "high-frequency")


# --------------------------------------------------------------------------- extraction
@dataclass(frozen=True, slots=True)
class PoleZeroGain:
    """Poles, zeros (rad/s, complex) and gain of one SISO model, rigid pairs cancelled."""

    poles: np.ndarray
    zeros: np.ndarray
    gain: float

    @property
    def low_frequency_gain(self) -> float:
        """G(0) = k Π(−z) / Π(−p) (requires no pole at s = 0)."""
        return float((self.gain * np.prod(-self.zeros) / np.prod(-self.poles)).real)

    def evaluate(self, s: np.ndarray) -> np.ndarray:
        """G(s) = k Π(s − z) / Π(s − p)."""
        s = np.asarray(s, dtype=complex)
        num = np.prod(s[..., None] - self.zeros, axis=-1) if self.zeros.size else 1.0
        den = np.prod(s[..., None] - self.poles, axis=-1) if self.poles.size else 1.0
        return self.gain * num / den


def _markov_gain(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray,
                 rel_degree: int) -> float:
    if rel_degree == 0:
        return float(D[0, 0])
    return float((C @ np.linalg.matrix_power(A, rel_degree - 1) @ B)[0, 0])


def pole_zero_gain(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, cancel_tol: float = 1e-6
) -> PoleZeroGain:
    """Poles, zeros and gain of a SISO state-space model, coincident pairs cancelled.

    Parameters
    ----------
    A, B, C, D : ndarray
        Shapes (n, n), (n, 1), (1, n), (1, 1).
    cancel_tol : float
        Pole/zero pairs closer than ``cancel_tol · max(|p|)`` are cancelled (this removes
        the rigid-mode pairs at s = 0 of an acceleration output).

    Returns
    -------
    PoleZeroGain

    Examples
    --------
    Acceleration of a free mass: a/F = 1/m, the double pole at 0 cancels.

    >>> import numpy as np
    >>> A = np.array([[0., 1.], [0., 0.]]); B = np.array([[0.], [0.5]])
    >>> pzg = pole_zero_gain(A, B, np.zeros((1, 2)), np.array([[0.5]]))
    >>> pzg.poles.size, pzg.zeros.size, pzg.gain
    (0, 0, 0.5)
    """
    A = np.asarray(A, float)
    B = np.asarray(B, float).reshape(-1, 1)
    C = np.asarray(C, float).reshape(1, -1)
    D = np.asarray(D, float).reshape(1, 1)
    poles = np.linalg.eigvals(A)
    scale = max(np.abs(poles).max(), 1.0)
    zeros = _transmission_zeros(A, B, C, D, scale)
    rel_degree = poles.size - zeros.size
    if rel_degree < 0:
        raise ModelError("model has more zeros than poles")
    gain = _markov_gain(A, B, C, D, rel_degree)
    poles_l, zeros_l = _cancel_pairs(poles, zeros, cancel_tol * scale)
    return PoleZeroGain(poles=_clean(np.array(poles_l, complex)),
                        zeros=_clean(np.array(zeros_l, complex)), gain=gain)


def _transmission_zeros(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray,
                        scale: float) -> np.ndarray:
    """Zeros of C (sI − A)⁻¹ B + D: eig(A − B D⁻¹ C) if biproper, else the Rosenbrock pencil."""
    n = A.shape[0]
    d = D[0, 0]
    if d != 0.0 and abs(d) > 1e-12 * np.abs(C).max() * np.abs(B).max() / scale:
        # biproper: the zeros are the eigenvalues of A − B D⁻¹ C (accurate; the QZ
        # pencil below loses ~1e-4 on the far real zeros of the gripper path)
        return np.linalg.eigvals(A - B @ C / d)
    # strictly proper: finite generalised eigenvalues of the Rosenbrock pencil,
    # after balancing the states so that the QZ algorithm sees comparable entries
    _, (t, _perm) = sla.matrix_balance(A, permute=False, separate=True)
    if not np.all(np.isfinite(t) & (t > 0)):
        t = np.ones(n)
    Ab = A * (1 / t)[:, None] * t[None, :]
    Bb = B / t[:, None]
    Cb = C * t[None, :]
    Bb = Bb / max(np.abs(Bb).max(), 1e-300)
    Cb = Cb / max(np.abs(Cb).max(), 1e-300)
    pencil_a = np.block([[Ab, Bb], [Cb, np.zeros((1, 1))]])
    pencil_b = np.zeros((n + 1, n + 1))
    pencil_b[:n, :n] = np.eye(n)
    ab = sla.eigvals(pencil_a, pencil_b, homogeneous_eigvals=True)
    alpha, beta = ab[0], ab[1]
    finite = np.abs(beta) * scale * 1e8 > np.abs(alpha)
    return alpha[finite] / beta[finite]


def _cancel_pairs(poles: np.ndarray, zeros: np.ndarray, tol: float
                  ) -> tuple[list[complex], list[complex]]:
    """Poles and zeros left after cancelling pole/zero pairs closer than ``tol``, closest first."""
    poles_l, zeros_l = list(poles), list(zeros)
    while poles_l and zeros_l:
        d = np.abs(np.subtract.outer(np.array(poles_l), np.array(zeros_l)))
        i, j = np.unravel_index(np.argmin(d), d.shape)
        if d[i, j] > tol:
            break
        poles_l.pop(i)
        zeros_l.pop(j)
    return poles_l, zeros_l


def _clean(roots: np.ndarray) -> np.ndarray:
    """Make near-real roots exactly real and pairs exactly conjugate."""
    out = roots.copy()
    for k, r in enumerate(out):
        if abs(r.imag) <= 1e-9 * max(abs(r), 1.0):
            out[k] = r.real
    return out


# --------------------------------------------------------------------------- units
def _units(roots: np.ndarray) -> tuple[list[complex], list[float]]:
    """Split roots into complex pairs (upper roots) and real roots."""
    cplx = sorted((r for r in roots if r.imag > 0), key=abs)
    real = sorted((float(r.real) for r in roots if r.imag == 0), key=abs)
    n_lower = sum(1 for r in roots if r.imag < 0)
    if n_lower != len(cplx):
        raise ModelError("roots are not in conjugate pairs")
    return cplx, real


@dataclass(frozen=True, slots=True)
class TrackedRoots:
    """Root units tracked over a length grid.

    ``complex_roots`` has shape (n_grid, n_complex) (upper roots), ``real_roots`` shape
    (n_grid, n_real); column k is one branch.
    """

    complex_roots: np.ndarray
    real_roots: np.ndarray


def _match(previous: list[np.ndarray], current: Sequence[complex]) -> list[int]:
    """Assign ``current`` roots to branches predicted from ``previous`` rows."""
    prev = previous[-1]
    pred = 2 * previous[-1] - previous[-2] if len(previous) >= 2 else prev
    cur = np.asarray(current, dtype=complex)
    cost = np.abs(pred[:, None] - cur[None, :]) / np.maximum(np.abs(pred)[:, None], 1e-30)
    _, col = linear_sum_assignment(cost)
    return list(col)


def track_roots(roots_per_length: Sequence[np.ndarray], lengths: Sequence[float],
                what: str = "roots") -> TrackedRoots:
    """Track pole (or zero) branches over the grid; see the module notes.

    Raises
    ------
    ModelError
        If the number of complex pairs or real roots changes between two lengths
        (two branches collided and changed kind).
    """
    rows_c: list[np.ndarray] = []
    rows_r: list[np.ndarray] = []
    for k, roots in enumerate(roots_per_length):
        cplx, real = _units(np.asarray(roots))
        if k == 0:
            rows_c.append(np.array(cplx, complex))
            rows_r.append(np.array(real, float))
            continue
        if len(cplx) != rows_c[0].size or len(real) != rows_r[0].size:
            raise ModelError(
                f"{what}: {len(cplx)} complex pairs and {len(real)} real roots at "
                f"l = {lengths[k]:.4g} m, but {rows_c[0].size} and {rows_r[0].size} at "
                f"l = {lengths[0]:.4g} m — two branches collide and change kind inside "
                "the length range; narrow the range or split the grid there"
            )
        rows_c.append(np.array(cplx, complex)[_match(rows_c, cplx)] if cplx else
                      np.zeros(0, complex))
        rows_r.append(np.array(real, float)[_match([r.astype(complex) for r in rows_r], real)]
                      if real else np.zeros(0))
    return TrackedRoots(np.array(rows_c).reshape(len(rows_c), -1),
                        np.array(rows_r).reshape(len(rows_r), -1))


# --------------------------------------------------------------------------- basis & fit
@dataclass(frozen=True, slots=True)
class Basis:
    """Basis of the fit, ``q(l) = Σ_{j=0}^{degree} c_j f(l)^j``.

    Parameters
    ----------
    name : {"l", "power"}
        ``f(l) = l`` (the paper) or ``f(l) = l**exponent``.
    degree : int
        Polynomial degree in f, ≥ 1.
    exponent : float
        Exponent k of the power law (ignored for ``"l"``), ≠ 0.
    """

    name: BasisName = "l"
    degree: int = 1
    exponent: float = 1.0

    def __post_init__(self) -> None:
        if self.name not in ("l", "power"):
            raise ParameterError(f"basis must be 'l' or 'power', got {self.name!r}")
        if isinstance(self.degree, bool) or not isinstance(self.degree, (int, np.integer)) or (
            self.degree < 1
        ):
            raise ParameterError(f"degree must be an integer >= 1, got {self.degree!r}")
        if self.name == "power" and not (math.isfinite(self.exponent) and self.exponent != 0):
            raise ParameterError(f"power-law exponent must be finite and != 0, "
                                 f"got {self.exponent!r}")

    def f(self, length: np.ndarray | float) -> np.ndarray:
        """The basis function f(l)."""
        length = np.asarray(length, dtype=float)
        return length if self.name == "l" else length**self.exponent

    @property
    def label(self) -> str:
        return "l" if self.name == "l" else f"l^{self.exponent:g}"

    @property
    def spec(self) -> str:
        """The text :meth:`parse` reads back: ``"l"`` or ``"power:K"``."""
        return "l" if self.name == "l" else f"power:{self.exponent:g}"

    @classmethod
    def parse(cls, text: str, degree: int = 1) -> Basis:
        """``"l"`` or ``"power:K"`` (e.g. ``"power:-1.5"``, K a non-zero decimal number)
        → Basis; the one basis syntax (the study file's ``model.fit.basis`` is checked
        with it)."""
        text = text.strip()
        if text == "l":
            return cls("l", degree)
        if text.startswith("power:"):
            m = _POWER_SYNTAX.fullmatch(text)
            if m is None:
                raise ParameterError(f"basis must be 'l' or 'power:K' with K a number, "
                                     f"got {text!r}")
            return cls("power", degree, float(m.group(1)))
        if text == "auto":
            raise ParameterError("basis 'auto' is not one basis: it is chosen among "
                                 "candidates by cddopt.lpv.select_basis")
        raise ParameterError(f"basis must be 'l' or 'power:K' (e.g. power:-1.5), or 'auto', "
                             f"got {text!r}")


#: ``power:K`` with K a decimal number (digits before the point, optional exponent).
_POWER_SYNTAX = re.compile(r"power:([-+]?\d+(\.\d*)?([eE][-+]?\d+)?)")


@dataclass(frozen=True, slots=True)
class FittedQuantity:
    """One fitted scalar law q(l); ``poly`` lives in the scaled variable of f(l)."""

    name: str
    poly: Polynomial

    def coefficients(self) -> np.ndarray:
        """Coefficients ``c_j`` of ``q = Σ c_j f(l)^j`` (unscaled, for reporting)."""
        return self.poly.convert().coef

    def __call__(self, fl: np.ndarray | float) -> np.ndarray:
        return self.poly(fl)


def _fit(name: str, fl: np.ndarray, values: np.ndarray, degree: int) -> FittedQuantity:
    if fl.size < degree + 1:
        raise ParameterError(f"a degree-{degree} fit needs at least {degree + 1} grid "
                             f"lengths, got {fl.size}")
    return FittedQuantity(name, Polynomial.fit(fl, values, degree))


# --------------------------------------------------------------------------- LPV model
@dataclass(frozen=True, slots=True)
class _Section:
    """Realisation plan of one section: which pole unit, which zero units."""

    pole: tuple[UnitForm, int]
    zeros: tuple[tuple[UnitForm, int], ...]


def _plan_sections(n_pc: int, n_pr: int, zc_mag: np.ndarray, zr_mag: np.ndarray,
                   pc_mag: np.ndarray, pr_mag: np.ndarray) -> list[_Section]:
    """Give zeros to pole sections in order of magnitude (module notes)."""
    slots: dict[tuple[UnitForm, int], list[tuple[UnitForm, int]]] = {}
    order_pc = list(np.argsort(pc_mag))
    order_pr = list(np.argsort(pr_mag))
    for k in order_pc:
        slots[("complex", int(k))] = []
    for k in order_pr:
        slots[("real", int(k))] = []
    cap = {key: (2 if key[0] == "complex" else 1) for key in slots}
    zc_order = list(np.argsort(zc_mag))
    if len(zc_order) > n_pc:
        raise ModelError("more complex zero pairs than complex pole pairs: cannot realise "
                         "with the sections of eqs. 12-13")
    for k_pole, k_zero in zip(order_pc, zc_order, strict=False):
        slots[("complex", int(k_pole))].append(("complex", int(k_zero)))
    free = [key for key in list(slots) if len(slots[key]) == 0 or key[0] == "complex"]
    for k_zero in np.argsort(zr_mag):
        for key in free:
            used = sum(2 if z[0] == "complex" else 1 for z in slots[key])
            if used < cap[key]:
                slots[key].append(("real", int(k_zero)))
                break
        else:
            raise ModelError("more zeros than poles: the model is improper")
    return [_Section(pole=key, zeros=tuple(v)) for key, v in slots.items()]


def _numerator(sec: _Section, k: int, zw: np.ndarray, zz: np.ndarray, zr: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, int]:
    """Sum, product and count of a section's zeros at k lengths (docs/model.md §2, eq. 12)."""
    zsum = np.zeros(k)
    zprod = np.ones(k)
    n_z = 0
    for zform, j in sec.zeros:
        if zform == "complex":
            zsum = zsum - 2 * zz[:, j] * zw[:, j]  # sum of the pair = −2ζω
            zprod = zprod * zw[:, j] ** 2
            n_z += 2
        else:
            zsum = zsum + zr[:, j]
            zprod = zprod * zr[:, j]
            n_z += 1
    return zsum, zprod, n_z


def _section_realisation(pole: tuple[str, int], k: int, pw: np.ndarray, pz: np.ndarray,
                         pr: np.ndarray, zsum: np.ndarray, zprod: np.ndarray, n_z: int):
    """As, Bs, Cs, Ds and order of a 2nd- or 1st-order section (docs/model.md §2, eqs. 12–13)."""
    form, p = pole
    if form == "complex":
        psum = -2 * pz[:, p] * pw[:, p]
        pprod = pw[:, p] ** 2
        As = np.zeros((k, 2, 2))
        As[:, 0, 0] = psum
        As[:, 0, 1] = -pprod
        As[:, 1, 0] = 1.0
        Bs = np.zeros((k, 2))
        Bs[:, 0] = 1.0
        Cs = np.zeros((k, 2))
        if n_z == 2:
            Cs[:, 0] = -zsum + psum
            Cs[:, 1] = zprod - pprod
            Ds = np.ones(k)
        elif n_z == 1:
            Cs[:, 0] = 1.0
            Cs[:, 1] = -zsum
            Ds = np.zeros(k)
        else:
            Cs[:, 1] = 1.0
            Ds = np.zeros(k)
        return As, Bs, Cs, Ds, 2
    As = pr[:, p].reshape(k, 1, 1)
    Bs = np.ones((k, 1))
    if n_z == 1:
        Cs = (pr[:, p] - zsum).reshape(k, 1)
        Ds = np.ones(k)
    else:
        Cs = np.ones((k, 1))
        Ds = np.zeros(k)
    return As, Bs, Cs, Ds, 1


@dataclass(frozen=True, slots=True)
class AffineLPV:
    """SISO LPV model with poles, zeros and gain affine (or polynomial) in f(l).

    Build it with :func:`fit_affine_lpv`.  Evaluate it with :meth:`state_space` (one
    length) or :meth:`state_space_batch` (an array of lengths, vectorised).

    Attributes
    ----------
    output : str
        ``"ag"`` or ``"am"``.
    basis : Basis
    length_range : tuple of float
        Grid range (m); evaluation outside it is rejected.
    grid : ndarray
        Grid lengths the fit was made on, m.
    pole_omega, pole_zeta, zero_omega, zero_zeta : tuple of FittedQuantity
        Laws of the complex units.
    pole_real, zero_real : tuple of FittedQuantity
        Laws of the real units, rad/s.
    gain : FittedQuantity
    tracked_poles, tracked_zeros : TrackedRoots
        The tracked grid data the fit was made from.
    tracked_gain : ndarray
        The fitted gain quantity at the grid lengths (k or G(0), see ``gain_kind``).
    gain_kind : {"low-frequency", "high-frequency"}
        What ``gain`` is a law of (module notes).
    """

    output: str
    basis: Basis
    length_range: tuple[float, float]
    grid: np.ndarray
    pole_omega: tuple[FittedQuantity, ...]
    pole_zeta: tuple[FittedQuantity, ...]
    pole_real: tuple[FittedQuantity, ...]
    zero_omega: tuple[FittedQuantity, ...]
    zero_zeta: tuple[FittedQuantity, ...]
    zero_real: tuple[FittedQuantity, ...]
    gain: FittedQuantity
    tracked_poles: TrackedRoots
    tracked_zeros: TrackedRoots
    tracked_gain: np.ndarray
    sections: tuple[_Section, ...] = field(repr=False)
    gain_kind: str = "low-frequency"

    def _k(self, fl, pw, pr, zw, zr) -> np.ndarray:
        """High-frequency gain k at f(l) from the fitted law and roots."""
        g = np.asarray(self.gain(fl), dtype=float)
        if self.gain_kind == "high-frequency":
            return g
        prod_p = np.prod(pw**2, axis=-1) * np.prod(-pr, axis=-1)
        prod_z = np.prod(zw**2, axis=-1) * np.prod(-zr, axis=-1)
        return g * prod_p / prod_z

    @property
    def n_states(self) -> int:
        return sum(2 if s.pole[0] == "complex" else 1 for s in self.sections)

    def check_length(self, length: np.ndarray | float) -> np.ndarray:
        """Return lengths as an array, or raise if any is outside the fitted range."""
        arr = np.asarray(length, dtype=float)
        lo, hi = self.length_range
        tol = 1e-9 * (hi - lo)
        bad = ~np.isfinite(arr) | (arr < lo - tol) | (arr > hi + tol)
        if np.any(bad):
            v = arr[bad].flat[0] if arr.ndim else float(arr)
            raise ParameterError(f"length {v!r} m is outside the range the LPV model was "
                                 f"fitted on, [{lo:g}, {hi:g}] m")
        return arr

    def _roots(self, fl: np.ndarray, omega, zeta, real):
        w = np.stack([q(fl) for q in omega], -1) if omega else np.zeros(fl.shape + (0,))
        z = np.stack([q(fl) for q in zeta], -1) if zeta else np.zeros(fl.shape + (0,))
        r = np.stack([q(fl) for q in real], -1) if real else np.zeros(fl.shape + (0,))
        return w, z, r

    def pole_zero_gain(self, length: float) -> PoleZeroGain:
        """Interpolated poles, zeros and gain at one length."""
        fl = self.basis.f(self.check_length(length))
        w, z, r = self._roots(fl, self.pole_omega, self.pole_zeta, self.pole_real)
        pu = w * (-z + 1j * np.sqrt(np.maximum(1 - z**2, 0.0)))
        poles = np.concatenate([pu, pu.conj(), r.astype(complex)])
        w, z, r = self._roots(fl, self.zero_omega, self.zero_zeta, self.zero_real)
        zu = w * (-z + 1j * np.sqrt(np.maximum(1 - z**2, 0.0)))
        zeros = np.concatenate([zu, zu.conj(), r.astype(complex)])
        pw, _, pr = self._roots(fl, self.pole_omega, self.pole_zeta, self.pole_real)
        return PoleZeroGain(poles, zeros, float(self._k(fl, pw, pr, w, r)))

    def state_space_batch(
        self, lengths: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``A, B, C, D`` at every length, shapes (k, n, n), (k, n, 1), (k, 1, n), (k,).

        Pure array arithmetic on the fitted laws (no eigen-solver), so it is cheap
        enough to be called along a whole trajectory.
        """
        lengths = np.atleast_1d(self.check_length(lengths))
        fl = self.basis.f(lengths)
        k = lengths.size
        pw, pz, pr = self._roots(fl, self.pole_omega, self.pole_zeta, self.pole_real)
        zw, zz, zr = self._roots(fl, self.zero_omega, self.zero_zeta, self.zero_real)
        n = self.n_states
        A = np.zeros((k, n, n))
        B = np.zeros((k, n, 1))
        C = np.zeros((k, 1, n))
        D = np.ones(k)
        # Chain sections in order: output of section j feeds section j+1 (eq. 14).
        idx = 0
        for sec in self.sections:
            zsum, zprod, n_z = _numerator(sec, k, zw, zz, zr)
            As, Bs, Cs, Ds, m = _section_realisation(sec.pole, k, pw, pz, pr, zsum, zprod, n_z)
            s = slice(idx, idx + m)
            # new section driven by the chain's current output y = C x + D u
            A[:, s, s] = As
            A[:, s, :idx] = Bs[:, :, None] * C[:, :, :idx]
            B[:, s, 0] = Bs * D[:, None]
            C[:, 0, :idx] = Ds[:, None] * C[:, 0, :idx]
            C[:, 0, s] = Cs
            D = Ds * D
            idx += m
        g = self._k(fl, pw, pr, zw, zr)
        return A, B, C * g[:, None, None], D * g

    def state_space(self, length: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """``A(l), B(l), C(l), D(l)`` at one length (paper eq. 10)."""
        A, B, C, D = self.state_space_batch(np.array([length]))
        return A[0], B[0], C[0], float(D[0])

    def frf(self, length: float, freq_hz: np.ndarray) -> np.ndarray:
        """Frequency response (m/s² per N) of the model frozen at ``length``."""
        return self.pole_zero_gain(length).evaluate(2j * math.pi * np.asarray(freq_hz))


def _residues(m: AffineLPV, fl: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Upper poles p (k, n) and the residues of G(s) = k Π(s − z)/Π(s − p) at them."""
    pw, pz, pr = m._roots(fl, m.pole_omega, m.pole_zeta, m.pole_real)
    zw, zz, zr = m._roots(fl, m.zero_omega, m.zero_zeta, m.zero_real)
    if pr.shape[-1]:
        raise ModelError(f"{m.output}: real poles; the relative deflection is realised "
                         "for complex pole pairs (flexible modes) only")
    p = pw * (-pz + 1j * np.sqrt(np.maximum(1 - pz**2, 0.0)))
    zu = zw * (-zz + 1j * np.sqrt(np.maximum(1 - zz**2, 0.0)))
    zeros = np.concatenate([zu, zu.conj(), zr.astype(complex)], axis=-1)
    allp = np.concatenate([p, p.conj()], axis=-1)
    n = p.shape[-1]
    res = np.empty_like(p)
    for k in range(n):
        pk = p[:, k:k + 1]
        others = np.delete(allp, k, axis=-1)
        res[:, k] = np.prod(pk - zeros, axis=-1) / np.prod(pk - others, axis=-1)
    return p, res * m._k(fl, pw, pr, zw, zr)[:, None]


def relative_deflection_state_space(ag: AffineLPV, am: AffineLPV, lengths: np.ndarray
                                    ) -> tuple[np.ndarray, np.ndarray]:
    """``A, B`` (k, n, n), (k, n, 1) of the gripper's deflection relative to the motor,
    d = x_g − x_m per F_m, built at each length from the two fitted models; its output
    is the sum of the odd states, ``d = x[0] + x[2] + …`` (a constant row).

    In partial fractions ``G_g − G_m = (k_g − k_m) + Σ R_j/(s − p_j)`` (the poles are
    the same fitted laws), so ``(G_g − G_m)/s² = c_0/s² + c_1/s + Σ (R_j/p_j²)/(s − p_j)``
    with ``c_0 = G_g(0) − G_m(0) = 0`` (the low-frequency gain, module notes) and
    ``c_1`` the first-order term, zero for the physical beam (the rigid mode is
    undamped and carries no deflection) and a fit error here.  d is the elastic part,
    one section per mode in observable form: ``A_j = [[−2ζω, 1], [−ω², 0]]``,
    ``B_j = [α_j, β_j]``, ``C_j = [1, 0]``, ``(α s + β)/(s² + 2ζω s + ω²)`` with
    ``α = 2 Re r``, ``β = −2 Re(r p̄)``, ``r = (R_g − R_m)/p²`` (docs/model.md §2.4).
    At rest (F_m = 0, stable sections) d decays to zero whatever l did.

    Raises
    ------
    ModelError
        If the two models do not share their pole laws, or have real poles.
    """
    lengths = np.atleast_1d(ag.check_length(lengths))
    fl = ag.basis.f(lengths)
    pg, rg = _residues(ag, fl)
    pm, rm = _residues(am, fl)
    if pg.shape != pm.shape or not np.allclose(pg, pm, rtol=1e-9, atol=0.0):
        raise ModelError("a_g/F_m and a_m/F_m have different pole laws: the relative "
                         "deflection needs the common modes of one SIMO model")
    r = (rg - rm) / pg**2
    k, n = pg.shape
    A = np.zeros((k, 2 * n, 2 * n))
    B = np.zeros((k, 2 * n, 1))
    for j in range(n):
        a = 2 * j
        A[:, a, a] = 2 * pg[:, j].real            # −2ζω
        A[:, a, a + 1] = 1.0
        A[:, a + 1, a] = -np.abs(pg[:, j]) ** 2   # −ω²
        B[:, a, 0] = 2 * r[:, j].real
        B[:, a + 1, 0] = -2 * (r[:, j] * pg[:, j].conj()).real
    return A, B


def fit_affine_lpv(models: Sequence[CBModel], output: Literal["ag", "am"],
                   basis: Basis | None = None, gain_kind: GainKind = "low-frequency"
                   ) -> AffineLPV:
    """Extract, track and fit poles, zeros and gain of one SISO model over a length grid.

    Parameters
    ----------
    models : sequence of CBModel
        Reduced models at the grid lengths (ascending or descending; sorted here).
    output : {"ag", "am"}
        Which SISO model of F_m → (a_g, a_m).
    basis : Basis, optional
        Fit basis; default the paper's ``f(l) = l``, degree 1.
    gain_kind : {"low-frequency", "high-frequency"}
        Which gain is fitted (module notes).

    Returns
    -------
    AffineLPV

    Raises
    ------
    ParameterError
        Too few grid lengths for the degree, or an unknown output.
    ModelError
        Branches that change kind inside the range (module notes).
    """
    if output not in ("ag", "am"):
        raise ParameterError(f"output must be 'ag' or 'am', got {output!r}")
    models = sorted(models, key=lambda m: m.length)
    lengths = np.array([m.length for m in models])
    pzg = [pole_zero_gain(*m.siso(output)) for m in models]
    return fit_pole_zero_gain(lengths, pzg, output, basis, gain_kind)


def fit_pole_zero_gain(lengths: Sequence[float], pzg: Sequence[PoleZeroGain], output: str,
                       basis: Basis | None = None, gain_kind: GainKind = "low-frequency"
                       ) -> AffineLPV:
    """Track and fit given poles/zeros/gains (rad/s) at ascending ``lengths`` (m).

    The model-independent core of :func:`fit_affine_lpv`.
    """
    basis = basis or Basis()
    if gain_kind not in GAIN_KINDS:
        raise ParameterError(f"gain must be one of {GAIN_KINDS}, got {gain_kind!r}")
    lengths = np.asarray(lengths, dtype=float)
    if lengths.size < 2 or np.any(np.diff(lengths) <= 0):
        raise ParameterError("the length grid needs at least 2 distinct, ascending lengths")
    tp = track_roots([p.poles for p in pzg], lengths, f"{output} poles")
    tz = track_roots([p.zeros for p in pzg], lengths, f"{output} zeros")
    gains = np.array([p.gain if gain_kind == "high-frequency" else p.low_frequency_gain
                      for p in pzg])
    fl = basis.f(lengths)
    d = basis.degree

    def cplx_laws(roots: np.ndarray, tag: str):
        w = tuple(_fit(f"{tag}{k + 1}_omega", fl, np.abs(roots[:, k]), d)
                  for k in range(roots.shape[1]))
        z = tuple(_fit(f"{tag}{k + 1}_zeta", fl, -roots[:, k].real / np.abs(roots[:, k]), d)
                  for k in range(roots.shape[1]))
        return w, z

    pw, pz = cplx_laws(tp.complex_roots, "pole")
    zw, zz = cplx_laws(tz.complex_roots, "zero")
    pr = tuple(_fit(f"pole_real{k + 1}", fl, tp.real_roots[:, k], d)
               for k in range(tp.real_roots.shape[1]))
    zr = tuple(_fit(f"zero_real{k + 1}", fl, tz.real_roots[:, k], d)
               for k in range(tz.real_roots.shape[1]))
    sections = _plan_sections(
        tp.complex_roots.shape[1], tp.real_roots.shape[1],
        np.abs(tz.complex_roots[0]), np.abs(tz.real_roots[0]),
        np.abs(tp.complex_roots[0]), np.abs(tp.real_roots[0]),
    )
    return AffineLPV(
        output=output,
        basis=basis,
        length_range=(float(lengths[0]), float(lengths[-1])),
        grid=lengths,
        pole_omega=pw, pole_zeta=pz, pole_real=pr,
        zero_omega=zw, zero_zeta=zz, zero_real=zr,
        gain=_fit("gain", fl, gains, d),
        tracked_poles=tp, tracked_zeros=tz, tracked_gain=gains,
        sections=tuple(sections),
        gain_kind=gain_kind,
    )


# --------------------------------------------------------------------------- fit quality
@dataclass(frozen=True, slots=True)
class FitQuality:
    """Largest relative errors of an LPV model against reduced models, as fractions.

    ``freq_rel_err``: largest relative error of any natural frequency (|p| of the poles,
    |z| of the zeros); ``pole_freq_rel_err`` the same for the poles only;
    ``frf_rel_err``: largest ``| |G_lpv| − |G_red| | / |G_red|`` over the frequency grid;
    ``frf_db_err``: largest magnitude error in dB.
    """

    lengths: np.ndarray
    freq_rel_err: float
    pole_freq_rel_err: float
    frf_rel_err: float
    frf_db_err: float


def _sorted_mags(roots: np.ndarray) -> np.ndarray:
    return np.sort(np.abs(roots))


def _root_freq_errors(fit: PoleZeroGain, ref: PoleZeroGain) -> tuple[float, float]:
    """Largest relative natural-frequency error of the poles and of the zeros."""
    out = []
    for a, b in ((fit.poles, ref.poles), (fit.zeros, ref.zeros)):
        if a.size != b.size:
            raise ModelError("LPV model and reduced model have different root counts")
        out.append(float(np.max(np.abs(_sorted_mags(a) - _sorted_mags(b)) / _sorted_mags(b)))
                   if a.size else 0.0)
    return out[0], out[1]


def fit_quality(lpv: AffineLPV, models: Sequence[CBModel],
                freq_hz: np.ndarray | None = None) -> FitQuality:
    """Compare ``lpv`` frozen at each model's length with that reduced model.

    Parameters
    ----------
    lpv : AffineLPV
    models : sequence of CBModel
        Reduced models at the lengths to check (grid or off-grid, inside the range).
    freq_hz : ndarray, optional
        Frequency grid, Hz; default 400 log-spaced points over 1–1000 Hz.
    """
    freq_hz = np.geomspace(1.0, 1000.0, 400) if freq_hz is None else np.asarray(freq_hz)
    s = 2j * math.pi * freq_hz
    f_err = p_err = frf_err = db_err = 0.0
    for m in models:
        ref = pole_zero_gain(*m.siso(lpv.output))
        fit = lpv.pole_zero_gain(m.length)
        e_pole, e_zero = _root_freq_errors(fit, ref)
        f_err = max(f_err, e_pole, e_zero)
        p_err = max(p_err, e_pole)
        g_ref = np.abs(m.frf(lpv.output, freq_hz))
        g_fit = np.abs(fit.evaluate(s))
        frf_err = max(frf_err, float(np.max(np.abs(g_fit - g_ref) / g_ref)))
        db_err = max(db_err, float(np.max(np.abs(20 * np.log10(g_fit / g_ref)))))
    return FitQuality(np.array([m.length for m in models]), f_err, p_err, frf_err, db_err)


def fit_quality_table(lpvs: Mapping[str, AffineLPV], grid: Sequence[CBModel],
                      offgrid: Sequence[CBModel]) -> dict[str, dict[str, float]]:
    """The fit-quality record of each LPV model, on the grid and off it (fractions; dB).

    Parameters
    ----------
    lpvs : mapping of str to AffineLPV
        The fitted models by name (``{"ag": …, "am": …}``); the record keeps this order.
    grid, offgrid : sequence of CBModel
        Reduced models on the fit grid and between its lengths (:func:`fit_quality`).

    Returns
    -------
    dict
        Per name: ``grid_freq_rel_err``, ``offgrid_freq_rel_err``, ``grid_frf_rel_err``,
        ``offgrid_frf_rel_err``, ``grid_frf_db_err``, ``offgrid_frf_db_err`` (what the
        study's fit stage stores and ``cddopt lpv`` prints).
    """
    out = {}
    for name, m in lpvs.items():
        qg, qo = fit_quality(m, grid), fit_quality(m, offgrid)
        out[name] = {"grid_freq_rel_err": qg.freq_rel_err, "offgrid_freq_rel_err": qo.freq_rel_err,
                     "grid_frf_rel_err": qg.frf_rel_err, "offgrid_frf_rel_err": qo.frf_rel_err,
                     "grid_frf_db_err": qg.frf_db_err, "offgrid_frf_db_err": qo.frf_db_err}
    return out


# --------------------------------------------------------------------------- basis choice
#: Exponents k of the candidates f(l) = l^k of ``basis: auto``, in tie-break order (the
#: paper's f = l first); see the module notes for why these.
AUTO_EXPONENTS: tuple[float, ...] = (1.0, -1.0, -1.5, -2.0, -2.5, -3.0)

#: Two candidates whose off-grid errors differ by less than this (a fraction of the
#: frequency) are tied and the earlier one of the list wins: least-squares rounding is
#: ~1e-15, any model difference worth a choice is many orders above 1e-9.
TIE_TOLERANCE: float = 1e-9


def auto_candidates(degree: int = 1,
                    exponents: Sequence[float] = AUTO_EXPONENTS) -> tuple[Basis, ...]:
    """The candidate bases of ``basis: auto`` at ``degree`` (k = 1 is the paper's ``l``)."""
    return tuple(Basis("l", degree) if k == 1.0 else Basis("power", degree, float(k))
                 for k in exponents)


@dataclass(frozen=True, slots=True)
class BasisChoice:
    """The basis kept by :func:`select_basis` and the error of every candidate.

    Attributes
    ----------
    basis : Basis
        The chosen basis.
    error : float
        Its off-grid natural-frequency error: the largest relative error of any pole or
        zero natural frequency, over both SISO models and every off-grid length (fraction).
    candidates : tuple of (Basis, float)
        Every candidate with its error, in the order tried.
    """

    basis: Basis
    error: float
    candidates: tuple[tuple[Basis, float], ...]


RootData = tuple[Sequence[float], Sequence[PoleZeroGain]]


def select_basis_from_roots(grid: dict[str, RootData], offgrid: dict[str, RootData],
                            candidates: Sequence[Basis],
                            gain_kind: GainKind = "low-frequency") -> BasisChoice:
    """Pick the candidate basis with the smallest off-grid natural-frequency error.

    Parameters
    ----------
    grid : dict
        ``{output: (lengths, poles/zeros/gains)}`` the fit is made on (ascending lengths,
        m; roots in rad/s), one entry per SISO model.
    offgrid : dict
        The same outputs at the lengths where the error is measured (inside the range).
    candidates : sequence of Basis
        Tried in order; ties (within :data:`TIE_TOLERANCE`) go to the earlier one.
    gain_kind : {"low-frequency", "high-frequency"}

    Returns
    -------
    BasisChoice

    Examples
    --------
    Data made exactly as ω(l) = 40 + 8 l⁻²: the l⁻² basis is exact off the grid.

    >>> import numpy as np
    >>> def pzg(l):
    ...     p = (40 + 8 * l**-2) * complex(-0.01, np.sqrt(1 - 1e-4))
    ...     return PoleZeroGain(np.array([p, p.conjugate()]), np.zeros(0, complex), 1.0)
    >>> l = np.linspace(0.33, 0.53, 6); mid = (l[1:] + l[:-1]) / 2
    >>> c = select_basis_from_roots({"am": (l, [pzg(x) for x in l])},
    ...                             {"am": (mid, [pzg(x) for x in mid])}, auto_candidates(1))
    >>> c.basis.label, c.error < 1e-12
    ('l^-2', True)
    """
    if not candidates:
        raise ParameterError("basis selection needs at least one candidate")
    if set(grid) != set(offgrid) or not grid:
        raise ParameterError("grid and off-grid data must hold the same, non-empty outputs")
    scored: list[tuple[Basis, float]] = []
    for basis in candidates:
        err = 0.0
        for output, (lengths, pzg) in grid.items():
            lpv = fit_pole_zero_gain(lengths, pzg, output, basis, gain_kind)
            for length, ref in zip(*offgrid[output], strict=True):
                err = max(err, *_root_freq_errors(lpv.pole_zero_gain(float(length)), ref))
        scored.append((basis, err))
    best = min(e for _, e in scored)
    chosen = next((b, e) for b, e in scored if e <= best + TIE_TOLERANCE)
    return BasisChoice(chosen[0], chosen[1], tuple(scored))


def select_basis(models: Sequence[CBModel], offgrid_models: Sequence[CBModel],
                 candidates: Sequence[Basis] | None = None,
                 gain_kind: GainKind = "low-frequency",
                 outputs: Sequence[str] = ("ag", "am")) -> BasisChoice:
    """:func:`select_basis_from_roots` on reduced models (the ``basis: auto`` of a study).

    Parameters
    ----------
    models : sequence of CBModel
        Reduced models on the fit grid.
    offgrid_models : sequence of CBModel
        Reduced models computed afresh between the grid lengths (the study's midpoints).
    candidates : sequence of Basis, optional
        Default :func:`auto_candidates` at degree 1.
    gain_kind : {"low-frequency", "high-frequency"}
    outputs : sequence of {"ag", "am"}
        SISO models whose errors count (default both).

    Returns
    -------
    BasisChoice
        The error is the ``offgrid_freq_rel_err`` of :func:`fit_quality`, worst of the
        outputs.
    """
    candidates = auto_candidates(1) if candidates is None else candidates

    def data(ms: Sequence[CBModel]) -> dict[str, RootData]:
        ms = sorted(ms, key=lambda m: m.length)
        lengths = [m.length for m in ms]
        return {o: (lengths, [pole_zero_gain(*m.siso(o)) for m in ms]) for o in outputs}

    return select_basis_from_roots(data(models), data(offgrid_models), candidates, gain_kind)
