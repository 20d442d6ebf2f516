"""Throughput of the design-space study: serial, loky × 2, dask LocalCluster × 2.

Run: ``.venv/bin/python benchmarks/bench_cluster.py [--repeats R] [--radii K]`` (or
``make bench``).

One worker (the base of the scaling ratio) is the serial run with BLAS capped at one
thread (``threadpoolctl``), as each of the two parallel workers is; the serial run with
OpenBLAS's default threads (two here) is shown beside it.

Workload: ``configs/design-space.yaml`` (``--radii K``: its first K radii; default all
9) — per radius 3 fixed-length LTI tunings and, per trajectory, an LTI tuning, an
interpolated LPV schedule, an LPV tuning and 4 robustness evaluations per design —
run through :func:`cddopt.study.pipeline.run_study` with the plant models already in
the cache (computed once, first), so the timed part is the tuning stage alone.  Every
timed run starts from a copy of that model-only cache; the numba kernels are compiled
before timing.  One process, this session; medians of ``--repeats`` runs.

The three backends are timed in turn within each repeat, in an order that rotates
from repeat to repeat, so that a slow spell of the (shared, virtual) machine hits
them alike.  Reported: tunings per
minute for each backend, the scaling ratio from 1 to 2 workers
(target ≥ 1.8× on this 2-core machine), the start-up of the dask LocalCluster, and the
per-job overhead of each backend (median wall time per job of a batch of 200 no-op
jobs, minus the serial call).
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _noop(x: int) -> int:
    return x


def _slice(n_radii: int):
    from cddopt.study.schema import load_study

    study = load_study(ROOT / "configs" / "design-space.yaml")
    return study.model_copy(update={"radii": study.radii[:n_radii],
                                    "nominal_radius": study.radii[0]})


def _timed_run(study, model_cache: Path, tmp: Path, n_jobs: int, backend: str,
               blas_threads: int | None = None) -> float:
    from threadpoolctl import threadpool_limits

    from cddopt.study.pipeline import run_study

    cache = tmp / f"cache-{backend}-{n_jobs}-{time.monotonic_ns()}"
    shutil.copytree(model_cache, cache)
    t0 = time.perf_counter()
    with threadpool_limits(blas_threads):  # None: as they are
        run = run_study(study, cache, n_jobs=n_jobs, backend=backend, progress=False)
    dt = time.perf_counter() - t0
    n_tuned = run.misses.get("tuning", 0)
    assert n_tuned == len(run.results), (n_tuned, len(run.results), run.failures)
    shutil.rmtree(cache)
    return dt


def _overhead(n_jobs: int, backend: str, n: int = 200) -> float:
    from cddopt.study.runner import run_jobs

    t0 = time.perf_counter()
    run_jobs(_noop, list(range(n)), n_jobs=n_jobs, backend=backend, progress=False)
    return (time.perf_counter() - t0) / n


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--radii", type=int, default=9)
    args = ap.parse_args()
    from cddopt.simulate import compile_kernels
    from cddopt.study.pipeline import ModelJob, model_job, plan_study, variant_studies
    from cddopt.study.runner import dask_cluster

    compile_kernels()
    study = _slice(args.radii)
    jobs = plan_study(study).jobs
    n_jobs_total = len(jobs)
    n_tunings = sum(j.role in ("lti_fixed", "lti_sweep", "lpv_opt") for j in jobs)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        model_cache = tmp / "models"
        for s in [study, *variant_studies(study).values()]:
            for r in study.radii:
                model_job(ModelJob(s, r, str(model_cache)))
        # a small slice (first radius, first trajectory) to warm fresh workers with
        ds = study.design_space.model_copy(update={"trajectories": study.design_space
                                                   .trajectories[:1]})
        warm = study.model_copy(update={"radii": study.radii[:1], "design_space": ds})
        times: dict[str, list[float]] = {"serial": [], "serial, 1 thread": [],
                                         "loky x 2": [], "dask x 2": []}
        overhead: dict[str, float] = {}
        startup: list[float] = []

        def dask_run() -> float:
            # a fresh LocalCluster per run, warmed (imports, numba caches) by a small
            # slice of the study before timing, as the loky pool is by its first run:
            # its scheduler thread lives in this process and would slow the serial runs
            t0 = time.perf_counter()
            with dask_cluster(None, 2) as client:
                startup.append(time.perf_counter() - t0)
                client.run(compile_kernels)
                _timed_run(warm, model_cache, tmp, 2, "dask")  # imports, kernels in workers
                dt = _timed_run(study, model_cache, tmp, 2, "dask")
                if "dask x 2" not in overhead:
                    _overhead(2, "dask", 20)
                    overhead["dask x 2"] = statistics.median(_overhead(2, "dask")
                                                             for _ in range(3))
            return dt

        _timed_run(study, model_cache, tmp, 2, "loky")  # warm the reusable loky pool
        # interleaved, so that a slow spell of the (shared, virtual) machine hits every
        # backend alike
        runs = {"serial": lambda: _timed_run(study, model_cache, tmp, 1, "loky"),
                "serial, 1 thread": lambda: _timed_run(study, model_cache, tmp, 1, "loky", 1),
                "loky x 2": lambda: _timed_run(study, model_cache, tmp, 2, "loky"),
                "dask x 2": dask_run}
        names = list(runs)
        for k in range(args.repeats):  # the order rotates from repeat to repeat
            for name in names[k % len(names):] + names[:k % len(names)]:
                times[name].append(runs[name]())
        for name, n in (("serial", 1), ("loky x 2", 2)):
            _overhead(n, "loky", 20)
            overhead[name] = statistics.median(_overhead(n, "loky") for _ in range(3))
        overhead["serial, 1 thread"] = overhead["serial"]

    print(f"workload: configs/design-space.yaml, {args.radii} radii: {n_jobs_total} jobs = "
          f"{n_tunings} LM tunings (max {study.optimiser.max_evaluations} simulations each) + "
          f"{n_jobs_total - n_tunings} schedule/robustness evaluations; plant models cached; "
          f"median of {args.repeats}")
    print(f"{'backend':<16} {'wall [s]':>9} {'tunings/min':>12} {'jobs/min':>9} "
          f"{'speed-up':>9} {'overhead/job [ms]':>18}")
    # one worker is one process with one BLAS thread, as each of the two workers is
    base = statistics.median(times["serial, 1 thread"])
    for name, ts in times.items():
        m = statistics.median(ts)
        extra = 1e3 * (overhead[name] - overhead["serial"]) if "serial" not in name else 0.0
        print(f"{name:<16} {m:9.2f} {60 * n_tunings / m:12.1f} {60 * n_jobs_total / m:9.1f} "
              f"{base / m:8.2f}x {extra:18.2f}")
    print("runs [s]: " + "; ".join(f"{k} " + ", ".join(f"{t:.1f}" for t in v)
                                   for k, v in times.items()))
    default = statistics.median(times["serial"])
    for name in ("loky x 2", "dask x 2"):
        m = statistics.median(times[name])
        print(f"scaling 1 -> 2 workers, {name}: {base / m:.2f}x (target >= 1.8x); against the "
              f"serial run with its default BLAS threads {default / m:.2f}x")
    print(f"dask LocalCluster start-up (2 processes x 1 thread): median "
          f"{statistics.median(startup):.2f} s (not in the times above)")


if __name__ == "__main__":
    main()
