"""The pieces every figure module shares: the palette, the figure record, the models of
one radius, a new figure (constrained layout, or fixed margins computed from the font
sizes, the widest tick label of a figure kind and its legend's labels, :func:`grid_margins`,
:func:`with_legend_right`, with its axis labels and titles pinned there), the text caches
every figure of a process shares (:func:`share_text_metrics`) and the tuned jobs of a
role.

Kept apart from :mod:`cddopt.study.figures` so that the drive-loop figures
(:mod:`cddopt.study.loop_figures`), which the figure list of a run includes, need not
import it back (tests/test_import_cycles.py).
"""

from __future__ import annotations

import copy
import functools
import math
import os
import weakref
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import Locator

from cddopt.chain import BeamLPV
from cddopt.reduction import CBModel

__all__ = ["PALETTE", "WIDEST_NEG_LOG_TICK", "Margins", "RadiusModels", "StudyFigure",
           "copied_ticks", "fixed_suptitle", "freeze_layout", "grid_margins", "legend_width",
           "refit", "share_text_metrics", "with_legend_right"]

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


def _new(w: float, h: float, nrows: int = 1, ncols: int = 1,
         margins: Margins | None = None, pin_titles: bool = True, **kw):
    """A figure of ``nrows`` × ``ncols`` axes: laid out by the constrained layout engine,
    or, with ``margins``, at those fixed margins with no layout engine at all, and the
    axis labels and titles where the margins put them (:func:`_pin_axis_text`;
    ``pin_titles=False``: titles that a y axis' offset text, ``1e5``, may lift)."""
    if margins is None:
        fig = Figure(figsize=(w, h), layout="constrained")
    else:
        fig = Figure(figsize=(w, h))
        kw["gridspec_kw"] = {**kw.get("gridspec_kw", {}),
                             **margins.subplot_params(w, h, nrows, ncols)}
    FigureCanvasAgg(fig)
    from matplotlib import rc_context

    with rc_context({"axes.titley": 1.0} if margins is not None and pin_titles else {}):
        axes = fig.subplots(nrows, ncols, squeeze=False, **kw)
    for ax in axes.ravel():
        copied_ticks(ax)
    if margins is not None:
        _pin_axis_text(fig, axes, margins)
    return fig, axes


def _pin_axis_text(fig: Figure, axes: np.ndarray, m: Margins) -> None:
    """Every axis label at the distance from its spine the margins reserve for it.

    matplotlib places an axis label at each draw beyond the tick labels it measures
    again for it, and a title above the y axis' offset text it lays out again for it
    (~15 % of a figure's draw); with fixed margins the places are known: the x label
    below the x tick labels (their height, :attr:`Margins.xlabel`), the y label beyond
    the widest y tick label the kind reserves (:attr:`Margins.ylabel`; beside the spine
    in a column without y tick labels), the title at the top edge (``axes.titley`` = 1,
    set when the axes are made)."""
    from matplotlib import rcParams

    pad = _pt("axes.labelpad")
    for ax in axes.ravel():
        box = ax.get_position()
        axw, axh = box.width * fig.get_figwidth(), box.height * fig.get_figheight()
        ax.xaxis.set_label_coords(0.5, -m.xlabel / axh)
        ticked = m.ylabels == "every" or ax.get_subplotspec().colspan.start == 0
        inner = pad + (_pt("ytick.major.size") if rcParams["ytick.direction"] != "in" else 0)
        ax.yaxis.set_label_coords(-(m.ylabel if ticked else inner) / axw, 0.5)


_TICK_PARTS = ("label1", "label2", "tick1line", "tick2line", "gridline")
#: The private :class:`matplotlib.axis.Axis` methods :func:`copied_ticks` wraps
#: (matplotlib is not pinned: an axis without them keeps its own).
_PATCHED = ("_get_tick", "_copy_tick_props", "_get_ticklabel_bboxes")


def _copied_artist(a):
    """A shallow copy of an artist with callbacks of its own (and its own font, a
    :class:`~matplotlib.text.Text`'s being changed in place by ``set_fontsize``)."""
    from matplotlib import cbook

    b = copy.copy(a)
    b._callbacks = cbook.CallbackRegistry(signals=["pchanged"])
    if hasattr(b, "_fontproperties"):
        b._fontproperties = b._fontproperties.copy()
    return b


