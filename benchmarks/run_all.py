"""Run every benchmark script in this folder (``make bench``)."""

from __future__ import annotations

import pathlib
import runpy
import sys

here = pathlib.Path(__file__).parent
scripts = sorted(p for p in here.glob("bench_*.py"))
if not scripts:
    print("no benchmarks yet")
for p in scripts:
    print(f"== {p.name}", flush=True)
    sys.argv = [str(p)]
    runpy.run_path(str(p), run_name="__main__")
