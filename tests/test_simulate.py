"""Closed-loop simulation: fast vs reference for the catalogue radii, python-control
frozen loop, cosim convergence, instability detection, trajectories and metrics."""

from __future__ import annotations

import functools
import math

import control
import numpy as np
import pytest

from cddopt.chain import build_lpv, length_grid, reduced_models
from cddopt.controllers import ControllerOptions
from cddopt.errors import ParameterError
from cddopt.metrics import overshoot, settling_time, total_variation
from cddopt.model import CATALOGUE_RADII_M, FrameCarriage
from cddopt.simulate import (
    ClosedLoopModel,
    CosimSimulator,
    FastSimulator,
    ReferenceSimulator,
    make_simulator,
    simulate_closed_loop,
)
from cddopt.trajectories import (
    constant_length,
    default_pulses,
    default_varying_case,
    pulse_train,
    step_reference,
    table_length,
    table_reference,
    varying_length,
)

GAINS = np.array([1.0e5, 6.0e5, 2.3e3])  # K_P N/m, K_I N/(m s), K_D N s/m
SIGNALS = ("x_m", "x_c", "x_g", "encoder")


@functools.cache
def lpv_model(radius: float):
    return build_lpv(reduced_models(radius, length_grid(20)))


def _compare(fast, ref, amplitude=1.0):
    err = {k: float(np.max(np.abs(getattr(fast, k) - getattr(ref, k)))) / amplitude
           for k in SIGNALS}
    mf, mr = fast.metrics(), ref.metrics()
    tv = {"tv1": abs(mf.tv1 / mr.tv1 - 1), "tv2": abs(mf.tv2 / mr.tv2 - 1)}
    return err, tv


# --------------------------------------------------------------------------- fast vs reference
@pytest.mark.parametrize("radius", CATALOGUE_RADII_M, ids=lambda r: f"r{r * 1e3:g}mm")
@pytest.mark.parametrize("length", [0.33, 0.53], ids=["l033", "l053"])
def test_fast_matches_reference_on_a_step(radius, length):
    lpv = lpv_model(radius)
    kw = dict(reference=step_reference(), length=constant_length(length), duration=0.3)
    fast = FastSimulator(lpv, **kw).run(GAINS)
    ref = ReferenceSimulator(lpv, **kw).run(GAINS)
    err, tv = _compare(fast, ref)
    print(f"r={radius} l={length}: max err {max(err.values()):.2e}, TV {tv}")
    assert fast.stable and ref.stable
    assert max(err.values()) < 1e-4, err
    assert max(tv.values()) < 1e-3, tv
    assert np.max(np.abs(fast.F_m - ref.F_m)) < 1e-3 * np.max(np.abs(ref.F_m))


def _varying_case(radius, duration):
    lpv = lpv_model(radius)
    r, l = default_varying_case(duration)
    kw = dict(reference=r, length=l, duration=duration)
    return FastSimulator(lpv, **kw).run(GAINS), ReferenceSimulator(lpv, **kw).run(GAINS)


def test_fast_matches_reference_on_varying_pulses_nominal():
    fast, ref = _varying_case(0.012, 0.4)
    err, tv = _compare(fast, ref)
    print(f"varying r=0.012: max err {max(err.values()):.2e}, TV {tv}")
    assert max(err.values()) < 1e-4, err
    assert max(tv.values()) < 1e-3, tv


@pytest.mark.slow
@pytest.mark.parametrize("radius", CATALOGUE_RADII_M, ids=lambda r: f"r{r * 1e3:g}mm")
def test_fast_matches_reference_on_the_default_varying_case(radius):
    fast, ref = _varying_case(radius, 2.0)
    err, tv = _compare(fast, ref)
    print(f"default varying case r={radius}: max err {max(err.values()):.2e}, TV {tv}")
    assert max(err.values()) < 1e-4, err
    assert max(tv.values()) < 1e-3, tv