def _copy_of_first_tick(axis, major: bool):
    """A new tick of ``axis``: a copy of its first one, if it has one, else matplotlib's."""
    ticks = axis.__dict__.get("majorTicks" if major else "minorTicks")
    if not ticks:  # (none yet, or the lazy list making its first one)
        return type(axis)._get_tick(axis, major)
    src = ticks[0]
    tick = _copied_artist(src)
    for name in _TICK_PARTS:
        setattr(tick, name, _copied_artist(getattr(src, name)))
    tick._copied_from = src
    return tick


def _copy_tick_props(axis, src, dest) -> None:
    """matplotlib's copy of the first tick's properties, unless ``dest`` is a copy of it."""
    if getattr(dest, "_copied_from", None) is not src:
        type(axis)._copy_tick_props(axis, src, dest)


class _OnDemand(Sequence):
    """A list computed at its first use (``make()`` of both lists, memoised by ``memo``)."""

    def __init__(self, memo, k: int) -> None:
        self._memo, self._k = memo, k

    def _items(self) -> list:
        return self._memo()[self._k]

    def __len__(self) -> int:
        return len(self._items())

    def __getitem__(self, i):
        return self._items()[i]

    def __iter__(self):
        return iter(self._items())


def _ticklabel_boxes_on_demand(axis, ticks, renderer):
    """matplotlib's boxes of the tick labels, measured only when one is used.

    An axis measures its tick labels at each draw to place its label and offset text;
    a y axis' offset text ignores them and a pinned label (:func:`_pin_axis_text`) does
    not move, so a y axis' boxes were measured for nothing (~5 % of a page's drawing)."""
    ticks = list(ticks)
    memo = functools.cache(lambda: type(axis)._get_ticklabel_bboxes(axis, ticks, renderer))
    return _OnDemand(memo, 0), _OnDemand(memo, 1)


def copied_ticks(ax) -> None:
    """Let the axes' two axes make each new tick as a copy of their first tick.

    An axis makes a tick object for every tick it draws (two lines, a grid line and two
    labels, each from the rcParams and then given the first tick's properties): ~1 ms a
    tick, 4 400 on the paper run's page, a quarter of its drawing.  A copy of the first
    tick (its artists copied shallowly: their positions and texts are set anew at each
    draw, their paths and markers replaced, never changed in place) is the same tick in
    ~1/20 of the time; the PNGs are byte-identical (tests/test_figure_render.py)."""
    import types

    for axis in (ax.xaxis, ax.yaxis):
        if not all(hasattr(type(axis), name) for name in _PATCHED):
            continue  # a matplotlib without these private hooks: its own ticks (same PNG)
        axis._get_tick = types.MethodType(_copy_of_first_tick, axis)
        axis._copy_tick_props = types.MethodType(_copy_tick_props, axis)
        axis._get_ticklabel_bboxes = types.MethodType(_ticklabel_boxes_on_demand, axis)


#: Tick labels a figure kind may have to fit, the widest of their kind in DejaVu Sans:
#: a log axis' decade with a two-digit negative exponent (or a negative decade), a phase
#: in degrees, a signed linear value of four significant digits with an offset-free axis.
WIDEST_LOG_TICK = "$\\mathdefault{10^{-10}}$"
WIDEST_NEG_LOG_TICK = "$\\mathdefault{-10^{10}}$"  # a symmetric-log axis below zero
WIDEST_DEG_TICK = "−1000"
WIDEST_LINEAR_TICK = "−0.0000"
WIDEST_TIME_TICK = "0.000"
#: Air around the outermost text of a fixed layout, points (the width of a thin stroke,
#: so that anti-aliasing never touches the figure's edge).
_EDGE_PT = 4.0


