"""The pieces of a design's table row that the tables share (:mod:`cddopt.study.report`,
:mod:`cddopt.study.design_space`, :mod:`cddopt.study.conclusions`): the gain columns,
the job's status, its verdict, the move-and-settle columns and the rule for a credible
row.

A module of its own so that the report imports the design-space and conclusions tables
and they import these pieces, without importing the report back.
"""

from __future__ import annotations

import math
from typing import Any

from cddopt.tuning import STARTS_DISAGREE
from cddopt.verdict import ROBUST_PROBLEM, TV2_PROBLEM, Verdict, judge

_LTI = [("KP [N/m]", 0), ("KI [N/(m s)]", 1), ("KD [N s/m]", 2)]
_LPV = [("KP0 [N/m]", 0), ("KP1 [N/m^2]", 1), ("KI0 [N/(m s)]", 2), ("KI1 [N/(m^2 s)]", 3),
        ("KD0 [N s/m]", 4), ("KD1 [N s/m^2]", 5)]


#: The column of a design's verdict as a yes/no: ``True`` when the design meets every
#: condition of :func:`cddopt.verdict.judge` (stable, a position loop, reaches the
#: reference, within the force limit, TV2 ≤ the study's ``verdict.tv_limit``), the same
#: "meets" as the ``verdict`` text, every figure and every summary.  Not "TV2 ≤ 2" alone.
MEETS = "meets"

#: What a design that ``meets`` meets, in words (figures, page and summaries).
MEETS_TEXT = ("meet the verdict (stable, a position loop, every move reached, force "
              "within the limit, TV2 ≤ 2)")

#: Roles whose job is an optimisation; the others evaluate given gains.
TUNED_ROLES = frozenset({"lti_fixed", "lti_sweep", "lpv_opt"})


def _status(res: dict[str, Any], role: str) -> str:
    """Whether the job computed its design: ``ok``, ``evaluated`` (given gains, no
    optimisation), or ``not converged``; `` (starts disagree)`` added when LM runs from
    different starts ended at different designs (the best by the objective is kept)."""
    if role not in TUNED_ROLES:
        return "evaluated"
    apart = " (starts disagree)" if STARTS_DISAGREE in str(res.get("message", "")) else ""
    if res.get("converged", res["success"] or not res["stable"]):
        return "ok" + apart
    return "not converged" + apart


def job_metrics(job: dict[str, Any] | None) -> dict[str, Any] | None:
    """A design's metrics with the worst drive-loop margins and the time-varying evidence
    stored beside them (:func:`cddopt.study.design.pack_margins`), or None."""
    if not job or job.get("metrics") is None:
        return None
    out = dict(job["metrics"])
    packed = job.get("margins")
    if isinstance(packed, dict) and "worst" in packed:
        names = str(packed["worst_columns"]).split(",")
        out.update(zip(names, (float(v) for v in packed["worst"]), strict=True))
    return out


def _verdict(res: dict[str, Any], metrics: dict[str, Any] | None, study: dict[str, Any]
             ) -> Verdict:
    """The one verdict of a design (:func:`cddopt.verdict.judge`)."""
    v = study.get("verdict") or {}
    limits = {k: float(v[k]) for k in ("tv_limit", "reach_tolerance", "min_bandwidth_hz",
                                       "ms_limit") if k in v}
    m = metrics or {}
    stable = bool(res["stable"]) and bool(metrics)
    has_margins = "m_s" in m and "frozen_stable" in m
    return judge(stable=stable, tv2=float(res["tv2"]),
                 end_of_move=float(m.get("end_of_move_error", math.inf)),
                 peak_force=float(m.get("peak_force", math.nan)),
                 force_limit=study.get("controller", {}).get("force_limit"),
                 p_frequency_hz=float(m.get("rigid_p_freq_hz", math.nan)),
                 m_s=float(m["m_s"]) if has_margins else None,
                 m_s_length=float(m.get("m_s_length", math.nan)) if has_margins else None,
                 frozen_stable=bool(m["frozen_stable"]) if has_margins else None, **limits)


