"""Co-design core (cddopt.codesign) and driver (cddopt.study.codesign_run), checked
against answers computed elsewhere: the single-run simulator, the verdict, the tuner's
gain map, and the analytic front of ZDT1 (Zitzler, Deb, Thiele 2000)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cddopt.codesign import (
    CONSTRAINTS,
    DesignSpace,
    VerdictLimits,
    constraint_values,
    simulate_designs,
)
from cddopt.model import BeamParameters
from cddopt.tuning import GainBox, Parametrisation
from cddopt.verdict import judge

BOX = ((0.5, 200.0), (0.1, 5.0), (1e-3, 1.0))


def _space(kind: str, **kw) -> DesignSpace:
    args = dict(kind=kind, radius_kind="snapped", radius_range=(0.008, 0.024),
                radius_step=0.0005, catalogue=(), box_ranges=BOX, length_range=(0.33, 0.53),
                beam=BeamParameters())
    args.update(kw)
    return DesignSpace(**args)


# --------------------------------------------------------------------------- variables
def test_gains_are_the_tuners_map_inside_its_box():
    rng = np.random.default_rng(3)
    for kind in ("lti", "lpv"):
        sp = _space(kind)
        lo, hi = sp.bounds()
        for x in rng.uniform(lo, hi, size=(20, lo.size)):
            r = sp.radius(x)
            box = GainBox(BeamParameters().moving_mass(r), *BOX)
            per = 1 if kind == "lti" else 2
            theta = box.to_free(np.exp(x[1:]).reshape(3, per)).ravel()
            param = Parametrisation(kind, box, (0.33, 0.53))
            assert np.array_equal(sp.gains(x), param.to_gains(theta))
            # back to the box coordinates at the ends: K0 = K(l_a) − l_a K1 cancels digits
            ends = box.coordinates(param.end_gains(sp.gains(x)))
            np.testing.assert_allclose(ends, np.exp(x[1:]).reshape(3, per), rtol=1e-9)


def test_radius_snaps_to_the_step_inside_the_range_and_catalogue_rounds():
    sp = _space("lti")
    assert sp.radius(np.array([0.01224, 0, 0, 0])) == 0.012
    assert sp.radius(np.array([0.01226, 0, 0, 0])) == 0.0125
    assert sp.radius(np.array([0.0301, 0, 0, 0])) == 0.024
    assert len(sp.radius_grid()) == 33 and sp.radius_grid()[0] == 0.008
    cat = _space("lti", radius_kind="catalogue", catalogue=(0.010, 0.012, 0.016))
    assert [cat.radius(np.array([v, 0, 0, 0])) for v in (-0.5, 0.49, 0.51, 2.4)] == \
        [0.010, 0.010, 0.012, 0.016]


def test_encode_then_decode_gives_the_gains_back():
    sp = _space("lpv", force_range=(500.0, 3000.0))
    g = np.array([6.9e5, -2e5, 1.9e7, 1e6, 1.4e4, 3e3])
    x = sp.encode(0.012, g, 2000.0)
    assert x[-1] == 2000.0 and sp.radius(x) == 0.012
    np.testing.assert_allclose(sp.gains(x), g, rtol=1e-9)


# --------------------------------------------------------------------------- constraints
LIMITS = VerdictLimits(tv_limit=2.0, reach_tolerance=0.02, min_bandwidth_hz=0.5)


def _values(rng) -> dict:
    return {"stable": bool(rng.random() < 0.85), "tv2": float(rng.choice(
                [rng.uniform(0.5, 3.0), 2.0, 0.96])),
            "end_of_move_error": float(rng.choice([rng.uniform(0, 0.05), 0.02, 0.0])),
            "peak_force": float(rng.choice([rng.uniform(1000, 3000), 2000.0,
                                            2000.0 * (1 + 1e-9)])),
            "force_limit": float(rng.choice([2000.0, math.nan])),
            "bandwidth_hz": float(rng.choice([rng.uniform(0, 2), 0.5])),
            **_margins(rng)}


def _margins(rng) -> dict:
    """M_S over a frozen grid as the study computes it: not computed (NaN), a frozen
    loop unstable at some length (∞), or finite around and on the 2.0 limit."""
    u = rng.random()
    if u < 0.1:
        return {"m_s": math.nan, "m_s_length": math.nan, "frozen_stable": math.nan}
    if u < 0.25:
        return {"m_s": math.inf, "m_s_length": 0.4, "frozen_stable": 0.0}
    return {"m_s": float(rng.choice([rng.uniform(1.1, 2.6), 2.0, 2.0 * (1 + 1e-12)])),
            "m_s_length": 0.43, "frozen_stable": 1.0}


def test_constraints_are_met_exactly_when_the_verdict_passes():
    rng = np.random.default_rng(7)
    n_pass = 0
    for _ in range(3000):
        v = _values(rng)
        G = constraint_values(v, LIMITS)
        assert G.shape == (len(CONSTRAINTS),)
        fl = None if math.isnan(v["force_limit"]) else v["force_limit"]
        known = not math.isnan(v["m_s"])
        # judge() called here on the raw numbers, not through codesign.design_verdict
        meets = judge(stable=v["stable"], tv2=v["tv2"], end_of_move=v["end_of_move_error"],
                      peak_force=v["peak_force"], force_limit=fl,
                      p_frequency_hz=v["bandwidth_hz"],
                      m_s=v["m_s"] if known else None,
                      m_s_length=v["m_s_length"] if known else None,
                      frozen_stable=bool(v["frozen_stable"]) if known else None,
                      tv_limit=2.0, reach_tolerance=0.02, min_bandwidth_hz=0.5,
                      ms_limit=2.0).meets
        assert bool(np.all(G <= 0.0)) == meets, v
        n_pass += meets
        if known and v["stable"] and 0.5 <= v["bandwidth_hz"]:  # robust judged alone
            g = dict(zip(CONSTRAINTS, G, strict=True))["robust"]
            assert (g <= 0) == (v["m_s"] <= 2.0), v
    assert 100 < n_pass < 2900  # both sides exercised, the boundaries included


def test_constraint_magnitude_is_the_relative_distance():
    v = {"stable": True, "tv2": 2.5, "end_of_move_error": 0.01, "peak_force": 1000.0,
         "force_limit": 2000.0, "bandwidth_hz": 25.0, "m_s": 2.4, "m_s_length": 0.33,
         "frozen_stable": 1.0}
    G = dict(zip(CONSTRAINTS, constraint_values(v, LIMITS), strict=True))
    assert G["robust"] == pytest.approx(0.2)
    assert G["tv2_limit"] == pytest.approx(0.25)
    assert G["reaches_end"] == pytest.approx(-0.5)
    assert G["force"] == pytest.approx(-0.5)
    assert G["position_loop"] == pytest.approx(-49.0)


# --------------------------------------------------------------------------- batches
#: The drive of configs/paper.yaml (8 kHz, one sample of delay, 1 kHz first-order
#: current loop) with a low-pass, encoder quantisation and seeded noise besides: every
#: table the sampled kernels read.
DRIVE = {"sample_period": 1.25e-4, "anti_windup": True, "drive": {
    "delay_samples": 1, "current_loop_bandwidth_hz": 1000.0, "current_loop_order": 1,
    "lowpass": {"freq_hz": 2000.0, "damping": 0.7}, "encoder_resolution_m": 1e-7,
    "noise_std_m": 2e-7, "noise_seed": 4}}


def _smoke(drive: bool):
    from cddopt.study.schema import load_study

    study = load_study("configs/codesign-smoke.yaml")
    if not drive:
        return study
    ctl = study.controller.model_validate({**study.controller.model_dump(), **DRIVE})
    return study.model_copy(update={"controller": ctl})


@pytest.fixture(scope="module", params=["continuous", "drive"])
def sims(request):
    from cddopt.study.physics import build_simulator, fit_radius

    study = _smoke(request.param == "drive")
    lpvs = {r: fit_radius(study, r) for r in (0.010, 0.014, 0.020)}  # 0.020 m: 50 µs step
    return study, lpvs, {r: build_simulator(study, m, "lpv", "pulses", None)
                         for r, m in lpvs.items()}


def test_batch_equals_single_runs_bit_for_bit_across_radii_gains_and_forces(sims):
    from cddopt._kernels_designs import DESIGN_KERNELS, SAMPLED_DESIGN_KERNELS
    from cddopt._kernels_unrolled import KERNELS
    from cddopt.study.physics import build_simulator

    assert set(DESIGN_KERNELS) == set(SAMPLED_DESIGN_KERNELS) == set(KERNELS)
    study, lpvs, by_r = sims
    assert all(s.unrolled_kernel is not None for s in by_r.values())  # batched, not alone
    rng = np.random.default_rng(11)
    radii = [0.010, 0.014, 0.020] * 4
    forces = [2000.0, 1200.0, None, 2000.0] * 3
    gains = []
    for _ in radii:
        kp = 4e5 * math.exp(rng.uniform(-1.5, 1.0))
        gains.append(np.array([kp, kp * rng.uniform(-0.5, 0.5), 12 * kp, 0.0,
                               2 * math.sqrt(28 * kp) * rng.uniform(0.3, 1.2), 0.0]))
    gains[5] = np.array([-1e5, 0, 0, 0, 0, 0])  # unstable: refused before the kernel
    batch = simulate_designs([by_r[r] for r in radii], gains, forces)
    for r, g, f, res in zip(radii, gains, forces, batch, strict=True):
        s = study.model_copy(update={"controller": study.controller.model_copy(
            update={"force_limit": f})})
        single = build_simulator(s, lpvs[r], "lpv", "pulses", None).run(g)
        assert single.stable == res.stable and single.force_limit == res.force_limit
        for k in ("x_m", "x_c", "x_g", "encoder", "F_m", "z_i"):
            assert np.array_equal(getattr(single, k), getattr(res, k)), (r, f, k)
    assert not batch[5].stable and sum(res.stable for res in batch) >= 8


# --------------------------------------------------------------------------- the driver
def _zdt1(X):
    n = X.shape[1]
    f1 = X[:, 0]
    g = 1 + 9 * X[:, 1:].sum(axis=1) / (n - 1)
    return np.c_[f1, g * (1 - np.sqrt(f1 / g))], -np.ones((len(X), 1)), [None] * len(X)


def _driver(gens, checkpoint=None, stop_after=None, seed=3):
    from cddopt.study.codesign_run import initial_population, nsga2

    xl, xu = np.zeros(6), np.ones(6)
    X0 = initial_population(xl, xu, np.empty((0, 6)), 40, seed)
    return nsga2(_zdt1, xl, xu, 2, 1, 40, gens, seed, X0, checkpoint, "zdt1",
                 np.array([1.1, 1.1]), stop_after=stop_after)


def test_zdt1_front_within_stated_distance_of_the_analytic_one():
    front = _driver(80)
    # analytic front f2 = 1 - sqrt(f1), f1 in [0, 1] (g = 1)
    gap = front.F[:, 1] - (1 - np.sqrt(front.F[:, 0]))
    assert len(front.F) >= 30
    assert np.max(gap) < 0.02 and np.min(gap) > -1e-12   # nothing beyond the true front
    assert front.F[:, 0].min() < 0.02 and front.F[:, 0].max() > 0.95  # the whole front
    # dominated area of the true front inside the box [0, 1.1]², over its area:
    # ∫₀¹ (1.1 − (1 − √f1)) df1 + 0.1 × 1.1 = 0.1 + 2/3 + 0.11
    hv_true = (0.1 + 2 / 3 + 0.11) / 1.21
    assert 0.98 * hv_true < front.history[-1]["hypervolume"] <= hv_true


def test_resume_from_a_checkpoint_gives_the_same_front(tmp_path):
    full = _driver(12, seed=5)
    ck = tmp_path / "z.ckpt"
    part = _driver(12, ck, stop_after=5, seed=5)
    assert len(part.history) == 5
    resumed = _driver(12, ck, seed=5)
    assert resumed.resumed_from == 5 and len(resumed.history) == 12
    assert np.array_equal(full.X, resumed.X) and np.array_equal(full.F, resumed.F)
    assert [h["hypervolume"] for h in full.history] == \
        [h["hypervolume"] for h in resumed.history]


def test_m_s_of_the_constraint_is_the_verdicts(sims):
    """The robust constraint's M_S (SensitivityPeaks on the verdict's frozen grid) is
    the M_S the study's verdict computes (design_margins), at every length."""
    from cddopt.study.codesign_run import _sensitivity
    from cddopt.study.design import design_margins
    from cddopt.study.physics import drive_options

    study, _, by_r = sims
    sim = by_r[0.014]
    peaks = _sensitivity(study, sim)
    assert peaks.lengths.size == study.verdict.frozen_lengths
    for g in (np.array([2.2e5, 0.0, 1.5e6, 0.0, 9e3, 0.0]),
              np.array([6e5, -2e5, 6e6, 1e6, 2e4, -5e3])):
        worst, per = design_margins(sim, g, drive_options(study), peaks.lengths)
        mine = peaks.m_s(g)
        assert np.isfinite(mine).all() and worst["frozen_stable"]
        np.testing.assert_allclose(mine, per["m_s"], rtol=1e-12)
