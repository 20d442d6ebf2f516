"""Tables I–IV of SPEC §5 and the radius × controller trade-off, from a run's results.

Every table is a list of rows (dicts); :func:`render` prints them as markdown or CSV,
and the JSON form is ``{"table1": [...], "table2": [...], "table3": [...],
"table4": [...], "tradeoff": [...], "failures": [...]}``.  Gains are in SI units
(named in the column headers); TV1/TV2 are the total variations of the encoder and
the gripper divided by that of the reference (ideal 1; the paper asks TV ≤ 2); the
RMS gripper error √(mean (r − x_g)²) (m) is what the optimiser minimises.
"""

from __future__ import annotations

import csv
import io
import math
from typing import Any

__all__ = ["TV_LIMIT", "build_tables", "render"]

#: The paper's bound: TV ≤ 2 (M_T < 2 ⇒ GM ≥ 1.5, PM ≥ 29°).
TV_LIMIT = 2.0

_LTI = [("KP [N/m]", 0), ("KI [N/(m s)]", 1), ("KD [N s/m]", 2)]
_LPV = [("KP0 [N/m]", 0), ("KP1 [N/m^2]", 1), ("KI0 [N/(m s)]", 2), ("KI1 [N/(m^2 s)]", 3),
        ("KD0 [N s/m]", 4), ("KD1 [N s/m^2]", 5)]


def _status(res: dict[str, Any]) -> str:
    if not res["stable"]:
        return "unstable"
    return "ok" if res["success"] else f"not converged (status {res['status']})"


def _metrics(res: dict[str, Any], metrics: dict[str, Any] | None = None) -> dict[str, Any]:
    tv1, tv2 = float(res["tv1"]), float(res["tv2"])
    rms = float(metrics["rms_gripper_error"]) if metrics else None
    return {"TV1": tv1, "TV2": tv2, "RMS gripper error [m]": rms,
            "TV2<=2": bool(math.isfinite(tv2) and tv2 <= TV_LIMIT),
            "status": _status(res), "message": str(res["message"])}


def _gains(res: dict[str, Any], cols) -> dict[str, float]:
    g = res["gains"]
    return {name: float(g[i]) for name, i in cols}


