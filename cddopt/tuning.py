"""Stage 6 — Levenberg–Marquardt tuning of LTI and LPV PID gains (paper eqs. 17–20).

Problem
-------
``min_S ½ Σ_i f_i(S)²`` over the gains S.  The residuals f are the objective's
(:class:`Tracking`, :class:`MoveAndSettle`, docs/model.md §2.7); the paper's (eq. 17,
``objective="tracking"``) are ``f_i = r_i − x_g,i(S)``, ``r`` and ``x_g`` the reference
and the gripper position on the simulation's output grid.  Solved with
scipy ``least_squares(method="lm")`` (MINPACK ``lmder``, the paper's method) and a
forward-difference Jacobian computed here (one extra simulation per variable and
iteration; the fixed-step simulator is deterministic, so the default step is safe —
docs/model.md §7).

The physical box
----------------
The gains are confined to a box derived from the plant's rigid moving mass ``m`` (kg;
motor + whole beam + gripper), in the coordinates of the rigid-body loop
``m s² + K_D s + K_P`` (the PID on the double integrator ``1/(m s²)``)::

    f_bw = √(K_P / m) / 2π          position bandwidth, Hz
    ζ    = K_D / (2 √(m K_P))       damping ratio of the rigid-body loop
    ρ    = ω_i / (2π f_bw),  ω_i = K_I / K_P   integrator zero over the bandwidth

:class:`GainBox` holds the ranges (defaults and their reasons in
:data:`DEFAULT_BANDWIDTH_RANGE_HZ`, :data:`DEFAULT_DAMPING_RANGE`,
:data:`DEFAULT_INTEGRAL_RATIO_RANGE`).  Inversely ``K_P = m ω²``, ``K_D = 2 ζ m ω``,
``K_I = ρ ω K_P`` with ``ω = 2π f_bw``.

Optimiser variables
-------------------
Each box coordinate ``x ∈ [x_lo, x_hi]`` is reached from an unconstrained variable
``u`` by ``ln x = c + h sin(u / h)`` with ``c`` the middle and ``h`` the half-width
of ``[ln x_lo, ln x_hi]`` (the sine transform MINUIT uses for doubly bounded
parameters): smooth, ``d ln x / du = 1`` at the centre (a step in ``u`` is a relative
change of the coordinate, so one finite-difference step suits all), and every ``u`` —
even ±1e300 or ±inf — lands in the closed box, so a wild LM step can neither overflow
a gain nor leave the box.  LM itself stays unconstrained (``method="lm"``).  Why a
sine and not tanh/logistic: near an edge those approach it exponentially, so when the
optimum is at the edge (K_I at its floor is typical: the integrator only hurts a
tracking cost) LM creeps towards it for hundreds of simulations, and a start far out
in u sees no gradient at all — measured, LM from 25 Hz on the rigid-mass test stuck
at the K_I floor.  With the sine an edge is reached at finite u, where the cost is
quadratic in u, and a step past it folds back into the box.

* LTI: ``θ = (u_f, u_ζ, u_ρ)``.
* LPV (``K(l) = K_0 + l K_1``, eq. 20): the schedule's values at the two ends
  ``l_a, l_b`` of the length range, each a point of the box:
  ``θ = (u_f(l_a), u_f(l_b), u_ζ(l_a), u_ζ(l_b), u_ρ(l_a), u_ρ(l_b))``;
  ``K_1 = (K(l_b) − K(l_a)) / (l_b − l_a)``, ``K_0 = K(l_a) − l_a K_1``.
  Between the ends every gain is a convex combination of its end values, so K_P(l),
  hence f_bw(l), stays inside its range over the whole length range, as do ζ(l) ≤ ζ_hi
  (``K_D ≤ 2 ζ_hi √(m K_P)`` is a convex set, √ being concave) and ρ(l) ≥ ρ_lo (the set
  ``K_I ≥ ρ_lo K_P^{3/2}/√m`` is convex).  The other two sides, ζ ≥ ζ_lo and ρ ≤ ρ_hi,
  hold at the ends and inside up to a factor ``2√q/(1+q)`` where ``q`` is the ratio of
  the end bandwidths (0.94 for q = 2, 0.8 for q = 4):
  :meth:`Parametrisation.schedule_range` reports the exact range over the schedule.

Several starts
--------------
:func:`tune_pid` takes several starting gain sets.  Each start is *screened* by one
simulation; LM runs from the ``n_full`` best-screened starts (default 1), to
convergence or to the remaining evaluation budget, and the best final cost wins.
The cost of every simulation, in the order run, is kept (``cost_history``), and
each start's final cost (its screening cost if LM did not run from it).  When LM ran
from several starts and a run ended more than :data:`START_AGREEMENT_RTOL` (1 %) away
from the kept design in any gain, the message says so ("starts disagree: start 3 ended
…"); the best by the objective is kept.

Unstable candidates
-------------------
A trial gain set for which the simulation reports instability (or any non-finite
sample) gets the residual vector ``c·1`` with ``½ Σ c² = penalty · ½ Σ r_i²`` (default
penalty 10: ten times worse than not moving at all).  It is finite, so MINPACK simply
rejects the step and raises its damping; the final result records whether the loop
of the returned gains is stable.

Evaluation budget
-----------------
``max_evaluations`` counts simulations (screening, LM and finite-difference ones) of
the whole tuning.  The LM runs share what the screening leaves equally, a run's unused
share passing to the next; a run stopped at its share is resumed from its best point
with what the others left, so that no run stops while the tuning's budget lasts
(measured, pick-place r = 20 mm optimised LPV PID: the first of two runs stopped at
its 499 simulations, the second used 333, and resumed the first converged 21 later).
When the budget is used up inside an LM run, the run stops and keeps the best point it
has simulated; the result says "not converged: stopped at the evaluation limit".
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np

from cddopt.controllers import GAIN_NAMES
from cddopt.errors import ParameterError

__all__ = [
    "DEFAULT_BANDWIDTH_RANGE_HZ",
    "DEFAULT_DAMPING_RANGE",
    "DEFAULT_FULL_RUNS",
    "DEFAULT_INTEGRAL_RATIO_RANGE",
    "DEFAULT_SETTLE_WINDOW",
    "DEFAULT_START_BANDWIDTHS_HZ",
    "GAIN_NAMES",
    "GAIN_UNITS",
    "GainBox",
    "MoveAndSettle",
    "RobustnessPenalty",
    "OBJECTIVES",
    "Parametrisation",
    "Tracking",
    "TuningResult",
    "box_start",
    "initial_gains",
    "interpolate_lpv_gains",
    "lpv_parametrisation",
    "lti_parametrisation",
    "make_objective",
    "tune_pid",
]

ControllerKind = Literal["lti", "lpv"]

GAIN_UNITS: dict[str, tuple[str, ...]] = {
    "lti": ("N/m", "N/(m s)", "N s/m"),
    "lpv": ("N/m", "N/m^2", "N/(m s)", "N/(m^2 s)", "N s/m", "N s/m^2"),
}

#: Position bandwidth f_bw range, Hz.  Lower 0.5 Hz: below it the rigid loop's settling
#: time (≈ 4/(ζ ω) = 1.3 s at ζ = 1) exceeds three pulse periods (0.4 s) and is of the
#: order of a whole run — no longer a position loop (the K_P → 0 "velocity servo" the
#: unbounded tuner found); it is still two decades below the first beam mode (32 Hz at
#: l = 0.53 m), so it does not restrict designs that respect the mode.  Upper 200 Hz:
#: three times the top of the first-mode band (32–66 Hz, docs/model.md §1) — a rigid-body loop
#: beyond it would have to control the beam modes, which a collocated PID on the
#: encoder cannot — and 1/5 of the derivative-filter corner (1000 Hz), where the
#: filter's phase lag at the bandwidth is still only atan(1/5) = 11°.
DEFAULT_BANDWIDTH_RANGE_HZ: tuple[float, float] = (0.5, 200.0)
#: Damping ratio ζ range of the rigid-body loop.  Lower 0.1: the rigid loop overshoots
#: by exp(−πζ/√(1−ζ²)) = 73 % — a lightly damped servo nobody runs a pick-and-place
#: axis with.  Upper 5: the loop's slow real pole sits at ω(ζ − √(ζ²−1)) ≈ ω/10, i.e.
#: beyond it K_D dominates and the loop is a velocity servo with a weak position trim
#: (its "bandwidth" loses meaning), and the derivative's high-frequency gain K_D ω_d
#: that amplifies encoder noise grows with ζ.
DEFAULT_DAMPING_RANGE: tuple[float, float] = (0.1, 5.0)
#: Integrator-zero ratio ρ = ω_i / ω_bw range.  Upper 1: an integrator zero at the
#: bandwidth already costs 45° of phase there; above it the integral action destabilises
#: the rigid loop.  Lower 1e-3: the integrator's time constant is then 1000/ω_bw
#: (1.6 s at 100 Hz, 32 s at 5 Hz) — longer than a run, so integral action (needed to
#: remove a steady force such as friction or cable drag) would not act at all; the cost
#: is flat below it, and a flat direction only lets LM drift.
DEFAULT_INTEGRAL_RATIO_RANGE: tuple[float, float] = (1e-3, 1.0)
#: Default LTI start bandwidths f_bw, Hz: one start on each side of the nominal beam's
#: first-mode band (32–66 Hz over the length range, docs/model.md §1) and one low.  5 Hz: a soft
#: loop whose force stays small (it suits a tight force limit); 15 Hz: half the lowest
#: first mode (32 Hz at l = 0.53 m), the usual rule for a rigid-body loop below a
#: flexible mode; 40 Hz: inside the band, where a loop that drives through the mode
#: can win at the short lengths.  The cost has separate basins (measured on the
#: paper's plant: LM from 2 Hz stopped at a higher local minimum than from 5–15 Hz).
DEFAULT_START_BANDWIDTHS_HZ: tuple[float, ...] = (5.0, 15.0, 40.0)
#: LM runs of a multi-start tuning, from the best-screened starts.  One: on the paper's
#: plant (r = 0.012 m, pulses, force limits 500 N, 2000 N and none) LM from the
#: best-screened of 5, 15, 40 Hz ended within 1e-4 (relative) of the best of LM runs
#: from all of 2, 5, 15, 40, 100 Hz, at a third of the cost; for r = 0.010 and 0.016 m
#: (2000 N) LM from all three starts ended at the same cost as from the best-screened.
DEFAULT_FULL_RUNS: int = 1
#: Start damping ratio: critically damped rigid loop (no overshoot, fastest without).
START_DAMPING: float = 1.0
#: Start integrator ratio: integrator zero a decade below the bandwidth (textbook PID).
START_INTEGRAL_RATIO: float = 0.1
#: A start is placed no closer to an edge than ``|sin(u/h)| = 0.9`` (5 % of the
#: log-range inside it): on an edge the sine map is stationary (d x/du = 0), so LM
#: could never move a coordinate off it — an interpolated LPV schedule with K_I ≤ 0 at
#: one end would keep K_I at its floor there.
START_INSET: float = 0.9
#: Cost of a trial's robustness block, as a multiple of the current point's cost, from
#: which the trial is rejected without simulating it (:meth:`_EdgeFreezingLM.fun`): 101,
#: just above 100 — MINPACK's lmder takes a trial whose residual norm is at least 10
#: times the current one as actual reduction −1, whatever the excess, so from there the
#: step, its rejection and the next trust region are the same as after the simulation.
CERTAIN_REJECTION: float = 101.0
#: Relative cost decrease per LM iteration below which coordinates at an edge are
#: fixed there (:func:`_lm_run`): 1e-4 — far above ftol, far below the decrease of an
#: iteration that is still getting somewhere (1e-2…1e-1 measured on the paper's plant).
EDGE_STALL: float = 1e-4
#: A coordinate within this relative distance of a box edge counts as "at the bound".
AT_BOUND_RTOL: float = 0.01


class Response(Protocol):
    """What a simulation must return for tuning (:class:`cddopt.metrics.SimResult`)."""

    r: np.ndarray
    x_g: np.ndarray
    stable: bool


# --------------------------------------------------------------------------- objectives
#: The objectives of a tuning (``optimiser.objective``), docs/model.md §2.7.
OBJECTIVES: tuple[str, ...] = ("tracking", "move_and_settle")
#: Fraction of each plateau of r, at its end, in which :class:`MoveAndSettle` asks for the
#: gripper inside the band: the second half.  The first half is the move's time budget
#: (the paper's pulses: 0.1 s for a 0.1 m move that takes at least 0.075 s at 2 kN on
#: 28 kg), the second the dwell in which a placement head picks or places.
DEFAULT_SETTLE_WINDOW: float = 0.5
#: Weight of the settle term: an RMS error of one band over the settle windows costs as
#: much as an RMS tracking error of one whole stroke (the most a move that gets there can
#: cost); so outside the band settling dominates, inside it the two trade.
SETTLE_WEIGHT: float = 1.0
#: TV2 excess, as a fraction of the limit, that costs as much as one band in the settle
#: windows (a soft constraint: zero below the limit, steep above it).
TV_EXCESS_SCALE: float = 0.01


class Tracking:
    """The paper's residuals (eq. 17): ``f_i = r_i − x_g,i`` (m), every output sample."""

    name = "tracking"

    def residuals(self, res: Response) -> np.ndarray:
        return np.asarray(res.r, dtype=float) - np.asarray(res.x_g, dtype=float)

    def still(self, r: np.ndarray) -> np.ndarray:
        """Residuals of an axis that never moves (the gripper at rest at 0)."""
        return np.asarray(r, dtype=float)


