"""Wall time of `cddopt run configs/paper.yaml`: cold and warm, and per-tuning times.

Run: ``.venv/bin/python benchmarks/bench_study.py [STUDY] [--jobs N]`` (or ``make bench``).

* cold — empty stage cache and an empty numba cache (``NUMBA_CACHE_DIR`` pointed at a
  fresh folder), so FE, CB, fit, every tuning and the kernel compilation are included;
* warm — the same command again, nothing changed: everything comes from the cache
  (median of 3 runs).

Each run is a real subprocess (start-up and imports included), in a temporary folder.
Targets on the 2-core machine (issue 4): cold ≤ 30 s, warm ≤ 2 s.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(cmd: list[str], cwd: Path, env: dict[str, str]) -> tuple[float, int]:
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, check=False)
    dt = time.perf_counter() - t0
    if p.returncode not in (0, 1):
        print(p.stdout[-2000:], p.stderr[-2000:], file=sys.stderr)
        raise SystemExit(f"run failed with exit code {p.returncode}")
    return dt, p.returncode


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("study", nargs="?", default=str(ROOT / "configs" / "paper.yaml"))
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    study = Path(args.study).resolve()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp / "numba"))
        cmd = [sys.executable, "-m", "cddopt", "run", str(study), "--quiet", "--jobs",
               str(args.jobs), "--out", "run", "--cache", "cache"]
        cold, rc = run(cmd, tmp, env)
        warm = [run(cmd, tmp, env)[0] for _ in range(3)]
        rep = subprocess.run([sys.executable, "-m", "cddopt", "report", "run", "--format",
                              "json"], cwd=tmp, capture_output=True, text=True, check=True)
        import h5py

        from cddopt.study.results import read_results

        def wall_s(key: str) -> float:
            # a tuning's wall time is provenance: kept in its cache entry's meta, not in
            # the payload (stage results are bit-identical, timings are not)
            with h5py.File(tmp / "cache" / "tuning" / key[:2] / f"{key}.h5", "r") as f:
                w = json.loads(f.attrs["meta"]).get("wall_s")
            return float("nan") if w is None else float(w)

        rows = [(j["job_id"], wall_s(j["key"]), int(j["result"]["n_evaluations"]))
                for j in read_results(tmp / "run")["jobs"].values() if "result" in j]
    print(f"study {study.name}, --jobs {args.jobs}, exit code {rc}")
    print(f"{'cold (empty caches, compile included)':<44} {cold:8.2f} s   target <= 30 s")
    print(f"{'warm (median of 3, nothing changed)':<44} {statistics.median(warm):8.2f} s   "
          "target <= 2 s")
    print(f"\n{'design':<28} {'tuning wall [s]':>15} {'simulations':>12} {'ms/simulation':>14}")
    for name, w, n in sorted(rows):
        print(f"{name:<28} {w:15.2f} {n:12d} {1e3 * w / max(n, 1):14.2f}")
    total = sum(w for _, w, _ in rows)
    print(f"{'sum of tuning times':<28} {total:15.2f}")
    _ = json.loads(rep.stdout)


if __name__ == "__main__":
    main()
