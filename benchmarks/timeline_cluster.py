"""Where the time of a parallel design-space run goes: a diagnostic, not a benchmark.

Run: ``.venv/bin/python benchmarks/timeline_cluster.py [serial] [loky] [dask] [--radii K]``

The workload is that of ``bench_cluster.py`` (``configs/design-space.yaml``, plant
models cached, the tuning stage timed).  Every chain of the tuning stage is wrapped
so that the worker records its pid, start and end time and process CPU time; the
CPU time (user and system) of this process and of every worker process is read
before and after the run (``psutil``, installed with dask).  Printed per run:

- per worker: chains run, busy time (sum of chain durations) and the CPU its process
  used meanwhile, the start of its first chain and the end of its last one after the
  start of the run (the first start is the serial prefix: reading the plant models
  from the cache), and the idle gaps between its chains;
- per wave: when it started and ended, and its longest chain;
- per process: CPU seconds, of which system (kernel) time.

Wall time = prefix + busy + gaps of the worker that ends last; a worker ending
earlier than the other is the imbalance at the end of the run.  The chains and their
results are the same as in ``cddopt run`` (the wrapper only adds the timing).
Findings are in the README, "Results of the design-space study", "Speed".
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from cddopt.study import pipeline  # noqa: E402

_LOG: list[dict] = []


def timed_chain(task: pipeline.ChainTask) -> dict:
    """``chain_task`` with the worker's pid, wall-clock start/end and process CPU."""
    t0, c0 = time.time(), time.process_time()
    rows = pipeline.chain_task(task)
    return {"rows": rows, "pid": os.getpid(), "t0": t0, "t1": time.time(),
            "cpu": time.process_time() - c0, "root": task.jobs[0].job_id}


def _timed_study(study, cache: Path, n_jobs: int, backend: str) -> None:
    original = pipeline._run_cached_first

    def run_cached_first(func, jobs, entries, cache_root, n, b, progress, description):
        if func is not pipeline.chain_task:
            return original(func, jobs, entries, cache_root, n, b, progress, description)
        outs = original(timed_chain, jobs, entries, cache_root, n, b, progress, description)
        unwrapped = []
        for o in outs:
            if o.ok:
                _LOG.append({k: v for k, v in o.value.items() if k != "rows"}
                            | {"wave": description})
                o = dataclasses.replace(o, value=o.value["rows"])
            unwrapped.append(o)
        return unwrapped

    pipeline._run_cached_first = run_cached_first
    try:
        pipeline.run_study(study, cache, n_jobs=n_jobs, backend=backend, progress=False)
    finally:
        pipeline._run_cached_first = original


def _cpu_of_tree() -> dict[int, tuple[float, float]]:
    import psutil

    me = psutil.Process()
    out = {}
    for p in [me, *me.children(recursive=True)]:
        try:
            t = p.cpu_times()
        except psutil.Error:
            continue
        out[p.pid] = (t.user + t.system, t.system)
    return out


def _report(label: str, wall: float, cpu0: dict, cpu1: dict, start: float) -> None:
    print(f"== {label}: wall {wall:.2f} s")
    for pid in sorted({e["pid"] for e in _LOG}):
        es = sorted((e for e in _LOG if e["pid"] == pid), key=lambda e: e["t0"])
        busy = sum(e["t1"] - e["t0"] for e in es)
        gaps = [b["t0"] - a["t1"] for a, b in zip(es, es[1:], strict=False)]
        print(f"  worker {pid}: {len(es)} chains, busy {busy:.2f} s (process CPU "
              f"{sum(e['cpu'] for e in es):.2f} s), first start +{es[0]['t0'] - start:.2f} s, "
              f"last end +{es[-1]['t1'] - start:.2f} s, gaps {sum(gaps):.2f} s "
              f"(max {max(gaps, default=0.0):.3f} s)")
    for wave in sorted({e["wave"] for e in _LOG}):
        es = [e for e in _LOG if e["wave"] == wave]
        longest = max(es, key=lambda e: e["t1"] - e["t0"])
        print(f"  {wave}: {len(es)} chains from +{min(e['t0'] for e in es) - start:.2f} to "
              f"+{max(e['t1'] for e in es) - start:.2f} s; longest "
              f"{longest['t1'] - longest['t0']:.2f} s ({longest['root']})")
    for pid, (total, system) in sorted(cpu1.items()):
        t0, s0 = cpu0.get(pid, (0.0, 0.0))
        if total - t0 > 0.05:
            who = "this process" if pid == os.getpid() else f"process {pid}"
            print(f"  CPU {who}: {total - t0:.2f} s, of which system {system - s0:.2f} s")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("backends", nargs="*", default=["serial", "loky", "dask"],
                    choices=["serial", "loky", "dask"])
    ap.add_argument("--radii", type=int, default=9)
    args = ap.parse_args()
    import bench_cluster

    from cddopt.simulate import compile_kernels
    from cddopt.study.runner import dask_cluster

    compile_kernels()
    study = bench_cluster._slice(args.radii)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        models = tmp / "models"
        for s in [study, *pipeline.variant_studies(study).values()]:
            for r in study.radii:
                pipeline.model_job(pipeline.ModelJob(s, r, str(models)))

        def one(label: str, n_jobs: int, backend: str) -> None:
            cache = tmp / f"cache-{time.monotonic_ns()}"
            shutil.copytree(models, cache)
            _LOG.clear()
            cpu0, start, t0 = _cpu_of_tree(), time.time(), time.perf_counter()
            _timed_study(study, cache, n_jobs, backend)
            wall = time.perf_counter() - t0
            _report(label, wall, cpu0, _cpu_of_tree(), start)
            shutil.rmtree(cache)

        for backend in args.backends:
            if backend == "serial":
                one("serial", 1, "loky")
            elif backend == "loky":
                one("loky x 2 (starts the pool)", 2, "loky")
                one("loky x 2", 2, "loky")
            else:
                with dask_cluster(None, 2) as client:
                    client.run(compile_kernels)
                    one("dask x 2 (first run on the cluster)", 2, "dask")
                    one("dask x 2", 2, "dask")


if __name__ == "__main__":
    main()
