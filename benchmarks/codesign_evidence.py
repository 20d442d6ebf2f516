"""The README's co-design evidence, printed from a finished co-design run.

Run: ``.venv/bin/python benchmarks/codesign_evidence.py RUN_DIR [--cache DIR]`` (after
``cddopt run configs/codesign.yaml --out RUN_DIR``).  Prints:

1. **Direct against sequential**: the hypervolume of each front and of the sequential
   designs that meet their verdict (the same reference point), and for every such
   sequential design the front designs that dominate it, or that none does;
2. **LTI front against LPV front**: the best RMS gripper error of each front per radius,
   and the pairs (thick, thin) where the LPV PID on the thinner beam reaches the LTI
   PID's best on the thicker one — the paper's claim, tested on fronts;
3. **Accuracy against control effort**: the non-dominated (RMS error, RMS force) designs
   of both fronts and where that trade-off bends (the design farthest from the chord
   between its ends, both axes scaled to their ranges);
4. **Can the move-and-settle time be an objective?** Front designs re-simulated (as
   ``cddopt show RUN pareto/K`` does; ``--settle-sample`` of them, evenly spread over
   the front in table order, default 60): how many settle every move into
   ``verdict.settle_band`` within its plateau, and their worst settle times; and the
   largest M_S of the front (the robust constraint).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

ERR, FORCE, MASS = "RMS gripper error [m]", "RMS motor force [N]", "beam mass [kg]"


def _nd2(points: np.ndarray) -> np.ndarray:
    """Indices of the non-dominated rows of a 2-column array (both minimised)."""
    keep = []
    for i, p in enumerate(points):
        if not any(np.all(q <= p) and np.any(q < p) for q in points):
            keep.append(i)
    return np.array(keep, int)


def main() -> None:
    from cddopt.study.codesign_files import read_codesign

    ap = argparse.ArgumentParser()
    ap.add_argument("run", type=Path)
    ap.add_argument("--settle-sample", type=int, default=60,
                    help="front designs re-simulated in section 4")
    ap.add_argument("--cache", type=Path, default=None, help="the run's stage cache (for "
                    "section 4's models; default: the study's output.cache)")
    args = ap.parse_args()
    cd = read_codesign(args.run)
    if cd is None:
        raise SystemExit(f"{args.run} holds no co-design (run configs/codesign.yaml first)")
    t = cd["tables"]
    hv = {}
    for row in t["hypervolume"]:
        hv[row["controller"]] = row["hypervolume"]
    print("1. direct against sequential (hypervolume of objectives / reference point "
          f"{np.array2string(cd['reference_point'], precision=4)})")
    for k, v in hv.items():
        n = sum(r["controller"] == k for r in t["pareto"])
        print(f"   {k.upper()} front: {n} designs, hypervolume {v:.4g}")
    seq = t.get("sequential", [])
    from cddopt.study.codesign_run import hypervolume

    objs = [c for c in t["pareto"][0] if c in (ERR, FORCE, MASS) or c.startswith("worst ")]
    if seq:
        F = np.array([[r[c] for c in objs] for r in seq], float)
        ok = np.array([bool(r["meets"]) for r in seq])
        print(f"   sequential designs meeting their verdict: {int(ok.sum())} of {len(ok)}, "
              f"hypervolume {hypervolume(F, ok, cd['reference_point']):.4g}")
        for r in seq:
            if r["meets"]:
                on = f"; is itself {r['on the front as']}" if r["on the front as"] else ""
                print(f"   {r['design']:<18} r = {1e3 * r['radius [m]']:g} mm: dominated by "
                      f"{r['dominated by']}{on}")
    print("\n2. LTI front against LPV front: the best RMS gripper error of each front "
          "per radius")
    front = t["pareto"]
    radii = sorted({r["radius [m]"] for r in front})
    print(f"   {'r [mm]':>7} {'beam [kg]':>9} {'LTI best [m]':>13} {'LPV best [m]':>13}")
    best = {}
    for rad in radii:
        cells = []
        for k in ("lti", "lpv"):
            e = [r[ERR] for r in front if r["controller"] == k and r["radius [m]"] == rad]
            best[(k, rad)] = min(e) if e else math.inf
            cells.append(f"{min(e):.5f}" if e else "-")
        mass = next(r[MASS] for r in front if r["radius [m]"] == rad)
        print(f"   {1e3 * rad:7.0f} {mass:9.3g} {cells[0]:>13} {cells[1]:>13}")
    for k in ("lti", "lpv"):
        e = min((best[(k, rad)], rad) for rad in radii)
        print(f"   {k.upper()}: most accurate {e[0]:.5f} m at r = {1e3 * e[1]:.0f} mm")
    wins = [(rad, thin) for rad in radii for thin in radii if thin < rad
            and best[("lpv", thin)] <= best[("lti", rad)] < math.inf]
    if wins:
        rad, thin = max(wins, key=lambda w: w[0] - w[1])
        print(f"   an LPV PID on {1e3 * thin:.0f} mm reaches the best LTI error of "
              f"{1e3 * rad:.0f} mm ({best[('lpv', thin)]:.5f} <= {best[('lti', rad)]:.5f} m)"
              f"; pairs where it does: {len(wins)}")
    lti_wins = [(rad, thin) for rad in radii for thin in radii if thin < rad
                and best[("lti", thin)] <= best[("lti", rad)] < math.inf]
    print(f"   (an LTI PID on a thinner beam does as well in {len(lti_wins)} pairs)")
    print("\n3. accuracy against control effort (both fronts)")
    P = np.array([[r[ERR], r[FORCE]] for r in front])
    idx = _nd2(P)
    idx = idx[np.argsort(P[idx, 0])]
    step = max(1, len(idx) // 12)  # about a dozen points along the trade-off
    for i in list(idx[::step]) + ([idx[-1]] if (len(idx) - 1) % step else []):
        r = front[i]
        print(f"   {r['design']:<12} {r['controller']} r = {1e3 * r['radius [m]']:.0f} mm  "
              f"RMS error {r[ERR]:.5f} m  RMS force {r[FORCE]:.1f} N")
    if len(idx) >= 3:
        Q = P[idx]
        span = np.ptp(Q, axis=0)
        span[span == 0] = 1.0
        S = (Q - Q.min(axis=0)) / span
        a, b = S[0], S[-1]
        u = b - a
        d = np.abs(u[0] * (S[:, 1] - a[1]) - u[1] * (S[:, 0] - a[0])) / max(
            np.linalg.norm(u), 1e-300)
        k = int(np.argmax(d))
        r = front[idx[k]]
        print(f"   bends at {r['design']} ({r['controller']}, r = "
              f"{1e3 * r['radius [m]']:.0f} mm): RMS error {r[ERR]:.5f} m at RMS force "
              f"{r[FORCE]:.1f} N (distance {d[k]:.2f} of the scaled chord)")
    elif not math.isnan(len(idx)):
        print("   fewer than 3 non-dominated designs: no bend to locate")
    k = max(1, len(front) // max(args.settle_sample, 1))
    _settle(args.run, front[::k], args.cache)


def _settle(run: Path, front: list[dict], cache: Path | None) -> None:
    """Section 4: the front designs' worst move-and-settle times, re-simulated."""
    from cddopt.study.codesign_show import reproduce_front_design
    from cddopt.study.results import read_results

    tree = read_results(run)
    worst = []
    for r in front:
        d = reproduce_front_design(run, r["design"], tree, cache)
        worst.append(d["values"]["settle"])
    w = np.array(worst, float)
    ok = np.isfinite(w)
    print("\n4. move-and-settle time of the front designs (re-simulated)")
    print(f"   {int(ok.sum())} of {w.size} settle every move within its plateau"
          + (f"; worst settle time {np.min(w[ok]) * 1e3:.1f}-{np.max(w[ok]) * 1e3:.1f} ms"
             if ok.any() else ""))
    ms = [r.get("M_S") for r in front if r.get("M_S") is not None]
    if ms:
        print(f"   M_S of the front: {min(ms):.3g}-{max(ms):.3g} (robust: <= the limit)")


if __name__ == "__main__":
    main()
