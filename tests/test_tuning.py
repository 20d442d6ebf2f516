"""LM tuning: the physical gain box, recovery on an independent simulator, a bounded
optimum against scipy's ``trf`` with bounds, multi-start, messages, cost history."""

from __future__ import annotations

import math
import pathlib
from dataclasses import dataclass

import numpy as np
import pytest
from scipy import signal
from scipy.optimize import least_squares

from cddopt.errors import ParameterError
from cddopt.tuning import (
    DEFAULT_BANDWIDTH_RANGE_HZ,
    GainBox,
    box_start,
    initial_gains,
    interpolate_lpv_gains,
    lpv_parametrisation,
    lti_parametrisation,
    tune_pid,
)

MASS = 28.0
T = np.linspace(0.0, 0.6, 1201)
WD = 2 * math.pi * 1000
BOX = GainBox(MASS)


@dataclass
class Resp:
    r: np.ndarray
    x_g: np.ndarray
    stable: bool
    reason: str = ""


def pid_double_integrator(gains, r):
    """Closed loop of C(s) = Kp + Ki/s + Kd s/(1+s/ωd) on 1/(m s²), by scipy.signal."""
    kp, ki, kd = gains
    # C = [kp s (1+s/wd) + ki (1+s/wd) + kd s²] / [s (1+s/wd)]
    num_c = np.polyadd(np.polyadd(kp * np.array([1 / WD, 1, 0]), ki * np.array([1 / WD, 1])),
                       kd * np.array([1, 0, 0]))
    den_c = np.array([1 / WD, 1, 0])
    num_l = num_c
    den_l = np.polymul(den_c, [MASS, 0, 0])
    den_cl = np.polyadd(den_l, num_l)
    stable = bool(np.all(np.roots(den_cl).real < 0))
    if not stable:
        return np.full(T.size, np.nan), False
    _, y, _ = signal.lsim((num_l, den_cl), r, T)
    return y, True


def target_problem(true_gains):
    r = np.where(T > 0.01, 1.0, 0.0)
    target, _ = pid_double_integrator(true_gains, r)

    def simulate(g):
        y, ok = pid_double_integrator(g, r)
        return Resp(target, y, ok)

    return simulate


def no_metrics(_res):
    return (1.0, 1.0)


# ---------------------------------------------------------------- the box
def test_initial_gains_rule():
    kp, ki, kd = initial_gains(MASS, 10.0)
    wc = 2 * math.pi * 10
    # unit loop gain at the crossover for the PD part on 1/(m s²)
    assert abs(complex(kp, kd * wc)) / (MASS * wc**2) == pytest.approx(1.0, rel=1e-12)
    assert ki == pytest.approx(kp * wc / 10)


def test_box_coordinates_are_the_rigid_loop_of_the_gains():
    kp, ki, kd = box_start(BOX, 10.0, damping=0.7, integral_ratio=0.05)
    # m s² + K_D s + K_P: ω_n² = K_P/m, 2 ζ ω_n = K_D/m (textbook second-order loop)
    poles = np.roots([MASS, kd, kp])
    wn = abs(poles[0])
    assert wn / (2 * math.pi) == pytest.approx(10.0, rel=1e-12)
    assert -poles[0].real / wn == pytest.approx(0.7, rel=1e-12)
    assert ki / kp == pytest.approx(0.05 * 2 * math.pi * 10.0, rel=1e-12)


EXTREME = [0.0, 1.0, -1.0, 30.0, -30.0, 1e300, -1e300, math.inf, -math.inf, math.nan]


def _inside(box, coords, rtol=1e-12):
    for (lo, hi), c in zip(box.ranges, coords, strict=True):
        assert np.all(np.isfinite(c))
        assert np.all(c >= lo * (1 - rtol)) and np.all(c <= hi * (1 + rtol)), (c, lo, hi)


@pytest.mark.parametrize("kind", ["lti", "lpv"])
def test_every_theta_maps_to_finite_gains_inside_the_box(kind):
    p = lti_parametrisation(BOX) if kind == "lti" else lpv_parametrisation((0.33, 0.53), BOX)
    rng = np.random.default_rng(7)
    thetas = [np.full(p.n, v) for v in EXTREME] + list(rng.normal(0, 50, size=(200, p.n)))
    thetas += [rng.choice(EXTREME, size=p.n) for _ in range(50)]
    for th in thetas:
        g = p.to_gains(th)
        assert g.shape == (p.n,) and np.all(np.isfinite(g)), th
        # LPV: rebuilding the ends from K_0 + l K_1 rounds at ~eps × the end ratio (up to
        # ~1e11 for K_I between the box corners)
        _inside(BOX, BOX.coordinates(p.end_gains(g)), rtol=1e-12 if kind == "lti" else 1e-4)
        if kind == "lpv":  # K_P(l) between its end values: in its range over all l
            lo, hi = p.schedule_range(g)[0]
            assert lo >= BOX.bandwidth_hz[0] * (1 - 1e-9)
            assert hi <= BOX.bandwidth_hz[1] * (1 + 1e-9)


