"""The verdict on a design (cddopt.verdict): no design a control engineer would reject
is ever reported as meeting TV2 ≤ 2."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from cddopt.trajectories import pulse_train
from cddopt.verdict import (
    beyond,
    end_of_move_error,
    judge,
    rigid_p_frequency_hz,
    robustness_problem,
)

GOOD = dict(stable=True, tv2=1.3, end_of_move=0.001, peak_force=1500.0, force_limit=2000.0,
            p_frequency_hz=30.0, m_s=1.4, m_s_length=0.4, frozen_stable=True)


def test_a_good_design_meets_the_limit():
    v = judge(**GOOD)
    assert v.meets and v.label == "meets TV2 ≤ 2" and not v.problems


@pytest.mark.parametrize("change, first", [
    ({"stable": False}, "unstable"),
    ({"p_frequency_hz": 0.0}, "no position loop"),
    ({"m_s": 2.4, "m_s_length": 0.43}, "not robust (M_S = 2.4 > 2 at l = 0.43 m)"),
    ({"frozen_stable": False}, "not robust (the loop"),
    ({"end_of_move": 0.3}, "does not reach the reference"),
    ({"tv2": 0.5}, "does not reach the reference"),
    ({"peak_force": 2500.0}, "peak force"),
    ({"tv2": 2.5}, "TV2 = 2.5 > 2"),
], ids=["unstable", "no-position-loop", "ms-above-limit", "frozen-unstable", "end-error",
       "tv-below-1", "force", "tv-limit"])
def test_each_condition_fails_the_design(change, first):
    v = judge(**{**GOOD, **change})
    assert not v.meets
    assert v.label.startswith(first)


def test_an_axis_that_never_moves_is_not_a_design():
    # gains all zero: the gripper stays at 0, TV2 = 0 <= 2, no force at all
    v = judge(stable=True, tv2=0.0, end_of_move=1.0, peak_force=0.0, force_limit=500.0,
              p_frequency_hz=rigid_p_frequency_hz(0.0, 28.0))
    assert not v.meets
    assert "no position loop" in v.problems[0]
    assert any("does not reach the reference" in p for p in v.problems)


@given(tv2=st.floats(0.0, 0.9599, allow_nan=False))
def test_a_tv_below_one_never_meets_the_limit(tv2):
    assert not judge(**{**GOOD, "tv2": tv2}).meets


@given(m_s=st.floats(2.0, 1e6, exclude_min=True, allow_nan=False),
       limit=st.sampled_from([1.5, 2.0, 3.0]))
def test_a_design_with_m_s_above_the_limit_is_never_robust(m_s, limit):
    """Whatever else holds, M_S above the limit is never reported robust or meeting."""
    if m_s <= limit:
        return
    v = judge(**{**GOOD, "tv2": 1.0, "m_s": m_s}, ms_limit=limit)
    assert not v.meets and any(p.startswith("not robust") for p in v.problems)


def test_robust_comes_after_a_position_loop_and_before_the_time_domain_conditions():
    v = judge(**{**GOOD, "end_of_move": 0.3, "peak_force": 2500.0, "m_s": 3.0})
    assert v.problems[0].startswith("not robust")
    v = judge(**{**GOOD, "p_frequency_hz": 0.0, "m_s": 3.0})
    assert v.problems[0].startswith("no position loop") and v.problems[1].startswith(
        "not robust")


def test_margins_not_computed_are_said_not_hidden():
    v = judge(**{k: v for k, v in GOOD.items() if k not in ("m_s", "m_s_length",
                                                          "frozen_stable")})
    assert v.meets and any("robustness not checked" in n for n in v.notes)


def test_no_force_limit_is_said_not_hidden():
    v = judge(**{**GOOD, "force_limit": None, "peak_force": 1e7})
    assert v.meets  # nothing to check against ...
    assert "not checked" in v.notes[0] and "not checked" in v.label  # ... and it says so


def test_a_loop_on_the_box_floor_is_a_position_loop_whatever_the_rounding():
    # the tuner's floor, 0.5 Hz, comes back through exp(c + h sin(u/h)) as 0.49999999999
    ok = dict(stable=True, tv2=1.01, end_of_move=0.001, peak_force=900.0,
              force_limit=2000.0)
    assert judge(p_frequency_hz=0.5 * (1 - 1e-13), **ok).meets
    assert not judge(p_frequency_hz=0.499, **ok).meets


def test_rigid_p_frequency_is_the_rigid_mass_natural_frequency():
    m, f = 28.1, 31.0
    assert rigid_p_frequency_hz(m * (2 * math.pi * f) ** 2, m) == pytest.approx(f, rel=1e-12)
    assert rigid_p_frequency_hz(-1.0, m) == 0.0


def test_end_of_move_error_of_a_first_order_lag_is_analytic():
    # y' = (r - y)/tau on a pulse train: at the end of a plateau of length T the error is
    # (its value at the edge) * exp(-T/tau); the first rise from rest leaves exp(-T/tau)
    # of the stroke, the first fall then leaves (1 - e)(e) ... the largest is the first
    # rise's e = exp(-T/tau) with T = duty * period.
    amp, period, duty, count, tau = 0.1, 0.4, 0.5, 3, 0.05
    ref = pulse_train(amp, period, duty, count)
    t = np.linspace(0.0, period * count, 24001)
    r = ref(t, "right")
    y = np.zeros_like(t)
    dt = t[1] - t[0]
    a = math.exp(-dt / tau)
    for k in range(1, t.size):  # exact for r held constant over each step
        y[k] = r[k - 1] + (y[k - 1] - r[k - 1]) * a
    e = math.exp(-duty * period / tau)
    # plateau ends are one sample before each edge: one dt less of decay
    expected = math.exp(-(duty * period - dt) / tau)
    assert end_of_move_error(r, y) == pytest.approx(expected, rel=1e-6)
    assert e < 0.02 and end_of_move_error(r, y) < 0.02


def test_end_of_move_error_sees_a_move_that_never_ends():
    ref = pulse_train(0.1, 0.4, 0.5, 2)
    t = np.linspace(0.0, 0.8, 801)
    r = ref(t, "right")
    assert end_of_move_error(r, np.zeros_like(r)) == pytest.approx(1.0)
    assert end_of_move_error(r, r) == 0.0


# --------------------------------------------------------------------------- whole study
def test_a_500_newton_study_never_recommends_a_design_without_gains(tmp_path, monkeypatch):
    """A study whose motor is far too weak for its gains: whatever the tuner ends with,
    no design without a position loop, or that does not reach the reference, is
    reported as meeting the limit, in the tables or in the HTML summary."""
    import json
    import pathlib

    from typer.testing import CliRunner

    from cddopt.cli import app
    from cddopt.study.html import recommendation

    smoke = (pathlib.Path(__file__).resolve().parents[1] / "configs" / "smoke.yaml").read_text()
    text = smoke.replace("jobs: 1", "controller: {force_limit: 500.0}\njobs: 1")
    text = text.replace("radii: [0.012, 0.020]", "radii: [0.012]")
    assert "force_limit: 500.0" in text
    monkeypatch.chdir(tmp_path)
    (tmp_path / "s.yaml").write_text(text)
    runner = CliRunner()
    res = runner.invoke(app, ["run", "s.yaml", "-q", "--out", "run", "--cache", "cache"])
    assert res.exit_code in (0, 1), res.output
    rep = runner.invoke(app, ["report", "run", "--format", "json"])
    tables = json.loads(rep.stdout)
    rows = [r for name in ("table1", "table2", "table3", "table4", "tradeoff")
            for r in tables[name]]
    assert rows
    for r in rows:
        if r.get("meets"):
            assert r["rigid-body P frequency [Hz]"] >= 0.5, r
            assert r["end-of-move error [%]"] <= 2.0 and r["TV2"] >= 0.96, r
            assert r["peak force [N]"] <= 500.0 * (1 + 1e-9), r
            gains = [v for k, v in r.items() if k.startswith("KP")]
            assert any(g > 0 for g in gains), r
    for r in recommendation(tables)["meets"]:
        assert r["meets"] and r["rigid-body P frequency [Hz]"] >= 0.5


def test_a_step_at_time_zero_has_the_stroke_from_rest():
    r = np.full(5, 0.1)  # the step is in r(0+): every sample is on the plateau
    y = np.array([0.0, 0.05, 0.09, 0.099, 0.0995])
    assert end_of_move_error(r, y) == pytest.approx(0.005, rel=1e-9)


def test_gain_margins_of_a_conditionally_stable_pid_loop():
    """A PID on a mass with a first-order actuator lag: the phase crosses −180° below
    the crossover (lowering the gain destabilises) and above it (raising does).  The
    margins are found here by a dense frequency scan of L(jω), independently of
    python-control's stability_margins."""
    from cddopt.controllers import pid_state_space
    from cddopt.metrics import frozen_loop_metrics

    m, tau = 28.0, 1.0 / (2 * math.pi * 300.0)
    kp, ki, kd, wd = 8e5, 2e7, 1.2e4, 2 * math.pi * 1000.0
    # plant 1/(m s² (τ s + 1)): states [x, v, F_lag]
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0 / m], [0.0, 0.0, -1.0 / tau]])
    B = np.array([[0.0], [0.0], [1.0 / tau]])
    C = np.array([[1.0, 0.0, 0.0]])
    Ac, Bc, Cc, Dc = pid_state_space(kp, ki, kd, wd)
    n = 5  # closed loop: plant + PID, u = Cc z + Dc (−x)
    A_cl = np.zeros((n, n))
    A_cl[:3, :3] = A - B @ (Dc * C)
    A_cl[:3, 3:] = B @ Cc.reshape(1, -1)
    A_cl[3:, :3] = -np.outer(Bc, C[0])
    A_cl[3:, 3:] = Ac
    fm = frozen_loop_metrics(A_cl, (A, B, C, np.zeros((1, 1))), (Ac, Bc, Cc, Dc), 0.4)

    w = np.geomspace(1.0, 1e5, 400001)
    s = 1j * w
    L = (kp + ki / s + kd * s / (1 + s / wd)) / (m * s**2 * (tau * s + 1))
    ph = np.unwrap(np.angle(L))
    ph -= 2 * np.pi * np.round((ph[0] + 1.5 * np.pi) / (2 * np.pi))  # −270° at low ω
    k = np.nonzero(np.diff(np.sign(ph + np.pi)) != 0)[0]
    inv = 1.0 / np.abs(L[k])
    assert fm.stable
    assert fm.gain_margin == pytest.approx(inv[inv > 1].min(), rel=1e-3)
    assert fm.gain_reduction_margin == pytest.approx(inv[inv < 1].max(), rel=1e-3)
    assert fm.gain_margin > 1 > fm.gain_reduction_margin > 0