class MoveAndSettle:
    """Move-and-settle residuals (docs/model.md §2.7), dimensionless::

        f = [ e_i / (A √N)                          i = 1…N     tracking (eq. 17, scaled)
              √w_s e_j / (b √N_W)                   j ∈ W       gripper in the band
              max(0, TV2 − TV_max) / (s TV_max) ]               TV2 ≤ TV_max (soft)

    ``e = r − x_g`` (m) on the N output samples, A the stroke (range of r and of the rest
    position 0), b the settle band (m), W the settle windows — the last ``window``
    fraction of the samples of every plateau of r (:func:`cddopt.metrics.plateaus`),
    N_W their count — w_s = :data:`SETTLE_WEIGHT`, s = :data:`TV_EXCESS_SCALE`.  Every
    term is a smooth (quadratic) function of the response except the TV2 hinge, which is
    continuous; a band-sized error is 1 in the second block, far above rounding.
    """

    name = "move_and_settle"

    def __init__(self, band: float, tv_limit: float, window: float = DEFAULT_SETTLE_WINDOW
                 ) -> None:
        for name, v, hi in (("settle band", band, math.inf), ("tv_limit", tv_limit, math.inf),
                            ("settle window", window, 1.0)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0 < v <= hi):
                raise ParameterError(f"{name} must be in (0, {hi:g}], got {v!r}")
        self.band, self.tv_limit, self.window = float(band), float(tv_limit), float(window)
        self._r: np.ndarray | None = None
        self._idx = np.zeros(0, dtype=np.intp)
        self._scale = (1.0, 1.0)

    def _layout(self, r: np.ndarray) -> tuple[np.ndarray, float, float]:
        """Settle-window indices and the two scales of ``r`` (computed once per reference)."""
        if self._r is None or not np.array_equal(self._r, r):
            from cddopt.metrics import plateaus

            idx = [np.arange(last - int(math.floor(self.window * (last - first))), last + 1)
                   for first, last in plateaus(r)]
            self._idx = np.concatenate(idx) if idx else np.zeros(0, dtype=np.intp)
            stroke = float(max(np.max(r), 0.0) - min(np.min(r), 0.0)) if r.size else 0.0
            stroke = stroke if stroke > 0 else 1.0
            n_w = max(self._idx.size, 1)
            self._scale = (1.0 / (stroke * math.sqrt(r.size)),
                           math.sqrt(SETTLE_WEIGHT) / (self.band * math.sqrt(n_w)))
            self._r = r.copy()
        return self._idx, *self._scale

    def _stack(self, r: np.ndarray, e: np.ndarray, tv2: float) -> np.ndarray:
        idx, s_track, s_settle = self._layout(r)
        excess = max(0.0, tv2 - self.tv_limit) / (TV_EXCESS_SCALE * self.tv_limit)
        return np.concatenate([e * s_track, e[idx] * s_settle, [excess]])

    def residuals(self, res: Response) -> np.ndarray:
        r = np.asarray(res.r, dtype=float)
        xg = np.asarray(res.x_g, dtype=float)
        ref_tv = getattr(res, "reference_tv", None)
        if ref_tv is None:  # the reference's TV from the rest position 0
            ref_tv = float(np.sum(np.abs(np.diff(np.concatenate([[0.0], r])))))
        tv2 = float(np.sum(np.abs(np.diff(xg)))) / ref_tv if ref_tv > 0 else 0.0
        return self._stack(r, r - xg, tv2)

    def still(self, r: np.ndarray) -> np.ndarray:
        r = np.asarray(r, dtype=float)
        return self._stack(r, r, 0.0)


