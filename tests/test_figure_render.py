"""How the page's figures are rendered fast without changing them: the in-view tick
locator, the layout frozen once at the PNG's dpi, and the forked render workers; the
heaviest kinds at fixed margins with nothing clipped.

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
    WIDEST_DEG_TICK,
    WIDEST_LOG_TICK,
    InViewLocator,
    _new,
    _shared_text_metrics,
    fixed_suptitle,
    freeze_layout,
    grid_margins,
    lean_log_ticks,
    wrap_suptitle,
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
    fig.savefig(buf, format="png", metadata={"Software": None})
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


def test_shared_text_metrics_change_no_pixel_and_are_used():
    """The second of two like figures measures its labels from the first one's cache,
    and its PNG is the one of a figure that measured its own (plain savefig)."""
    with fg._style():
        metrics = _shared_text_metrics(float(fg.PNG_DPI))
        first, _ = _sample_figure(lean=True)
        freeze_layout(first)
        _png(first)
        hits = metrics.cache_info().hits
        plain, _ = _sample_figure(lean=True)
        reference = _png(plain)  # constrained layout by savefig, its own caches
        shared, _ = _sample_figure(lean=True)
        freeze_layout(shared)
        assert shared.canvas.get_renderer().mathtext_parser is \
            first.canvas.get_renderer().mathtext_parser
        assert _png(shared) == reference
        assert metrics.cache_info().hits > hits  # (log ticks: mathtext, linear: plain)


def _ticked_figure(copied: bool):
    """A 2 × 2 figure with shared axes, a log grid, rotated and re-styled tick labels set
    after the first ticks exist; ``copied=False``: matplotlib's own ticks (reference)."""
    fig, axes = _new(6.0, 4.0, 2, 2, sharex=True)
    for ax in axes.ravel():
        for axis in (ax.xaxis, ax.yaxis):
            if not copied:  # undo copied_ticks: the class' own methods
                del axis._get_tick, axis._copy_tick_props, axis._get_ticklabel_bboxes
    f = np.geomspace(0.05, 4000.0, 80)
    axes[0, 0].loglog(f, 1 / f)
    axes[0, 0].grid(True, which="both")
    axes[0, 1].semilogx(f, np.sin(np.log(f)))
    axes[1, 0].plot(f, f**0.5)
    axes[1, 0].tick_params(axis="x", labelrotation=30, labelsize=6, colors="C1")
    axes[1, 1].set_xticks(np.geomspace(0.1, 1000.0, 5), [f"t{k}" for k in range(5)])
    axes[1, 1].tick_params(axis="y", direction="in", length=6, labelcolor="C2")
    lean_log_ticks(fig)
    return fig, axes


def test_copied_ticks_draw_what_matplotlibs_ticks_draw():
    with fg._style():
        reference, _ = _ticked_figure(copied=False)
        fig, axes = _ticked_figure(copied=True)
        png = _png(fig)
        assert png == _png(reference)
        ticks = axes[0, 0].xaxis.get_major_ticks()
        assert len(ticks) > 3 and all(t._copied_from is ticks[0] for t in ticks[1:])
        # a copy's artists are its own: changing one tick leaves the first one as it was
        ticks[1].label1.set_fontsize(20)
        ticks[1].tick1line.set_markersize(15)
        assert ticks[0].label1.get_fontsize() != 20
        assert ticks[0].tick1line.get_markersize() != 15
        assert ticks[1].label1._callbacks is not ticks[0].label1._callbacks
        # the tick labels' boxes measured on demand are matplotlib's
        r = fig.canvas.get_renderer()
        for ax, ref in zip(fig.axes, reference.axes, strict=True):
            assert ax.get_tightbbox(r).bounds == ref.get_tightbbox(r).bounds
            ours = ax.yaxis._get_ticklabel_bboxes(ax.yaxis._update_ticks(), r)
            theirs = ref.yaxis._get_ticklabel_bboxes(ref.yaxis._update_ticks(), r)
            assert [[b.bounds for b in x] for x in ours] == \
                [[b.bounds for b in x] for x in theirs]


