"""Design-space studies: schema, plan, Pareto fronts, shards (union == full run, a
missing shard reported) and the dask backend (== serial)."""

from __future__ import annotations

import json
import math
import pathlib

import numpy as np
import pytest
from typer.testing import CliRunner

from cddopt.cli import app
from cddopt.study.design_space import SETTLE, pareto_front
from cddopt.study.errors import StudyFileError
from cddopt.study.pipeline import plan_chains, plan_study, run_study, shard_radii
from cddopt.study.results import build_results_payload, merge_results, read_results
from cddopt.study.schema import Study, load_study

ROOT = pathlib.Path(__file__).resolve().parents[1]

TINY = """\
name: tiny-ds
radii: [0.010, 0.012, 0.016]
nominal_radius: 0.012
model:
  fem: {n_elements: 12}
  grid: {n_lengths: 4, min_length: 0.33, max_length: 0.53}
trajectories:
  step:
    reference: {kind: step}
    duration: 0.2
  pulses:
    reference: {kind: pulses, amplitude: 1.0, period: 0.4, duty: 0.5, count: 1}
    length: {kind: sweep}
    duration: 0.4
  fast:
    reference: {kind: pulses, amplitude: 1.0, period: 0.2, duty: 0.5, count: 2}
    length: {kind: sweep}
    duration: 0.4
studies:
  table1: {enabled: false, lengths: [0.33, 0.53]}
  table2: {enabled: false}
  table3: {enabled: false}
  table4: {enabled: false}
design_space:
  trajectories: [pulses, fast]
  controllers: [lti, lpv]
  variations:
    - {name: E+10, scale: {youngs_modulus: 1.1}}
    - {name: frame-soft, scale: {frame_stiffness: 0.5}}
optimiser: {max_evaluations: 20}
jobs: 1
"""


@pytest.fixture(scope="module")
def tiny_file(tmp_path_factory) -> pathlib.Path:
    p = tmp_path_factory.mktemp("ds") / "tiny.yaml"
    p.write_text(TINY)
    return p


@pytest.fixture(scope="module")
def tiny(tiny_file) -> Study:
    return load_study(tiny_file)


# --------------------------------------------------------------------------- schema
def _load_text(tmp_path, text: str) -> Study:
    p = tmp_path / "s.yaml"
    p.write_text(text)
    return load_study(p)


@pytest.mark.parametrize("old, new, where, needle", [
    ("youngs_modulus: 1.1}", "young_modulus: 1.1}", "s.yaml:28:", "did you mean 'youngs_modulus'"),
    ("frame_stiffness: 0.5}", "damping_ratio: 200.0}", "s.yaml:29:", "allowed range"),
    ("[pulses, fast]", "[pulses, fats]", "s.yaml:25:", "did you mean 'fast'"),
    ("name: frame-soft", "name: E+10", "s.yaml:29:", "appears twice"),
    ("[lti, lpv]", "[lti, pid]", "s.yaml:26:", "design_space.controllers"),
])
def test_bad_design_space_is_located(tmp_path, old, new, where, needle):
    assert old in TINY
    with pytest.raises(StudyFileError) as e:
        _load_text(tmp_path, TINY.replace(old, new))
    assert where in str(e.value) and needle in str(e.value), str(e.value)


# --------------------------------------------------------------------------- plan
def test_plan_counts_ids_and_variant_keys(tiny):
    plan = plan_study(tiny)
    n_r, n_t, n_v = 3, 2, 2
    # per radius: 2 fixed-length LTI starts, per trajectory LTI + interp + opt;
    # per design and variation one evaluation
    assert len(plan.designs) == n_r * n_t * 3
    assert len(plan.jobs) == n_r * (2 + n_t * 3) + len(plan.designs) * n_v
    assert len({j.job_id for j in plan.jobs}) == len(plan.jobs)
    assert len({j.key for j in plan.jobs}) == len(plan.jobs)
    for r in tiny.radii:
        nominal = plan.model_keys[r]
        # a stiffness variation is a new FE model; a frame variation keeps the beam model
        assert plan.variant_model_keys[(r, "E+10")]["fe"] != nominal["fe"]
        assert plan.variant_model_keys[(r, "frame-soft")] == nominal
    robust = [j for j in plan.jobs if j.role == "robust"]
    assert {j.variant for j in robust} == {"E+10", "frame-soft"}
    assert all(j.depends[0] in {d["job_id"] for d in plan.designs} for j in robust)