#: M_S excess over the hinge (a fraction of it) at one frozen length that costs as much as
#: the tuning's costliest start (:class:`RobustnessPenalty`): 1 %.  A soft constraint's
#: optimum lies past its hinge, by δ ≈ G s²/(2 C_ref) (G = −dC/dx, the objective's pull):
#: with 10 % the rigid-mass test's (tests/test_tuning.py: the objective is 0 at M_S 2.6)
#: ended at M_S 2.008, past the verdict's limit; with 1 %, at 1.9813 (δ = 6.5e-4).
ROBUSTNESS_EXCESS_SCALE: float = 0.01
#: Where the penalty's hinge sits inside the verdict's M_S limit, a fraction of it: the
#: hinge at (1 − 0.01) · limit (1.98 for the 6 dB limit 2, 0.09 dB inside).  A soft
#: constraint's optimum lies on or just past its hinge, where the objective's pull meets
#: the penalty's: with the hinge on the limit itself LM ended 3e-7 past it (Table I,
#: r = 12 mm, l = 0.43 m: M_S 2.0000006 "> 2"), and a run stopped by ftol or the budget
#: a little further.  1 % keeps that overshoot inside the verdict's limit by more than
#: four orders of magnitude and costs the design nothing a drive engineer would trade.
MS_HINGE_MARGIN: float = 0.01


@dataclass(frozen=True, slots=True)
class RobustnessPenalty:
    """The tuner's robustness constraint M_S ≤ ``limit`` at every frozen length, as a
    least-squares block appended to the objective's residuals (so LM stays applicable)::

        h = (1 − MS_HINGE_MARGIN) · limit                          the hinge
        f_R,k = √(2 C_ref) · φ(M_S(l_k)/h − 1) / s                 k = 1…K lengths
        f_S,kj = √(2 C_ref / N_k) · φ(|S(l_k, f_j)|/h − 1) / s      j = 1…N_k

    φ(x) = max(0, x) with its corner rounded over [0, ε] (:data:`HINGE_ROUNDING`),
    s = :data:`ROBUSTNESS_EXCESS_SCALE`, C_ref fixed once per tuning by
    :func:`tune_pid`'s screening: the objective's cost of the best start the constraint
    admits (stable, M_S within the hinge at every length), or if none does, the largest
    over the stable starts (an unstable length then costs 10⁴ times every start).  An
    M_S 1 % above the hinge at one length costs C_ref; below the hinge the block is 0 (the
    optimum is the objective's).  Not simply the best start: it may be one the
    constraint excludes (on a 1 kHz drive with one sample of delay, starts at 15 and 40
    Hz are unstable at their length and have 1/240 and 1/13000 of the 5 Hz start's
    cost), and against its cost an unstable length was worth taking
    (tests/test_tuning.py).  C_ref, not the cost of not moving: the
    designs LM reaches cost from ~1e-12 (a placement move inside its band) to a few
    tenths (eq. 17 on saturated steps) of the cost of not moving, and a weight fixed
    against it made the hinge, at the placement study's optima, ~1e11 times stiffer than
    the objective — a valley narrower than the finite-difference step, along which LM
    crept to the evaluation limit (issue 19; measured, Table I r = 16 mm l = 0.43 m: 999
    simulations, cost 8.07e-6).  Not the cost C of each candidate either (the product
    C (1 + Σ (x/s)²)): far above the hinge that pulls as weakly towards it as towards a
    lower C, and LM crept there instead (paper study, r = 10 mm, l = 0.43 m, from 40 Hz:
    800 simulations at M_S 2.56).  The hinge sits :data:`MS_HINGE_MARGIN` inside the
    verdict's limit, so that a design tuned onto it is judged robust.  A length whose
    frozen loop is unstable counts as an excess of 1.  Continuous in the gains, with a
    continuous slope at the hinge.

    The second block (when ``profile`` is given) is the excess of |S| at every frequency
    of each length's grid.  M_S alone is a max over frequency: where two peaks of |S|
    are equal its gradient jumps, and LM stops on that kink above the limit (measured:
    Table I, r = 12 mm, l = 0.53 m, from the 40 Hz start, LM stopped at M_S = 2.26 and,
    with the hinge at 1.98, at 2.05).  The excess over every frequency is smooth
    there and points where every peak above the hinge falls; it vanishes with the first
    block, so the optimum is unchanged.

    Parameters
    ----------
    peaks : callable
        gains → M_S at each frozen length (e.g.
        :meth:`cddopt.loop_metrics.SensitivityPeaks.m_s`; inf = unstable there).
    limit : float
        The verdict's M_S limit, > 1 (default 2, the 6 dB modulus margin).
    profile : callable, optional
        gains → (M_S per length, |S| on each length's grid, NaN where unstable)
        (:meth:`cddopt.loop_metrics.SensitivityPeaks.profile`); replaces ``peaks``.
    """

    peaks: Callable[[np.ndarray], np.ndarray]
    limit: float = 2.0
    profile: Callable[[np.ndarray], tuple] | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.limit, (int, float)) and math.isfinite(self.limit)
                and self.limit >= 1.0):
            raise ParameterError(f"M_S limit must be >= 1, got {self.limit!r}")

    @property
    def hinge(self) -> float:
        """The M_S above which the penalty acts."""
        return (1.0 - MS_HINGE_MARGIN) * self.limit

    def residuals(self, gains: np.ndarray, reference: float) -> np.ndarray:
        """The block at ``gains``; ``reference`` is the cost C_ref (see the class notes)."""
        g = np.asarray(gains, float)
        if self.profile is None:
            ms, prof = np.asarray(self.peaks(g), float), None
        else:
            ms, prof = self.profile(g)
            ms = np.asarray(ms, float)
        h = self.hinge
        excess = np.where(np.isfinite(ms), _rounded_excess(ms / h - 1.0), 1.0)
        scale = math.sqrt(2.0 * max(reference, 1e-300))
        out = [scale * excess / ROBUSTNESS_EXCESS_SCALE]
        # a (K, m) profile (every length's grid of one size) in one pass, row after row
        # as the list's arrays: the same element-wise operations, the same numbers
        stacked = isinstance(prof, np.ndarray) and prof.ndim == 2
        for s_abs in ([prof] if stacked else prof or ()):  # NaN (unstable, counted above): 0
            s_abs = np.asarray(s_abs, float)
            ex = np.where(np.isfinite(s_abs), _rounded_excess(s_abs / h - 1.0), 0.0)
            m = s_abs.shape[-1] if s_abs.ndim else 1
            out.append((scale / math.sqrt(max(m, 1)) * ex / ROBUSTNESS_EXCESS_SCALE).ravel())
        return np.concatenate(out)


