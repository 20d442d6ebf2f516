"""Stage 6 — Levenberg–Marquardt tuning of LTI and LPV PID gains (paper eqs. 17–20).

Problem
-------
``min_S ½ Σ_i (r_i − x_g,i(S))²`` over the gains S, where ``r`` and ``x_g`` are the
reference and the gripper position on the simulation's output grid.  Solved with
scipy ``least_squares(method="lm")`` (MINPACK ``lmder``) and a finite-difference
Jacobian computed here (forward differences on the fixed-step simulator, one extra
simulation per variable and iteration; the fixed-step simulator is deterministic, so
the default step is safe — NOTES).

Scaling
-------
The gains span orders of magnitude (K_p ~ 1e5 N/m, K_d ~ 1e3 N s/m, K_i ~ 1e6 N/(m s)),
so the optimiser works on logarithms:

* LTI: ``θ = ln(K_p, K_i, K_d)``;
* LPV (``K(l) = K_0 + l K_1``, eq. 20): ``θ = ln(K(l_a), K(l_b))`` for each of K_p,
  K_i, K_d, the schedule's values at the two ends ``l_a, l_b`` of the length range.
  The schedule is linear between two positive end values, so every gain stays
  positive over the whole range, and all six variables have the same scale.
  ``K_1 = (K(l_b) − K(l_a)) / (l_b − l_a)``, ``K_0 = K(l_a) − l_a K_1``.

A step in θ is a relative change of the gains, so one finite-difference step
(``fd_step`` in θ, default 1e-6) suits every gain.

Unstable candidates
-------------------
A trial gain set for which the simulation reports instability (or any non-finite
sample) gets the residual vector ``c·1`` with ``½ Σ c² = penalty · ½ Σ r_i²`` (default
penalty 10: ten times worse than not moving at all).  It is finite, so MINPACK simply
rejects the step and raises its damping; the final result records whether the loop
of the returned gains is stable.

Starting point
--------------
:func:`initial_gains` — loop shaping of a PID on the rigid moving mass ``m`` (the
double integrator ``1/(m s²)``) for a crossover ``ω_c``: derivative zero at ``ω_c/3``,
integrator zero at ``ω_c/10``, unit loop gain at ``ω_c``:
``K_p = m ω_c² / √10``, ``K_d = 3 K_p / ω_c``, ``K_i = K_p ω_c / 10``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
from scipy.optimize import least_squares

from cddopt.controllers import GAIN_NAMES
from cddopt.errors import ParameterError

__all__ = [
    "GAIN_NAMES",
    "GAIN_UNITS",
    "Parametrisation",
    "TuningResult",
    "initial_gains",
    "interpolate_lpv_gains",
    "lpv_parametrisation",
    "lti_parametrisation",
    "tune_pid",
]

ControllerKind = Literal["lti", "lpv"]

GAIN_UNITS: dict[str, tuple[str, ...]] = {
    "lti": ("N/m", "N/(m s)", "N s/m"),
    "lpv": ("N/m", "N/m^2", "N/(m s)", "N/(m^2 s)", "N s/m", "N s/m^2"),
}


class Response(Protocol):
    """What a simulation must return for tuning (:class:`cddopt.metrics.SimResult`)."""

    r: np.ndarray
    x_g: np.ndarray
    stable: bool


def initial_gains(moving_mass: float, bandwidth_hz: float) -> np.ndarray:
    """PID start ``[K_p, K_i, K_d]`` for a double integrator of mass ``moving_mass`` (kg).

    Parameters
    ----------
    moving_mass : float
        Rigid mass moved by F_m, kg (motor + whole beam + gripper).
    bandwidth_hz : float
        Target crossover frequency f_c, Hz (ω_c = 2π f_c).

    Returns
    -------
    ndarray, shape (3,)
        K_p (N/m), K_i (N/(m s)), K_d (N s/m); see the module notes.

    Examples
    --------
    >>> kp, ki, kd = initial_gains(1.0, 1 / (2 * math.pi))  # ω_c = 1 rad/s
    >>> round(float(kp), 4), round(float(ki), 5), round(float(kd), 4)
    (0.3162, 0.03162, 0.9487)
    """
    if not (moving_mass > 0 and math.isfinite(moving_mass)):
        raise ParameterError(f"moving_mass must be > 0 kg, got {moving_mass!r}")
    if not (bandwidth_hz > 0 and math.isfinite(bandwidth_hz)):
        raise ParameterError(f"bandwidth_hz must be > 0 Hz, got {bandwidth_hz!r}")
    wc = 2 * math.pi * bandwidth_hz
    kp = moving_mass * wc**2 / math.sqrt(10.0)
    return np.array([kp, kp * wc / 10.0, 3.0 * kp / wc])


@dataclass(frozen=True, slots=True)
class Parametrisation:
    """Map between optimiser variables θ and controller gains (module notes)."""

    kind: ControllerKind
    length_range: tuple[float, float] = (0.33, 0.53)

    @property
    def n(self) -> int:
        return len(GAIN_NAMES[self.kind])

    def to_gains(self, theta: np.ndarray) -> np.ndarray:
        """Gains of θ; non-finite (never an exception) if a wild step overflows exp."""
        with np.errstate(over="ignore", invalid="ignore"):
            v = np.exp(np.asarray(theta, dtype=float))
            if self.kind == "lti":
                return v
            la, lb = self.length_range
            out = np.empty(6)
            for j in range(3):
                ka, kb = v[2 * j], v[2 * j + 1]
                k1 = (kb - ka) / (lb - la)
                out[2 * j] = ka - la * k1
                out[2 * j + 1] = k1
            return out

    def to_theta(self, gains: np.ndarray, floor: float = 1e-9) -> np.ndarray:
        """θ of ``gains``; LPV end values below ``floor·max`` are raised to it."""
        g = np.asarray(gains, dtype=float)
        if g.shape != (self.n,):
            raise ParameterError(f"{self.kind} PID needs {self.n} gains "
                                 f"{GAIN_NAMES[self.kind]}, got {g.size}")
        if self.kind == "lti":
            if np.any(g <= 0) or not np.all(np.isfinite(g)):
                raise ParameterError(f"LTI gains must be finite and > 0, got {g.tolist()}")
            return np.log(g)
        la, lb = self.length_range
        ends = []
        for j in range(3):
            k0, k1 = g[2 * j], g[2 * j + 1]
            ends += [k0 + la * k1, k0 + lb * k1]
        ends = np.array(ends)
        ends = np.maximum(ends, floor * max(np.abs(ends).max(), 1.0))
        return np.log(ends)


def lti_parametrisation() -> Parametrisation:
    return Parametrisation("lti")


def lpv_parametrisation(length_range: tuple[float, float]) -> Parametrisation:
    lo, hi = length_range
    if not (0 < lo < hi):
        raise ParameterError(f"length range must satisfy 0 < min < max, got {length_range!r}")
    return Parametrisation("lpv", (float(lo), float(hi)))


def interpolate_lpv_gains(lengths: Sequence[float], lti_gains: Sequence[np.ndarray]
                          ) -> np.ndarray:
    """Straight-line fit ``K = K_0 + l K_1`` through LTI gains tuned at fixed lengths.

    Parameters
    ----------
    lengths : sequence of float
        The fixed lengths (m), at least 2 distinct.
    lti_gains : sequence of ndarray, shape (3,)
        ``[K_p, K_i, K_d]`` tuned at each length.

    Returns
    -------
    ndarray, shape (6,)
        ``[KP0, KP1, KI0, KI1, KD0, KD1]`` (least squares; exact through 2 points).
    """
    l = np.asarray(lengths, dtype=float)
    G = np.asarray(lti_gains, dtype=float)
    if l.size < 2 or np.unique(l).size < 2 or G.shape != (l.size, 3):
        raise ParameterError("interpolation needs LTI gains [KP, KI, KD] at >= 2 distinct "
                             "lengths")
    out = np.empty(6)
    for j in range(3):
        k1, k0 = np.polyfit(l, G[:, j], 1)
        out[2 * j], out[2 * j + 1] = k0, k1
    return out


@dataclass(frozen=True, slots=True)
class TuningResult:
    """Outcome of one tuning (like scipy's ``OptimizeResult``, plus the design metrics).

    Attributes
    ----------
    controller : {"lti", "lpv"}
    gains : ndarray
        Final gains, ``GAIN_NAMES[controller]`` order, units ``GAIN_UNITS[controller]``.
    initial_gains : ndarray
    success : bool
        The optimiser met a convergence criterion *and* the final loop is stable.
    status : int
        scipy ``least_squares`` status (−1…4; 0 = evaluation limit reached).
    message : str
    n_iterations : int
        LM iterations (Jacobian evaluations).
    n_evaluations : int
        Closed-loop simulations run, finite-difference ones included.
    cost, initial_cost : float
        ½ Σ (r_i − x_g,i)², m².
    stable : bool
        The final gains give a stable closed loop.
    tv1, tv2 : float
        Total variations of the encoder and the gripper of the final design (SPEC §4).
    wall_s : float
        Seconds spent in this tuning.
    """

    controller: str
    gains: np.ndarray
    initial_gains: np.ndarray
    success: bool
    status: int
    message: str
    n_iterations: int
    n_evaluations: int
    cost: float
    initial_cost: float
    stable: bool
    tv1: float
    tv2: float
    wall_s: float

    @property
    def gain_names(self) -> tuple[str, ...]:
        return GAIN_NAMES[self.controller]

    @property
    def gain_units(self) -> tuple[str, ...]:
        return GAIN_UNITS[self.controller]


@dataclass(frozen=True, slots=True)
class _Unstable:
    r: np.ndarray
    stable: bool = False

    @property
    def x_g(self) -> np.ndarray:
        return self.r


def _residuals(res: Response, penalty: float) -> tuple[np.ndarray, bool]:
    r = np.asarray(res.r, dtype=float)
    xg = np.asarray(res.x_g, dtype=float)
    e = r - xg
    if not res.stable or not np.all(np.isfinite(e)):
        c = math.sqrt(penalty * float(r @ r) / r.size) if r.size else 1.0
        return np.full(r.size, max(c, 1e-300)), False
    return e, True


def tune_pid(
    simulate: Callable[[np.ndarray], Response],
    start_gains: np.ndarray,
    param: Parametrisation,
    metrics: Callable[[Response], tuple[float, float]],
    *,
    max_evaluations: int = 400,
    ftol: float = 1e-8,
    xtol: float = 1e-8,
    fd_step: float = 1e-6,
    penalty: float = 10.0,
) -> TuningResult:
    """Tune PID gains by Levenberg–Marquardt on the gripper tracking error.

    Parameters
    ----------
    simulate : callable
        ``simulate(gains) -> Response`` (gains in ``GAIN_NAMES[param.kind]`` order).
    start_gains : ndarray
        Starting gains (natural units).
    param : Parametrisation
        LTI or LPV variables (module notes).
    metrics : callable
        ``metrics(response) -> (tv1, tv2)`` for the final design.
    max_evaluations : int
        Limit on simulations (finite-difference ones included).
    ftol, xtol : float
        MINPACK tolerances on relative cost reduction and step.
    fd_step : float
        Forward-difference step in θ (a relative change of the gains).
    penalty : float
        Cost of an unstable candidate as a multiple of ½ Σ r² (module notes).

    Returns
    -------
    TuningResult
    """
    t0 = time.perf_counter()
    if max_evaluations < param.n + 2:
        raise ParameterError(f"max_evaluations must be >= {param.n + 2}, got {max_evaluations}")
    theta0 = param.to_theta(start_gains)
    n_eval = 0
    last: dict[str, np.ndarray] = {}

    unstable_residual: list[np.ndarray] = []  # the penalty vector, set by the first run

    def evaluate(theta: np.ndarray) -> np.ndarray:
        nonlocal n_eval
        gains = param.to_gains(theta)
        if unstable_residual and not np.all(np.isfinite(gains)):
            return unstable_residual[0]  # exp overflow of a wild LM step: as unstable
        n_eval += 1
        res = simulate(gains)
        if not unstable_residual:
            unstable_residual.append(_residuals(_Unstable(res.r), penalty)[0])
        return _residuals(res, penalty)[0]

    def fun(theta: np.ndarray) -> np.ndarray:
        if "theta" in last and np.array_equal(theta, last["theta"]):
            return last["f"]
        f = evaluate(theta)
        last["theta"], last["f"] = theta.copy(), f
        return f

    def jac(theta: np.ndarray) -> np.ndarray:
        f0 = fun(theta)
        J = np.empty((f0.size, theta.size))
        for j in range(theta.size):
            th = theta.copy()
            th[j] += fd_step
            J[:, j] = (evaluate(th) - f0) / fd_step
        return J

    f_start = fun(theta0)
    initial_cost = 0.5 * float(f_start @ f_start)
    # MINPACK counts its own function calls; leave room for the Jacobian's simulations
    max_nfev = max(1, max_evaluations // (param.n + 1))
    sol = least_squares(fun, theta0, jac=jac, method="lm", ftol=ftol, xtol=xtol,
                        gtol=1e-12, max_nfev=max_nfev)
    gains = param.to_gains(sol.x)
    final = simulate(gains)
    n_eval += 1
    e, stable = _residuals(final, penalty)
    tv1, tv2 = metrics(final) if stable else (math.inf, math.inf)
    converged = sol.status > 0
    message = sol.message if stable else (
        f"{sol.message}; final gains give an unstable loop"
        + (f" ({final.reason})" if getattr(final, "reason", "") else ""))
    return TuningResult(
        controller=param.kind,
        gains=gains,
        initial_gains=np.asarray(start_gains, dtype=float).copy(),
        success=bool(converged and stable),
        status=int(sol.status),
        message=message,
        n_iterations=int(sol.njev or 0),
        n_evaluations=n_eval,
        cost=0.5 * float(e @ e),
        initial_cost=initial_cost,
        stable=stable,
        tv1=float(tv1),
        tv2=float(tv2),
        wall_s=time.perf_counter() - t0,
    )
