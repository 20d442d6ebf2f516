"""``basis: auto`` — the fit basis f(l) chosen by the smallest off-grid frequency error."""

from __future__ import annotations

import json
import math
import pathlib
import re

import numpy as np
import pytest
from typer.testing import CliRunner

from cddopt.chain import fit_beam_lpv, length_grid, midpoints, reduced_models
from cddopt.cli import app
from cddopt.errors import ParameterError
from cddopt.lpv import (
    AUTO_EXPONENTS,
    Basis,
    PoleZeroGain,
    auto_candidates,
    fit_affine_lpv,
    fit_quality,
    select_basis,
    select_basis_from_roots,
)
from cddopt.study.errors import StudyFileError
from cddopt.study.pipeline import ModelJob, model_job
from cddopt.study.report import fit_table, render
from cddopt.study.schema import FitSection, load_study

ROOT = pathlib.Path(__file__).resolve().parents[1]
SMOKE = ROOT / "configs" / "smoke.yaml"


# ------------------------------------------------------------------ synthetic, known answer
def law_data(k: float, lengths: np.ndarray) -> list[PoleZeroGain]:
    """Two pole pairs, a complex zero pair and two real zeros, every natural frequency
    exactly ``q0 + q1 l^k`` (ζ constant, gain constant)."""
    out = []
    for x in lengths:
        f = x**k
        w_p = [40.0 + 8.0 * f, 300.0 + 90.0 * f]
        w_z = 120.0 + 30.0 * f
        real = [-(500.0 + 60.0 * f), 700.0 + 50.0 * f]
        poles = [w * complex(-0.01, math.sqrt(1 - 1e-4)) for w in w_p]
        zero = w_z * complex(-0.02, math.sqrt(1 - 4e-4))
        out.append(PoleZeroGain(np.array(poles + [p.conjugate() for p in poles]),
                                np.array([zero, zero.conjugate(), *real], complex), 0.05))
    return out


def select_on_law(k: float, degree: int = 1, candidates=None):
    l = np.linspace(0.33, 0.53, 8)
    mid = midpoints(l)
    return select_basis_from_roots({"ag": (l, law_data(k, l))}, {"ag": (mid, law_data(k, mid))},
                                   candidates or auto_candidates(degree))


@pytest.mark.parametrize("k", [-2.0, -1.5, -3.0, 1.0])
def test_exact_power_law_data_selects_its_exponent_with_zero_error(k):
    choice = select_on_law(k)
    assert choice.basis == (Basis("l", 1) if k == 1.0 else Basis("power", 1, k))
    assert choice.error < 1e-12
    # every other candidate is measurably worse (the data are not linear in its f)
    others = [e for b, e in choice.candidates if b != choice.basis]
    assert len(others) == len(AUTO_EXPONENTS) - 1 and min(others) > 1e-4


def test_ties_go_to_the_earliest_candidate():
    # data constant in l: every candidate fits exactly, so the first one listed wins
    l = np.linspace(0.33, 0.53, 6)
    const = law_data(1.0, np.full(6, 0.4))
    choice = select_basis_from_roots({"am": (l, const)}, {"am": (midpoints(l), const[:5])},
                                     auto_candidates(2))
    assert all(e < 1e-12 for _, e in choice.candidates)
    assert choice.basis == Basis("l", 2)
    rev = select_basis_from_roots({"am": (l, const)}, {"am": (midpoints(l), const[:5])},
                                  auto_candidates(2)[::-1])
    assert rev.basis == Basis("power", 2, -3.0)
    # and the choice is reproducible
    assert select_on_law(-2.0) == select_on_law(-2.0)


def test_degree_is_the_given_one():
    choice = select_on_law(-2.0, degree=2)
    assert all(b.degree == 2 for b, _ in choice.candidates)
    # at degree 2, c0 + c1 l^-1 + c2 l^-2 holds the l^-2 law exactly too: a tie, and l^-1
    # comes first in the list
    errs = {b.exponent: e for b, e in choice.candidates if b.name == "power"}
    assert errs[-1.0] < 1e-10 and errs[-2.0] < 1e-10
    assert choice.basis == Basis("power", 2, -1.0)