#: Where the penalty's hinge is rounded, as an excess over it: 1e-3, a tenth of the
#: hinge's margin to the verdict's limit (:data:`MS_HINGE_MARGIN`).  The excess enters
#: as x²/(2ε) up to ε and as x − ε/2 beyond (:func:`_rounded_excess`), so the block's
#: derivative is continuous at the hinge: with the plain max(0, x) the Gauss–Newton
#: model jumped from "no constraint" to "constraint at full slope" as LM crossed it, and
#: LM alternated between the two sides with a shrinking step (measured, pick-place, r =
#: 12 mm LTI PID: two of three LM runs stopped at their share of the evaluation limit,
#: ending 0.6 % and 70 % above the best cost; rounded, all three ended within 1e-5 of it).
HINGE_ROUNDING: float = 1e-3


def _rounded_excess(x: np.ndarray) -> np.ndarray:
    """max(0, x) with its corner rounded over [0, :data:`HINGE_ROUNDING`] (C¹)."""
    x = np.asarray(x, float)
    e = HINGE_ROUNDING
    with np.errstate(invalid="ignore"):
        return np.where(x <= 0, 0.0, np.where(x < e, x * x / (2 * e), x - e / 2))


def make_objective(name: str = "tracking", *, band: float | None = None,
                   tv_limit: float | None = None, window: float = DEFAULT_SETTLE_WINDOW):
    """The objective ``name`` (:data:`OBJECTIVES`); ``move_and_settle`` needs the band (m)
    and the TV2 limit."""
    if name == "tracking":
        return Tracking()
    if name == "move_and_settle":
        if band is None or tv_limit is None:
            raise ParameterError("move_and_settle needs the settle band (m) and the TV2 limit")
        return MoveAndSettle(band, tv_limit, window)
    raise ParameterError(f"objective must be one of {', '.join(OBJECTIVES)}, got {name!r}")


def initial_gains(moving_mass: float, bandwidth_hz: float) -> np.ndarray:
    """Loop-shaping PID ``[K_p, K_i, K_d]`` for a double integrator of mass ``moving_mass``.

    Derivative zero at ``ω_c/3``, integrator zero at ``ω_c/10``, unit loop gain at the
    crossover ``ω_c = 2π bandwidth_hz``: ``K_p = m ω_c² / √10``, ``K_d = 3 K_p / ω_c``,
    ``K_i = K_p ω_c / 10``.  (The tuner's starts are :func:`box_start`.)

    Parameters
    ----------
    moving_mass : float
        Rigid mass moved by F_m, kg (motor + whole beam + gripper).
    bandwidth_hz : float
        Target crossover frequency f_c, Hz.

    Returns
    -------
    ndarray, shape (3,)
        K_p (N/m), K_i (N/(m s)), K_d (N s/m).

    Examples
    --------
    >>> kp, ki, kd = initial_gains(1.0, 1 / (2 * math.pi))  # ω_c = 1 rad/s
    >>> round(float(kp), 4), round(float(ki), 5), round(float(kd), 4)
    (0.3162, 0.03162, 0.9487)
    """
    _check_mass(moving_mass)
    if not (bandwidth_hz > 0 and math.isfinite(bandwidth_hz)):
        raise ParameterError(f"bandwidth_hz must be > 0 Hz, got {bandwidth_hz!r}")
    wc = 2 * math.pi * bandwidth_hz
    kp = moving_mass * wc**2 / math.sqrt(10.0)
    return np.array([kp, kp * wc / 10.0, 3.0 * kp / wc])


def _check_mass(m: float) -> None:
    if not (isinstance(m, (int, float)) and math.isfinite(m) and m > 0):
        raise ParameterError(f"moving_mass must be > 0 kg, got {m!r}")


def _check_range(name: str, unit: str, rng) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in rng)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be a pair (min, max){unit}, got {rng!r}") from None
    if not (0 < lo < hi < math.inf):
        raise ParameterError(f"{name} must satisfy 0 < min < max < inf{unit}, got {rng!r}")
    return lo, hi


@dataclass(frozen=True, slots=True)
class GainBox:
    """Physical box of PID gains for a rigid moving mass (module notes).

    Parameters
    ----------
    moving_mass : float
        m, kg (motor + whole beam + gripper).
    bandwidth_hz : (float, float)
        Range of the position bandwidth ``f_bw = √(K_P/m)/2π``, Hz.
    damping : (float, float)
        Range of the rigid-loop damping ratio ``ζ = K_D / (2√(m K_P))``.
    integral_ratio : (float, float)
        Range of ``ρ = (K_I/K_P) / (2π f_bw)``.

    Examples
    --------
    >>> box = GainBox(1.0)
    >>> kp, ki, kd = box.gains(1 / (2 * math.pi), 1.0, 0.1)   # ω = 1 rad/s
    >>> round(float(kp), 6), round(float(ki), 6), round(float(kd), 6)
    (1.0, 0.1, 2.0)
    >>> [round(float(c), 6) for c in box.coordinates([kp, ki, kd])]
    [0.159155, 1.0, 0.1]
    """

    moving_mass: float
    bandwidth_hz: tuple[float, float] = DEFAULT_BANDWIDTH_RANGE_HZ
    damping: tuple[float, float] = DEFAULT_DAMPING_RANGE
    integral_ratio: tuple[float, float] = DEFAULT_INTEGRAL_RATIO_RANGE
    _log_lo: np.ndarray = field(init=False, repr=False, compare=False)
    _log_hi: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _check_mass(self.moving_mass)
        b = _check_range("bandwidth_hz", " Hz", self.bandwidth_hz)
        z = _check_range("damping", "", self.damping)
        q = _check_range("integral_ratio", "", self.integral_ratio)
        object.__setattr__(self, "bandwidth_hz", b)
        object.__setattr__(self, "damping", z)
        object.__setattr__(self, "integral_ratio", q)
        object.__setattr__(self, "_log_lo", np.log([b[0], z[0], q[0]]))
        object.__setattr__(self, "_log_hi", np.log([b[1], z[1], q[1]]))

    @property
    def ranges(self) -> tuple[tuple[float, float], ...]:
        return (self.bandwidth_hz, self.damping, self.integral_ratio)

    def gains(self, bandwidth_hz, damping, integral_ratio) -> np.ndarray:
        """``[K_P, K_I, K_D]`` (N/m, N/(m s), N s/m) of box coordinates (arrays broadcast)."""
        w = 2 * np.pi * np.asarray(bandwidth_hz, dtype=float)
        m = self.moving_mass
        kp = m * w**2
        return np.stack([kp, np.asarray(integral_ratio, dtype=float) * w * kp,
                         2 * np.asarray(damping, dtype=float) * m * w])

    def coordinates(self, gains) -> np.ndarray:
        """``[f_bw (Hz), ζ, ρ]`` of ``[K_P, K_I, K_D]``; needs K_P > 0 (else NaN)."""
        kp, ki, kd = (np.asarray(g, dtype=float) for g in gains)
        m = self.moving_mass
        with np.errstate(divide="ignore", invalid="ignore"):
            w = np.sqrt(kp / m)
            return np.stack([w / (2 * np.pi), kd / (2 * np.sqrt(m * kp)), ki / (kp * w)])

    def project(self, gains) -> tuple[np.ndarray, bool]:
        """Box coordinates of ``gains`` clipped into the box, and whether any was moved.

        A gain set with K_P ≤ 0 (or non-finite) is taken to the lowest bandwidth; a
        non-positive K_I or K_D to the lowest integrator ratio or damping.
        """
        c = self.coordinates(gains)
        shape = (3,) + (1,) * (c.ndim - 1)
        lo = np.exp(self._log_lo).reshape(shape)
        hi = np.exp(self._log_hi).reshape(shape)
        c = np.where(np.isfinite(c) & (c > 0), c, lo)
        out = np.clip(c, lo, hi)
        moved = not np.allclose(out, c, rtol=1e-12, atol=0.0)
        return out, moved

    # --- unconstrained variables: ln x = c + h tanh(u/h) ---------------------------
    def _centre_half(self) -> tuple[np.ndarray, np.ndarray]:
        return 0.5 * (self._log_lo + self._log_hi), 0.5 * (self._log_hi - self._log_lo)

    def from_free(self, u: np.ndarray) -> np.ndarray:
        """Box coordinates (3, …) of unconstrained variables u (3, …); always inside."""
        c, h = self._centre_half()
        u = np.asarray(u, dtype=float)
        shape = (3,) + (1,) * (u.ndim - 1)
        c, h = c.reshape(shape), h.reshape(shape)
        with np.errstate(over="ignore", invalid="ignore"):
            t = np.sin(u / h)
        # ±inf → the edge it points to, NaN → the centre: never a NaN gain
        t = np.where(np.isfinite(u), t, np.where(np.isnan(u), 0.0, np.sign(u)))
        return np.clip(np.exp(c + h * t), np.exp(self._log_lo.reshape(shape)),
                       np.exp(self._log_hi.reshape(shape)))

    def to_free(self, coords: np.ndarray, inset: float = 1.0) -> np.ndarray:
        """Unconstrained variables (principal branch, ``|u| ≤ π h/2``) of box coordinates,
        each first moved to ``|sin(u/h)| ≤ inset`` (1: only clipped into the box)."""
        c, h = self._centre_half()
        x = np.asarray(coords, dtype=float)
        shape = (3,) + (1,) * (x.ndim - 1)
        c, h = c.reshape(shape), h.reshape(shape)
        return h * np.arcsin(np.clip((np.log(x) - c) / h, -inset, inset))

    def edges(self, coords: np.ndarray, rtol: float = AT_BOUND_RTOL) -> list[tuple[int, str]]:
        """``(coordinate index, "lower"|"upper")`` of coordinates within ``rtol`` of an edge."""
        out = []
        for i, ((lo, hi), x) in enumerate(zip(self.ranges, np.asarray(coords, float),
                                              strict=True)):
            if x <= lo * (1 + rtol):
                out.append((i, "lower"))
            elif x >= hi / (1 + rtol):
                out.append((i, "upper"))
        return out


