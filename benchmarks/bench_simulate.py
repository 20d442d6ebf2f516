"""Closed-loop simulation: time per run of the default varying-length pulse case (2 s
simulated) for the fast, reference and cosim solvers, the numba compile time, and the
accuracy of each solver against the reference (``make bench``).

Printed tables (medians of repeats in this one process; ratios to fast):

1. timing on r = 0.012 m: preparation (gain-independent, once per trajectory), run
   median/min, ratio to fast, max error of any signal vs the reference (m per m of
   step), TV1/TV2 relative error; fast with its unrolled kernel and with the generic CSR
   kernel, and the compiled loop alone vs the Python around it;
2. numba compilation: first call in a fresh process with an empty cache (compile),
   and with the cache filled (load);
3. accuracy per catalogue radius: fast and cosim (H = 1 ms) vs reference on the
   default varying case and on a step at l = 0.33 m;
4. cosim error vs macro step H (Jacobi and Gauss–Seidel), observed order;
5. the drive in the loop: the same case sampled at 10 kHz through the drive (one
   sample of delay, a 1 kHz or 1.5 kHz first-order or a 1.5 kHz second-order current
   loop, 1.2 kHz low-pass, a notch
   scheduled on the first mode), and at configs/paper.yaml's 8 kHz with a 1 kHz current
   loop, against the continuous run and the plain sampled run,
   side by side, in CPU time (the machine may be shared; target: the drive <= 1.5x the
   continuous run).  ``--drive`` runs this table alone.

Set CDDOPT_BENCH_QUICK=1 for fewer repeats (3 reference runs, 1 s simulated is not
used: the case stays the 2 s default).
"""

from __future__ import annotations

import math
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

from cddopt.chain import build_lpv, length_grid, reduced_models
from cddopt.controllers import ControllerOptions
from cddopt.drive import Drive, LowPass, Notch
from cddopt.fixed_step import CosimSimulator, FastSimulator, compile_kernels
from cddopt.model import CATALOGUE_RADII_M
from cddopt.reference_sim import ReferenceSimulator
from cddopt.trajectories import constant_length, default_varying_case, step_reference

GAINS = np.array([1.0e5, 6.0e5, 2.3e3])  # hand-chosen LTI PID: N/m, N/(m s), N s/m
SIGNALS = ("x_m", "x_c", "x_g", "encoder")
QUICK = bool(os.environ.get("CDDOPT_BENCH_QUICK"))
DURATION = 2.0


def _err(a, b) -> float:
    return max(float(np.max(np.abs(getattr(a, k) - getattr(b, k)))) for k in SIGNALS)


def _tv_err(a, b) -> tuple[float, float]:
    ma, mb = a.metrics(), b.metrics()
    return abs(ma.tv1 / mb.tv1 - 1), abs(ma.tv2 / mb.tv2 - 1)


def _time_runs(sim, n: int) -> tuple[list[float], object]:
    times, res = [], None
    for _ in range(n):
        t0 = time.perf_counter()
        res = sim.run(GAINS)
        times.append(time.perf_counter() - t0)
    return times, res


def _time_kernel(sim, n: int) -> list[float]:
    """The compiled loop of ``sim.run`` alone (same arguments, no Python around it)."""
    from cddopt.controllers import expand_gains

    g6 = expand_gains(GAINS, sim.controller.kind)
    nsub = sim.substeps(g6)[0]
    out = np.zeros((sim.t.size, 6))
    _, kern = sim.unrolled_kernel
    args = sim.kernel_args.unrolled(g6, nsub, out)  # built once: the loop alone is timed
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        kern(*args)
        times.append(time.perf_counter() - t0)
    return times


def _compile_times() -> tuple[float, float]:
    code = ("import time; t = time.perf_counter(); "
            "from cddopt.simulate import compile_kernels; compile_kernels(); "
            "print(time.perf_counter() - t)")
    with tempfile.TemporaryDirectory() as d:
        env = {**os.environ, "NUMBA_CACHE_DIR": d}
        cold = float(subprocess.run([sys.executable, "-c", code], env=env, check=True,
                                    capture_output=True, text=True).stdout)
        warm = float(subprocess.run([sys.executable, "-c", code], env=env, check=True,
                                    capture_output=True, text=True).stdout)
    return cold, warm


