"""A tuned controller in the form a drive takes it: the 2-DOF PID law in continuous and
discrete time, its gain schedule on a length grid, and the frozen loop's L, S, T.

The law (docs/model.md §3), from the reference r and the measurement y (m) to F_m (N)::

    F = K_P (b r − y) + K_I ∫(r − y) dt + K_D D(s) (c r − y),   D(s) = s / (1 + s/ω_d)

so ``F = C_r(s) r − C_y(s) y`` with

    C_r(s) = b K_P + K_I/s + c K_D ω_d s/(s + ω_d),
    C_y(s) =   K_P + K_I/s +   K_D ω_d s/(s + ω_d).

Discrete time, sample period T, term by term (each exact for its method, so their sum is
the method applied to C_r and C_y; the test checks it against python-control's
``sample_system``):

========  =============================  ======================================
term      Tustin  s = (2/T)(z − 1)/(z + 1)  ZOH (step invariant)
========  =============================  ======================================
K_I/s     K_I T/2 · (1 + z⁻¹)/(1 − z⁻¹)  K_I T · z⁻¹/(1 − z⁻¹)
D term    K_D ω_d · 2(1 − z⁻¹)/((2 + ω_dT) − (2 − ω_dT) z⁻¹)
                                            K_D ω_d · (1 − z⁻¹)/(1 − e^(−ω_dT) z⁻¹)
========  =============================  ======================================

Not in the linear law and stated beside it: the force clamp at ±F_max and the
conditional integration (the integrator holds while F_m is saturated).

Every quantity is SI: gains in N/m, N/(m s), N s/m; ω_d rad/s; T s; lengths m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

__all__ = ["DISCRETE_METHODS", "PidLaw", "continuous_tf", "default_sample_period",
           "discrete_terms", "discrete_tf", "frozen_lst", "gain_schedule"]

#: The discretisations offered, by name.
DISCRETE_METHODS: tuple[str, ...] = ("tustin", "zoh")

Method = Literal["tustin", "zoh"]


@dataclass(frozen=True, slots=True)
class PidLaw:
    """The 2-DOF PID at one length: gains (SI), derivative corner ω_d (rad/s) and the
    set-point weights b (proportional) and c (derivative)."""

    kp: float
    ki: float
    kd: float
    derivative_omega: float
    b: float = 1.0
    c: float = 1.0


def default_sample_period(derivative_omega: float) -> float:
    """T = 1/(10 f_d) with f_d = ω_d/2π: the derivative filter's corner a decade below
    the sample rate (a fifth of the Nyquist frequency), so that Tustin and ZOH keep its
    shape; 1e-4 s (10 kHz, a servo drive's position loop) for the 1 kHz default."""
    return 2 * math.pi / (10.0 * float(derivative_omega))


def continuous_tf(law: PidLaw, path: Literal["r", "y"]) -> tuple[np.ndarray, np.ndarray]:
    """Numerator and denominator (powers of s, highest first) of C_r (``"r"``) or C_y.

    Over the common denominator s (s + ω_d)::

        C(s) = [(w_p K_P + w_d K_D ω_d) s² + (w_p K_P ω_d + K_I) s + K_I ω_d] / (s² + ω_d s)

    with (w_p, w_d) = (b, c) for r and (1, 1) for y.
    """
    wp, wd_ = (law.b, law.c) if path == "r" else (1.0, 1.0)
    w = law.derivative_omega
    num = np.array([wp * law.kp + wd_ * law.kd * w, wp * law.kp * w + law.ki, law.ki * w])
    return num, np.array([1.0, w, 0.0])


def discrete_terms(law: PidLaw, sample_period: float, method: Method) -> dict[str, dict]:
    """The three terms as difference equations in z⁻¹: ``{"num": [b0, b1], "den": [1, a1]}``
    for the integrator (on e = r − y) and the filtered derivative (on c r − y, per unit
    K_D ω_d included), the proportional term a gain (module table)."""
    T, w = float(sample_period), law.derivative_omega
    if method == "tustin":
        integ = {"num": [law.ki * T / 2, law.ki * T / 2], "den": [1.0, -1.0]}
        g = 2 * law.kd * w / (2 + w * T)
        deriv = {"num": [g, -g], "den": [1.0, -(2 - w * T) / (2 + w * T)]}
    elif method == "zoh":
        integ = {"num": [0.0, law.ki * T], "den": [1.0, -1.0]}
        p = math.exp(-w * T)
        deriv = {"num": [law.kd * w, -law.kd * w], "den": [1.0, -p]}
    else:
        raise ValueError(f"method must be one of {DISCRETE_METHODS}, got {method!r}")
    return {"proportional": {"gain_on_r": law.b * law.kp, "gain_on_y": law.kp},
            "integral": integ, "derivative": {**deriv, "weight_on_r": law.c}}


def discrete_tf(law: PidLaw, path: Literal["r", "y"], sample_period: float,
                method: Method) -> tuple[np.ndarray, np.ndarray]:
    """C_r(z) or C_y(z) as one transfer function: numerator and denominator in powers of
    z⁻¹ (b0 + b1 z⁻¹ + b2 z⁻², 1 + a1 z⁻¹ + a2 z⁻²), the sum of :func:`discrete_terms`."""
    t = discrete_terms(law, sample_period, method)
    wp, wd_ = (law.b, law.c) if path == "r" else (1.0, 1.0)
    di, dd = np.array(t["integral"]["den"]), np.array(t["derivative"]["den"])
    den = np.convolve(di, dd)
    num = (wp * law.kp * den + np.convolve(t["integral"]["num"], dd)
           + wd_ * np.convolve(t["derivative"]["num"], di))
    return num, den


def gain_schedule(gains6, lengths) -> np.ndarray:
    """K_P, K_I, K_D (rows) of an LPV PID K = K0 + l K1 at ``lengths`` (m)."""
    g = np.asarray(gains6, float)
    lengths = np.asarray(lengths, float)
    return np.stack([g[2 * i] + lengths * g[2 * i + 1] for i in range(3)])


def frozen_lst(plant: tuple, law: PidLaw, freq_hz) -> dict[str, np.ndarray]:
    """The frozen loop at one length: L = C_y P, S = 1/(1 + L), T = L/(1 + L) (complex,
    at ``freq_hz``), P = C (jωI − A)⁻¹ B + D from F_m (N) to the encoder (m)."""
    A, B, C, D = (np.atleast_2d(np.asarray(x, float)) for x in plant)
    s = 2j * math.pi * np.asarray(freq_hz, float)
    n = A.shape[0]
    P = np.array([(C @ np.linalg.solve(si * np.eye(n) - A, B))[0, 0] + D[0, 0] for si in s])
    num, den = continuous_tf(law, "y")
    L = np.polyval(num, s) / np.polyval(den, s) * P
    return {"L": L, "S": 1.0 / (1.0 + L), "T": L / (1.0 + L)}


def loop_gain(plant: tuple, law: PidLaw):
    """The frozen loop gain L(s) = C_y(s) P(s) as a python-control ``StateSpace`` (for
    :func:`cddopt.metrics.loop_margins`): P from F_m (N) to the encoder (m)."""
    import control

    A, B, C, D = (np.atleast_2d(np.asarray(x, float)) for x in plant)
    num, den = continuous_tf(law, "y")
    return control.series(control.tf2ss(num, den), control.ss(A, B, C, D))