@given(m_s=st.floats(1.0, 50.0, allow_nan=False))
def test_the_tables_never_call_a_design_with_m_s_above_the_limit_robust(m_s):
    """Through the rows the tables, HTML and --summary print (cddopt.study.rows)."""
    from cddopt.study.rows import _verdict, margin_columns

    metrics = {"end_of_move_error": 0.001, "peak_force": 100.0, "rigid_p_freq_hz": 20.0,
               "first_crossover_hz": 30.0, "last_crossover_hz": 300.0, "n_crossovers": 3.0,
               "gain_margin_db": 8.0, "phase_margin_deg": 40.0, "delay_margin_s": 2e-4,
               "m_s": m_s, "m_s_length": 0.43, "m_t": 1.2, "frozen_stable": 1.0}
    study = {"controller": {"force_limit": 2000.0}, "verdict": {"ms_limit": 2.0}}
    v = _verdict({"stable": True, "tv2": 1.2}, metrics, study)
    row = margin_columns(metrics, v)
    assert row["robust"] == (m_s <= 2.0)
    if m_s > 2.0:
        assert not v.meets and v.label.startswith("not robust")


def test_a_value_past_its_limit_is_printed_apart_from_it():
    # a design 0.07 % past the TV2 limit (the no-force-limit variant's Table I) must not
    # read "TV2 = 2 > 2": enough digits to tell the two apart, never fewer than 3
    v = judge(**{**GOOD, "tv2": 2.0007})
    assert not v.meets and "2.001 > 2" in v.label
    assert robustness_problem(2.00004, 0.53, True, 2.0).startswith(
        "not robust (M_S = 2.00004 > 2")
    assert beyond(2.34, 2.0) == "2.34" and beyond(float("inf"), 2.0) == "inf"
    assert float(beyond(1.99999999, 2.0)) != 2.0
