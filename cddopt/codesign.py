"""Co-design (direct strategy): the beam radius and the PID gains as one design vector,
its objectives, and the verdict as constraints ``G ≤ 0`` with magnitudes.

The problem (da Silva, Brüls, Desmet, Van Brussel, Mechatronics 2009: structure and
control optimised together) as plain numbers; the optimiser (NSGA-II, pymoo) and the
study plumbing are in :mod:`cddopt.study.codesign_run`.

Design vector ``x`` (:class:`DesignSpace`)
------------------------------------------
``x[0]``      the radius variable: the radius (m) for a ``continuous`` space, the radius
              before rounding to the nearest multiple of ``step`` for ``snapped``, and
              the catalogue position (rounded) for ``catalogue``;
``x[1:1+n]``  the natural logarithms of the tuner's box coordinates
              ``[f_bw (Hz), ζ, ρ]`` (:class:`cddopt.tuning.GainBox`) of the design's
              moving mass: ``n = 3`` for an LTI PID, ``n = 6`` for an LPV PID (each
              coordinate at both ends of the length range, the tuner's θ layout), each
              inside ``[ln lo, ln hi]`` of its range;
``x[-1]``     the motor's peak force (N), when it is a variable.

The gains are those of the tuner's map (:meth:`cddopt.tuning.Parametrisation.to_gains`
of the box's free variables), so a co-designed PID lives in exactly the box the LM
tunings of the study search.

Objectives (all minimised, :data:`OBJECTIVES`)
----------------------------------------------
RMS gripper error (m), the worst move-and-settle time (s; :data:`SETTLE_SOURCE`, ∞
when a move never settles in its plateau), TV2, RMS and peak motor force (N), beam and
moving mass (kg).

Constraints (:data:`CONSTRAINTS`)
---------------------------------
One per condition of :func:`cddopt.verdict.judge`: stable, a position loop, robust
(the drive's loop stable with ``M_S ≤ ms_limit`` at every length of the frozen grid),
reaches the reference (end-of-move error, TV2 floor), within the force limit, TV2 ≤ the
limit.  Each ``g`` is a relative distance to its threshold (e.g. ``TV2/limit − 1``); its
sign is set by asking :func:`~cddopt.verdict.judge` about that condition alone, so
``g ≤ 0`` for every condition exactly when the verdict passes the design.  The verdict
judges no time-varying (LTV) condition: the Lyapunov rate bound of a design on a
varying length is evidence the study reports (``ltv_proven``), not a condition, so it
is no constraint either.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cddopt.controllers import expand_gains
from cddopt.errors import ParameterError
from cddopt.model import BeamParameters
from cddopt.tuning import GainBox, Parametrisation
from cddopt.verdict import (
    DEFAULT_MS_LIMIT,
    DEFAULT_SETTLE_BAND,
    end_of_move_error,
    judge,
    rigid_p_frequency_hz,
)

__all__ = ["CONSTRAINTS", "OBJECTIVES", "SETTLE_SOURCE", "DesignSpace", "Objective",
           "VerdictLimits", "constraint_values", "design_values", "design_verdict",
           "simulate_designs"]


@dataclass(frozen=True, slots=True)
class Objective:
    """One objective: its key in the study file, words, unit and table column."""

    key: str
    label: str
    unit: str

    @property
    def column(self) -> str:
        return f"{self.label} [{self.unit}]"


#: Where the move-and-settle objective comes from: the worst of
#: :func:`cddopt.metrics.move_settle_times` over the run's moves, in the study's
#: ``verdict.settle_band``; a move that never settles makes it infinite.
SETTLE_SOURCE: str = "move_settle_times"

OBJECTIVES: dict[str, Objective] = {o.key: o for o in (
    Objective("rms_error", "RMS gripper error", "m"),
    Objective("settle", "worst move-and-settle time", "s"),
    Objective("tv2", "TV2", "-"),
    Objective("rms_force", "RMS motor force", "N"),
    Objective("peak_force", "peak motor force", "N"),
    Objective("beam_mass", "beam mass", "kg"),
    Objective("moving_mass", "moving mass", "kg"),
)}

#: The verdict's conditions, in :mod:`cddopt.verdict`'s order.
CONSTRAINTS: tuple[str, ...] = ("stable", "position_loop", "robust", "reaches_end",
                                "reaches_tv", "force", "tv2_limit")


@dataclass(frozen=True, slots=True)
class VerdictLimits:
    """The thresholds of :func:`cddopt.verdict.judge` (the study's ``verdict`` section)."""

    tv_limit: float
    reach_tolerance: float
    min_bandwidth_hz: float
    ms_limit: float = DEFAULT_MS_LIMIT


@dataclass(frozen=True)
class DesignSpace:
    """The variables of one co-design problem (module notes) and their decoding.

    Parameters
    ----------
    kind : {"lti", "lpv"}
    radius_kind : {"continuous", "snapped", "catalogue"}
    radius_range : (float, float)
        [min, max] radius, m (continuous, snapped).
    radius_step : float or None
        Manufacturable step, m (snapped).
    catalogue : tuple of float
        Catalogue radii, m (catalogue).
    box_ranges : ((lo, hi), (lo, hi), (lo, hi))
        Ranges of f_bw (Hz), ζ, ρ (the tuner's :class:`~cddopt.tuning.GainBox`).
    length_range : (float, float)
        Length range of the LPV schedule, m.
    beam : BeamParameters
        For the moving mass of each radius.
    force_range : (float, float) or None
        Motor peak force range, N, or None (not a variable).
    """

    kind: str
    radius_kind: str
    radius_range: tuple[float, float]
    radius_step: float | None
    catalogue: tuple[float, ...]
    box_ranges: tuple[tuple[float, float], ...]
    length_range: tuple[float, float]
    beam: BeamParameters
    force_range: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if self.kind not in ("lti", "lpv"):
            raise ParameterError(f"kind must be 'lti' or 'lpv', got {self.kind!r}")
        if self.radius_kind == "catalogue" and not self.catalogue:
            raise ParameterError("a catalogue radius needs at least one radius")

    @property
    def n_gain_vars(self) -> int:
        return 3 if self.kind == "lti" else 6

    @property
    def n_var(self) -> int:
        return 1 + self.n_gain_vars + (self.force_range is not None)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds of ``x``."""
        if self.radius_kind == "catalogue":
            r = (-0.5, len(self.catalogue) - 0.5)
        else:
            r = self.radius_range
        per_end = self.n_gain_vars // 3
        lo = [r[0]] + [math.log(rng[0]) for rng in self.box_ranges for _ in range(per_end)]
        hi = [r[1]] + [math.log(rng[1]) for rng in self.box_ranges for _ in range(per_end)]
        if self.force_range is not None:
            lo.append(self.force_range[0])
            hi.append(self.force_range[1])
        return np.array(lo, float), np.array(hi, float)

    def radius(self, x: np.ndarray) -> float:
        """The design's radius, m: the variable itself, snapped to the step (inside the
        range, rounded to 1e-12 m so that equal multiples are equal floats), or the
        catalogue entry."""
        v = float(x[0])
        if self.radius_kind == "catalogue":
            k = min(max(int(round(v)), 0), len(self.catalogue) - 1)
            return float(self.catalogue[k])
        lo, hi = self.radius_range
        v = min(max(v, lo), hi)
        if self.radius_kind == "continuous":
            return v
        step = float(self.radius_step)
        k = min(max(round(v / step), math.ceil(lo / step - 1e-9)), math.floor(hi / step + 1e-9))
        return round(k * step, 12)

    def radius_grid(self) -> list[float]:
        """Every radius the space can give (snapped, catalogue); [] when continuous."""
        if self.radius_kind == "catalogue":
            return sorted(set(self.catalogue))
        if self.radius_kind == "continuous":
            return []
        step = float(self.radius_step)
        lo, hi = self.radius_range
        ks = range(math.ceil(lo / step - 1e-9), math.floor(hi / step + 1e-9) + 1)
        return [round(k * step, 12) for k in ks]

    def box(self, radius: float) -> GainBox:
        """The tuner's gain box of the moving mass at ``radius``."""
        return GainBox(self.beam.moving_mass(radius), *self.box_ranges)

    def parametrisation(self, radius: float) -> Parametrisation:
        return Parametrisation(self.kind, self.box(radius),  # type: ignore[arg-type]
                               self.length_range if self.kind == "lpv" else (0.33, 0.53))

    def gains(self, x: np.ndarray) -> np.ndarray:
        """The PID gains (``GAIN_NAMES[kind]`` order, SI) of ``x``: the box coordinates
        ``exp(x[1:1+n])`` through the tuner's map."""
        r = self.radius(x)
        box = self.box(r)
        per_end = self.n_gain_vars // 3
        coords = np.exp(np.asarray(x[1:1 + self.n_gain_vars], float)).reshape(3, per_end)
        theta = box.to_free(coords).ravel()
        return self.parametrisation(r).to_gains(theta)

    def force_limit(self, x: np.ndarray, default: float | None) -> float | None:
        """The design's peak motor force, N (the variable, else ``default``)."""
        return float(x[-1]) if self.force_range is not None else default

    def encode(self, radius: float, gains: np.ndarray, force: float | None = None
               ) -> np.ndarray:
        """``x`` of a radius (m), gains and force (N), clipped into the bounds: the
        sequential designs enter the first generation this way."""
        if self.radius_kind == "catalogue":
            r0 = float(int(np.argmin([abs(c - radius) for c in self.catalogue])))
        else:
            r0 = float(radius)
        param = self.parametrisation(radius)
        coords, _ = param.box.project(param.end_gains(np.asarray(gains, float)))
        x = np.concatenate([[r0], np.log(coords).ravel()])
        if self.force_range is not None:
            x = np.append(x, force if force is not None else self.force_range[1])
        lo, hi = self.bounds()
        return np.clip(x, lo, hi)


