"""Figures of a run: every figure for the smoke study, its plotted data equal to the
results (and models) it came from, units on every axis, deterministic files."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import _smoke_report
import numpy as np
import pytest

from cddopt.chain import reduced_models
from cddopt.study import figures as fg
from cddopt.study.physics import beam_params, frame_params
from cddopt.study.report import TV_LIMIT, build_tables
from cddopt.study.rows import MEETS
from cddopt.study.serialize import lpv_from_payload

PER_RADIUS = ("frf", "frf_disp", "loci_ag", "loci_am", "step", "sweep", "gains")


@pytest.fixture(scope="module")
def smoke_results():
    """The smoke study run, written to results.h5 and read back (as `report` sees it)."""
    return _smoke_report.smoke_results()


@pytest.fixture(scope="module")
def figures():
    return {f.name: f for f in _smoke_report.smoke_figures()}


def _job(results, job_id):
    return results["jobs"][job_id.replace("/", "__")]


def test_every_figure_of_the_smoke_study_is_built(smoke_results, figures):
    radii = sorted(float(m["radius"]) for m in smoke_results["models"].values())
    expected = {"tradeoff", "pzmap"} | {f"{p}_r{r:.6g}" for r in radii for p in PER_RADIUS} \
        | {f"loop_r{r:.6g}" for r in radii} | {f"driveloop_r{r:.6g}" for r in radii} \
        | {f"margins_vs_length_r{r:.6g}" for r in radii} \
        | ({"convergence"} if any(np.asarray(j["result"].get("cost_history", [])).size
                                  for j in smoke_results["jobs"].values()) else set())
    assert set(figures) == expected
    for f in figures.values():
        lines = f.lines()
        assert lines, f.name
        for gid, ln in lines.items():
            x, y = np.asarray(ln.get_xdata(), float), np.asarray(ln.get_ydata(), float)
            assert x.size > 0 and x.shape == y.shape, gid
            assert np.all(np.isfinite(x)) and np.all(np.isfinite(y)), gid


def test_every_axis_has_labels_with_units(figures):
    for f in figures.values():
        for ax in f.figure.axes:
            if not ax.get_visible():
                continue
            xlabel = ax.get_xlabel() or next(  # stacked panels: the bottom one is labelled
                (a.get_xlabel() for a in ax.get_shared_x_axes().get_siblings(ax)
                 if a.get_xlabel()), "")
            for label in (xlabel, ax.get_ylabel()):
                assert label and "[" in label and label.endswith("]"), (f.name, label)


def test_tradeoff_points_are_the_tvs_of_every_sweep_design(smoke_results, figures):
    lines = figures["tradeoff"].lines()
    sweep = [j for j in smoke_results["jobs"].values()
             if j["role"] in ("lti_sweep", "lpv_interp", "lpv_opt")]
    assert len(sweep) == 6
    label = {"lti_sweep": "LTI PID", "lpv_interp": "interpolated LPV PID",
             "lpv_opt": "optimised LPV PID"}
    rows = {(r["radius [m]"], r["controller"]): r
            for r in build_tables(smoke_results)["tradeoff"]}
    for j in sweep:
        res = j["result"]
        ln = lines[f"tv:{j['job_id']}"]
        assert list(ln.get_xdata()) == [res["tv1"]] and list(ln.get_ydata()) == [res["tv2"]]
        filled = ln.get_markerfacecolor() != "white"
        assert filled == rows[(j["radius"], label[j["role"]])][MEETS]  # fill = the verdict
    limit = lines["limit:tv2"]
    assert set(limit.get_ydata()) == {TV_LIMIT}


def test_the_tradeoff_summary_counts_what_its_table_counts(smoke_results, figures):
    """"N of M designs meet" in the figure's title, the page's summary, `run --summary`
    and the table's `meets` column are one count."""
    from cddopt.cli_study import _summary
    from cddopt.study.html import render_html

    tables = build_tables(smoke_results)
    n = sum(bool(r[MEETS]) for r in tables["tradeoff"])
    m = len(tables["tradeoff"])
    title = figures["tradeoff"].figure.axes[0].get_title(loc="left")
    assert title.startswith(f"{n} of {m} designs meet the verdict")
    filled = [ln for gid, ln in figures["tradeoff"].lines().items()
              if gid.startswith("tv:") and ln.get_markerfacecolor() != "white"]
    assert len(filled) == n
    page = render_html(smoke_results, tables, [figures["tradeoff"]])
    summary = page[page.index('<div class="verdict'):]
    summary = summary[:summary.index("</div>")]
    assert (f"{n} of {m} designs meet the verdict" in summary if n else
            "No design meets the verdict" in summary)
    assert any(line.startswith(f"varying-length trajectory: {n} of {m} designs meet")
               or (n == 0 and "no design of" in line) for line in _summary(tables).splitlines())


