"""One design of a study: build its closed-loop simulator and tune (or evaluate) it.

The ``tuning`` stage of the pipeline: the simulator comes from the study → physics
adapter (:func:`cddopt.study.physics.build_simulator`), the tuning from
:mod:`cddopt.tuning`.  Roles:

``lti_fixed``   LTI PID by LM on the study's step trajectory at one fixed length;
``lti_sweep``   LTI PID by LM on the varying-length trajectory;
``lpv_interp``  the straight-line schedule through the radius's ``lti_fixed`` gains,
                evaluated (not optimised) on the varying-length trajectory;
``lpv_opt``     the six LPV gains by LM, started from ``lpv_interp`` and from the
                radius's ``lti_sweep`` gains as a schedule with K_1 = 0 (when the study
                tunes it on the same trajectory; the best by the objective is kept);
``robust``      the gains of another design, evaluated (not re-tuned) on a varied
                plant (design_space variations); no time response is stored.

Every tuning keeps the gains inside the physical box :class:`cddopt.tuning.GainBox` of
the rigid moving mass (motor + whole beam + gripper) and the ``optimiser`` ranges
(``bandwidth_range_hz``, ``damping_range``, ``integral_ratio_range``).  LTI tunings
start from :func:`cddopt.tuning.box_start` at each of ``optimiser.start_bandwidths_hz``
(screened by one simulation each, LM from the ``optimiser.full_runs`` best); ``lpv_opt``
starts from the interpolated schedule and the LTI PID (:func:`lpv_starts`), projected
into the box (the result's message says so when the projection moved it).
"""

from __future__ import annotations

import functools
import math
import time
from typing import Any

import numpy as np

from cddopt.chain import BeamLPV
from cddopt.controllers import expand_gains, gains_at_length
from cddopt.drive import Drive, first_mode_hz
from cddopt.loop_metrics import SensitivityPeaks, margins_over_lengths
from cddopt.ltv_stability import lyapunov_rate_bound, max_length_rate
from cddopt.metrics import move_settle_times
from cddopt.study.physics import build_simulator, drive_options
from cddopt.study.schema import Study
from cddopt.study.serialize import tuning_to_payload
from cddopt.tuning import (
    GainBox,
    Parametrisation,
    RobustnessPenalty,
    TuningResult,
    box_start,
    interpolate_lpv_gains,
    lpv_parametrisation,
    lti_parametrisation,
    make_objective,
    tune_pid,
)
from cddopt.verdict import DEFAULT_SETTLE_BAND, end_of_move_error, rigid_p_frequency_hz

__all__ = ["MAX_STORED_SAMPLES", "design_margins", "design_metrics", "lpv_starts", "pack_margins",
           "unpack_margins",
           "fastest_length_trajectory", "ltv_evidence", "margin_lengths", "robustness_penalty",
           "study_objective", "tune_job"]

#: Time responses stored per design are decimated to at most this many samples.
MAX_STORED_SAMPLES = 4001


def _tv(res) -> tuple[float, float]:
    m = res.metrics()
    return m.tv1, m.tv2


def _response(res) -> dict[str, Any]:
    step = max(1, int(math.ceil(res.t.size / MAX_STORED_SAMPLES)))
    out = {k: np.ascontiguousarray(getattr(res, k)[::step]) for k in
           ("t", "r", "l", "x_m", "x_c", "x_g", "encoder", "F_m")}
    out["stable"] = bool(res.stable)
    out["reason"] = str(res.reason)
    return out


def _smallest_kp(gains: np.ndarray, kind: str, length_range: tuple[float, float]) -> float:
    """Smallest K_P (N/m) of the design over the length range (the LPV schedule is
    affine in l, so its extremes are at the ends)."""
    g = np.asarray(gains, dtype=float)
    if kind == "lti":
        return float(g[0])
    return float(min(g[0] + length * g[1] for length in length_range))


