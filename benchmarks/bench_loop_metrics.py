"""The drive's loop margins: time per design against one simulation of the same design
(``make bench``).

Printed (medians of repeats in this one process, r = 0.012 m, the paper's plant):

1. one simulation of the default varying-length pulse case (2 s, fast solver);
2. the margins of a design at one length and over the 21-length frozen grid
   (:func:`cddopt.loop_metrics.margins_over_lengths`), continuous and sampled
   (10 kHz, one sample of delay, 1 kHz current loop);
3. the time-varying rate bound over 41 lengths (:func:`cddopt.ltv_stability`);
4. the tuner's M_S penalty per gain set (:class:`cddopt.loop_metrics.SensitivityPeaks`)
   and its one-off preparation.

Set CDDOPT_BENCH_QUICK=1 for fewer repeats.
"""

from __future__ import annotations

import os
import statistics
import time

import numpy as np

from cddopt.chain import build_lpv, length_grid, reduced_models
from cddopt.closed_loop import ClosedLoopModel
from cddopt.drive import Drive
from cddopt.fixed_step import FastSimulator
from cddopt.loop_metrics import SensitivityPeaks, margins_over_lengths
from cddopt.lpv import Basis
from cddopt.ltv_stability import lyapunov_rate_bound
from cddopt.trajectories import default_varying_case

GAINS = np.array([6.85e5, 1.9e7, 1.4e4])  # the README's Table II design (N/m, N/(m s), N s/m)
REPEATS = 3 if os.environ.get("CDDOPT_BENCH_QUICK") else 7


def _median(fn, n=REPEATS) -> float:
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    lpv = build_lpv(reduced_models(0.012, length_grid(20)), Basis.parse("power:-2"))
    model = ClosedLoopModel(lpv)
    ref, length = default_varying_case()
    sim = FastSimulator(lpv, reference=ref, length=length, duration=2.0)
    sim.run(GAINS)  # compile
    t_sim = _median(lambda: sim.run(GAINS))
    grid = np.linspace(0.33, 0.53, 21)
    keep = model.loop_states()
    rows = [("one simulation (2 s, fast)", t_sim)]
    for name, drive in (("continuous", Drive()),
                        ("10 kHz, delay 1, 1 kHz current loop",
                         Drive(sample_period=1e-4, current_loop_bandwidth_hz=1000.0))):
        rows.append((f"margins, 1 length, {name}",
                     _median(lambda d=drive: margins_over_lengths(model, GAINS, d, [0.43]))))
        rows.append((f"margins, 21 lengths, {name}",
                     _median(lambda d=drive: margins_over_lengths(model, GAINS, d, grid))))
    rows.append(("rate bound, 41 lengths", _median(lambda: lyapunov_rate_bound(
        lambda l: model.closed_loop(l, GAINS)[0][np.ix_(keep, keep)],
        np.linspace(0.33, 0.53, 41)), n=max(1, REPEATS // 2))))
    drive = Drive(sample_period=1e-4, current_loop_bandwidth_hz=1000.0)
    rows.append(("M_S penalty: preparation, 21 lengths",
                 _median(lambda: SensitivityPeaks(model, drive, grid))))
    peaks = SensitivityPeaks(model, drive, grid)
    rows.append(("M_S penalty: one gain set, 21 lengths", _median(lambda: peaks.m_s(GAINS))))
    print("| what | median [s] | × one simulation |")
    print("|---|---|---|")
    for name, t in rows:
        print(f"| {name} | {t:.4g} | {t / t_sim:.3g} |")


if __name__ == "__main__":
    main()
