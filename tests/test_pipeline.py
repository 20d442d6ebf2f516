"""Study pipeline: cache keys, hits/misses, serial == parallel, the smoke study end to end."""

from __future__ import annotations

import json
import math
import pathlib
import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from cddopt.cli import app
from cddopt.study.pipeline import plan_study, run_study
from cddopt.study.results import read_results
from cddopt.study.schema import Study, load_study

ROOT = pathlib.Path(__file__).resolve().parents[1]
SMOKE = ROOT / "configs" / "smoke.yaml"
GOLDEN = ROOT / "tests" / "golden" / "smoke.json"


@pytest.fixture(scope="module")
def smoke() -> Study:
    return load_study(SMOKE)


def _with(study: Study, **changes) -> Study:
    data = study.model_dump()
    for dotted, value in changes.items():
        node = data
        *path, last = dotted.split("__")
        for p in path:
            node = node[p]
        node[last] = value
    return Study.model_validate(data)


def _keys(plan) -> dict[str, str]:
    out = {f"{stage}@{r}": k for r, keys in plan.model_keys.items() for stage, k in keys.items()}
    out.update({j.job_id: j.key for j in plan.jobs})
    return out


def test_changed_controller_option_changes_only_tuning_keys(smoke):
    a = _keys(plan_study(smoke))
    b = _keys(plan_study(_with(smoke, controller__derivative_freq_hz=800.0)))
    changed = {k for k in a if a[k] != b[k]}
    assert changed == {k for k in a if "@" not in k}  # every tuning key, no model key


def test_changed_fit_option_changes_fit_and_downstream_only(smoke):
    a = _keys(plan_study(smoke))
    b = _keys(plan_study(_with(smoke, model__fit__degree=2)))
    changed = {k for k in a if a[k] != b[k]}
    assert not any(k.startswith(("fe@", "cb@")) for k in changed)
    assert all(k in changed for k in a if k.startswith("fit@") or "@" not in k)


def test_damping_changes_cb_but_not_fe(smoke):
    a = _keys(plan_study(smoke))
    b = _keys(plan_study(_with(smoke, plant__beam__damping_ratio=0.02)))
    assert all(a[k] == b[k] for k in a if k.startswith("fe@"))
    assert all(a[k] != b[k] for k in a if k.startswith("cb@"))


def test_new_radius_adds_keys_only_for_it(smoke):
    a = _keys(plan_study(smoke))
    b = _keys(plan_study(_with(smoke, radii=[0.012, 0.02, 0.016])))
    assert all(b[k] == v for k, v in a.items())
    new = set(b) - set(a)
    assert new and all("0.016" in k for k in new)


@pytest.fixture(scope="module")
def smoke_run(smoke, tmp_path_factory):
    cache = tmp_path_factory.mktemp("cache")
    first = run_study(smoke, cache, n_jobs=1, progress=False)
    return cache, first


def test_second_run_computes_nothing(smoke, smoke_run, monkeypatch):
    cache, first = smoke_run
    assert sum(first.hits.values()) == 0 and first.misses["tuning"] == len(first.plan.jobs)
    calls = []

    def boom(*a, **k):
        calls.append(a)
        raise AssertionError("a stage function ran on a cache hit")

    from cddopt.study import physics

    for name in ("fe_stage", "cb_stage", "fit_stage"):
        monkeypatch.setattr(physics, name, boom)
    from cddopt.study import design

    monkeypatch.setattr(design, "tune_job", boom)
    second = run_study(smoke, cache, n_jobs=1, progress=False)
    assert not calls
    assert sum(second.misses.values()) == 0
    assert second.hits == {"fit": 2, "tuning": len(first.plan.jobs)}
    for job_id, r in first.results.items():
        np.testing.assert_array_equal(second.results[job_id]["result"]["gains"],
                                      r["result"]["gains"])


def test_optimised_schedule_starts_also_from_the_lti_pid(smoke_run):
    """lpv_opt depends on its interpolation and on the radius's LTI PID on the same
    trajectory, and LM starts from both: the second start is the LTI gains as a schedule
    with K_1 = 0 (the LPV family holds the LTI PID)."""
    _, first = smoke_run
    opt = [j for j in first.plan.jobs if j.role == "lpv_opt"]
    assert opt
    for job in opt:
        interp, sweep = job.depends
        assert first.plan.job(interp).role == "lpv_interp"
        assert first.plan.job(sweep).role == "lti_sweep"
        starts = np.asarray(first.results[job.job_id]["result"]["start_gains"], float)
        lti = np.asarray(first.results[sweep]["result"]["gains"], float)
        assert starts.shape == (2, 6)
        np.testing.assert_allclose(starts[1, 1::2], 0.0, atol=1e-9 * np.max(np.abs(lti)))
        assert starts[1, 0] == pytest.approx(lti[0], rel=0.05)  # K_P (moved in from an
        # edge of the box at most as every start is, START_INSET)


