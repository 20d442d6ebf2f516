"""Timings of `cddopt report --html`: read results.h5, tables, figures, PNGs, the page.

Run: ``.venv/bin/python benchmarks/bench_report.py [RUN_DIR]`` — RUN_DIR a finished run
(e.g. ``results/design-space`` after ``cddopt run configs/design-space.yaml``); without
it the smoke study is run into a temporary folder first.  Prints medians of several
repeats (wall and CPU time of this process) and, for the whole command in a fresh
process, its wall, user and system time.  On a shared machine quote the CPU time.
"""

from __future__ import annotations

import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cddopt.study import figures as fg  # noqa: E402
from cddopt.study.html import render_html  # noqa: E402
from cddopt.study.report import build_tables  # noqa: E402
from cddopt.study.results import read_results  # noqa: E402


def timed(fn, repeat: int = 3):
    wall, cpu, out = [], [], None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall), statistics.median(cpu), out


def line(name: str, wall: float, cpu: float) -> None:
    print(f"{name:<44s} wall {wall:7.2f} s   cpu {cpu:7.2f} s", flush=True)


def main() -> None:
    if len(sys.argv) > 1:
        run = Path(sys.argv[1])
    else:
        tmp = Path(tempfile.mkdtemp(prefix="cddopt-bench-report-"))
        run = tmp / "run"
        subprocess.run([sys.executable, "-m", "cddopt", "run", str(ROOT / "configs/smoke.yaml"),
                        "-q", "--out", str(run), "--cache", str(tmp / "cache")],
                       cwd=tmp, check=False, capture_output=True)
    w, c, results = timed(lambda: read_results(run))
    line(f"read_results ({len(results['jobs'])} designs)", w, c)
    w, c, tables = timed(lambda: build_tables(results))
    line("build_tables", w, c)
    w, c, figs = timed(lambda: fg.build_figures(results), repeat=1)
    line(f"build_figures ({len(figs)} figures)", w, c)
    w, c, images = timed(lambda: {f.name: fg.figure_bytes(f, "png") for f in figs}, repeat=1)
    line("PNG rendering", w, c)
    w, c, _ = timed(lambda: render_html(results, tables, figs, images))
    line("render_html", w, c)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "cddopt", "report", str(run), "--html-path",
                    str(Path(tempfile.mkdtemp()) / "report.html")], check=True,
                   capture_output=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    print(f"{'cddopt report --html (fresh process)':<44s} wall {wall:7.2f} s   user "
          f"{after.ru_utime - before.ru_utime:6.2f} s   sys "
          f"{after.ru_stime - before.ru_stime:5.2f} s")


if __name__ == "__main__":
    main()