def test_design_space_reuses_paper_jobs(tiny):
    data = tiny.model_dump()
    for t in ("table1", "table2", "table3", "table4"):
        data["studies"][t]["enabled"] = True
    both = Study.model_validate(data)
    plan = plan_study(both)
    assert len({j.key for j in plan.jobs}) == len(plan.jobs)  # nothing planned twice
    ids = {d["job_id"] for d in plan.designs if d["trajectory"] == "pulses"}
    assert "r0.012/lti_sweep" in ids and "r0.012/lpv_opt" in ids  # the Table II/III jobs


def test_shards_partition_the_radii(tiny):
    for n in (1, 2, 3, 5):
        parts = [shard_radii(tiny, i, n) for i in range(1, n + 1)]
        flat = [r for p in parts for r in p]
        assert sorted(flat) == sorted(tiny.radii) and len(flat) == len(set(flat))
    assert shard_radii(tiny, 2, 3) == [0.012]
    with pytest.raises(ValueError, match="1 <= i <= N"):
        shard_radii(tiny, 4, 3)


def _check_schedule(jobs, waves):
    """Every job once; each dependency earlier in its chain or in an earlier wave."""
    where = {}
    for w, wave in enumerate(waves):
        for c, chain in enumerate(wave):
            for k, job in enumerate(chain):
                assert job.job_id not in where
                where[job.job_id] = (w, c, k)
    assert set(where) == {j.job_id for j in jobs}
    for job in jobs:
        w, c, k = where[job.job_id]
        for d in job.depends:
            if d not in where:
                continue  # outside the planned set (another shard's job)
            dw, dc, dk = where[d]
            assert dw < w or (dw == w and dc == c and dk < k), (job.job_id, d)
    return where


@pytest.mark.parametrize("tables", [False, True])
def test_chain_schedule_respects_dependencies(tiny, tables):
    data = tiny.model_dump()
    for t in ("table1", "table2", "table3", "table4"):
        data["studies"][t]["enabled"] = tables
    study = Study.model_validate(data)
    jobs = plan_study(study).jobs
    waves = plan_chains(jobs)
    where = _check_schedule(jobs, waves)
    assert len(waves) == 2
    # what a later chain waits for: the dependencies of a job that starts a chain, and
    # the dependencies of an optimised schedule but the interpolation it follows
    needed = {d for j in jobs if len(j.depends) > 1
              for d in (j.depends[1:] if j.role == "lpv_opt" else j.depends)}
    # the first wave holds only what the second waits for (the fixed-length starts of
    # the interpolations, the LTI designs the optimised schedules also start from) ...
    assert {chain[0].job_id for chain in waves[0]} == needed
    assert all(j.job_id in needed or j.role == "robust" for c in waves[0] for j in c)
    # ... an optimised schedule runs right after its interpolation, in its chain
    for j in jobs:
        if j.role == "lpv_opt":
            w, c, k = where[j.job_id]
            assert where[j.depends[0]] == (w, c, k - 1) and len(j.depends) == 2
    # ... a chain nothing waits for (an LTI design not started from) is in the last
    assert all(where[j.job_id][0] == 1 for j in jobs if j.role == "lti_sweep"
               and j.job_id not in needed)
    # a robustness evaluation runs in the chain of its design, right after it or later
    for j in jobs:
        if j.role == "robust":
            assert where[j.job_id][:2] == where[j.depends[0]][:2]
    # within a wave the LPV chains (an LM tuning of the schedule each) come first
    roots = [chain[0].role for chain in waves[1]]
    n_lpv = roots.count("lpv_interp")
    assert n_lpv > 0 and roots[:n_lpv] == ["lpv_interp"] * n_lpv


def test_chain_schedule_of_a_shard(tiny):
    jobs = [j for j in plan_study(tiny).jobs if j.radius in shard_radii(tiny, 2, 3)]
    _check_schedule(jobs, plan_chains(jobs))


# --------------------------------------------------------------------------- Pareto
def test_pareto_front_textbook_example():
    pts = [(1, 5), (2, 3), (3, 4), (4, 1), (2, 3), (5, 5), (math.inf, 0.0)]
    assert pareto_front(pts) == [True, True, False, True, True, False, False]


@pytest.mark.parametrize("seed", range(5))
def test_pareto_front_is_the_non_dominated_set(seed):
    rng = np.random.default_rng(seed)
    pts = [tuple(p) for p in rng.integers(0, 8, size=(40, rng.integers(2, 4)))]
    front = pareto_front(pts)

    def dominates(q, p):
        return all(a <= b for a, b in zip(q, p, strict=False)) and q != p

    on = [p for p, f in zip(pts, front, strict=False) if f]
    off = [p for p, f in zip(pts, front, strict=False) if not f]
    assert on and not any(dominates(q, p) for q in on for p in on)
    assert all(any(dominates(q, p) for q in on) for p in off)


