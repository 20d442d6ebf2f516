"""FE stage against analytic beam solutions (Euler–Bernoulli and Timoshenko)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg as sla
from scipy.optimize import brentq

from cddopt.errors import ModelError, ParameterError
from cddopt.fem import assemble_beam, beam_element, fe_modes, free_free_modes
from cddopt.model import MAX_ELEMENTS, BeamParameters, CircularSection

PARAMS = BeamParameters()
R = 0.012
SEC = CircularSection(R)
EI = PARAMS.youngs_modulus * SEC.second_moment
RHOA = PARAMS.density * SEC.area


def fixed_interface_hz(fe, n):
    """Modes with the motor held fixed (the CB fixed-interface problem)."""
    i = fe.interior
    lam = sla.eigh(fe.K[np.ix_(i, i)], fe.M[np.ix_(i, i)], eigvals_only=True,
                   subset_by_index=[0, n - 1])
    return np.sqrt(lam) / (2 * math.pi)


def cantilever_tip_mass_hz(length, tip_mass, n):
    """Exact clamped-free Euler–Bernoulli beam with a tip point mass.

    Frequency equation: 1 + cos x cosh x + μ x (cos x sinh x − sin x cosh x) = 0,
    x = βl, μ = m_tip / (ρ A l);  ω = x² sqrt(EI / (ρ A l⁴)).
    """
    mu = tip_mass / (RHOA * length)

    def f(x):
        return (1 + math.cos(x) * math.cosh(x)
                + mu * x * (math.cos(x) * math.sinh(x) - math.sin(x) * math.cosh(x)))

    roots = []
    grid = np.linspace(0.05, 20, 4000)
    vals = [f(x) for x in grid]
    for a, b, fa, fb in zip(grid[:-1], grid[1:], vals[:-1], vals[1:], strict=True):
        if fa * fb < 0:
            roots.append(brentq(f, a, b, xtol=1e-14))
        if len(roots) == n:
            break
    x = np.array(roots)
    return x**2 * math.sqrt(EI / (RHOA * length**4)) / (2 * math.pi)


@pytest.mark.parametrize("length", [0.33, 0.43, 0.53], ids=lambda l: f"l={l}")
def test_fixed_interface_matches_clamped_free_beam(length):
    params = BeamParameters(gripper_mass=0.0)
    fe = assemble_beam(R, length, params, n_elements=100)
    got = fixed_interface_hz(fe, 2)
    beta_l = np.array([1.87510407, 4.69409113])
    exact = beta_l**2 * math.sqrt(EI / (RHOA * length**4)) / (2 * math.pi)
    np.testing.assert_allclose(got, exact, rtol=1e-3)


@pytest.mark.parametrize("length", [0.33, 0.43, 0.53], ids=lambda l: f"l={l}")
def test_fixed_interface_matches_cantilever_with_tip_mass(length):
    fe = assemble_beam(R, length, PARAMS, n_elements=100)
    got = fixed_interface_hz(fe, 3)
    exact = cantilever_tip_mass_hz(length, PARAMS.gripper_mass, 3)
    np.testing.assert_allclose(got, exact, rtol=1e-3)


def test_mesh_convergence_is_fourth_order():
    exact = cantilever_tip_mass_hz(0.43, PARAMS.gripper_mass, 2)[1]
    errs = [abs(fixed_interface_hz(assemble_beam(R, 0.43, PARAMS, n), 2)[1] - exact) / exact
            for n in (4, 8, 16)]
    assert errs[0] > errs[1] > errs[2]
    order = math.log2(errs[1] / errs[2])
    assert order > 3.5, f"observed order {order:.2f}"


@pytest.mark.parametrize("theory", ["euler-bernoulli", "timoshenko"])
def test_static_tip_deflection(theory):
    l, P = 0.43, 10.0
    fe = assemble_beam(R, l, PARAMS, n_elements=20, theory=theory)
    i = fe.interior
    f = np.zeros(i.size)
    f[fe.tip_dof - 1] = P
    u = np.linalg.solve(fe.K[np.ix_(i, i)], f)
    exact = P * l**3 / (3 * EI) + P / PARAMS.clamp_stiffness
    if theory == "timoshenko":
        kappa = SEC.shear_coefficient(PARAMS.poisson_ratio)
        exact += P * l / (kappa * PARAMS.shear_modulus() * SEC.area)
    assert u[fe.tip_dof - 1] == pytest.approx(exact, rel=1e-10)


@pytest.mark.parametrize("length", [0.33, 0.53])
def test_total_mass_and_matrix_properties(length):
    fe = assemble_beam(R, length, PARAMS, n_elements=30)
    expected = PARAMS.motor_mass + RHOA * PARAMS.total_length + PARAMS.gripper_mass
    assert fe.total_mass == pytest.approx(expected, rel=1e-13)
    assert fe.lumped_motor_mass == pytest.approx(
        PARAMS.motor_mass + (PARAMS.total_length - length) * RHOA, rel=1e-13)
    np.testing.assert_array_equal(fe.M, fe.M.T)
    np.testing.assert_array_equal(fe.K, fe.K.T)
    assert np.linalg.eigvalsh(fe.M).min() > 0
    # K is positive semidefinite with exactly the rigid translation as null space
    assert np.abs(fe.K @ fe.rigid_mode).max() <= 1e-12 * np.abs(fe.K).max()
    i = fe.interior
    np.linalg.cholesky(fe.K[np.ix_(i, i)])  # interior block positive definite


def test_rigid_mode_is_zero_and_flexible_modes_match_general_solver():
    fe = assemble_beam(R, 0.33, PARAMS)
    m = fe_modes(fe, 4)
    assert abs(m.freq_hz[0]) < 1e-3
    # an independent general eigen-solver on the physical matrices: same flexible modes,
    # but its rigid mode is polluted by the 2.5e11 N/m clamp (the reason for fe_modes)
    lam = sla.eigh(fe.K, fe.M, eigvals_only=True)[:4]
    naive = np.sign(lam) * np.sqrt(np.abs(lam)) / (2 * math.pi)
    np.testing.assert_allclose(m.freq_hz[1:], naive[1:], rtol=1e-6)
    # shapes are mass-normalised and M-orthogonal
    np.testing.assert_allclose(m.shapes.T @ fe.M @ m.shapes, np.eye(4), atol=1e-9)
    w2 = (2 * math.pi * m.freq_hz) ** 2
    np.testing.assert_allclose(m.shapes.T @ fe.K @ m.shapes, np.diag(w2), atol=1e-8 * w2.max())


def _simply_supported_hz(n_el, L, EI_, rhoA, rhoI, phi_fn, n):
    le = L / n_el
    ke, me = beam_element(EI_, rhoA, rhoI, le, phi_fn(le))
    nd = 2 * (n_el + 1)
    K = np.zeros((nd, nd))
    M = np.zeros((nd, nd))
    for e in range(n_el):
        s = slice(2 * e, 2 * e + 4)
        K[s, s] += ke
        M[s, s] += me
    keep = [d for d in range(nd) if d not in (0, nd - 2)]  # w = 0 at both ends
    lam = sla.eigh(K[np.ix_(keep, keep)], M[np.ix_(keep, keep)], eigvals_only=True,
                   subset_by_index=[0, n - 1])
    return np.sqrt(lam) / (2 * math.pi)


def test_timoshenko_element_matches_simply_supported_closed_form():
    """Thick beam (r = 0.05 m, L = 0.4 m), exact Timoshenko SS frequencies.

    For w = W sin kx, ψ = Ψ cos kx (k = nπ/L) the Timoshenko equations give
    (ρAω² − κGAk²)(ρIω² − EIk² − κGA) − (κGAk)² = 0, a quadratic in ω²; the lower root
    is the bending frequency.
    """
    p = PARAMS
    sec = CircularSection(0.05)
    L = 0.4
    E, G, rho = p.youngs_modulus, p.shear_modulus(), p.density
    A, I = sec.area, sec.second_moment
    kGA = sec.shear_coefficient(p.poisson_ratio) * G * A
    EI_ = E * I
    exact = []
    for n in (1, 2, 3):
        k = n * math.pi / L
        a = rho * A * rho * I
        b = -(rho * A * (E * I * k**2 + kGA) + rho * I * kGA * k**2)
        c = kGA * k**2 * E * I * k**2
        w2 = (-b - math.sqrt(b * b - 4 * a * c)) / (2 * a)
        exact.append(math.sqrt(w2) / (2 * math.pi))
    got = _simply_supported_hz(200, L, EI_, rho * A, rho * I,
                               lambda le: 12 * EI_ / (kGA * le**2), 3)
    np.testing.assert_allclose(got, exact, rtol=1e-3)
    # and the shear/rotary effect is real here: Euler–Bernoulli is off by > 1 %
    eb = [(n * math.pi / L) ** 2 * math.sqrt(EI_ / (rho * A)) / (2 * math.pi) for n in (1, 2, 3)]
    assert abs(eb[2] - exact[2]) / exact[2] > 0.01


def test_timoshenko_tends_to_euler_bernoulli_for_slender_beam():
    eb = fe_modes(assemble_beam(R, 0.53, PARAMS), 3).freq_hz
    ti = fe_modes(assemble_beam(R, 0.53, PARAMS, theory="timoshenko"), 3).freq_hz
    # slenderness l/r ≈ 44: shear lowers the first mode by well under 0.1 %
    assert 0 < (eb[1] - ti[1]) / eb[1] < 1e-3


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"radius": 0.0}, "radius must be > 0"),
        ({"radius": -0.01}, "radius must be > 0"),
        ({"radius": float("nan")}, "radius must be > 0"),
        ({"length": 0.0}, r"length must be in \(0, 0.53\]"),
        ({"length": 0.54}, r"length must be in \(0, 0.53\]"),
        ({"length": "x"}, "length must be a number"),
        ({"n_elements": 0}, r"n_elements must be an integer in \[1, 1000\]"),
        ({"n_elements": 2.5}, r"n_elements must be an integer in \[1, 1000\]"),
        ({"n_elements": MAX_ELEMENTS + 1}, r"n_elements must be an integer in \[1, 1000\]"),
        ({"theory": "rayleigh"}, "theory must be one of"),
    ],
    ids=lambda v: str(v) if isinstance(v, dict) else "",
)
def test_bad_input_is_rejected(kwargs, match):
    args = {"radius": R, "length": 0.43, **kwargs}
    with pytest.raises(ParameterError, match=match):
        assemble_beam(**args)


def test_any_length_in_range_and_any_radius_accepted():
    for l in (1e-3, 0.1, 0.53):
        assert assemble_beam(0.5, l, n_elements=5).length == pytest.approx(l)


# ------------------------------------------------------------------ fine meshes (issue 15)
@pytest.mark.parametrize("n_elements", [400, pytest.param(MAX_ELEMENTS, marks=pytest.mark.slow)])
@pytest.mark.parametrize("length", [0.33, 0.53], ids=lambda l: f"l={l}")
def test_fine_mesh_reduces_and_matches_cantilever_with_tip_mass(n_elements, length):
    """Every mesh the schema accepts reduces (the rigid-mode check used to fail from 400
    elements on) and its modes match the analytic cantilever with tip mass."""
    from cddopt.reduction import craig_bampton

    fe = assemble_beam(R, length, PARAMS, n_elements=n_elements)
    cb = craig_bampton(fe, 2)
    exact = cantilever_tip_mass_hz(length, PARAMS.gripper_mass, 2)
    # worst-case rounding of f1 at 1000 elements is 4e-4 (cddopt.model.MAX_ELEMENTS); the
    # finite clamp (2.5e11 N/m) moves the exact rigid-clamp value by ~1e-5
    np.testing.assert_allclose(cb.fixed_interface_hz, exact, rtol=1e-4)
    # the free-free modes of the full model agree with those of the reduced one below
    # the kept modes' range (CB with two modes is exact to ~1e-4 on the first)
    full = fe_modes(fe, 3).freq_hz
    assert full[0] == 0.0 and cb.freq_hz[0] == 0.0
    np.testing.assert_allclose(cb.freq_hz[1], full[1], rtol=1e-4)


@pytest.mark.slow
def test_fine_mesh_timoshenko_converged():
    """Timoshenko at the largest mesh equals its own 100-element value (h⁴ convergence)."""
    from cddopt.reduction import craig_bampton

    coarse = craig_bampton(assemble_beam(R, 0.33, PARAMS, 100, "timoshenko"), 2)
    fine = craig_bampton(assemble_beam(R, 0.33, PARAMS, MAX_ELEMENTS, "timoshenko"), 2)
    np.testing.assert_allclose(fine.fixed_interface_hz, coarse.fixed_interface_hz, rtol=1e-4)
    np.testing.assert_allclose(fine.freq_hz[1:], coarse.freq_hz[1:], rtol=1e-4)


@pytest.mark.parametrize("n_elements", [10, pytest.param(MAX_ELEMENTS, marks=pytest.mark.slow)])
def test_rigid_check_detects_a_small_stiffness_to_ground(n_elements):
    """The rounding-based rigid-mode check still sees a 1e3 N/m spring to ground at the
    tip (≈ 1e-13 of the largest stiffness at 1000 elements), and passes without it."""
    import dataclasses

    from cddopt.reduction import craig_bampton

    fe = assemble_beam(R, 0.33, PARAMS, n_elements=n_elements)
    craig_bampton(fe, 2)
    free_free_modes(fe.K, fe.M, fe.rigid_mode, 2, pivot=fe.motor_dof)
    K = np.array(fe.K)
    K[fe.tip_dof, fe.tip_dof] += 1e3
    grounded = dataclasses.replace(fe, K=K)
    with pytest.raises(ModelError, match="not free along"):
        craig_bampton(grounded, 2)
    with pytest.raises(ModelError, match="not free along"):
        free_free_modes(K, fe.M, fe.rigid_mode, 2, pivot=fe.motor_dof)
