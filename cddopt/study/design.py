"""One design of a study: build its closed-loop simulator and tune (or evaluate) it.

The ``tuning`` stage of the pipeline: the simulator comes from the study → physics
adapter (:func:`cddopt.study.physics.build_simulator`), the tuning from
:mod:`cddopt.tuning`.  Roles:

``lti_fixed``   LTI PID by LM on the study's step trajectory at one fixed length;
``lti_sweep``   LTI PID by LM on the varying-length trajectory;
``lpv_interp``  the straight-line schedule through the radius's ``lti_fixed`` gains,
                evaluated (not optimised) on the varying-length trajectory;
``lpv_opt``     the six LPV gains by LM, started from ``lpv_interp``;
``robust``      the gains of another design, evaluated (not re-tuned) on a varied
                plant (design_space variations); no time response is stored.

Every tuning keeps the gains inside the physical box :class:`cddopt.tuning.GainBox` of
the rigid moving mass (motor + whole beam + gripper) and the ``optimiser`` ranges
(``bandwidth_range_hz``, ``damping_range``, ``integral_ratio_range``).  LTI tunings
start from :func:`cddopt.tuning.box_start` at each of ``optimiser.start_bandwidths_hz``
(screened by one simulation each, LM from the ``optimiser.full_runs`` best); ``lpv_opt``
starts from the interpolated schedule, projected into the box (the result's message
says so when the projection moved it).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from cddopt.chain import BeamLPV
from cddopt.metrics import move_settle_times
from cddopt.study.physics import build_simulator
from cddopt.study.schema import Study
from cddopt.study.serialize import tuning_to_payload
from cddopt.tuning import (
    GainBox,
    Parametrisation,
    TuningResult,
    box_start,
    interpolate_lpv_gains,
    lpv_parametrisation,
    lti_parametrisation,
    make_objective,
    tune_pid,
)
from cddopt.verdict import DEFAULT_SETTLE_BAND, end_of_move_error, position_bandwidth_hz

__all__ = ["MAX_STORED_SAMPLES", "design_metrics", "study_objective", "tune_job"]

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
    ``position_bandwidth_hz`` over the run's length range, and for a run at one fixed
    length the frozen-loop margins ``gain_margin_db``, ``phase_margin_deg``,
    ``crossover_freq_hz``, ``m_s``, ``m_t`` (python-control, at that length).
    """
    out = {k: float(v) for k, v in res.metrics().as_dict().items()}
    lengths = (float(np.min(res.l)), float(np.max(res.l)))
    kp_min = _smallest_kp(gains, kind, lengths)
    out.update(end_of_move_error=end_of_move_error(res.r, res.x_g),
               **move_settle_times(res.t, res.r, res.x_g, settle_band).summary(),
               moving_mass=float(moving_mass), kp_min=kp_min,
               position_bandwidth_hz=position_bandwidth_hz(kp_min, moving_mass))
    fm = sim.frozen_metrics(gains)
    if fm is not None:
        gm = fm.gain_margin
        out.update(gain_margin_db=20 * math.log10(gm) if gm > 0 else -math.inf,
                   phase_margin_deg=float(fm.phase_margin_deg),
                   crossover_freq_hz=float(fm.crossover_freq_hz), m_s=float(fm.m_s),
                   m_t=float(fm.m_t))
    return out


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
            x0 = np.asarray(start_gains[0], float).reshape(1, -1)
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
                          fd_step=opt.fd_step, objective=study_objective(study))
        final = finals[0] if len(finals) == 1 else sim.run(result.gains)
    payload = {"result": tuning_to_payload(result), "response": _response(final)}
    if final.stable:
        payload["metrics"] = design_metrics(sim, final, result.gains, job.controller,
                                            moving_mass, study.verdict.settle_band)
    return payload


def study_objective(study: Study):
    """The tuning objective of ``study`` (``optimiser.objective``, docs/model.md §2.7)."""
    opt = study.optimiser
    return make_objective(opt.objective, band=study.verdict.settle_band,
                          tv_limit=study.verdict.tv_limit, window=opt.settle_window)