# --------------------------------------------------------------------------- runs
def _gains(results) -> dict[str, list[float]]:
    return {k: list(map(float, j["result"]["gains"])) for k, j in results["jobs"].items()
            if j.get("done")}


@pytest.fixture(scope="module")
def full_run(tiny, tiny_file, tmp_path_factory):
    """The tiny study through the CLI, serial: the run folder and its JSON tables."""
    base = tmp_path_factory.mktemp("full")
    res = CliRunner().invoke(app, ["run", str(tiny_file), "-q", "--out", str(base / "run"),
                                   "--cache", str(base / "cache")])
    assert res.exit_code in (0, 1), res.output
    rep = CliRunner().invoke(app, ["report", str(base / "run"), "--format", "json"])
    return base, json.loads(rep.stdout)


def test_full_run_has_design_space_tables(tiny, full_run):
    _, tables = full_run
    plan = plan_study(tiny)
    assert len(tables["design_space"]) == len(plan.designs)
    assert len(tables["robustness"]) == len(plan.designs) * 2
    assert not tables["table1"] and not tables["tradeoff"]  # the paper's tables are off
    done = [r for r in tables["design_space"] if r["status"] != "missing"]
    assert done, tables["failures"]
    for r in done:
        assert r["worst TV2"] >= r["TV2"] - 1e-12  # the nominal plant is one of the cases
        assert r["beam mass [kg]"] == pytest.approx(7800 * math.pi * r["radius [m]"] ** 2 * 0.53)
    for traj in ("pulses", "fast"):
        rows = [r for r in done if r["trajectory"] == traj]
        # only credible designs compete (a position loop, every move reached, ...)
        flags = pareto_front([(r["TV1"], r["TV2"]) if r["credible"] else (math.inf, math.inf)
                              for r in rows])
        assert flags == [r["front TV1-TV2"] for r in rows]
        assert not any(r["front TV1-TV2"] or r["front mass-TV2"] for r in rows
                       if not r["credible"])
        for r in rows:  # credible: it fails at most the TV2 limit itself
            assert r["credible"] == (r["meets"] or r["verdict"].startswith("TV2 ="))


@pytest.mark.slow  # 15-25 s each on 2 cores: `make test-all` runs it
def test_union_of_shards_equals_full_run(tiny_file, full_run, tmp_path):
    base, full_tables = full_run
    runner = CliRunner()
    for i in (1, 2, 3):
        res = runner.invoke(app, ["run", str(tiny_file), "-q", "--shard", f"{i}/3", "--out",
                                  str(tmp_path / "run"), "--cache", str(tmp_path / "cache")])
        assert res.exit_code in (0, 1), res.output
        assert f"shard {i}/3" in res.output
    assert sorted(p.name for p in (tmp_path / "run" / "shards").iterdir()) == [
        "shard-1-of-3.h5", "shard-2-of-3.h5", "shard-3-of-3.h5"]
    rep = runner.invoke(app, ["report", str(tmp_path / "run"), "--format", "json"])
    assert rep.exit_code == 0, rep.output  # nothing missing (failed designs are rows)
    assert json.loads(rep.stdout) == full_tables
    assert _gains(read_results(tmp_path / "run")) == _gains(read_results(base / "run"))


def test_missing_shard_is_reported(tiny, tiny_file, tmp_path):
    runner = CliRunner()
    for i in (1, 3):
        res = runner.invoke(app, ["run", str(tiny_file), "-q", "--shard", f"{i}/3", "--out",
                                  str(tmp_path / "run"), "--cache", str(tmp_path / "cache")])
        assert res.exit_code in (0, 1), res.output
    rep = runner.invoke(app, ["report", str(tmp_path / "run"), "--format", "json"])
    assert rep.exit_code == 1
    n_missing = sum(j.radius == 0.012 for j in plan_study(tiny).jobs)
    assert f"missing: {n_missing} job(s) of shard 2/3" in rep.stderr
    tables = json.loads(rep.stdout)
    missing = [f for f in tables["failures"] if f["reason"].startswith("missing")]
    assert len(missing) == n_missing and all("/r0.012/" in f["job"] for f in missing)
    assert all(r["status"] == "missing" for r in tables["design_space"]
               if r["radius [m]"] == 0.012)