def design_metrics(sim, res, gains: np.ndarray, kind: str, moving_mass: float,
                   settle_band: float = DEFAULT_SETTLE_BAND) -> dict[str, float]:
    """Time metrics of ``res`` plus what the verdict needs (:mod:`cddopt.verdict`).

    Added to :func:`cddopt.metrics.time_metrics`: ``end_of_move_error`` (gripper, fraction
    of the stroke, on the full output grid), the gripper's move-and-settle times in the
    band ``settle_band`` (m) on the full output grid
    (:meth:`cddopt.metrics.MoveSettle.summary`: ``settle_time_worst``,
    ``settle_time_mean`` in s, NaN when a move never settles; ``settle_moves``,
    ``settle_never``), ``moving_mass`` (kg), ``kp_min`` (N/m) and
    ``rigid_p_freq_hz`` (√(K_P/m)/2π of the smallest K_P, not a loop bandwidth) over the
    run's length range; the loop margins are :func:`design_margins`.
    """
    out = {k: float(v) for k, v in res.metrics().as_dict().items()}
    lengths = (float(np.min(res.l)), float(np.max(res.l)))
    kp_min = _smallest_kp(gains, kind, lengths)
    out.update(end_of_move_error=end_of_move_error(res.r, res.x_g),
               **move_settle_times(res.t, res.r, res.x_g, settle_band).summary(),
               moving_mass=float(moving_mass), kp_min=kp_min,
               rigid_p_freq_hz=rigid_p_frequency_hz(kp_min, moving_mass))
    return out


def notch_schedule(beam, drive: Drive):
    """l (m) → the first-mode frequency (Hz) a scheduled notch follows: the LPV model's
    (:func:`cddopt.drive.first_mode_hz`), or a reduced model's own first flexible mode;
    None when no notch is scheduled."""
    if not drive.scheduled_notch:
        return None
    if isinstance(beam, BeamLPV):
        return lambda l: first_mode_hz(beam, l)
    return lambda l: float(beam.freq_hz[1])


def design_margins(sim, gains: np.ndarray, drive: Drive, lengths: np.ndarray
                   ) -> tuple[dict[str, float], dict[str, Any]]:
    """The drive's loop margins of a design at every frozen length of ``lengths`` (m),
    with its (scheduled) gains (:func:`cddopt.loop_metrics.margins_over_lengths`).

    Returns
    -------
    worst : dict of float
        For the metrics: the worst of each margin over the lengths and the length where it
        occurs (``gain_margin_db``, ``phase_margin_deg`` (the smallest |PM|),
        ``delay_margin_s``, ``m_s``, ``m_t``, ``first_crossover_hz`` (lowest),
        ``last_crossover_hz`` (highest), ``n_crossovers`` (most); ``m_s_length``, where
        M_S peaks; where the others occur is read from ``per_length``),
        ``frozen_stable`` (1 if the frozen loop is stable at every length), ``margin_lengths``
        (how many) and ``loop_sampled`` (1: the sampled loop).
    per_length : dict of arrays
        ``length``, the gains ``kp``, ``ki``, ``kd`` and every margin at each length;
        ``crossover_hz``, ``crossover_pm_deg``, ``crossover_dm_s``: (n_lengths, most
        crossovers), NaN-padded.
    """
    model = sim.model
    r = margins_over_lengths(model, gains, drive, lengths, notch_schedule(model.beam, drive))
    full = r.worst()
    # the metrics keep the worst values and where M_S peaks (the tables' columns); where
    # each other one occurs is in the per-length table (every stored scalar is a dataset)
    worst = {k: v for k, v in full.items() if not k.endswith("_length") or k == "m_s_length"}
    worst.update(frozen_stable=worst.pop("stable_all"), margin_lengths=float(len(r.lengths)),
                 loop_sampled=float(drive.sampled))
    g6 = expand_gains(gains, model.controller.kind)
    kp, ki, kd = gains_at_length(g6, r.lengths)
    per = {"length": np.asarray(r.lengths, float),
           "kp": np.broadcast_to(kp, r.lengths.shape).astype(float),
           "ki": np.broadcast_to(ki, r.lengths.shape).astype(float),
           "kd": np.broadcast_to(kd, r.lengths.shape).astype(float),
           "stable": np.array([float(m.stable) for m in r.margins])}
    for name in ("gain_margin_db", "gain_reduction_margin", "phase_margin_deg",
                 "delay_margin_s", "m_s", "m_t", "first_crossover_hz", "last_crossover_hz",
                 "n_crossovers"):
        per[name] = r.column(name)
    width = max(1, max(m.n_crossovers for m in r.margins))
    for key, attr in (("crossover_hz", "freq_hz"), ("crossover_pm_deg", "phase_margin_deg"),
                      ("crossover_dm_s", "delay_margin_s")):
        a = np.full((len(r.margins), width), np.nan)
        for i, m in enumerate(r.margins):
            a[i, :m.n_crossovers] = [getattr(c, attr) for c in m.crossovers]
        per[key] = a
    return worst, per


