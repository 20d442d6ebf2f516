"""Timings of the orchestration layer: study loader, stage cache, job runner.

Run: ``.venv/bin/python benchmarks/bench_cache.py`` (or ``make bench``).
Prints one line per measurement (median of several repeats, wall time).
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cddopt.study.cache import StageCache  # noqa: E402
from cddopt.study.errors import StudyFileError  # noqa: E402
from cddopt.study.keys import stage_key  # noqa: E402
from cddopt.study.loader import MAX_FILE_BYTES, load_yaml_text  # noqa: E402


def timed(fn: Callable[[], object], repeat: int = 5) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def report(name: str, seconds: float) -> None:
    unit, scale = ("ms", 1e3) if seconds >= 1e-3 else ("µs", 1e6)
    print(f"{name:<58s} {seconds * scale:10.2f} {unit}")


def bench_loader() -> None:
    laughs = ['a0: &a0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for i in range(1, 10):
        laughs.append(f"a{i}: &a{i} [" + ",".join([f"*a{i - 1}"] * 9) + "]")
    bomb = "\n".join(laughs) + "\n"

    def reject(text: str) -> None:
        try:
            load_yaml_text(text)
        except StudyFileError:
            return
        raise AssertionError("accepted")

    report("loader: reject billion-laughs (anchors+aliases)", timed(lambda: reject(bomb)))
    only_aliases = "x: 1\n" + "k: *a\n" * 10_000
    report("loader: reject 10k aliases", timed(lambda: reject(only_aliases)))
    study = "radii: [0.012, 0.016, 0.020]\nfem:\n  n_elements: 12\n  theory: timoshenko\n" * 1
    report("loader: small study file", timed(lambda: load_yaml_text(study)))
    n = MAX_FILE_BYTES // 8
    big = "x: [" + ", ".join(["1.5e-3"] * n) + "]\n"
    big = big[: MAX_FILE_BYTES - 10].rsplit(",", 1)[0] + "]\n"
    report(f"loader: {len(big) / 2**20:.2f} MiB flow list (largest accepted)",
           timed(lambda: load_yaml_text(big), repeat=1))
    report("loader: reject oversize text", timed(lambda: reject("#" * (MAX_FILE_BYTES + 1))))


def _bench_put(cache: StageCache, small: dict, big: dict, tag: str) -> None:
    counter = iter(range(10**6))

    def put(stage: str, payload: dict) -> None:
        cache.put(stage, stage_key(stage, 1, {"i": next(counter)}), payload, version=1)

    report(f"cache put small entry ({tag})", timed(lambda: put("s", small), repeat=20))
    report(f"cache put 8 MB entry ({tag})", timed(lambda: put("b", big), repeat=5))


def bench_cache() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        small = {"freq": np.arange(10.0), "name": "beam", "n": 3}
        big = {"y": np.random.default_rng(0).standard_normal((4, 250_000))}  # 8 MB
        for durable in (True, False):
            _bench_put(StageCache(Path(tmp) / f"c{durable}", durable=durable), small, big,
                       "fsync" if durable else "no fsync")
        cache = StageCache(Path(tmp) / "cTrue")
        k_small = next(iter((Path(tmp) / "cTrue" / "s").glob("*/*.h5"))).stem
        k_big = next(iter((Path(tmp) / "cTrue" / "b").glob("*/*.h5"))).stem
        report("cache get small entry (verified)", timed(lambda: cache.get("s", k_small), 20))
        report("cache get 8 MB entry (verified)", timed(lambda: cache.get("b", k_big), 5))
        report("cache miss", timed(lambda: cache.get("s", "0" * 64), 20))
        inputs = {"radius": 0.012, "grid": np.linspace(0.33, 0.53, 21), "opts": {"a": 1}}
        report("stage_key of a typical input dict", timed(lambda: stage_key("fe", 1, inputs), 50))


def bench_runner() -> None:
    from cddopt.study.runner import run_jobs

    jobs = list(range(8))
    report("run_jobs 8 trivial jobs serial", timed(lambda: run_jobs(abs, jobs), 5))
    run_jobs(abs, jobs, n_jobs=2)  # start the loky executor once
    report("run_jobs 8 trivial jobs, 2 loky workers (warm pool)",
           timed(lambda: run_jobs(abs, jobs, n_jobs=2), 5))


if __name__ == "__main__":
    bench_loader()
    bench_cache()
    bench_runner()