def box_start(box: GainBox, bandwidth_hz: float, damping: float = START_DAMPING,
              integral_ratio: float = START_INTEGRAL_RATIO) -> np.ndarray:
    """Start gains ``[K_P, K_I, K_D]`` at a position bandwidth (Hz), clipped into ``box``.

    Examples
    --------
    >>> box = GainBox(1.0, bandwidth_hz=(0.01, 10.0))
    >>> box_start(box, 1 / (2 * math.pi)).round(6).tolist()   # ω = 1 rad/s, ζ = 1
    [1.0, 0.1, 2.0]
    """
    if not (isinstance(bandwidth_hz, (int, float)) and math.isfinite(bandwidth_hz)
            and bandwidth_hz > 0):
        raise ParameterError(f"start bandwidth must be > 0 Hz, got {bandwidth_hz!r}")
    coords = np.clip([bandwidth_hz, damping, integral_ratio],
                     [r[0] for r in box.ranges], [r[1] for r in box.ranges])
    return box.gains(*coords)


@dataclass(frozen=True, slots=True)
class Parametrisation:
    """Map between optimiser variables θ and controller gains (module notes)."""

    kind: ControllerKind
    box: GainBox
    length_range: tuple[float, float] = (0.33, 0.53)

    @property
    def n(self) -> int:
        return len(GAIN_NAMES[self.kind])

    def end_coordinates(self, theta: np.ndarray) -> np.ndarray:
        """Box coordinates ``[f_bw, ζ, ρ]`` (3, k): k = 1 (LTI) or the 2 ends (LPV)."""
        th = np.asarray(theta, dtype=float)
        if th.shape != (self.n,):
            raise ParameterError(f"{self.kind} tuning needs {self.n} variables, got {th.size}")
        return self.box.from_free(th.reshape(3, -1))

    def to_gains(self, theta: np.ndarray) -> np.ndarray:
        """Gains (``GAIN_NAMES[kind]`` order) of θ; finite and in the box for every θ."""
        ends = self.box.gains(*self.end_coordinates(theta))  # (3 gains, k)
        if self.kind == "lti":
            return ends[:, 0].copy()
        la, lb = self.length_range
        k1 = (ends[:, 1] - ends[:, 0]) / (lb - la)
        k0 = ends[:, 0] - la * k1
        return np.column_stack([k0, k1]).ravel()

    def end_gains(self, gains: np.ndarray) -> np.ndarray:
        """``[K_P, K_I, K_D]`` (3, k) of a gain vector: itself (LTI) or at both ends (LPV)."""
        g = np.asarray(gains, dtype=float)
        if g.shape != (self.n,):
            raise ParameterError(f"{self.kind} PID needs {self.n} gains "
                                 f"{GAIN_NAMES[self.kind]}, got {g.size}")
        if self.kind == "lti":
            return g.reshape(3, 1)
        k0, k1 = g[0::2], g[1::2]
        return np.column_stack([k0 + l * k1 for l in self.length_range])

    def to_theta(self, gains: np.ndarray, inset: float = START_INSET
                 ) -> tuple[np.ndarray, bool]:
        """θ of ``gains`` projected into the box — a coordinate beyond ``inset``
        (:data:`START_INSET`) is moved in to it — and whether the projection moved them."""
        coords, moved = self.box.project(self.end_gains(gains))
        theta = self.box.to_free(coords, inset).ravel()
        back = self.box.from_free(theta.reshape(3, -1))
        return theta, bool(moved or not np.allclose(back, coords, rtol=1e-9, atol=0.0))

    def schedule_range(self, gains: np.ndarray, n: int = 41) -> np.ndarray:
        """Min and max of ``[f_bw, ζ, ρ]`` over the length range (rows), shape (3, 2)."""
        g = np.asarray(gains, dtype=float)
        if self.kind == "lti":
            c = self.box.coordinates(g)
            return np.column_stack([c, c])
        ls = np.linspace(*self.length_range, n)
        c = self.box.coordinates(g[0::2][:, None] + ls * g[1::2][:, None])
        return np.column_stack([c.min(axis=1), c.max(axis=1)])


def lti_parametrisation(box: GainBox) -> Parametrisation:
    """θ ↔ ``[K_P, K_I, K_D]`` inside ``box``."""
    return Parametrisation("lti", box)


def lpv_parametrisation(length_range: tuple[float, float], box: GainBox) -> Parametrisation:
    """θ ↔ ``[KP0, KP1, KI0, KI1, KD0, KD1]`` with both ends of the schedule in ``box``."""
    lo, hi = length_range
    if not (0 < lo < hi):
        raise ParameterError(f"length range must satisfy 0 < min < max, got {length_range!r}")
    return Parametrisation("lpv", box, (float(lo), float(hi)))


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
        Start of the LM run that won (after projection into the box).
    success : bool
        ``converged`` *and* the final loop is stable.
    status : int
        For programs: scipy ``least_squares`` status of the winning run (1 gtol, 2 ftol,
        3 xtol, 4 ftol and xtol; 0 evaluation limit) — or 5: every variable ended on a
        box edge (:func:`_lm_run`).  (A design evaluated without
        tuning, :mod:`cddopt.study.design`, carries 1 if stable, −1 if not.)
    message : str
        In words: converged or not and why, gains at a box edge, projection of the
        start, instability of the final loop.
    n_iterations : int
        LM iterations (Jacobian evaluations), all runs.
    n_evaluations : int
        Closed-loop simulations run, all starts, finite-difference ones included.
    cost, initial_cost : float
        ½ Σ f_i², the objective's cost (m² for ``tracking``, ½ Σ (r_i − x_g,i)²;
        dimensionless for ``move_and_settle``): final, and at the winning run's start.
    stable : bool
        The final gains give a stable closed loop.
    tv1, tv2 : float
        Total variations of the encoder and the gripper of the final design (docs/model.md §4).
    wall_s : float
        Seconds spent in this tuning.
    converged : bool
        The winning LM run met a tolerance (not stopped by the evaluation limit).
    cost_history : ndarray
        Cost of every simulation in the order run (screening, LM, finite differences;
        all starts), m².
    start_gains : ndarray, shape (k, n)
        Every start (after projection into the box).
    start_costs : ndarray, shape (k,)
        Final cost of each start: after its LM run, or its screening cost if LM did
        not run from it.
    at_bounds : tuple of str
        Box edges the final gains sit at (e.g. ``"K_P upper"``), empty if none.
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
    converged: bool = False
    cost_history: np.ndarray = field(default_factory=lambda: np.zeros(0))
    start_gains: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    start_costs: np.ndarray = field(default_factory=lambda: np.zeros(0))
    at_bounds: tuple[str, ...] = ()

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