#: The per-length margins stored with a design: one table (a few datasets per design,
#: not one per column: the cache and results.h5 read and write each dataset).
_CROSSOVER_KEYS = ("crossover_hz", "crossover_pm_deg", "crossover_dm_s")


def pack_margins(per: dict[str, Any], worst: dict[str, float]) -> dict[str, Any]:
    """:func:`design_margins`' per-length arrays as ``table`` (n_lengths × columns, the
    names in ``columns``, comma-separated), ``crossovers`` (3 × n_lengths × most
    crossings: Hz, PM in degrees, delay margin in s; NaN-padded), and the worst values
    (and the time-varying evidence) as ``worst`` with their names in ``worst_columns``:
    read back into a design's metrics by :func:`cddopt.study.rows.job_metrics`."""
    names = [k for k in per if k not in _CROSSOVER_KEYS]
    return {"columns": ",".join(names),
            "table": np.stack([np.asarray(per[k], float) for k in names], axis=1),
            "crossovers": np.stack([np.asarray(per[k], float) for k in _CROSSOVER_KEYS]),
            "worst_columns": ",".join(worst),
            "worst": np.array([float(v) for v in worst.values()])}


def unpack_margins(packed: dict[str, Any]) -> dict[str, np.ndarray]:
    """The per-length arrays of :func:`pack_margins` by name."""
    names = str(packed["columns"]).split(",")
    table = np.asarray(packed["table"], float)
    out = {k: table[:, i] for i, k in enumerate(names)}
    cr = np.asarray(packed["crossovers"], float)
    out.update({k: cr[i] for i, k in enumerate(_CROSSOVER_KEYS)})
    return out


def margin_lengths(sim, res, n_lengths: int) -> np.ndarray:
    """The frozen grid of a design: its one length, or ``n_lengths`` lengths evenly over
    the length range of its run (m)."""
    lo, hi = float(np.min(res.l)), float(np.max(res.l))
    return np.array([lo]) if hi - lo <= 1e-12 else np.linspace(lo, hi, int(n_lengths))


def _evaluate(sim, gains: np.ndarray, kind: str, message: str, objective
              ) -> tuple[TuningResult, Any]:
    t0 = time.perf_counter()
    res = sim.run(gains)
    tv1, tv2 = _tv(res) if res.stable else (math.inf, math.inf)
    e = np.asarray(objective.residuals(res), dtype=float)  # the cost the tunings minimise
    cost = 0.5 * float(np.einsum("i,i->", e, e))  # not e @ e: BLAS threads (tuning.py)
    g = np.asarray(gains, float)
    tr = TuningResult(controller=kind, gains=g, initial_gains=g, success=bool(res.stable),
                      status=1 if res.stable else -1,
                      message=message if res.stable else f"unstable: {res.reason}",
                      n_iterations=0, n_evaluations=1, cost=cost, initial_cost=cost,
                      stable=bool(res.stable), tv1=tv1, tv2=tv2,
                      wall_s=time.perf_counter() - t0, converged=False,
                      cost_history=np.array([cost]), start_gains=g.reshape(1, -1),
                      start_costs=np.array([cost]), at_bounds=())
    return tr, res


def lpv_starts(start_gains: tuple[np.ndarray, ...]) -> np.ndarray:
    """The starts of an ``lpv_opt`` tuning, (k, 6): the interpolated schedule, then the
    LTI PID of the same radius and trajectory as a schedule with K_1 = 0 when the plan
    gives it (:func:`cddopt.study.pipeline._lti_start`)."""
    out = [np.asarray(start_gains[0], float).ravel()]
    for g in start_gains[1:]:
        kp, ki, kd = np.asarray(g, float).ravel()
        out.append(np.array([kp, 0.0, ki, 0.0, kd, 0.0]))
    return np.stack(out)


