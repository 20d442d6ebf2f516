"""``cddopt simulate`` — one closed-loop simulation (thin layer over :mod:`cddopt.simulate`).

JSON output (``--json``): exactly one object with the keys

``inputs``        radius, plant, solver, controller, gains (named), reference, length,
                  duration, output_dt and the solver settings;
``metrics``       tv1, tv2, overshoot_encoder, overshoot_gripper, settling_time_encoder,
                  settling_time_gripper (s; ``null`` if not settled), rms_gripper_error (m),
                  peak_force (N);
``stable``        bool; ``reason`` why not ("" if stable);
``frozen_loop``   for a constant length: gain_margin, phase_margin_deg, crossover_freq_hz,
                  m_s, m_t, order, poles_real, poles_imag (rad/s), stable, and
                  ``tv_bound`` = the check M_T ≤ TV1 ≤ (2n+1) M_T (step reference only);
                  ``null`` for a varying length;
``solver_info``   step, number of steps, sub-steps, …;
``wall_s``        seconds of the simulation itself: the gain-independent preparation and
                  the run, excluding start-up, the model chain (``model_s``) and the
                  one-off numba compilation/cache load (``compile_s``).

``--study FILE.yaml`` takes the model from a study file (loaded and validated by
:func:`cddopt.study.schema.load_study`; a bad file is reported as for ``cddopt run``:
``file:line:col: field: message``, exit 2): ``plant.beam`` and ``plant.frame``, the
chain settings ``model.fem`` / ``model.reduction`` / ``model.grid`` / ``model.fit``
(the LPV model is fitted on the study's grid, lengths are checked against its range and
``--length-sweep`` spans it), ``controller.*`` (ω_d, sampling, force limit),
``solver.method`` and ``solver.step``, and ``nominal_radius`` as the radius.  Options
given explicitly override the file.  The chain is computed directly (not through the
study's stage cache, which ``simulate`` never writes); ``inputs.study`` names the file.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Annotated

import typer

from cddopt.cli import _fail, command, emit_json


def _parse_gains(text: str) -> list[float]:
    try:
        vals = [float(v) for v in text.replace(" ", "").split(",") if v != ""]
    except ValueError:
        _fail(f"--gains must be comma-separated numbers, got {text!r}")
    if not all(math.isfinite(v) for v in vals):
        _fail(f"--gains must be finite, got {text!r}")
    return vals


@command()
def simulate(
    radius: Annotated[float | None, typer.Option(
        help="Beam radius r, m (> 0); default 0.012, or the study's nominal_radius.",
        show_default=False)] = None,
    controller: Annotated[str, typer.Option(help="lti (3 gains) | lpv (6 gains).")] = "lti",
    gains: Annotated[str, typer.Option(
        help="KP,KI,KD (lti; N/m, N/(m s), N s/m) or KP0,KP1,KI0,KI1,KD0,KD1 (lpv, "
             "K = K0 + l K1).")] = "",
    reference: Annotated[str | None, typer.Option(
        help="step | pulses (default: step at a constant length, pulses for the sweep).")
    ] = None,
    length: Annotated[float | None, typer.Option(help="Constant free length l, m.")] = None,
    length_sweep: Annotated[bool, typer.Option(
        "--length-sweep", help="l goes 0.53 -> 0.33 -> 0.53 m (or over the study's grid "
        "range) during the run (default).")
    ] = False,
    duration: Annotated[float, typer.Option(help="Simulated time T, s (> 0).")] = 2.0,
    plant: Annotated[str, typer.Option(
        help="lpv (fitted LPV model) | reduced (exact Craig-Bampton at --length).")] = "lpv",
    solver: Annotated[str | None, typer.Option(
        help="fast | reference | cosim; default fast, or the study's solver.method.",
        show_default=False)] = None,
    output_dt: Annotated[float, typer.Option(help="Output/TV sample period, s.")] = 1e-4,
    macro_step: Annotated[float, typer.Option(help="cosim macro step H, s.")] = 1e-3,
    coupling: Annotated[str, typer.Option(help="cosim: jacobi | gauss-seidel.")] = "jacobi",
    sample_period: Annotated[float | None, typer.Option(
        help="Sampled-data controller period T_s, s; default continuous, or the study's "
             "controller.sample_period.", show_default=False)] = None,
    force_limit: Annotated[float | None, typer.Option(
        help="Force saturation F_max, N; default none, or the study's "
             "controller.force_limit.", show_default=False)] = None,
    derivative_freq_hz: Annotated[float | None, typer.Option(
        help="Derivative filter corner, Hz (omega_d = 2 pi f); default 1000, or the "
             "study's controller.derivative_freq_hz.", show_default=False)] = None,
    study_file: Annotated[Path | None, typer.Option(
        "--study", help="Study YAML file: plant, model chain (FE, CB, grid, fit), "
        "controller options, solver and nominal radius from it; options given explicitly "
        "override it.", show_default=False)] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Simulate the closed loop (LPV or reduced beam + frame/carriage + PID) once and
    print the metrics TV1, TV2, overshoot, settling time, RMS gripper error, peak force."""
    from cddopt.chain import build_lpv, length_grid, reduced_models
    from cddopt.controllers import GAIN_NAMES, ControllerOptions
    from cddopt.model import LENGTH_RANGE_M, BeamParameters, check_radius
    from cddopt.simulate import compile_kernels, make_simulator
    from cddopt.trajectories import (
        constant_length,
        default_pulses,
        step_reference,
        varying_length,
    )

    study = None
    max_step = None
    if study_file is not None:
        from cddopt.study.schema import load_study

        # a bad file raises StudyFileError: `file:line:col: field: message`, exit 2 (as run)
        study = load_study(study_file)
        sc = study.controller
        radius = study.nominal_radius if radius is None else radius
        solver = study.solver.method if solver is None else solver
        max_step = study.solver.step
        sample_period = sc.sample_period if sample_period is None else sample_period
        force_limit = sc.force_limit if force_limit is None else force_limit
        if derivative_freq_hz is None:
            derivative_freq_hz = sc.derivative_freq_hz
    radius = 0.012 if radius is None else radius
    solver = "fast" if solver is None else solver
    derivative_freq_hz = 1000.0 if derivative_freq_hz is None else derivative_freq_hz
    check_radius(radius)
    if controller not in GAIN_NAMES:
        _fail(f"--controller must be 'lti' or 'lpv', got {controller!r}")
    if not gains:
        _fail(f"--gains is required: {','.join(GAIN_NAMES[controller])}")
    g = _parse_gains(gains)
    if len(g) != len(GAIN_NAMES[controller]):
        _fail(f"--controller {controller} needs {len(GAIN_NAMES[controller])} gains "
              f"{','.join(GAIN_NAMES[controller])}, got {len(g)}")
    if length is not None and length_sweep:
        _fail("give either --length L or --length-sweep, not both")
    if plant not in ("lpv", "reduced"):
        _fail(f"--plant must be 'lpv' or 'reduced', got {plant!r}")
    if solver not in ("fast", "reference", "cosim"):
        _fail(f"--solver must be 'fast', 'reference' or 'cosim', got {solver!r}")
    if reference not in (None, "step", "pulses"):
        _fail(f"--reference must be 'step' or 'pulses', got {reference!r}")
    if coupling not in ("jacobi", "gauss-seidel"):
        _fail(f"--coupling must be 'jacobi' or 'gauss-seidel', got {coupling!r}")
    for name, v in (("--duration", duration), ("--output-dt", output_dt),
                    ("--macro-step", macro_step), ("--derivative-freq-hz", derivative_freq_hz)):
        if not (math.isfinite(v) and v > 0):
            _fail(f"{name} must be > 0, got {v!r}")
    if plant == "reduced" and length is None:
        _fail("--plant reduced needs a constant --length (the CB model is exact at one "
              "length only)")
    if study is not None:
        from cddopt.study.pipeline import beam_params, frame_params, grid_lengths

        grid = grid_lengths(study)[0]
        lo, hi = float(grid[0]), float(grid[-1])
        params = beam_params(study)
    else:
        lo, hi = LENGTH_RANGE_M
        params = BeamParameters()
    if plant == "reduced" and length is not None:
        length = params.check_length(length)  # CB is exact at any l in (0, L]
    elif length is not None and not (lo - 1e-12 <= length <= hi + 1e-12):
        _fail(f"--length {length!r} m is outside the range the LPV model is fitted on, "
              f"[{lo:g}, {hi:g}] m")
    ref_kind = reference or ("step" if length is not None else "pulses")
    opts = ControllerOptions(controller, 2 * math.pi * derivative_freq_hz, sample_period,
                             force_limit)

    t0 = time.perf_counter()
    frame = None
    if study is not None:
        from cddopt.chain import fit_beam_lpv, midpoints

        m = study.model
        frame = frame_params(study)
        chain = dict(params=params, n_elements=m.fem.n_elements, n_modes=m.reduction.n_modes,
                     theory=m.fem.theory)
        if plant == "reduced":
            beam = reduced_models(radius, [length], **chain)[0]
        else:
            beam = fit_beam_lpv(reduced_models(radius, grid, **chain), m.fit.basis,
                                m.fit.degree, m.fit.gain,
                                lambda: reduced_models(radius, midpoints(grid), **chain))[0]
    elif plant == "reduced":
        beam = reduced_models(radius, [length])[0]
    else:
        beam = build_lpv(reduced_models(radius, length_grid(20)))
    model_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    compile_kernels()
    compile_s = time.perf_counter() - t0

    ref = step_reference() if ref_kind == "step" else default_pulses(duration)
    len_traj = (constant_length(length) if length is not None
                else varying_length(duration, (lo, hi)))
    kwargs: dict = {"output_dt": output_dt}
    if solver == "cosim":
        kwargs.update(macro_step=macro_step, coupling=coupling)
    if max_step is not None and solver != "reference":
        kwargs["max_step"] = max_step
    t0 = time.perf_counter()
    sim = make_simulator(solver, beam, frame, ref, len_traj, opts, duration, **kwargs)
    res = sim.run(g)
    wall_s = time.perf_counter() - t0

    metrics = res.metrics().as_dict()
    frozen = None
    if length is not None:
        fm = sim.frozen_metrics(g)
        frozen = fm.as_dict()
        if ref_kind == "step":
            frozen["tv_bound"] = fm.tv_bound_check(metrics["tv1"])
    inputs = {**sim.inputs(), "gains": dict(zip(GAIN_NAMES[controller], g, strict=True))}
    if study_file is not None:
        inputs["study"] = str(study_file)
    if as_json:
        emit_json({"inputs": inputs, "metrics": metrics, "stable": res.stable,
                   "reason": res.reason, "frozen_loop": frozen, "solver_info": res.info,
                   "wall_s": wall_s, "model_s": model_s, "compile_s": compile_s})
        return
    where = f"l = {length:g} m" if length is not None else f"l: {hi:g} -> {lo:g} -> {hi:g} m"
    if study_file is not None:
        typer.echo(f"model from study file {study_file}")
    typer.echo(f"radius {radius:g} m, plant {plant}, solver {solver}, {controller} PID "
               + ", ".join(f"{k}={v:.6g}" for k, v in inputs["gains"].items()))
    typer.echo(f"reference {ref_kind}, {where}, T = {duration:g} s, "
               f"wall {1e3 * wall_s:.2f} ms (model {model_s:.2f} s, compile {compile_s:.2f} s)")
    typer.echo(f"stable: {'yes' if res.stable else 'NO - ' + res.reason}")
    typer.echo(f"TV1 (encoder) {metrics['tv1']:.4f}   TV2 (gripper) {metrics['tv2']:.4f}")
    typer.echo(f"overshoot encoder {100 * metrics['overshoot_encoder']:.2f} %, gripper "
               f"{100 * metrics['overshoot_gripper']:.2f} %")
    typer.echo(f"2 % settling encoder {metrics['settling_time_encoder']:.4g} s, gripper "
               f"{metrics['settling_time_gripper']:.4g} s (after the last reference jump)")
    typer.echo(f"RMS gripper error {metrics['rms_gripper_error']:.4g} m, peak force "
               f"{metrics['peak_force']:.4g} N")
    if frozen is not None:
        typer.echo(f"frozen loop: GM {frozen['gain_margin']:.3g}, PM "
                   f"{frozen['phase_margin_deg']:.3g} deg at {frozen['crossover_freq_hz']:.3g}"
                   f" Hz, M_S {frozen['m_s']:.3g}, M_T {frozen['m_t']:.3g}, "
                   f"poles {'stable' if frozen['stable'] else 'UNSTABLE'}")
        if "tv_bound" in frozen:
            b = frozen["tv_bound"]
            typer.echo(f"check M_T <= TV1 <= (2n+1) M_T: {b['lower']:.3g} <= {b['tv']:.3g} "
                       f"<= {b['upper']:.3g} (n = {b['order']}): "
                       f"{'holds' if b['lower_ok'] and b['upper_ok'] else 'VIOLATED'}")