def _objective_residuals(res: Response, penalty: float, objective=None
                         ) -> tuple[np.ndarray, bool]:
    """The objective's residuals of ``res`` and True, or for an unstable (or non-finite)
    response the constant vector whose cost is ``penalty`` × that of not moving, and False."""
    obj = Tracking() if objective is None else objective
    e = obj.residuals(res)
    ok = bool(res.stable) and bool(np.all(np.isfinite(e)))
    if not ok:
        still = obj.still(res.r)
        c = math.sqrt(2 * penalty * _half_square(still) / still.size) if still.size else 1.0
        e = np.full(still.size, max(c, 1e-300))
    return e, ok


def _with_robustness(e: np.ndarray, robustness: RobustnessPenalty | None, gains,
                     reference: float) -> np.ndarray:
    """``e`` followed by the robustness block of ``gains`` (reference cost ``reference``)."""
    if robustness is None:
        return e
    return np.concatenate([e, robustness.residuals(gains, reference)])


def _residuals(res: Response, penalty: float, objective=None,
               robustness: RobustnessPenalty | None = None, reference: float = math.nan,
               gains=None) -> tuple[np.ndarray, bool]:
    """:func:`_objective_residuals`, then the robustness block of ``gains`` when
    ``robustness`` is given (:class:`_Evaluator` for ``reference``)."""
    e, ok = _objective_residuals(res, penalty, objective)
    return _with_robustness(e, robustness, gains, reference), ok


def _half_square(f: np.ndarray) -> float:
    """½ Σ f².  (Not ``f @ f``: on a loaded 2-core machine OpenBLAS threads made that
    20 001-sample dot product take 11 ms — longer than a simulation; einsum, 8 µs.)"""
    return 0.5 * float(np.einsum("i,i->", f, f))


class _BudgetSpent(Exception):
    """Raised inside the LM callbacks when the evaluation budget is used up."""


_COORD = (("K_P", "Hz position bandwidth"), ("K_D", "damping ratio"),
          ("K_I", "× the position bandwidth: integrator zero"))
_REASONS = {
    1: "gradient below gtol = {gtol:g}",
    2: "relative cost change below ftol = {ftol:g}",
    3: "relative step below xtol = {xtol:g}",
    4: "relative cost change below ftol = {ftol:g} and relative step below xtol = {xtol:g}",
    5: "every variable reached a box edge and was fixed there",
}


def _edge_words(param: Parametrisation, gains: np.ndarray) -> tuple[list[str], list[str]]:
    """Short tags (``"K_P upper"``) and phrases for coordinates at a box edge."""
    coords = param.box.coordinates(param.end_gains(gains))  # (3, k)
    tags, words = [], []
    for k in range(coords.shape[1]):
        where = "" if param.kind == "lti" else f" at l = {param.length_range[k]:g} m"
        for i, side in param.box.edges(coords[:, k]):
            name, unit = _COORD[i]
            value = param.box.ranges[i][0 if side == "lower" else 1]
            detail = (f"{value:g} {unit}" if i == 0 else f"{unit} {value:g}" if i == 1
                      else f"integrator zero at {value:g} × the position bandwidth")
            tags.append(f"{name}{'' if param.kind == 'lti' else f'(l={param.length_range[k]:g} m)'}"
                        f" {side}")
            words.append(f"{name}{where} at its {side} bound ({detail})")
    return tags, words


class _AtEdge(Exception):
    """Raised inside LM when free coordinates reached a box edge and progress stalled."""

    def __init__(self, which: np.ndarray) -> None:
        super().__init__()
        self.which = which