# --------------------------------------------------------------------------- metrics
def _kp_min(gains: np.ndarray, kind: str, lengths: tuple[float, float]) -> float:
    """Smallest K_P (N/m) over the run's length range (an LPV K_P is affine in l)."""
    g = np.asarray(gains, float)
    return float(g[0]) if kind == "lti" else float(min(g[0] + l * g[1] for l in lengths))


def design_values(res, gains: np.ndarray, kind: str, radius: float,
                  beam: BeamParameters, settle_band: float = DEFAULT_SETTLE_BAND,
                  m_s: np.ndarray | None = None, ms_lengths: np.ndarray | None = None
                  ) -> dict[str, float]:
    """Every objective of :data:`OBJECTIVES` and the verdict's inputs of one run
    (``settle_band``: the move-and-settle band, m; ``m_s``: M_S of the drive's loop at
    each frozen length ``ms_lengths`` (m), ∞ where that frozen loop is unstable, as
    :meth:`cddopt.loop_metrics.SensitivityPeaks.m_s` gives it; None: not computed).

    ``res`` is a :class:`cddopt.metrics.SimResult`; an unstable run has infinite
    objectives of its response (its masses stay finite).
    """
    m = beam.moving_mass(radius)
    lengths = (float(np.min(res.l)), float(np.max(res.l)))
    bw = rigid_p_frequency_hz(_kp_min(gains, kind, lengths), m)
    out = {"beam_mass": beam.beam_mass(radius), "moving_mass": m, "bandwidth_hz": bw,
           "stable": bool(res.stable), "force_limit": (
               math.nan if res.force_limit is None else float(res.force_limit)),
           **_robustness(m_s, ms_lengths)}
    if not res.stable:
        out.update(rms_error=math.inf, settle=math.inf, tv1=math.inf, tv2=math.inf,
                   rms_force=math.inf, peak_force=math.inf, end_of_move_error=math.inf,
                   saturated_fraction=math.nan)
        return out
    tm = res.metrics()
    eom = end_of_move_error(res.r, res.x_g)
    f = np.asarray(res.F_m, float)
    out.update(rms_error=tm.rms_gripper_error, tv1=tm.tv1, tv2=tm.tv2,
               peak_force=tm.peak_force, rms_force=float(np.sqrt(np.mean(f * f))),
               end_of_move_error=eom, saturated_fraction=tm.saturated_fraction,
               settle=_settle(res, settle_band))
    return out