# --------------------------------------------------------------------------- python-control
def test_reduced_plant_matches_independent_python_control_loop():
    """Frozen loop built from scratch with python-control interconnect + step_response."""
    cb = reduced_models(0.012, [0.43])[0]
    kp, ki, kd = GAINS
    wd = 2 * math.pi * 1000.0
    beam = control.ss(cb.A, cb.B, cb.C_disp, np.zeros((2, 1)), inputs="F",
                      outputs=["xg", "xm"], name="beam")
    f = FrameCarriage()
    M = np.diag([f.frame_mass, f.carriage_mass])
    K = np.array([[f.frame_stiffness + f.carriage_stiffness, -f.carriage_stiffness],
                  [-f.carriage_stiffness, f.carriage_stiffness]])
    C = np.array([[f.frame_damping + f.carriage_damping, -f.carriage_damping],
                  [-f.carriage_damping, f.carriage_damping]])
    Mi = np.linalg.inv(M)
    Af = np.block([[np.zeros((2, 2)), np.eye(2)], [-Mi @ K, -Mi @ C]])
    Bf = np.concatenate([np.zeros(2), Mi @ np.array([0.0, -1.0])]).reshape(4, 1)
    frame = control.ss(Af, Bf, [[0, 1, 0, 0]], [[0]], inputs="F", outputs="xc", name="frame")
    s = control.tf("s")
    pid = control.tf2ss(kp + ki / s + kd * s / (1 + s / wd))
    pid = control.ss(pid.A, pid.B, pid.C, pid.D, inputs="e", outputs="F", name="pid")
    err = control.summing_junction(["r", "-xm", "xc"], "e", name="err")
    loop = control.interconnect([beam, frame, pid, err], inplist="r",
                                outlist=["xg", "xm", "xc"])
    sim = FastSimulator(cb, reference=step_reference(), length=constant_length(0.43),
                        duration=0.3)
    res = sim.run(GAINS)
    resp = control.step_response(loop, timepts=res.t)
    y = np.asarray(resp.outputs)
    assert np.max(np.abs(res.x_g - y[0])) < 1e-4
    assert np.max(np.abs(res.encoder - (y[1] - y[2]))) < 1e-4
    # the same loop through the top-level function and the reference solver
    ref = simulate_closed_loop(cb, GAINS, step_reference(), 0.43, duration=0.3,
                               solver="reference")
    assert np.max(np.abs(ref.x_g - y[0])) < 1e-6


def test_frozen_loop_metrics_and_tv_bound():
    lpv = lpv_model(0.012)
    sim = FastSimulator(lpv, reference=step_reference(), length=0.43, duration=2.0)
    res = sim.run(GAINS)
    fm = sim.frozen_metrics(GAINS)
    assert fm.stable and fm.m_t >= 1.0 and fm.m_s >= 0.0
    check = fm.tv_bound_check(res.metrics().tv1)
    print(check)
    assert check["lower_ok"] and check["upper_ok"]
    # poles against python-control's own feedback of the same loop
    m = sim.model
    P = control.ss(*m.plant_to_encoder(0.43))
    s = control.tf("s")
    Cs = GAINS[0] + GAINS[1] / s + GAINS[2] * s / (1 + s / m.controller.derivative_omega)
    T = control.feedback(control.series(control.tf2ss(Cs), P), 1)
    assert np.sort_complex(np.round(T.poles(), 3)) == pytest.approx(
        np.sort_complex(np.round(fm.poles, 3)), rel=1e-6)
    assert sim.length.kind == "constant"
    assert FastSimulator(lpv, duration=0.2).frozen_metrics(GAINS) is None


