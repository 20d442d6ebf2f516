"""Co-design speed: a batch of 64 designs against 64 single runs, and the co-design
study cold against the paper study cold, each pair measured side by side in one run.

Run: ``.venv/bin/python benchmarks/bench_codesign.py [--repeats 5] [--no-studies]``

1. **Batch vs single** (one core, this process, the 2 s pulse train with the length
   sweep, LPV PIDs), twice: the loop of configs/paper.yaml (*drive*: PID sampled at
   8 kHz, one sample of delay, 1 kHz current loop) and of configs/paper-continuous.yaml
   (*continuous*: ideal force source, continuous PID); 64 designs on 4 radii (16 each,
   all on one default grid) with random gains in the tuner's box.

   * *single*: each design evaluated alone, as an evaluator without batches must: the
     simulator of its radius built (from the fitted model), one run, its objectives;
   * *batch*: :func:`cddopt.study.codesign_run.evaluate_task`'s path — one simulator per
     radius, the 64 designs in one compiled call
     (:func:`cddopt.codesign.simulate_designs`), the objectives;
   * *prebuilt*: 64 ``sim.run`` calls and their objectives on simulators built
     beforehand (outside the timing): what the batch saves beyond sharing the
     simulator of a radius (one compiled call instead of 64).

   The results of batch and single are checked equal bit for bit.  Medians over
   ``--repeats``; goal: batch ≥ 3× single in throughput, no less than 2×.
2. **Studies cold** (subprocesses, empty stage cache and numba cache each):
   ``cddopt run configs/paper.yaml`` and ``cddopt run configs/codesign.yaml`` with
   ``--jobs 1``; goal: co-design ≤ 5× paper.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RADII = (0.010, 0.011, 0.012, 0.0125)


def _designs(study, n: int = 64, seed: int = 0):
    from cddopt.study.codesign_run import design_space

    sp = design_space(study, "lpv")
    lo, hi = sp.bounds()
    rng = np.random.default_rng(seed)
    X = rng.uniform(lo, hi, size=(n, lo.size))
    X[:, 0] = np.repeat(RADII, n // len(RADII))
    return sp, X


def batch_vs_single(repeats: int, config: str) -> None:
    from cddopt.codesign import design_values, simulate_designs
    from cddopt.study.physics import build_simulator, fit_radius
    from cddopt.study.schema import load_study

    study = load_study(ROOT / "configs" / config)
    study = study.model_copy(update={"codesign": load_study(
        ROOT / "configs" / "codesign.yaml").codesign})
    sp, X = _designs(study)
    lpvs = {r: fit_radius(study, r) for r in RADII}
    radii = [sp.radius(x) for x in X]
    gains = [sp.gains(x) for x in X]
    fl = study.controller.force_limit

    def single():
        out = []
        for r, g in zip(radii, gains, strict=True):
            sim = build_simulator(study, lpvs[r], "lpv", "pulses", None)
            res = sim.run(g)
            out.append((res, design_values(res, g, "lpv", r, sp.beam)))
        return out

    def batch():
        sims = {r: build_simulator(study, lpvs[r], "lpv", "pulses", None) for r in RADII}
        results = simulate_designs([sims[r] for r in radii], gains, [fl] * len(radii))
        return [(res, design_values(res, g, "lpv", r, sp.beam))
                for res, g, r in zip(results, gains, radii, strict=True)]

    prebuilt = {r: build_simulator(study, lpvs[r], "lpv", "pulses", None) for r in RADII}

    def runs_only():
        out = []
        for r, g in zip(radii, gains, strict=True):
            res = prebuilt[r].run(g)
            out.append((res, design_values(res, g, "lpv", r, sp.beam)))
        return out

    a, b = single(), batch()  # warm-up (compilation) and the equality check
    same = all(np.array_equal(x[0].x_g, y[0].x_g) and np.array_equal(x[0].F_m, y[0].F_m)
               for x, y in zip(a, b, strict=True))
    times = {"single": [], "batch": [], "prebuilt": []}
    for _ in range(repeats):  # interleaved: the same machine load for each
        for name, f in (("single", single), ("batch", batch), ("prebuilt", runs_only)):
            t0 = time.process_time()
            f()
            times[name].append(time.process_time() - t0)
    med = {k: statistics.median(v) for k, v in times.items()}
    n = len(X)
    kernel = prebuilt[RADII[0]].kernel
    print(f"{config}: 64 LPV designs on radii {', '.join(f'{r * 1e3:g}' for r in RADII)} "
          f"mm, 2 s pulses, kernel {kernel}; CPU time, median of {repeats}")
    for k, v in med.items():
        print(f"  {k:<10} {v:7.3f} s   {1e3 * v / n:6.2f} ms/design")
    print(f"  batch throughput / single: {med['single'] / med['batch']:.2f}x (goal >= 3x, "
          f"no less than 2x); / single on prebuilt simulators: "
          f"{med['prebuilt'] / med['batch']:.2f}x")
    print(f"  batch results equal to single runs bit for bit: {same}")


def _cold(study: Path, tmp: Path) -> tuple[float, int]:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp / "numba"))
    cmd = [sys.executable, "-m", "cddopt", "run", str(study), "--quiet", "--summary",
           "--jobs", "1", "--out", str(tmp / "run"), "--cache", str(tmp / "cache")]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True, check=False)
    dt = time.perf_counter() - t0
    if p.returncode not in (0, 1):
        print(p.stdout[-2000:], p.stderr[-2000:], file=sys.stderr)
        raise SystemExit(f"{study.name}: exit code {p.returncode}")
    return dt, p.returncode


def studies_cold() -> None:
    with tempfile.TemporaryDirectory() as t1, tempfile.TemporaryDirectory() as t2:
        paper, rc1 = _cold(ROOT / "configs" / "paper.yaml", Path(t1))
        cod, rc2 = _cold(ROOT / "configs" / "codesign.yaml", Path(t2))
    print(f"cold, --jobs 1: paper {paper:.1f} s (exit {rc1}), codesign {cod:.1f} s (exit "
          f"{rc2}): {cod / paper:.2f}x the paper study (goal <= 5x)")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-studies", action="store_true", help="only the batch comparison")
    args = ap.parse_args()
    for config in ("paper-continuous.yaml", "paper.yaml"):
        batch_vs_single(args.repeats, config)
    if not args.no_studies:
        studies_cold()


if __name__ == "__main__":
    main()