def drive_table(lpv, r, l) -> None:
    """Table 5: the sampled loop through the drive vs the continuous run (module notes)."""
    def drive(f_cl: float, order: int = 1, ts: float = 1e-4) -> Drive:
        return Drive(sample_period=ts, delay_samples=1, current_loop_bandwidth_hz=f_cl,
                     current_loop_order=order, lowpass=LowPass(freq_hz=1200.0),
                     notches=(Notch(scheduled=True),))

    cases = (("continuous (paper)", ControllerOptions(), {}),
             ("continuous, generic kernel", ControllerOptions(), {"kernel": "generic"}),
             ("sampled 10 kHz, no drive", ControllerOptions(sample_period=1e-4), {}),
             ("drive: 10 kHz, delay 1, filters, 1 kHz current loop",
              ControllerOptions(sample_period=1e-4, drive=drive(1000.0)), {}),
             ("drive: 10 kHz, delay 1, filters, 1.5 kHz current loop",
              ControllerOptions(sample_period=1e-4, drive=drive(1500.0)), {}),
             ("drive: 10 kHz, delay 1, filters, 1.5 kHz 2nd-order current loop",
              ControllerOptions(sample_period=1e-4, drive=drive(1500.0, 2)), {}),
             # configs/paper.yaml's rate: its samples and the 100 us outputs make the
             # steps 25-100 us (32 000 steps)
             ("sampled 8 kHz, no drive", ControllerOptions(sample_period=1.25e-4), {}),
             ("drive: 8 kHz, delay 1, filters, 1 kHz current loop",
              ControllerOptions(sample_period=1.25e-4, drive=drive(1000.0, 1, 1.25e-4)), {}),
             # the same on a 125 us output grid (the drive's own sample instants, as a
             # drive's trace records them): the steps are the samples again; against the
             # continuous run on that grid
             ("continuous, 125 us outputs", ControllerOptions(), {"output_dt": 1.25e-4}),
             ("drive: 8 kHz, delay 1, filters, 1 kHz current loop, 125 us outputs",
              ControllerOptions(sample_period=1.25e-4, drive=drive(1000.0, 1, 1.25e-4)),
              {"output_dt": 1.25e-4}))
    sims = []
    for name, ctl, kw in cases:
        t0 = time.perf_counter()
        sim = FastSimulator(lpv, reference=r, length=l, controller=ctl, duration=DURATION,
                            **kw)
        sims.append((name, time.perf_counter() - t0, sim, sim.run(GAINS)))
    cpu: list[list[float]] = [[] for _ in sims]
    for _ in range(25):  # interleaved, so that a change of load hits every row alike
        for q, (_name, _prep, sim, _res) in enumerate(sims):
            t0 = time.process_time()
            sim.run(GAINS)
            cpu[q].append(time.process_time() - t0)
    rows = [(name, prep, statistics.median(c), min(c), sim.kernel, res.info["n_steps"],
             res.stable) for (name, prep, sim, res), c in zip(sims, cpu, strict=True)]
    # each row against the continuous run on its own output grid (the first row of it)
    grid = [kw.get("output_dt") for _name, _ctl, kw in cases]
    base = [rows[grid.index(g)][2] for g in grid]
    print("\n| loop | prep [s] | CPU median [ms] | CPU min [ms] | x continuous (same output "
          "grid) | kernel | RK4 steps | stable |")
    print("|---|---|---|---|---|---|---|---|")
    for (name, prep, med, mn, kern, n, ok), b in zip(rows, base, strict=True):
        print(f"| {name} | {prep:.3f} | {1e3 * med:.2f} | {1e3 * mn:.2f} | {med / b:.2f} "
              f"| {kern} | {n} | {ok} |")
    print("(CPU time, medians of 25 interleaved runs in this process; target: the drive <= "
          "1.5x continuous.  Behind the sampled PID the current loop's states are set to "
          "their exact held-command solution: its pole does not limit the RK4 step, "
          "fixed_step.default_step)")


