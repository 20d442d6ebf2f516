"""Force feedforward F_m = sat(m̂ a_r + c_v v_r + F_PID) in every solver.

The plant of the exactness test is the simplest the simulator accepts: a rigid mass m
(a Craig–Bampton model with no flexible mode, ``ẍ = F/m``, x_g = x_m = x) on a frame
that feels no force and measures nothing (one decoupled degree of freedom with zero
force and output vectors, so x_c ≡ 0 and the encoder is x).  With ``F_ff = m a_r`` and
the loop at rest on r(0) = 0 the error obeys ``m ë = −F_PID(e)`` from zero initial
conditions: e ≡ 0, and any tracking error is the solver's.
"""

from __future__ import annotations

import numpy as np
import pytest

from cddopt.controllers import ControllerOptions
from cddopt.fixed_step import CosimSimulator, FastSimulator
from cddopt.multibody import MultibodyModel
from cddopt.reduction import CBModel
from cddopt.reference_sim import ReferenceSimulator
from cddopt.trajectories import point_to_point, pulse_train, varying_length

MASS = 28.0
GAINS = [7.0e5, 1.9e7, 1.46e4]  # the nominal design (12 mm, Table II)
STROKE = 0.1


def _rigid_mass(m: float = MASS) -> CBModel:
    z = np.zeros((0,))
    return CBModel(length=0.43, radius=0.012, n_modes=0, damping_ratio=0.0,
                   fixed_interface_hz=z, Psi=np.ones((2, 1)), M_r=np.array([[m]]),
                   K_r=np.zeros((1, 1)), C_r=np.zeros((1, 1)), freq_hz=np.zeros(1),
                   A=np.array([[0.0, 1.0], [0.0, 0.0]]), B=np.array([[0.0], [1.0 / m]]),
                   C_acc=np.zeros((2, 2)), D_acc=np.full((2, 1), 1.0 / m),
                   C_disp=np.array([[1.0, 0.0], [1.0, 0.0]]))


def _no_frame() -> MultibodyModel:
    return MultibodyModel.from_matrices([[1.0]], [[1.0]], [[1.0]], [0.0], [0.0])


def _profile():
    return point_to_point([STROKE], dwell=0.05, delay=0.01)


def _rigid_run(cls, ffm):
    res = cls(_rigid_mass(), _no_frame(), _profile(), 0.43,
              ControllerOptions(feedforward_mass=ffm), duration=0.2).run(GAINS)
    assert res.stable
    assert np.all(res.x_c == 0.0)
    return res


def test_exact_mass_feedforward_tracks_a_rigid_mass_exactly():
    err = {(cls.solver, ffm): float(np.max(np.abs(res.r - res.x_g)))
           for cls, ffm in ((FastSimulator, None), (FastSimulator, MASS),
                            (ReferenceSimulator, MASS))
           for res in [_rigid_run(cls, ffm)]}
    # without feedforward the PID alone lags the profile by ~1e-3 of the stroke
    assert err["fast", None] > 1e-4 * STROKE
    # with it: zero to solver accuracy (the reference solver: rtol 1e-10; the fixed-step
    # solver sees r linear inside each 100 µs step, ≤ a_max h²/8 = 3.8e-8 m off at its
    # middle: measured 2.7e-8 m of tracking error)
    assert err["reference", MASS] < 1e-9 * STROKE
    assert err["fast", MASS] < 5e-7 * STROKE
    assert err["fast", MASS] < 1e-3 * err["fast", None]


def test_a_wrong_mass_leaves_an_error_of_its_size():
    # F_ff = (m + Δm) a_r on a mass m: the PID must reject Δm a_r, an error ∝ Δm (the
    # loop is linear without a force limit)
    x = {dm: _rigid_run(FastSimulator, MASS + dm).x_g for dm in (0.0, 1.0, 2.0)}
    d1, d2 = x[1.0] - x[0.0], x[2.0] - x[0.0]
    assert np.max(np.abs(d1)) > 1e-5 * STROKE
    np.testing.assert_allclose(d2, 2 * d1, rtol=0, atol=1e-9 * np.max(np.abs(d1)))


@pytest.fixture(scope="module")
def lpv():
    from cddopt.chain import build_lpv, length_grid, reduced_models

    return build_lpv(reduced_models(0.012, length_grid(5), n_elements=20))


def _moving_mass() -> float:
    from cddopt.model import BeamParameters

    return BeamParameters().moving_mass(0.012)


