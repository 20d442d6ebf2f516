"""`cddopt simulate` through typer's CliRunner and one real subprocess."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from cddopt.cli import app

runner = CliRunner()
GAINS = "1e5,6e5,2.3e3"
KEYS = {"inputs", "metrics", "stable", "reason", "frozen_loop", "solver_info", "wall_s",
        "model_s", "compile_s", "flags"}
METRICS = {"tv1", "tv2", "overshoot_encoder", "overshoot_gripper", "settling_time_encoder",
           "settling_time_gripper", "rms_gripper_error", "peak_force", "saturated_fraction"}


def test_simulate_step_json(tmp_path):
    # the linear loop's TV bound needs an unsaturated run of the continuous loop (the
    # bound is of its T): the idealised loop without a force limit
    study = tmp_path / "linear.yaml"
    study.write_text("extends: paper-continuous\nname: linear\n"
                     "controller: {force_limit: null}\n")
    args = ["simulate", "--radius", "0.012", "--gains", GAINS, "--length", "0.43",
            "--duration", "0.5", "--json", "--study"]
    res = runner.invoke(app, args + [str(study)])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert set(out) == KEYS
    assert set(out["metrics"]) == METRICS
    assert out["stable"] is True and out["reason"] == ""
    assert out["inputs"]["gains"] == {"KP": 1e5, "KI": 6e5, "KD": 2.3e3}
    assert out["inputs"]["reference"]["kind"] == "step"
    assert out["inputs"]["length"] == {"kind": "constant", "length": 0.43}
    fl = out["frozen_loop"]
    assert fl["stable"] and fl["tv_bound"]["lower_ok"] and fl["tv_bound"]["upper_ok"]
    assert out["wall_s"] > 0 and 1 < out["metrics"]["tv1"] < 10
    # through the drive (sampled, delayed, current loop) the frozen loop is the drive's,
    # and the continuous loop's bound, not the run's, is not given
    drive = json.loads(runner.invoke(app, args + ["paper-no-force-limit"]).stdout)
    dl = drive["frozen_loop"]
    assert drive["stable"] and "tv_bound" not in dl
    assert fl["loop"] == "as simulated"
    assert dl["loop"] == "drive" and dl["loop_sampled"] and dl["frozen_stable"]
    assert dl["drive"] == "PID sampled at 8 kHz, delay 1 sample, current loop 1000 Hz (order 1)"
    assert dl["n_crossovers"] == len(dl["crossovers"]) >= 1
    assert dl["first_crossover_hz"] == dl["crossovers"][0]["freq_hz"]
    assert dl["last_crossover_hz"] == dl["crossovers"][-1]["freq_hz"]
    assert dl["phase_margin_deg"] == min(abs(x["phase_margin_deg"]) for x in dl["crossovers"])
    assert dl["robust"] is (dl["m_s"] <= dl["ms_limit"]) and dl["robust_problem"] is None
    text = runner.invoke(app, args[:-2] + ["--study", "paper-no-force-limit"]).stdout
    assert "drive loop frozen at l = 0.43 m (PID sampled at 8 kHz" in text
    assert "frozen loop of the continuous PID" not in text


def test_simulate_sweep_reduced_and_solvers_agree():
    base = ["simulate", "--gains", GAINS, "--duration", "0.2", "--json"]
    a = json.loads(runner.invoke(app, base + ["--length-sweep"]).stdout)
    assert a["frozen_loop"] is None and a["inputs"]["reference"]["kind"] == "pulses"
    assert a["inputs"]["length"]["kind"] == "sweep"
    fast = json.loads(runner.invoke(app, base + ["--length", "0.43", "--plant",
                                                 "reduced"]).stdout)
    ref = json.loads(runner.invoke(app, base + ["--length", "0.43", "--plant", "reduced",
                                                "--solver", "reference"]).stdout)
    assert fast["metrics"]["tv2"] == pytest.approx(ref["metrics"]["tv2"], rel=1e-3)
    # the co-simulation runs the paper study's drive (8 kHz, one sample of delay, 1 kHz
    # current loop) at a macro step dividing its sample period, and agrees with fast
    at = ["--length", "0.43"]
    fast_lpv = json.loads(runner.invoke(app, base + at).stdout)
    cosim = [*at, "--solver", "cosim", "--macro-step", "6.25e-5", "--coupling",
             "gauss-seidel"]
    co = runner.invoke(app, base + cosim)
    assert co.exit_code == 0, co.output
    out = json.loads(co.stdout)
    assert out["inputs"]["coupling"] == "gauss-seidel" and out["stable"]
    assert out["inputs"]["controller"]["drive"]["delay_samples"] == 1
    assert out["metrics"]["tv2"] == pytest.approx(fast_lpv["metrics"]["tv2"], rel=1e-3)
    # and the paper's continuous loop (paper-continuous) as before
    cont = runner.invoke(app, base + cosim[:-4] + ["--study", "paper-continuous"])
    assert cont.exit_code == 0, cont.output
    # a macro step that does not divide the sample period: exit 2, one line saying why
    refused = runner.invoke(app, base + [*at, "--solver", "cosim", "--macro-step", "1e-4"])
    err = refused.stderr.strip().splitlines()[-1]
    assert refused.exit_code == 2 and "Traceback" not in refused.output
    assert err.startswith("error: macro_step (--macro-step) H = 0.0001 s does not divide")
    assert "T_s = 0.000125 s" in err and "0.000125, 6.25e-05, 4.16667e-05" in err


def test_simulate_lpv_controller_and_human_output():
    res = runner.invoke(app, ["simulate", "--controller", "lpv", "--gains",
                              "1e5,0,6e5,0,2.3e3,0", "--length", "0.43", "--duration", "0.2"])
    assert res.exit_code == 0, res.output
    # through the shipped study's drive: the drive's loop, no TV bound of the ideal loop
    assert "TV1 (encoder)" in res.stdout and "drive loop frozen at l = 0.43 m" in res.stdout
    assert "M_T <= TV1" not in res.stdout
    ideal = runner.invoke(app, ["simulate", "--controller", "lpv", "--gains",
                                "1e5,0,6e5,0,2.3e3,0", "--length", "0.43", "--duration",
                                "0.2", "--study", "paper-continuous"])
    assert ideal.exit_code == 0, ideal.output
    assert "M_T <= TV1" in ideal.stdout and "drive loop" not in ideal.stdout


@pytest.mark.parametrize("args, message", [
    (["--gains", "1,2"], "needs 3 gains"),
    (["--gains", "a,b,c"], "comma-separated"),
    (["--gains", GAINS, "--length", "0.7"], "outside the range"),
    (["--gains", GAINS, "--length", "0.4", "--length-sweep"], "either"),
    (["--gains", GAINS, "--plant", "reduced"], "constant --length"),
    (["--gains", GAINS, "--solver", "rk45"],
     "--solver must be 'fast', 'reference' or 'cosim', got 'rk45'"),
    (["--gains", GAINS, "--duration", "-1"], "--duration"),
    (["--gains", GAINS, "--reference", "ramp"], "--reference"),
    (["--gains", GAINS, "--radius", "-0.01"], "radius"),
    ([], "--gains is required"),
], ids=["ngains", "nan", "length", "both", "reduced", "solver", "duration", "ref", "radius",
        "nogains"])
def test_simulate_bad_options_exit_2_one_line(args, message):
    res = runner.invoke(app, ["simulate", *args])
    assert res.exit_code == 2
    err = res.stderr.strip()
    assert err.startswith("error:") and message in err and "\n" not in err
    assert "Traceback" not in res.output


def test_simulate_real_subprocess_exit_codes():
    ok = subprocess.run([sys.executable, "-m", "cddopt", "simulate", "--gains", GAINS,
                         "--length", "0.43", "--duration", "0.1", "--json"],
                        capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0, ok.stderr
    assert set(json.loads(ok.stdout)) == KEYS
    bad = subprocess.run([sys.executable, "-m", "cddopt", "simulate", "--gains", GAINS,
                          "--length", "0.9"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2
    assert bad.stderr.startswith("error:") and "Traceback" not in bad.stderr


def test_simulate_setpoint_weights_and_anti_windup_options():
    # a 1 m step (the shipped unit-stroke variant) at 3 kN: saturated about half the run
    base = ["simulate", "--gains", "1e5,2e6,2.3e3", "--length", "0.4", "--duration", "0.5",
            "--force-limit", "3000", "--json", "--study", "paper-unit-stroke"]
    runs = {}
    for extra in ([], ["--no-anti-windup"], ["--setpoint-weights", "0.5,0"]):
        res = runner.invoke(app, base + extra)
        assert res.exit_code == 0, res.output
        runs[tuple(extra)] = json.loads(res.stdout)
    c = runs[("--setpoint-weights", "0.5,0")]["inputs"]["controller"]
    assert (c["setpoint_weight_p"], c["setpoint_weight_d"], c["anti_windup"]) == (0.5, 0.0, True)
    assert runs[("--no-anti-windup",)]["inputs"]["controller"]["anti_windup"] is False
    assert runs[()]["metrics"]["saturated_fraction"] > 0.4  # saturated about half the run
    # the wound-up integral overshoots more
    assert (runs[("--no-anti-windup",)]["metrics"]["overshoot_encoder"]
            > runs[()]["metrics"]["overshoot_encoder"])
    for bad in ("1.5,0", "0.5", "a,b"):
        res = runner.invoke(app, base + ["--setpoint-weights", bad])
        assert res.exit_code == 2 and "setpoint" in res.output, (bad, res.output)


def test_without_a_study_the_shipped_paper_study_gives_every_default():
    """The issue's command: no --study, yet the paper's 2 kN limit, c = 0 and 0.1 m
    stroke apply, one stderr line says so, and TV2 is the paper run's (Table II, 12 mm
    LTI: the same gains give the same design)."""
    from cddopt.study.schema import load_study

    paper = load_study("paper")
    args = ["simulate", "--radius", "0.012", "--gains", "700196.44,19016360.7,14573.38",
            "--reference", "pulses", "--json"]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    c = out["inputs"]["controller"]
    assert c["force_limit"] == paper.controller.force_limit == 2000.0
    assert (c["setpoint_weight_p"], c["setpoint_weight_d"]) == (1.0, 0.0)
    assert out["inputs"]["reference"]["amplitude"] == 0.1
    assert out["metrics"]["peak_force"] <= 2000.0 * (1 + 1e-12) and out["flags"] == []
    line = [ln for ln in res.stderr.splitlines() if ln.startswith("defaults")]
    assert len(line) == 1 and "'paper'" in line[0] and "F_max 2000 N" in line[0] \
        and "c = 0" in line[0] and "stroke 0.1 m" in line[0] and "basis auto" in line[0]
    with_study = runner.invoke(app, args[:-1] + ["--study", "paper", "--json"])
    assert json.loads(with_study.stdout)["metrics"] == out["metrics"]
    assert "defaults" not in with_study.stderr


def test_a_peak_force_above_the_study_limit_is_flagged():
    args = ["simulate", "--gains", "700196.44,19016360.7,14573.38", "--reference", "pulses",
            "--force-limit", "1e6"]
    out = json.loads(runner.invoke(app, args + ["--json"]).stdout)
    assert out["metrics"]["peak_force"] > 2000.0
    assert len(out["flags"]) == 1 and "exceeds the force limit 2000 N" in out["flags"][0]
    text = runner.invoke(app, args).stdout
    assert "FLAG: peak force" in text


DRIVE_STUDY = """\
extends: smoke
name: drive-margins
radii: [0.012]
controller:
  sample_period: 1.25e-4
  drive: {delay_samples: 1, current_loop_bandwidth_hz: 1000.0, current_loop_order: 2,
          lowpass: {freq_hz: 1500.0}}
