"""`cddopt modes` and `cddopt lpv` through typer's CliRunner and a real subprocess."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from cddopt.cli import app
from cddopt.fem import assemble_beam, fe_modes

runner = CliRunner()


def test_modes_json_schema_and_values():
    res = runner.invoke(app, ["modes", "--radius", "0.012", "--length", "0.53", "--length",
                              "0.33", "--n-elements", "40", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert set(out) == {"radius", "lengths", "fe_hz", "fixed_interface_hz", "reduced_hz"}
    assert out["lengths"] == [0.53, 0.33]
    assert len(out["fe_hz"][0]) == 4 and out["fe_hz"][0][0] == 0.0
    assert len(out["fixed_interface_hz"][0]) == 2 and len(out["reduced_hz"][0]) == 3
    ref = fe_modes(assemble_beam(0.012, 0.33, n_elements=40), 4).freq_hz
    assert out["fe_hz"][1] == pytest.approx(list(ref), rel=1e-12)


def test_lpv_json_schema():
    res = runner.invoke(app, ["lpv", "--grid", "5", "--n-elements", "20", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert set(out) == {"radius", "grid", "degree", "basis", "basis_selection", "gain", "models"}
    # the default basis is the paper study's `auto`: f = l^-2 for this beam (docs/model.md
    # §5), chosen among the candidates by its off-grid error
    from cddopt.study.schema import load_study

    assert load_study("paper").model.fit.basis == "auto"
    sel = out["basis_selection"]
    assert out["basis"] != "l" and out["degree"] == 1 and len(out["grid"]) == 5
    assert sel["offgrid_freq_rel_err"] == min(c["offgrid_freq_rel_err"]
                                              for c in sel["candidates"])
    for name in ("ag", "am"):
        m = out["models"][name]
        for key in ("grid_freq_rel_err", "offgrid_freq_rel_err", "grid_frf_rel_err",
                    "offgrid_frf_rel_err"):
            assert 0 <= m[key] < 100
        assert len(m["coefficients"]["pole1_omega"]) == 2


@pytest.mark.parametrize(
    "args, message",
    [
        (["modes", "--radius", "-0.01"], "radius must be > 0"),
        (["modes", "--length", "0.7"], "length must be in (0, 0.53]"),
        (["modes", "--n-elements", "0"], "n_elements must be an integer in [1, 1000]"),
        (["modes", "--n-elements", "1001"], "n_elements must be an integer in [1, 1000]"),
        (["modes", "--n-elements", "3", "--n-modes", "9"], "--n-modes must be in [1, 7]"),
        (["lpv", "--grid", "2", "--degree", "2"], "--grid must be >= degree + 1"),
        (["lpv", "--basis", "cubic"], "basis must be 'l' or 'power:K'"),
    ],
)
def test_bad_arguments_one_line_error(args, message):
    res = runner.invoke(app, args)
    assert res.exit_code == 2
    assert message in res.stderr
    assert "Traceback" not in res.output + res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def test_subprocess_exit_code_and_no_traceback():
    p = subprocess.run([sys.executable, "-m", "cddopt", "modes", "--radius", "0"],
                       capture_output=True, text=True, check=False)
    assert p.returncode == 2
    assert p.stderr.startswith("error: radius must be > 0")
    assert "Traceback" not in p.stderr
