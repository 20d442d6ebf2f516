"""PID controllers: gain vectors, options (incl. the 2-DOF set-point weights), transfer
functions, closed form on a double integrator (all three solvers)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal as sig

from cddopt.controllers import (
    DEFAULT_DERIVATIVE_OMEGA,
    ControllerOptions,
    expand_gains,
    gains_at_length,
    pid2dof_state_space,
    pid_state_space,
)
from cddopt.errors import ParameterError
from cddopt.multibody import MultibodyModel
from cddopt.reduction import CBModel
from cddopt.simulate import make_simulator
from cddopt.trajectories import constant_length, step_reference


def test_expand_gains_orders_and_validates():
    assert expand_gains([1, 2, 3], "lti").tolist() == [1, 0, 2, 0, 3, 0]
    assert expand_gains(range(6), "lpv").tolist() == [0, 1, 2, 3, 4, 5]
    with pytest.raises(ParameterError, match="needs 3 gains"):
        expand_gains([1, 2], "lti")
    with pytest.raises(ParameterError, match="finite"):
        expand_gains([1, np.nan, 3], "lti")
    with pytest.raises(ParameterError):
        expand_gains([1, 2, 3], "pid")


def test_gains_at_length_is_affine():
    g6 = expand_gains([1.0, 10.0, 2.0, 20.0, 3.0, 30.0], "lpv")
    assert gains_at_length(g6, 0.5) == pytest.approx((6.0, 12.0, 18.0))


@pytest.mark.parametrize("kw", [dict(kind="pi"), dict(derivative_omega=0.0),
                                dict(sample_period=-1e-3), dict(force_limit=math.inf)],
                         ids=["kind", "omega", "ts", "fmax"])
def test_options_reject_bad_values(kw):
    with pytest.raises(ParameterError):
        ControllerOptions(**kw)


def test_default_filter_is_1khz():
    assert ControllerOptions().derivative_omega == pytest.approx(2 * math.pi * 1000)
    assert DEFAULT_DERIVATIVE_OMEGA == pytest.approx(6283.185307179586)


def test_pid_state_space_matches_parallel_form():
    kp, ki, kd, wd = 2e5, 1e6, 3e3, 2 * math.pi * 500
    A, B, C, D = pid_state_space(kp, ki, kd, wd)
    for w in (0.3, 10.0, 1e3, 1e5):
        s = 1j * w
        g = C @ np.linalg.solve(s * np.eye(2) - A, B) + D
        assert g == pytest.approx(kp + ki / s + kd * s / (1 + s / wd), rel=1e-12)


# --------------------------------------------------------------------------- double integrator
MASS = 20.0


def _double_integrator() -> CBModel:
    """A rigid mass m as a 'reduced beam': state [ξ, ξ̇], x_g = x_m = ξ."""
    z = np.zeros((1, 1))
    return CBModel(length=0.43, radius=0.012, n_modes=0, damping_ratio=0.0,
                   fixed_interface_hz=np.zeros(0), Psi=np.ones((1, 1)), M_r=np.array([[MASS]]),
                   K_r=z, C_r=z, freq_hz=np.zeros(1), A=np.array([[0.0, 1.0], [0.0, 0.0]]),
                   B=np.array([[0.0], [1.0 / MASS]]), C_acc=np.zeros((2, 2)),
                   D_acc=np.full((2, 1), 1.0 / MASS), C_disp=np.array([[1.0, 0.0], [1.0, 0.0]]))


def _no_frame() -> MultibodyModel:
    """A frame that is not measured (x_c ≡ 0 in the encoder) and not forced."""
    return MultibodyModel.from_matrices([[1.0]], [[1.0]], [[1.0]], [0.0], [0.0])


def _closed_form(kp, ki, kd, wd, t):
    """Step response of C(s)/(m s² + C(s)) by partial fractions (sum of exponentials)."""
    # C(s) = [kp s (1 + s/wd) + ki (1 + s/wd) + kd s²] / [s (1 + s/wd)]
    num_c = np.polyadd(np.polyadd(kp * np.array([1 / wd, 1.0, 0.0]),
                                  ki * np.array([1 / wd, 1.0])), kd * np.array([1.0, 0.0, 0.0]))
    den_c = np.array([1 / wd, 1.0, 0.0])
    den = np.polyadd(MASS * np.polymul([1.0, 0.0, 0.0], den_c), num_c)
    # Y(s) = num_c / (den s)
    r, p, k = sig.residue(num_c, np.polymul(den, [1.0, 0.0]))
    y = np.real(np.sum(r[:, None] * np.exp(np.outer(p, t)), axis=0))
    return y


@pytest.mark.parametrize("solver", ["fast", "reference", "cosim"])
def test_pid_on_double_integrator_matches_closed_form(solver):
    kp, ki, kd = 4.0e4, 1.0e5, 1.5e3
    wd = 2 * math.pi * 200.0
    opts = ControllerOptions("lti", wd)
    kw = {"macro_step": 1e-4} if solver == "cosim" else {}
    sim = make_simulator(solver, _double_integrator(), _no_frame(), step_reference(),
                         constant_length(0.43), opts, 0.3, **kw)
    res = sim.run([kp, ki, kd])
    y = _closed_form(kp, ki, kd, wd, res.t)
    tol = 1e-6 if solver != "cosim" else 1e-4
    assert res.stable
    assert np.max(np.abs(res.x_m - y)) < tol
    assert np.max(np.abs(res.encoder - y)) < tol
    assert np.max(np.abs(res.x_g - res.x_m)) < 1e-12


def test_p_only_oscillator_is_a_cosine():
    kp = 2.0e4
    sim = make_simulator("fast", _double_integrator(), _no_frame(), step_reference(),
                         constant_length(0.43), ControllerOptions(), 0.2)
    res = sim.run([kp, 0.0, 0.0])
    w = math.sqrt(kp / MASS)
    assert np.max(np.abs(res.x_m - (1 - np.cos(w * res.t)))) < 1e-7


def test_force_saturation_and_sampling_are_applied():
    opts = ControllerOptions("lti", 2 * math.pi * 200.0, sample_period=1e-3, force_limit=500.0)
    for solver in ("fast", "reference"):
        sim = make_simulator(solver, _double_integrator(), _no_frame(), step_reference(),
                             constant_length(0.43), opts, 0.05)
        res = sim.run([4.0e4, 1.0e5, 1.5e3])
        assert np.max(np.abs(res.F_m)) == pytest.approx(500.0)
        # zero-order hold: F is constant between samples (10 output samples per period)
        blocks = res.F_m[:-1].reshape(-1, 10)
        assert np.all(np.ptp(blocks, axis=1) == 0.0)
        if solver == "fast":
            fast = res
    ref = res
    assert np.max(np.abs(fast.x_m - ref.x_m)) < 1e-6


# --------------------------------------------------------------------------- 2-DOF PID
@pytest.mark.parametrize(("field", "value"), [
    ("setpoint_weight_p", 1.5), ("setpoint_weight_d", -0.1), ("setpoint_weight_p", math.nan),
    ("setpoint_weight_d", math.nan), ("setpoint_weight_d", math.inf),
    ("setpoint_weight_p", "1")], ids=["b1.5", "c-0.1", "bnan", "cnan", "cinf", "bstr"])
def test_setpoint_weights_outside_0_1_are_rejected_naming_the_field(field, value):
    with pytest.raises(ParameterError, match=rf"{field} must be a number in \[0, 1\]"):
        ControllerOptions(**{field: value})


def test_options_defaults_and_as_dict_carry_the_2dof_fields():
    o = ControllerOptions()
    assert (o.setpoint_weight_p, o.setpoint_weight_d, o.anti_windup) == (1.0, 1.0, True)
    assert not o.clamping  # no force limit: nothing to clamp
    o = ControllerOptions("lpv", force_limit=300.0, setpoint_weight_p=0.5,
                          setpoint_weight_d=0.0, anti_windup=False)
    d = o.as_dict()
    assert (d["setpoint_weight_p"], d["setpoint_weight_d"], d["anti_windup"]) == (0.5, 0.0,
                                                                               False)
    assert not o.clamping
    assert ControllerOptions(force_limit=300.0).clamping
    with pytest.raises(ParameterError, match="anti_windup"):
        ControllerOptions(anti_windup="no")


@pytest.mark.parametrize(("b", "c"), [(1.0, 1.0), (0.5, 0.0), (0.0, 0.3)])
def test_pid2dof_state_space_matches_the_weighted_parallel_form(b, c):
    """r column: K_P b + K_I/s + K_D c s/(1 + s/ω_d); y column: −C(s) of the 1-DOF PID."""
    kp, ki, kd, wd = 3.0e4, 2.0e5, 1.2e3, 2 * math.pi * 300.0
    A, B, C, D = pid2dof_state_space(kp, ki, kd, wd, b, c)
    A1, B1, C1, D1 = pid_state_space(kp, ki, kd, wd)
    for s in (0.3j, 40j, 2e3 + 5e3j):
        G = (C @ np.linalg.solve(s * np.eye(2) - A, B) + D).ravel()
        deriv = s / (1 + s / wd)
        assert G[0] == pytest.approx(kp * b + ki / s + kd * c * deriv, rel=1e-12)
        assert G[1] == pytest.approx(-(kp + ki / s + kd * deriv), rel=1e-12)
        g1 = C1 @ np.linalg.solve(s * np.eye(2) - A1, B1) + D1
        assert G[1] == pytest.approx(-g1, rel=1e-12)
