"""Every command's work bounded before it starts, and nonsense refused at the door
(issue 23): each case with its exit code and nothing written; the counts behind the
whole-study bound against the planner."""

from __future__ import annotations

import _untrusted_cases as cases
import pytest
from typer.testing import CliRunner

from cddopt.cli import app
from cddopt.study import schema

BOUND_CASES = [c for c in cases.CASES if c.name.startswith(("run:", "run --dry-run",
                                                            "simulate", "modes", "lpv"))
               and "FIFO" not in c.name and "tables.json" not in c.name]
#: What each refusal must name (the field or option, and the hint).
NAMED = {
    "derivative_freq_hz": "controller.derivative_freq_hz",
    "every table disabled": "studies: every table is disabled",
    "pulse amplitude 0": "trajectories.pulses.reference.amplitude",
    "step delay": "trajectories.step.reference.delay",
    "--radius 11": "did you give mm?",
    "--force-limit 2": "is it in kN?",
    "duration 800": "integration steps",
    "1000 radii": "3069000 designs",
    "--duration 1e9": "1e+13 integration steps",
    "--output-dt 1e-12": "GiB",
    "--gains 1e308": "--gains value 1 1e+308",
    "n_elements 1000": "note: the model stages take about",
}


@pytest.mark.parametrize("case", BOUND_CASES, ids=[c.name for c in BOUND_CASES])
def test_bounds_and_plausibility(case, tmp_path, monkeypatch):
    base = tmp_path
    if case.subprocess:
        out, problems = cases.run_case(case, base)
        assert out.code is not None, f"no answer within {case.timeout} s: {case.name}"
        code, text = out.code, out.stdout + out.stderr
    else:
        monkeypatch.chdir(base)
        res = CliRunner().invoke(app, case.setup(base))
        code, text = res.exit_code, res.output
        problems = case.check(base) if case.check else ""
    assert code == case.expected, text
    assert not problems, problems
    assert "Traceback" not in text and "Warning" not in text, text
    for key, needle in NAMED.items():
        if key in case.name:
            assert needle in text, text
    if code == 2:
        assert "error:" in text


def test_plant_values_are_named_with_their_line(tmp_path):
    (tmp_path / "s.yaml").write_text("name: s\nplant:\n  beam: {density: 7.8}\n")
    from cddopt.study.errors import StudyFileError

    with pytest.raises(StudyFileError, match=r"s\.yaml:3:\d+: plant\.beam\.density: 7\.8 "
                       r"kg/m³ is outside the plausible range \[100, 25000\] kg/m³.*g/cm³"):
        schema.load_study(tmp_path / "s.yaml")


@pytest.mark.parametrize("config", ["paper", "design-space", "smoke"])
def test_the_job_count_is_the_planners(config):
    """The whole-study bound counts jobs from the settings alone: equal to the planner's
    count on the shipped studies (no identical computations to merge there)."""
    from cddopt.study.pipeline import plan_study

    study = schema.load_study(cases.Path(__file__).resolve().parents[1] / "configs"
                              / f"{config}.yaml")
    assert schema.study_work(study)["jobs"] == len(plan_study(study).jobs)


def test_the_counts_follow_each_table_and_the_design_space():
    """One term per setting (a table off, a variation more, a controller less): equal to
    the planner's count, and an upper bound of it when the design space repeats a
    table's computation (the planner merges those)."""
    from cddopt.study.pipeline import plan_study

    other = {"reference": {"kind": "step", "amplitude": 0.05}, "duration": 0.3}
    base = {"name": "x", "radii": [0.01, 0.012, 0.014], "nominal_radius": 0.012,
            "trajectories": {"step": {"reference": {"kind": "step"}, "duration": 0.5},
                             "pulses": {"reference": {"kind": "pulses"},
                                        "length": {"kind": "sweep"}, "duration": 2.0},
                             "other": other}}
    var = [{"name": "a", "scale": {"density": 1.1}}, {"name": "b", "scale": {"density": 0.9}}]
    for extra, exact in (
            ({}, True), ({"studies": {"table4": {"enabled": False}}}, True),
            ({"studies": {"table1": {"enabled": False}, "table2": {"enabled": False}}}, True),
            ({"design_space": {"trajectories": ["other"], "variations": var}}, False),
            ({"design_space": {"trajectories": ["other"], "controllers": ["lti"],
                               "variations": var}}, True),
            ({"design_space": {"trajectories": ["step", "pulses"]}}, False)):
        study = schema.Study.model_validate({**base, **extra})
        counted, planned = schema.study_work(study)["jobs"], len(plan_study(study).jobs)
        assert counted == planned if exact else counted >= planned, (extra, counted, planned)


def test_simulation_problem_is_the_studys_rule():
    assert schema.simulation_problem(2.0, 1e-4, 1e-4) is None
    assert "integration steps" in schema.simulation_problem(1e5, 1e-4, 1e-4)
    assert "GiB" in schema.simulation_problem(2.0, 1e-4, 1e-12)
    limit = schema.MAX_SIMULATION_BYTES / 256 * 1e-4  # the study's longest duration, s
    assert schema.simulation_problem(0.99 * limit, 1e-4, 1e-4) is None
    assert schema.simulation_problem(1.01 * limit, 1e-4, 1e-4) is not None


def test_fe_time_estimate_grows_with_the_mesh():
    assert schema.fe_seconds(1000, 1) == pytest.approx(8.5)
    assert schema.fe_seconds(100, 39) < 10 < schema.fe_seconds(1000, 3)


def test_numerical_warnings_are_one_located_note():
    """A numpy warning under `cddopt` (its entry point installs the hook) is one line
    naming the file and line, once per place, never the raw warning with its source."""
    import subprocess
    import sys

    code = ("from cddopt.study.runner import located_warnings; located_warnings()\n"
            "import numpy as np\n"
            "for _ in range(3):\n    np.log(np.zeros(2))\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       check=True)
    lines = p.stderr.splitlines()
    assert len(lines) == 1, p.stderr
    assert lines[0].startswith("note: ") and "RuntimeWarning: divide by zero" in lines[0]
    assert ":4: " in lines[0]  # the line of the call


def test_a_numerical_warning_in_a_worker_process_is_one_located_note():
    """Jobs fanned out to loky workers install the same hook: their warnings reach the
    run's stderr as located notes, never raw (issue 23 point 4)."""
    import subprocess
    import sys

    code = ("from cddopt.study.runner import run_jobs\n"
            "def log_of_zero(job):\n"
            "    import numpy as np\n"
            "    return float(np.log(np.zeros(1))[0])\n"
            "out = run_jobs(log_of_zero, [0, 1, 2, 3], n_jobs=2, backend='loky')\n"
            "assert all(o.ok for o in out)\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert lines and all(ln.startswith("note: ") for ln in lines), p.stderr
    assert any("RuntimeWarning: divide by zero" in ln for ln in lines)
