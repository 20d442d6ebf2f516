"""Load a finished run in Python: every table as a pandas DataFrame, every design's
gains, metrics and time response as arrays.  (``cddopt.load_run`` is this module's
:func:`load_run`; pandas is needed here only — ``pip install 'cddopt[api]'``.)

Examples
--------
>>> import cddopt
>>> run = cddopt.load_run("results/smoke")                      # doctest: +SKIP
>>> run.tables["tradeoff"][["radius_m", "controller", "tv1", "tv2"]]  # doctest: +SKIP
>>> d = run.design("r0.012/lti_sweep")                           # doctest: +SKIP
>>> d.gains                                  # {'KP': ..., 'KI': ..., 'KD': ...} SI units
>>> d.response["t"], d.response["x_g"]       # s, m                # doctest: +SKIP
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["Design", "Run", "load_run"]


def _pandas():
    try:
        import pandas as pd
    except ImportError as exc:  # pragma: no cover - an optional dependency
        raise ImportError("cddopt.load_run needs pandas: pip install 'cddopt[api]'") from exc
    return pd


@dataclass(frozen=True)
class Design:
    """One design of a run.

    Attributes
    ----------
    job_id : str
        E.g. ``"r0.012/lti_sweep"`` or ``"ds/r0.016/pulses/lpv_opt"``.
    role, controller, trajectory : str
        The job's role (``lti_fixed``, ``lti_sweep``, ``lpv_interp``, ``lpv_opt``,
        ``robust``), the controller kind (``lti``/``lpv``) and the trajectory name.
    radius : float
        Beam radius, m.
    fixed_length : float or None
        Free length l, m, for a fixed-length design; None when l varies.
    gains : dict of str to float
        Named gains in SI units (``KP`` N/m, ``KI`` N/(m s), ``KD`` N s/m; the LPV
        ``K1`` terms per metre of free length more).
    tv1, tv2 : float
        Total variations of encoder and gripper over that of the reference (∞ when
        unstable).
    stable, success : bool
        The closed loop is stable; the optimiser converged.
    metrics : dict of str to float
        Time-domain metrics of the final design (empty when unstable).
    response : dict of str to ndarray
        ``t`` (s), ``r``, ``l``, ``x_m``, ``x_c``, ``x_g``, ``encoder`` (m), ``F_m`` (N);
        empty for a robustness evaluation (no response is stored).
    tuning : dict
        Every field of the tuning result (status, message, evaluations, cost, ...).
    """

    job_id: str
    role: str
    controller: str
    trajectory: str
    radius: float
    fixed_length: float | None
    gains: dict[str, float]
    tv1: float
    tv2: float
    stable: bool
    success: bool
    metrics: dict[str, float] = field(default_factory=dict)
    response: dict[str, np.ndarray] = field(default_factory=dict)
    tuning: dict[str, Any] = field(default_factory=dict)

    def response_frame(self):
        """The time response as a DataFrame indexed by ``t`` (s)."""
        pd = _pandas()
        cols = {k: v for k, v in self.response.items() if isinstance(v, np.ndarray)
                and v.shape == self.response["t"].shape and k != "t"}
        return pd.DataFrame(cols, index=pd.Index(self.response["t"], name="t"))


@dataclass(frozen=True)
class Run:
    """A finished run (see :func:`load_run`).

    Attributes
    ----------
    path : Path
        The run folder.
    study_text : str
        The study file as it was run.
    study : dict
        The normalised study (every key, SI units).
    tables : dict of str to pandas.DataFrame
        ``table1`` … ``table4``, ``tradeoff``, ``design_space``, ``pareto``,
        ``robustness``, ``failures`` — those the run has; the columns are the CSV
        names (:func:`cddopt.study.report.csv_column`, e.g. ``radius_m``, ``kp_N_per_m``).
    results : dict
        The raw results tree (:func:`cddopt.study.results.read_results`).
    """

    path: Path
    study_text: str
    study: dict[str, Any]
    tables: Mapping[str, Any]
    results: dict[str, Any]

    @property
    def design_ids(self) -> list[str]:
        """Every design's job id, in the order of the results file."""
        return [j["job_id"] for j in self.results["jobs"].values()]

    def design(self, job_id: str) -> Design:
        """One design by job id (``KeyError`` naming the ids there are otherwise)."""
        j = self.results["jobs"].get(job_id.replace("/", "__"))
        if j is None:
            raise KeyError(f"no design {job_id!r} in {self.path}; there are: "
                           + ", ".join(self.design_ids))
        return design_of(j)


def design_of(j: dict[str, Any]) -> Design:
    """A :class:`Design` from one job entry of the results tree."""
    from cddopt.controllers import GAIN_NAMES
    from cddopt.study.rows import job_metrics

    res = j.get("result") or {}
    gains = np.asarray(res.get("gains", []), float)
    names = GAIN_NAMES.get(j["controller"], ())
    fl = float(j["fixed_length"])
    return Design(
        job_id=j["job_id"], role=j["role"], controller=j["controller"],
        trajectory=j["trajectory"], radius=float(j["radius"]),
        fixed_length=None if fl < 0 else fl,
        gains={n: float(v) for n, v in zip(names, gains, strict=False)},
        tv1=float(res.get("tv1", math.nan)), tv2=float(res.get("tv2", math.nan)),
        stable=bool(res.get("stable", False)), success=bool(res.get("success", False)),
        metrics=dict(job_metrics(j) or {}),
        response={k: v for k, v in (j.get("response") or {}).items()
                  if isinstance(v, np.ndarray)},
        tuning=dict(res))


def load_run(path: str | Path) -> Run:
    """Load a run folder (``results.h5``, or its shard files merged).

    Parameters
    ----------
    path : str or Path
        The run folder (``cddopt run``'s ``--out``), or its ``results.h5``.

    Returns
    -------
    Run
        Tables as DataFrames (``run.tables["table2"]``) and designs
        (``run.design("r0.012/lti_sweep").response["x_g"]``).

    Raises
    ------
    FileNotFoundError
        No results in the folder.
    cddopt.study.results.OldLayoutError
        A results file of an older layout (rerun the study).
    cddopt.study.results.ResultsFileError
        A results file that is not what cddopt writes (truncated, or tampered with: a
        link, storage outside the file, a declared size beyond the file's, a value of
        the wrong kind); the message names the dataset.  Nothing outside the run folder
        is ever read.

    Examples
    --------
    >>> run = load_run("results/smoke")                          # doctest: +SKIP
    >>> run.tables["table2"].loc[:, ["radius_m", "kp_N_per_m", "tv2"]]  # doctest: +SKIP
    """
    from cddopt.study.report import build_tables, csv_column
    from cddopt.study.results import read_results

    pd = _pandas()
    p = Path(path)
    if p.is_file():
        p = p.parent
    results = read_results(p)
    tables = build_tables(results)
    frames = {}
    for name, rows in tables.items():
        cols = list(dict.fromkeys(k for r in rows for k in r))
        frames[name] = pd.DataFrame(
            [[r.get(c) for c in cols] for r in rows], columns=[csv_column(c) for c in cols])
    from cddopt.study.codesign_files import read_codesign  # the co-design tables, if any

    for name, rows in ((read_codesign(p) or {}).get("tables") or {}).items():
        frames[f"codesign_{name}"] = pd.DataFrame(rows)
    meta = results["meta"]
    return Run(path=p, study_text=meta["study_file"], study=json.loads(meta["study_json"]),
               tables=frames, results=results)
