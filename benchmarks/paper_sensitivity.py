"""Which modelling choice changes which of the paper's conclusions.

Runs configs/paper.yaml and each shipped variant configs/paper-*.yaml (each
``extends: paper.yaml`` and changes one choice of the shipped study back: the idealised
continuous loop without the drive, the paper's objective eq. 17 alone, derivative on the
error, no force limit, a 1 m stroke, the affine law in l, the paper's double-integral
gripper output; and all of them at once, the paper as published), then prints one
markdown row per study: the five conclusions (reproduced or not, README "Sensitivity"),
the nominal LTI design of Table II and the number of designs that meet TV2 ≤ 2.

    python benchmarks/paper_sensitivity.py [--jobs 2] [--only paper,paper-unit-stroke]
        [--out results] [--cache .cddopt-cache]

Each study runs into OUT/<name>; the runs share one stage cache, so a second call only
rebuilds the tables.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
STUDIES = ["paper", "paper-continuous", "paper-tracking", "paper-derivative-on-error",
           "paper-no-force-limit", "paper-unit-stroke", "paper-affine-l", "paper-double-integral",
           "paper-as-published"]


def _cddopt(*args: str) -> subprocess.CompletedProcess:
    exe = pathlib.Path(sys.executable).with_name("cddopt")
    return subprocess.run([str(exe), *args], cwd=ROOT, capture_output=True, text=True)


def run(name: str, jobs: int, out: pathlib.Path, cache: pathlib.Path) -> dict:
    folder = out / name
    t0 = time.perf_counter()
    res = _cddopt("run", f"configs/{name}.yaml", "--force", "--summary", "--jobs", str(jobs),
                  "--out", str(folder), "--cache", str(cache))
    wall = time.perf_counter() - t0
    rep = _cddopt("report", str(folder), "--format", "json")
    if rep.returncode not in (0, 1):
        raise SystemExit(f"{name}: report failed: {rep.stderr}")
    return {"name": name, "exit": res.returncode, "wall": wall, "tables": json.loads(rep.stdout)}


def row(out: dict) -> str:
    t = out["tables"]
    concl = {c["conclusion"]: c["reproduced"] for c in t.get("conclusions", [])}
    nominal = next((r for r in t["table2"] if abs(r["radius [m]"] - 0.012) < 1e-9), {})
    designs = t["tradeoff"]
    meets = sum(bool(r.get("meets")) for r in designs)
    short = {"yes": "yes", "no": "no"}

    def c(k: str) -> str:
        v = concl.get(k, "—")
        return short.get(v, v.replace(" (on designs a machine could not run)", " (not credible)"))

    kp, fc = nominal.get("KP [N/m]"), nominal.get("crossover last [Hz]")
    return (f"| {out['name']} | {c('C1')} | {c('C2')} | {c('C3')} | {c('C4')} | {c('C5')} | "
            f"{kp:.3g} | {fc:.3g} | {nominal.get('peak force [N]', float('nan')):.3g} | "
            f"{nominal.get('verdict', '—')} | {meets} of {len(designs)} | {out['exit']} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--only", default=",".join(STUDIES))
    ap.add_argument("--out", type=pathlib.Path, default=ROOT / "results",
                    help="folder of the run folders (OUT/<study name>)")
    ap.add_argument("--cache", type=pathlib.Path, default=ROOT / ".cddopt-cache",
                    help="the stage cache the runs share")
    args = ap.parse_args()
    print("| study | C1 | C2 | C3 | C4 | C5 | K_P 12 mm LTI [N/m] | last 0 dB crossover [Hz] | "
          "peak force [N] | verdict 12 mm LTI | designs meeting TV2 ≤ 2 | exit |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name in args.only.split(","):
        print(row(run(name, args.jobs, args.out.resolve(), args.cache.resolve())), flush=True)


if __name__ == "__main__":
    main()