@dataclass(frozen=True)
class Margins:
    """Fixed margins of a figure kind, inches: around the grid of axes (``left`` …
    ``top``) and between its columns and rows (``wspace``, ``hspace``)."""

    left: float
    right: float
    bottom: float
    top: float
    wspace: float
    hspace: float
    #: From the bottom spine to the top of the x label, and from the left spine to the
    #: (rotated) y label's right side: tick, pad, tick labels and label pad, inches.
    xlabel: float = 0.0
    ylabel: float = 0.0
    #: Which columns have y tick labels (:func:`grid_margins`).
    ylabels: str = "every"

    def subplot_params(self, w: float, h: float, nrows: int, ncols: int) -> dict[str, float]:
        """The GridSpec parameters (fractions) of a ``w`` × ``h`` inch figure."""
        axw = (w - self.left - self.right - (ncols - 1) * self.wspace) / ncols
        axh = (h - self.top - self.bottom - (nrows - 1) * self.hspace) / nrows
        if axw <= 0 or axh <= 0:
            raise ValueError(f"margins {self} leave no room for {nrows}x{ncols} axes "
                             f"in a {w:g} x {h:g} in figure")
        return {"left": self.left / w, "right": 1.0 - self.right / w,
                "bottom": self.bottom / h, "top": 1.0 - self.top / h,
                "wspace": self.wspace / axw, "hspace": self.hspace / axh}


def text_inches(text: str, size_pt: float) -> tuple[float, float]:
    """Width and height (with descent) of one line of ``text`` at ``size_pt`` in the
    current font, inches (mathtext when it has a ``$``), as drawn at the figures' dpi
    (``figure.dpi``: the hinted glyphs of a 110 dpi PNG are ~10 % wider than at 72)."""
    from matplotlib import rcParams
    from matplotlib.font_manager import FontProperties

    return _text_inches(text, FontProperties(size=size_pt), float(rcParams["figure.dpi"]))


@functools.lru_cache(4096)
def _text_inches(text: str, prop, dpi: float) -> tuple[float, float]:
    """:func:`text_inches` by the font properties (the margins and the title wrapping of
    every figure measure the same tick labels and words: ~2.5 ms each, 570 a page)."""
    from matplotlib.backends.backend_agg import RendererAgg

    w, h, _ = RendererAgg(1, 1, dpi).get_text_width_height_descent(text, prop,
                                                                   ismath="$" in text)
    return w / dpi, h / dpi


def _pt(key: str) -> float:
    """An rcParam of a length or a font size, in inches."""
    from matplotlib import rcParams
    from matplotlib.font_manager import font_scalings

    v = rcParams[key]
    if isinstance(v, str):  # "medium", "large", ...
        v = font_scalings[v] * rcParams["font.size"]
    return float(v) / 72.0


def _line(key: str) -> float:
    """The height of one line of text at the font size of rcParam ``key``, inches."""
    return 1.2 * _pt(key)  # matplotlib's default line spacing


def grid_margins(*, yticks: tuple[str, ...], xtick: str = WIDEST_LOG_TICK, title_lines: int = 1,
                 titled_rows: str = "top", suptitle_lines: int = 1, legend_rows: int = 0,
                 shared_x: bool = True, ylabels: str = "every") -> Margins:
    """The margins of a grid of axes whose widest y tick label is one of ``yticks``, whose
    x tick labels are like ``xtick``, from the current font sizes (rcParams).

    ``title_lines``: lines of the axes' titles (``titled_rows``: "top" or "every" row);
    ``suptitle_lines``: lines of the figure's title; ``legend_rows``: rows of a figure
    legend at the bottom; ``shared_x``: only the bottom row has x tick labels and the x
    label; ``ylabels``: "every" column has y tick labels and a y label, "labels": every
    column a y label but only the first y tick labels (``sharey``), or "first".  Between
    rows there is room for the offset text (``1e4``) a linear axis writes above itself.
    """
    edge = _EDGE_PT / 72.0
    tick = max(_pt("ytick.major.size"), 0.0) + _pt("ytick.major.pad")
    yw = max(text_inches(t, _pt("ytick.labelsize") * 72.0)[0] for t in yticks)
    ylab = _line("axes.labelsize") + _pt("axes.labelpad")
    left = edge + ylab + yw + tick
    xw, xh = text_inches(xtick, _pt("xtick.labelsize") * 72.0)
    xh = max(xh, text_inches("lp", _pt("xtick.labelsize") * 72.0)[1])  # (a line's least)
    right = edge + 0.5 * xw  # the last x tick label is centred on the axes' edge
    xdrop = _pt("xtick.major.size") + _pt("xtick.major.pad") + xh + _pt("axes.labelpad")
    xlab = xdrop + _line("axes.labelsize")
    legend = 0.0 if not legend_rows else (
        (legend_rows * 1.5 + 1.3) * _line("legend.fontsize"))  # rows, border and pad
    bottom = edge + xlab + legend
    titles = title_lines * _line("axes.titlesize") + _pt("axes.titlepad")
    sup = suptitle_lines * _line("figure.titlesize")
    top = edge + sup + titles  # (the figure title at the top edge: fixed_suptitle)
    hspace = (0.0 if shared_x else xlab) + (titles if titled_rows == "every" else 0.0) \
        + _line("ytick.labelsize") + 2 * edge
    wspace = {"every": left - edge, "labels": ylab + edge, "first": 0.0}[ylabels] + right
    return Margins(*(float(v) for v in (left, right, bottom, top, wspace, hspace, xdrop,
                                        tick + yw + _pt("axes.labelpad"))), ylabels=ylabels)