def test_responses_are_the_stored_time_responses(smoke_results, figures):
    n = 0
    for j in smoke_results["jobs"].values():
        rsp, jid = j["response"], j["job_id"]
        name = ("step_" if j["role"] == "lti_fixed" else "sweep_") + f"r{j['radius']:.6g}"
        lines = figures[name].lines()
        for signal in ("encoder", "x_g", "r"):
            ln = lines[f"resp:{jid}:{signal}"]
            np.testing.assert_array_equal(ln.get_xdata(), rsp["t"])
            np.testing.assert_array_equal(ln.get_ydata(), rsp[signal])
        assert lines[f"resp:{jid}:r"].get_linestyle() == "--"  # the reference is dashed
        if j["role"] != "lti_fixed":
            np.testing.assert_array_equal(lines[f"resp:{jid}:l"].get_ydata(), rsp["l"])
            assert np.ptp(rsp["l"]) > 0.1  # the sweep really varies the length
        n += 1
    assert n == len(smoke_results["jobs"])


def test_gain_schedules_and_lti_optima(smoke_results, figures):
    for r in (0.012, 0.02):
        lines = figures[f"gains_r{r:.6g}"].lines()
        interp = _job(smoke_results, f"r{r:.4g}/lpv_interp")["result"]["gains"]
        opt = _job(smoke_results, f"r{r:.4g}/lpv_opt")["result"]["gains"]
        fixed = [_job(smoke_results, f"r{r:.4g}/lti_fixed/l{l:.4g}") for l in (0.33, 0.53)]
        sweep = _job(smoke_results, f"r{r:.4g}/lti_sweep")["result"]["gains"]
        for i, name in enumerate(("K_P", "K_I", "K_D")):
            for tag, g in (("interp", interp), ("opt", opt)):
                ln = lines[f"gain:r{r:.6g}:{name}:{tag}"]
                lf = np.asarray(ln.get_xdata())
                assert lf.min() == pytest.approx(0.33) and lf.max() == pytest.approx(0.53)
                np.testing.assert_allclose(ln.get_ydata(), g[2 * i] + lf * g[2 * i + 1],
                                           rtol=1e-12, atol=1e-12 * abs(g[2 * i]))
            pts = lines[f"gain:r{r:.6g}:{name}:lti_fixed"]
            assert list(pts.get_xdata()) == [0.33, 0.53]
            assert list(pts.get_ydata()) == [j["result"]["gains"][i] for j in fixed]
            assert set(lines[f"gain:r{r:.6g}:{name}:lti_sweep"].get_ydata()) == {sweep[i]}
        # the interpolated schedule passes through the fixed-length optima
        for j in fixed:
            k = fg.lpv_gain_at(interp, [j["fixed_length"]])[:, 0]
            np.testing.assert_allclose(k, j["result"]["gains"], rtol=1e-9,
                                       atol=1e-9 * np.abs(j["result"]["gains"]).max())


