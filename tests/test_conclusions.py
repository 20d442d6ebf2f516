"""The paper's conclusions checked on tables (cddopt.study.conclusions)."""

from __future__ import annotations

from cddopt.study.conclusions import paper_conclusions


def _row(r, tv1, tv2, verdict="TV2 = 3 > 2", **kw):
    return {"radius [m]": r, "TV1": tv1, "TV2": tv2, "verdict": verdict,
            "meets": verdict.startswith("meets"), **kw}


def _tables(t2, t3, t4):
    return {"table2": t2, "table3": t3, "table4": t4}


T2 = [_row(0.010, 1.2, 3.0), _row(0.012, 1.3, 2.6), _row(0.020, 1.6, 2.1)]
T4 = [_row(0.010, 1.1, 2.5), _row(0.012, 1.2, 2.2), _row(0.020, 1.5, 1.9, "meets TV2 ≤ 2")]


def test_the_paper_as_written_is_reproduced():
    t3 = [dict(_row(0.012, 1.3, 2.6), controller="LTI PID"),
          dict(_row(0.012, 1.3, 2.62), controller="interpolated LPV PID"),
          dict(_row(0.012, 1.2, 2.2), controller="optimised LPV PID")]
    rows = paper_conclusions(_tables(T2, t3, T4))
    assert [r["conclusion"] for r in rows] == ["C1", "C2", "C3", "C4", "C5"]
    assert [r["reproduced"] for r in rows] == ["yes"] * 5
    assert "TV1 1.2 → 1.6" in rows[0]["numbers"] and "τ: TV1 +1.00, TV2 -1.00" in rows[0]["numbers"]


def test_a_reversed_trade_off_and_a_worse_optimum_are_not_reproduced():
    t2 = [_row(0.010, 1.6, 2.0), _row(0.020, 1.2, 3.0)]
    t3 = [dict(_row(0.012, 1.3, 2.0), controller="LTI PID"),
          dict(_row(0.012, 1.3, 1.5), controller="interpolated LPV PID"),
          dict(_row(0.012, 1.2, 4.0), controller="optimised LPV PID")]
    rows = {r["conclusion"]: r["reproduced"] for r in paper_conclusions(_tables(t2, t3, t2))}
    assert rows == {"C1": "no", "C2": "no", "C3": "no", "C4": "no", "C5": "no"}


def test_numbers_on_designs_a_machine_could_not_run_are_flagged():
    bad = "no position loop (rigid-body P frequency 0 Hz < 0.5 Hz)"
    t2 = [_row(0.010, 1.2, 3.0, bad), _row(0.020, 1.6, 2.1)]
    t3 = [dict(_row(0.012, 1.3, 2.6), controller="LTI PID"),
          dict(_row(0.012, 1.3, 2.62), controller="interpolated LPV PID"),
          dict(_row(0.012, 1.2, 2.2), controller="optimised LPV PID")]
    rows = paper_conclusions(_tables(t2, t3, T4))
    assert rows[0]["reproduced"] == "yes (on designs a machine could not run)"
    assert paper_conclusions({"table2": t2, "table3": [], "table4": []}) == []


def test_an_optimum_within_the_measurable_difference_does_not_beat():
    """C3 uses C2's 2 %: an optimised LPV PID 1 % below the LTI PID does not beat it,
    3 % below does (TV2 of the interpolated schedule far above, or unstable)."""
    def c3(tv2_opt, tv2_interp=2.6):
        t3 = [dict(_row(0.012, 1.3, 2.0), controller="LTI PID"),
              dict(_row(0.012, 1.3, tv2_interp), controller="interpolated LPV PID"),
              dict(_row(0.012, 1.2, tv2_opt), controller="optimised LPV PID")]
        rows = paper_conclusions(_tables(T2, t3, T4))
        return next(r["reproduced"] for r in rows if r["conclusion"] == "C3")

    assert c3(1.98) == "no" and c3(1.94) == "yes"
    assert c3(1.94, float("inf")) == "yes" and c3(1.94, 1.97) == "no"
