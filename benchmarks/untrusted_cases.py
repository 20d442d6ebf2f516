"""The hostile inputs of issue 23 against two versions of cddopt: the table of exit codes.

    python benchmarks/untrusted_cases.py [--before SRC] [--only TEXT]

runs every case of tests/_untrusted_cases.py (a tiny finished run, tampered with) in a
process of its own, with the installed cddopt ("after") and, with ``--before``, the
source tree SRC (e.g. ``git archive 23e962c | tar -x -C /tmp/main``), and prints one
markdown row per case: exit code (``hang`` when killed at the case's timeout), seconds,
peak RSS of the command, and what else went wrong (a secret printed, a victim changed,
a file written outside the run folder).  Then the median wall and CPU time of
``--dry-run`` on the 1000 radii × 20 trajectories × 2 controllers × 50 variations study.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import _untrusted_cases as cases  # noqa: E402


def _cell(out, problems: str) -> str:
    code = "hang" if out.code is None else str(out.code)
    return f"{code} | {out.seconds:.1f} | {out.rss_mb:.0f} | {problems or '-'}"


def _dry_run_times(src: Path | None, repeats: int, timeout: float = 120.0
                   ) -> tuple[float, float, bool]:
    """Median wall and CPU seconds of `run huge.yaml --dry-run` (CPU: user + sys of the
    child, from os.wait4), and whether it was killed at ``timeout`` (then one run only)."""
    import os
    import subprocess

    base = Path(tempfile.mkdtemp(prefix="cddopt-huge-"))
    (base / "huge.yaml").write_text(cases.huge_study_text())
    cmd, env = cases.cddopt_cmd(src)
    walls, cpus, killed = [], [], False
    for _ in range(repeats):
        t0 = time.perf_counter()
        p = subprocess.Popen(cmd + ["run", "huge.yaml", "--dry-run", "--out", "h", "--cache",
                                    "hc"], cwd=base, env=env, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL)
        while not (done := os.wait4(p.pid, os.WNOHANG))[0]:
            if time.perf_counter() - t0 > timeout:
                p.kill()
                done = os.wait4(p.pid, 0)
                killed = True
                break
            time.sleep(0.01)
        p.returncode = 0
        walls.append(time.perf_counter() - t0)
        cpus.append(done[2].ru_utime + done[2].ru_stime)
        if killed:
            break
    shutil.rmtree(base, ignore_errors=True)
    return statistics.median(walls), statistics.median(cpus), killed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", type=Path, help="source tree of the version to compare")
    ap.add_argument("--only", default="", help="run only the cases whose name contains this")
    ap.add_argument("--repeats", type=int, default=3, help="dry-run timing repeats")
    args = ap.parse_args()
    versions = ([("before", args.before)] if args.before else []) + [("after", None)]
    for _, src in versions:  # compile (or load) each version's numba kernels once, so that
        # no case's time is the one-off compilation
        cases.run_cddopt(["simulate", "--gains", "5e5,1e6,1e4", "--duration", "0.01"],
                         Path(tempfile.gettempdir()), timeout=900, src=src)
    head = " | ".join(f"{v} exit | s | RSS MB | other" for v, _ in versions)
    print(f"| case | {head} |")
    print("|---|" + "---|---|---|---|" * len(versions))
    for case in cases.CASES:
        if args.only not in case.name:
            continue
        cells = []
        for _, src in versions:
            base = Path(tempfile.mkdtemp(prefix="cddopt-case-"))
            cases.tiny_copy(base, src)
            case.timeout = max(case.timeout, 10.0) if src is not None else case.timeout
            out, problems = cases.run_case(case, base, src)
            cells.append(_cell(out, problems))
            shutil.rmtree(base, ignore_errors=True)
        print(f"| {case.name} | " + " | ".join(cells) + " |", flush=True)
    if args.only in ("", "dry-run"):
        for name, src in versions:
            wall, cpu, killed = _dry_run_times(src, args.repeats)
            print(f"\n{name}: `run --dry-run` of the huge study: "
                  + (f"killed after {wall:.0f} s wall ({cpu:.0f} s CPU), unfinished" if killed
                     else f"median {wall:.2f} s wall, {cpu:.2f} s CPU ({args.repeats} runs)"))


if __name__ == "__main__":
    main()
