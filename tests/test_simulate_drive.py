"""The sampled loop through the drive (delay, filters, current loop, encoder) in the
time-domain solvers, against a python-control discrete-time interconnection.

The yardstick is built from python-control alone: the plant (beam + frame/carriage at
a frozen length, from the command to the encoder and the gripper) in series with the
current loop's lag, made discrete by control.sample_system (ZOH: the command is held
between samples), a one-sample delay z⁻¹, the drive's filter chain (its Tustin
realisation, :func:`cddopt.drive.filter_chain_ss`) and the sampled 2-DOF PID written
as a discrete state-space system, closed by control.interconnect and run by
control.forced_response on a step.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

control = pytest.importorskip("control")

from cddopt.closed_loop import ClosedLoopModel  # noqa: E402
from cddopt.controllers import ControllerOptions  # noqa: E402
from cddopt.drive import Drive, LowPass, Notch, filter_chain_ss  # noqa: E402
from cddopt.fixed_step import FastSimulator  # noqa: E402
from cddopt.reference_sim import ReferenceSimulator  # noqa: E402
from cddopt.trajectories import step_reference  # noqa: E402

TS = 2e-4             # 5 kHz, near the low end of a drive of this class (a multiple
                      # of the 100 µs output period: the outputs fall on the samples)
LENGTH = 0.43         # m, frozen
STROKE = 0.1          # m
# a softer PID than the nominal design: with this drive (5 kHz, one sample of delay,
# filters, current loop) the nominal gains (7.0e5, 1.9e7, 1.46e4) diverge — in the
# yardstick as in the solvers
GAINS = (3.0e5, 3.0e6, 6.0e3)
DRIVE = Drive(sample_period=TS, delay_samples=1, current_loop_bandwidth_hz=1500.0,
              lowpass=LowPass(freq_hz=1200.0), notches=(Notch(freq_hz=300.0),))


@pytest.fixture(scope="module")
def lpv():
    from cddopt.chain import build_lpv, length_grid, reduced_models

    return build_lpv(reduced_models(0.012, length_grid(5), n_elements=20))


def _lag(drive: Drive):
    """The current loop's lag written from its definition (−3 dB at the bandwidth)."""
    w = 2 * math.pi * drive.current_loop_bandwidth_hz
    if drive.current_loop_order == 1:
        return control.ss(control.tf([w], [1.0, w]))
    return control.ss(control.tf([w * w], [1.0, math.sqrt(2.0) * w, w * w]))


def _plant(lpv, drive: Drive = DRIVE):
    """Command → (encoder, gripper) of the plant at LENGTH with the current loop, ZOH."""
    m = ClosedLoopModel(lpv, None, ControllerOptions())
    Aa = m.augmented([LENGTH])[0]
    keep = np.setdiff1d(np.arange(m.n_states), [m.iz_i, m.iz_d])
    A, B = Aa[np.ix_(keep, keep)], Aa[keep, m.n_states]
    C = np.vstack([m.c_enc[keep], m.c_g[keep]])
    lag = _lag(drive)
    P = control.series(lag, control.ss(A, B.reshape(-1, 1), C, np.zeros((2, 1))))
    return control.sample_system(P, TS, "zoh")


def _pid(b: float, c: float, wd: float):
    """The sampled 2-DOF PID, [r, y] → u: z_i += T_s e, z_d ← a z_d + (1 − a)(c r − y)."""
    kp, ki, kd = GAINS
    a = math.exp(-wd * TS)
    A = np.array([[1.0, 0.0], [0.0, a]])
    B = np.array([[TS, -TS], [(1 - a) * c, -(1 - a)]])
    C = np.array([[ki, -kd * wd]])
    D = np.array([[kp * b + kd * wd * c, -(kp + kd * wd)]])
    return control.ss(A, B, C, D, TS)