def _robustness(m_s: np.ndarray | None, lengths: np.ndarray | None) -> dict[str, float]:
    """``m_s`` (the largest over the frozen grid, NaN: not computed), ``m_s_length`` (m)
    and ``frozen_stable`` (1.0, 0.0; NaN: not computed) of the per-length M_S."""
    if m_s is None:
        return {"m_s": math.nan, "m_s_length": math.nan, "frozen_stable": math.nan}
    a = np.asarray(m_s, float)
    k = int(np.argmax(a))
    return {"m_s": float(a[k]), "m_s_length": float(np.asarray(lengths, float)[k]),
            "frozen_stable": float(bool(np.all(np.isfinite(a))))}


def _settle(res, band: float) -> float:
    """The move-and-settle objective (:data:`SETTLE_SOURCE`), s."""
    from cddopt.metrics import move_settle_times

    worst = move_settle_times(res.t, res.r, res.x_g, band).worst
    return math.inf if math.isnan(worst) else worst


def design_verdict(v: dict[str, float], limits: VerdictLimits):
    """The :class:`cddopt.verdict.Verdict` of :func:`design_values` ``v``."""
    fl = None if math.isnan(v["force_limit"]) else v["force_limit"]
    known = not math.isnan(v.get("m_s", math.nan))
    return judge(stable=bool(v["stable"]), tv2=v["tv2"], end_of_move=v["end_of_move_error"],
                 peak_force=v["peak_force"], force_limit=fl, p_frequency_hz=v["bandwidth_hz"],
                 m_s=v["m_s"] if known else None,
                 m_s_length=v["m_s_length"] if known else None,
                 frozen_stable=bool(v["frozen_stable"]) if known else None,
                 tv_limit=limits.tv_limit, reach_tolerance=limits.reach_tolerance,
                 min_bandwidth_hz=limits.min_bandwidth_hz, ms_limit=limits.ms_limit)