def legend_width(labels, fontsize_pt: float) -> float:
    """The width of a one-column legend of ``labels`` at ``fontsize_pt`` with
    matplotlib's paddings (rcParams ``legend.*``, in font sizes), inches."""
    from matplotlib import rcParams

    em = fontsize_pt / 72.0
    text = max((text_inches(str(t), fontsize_pt)[0] for t in labels), default=0.0)
    pads = 2 * rcParams["legend.borderpad"] + rcParams["legend.handlelength"] \
        + rcParams["legend.handletextpad"]
    return text + pads * em + 2 * rcParams["axes.linewidth"] / 72.0  # (its frame)


def with_legend_right(m: Margins, w: float, labels, fontsize_pt: float,
                      anchor: float = 1.01, pad_em: float = 0.0) -> Margins:
    """``m`` with room on the right for a legend placed ``loc="upper left",
    bbox_to_anchor=(anchor, 1)`` beside the last column of a ``w`` inch wide figure
    (``borderaxespad`` = ``pad_em``): its text measured, not laid out by an engine."""
    from dataclasses import replace

    leg = legend_width(labels, fontsize_pt) + pad_em * fontsize_pt / 72.0
    edge = _EDGE_PT / 72.0
    # (anchor - 1)·(the last axes' width) + the legend + air; that width is < w - left
    right = (anchor - 1.0) * (w - m.left) + leg + edge
    return replace(m, right=max(m.right, right))


def refit(fig: Figure, axes: np.ndarray, m: Margins) -> None:
    """Move the axes of a figure made by :func:`_new` with margins to the margins ``m``
    (e.g. with the room its legends need, once their labels are known) and pin its axis
    labels again."""
    w, h = fig.get_size_inches()
    axes[0, 0].get_subplotspec().get_gridspec().update(
        **m.subplot_params(float(w), float(h), *axes.shape))
    for ax in axes.ravel():  # (the grid moves only the axes of pyplot's figures itself)
        ax.set_position(ax.get_subplotspec().get_position(fig))
    _pin_axis_text(fig, axes, m)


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


@functools.cache
def _shared_text_metrics(dpi: float):
    """Text extents at ``dpi`` for every figure: one LRU cache and one mathtext parser.

    matplotlib keeps its text-extent cache (``matplotlib.text._get_text_metrics_function``)
    and its mathtext parse cache per renderer, that is per figure, so the page measured
    the same tick labels (``0.1``, ``$10^{2}$``) again in each of its figures: ~2.2 ms a
    label, 2 300 labels.  An extent depends on the text, the font properties and the dpi
    only (the fonts themselves are shared by :func:`matplotlib.font_manager.get_font`).
    """
    from matplotlib.backends.backend_agg import RendererAgg

    probe = RendererAgg(1, 1, dpi)
    probe.mathtext_parser = _MATHTEXT[0]

    @functools.lru_cache(8192)
    def metrics(text, fontprop, ismath, dpi_):  # matplotlib's key (dpi_ is ``dpi``)
        return probe.get_text_width_height_descent(text, fontprop, ismath)

    return metrics


#: The one mathtext parser of the Agg renderers of figures (``"path"``: Agg's own kind);
#: its parse cache is kept per parser.
_MATHTEXT: list = []