class _EdgeFreezingLM:
    """The LM callbacks of one run: residuals, forward-difference Jacobian, edge freezing."""

    def __init__(self, evaluate, history: list[float], param: Parametrisation,
                 theta0: np.ndarray, screened: tuple[np.ndarray, Response], limit: int,
                 fd_step: float) -> None:
        self.evaluate, self.history, self.limit, self.fd_step = evaluate, history, limit, fd_step
        self.theta_all = theta0.copy()
        self.free = np.ones(theta0.size, dtype=bool)
        f_start, res_start = screened
        self.best = {"cost": _half_square(f_start), "theta": theta0.copy(), "response": res_start}
        self.cache = {"theta": theta0.copy(), "f": f_start}
        self.n_jac = 0
        self.half = np.repeat(param.box._centre_half()[1], theta0.size // 3)  # θ: (3, k) row-major
        self.last_cost = math.inf
        self.current_cost = self.best["cost"]  # MINPACK's current point (its fnorm)

    def full(self, x: np.ndarray) -> np.ndarray:
        """θ with the free coordinates set to ``x`` (the frozen ones on their edges)."""
        th = self.theta_all.copy()
        th[self.free] = x
        return th

    def fun(self, x: np.ndarray) -> np.ndarray:
        """Residuals at ``x``, one simulation (the last point is cached); tracks the best.

        A trial whose robustness block alone costs :data:`CERTAIN_REJECTION` times the
        current point's cost is not simulated: MINPACK takes any trial at least 10 times
        the current residual norm as actual reduction −1 (lmder), and the objective's
        block can only add to it, so the step is rejected and shrunk exactly as after a
        simulation; the block and zeros for the objective's block are returned (measured,
        pick-place: the first crossing of the M_S hinge, invisible to the linear model
        until crossed, cost LM up to three such trials an iteration)."""
        th = self.full(x)
        if np.array_equal(th, self.cache["theta"]):
            return self.cache["f"]
        f_r = self.evaluate.robust_block(th)
        if f_r is not None and _half_square(f_r) >= CERTAIN_REJECTION * self.current_cost:
            return np.concatenate([np.zeros(self.cache["f"].size - f_r.size), f_r])
        if len(self.history) >= self.limit:
            raise _BudgetSpent
        f, res = self.evaluate(th, f_r)
        self.cache["theta"], self.cache["f"] = th, f
        if self.history[-1] < self.best["cost"]:
            self.best.update(cost=self.history[-1], theta=th.copy(), response=res)
        return f

    def jac(self, x: np.ndarray) -> np.ndarray:
        """Forward differences J_j = (f(x + h e_j) − f(x)) / h, or _AtEdge when stalled there."""
        f0 = self.fun(x)
        th = self.full(x)
        c0 = _half_square(f0)
        s = np.sin(th / self.half)  # where each coordinate sits: ±1 on an edge
        near = self.free & (self.half * (1 - np.abs(s)) <= AT_BOUND_RTOL)  # ln-distance
        if near.any() and self.last_cost - c0 <= EDGE_STALL * c0:
            raise _AtEdge(near)
        self.last_cost = self.current_cost = c0
        if len(self.history) + x.size > self.limit:
            raise _BudgetSpent
        self.n_jac += 1
        J = np.empty((f0.size, x.size))
        for j in range(x.size):
            xj = x.copy()
            xj[j] += self.fd_step
            J[:, j] = (self.fun_fd(xj) - f0) / self.fd_step
        return J

    def fun_fd(self, x: np.ndarray) -> np.ndarray:
        """Residuals at a finite-difference point (not cached, not a candidate)."""
        return self.evaluate(self.full(x))[0]

    def freeze(self, on: np.ndarray) -> bool:
        """Fix the coordinates ``on`` on their edges at the best point; True if any is left free."""
        half = self.half
        th = self.best["theta"].copy()
        th[on] = np.sign(np.sin(th[on] / half[on])) * half[on] * (math.pi / 2)
        self.theta_all = th
        self.free = self.free & ~on
        self.last_cost = math.inf
        self.current_cost = self.best["cost"]
        return bool(self.free.any())


def _lm_run(evaluate, history: list[float], param: Parametrisation, theta0: np.ndarray,
            screened: tuple[np.ndarray, Response], limit: int, *, ftol: float, xtol: float,
            fd_step: float) -> dict:
    """One LM run from ``theta0`` (already simulated: ``screened``) with edge freezing.

    Active set: at an edge the sine map is stationary, so a residual that still wants
    to go past the edge has a vanishing Jacobian column there and Gauss–Newton creeps
    (measured: hundreds of simulations at ζ's upper edge).  When, at an accepted point,
    free coordinates lie within :data:`AT_BOUND_RTOL` of an edge and the last
    iteration lowered the cost by less than :data:`EDGE_STALL`, they are fixed on the
    edge and LM restarts on the others (at most once per variable).
    """
    from scipy.optimize import least_squares  # here: the study schema imports this module

    lm = _EdgeFreezingLM(evaluate, history, param, theta0, screened, limit, fd_step)
    while True:
        try:
            # x_scale=1: θ is scaled already (d ln x / du = 1 at the centre); scipy's
            # default for lm since 1.16, "jac" (column norms), blows a near-zero column
            # (a coordinate at an edge) up into huge steps that fold around the sine
            sol = least_squares(lm.fun, lm.theta_all[lm.free], jac=lm.jac, method="lm",
                                ftol=ftol, xtol=xtol, gtol=1e-12, max_nfev=limit, x_scale=1.0)
            status = int(sol.status)
            break
        except _BudgetSpent:
            status = 0
            break
        except _AtEdge as edge:
            if not lm.freeze(edge.which):
                status = 5  # nothing left to move: every coordinate on an edge
                lm.fun(lm.theta_all[lm.free])
                break
    # LM accepts only steps that lower the cost, so its answer is the best point
    # ``fun`` saw; taking that also serves a run cut short by the budget
    best = lm.best
    return {"cost": float(best["cost"]), "theta": best["theta"], "status": status,
            "iterations": lm.n_jac, "response": best["response"]}


def tune_pid(
    simulate: Callable[[np.ndarray], Response],
    starts: np.ndarray | Sequence[np.ndarray],
    param: Parametrisation,
    metrics: Callable[[Response], tuple[float, float]],
    *,
    max_evaluations: int = 400,
    n_full: int = DEFAULT_FULL_RUNS,
    ftol: float = 1e-8,
    xtol: float = 1e-8,
    fd_step: float = 1e-6,
    penalty: float = 10.0,
    objective: Tracking | MoveAndSettle | None = None,
    robustness: RobustnessPenalty | None = None,
) -> TuningResult:
    """Tune PID gains inside the physical box by Levenberg–Marquardt, from several starts.

    Parameters
    ----------
    simulate : callable
        ``simulate(gains) -> Response`` (gains in ``GAIN_NAMES[param.kind]`` order).
    starts : ndarray, shape (n,) or (k, n)
        Starting gain sets (natural units); each is projected into the box.
    param : Parametrisation
        LTI or LPV variables and the box (module notes).
    metrics : callable
        ``metrics(response) -> (tv1, tv2)`` for the final design.
    max_evaluations : int
        Limit on simulations of the whole tuning (screening, LM, finite differences).
    n_full : int
        LM runs, from the best-screened starts (module notes); the remaining budget is
        shared equally, a run's unused share passing to the next, and a run stopped at
        its share is resumed with what the others left.
    ftol, xtol : float
        MINPACK tolerances on relative cost reduction and step.
    fd_step : float
        Forward-difference step in θ (a relative change of a box coordinate).
    penalty : float
        Cost of an unstable candidate as a multiple of that of not moving (module notes).
    objective : Tracking or MoveAndSettle, optional
        The residuals (:func:`make_objective`); default the paper's, :class:`Tracking`.
    robustness : RobustnessPenalty, optional
        An M_S ≤ limit block appended to the residuals (a separate block; none by
        default).

    Returns
    -------
    TuningResult
        ``cost_history`` holds every simulation's cost; ``start_costs`` each start's.

    Raises
    ------
    ParameterError
        Bad starts, or ``max_evaluations`` too small for one LM iteration.
    """
    t0 = time.perf_counter()
    S, n_full = _checked_starts(starts, param, n_full, max_evaluations)
    thetas, moved = zip(*(param.to_theta(s) for s in S), strict=True)
    history: list[float] = []
    objective = Tracking() if objective is None else objective
    evaluate = _Evaluator(simulate, param, penalty, history, max_evaluations, objective,
                          robustness)
    runs = _screen_and_run(evaluate, history, param, thetas, moved, n_full, max_evaluations,
                           ftol=ftol, xtol=xtol, fd_step=fd_step)
    return _tuning_result(param, runs, history, metrics,
                          (penalty, objective, robustness, evaluate.reference), t0,
                          max_evaluations=max_evaluations, n_full=n_full, ftol=ftol, xtol=xtol)


def _checked_starts(starts, param: Parametrisation, n_full: int, max_evaluations: int
                    ) -> tuple[np.ndarray, int]:
    """The starts as a finite (k, n) array and min(n_full, k), or a ParameterError."""
    S = np.atleast_2d(np.asarray(starts, dtype=float))
    if S.ndim != 2 or S.shape[1] != param.n or S.shape[0] < 1:
        raise ParameterError(f"starts must have shape (k, {param.n}) for a {param.kind} PID, "
                             f"got {np.shape(starts)}")
    if not np.all(np.isfinite(S)):
        raise ParameterError("starting gains must be finite")
    k = S.shape[0]
    if not (isinstance(n_full, int) and 1 <= n_full):
        raise ParameterError(f"n_full must be an integer >= 1, got {n_full!r}")
    n_full = min(n_full, k)
    need = k + param.n + 1
    if max_evaluations < need:
        raise ParameterError(f"max_evaluations must be >= {need} ({k} screening + "
                             f"{param.n + 1} for one LM iteration), got {max_evaluations}")
    return S, n_full


class _Evaluator:
    """``evaluate(θ) -> (residuals, response)``: one simulation, its cost ½ Σ f² appended
    to ``history``.  :meth:`screen` simulates the starts first and fixes the robustness
    block's reference cost C_ref (:class:`RobustnessPenalty`)."""

    def __init__(self, simulate: Callable[[np.ndarray], Response], param: Parametrisation,
                 penalty: float, history: list[float], max_evaluations: int, objective,
                 robustness: RobustnessPenalty | None = None) -> None:
        self.simulate, self.param, self.penalty = simulate, param, penalty
        self.history, self.max_evaluations = history, max_evaluations
        self.objective, self.robustness = objective, robustness
        self.reference = math.nan

    def _simulate(self, theta: np.ndarray, n_pending: int = 0):
        if len(self.history) + n_pending >= self.max_evaluations:
            raise _BudgetSpent
        gains = self.param.to_gains(theta)
        res = self.simulate(gains)
        return (gains, res, *_objective_residuals(res, self.penalty, self.objective))

    def _finish(self, gains: np.ndarray, res: Response, e: np.ndarray,
                f_r: np.ndarray | None = None) -> tuple[np.ndarray, Response]:
        f = _with_robustness(e, self.robustness, gains, self.reference) if f_r is None \
            else np.concatenate([e, f_r])
        self.history.append(_half_square(f))
        return f, res

    def __call__(self, theta: np.ndarray, f_r: np.ndarray | None = None
                 ) -> tuple[np.ndarray, Response]:
        """Simulate ``theta``; ``f_r``: its robustness block if already computed."""
        gains, res, e, _ = self._simulate(theta)
        return self._finish(gains, res, e, f_r)

    def residuals_of(self, theta: np.ndarray, res: Response) -> np.ndarray:
        """The residuals of ``theta`` from its response ``res`` (no simulation, not
        counted): a run resumed from its best point starts from them."""
        gains = self.param.to_gains(theta)
        e, _ = _objective_residuals(res, self.penalty, self.objective)
        return _with_robustness(e, self.robustness, gains, self.reference)

    def robust_block(self, theta: np.ndarray) -> np.ndarray | None:
        """The robustness block of ``theta`` (no simulation), None without one."""
        if self.robustness is None:
            return None
        return self.robustness.residuals(self.param.to_gains(theta), self.reference)

    def screen(self, thetas) -> list[tuple[np.ndarray, Response]]:
        """One simulation per start (in order); sets :attr:`reference`."""
        sims = [self._simulate(th, k) for k, th in enumerate(thetas)]
        rob = self.robustness
        # the block is √C_ref times its value at C_ref = 1: computed once per start
        unit = [rob.residuals(g, 1.0) if rob is not None else np.zeros(0)
                for g, *_ in sims]
        stable = [_half_square(e) for _, _, e, ok in sims if ok]
        admitted = [_half_square(e) for (_, _, e, ok), u in zip(sims, unit, strict=True)
                    if ok and not np.any(u)]
        self.reference = (min(admitted) if admitted else max(stable) if stable
                          else _half_square(self.objective.still(sims[0][1].r)))
        out = []
        for (_, res, e, _), u in zip(sims, unit, strict=True):
            f = np.concatenate([e, math.sqrt(self.reference) * u])
            self.history.append(_half_square(f))
            out.append((f, res))
        return out


@dataclass(frozen=True, slots=True)
class _Runs:
    """The starts (θ, projected or not), their screening and final costs, and the LM runs."""

    thetas: tuple[np.ndarray, ...]
    moved: tuple[bool, ...]
    screen_cost: np.ndarray
    final_costs: np.ndarray
    #: (cost, start index, theta, status, iterations, response) per LM run.
    runs: list[tuple]
    n_iter: int


def _screen_and_run(evaluate: _Evaluator, history: list[float], param: Parametrisation,
                    thetas, moved, n_full: int, max_evaluations: int, *, ftol: float, xtol: float,
                    fd_step: float) -> _Runs:
    """Screen every start by one simulation, then LM from the n_full best (module notes)."""
    screened = evaluate.screen(thetas)
    screen_cost = np.array(history, dtype=float)
    final_costs = screen_cost.copy()
    order = [int(i) for i in np.argsort(screen_cost, kind="stable")[:n_full]]
    n_iter = 0
    runs = []  # (cost, start index, theta, status, iterations, response)
    for q, i in enumerate(order):
        share = (max_evaluations - len(history)) // (n_full - q)
        run = _lm_run(evaluate, history, param, thetas[i], screened[i], len(history) + share,
                      ftol=ftol, xtol=xtol, fd_step=fd_step)
        n_iter += run["iterations"]
        runs.append((float(run["cost"]), i, run["theta"], run["status"], run["iterations"],
                     run["response"]))
    for q, (_, i, theta, status, iters, response) in enumerate(runs):
        if status != 0 or max_evaluations - len(history) <= param.n + 1:
            continue  # converged, or nothing left for an LM iteration
        run = _lm_run(evaluate, history, param, theta,
                      (evaluate.residuals_of(theta, response), response), max_evaluations,
                      ftol=ftol, xtol=xtol, fd_step=fd_step)
        n_iter += run["iterations"]
        runs[q] = (float(run["cost"]), i, run["theta"], run["status"],
                   iters + run["iterations"], run["response"])
    for cost, i, *_ in runs:
        final_costs[i] = cost
    return _Runs(tuple(thetas), tuple(moved), screen_cost, final_costs, runs, n_iter)


def _tuning_message(status: int, iters: int, words: list[str], *, max_evaluations: int,
                    k: int, n_full: int, moved: bool, stable: bool, final: Response,
                    ftol: float, xtol: float, disagree: str = "") -> str:
    """The result's message: converged or not and why, box edges, starts, projection, stability."""
    if status > 0:
        head = "converged" + (f" with {', '.join(words)}" if words else "")
        message = f"{head}: " + _REASONS[status].format(ftol=ftol, xtol=xtol, gtol=1e-12) + \
            f" after {iters} iterations"
    else:
        message = (f"not converged: stopped at the evaluation limit ({max_evaluations} "
                   "simulations)" + (f"; best point has {', '.join(words)}" if words else ""))
    if k > 1:
        message += f"; best of {k} starts (LM from {n_full})"
    if disagree:
        message += f"; {disagree}"
    if moved:
        message += "; start projected into the gain box"
    if not stable:
        message += "; final gains give an unstable loop" + (
            f" ({final.reason})" if getattr(final, "reason", "") else "")
    return message


#: Relative gain difference beyond which two LM runs ended at different designs: 1 %.
START_AGREEMENT_RTOL: float = 0.01
#: How the tuning message says that LM runs from different starts ended apart.
STARTS_DISAGREE: str = "starts disagree"


def _start_disagreement(param: Parametrisation, runs: _Runs, i_best: int) -> str:
    """Words for the LM runs that ended more than :data:`START_AGREEMENT_RTOL` from the
    kept design (every gain at both ends of an LPV schedule compared), "" if none."""
    best = next(r for r in runs.runs if r[1] == i_best)
    g_best = param.end_gains(param.to_gains(best[2]))
    apart = []
    for cost, i, theta, *_ in runs.runs:
        if i == i_best:
            continue
        g = param.end_gains(param.to_gains(theta))
        rel = float(np.max(np.abs(g - g_best) / np.abs(g_best)))
        if rel > START_AGREEMENT_RTOL:
            apart.append(f"start {i + 1} ended {100 * rel:.3g} % away at cost "
                         f"{cost:.6g} (kept: {best[0]:.6g})")
    return f"{STARTS_DISAGREE}: {'; '.join(apart)}" if apart else ""


def _tuning_result(param: Parametrisation, runs: _Runs, history: list[float],
                   metrics: Callable[[Response], tuple[float, float]],
                   penalty: tuple, t0: float, *,
                   max_evaluations: int, n_full: int, ftol: float, xtol: float
                   ) -> TuningResult:
    """The TuningResult of the best run (lowest cost, then lowest start index)."""
    _, i_best, th_best, status, iters, final = min(runs.runs, key=lambda r: (r[0], r[1]))
    gains = param.to_gains(th_best)
    e, stable = _residuals(final, *penalty, gains)
    tv1, tv2 = metrics(final) if stable else (math.inf, math.inf)
    converged = status > 0
    tags, words = _edge_words(param, gains)
    n_eval = len(history)
    message = _tuning_message(status, iters, words, max_evaluations=max_evaluations,
                              k=len(runs.thetas), n_full=n_full, moved=runs.moved[i_best],
                              stable=stable, final=final, ftol=ftol, xtol=xtol,
                              disagree=_start_disagreement(param, runs, i_best))
    return TuningResult(
        controller=param.kind,
        gains=gains,
        initial_gains=param.to_gains(runs.thetas[i_best]),
        success=bool(converged and stable),
        status=int(status),
        message=message,
        n_iterations=int(runs.n_iter),
        n_evaluations=n_eval,
        cost=_half_square(e),
        initial_cost=float(runs.screen_cost[i_best]),
        stable=stable,
        tv1=float(tv1),
        tv2=float(tv2),
        wall_s=time.perf_counter() - t0,
        converged=bool(converged),
        cost_history=np.asarray(history, dtype=float),
        start_gains=np.stack([param.to_gains(th) for th in runs.thetas]),
        start_costs=runs.final_costs,
        at_bounds=tuple(tags),
    )