# --------------------------------------------------------------------------- cosim
def test_cosim_converges_to_the_monolithic_reference():
    lpv = lpv_model(0.012)
    r, l = step_reference(), constant_length(0.43)
    ref = ReferenceSimulator(lpv, reference=r, length=l, duration=0.2).run(GAINS)
    steps = [1e-3, 5e-4, 2.5e-4, 1.25e-4]
    for coupling in ("jacobi", "gauss-seidel"):
        errs = []
        for H in steps:
            res = CosimSimulator(lpv, reference=r, length=l, duration=0.2, macro_step=H,
                                 coupling=coupling).run(GAINS)
            errs.append(max(float(np.max(np.abs(getattr(res, k) - getattr(ref, k))))
                            for k in SIGNALS))
        orders = [math.log2(errs[i] / errs[i + 1]) for i in range(len(errs) - 1)]
        print(f"cosim {coupling}: H {steps} -> error {[f'{e:.3e}' for e in errs]}, "
              f"order {[f'{o:.2f}' for o in orders]}")
        assert errs[-1] < errs[0]
        assert 0.6 < np.mean(orders) < 1.6


# --------------------------------------------------------------------------- stability
def test_unstable_gains_are_flagged_not_nan():
    lpv = lpv_model(0.012)
    sim = FastSimulator(lpv, reference=step_reference(), length=0.43, duration=0.5)
    res = sim.run([-1e5, 6e5, 2.3e3])
    assert not res.stable and res.reason
    for k in SIGNALS + ("F_m",):
        assert np.all(np.isfinite(getattr(res, k)))
    m = res.metrics()
    assert math.isfinite(m.tv1) and math.isfinite(m.rms_gripper_error)
    ref = ReferenceSimulator(lpv, reference=step_reference(), length=0.43,
                             duration=0.5).run([-1e5, 6e5, 2.3e3])
    assert not ref.stable and np.all(np.isfinite(ref.x_g))


def test_large_steps_are_substepped():
    lpv = lpv_model(0.012)
    kw = dict(reference=step_reference(), length=0.43, duration=0.1, output_dt=1e-3)
    res = FastSimulator(lpv, max_step=1e-3, **kw).run(GAINS)  # rho*h ~ 6 > 2.5
    assert res.info["substeps"] > 1 and res.stable
    ref = ReferenceSimulator(lpv, **kw).run(GAINS)
    assert np.max(np.abs(res.encoder - ref.encoder)) < 1e-2


def test_simulator_is_reusable_and_deterministic():
    lpv = lpv_model(0.012)
    sim = FastSimulator(lpv, duration=0.2)
    a = sim.run(GAINS)
    sim.run(2 * GAINS)
    b = sim.run(GAINS)
    assert np.array_equal(a.x_g, b.x_g)
    assert a.t.shape == a.r.shape == a.x_g.shape == (2001,)
    assert np.array_equal(a.gripper_error, a.r - a.x_g)
    lpv6 = FastSimulator(lpv, duration=0.2, controller=ControllerOptions("lpv"))
    c = lpv6.run([GAINS[0], 0.0, GAINS[1], 0.0, GAINS[2], 0.0])
    assert np.array_equal(a.x_g, c.x_g)


# --------------------------------------------------------------------------- inputs
def test_lengths_outside_the_fitted_range_are_rejected():
    lpv = lpv_model(0.012)
    with pytest.raises(ParameterError, match=r"0\.6.*\[0\.33, 0\.53\]"):
        FastSimulator(lpv, length=table_length([0, 1], [0.53, 0.6]), duration=1.0)
    with pytest.raises(ParameterError, match="outside"):
        ReferenceSimulator(lpv, length=0.2, duration=1.0)
    cb = reduced_models(0.012, [0.43])[0]
    with pytest.raises(ParameterError, match="own length"):
        FastSimulator(cb, length=varying_length(1.0), duration=1.0)
    with pytest.raises(ParameterError, match="multiple"):
        FastSimulator(lpv, duration=0.10005)


