"""Does scipy's ``least_squares(method="lm")`` take the same step from the same f and J?

The tuner (cddopt/tuning.py) relies on LM being a pure function of what the callbacks
return.  This script checks that, in one process, on a rounding-dominated problem: the
PID gain box's sine map (as in the tuner) and a residual that changes by ~1e-7 relative
over the whole box, with a forward-difference Jacobian.  It repeats the same call and
logs every x the solver asks for and every Jacobian it is given; for each repeat that
differs it prints the first point where it does, and whether everything the solver had
been given until then was bit-identical (then the solver itself, not the callbacks,
decided differently).  numpy and scipy only; prints, asserts nothing.

Measured (scipy 1.17.1, numpy 2.4.6, 2-core x86-64): 22 of 99 repeats take another first
step (x differs by 2.3e-12) after bit-identical f(x0) and J(x0).  J here is numerically
rank one (singular values 0.32, 7e-11, 5e-11: the residual depends on the gains only
through one sum).  With a full-rank J, and on the shipped studies' tunings (25 repeats
each of the paper-plant LTI tuning at 2000 N, no limit and 500 N), every repeat is
bit-identical.

    python benchmarks/lm_determinism.py [repeats]   (default 80)
"""
from __future__ import annotations

import sys

import numpy as np
import scipy
from scipy.optimize import least_squares

MASS = 28.0  # kg, the paper's moving mass
LOG_LO = np.log([0.5, 0.1, 1e-3])  # bandwidth Hz, damping, integral ratio (the tuner's box)
LOG_HI = np.log([200.0, 5.0, 1.0])
C, H = 0.5 * (LOG_LO + LOG_HI), 0.5 * (LOG_HI - LOG_LO)
T = np.linspace(0.0, 1.0, 200)
REF = np.full_like(T, 0.1)


def gains(u: np.ndarray) -> np.ndarray:
    """K_P, K_I, K_D of the unconstrained variables u (sine map into the box)."""
    bw, zeta, rho = np.exp(C + H * np.sin(u / H))
    w = 2 * np.pi * bw
    kp = MASS * w**2
    return np.array([kp, rho * w * kp, 2 * zeta * MASS * w])


def residual(u: np.ndarray) -> np.ndarray:
    g = gains(u)
    s = abs(g[0]) * 1e-6 + abs(g[1]) * 1e-4 + abs(g[2]) * 1e-3
    return REF - REF * (1 - 1 / (1 + s)) * (1 - np.exp(-T * 30))


def main(repeats: int) -> None:
    log: list[tuple] = []

    def fun(u):
        log.append(("f", u.copy()))
        return residual(u)

    def jac(u):
        f0 = residual(u)
        J = np.empty((f0.size, u.size))
        for j in range(u.size):
            uj = u.copy()
            uj[j] += 1e-6
            J[:, j] = (residual(uj) - f0) / 1e-6
        log.append(("J", u.copy(), J.copy()))
        return J

    u0 = np.arcsin((np.log([5.0, 0.7, 0.1]) - C) / H) * H  # 5 Hz start
    runs = []
    for _ in range(repeats):
        log.clear()
        least_squares(fun, u0, jac=jac, method="lm", ftol=1e-8, xtol=1e-8, gtol=1e-12,
                      x_scale=1.0, max_nfev=100)
        runs.append(list(log))
    base, n_diff = runs[0], 0
    for k, run in enumerate(runs[1:], 1):
        for i, (a, b) in enumerate(zip(base, run, strict=False)):
            same = a[0] == b[0] and all(np.array_equal(p, q)
                                        for p, q in zip(a[1:], b[1:], strict=True))
            if not same:
                n_diff += 1
                print(f"repeat {k}: first difference at solver call {i} ({a[0]}); all "
                      f"{i} earlier calls and their values bit-identical; "
                      f"x differs by {np.max(np.abs(a[1] - b[1])):.1e}")
                break
    print(f"scipy {scipy.__version__}, numpy {np.__version__}: {n_diff} of {repeats - 1} "
          "repeats differ from the first")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 80)
