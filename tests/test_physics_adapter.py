"""The study → physics adapter (cddopt.study.physics): the pipeline, the figures,
`cddopt show` and `cddopt simulate --study` get the same model from one study, and the
moving mass is the one of docs/model.md §1."""

from __future__ import annotations

import json
import math

import _smoke_report
import numpy as np
import pytest
from typer.testing import CliRunner

from cddopt.cli import app
from cddopt.fem import assemble_beam
from cddopt.study import figures as fg
from cddopt.study import physics
from cddopt.study.cache import StageCache
from cddopt.study.pipeline import plan_study
from cddopt.study.schema import Study, load_study
from cddopt.study.serialize import cb_from_payload, lpv_from_payload

runner = CliRunner()
GAINS = [1.0e5, 6.0e5, 2.3e3]


@pytest.fixture(scope="module")
def smoke() -> Study:
    return load_study(_smoke_report.SMOKE)


@pytest.fixture(scope="module")
def pipeline_cache():
    """The stage cache of a pipeline run of the smoke study (shared with the figure
    and report tests)."""
    return StageCache(_smoke_report.smoke_run_dir().parent / "cache")


def _same_lpv(a, b, lengths) -> None:
    for name in ("ag", "am"):
        for l in lengths:
            for x, y in zip(getattr(a, name).state_space(float(l)),
                            getattr(b, name).state_space(float(l)), strict=True):
                assert np.array_equal(x, y), (name, l)


def test_the_adapter_fits_the_pipelines_model_bit_for_bit(smoke, pipeline_cache):
    grid, mids = physics.grid_lengths(smoke)
    for r in smoke.radii:
        keys = plan_study(smoke).model_keys[r]
        cached = lpv_from_payload(pipeline_cache.get("fit", keys["fit"])["lpv"])
        _same_lpv(physics.fit_radius(smoke, r), cached, np.r_[grid, mids])
        # the reduced models at one length are the pipeline's cb stage's
        cb = pipeline_cache.get("cb", keys["cb"])
        for k in (0, len(grid) - 1):
            ours = physics.reduced_at(smoke, r, [grid[k]])[0]
            theirs = cb_from_payload(cb["grid"][k])
            for m in ("M_r", "K_r", "C_r", "A", "B", "C_acc", "D_acc"):
                assert np.array_equal(getattr(ours, m), getattr(theirs, m)), (r, k, m)


def test_figures_refit_the_pipelines_model_bit_for_bit(smoke):
    results = _smoke_report.smoke_results()
    old = {**results, "models": {k: {kk: v for kk, v in m.items() if kk != "lpv"}
                                 for k, m in results["models"].items()}}
    refit, stored = fg.load_models(old), fg.load_models(results)
    grid = physics.grid_lengths(smoke)[0]
    for r, m in refit.items():
        assert m.lpv_source == "refitted" and stored[r].lpv_source == "results"
        _same_lpv(m.lpv, stored[r].lpv, grid)


def test_simulate_study_runs_the_pipelines_model(smoke, pipeline_cache):
    r = smoke.nominal_radius
    lpv = lpv_from_payload(pipeline_cache.get("fit", plan_study(smoke).model_keys[r]["fit"])
                           ["lpv"])
    expected = physics.build_simulator(smoke, lpv, "lti", "pulses", None).run(GAINS)
    res = runner.invoke(app, ["simulate", "--study", str(_smoke_report.SMOKE),
                              "--trajectory", "pulses",
                              "--gains", ",".join(f"{g:.17g}" for g in GAINS), "--json"])
    assert res.exit_code == 0, res.output
    got = json.loads(res.stdout)["metrics"]
    for k, v in expected.metrics().as_dict().items():  # JSON: a non-finite value is null
        assert got[k] == (v if v is not None and math.isfinite(v) else None), k


