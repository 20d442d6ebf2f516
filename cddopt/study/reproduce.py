"""Re-simulate one design of a finished run exactly (``cddopt show``).

The design's plant, trajectory, controller options and gains all come from the run:
the normalised study stored in ``results.h5`` (with the design's plant variation
applied for a robustness evaluation), the fitted LPV model stored with the radius
(a varied plant: the stage cache, else refitted — FE → CB → fit is deterministic),
and the simulator built by :func:`cddopt.study.physics.build_simulator`, the same
adapter the tuning used, so that every controller option of the study is followed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cddopt.errors import closest_names
from cddopt.study.schema import Study, varied_study

__all__ = ["Reproduced", "find_job", "reproduce_design", "variant_lpv"]


@dataclass(frozen=True)
class Reproduced:
    """One design re-simulated: what was run and what came out.

    ``result`` is the :class:`~cddopt.simulate.SimResult`; ``frozen`` the frozen-loop
    metrics (constant length only, else None); ``table_tv1``/``table_tv2`` the values
    stored in the run (∞ when the stored design is unstable).
    """

    study: Study
    job_id: str
    role: str
    radius: float
    controller: str
    trajectory: str
    fixed_length: float | None
    variant: str
    gains: dict[str, float]
    gain_vector: np.ndarray
    sim: Any
    result: Any
    frozen: Any
    table_tv1: float
    table_tv2: float
    stored: dict[str, Any]


def find_job(results: dict[str, Any], job_id: str) -> dict[str, Any]:
    """The job entry of ``job_id`` (``/`` or ``__`` separated); a clear error otherwise."""
    jobs = results["jobs"]
    j = jobs.get(job_id.replace("/", "__"))
    if j is None:
        ids = [v["job_id"] for v in jobs.values()]
        close = closest_names(job_id, ids, n=3, cutoff=0.5)
        hint = f"; did you mean {', '.join(close)}?" if close else \
            f"; the run has {len(ids)} designs, e.g. {', '.join(ids[:4])}"
        raise ValueError(f"design {job_id!r} is not in this run{hint}")
    if not j.get("done"):
        raise ValueError(f"design {job_id!r} was not computed in this run (missing or "
                         "failed); see the failures table")
    return j


def variant_lpv(study: Study, radius: float, cache: Path | None):
    """The LPV model of ``study`` (a variant's or the nominal) at ``radius``: the stage
    cache's fit when ``cache`` holds it, else fitted afresh."""
    from cddopt.study.physics import fit_radius
    from cddopt.study.pipeline import model_stage_keys
    from cddopt.study.serialize import lpv_from_payload

    if cache is not None and Path(cache).is_dir():
        from cddopt.study.cache import StageCache

        fit = StageCache(Path(cache)).get("fit", model_stage_keys(study, radius)["fit"])
        if fit is not None:
            return lpv_from_payload(fit["lpv"])
    return fit_radius(study, radius)


def reproduce_design(results: dict[str, Any], job_id: str,
                     cache: Path | None = None) -> Reproduced:
    """Re-simulate design ``job_id`` of ``results`` (:func:`~cddopt.study.results.read_results`).

    Parameters
    ----------
    results : dict
        The run's results tree.
    job_id : str
        The design's job id.
    cache : Path, optional
        Stage cache to read a varied plant's fit from (default: the study's
        ``output.cache``, if it exists); never written.

    Raises
    ------
    ValueError
        No such design in the run, or it was not computed.
    """
    from cddopt.controllers import GAIN_NAMES
    from cddopt.study.physics import build_simulator
    from cddopt.study.serialize import lpv_from_payload

    j = find_job(results, job_id)
    from cddopt.study.results import study_of_results

    study = study_of_results(results)
    radius = float(j["radius"])
    variant = str(j.get("variant") or "")
    if variant:
        ds = study.design_space
        var = next(v for v in ds.variations if v.name == variant)  # type: ignore[union-attr]
        study = varied_study(study, var)
        lpv = variant_lpv(study, radius,
                           cache if cache is not None else Path(study.output.cache))
    else:
        lpv = lpv_from_payload(results["models"][f"r{radius:.6g}"]["lpv"])
    fl = float(j["fixed_length"])
    fixed = None if fl < 0 else fl
    res = j["result"]
    g = np.asarray(res["gains"], float)
    sim = build_simulator(study, lpv, j["controller"], j["trajectory"], fixed)
    out = sim.run(g)
    frozen = sim.frozen_metrics(g)
    names = GAIN_NAMES[j["controller"]]
    return Reproduced(study=study, job_id=j["job_id"], role=j["role"], radius=radius,
                      controller=j["controller"], trajectory=j["trajectory"],
                      fixed_length=fixed, variant=variant,
                      gains={n: float(v) for n, v in zip(names, g, strict=True)},
                      gain_vector=g, sim=sim, result=out, frozen=frozen,
                      table_tv1=float(res["tv1"]) if math.isfinite(float(res["tv1"]))
                      else math.inf,
                      table_tv2=float(res["tv2"]) if math.isfinite(float(res["tv2"]))
                      else math.inf, stored=j)
