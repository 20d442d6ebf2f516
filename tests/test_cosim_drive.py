"""The co-simulation (solver cosim) through the drive: sampled PID, delay, filters,
encoder and current loop, against the fast solver and a python-control discrete-time
interconnection.

The yardstick is python-control's alone, as in tests/test_simulate_drive.py: the plant
(beam + frame/carriage frozen at one length, command → encoder and gripper) in series
with the current loop's lag, made discrete by control.sample_system (ZOH), a one-sample
delay, the drive's filter chain (its Tustin realisation) and the sampled 2-DOF PID as a
discrete state-space system, closed by control.interconnect.  The co-simulation holds
the F_m of the frame over its macro step H (its coupling error, first order in H); every
other part of the loop is exact at the exchanges, so the error falls with H.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

control = pytest.importorskip("control")

from cddopt.closed_loop import ClosedLoopModel  # noqa: E402
from cddopt.controllers import ControllerOptions  # noqa: E402
from cddopt.drive import Drive, LowPass, Notch, filter_chain_ss  # noqa: E402
from cddopt.errors import ParameterError  # noqa: E402
from cddopt.fixed_step import CosimSimulator, FastSimulator  # noqa: E402
from cddopt.trajectories import step_reference  # noqa: E402

TS = 1.25e-4          # s: the paper study's drive, 8 kHz (configs/paper.yaml)
LENGTH = 0.43         # m, frozen
STROKE = 0.1          # m
DURATION = 0.15       # s
# the paper study's drive (one sample of delay, a 1 kHz first-order current loop) with
# a low-pass and a notch added (below the 4 kHz Nyquist frequency)
DRIVE = Drive(sample_period=TS, delay_samples=1, current_loop_bandwidth_hz=1000.0,
              current_loop_order=1, lowpass=LowPass(freq_hz=1200.0),
              notches=(Notch(freq_hz=300.0),))
# Table II's LTI design of the paper study (README: K_P 7.7e4, K_I 4.1e3, K_D 1.8e3)
GAINS = (7.7e4, 4.1e3, 1.8e3)
WD = 2 * math.pi * 1000.0
HS = (TS, TS / 2, TS / 4)


@pytest.fixture(scope="module")
def lpv():
    from cddopt.chain import build_lpv, length_grid, reduced_models

    return build_lpv(reduced_models(0.012, length_grid(5), n_elements=20))


def _controller(**kw) -> ControllerOptions:
    return ControllerOptions(sample_period=TS, setpoint_weight_d=0.0, drive=DRIVE, **kw)


def _yardstick(lpv, n: int):
    """Encoder and gripper at the samples t_k = k T_s, 0 ≤ k < n (python-control)."""
    m = ClosedLoopModel(lpv, None, ControllerOptions())
    Aa = m.augmented([LENGTH])[0]
    keep = np.setdiff1d(np.arange(m.n_states), [m.iz_i, m.iz_d])
    P = control.ss(Aa[np.ix_(keep, keep)], Aa[keep, m.n_states].reshape(-1, 1),
                   np.vstack([m.c_enc[keep], m.c_g[keep]]), np.zeros((2, 1)))
    w = 2 * math.pi * DRIVE.current_loop_bandwidth_hz
    plant = control.sample_system(control.series(control.ss(control.tf([w], [1.0, w])), P),
                                  TS, "zoh")
    kp, ki, kd = GAINS
    a = math.exp(-WD * TS)
    pid = control.ss([[1.0, 0.0], [0.0, a]], [[TS, -TS], [0.0, -(1 - a)]],
                     [[ki, -kd * WD]], [[kp, -(kp + kd * WD)]], TS)  # b = 1, c = 0
    fc = filter_chain_ss(DRIVE, discrete=True)
    loop = control.interconnect(
        [control.ss(pid, inputs=["r", "y"], outputs=["u"], name="pid"),
         control.ss(control.ss(fc.A, fc.B.reshape(-1, 1), fc.C.reshape(1, -1), [[fc.D]], TS),
                    inputs=["u"], outputs=["w"], name="filt"),
         control.ss(control.ss([[0.0]], [[1.0]], [[1.0]], [[0.0]], TS), inputs=["w"],
                    outputs=["v"], name="delay"),
         control.ss(plant, inputs=["v"], outputs=["y", "xg"], name="plant")],
        inplist=["r"], outlist=["y", "xg"])
    res = control.forced_response(loop, T=np.arange(n) * TS, U=np.full(n, STROKE))
    return res.outputs[0], res.outputs[1]


def _err(a, b, stroke: float = STROKE) -> float:
    """Largest difference of x_m, x_c, x_g and the encoder, per metre of stroke."""
    return max(float(np.max(np.abs(getattr(a, s) - getattr(b, s))))
               for s in ("x_m", "x_c", "x_g", "encoder")) / stroke


def test_cosim_with_the_drive_matches_fast_and_python_control(lpv):
    """Unsaturated step (linear: the yardstick applies).  Measured, per metre of stroke,
    largest of x_m, x_c, x_g, encoder against fast: 3.2e-4, 1.5e-4, 7.3e-5 at H = T_s,
    T_s/2, T_s/4 (on x_c: the frame's held F_m); encoder and gripper against
    python-control at H = T_s/4: 6.9e-5."""
    n = int(round(DURATION / TS)) + 1
    y_ref, xg_ref = _yardstick(lpv, n)
    args = (lpv, None, step_reference(STROKE), LENGTH, _controller())
    kw = {"duration": DURATION, "output_dt": TS}  # an output row at every sample
    fast = FastSimulator(*args, **kw).run(GAINS)
    errs = []
    for h in HS:
        co = CosimSimulator(*args, **kw, macro_step=h).run(GAINS)
        assert co.stable, co.reason
        errs.append(_err(co, fast))
    print(f"cosim - fast per m of stroke at H = T, T/2, T/4: {[f'{e:.2e}' for e in errs]}")
    assert errs[0] / errs[1] > 1.8 and errs[1] / errs[2] > 1.8  # first order in H
    assert errs[2] < 1e-4
    yard = max(np.max(np.abs(co.encoder - y_ref)), np.max(np.abs(co.x_g - xg_ref))) / STROKE
    print(f"cosim at H = T/4 - python-control per m of stroke: {yard:.2e}")
    assert yard < 1e-4
    # the fast solver itself is on the yardstick far below that: the error is cosim's
    fast_yard = np.max(np.abs(fast.encoder - y_ref)) / STROKE
    print(f"fast - python-control per m of stroke: {fast_yard:.2e}")
    assert fast_yard < 1e-5


def test_cosim_with_the_drive_saturated_and_both_couplings(lpv):
    """The paper study's loop (2 kN limit, anti-windup): measured against fast 1.2e-4
    and 5.5e-5 per metre of stroke at H = T_s and T_s/2; Jacobi and Gauss–Seidel give
    the same run (the drive reads x_c only at the exchanges)."""
    args = (lpv, None, step_reference(STROKE), LENGTH, _controller(force_limit=2000.0))
    fast = FastSimulator(*args, duration=DURATION).run(GAINS)
    runs = {c: CosimSimulator(*args, duration=DURATION, macro_step=TS / 2,
                              coupling=c).run(GAINS) for c in ("jacobi", "gauss-seidel")}
    for sig in ("x_m", "x_c", "x_g", "encoder", "F_m", "z_i"):
        np.testing.assert_array_equal(getattr(runs["jacobi"], sig),
                                      getattr(runs["gauss-seidel"], sig), sig)
    co = runs["jacobi"]
    assert co.stable and np.max(np.abs(co.F_m)) == pytest.approx(2000.0)
    assert _err(co, fast) < 1e-4
    coarse = CosimSimulator(*args, duration=DURATION).run(GAINS)  # default H = T_s
    assert coarse.info["macro_step"] == TS
    print(f"saturated: cosim - fast at H = T, T/2: {_err(coarse, fast):.2e}, "
          f"{_err(co, fast):.2e}")
    assert _err(co, fast) < _err(coarse, fast) < 2e-4


def test_cosim_scheduled_notch_noise_and_quantisation_on_a_moving_length(lpv):
    """LPV gains on the default varying case (1 m pulses, l 0.53 → 0.33 m, 2 kN) with a
    scheduled notch, a 1 µm encoder and seeded noise: the same samples (noise, notch
    centres) as fast; measured 2.5e-4 and 5.6e-5 per metre of stroke at H = T_s and
    T_s/4 (on x_m: a saturated 1 m move shifted by the frame's held F_m)."""
    from cddopt.trajectories import default_varying_case

    drive = dataclasses.replace(DRIVE, notches=(Notch(scheduled=True),),
                                encoder_resolution_m=1e-6, noise_std_m=1e-6, noise_seed=5)
    ctl = ControllerOptions(kind="lpv", sample_period=TS, setpoint_weight_d=0.0,
                            force_limit=2000.0, drive=drive)
    r, l = default_varying_case(0.3)
    gains = (8.0e4, -1.0e4, 4.0e3, 0.0, 1.8e3, 0.0)
    fast = FastSimulator(lpv, None, r, l, ctl, duration=0.3).run(gains)
    stroke = float(np.ptp(fast.r))
    errs = [_err(CosimSimulator(lpv, None, r, l, ctl, duration=0.3, macro_step=h).run(gains),
                 fast, stroke) for h in (TS, TS / 4)]
    print(f"scheduled notch, noise: cosim - fast at H = T, T/4: {errs}")
    assert fast.stable and errs[1] < errs[0] / 3 and errs[1] < 1e-4


def test_cosim_continuous_pid_with_a_current_loop(lpv):
    """A continuous PID with the drive's current loop: the current loop runs in
    subsystem 1, the frame gets its output held; first order in H against fast."""
    ctl = ControllerOptions(setpoint_weight_d=0.0, force_limit=2000.0,
                            drive=Drive(current_loop_bandwidth_hz=1000.0))
    args = (lpv, None, step_reference(STROKE), LENGTH, ctl)
    fast = FastSimulator(*args, duration=DURATION).run(GAINS)
    errs = [_err(CosimSimulator(*args, duration=DURATION, macro_step=h).run(GAINS), fast)
            for h in (1e-4, 2.5e-5)]
    assert errs[0] / errs[1] > 3.5 and errs[1] < 1e-4


def test_a_macro_step_that_does_not_divide_the_sample_period_is_refused(lpv):
    args = (lpv, None, step_reference(STROKE), LENGTH, _controller())
    for h in (1e-4, 2 * TS, 1e-3):
        with pytest.raises(ParameterError, match=r"macro_step \(--macro-step\) H = .* does "
                           r"not divide .* T_s = 0\.000125 s.*H = T_s/k.*0\.000125, "
                           r"6\.25e-05, 4\.16667e-05"):
            CosimSimulator(*args, duration=0.01, macro_step=h)
    assert CosimSimulator(*args, duration=0.01, macro_step=TS / 3).macro_step == TS / 3
    assert CosimSimulator(*args, duration=0.01).macro_step == TS  # the default


def test_a_study_with_the_drive_runs_on_cosim(lpv, tmp_path):
    """The shipped paper study (its drive) on solver cosim loads and builds the
    co-simulation at its sample period (no refusal at solver.method any more)."""
    from cddopt.study import physics
    from cddopt.study.schema import load_study

    p = tmp_path / "s.yaml"
    p.write_text("name: c\nextends: paper\nsolver: {method: cosim}\n")
    study = load_study(p)
    sim = physics.build_simulator(study, lpv, "lti", "step", 0.43)
    assert isinstance(sim, CosimSimulator) and sim.macro_step == study.controller.sample_period
    assert sim.controller.drive.delay_samples == 1 and sim.run(GAINS).stable


def test_cosim_sampled_kernel_arguments_match_its_signature(lpv):
    import inspect

    from cddopt import _kernels as K

    sim = CosimSimulator(lpv, None, step_reference(STROKE), LENGTH, _controller(),
                         duration=0.01)
    g6, out = np.arange(6.0), np.zeros((3, 6))
    args = sim.kernel_args.cosim_sampled(g6, 3, out)
    names = list(inspect.signature(K.cosim_sampled_kernel.py_func).parameters)
    assert len(args) == len(names)
    where = dict(zip(names, args, strict=True))
    assert where["gains"] is g6 and where["out"] is out and where["nsub"] == 3
    assert where["cl_on"] is True and where["drive_on"] is True and where["ts"] == TS
    m = sim.model
    assert where["n1"] == m.n_beam + 2 + m.i_cl.size  # beam, PID, current loop


def test_cosim_with_the_drive_and_feedforward(lpv):
    """A point-to-point move with the force feedforward m̂ a_r + c_v v_r, sampled with the
    PID as in the fast solver: the feedforward changes the run, and cosim stays with
    fast (first order in H)."""
    from cddopt.model import BeamParameters
    from cddopt.trajectories import point_to_point

    ref = point_to_point([STROKE], dwell=0.05)
    runs = {}
    for ffm in (None, BeamParameters().moving_mass(0.012)):
        ctl = _controller(force_limit=2000.0, feedforward_mass=ffm,
                          feedforward_viscous=50.0 if ffm else 0.0)
        args = (lpv, None, ref, LENGTH, ctl)
        fast = FastSimulator(*args, duration=0.2).run(GAINS)
        errs = [_err(CosimSimulator(*args, duration=0.2, macro_step=h).run(GAINS), fast)
                for h in (TS, TS / 4)]
        assert errs[1] < errs[0] / 3 and errs[1] < 1e-4, (ffm, errs)
        runs[ffm is not None] = fast
    assert np.max(np.abs(runs[True].F_m - runs[False].F_m)) > 100.0  # N: it acts


def test_without_the_frame_reaction_cosim_is_the_fast_solver(lpv):
    """A frame the motor force does not act on (force influence 0): the exchange of F_m
    then changes nothing, and the co-simulation through the whole drive (filters, delay,
    current loop in closed form, saturation) is the fast solver on the same grid, to
    round-off (measured: bit for bit): the drive, the beam and their F_m are the fast
    solver's."""
    from cddopt.model import FrameCarriage
    from cddopt.multibody import MultibodyModel, frame_carriage_model

    f = frame_carriage_model(FrameCarriage())
    still = MultibodyModel.from_matrices(f.M, f.K, f.C, [0.0, 0.0], f.output, f.dof_names)
    args = (lpv, still, step_reference(STROKE), LENGTH, _controller(force_limit=2000.0))
    fast = FastSimulator(*args, duration=DURATION).run(GAINS)
    co = CosimSimulator(*args, duration=DURATION).run(GAINS)
    assert co.stable and np.max(np.abs(co.x_c)) == 0.0
    assert _err(co, fast) < 1e-10
    np.testing.assert_allclose(co.F_m, fast.F_m, rtol=0, atol=1e-6)