@pytest.mark.parametrize("kind", ["lti", "lpv"])
def test_round_trip_inside_the_box(kind):
    p = lti_parametrisation(BOX) if kind == "lti" else lpv_parametrisation((0.33, 0.53), BOX)
    rng = np.random.default_rng(3)
    for _ in range(50):  # |u| ≤ 1 keeps |sin(u/h)| < START_INSET for every coordinate
        th = rng.uniform(-1.0, 1.0, size=p.n)
        g = p.to_gains(th)
        th2, moved = p.to_theta(g)
        assert not moved
        np.testing.assert_allclose(th2, th, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(p.to_gains(th2), g, rtol=1e-12)


def test_projection_into_the_box():
    # an interpolated schedule with a negative K_I at one end and a too-low K_P
    p = lpv_parametrisation((0.33, 0.53), BOX)
    ka = box_start(BOX, 20.0)
    kb = np.array([1e-3, -50.0, 1e4])  # K_P far below the 0.5 Hz floor, K_I < 0
    k1 = (kb - ka) / 0.2
    g = np.column_stack([ka - 0.33 * k1, k1]).ravel()
    th, moved = p.to_theta(g)
    assert moved
    coords = BOX.coordinates(p.end_gains(p.to_gains(th)))
    np.testing.assert_allclose(coords[:, 0], [20.0, 1.0, 0.1], rtol=1e-9)
    # moved inside the floor by 5 % of the log-range (START_INSET), off the edge where
    # the sine map is stationary
    for i, c in ((0, coords[0, 1]), (2, coords[2, 1])):
        lo, hi = BOX.ranges[i]
        assert math.log(c / lo) == pytest.approx(0.05 * math.log(hi / lo), rel=1e-9)


@pytest.mark.parametrize("bad", [dict(moving_mass=0.0), dict(moving_mass=math.nan),
                                 dict(bandwidth_hz=(10.0, 1.0)), dict(damping=(0.0, 1.0)),
                                 dict(integral_ratio=(1e-3, math.inf))],
                         ids=["mass0", "massnan", "bw-reversed", "zeta0", "ratio-inf"])
def test_bad_box(bad):
    kw = dict(moving_mass=MASS) | bad
    with pytest.raises(ParameterError):
        GainBox(**kw)


# ---------------------------------------------------------------- optimisation
@pytest.mark.parametrize("start_hz", [6.0, 25.0], ids=["below", "above"])
def test_lm_recovers_gains_that_produced_a_target(start_hz):
    true = box_start(BOX, 12.0, damping=0.8, integral_ratio=0.05)
    res = tune_pid(target_problem(true), box_start(BOX, start_hz), lti_parametrisation(BOX),
                   no_metrics, max_evaluations=400, ftol=1e-10, xtol=1e-10)
    assert res.success and res.converged, res.message
    np.testing.assert_allclose(res.gains, true, rtol=1e-4)
    assert res.cost < 1e-10 * res.initial_cost
    assert res.n_iterations >= 1 and res.n_evaluations > res.n_iterations
    assert res.message.startswith("converged: ") and "iterations" in res.message
    assert "bound" not in res.message and res.at_bounds == ()


def test_bounded_optimum_matches_trf_with_bounds_and_says_at_bound():
    # the target came from ζ = 8, outside the box (ζ ≤ 5): the best in-box design has
    # ζ at its upper bound.  scipy's trf with explicit bounds on the box coordinates
    # (ln f_bw, ln ζ, ln ρ) solves the same problem another way.
    target_coords = (10.0, 8.0, 0.05)
    true = BOX.gains(*target_coords)
    simulate = target_problem(true)
    res = tune_pid(simulate, box_start(BOX, 15.0), lti_parametrisation(BOX), no_metrics,
                   max_evaluations=600, ftol=1e-10, xtol=1e-10)

    def f(logc):
        out = simulate(BOX.gains(*np.exp(logc)))
        return out.r - out.x_g

    lo = np.log([r[0] for r in BOX.ranges])
    hi = np.log([r[1] for r in BOX.ranges])
    ref = least_squares(f, np.log([15.0, 1.0, 0.1]), bounds=(lo, hi), method="trf",
                        x_scale="jac", ftol=1e-12, xtol=1e-12, gtol=1e-12)
    assert ref.cost > 1e-8  # the bound matters: the target is not reachable
    assert res.cost == pytest.approx(ref.cost, rel=1e-3)
    coords = BOX.coordinates(res.gains)
    assert coords[1] == pytest.approx(BOX.damping[1], rel=0.01)
    assert res.converged
    assert "K_D upper" in res.at_bounds
    assert res.message.startswith("converged with K_D at its upper bound (damping ratio 5)")


def test_evaluation_limit_is_said_in_words():
    true = box_start(BOX, 12.0, damping=0.8, integral_ratio=0.05)
    res = tune_pid(target_problem(true), box_start(BOX, 3.0), lti_parametrisation(BOX),
                   no_metrics, max_evaluations=12)
    assert not res.converged and not res.success and res.status == 0
    assert res.message.startswith("not converged: stopped at the evaluation limit "
                                  "(12 simulations)")
    assert res.n_evaluations <= 12 and res.cost_history.size == res.n_evaluations
    assert res.cost <= res.initial_cost  # it keeps the best point it simulated


def _two_basins():
    """A cost with two minima in f_bw (ln f = ln 4 and ln 60), the one at 60 Hz deeper;
    ζ and ρ enter as a bowl around 1 and 0.1.  Residuals, not a simulation."""
    def simulate(g):
        f, z, q = BOX.coordinates(g)
        x = math.log(f)
        well = (x - math.log(4.0)) * (x - math.log(60.0))
        tilt = 0.3 * (x - math.log(60.0))
        e = np.array([well, tilt, math.log(z), math.log(q / 0.1)])
        return Resp(np.zeros(4), -e, True)
    return simulate


def test_multistart_returns_the_best_of_the_starts_and_records_every_one():
    simulate = _two_basins()
    starts = np.stack([box_start(BOX, f) for f in (3.0, 40.0)])
    res = tune_pid(simulate, starts, lti_parametrisation(BOX), no_metrics, n_full=2,
                   max_evaluations=400, ftol=1e-12, xtol=1e-12)
    assert res.start_costs.shape == (2,) and res.start_gains.shape == (2, 3)
    assert res.cost == pytest.approx(res.start_costs.min(), rel=1e-12)
    assert res.start_costs[1] < res.start_costs[0]  # the deeper basin, from 40 Hz
    assert BOX.coordinates(res.gains)[0] == pytest.approx(60.0, rel=0.05)
    assert "best of 2 starts (LM from 2)" in res.message
    # every simulation's cost, screening first, in order
    assert res.cost_history.size == res.n_evaluations
    np.testing.assert_allclose(res.cost_history[:2], [0.5 * np.sum(_e(simulate, s) ** 2)
                                                      for s in starts])
    assert res.cost_history.min() == pytest.approx(res.cost, rel=1e-12)


def test_starts_that_end_in_other_basins_are_named_and_the_best_is_kept():
    simulate = _two_basins()
    # 3 Hz ends at the 4 Hz minimum, 40 and 80 Hz at the 60 Hz one (within 1 %)
    starts = np.stack([box_start(BOX, f) for f in (3.0, 40.0, 80.0)])
    res = tune_pid(simulate, starts, lti_parametrisation(BOX), no_metrics, n_full=3,
                   max_evaluations=600, ftol=1e-12, xtol=1e-12)
    assert BOX.coordinates(res.gains)[0] == pytest.approx(60.0, rel=0.05)
    assert "starts disagree: start 1 ended" in res.message
    assert "start 3" not in res.message.split("starts disagree")[1]
    one = tune_pid(simulate, starts[1:], lti_parametrisation(BOX), no_metrics, n_full=2,
                   max_evaluations=600, ftol=1e-12, xtol=1e-12)
    assert "disagree" not in one.message


def test_a_run_stopped_at_its_share_is_resumed_with_what_the_others_left():
    """Two LM runs share 64 simulations: the first (from 20 Hz) needs 33 but gets 31, the
    second (120 Hz) needs 23.  Before, the first stopped at its share and the tuning
    said "stopped at the evaluation limit" with 9 simulations unused; resumed from its
    best point it converges within the tuning's budget."""
    simulate = _two_basins()
    starts = np.stack([box_start(BOX, f) for f in (20.0, 120.0)])
    alone = tune_pid(simulate, starts[0], lti_parametrisation(BOX), no_metrics,
                     max_evaluations=400, ftol=1e-12, xtol=1e-12)
    assert alone.converged and 31 < alone.n_evaluations - 1
    res = tune_pid(simulate, starts, lti_parametrisation(BOX), no_metrics, n_full=2,
                   max_evaluations=64, ftol=1e-12, xtol=1e-12)
    assert res.converged and res.n_evaluations <= 64
    assert res.message.startswith("converged")
    assert BOX.coordinates(res.gains)[0] == pytest.approx(60.0, rel=0.05)
    assert res.start_costs[0] == pytest.approx(alone.cost, abs=1e-20)


def test_a_trial_the_penalty_alone_rejects_is_not_simulated():
    """The settle cost on the hinge (below), LM from 2 Hz, with and without the shortcut:
    the same gains bit for bit, fewer simulations (115 against 119: the trials that
    cross into the unstable region of the 1 kHz drive, where the penalty costs 1e4 times
    the start)."""
    import cddopt.tuning as tuning
    from cddopt.drive import Drive
    from cddopt.loop_metrics import SensitivityPeaks
    from cddopt.tuning import RobustnessPenalty, make_objective

    peaks = SensitivityPeaks(_RigidMassModel(), Drive(sample_period=1e-3, delay_samples=1),
                             [0.4])
    r = np.where(T > 0.01, 1.0, 0.0)
    n_sim = [0]

    def simulate(g):
        n_sim[0] += 1
        y, ok = pid_double_integrator(g, r)
        return Resp(r, y, ok)

    def tune():
        n_sim[0] = 0
        res = tune_pid(simulate, box_start(BOX, 2.0), lti_parametrisation(BOX), no_metrics,
                       robustness=RobustnessPenalty(peaks.m_s, 2.0, profile=peaks.profile),
                       max_evaluations=400, ftol=1e-6, xtol=1e-8,
                       objective=make_objective("move_and_settle", band=1e-3, tv_limit=2.0))
        return res, n_sim[0]

    fast, n_fast = tune()
    saved = tuning.CERTAIN_REJECTION
    try:
        tuning.CERTAIN_REJECTION = math.inf
        slow, n_slow = tune()
    finally:
        tuning.CERTAIN_REJECTION = saved
    assert np.array_equal(fast.gains, slow.gains) and fast.cost == slow.cost
    assert np.array_equal(fast.start_costs, slow.start_costs)
    assert n_fast < n_slow and fast.n_evaluations == n_fast


def _e(simulate, g):
    out = simulate(g)
    return out.r - out.x_g


def test_single_full_run_starts_from_the_best_screened():
    simulate = _two_basins()
    starts = np.stack([box_start(BOX, f) for f in (3.0, 40.0, 100.0)])
    screened = [0.5 * np.sum(_e(simulate, s) ** 2) for s in starts]
    res = tune_pid(simulate, starts, lti_parametrisation(BOX), no_metrics, n_full=1,
                   max_evaluations=400)
    best = int(np.argmin(screened))
    np.testing.assert_allclose(res.initial_gains, starts[best], rtol=1e-9)
    np.testing.assert_allclose(np.delete(res.start_costs, best), np.delete(screened, best))
    assert res.start_costs[best] == pytest.approx(res.cost)


def test_unstable_candidates_get_a_finite_penalty_and_result_says_so():
    r = np.ones(T.size)

    def simulate(g):
        return Resp(r, np.full(T.size, np.nan), False, "diverged")

    res = tune_pid(simulate, box_start(BOX, 10.0), lti_parametrisation(BOX), no_metrics,
                   max_evaluations=40)
    assert not res.stable and not res.success
    assert math.isfinite(res.cost) and res.cost == pytest.approx(10 * 0.5 * T.size)
    assert "unstable" in res.message and "diverged" in res.message
    assert np.all(res.cost_history == pytest.approx(10 * 0.5 * T.size))


def test_bad_inputs():
    p = lti_parametrisation(BOX)
    with pytest.raises(ParameterError, match="starts must have shape"):
        tune_pid(_two_basins(), np.ones(2), p, no_metrics)
    with pytest.raises(ParameterError, match="max_evaluations must be >= 5"):
        tune_pid(_two_basins(), box_start(BOX, 5.0), p, no_metrics, max_evaluations=4)
    with pytest.raises(ParameterError, match="needs 3 gains"):
        p.to_theta(np.array([1.0, 1.0]))
    with pytest.raises(ParameterError, match="start bandwidth"):
        box_start(BOX, -1.0)


def test_interpolated_lpv_is_a_straight_line_fit():
    l = [0.33, 0.43, 0.53]
    G = [np.array([1.0 + 2 * x, 3.0 - x, 5.0 + 0.5 * x]) for x in l]
    np.testing.assert_allclose(interpolate_lpv_gains(l, G), [1, 2, 3, -1, 5, 0.5], atol=1e-12)
    with pytest.raises(ParameterError):
        interpolate_lpv_gains([0.4], [G[0]])


# ---------------------------------------------------------------- on the beam plant
@pytest.fixture(scope="module")
def small_beam():
    from cddopt.chain import build_lpv, length_grid, reduced_models

    r = 0.012
    lpv = build_lpv(reduced_models(r, length_grid(5), n_elements=20))
    mass = 25 + 7800 * math.pi * r**2 * 0.53 + 1.2
    return lpv, mass


def test_tight_force_limit_never_gives_zero_gains(small_beam):
    """500 N on the 0.1 m pulse train: the old tuner ended with all gains 0."""
    from cddopt.controllers import ControllerOptions
    from cddopt.simulate import FastSimulator
    from cddopt.trajectories import pulse_train, varying_length

    lpv, mass = small_beam
    box = GainBox(mass)
    sim = FastSimulator(lpv, None, pulse_train(0.1, 0.4, 0.5, 2), varying_length(0.8),
                        ControllerOptions("lti", force_limit=500.0), 0.8)
    starts = np.stack([box_start(box, f) for f in (5.0, 15.0, 40.0)])
    res = tune_pid(sim.run, starts, lti_parametrisation(box), no_metrics, max_evaluations=300)
    assert np.all(res.gains > 0)
    assert res.gains[0] >= mass * (2 * math.pi * DEFAULT_BANDWIDTH_RANGE_HZ[0]) ** 2 * (1 - 1e-9)
    assert res.stable and res.cost < min(res.cost_history[:3])
    assert res.message.split(":")[0] in ("converged", "not converged") or \
        res.message.startswith("converged with")


def test_result_survives_the_cache_round_trip(tmp_path):
    from cddopt.study.cache import StageCache
    from cddopt.study.keys import stage_key
    from cddopt.study.serialize import tuning_from_payload, tuning_to_payload

    true = box_start(BOX, 12.0, damping=8.0 / 1.6, integral_ratio=0.05)
    res = tune_pid(target_problem(true * np.array([1.0, 1.0, 1.3])),
                   np.stack([box_start(BOX, f) for f in (5.0, 15.0)]),
                   lti_parametrisation(BOX), no_metrics, max_evaluations=200)
    cache = StageCache(tmp_path)
    key = stage_key("tuning", 2, {"x": 1})
    cache.put("tuning", key, {"result": tuning_to_payload(res)}, version=2)
    back = tuning_from_payload(cache.get("tuning", key)["result"])
    for name in res.__slots__:
        a, b = getattr(res, name), getattr(back, name)
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b)
        else:
            assert a == b, name
    assert back.cost_history.size == res.n_evaluations


