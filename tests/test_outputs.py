"""Outputs a user loads: one CSV per table (pandas), the self-describing results.h5,
the Python API, the re-simulated design (`cddopt show`) equal to its table row, the
study-file reference, and the CLI manners (exit codes through a real subprocess)."""

from __future__ import annotations

import json
import math
import pathlib
import subprocess
import sys

import _smoke_report
import h5py
import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from cddopt.cli import app
from cddopt.study.report import build_tables, csv_column, table_files
from cddopt.study.results import read_results

ROOT = pathlib.Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "cddopt"]


@pytest.fixture(scope="module")
def run_dir():
    return _smoke_report.smoke_run_dir()


def test_each_table_csv_reads_in_pandas_with_numeric_columns(run_dir, tmp_path):
    tables = build_tables(read_results(run_dir))
    files = table_files(tables)
    assert {"table1.csv", "table2.csv", "tradeoff.csv"} <= set(files)
    for name, text in files.items():
        (tmp_path / name).write_text(text)
        df = pd.read_csv(tmp_path / name)
        rows = tables[name[:-4]]
        assert len(df) == len(rows), name
        for header in dict.fromkeys(k for r in rows for k in r):
            col = csv_column(header)
            vals = [r.get(header) for r in rows]
            if all(isinstance(v, float) or v is None for v in vals) and any(
                    v is not None for v in vals):
                assert df[col].dtype.kind == "f", (name, col)
                want = np.array([np.nan if v is None else v for v in vals], float)
                np.testing.assert_array_equal(df[col].to_numpy(float), want)
    trade = pd.read_csv(tmp_path / "tradeoff.csv")
    assert (trade["first_mode_min_hz"] < trade["first_mode_max_hz"]).all()


def test_results_h5_has_units_dimension_scales_and_study_text(run_dir):
    with h5py.File(run_dir / "results.h5", "r") as f:
        assert f.attrs["format"] == "cddopt-results"
        assert "name: smoke" in f["study_file"][()].decode()
        g = f["designs/r0.012__lti_sweep"]
        assert g["radius"].attrs["units"] == "m"
        assert [g["tuning/gains"][n].attrs["units"] for n in ("KP", "KI", "KD")] == \
            ["N/m", "N/(m s)", "N s/m"]
        lpv = f["designs/r0.012__lpv_opt/tuning/gains"]
        assert lpv["KP1"].attrs["units"] == "N/m^2"
        rsp = g["response"]
        assert rsp["t"].attrs["units"] == "s" and rsp["t"].is_scale
        for name, unit in (("x_g", "m"), ("encoder", "m"), ("F_m", "N")):
            ds = rsp[name]
            assert ds.attrs["units"] == unit
            assert ds.dims[0][0] == rsp["t"]  # the time scale is attached
        assert f["models/r0.012/reduced_hz"].dims[0][0] == f["models/r0.012/grid"]
        assert f["models/r0.012/reduced_hz"].attrs["units"] == "Hz"


def test_old_layout_file_is_a_clear_error(tmp_path):
    from cddopt.study.h5codec import write_payload

    (tmp_path / "run").mkdir()
    with h5py.File(tmp_path / "run" / "results.h5", "w") as f:
        write_payload(f, {"meta": {"study_name": "x"}, "models": {}, "jobs": {},
                          "failures": {}})
    res = CliRunner().invoke(app, ["report", str(tmp_path / "run")])
    assert res.exit_code == 2
    assert "older cddopt (results layout 1" in res.output and "rerun" in res.output


def test_load_run_gives_dataframes_and_arrays(run_dir):
    import cddopt

    run = cddopt.load_run(run_dir)
    t2 = run.tables["table2"]
    assert isinstance(t2, pd.DataFrame) and {"radius_m", "kp_N_per_m", "tv2"} <= set(t2)
    d = run.design("r0.012/lti_sweep")
    row = t2[t2["radius_m"] == 0.012].iloc[0]
    assert d.gains["KP"] == row["kp_N_per_m"] and d.tv2 == row["tv2"]
    assert d.response["x_g"].shape == d.response["t"].shape
    assert d.response_frame().index.name == "t"
    with pytest.raises(KeyError, match="no design"):
        run.design("r9/none")