#: The drive-loop margin columns (:func:`margin_columns`): the worst value over the
#: frozen lengths of a design (its one length for a fixed-length design).
MARGIN_COLUMNS = ("crossover first [Hz]", "crossover last [Hz]", "0 dB crossings",
                  "GM [dB]", "PM [deg]", "delay margin [ms]", "M_S", "M_S at l [m]", "M_T",
                  "robust")


def margin_columns(m: dict[str, Any], verdict: Verdict) -> dict[str, Any]:
    """The margins of the drive's loop from a design's metrics (worst over its frozen
    lengths: lowest first crossover, highest last one, most crossings, smallest GM, |PM|
    and delay margin, largest M_S, M_T) and whether it is robust (the verdict's
    condition); None for a run made before they were computed."""
    if "frozen_stable" not in m:
        return dict.fromkeys(MARGIN_COLUMNS)
    vals = [m["first_crossover_hz"], m["last_crossover_hz"], m["n_crossovers"],
            m["gain_margin_db"], m["phase_margin_deg"], 1e3 * float(m["delay_margin_s"]),
            m["m_s"], m["m_s_length"], m["m_t"]]
    out = {k: float(v) for k, v in zip(MARGIN_COLUMNS[:-1], vals, strict=True)}
    out[MARGIN_COLUMNS[2]] = int(m["n_crossovers"])
    out["robust"] = not any(p.startswith(ROBUST_PROBLEM) for p in verdict.problems)
    return out


def credible_row(row: dict[str, Any]) -> bool:
    """A table row of a design a machine could run (:attr:`cddopt.verdict.Verdict.credible`:
    it meets the limit, or fails only TV2 ≤ limit)."""
    return bool(row.get(MEETS)) or str(row.get("verdict", "")).startswith(
        TV2_PROBLEM)


#: The time-varying stability columns of a design on a varying length (:func:`ltv_columns`).
LTV_COLUMNS = ("LTV rate bound [m/s]", "fastest dl/dt [m/s]", "LTV stable")


def ltv_columns(m: dict[str, Any]) -> dict[str, Any]:
    """The rate |dl/dt| under which the loop is proven stable, the study's fastest length
    rate, and the evidence in words: ``proven`` (the bound covers the fastest
    trajectory and its run is stable and bounded), ``run only`` (the run is, the bound
    does not cover it), ``no`` (the run is unstable or unbounded); None for a design at a
    fixed length or a run made before they were computed."""
    if "ltv_rate_bound" not in m:
        return dict.fromkeys(LTV_COLUMNS)
    run_ok = bool(m["fastest_run_stable"]) and bool(m["fastest_run_bounded"])
    word = ("proven" if run_ok and bool(m["ltv_proven"]) else "run only" if run_ok
            else "no")
    return {LTV_COLUMNS[0]: float(m["ltv_rate_bound"]),
            LTV_COLUMNS[1]: float(m["fastest_rate"]), LTV_COLUMNS[2]: word}


#: The move-and-settle columns (:func:`settle_columns`); a NaN settle time is a move that
#: never settles, printed in words.
SETTLE_COLUMNS = ("settle worst [s]", "settle mean [s]", "moves never settled")


def settle_columns(m: dict[str, Any]) -> dict[str, Any]:
    """Worst and mean move-and-settle time (s; NaN: some move never settles, in the
    markdown "never settles") and the count of moves that never settle, from a design's
    metrics (:func:`cddopt.study.design.design_metrics`); None for a run made before
    they were computed."""
    if "settle_time_worst" not in m:
        return dict.fromkeys(SETTLE_COLUMNS)
    never, moves = int(m["settle_never"]), int(m["settle_moves"])
    return {SETTLE_COLUMNS[0]: float(m["settle_time_worst"]),
            SETTLE_COLUMNS[1]: float(m["settle_time_mean"]),
            SETTLE_COLUMNS[2]: f"{never} of {moves}"}
