"""`cddopt simulate --study FILE.yaml`: the model from a study file, flags override it."""

from __future__ import annotations

import json
import math
import textwrap

import numpy as np
import pytest
from typer.testing import CliRunner

from cddopt.chain import build_lpv, reduced_models
from cddopt.cli import app
from cddopt.controllers import ControllerOptions
from cddopt.model import BeamParameters, FrameCarriage
from cddopt.simulate import FastSimulator
from cddopt.trajectories import constant_length, step_reference

runner = CliRunner()
GAINS = "1e5,6e5,2.3e3"
SAME = ("metrics", "stable", "reason", "frozen_loop")


def _study(tmp_path, text: str, name: str = "s.yaml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def _json(*args: str) -> dict:
    res = runner.invoke(app, ["simulate", *args, "--json"])
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout)


def _strip(out: dict) -> dict:
    info = {k: v for k, v in out["solver_info"].items() if k != "wall_s"}
    inputs = {k: v for k, v in out["inputs"].items() if k != "study"}
    return {**{k: out[k] for k in SAME}, "solver_info": info, "inputs": inputs}


def test_study_file_equals_the_equivalent_flags(tmp_path):
    path = _study(tmp_path, """\
        name: cli-sim
        extends: paper
        radii: [0.016]
        nominal_radius: 0.016
        controller:
          derivative_freq_hz: 800.0
          force_limit: 20000.0
        """)
    for case in (["--length", "0.43", "--duration", "0.15"],
                 ["--length-sweep", "--duration", "0.2"]):
        a = _json("--study", str(path), "--gains", GAINS, *case)
        b = _json("--radius", "0.016", "--derivative-freq-hz", "800", "--force-limit",
                  "20000", "--gains", GAINS, *case)
        assert a["inputs"]["study"] == str(path)
        assert b["inputs"]["study"] == "paper (shipped defaults)"
        assert _strip(a) == _strip(b)
        assert a["inputs"]["radius"] == 0.016
        assert a["inputs"]["controller"]["force_limit"] == 20000.0
    # the sampled-data controller and the solver settings come from the study too (the
    # study's drive without its default one-sample delay: --sample-period adds no drive)
    path2 = _study(tmp_path, """\
        name: cli-sim2
        extends: paper
        controller: {sample_period: 0.0002, drive: {delay_samples: 0}}
        solver: {method: reference}
        """, "s2.yaml")
    a = _json("--study", str(path2), "--gains", GAINS, "--length", "0.43", "--duration", "0.05")
    b = _json("--sample-period", "0.0002", "--solver", "reference", "--gains", GAINS,
              "--length", "0.43", "--duration", "0.05")
    assert a["inputs"]["solver"] == "reference"
    assert a["metrics"] == b["metrics"] and a["stable"] == b["stable"]
    # a study's sample period comes with the drive's default delay of one sample
    path3 = _study(tmp_path, """\
        name: cli-sim3
        controller: {sample_period: 0.0002}
        """, "s3.yaml")
    c = _json("--study", str(path3), "--gains", GAINS, "--length", "0.43", "--duration", "0.1")
    assert c["inputs"]["controller"]["drive"]["delay_samples"] == 1
    assert c["metrics"] != _json("--sample-period", "0.0002", "--gains", GAINS, "--length",
                                 "0.43", "--duration", "0.1")["metrics"]