def _independent_models(results, r):
    study = fg.study_of(results)
    entry = results["models"][f"r{r:.6g}"]
    lengths = fg.three_lengths(entry["grid"])
    red = reduced_models(r, lengths, beam_params(study), study.model.fem.n_elements,
                         study.model.reduction.n_modes, study.model.fem.theory)
    return lengths, red, lpv_from_payload(entry["lpv"])


def _carriage_frf(frame, freq):
    """x_c per N of motor force (reaction −F_m on the carriage), frequency domain."""
    M = np.diag([frame.frame_mass, frame.carriage_mass])
    K = np.array([[frame.frame_stiffness + frame.carriage_stiffness, -frame.carriage_stiffness],
                  [-frame.carriage_stiffness, frame.carriage_stiffness]])
    C = np.array([[frame.frame_damping + frame.carriage_damping, -frame.carriage_damping],
                  [-frame.carriage_damping, frame.carriage_damping]])
    out = []
    for w in 2 * np.pi * freq:
        out.append(np.linalg.solve(K - w**2 * M + 1j * w * C, [0.0, -1.0])[1])
    return np.array(out)


@pytest.mark.parametrize("r", [0.012, 0.02], ids=["r12mm", "r20mm"])
def test_frf_lines_are_the_models_frfs(smoke_results, figures, r):
    lengths, red, lpv = _independent_models(smoke_results, r)
    assert lengths == pytest.approx((0.33, 0.43, 0.53))
    acc = figures[f"frf_r{r:.6g}"].lines()
    disp = figures[f"frf_disp_r{r:.6g}"].lines()
    f = np.asarray(acc[f"frf:r{r:.6g}:ag:reduced:0.33"].get_xdata())
    assert f[0] == 1.0 and f[-1] >= 1000.0
    s2 = (2j * np.pi * f) ** 2
    xc = _carriage_frf(frame_params(fg.study_of(smoke_results)), f)
    for l, cb in zip(lengths, red, strict=True):
        for out in ("ag", "am"):
            np.testing.assert_allclose(acc[f"frf:r{r:.6g}:{out}:reduced:{l:.6g}"].get_ydata(),
                                       np.abs(cb.frf(out, f)), rtol=1e-9)
            np.testing.assert_allclose(acc[f"frf:r{r:.6g}:{out}:lpv:{l:.6g}"].get_ydata(),
                                       np.abs(getattr(lpv, out).frf(l, f)), rtol=1e-9)
        # encoder = x_m − x_c: beam (motor) part minus the carriage's response
        np.testing.assert_allclose(disp[f"frfdisp:r{r:.6g}:enc:reduced:{l:.6g}"].get_ydata(),
                                   np.abs(cb.frf("xm", f) - xc), rtol=1e-6)
        np.testing.assert_allclose(disp[f"frfdisp:r{r:.6g}:enc:lpv:{l:.6g}"].get_ydata(),
                                   np.abs(lpv.am.frf(l, f) / s2 - xc), rtol=1e-6)
        np.testing.assert_allclose(disp[f"frfdisp:r{r:.6g}:xg:reduced:{l:.6g}"].get_ydata(),
                                   np.abs(cb.frf("xg", f)), rtol=1e-9)
        np.testing.assert_allclose(disp[f"frfdisp:r{r:.6g}:xg:lpv:{l:.6g}"].get_ydata(),
                                   np.abs(lpv.ag.frf(l, f) / s2), rtol=1e-9)


