"""Tables I–IV of docs/model.md §5 and the radius × controller trade-off, from a run's results.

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

import numpy as np

from cddopt.study.rows import (  # noqa: F401 - TUNED_ROLES, credible_row, _verdict re-exported
    _LPV,
    _LTI,
    MARGIN_COLUMNS,
    MEETS,
    SETTLE_COLUMNS,
    TUNED_ROLES,
    _status,
    _verdict,
    credible_row,
    job_metrics,
    ltv_columns,
    margin_columns,
    settle_columns,
)
from cddopt.verdict import NONE_REACHES, REACH_PROBLEM

__all__ = ["TV_LIMIT", "build_tables", "csv_column", "fit_table", "format_cell", "render",
           "render_csv", "table_files"]

#: The paper's bound: TV ≤ 2 (M_T < 2 ⇒ GM ≥ 1.5, PM ≥ 29°).
TV_LIMIT = 2.0

def _metrics(res: dict[str, Any], metrics: dict[str, Any] | None, study: dict[str, Any],
             role: str, margins: bool = False) -> dict[str, Any]:
    """The columns every design row shares (module notes)."""
    tv1, tv2 = float(res["tv1"]), float(res["tv2"])
    m = metrics or {}

    def get(key, scale=1.0):
        return float(m[key]) * scale if key in m else None

    verdict = _verdict(res, metrics, study)
    row = {"TV1": tv1, "TV2": tv2, "RMS gripper error [m]": get("rms_gripper_error"),
           "rigid-body P frequency [Hz]": get("rigid_p_freq_hz"),
           "peak force [N]": get("peak_force"),
           "saturated [%]": get("saturated_fraction", 100.0),
           "end-of-move error [%]": get("end_of_move_error", 100.0),
           **settle_columns(m)}
    row.update(margin_columns(m, verdict))
    if role in ("lti_sweep", "lpv_interp", "lpv_opt"):
        row.update(ltv_columns(m))
    row.update({MEETS: verdict.meets, "verdict": verdict.label,
                "status": _status(res, role), "message": str(res["message"])})
    return row


#: A gain whose term is below this fraction of the largest term of its controller is
#: shown as 0: a 64-bit drive resolves nothing smaller (and an optimiser leaves such
#: values as 1e-265 rather than 0).
GAIN_RESOLUTION = 1e-12


def _shown_gains(g: np.ndarray, kind: str, metrics: dict[str, Any] | None,
                 length_range: tuple[float, float]) -> np.ndarray:
    """Gains as reported: a term below :data:`GAIN_RESOLUTION` of the largest is 0.

    Each gain is compared as a force per metre of error at the loop's scale
    ω = 2π·max(1 Hz, rigid-body P frequency): |K_P|, |K_I|/ω, |K_D| ω; an LPV slope K_X1
    counts with the length span Δl (its largest change of K_X over the range).
    """
    g = np.asarray(g, dtype=float).copy()
    f = max(1.0, float((metrics or {}).get("rigid_p_freq_hz") or 1.0))
    w = 2 * math.pi * f
    unit = np.array([1.0, 1.0 / w, w])
    if kind == "lti":
        terms = np.abs(g) * unit
    else:
        span = abs(length_range[1] - length_range[0])
        terms = np.abs(g) * np.repeat(unit, 2) * np.tile([1.0, span], 3)
    top = float(np.max(terms)) if np.all(np.isfinite(terms)) else math.inf
    if math.isfinite(top) and top > 0:
        g[terms < GAIN_RESOLUTION * top] = 0.0
    return g


def _gains(res: dict[str, Any], cols, metrics=None, length_range=(0.33, 0.53)
           ) -> dict[str, float]:
    kind = "lti" if len(cols) == 3 else "lpv"
    g = _shown_gains(res["gains"], kind, metrics, length_range)
    return {name: float(g[i]) for name, i in cols}


#: The row of a job that did not finish: no metrics, not a design that meets the bound.
_MISSING = {"TV1": None, "TV2": None, "RMS gripper error [m]": None, MEETS: False}
#: The controllers of Table III and of the trade-off, in their order, with their labels.
_CONTROLLERS = (("lti_sweep", "LTI PID"), ("lpv_interp", "interpolated LPV PID"),
                ("lpv_opt", "optimised LPV PID"))


class _PaperJobs:
    """The paper-table jobs of a run and the row of one (gains, then the shared columns)."""

    def __init__(self, results: dict[str, Any]) -> None:
        import json

        self.results = results
        self.study = json.loads(results["meta"]["study_json"])
        self.nominal = float(self.study["nominal_radius"])
        grid = self.study.get("model", {}).get("grid", {})
        self.lrange = (float(grid.get("min_length", 0.33)), float(grid.get("max_length", 0.53)))
        self.jobs = [j for j in results["jobs"].values() if j.get("group", "paper") == "paper"]

    def find(self, role: str, radius: float | None = None) -> list[dict[str, Any]]:
        """The jobs of ``role`` (at ``radius``, m), by radius then fixed length."""
        return sorted((j for j in self.jobs if j["role"] == role
                       and (radius is None or math.isclose(j["radius"], radius))),
                      key=lambda j: (j["radius"], j["fixed_length"]))

    def row_of(self, j: dict[str, Any], cols, extra: dict[str, Any], margins: bool = False
               ) -> dict[str, Any]:
        """``extra``, the gains ``cols`` and the shared columns of job ``j`` (or why missing)."""
        row = dict(extra)
        if j.get("done"):
            res = j["result"]
            row.update(_gains(res, cols, job_metrics(j), self.lrange))
            row.update(_metrics(res, job_metrics(j), self.study, j["role"], margins))
        else:
            row.update({name: None for name, _ in cols})
            reason = self.results["failures"].get(j["job_id"].replace("/", "__"), "not run")
            row.update({**_MISSING, "verdict": "not computed", "status": "missing",
                        "message": reason})
        return row


def build_tables(results: dict[str, Any]) -> dict[str, list[dict[str, Any]]]:
    """Tables from :func:`cddopt.study.results.read_results` (module notes)."""
    run = _PaperJobs(results)
    study, nominal = run.study, run.nominal
    enabled = {k: study["studies"][k]["enabled"] for k in ("table1", "table2", "table4")}
    tables: dict[str, list[dict[str, Any]]] = {}
    tables["table1"] = [run.row_of(j, _LTI, {"radius [m]": nominal,
                                             "length [m]": j["fixed_length"]}, margins=True)
                        for j in run.find("lti_fixed", nominal)] if enabled["table1"] else []
    tables["table2"] = [run.row_of(j, _LTI, {"radius [m]": j["radius"]})
                        for j in run.find("lti_sweep")] if enabled["table2"] else []
    tables["table3"] = _table3(run)
    tables["table4"] = [{"radius [m]": j["radius"],
                         **{k: v for k, v in run.row_of(j, _LPV, {}).items()
                            if not k.startswith("K")}}
                        for j in run.find("lpv_opt")] if enabled["table4"] else []
    tables["tradeoff"] = _tradeoff(run)
    _say_when_none_reaches(tables, nominal)
    from cddopt.study.conclusions import paper_conclusions

    tables["conclusions"] = paper_conclusions(tables)
    if study.get("design_space"):
        from cddopt.study.design_space import design_space_tables

        tables.update(design_space_tables(results, study))
    tables["failures"] = [{"job": k.replace("__", "/"), "reason": v}
                          for k, v in sorted(results["failures"].items())]
    return tables


def _say_when_none_reaches(tables: dict[str, list[dict[str, Any]]], nominal: float) -> None:
    """Add :data:`cddopt.verdict.NONE_REACHES` to the verdict of a design that does not
    reach the reference when no controller of the trade-off on its beam does (the full
    check, every beam with the gains of every design, is ``benchmarks/cross_gains.py``)."""
    reached: dict[float, bool] = {}
    for r in tables["tradeoff"]:
        ok = not str(r.get("verdict", "")).startswith((REACH_PROBLEM, "unstable",
                                                         "not computed"))
        reached[float(r["radius [m]"])] = reached.get(float(r["radius [m]"]), False) or ok
    for name in ("table2", "table3", "table4", "tradeoff"):
        for row in tables[name]:
            radius = float(row.get("radius [m]", nominal))
            if str(row.get("verdict", "")).startswith(REACH_PROBLEM) and \
                    not reached.get(radius, True):
                row["verdict"] = f"{row['verdict']}; {NONE_REACHES}"


def _table3(run: _PaperJobs) -> list[dict[str, Any]]:
    """Table III: LTI (as K0 with K1 = 0), interpolated and optimised LPV PID, nominal r."""
    t3: list[dict[str, Any]] = []
    if not run.study["studies"]["table3"]["enabled"]:
        return t3
    for role, label in _CONTROLLERS:
        for j in run.find(role, run.nominal):
            if role == "lti_sweep":
                row = run.row_of(j, _LTI, {"controller": label})
                if row.get("KP [N/m]") is not None:  # an LTI PID is K0 with K1 = 0
                    row = {"controller": label,
                           **{n: (row[_LTI[i // 2][0]] if i % 2 == 0 else 0.0)
                              for n, i in _LPV},
                           **_metrics(j["result"], job_metrics(j), run.study, j["role"])}
                t3.append(row)
            else:
                t3.append(run.row_of(j, _LPV, {"controller": label}))
    return t3


def _tradeoff(run: _PaperJobs) -> list[dict[str, Any]]:
    """Radius × controller rows: beam mass ρπr²L, first-mode range over l, shared columns."""
    trade = []
    label = dict(_CONTROLLERS)
    beam = run.study["plant"]["beam"]
    for role, _ in _CONTROLLERS:
        for j in run.find(role):
            r = float(j["radius"])  # r * r, not r ** 2: overflows to inf, never raises
            row = {"radius [m]": j["radius"], "controller": label[role],
                   "beam mass [kg]": beam["density"] * math.pi * (r * r)
                   * beam["total_length"]}
            model = run.results["models"].get(f"r{j['radius']:.6g}")
            if model is not None:
                f1 = model["reduced_hz"][:, 1]  # column 0 is the rigid-body mode
                row["first mode min [Hz]"] = float(f1.min())
                row["first mode max [Hz]"] = float(f1.max())
            if j.get("done"):
                row.update({k: v for k, v in _metrics(j["result"], job_metrics(j),
                                                      run.study, j["role"]).items()
                            if k != "message"})
            else:
                row.update({**_MISSING, "verdict": "not computed", "status": "missing"})
            trade.append(row)
    return sorted(trade, key=lambda r: (r["radius [m]"], r["controller"]))


_TITLES = {
    "table1": "Table I — LTI PID optimised on a step at fixed lengths (nominal radius)",
    "table2": "Table II — LTI PID optimised on the pulse train with varying length",
    "table3": "Table III — nominal radius: LTI vs interpolated vs optimised LPV PID",
    "table4": "Table IV — optimised LPV PID per radius",
    "tradeoff": "Trade-off — radius × controller on the varying-length trajectory",
    "conclusions": "The paper's conclusions (Sec. IV–V), checked on this run",
    "design_space": "Design space — every radius × controller × trajectory (worst case over "
                    "the plant variations)",
    "pareto": "Design space — Pareto fronts (non-dominated designs) per trajectory",
    "robustness": "Design space — each design on each plant variation (evaluated, not "
                  "re-tuned)",
    "failures": "Jobs that did not succeed",
}


def format_cell(v: Any, column: str = "") -> str:
    """One table value as cell text (NaN in a settle ``column``: never settles)."""
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if math.isnan(v) and column in SETTLE_COLUMNS:
            return "never settles"
        if not math.isfinite(v):
            return "inf"
        if v == 0:
            return "0"  # -0.0 too (a feasible design's largest constraint, max(0, -x))
        return f"{v:.4g}" if abs(v) < 1e4 else f"{v:.4e}"
    return str(v)


def csv_column(header: str) -> str:
    """The CSV (and DataFrame) name of a table column: lower-case words joined by ``_``,
    then the unit from ``[...]`` (``/`` as ``per``).

    Examples
    --------
    >>> [csv_column(h) for h in ("radius [m]", "KI [N/(m s)]", "first mode min [Hz]",
    ...                          "TV2<=2", "saturated [%]")]
    ['radius_m', 'ki_N_per_m_s', 'first_mode_min_hz', 'tv2_le_2', 'saturated_pct']
    >>> csv_column(MEETS)
    'meets'
    """
    import re

    name, _, unit = header.partition("[")
    name = name.strip().lower().replace("<=", " le ").replace(">=", " ge ")
    out = re.sub(r"[^0-9a-z]+", "_", name).strip("_")
    unit = unit.rstrip("]").strip()
    if unit:
        unit = {"Hz": "hz", "%": "pct"}.get(unit, unit)
        unit = unit.replace("^", "").replace("/", " per ").replace("(", " ").replace(")", " ")
        out += "_" + re.sub(r"[^0-9A-Za-z]+", "_", unit).strip("_")
    return out


def _csv_value(v: Any) -> Any:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "True" if v else "False"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("inf" if v > 0 else "-inf" if v < 0 else "")
    return v


def render_csv(rows: list[dict[str, Any]]) -> str:
    """One table as CSV: a header of :func:`csv_column` names, one line per row.

    Numbers are written in full precision (``repr``), a missing value as an empty
    field (NaN in pandas), ±∞ as ``inf``; ``pandas.read_csv`` reads every file in one
    line with a numeric dtype for every numeric column.
    """
    cols = list(dict.fromkeys(k for r in rows for k in r))
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([csv_column(c) for c in cols])
    for r in rows:
        w.writerow([_csv_value(r.get(c)) for c in cols])
    return buf.getvalue()


def table_files(tables: dict[str, list[dict[str, Any]]]) -> dict[str, str]:
    """``{"<table>.csv": text}`` for every non-empty table (one CSV per table)."""
    return {f"{name}.csv": render_csv(rows) for name, rows in tables.items() if rows}


def render(tables: dict[str, list[dict[str, Any]]], fmt: str = "markdown") -> str:
    """Tables as markdown (one section each) or CSV (one block per table, each preceded
    by a ``# <table>`` line and separated by a blank line; the run folder holds one
    loadable file per table, :func:`table_files`)."""
    if fmt == "csv":
        return "\n".join(f"# {name}\n{render_csv(rows)}" for name, rows in tables.items()
                         if rows)
    out = []
    for name, rows in tables.items():
        if not rows:
            continue
        cols = [c for c in dict.fromkeys(k for r in rows for k in r) if c != "message"]
        out.append(f"### {_TITLES[name]}\n")
        out.append("| " + " | ".join(cols) + " |")
        out.append("|" + "|".join("---" for _ in cols) + "|")
        for r in rows:
            out.append("| " + " | ".join(format_cell(r.get(c), c) for c in cols) + " |")
        out.append("")
    return "\n".join(out)


# --------------------------------------------------------------------------- model fit
_TITLES["fit"] = ("Model fit — basis f(l) of the LPV laws per radius, off-grid natural-frequency "
                  "error (worst pole/zero, a_g and a_m, at the grid midpoints)")


def fit_table(results: dict[str, Any]) -> list[dict[str, Any]]:
    """The ``fit`` table: per radius, the requested and chosen basis and the off-grid
    natural-frequency error (%) of the chosen one and of every candidate tried.

    Reads ``results["models"][*]["basis"]`` (the fit stage's basis summary); a run made
    before that was stored gets its basis from the LPV payload and its error from the
    fit quality, without candidates.
    """
    rows = []
    for entry in sorted(results["models"].values(), key=lambda m: float(m["radius"])):
        sel = entry.get("basis")
        if sel is None:
            b = entry["lpv"]["ag"]["basis"]
            label = "l" if str(b["name"]) == "l" else f"l^{float(b['exponent']):g}"
            err = max(float(q["offgrid_freq_rel_err"]) for q in entry["quality"].values())
            sel = {"requested": "?", "label": label, "degree": int(b["degree"]),
                   "offgrid_freq_rel_err": err, "candidates": []}
        row: dict[str, Any] = {"radius [m]": float(entry["radius"]),
                               "basis (study)": str(sel["requested"]),
                               "chosen f(l)": str(sel["label"]), "degree": int(sel["degree"]),
                               "off-grid freq. error [%]": 100 * float(
                                   sel["offgrid_freq_rel_err"])}
        if len(sel["candidates"]) > 1:
            for c in sel["candidates"]:
                row[f"f={c['label']} [%]"] = 100 * float(c["offgrid_freq_rel_err"])
        rows.append(row)
    return rows