def tune_job(study: Study, job, lpv: BeamLPV, start_gains: tuple[np.ndarray, ...],
             start_lengths: tuple[float, ...], moving_mass: float) -> dict[str, Any]:
    """Tune or evaluate one design; the payload of the ``tuning`` cache stage."""
    sim = build_simulator(study, lpv, job.controller, job.trajectory_name, job.fixed_length)
    opt = study.optimiser
    if job.role == "robust":
        result, final = _evaluate(sim, np.asarray(start_gains[0], float), job.controller,
                                  f"design evaluated on plant variation {job.variant}",
                                  study_objective(study))
        payload: dict[str, Any] = {"result": tuning_to_payload(result)}
        if final.stable:
            payload["metrics"] = design_metrics(sim, final, result.gains, job.controller,
                                                moving_mass, study.verdict.settle_band)
            _add_margins(payload, study, sim, final, result.gains,  # (no LTV: a variation)
                         n_lengths=VARIATION_FROZEN_LENGTHS)
        return payload
    if job.role == "lpv_interp":
        gains = interpolate_lpv_gains(start_lengths, start_gains)
        result, final = _evaluate(sim, gains, "lpv",
                                  "interpolated schedule (straight-line fit through the "
                                  "fixed-length LTI gains), not optimised",
                                  study_objective(study))
    else:
        box = GainBox(moving_mass, tuple(opt.bandwidth_range_hz), tuple(opt.damping_range),
                      tuple(opt.integral_ratio_range))
        if job.role == "lpv_opt":
            param: Parametrisation = lpv_parametrisation(lpv.length_range, box)
            x0 = lpv_starts(start_gains)
        else:
            param = lti_parametrisation(box)
            x0 = np.stack([box_start(box, f) for f in opt.start_bandwidths_hz])
        # tune_pid simulates the final gains itself and hands that response to
        # ``metrics`` (once, when the final loop is stable): keep it instead of
        # simulating the same gains again (same simulator, same gains: the same numbers)
        finals: list[Any] = []

        def tv_of_final(res) -> tuple[float, float]:
            finals.append(res)
            return _tv(res)

        result = tune_pid(sim.run, x0, param, tv_of_final, max_evaluations=opt.max_evaluations,
                          n_full=opt.full_runs, ftol=opt.ftol, xtol=opt.xtol,
                          fd_step=opt.fd_step, objective=study_objective(study),
                          robustness=robustness_penalty(study, sim))
        final = finals[0] if len(finals) == 1 else sim.run(result.gains)
    payload = {"result": tuning_to_payload(result), "response": _response(final)}
    if final.stable:
        payload["metrics"] = design_metrics(sim, final, result.gains, job.controller,
                                            moving_mass, study.verdict.settle_band)
        _add_margins(payload, study, sim, final, result.gains, job, lpv)
    return payload


#: Frozen lengths of the margins of a plant variation (role ``robust``): it re-judges a
#: design already judged on the full grid (``verdict.frozen_lengths``); 5 lengths (every
#: 50 mm of the paper's range) keep the margins of the design space's 432 variation jobs
#: at ~50 ms each instead of ~0.2 s.
VARIATION_FROZEN_LENGTHS: int = 5


def _add_margins(payload: dict[str, Any], study: Study, sim, res, gains, job=None,
                 lpv: BeamLPV | None = None, n_lengths: int | None = None) -> None:
    """The loop margins of the design (:func:`design_margins`): the worst values into
    ``metrics``, the per-length arrays as ``margins``; for a design on a varying length
    also its time-varying stability evidence (:func:`ltv_evidence`)."""
    lengths = margin_lengths(sim, res, n_lengths or study.verdict.frozen_lengths)
    worst, per = design_margins(sim, gains, drive_options(study), lengths)
    if lengths.size > 1 and job is not None and lpv is not None:
        worst.update(ltv_evidence(study, sim, res, gains, job, lpv, lengths))
    payload["margins"] = pack_margins(per, worst)