def test_feedforward_lowers_the_rms_error_of_the_nominal_design(lpv):
    # the full plant (flexible beam, frame, carriage), Z moving during the X moves
    ref = point_to_point(stroke=STROKE, count=2, dwell=0.15)
    length = varying_length(1.0, lpv.length_range)
    rms = {}
    for ffm in (None, _moving_mass()):
        c = ControllerOptions(force_limit=2000.0, feedforward_mass=ffm)
        res = FastSimulator(lpv, None, ref, length, c, duration=1.0).run(GAINS)
        assert res.stable
        rms[ffm] = float(np.sqrt(np.mean((res.r - res.x_g) ** 2)))
    assert rms[_moving_mass()] < 0.5 * rms[None]


def test_feedforward_lowers_the_rms_error_through_the_drive(lpv):
    # the same through configs/paper.yaml's drive (the loop configs/pick-place.yaml runs):
    # PID sampled at 8 kHz, one sample of delay, a 1 kHz first-order current loop; F_ff
    # is sampled with the PID (docs/model.md §3)
    from cddopt.drive import Drive

    drive = Drive(sample_period=1.25e-4, delay_samples=1, current_loop_bandwidth_hz=1000.0,
                  current_loop_order=1)
    ref = point_to_point(stroke=STROKE, count=2, dwell=0.15)
    length = varying_length(1.0, lpv.length_range)
    rms = {}
    for ffm in (None, _moving_mass()):
        c = ControllerOptions(force_limit=2000.0, feedforward_mass=ffm,
                              sample_period=drive.sample_period, drive=drive)
        res = FastSimulator(lpv, None, ref, length, c, duration=1.0).run(GAINS)
        assert res.stable and float(np.max(np.abs(res.F_m))) < 2000.0  # never saturated
        rms[ffm] = float(np.sqrt(np.mean((res.r - res.x_g) ** 2)))
    assert rms[_moving_mass()] < 0.5 * rms[None]


@pytest.mark.parametrize("sampled, varying", [
    (False, False),
    pytest.param(True, False, marks=pytest.mark.slow),
    pytest.param(False, True, marks=pytest.mark.slow),  # ~2 min: the LPV yardstick
    pytest.param(True, True, marks=pytest.mark.slow)])
def test_every_solver_agrees_with_the_reference_with_feedforward(lpv, sampled, varying):
    T = 0.5 if varying else 0.2
    ref = point_to_point([STROKE], dwell=0.05)
    length = varying_length(T, lpv.length_range) if varying else 0.43
    c = ControllerOptions(force_limit=2000.0, feedforward_mass=_moving_mass(),
                          feedforward_viscous=50.0,
                          sample_period=1e-4 if sampled else None)
    args = (lpv, None, ref, length, c)
    yard = ReferenceSimulator(*args, duration=T).run(GAINS)
    fast = FastSimulator(*args, duration=T)
    runs = {"fast": fast.run(GAINS),
            "generic": FastSimulator(*args, duration=T, kernel="generic").run(GAINS),
            "batch": fast.run_batch(np.array([GAINS] * 8))[0]}
    if not sampled:
        assert fast.kernel.startswith("unrolled")
        runs["cosim"] = CosimSimulator(*args, duration=T, macro_step=1e-4).run(GAINS)
    for name, res in runs.items():
        tol = 5e-4 if name == "cosim" else 1e-5  # co-simulation: O(H) coupling error
        for sig in ("x_g", "x_m", "encoder"):
            err = np.max(np.abs(getattr(res, sig) - getattr(yard, sig)))
            assert err < tol * STROKE, (name, sig, err)
        assert np.max(np.abs(res.F_m - yard.F_m)) < (50.0 if name == "cosim" else 5.0)
    # the compiled kernels agree bit for bit
    np.testing.assert_array_equal(runs["fast"].x_g, runs["generic"].x_g)
    np.testing.assert_array_equal(runs["batch"].x_g, runs["generic"].x_g)


def test_feedforward_of_a_pulse_train_is_zero(lpv):
    # a step has no acceleration but impulses: F_ff = 0, the run is the one without it
    ref = pulse_train(0.05, 0.2, 0.5, 2)
    runs = [FastSimulator(lpv, None, ref, 0.43, ControllerOptions(feedforward_mass=m),
                          duration=0.4).run(GAINS) for m in (None, _moving_mass())]
    np.testing.assert_array_equal(runs[0].x_g, runs[1].x_g)


def test_feedforward_options_are_checked():
    from cddopt.errors import ParameterError

    with pytest.raises(ParameterError, match="feedforward_mass"):
        ControllerOptions(feedforward_mass=-1.0)
    with pytest.raises(ParameterError, match="feedforward_viscous needs"):
        ControllerOptions(feedforward_viscous=3.0)
    assert "feedforward_mass" not in ControllerOptions().as_dict()