def test_a_y_axis_draws_without_measuring_its_tick_labels(monkeypatch):
    from matplotlib.axis import Axis

    measured = []
    own = Axis._get_ticklabel_bboxes
    monkeypatch.setattr(Axis, "_get_ticklabel_bboxes", lambda self, ticks, renderer: (
        measured.append(self.axis_name), own(self, ticks, renderer))[1])
    with fg._style():  # a figure at fixed margins (its axis labels pinned), no engine
        fig, axes = _new(6.0, 4.0, 2, 2, grid_margins(yticks=(WIDEST_LOG_TICK,)), sharex=True)
        for ax in axes.ravel():
            ax.loglog([1.0, 10.0, 100.0], [1.0, 5.0, 30.0])
            ax.set_ylabel("|L| [-]")
        fg.png_bytes(fig)
    assert measured and set(measured) == {"x"}  # (an x axis' offset text needs them)


def _pixels(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGBA"))


def test_png_bytes_are_the_pixels_of_savefig_smaller_and_opaque_as_rgb():
    from PIL import Image

    with fg._style():
        fig, _ = _sample_figure(lean=True)
        freeze_layout(fig)
        reference = _png(fig)  # matplotlib's RGBA PNG at zlib level 6
        ours = fg.png_bytes(fig)
        img = Image.open(io.BytesIO(ours))
        assert img.mode == "RGB" and img.info["dpi"] == pytest.approx((fg.PNG_DPI,) * 2, rel=1e-3)
        assert img.size == Image.open(io.BytesIO(reference)).size
        assert np.array_equal(_pixels(ours), _pixels(reference))
        assert len(ours) < len(reference)
        assert fg.png_bytes(fig) == ours  # deterministic
        fig.patch.set_alpha(0.0)  # a transparent face keeps its alpha channel
        clear = fg.png_bytes(fig)
        assert Image.open(io.BytesIO(clear)).mode == "RGBA"
        assert np.array_equal(_pixels(clear), _pixels(_png(fig)))
    # a figure made outside the style (its own dpi, no Agg canvas), saved in it at
    # savefig.dpi, with a size that is no whole number of pixels
    from matplotlib.figure import Figure

    odd = Figure(figsize=(3.37, 2.13), dpi=100)
    odd.add_subplot().plot([0, 1], [1, 0])
    with fg._style():
        ours, reference = fg.png_bytes(odd), _png(odd)
    assert Image.open(io.BytesIO(ours)).size == Image.open(io.BytesIO(reference)).size
    assert np.array_equal(_pixels(ours), _pixels(reference))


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


def test_schedule_gives_one_worker_the_control_makers_and_queues_the_longest_first():
    def plain():
        return None

    makers = [plain, fg._costly(lambda: None), plain, fg._costly(lambda: None, control=True),
              fg._costly(lambda: None)]
    own, queue = fg._schedule(makers)
    assert own == [3]  # the one that imports python-control, on one worker only
    assert queue == [1, 4, 0, 2]  # the costly first, else the page's order
    # control makers that are more than half of the work go to the shared queue
    heavy = [fg._costly(lambda: None, control=True) for _ in range(3)] + [plain]
    assert fg._schedule(heavy) == ([], [0, 1, 2, 3])


def test_a_figure_workers_error_is_raised_in_the_parent(monkeypatch, tmp_path):
    """A maker that raises in a forked worker raises the same error in the report's
    process (not a hang, not a silently shorter page)."""
    import sys

    if not sys.platform.startswith("linux"):
        pytest.skip("forked render workers are Linux only")

    def boom():
        raise ValueError("a figure maker failed")

    monkeypatch.setattr(fg, "_makers", lambda *a: [lambda: [], boom, lambda: []])
    with pytest.raises(ValueError, match="a figure maker failed"):
        fg._render_parallel(tmp_path, {}, 3, 2)
    assert fg._FORKED is None


#: The figure kinds drawn at fixed margins (figure_kit.grid_margins), by name prefix.
FIXED_KINDS = ("loop_", "driveloop_", "step_", "sweep_", "loci_", "frf_r", "frf_disp_",
               "pzmap", "gains_", "margins_vs_length_", "convergence", "tradeoff")


def _inside(inner, outer, tol_px: float = 0.5) -> bool:
    return (inner.x0 >= outer.x0 - tol_px and inner.y0 >= outer.y0 - tol_px
            and inner.x1 <= outer.x1 + tol_px and inner.y1 <= outer.y1 + tol_px)


def _layout_defects(fig) -> list[str]:
    """What of ``fig`` is clipped by its edge (an axis' labels, ticks, title, or the
    figure's title and legend), or covers another axes' frame."""
    r = fig.canvas.get_renderer()
    out = [f"figure: {fig.get_tightbbox(r).transformed(fig.dpi_scale_trans)} beyond "
           f"{fig.bbox_inches}"] if not _inside(fig.get_tightbbox(r), fig.bbox_inches,
                                                0.5 / fig.dpi) else []
    shown = [ax for ax in fig.axes if ax.get_visible()]  # (a grid's unused panels)
    for i, ax in enumerate(shown):
        tight = ax.get_tightbbox(r)
        if not _inside(tight, fig.bbox):
            out.append(f"axes {i} ({ax.get_title(loc='left')!r}): {tight} beyond {fig.bbox}")
        for k, other in enumerate(shown):
            if k != i and tight.overlaps(other.bbox) and not ax.bbox.overlaps(other.bbox):
                out.append(f"axes {i} covers the frame of axes {k}")
        offset = ax.yaxis.offsetText
        if offset.get_visible() and offset.get_text():
            for loc in ("left", "center", "right"):
                title = ax.get_title(loc=loc) and getattr(
                    ax, {"left": "_left_title", "center": "title", "right": "_right_title"}[loc])
                if title and title.get_window_extent(r).overlaps(offset.get_window_extent(r)):
                    out.append(f"axes {i}: its title covers the offset text "
                               f"{offset.get_text()!r}")
    return out


def test_fixed_margins_hold_the_widest_tick_label_they_are_computed_for():
    with fg._style():
        m = grid_margins(yticks=(WIDEST_LOG_TICK, WIDEST_DEG_TICK), title_lines=2)
        fig, axes = _new(6.0, 4.0, 2, 2, m, sharex=True)
        for ax in axes.ravel():
            ax.loglog([0.1, 2e4], [1e-10, 1e3])  # decades 10^-10 … 10^3
            ax.set_ylabel("|L| [-]")
        for ax in axes[0]:  # titled_rows="top"
            ax.set_title("two lines\nof title", loc="left")
        axes[1, 0].set_xlabel("frequency [Hz]")
        fixed_suptitle(fig, wrap_suptitle("a figure title " * 8, 6.0))
        assert fig.get_layout_engine() is None
        fig.canvas.draw()
        assert _layout_defects(fig) == []
        # the check sees a clipped label: one wider than the reserved widest
        axes[0, 0].set_ylabel("a y label far too long for the axes' height " * 2)
        axes[0, 1].set_yticks([1e-5], ["a much wider tick label than 10^-10"])
        fig.canvas.draw()
        defects = _layout_defects(fig)
        assert any("beyond" in d for d in defects)
        assert any("covers the frame" in d for d in defects)


def test_a_pinned_title_over_an_offset_text_is_caught():
    with fg._style():
        m = grid_margins(yticks=(WIDEST_LOG_TICK,), xtick="0.000", shared_x=False)
        fig, axes = _new(4.0, 3.0, 1, 1, m)  # titles pinned at the top edge
        ax = axes[0, 0]
        ax.plot([0.0, 1.0], [2e7, 6e7])
        ax.set_title("K_P", loc="left")
        fig.canvas.draw()
        assert ax.yaxis.offsetText.get_text() == "1e7"
        assert any("offset text" in d for d in _layout_defects(fig))
        free, free_axes = _new(4.0, 3.0, 1, 1, m, pin_titles=False)  # matplotlib lifts it
        free_axes[0, 0].plot([0.0, 1.0], [2e7, 6e7])
        free_axes[0, 0].set_title("K_P", loc="left")
        free.canvas.draw()
        assert not any("offset text" in d for d in _layout_defects(free))


def test_margins_leave_room_for_the_axes_or_say_so():
    with fg._style():
        m = grid_margins(yticks=(WIDEST_LOG_TICK,), title_lines=3, legend_rows=2)
        with pytest.raises(ValueError, match="no room"):
            m.subplot_params(1.0, 1.0, 3, 3)


def test_fixed_layout_figures_of_the_smoke_run_are_unclipped_and_engine_free():
    import _smoke_report

    figs = [f for f in _smoke_report.smoke_figures() if f.name.startswith(FIXED_KINDS)]
    assert all(any(f.name.startswith(k) for f in figs) for k in FIXED_KINDS)
    with fg._style():
        for f in figs:
            assert f.figure.get_layout_engine() is None, f.name
            f.figure.canvas.draw()
            assert _layout_defects(f.figure) == [], f.name


def test_loop_figure_draws_python_controls_frequency_response():
    """|L| and ∠L of the loop figure (drawn with ss_frf) against python-control's
    frequency_response of the same loop_transfer (what the figure drew before)."""
    import _smoke_report
    import control

    from cddopt.study.physics import frame_params
    from cddopt.study.serialize import lpv_from_payload

    results = _smoke_report.smoke_results()
    study = fg.study_of(results)
    lpv = lpv_from_payload(results["models"]["r0.012"]["lpv"])
    fig = {f.name: f for f in _smoke_report.smoke_figures()}["loop_r0.012"]
    lines = fig.lines()
    jobs = [j for j in results["jobs"].values() if j["role"] == "lti_fixed"
            and abs(j["radius"] - 0.012) < 1e-12 and j.get("done")]
    assert jobs
    for j in jobs:
        L = fg.loop_transfer(lpv, frame_params(study), float(j["fixed_length"]),
                             j["result"]["gains"], j["controller"],
                             2 * np.pi * study.controller.derivative_freq_hz)
        mag = lines[f"loop:{j['job_id']}:L"]
        f = np.asarray(mag.get_xdata(), float)
        ref = np.squeeze(control.frequency_response(L, 2 * np.pi * f).complex)
        np.testing.assert_allclose(mag.get_ydata(), np.abs(ref), rtol=1e-9)
        S = lines[f"loop:{j['job_id']}:S"].get_ydata()
        np.testing.assert_allclose(S, np.abs(1.0 / (1.0 + ref)), rtol=1e-9)


@pytest.mark.slow
def test_design_space_figures_are_unclipped_and_engine_free(tmp_path):
    """The design-space kinds (Pareto, settle, front responses) on the tiny design-space
    study of tests/test_design_space.py, at fixed margins with nothing clipped."""
    from test_design_space import TINY

    from cddopt.study.pipeline import run_study
    from cddopt.study.results import build_results_payload, read_results, write_results
    from cddopt.study.schema import load_study

    study_file = tmp_path / "tiny.yaml"
    study_file.write_text(TINY)
    run = run_study(load_study(study_file), tmp_path / "cache", n_jobs=1, progress=False)
    write_results(tmp_path / "run", build_results_payload(run, TINY))
    figs = [f for f in fg.build_figures(read_results(tmp_path / "run"))
            if f.name.startswith(("pareto_", "settle_", "front_responses_"))]
    assert {f.name.split("_")[0] for f in figs} == {"pareto", "settle", "front"}
    with fg._style():
        for f in figs:
            assert f.figure.get_layout_engine() is None, f.name
            f.figure.canvas.draw()
            assert _layout_defects(f.figure) == [], f.name
