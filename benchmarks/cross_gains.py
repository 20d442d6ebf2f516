"""Does a tuned design fail to reach the reference where other gains of the study would?

Runs every beam of a finished run's radius × controller trade-off (the varying-length
trajectory) with the gains of every design of the trade-off — LTI gains on the LTI loop,
LPV schedules on the LPV loop, and each LTI gain set also as a schedule with K1 = 0 —
and prints the matrix of verdicts (issue 19, point 4): a cell is ``ok`` when the design
reaches the reference (end-of-move error within the verdict's ``reach_tolerance``, TV2
above its floor, stable), else its end-of-move error in % (``unst.``: unstable).  Then,
for each design of the run that does not reach the reference, whether gains that reach it
on the same beam exist ("VIOLATION") or no design of the box reaches it there.

    .venv/bin/python benchmarks/cross_gains.py results/paper

Exit code 1 when a violation is found.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from cddopt.study.design import design_metrics
from cddopt.study.physics import build_simulator, moving_mass
from cddopt.study.results import read_results, study_of_results
from cddopt.study.rows import _verdict
from cddopt.study.serialize import lpv_from_payload

ROLES = {"lti_sweep": "LTI", "lpv_interp": "interp", "lpv_opt": "LPV opt"}


def _reaches(study, sim, gains, kind, radius) -> tuple[bool, str]:
    res = sim.run(gains)
    if not res.stable:
        return False, "unst."
    m = design_metrics(sim, res, gains, kind, moving_mass(study, radius),
                       study.verdict.settle_band)
    v = _verdict({"stable": True, "tv2": m["tv2"]}, m, json.loads(study.model_dump_json()))
    reach = not any(p.startswith("does not reach") for p in v.problems)
    return reach, "ok" if reach else f"{100 * m['end_of_move_error']:.3g}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    args = ap.parse_args()
    results = read_results(args.run)
    study = study_of_results(results)
    jobs = sorted((j for j in results["jobs"].values()
                   if j.get("group", "paper") == "paper" and j["role"] in ROLES
                   and j.get("done")), key=lambda j: (j["radius"], list(ROLES).index(j["role"])))
    traj = jobs[0]["trajectory"]
    radii = sorted({float(j["radius"]) for j in jobs})
    sources = [(f"{1e3 * j['radius']:g} mm {ROLES[j['role']]}", j) for j in jobs]
    print(f"study {study.name!r}, trajectory {traj!r}: rows = beams, columns = gains; "
          "ok = reaches the reference, else end-of-move error [%]\n")
    print("| beam | " + " | ".join(n for n, _ in sources) + " |")
    print("|---" * (len(sources) + 1) + "|")
    reach: dict[tuple[float, str], bool] = {}
    for r in radii:
        lpv = lpv_from_payload(results["models"][f"r{r:.6g}"]["lpv"])
        sims = {k: build_simulator(study, lpv, k, traj, None) for k in ("lti", "lpv")}
        cells = []
        for name, j in sources:
            g = np.asarray(j["result"]["gains"], float)
            ok, cell = _reaches(study, sims[j["controller"]], g, j["controller"], r)
            if j["controller"] == "lti":  # the LTI gains as a flat schedule, too
                flat = np.array([g[0], 0.0, g[1], 0.0, g[2], 0.0])
                ok_s, cell_s = _reaches(study, sims["lpv"], flat, "lpv", r)
                ok, cell = ok or ok_s, cell if ok or not ok_s else cell_s
            reach[(r, name)] = ok
            cells.append(cell)
        print(f"| {1e3 * r:g} mm | " + " | ".join(cells) + " |")
    print()
    bad = 0
    for name, j in sources:
        r = float(j["radius"])
        if reach[(r, name)]:
            continue
        others = [n for n, _ in sources if reach[(r, n)]]
        tuned = j["role"] != "lpv_interp"
        if others:
            bad += tuned
            print(f"{'VIOLATION' if tuned else 'note (evaluated, not tuned)'}: {name} does "
                  f"not reach the reference on its beam; the gains of {', '.join(others)} do")
        else:
            print(f"{name}: no design of the box reaches the reference on this beam")
    if not bad:
        print("every tuned design reaches the reference, or no design of the study does on "
              "its beam")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