# ------------------------------------------------------------------ real FE case
@pytest.fixture(scope="module")
def fe_case():
    grid = length_grid(8)
    models = reduced_models(0.012, grid, n_elements=40)
    off = reduced_models(0.012, midpoints(grid), n_elements=40)
    return models, off


def test_fe_case_picks_the_candidate_of_least_independently_computed_error(fe_case):
    models, off = fe_case
    choice = select_basis(models, off, auto_candidates(1))
    # each candidate's error computed independently: fit each SISO model, fit_quality
    errs = {}
    for k in AUTO_EXPONENTS:
        b = Basis("l", 1) if k == 1.0 else Basis("power", 1, k)
        errs[k] = max(fit_quality(fit_affine_lpv(models, o, b), off).freq_rel_err
                      for o in ("ag", "am"))
    best = min(errs, key=errs.__getitem__)
    assert choice.basis.exponent == best if best != 1.0 else choice.basis.name == "l"
    assert choice.error == pytest.approx(errs[best], rel=1e-12)
    got = {(1.0 if b.name == "l" else b.exponent): e for b, e in choice.candidates}
    assert got == pytest.approx(errs, rel=1e-12)
    # the affine law in l is several times worse than the choice (the reason for auto)
    assert errs[1.0] > 3 * choice.error


def test_fit_beam_lpv_auto_uses_the_choice_and_needs_offgrid_models(fe_case):
    models, off = fe_case
    calls = []
    lpv, choice = fit_beam_lpv(models, "auto", 1, offgrid=lambda: calls.append(1) or off)
    assert calls == [1] and lpv.ag.basis == lpv.am.basis == choice.basis
    lpv_fixed, none = fit_beam_lpv(models, "power:-1.5", 1, offgrid=lambda: calls.append(2))
    assert none is None and calls == [1] and lpv_fixed.ag.basis == Basis("power", 1, -1.5)
    with pytest.raises(ParameterError, match="needs the off-grid reduced models"):
        fit_beam_lpv(models, "auto", 1)
    with pytest.raises(ParameterError, match="'auto' is not one basis"):
        Basis.parse("auto")


# ------------------------------------------------------------------ study file
def test_schema_accepts_auto_and_lists_the_candidates():
    assert FitSection(basis="auto").basis == "auto"
    desc = FitSection.model_fields["basis"].description
    listed = [float(x) for x in re.search(r"k in ([-0-9., ]+?), with", desc).group(1).split(",")]
    assert tuple(listed) == AUTO_EXPONENTS


@pytest.mark.parametrize("bad", ["Auto", "automatic", "power:0", "cubic", "power:x"])
def test_schema_rejects_bad_basis_naming_the_field(tmp_path, bad):
    text = SMOKE.read_text().replace("fit: {basis: l, degree: 1}",
                                     f"fit: {{basis: '{bad}', degree: 1}}")
    p = tmp_path / "s.yaml"
    p.write_text(text)
    with pytest.raises(StudyFileError) as info:
        load_study(p)
    msg = str(info.value)
    assert "model.fit.basis" in msg and "'auto'" in msg and repr(bad) in msg