# ---------------------------------------------------------------- study file settings
SMOKE_OPT = ("optimiser:\n  max_evaluations: 200                 # simulations per tuning, "
             "all starts included\n")


@pytest.mark.parametrize("extra, needle", [
    ("  start_bandwidths_hz: [5.0, 300.0]\n", "start_bandwidths_hz must lie inside "
     "bandwidth_range_hz [0.5, 200] Hz, got 300"),
    ("  damping_range: [2.0, 1.0]\n", "damping_range must be [min, max] with min < max"),
    ("  bandwidth_range_hz: [0.0, 100.0]\n", "bandwidth_range_hz"),
    ("  full_runs: 4\n", "full_runs must be 1…3"),
    ("  start_bandwidths_hz: [1, 2, 3, 4, 5, 6, 7, 8, 9]\n  max_evaluations: 15\n",
     "max_evaluations must be >= 16"),
], ids=["start-outside", "reversed", "zero", "full-runs", "budget"])
def test_bad_optimiser_settings_are_located_and_named(tmp_path, extra, needle):
    from cddopt.study.errors import StudyFileError
    from cddopt.study.schema import load_study

    text = (pathlib.Path(__file__).parents[1] / "configs" / "smoke.yaml").read_text()
    assert SMOKE_OPT in text
    body = SMOKE_OPT if "max_evaluations" not in extra else "optimiser:\n"
    p = tmp_path / "s.yaml"
    p.write_text(text.replace(SMOKE_OPT, body + extra))
    with pytest.raises(StudyFileError) as e:
        load_study(p)
    msg = str(e.value)
    assert msg.startswith(f"{p}:") and "optimiser" in msg and needle in msg, msg


