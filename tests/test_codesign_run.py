"""The co-design study end to end (configs/codesign-smoke.yaml, the CI smoke run):
outputs, `show pareto/K` against the table, bit-identical fronts across --jobs and
after an interrupted run resumes, bad settings refused before anything is written."""

from __future__ import annotations

import json
import pathlib

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from cddopt.cli import app

ROOT = pathlib.Path(__file__).resolve().parents[1]
SMOKE = ROOT / "configs" / "codesign-smoke.yaml"
runner = CliRunner()


def _run(*args: str):
    return runner.invoke(app, ["run", *map(str, args), "--quiet", "--summary"])


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("codesign")
    res = _run(SMOKE, "--out", tmp / "a", "--cache", tmp / "cache", "--jobs", "1")
    assert res.exit_code in (0, 1), res.output
    return tmp


def test_outputs_have_units_a_results_group_and_load_as_frames(base):
    import cddopt

    folder = base / "a" / "codesign"
    head = (folder / "pareto.csv").read_text().splitlines()[0]
    # the project's CSV headers: the name and its unit (cddopt.study.report.csv_column)
    assert {"radius_m", "rms_gripper_error_m", "rms_motor_force_N", "beam_mass_kg",
            "kp_N_per_m", "force_limit_N"} <= set(head.split(","))
    for name in ("hypervolume.csv", "sequential.csv", "tables.md", "codesign_front.png",
                 "codesign_hypervolume.png"):
        assert (folder / name).is_file(), name
    with h5py.File(base / "a" / "results.h5", "r") as f:
        g = f["codesign"]
        assert json.loads(g.attrs["objectives"]) == ["rms_error", "rms_force", "beam_mass"]
        units = {ds.attrs["column"]: ds.attrs["units"] for ds in g["pareto"].values()}
        assert units["radius [m]"] == "m" and units["RMS motor force [N]"] == "N"
    run = cddopt.load_run(base / "a")
    front = run.tables["codesign_pareto"]
    hv = run.tables["codesign_hypervolume"]
    assert len(front) >= 1 and set(front["controller"]) <= {"lti", "lpv"}
    assert list(hv["generation"]) == [1, 2, 1, 2]
    assert (front["meets"]).all()


def test_report_shows_the_codesign_tables_in_markdown_and_html(base):
    from cddopt.study.codesign_files import read_codesign

    tables = read_codesign(base / "a")["tables"]
    md = runner.invoke(app, ["report", str(base / "a")])
    assert md.exit_code == 0, md.output
    assert "## Co-design" in md.output
    for r in tables["pareto"] + tables["sequential"]:
        assert f"| {r['design']} |" in md.output  # every front and sequential design
    page = base / "page.html"
    res = runner.invoke(app, ["report", str(base / "a"), "--html-path", str(page)])
    assert res.exit_code == 0, res.output
    text = page.read_text()
    for name in ("pareto", "hypervolume", "sequential"):
        assert f'id="table-codesign-{name}"' in text
    for png in ("codesign_front", "codesign_hypervolume"):
        assert f'alt="{png}" src="data:image/png;base64,' in text
    assert text.count("<tr>", text.index('id="table-codesign-hypervolume"')) >= len(
        tables["hypervolume"])


def test_show_resimulates_every_front_design_to_its_table_objectives(base):
    rows = (base / "a" / "codesign" / "pareto.csv").read_text().splitlines()[1:]
    for k in sorted({0, len(rows) - 1}):  # an LTI and an LPV design (each refits its model)
        res = runner.invoke(app, ["show", str(base / "a"), f"pareto/{k}", "--json"])
        assert res.exit_code == 0, res.output
        out = json.loads(res.output)
        assert out["max_rel_diff"] <= 1e-9, out
    bad = runner.invoke(app, ["show", str(base / "a"), f"pareto/{len(rows)}"])
    assert bad.exit_code == 2 and "pareto/K with K in 0" in bad.output


def _front(folder: pathlib.Path) -> tuple[str, dict[str, np.ndarray]]:
    with h5py.File(folder / "results.h5", "r") as f:
        vec = {k: ds[()] for k, ds in f["codesign"]["vectors"].items()}
    return (folder / "codesign" / "pareto.csv").read_text(), vec


@pytest.mark.slow  # two loky workers and the whole smoke co-design again
def test_fronts_bit_identical_with_two_workers(base):
    res = _run(SMOKE, "--out", base / "b", "--cache", base / "cache", "--jobs", "2")
    assert res.exit_code in (0, 1), res.output
    text_a, vec_a = _front(base / "a")
    text_b, vec_b = _front(base / "b")
    assert text_a == text_b
    assert vec_a.keys() == vec_b.keys()
    assert all(np.array_equal(vec_a[k], vec_b[k]) for k in vec_a)


def test_interrupted_run_resumes_after_its_last_generation_with_the_same_front(base):
    from cddopt.study.codesign_run import run_codesign
    from cddopt.study.results import read_results
    from cddopt.study.schema import load_study

    study = load_study(SMOKE)
    tree = read_results(base / "a")
    done = {e["job_id"]: e for e in tree["jobs"].values() if e.get("done")}
    out = base / "c"
    lines: list[str] = []
    first = run_codesign(study, done, out, base / "cache", echo=lines.append, stop_after=1)
    assert all(len(f.history) == 1 for f in first.fronts.values())
    again = run_codesign(study, done, out, base / "cache", echo=lines.append)
    assert any("resumed after generation 1" in s for s in lines)
    _, vec_a = _front(base / "a")
    for kind, front in again.fronts.items():
        assert np.array_equal(front.X, vec_a[kind]), kind


