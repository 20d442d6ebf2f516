"""The HTML view of the best design of a placement cycle (issue 19.5): which design is
"best", and that its figure shows the stored profile, positions, error against the settle
band and force against the motor's limit, on a tiny point-to-point run."""

from __future__ import annotations

import json
import math
import textwrap

import numpy as np
import pytest

from cddopt.study import figures as fg
from cddopt.study.rows import MEETS, SETTLE_COLUMNS

WORST, MEAN = SETTLE_COLUMNS[:2]
RMS = "RMS gripper error [m]"
BAND = 1.0e-4   # m: the tiny run's settle band
F_MAX = 2000.0  # N

#: One radius, the LTI PID on one 10 mm move out and back while l sweeps, feedforward on:
#: the smallest run that has a placement design (about 3 s of CPU).
TINY = textwrap.dedent(f"""\
    extends: smoke
    name: tiny-place
    radii: [0.016]
    nominal_radius: 0.016
    trajectories:
      cycle:
        reference: {{kind: point_to_point, stroke: 0.01, count: 1, v_max: 1.0, a_max: 10.0,
                    j_max: 1000.0, dwell: 0.15}}
        length: {{kind: sweep}}
        duration: 0.5
    controller:
      force_limit: {F_MAX}
      setpoint_weights: {{derivative: 1.0}}
      feedforward: {{mass: moving_mass}}
    studies:
      table1: {{enabled: false}}
      table2: {{trajectory: cycle}}
      table3: {{enabled: false}}
      table4: {{enabled: false}}
    verdict: {{settle_band: {BAND}}}
    optimiser: {{max_evaluations: 60}}
    """)


def _row(r, ctrl, worst, rms, meets=True):
    return {"radius [m]": r, "controller": ctrl, WORST: worst, MEAN: worst, RMS: rms,
            MEETS: meets}


def test_best_is_the_shortest_worst_settle_among_designs_that_meet_ties_by_rms():
    rows = [_row(0.010, "LTI PID", 0.120, 1e-4, meets=False),   # fastest, but rejected
            _row(0.012, "LTI PID", math.nan, 1e-5),             # a move never settles
            _row(0.016, "LTI PID", 0.14940, 3e-4),
            _row(0.016, "optimised LPV PID", 0.14942, 2e-4),    # tie to 0.1 ms: lower RMS
            _row(0.020, "LTI PID", 0.1600, 1e-5)]
    best = fg.best_placement_row(rows)
    assert (best["radius [m]"], best["controller"]) == (0.016, "optimised LPV PID")
    rows[3][WORST] = 0.1496  # no longer a tie: the shorter worst settle time wins
    assert fg.best_placement_row(rows)["controller"] == "LTI PID"
    assert fg.best_placement_row([r for r in rows if r[WORST] != r[WORST] or
                                  not r[MEETS]]) is None


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    from cddopt.study.pipeline import run_study
    from cddopt.study.results import build_results_payload, read_results, write_results
    from cddopt.study.schema import load_study

    base = tmp_path_factory.mktemp("tiny-place")
    path = base / "tiny.yaml"
    path.write_text(TINY, encoding="utf-8")
    run = run_study(load_study(path), base / "cache", n_jobs=1, progress=False)
    write_results(base / "run", build_results_payload(run, TINY))
    return base / "run", read_results(base / "run")


