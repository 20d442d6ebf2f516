"""LM tuning: time per tuning, and the finite-difference Jacobian checked and timed.

Run: ``.venv/bin/python benchmarks/bench_tuning.py`` (or ``make bench``).

For the nominal radius on the default varying-length case (2 s, fast solver):
* one LTI and one LPV tuning (median of 3 wall times, simulations counted);
* the forward-difference Jacobian the tuner uses (step 1e-6 in log-gain) against a
  central-difference one with step 1e-4 (an independent estimate, O(h²)): relative
  error per column, and the time of one Jacobian.  (At the optimum K_P and K_I sit
  near zero — θ very negative — so their columns vanish and their relative error is
  noise on a zero column: look at |column|.)
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from cddopt.chain import build_lpv, length_grid, reduced_models
from cddopt.controllers import ControllerOptions
from cddopt.simulate import FastSimulator
from cddopt.trajectories import default_varying_case
from cddopt.tuning import initial_gains, lpv_parametrisation, lti_parametrisation, tune_pid


def tv(res):
    m = res.metrics()
    return m.tv1, m.tv2


def main() -> None:
    radius = 0.012
    lpv = build_lpv(reduced_models(radius, length_grid(20)))
    ref, length = default_varying_case(2.0)
    mass = 25 + 7800 * np.pi * radius**2 * 0.53 + 1.2
    sim = FastSimulator(lpv, None, ref, length, None, 2.0)
    x0 = initial_gains(mass, 15.0)
    sim.run(x0)  # compile / load the kernel

    runs = []
    for _ in range(3):
        res = tune_pid(sim.run, x0, lti_parametrisation(), tv)
        runs.append(res)
    w = statistics.median(r.wall_s for r in runs)
    print(f"LTI tuning: {w:.2f} s, {runs[0].n_evaluations} simulations "
          f"({1e3 * w / runs[0].n_evaluations:.2f} ms each), {runs[0].n_iterations} iterations")

    simv = FastSimulator(lpv, None, ref, length, ControllerOptions(kind="lpv"), 2.0)
    g6 = np.array([x0[0], 0.0, x0[1], 0.0, x0[2], 0.0])  # the LTI start, unscheduled
    resv = tune_pid(simv.run, g6, lpv_parametrisation((0.33, 0.53)), tv)
    print(f"LPV tuning: {resv.wall_s:.2f} s, {resv.n_evaluations} simulations, "
          f"{resv.n_iterations} iterations")

    # Jacobian check at the LTI optimum and at the start point
    p = lti_parametrisation()
    for label, gains in (("start", x0), ("optimum", runs[0].gains)):
        theta = p.to_theta(gains)

        def f(th):
            r = sim.run(p.to_gains(th))
            return r.r - r.x_g

        t0 = time.perf_counter()
        f0 = f(theta)
        J_fwd = np.column_stack([(f(theta + 1e-6 * e) - f0) / 1e-6 for e in np.eye(3)])
        t_j = time.perf_counter() - t0
        J_cen = np.column_stack([(f(theta + 1e-4 * e) - f(theta - 1e-4 * e)) / 2e-4
                                 for e in np.eye(3)])
        err = np.linalg.norm(J_fwd - J_cen, axis=0) / np.maximum(np.linalg.norm(J_cen, axis=0),
                                                               1e-300)
        print(f"Jacobian at the {label} (gains {np.array2string(gains, precision=3)}): "
              f"|column| {np.array2string(np.linalg.norm(J_cen, axis=0), precision=2)} m, "
              f"forward vs central relative error {np.array2string(err, precision=2)}; "
              f"one forward Jacobian {1e3 * t_j:.1f} ms")


if __name__ == "__main__":
    main()
