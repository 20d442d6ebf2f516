"""LM tuning core: gain recovery on an independent simulator, scaling, unstable guard."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from scipy import signal

from cddopt.errors import ParameterError
from cddopt.tuning import (
    initial_gains,
    interpolate_lpv_gains,
    lpv_parametrisation,
    lti_parametrisation,
    tune_pid,
)

MASS = 28.0
T = np.linspace(0.0, 0.6, 1201)
WD = 2 * math.pi * 1000


@dataclass
class Resp:
    r: np.ndarray
    x_g: np.ndarray
    stable: bool
    reason: str = ""


def pid_double_integrator(gains, r):
    """Closed loop of C(s) = Kp + Ki/s + Kd s/(1+s/ωd) on 1/(m s²), by scipy.signal."""
    kp, ki, kd = gains
    # C = [kp s (1+s/wd) + ki (1+s/wd) + kd s²] / [s (1+s/wd)]
    num_c = np.polyadd(np.polyadd(kp * np.array([1 / WD, 1, 0]), ki * np.array([1 / WD, 1])),
                       kd * np.array([1, 0, 0]))
    den_c = np.array([1 / WD, 1, 0])
    num_l = num_c
    den_l = np.polymul(den_c, [MASS, 0, 0])
    den_cl = np.polyadd(den_l, num_l)
    stable = bool(np.all(np.roots(den_cl).real < 0))
    if not stable:
        return np.full(T.size, np.nan), False
    _, y, _ = signal.lsim((num_l, den_cl), r, T)
    return y, True


def test_initial_gains_rule():
    kp, ki, kd = initial_gains(MASS, 10.0)
    wc = 2 * math.pi * 10
    # unit loop gain at the crossover for the PD part on 1/(m s²)
    assert abs(complex(kp, kd * wc)) / (MASS * wc**2) == pytest.approx(1.0, rel=1e-12)
    assert ki == pytest.approx(kp * wc / 10)


@pytest.mark.parametrize("start_factor", [0.5, 2.0], ids=["below", "above"])
def test_lm_recovers_gains_that_produced_a_target(start_factor):
    true = initial_gains(MASS, 12.0)
    r = np.where(T > 0.01, 1.0, 0.0)
    target, _ = pid_double_integrator(true, r)

    def simulate(g):
        y, ok = pid_double_integrator(g, r)
        return Resp(target, y, ok)

    res = tune_pid(simulate, true * start_factor, lti_parametrisation(),
                   lambda s: (1.0, 1.0), max_evaluations=400)
    assert res.success, res.message
    np.testing.assert_allclose(res.gains, true, rtol=1e-4)
    assert res.cost < 1e-10 * res.initial_cost
    assert res.n_iterations >= 1 and res.n_evaluations > res.n_iterations


def test_unstable_candidates_get_a_finite_penalty_and_result_says_so():
    r = np.ones(T.size)

    def simulate(g):
        return Resp(r, np.full(T.size, np.nan), False, "diverged")

    res = tune_pid(simulate, np.array([1e5, 1e6, 1e3]), lti_parametrisation(),
                   lambda s: (1.0, 1.0), max_evaluations=40)
    assert not res.stable and not res.success
    assert math.isfinite(res.cost) and res.cost == pytest.approx(10 * 0.5 * T.size)
    assert "unstable" in res.message and "diverged" in res.message


def test_lpv_parametrisation_round_trip_and_positivity():
    p = lpv_parametrisation((0.33, 0.53))
    g = np.array([2e5, -1.5e5, 1e6, 5e5, 900.0, 300.0])
    np.testing.assert_allclose(p.to_gains(p.to_theta(g)), g, rtol=1e-12)
    for theta in np.random.default_rng(1).normal(10, 3, size=(20, 6)):
        k = p.to_gains(theta)
        for l in (0.33, 0.43, 0.53):
            assert np.all(k[0::2] + l * k[1::2] > 0)


def test_interpolated_lpv_is_a_straight_line_fit():
    l = [0.33, 0.43, 0.53]
    G = [np.array([1.0 + 2 * x, 3.0 - x, 5.0 + 0.5 * x]) for x in l]
    np.testing.assert_allclose(interpolate_lpv_gains(l, G), [1, 2, 3, -1, 5, 0.5], atol=1e-12)
    with pytest.raises(ParameterError):
        interpolate_lpv_gains([0.4], [G[0]])


def test_bad_lti_gains():
    with pytest.raises(ParameterError, match="LTI gains must be finite and > 0"):
        lti_parametrisation().to_theta(np.array([1.0, -1.0, 1.0]))
    with pytest.raises(ParameterError, match="needs 3 gains"):
        lti_parametrisation().to_theta(np.array([1.0, 1.0]))