@pytest.mark.parametrize("job", ["r0.012/lti_sweep", "r0.012/lti_fixed/l0.33",
                                 "r0.012/lpv_interp", "r0.012/lpv_opt"],
                         ids=["sweep", "fixed", "interp", "lpv"])
def test_shown_design_equals_the_table_row(run_dir, job):
    res = CliRunner().invoke(app, ["show", str(run_dir), job, "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    stored = read_results(run_dir)["jobs"][job.replace("/", "__")]["result"]
    assert out["tv1"] == pytest.approx(stored["tv1"], rel=1e-9)
    assert out["tv2"] == pytest.approx(stored["tv2"], rel=1e-9)
    assert out["stable"] is True
    if "fixed" in job:
        fl = out["frozen_loop"]
        if fl["gain_margin"] is None:  # JSON null: no phase crossover above |L| = 1e-6
            assert fl["gain_margin_db"] is None
        else:
            assert fl["gain_margin_db"] == pytest.approx(20 * math.log10(fl["gain_margin"]))


def test_show_unknown_design_is_exit_2(run_dir):
    res = CliRunner().invoke(app, ["show", str(run_dir), "r0.012/lti_swep"])
    assert res.exit_code == 2 and "did you mean r0.012/lti_sweep" in res.output


def test_schema_reference_is_current():
    from cddopt.study.schema_doc import schema_markdown

    committed = (ROOT / "docs" / "study-file.md").read_text(encoding="utf-8")
    assert committed == schema_markdown(), "regenerate: make docs"
    for key in ("`plant.beam.youngs_modulus`", "`model.grid.n_lengths`",
                "`controller.force_limit`"):
        assert key in committed


def test_version_and_broken_pipe_subprocess(tmp_path):
    v = subprocess.run([*CLI, "--version"], capture_output=True, text=True, cwd=ROOT)
    assert v.returncode == 0 and v.stdout.startswith("cddopt ")
    p = subprocess.run(f"{' '.join(CLI)} run configs/smoke.yaml --dry-run | head -1; "
                       "exit ${PIPESTATUS[0]}", shell=True, executable="/bin/bash",
                       capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    assert p.stderr == "" and p.stdout.startswith("study 'smoke'")


def test_simulate_verdict_is_one_and_warnings_are_silent():
    res = subprocess.run([*CLI, "simulate", "--gains", "-1000,0,2000", "--length", "0.4"],
                         capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0
    assert "stable: NO" in res.stdout and "UNSTABLE" not in res.stdout
    ok = subprocess.run([*CLI, "simulate", "--gains", "1000,0,2000", "--length", "0.4"],
                        capture_output=True, text=True, cwd=ROOT)
    assert "stable: yes" in ok.stdout and "UNSTABLE" not in ok.stdout
    big = subprocess.run([*CLI, "simulate", "--gains", "1e9,0,0"], capture_output=True,
                         text=True, cwd=ROOT)
    assert big.returncode == 0 and "RuntimeWarning" not in big.stderr


def test_simulate_study_trajectory_matches_table2(run_dir):
    stored = read_results(run_dir)["jobs"]["r0.012__lti_sweep"]["result"]
    g = ",".join(repr(float(v)) for v in stored["gains"])
    res = CliRunner().invoke(app, ["simulate", "--study", str(ROOT / "configs/smoke.yaml"),
                                   "--trajectory", "pulses", "--gains", g, "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["metrics"]["tv2"] == pytest.approx(stored["tv2"], rel=1e-9)
    bad = CliRunner().invoke(app, ["simulate", "--study", str(ROOT / "configs/smoke.yaml"),
                                   "--trajectory", "nope", "--gains", g])
    assert bad.exit_code == 2 and "is not a trajectory" in bad.output


def test_pandas_only_in_the_api_module():
    for path in (ROOT / "cddopt").rglob("*.py"):
        if path.name != "api.py":
            assert "import pandas" not in path.read_text(), path


def test_design_space_page_has_a_point_for_every_stable_design(tmp_path):
    """Tiny design-space study: every stable design is a point of its trajectory's chart,
    gains are in the table, figures are numbered in order, and the tables sort."""
    import re

    from test_design_space import TINY

    from cddopt.study import figures as fg
    from cddopt.study.design_space import design_rows
    from cddopt.study.html import render_html
    from cddopt.study.pipeline import run_study
    from cddopt.study.results import build_results_payload, write_results
    from cddopt.study.schema import load_study

    (tmp_path / "tiny.yaml").write_text(TINY)
    run = run_study(load_study(tmp_path / "tiny.yaml"), tmp_path / "cache", progress=False)
    write_results(tmp_path / "run", build_results_payload(run, TINY))
    results = read_results(tmp_path / "run")
    figs = {f.name: f for f in fg.build_figures(results)}
    assert "tradeoff" not in figs  # no paper designs: no empty chart
    rows = design_rows(results, json.loads(results["meta"]["study_json"]))
    for traj in ("pulses", "fast"):
        lines = figs[f"pareto_{traj}"].lines()
        stable = [r for r in rows if r["trajectory"] == traj and math.isfinite(r["TV2"])]
        assert stable
        for r in stable:
            ln = lines[f"ds-tv:{r['job']}"]
            assert ln.get_xdata()[0] == r["TV1"] and ln.get_ydata()[0] == r["TV2"]
    colors = fg.radius_colors([0.008 + 0.002 * i for i in range(9)])
    assert len(set(colors.values())) == 9  # a distinct colour for every radius

    def luminance(hex_color):  # WCAG relative luminance
        c = [int(hex_color[i:i + 2], 16) / 255 for i in (1, 3, 5)]
        c = [x / 12.92 if x <= 0.03928 else ((x + 0.055) / 1.055) ** 2.4 for x in c]
        return 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]
    # no faint colour on the white page: contrast (1.05)/(L + 0.05) >= 1.5 (Okabe-Ito
    # yellow #F0E442, the 20 mm colour before, has 1.26)
    assert all(1.05 / (luminance(c) + 0.05) >= 1.5 for c in colors.values())
    tables = build_tables(results)
    assert "KP0 [N/m]" in tables["design_space"][0]
    assert "design_space" in _smoke_report.check_documented_columns(tables)  # docs/api.md
    page = render_html(results, tables, list(figs.values()))
    nums = [int(n) for n in re.findall(r"<b>Figure (\d+)\.", page)]
    assert nums == list(range(1, len(nums) + 1))
    assert 'class="sortable"' in page and "<script>" in page and "src=" not in \
        re.sub(r'src="data:[^"]*"', "", page)
    # a robustness evaluation (varied plant, refitted or from the cache) re-simulates exactly
    from cddopt.study.reproduce import reproduce_design

    robust = next(j for j in results["jobs"].values() if j["role"] == "robust"
                  and j["result"]["stable"])
    for cache in (tmp_path / "cache", tmp_path / "no-cache"):
        d = reproduce_design(results, robust["job_id"], cache=cache)
        m = d.result.metrics()
        assert m.tv1 == pytest.approx(robust["result"]["tv1"], rel=1e-9)
        assert m.tv2 == pytest.approx(robust["result"]["tv2"], rel=1e-9)


def test_cost_history_is_stored_and_plotted_when_present(run_dir, tmp_path):
    """A tuning result that reports its cost history (an array) keeps it in results.h5
    (a dataset with units) and gets the convergence figure; without it, no figure."""
    from cddopt.study import figures as fg
    from cddopt.study.results import write_results

    results = read_results(run_dir)
    stored = results["jobs"]["r0.012__lti_sweep"]["result"]["cost_history"]
    assert stored.size == results["jobs"]["r0.012__lti_sweep"]["result"]["n_evaluations"]
    for j in results["jobs"].values():  # a run whose tuner kept no history: no figure
        j.get("result", {}).pop("cost_history", None)
    assert fg._cost_figure(results) is None
    history = np.array([3.0, 2.0, 1.5, 1.25])
    job = results["jobs"]["r0.012__lti_sweep"]
    job["result"]["cost_history"] = history
    write_results(tmp_path, results)
    with h5py.File(tmp_path / "results.h5", "r") as f:
        assert f["designs/r0.012__lti_sweep/tuning/cost_history"].attrs["units"] == "m^2"
    back = read_results(tmp_path)
    np.testing.assert_array_equal(back["jobs"]["r0.012__lti_sweep"]["result"]["cost_history"],
                                  history)
    fig = fg._cost_figure(back)
    ln = fig.lines()["cost:r0.012/lti_sweep"]
    n = back["jobs"]["r0.012__lti_sweep"]["response"]["t"].size  # eq. 17: 2·cost/N, m²
    np.testing.assert_allclose(ln.get_ydata(), 2.0 * history / n, rtol=1e-15)
    np.testing.assert_array_equal(ln.get_xdata(), [1, 2, 3, 4])
    # move_and_settle's cost is already a mean, dimensionless: plotted and stored as is
    study = json.loads(results["meta"]["study_json"])
    study["optimiser"]["objective"] = "move_and_settle"
    results["meta"]["study_json"] = json.dumps(study)
    write_results(tmp_path / "mas", results)
    with h5py.File(tmp_path / "mas" / "results.h5", "r") as f:
        assert f["designs/r0.012__lti_sweep/tuning/cost_history"].attrs["units"] == "1"
    ln = fg._cost_figure(read_results(tmp_path / "mas")).lines()["cost:r0.012/lti_sweep"]
    np.testing.assert_array_equal(ln.get_ydata(), history)


def test_run_summary_is_short_and_keeps_the_exit_code(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    import shutil

    shutil.copytree(_smoke_report.smoke_run_dir().parent / "cache", tmp_path / "cache")
    res = CliRunner().invoke(app, ["run", str(ROOT / "configs/smoke.yaml"), "-q", "--summary",
                                   "--out", "run", "--cache", "cache"])
    assert res.exit_code in (0, 1), res.output  # 1 if a job of the study fails
    assert "varying-length trajectory:" in res.stdout and "|" not in res.stdout
    assert len(res.stdout.splitlines()) <= 5
    assert (tmp_path / "run" / "table2.csv").is_file()


@pytest.mark.slow
def test_numba_notice_only_when_the_cache_is_cold(tmp_path):
    import os

    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    cmd = [*CLI, "simulate", "--gains", "1000,1,2000", "--length", "0.4"]
    cold = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env)
    assert cold.returncode == 0 and "compiling the simulation kernels once" in cold.stderr
    warm = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env)
    assert warm.returncode == 0 and "compiling" not in warm.stderr


def test_run_of_another_study_schema_is_a_clear_error(run_dir, tmp_path):
    from cddopt.study.results import write_results

    results = read_results(run_dir)
    study = json.loads(results["meta"]["study_json"])
    study["optimiser"]["retired_setting"] = 1.0  # a key this schema does not know
    results["meta"]["study_json"] = json.dumps(study)
    write_results(tmp_path / "run", results)
    for args in (["report", str(tmp_path / "run"), "--html"],
                 ["show", str(tmp_path / "run"), "r0.012/lti_sweep"]):
        res = CliRunner().invoke(app, args)
        assert res.exit_code == 2, res.output
        assert "another study schema (optimiser.retired_setting" in res.output
