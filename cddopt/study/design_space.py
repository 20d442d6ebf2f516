"""The design-space report: every radius × controller × trajectory, its robustness over
the plant variations, and the Pareto fronts.

A design is *on a front* when no other design of the same trajectory is at least as
good in both objectives and better in one (both minimised; unstable or missing
designs take no part).  Three fronts per trajectory:

``TV1–TV2``            motor (encoder) against gripper total variation, nominal plant;
``mass–TV2``           beam mass ρπr²L against the gripper's TV2, nominal plant;
``mass–worst TV2``     beam mass against the worst TV2 over the nominal plant and
                       every variation (∞ if the design is unstable on any of them).

Examples
--------
>>> pareto_front([(1.0, 3.0), (2.0, 2.0), (2.5, 2.5), (3.0, 1.0), (1.0, 3.0)])
[True, True, False, True, True]
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import Any

from cddopt.model import BeamParameters
from cddopt.study.rows import MEETS, _status, _verdict, job_metrics, settle_columns

__all__ = ["design_rows", "design_space_tables", "pareto_front"]

_LABEL = {"lti": "LTI PID", "lpv_interp": "interpolated LPV PID",
          "lpv_opt": "optimised LPV PID"}


def pareto_front(points: Sequence[tuple[float, ...]]) -> list[bool]:
    """For each point, whether it is non-dominated (all objectives minimised).

    Points with a non-finite coordinate are never on the front and dominate nothing;
    equal points do not dominate each other.
    """
    finite = [all(math.isfinite(v) for v in p) for p in points]
    out = []
    for i, p in enumerate(points):
        if not finite[i]:
            out.append(False)
            continue
        dominated = any(
            finite[j] and j != i and all(a <= b for a, b in zip(q, p, strict=True))
            and any(a < b for a, b in zip(q, p, strict=True))
            for j, q in enumerate(points))
        out.append(not dominated)
    return out


def _job(results: dict[str, Any], job_id: str) -> dict[str, Any] | None:
    return results["jobs"].get(job_id.replace("/", "__"))


def _tv(job: dict[str, Any] | None) -> tuple[float, float, bool]:
    """(TV1, TV2, stable) of a done job; (nan, nan, False) when missing."""
    if job is None or not job.get("done"):
        return math.nan, math.nan, False
    res = job["result"]
    stable = bool(res["stable"])
    return (float(res["tv1"]) if stable else math.inf,
            float(res["tv2"]) if stable else math.inf, stable)


def _gain_columns(job: dict[str, Any] | None) -> dict[str, float | None]:
    """The six LPV gain columns K = K0 + l·K1 (an LTI PID: K0, with K1 = 0), SI units."""
    from cddopt.study.rows import _LPV

    if job is None or not job.get("done"):
        return {name: None for name, _ in _LPV}
    g = [float(v) for v in job["result"]["gains"]]
    if len(g) == 3:
        g = [g[0], 0.0, g[1], 0.0, g[2], 0.0]
    return {name: g[i] for name, i in _LPV}


def design_rows(results: dict[str, Any], study: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per design of the design_space, with robustness and front flags."""
    designs = json.loads(results["meta"].get("designs", "[]") or "[]")
    beam = BeamParameters(**study["plant"]["beam"])
    rows = []
    for d in designs:
        job = _job(results, d["job_id"])
        tv1, tv2, stable = _tv(job)
        var = {name: _tv(_job(results, jid)) for name, jid in sorted(d["robust"].items())}
        done_var = [v for v in var.values() if not math.isnan(v[0])]
        n_stable = sum(v[2] for v in done_var) + (1 if stable else 0)
        missing = job is None or not job.get("done") or len(done_var) < len(var)
        worst1 = max([tv1] + [v[0] for v in done_var]) if not missing else math.nan
        worst2 = max([tv2] + [v[1] for v in done_var]) if not missing else math.nan
        metrics = job_metrics(job) or {}
        if job is None or not job.get("done"):
            status, verdict = "missing", None
        else:
            status = _status(job["result"], job["role"])
            verdict = _verdict(job["result"], job_metrics(job), study)
        var_verdicts = [_verdict(j["result"], job_metrics(j), study)
                        for j in (_job(results, jid) for jid in d["robust"].values())
                        if j is not None and j.get("done")]
        rows.append({
            "trajectory": d["trajectory"], "radius [m]": float(d["radius"]),
            "beam mass [kg]": beam.beam_mass(float(d["radius"])),
            "controller": _LABEL[d["controller"]], **_gain_columns(job),
            "TV1": tv1, "TV2": tv2,
            "RMS gripper error [m]": metrics.get("rms_gripper_error"),
            **settle_columns(metrics),
            "worst TV1": worst1, "worst TV2": worst2,
            "stable plants": f"{n_stable}/{len(var) + 1}",
            MEETS: bool(verdict and verdict.meets),
            "meets on every plant": bool(verdict and verdict.meets and not missing
                                         and all(v.meets for v in var_verdicts)),
            "verdict": verdict.label if verdict else "not computed",
            "credible": bool(verdict and verdict.credible),
            "status": status, "job": d["job_id"],
        })
    order = {name: i for i, name in enumerate(dict.fromkeys(d["trajectory"] for d in designs))}
    rows.sort(key=lambda r: (order[r["trajectory"]], r["radius [m]"],
                             list(_LABEL.values()).index(r["controller"])))
    for traj in order:
        mine = [r for r in rows if r["trajectory"] == traj]
        for name, objectives in (("front TV1-TV2", ("TV1", "TV2")),
                                 ("front mass-TV2", ("beam mass [kg]", "TV2")),
                                 ("front mass-worst TV2", ("beam mass [kg]", "worst TV2"))):
            # only designs a machine could run compete (stable, a position loop, every
            # move reached, force within the limit); the others are never on a front
            flags = pareto_front([tuple(float(r[o]) if r["credible"] else math.inf
                                        for o in objectives) for r in mine])
            for r, f in zip(mine, flags, strict=True):
                r[name] = f
    return rows