def test_trajectories():
    p = pulse_train(2.0, 0.1, 0.3, 2, 0.05)
    assert p([0.0, 0.05, 0.079, 0.08, 0.16, 0.2]).tolist() == [0, 2, 2, 0, 2, 0]
    assert p(0.08, "left") == 2.0
    assert p.total_variation(1.0) == pytest.approx(8.0)
    assert step_reference().total_variation(1.0) == 1.0
    r, l = default_varying_case(2.0)
    assert r.jumps.tolist() == pytest.approx(np.arange(10) * 0.2)
    assert l([0, 1, 2]).tolist() == pytest.approx([0.53, 0.33, 0.53])
    t = table_reference([0, 1, 1, 2], [0, 1, 3, 3])
    assert t.jumps.tolist() == [1.0] and t(0.5) == 0.5
    with pytest.raises(ParameterError):
        table_length([0, 1, 1], [0.4, 0.4, 0.5])
    with pytest.raises(ParameterError):
        pulse_train(duty=1.5)
    assert default_pulses(1.0).params["period"] == pytest.approx(0.2)


def test_pulses_are_not_skipped_by_the_grid():
    """Every edge of a pulse train is a grid node, also off the output grid."""
    lpv = lpv_model(0.012)
    r = pulse_train(1.0, 0.03, 0.5, 3, 0.00513)
    kw = dict(reference=r, length=0.4, duration=0.1)
    fast = FastSimulator(lpv, **kw).run(GAINS)
    ref = ReferenceSimulator(lpv, **kw).run(GAINS)
    err, _ = _compare(fast, ref)
    assert max(err.values()) < 1e-4


