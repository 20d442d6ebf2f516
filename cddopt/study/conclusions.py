"""The paper's five conclusions (Sec. IV–V), checked on a run's Tables II–IV.

Each conclusion is one row: what the paper states, whether this run reproduces it,
and the numbers it is judged on.  The criteria, written down once:

C1  Table II — thinner beams give the better motor and the worse gripper behaviour
    with the LTI PID: TV1 at the thinnest radius < TV1 at the thickest, and TV2 at the
    thinnest > TV2 at the thickest (Kendall's τ of TV1 and TV2 against the radius is
    given too: ±1 means monotone over all radii).
C2  Table III — the interpolated LPV PID is no improvement on the LTI PID:
    TV2(interpolated) ≥ (1 − 2 %)·TV2(LTI), or the interpolated schedule is unstable.
    (2 %: the reach tolerance of the verdict; a smaller difference is not an
    improvement one could measure on the machine.)
C3  Table III — the optimised LPV PID beats both: TV2(optimised) < (1 − 2 %)·TV2(LTI)
    and < (1 − 2 %)·TV2(interpolated) (or the interpolated schedule is unstable); the
    2 % of C2: a smaller difference is no improvement one could measure.
C4  Tables II/III — the nominal radius with the optimised LPV PID does about as well
    as the thickest radius (the paper's best option) with the LTI PID:
    TV2(nominal, optimised LPV) ≤ (1 + 10 %)·TV2(thickest, LTI).  (10 %: "similar" —
    the spread of TV2 between neighbouring catalogue radii in the paper's tables is of
    that order.)
C5  Table IV — the same trade-off with the optimised LPV PID: as C1 on Table IV.

A conclusion judged on a design that a machine could not run (verdict: unstable, no
position loop, a move not reached) is marked "not credible" whatever the numbers say.
"""

from __future__ import annotations

import math
from typing import Any

from cddopt.study.rows import credible_row

__all__ = ["paper_conclusions"]

#: C2, C3: a TV2 change smaller than this fraction is no improvement.
NO_IMPROVEMENT = 0.02
#: C4: "about as well": within this fraction.
SIMILAR = 0.10


def _kendall(x: list[float], y: list[float]) -> float:
    n, s, pairs = len(x), 0, 0
    for i in range(n):
        for j in range(i + 1, n):
            d = (x[j] - x[i]) * (y[j] - y[i])
            if d != 0 and math.isfinite(d):
                s += 1 if d > 0 else -1
            pairs += 1
    return s / pairs if pairs else math.nan


def _tv(row: dict[str, Any] | None, key: str = "TV2") -> float:
    if row is None or row.get(key) is None:
        return math.nan
    return float(row[key])


def _tradeoff(rows: list[dict[str, Any]], table: str, what: str) -> dict[str, Any]:
    rows = sorted((r for r in rows if r.get("TV1") is not None), key=lambda r: r["radius [m]"])
    if len(rows) < 2:
        return {"reproduced": None, "evidence": f"{table} has fewer than 2 radii"}
    thin, thick = rows[0], rows[-1]
    radii = [r["radius [m]"] for r in rows]
    tau1 = _kendall(radii, [_tv(r, "TV1") for r in rows])
    tau2 = _kendall(radii, [_tv(r) for r in rows])
    ok = _tv(thin, "TV1") < _tv(thick, "TV1") and _tv(thin) > _tv(thick)
    evidence = (f"{what}: r {1e3 * thin['radius [m]']:g} → {1e3 * thick['radius [m]']:g} mm: "
                f"TV1 {_tv(thin, 'TV1'):.3g} → {_tv(thick, 'TV1'):.3g}, TV2 {_tv(thin):.3g} → "
                f"{_tv(thick):.3g} (Kendall τ: TV1 {tau1:+.2f}, TV2 {tau2:+.2f})")
    return {"reproduced": ok, "evidence": evidence,
            "credible": all(credible_row(r) for r in rows)}


def paper_conclusions(tables: dict[str, list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """One row per conclusion (module notes); empty if Tables II–IV are off."""
    t2, t3, t4 = tables.get("table2", []), tables.get("table3", []), tables.get("table4", [])
    if not (t2 and t3 and t4):
        return []
    by = {r["controller"]: r for r in t3}
    lti, interp, opt = (by.get(k) for k in ("LTI PID", "interpolated LPV PID",
                                            "optimised LPV PID"))
    rows: list[dict[str, Any]] = []

    def add(n: int, claim: str, out: dict[str, Any]) -> None:
        rep = out["reproduced"]
        if rep is None:
            word = "not evaluated"
        else:
            word = "yes" if rep else "no"
            if not out.get("credible", True):
                word += " (on designs a machine could not run)"
        rows.append({"conclusion": f"C{n}", "paper": claim, "reproduced": word,
                     "numbers": out["evidence"]})

    add(1, "Table II: thinner beams give better motor (TV1) and worse gripper (TV2) "
        "behaviour, LTI PID", _tradeoff(t2, "Table II", "LTI PID"))
    if lti and interp:
        unstable = not math.isfinite(_tv(interp))
        ok = unstable or _tv(interp) >= (1 - NO_IMPROVEMENT) * _tv(lti)
        add(2, "Table III: the interpolated LPV PID is no improvement on the LTI PID",
            {"reproduced": ok, "credible": credible_row(lti),
             "evidence": f"TV2 interpolated {_tv(interp):.3g} ({interp.get('verdict')}) vs "
                         f"LTI {_tv(lti):.3g}"})
    if lti and interp and opt:
        better = (1 - NO_IMPROVEMENT) * min(_tv(lti), _tv(interp))  # inf if unstable
        ok = _tv(opt) < better
        add(3, "Table III: the optimised LPV PID beats the LTI and the interpolated LPV PID",
            {"reproduced": ok, "credible": credible_row(opt),
             "evidence": f"TV2 optimised {_tv(opt):.3g} vs LTI {_tv(lti):.3g} and "
                         f"interpolated {_tv(interp):.3g}"})
    thick = max(t2, key=lambda r: r["radius [m]"])
    if opt:
        ok = _tv(opt) <= (1 + SIMILAR) * _tv(thick)
        add(4, "the nominal radius with the optimised LPV PID does about as well as the "
            "thickest beam with the LTI PID",
            {"reproduced": ok, "credible": credible_row(opt) and credible_row(thick),
             "evidence": f"TV2 {_tv(opt):.3g} (optimised LPV) vs {_tv(thick):.3g} "
                         f"(r = {1e3 * thick['radius [m]']:g} mm, LTI); within "
                         f"{100 * SIMILAR:g} % counts"})
    add(5, "Table IV: the same trade-off with the optimised LPV PID",
        _tradeoff(t4, "Table IV", "optimised LPV PID"))
    return rows
