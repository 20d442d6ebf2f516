"""Pole/zero/gain extraction, tracking, affine fit and LPV realisation."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from cddopt.chain import build_lpv, length_grid, reduced_models
from cddopt.errors import ModelError, ParameterError
from cddopt.lpv import (
    Basis,
    PoleZeroGain,
    fit_affine_lpv,
    fit_pole_zero_gain,
    fit_quality,
    pole_zero_gain,
    track_roots,
)


def two_mass(m1=2.0, m2=0.5, k=800.0):
    """Force on mass 1 of a free two-mass chain; states [x1, x2, v1, v2]."""
    A = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [-k / m1, k / m1, 0, 0], [k / m2, -k / m2, 0, 0]])
    B = np.array([[0], [0], [1 / m1], [0]])
    C1 = A[2:3]  # a1 = ẍ1
    C2 = A[3:4]
    return A, B, C1, np.array([[1 / m1]]), C2, np.array([[0.0]])


def test_two_mass_collocated_and_noncollocated():
    m1, m2, k = 2.0, 0.5, 800.0
    A, B, C1, D1, C2, D2 = two_mass(m1, m2, k)
    w_p = math.sqrt(k * (m1 + m2) / (m1 * m2))
    # a1/F = (m2 s² + k) / (m1 m2 s² + k (m1 + m2)): zeros ±j√(k/m2), gain 1/m1
    p1 = pole_zero_gain(A, B, C1, D1)
    np.testing.assert_allclose(np.sort(p1.poles.imag), [-w_p, w_p], rtol=1e-12)
    np.testing.assert_allclose(np.sort(p1.zeros.imag), [-math.sqrt(k / m2), math.sqrt(k / m2)],
                               rtol=1e-12)
    assert p1.gain == pytest.approx(1 / m1)
    # a2/F = k / (m1 m2 s² + k (m1 + m2)): no zeros (fewer zeros than poles), gain k/(m1 m2)
    p2 = pole_zero_gain(A, B, C2, D2)
    assert p2.poles.size == 2 and p2.zeros.size == 0
    assert p2.gain == pytest.approx(k / (m1 * m2))


@pytest.fixture(scope="module")
def grid_models():
    grid = length_grid(8)
    return grid, reduced_models(0.012, grid, n_elements=40)


@pytest.mark.parametrize("output", ["ag", "am"])
def test_zpk_matches_state_space_frf(grid_models, output):
    _, models = grid_models
    f = np.geomspace(1, 1000, 50)
    for m in models:
        pzg = pole_zero_gain(*m.siso(output))
        assert pzg.poles.size == 4  # rigid pair cancelled: two flexible pole pairs
        np.testing.assert_allclose(pzg.evaluate(2j * np.pi * f), m.frf(output, f), rtol=1e-8)


def test_gripper_path_is_non_minimum_phase_and_motor_path_collocated(grid_models):
    _, models = grid_models
    ag = pole_zero_gain(*models[0].siso("ag"))
    am = pole_zero_gain(*models[0].siso("am"))
    assert np.all(ag.zeros.imag == 0) and np.any(ag.zeros.real > 0)
    assert np.all(am.zeros.real < 0) and np.all(am.zeros.imag != 0)


def test_poles_and_zeros_agree_with_python_control(grid_models):
    _, models = grid_models
    A, B, C, D = models[3].siso("ag")
    # python-control without slycot has no minreal: drop the unobservable rigid states
    # (modal coordinate 0 and its velocity) by hand, then compare
    keep = [k for k in range(A.shape[0]) if k not in (0, A.shape[0] // 2)]
    sys = control.ss(A[np.ix_(keep, keep)], B[keep], C[:, keep], D)
    pzg = pole_zero_gain(A, B, C, D)
    np.testing.assert_allclose(np.sort_complex(control.poles(sys)), np.sort_complex(pzg.poles),
                               rtol=1e-9)
    # python-control computes zeros by a QZ pencil, good to ~3e-6 on the far real zeros
    np.testing.assert_allclose(np.sort_complex(control.zeros(sys)), np.sort_complex(pzg.zeros),
                               rtol=1e-5)
    # ours are zeros to rounding: G(z) = 0 relative to the feedthrough
    for z in pzg.zeros:
        g = (C @ np.linalg.solve(z * np.eye(A.shape[0]) - A, B))[0, 0] + D[0, 0]
        assert abs(g) < 1e-12 * abs(D[0, 0]) * 1e3


def test_tracking_follows_crossing_branches():
    l = np.linspace(0.0, 1.0, 11)
    a = -(1.0 + 2.0 * l)  # crosses b at l = 0.5
    b = -(3.0 - 2.0 * l)
    # present the roots sorted by magnitude, i.e. swapped after the crossing
    rows = [np.sort(np.array([x, y])) for x, y in zip(a, b, strict=True)]
    tr = track_roots(rows, l)
    col = tr.real_roots
    assert np.allclose(col[:, 0], np.sort([a[0], b[0]])[0] + 0 * l) is False
    branches = {tuple(np.round(col[:, k], 12)) for k in range(2)}
    assert branches == {tuple(np.round(a, 12)), tuple(np.round(b, 12))}


def test_tracking_complex_branches_crossing_in_frequency():
    l = np.linspace(0.0, 1.0, 9)
    w1, w2 = 10 + 8 * l, 16 - 4 * l  # cross at l = 0.5
    rows = [np.array([w * complex(-0.01, 1) for w in (x, y)] + [w * complex(-0.01, -1) for w in
                     (x, y)]) for x, y in zip(w1, w2, strict=True)]
    tr = track_roots(rows, l)
    got = {tuple(np.round(np.abs(tr.complex_roots[:, k]) / abs(complex(-0.01, 1)), 10))
           for k in range(2)}
    assert got == {tuple(np.round(w1, 10)), tuple(np.round(w2, 10))}


def test_branches_that_change_kind_raise():
    l = np.array([0.0, 0.5, 1.0])
    rows = [np.array([-1.0, -2.0]), np.array([-1.5, -1.6]), np.array([-1.5 + 0.1j, -1.5 - 0.1j])]
    with pytest.raises(ModelError, match="collide and change kind"):
        track_roots(rows, l)


def synthetic(l):
    w1 = 100.0 + 50.0 * l
    z1 = 0.02 + 0.01 * l
    p1 = w1 * complex(-z1, math.sqrt(1 - z1**2))
    real_zero_a = -300.0 + 100.0 * l
    real_zero_b = 250.0 - 40.0 * l
    p_real = -20.0 - 5.0 * l
    gain = 2.0 + 1.5 * l
    return PoleZeroGain(np.array([p1, p1.conjugate(), p_real]),
                        np.array([real_zero_a, real_zero_b], complex), gain)


def test_fit_recovers_known_coefficients():
    l = np.linspace(0.33, 0.53, 6)
    lpv = fit_pole_zero_gain(l, [synthetic(x) for x in l], "ag", Basis("l", 1), "high-frequency")
    np.testing.assert_allclose(lpv.pole_omega[0].coefficients(), [100.0, 50.0], rtol=1e-10)
    np.testing.assert_allclose(lpv.pole_zeta[0].coefficients(), [0.02, 0.01], rtol=1e-9)
    np.testing.assert_allclose(lpv.pole_real[0].coefficients(), [-20.0, -5.0], rtol=1e-10)
    zr = sorted(tuple(q.coefficients()) for q in lpv.zero_real)
    np.testing.assert_allclose(zr, sorted([(-300.0, 100.0), (250.0, -40.0)]), rtol=1e-10)
    np.testing.assert_allclose(lpv.gain.coefficients(), [2.0, 1.5], rtol=1e-10)
    # off-grid the affine truth is reproduced exactly, by zpk and by the realisation
    s = 2j * np.pi * np.geomspace(1, 500, 30)
    for x in (0.35, 0.47):
        truth = synthetic(x).evaluate(s)
        np.testing.assert_allclose(lpv.pole_zero_gain(x).evaluate(s), truth, rtol=1e-9)
        A, B, C, D = lpv.state_space(x)
        ss = np.array([(C @ np.linalg.solve(sk * np.eye(A.shape[0]) - A, B))[0, 0] + D
                       for sk in s])
        np.testing.assert_allclose(ss, truth, rtol=1e-9)


def test_power_basis_recovers_power_law():
    l = np.linspace(0.33, 0.53, 7)
    rows = []
    for x in l:
        w = 20.0 * x**-1.5 + 3.0
        p = w * complex(-0.01, math.sqrt(1 - 1e-4))
        rows.append(PoleZeroGain(np.array([p, p.conjugate()]), np.zeros(0, complex), 1.0))
    lpv = fit_pole_zero_gain(l, rows, "am", Basis("power", 1, -1.5))
    np.testing.assert_allclose(lpv.pole_omega[0].coefficients(), [3.0, 20.0], rtol=1e-10)


@pytest.mark.parametrize("output", ["ag", "am"])
def test_realisation_matches_interpolated_zpk(grid_models, output):
    _, models = grid_models
    lpv = fit_affine_lpv(models, output, Basis("l", 1))
    f = np.geomspace(1, 1000, 40)
    s = 2j * np.pi * f
    lengths = np.array([0.33, 0.401, 0.53])
    A, B, C, D = lpv.state_space_batch(lengths)
    for k, x in enumerate(lengths):
        ss = np.array([(C[k] @ np.linalg.solve(sk * np.eye(A.shape[1]) - A[k], B[k]))[0, 0]
                       + D[k] for sk in s])
        np.testing.assert_allclose(ss, lpv.pole_zero_gain(x).evaluate(s), rtol=1e-8)
        # and python-control finds the same poles in the realised A(l)
        np.testing.assert_allclose(np.sort_complex(control.poles(control.ss(A[k], B[k], C[k],
                                                                              D[k]))),
                                   np.sort_complex(lpv.pole_zero_gain(x).poles), rtol=1e-9)


def test_full_degree_fit_interpolates_the_grid(grid_models):
    grid, models = grid_models
    lpv = fit_affine_lpv(models, "ag", Basis("l", grid.size - 1))
    q = fit_quality(lpv, models)
    assert q.freq_rel_err < 1e-8
    assert q.frf_rel_err < 1e-6


def test_paper_fit_error_is_measured_not_hidden(grid_models):
    grid, models = grid_models
    lin = fit_quality(fit_affine_lpv(models, "am", Basis("l", 1)), models)
    cubic = fit_quality(fit_affine_lpv(models, "am", Basis("l", 3)), models)
    # ω(l) of a cantilever is far from linear over 0.33–0.53 m: the linear law is several %
    # off; a cubic is an order of magnitude better
    assert lin.pole_freq_rel_err > 0.02
    assert cubic.pole_freq_rel_err < lin.pole_freq_rel_err / 10


@pytest.mark.parametrize("output", ["ag", "am"])
def test_low_frequency_gain_is_the_rigid_body_mass_at_any_length(grid_models, output):
    """Both SISO models must move as one rigid mass at s → 0: G(0) = 1/m_total (constant)."""
    _, models = grid_models
    m_total = 25.0 + 7800 * math.pi * 0.012**2 * 0.53 + 1.2
    lf = fit_affine_lpv(models, output, Basis("l", 1), "low-frequency")
    hf = fit_affine_lpv(models, output, Basis("l", 1), "high-frequency")
    for x in (0.345, 0.43, 0.515):
        assert lf.pole_zero_gain(x).low_frequency_gain == pytest.approx(1 / m_total, rel=1e-9)
    # fitting k instead lets the root-interpolation error leak into G(0)
    errs = [abs(hf.pole_zero_gain(x).low_frequency_gain * m_total - 1) for x in (0.345, 0.43)]
    assert max(errs) > 1e-3


def test_length_outside_fit_range_rejected(grid_models):
    _, models = grid_models
    lpv = build_lpv(models)
    with pytest.raises(ParameterError, match=r"outside the range .*\[0.33, 0.53\]"):
        lpv.ag.state_space(0.30)
    with pytest.raises(ParameterError, match="outside the range"):
        lpv.am.state_space_batch(np.array([0.4, 0.6]))


@pytest.mark.parametrize("text", ["x", "power:", "power:abc", "power:0"])
def test_bad_basis(text):
    with pytest.raises(ParameterError, match="basis|exponent"):
        Basis.parse(text)


def test_too_few_grid_points_for_degree(grid_models):
    _, models = grid_models
    with pytest.raises(ParameterError, match="needs at least 4 grid lengths"):
        fit_affine_lpv(models[:3], "am", Basis("l", 3))
