"""The pieces of a design's table row that the tables share (:mod:`cddopt.study.report`,
:mod:`cddopt.study.design_space`, :mod:`cddopt.study.conclusions`): the gain columns,
the job's status, its verdict and the rule for a credible row.

A module of its own so that the report imports the design-space and conclusions tables
and they import these pieces, without importing the report back.
"""

from __future__ import annotations

import math
from typing import Any

from cddopt.verdict import TV2_PROBLEM, Verdict, judge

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
    optimisation), or ``not converged``."""
    if role not in TUNED_ROLES:
        return "evaluated"
    if res.get("converged", res["success"] or not res["stable"]):
        return "ok"
    return "not converged"


def _verdict(res: dict[str, Any], metrics: dict[str, Any] | None, study: dict[str, Any]
             ) -> Verdict:
    """The one verdict of a design (:func:`cddopt.verdict.judge`)."""
    v = study.get("verdict") or {}
    limits = {k: float(v[k]) for k in ("tv_limit", "reach_tolerance", "min_bandwidth_hz")
              if k in v}
    m = metrics or {}
    stable = bool(res["stable"]) and bool(metrics)
    return judge(stable=stable, tv2=float(res["tv2"]),
                 end_of_move=float(m.get("end_of_move_error", math.inf)),
                 peak_force=float(m.get("peak_force", math.nan)),
                 force_limit=study.get("controller", {}).get("force_limit"),
                 bandwidth_hz=float(m.get("position_bandwidth_hz", math.nan)), **limits)


def credible_row(row: dict[str, Any]) -> bool:
    """A table row of a design a machine could run (:attr:`cddopt.verdict.Verdict.credible`:
    it meets the limit, or fails only TV2 ≤ limit)."""
    return bool(row.get(MEETS)) or str(row.get("verdict", "")).startswith(
        TV2_PROBLEM)
