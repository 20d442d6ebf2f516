"""Every mesh the study schema accepts computes (issue 15): the limit and its edges."""

from __future__ import annotations

import json
import pathlib
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from cddopt.cli import app
from cddopt.model import MAX_ELEMENTS, BeamParameters
from cddopt.study.errors import StudyFileError
from cddopt.study.pipeline import ModelJob, model_job
from cddopt.study.schema import load_study

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from test_fem import cantilever_tip_mass_hz  # noqa: E402  (the analytic oracle)

ROOT = pathlib.Path(__file__).resolve().parents[1]
SMOKE = ROOT / "configs" / "smoke.yaml"


def _smoke_with_mesh(tmp_path, n: int) -> pathlib.Path:
    p = tmp_path / "s.yaml"
    p.write_text(SMOKE.read_text().replace("fem: {n_elements: 20}", f"fem: {{n_elements: {n}}}"))
    return p


def test_schema_accepts_the_limit_and_rejects_above_naming_the_field(tmp_path):
    assert load_study(_smoke_with_mesh(tmp_path, MAX_ELEMENTS)).model.fem.n_elements == 1000
    with pytest.raises(StudyFileError, match=r"fem\.n_elements: .*less than or equal to 1000"):
        load_study(_smoke_with_mesh(tmp_path, MAX_ELEMENTS + 1))


@pytest.mark.slow
def test_cli_modes_at_the_limit_matches_the_analytic_cantilever():
    res = CliRunner().invoke(app, ["modes", "--n-elements", str(MAX_ELEMENTS), "--length",
                                   "0.33", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    exact = cantilever_tip_mass_hz(0.33, BeamParameters().gripper_mass, 2)
    np.testing.assert_allclose(out["fixed_interface_hz"][0], exact, rtol=1e-4)
    assert out["fe_hz"][0][0] == 0.0 and out["reduced_hz"][0][0] == 0.0


@pytest.mark.slow
def test_study_model_stages_at_the_limit(tmp_path):
    """FE → CB → fit of a study at the largest accepted mesh: same model as 20 elements."""
    fine = load_study(_smoke_with_mesh(tmp_path, MAX_ELEMENTS))
    coarse = load_study(SMOKE)
    r = fine.radii[0]
    a = model_job(ModelJob(fine, r, str(tmp_path / "cache")))["fit"]
    b = model_job(ModelJob(coarse, r, str(tmp_path / "cache")))["fit"]
    # 20 cubic Hermite elements are converged to ~1e-5 on the first two flexible modes
    np.testing.assert_allclose(a["reduced_hz"][:, 1:], b["reduced_hz"][:, 1:], rtol=1e-4)
