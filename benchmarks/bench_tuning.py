"""LM tuning inside the gain box: time, simulations and cost per tuning, against the old
unbounded single-start tuner; and the finite-difference Jacobian checked.

Run: ``.venv/bin/python benchmarks/bench_tuning.py [--repeats N]`` (or ``make bench``).

Case (the paper's plant and the study's final defaults): r = 0.012 m, 100 elements,
20 lengths, 2 modes; 0.1 m pulse train (period 0.4 s, 5 pulses) while the length
sweeps 0.53 → 0.33 → 0.53 m over 2 s; force limit 2000 N (also none and 500 N for the
LTI tuning); derivative on the measurement (c = 0); fast solver.

* LTI: starts 5, 15, 40 Hz, screened, LM from the best (the study default) — median
  wall time of ``--repeats`` runs, simulations, cost; the old tuner (LM on ln K from
  the one loop-shaping start at 15 Hz crossover, no box) on the same case.
* LPV: from the interpolated schedule of LTI tunings on a 0.1 m step at 0.33, 0.43,
  0.53 m (projected into the box), as the study does.
* Jacobian: forward differences (step 1e-6 in θ) against central ones (1e-4) at the
  LTI start and optimum.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from scipy.optimize import least_squares

from cddopt.chain import build_lpv, length_grid, reduced_models
from cddopt.controllers import ControllerOptions
from cddopt.model import BeamParameters
from cddopt.simulate import FastSimulator
from cddopt.trajectories import constant_length, pulse_train, step_reference, varying_length
from cddopt.tuning import (
    DEFAULT_START_BANDWIDTHS_HZ,
    GainBox,
    box_start,
    initial_gains,
    interpolate_lpv_gains,
    lpv_parametrisation,
    lti_parametrisation,
    tune_pid,
)

#: derivative on the measurement (c = 0), as the shipped study
C0 = {"setpoint_weight_d": 0.0}

RADIUS = 0.012
STROKE = 0.1  # m
FORCE_LIMIT = 2000.0  # N


def tv(res):
    m = res.metrics()
    return m.tv1, m.tv2


def cost_of(res) -> float:
    e = np.asarray(res.r - res.x_g, float)
    return 0.5 * float(np.einsum("i,i->", e, e))


def old_tuner(sim, x0: np.ndarray, max_evaluations: int = 400) -> tuple[np.ndarray, float, int,
                                                                          float]:
    """The tuner before the box: LM on θ = ln K from one start, forward differences."""
    n = [0]
    t0 = time.perf_counter()

    def f(th):
        n[0] += 1
        with np.errstate(over="ignore"):
            g = np.exp(th)
        if not np.all(np.isfinite(g)):
            return np.full(sim.t.size, 1e3)
        r = sim.run(g)
        return r.r - r.x_g if r.stable else np.full(r.r.size, 1e3)

    def jac(th):
        f0 = f(th)
        return np.column_stack([(f(th + 1e-6 * e) - f0) / 1e-6 for e in np.eye(th.size)])

    try:
        sol = least_squares(f, np.log(x0), jac=jac, method="lm", ftol=1e-8, xtol=1e-8,
                            gtol=1e-12, max_nfev=max_evaluations // 4)
        g = np.exp(sol.x)
    except ValueError:  # overflow of a gain
        g = x0
    return g, cost_of(sim.run(g)), n[0], time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    t0 = time.perf_counter()
    lpv = build_lpv(reduced_models(RADIUS, length_grid(20), n_elements=100))
    print(f"model r = {RADIUS} m, 100 elements, 20 lengths: {time.perf_counter() - t0:.1f} s")
    mass = BeamParameters().moving_mass(RADIUS)  # kg, docs/model.md §1
    box = GainBox(mass)
    ref = pulse_train(STROKE, 0.4, 0.5, 5, 0.0)
    length = varying_length(2.0, (0.33, 0.53))
    starts = np.stack([box_start(box, f) for f in DEFAULT_START_BANDWIDTHS_HZ])

    print(f"\nLTI tuning, {STROKE} m pulses, 2 s, starts {DEFAULT_START_BANDWIDTHS_HZ} Hz "
          f"(median of {args.repeats})")
    for limit in (FORCE_LIMIT, None, 500.0):
        opts = ControllerOptions("lti", force_limit=limit, **C0)
        sim = FastSimulator(lpv, None, ref, length, opts, 2.0)
        sim.run(starts[0])  # compile / load the kernel
        runs = [tune_pid(sim.run, starts, lti_parametrisation(box), tv)
                for _ in range(args.repeats)]
        res = runs[0]
        w = statistics.median(r.wall_s for r in runs)
        c = box.coordinates(res.gains)
        print(f"  force limit {limit} N: {w:.3f} s, {res.n_evaluations} simulations "
              f"({1e3 * w / res.n_evaluations:.2f} ms each), {res.n_iterations} iterations, "
              f"cost {res.cost:.5g} m^2 (start costs "
              f"{np.array2string(res.start_costs, precision=4)})"
              f"; f_bw {c[0]:.3g} Hz, zeta {c[1]:.3g}, rho {c[2]:.3g}; {res.message}")
        og, oc, on, ow = old_tuner(sim, initial_gains(mass, 15.0))
        print(f"    old tuner: {ow:.3f} s, {on} simulations, cost {oc:.5g} m^2, gains "
              f"{np.array2string(og, precision=3)}")

    print("\nLPV tuning from the interpolated schedule, force limit 2000 N")
    fixed = []
    for l in (0.33, 0.43, 0.53):
        s = FastSimulator(lpv, None, step_reference(STROKE), constant_length(l),
                          ControllerOptions("lti", force_limit=FORCE_LIMIT, **C0), 0.5)
        r = tune_pid(s.run, starts, lti_parametrisation(box), tv)
        fixed.append(r.gains)
        print(f"  LTI on the step at l = {l} m: {r.wall_s:.3f} s, {r.n_evaluations} "
              f"simulations; {r.message}")
    interp = interpolate_lpv_gains((0.33, 0.43, 0.53), fixed)
    simv = FastSimulator(lpv, None, ref, length,
                         ControllerOptions("lpv", force_limit=FORCE_LIMIT, **C0), 2.0)
    pv = lpv_parametrisation((0.33, 0.53), box)
    simv.run(interp)
    runs = [tune_pid(simv.run, interp, pv, tv) for _ in range(args.repeats)]
    res = runs[0]
    w = statistics.median(r.wall_s for r in runs)
    print(f"  LPV: {w:.3f} s (median of {args.repeats}), {res.n_evaluations} simulations, "
          f"{res.n_iterations} iterations, cost {res.cost:.5g} m^2 (interpolated "
          f"{cost_of(simv.run(interp)):.5g}); schedule range [f_bw, zeta, rho] "
          f"{np.array2string(pv.schedule_range(res.gains), precision=3)}; {res.message}")

    # Jacobian check at the LTI start and optimum (2000 N)
    sim = FastSimulator(lpv, None, ref, length,
                        ControllerOptions("lti", force_limit=FORCE_LIMIT, **C0), 2.0)
    p = lti_parametrisation(box)
    opt = tune_pid(sim.run, starts, p, tv).gains
    for label, gains in (("start", starts[1]), ("optimum", opt)):
        theta, _ = p.to_theta(gains)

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
        print(f"Jacobian at the {label}: |column| "
              f"{np.array2string(np.linalg.norm(J_cen, axis=0), precision=2)} m, forward vs "
              f"central relative error {np.array2string(err, precision=2)}; one forward "
              f"Jacobian {1e3 * t_j:.1f} ms")


if __name__ == "__main__":
    main()