def test_the_figure_shows_the_best_design_from_its_stored_response(tiny):
    from cddopt.study.report import build_tables

    _, results = tiny
    best = fg.best_placement_row(build_tables(results)["tradeoff"])
    assert best is not None and best[MEETS]
    with fg._style():
        (fig,) = fg._made(lambda: fg._placement_figure(results))
    assert fig.name == "placement_best" and fig.section == "summary"
    assert "r = 16 mm, LTI PID" in fig.title and "r = 16 mm, LTI PID" in fig.caption
    rsp = results["jobs"]["r0.016__lti_sweep"]["response"]
    lines = fig.lines()
    jid = "r0.016/lti_sweep"
    for key in ("r", "x_m", "x_g", "l"):
        np.testing.assert_array_equal(lines[f"place:{jid}:{key}"].get_ydata(), rsp[key])
    np.testing.assert_allclose(lines[f"place:{jid}:error_um"].get_ydata(),
                               (rsp["r"] - rsp["x_g"]) * 1e6, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(lines[f"resp:{jid}:F_m"].get_ydata(), rsp["F_m"])
    assert lines["limit:band:+"].get_ydata()[0] == pytest.approx(BAND * 1e6)
    assert lines["limit:band:-"].get_ydata()[0] == pytest.approx(-BAND * 1e6)
    assert lines["limit:force:+"].get_ydata()[0] == F_MAX
    assert lines["limit:force:-"].get_ydata()[0] == -F_MAX
    # a dotted line where each move has settled: the first sample from which, until the
    # next move, r is on the move's target (0.01 m out, 0 back) and the gripper within
    # the band of it (docs/model.md §2.7: x_g within b for the rest of the next plateau)
    settled = sorted(v.get_xdata()[0] for k, v in lines.items() if k.startswith("settled:"))
    t = rsp["t"]
    moving = np.flatnonzero(np.diff(rsp["r"]) != 0)
    back = t[moving[np.flatnonzero(np.diff(moving) > 1)[0] + 1]]  # the move back starts
    assert len(settled) == 2
    for s_k, target, end in zip(settled, (0.01, 0.0), (back, t[-1]), strict=True):
        err = np.abs(target - rsp["x_g"])
        i = int(np.searchsorted(t, s_k))
        assert np.all(err[i:np.searchsorted(t, end)] <= BAND)
        assert np.all(rsp["r"][i:np.searchsorted(t, end)] == target)
        assert err[i - 1] > BAND or rsp["r"][i - 1] != target


def test_the_html_page_holds_the_figure_and_its_caption_names_the_design(tiny):
    from cddopt.study.html import render_html
    from cddopt.study.report import build_tables

    _, results = tiny
    with fg._style():
        figs = fg._made(lambda: fg._placement_figure(results))
    text = render_html(results, build_tables(results), figs,
                       {f.name: fg.figure_bytes(f, "png") for f in figs})
    assert 'id="fig-placement_best"' in text
    assert "The design r = 16 mm, LTI PID: the shortest worst settle time" in text


def test_a_study_without_point_to_point_moves_has_no_placement_figure(tiny):
    _, results = tiny
    study = json.loads(results["meta"]["study_json"])
    study["trajectories"]["cycle"]["reference"] = {"kind": "pulses", "amplitude": 0.01,
                                                   "period": 0.4, "duty": 0.5, "count": 1}
    results["meta"]["study_json"] = json.dumps(study)
    assert fg._placement_figure(results) is None


@pytest.mark.slow
def test_cli_report_html_of_a_placement_run_has_the_figure(tiny):
    """The hook: `cddopt report RUN --html` builds the figure among the run's figures."""
    from typer.testing import CliRunner

    from cddopt.cli import app

    run_dir, _ = tiny
    res = CliRunner().invoke(app, ["report", str(run_dir), "--html"])
    assert res.exit_code == 0, res.output
    text = (run_dir / "report.html").read_text(encoding="utf-8")
    assert 'id="fig-placement_best"' in text and "r = 16 mm, LTI PID" in text


def test_the_figure_has_fixed_margins_and_nothing_clipped(tiny):
    """Its three legends beside the axes, given room from their labels (no layout
    engine): nothing leaves the figure or covers another axes."""
    from test_figure_render import _layout_defects

    from cddopt.study.results import read_results

    results = read_results(tiny[0])  # (an earlier test edits the shared results)
    with fg._style():
        (fig,) = fg._made(lambda: fg._placement_figure(results))
        assert fig.figure.get_layout_engine() is None
        fig.figure.canvas.draw()
        assert _layout_defects(fig.figure) == []
