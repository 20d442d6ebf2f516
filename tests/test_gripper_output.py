"""The gripper output of the LPV beam: the paper's ∬ a_g against x_g = x_m + d.

docs/model.md §2.4.  Independent answers: the Craig–Bampton model's own x_g/F_m
(python-control), and the physics of a beam at rest (no static deflection without force:
x_g − x_m → 0 once the force is gone, with ζ = 0.01 within a few seconds).
"""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from cddopt.chain import build_lpv, length_grid, reduced_models
from cddopt.closed_loop import ClosedLoopModel
from cddopt.controllers import ControllerOptions
from cddopt.errors import ParameterError
from cddopt.fixed_step import FastSimulator
from cddopt.model import BeamParameters
from cddopt.multibody import MultibodyModel
from cddopt.trajectories import point_to_point, table_length

RADIUS = 0.012


@pytest.fixture(scope="module")
def models():
    return reduced_models(RADIUS, length_grid(5), n_elements=20)


@pytest.fixture(scope="module")
def beams(models):
    return {g: build_lpv(models, gripper_output=g)
            for g in ("paper_double_integral", "relative_deflection")}


def _xg_frf(beam, length, freq_hz):
    """x_g/F_m of the beam block frozen at ``length`` (python-control)."""
    m = ClosedLoopModel(beam)
    A, B = m.beam_matrices([length])
    nb = m.n_beam
    sys = control.ss(A[0], B[0].reshape(-1, 1), m.c_g[:nb].reshape(1, -1), [[0.0]])
    return control.frequency_response(sys, 2 * math.pi * freq_hz).complex.ravel()


def test_frozen_transfer_is_the_papers(models, beams):
    # at a frozen length x_g/F_m = G_m/s² + d = G_g/s² − c_1/s: the paper's transfer but
    # for the first-order term c_1 of G_g − G_m at s = 0, which is a fit error (zero for
    # the reduced model); measured ≤ 6e-3 of |x_g| (at 0.53 m near the 160 Hz
    # anti-resonance, where x_g is small), 1e-5 below 80 Hz
    f = np.geomspace(1.0, 300.0, 200)
    m = BeamParameters().moving_mass(RADIUS)
    for cb in (models[0], models[2], models[-1]):   # grid lengths
        new = _xg_frf(beams["relative_deflection"], cb.length, f)
        old = _xg_frf(beams["paper_double_integral"], cb.length, f)
        assert np.max(np.abs(new - old) / np.abs(old)) < 1e-2
        # and the difference is exactly c_1/s (c_0 = 0): s (old − new) is one constant
        c1 = (old - new) * 2j * math.pi * f
        np.testing.assert_allclose(c1, c1[0], rtol=1e-6, atol=0)
        # below the first mode both are the reduced model's (the rigid mass, 1/(m ω²))
        ref = cb.frf("xg", f)
        low = f < 5.0
        assert np.max(np.abs(new[low] / ref[low] - 1)) < 5e-3
        # at 1 Hz, plus the quasi-static deflection d(0) m ω² (1.2e-3 at 0.53 m)
        assert abs(abs(new[0]) * m * (2 * math.pi * f[0]) ** 2 - 1) < 3e-3


def _after_move(beam):
    """One 0.1 m move with F_m = m a_r alone (gains 0), Z 0.53 → 0.33 m during its end,
    then F_m = 0 for 2.8 s: (x_g − x_m at the end, x_m at the end)."""
    m = BeamParameters().moving_mass(RADIUS)
    ref = point_to_point([0.1], dwell=0.1)
    length = table_length([0.0, 0.0993, 0.1993, 3.0], [0.53, 0.53, 0.33, 0.33])
    no_frame = MultibodyModel.from_matrices([[1.0]], [[1.0]], [[1.0]], [0.0], [0.0])
    res = FastSimulator(beam, no_frame, ref, length, ControllerOptions(feedforward_mass=m),
                        duration=3.0).run([0.0, 0.0, 0.0])
    assert res.stable, res.reason
    assert np.all(res.F_m[res.t > 0.16] == 0.0)
    return float(res.x_g[-1] - res.x_m[-1]), res


def test_deflection_decays_at_rest_after_length_changed_under_load(beams):
    d_new, res = _after_move(beams["relative_deflection"])
    d_old, _ = _after_move(beams["paper_double_integral"])
    # a damped beam at rest: the first mode (ζ = 0.01, ≥ 34 Hz) decays by e^-6 in 2.8 s
    # from a deflection of ~100 µm: well below 1 µm
    assert abs(d_new) < 1e-6
    late = res.t > 2.0
    assert np.max(np.abs(res.x_g[late] - res.x_m[late])) < 1e-6
    # the paper's double integral keeps a velocity error: hundreds of µm, growing
    assert abs(d_old) > 1e-4


def test_frozen_length_moves_give_the_same_response(beams):
    # at a constant length the two formulations realise the same x_g/F_m: the gripper
    # after a move agrees to the fit accuracy (µm on a 0.1 m stroke)
    m = BeamParameters().moving_mass(RADIUS)
    ref = point_to_point([0.1], dwell=0.2)
    w = 2 * math.pi * 10.0
    kp = m * w * w
    gains = [kp, 0.1 * kp * w, 1.4 * math.sqrt(m * kp)]
    out = {}
    for g, beam in beams.items():
        res = FastSimulator(beam, None, ref, 0.43, ControllerOptions(feedforward_mass=m),
                            duration=0.4).run(gains)
        out[g] = res
    a, b = out["relative_deflection"], out["paper_double_integral"]
    np.testing.assert_array_equal(a.encoder, b.encoder)   # the loop never sees x_g
    assert np.max(np.abs(a.x_g - b.x_g)) < 2e-3 * np.max(np.abs(a.x_g - a.x_m))


def test_an_unknown_gripper_output_is_refused(beams):
    b = beams["paper_double_integral"]
    with pytest.raises(ParameterError, match="gripper_output"):
        type(b)(b.radius, b.ag, b.am, "rigid")


def test_the_study_schema_offers_the_library_choices():
    from typing import get_args

    from cddopt.chain import GRIPPER_OUTPUTS
    from cddopt.study.schema import ModelSection

    ann = ModelSection.model_fields["gripper_output"].annotation
    assert set(get_args(ann)) == set(GRIPPER_OUTPUTS)
    assert ModelSection().gripper_output == "relative_deflection"