@pytest.mark.slow  # 15-25 s each on 2 cores: `make test-all` runs it
def test_shards_of_other_studies_do_not_merge(tiny, tiny_file, tmp_path):
    res = CliRunner().invoke(app, ["run", str(tiny_file), "-q", "--shard", "2/3", "--out",
                                   str(tmp_path / "run"), "--cache", str(tmp_path / "cache")])
    assert res.exit_code in (0, 1), res.output
    other = tmp_path / "other.yaml"
    other.write_text(TINY.replace("max_evaluations: 20", "max_evaluations: 21"))
    res = CliRunner().invoke(app, ["run", str(other), "-q", "--shard", "1/3", "--out",
                                   str(tmp_path / "run"), "--cache", str(tmp_path / "cache")])
    assert res.exit_code == 3 and "--force" in res.stderr  # refused: nothing overwritten
    trees = [build_results_payload(run_study(s, tmp_path / "cache", shard=(1, 3)), "")
             for s in (tiny, load_study(other))]
    with pytest.raises(ValueError, match="different studies"):
        merge_results(trees, ["a.h5", "b.h5"])


@pytest.mark.parametrize("args, needle", [
    (["--shard", "0/3"], "--shard must be i/N"),
    (["--shard", "4/3"], "--shard must be i/N"),
    (["--shard", "two"], "--shard must be i/N"),
    (["--backend", "ray"], "--backend must be loky or dask"),
    (["--scheduler", "tcp://127.0.0.1:8786"], "--scheduler needs --backend dask"),
])
def test_bad_run_options(tiny_file, tmp_path, args, needle):
    res = CliRunner().invoke(app, ["run", str(tiny_file), *args, "--out", str(tmp_path / "o"),
                                   "--cache", str(tmp_path / "c")])
    assert res.exit_code == 2 and needle in res.stderr, res.output
    assert not (tmp_path / "o").exists()


def test_unreachable_scheduler_is_a_clear_error():
    from cddopt.study.runner import BackendError, dask_cluster

    pytest.importorskip("distributed")
    with pytest.raises(BackendError, match="cannot connect to the dask scheduler"):
        with dask_cluster("tcp://127.0.0.1:9", 1, connect_timeout=1.0):
            pass


@pytest.mark.slow  # 15-25 s each on 2 cores: `make test-all` runs it
def test_dask_local_cluster_equals_serial(tiny_file, full_run, tmp_path):
    pytest.importorskip("distributed")
    base, full_tables = full_run
    res = CliRunner().invoke(app, ["run", str(tiny_file), "--backend", "dask", "-j", "2",
                                   "--out", str(tmp_path / "run"),
                                   "--cache", str(tmp_path / "cache")])
    assert res.exit_code in (0, 1), res.output
    assert "2 worker(s)" in res.stderr
    got, want = read_results(tmp_path / "run"), read_results(base / "run")
    assert _gains(got) == _gains(want)  # bit-identical gains
    rep = CliRunner().invoke(app, ["report", str(tmp_path / "run"), "--format", "json"])
    assert json.loads(rep.stdout) == full_tables


# --------------------------------------------------------------------------- figures, HTML
def test_pareto_figures_plot_the_table_values(full_run):
    from cddopt.study.figures import _design_space_figures

    base, tables = full_run
    figs = {f.name: f for f in _design_space_figures(read_results(base / "run"))}
    assert set(figs) == {"pareto_pulses", "pareto_fast", "settle_pulses", "settle_fast"}
    for traj in ("pulses", "fast"):
        # settle time against beam mass and RMS force: the table's values
        settle = figs[f"settle_{traj}"].lines()
        for r in tables["design_space"]:
            gid = f"ds-settle:beam mass [kg]:{r['job']}"
            if r["trajectory"] == traj and gid in settle:
                assert settle[gid].get_ydata()[0] == r[SETTLE]
                assert settle[f"ds-settle:RMS force [N]:{r['job']}"].get_xdata()[0] == \
                    r["RMS force [N]"]
        lines = figs[f"pareto_{traj}"].lines()
        rows = [r for r in tables["design_space"] if r["trajectory"] == traj
                and r["TV1"] is not None and r["TV2"] is not None]
        assert rows
        for r in rows:
            ln = lines[f"ds-tv:{r['job']}"]
            assert (ln.get_xdata()[0], ln.get_ydata()[0]) == (r["TV1"], r["TV2"])
            ln = lines[f"ds-mass:{r['job']}"]
            assert ln.get_xdata()[0] == pytest.approx(r["beam mass [kg]"], rel=1e-12)
        front = lines["front:tv1-tv2"]
        on = sorted((r["TV1"], r["TV2"]) for r in rows if r["front TV1-TV2"])
        # the staircase passes through every front point and nothing else is a corner
        corners = set(zip(front.get_xdata()[::2], front.get_ydata()[::2], strict=True))
        assert corners == set(on)
        for ax in figs[f"pareto_{traj}"].figure.axes[:2]:
            assert "[" in ax.get_xlabel() and "[" in ax.get_ylabel()