def _yardstick(lpv, n: int, b: float = 1.0, c: float = 0.0, drive: Drive = DRIVE):
    wd = 2 * math.pi * 1000.0
    fc = filter_chain_ss(drive, discrete=True)
    filt = control.ss(fc.A, fc.B.reshape(-1, 1), fc.C.reshape(1, -1), [[fc.D]], TS)
    delay = control.ss([[0.0]], [[1.0]], [[1.0]], [[0.0]], TS)
    pid = control.ss(_pid(b, c, wd), inputs=["r", "y"], outputs=["u"], name="pid")
    filt = control.ss(filt, inputs=["u"], outputs=["w"], name="filt")
    delay = control.ss(delay, inputs=["w"], outputs=["v"], name="delay")
    plant = control.ss(_plant(lpv, drive), inputs=["v"], outputs=["y", "xg"], name="plant")
    loop = control.interconnect([pid, filt, delay, plant], inplist=["r"],
                                outlist=["y", "xg"])
    t = np.arange(n) * TS
    res = control.forced_response(loop, T=t, U=np.full(n, STROKE))
    return t, res.outputs[0], res.outputs[1]


#: current loops (bandwidth Hz, order) the fast solver is checked with at its 100 µs
#: step: the shipped 1 kHz first-order one, a faster one (its pole, 9.4e3 rad/s, above
#: the 0.65/h = 6.5e3 rad/s an RK4 of the current loop could follow: the kernels use
#: its exact held-command solution) and second-order ones
CURRENT_LOOPS = [(1000.0, 1), (1500.0, 1), (1000.0, 2), (1500.0, 2)]


@pytest.mark.parametrize("solver,current_loop",
                         [("fast", cl) for cl in CURRENT_LOOPS]
                         + [pytest.param("reference", (1500.0, 1), marks=pytest.mark.slow)],
                         ids=[f"fast-{f:g}Hz-o{o}" for f, o in CURRENT_LOOPS] + ["reference"])
def test_sampled_loop_with_delay_and_filters_matches_python_control(lpv, solver,
                                                                    current_loop):
    import dataclasses

    T = 0.15
    n = int(round(T / TS)) + 1
    drive = dataclasses.replace(DRIVE, current_loop_bandwidth_hz=current_loop[0],
                                current_loop_order=current_loop[1])
    t, y_ref, xg_ref = _yardstick(lpv, n, drive=drive)
    ctl = ControllerOptions(sample_period=TS, setpoint_weight_d=0.0, drive=drive)
    cls = FastSimulator if solver == "fast" else ReferenceSimulator
    res = cls(lpv, None, step_reference(STROKE), LENGTH, ctl, duration=T).run(GAINS)
    assert res.stable
    k = np.round(t / 1e-4).astype(int)  # the output rows at the sample instants
    np.testing.assert_allclose(res.t[k], t, rtol=0, atol=1e-12)
    err = max(np.max(np.abs(res.encoder[k] - y_ref)), np.max(np.abs(res.x_g[k] - xg_ref)))
    print(f"{solver} {current_loop}: step {res.info.get('max_step')} s, error {err:.3g} m")
    assert err < 1e-4 * STROKE
    # and the drive changes the answer: the same loop without delay and filters
    ideal = FastSimulator(lpv, None, step_reference(STROKE), LENGTH,
                          ControllerOptions(sample_period=TS, setpoint_weight_d=0.0),
                          duration=T).run(GAINS)
    assert np.max(np.abs(ideal.encoder[k] - y_ref)) > 1e-2 * STROKE


def test_encoder_quantisation_and_noise(lpv):
    import dataclasses

    T = 0.1
    base = ControllerOptions(sample_period=TS, setpoint_weight_d=0.0, drive=DRIVE)
    runs = {}
    for name, kw in (("exact", {}), ("quantised", {"encoder_resolution_m": 1e-6}),
                     ("noisy", {"noise_std_m": 1e-6, "noise_seed": 3}),
                     ("noisy again", {"noise_std_m": 1e-6, "noise_seed": 3}),
                     ("other seed", {"noise_std_m": 1e-6, "noise_seed": 4})):
        ctl = dataclasses.replace(base, drive=dataclasses.replace(DRIVE, **kw))
        runs[name] = FastSimulator(lpv, None, step_reference(STROKE), LENGTH, ctl,
                                   duration=T).run(GAINS)
    d_q = np.max(np.abs(runs["quantised"].encoder - runs["exact"].encoder))
    assert 0 < d_q < 1e-4 * STROKE  # a 1 µm encoder: a µm-scale difference, not more
    np.testing.assert_array_equal(runs["noisy"].x_g, runs["noisy again"].x_g)  # seeded
    assert np.max(np.abs(runs["noisy"].x_g - runs["other seed"].x_g)) > 0