studies:
  table1: {lengths: [0.33, 0.53]}
  table2: {enabled: false}
  table3: {enabled: false}
  table4: {enabled: false}
optimiser: {max_evaluations: 10}
"""


def test_simulate_gives_the_tables_drive_loop_margins_of_a_table1_design(tmp_path):
    """simulate of a Table I design at its length through the study's drive prints the
    drive loop's margins of the tables (`show`, results.h5) to 1e-9 (a pipeline run of
    two Table I designs with 10 simulations each: ~4 s)."""
    from cddopt.study.pipeline import run_study
    from cddopt.study.results import build_results_payload, read_results, write_results
    from cddopt.study.schema import load_study

    study = tmp_path / "drive-margins.yaml"
    study.write_text(DRIVE_STUDY)
    run = run_study(load_study(study), tmp_path / "cache", n_jobs=1, progress=False)
    write_results(tmp_path / "run", build_results_payload(run, DRIVE_STUDY))
    job = "r0.012/lti_fixed/l0.33"
    shown = json.loads(runner.invoke(app, ["show", str(tmp_path / "run"), job,
                                           "--json"]).stdout)
    margins = read_results(tmp_path / "run")["jobs"][job.replace("/", "__")]["margins"]
    stored = dict(zip(margins["worst_columns"].split(","), margins["worst"], strict=True))
    gains = ",".join(repr(v) for v in shown["gains"].values())
    res = runner.invoke(app, ["simulate", "--study", str(study), "--radius", "0.012",
                              "--gains", gains, "--length", "0.33", "--json"])
    assert res.exit_code == 0, res.output
    dl = json.loads(res.stdout)["frozen_loop"]
    assert dl["loop"] == "drive"
    keys = ("first_crossover_hz", "last_crossover_hz", "n_crossovers", "gain_margin_db",
            "phase_margin_deg", "delay_margin_s", "m_s", "m_t")
    for k in keys:
        for table in (shown["metrics"], stored):
            want = float(table[k])
            assert dl[k] == pytest.approx(want, rel=1e-9, abs=0 if math.isfinite(want)
                                          else None), (k, dl[k], want)
    assert dl["frozen_stable"] == bool(stored["frozen_stable"])