def test_shipped_studies_keep_the_box_defaults_of_the_tuner():
    from cddopt.study.schema import load_study
    from cddopt.tuning import (
        DEFAULT_DAMPING_RANGE,
        DEFAULT_INTEGRAL_RATIO_RANGE,
        DEFAULT_START_BANDWIDTHS_HZ,
    )

    root = pathlib.Path(__file__).parents[1] / "configs"
    for name in ("paper.yaml", "design-space.yaml", "smoke.yaml"):
        o = load_study(root / name).optimiser
        assert tuple(o.bandwidth_range_hz) == DEFAULT_BANDWIDTH_RANGE_HZ, name
        assert tuple(o.damping_range) == DEFAULT_DAMPING_RANGE, name
        assert tuple(o.integral_ratio_range) == DEFAULT_INTEGRAL_RATIO_RANGE, name
        assert tuple(o.start_bandwidths_hz) == DEFAULT_START_BANDWIDTHS_HZ, name


def test_lpv_start_outside_the_box_is_projected_and_said():
    """A bowl in the box coordinates at both ends, minimum at (20 Hz, 0.7, 0.05) at
    l = 0.33 m and (10 Hz, 1.2, 0.05) at 0.53 m; the start has K_I < 0 at one end."""
    p = lpv_parametrisation((0.33, 0.53), BOX)
    want = np.log([[20.0, 10.0], [0.7, 1.2], [0.05, 0.05]])

    def simulate(g):
        e = (np.log(BOX.coordinates(p.end_gains(g))) - want).ravel()
        return Resp(np.zeros(6), -e, True)

    ka, kb = box_start(BOX, 15.0), np.array(box_start(BOX, 12.0)) * [1.0, -1.0, 1.0]
    k1 = (kb - ka) / 0.2
    start = np.column_stack([ka - 0.33 * k1, k1]).ravel()
    res = tune_pid(simulate, start, p, no_metrics, max_evaluations=400, ftol=1e-12,
                   xtol=1e-12)
    assert res.converged and res.stable, res.message
    assert "start projected into the gain box" in res.message
    np.testing.assert_allclose(np.log(BOX.coordinates(p.end_gains(res.gains))), want,
                               atol=1e-6)
    assert res.cost < 1e-12