def robustness_penalty(study: Study, sim) -> RobustnessPenalty | None:
    """The tuner's M_S penalty (``optimiser.ms_penalty``) over the design's frozen grid:
    its one length, or ``verdict.frozen_lengths`` lengths over its trajectory's range."""
    if not study.optimiser.ms_penalty:
        return None
    v = np.asarray(sim.length.values, float)
    lo, hi = float(np.min(v)), float(np.max(v))
    lengths = np.array([lo]) if hi - lo <= 1e-12 else np.linspace(
        lo, hi, study.verdict.frozen_lengths)
    drive = drive_options(study)
    peaks = SensitivityPeaks(sim.model, drive, lengths, notch_schedule(sim.model.beam, drive))
    limit = study.verdict.ms_limit
    hinge = RobustnessPenalty(peaks.m_s, limit).hinge
    return RobustnessPenalty(peaks.m_s, limit, profile=functools.partial(
        peaks.profile, refine_above=PENALTY_REFINE_FRACTION * hinge))


#: Fraction of the penalty's hinge above which the grid's M_S peak is refined
#: (:func:`robustness_penalty`): near the hinge the grid lies at most 1.4 % below the
#: refined peak (:meth:`cddopt.loop_metrics.SensitivityPeaks.profile`; measured, a cold
#: pick-place run: 98 859 refinements of lengths whose grid peak was below 1.05 × the
#: hinge, 469 of them more than 0.3 % up), so below 0.9 × the hinge the excess is 0
#: either way; the refinement was 60 % of the penalty's time (25 against 10 ms per gain
#: set over 21 lengths).  (Far above the hinge, at a pole near the unit circle, the grid
#: can miss most of a sharp peak — 50 against 837 — where the excess is large either way.)
PENALTY_REFINE_FRACTION: float = 0.9


def fastest_length_trajectory(study: Study) -> tuple[str | None, float]:
    """The study's trajectory whose length moves fastest, and that rate, m/s (None, 0 if
    no length moves)."""
    from cddopt.study.physics import length_of

    best: tuple[str | None, float] = (None, 0.0)
    for name, tr in study.trajectories.items():
        ln = length_of(tr, study, None)
        rate = 0.0 if isinstance(ln, float) else max_length_rate(ln.times, ln.values)
        if rate > best[1]:
            best = (name, rate)
    return best


def ltv_evidence(study: Study, sim, res, gains, job, lpv: BeamLPV, lengths: np.ndarray
                 ) -> dict[str, float]:
    """Time-varying stability evidence of a design on a varying length.

    * ``ltv_rate_bound`` (m/s, with ``ltv_rate_bound_length``): the rate |dl/dt| below
      which the loop is proven exponentially stable (:mod:`cddopt.ltv_stability`, on the
      feedback loop of the continuous model the simulator integrates, over the frozen
      grid refined 2×);
    * ``fastest_rate`` (m/s): the study's fastest length trajectory; ``ltv_proven``: the
      bound covers it;
    * ``fastest_run_stable``, ``fastest_run_bounded``: the design run on that trajectory
      (its own run when it is the design's) is stable (the simulator's checks) and
      bounded: finite, and its error does not grow (the peak |r − x_g| of the last
      quarter of the run at most twice that of the first three quarters: an unstable
      time-varying loop grows exponentially, a stable one driven by the same moves
      does not).
    """
    model = sim.model
    keep = model.loop_states()
    fine = np.linspace(lengths[0], lengths[-1], 2 * lengths.size - 1)
    rb = lyapunov_rate_bound(lambda l: model.closed_loop(l, gains)[0][np.ix_(keep, keep)],
                             fine)
    name, rate = fastest_length_trajectory(study)
    run = res if name in (None, job.trajectory_name) else build_simulator(
        study, lpv, job.controller, name, None).run(gains)
    err = np.abs(np.asarray(run.r) - np.asarray(run.x_g))
    q = (3 * err.size) // 4
    bounded = bool(np.all(np.isfinite(err)) and err.size > 4
                   and float(np.max(err[q:])) <= 2.0 * float(np.max(err[:q])))
    return {"ltv_rate_bound": float(rb.rate_bound),
            "ltv_rate_bound_length": float(rb.worst_length),
            "fastest_rate": float(rate), "ltv_proven": float(rb.proves(rate)),
            "fastest_run_stable": float(run.stable),
            "fastest_run_bounded": float(bool(run.stable) and bounded)}


def study_objective(study: Study):
    """The tuning objective of ``study`` (``optimiser.objective``, docs/model.md §2.7)."""
    opt = study.optimiser
    return make_objective(opt.objective, band=study.verdict.settle_band,
                          tv_limit=study.verdict.tv_limit, window=opt.settle_window)
