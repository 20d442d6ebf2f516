"""The pieces every figure module shares: the palette, the figure record, the models of
one radius, a new constrained-layout figure and the tuned jobs of a role.

Kept apart from :mod:`cddopt.study.figures` so that the drive-loop figures
(:mod:`cddopt.study.loop_figures`), which the figure list of a run includes, need not
import it back (tests/test_import_cycles.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import Locator

from cddopt.chain import BeamLPV
from cddopt.reduction import CBModel

__all__ = ["PALETTE", "RadiusModels", "StudyFigure", "freeze_layout"]

#: Colours (colour-blind safe, Okabe–Ito) used in a fixed order.
PALETTE = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#F0E442",
           "#000000")


@dataclass(frozen=True)
class StudyFigure:
    """One figure of a run: ``name`` (file stem), ``section`` of the HTML page, text."""

    name: str
    section: str  # "summary" | "design" | "models" | "responses" | "gains"
    title: str
    caption: str
    figure: Figure

    def lines(self) -> dict[str, Line2D]:
        """Every data line of the figure by its ``gid``."""
        return {ln.get_gid(): ln for ax in self.figure.axes for ln in ax.get_lines()
                if ln.get_gid()}


@dataclass(frozen=True)
class RadiusModels:
    """What the model figures of one radius need.

    Attributes
    ----------
    radius : float
        m.
    lpv : BeamLPV
        The fitted LPV pair the designs were tuned with.
    lengths : tuple of float
        Shortest, middle and longest grid length, m.
    reduced : tuple of CBModel
        Reduced models at ``lengths``.
    lpv_source : str
        Where ``lpv`` came from: ``"results"``, ``"cache"`` or ``"refitted"``.
    """

    radius: float
    lpv: BeamLPV
    lengths: tuple[float, float, float]
    reduced: tuple[CBModel, ...]
    lpv_source: str


def _rkey(r: float) -> str:
    return f"r{r:.6g}"


def _new(w: float, h: float, nrows: int = 1, ncols: int = 1, **kw):
    fig = Figure(figsize=(w, h), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False, **kw)
    return fig, axes



#: Minor ticks of a log axis at 2× and 5× each decade (matplotlib's default, every
#: integer multiple, is eight unlabelled ticks a decade: on the loop figures' five-decade
#: axes they were half of the rendering time; 2 and 5 still read a frequency off).
LOG_MINOR_SUBS = (2.0, 5.0)


class InViewLocator(Locator):
    """The ticks of another locator that lie in the axis' view (a tolerance of 1e-9 of
    its span, in the scale's coordinates, looser than the one matplotlib draws with).

    matplotlib's locators return a tick or a decade beyond each end of the view, and the
    axis makes, positions and labels a tick object for every one at every layout pass
    and draw, only to drop them before drawing: a quarter of a figure's ticks.  The
    ticks drawn are the same; limits and scaling still come from the wrapped locator.
    """

    def __init__(self, base: Locator) -> None:
        self.base = base

    def set_axis(self, axis) -> None:
        super().set_axis(axis)
        self.base.set_axis(axis)

    def __call__(self):
        locs = np.asarray(self.base(), float)
        if locs.size == 0:
            return locs
        tr = self.axis.get_transform()
        lo, hi = sorted(tr.transform(np.asarray(self.axis.get_view_interval(), float)))
        tol = 1e-9 * (hi - lo)
        with np.errstate(invalid="ignore", divide="ignore"):
            t = tr.transform(locs)
        return locs[(t >= lo - tol) & (t <= hi + tol)]

    def tick_values(self, vmin, vmax):
        return self.base.tick_values(vmin, vmax)

    def nonsingular(self, v0, v1):
        return self.base.nonsingular(v0, v1)

    def view_limits(self, vmin, vmax):
        return self.base.view_limits(vmin, vmax)


def lean_log_ticks(fig: Figure) -> None:
    """Minor ticks of every log axis of ``fig`` at :data:`LOG_MINOR_SUBS`, and every
    locator in an :class:`InViewLocator` (call when its scales are set:
    ``set_xscale`` resets the locators)."""
    from matplotlib.ticker import LogLocator, NullFormatter, NullLocator

    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            if axis.get_scale() == "log":
                axis.set_minor_locator(LogLocator(subs=LOG_MINOR_SUBS))
                axis.set_minor_formatter(NullFormatter())
            for get, put in ((axis.get_major_locator, axis.set_major_locator),
                             (axis.get_minor_locator, axis.set_minor_locator)):
                loc = get()
                if not isinstance(loc, InViewLocator | NullLocator):
                    put(InViewLocator(loc))


def freeze_layout(fig: Figure) -> None:
    """Lay ``fig`` out once with its layout engine and drop the engine (every later save
    draws the same picture, once).

    With any engine set, even matplotlib's placeholder ``"none"``, each ``savefig``
    first draws the whole figure without rendering, to run the engine, and then draws
    it again for real: the first draw was ~40 % of a PNG.  The layout runs at the
    figure's dpi, which :data:`cddopt.study.figures.STYLE` sets to the PNG's, so the
    PNG is the one ``savefig`` would lay out itself (byte-identical).
    """
    engine = fig.get_layout_engine()
    if engine is not None:
        engine.execute(fig)
    fig.set_layout_engine(None)  # None, not "none": no engine, no layout draw


def _jobs(results, role: str, radius: float | None = None) -> list[dict[str, Any]]:
    out = [j for j in results["jobs"].values() if j["role"] == role
           and j.get("group", "paper") == "paper"
           and (radius is None or math.isclose(j["radius"], radius)) and j.get("done")
           and "response" in j]
    return sorted(out, key=lambda j: (j["radius"], j["fixed_length"]))