def test_html_has_the_design_space_section(full_run, tmp_path):
    base, tables = full_run
    out = tmp_path / "r.html"
    res = CliRunner().invoke(app, ["report", str(base / "run"), "--html-path", str(out)])
    assert res.exit_code == 0, res.output
    page = out.read_text()
    assert 'id="design"' in page and "Pareto fronts" in page
    assert page.count("data:image/png;base64,") >= 2  # the two pareto figures at least
    # the summary speaks of each trajectory, not of an (empty) paper trade-off
    assert "<b>pulses</b>" in page and "<b>fast</b>" in page
    assert "No design of this run has finite TV1" not in page


def test_one_settle_time_on_the_page_and_the_recommendation_reads_it():
    """The design space has one settle time, the tables' move-and-settle one: the 2 %
    band columns of metrics.time_metrics are not columns; the recommendation picks by it,
    and when no design settles every move, by the fewest moves that never settle."""
    from cddopt.study.design_space import _metric_columns
    from cddopt.study.html import design_recommendation
    from cddopt.study.rows import SETTLE_COLUMNS

    cols = _metric_columns({"settling_time_encoder": 0.3, "settling_time_gripper": 0.4,
                            "peak_force": 10.0})
    assert not any("settl" in c for c in cols) and "peak force [N]" in cols
    assert SETTLE == SETTLE_COLUMNS[0] == "settle worst [s]"

    def row(r, t, never, tv2):
        return {"radius [m]": r, "controller": "LTI PID", "beam mass [kg]": 100 * r,
                "TV2": tv2, "RMS force [N]": 500.0, SETTLE: t,
                SETTLE_COLUMNS[2]: f"{never} of 10", "meets": True,
                "meets on every plant": True}

    settled = [row(0.010, 0.20, 0, 1.5), row(0.012, 0.15, 0, 1.6), row(0.014, math.nan, 3, 1.0)]
    assert design_recommendation(settled).startswith("12 mm with the LTI PID")
    assert "settles in 0.15 s" in design_recommendation(settled)
    unsettled = [row(0.010, math.nan, 5, 1.1), row(0.012, math.nan, 2, 1.3),
                 row(0.014, math.nan, 2, 1.2)]
    text = design_recommendation(unsettled)
    assert text.startswith("14 mm with the LTI PID") and "none settles every move" in text
    assert "2 of 10 moves never settle" in text


def test_every_drill_down_has_its_drive_loop_and_margins(full_run, tmp_path):
    """Each design's drill-down holds its L/S/T and margins-against-l sketches inline,
    and the curves are the table's loop: the peak of |S| drawn is the table's M_S (the
    worst over the frozen grid) to the drawing grid's resolution, never above it."""
    import numpy as np

    from cddopt.study.html import _loop_parts, render_html
    from cddopt.study.loop_figures import design_loop_curves
    from cddopt.study.report import build_tables

    base, _ = full_run
    results = read_results(base / "run")
    tables = build_tables(results)
    page = render_html(results, tables, [], {})
    rows = [r for r in tables["design_space"] if r["status"] != "missing"]
    assert rows
    for r in rows:
        block = page.split(f'<details id="design-{r["job"]}">', 1)[1].split("</details>")[0]
        assert "The drive's loop: |L| solid" in block and block.count("<svg") >= 2, r["job"]
        assert "Margins against the free length" in block
        assert "http" not in block.replace('xmlns="http://www.w3.org/2000/svg"', "")
    models, frame, wd, drive = _loop_parts(results)
    checked = 0
    for r in rows:
        if r["M_S"] is None or r["M_S at l [m]"] is None:
            continue
        job = results["jobs"][r["job"].replace("/", "__")]
        m = next(v for rad, v in models.items() if math.isclose(rad, r["radius [m]"]))
        curves = design_loop_curves(job, m, frame, wd, drive)
        assert [c[0] for c in curves] == list(m.lengths)
        peak = max(float(np.max(np.abs(1.0 / (1.0 + L)))) for _, _, L in curves)
        assert peak <= r["M_S"] * (1 + 1e-9)
        at = [c for c in curves if math.isclose(c[0], r["M_S at l [m]"])]
        if at:  # the worst length is one of the drawn ones: its peak is the table's
            assert float(np.max(np.abs(1.0 / (1.0 + at[0][2])))) == pytest.approx(
                r["M_S"], rel=0.03)
            checked += 1
    assert checked, "no design's worst length is drawn"