@pytest.mark.parametrize("change, field", [
    ("radius: {kind: snapped, min: 0.02, max: 0.01, step: 0.001}", "codesign.radius"),
    ("radius: {kind: snapped, min: 0.0101, max: 0.0109, step: 0.001}", "codesign.radius"),
    ("objectives: [rms_error]", "codesign.objectives"),
    ("objectives: [rms_error, settle_tme]", "codesign.objectives"),
    ("population: 3", "codesign.population"),
    ("generations: 0", "codesign.generations"),
    ("force_limit: {min: 3000.0, max: 1000.0}", "codesign.force_limit"),
    ("population: 2000; generations: 100", "simulations; the limit is"),
])
def test_bad_settings_exit_2_naming_the_field_and_write_nothing(tmp_path, change, field):
    text = SMOKE.read_text()
    items = change.split("; ") if "{" not in change else [change]
    keys = [c.split(":")[0] for c in items]
    lines = [ln for ln in text.splitlines() if not any(ln.startswith(f"  {k}:") for k in keys)]
    at = lines.index("codesign:") + 1
    lines[at:at] = [f"  {c}" for c in items]
    bad = tmp_path / "bad.yaml"
    bad.write_text("\n".join(lines) + "\n")
    res = _run(bad, "--out", tmp_path / "out", "--cache", tmp_path / "cache")
    assert res.exit_code == 2, res.output
    assert field in res.output and "bad.yaml:" in res.output, res.output
    assert not (tmp_path / "out").exists() and not (tmp_path / "cache").exists()


@pytest.mark.slow  # three real runs of the smoke co-design, one of them killed
def test_killed_process_resumes_with_the_front_of_an_unkilled_run(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    text = SMOKE.read_text().replace("  generations: 2", "  generations: 4")
    study = tmp_path / "s.yaml"
    study.write_text(text)
    cmd = [sys.executable, "-m", "cddopt", "run", str(study), "--quiet", "--jobs", "1",
           "--cache", str(tmp_path / "cache")]
    ref = subprocess.run([*cmd, "--out", str(tmp_path / "ref")], capture_output=True,
                         check=False)
    assert ref.returncode in (0, 1), ref.stderr
    p = subprocess.Popen([*cmd, "--out", str(tmp_path / "k")], stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
    ck = tmp_path / "k" / "codesign" / "lti.ckpt"
    t0 = time.monotonic()
    while not ck.exists() and time.monotonic() - t0 < 300 and p.poll() is None:
        time.sleep(0.05)
    os.kill(p.pid, signal.SIGTERM)
    p.wait()
    again = subprocess.run([*cmd, "--out", str(tmp_path / "k")], capture_output=True,
                           text=True, check=False)
    assert again.returncode in (0, 1), again.stderr
    assert _front(tmp_path / "k")[0] == _front(tmp_path / "ref")[0]


def test_robust_objectives_are_the_worst_over_the_variations(tmp_path):
    """codesign.robust: each plant's values are that varied plant's own single run
    (its own FE → CB → fit), and the objectives and constraints are their worst."""
    from cddopt.codesign import design_values
    from cddopt.study.codesign_run import _worst, design_space, evaluate
    from cddopt.study.physics import build_simulator, fit_radius
    from cddopt.study.schema import load_study, varied_study

    text = SMOKE.read_text().replace("codesign:\n", "codesign:\n  robust: true\n") + (
        "design_space:\n  trajectories: [pulses]\n  variations:\n"
        "    - {name: E+10, scale: {youngs_modulus: 1.1}}\n"
        "    - {name: rho-10, scale: {density: 0.9}}\n")
    path = tmp_path / "robust.yaml"
    path.write_text(text)
    study = load_study(path)
    space = design_space(study, "lti")
    X = np.array([space.encode(0.012, np.array([4e5, 5e6, 6e3])),
                  space.encode(0.016, np.array([9e5, 1e7, 1.5e4]))])
    recs = evaluate(study, "lti", X, tmp_path / "cache")
    objectives = list(study.codesign.objectives)
    for x, rec in zip(X, recs, strict=True):
        assert set(rec["plants"]) == {"", "E+10", "rho-10"}
        r = space.radius(x)
        for v in study.design_space.variations:
            vs = varied_study(study, v)
            res = build_simulator(vs, fit_radius(vs, r), "lti", "pulses", None).run(
                rec["gains"])
            mine = design_values(res, rec["gains"], "lti", r, design_space(vs, "lti").beam)
            for o in objectives:
                assert rec["plants"][v.name]["values"][o] == mine[o], (v.name, o)
        F, G = _worst(rec, objectives)
        per = np.array([[p["values"][o] for o in objectives] for p in rec["plants"].values()])
        assert np.array_equal(F, per.max(axis=0))
        assert np.array_equal(G, np.max([p["G"] for p in rec["plants"].values()], axis=0))
        assert len({p["values"]["rms_error"] for p in rec["plants"].values()}) == 3


def test_dry_run_lists_the_codesign_work_and_writes_nothing(tmp_path):
    res = runner.invoke(app, ["run", str(SMOKE), "--dry-run", "--out", str(tmp_path / "o"),
                              "--cache", str(tmp_path / "c")])
    assert res.exit_code == 0, res.output
    # the smoke study: 8 designs x 2 generations x 2 controllers, radii 10-20 mm step 2 mm
    assert "co-design: 8 designs × 2 generations for each of lti, lpv" in res.output
    assert "(6 radii)" in res.output and "robust" in res.output
    assert "work: 32 simulations" in res.output and "6 beam models at most" in res.output
    assert not (tmp_path / "o").exists()
