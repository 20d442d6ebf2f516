"""Craig–Bampton stage: exactness, rigid mode, FRFs against the full FE model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cddopt.errors import ParameterError
from cddopt.fem import assemble_beam, fe_modes
from cddopt.model import BeamParameters
from cddopt.reduction import craig_bampton

PARAMS = BeamParameters()


def full_frf(fe, freq_hz, out_dof):
    """Undamped acceleration FRF of the full model, −ω² e_outᵀ (K − ω² M)⁻¹ e_motor.

    Solved in the relative coordinates where the rigid DOF drops out of K (so the
    solve is well posed at any ω > 0).
    """
    out = []
    for f in freq_hz:
        w = 2 * math.pi * f
        rhs = np.zeros(fe.n_dof)
        rhs[fe.motor_dof] = 1.0
        q = np.linalg.solve(fe.K - w**2 * fe.M, rhs)
        out.append(-(w**2) * q[out_dof])
    return np.array(out)


def test_all_interior_modes_reproduce_full_eigenvalues():
    fe = assemble_beam(0.012, 0.43, PARAMS, n_elements=8)
    cb = craig_bampton(fe, n_modes=fe.n_dof - 1, damping_ratio=0.0)
    full = fe_modes(fe, fe.n_dof).freq_hz
    np.testing.assert_allclose(cb.freq_hz, full, rtol=1e-9, atol=1e-9)


def test_reduced_matrices_structure_and_rigid_mode():
    fe = assemble_beam(0.012, 0.33, PARAMS)
    cb = craig_bampton(fe, 2)
    assert cb.freq_hz[0] == 0.0
    np.testing.assert_allclose(cb.M_r, cb.M_r.T)
    assert np.linalg.eigvalsh(cb.M_r).min() > 0
    np.testing.assert_allclose(cb.M_r[1:, 1:], np.eye(2), atol=1e-10)
    assert cb.M_r[0, 0] == pytest.approx(fe.total_mass, rel=1e-12)
    np.testing.assert_allclose(np.diag(cb.K_r)[1:], (2 * math.pi * cb.fixed_interface_hz) ** 2)
    # rigid mode undamped, flexible modes at ζ
    poles = np.linalg.eigvals(cb.A)
    assert np.sum(np.abs(poles) < 1e-9) == 2
    flex = poles[np.abs(poles) > 1e-9]
    np.testing.assert_allclose(-flex.real / np.abs(flex), 0.01, rtol=1e-9)


def test_cb_frequencies_close_to_full_model():
    fe = assemble_beam(0.012, 0.53, PARAMS)
    cb = craig_bampton(fe, 2)
    full = fe_modes(fe, 3).freq_hz
    np.testing.assert_allclose(cb.freq_hz[1:], full[1:], rtol=1e-4)


@pytest.mark.parametrize("output,row", [("am", "motor"), ("ag", "tip")])
def test_frf_matches_full_model_below_third_mode(output, row):
    fe = assemble_beam(0.012, 0.43, PARAMS)
    cb = craig_bampton(fe, 2, damping_ratio=0.0)
    dof = fe.motor_dof if row == "motor" else fe.tip_dof
    # away from the resonances (47.7 and 446 Hz); the truncation error of 2 kept modes
    # grows with frequency: < 0.2 % up to 80 Hz, < 1 % at 200 Hz
    f = np.array([2.0, 20.0, 80.0, 200.0])
    ref = full_frf(fe, f, dof)
    got = cb.frf(output, f).real
    np.testing.assert_allclose(got[:3], ref[:3], rtol=2e-3)
    np.testing.assert_allclose(got[3], ref[3], rtol=1e-2)


@pytest.mark.parametrize("output", ["ag", "am"])
def test_low_frequency_acceleration_is_rigid_body(output):
    fe = assemble_beam(0.016, 0.43, PARAMS)
    cb = craig_bampton(fe, 2)
    # a/F → 1/m_total as ω → 0 (the whole axis accelerates as one mass)
    assert cb.frf(output, np.array([1e-3]))[0].real == pytest.approx(1 / fe.total_mass,
                                                                       rel=1e-6)


def test_displacement_outputs_are_double_integrals():
    cb = craig_bampton(assemble_beam(0.012, 0.43, PARAMS), 2)
    f = np.array([5.0, 60.0, 300.0])
    s = 2j * math.pi * f
    for a, x in (("ag", "xg"), ("am", "xm")):
        np.testing.assert_allclose(cb.frf(a, f), s**2 * cb.frf(x, f), rtol=1e-10)


@pytest.mark.parametrize("n_modes", [0, -1, 3.0, True])
def test_bad_n_modes(n_modes):
    fe = assemble_beam(0.012, 0.43, PARAMS, n_elements=4)
    with pytest.raises(ParameterError, match="n_modes"):
        craig_bampton(fe, n_modes)
    with pytest.raises(ParameterError, match="n_modes"):
        craig_bampton(fe, fe.n_dof)


@pytest.mark.parametrize("zeta", [-0.1, 1.0])
def test_bad_damping(zeta):
    fe = assemble_beam(0.012, 0.43, PARAMS, n_elements=4)
    with pytest.raises(ParameterError, match="damping_ratio"):
        craig_bampton(fe, 2, zeta)