def _signed(passes: bool, distance: float) -> float:
    """``−|d|`` for a met condition, ``max(|d|, 1e-12)`` for a failed one."""
    d = abs(distance) if math.isfinite(distance) else 1.0
    return -d if passes else max(d, 1e-12)


def constraint_values(v: dict[str, float], limits: VerdictLimits) -> np.ndarray:
    """``G`` (one per :data:`CONSTRAINTS`, ≤ 0 when met) of :func:`design_values`.

    Each condition's sign is :func:`cddopt.verdict.judge` asked about it alone (the
    other inputs at values that pass); the magnitude is the relative distance to its
    threshold (1 for an unstable run's response conditions).
    """
    ok = dict(stable=True, tv2=1.0, end_of_move=0.0, peak_force=0.0, force_limit=None,
              p_frequency_hz=math.inf, tv_limit=limits.tv_limit,
              reach_tolerance=limits.reach_tolerance,
              min_bandwidth_hz=limits.min_bandwidth_hz, ms_limit=limits.ms_limit)

    def passes(**kw) -> bool:
        return judge(**{**ok, **kw}).meets

    stable = bool(v["stable"])
    tol = limits.reach_tolerance
    floor = 1.0 - 2.0 * tol
    fl = v["force_limit"]
    g = [_signed(stable, 1.0),
         _signed(passes(p_frequency_hz=v["bandwidth_hz"]),
                 1.0 - v["bandwidth_hz"] / limits.min_bandwidth_hz),
         _robust(v, limits, passes)]
    if not stable:
        g += [1.0, 1.0]
    else:
        g.append(_signed(passes(end_of_move=v["end_of_move_error"]),
                         v["end_of_move_error"] / tol - 1.0))
        g.append(_signed(passes(tv2=v["tv2"], tv_limit=math.inf), 1.0 - v["tv2"] / floor))
    if math.isnan(fl):
        g.append(0.0)  # no limit given: the verdict cannot check it (a note, not a fail)
    else:
        g.append(_signed(passes(peak_force=v["peak_force"], force_limit=fl),
                         v["peak_force"] / fl - 1.0))
    g.append(_signed(stable and passes(tv2=v["tv2"], reach_tolerance=0.5),
                     v["tv2"] / limits.tv_limit - 1.0) if stable else 1.0)
    return np.array(g, float)


