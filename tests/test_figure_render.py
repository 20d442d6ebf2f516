"""How the page's figures are rendered fast without changing them: the in-view tick
locator, the layout frozen once at the PNG's dpi, and the forked render workers.

Each speed-up is checked against the plain matplotlib path it replaces (the same
figure saved the ordinary way), so a change of what a figure shows fails here.
"""

from __future__ import annotations

import io

import numpy as np
import pytest
from matplotlib.ticker import AutoLocator, LogLocator

from cddopt.study import figures as fg
from cddopt.study.figure_kit import (
    LOG_MINOR_SUBS,
    InViewLocator,
    _new,
    freeze_layout,
    lean_log_ticks,
)


def _drawn_ticks(axis) -> list[float]:
    """The tick locations the axis draws (its own filter of what its locator returned)."""
    return sorted(t.get_loc() for t in axis._update_ticks())


def _sample_figure(lean: bool):
    """Two axes (log–log, linear); ``lean``: :func:`lean_log_ticks`, else only its log
    minor ticks, as matplotlib's locators (the reference)."""
    fig, axes = _new(6.0, 4.0, 2, 1)
    f = np.geomspace(3.0, 4000.0, 50)
    axes[0, 0].loglog(f, 1 / f**2)
    axes[0, 0].set_title("log–log, a title", loc="left")
    axes[1, 0].plot(np.linspace(0.0, 0.37, 20), np.linspace(-2.1e-4, 3.3e-4, 20))
    axes[1, 0].set_xlabel("time [s]")
    if lean:
        lean_log_ticks(fig)
    else:
        for axis in (axes[0, 0].xaxis, axes[0, 0].yaxis):
            axis.set_minor_locator(LogLocator(subs=LOG_MINOR_SUBS))
    return fig, axes


AXES = [(i, a) for i in (0, 1) for a in ("xaxis", "yaxis")]


def test_in_view_locator_keeps_exactly_the_drawn_ticks():
    with fg._style():
        fig, axes = _sample_figure(lean=False)
        fig.canvas.draw()
        plain = {k: _drawn_ticks(getattr(axes[k[0], 0], k[1])) for k in AXES}
        returned = {k: len(getattr(axes[k[0], 0], k[1]).get_major_locator()()) +
                    len(getattr(axes[k[0], 0], k[1]).get_minor_locator()()) for k in AXES}
        lean_fig, lean_axes = _sample_figure(lean=True)
        lean_fig.canvas.draw()
        for i, a in AXES:  # (in the style: the tick count depends on the font size)
            axis = getattr(lean_axes[i, 0], a)
            loc = axis.get_major_locator()
            assert isinstance(loc, InViewLocator)
            assert isinstance(loc.base, LogLocator if i == 0 else AutoLocator)
            got = [*loc(), *axis.get_minor_locator()()]
            assert len(got) < returned[(i, a)]  # matplotlib's locators return ticks off view
            # exactly the ticks matplotlib draws, and nothing it would not
            assert sorted(got) == pytest.approx(plain[(i, a)], rel=1e-12)
            assert _drawn_ticks(axis) == pytest.approx(plain[(i, a)], rel=1e-12)


def test_in_view_locator_delegates_limits_to_its_base():
    with fg._style():
        fig, axes = _sample_figure(lean=True)
        loc = axes[0, 0].yaxis.get_major_locator()
        # a log axis' non-positive limits are fixed by LogLocator.nonsingular
        assert loc.nonsingular(-1.0, 10.0) == loc.base.nonsingular(-1.0, 10.0)
        assert loc.nonsingular(-1.0, 10.0)[0] > 0
        assert loc.tick_values(1.0, 1000.0).tolist() == loc.base.tick_values(1.0, 1000.0).tolist()


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata=fg._METADATA["png"])
    return buf.getvalue()


def test_frozen_layout_is_the_layout_savefig_would_make():
    with fg._style():
        fig, _ = _sample_figure(lean=True)
        fig.suptitle("a suptitle")
        plain = _png(fig)  # constrained layout run by savefig itself
        fig2, _ = _sample_figure(lean=True)
        fig2.suptitle("a suptitle")
        assert fig2.dpi == fg.PNG_DPI
        freeze_layout(fig2)
        assert fig2.get_layout_engine() is None  # no engine: savefig draws once
        frozen = _png(fig2)
        assert _png(fig2) == frozen  # every save the same picture
    assert frozen == plain


@pytest.mark.slow
def test_forked_render_equals_one_process_and_figure_bytes():
    import _smoke_report

    run = _smoke_report.smoke_run_dir()
    two = fg.render_run_figures(run, n_jobs=2, use_cache=False)
    one = fg.render_run_figures(run, n_jobs=1, use_cache=False)
    assert [f.name for f in two] == [f.name for f in one]
    assert all(a.png == b.png for a, b in zip(two, one, strict=True))
    pngs = _smoke_report.smoke_pngs()  # build_figures + figure_bytes, the --figures path
    assert {f.name: f.png for f in one} == pngs
