"""Cold `cddopt run` of configs/pick-place.yaml against configs/paper.yaml, side by side.

Run: ``.venv/bin/python benchmarks/bench_pick_place.py [--repeats N] [--jobs J]``.

Issue 19.8: the placement study runs cold in no more than 2x the paper study's cold
time.  Each run is a real subprocess in a fresh folder with an empty stage cache and an
empty numba cache (``NUMBA_CACHE_DIR``), so FE, CB, fit, every tuning and the kernel
compilation are included.  The two studies alternate (paper, pick-place, paper, ...) so
that a change of the machine's load falls on both.  Reported per study: the median
wall time and the median CPU time (user + sys of the run and the workers it waited
for: with ``--jobs 1``, the default, every simulation is in it), and their ratios.  On
a machine shared with other jobs the CPU-time ratio is the one to read.  Also reported:
the simulations each run made (the sum of the tunings' ``n_evaluations`` in its
results.h5), the count the CPU time follows on a loaded machine.  ``--keep DIR`` keeps
each run's results folder as ``DIR/<study>-<repeat>`` (tables, results.h5).
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STUDIES = ("paper", "pick-place")


def simulations(results_h5: Path) -> int:
    """Closed-loop simulations of a run: its tunings' ``n_evaluations``, summed."""
    import h5py

    with h5py.File(results_h5, "r") as f:
        return int(sum(int(g["tuning"].attrs["n_evaluations"]) for g in f["designs"].values()
                       if "tuning" in g))


def cold_run(study: str, jobs: int, keep: Path | None = None
             ) -> tuple[float, float, int, int]:
    """(wall s, CPU s, exit code, simulations) of one cold run of configs/``study``.yaml."""
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, NUMBA_CACHE_DIR=str(Path(tmp) / "numba"))
        cmd = [sys.executable, "-m", "cddopt", "run", str(ROOT / "configs" / f"{study}.yaml"),
               "--quiet", "--jobs", str(jobs), "--out", "run", "--cache", "cache"]
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        p = subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True, check=False)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        n_sim = simulations(Path(tmp) / "run" / "results.h5") if p.returncode in (0, 1) else 0
        if keep is not None and p.returncode in (0, 1):
            shutil.copytree(Path(tmp) / "run", keep, dirs_exist_ok=True)
    if p.returncode not in (0, 1):
        print(p.stdout[-2000:], p.stderr[-2000:], file=sys.stderr)
        raise SystemExit(f"{study}: run failed with exit code {p.returncode}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, p.returncode, n_sim


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--keep", type=Path, default=None, help="keep each run's results here")
    args = ap.parse_args()
    times: dict[str, list[tuple[float, float]]] = {s: [] for s in STUDIES}
    for k in range(args.repeats):
        for s in STUDIES:
            keep = args.keep / f"{s}-{k + 1}" if args.keep else None
            wall, cpu, rc, n_sim = cold_run(s, args.jobs, keep)
            times[s].append((wall, cpu))
            print(f"repeat {k + 1}: {s:<11} cold wall {wall:7.1f} s, CPU {cpu:7.1f} s "
                  f"(exit {rc}, {n_sim} simulations)", flush=True)
    med = {s: (statistics.median(w for w, _ in v), statistics.median(c for _, c in v))
           for s, v in times.items()}
    for s, (w, c) in med.items():
        print(f"{s:<11} median of {args.repeats}: wall {w:7.1f} s, CPU {c:7.1f} s")
    (pw, pc), (qw, qc) = med["paper"], med["pick-place"]
    print(f"pick-place / paper: wall {qw / pw:.2f}x, CPU {qc / pc:.2f}x   target <= 2x")


if __name__ == "__main__":
    main()