def design_space_tables(results: dict[str, Any], study: dict[str, Any]
                        ) -> dict[str, list[dict[str, Any]]]:
    """``design_space``, ``pareto`` and ``robustness`` tables of :func:`build_tables`."""
    rows = design_rows(results, study)
    pareto = []
    for r in rows:
        fronts = [n[len("front "):] for n in ("front TV1-TV2", "front mass-TV2",
                                              "front mass-worst TV2") if r.get(n)]
        if fronts:
            pareto.append({"trajectory": r["trajectory"], "radius [m]": r["radius [m]"],
                           "controller": r["controller"], "beam mass [kg]": r["beam mass [kg]"],
                           **{k: v for k, v in r.items() if k.startswith("K")},
                           "TV1": r["TV1"], "TV2": r["TV2"], "worst TV2": r["worst TV2"],
                           "on fronts": ", ".join(fronts)})
    robustness = []
    for d in json.loads(results["meta"].get("designs", "[]") or "[]"):
        for name, jid in sorted(d["robust"].items()):
            job = _job(results, jid)
            tv1, tv2, stable = _tv(job)
            done = job is not None and job.get("done")
            robustness.append({"trajectory": d["trajectory"], "radius [m]": float(d["radius"]),
                               "controller": _LABEL[d["controller"]], "variation": name,
                               "TV1": tv1, "TV2": tv2,
                               "verdict": _verdict(job["result"], job_metrics(job),
                                                   study).label if done else "not computed",
                               "status": "ok" if done else "missing"})
    robustness.sort(key=lambda r: (r["trajectory"], r["radius [m]"], r["controller"],
                                   r["variation"]))
    return {"design_space": rows, "pareto": pareto, "robustness": robustness}