@pytest.mark.parametrize("out", ["ag", "am"])
def test_loci_are_the_tracked_roots_and_the_fitted_laws(smoke_results, figures, out):
    for r in (0.012, 0.02):
        fig = figures[f"loci_{out}_r{r:.6g}"]
        lines = fig.lines()
        m = getattr(lpv_from_payload(smoke_results["models"][f"r{r:.6g}"]["lpv"]), out)
        grid = np.asarray(m.grid)
        branches = ([("polec", k, m.tracked_poles.complex_roots[:, k], m.pole_omega[k])
                     for k in range(len(m.pole_omega))]
                    + [("zeroc", k, m.tracked_zeros.complex_roots[:, k], m.zero_omega[k])
                       for k in range(len(m.zero_omega))]
                    + [("zeror", k, m.tracked_zeros.real_roots[:, k], m.zero_real[k])
                       for k in range(len(m.zero_real))])
        assert len(branches) == len(lines) // 2 == (6 if out == "ag" else 4)
        texts = [t.get_text() for ax in fig.figure.axes for t in ax.texts]
        for kind, k, roots, law in branches:
            values = np.abs(roots) if kind.endswith("c") else roots.real
            tr = lines[f"locus:r{r:.6g}:{out}:{kind}{k + 1}:tracked"]
            np.testing.assert_array_equal(tr.get_xdata(), grid)
            np.testing.assert_allclose(tr.get_ydata(), values / (2 * math.pi), rtol=1e-12)
            lw = lines[f"locus:r{r:.6g}:{out}:{kind}{k + 1}:law"]
            lf = np.asarray(lw.get_xdata())
            np.testing.assert_allclose(lw.get_ydata(), law(m.basis.f(lf)) / (2 * math.pi),
                                       rtol=1e-12)
            err = np.max(np.abs(law(m.basis.f(grid)) - values) / np.abs(values))
            assert any(f"{100 * err:.2g} %" in t for t in texts), (kind, k, err, texts)


def test_files_png_and_svg_nonempty_and_deterministic(figures, tmp_path):
    paths = []
    for fmt, images in (("png", _smoke_report.smoke_pngs()),  # shared with the HTML tests
                        ("svg", _smoke_report.smoke_svgs())):
        for name, data in images.items():
            (tmp_path / f"{name}.{fmt}").write_bytes(data)
            paths.append(tmp_path / f"{name}.{fmt}")
    assert sorted(p.name for p in paths) == sorted(
        f"{n}.{fmt}" for n in figures for fmt in ("png", "svg"))
    for p in paths:
        data = p.read_bytes()
        assert len(data) > 5000, p.name
        if p.suffix == ".png":
            assert data[:8] == b"\x89PNG\r\n\x1a\n"
            assert b"Software" not in data and b"Creation" not in data
        else:
            root = ET.fromstring(data)
            assert root.tag.endswith("svg")
            assert b"<dc:date>" not in data and b"Matplotlib v" not in data
    # same figure, same bytes (fixed style and hash salt, no time stamp)
    for name in ("tradeoff", "loci_am_r0.012"):
        for fmt in ("png", "svg"):
            assert fg.figure_bytes(figures[name], fmt) == (tmp_path / f"{name}.{fmt}").read_bytes()


def test_models_that_disagree_with_the_run_are_refused(smoke_results):
    tampered = {**smoke_results, "models": {
        k: {**m, "reduced_hz": m["reduced_hz"] * 1.01} for k, m in smoke_results["models"].items()}}
    with pytest.raises(ValueError, match="re-run the study"):
        fg.load_models(tampered)


def test_runs_without_a_stored_lpv_are_refitted(smoke_results):
    old = {**smoke_results, "models": {k: {kk: v for kk, v in m.items() if kk != "lpv"}
                                       for k, m in smoke_results["models"].items()}}
    refit = fg.load_models(old)
    stored = fg.load_models(smoke_results)
    f = np.geomspace(1, 1000, 50)
    for r, m in refit.items():
        assert m.lpv_source == "refitted" and stored[r].lpv_source == "results"
        for l in m.lengths:
            np.testing.assert_allclose(m.lpv.ag.frf(l, f), stored[r].lpv.ag.frf(l, f), rtol=1e-9)


def test_docs_api_lists_the_columns_of_a_real_run(smoke_results):
    """docs/api.md "Table columns" is the CSV header of every table of the smoke run."""
    checked = _smoke_report.check_documented_columns(build_tables(smoke_results))
    assert {"table1", "table2", "table3", "table4", "tradeoff"} <= set(checked)
