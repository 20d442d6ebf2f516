"""What a user waits for, on two checkouts side by side: cold `simulate`, cold `make run`
(modes + the paper study with empty stage and numba caches), `report --html` of the
paper run cold and warm, and the numba specialisations a `simulate` compiles.

Run::

    python benchmarks/user_speed.py --base /tmp/base [--head .] [--repeats 3]
        [--runs BASE_RUN HEAD_RUN]

``--runs``: instead of the cold `make run`, report on these finished paper runs (one made
by each checkout; each is copied first, so its figure cache starts empty and the run
is not touched).  Each timing is printed as wall time and as the CPU time (user +
system) of the command and its workers.

Each checkout needs its own ``.venv`` (``make venv`` there).  The repeats alternate
base and head, so that both see the same machine load; medians are printed (wall time;
on a shared machine compare the ratios, not the seconds).  A cold run gets an empty
``NUMBA_CACHE_DIR`` and stage cache of its own; the report runs on each checkout's own
paper run (made by the cold `make run` of the first repeat).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

GAINS = "700196.44,19016360.7,14573.38"  # the paper run's r = 12 mm LTI design
SIMULATE = ["simulate", "--radius", "0.012", "--gains", GAINS, "--reference", "pulses",
            "--json"]

#: In-process: run one `simulate`, then count each numba dispatcher's compiled signatures.
COUNT = """
import json, sys
from cddopt.cli import app
try:
    app(sys.argv[1:], standalone_mode=False)
except SystemExit:
    pass
import numba
from cddopt import _kernels, _kernels_unrolled
counts = {}
for mod in (_kernels, _kernels_unrolled):
    for name in dir(mod):
        d = getattr(mod, name)
        if isinstance(d, numba.core.registry.CPUDispatcher) and d.signatures:
            counts[f"{mod.__name__.split('.')[-1]}.{name}"] = len(d.signatures)
print("COUNTS" + json.dumps(counts), file=sys.stderr)
"""


def _timed(cmd: list[str], env: dict[str, str], cwd: Path) -> tuple[float, float, str, str]:
    """Wall and CPU (user + system of the command and its workers) seconds, stdout, stderr."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, text=True, timeout=3600)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if p.returncode not in (0, 1):
        raise RuntimeError(f"{' '.join(cmd)}: exit {p.returncode}\n{p.stderr[-2000:]}")
    return wall, cpu, p.stdout, p.stderr


def _env(numba_dir: Path) -> dict[str, str]:
    return {**os.environ, "NUMBA_CACHE_DIR": str(numba_dir), "PYTHONPATH": ""}


def measure(tree: Path, work: Path, first: bool, run: Path | None = None) -> dict[str, float]:
    """One repeat on one checkout (module notes); ``run``: its paper run (no `make run`)."""
    cli = str(tree / ".venv" / "bin" / "cddopt")
    py = str(tree / ".venv" / "bin" / "python")
    out: dict[str, float] = {}
    nb = Path(tempfile.mkdtemp(dir=work))
    wall, cpu, stdout, _ = _timed([cli, *SIMULATE], _env(nb), tree)
    out["simulate cold [s]"], out["simulate cold CPU [s]"] = wall, cpu
    out["simulate compile_s [s]"] = float(json.loads(stdout)["compile_s"])
    nb = Path(tempfile.mkdtemp(dir=work))
    run_dir = work / f"paper-{tree.name}"
    if run is None:
        cache = Path(tempfile.mkdtemp(dir=work))
        t0 = time.perf_counter()
        _timed([cli, "modes", "--radius", "0.012", "--length", "0.53", "--length", "0.41",
                "--length", "0.36", "--length", "0.33"], _env(nb), tree)
        _timed([cli, "run", "configs/paper.yaml", "--force", "--quiet", "--out", str(run_dir),
                "--cache", str(cache)], _env(nb), tree)
        out["make run cold [s]"] = time.perf_counter() - t0
    else:
        shutil.rmtree(run_dir, ignore_errors=True)
        shutil.copytree(run, run_dir, ignore=shutil.ignore_patterns(".figures", "*.html"))
    shutil.rmtree(run_dir / ".figures", ignore_errors=True)
    for name in ("report --html cold", "report --html again"):
        wall, cpu, _, _ = _timed([cli, "report", str(run_dir), "--html"], _env(nb), tree)
        out[f"{name} [s]"], out[f"{name} CPU [s]"] = wall, cpu
    if first:
        nb = Path(tempfile.mkdtemp(dir=work))
        _, _, _, err = _timed([py, "-c", COUNT, *SIMULATE], _env(nb), tree)
        counts = json.loads(err.split("COUNTS", 1)[1].splitlines()[0])
        out["numba specialisations [-]"] = float(sum(counts.values()))
        print(f"  {tree}: {counts}", flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--base", type=Path, required=True, help="the baseline checkout")
    ap.add_argument("--head", type=Path, default=Path(__file__).resolve().parents[1])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--runs", type=Path, nargs=2, metavar=("BASE_RUN", "HEAD_RUN"),
                    help="finished paper runs to report on instead of a cold `make run`")
    a = ap.parse_args()
    trees = {"base": a.base.resolve(), "head": a.head.resolve()}
    runs = dict(zip(trees, a.runs, strict=True)) if a.runs else {}
    work = Path(tempfile.mkdtemp(prefix="cddopt-user-speed-"))
    rows: dict[str, dict[str, list[float]]] = {k: {} for k in trees}
    try:
        for i in range(a.repeats):
            for k, tree in trees.items():
                for name, v in measure(tree, work, i == 0, runs.get(k)).items():
                    rows[k].setdefault(name, []).append(v)
                print(f"repeat {i + 1} {k}: " + ", ".join(
                    f"{n} {v[-1]:.2f}" for n, v in rows[k].items()), flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(f"\n{'median over ' + str(a.repeats) + ' repeats':<30s} {'base':>9s} {'head':>9s}"
          f" {'head/base':>9s}")
    for name in rows["head"]:
        b, h = (statistics.median(rows[k][name]) for k in ("base", "head"))
        print(f"{name:<30s} {b:9.2f} {h:9.2f} {h / b if b else float('nan'):9.2f}")


if __name__ == "__main__":
    main()