# ---------------------------------------------------------------- robustness penalty
class _RigidMassModel:
    """The rigid moving mass 1/(m s²) as a frozen plant, for SensitivityPeaks."""

    class controller:  # noqa: N801 - the attribute layout of ClosedLoopModel
        kind = "lti"
        derivative_omega = WD

    @staticmethod
    def check_lengths(lengths):
        return np.asarray(lengths, float)

    @staticmethod
    def plant_to_encoder(length):
        return (np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0 / MASS]]),
                np.array([[1.0, 0.0]]), np.zeros((1, 1)))


def test_sensitivity_peaks_batched_stability_is_the_loops_own():
    """The penalty's stability test (every length's closed-loop matrix as A_0 + K_P A_P +
    K_I A_I + K_D A_D, one batched eigenvalue call) gives the verdict of each frozen
    loop's own pole computation, and the same M_S bit for bit, on stable and unstable
    gain sets alike (1 kHz drive, one sample of delay: unstable above ~40 Hz)."""
    from cddopt.drive import Drive
    from cddopt.loop_metrics import SensitivityPeaks, _peak

    peaks = SensitivityPeaks(_RigidMassModel(), Drive(sample_period=1e-3, delay_samples=1),
                             [0.33, 0.43, 0.53])
    rng = np.random.default_rng(3)
    seen = set()
    for f in rng.uniform(2.0, 80.0, 40):
        g = box_start(BOX, float(f), damping=float(rng.uniform(0.2, 3.0)))
        ms, prof = peaks.profile(g, refine_above=0.0)
        for i in range(3):
            loop, s_abs = peaks._at(i, *g)
            ok = loop.stable()
            seen.add(ok)
            assert math.isfinite(ms[i]) == ok
            if ok:
                assert np.array_equal(prof[i], s_abs)
                assert ms[i] == _peak(lambda x, lp=loop: np.abs(1 / (1 + lp.response(x))),
                                      peaks._f[i], s_abs)[0]
    assert seen == {True, False}


