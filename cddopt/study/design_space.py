"""The design-space report: every radius × controller × trajectory, its robustness over
the plant variations, and the Pareto fronts.

A design is *on a front* when no other design of the same trajectory is at least as
good in both objectives and better in one (both minimised; unstable or missing
designs take no part).  Three fronts per trajectory:

``TV1–TV2``            motor (encoder) against gripper total variation, nominal plant;
``mass–TV2``           beam mass ρπr²L against the gripper's TV2, nominal plant;
``mass–worst TV2``     beam mass against the worst TV2 over the nominal plant and
                       every variation (∞ if the design is unstable on any of them);
``mass–settle``,       the worst move-and-settle time (the gripper inside
``force–settle``       ``verdict.settle_band`` of every move's target; :data:`SETTLE`)
                       against beam mass and against the RMS motor force: what an
                       engineer trades.  A design with a move that never settles is on
                       neither.

Every metric of a design is a column (:func:`_metric_columns`: a metric the stage adds
appears without this module changing), with the RMS force of its response and the worst
margins and the crossover range of its loop frozen at three lengths.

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
from cddopt.study.rows import (
    MARGIN_COLUMNS,
    MEETS,
    SETTLE_COLUMNS,
    _status,
    _verdict,
    job_metrics,
    ltv_columns,
    margin_columns,
    settle_columns,
)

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


#: Metric keys of a design (``metrics`` of results.h5) as table columns: (header, scale);
#: a key not listed here gets a column of its own named after it, so a metric added to
#: the stage appears in the table without this module changing.
_METRIC_COLUMNS = {
    "rms_gripper_error": ("RMS gripper error [m]", 1.0),
    "peak_force": ("peak force [N]", 1.0),
    "saturated_fraction": ("saturated [%]", 100.0),
    "end_of_move_error": ("end-of-move error [%]", 100.0),
    "rigid_p_freq_hz": ("rigid-body P frequency [Hz]", 1.0),
    "overshoot_encoder": ("overshoot encoder [%]", 100.0),
    "overshoot_gripper": ("overshoot gripper [%]", 100.0),
}
#: Metric keys that are columns already (TV1, TV2) or inputs, not results.
_NOT_COLUMNS = frozenset({"tv1", "tv2", "moving_mass", "kp_min", "settle_time_worst",
                          "settle_time_mean", "settle_never", "settle_moves",
                          # the 2 % band after the last jump (metrics.time_metrics): a
                          # second "settle time" beside the move-and-settle one; left out
                          # so that the page has one (rows.SETTLE_COLUMNS)
                          "settling_time_encoder", "settling_time_gripper",
                          # margins and LTV evidence: columns through rows.margin_columns
                          # and rows.ltv_columns, named as in every table
                          "first_crossover_hz", "last_crossover_hz", "n_crossovers",
                          "gain_margin_db", "phase_margin_deg", "delay_margin_s", "m_s",
                          "m_s_length", "m_t", "frozen_stable", "loop_sampled",
                          "margin_lengths", "ltv_rate_bound", "ltv_rate_bound_length",
                          "fastest_rate", "fastest_run_stable", "fastest_run_bounded",
                          "ltv_proven"})
#: (the move-and-settle times are columns through :func:`rows.settle_columns`)


def _metric_columns(metrics: dict[str, Any]) -> dict[str, Any]:
    """Every result metric of a design as ``{header: value}`` (:data:`_METRIC_COLUMNS`;
    others by their own name, with the unit their suffix names)."""
    out: dict[str, Any] = {}
    for key in sorted(metrics):
        if key in _NOT_COLUMNS:
            continue
        v = metrics[key]
        try:
            v = float(v)
        except (TypeError, ValueError):
            continue  # an array or a text: not a table cell
        head, scale = _METRIC_COLUMNS.get(key, (_header(key), 1.0))
        out[head] = v * scale
    return out


def _header(key: str) -> str:
    """``"settle_time_s"`` → ``"settle time [s]"`` (the unit from the suffix, if any)."""
    units = {"hz": "Hz", "s": "s", "m": "m", "n": "N", "deg": "deg", "db": "dB", "kg": "kg"}
    name, _, suffix = key.rpartition("_")
    if name and suffix in units:
        return f"{name.replace('_', ' ')} [{units[suffix]}]"
    return key.replace("_", " ")


def _rms_force(job: dict[str, Any] | None) -> float | None:
    """√mean(F_m²) of the stored response, N (what heats the motor)."""
    rsp = (job or {}).get("response")
    if not rsp or "F_m" not in rsp:
        return None
    f = [float(x) for x in rsp["F_m"]]
    return math.sqrt(sum(x * x for x in f) / len(f)) if f else None


#: The settle time of the page (fronts, figure, recommendation): the worst
#: move-and-settle time, the same column as every table's (NaN: a move never settles).
SETTLE = SETTLE_COLUMNS[0]

#: The fronts of each trajectory: (flag column, (x objective, y objective)), minimised.
FRONTS = (("front TV1-TV2", ("TV1", "TV2")),
          ("front mass-TV2", ("beam mass [kg]", "TV2")),
          ("front mass-worst TV2", ("beam mass [kg]", "worst TV2")),
          ("front mass-settle", ("beam mass [kg]", SETTLE)),
          ("front force-settle", ("RMS force [N]", SETTLE)))


def _num(v: Any) -> float:
    """A cell as a number to minimise (a missing value, or a NaN settle time, is never
    on a front)."""
    return math.inf if v is None or v != v else float(v)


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
            "TV1": tv1, "TV2": tv2, **_metric_columns(metrics), **settle_columns(metrics),
            "RMS force [N]": _rms_force(job),
            # the drive loop's margins and the time-varying evidence, as the tables give them
            **(margin_columns(metrics, verdict) if verdict else dict.fromkeys(MARGIN_COLUMNS)),
            **ltv_columns(metrics),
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
        for name, objectives in FRONTS:
            # only designs a machine could run compete (stable, a position loop, every
            # move reached, force within the limit); the others are never on a front
            flags = pareto_front([tuple(_num(r.get(o)) if r["credible"] else math.inf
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
        fronts = [n[len("front "):] for n, _ in FRONTS if r.get(n)]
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