def test_moving_mass_is_motor_plus_whole_beam_plus_gripper():
    # docs/model.md §1: m = M + ρπr²L + m_g.  Paper defaults, r = 12 mm, by hand:
    # 25 kg + 7800·π·(0.012)²·0.53 kg (= 1.8702 kg) + 1.2 kg = 28.0702 kg
    paper = Study.model_validate({"name": "paper-defaults", "radii": [0.012],
                                  "nominal_radius": 0.012})
    assert physics.moving_mass(paper, 0.012) == pytest.approx(28.0702, abs=1e-4)
    other = Study.model_validate({
        "name": "light", "radii": [0.02], "nominal_radius": 0.02,
        "plant": {"beam": {"density": 2700.0, "motor_mass": 10.0, "gripper_mass": 0.5}}})
    # 10 + 2700·π·0.0004·0.53 (= 1.79825 kg) + 0.5 = 12.29825 kg
    assert physics.moving_mass(other, 0.02) == pytest.approx(12.29825, abs=1e-5)


@pytest.mark.parametrize("length", [0.33, 0.43, 0.53])
def test_moving_mass_is_the_rigid_mass_of_the_fe_model(smoke, length):
    # independent of the formula: rᵀ M r of the assembled mass matrix (r the rigid mode)
    r = 0.016
    fe = assemble_beam(r, length, physics.beam_params(smoke), 40)
    assert physics.moving_mass(smoke, r) == pytest.approx(fe.total_mass, rel=1e-12)


def test_the_pipeline_and_show_use_that_moving_mass(smoke):
    results = _smoke_report.smoke_results()
    seen = 0
    for j in results["jobs"].values():
        if "metrics" in j:
            r = float(j["radius"])
            b = smoke.plant.beam
            hand = b.motor_mass + b.density * math.pi * r * r * b.total_length + b.gripper_mass
            assert j["metrics"]["moving_mass"] == pytest.approx(hand, rel=1e-14)
            seen += 1
    assert seen
    job = next(j for j in results["jobs"].values() if j["role"] == "lti_sweep")
    res = runner.invoke(app, ["show", str(_smoke_report.smoke_run_dir()), job["job_id"],
                              "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["metrics"]["moving_mass"] == job["metrics"]["moving_mass"]


def test_stored_response_is_the_final_gains_response(smoke):
    # tune_job keeps the response tune_pid computed for its final gains instead of
    # simulating them again: it must be that response, sample for sample
    from cddopt.study.design import _response

    results = _smoke_report.smoke_results()
    seen = set()
    for j in results["jobs"].values():
        if j["role"] not in ("lti_fixed", "lti_sweep", "lpv_opt") or "response" not in j:
            continue
        lpv = lpv_from_payload(results["models"][f"r{float(j['radius']):.6g}"]["lpv"])
        fl = float(j["fixed_length"])
        sim = physics.build_simulator(smoke, lpv, j["controller"], j["trajectory"],
                                      None if fl < 0 else fl)
        again = _response(sim.run(np.asarray(j["result"]["gains"], float)))
        for k in ("t", "r", "l", "x_m", "x_c", "x_g", "encoder", "F_m"):
            assert np.array_equal(j["response"][k], again[k]), (j["job_id"], k)
        seen.add(j["role"])
    assert seen == {"lti_fixed", "lti_sweep", "lpv_opt"}


@pytest.mark.parametrize("text", ["l", "power:-1.5", "power:2", "power:1e-3", "power:+2.",
                                  "power:0", "power:.5", "power:1_0", "power:inf", " l",
                                  "bogus", "power:", "l^2"])
def test_one_basis_syntax(text):
    from pydantic import ValidationError

    from cddopt.errors import ParameterError
    from cddopt.lpv import Basis
    from cddopt.study.schema import FitSection

    try:
        Basis.parse(text)
        parsed = text == text.strip()
    except ParameterError:
        parsed = False
    try:
        FitSection(basis=text)
        valid = True
    except ValidationError as exc:
        valid = False
        assert ("must be 'l', 'power:K' with K a non-zero number (e.g. 'power:-1.5'), or "
                f"'auto'; got {text!r}") in str(exc)
    assert valid == parsed