def build_tables(results: dict[str, Any]) -> dict[str, list[dict[str, Any]]]:
    """Tables from :func:`cddopt.study.results.read_results`."""
    import json

    study = json.loads(results["meta"]["study_json"])
    nominal = float(study["nominal_radius"])
    jobs = [j for j in results["jobs"].values() if j.get("group", "paper") == "paper"]

    def find(role, radius=None):
        return sorted((j for j in jobs if j["role"] == role
                       and (radius is None or math.isclose(j["radius"], radius))),
                      key=lambda j: (j["radius"], j["fixed_length"]))

    def row_of(j, cols, extra):
        row = dict(extra)
        if j.get("done"):
            res = j["result"]
            row.update(_gains(res, cols))
            row.update(_metrics(res, j.get("metrics")))
        else:
            row.update({name: None for name, _ in cols})
            reason = results["failures"].get(j["job_id"].replace("/", "__"), "not run")
            row.update({"TV1": None, "TV2": None, "RMS gripper error [m]": None,
                        "TV2<=2": False, "status": "missing", "message": reason})
        return row

    tables: dict[str, list[dict[str, Any]]] = {}
    tables["table1"] = [row_of(j, _LTI, {"radius [m]": nominal, "length [m]": j["fixed_length"]})
                        for j in find("lti_fixed", nominal)] if study["studies"]["table1"][
        "enabled"] else []
    tables["table2"] = [row_of(j, _LTI, {"radius [m]": j["radius"]})
                        for j in find("lti_sweep")] if study["studies"]["table2"][
        "enabled"] else []
    t3 = []
    if study["studies"]["table3"]["enabled"]:
        for role, label in (("lti_sweep", "LTI PID"), ("lpv_interp", "interpolated LPV PID"),
                            ("lpv_opt", "optimised LPV PID")):
            for j in find(role, nominal):
                if role == "lti_sweep":
                    row = row_of(j, _LTI, {"controller": label})
                    if row.get("KP [N/m]") is not None:  # an LTI PID is K0 with K1 = 0
                        row = {"controller": label,
                               **{n: (row[_LTI[i // 2][0]] if i % 2 == 0 else 0.0)
                                  for n, i in _LPV}, **_metrics(j["result"], j.get("metrics"))}
                    t3.append(row)
                else:
                    t3.append(row_of(j, _LPV, {"controller": label}))
    tables["table3"] = t3
    tables["table4"] = [{"radius [m]": j["radius"], **{k: v for k, v in row_of(j, _LPV, {}).items()
                                                        if not k.startswith("K")}}
                        for j in find("lpv_opt")] if study["studies"]["table4"]["enabled"] else []
    trade = []
    label = {"lti_sweep": "LTI PID", "lpv_interp": "interpolated LPV PID",
             "lpv_opt": "optimised LPV PID"}
    beam = study["plant"]["beam"]
    for role in ("lti_sweep", "lpv_interp", "lpv_opt"):
        for j in find(role):
            r = float(j["radius"])  # r * r, not r ** 2: overflows to inf, never raises
            row = {"radius [m]": j["radius"], "controller": label[role],
                   "beam mass [kg]": beam["density"] * math.pi * (r * r)
                   * beam["total_length"]}
            model = results["models"].get(f"r{j['radius']:.6g}")
            if model is not None:
                f1 = model["reduced_hz"][:, 1]
                row["first mode [Hz]"] = f"{f1.min():.1f}-{f1.max():.1f}"
            if j.get("done"):
                row.update({k: v for k, v in _metrics(j["result"], j.get("metrics")).items()
                            if k != "message"})
            else:
                row.update({"TV1": None, "TV2": None, "RMS gripper error [m]": None,
                            "TV2<=2": False, "status": "missing"})
            trade.append(row)
    tables["tradeoff"] = sorted(trade, key=lambda r: (r["radius [m]"], r["controller"]))
    if study.get("design_space"):
        from cddopt.study.design_space import design_space_tables

        tables.update(design_space_tables(results, study))
    tables["failures"] = [{"job": k.replace("__", "/"), "reason": v}
                          for k, v in sorted(results["failures"].items())]
    return tables


_TITLES = {
    "table1": "Table I — LTI PID optimised on a step at fixed lengths (nominal radius)",
    "table2": "Table II — LTI PID optimised on the pulse train with varying length",
    "table3": "Table III — nominal radius: LTI vs interpolated vs optimised LPV PID",
    "table4": "Table IV — optimised LPV PID per radius",
    "tradeoff": "Trade-off — radius × controller on the varying-length trajectory",
    "design_space": "Design space — every radius × controller × trajectory (worst case over "
                    "the plant variations)",
    "pareto": "Design space — Pareto fronts (non-dominated designs) per trajectory",
    "robustness": "Design space — each design on each plant variation (evaluated, not "
                  "re-tuned)",
    "failures": "Jobs that did not succeed",
}


def _cell(v: Any) -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if not math.isfinite(v):
            return "inf"
        return f"{v:.4g}" if abs(v) < 1e4 or v == 0 else f"{v:.4e}"
    return str(v)


def render(tables: dict[str, list[dict[str, Any]]], fmt: str = "markdown") -> str:
    """Tables as markdown (one section each) or CSV (a ``table`` column first)."""
    if fmt == "csv":
        buf = io.StringIO()
        for name, rows in tables.items():
            if not rows:
                continue
            cols = list(dict.fromkeys(k for r in rows for k in r))
            w = csv.writer(buf, lineterminator="\n")
            w.writerow(["table", *cols])
            for r in rows:
                w.writerow([name, *(r.get(c, "") if r.get(c) is not None else "" for c in cols)])
        return buf.getvalue()
    out = []
    for name, rows in tables.items():
        if not rows:
            continue
        cols = [c for c in dict.fromkeys(k for r in rows for k in r) if c != "message"]
        out.append(f"### {_TITLES[name]}\n")
        out.append("| " + " | ".join(cols) + " |")
        out.append("|" + "|".join("---" for _ in cols) + "|")
        for r in rows:
            out.append("| " + " | ".join(_cell(r.get(c)) for c in cols) + " |")
        out.append("")
    return "\n".join(out)