def _forget_shared_text() -> None:
    """In a forked child: new caches.  A parse holds the fonts it was made with, and a
    font inherited through ``fork`` reads its file through the parent's file offset:
    two processes loading glyphs from it at once read garbage ("invalid outline").
    (matplotlib itself drops its font cache in a forked child for the same reason.)"""
    _MATHTEXT.clear()
    _shared_text_metrics.cache_clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_shared_text)


def share_text_metrics(fig: Figure) -> None:
    """Let ``fig``'s Agg renderer measure and parse text with the caches every other
    figure uses (:func:`_shared_text_metrics`): the same extents, not recomputed.

    It sets the renderer's entry in matplotlib's per-renderer cache of text extents (a
    private dictionary: if matplotlib no longer has it, nothing is shared and every
    figure measures its own text, as before).  A figure saved at another dpi gets a
    renderer of its own, unshared."""
    from matplotlib import text as mtext
    from matplotlib.mathtext import MathTextParser

    defaults = getattr(getattr(mtext, "_get_text_metrics_function", None), "__defaults__", None)
    per_renderer = defaults[0] if defaults else None
    if not isinstance(per_renderer, weakref.WeakKeyDictionary):
        return
    if not _MATHTEXT:
        _MATHTEXT.append(MathTextParser("path"))
    renderer = fig.canvas.get_renderer()
    renderer.mathtext_parser = _MATHTEXT[0]
    per_renderer[renderer] = _shared_text_metrics(float(renderer.dpi))


def freeze_layout(fig: Figure) -> None:
    """Lay ``fig`` out once with its layout engine and drop the engine (every later save
    draws the same picture, once), its text measured with the caches of every figure
    (:func:`share_text_metrics`).

    With any engine set, even matplotlib's placeholder ``"none"``, each ``savefig``
    first draws the whole figure without rendering, to run the engine, and then draws
    it again for real: the first draw was ~40 % of a PNG.  The layout runs at the
    figure's dpi, which :data:`cddopt.study.figures.STYLE` sets to the PNG's, so the
    PNG is the one ``savefig`` would lay out itself (byte-identical).
    """
    share_text_metrics(fig)
    engine = fig.get_layout_engine()
    if engine is not None:
        engine.execute(fig)
    fig.set_layout_engine(None)  # None, not "none": no engine, no layout draw


def wrap_suptitle(text: str, width_in: float) -> str:
    """``text`` broken at spaces into lines that fit a figure ``width_in`` inches wide
    at the figure title's font size."""
    size = _pt("figure.titlesize") * 72.0
    room = width_in - 2 * _EDGE_PT / 72.0
    space = text_inches("a a", size)[0] - text_inches("aa", size)[0]
    lines: list[str] = []
    widths: list[float] = []
    for paragraph in text.split("\n"):  # (a line break of the text is kept)
        start = len(lines)
        for word in paragraph.split(" "):
            if len(lines) > start:
                # the sum of the words' widths (each word measured once: the titles of a
                # page share most words); the joined line measured only near the edge
                guess = widths[-1] + space + text_inches(word, size)[0]
                if guess < 0.98 * room or (guess <= 1.02 * room and text_inches(
                        lines[-1] + " " + word, size)[0] <= room):
                    lines[-1] += " " + word
                    widths[-1] = guess
                    continue
            lines.append(word)
            widths.append(text_inches(word, size)[0])
    return "\n".join(lines)


def fixed_suptitle(fig: Figure, text: str) -> None:
    """The figure's title at the top edge of a figure with fixed margins (matplotlib
    puts it 2 % of the height down, which :func:`grid_margins` does not reserve)."""
    fig.suptitle(text, y=1.0 - _EDGE_PT / 72.0 / fig.get_figheight(), va="top")


def _jobs(results, role: str, radius: float | None = None) -> list[dict[str, Any]]:
    out = [j for j in results["jobs"].values() if j["role"] == role
           and j.get("group", "paper") == "paper"
           and (radius is None or math.isclose(j["radius"], radius)) and j.get("done")
           and "response" in j]
    return sorted(out, key=lambda j: (j["radius"], j["fixed_length"]))
