"""The README's co-design evidence, printed from a finished co-design run.

Run: ``.venv/bin/python benchmarks/codesign_evidence.py RUN_DIR`` (after
``cddopt run configs/codesign.yaml --out RUN_DIR``).  Prints:

1. **Direct against sequential**: the hypervolume of each front and of the sequential
   designs that meet their verdict (the same reference point), and for every such
   sequential design the front designs that dominate it, or that none does;
2. **LTI front against LPV front**: for accuracy levels (RMS gripper error), the
   thinnest beam of each front that reaches it — does gain scheduling let a thinner
   beam reach the accuracy a thicker one needs with an LTI PID?
3. **Accuracy against control effort**: the non-dominated (RMS error, RMS force) designs
   of both fronts and where that trade-off bends (the design farthest from the chord
   between its ends, both axes scaled to their ranges).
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
    print("\n2. LTI front against LPV front: thinnest beam reaching an RMS gripper error")
    front = t["pareto"]
    errs = np.array([r[ERR] for r in front])
    levels = np.quantile(errs, [0.1, 0.25, 0.5, 0.75, 1.0])
    print(f"   {'RMS error <= [m]':>18} {'LTI: r [mm] (mass kg)':>24} "
          f"{'LPV: r [mm] (mass kg)':>24}")
    for e in levels:
        cells = []
        for k in ("lti", "lpv"):
            ok = [r for r in front if r["controller"] == k and r[ERR] <= e]
            if ok:
                best = min(ok, key=lambda r: (r[MASS], r[ERR]))
                cells.append(f"{1e3 * best['radius [m]']:.0f} ({best[MASS]:.3g})")
            else:
                cells.append("none")
        print(f"   {e:18.5f} {cells[0]:>24} {cells[1]:>24}")
    print("\n3. accuracy against control effort (both fronts)")
    P = np.array([[r[ERR], r[FORCE]] for r in front])
    idx = _nd2(P)
    idx = idx[np.argsort(P[idx, 0])]
    for i in idx:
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


if __name__ == "__main__":
    main()