def test_changed_optimiser_option_recomputes_only_tuning(smoke, smoke_run):
    cache, first = smoke_run
    changed = _with(smoke, optimiser__max_evaluations=40)
    again = run_study(changed, cache, n_jobs=1, progress=False)
    assert again.hits.get("fit") == 2 and "fe" not in again.misses and "cb" not in again.misses
    assert again.misses["tuning"] == len(first.plan.jobs)


def test_serial_and_parallel_runs_are_identical(smoke, smoke_run, tmp_path):
    _, first = smoke_run
    par = run_study(smoke, tmp_path / "cache", n_jobs=2, progress=False)
    assert set(par.results) == set(first.results)
    for job_id, r in first.results.items():
        a, b = r["result"], par.results[job_id]["result"]
        np.testing.assert_array_equal(a["gains"], b["gains"])
        assert a["tv1"] == b["tv1"] and a["tv2"] == b["tv2"]
        np.testing.assert_array_equal(r["response"]["x_g"], par.results[job_id]["response"]["x_g"])


def _golden_values(tables) -> dict[str, float]:
    out = {}
    for name in ("table1", "table2", "table3", "table4"):
        for i, row in enumerate(tables[name]):
            for k, v in row.items():
                if isinstance(v, float) and math.isfinite(v) and (k.startswith(("K", "TV"))):
                    out[f"{name}[{i}].{k}"] = v
    return out


def test_smoke_study_end_to_end_through_the_cli(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    runner = CliRunner()
    res = runner.invoke(app, ["run", str(SMOKE), "--quiet", "--out", "run", "--cache", "cache"])
    assert res.exit_code in (0, 1), res.output
    assert "Model fit" in res.stdout  # the fit table (basis and off-grid error per radius)
    assert (tmp_path / "run" / "results.h5").is_file()
    for name in ("tables.md", "table1.csv", "tradeoff.csv", "tables.json"):
        assert (tmp_path / "run" / name).stat().st_size > 0
    rep = runner.invoke(app, ["report", "run", "--format", "json"])
    assert rep.exit_code == 0, rep.output
    tables = json.loads(rep.stdout)
    # the tables the run wrote (from memory) equal those `report` rebuilds from results.h5
    assert json.loads((tmp_path / "run" / "tables.json").read_text()) == tables
    assert set(tables) == {"table1", "table2", "table3", "table4", "tradeoff", "conclusions",
                           "failures"}
    assert len(tables["table1"]) == 2 and len(tables["table2"]) == 2
    assert [r["controller"] for r in tables["table3"]] == [
        "LTI PID", "interpolated LPV PID", "optimised LPV PID"]
    # provenance is in the results file
    meta = read_results(tmp_path / "run")["meta"]
    assert "name: smoke" in meta["study_file"] and "numpy" in json.loads(meta["packages"])
    # dry run: every stage now a hit, nothing written
    before = sorted(p.name for p in (tmp_path / "run").iterdir())
    dry = runner.invoke(app, ["run", str(SMOKE), "--dry-run", "--out", "run", "--cache", "cache"])
    assert dry.exit_code == 0
    assert "miss" not in dry.stdout and "16 of 16 stage results cached" in dry.stdout
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == before
    # golden regression values (tolerances: gains 2 %, TV 1 %; see tests/golden/README.md)
    golden = json.loads(GOLDEN.read_text())
    got = _golden_values(tables)
    assert set(got) == set(golden["values"])
    for k, v in golden["values"].items():
        tol = golden["rtol_gain"] if ".K" in k else golden["rtol_tv"]
        assert got[k] == pytest.approx(v, rel=tol, abs=golden["atol_gain"] if ".K" in k else 0), k


def test_run_exit_code_in_subprocess(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nradii: [0.0]\n")
    p = subprocess.run([sys.executable, "-m", "cddopt", "run", str(bad)], cwd=tmp_path,
                       capture_output=True, text=True, check=False)
    assert p.returncode == 2
    assert "bad.yaml:2" in p.stderr and "radii[0]" in p.stderr
    assert "Traceback" not in p.stderr
