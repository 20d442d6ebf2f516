"""Re-simulate one front design of a co-design run (``cddopt show RUN pareto/K``).

The design's radius, gains and motor force come from the run's ``pareto`` table
(results.h5 ``/codesign``); its model from the stage cache (the fit stage of that
radius, the entry ``cddopt run`` built) or, without the cache, FE → CB → fit again
(:func:`cddopt.study.physics.fit_radius`: deterministic, the same model bit for bit);
its simulator from :func:`cddopt.study.physics.build_simulator` with the study's
settings (the design's force limit applied), and its objectives from
:func:`cddopt.codesign.design_values`, the function the run used.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from cddopt.codesign import OBJECTIVES, design_values

__all__ = ["reproduce_front_design"]


def _row(run_dir: Path, design: str) -> tuple[dict[str, Any], dict[str, Any]]:
    from cddopt.study.codesign_files import read_codesign

    cd = read_codesign(run_dir)
    if cd is None or not cd["tables"].get("pareto"):
        raise ValueError(f"{run_dir} holds no co-design front (run a study with a "
                         "`codesign` section)")
    rows = cd["tables"]["pareto"]
    match = [r for r in rows if r["design"] == design]
    if not match:
        raise ValueError(f"design {design!r} is not on the front of this run: give "
                         f"pareto/K with K in 0…{len(rows) - 1}")
    return match[0], cd


def _gains(row: dict[str, Any]) -> np.ndarray:
    from cddopt.study.codesign_files import LTI_GAIN_COLUMNS
    from cddopt.study.rows import _LPV

    names = LTI_GAIN_COLUMNS if row["controller"] == "lti" else _LPV
    return np.array([row[n] for n, _ in names], float)


def _lpv(study, radius: float):
    from cddopt.study.reproduce import variant_lpv

    return variant_lpv(study, radius, Path(study.output.cache))


def reproduce_front_design(run_dir: Path, design: str, results: dict[str, Any],
                           cache: Path | None = None) -> dict[str, Any]:
    """Re-simulate front design ``design`` (``pareto/K``) of the run in ``run_dir``.

    Returns the re-simulated values, the table's objectives and the largest relative
    difference between them, the simulator and its result (for figures).
    """
    from cddopt.study.physics import build_simulator
    from cddopt.study.reproduce import variant_lpv
    from cddopt.study.results import study_of_results

    row, cd = _row(run_dir, design)
    study = study_of_results(results)
    radius = float(row["radius [m]"])
    force = row["force limit [N]"]
    force = None if force is None or (isinstance(force, float) and math.isnan(force)) \
        else float(force)
    if force != study.controller.force_limit:
        study = study.model_copy(update={"controller": study.controller.model_copy(
            update={"force_limit": force})})
    lpv = variant_lpv(study, radius, cache if cache is not None else Path(study.output.cache))
    g = _gains(row)
    sim = build_simulator(study, lpv, row["controller"], study.codesign.trajectory, None)
    res = sim.run(g)
    from cddopt.study.physics import beam_params

    values = design_values(res, g, row["controller"], radius, beam_params(study),
                           study.verdict.settle_band)
    robust = bool(study.codesign.robust)
    table, again, worst = {}, {}, 0.0
    for o in cd["objectives"]:
        col = ("worst " if robust else "") + OBJECTIVES[o].column
        table[o] = float(row[col])
        again[o] = float(values[o])
        if not robust:
            worst = max(worst, abs(again[o] - table[o]) / max(abs(table[o]), 1e-300))
    return {"design": design, "controller": row["controller"], "radius": radius,
            "force_limit": force, "gains": g.tolist(), "objectives": again,
            "table_objectives": table, "max_rel_diff": worst if not robust else math.nan,
            "verdict": row["verdict"], "values": values, "sim": sim, "result": res,
            "study": study}


def show_front_design(run_dir: Path, design: str, results: dict[str, Any], as_json: bool,
                      plot: Path | None) -> None:
    """``cddopt show RUN pareto/K``: the design's objectives again and the table's."""
    from cddopt.cli_app import emit_json
    from cddopt.jsonsafe import finite_or_none

    d = reproduce_front_design(run_dir, design, results)
    out = {k: d[k] for k in ("design", "controller", "radius", "force_limit", "gains",
                             "objectives", "table_objectives", "max_rel_diff", "verdict")}
    if plot is not None:
        from cddopt.study.codesign_figures import response_figure
        from cddopt.study.figures import save_figures

        out["figures"] = [str(p) for p in save_figures(
            {f"{design.replace('/', '_')}_response": response_figure(d)}, plot, ("png",))]
    if as_json:
        emit_json(finite_or_none(out))
        return
    print(f"design {design} of {run_dir}: {d['controller']} PID, r = {d['radius'] * 1e3:g} "
          f"mm, force limit {d['force_limit']} N")
    print("gains " + ", ".join(f"{v:.6g}" for v in d["gains"]))
    print(f"verdict (table): {d['verdict']}")
    for o, v in d["objectives"].items():
        ob = OBJECTIVES[o]
        print(f"{ob.label} {v:.10g} {ob.unit}   (table {d['table_objectives'][o]:.10g})")
    print(f"largest relative difference to the table: {d['max_rel_diff']:.3g}")
    for p in out.get("figures", []):
        print(p)