def _robust(v: dict[str, float], limits: VerdictLimits, passes) -> float:
    """The "robust" ``g``: ``M_S/ms_limit − 1`` (1 for a frozen loop that is unstable);
    0 when M_S was not computed (the verdict notes it, it does not fail)."""
    m_s = v.get("m_s", math.nan)
    if math.isnan(m_s):
        return 0.0
    fs = bool(v["frozen_stable"])
    ok = passes(m_s=m_s, m_s_length=v["m_s_length"], frozen_stable=fs)
    return _signed(ok, m_s / limits.ms_limit - 1.0 if fs and math.isfinite(m_s) else 1.0)


# --------------------------------------------------------------------------- batches
def _design_kernel(sim):
    """The many-designs kernel of ``sim``'s unrolled pattern (continuous or sampled PID,
    through the drive or not), or ``None`` (generic kernel: run alone)."""
    from cddopt._kernels_designs import DESIGN_KERNELS, SAMPLED_DESIGN_KERNELS

    if sim.unrolled_kernel is None:
        return None
    table = DESIGN_KERNELS if sim.controller.sample_period is None else SAMPLED_DESIGN_KERNELS
    return table.get(sim.unrolled_kernel[0])


def _group_key(sim) -> tuple:
    ka = sim.kernel_args
    return (sim.unrolled_kernel[0], sim.controller.sample_period, sim.h_max, sim.n_steps,
            sim.t.size, ka.wd, ka.bw, ka.cw, ka.bound, ka.ff, ka.ad, ka.ts, ka.drive_on,
            sim.controller.kind, bool(sim.controller.anti_windup))


def simulate_designs(sims: Sequence, gains: Sequence[np.ndarray],
                     force_limits: Sequence[float | None]) -> list:
    """Simulate design q with ``sims[q]`` (a :class:`cddopt.fixed_step.FastSimulator`;
    designs of one radius share one), ``gains[q]`` and motor limit ``force_limits[q]``
    (N, None: none) → one :class:`~cddopt.metrics.SimResult` each, equal bit for bit
    to ``sims[q].run(gains[q])`` with that force limit.

    Designs whose simulators share the time grid, an unrolled pattern and the sampled
    loop's settings (period, drive tables: equal for every radius unless the notch is
    scheduled on the radius's first mode) run in one compiled call
    (:mod:`cddopt._kernels_designs`): the default loop, continuous or through the
    drive, at any radius of the same default step, any gains and force limit.  Loops
    on the generic kernel run one by one.
    """
    n = len(sims)
    results: list = [None] * n
    groups: dict[tuple, list[int]] = {}
    checks = []
    for q in range(n):
        sim = sims[q]
        g6 = expand_gains(gains[q], sim.controller.kind)
        nsub, reason, rho = sim.substeps(g6)
        checks.append((g6, nsub, reason, rho))
        if nsub == 0:
            results[q] = _with_limit(sim.failed_result(reason, _info(sim, 0, rho)),
                                     force_limits[q])
            continue
        key = _group_key(sim) if _design_kernel(sim) is not None else ("single", q)
        groups.setdefault(key, []).append(q)
    for key, rows in groups.items():
        if key[0] == "single":
            for q in rows:
                results[q] = _single(sims[q], checks[q], force_limits[q])
            continue
        for part in _same_grid(sims, rows):
            _run_group(sims, part, checks, force_limits, results)
    return results


_GRID_ARRAYS = ("hs", "kidx", "th0", "dth", "r0", "r1", "f0", "f1", "rec", "sample_end",
                "lknot", "interp")


def _same_tables(a, b) -> bool:
    """The simulators ``a`` and ``b`` have equal grids and drive tables."""
    if a is b:
        return True
    ga, gb = a.grid, b.grid
    if not (ga is gb or all(np.array_equal(getattr(ga, k), getattr(gb, k))
                            for k in _GRID_ARRAYS)):
        return False
    da, db = a.kernel_args.drive, b.kernel_args.drive
    return len(da) == len(db) and all(np.array_equal(u, v) for u, v in zip(da, db,
                                                                          strict=True))