# ------------------------------------------------------------------ pipeline and report
def test_fit_stage_reports_the_choice_and_fit_table(tmp_path):
    text = SMOKE.read_text().replace("fit: {basis: l, degree: 1}", "fit: {basis: auto, degree: 1}")
    p = tmp_path / "s.yaml"
    p.write_text(text)
    study = load_study(p)
    models = {}
    for r in study.radii:
        out = model_job(ModelJob(study, r, str(tmp_path / "cache")))
        sel = out["fit"]["basis"]
        assert sel["requested"] == "auto" and len(sel["candidates"]) == len(AUTO_EXPONENTS)
        errs = [c["offgrid_freq_rel_err"] for c in sel["candidates"]]
        assert sel["offgrid_freq_rel_err"] == min(errs)
        assert sel["chosen"] == sel["candidates"][int(np.argmin(errs))]["basis"]
        # the stored LPV uses it, and its quality is the selection's error
        assert out["fit"]["lpv"]["ag"]["basis"]["exponent"] == pytest.approx(
            Basis.parse(sel["chosen"]).exponent)
        q = out["fit"]["quality"]
        assert max(q[o]["offgrid_freq_rel_err"] for o in ("ag", "am")) == pytest.approx(
            sel["offgrid_freq_rel_err"], rel=1e-12)
        # the candidates' errors are those of an independent fit on fresh FE + CB models
        g = np.linspace(0.33, 0.53, 5)
        ms, off = (reduced_models(r, x, n_elements=20) for x in (g, midpoints(g)))
        for c in sel["candidates"]:
            b = Basis.parse(c["basis"])
            e = max(fit_quality(fit_affine_lpv(ms, o, b), off).freq_rel_err for o in ("ag", "am"))
            assert c["offgrid_freq_rel_err"] == pytest.approx(e, rel=1e-9)
        models[f"r{r:g}"] = {"radius": r, "basis": sel, "quality": q, "lpv": out["fit"]["lpv"]}
    rows = fit_table({"models": models})
    assert [row["radius [m]"] for row in rows] == sorted(study.radii)
    for row, r in zip(rows, sorted(study.radii), strict=True):
        sel = models[f"r{r:g}"]["basis"]
        assert row["chosen f(l)"] == sel["label"] and row["basis (study)"] == "auto"
        assert row["off-grid freq. error [%]"] == pytest.approx(100 * sel["offgrid_freq_rel_err"])
        assert row[f"f={sel['label']} [%]"] == row["off-grid freq. error [%]"]
    text = render({"fit": rows})
    assert "Model fit" in text and "f=l^-2 [%]" in text
    # a run stored without the summary still gets a row, from the LPV and the quality
    old = {k: {kk: vv for kk, vv in v.items() if kk != "basis"} for k, v in models.items()}
    rows_old = fit_table({"models": old})
    assert [r["chosen f(l)"] for r in rows_old] == [r["chosen f(l)"] for r in rows]


# ------------------------------------------------------------------ CLI
def test_cli_lpv_basis_auto_text_and_json():
    runner = CliRunner()
    args = ["lpv", "--grid", "6", "--n-elements", "20", "--basis", "auto"]
    res = runner.invoke(app, [*args, "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    sel = out["basis_selection"]
    errs = [c["offgrid_freq_rel_err"] for c in sel["candidates"]]
    assert sel["requested"] == "auto" and len(errs) == len(AUTO_EXPONENTS)
    assert sel["label"] == out["basis"] == sel["candidates"][int(np.argmin(errs))]["label"]
    worst = max(out["models"][o]["offgrid_freq_rel_err"] for o in ("ag", "am"))
    assert sel["offgrid_freq_rel_err"] == pytest.approx(worst, rel=1e-12) == min(errs)
    txt = runner.invoke(app, args)
    assert txt.exit_code == 0
    assert f"basis auto: f = {sel['label']} chosen" in txt.stdout
    assert all(f"{c['label']} {100 * c['offgrid_freq_rel_err']:.3f} %" in txt.stdout
               for c in sel["candidates"])
    default = json.loads(runner.invoke(app, ["lpv", "--grid", "6", "--n-elements", "20",
                                             "--json"]).stdout)
    assert default["basis_selection"] == sel  # the default is auto (the paper study's)
    fixed = json.loads(runner.invoke(app, ["lpv", "--grid", "6", "--n-elements", "20",
                                           "--basis", "l", "--json"]).stdout)
    assert fixed["basis_selection"]["requested"] == "l"
    assert [c["label"] for c in fixed["basis_selection"]["candidates"]] == ["l"]
