"""Move-and-settle times (cddopt.metrics.move_settle_times) against closed forms, and the
move_and_settle objective's residuals (cddopt.tuning.MoveAndSettle) against its formula."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cddopt.errors import ParameterError
from cddopt.metrics import move_settle_times, plateaus
from cddopt.trajectories import pulse_train
from cddopt.tuning import MoveAndSettle, Tracking, make_objective


def _lag(t: np.ndarray, r: np.ndarray, tau: float) -> np.ndarray:
    """Exact response of y' = (r − y)/τ from rest to r held at r[k] over (t_k, t_{k+1}]
    (r right-continuous: the value at t_k holds just after t_k)."""
    y = np.zeros_like(t)
    a = np.exp(-np.diff(t) / tau)
    for k in range(1, t.size):
        y[k] = r[k - 1] + (y[k - 1] - r[k - 1]) * a[k - 1]
    return y


def test_a_first_order_step_settles_at_tau_ln_one_over_band():
    # y = 1 − exp(−t/τ): |y − 1| ≤ b from t = τ ln(1/b) on; the answer is the first sample
    # at or after that instant, so it is late by less than one output period
    tau, band, dt = 0.02, 1e-3, 1e-4
    t = np.arange(0, 20001) * dt  # 2 s
    r = np.ones_like(t)           # a unit step at t = 0 (the run starts at rest at 0)
    y = 1.0 - np.exp(-t / tau)
    m = move_settle_times(t, r, y, band)
    exact = tau * math.log(1 / band)
    assert m.n_moves == 1 and m.n_never == 0
    assert 0.0 <= m.settle_time[0] - exact < dt
    assert m.worst == m.mean == m.settle_time[0]


def test_every_move_of_a_pulse_train_settles_at_its_own_closed_form():
    # the lag on a pulse train: move k starts at its edge t_k from y(t_k) and settles when
    # |y(t_k) − target| e^{−(t − t_k)/τ} ≤ b, i.e. after τ ln(|y(t_k) − target| / b)
    amp, period, count, tau, band, dt = 0.1, 0.4, 3, 0.02, 50e-6, 1e-4
    t = np.arange(0, int(round(period * count / dt)) + 1) * dt
    r = pulse_train(amp, period, 0.5, count)(t, "right")
    y = _lag(t, r, tau)
    m = move_settle_times(t, r, y, band)
    edges = np.arange(2 * count) * period / 2
    assert m.n_moves == 2 * count and m.n_never == 0
    # an edge that falls between samples (rounding of k·dt) is seen at the next sample
    assert np.all((m.start - edges >= -1e-12) & (m.start - edges < dt))
    for k, t_k in enumerate(m.start):
        i = int(np.searchsorted(t, t_k))
        y0 = y[i]  # the output when r takes its new value
        exact = tau * math.log(abs(y0 - m.target[k]) / band)
        assert 0.0 <= m.settle_time[k] - exact < dt + 1e-12, k
    assert m.worst == pytest.approx(float(np.max(m.settle_time)))


def test_a_response_that_never_settles_is_reported_as_such():
    # too slow a lag: no plateau is long enough; an undamped oscillation: never inside
    amp, period, count, dt = 0.1, 0.4, 2, 1e-4
    t = np.arange(0, int(round(period * count / dt)) + 1) * dt
    r = pulse_train(amp, period, 0.5, count)(t, "right")
    slow = move_settle_times(t, r, _lag(t, r, 0.5), 50e-6)
    assert slow.n_never == slow.n_moves == 4
    assert np.all(np.isnan(slow.settle_time))
    assert math.isnan(slow.worst) and math.isnan(slow.mean)
    s = slow.summary()
    assert s["settle_never"] == 4.0 and math.isnan(s["settle_time_worst"])
    ringing = r + 1e-3 * np.cos(2 * math.pi * 50 * t)  # 1 mm at every plateau end
    ring = move_settle_times(t, r, ringing, 50e-6)
    assert ring.n_never == 4
    # one move that settles and one that does not: the worst is not a number
    mixed = np.where(t < period / 2, r, ringing)
    mixed[0] = 0.0  # at rest at t = 0, on the target from the next sample
    mix = move_settle_times(t, r, mixed, 50e-6)
    assert mix.settle_time[0] == pytest.approx(dt) and mix.n_never == 3
    assert math.isnan(mix.worst)


def test_a_ramp_move_starts_where_r_leaves_its_plateau():
    # r rests at 0, ramps to 1 over [0.1, 0.2] s, holds; y = r exactly: the gripper is on
    # the target from the end of the ramp, so the settle time is the ramp's 0.1 s
    dt = 1e-3
    t = np.arange(0, 501) * dt
    r = np.clip((t - 0.1) / 0.1, 0.0, 1.0)
    m = move_settle_times(t, r, r.copy(), 1e-6)
    assert m.n_moves == 1
    assert m.start[0] == pytest.approx(0.1, abs=1e-12)
    assert m.settle_time[0] == pytest.approx(0.1, abs=dt)


def test_plateaus_need_exactly_constant_r():
    up = float(np.nextafter(1.0, 2.0))
    r = np.array([0.0, 0.0, 1.0, up, up, 2.0])
    assert plateaus(r) == [(0, 1), (3, 4)]


def test_a_bad_band_is_refused():
    t = np.arange(3.0)
    with pytest.raises(ParameterError, match="settle band"):
        move_settle_times(t, t, t, 0.0)


# --------------------------------------------------------------------------- objective
class _Res:
    def __init__(self, r, x_g, reference_tv):
        self.r, self.x_g, self.reference_tv, self.stable = r, x_g, reference_tv, True


def test_move_and_settle_residuals_are_the_documented_three_blocks():
    dt, band, tv_lim = 1e-3, 50e-6, 2.0
    t = np.arange(0, 801) * dt
    r = pulse_train(0.1, 0.4, 0.5, 2)(t, "right")
    rng = np.random.default_rng(1)
    x_g = r + 1e-3 * rng.standard_normal(t.size)
    ref_tv = 0.4  # 4 edges of 0.1 m
    obj = MoveAndSettle(band, tv_lim, window=0.5)
    f = obj.residuals(_Res(r, x_g, ref_tv))
    e = r - x_g
    # the settle windows: the second half of the samples of each plateau
    win = np.concatenate([np.arange(last - (last - first) // 2, last + 1)
                          for first, last in plateaus(r)])
    tv2 = np.sum(np.abs(np.diff(x_g))) / ref_tv
    assert tv2 > tv_lim  # the noise makes the hinge active
    expected = (0.5 * np.mean(e**2) / 0.1**2 + 0.5 * np.mean(e[win] ** 2) / band**2
                + 0.5 * ((tv2 - tv_lim) / (0.01 * tv_lim)) ** 2)
    assert 0.5 * float(f @ f) == pytest.approx(expected, rel=1e-12)
    assert f.size == t.size + win.size + 1
    # below the TV2 limit the constraint residual is exactly zero
    smooth = r - 1e-4
    assert obj.residuals(_Res(r, smooth, ref_tv))[-1] == 0.0


def test_tracking_residuals_are_eq_17():
    r = np.array([0.1, 0.1, 0.0])
    x = np.array([0.0, 0.05, 0.02])
    np.testing.assert_array_equal(Tracking().residuals(_Res(r, x, 0.2)), r - x)
    assert isinstance(make_objective(), Tracking)
    with pytest.raises(ParameterError, match="objective must be one of"):
        make_objective("fastest")
    with pytest.raises(ParameterError, match="settle band"):
        make_objective("move_and_settle")


# --------------------------------------------------------------------------- whole study
@pytest.mark.slow
def test_move_and_settle_settles_where_the_tracking_optimum_does_not(tmp_path, monkeypatch):
    """r = 20 mm, LTI PID on the paper's pulses (issue 19), the drive and the M_S bound of
    configs/paper.yaml: LM on eq. 17 ends at a loop whose moves end 28 % of the stroke
    short (before the drive it was r = 16 mm, 30 %; with it 16 mm reaches, 0.27 %); on
    move_and_settle every move ends inside the 2 % band and settles into it."""
    import json
    import pathlib

    from typer.testing import CliRunner

    from cddopt.cli import app

    root = pathlib.Path(__file__).resolve().parents[1]
    runner = CliRunner()
    monkeypatch.chdir(tmp_path)
    out = {}
    for name in ("paper", "paper-tracking"):
        text = (f"extends: {(root / 'configs' / f'{name}.yaml').as_posix()}\n"
                f"name: {name}\nradii: [0.020]\nnominal_radius: 0.020\n"
                "studies: {table1: {enabled: false}, table3: {enabled: false}, "
                "table4: {enabled: false}}\n")
        (tmp_path / f"{name}.yaml").write_text(text)
        res = runner.invoke(app, ["run", f"{name}.yaml", "-q", "--out", name, "--cache", "c"])
        assert res.exit_code == 0, res.output
        rep = runner.invoke(app, ["report", name, "--format", "json"])
        out[name] = json.loads(rep.stdout)["table2"][0]
    from cddopt.study.results import read_results

    def settled_in_2_percent(name):
        rsp = read_results(tmp_path / name)["jobs"]["r0.02__lti_sweep"]["response"]
        m = move_settle_times(rsp["t"], rsp["r"], rsp["x_g"], 0.02 * 0.1)
        return m.n_never == 0

    assert out["paper-tracking"]["end-of-move error [%]"] > 2.0
    assert not settled_in_2_percent("paper-tracking")
    assert out["paper"]["end-of-move error [%]"] <= 2.0
    assert out["paper"]["meets"]
    assert settled_in_2_percent("paper")


def test_a_move_that_never_settles_is_words_in_the_table_and_empty_in_the_csv():
    from cddopt.study.report import render, render_csv
    from cddopt.study.rows import settle_columns

    never = settle_columns({"settle_time_worst": math.nan, "settle_time_mean": math.nan,
                            "settle_moves": 10.0, "settle_never": 4.0})
    fine = settle_columns({"settle_time_worst": 0.18, "settle_time_mean": 0.12,
                           "settle_moves": 10.0, "settle_never": 0.0})
    md = render({"table2": [never, fine]})
    assert "| never settles | never settles | 4 of 10 |" in md
    assert "| 0.18 | 0.12 | 0 of 10 |" in md
    csv = render_csv([never, fine]).splitlines()
    assert csv[0] == "settle_worst_s,settle_mean_s,moves_never_settled"
    assert csv[1] == ",,4 of 10" and csv[2] == "0.18,0.12,0 of 10"
    assert settle_columns({}) == dict.fromkeys(never)  # a run made before: no numbers