def _same_grid(sims: Sequence, rows: list[int]) -> list[list[int]]:
    """Split ``rows`` into runs whose simulators have identical grids and drive tables."""
    parts: list[tuple[object, list[int]]] = []
    for q in rows:
        for ref, members in parts:
            if _same_tables(ref, sims[q]):
                members.append(q)
                break
        else:
            parts.append((sims[q], [q]))
    return [m for _, m in parts]


def _info(sim, nsub: int, rho: float) -> dict:
    return {"max_step": sim.h_max, "n_steps": sim.n_steps, "substeps": nsub,
            "rho_h": rho * sim.h_max, "length_knots": int(sim.grid.knots.size),
            "kernel": sim.kernel}


def _with_limit(res, force_limit: float | None):
    return res if res.force_limit == force_limit else dataclasses.replace(
        res, force_limit=force_limit)


def _fmax_clamp(sim, force_limit: float | None) -> tuple[float, bool]:
    return (float(force_limit or 0.0),
            force_limit is not None and bool(sim.controller.anti_windup))


def _single(sim, check, force_limit: float | None):
    """One design on the generic kernel (with its force limit)."""
    from cddopt._kernels import closed_loop_kernel

    g6, nsub, reason, rho = check
    fmax, clamp = _fmax_clamp(sim, force_limit)
    ka = dataclasses.replace(sim.kernel_args, fmax=fmax, clamp=clamp)
    out = np.zeros((sim.t.size, 6))
    status, n_done = closed_loop_kernel(*ka.closed_loop(g6, nsub, out))
    return _with_limit(sim.make_result(out, int(status), int(n_done), reason,
                                       _info(sim, nsub, rho)), force_limit)


def _run_group(sims, rows, checks, force_limits, results) -> None:
    """One compiled call for ``rows`` (same grid, pattern and drive tables)."""
    first = sims[rows[0]]
    ka = first.kernel_args
    g = first.grid
    tables: dict[int, int] = {}
    vals = []
    vidx = np.empty(len(rows), np.int64)
    for i, q in enumerate(rows):
        key = id(sims[q])
        if key not in tables:
            tables[key] = len(vals)
            vals.append(sims[q].kernel_args.unrolled_vals)
        vidx[i] = tables[key]
    fm = [_fmax_clamp(sims[q], force_limits[q]) for q in rows]
    out = np.zeros((len(rows), first.t.size, 6))
    status = np.zeros(len(rows), np.int64)
    n_done = np.zeros(len(rows), np.int64)
    nsub = np.array([checks[q][1] for q in rows], np.int64)
    V = np.ascontiguousarray(np.stack(vals))
    G = np.ascontiguousarray(np.stack([checks[q][0] for q in rows]))
    fmax = np.array([f for f, _ in fm], float)
    clamp = np.array([c for _, c in fm], np.bool_)
    head = (ka.x0, g.hs, g.kidx, g.th0, g.dth, g.r0, g.r1, g.f0, g.f1, ka.ff, nsub, g.rec)
    if first.controller.sample_period is None:
        _design_kernel(first)(*head, V, vidx, g.lknot, g.interp, G, ka.wd, fmax, ka.bw,
                              ka.cw, clamp, ka.bound, out, status, n_done)
    else:
        fA, fB, fC, fD, fidx, noise, qres = ka.drive_data()[:7]
        n_delay = ka.drive[7] if ka.drive_on else 0
        _design_kernel(first)(*head, g.sample_end, V, vidx, g.lknot, g.interp, G, ka.wd,
                              fmax, ka.bw, ka.cw, clamp, ka.bound, out, ka.ad, ka.ts,
                              ka.drive_on, fA, fB, fC, fD, fidx, noise, qres, n_delay,
                              status, n_done)
    for i, q in enumerate(rows):
        _, nsub_q, reason, rho = checks[q]
        res = sims[q].make_result(out[i], int(status[i]), int(n_done[i]), reason,
                                  _info(sims[q], nsub_q, rho))
        results[q] = _with_limit(res, force_limits[q])