def test_ms_penalty_is_zero_within_the_hinge_and_grows_above():
    from cddopt.tuning import MS_HINGE_MARGIN, RobustnessPenalty

    h = 2.0 * (1 - MS_HINGE_MARGIN)
    pen = RobustnessPenalty(lambda g: np.array([1.5, h]), limit=2.0)
    assert pen.hinge == pytest.approx(1.98)
    assert np.all(pen.residuals(np.ones(3), 1.0) == 0.0)
    # on the verdict's limit itself the penalty already acts: a design tuned onto the
    # hinge is judged robust (M_S <= 2), not "M_S = 2 > 2"
    assert RobustnessPenalty(lambda g: np.array([2.0]), 2.0).residuals(np.ones(3), 1.0)[0] > 0
    pen = RobustnessPenalty(lambda g: np.array([1.1 * h, np.inf]), limit=2.0)
    f = pen.residuals(np.ones(3), 1.0)
    # against the reference cost C_ref (here 1): an excess of ROBUSTNESS_EXCESS_SCALE
    # (1 %) at one length costs C_ref, 10 % (less the hinge's rounding, ε/2) 100 C_ref
    assert 0.5 * f[0] ** 2 == pytest.approx(100 * (1 - 0.005) ** 2)
    assert 0.5 * f[1] ** 2 == pytest.approx(1e4)  # unstable: an excess of 1
    assert np.allclose(pen.residuals(np.ones(3), 4.0), 2.0 * f)  # √C_ref


def test_ms_penalty_hinge_is_rounded_with_a_continuous_slope():
    """The excess is 0 up to the hinge, x²/(2ε) over [0, ε] and x − ε/2 beyond: value and
    slope continuous at 0 and at ε (central differences against the analytic slope)."""
    from cddopt.tuning import HINGE_ROUNDING as eps
    from cddopt.tuning import _rounded_excess

    x = np.array([-1e-2, 0.0, 0.5 * eps, eps, 2 * eps, 0.1])
    np.testing.assert_allclose(_rounded_excess(x),
                               [0, 0, eps / 8, eps / 2, 1.5 * eps, 0.1 - eps / 2], rtol=1e-12)
    h = 1e-9
    for x0, slope in ((0.0, 0.0), (eps, 1.0)):
        left = (_rounded_excess(x0) - _rounded_excess(x0 - h)) / h
        right = (_rounded_excess(x0 + h) - _rounded_excess(x0)) / h
        assert left == pytest.approx(slope, abs=1e-5) and right == pytest.approx(slope, abs=1e-5)