def test_study_plant_and_chain_settings_are_used_and_flags_override(tmp_path):
    path = _study(tmp_path, """\
        name: cli-sim3
        nominal_radius: 0.012
        plant:
          beam: {gripper_mass: 1.5}
          frame: {frame_mass: 150.0, carriage_damping: 800.0}
        model:
          fem: {n_elements: 40}
          grid: {n_lengths: 8, min_length: 0.35, max_length: 0.5}
          gripper_output: paper_double_integral   # build_lpv's default below
        controller: {derivative_freq_hz: 1200.0}
        solver: {step: 5.0e-5}
        studies: {table1: {lengths: [0.36, 0.45]}}
        """)
    out = _json("--study", str(path), "--gains", GAINS, "--length", "0.4", "--duration",
                "0.2")
    params = BeamParameters(gripper_mass=1.5)
    lpv = build_lpv(reduced_models(0.012, np.linspace(0.35, 0.5, 8), params, n_elements=40))
    sim = FastSimulator(lpv, FrameCarriage(frame_mass=150.0, carriage_damping=800.0),
                        step_reference(), constant_length(0.4),
                        ControllerOptions(derivative_omega=2 * np.pi * 1200.0), 0.2,
                        max_step=5e-5)
    m = sim.run([1e5, 6e5, 2.3e3]).metrics().as_dict()
    assert out["metrics"] == {k: None if v == math.inf else v  # JSON null: not settled
                              for k, v in m.items()}
    assert out["solver_info"]["max_step"] == pytest.approx(5e-5)
    plain = _json("--gains", GAINS, "--length", "0.4", "--duration", "0.2")
    assert plain["metrics"]["tv2"] != out["metrics"]["tv2"]
    # explicit options win over the file
    over = _json("--study", str(path), "--gains", GAINS, "--length", "0.4", "--duration",
                 "0.2", "--radius", "0.01", "--derivative-freq-hz", "900")
    assert over["inputs"]["radius"] == 0.01
    assert over["inputs"]["controller"]["derivative_omega"] == pytest.approx(2 * np.pi * 900)
    # lengths are checked against the study's grid, and the sweep spans it
    res = runner.invoke(app, ["simulate", "--study", str(path), "--gains", GAINS,
                              "--length", "0.34"])
    assert res.exit_code == 2 and "[0.35, 0.5]" in res.stderr
    sweep = _json("--study", str(path), "--gains", GAINS, "--length-sweep", "--duration",
                  "0.1")
    assert sweep["inputs"]["length"]["length_range"] == [0.35, 0.5]


@pytest.mark.parametrize("text, where", [
    ("name: bad\ncontroller:\n  derivative_freq_hz: -5\n",
     ":3:3: controller.derivative_freq_hz: "),
    ("name: bad\nplant:\n  frame:\n    frame_mas: 100\n", ":4:5: plant.frame.frame_mas: "),
    ("name: bad\nnominal_radius: 0.5\n", ":2:1: nominal_radius: "),
], ids=["range", "unknown-key", "cross-field"])
def test_bad_study_file_exits_2_with_a_located_message(tmp_path, text, where):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    res = runner.invoke(app, ["simulate", "--study", str(path), "--gains", GAINS])
    assert res.exit_code == 2, res.output
    err = res.stderr.strip()
    assert err.startswith(f"error: {path}{where}"), err
    assert "Traceback" not in res.output
    # the same message as `cddopt run` gives for that file
    run = runner.invoke(app, ["run", str(path), "--dry-run"])
    assert run.exit_code == 2 and run.stderr.strip() == err


def test_missing_study_file_exits_2(tmp_path):
    res = runner.invoke(app, ["simulate", "--study", str(tmp_path / "nope.yaml"),
                              "--gains", GAINS])
    assert res.exit_code == 2 and res.stderr.startswith("error:")
    assert "nope.yaml" in res.stderr


def test_study_setpoint_weights_and_anti_windup_equal_the_flags(tmp_path):
    path = _study(tmp_path, """\
        name: cli-sim-2dof
        extends: paper
        controller:
          force_limit: 3000.0
          setpoint_weights: {proportional: 0.5, derivative: 0.0}
          anti_windup: false
        """, "w.yaml")
    case = ["--gains", GAINS, "--length", "0.43", "--duration", "0.2"]
    a = _json("--study", str(path), *case)
    b = _json("--force-limit", "3000", "--setpoint-weights", "0.5,0", "--no-anti-windup",
              *case)
    c = a["inputs"]["controller"]
    assert (c["setpoint_weight_p"], c["setpoint_weight_d"], c["anti_windup"]) == (0.5, 0.0,
                                                                               False)
    assert _strip(a) == _strip(b)
    # a flag overrides the study's weights
    d = _json("--study", str(path), "--setpoint-weights", "1,1", *case)
    assert d["inputs"]["controller"]["setpoint_weight_p"] == 1.0