def test_metrics_definitions():
    t = np.linspace(0, 1, 11)
    y = np.array([0, 0.5, 1.2, 1.05, 0.99, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    assert total_variation(y) == pytest.approx(1.2 + 0.15 + 0.06 + 0.01)
    assert total_variation(2 * y, 2.0) == pytest.approx(total_variation(y))
    assert overshoot(t, y, 1.0, 1.0) == pytest.approx(0.2)
    assert settling_time(t, y, 1.0, 1.0) == pytest.approx(0.4)
    assert settling_time(t, np.zeros(11), 1.0, 1.0) == math.inf


def test_model_dimensions():
    m = ClosedLoopModel(lpv_model(0.012))
    assert m.n_states == 18 and m.n_beam == 12
    A_cl, B_r = m.closed_loop(0.43, GAINS)
    assert A_cl.shape == (18, 18) and B_r.shape == (18,)
    assert m.loop_states().size == 12


def test_scheduled_gains_on_a_varying_length_match_the_reference():
    lpv = lpv_model(0.012)
    r, l = default_varying_case(0.2)
    opts = ControllerOptions("lpv")
    g6 = [2.0e5, -2.0e5, 9.0e5, -6.0e5, 3.5e3, -2.5e3]  # K = K0 + l K1, l in m
    kw = dict(reference=r, length=l, controller=opts, duration=0.2)
    fast = FastSimulator(lpv, **kw).run(g6)
    ref = ReferenceSimulator(lpv, **kw).run(g6)
    err, tv = _compare(fast, ref)
    assert fast.stable and max(err.values()) < 1e-4 and max(tv.values()) < 1e-3
    top = simulate_closed_loop(lpv, g6, r, l, controller=opts, duration=0.2)
    assert np.array_equal(top.x_g, fast.x_g) and top.info["wall_s"] > 0


def test_run_batch_equals_run_row_by_row():
    lpv = lpv_model(0.012)
    G = np.array([GAINS * f for f in np.linspace(0.5, 1.5, 9)] + [[-1e5, 6e5, 2.3e3]])
    # the batch kernel (generic pattern); the unrolled kernel runs the rows one by one
    for kernel, batched in (("generic", 10), ("auto", None)):
        sim = FastSimulator(lpv, duration=0.2, kernel=kernel)
        batch = sim.run_batch(G)
        assert len(batch) == 10 and batch[0].info.get("batch") == batched
        for row, res in zip(G, batch, strict=True):
            one = sim.run(row)
            assert res.stable == one.stable and res.reason == one.reason
            assert np.array_equal(res.x_g, one.x_g) and np.array_equal(res.F_m, one.F_m)
        assert [r.stable for r in sim.run_batch(G[:2])] == [True, True]


# --------------------------------------------------------------------------- 2-DOF PID
G6_AT_04 = [0.5e5, 1.5e5, 7.0e5, -2.0e5, 1.9e3, 1.0e3]  # LPV gains; at l = 0.4 m: 1.1e5,
#                                                         6.2e5, 2.3e3 (K = K0 + l K1)
STROKE = 0.1  # m, step height of the 2-DOF checks


def _frozen_plant(model: ClosedLoopModel, length: float):
    """F_m → [encoder, gripper] of the plant frozen at ``length`` (python-control)."""
    Ab, Bb = model.beam_matrices([length])
    nb, nf = model.n_beam, model.A_f.shape[0]
    A = np.block([[Ab[0], np.zeros((nb, nf))], [np.zeros((nf, nb)), model.A_f]])
    B = np.concatenate([Bb[0], model.B_f]).reshape(-1, 1)
    C = np.vstack([np.concatenate([model.c_m[:nb], -model.C_f]),
                   np.concatenate([model.c_g[:nb], np.zeros(nf)])])
    return control.ss(A, B, C, np.zeros((2, 1)), inputs="F", outputs=["y", "xg"],
                      name="plant")


def _interconnected_2dof(model, length, gains):
    """The 2-DOF loop closed by python-control: plant + pid2dof_state_space, r → y, x_g, F."""
    from cddopt.controllers import expand_gains, gains_at_length, pid2dof_state_space

    opts = model.controller
    kp, ki, kd = gains_at_length(expand_gains(gains, opts.kind), length)
    Ac, Bc, Cc, Dc = pid2dof_state_space(kp, ki, kd, opts.derivative_omega,
                                         opts.setpoint_weight_p, opts.setpoint_weight_d)
    pid = control.ss(Ac, Bc, Cc, Dc, inputs=["r", "y"], outputs="F", name="pid")
    return control.interconnect([_frozen_plant(model, length), pid], inplist="r",
                                outlist=["y", "xg", "F"])


@pytest.mark.parametrize(("kind", "gains"), [("lti", GAINS), ("lpv", G6_AT_04)],
                         ids=["lti", "lpv"])
def test_2dof_pid_matches_a_python_control_interconnection(kind, gains):
    """b = 0.5, c = 0 at a frozen length, no force limit: every solver against the loop
    closed by python-control (exact discretisation of a step)."""
    lpv = lpv_model(0.012)
    length = 0.4
    opts = ControllerOptions(kind, setpoint_weight_p=0.5, setpoint_weight_d=0.0)
    kw = dict(reference=step_reference(STROKE), length=constant_length(length),
              controller=opts, duration=0.3)
    fast = FastSimulator(lpv, **kw)
    assert fast.kernel.startswith("unrolled")
    runs = {"fast": fast.run(gains),
            "generic": FastSimulator(lpv, kernel="generic", **kw).run(gains),
            "cosim": CosimSimulator(lpv, macro_step=1e-5, **kw).run(gains),
            "reference": ReferenceSimulator(lpv, **kw).run(gains)}
    loop = _interconnected_2dof(ClosedLoopModel(lpv, None, opts), length, gains)
    t = runs["fast"].t
    y = np.asarray(control.forced_response(loop, t, np.full(t.size, STROKE)).outputs)
    # the proportional kick is halved (b = 0.5) and there is no derivative kick (c = 0)
    kp = expand_gains_at(gains, kind, length)[0]
    assert y[2, 0] == pytest.approx(0.5 * kp * STROKE, rel=1e-12)
    for name, res in runs.items():
        assert res.stable, name
        assert np.max(np.abs(res.encoder - y[0])) / STROKE < 1e-4, name
        assert np.max(np.abs(res.x_g - y[1])) / STROKE < 1e-4, name
        if name != "cosim":  # the co-simulation's F_m sees x_c held over H
            assert np.max(np.abs(res.F_m - y[2])) < 1e-4 * np.max(np.abs(y[2])), name
    # the frozen closed loop of the model: same poles for any b, c; B_r carries b, c
    model = ClosedLoopModel(lpv, None, opts)
    A_cl, B_r = model.closed_loop(length, gains)
    A_1, B_1 = ClosedLoopModel(lpv, None, ControllerOptions(kind)).closed_loop(length, gains)
    assert np.array_equal(A_cl, A_1) and not np.allclose(B_r, B_1)
    sys_cl = control.ss(A_cl, B_r.reshape(-1, 1), model.c_enc.reshape(1, -1), [[0.0]])
    y_cl = np.asarray(control.forced_response(sys_cl, t, np.full(t.size, STROKE)).outputs)
    assert np.max(np.abs(y_cl - y[0])) / STROKE < 1e-9


def expand_gains_at(gains, kind, length):
    from cddopt.controllers import expand_gains, gains_at_length

    return gains_at_length(expand_gains(gains, kind), length)


def _windup_bound(res) -> np.ndarray:
    """Largest |z_i| the clamp allows up to each output time: z_i changes only while not
    clamped, i.e. not (|F_m| = F_max and e·F_m > 0), and then by at most |e| per second.
    An output interval counts as unclamped if either end is, with the larger |e|."""
    e = res.r - res.encoder
    fm = res.force_limit
    clamped = (np.abs(res.F_m) >= (1 - 1e-9) * fm) & (e * res.F_m > 0)
    free = ~(clamped[:-1] & clamped[1:])
    inc = np.diff(res.t) * np.maximum(np.abs(e[:-1]), np.abs(e[1:])) * free
    return np.concatenate([[0.0], np.cumsum(inc)])


@pytest.mark.parametrize("solver", ["fast", "cosim", "reference", "fast-sampled",
                                    "cosim-sampled", "reference-sampled"])
def test_anti_windup_bounds_the_integral_and_cuts_the_overshoot(solver):
    """A 0.1 m step with F_max = 200 N (saturated most of the run) and a large K_I."""
    lpv = lpv_model(0.012)
    gains = [1.0e5, 2.0e6, 2.3e3]
    name, _, sampled = solver.partition("-")
    runs = {}
    for aw in (True, False):
        opts = ControllerOptions(force_limit=200.0, anti_windup=aw,
                                 sample_period=1e-4 if sampled else None)
        runs[aw] = make_simulator(name, lpv, None, step_reference(STROKE),
                                  constant_length(0.4), opts, 0.3).run(gains)
    on, off = runs[True], runs[False]
    assert on.stable and off.stable and on.force_limit == 200.0
    assert on.metrics().saturated_fraction > 0.5  # saturated for a long time
    assert np.all(np.abs(on.z_i) <= _windup_bound(on) * (1 + 1e-9))
    # without the clamp the integral winds up far beyond what the clamp allows
    assert np.max(np.abs(off.z_i) - _windup_bound(off)) > 10 * np.max(_windup_bound(on))
    assert on.metrics().overshoot_encoder < off.metrics().overshoot_encoder


def test_saturated_2dof_lpv_run_agrees_across_solvers():
    """Varying length, b = 0.5, c = 0, F_max = 1 kN, clamp on: unrolled = generic and
    batch = run bit for bit; the reference within the stated accuracy of a clamped run."""
    lpv = lpv_model(0.012)
    g6 = [2.0e5, -2.0e5, 9.0e5, -6.0e5, 3.5e3, -2.5e3]
    amp = 0.05
    opts = ControllerOptions("lpv", force_limit=1000.0, setpoint_weight_p=0.5,
                             setpoint_weight_d=0.0)
    kw = dict(reference=pulse_train(amp, 0.1, 0.5, 2),
              length=varying_length(0.2, lpv.length_range), controller=opts, duration=0.2)
    fast, generic = FastSimulator(lpv, **kw), FastSimulator(lpv, kernel="generic", **kw)
    assert fast.kernel.startswith("unrolled")
    a, b = fast.run(g6), generic.run(g6)
    sat = a.metrics().saturated_fraction
    assert 0.2 < sat < 0.8  # the clamp switches on and off
    assert sat == pytest.approx(np.mean(np.abs(a.F_m) >= (1 - 1e-9) * 1000.0))
    for f in (*SIGNALS, "F_m", "z_i"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    rows = np.array([g6]) * np.linspace(0.9, 1.1, 8)[:, None]
    batch = generic.run_batch(rows)
    assert batch[0].info.get("batch") == 8
    for row, res in zip(rows, batch, strict=True):
        one = generic.run(row)
        for f in (*SIGNALS, "F_m", "z_i"):
            assert np.array_equal(getattr(res, f), getattr(one, f)), f
    ref = ReferenceSimulator(lpv, **kw).run(g6)
    err, tv = _compare(a, ref, amp)
    assert max(err.values()) < 2e-4 and max(tv.values()) < 1e-3


def test_no_force_limit_means_no_saturated_fraction():
    res = FastSimulator(lpv_model(0.012), duration=0.05).run(GAINS)
    assert res.force_limit is None and res.metrics().saturated_fraction == 0.0


@pytest.mark.parametrize("solver", ["fast", "reference"])
def test_sampled_2dof_pid_matches_a_discrete_python_control_loop(solver):
    """T_s = 0.5 ms, b = 0.5, c = 0: the plant discretised exactly (ZOH, python-control
    ``sample_system``) closed with the step-invariant controller of the module notes."""
    lpv = lpv_model(0.012)
    length, ts = 0.4, 5e-4
    kp, ki, kd = GAINS
    opts = ControllerOptions(sample_period=ts, setpoint_weight_p=0.5, setpoint_weight_d=0.0)
    res = make_simulator(solver, lpv, None, step_reference(STROKE), constant_length(length),
                         opts, 0.1).run(GAINS)
    model = ClosedLoopModel(lpv, None, opts)
    plant = control.sample_system(_frozen_plant(model, length), ts, method="zoh")
    wd = opts.derivative_omega
    a = math.exp(-wd * ts)
    b, c = 0.5, 0.0
    pid = control.ss([[1.0, 0.0], [0.0, a]], [[ts, -ts], [(1 - a) * c, -(1 - a)]],
                     [[ki, -kd * wd]], [[kp * b + kd * wd * c, -(kp + kd * wd)]], ts,
                     inputs=["r", "y"], outputs="F", name="pid")
    loop = control.interconnect([plant, pid], inplist="r", outlist=["y", "xg", "F"], dt=ts)
    k = np.arange(int(round(0.1 / ts)) + 1)
    y = np.asarray(control.forced_response(loop, k * ts, np.full(k.size, STROKE)).outputs)
    at = np.round(k * ts / res.t[1]).astype(int)  # output grid 0.1 ms: every 5th sample
    assert res.stable
    assert np.max(np.abs(res.encoder[at] - y[0])) / STROKE < 1e-6
    assert np.max(np.abs(res.x_g[at] - y[1])) / STROKE < 1e-6
    # F sees the encoder through K_P + K_D ω_d ≈ 1.5e7 N/m: RK4's 1e-9 m shows as ~0.03 N
    assert np.max(np.abs(res.F_m[at] - y[2])) < 1e-5 * np.max(np.abs(y[2]))


def test_gains_at_length_on_an_array_is_the_scalar_form_elementwise():
    """The reference solver evaluates the LPV gains on the output times' lengths in one
    call; each element must be bit for bit the scalar K_X0 + l K_X1 of the kernels."""
    from cddopt.controllers import expand_gains, gains_at_length

    g6 = expand_gains([1.0e5, 2.0e4, 6.0e5, 1.0e5, 2.3e3, 5.0e2], "lpv")
    lengths = np.linspace(0.33, 0.53, 7)
    arrays = gains_at_length(g6, lengths)
    for q, l in enumerate(lengths):
        scalar = gains_at_length(g6, float(l))
        assert all(isinstance(v, float) for v in scalar)
        assert [a[q] for a in arrays] == list(scalar)
    assert arrays[0][3] == g6[0] + lengths[3] * g6[1]