def test_ms_penalty_profile_block_is_the_excess_of_s_at_every_frequency():
    """|S| above the hinge at every grid frequency, each length's block weighted by
    1/sqrt(N) of its grid; NaN (an unstable length) contributes nothing there; the
    residual vector keeps one size whatever the gains."""
    from cddopt.tuning import RobustnessPenalty

    h = 1.98
    s1, s2 = np.array([1.0, 2.2 * 0.9, 2.2]), np.full(4, np.nan)
    pen = RobustnessPenalty(lambda g: None, 2.0,
                            profile=lambda g: (np.array([2.2, np.inf]), [s1, s2]))
    f = pen.residuals(np.ones(3), 1.0)
    assert f.size == 2 + 3 + 4
    scale = math.sqrt(2 * 1.0) / 0.01
    np.testing.assert_allclose(f[:2], [scale * (2.2 / h - 1 - 5e-4), scale])
    np.testing.assert_allclose(f[2:5], scale / math.sqrt(3) * np.maximum(0, s1 / h - 1 - 5e-4),
                               atol=1e-20)  # 2.2 * 0.9 / 1.98 - 1: rounding, ~1e-16
    assert np.all(f[5:] == 0.0)


def test_ms_penalty_on_a_settle_cost_converges_onto_the_hinge():
    """A move_and_settle cost in a band 1e-3 of the stroke (its optimum costs 2e-8 of not
    moving, as the placement study's) with M_S <= 2 on a 1 kHz drive with one sample of
    delay, from the study's three starts (two of them unstable there).  Weighed against
    the cost of not moving (the tuner before issue 19) LM crept along the hinge to 400
    simulations and ended at a cost 4500 times this optimum's; now it converges onto the
    hinge in < 100 and stays inside the verdict's limit."""
    from cddopt.drive import Drive
    from cddopt.loop_metrics import SensitivityPeaks
    from cddopt.tuning import RobustnessPenalty, make_objective

    peaks = SensitivityPeaks(_RigidMassModel(), Drive(sample_period=1e-3, delay_samples=1),
                             [0.4])
    r = np.where(T > 0.01, 1.0, 0.0)

    def simulate(g):
        y, ok = pid_double_integrator(g, r)
        return Resp(r, y, ok)

    obj = make_objective("move_and_settle", band=1e-3, tv_limit=2.0)
    starts = [box_start(BOX, f) for f in (5.0, 15.0, 40.0)]
    assert [math.isinf(peaks.m_s(g)[0]) for g in starts] == [False, True, True]
    res = tune_pid(simulate, starts, lti_parametrisation(BOX), no_metrics,
                   robustness=RobustnessPenalty(peaks.m_s, 2.0, profile=peaks.profile),
                   max_evaluations=400, ftol=1e-6, xtol=1e-8, objective=obj)
    assert res.converged and res.n_evaluations < 100
    assert 1.98 <= peaks.m_s(res.gains)[0] <= 2.0
    still = obj.still(r)
    assert res.cost < 1e-6 * 0.5 * float(still @ still)


@pytest.mark.slow
def test_ms_penalty_moves_the_tuning_to_a_robust_design():
    """On a sampled drive (1 kHz, one sample of delay) the gains that produced the target
    have M_S > 2; the tuner with the penalty returns a design near the limit instead."""
    from cddopt.drive import Drive
    from cddopt.loop_metrics import SensitivityPeaks
    from cddopt.tuning import RobustnessPenalty
    from cddopt.verdict import robustness_problem

    peaks = SensitivityPeaks(_RigidMassModel(), Drive(sample_period=1e-3, delay_samples=1),
                             [0.4])
    true = box_start(BOX, 30.0, damping=0.7, integral_ratio=0.05)
    assert peaks.m_s(true)[0] > 2.5
    args = dict(max_evaluations=60, ftol=1e-10, xtol=1e-10)  # 60: the penalised optimum
    free = tune_pid(target_problem(true), box_start(BOX, 8.0), lti_parametrisation(BOX),
                    no_metrics, **args)  # is reached to within 1e-3 of the hinge
    pen = RobustnessPenalty(peaks.m_s, 2.0, profile=peaks.profile)
    robust = tune_pid(target_problem(true), box_start(BOX, 8.0), lti_parametrisation(BOX),
                      no_metrics, robustness=pen, **args)
    assert peaks.m_s(free.gains)[0] > 2.5
    ms = peaks.m_s(robust.gains)[0]
    # inside the verdict's limit (the hinge sits 1 % inside it), and near the hinge
    assert pen.hinge * 0.995 < ms <= 2.0
    assert robustness_problem(ms, 0.4, True, 2.0) is None  # the verdict: robust
    assert robust.cost > free.cost  # the objective pays for the margin