def test_drive_options_are_checked():
    from cddopt.errors import ParameterError

    with pytest.raises(ParameterError, match="one sample period"):
        ControllerOptions(sample_period=1e-4, drive=Drive(sample_period=2e-4))
    with pytest.raises(ParameterError, match="current loop only"):
        ControllerOptions(drive=Drive(lowpass=LowPass(500.0)))


def test_a_study_drive_reaches_the_simulator(tmp_path):
    import textwrap

    from cddopt.study import physics
    from cddopt.study.errors import StudyFileError
    from cddopt.study.schema import load_study

    def study(drive: str, ts: str = "2.0e-4"):
        p = tmp_path / "s.yaml"
        p.write_text(textwrap.dedent(f"""\
            name: d
            controller:
              sample_period: {ts}
              drive: {drive}
            """))
        return load_study(p)

    s = study("{current_loop_bandwidth_hz: 1500.0, lowpass: {freq_hz: 1200.0}, "
              "notches: [{freq_hz: 300.0}]}")
    opts = physics.controller_options(s, "lti", 0.012)
    assert opts.drive == DRIVE
    with pytest.raises(StudyFileError, match="controller.drive.lowpass.freq_hz.*Nyquist"):
        study("{lowpass: {freq_hz: 3000.0}}")
    with pytest.raises(StudyFileError, match="sample_period"):
        study("{lowpass: {freq_hz: 300.0}}", ts="null")


@pytest.mark.parametrize("drive", [None, DRIVE, Drive(sample_period=TS, delay_samples=2,
                                                      current_loop_bandwidth_hz=1500.0,
                                                      current_loop_order=2)],
                         ids=["sampled", "drive, current loop 1", "drive, current loop 2"])
def test_sampled_unrolled_kernels_are_the_generic_bit_for_bit(lpv, drive):
    from cddopt.trajectories import default_varying_case

    r, l = default_varying_case(0.4)
    ctl = ControllerOptions(sample_period=TS, force_limit=2000.0, drive=drive)
    auto = FastSimulator(lpv, None, r, l, ctl, duration=0.4)
    gen = FastSimulator(lpv, None, r, l, ctl, duration=0.4, kernel="generic")
    order = None if drive is None else drive.current_loop_order
    assert auto.kernel == {None: "unrolled:lpv_2modes", 1: "unrolled:lpv_2modes_cl1",
                           2: "unrolled:lpv_2modes_cl2"}[order]
    a, g = auto.run(GAINS), gen.run(GAINS)
    for sig in ("x_m", "x_c", "x_g", "encoder", "F_m", "z_i"):
        np.testing.assert_array_equal(getattr(a, sig), getattr(g, sig), sig)


