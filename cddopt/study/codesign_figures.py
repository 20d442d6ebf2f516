"""The co-design's figures: the front (2-D, or every pair of objectives), the
sequential designs on the same axes, the hypervolume against generation, and the
response of a chosen front design (the knee: nearest to the ideal point in objectives
divided by the reference point).  Matplotlib (Agg), written by
:func:`cddopt.study.figures.save_figures` as the run's other figures are.
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from cddopt.codesign import OBJECTIVES
from cddopt.study.figures import StudyFigure, save_figures

__all__ = ["front_figure", "hypervolume_figure", "knee", "response_figure", "write_figures"]

_MARK = {"lti": ("o", "C0"), "lpv": ("s", "C1")}


def _pairs(objectives: list[str]) -> list[tuple[int, int]]:
    return list(itertools.combinations(range(len(objectives)), 2))


def front_figure(run, tables: dict[str, list]) -> StudyFigure:
    """Every front (one marker per controller) and the sequential designs (crosses:
    meeting the verdict; grey: not), on every pair of objectives."""
    objs = run.objectives
    pairs = _pairs(objs)
    n = len(pairs)
    cols = min(n, 3)
    rows = int(np.ceil(n / cols))
    fig = Figure(figsize=(4.2 * cols, 3.6 * rows), layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    for ax, (i, j) in zip(axes, pairs, strict=False):
        for kind, front in run.fronts.items():
            m, c = _MARK[kind]
            ax.plot(front.F[:, i], front.F[:, j], m, color=c, ms=5, ls="none",
                    label=f"{kind.upper()} front", gid=f"front_{kind}_{i}_{j}")
        for ok, colour, label in ((True, "k", "sequential (meets)"),
                                  (False, "0.6", "sequential (fails)")):
            pts = np.array([d["F"] for d in run.sequential if d["feasible"] == ok])
            if pts.size and np.all(np.isfinite(pts[:, [i, j]])):
                ax.plot(pts[:, i], pts[:, j], "x", color=colour, ms=8, ls="none",
                        label=label, gid=f"sequential_{ok}_{i}_{j}")
        ax.set_xlabel(OBJECTIVES[objs[i]].column)
        ax.set_ylabel(OBJECTIVES[objs[j]].column)
        ax.grid(True, alpha=0.3)
    for ax in axes[n:]:
        ax.set_visible(False)
    axes[0].legend(fontsize=7)
    return StudyFigure("codesign_front", "summary", "Co-design fronts and the sequential "
                       "designs", "Feasible non-dominated designs of each controller; "
                       "crosses: the sequential designs (catalogue × LM) evaluated alike.",
                       fig)


def hypervolume_figure(run) -> StudyFigure:
    fig = Figure(figsize=(5.0, 3.4), layout="constrained")
    ax = fig.subplots()
    for kind, front in run.fronts.items():
        gen = [h["generation"] for h in front.history]
        ax.plot(gen, [h["hypervolume"] for h in front.history], marker=_MARK[kind][0],
                color=_MARK[kind][1], label=kind.upper(), gid=f"hv_{kind}")
    ax.set_xlabel("generation")
    ax.set_ylabel("hypervolume [-] (objectives / reference point)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    return StudyFigure("codesign_hypervolume", "summary", "Hypervolume against generation",
                       "Of the feasible front, objectives divided by the reference point.",
                       fig)


def knee(run) -> tuple[str, int] | None:
    """(controller, row) of the front design nearest the ideal point (objectives over
    the reference point), over every front."""
    best, where = np.inf, None
    ref = run.ref if run.ref is not None else 1.0
    for kind, front in run.fronts.items():
        if len(front.F):
            d = np.linalg.norm(front.F / ref, axis=1)  # inf for a design never settling
            k = int(np.argmin(d))
            if d[k] < best:
                best, where = d[k], (kind, k)
    return where


def response_figure(d: dict[str, Any]) -> StudyFigure:
    """Reference, gripper and motor force of a re-simulated front design
    (:func:`cddopt.study.codesign_show.reproduce_front_design`)."""
    res = d["result"]
    fig = Figure(figsize=(6.0, 4.6), layout="constrained")
    a, b = fig.subplots(2, 1, sharex=True)
    a.plot(res.t, res.r, "k--", lw=1, label="reference", gid="r")
    a.plot(res.t, res.x_g, color="C0", lw=1, label="gripper x_g", gid="x_g")
    a.set_ylabel("position [m]")
    a.legend(fontsize=7)
    b.plot(res.t, res.F_m, color="C3", lw=0.8, gid="F_m")
    b.set_ylabel("motor force [N]")
    b.set_xlabel("time [s]")
    for ax in (a, b):
        ax.grid(True, alpha=0.3)
    name = d["design"].replace("/", "_")
    return StudyFigure(f"codesign_{name}_response", "responses",
                       f"Response of front design {d['design']}",
                       f"{d['controller'].upper()} PID, r = {d['radius'] * 1e3:g} mm.", fig)


def write_figures(folder: Path, run, tables: dict[str, list],
                  chosen: dict[str, Any] | None = None) -> list[Path]:
    """The front and hypervolume figures, and the response of ``chosen`` (a front design
    re-simulated by :func:`cddopt.study.codesign_show.reproduce_front_design`, e.g. the
    :func:`knee`), as PNG into ``folder``."""
    figs = [front_figure(run, tables), hypervolume_figure(run)]
    if chosen is not None:
        figs.append(response_figure(chosen))
    return save_figures(figs, folder, ("png",))