@pytest.mark.parametrize("sampled", [True, False], ids=["8kHz-drive", "continuous"])
def test_sensitivity_profile_of_all_lengths_at_once_is_the_length_by_length_one(sampled):
    """The penalty's |S| of all frozen lengths as one (K, m) array (every operation over
    all lengths at once, :meth:`SensitivityPeaks._profile_stacked`) is, bit for bit, the
    length-by-length computation, and so is the penalty block built from it — on a beam
    whose modes move with the length, through a drive with delay, current loop and
    filters (the shipped studies' kind), stable and unstable gain sets alike."""
    from cddopt.chain import build_lpv, length_grid, reduced_models
    from cddopt.closed_loop import ClosedLoopModel
    from cddopt.controllers import gains_at_length
    from cddopt.drive import Drive, LowPass, Notch
    from cddopt.loop_metrics import SensitivityPeaks, _peak
    from cddopt.tuning import RobustnessPenalty

    model = ClosedLoopModel(build_lpv(reduced_models(0.012, length_grid(5), n_elements=20)))
    drive = Drive(sample_period=1.25e-4, delay_samples=1, current_loop_bandwidth_hz=1000.0,
                  lowpass=LowPass(freq_hz=1000.0),
                  notches=(Notch(freq_hz=60.0, depth_db=10.0, width_damping=0.1),)
                  ) if sampled else Drive(current_loop_bandwidth_hz=1000.0)
    peaks = SensitivityPeaks(model, drive, np.linspace(0.33, 0.53, 21))
    assert peaks._stack is not None  # one grid size: the stacked path is the one taken
    box = GainBox(28.0)
    rng = np.random.default_rng(7)
    seen = set()
    for n, f in enumerate(rng.uniform(5.0, 120.0, 30)):
        g = box.gains(f, rng.uniform(0.2, 3.0), 10 ** rng.uniform(-3.0, 0.0))
        k = np.array([gains_at_length(np.repeat(g, 2) * [1, 0, 1, 0, 1, 0], float(l))
                      for l in peaks.lengths])
        for refine_above in (0.0, 1.5, math.inf):
            ms, prof = peaks.profile(g, refine_above)
            ms_1, prof_1 = peaks._profile_by_length(k, refine_above, True)
            assert np.array_equal(ms, ms_1)
            assert np.array_equal(prof, np.array(prof_1), equal_nan=True)
        seen.update(np.isfinite(ms))
        ms, _ = peaks.profile(g, 0.0)
        for i in np.flatnonzero(np.isfinite(ms))[n % 7::7]:  # the batched refinement: each
            loop, s_abs = peaks._at(int(i), *k[i])       # loop's own response, refined
            assert ms[i] == _peak(lambda x, lp=loop: np.abs(1 / (1 + lp.response(x))),
                                  peaks._f[i], s_abs)[0]
        stacked = RobustnessPenalty(peaks.m_s, 2.0, profile=peaks.profile)
        by_length = RobustnessPenalty(peaks.m_s, 2.0, profile=lambda g, k=k: (
            peaks._profile_by_length(k, 0.0, True)))
        assert np.array_equal(stacked.residuals(g, 0.3), by_length.residuals(g, 0.3))
    assert seen == {True, False}


def test_one_length_refinement_is_the_batched_one_and_the_loops_own():
    """The penalty's peak refinement of a single length (scalar bookkeeping) gives, bit
    for bit, the batched refinement's row and :func:`cddopt.loop_metrics._peak`, on
    peaks inside the grid, at its ends and on a grid with a repeated point."""
    from cddopt import loop_metrics as lm

    rng = np.random.default_rng(11)
    for _ in range(300):
        f = np.sort(rng.uniform(1.0, 1000.0, int(rng.integers(2, 60))))
        if rng.uniform() < 0.2:
            f[1] = f[0]
        c, w = rng.uniform(-100.0, 1100.0), rng.uniform(0.1, 50.0)

        def fun(x, c=c, w=w):
            return 1 / (1 + ((x - c) / w) ** 2) + 1e-3 * np.sin(x)

        v = fun(f)
        one = lm._peaks(fun, [f], [v])[0]
        assert one == lm._peaks(fun, [f, f], [v, v])[0] == lm._peak(fun, f, v)[0]


def test_refinement_sub_grids_are_numpys_linspace():
    """The penalty refinement's sub-grids (:func:`cddopt.loop_metrics._linspace_rows`,
    used by :func:`_peaks`) are ``np.linspace(lo, hi, 41, axis=1)`` bit for bit, on spans
    from 1e-12 to 1e3 Hz and on a zero span."""
    from cddopt.loop_metrics import _linspace_rows

    rng = np.random.default_rng(5)
    for _ in range(300):
        k = int(rng.integers(1, 22))
        lo = rng.uniform(0.1, 2000.0, k)
        hi = lo + 10 ** rng.uniform(-12.0, 3.0, k)
        if rng.uniform() < 0.1:
            hi[0] = lo[0]
        y = _linspace_rows(lo, hi)
        assert np.array_equal(y, np.linspace(lo, hi, 41, axis=1))