def main() -> None:
    compile_kernels()
    if "--drive" in sys.argv[1:]:
        r, l = default_varying_case(DURATION)
        drive_table(build_lpv(reduced_models(0.012, length_grid(20))), r, l)
        return
    r, l = default_varying_case(DURATION)
    lpv = build_lpv(reduced_models(0.012, length_grid(20)))
    print(f"default varying case: {DURATION:g} s, 5 unit pulses, l 0.53 -> 0.33 -> 0.53 m, "
          f"r = 0.012 m, LTI PID {GAINS.tolist()}")

    # ---------------------------------------------------------------- 1. timing
    rows = []
    t0 = time.perf_counter()
    ref_sim = ReferenceSimulator(lpv, reference=r, length=l, duration=DURATION)
    prep_ref = time.perf_counter() - t0
    n_ref = 3 if QUICK else 5
    t_ref, ref = _time_runs(ref_sim, n_ref)
    t0 = time.perf_counter()
    fast_sim = FastSimulator(lpv, reference=r, length=l, duration=DURATION)
    prep_fast = time.perf_counter() - t0
    fast_sim.run(GAINS)  # warm-up
    t_fast, fast = _time_runs(fast_sim, 21)
    t0 = time.perf_counter()
    gen_sim = FastSimulator(lpv, reference=r, length=l, duration=DURATION, kernel="generic")
    prep_gen = time.perf_counter() - t0
    gen_sim.run(GAINS)
    t_gen, gen = _time_runs(gen_sim, 21)
    t_kernel = _time_kernel(fast_sim, 21)
    t0 = time.perf_counter()
    co_sim = CosimSimulator(lpv, reference=r, length=l, duration=DURATION, macro_step=1e-3)
    prep_co = time.perf_counter() - t0
    co_sim.run(GAINS)
    t_co, co = _time_runs(co_sim, 11)
    tight = ReferenceSimulator(lpv, reference=r, length=l, duration=DURATION, rtol=1e-12,
                               atol=1e-14).run(GAINS)
    med_fast = statistics.median(t_fast)
    for name, prep, times, res, acc_to in (
            ("fast", prep_fast, t_fast, fast, ref),
            ("fast, generic kernel", prep_gen, t_gen, gen, ref),
            ("reference", prep_ref, t_ref, ref, tight),
            ("cosim H=1ms", prep_co, t_co, co, ref)):
        med = statistics.median(times)
        tv1, tv2 = _tv_err(res, acc_to)
        rows.append((name, prep, med, min(times), len(times), med / med_fast,
                     _err(res, acc_to), tv1, tv2))
    print("\n| solver | prep [s] | run median [ms] | run min [ms] | repeats | x fast "
          "| max signal error [m/m] | TV1 rel err | TV2 rel err |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, prep, med, mn, n, ratio, err, tv1, tv2 in rows:
        print(f"| {name} | {prep:.3f} | {1e3 * med:.2f} | {1e3 * mn:.2f} | {n} | "
              f"{ratio:.1f} | {err:.2e} | {tv1:.1e} | {tv2:.1e} |")
    print("(fast and cosim against the reference; the reference (rtol 1e-10) against "
          "rtol 1e-12, atol 1e-14)")
    print(f"fast: {fast.info['n_steps']} RK4 steps of {1e6 * fast.info['max_step']:.0f} us, "
          f"reference: {ref.info['n_rhs']} right-hand-side calls")
    med_k = statistics.median(t_kernel)
    print(f"fast kernel: {fast_sim.kernel} (generic: {gen_sim.kernel}, results bitwise "
          f"equal: {all(np.array_equal(getattr(fast, k), getattr(gen, k)) for k in SIGNALS)})"
          f"; compiled loop alone {1e3 * med_k:.2f} ms, Python around it (gain expansion, "
          f"frozen-loop eigenvalue check, result object) {1e3 * (med_fast - med_k):.2f} ms")
    print(f"speed-up of fast over reference: {statistics.median(t_ref) / med_fast:.0f}x "
          f"(target >= 500x); fast median {1e3 * med_fast:.2f} ms (target <= 5 ms)")

    # ---------------------------------------------------------------- 2. compile
    cold, warm = _compile_times()
    print(f"\nnumba first call: {cold:.2f} s with an empty cache (compile), "
          f"{warm:.2f} s with the cache filled (load); not part of the run times above")

    # ---------------------------------------------------------------- 3. accuracy
    print("\n| radius [m] | case | fast max err | fast TV1/TV2 rel err | cosim 1 ms max err "
          "| ref TV1 | ref TV2 |")
    print("|---|---|---|---|---|---|---|")
    for radius in CATALOGUE_RADII_M:
        m = lpv if radius == 0.012 else build_lpv(reduced_models(radius, length_grid(20)))
        for case, (rr, ll) in (("varying pulses", (r, l)),
                               ("step l=0.33", (step_reference(), constant_length(0.33)))):
            kw = dict(reference=rr, length=ll, duration=DURATION)
            rf = ref if (radius == 0.012 and case == "varying pulses") else \
                ReferenceSimulator(m, **kw).run(GAINS)
            fa = FastSimulator(m, **kw).run(GAINS)
            cs = CosimSimulator(m, macro_step=1e-3, **kw).run(GAINS)
            tv1, tv2 = _tv_err(fa, rf)
            mr = rf.metrics()
            print(f"| {radius:.3f} | {case} | {_err(fa, rf):.2e} | {tv1:.1e} / {tv2:.1e} | "
                  f"{_err(cs, rf) if cs.stable else float('nan'):.2e}"
                  f"{'' if cs.stable else ' (diverged)'} | {mr.tv1:.4f} | {mr.tv2:.4f} |")

    # ---------------------------------------------------------------- 4. cosim vs H
    print("\n| macro step H [ms] | Jacobi max err | order | Gauss-Seidel max err | order |")
    print("|---|---|---|---|---|")
    prev = {}
    for H in (4e-3, 2e-3, 1e-3, 5e-4, 2.5e-4, 1.25e-4):
        cells = []
        for coupling in ("jacobi", "gauss-seidel"):
            res = CosimSimulator(lpv, reference=r, length=l, duration=DURATION, macro_step=H,
                                 coupling=coupling).run(GAINS)
            e = _err(res, ref) if res.stable else math.inf
            o = (math.log2(prev[coupling] / e) if coupling in prev and math.isfinite(e)
                 and math.isfinite(prev[coupling]) else math.nan)
            prev[coupling] = e
            cells += [f"{e:.3e}" if math.isfinite(e) else "diverged",
                      f"{o:.2f}" if math.isfinite(o) else "-"]
        print(f"| {1e3 * H:g} | " + " | ".join(cells) + " |")

    # ---------------------------------------------------------------- 5. the drive
    drive_table(lpv, r, l)


if __name__ == "__main__":
    main()
