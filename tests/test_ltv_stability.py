"""The rate bound of the LPV loop (cddopt.ltv_stability) against answers computed
elsewhere: a closed form, a classic frozen-stable but time-varying-unstable system
(Markus–Yamabe / Vinograd type), and solve_ivp on trajectories inside the bound."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cddopt.ltv_stability import lyapunov_rate_bound, max_length_rate


def rotating(theta: float) -> np.ndarray:
    """Frozen poles −1/4 ± j√7/4 for every θ, yet with θ = t the solution
    e^(t/2) (cos t, −sin t) grows (Khalil, Nonlinear Systems, Example 9.9 / Markus–Yamabe)."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[-1 + 1.5 * c * c, 1 - 1.5 * s * c], [-1 - 1.5 * s * c, -1 + 1.5 * s * s]])


def test_closed_form_of_a_scalar_system():
    # ẋ = −a(l) x, a = 2 + sin l: P = 1/(2a), N = 1, P' = −a'/(2a²) → ρ* = min 2a²/|a'|
    ls = np.linspace(0.0, 3.0, 301)
    r = lyapunov_rate_bound(lambda l: np.array([[-(2 + math.sin(l))]]), ls)
    ref = np.min(2 * (2 + np.sin(ls)) ** 2 / np.maximum(np.abs(np.cos(ls)), 1e-300))
    assert r.frozen_stable and r.rate_bound == pytest.approx(ref, rel=1e-6)


def test_frozen_stable_but_unstable_when_varying_is_never_certified():
    ls = np.linspace(0.0, 2 * math.pi, 241)
    assert all(np.max(np.linalg.eigvals(rotating(t)).real) < 0 for t in ls)
    r = lyapunov_rate_bound(rotating, ls)
    assert r.frozen_stable
    assert r.rate_bound < 1.0  # θ = t (rate 1) is unstable: the bound must not cover it
    sol = solve_ivp(lambda t, x: rotating(t) @ x, (0, 20), [1.0, 0.0], rtol=1e-10, atol=1e-12)
    assert np.linalg.norm(sol.y[:, -1]) > 1e3  # the instability the bound must respect


def test_a_trajectory_inside_the_bound_decays():
    ls = np.linspace(0.0, 2 * math.pi, 241)
    rate = 0.9 * lyapunov_rate_bound(rotating, ls).rate_bound
    period = 2 * (2 * math.pi) / rate  # a triangle wave over the whole grid at that rate

    def theta(t):
        u = (t % period) / period
        return 2 * math.pi * (2 * u if u < 0.5 else 2 - 2 * u)

    sol = solve_ivp(lambda t, x: rotating(theta(t)) @ x, (0, 4 * period), [1.0, 0.0],
                    rtol=1e-9, atol=1e-12, max_step=0.05)
    assert np.linalg.norm(sol.y[:, -1]) < 1e-2


def test_an_unstable_frozen_loop_proves_nothing():
    r = lyapunov_rate_bound(lambda l: np.array([[l - 0.5]]), np.linspace(0, 1, 11))
    assert not r.frozen_stable and r.rate_bound == 0.0 and not r.proves(0.0)


def test_max_length_rate():
    assert max_length_rate(np.array([0.0, 1.0, 2.0]), np.array([0.53, 0.33, 0.53])) == (
        pytest.approx(0.2))
    assert max_length_rate(np.array([0.0]), np.array([0.4])) == 0.0