@pytest.mark.parametrize("order,bw", [(1, 1000.0), (2, 1500.0), (2, 20.0)])
def test_the_current_loop_propagator_is_the_matrix_exponential(order, bw):
    """Φ = e^{At}, Γ = ∫₀ᵗ e^{Aτ} dτ B against scipy's expm of the augmented matrix
    [[A, B], [0, 0]] (a lag of the drive; and an A with real distinct eigenvalues)."""
    from scipy.linalg import expm

    from cddopt._kernels import cl_propagator
    from cddopt.drive import current_loop_ss

    A, B = (current_loop_ss(Drive(current_loop_bandwidth_hz=bw, current_loop_order=order))
            [:2] if bw != 20.0 else (np.array([[-300.0, 40.0], [10.0, -900.0]]),
                                     np.array([2.0, -5.0])))
    m = A.shape[0]
    a = np.zeros((2, 2))
    a[:m, :m] = A
    b = np.zeros(2)
    b[:m] = B
    for t in (5e-5, 1e-4, 1.25e-4):
        M = np.zeros((m + 1, m + 1))
        M[:m, :m], M[:m, m] = A, B
        E = expm(M * t)
        got = np.array(cl_propagator(m, a[0, 0], a[0, 1], a[1, 0], a[1, 1], b[0], b[1], t))
        phi = got[:4].reshape(2, 2)[:m, :m]
        np.testing.assert_allclose(phi, E[:m, :m], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(got[4:4 + m], E[:m, m], rtol=1e-11,
                                   atol=1e-13 * np.max(np.abs(E[:m, m])))


def test_a_held_current_loop_is_not_integrated_and_does_not_cap_the_step(lpv):
    """Behind a sampled PID the current loop's pole does not shorten the step (its
    states are exact); behind a continuous PID it does (RK4 integrates it)."""
    from cddopt.fixed_step import DEFAULT_STEP, default_step

    cl = Drive(sample_period=1e-4, current_loop_bandwidth_hz=1500.0)
    held = ClosedLoopModel(lpv, None, ControllerOptions(sample_period=1e-4, drive=cl))
    cont = ClosedLoopModel(lpv, None, ControllerOptions(
        drive=Drive(current_loop_bandwidth_hz=1500.0)))
    assert default_step(held) == min(DEFAULT_STEP, 0.65 / (2 * math.pi * 1000.0))
    assert default_step(cont) == pytest.approx(0.65 / (2 * math.pi * 1500.0), rel=1e-15)


def test_batch_rows_of_a_held_current_loop_are_the_single_runs(lpv):
    """run_batch of a sampled loop with a current loop (no delay line: not the drive's
    own path) gives each row's single run bit for bit (generic kernel)."""
    from cddopt.trajectories import default_varying_case

    r, l = default_varying_case(0.2)
    ctl = ControllerOptions(sample_period=TS, drive=Drive(
        sample_period=TS, delay_samples=0, current_loop_bandwidth_hz=1500.0,
        current_loop_order=2))
    sim = FastSimulator(lpv, None, r, l, ctl, duration=0.2, kernel="generic")
    G = np.array(GAINS) * np.linspace(0.8, 1.2, 8)[:, None]
    for row, res in zip(G, sim.run_batch(G), strict=True):
        one = sim.run(row)
        for sig in ("x_m", "x_c", "x_g", "encoder", "F_m", "z_i"):
            np.testing.assert_array_equal(getattr(res, sig), getattr(one, sig), sig)


@pytest.mark.slow  # ~20 s per case: the reference (DOP853) on a varying length
@pytest.mark.parametrize("bw,order", [(1000.0, 1), (1500.0, 2)])
def test_fast_and_reference_agree_through_the_drive_on_a_varying_length(lpv, bw, order):
    """The exact held-command current loop of the fast kernels against the reference,
    which integrates the current loop as an ODE with the plant: configs/paper.yaml's
    8 kHz and one sample of delay, a low-pass and a scheduled notch, unit pulses while
    l sweeps (measured 1.1e-6 and 2.4e-6 m)."""
    from cddopt.trajectories import default_varying_case

    T = 0.2
    r, l = default_varying_case(T)
    d = Drive(sample_period=1.25e-4, delay_samples=1, current_loop_bandwidth_hz=bw,
              current_loop_order=order, lowpass=LowPass(freq_hz=1200.0),
              notches=(Notch(scheduled=True),))
    c = ControllerOptions(sample_period=1.25e-4, drive=d, force_limit=2000.0)
    ref = ReferenceSimulator(lpv, None, r, l, c, duration=T).run(GAINS)
    fast = FastSimulator(lpv, None, r, l, c, duration=T).run(GAINS)
    assert fast.info["kernel"] == f"unrolled:lpv_2modes_cl{order}"
    assert fast.stable and ref.stable
    stroke = float(np.max(np.abs(ref.r)))
    for sig in ("x_m", "x_c", "x_g", "encoder"):
        assert np.max(np.abs(getattr(fast, sig) - getattr(ref, sig))) < 1e-4 * stroke, sig
