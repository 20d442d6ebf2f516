"""``cddopt simulate`` — one closed-loop simulation (thin layer over :mod:`cddopt.simulate`).

JSON output (``--json``): exactly one object with the keys

``inputs``        radius, plant, solver, controller, gains (named), reference, length,
                  duration, output_dt and the solver settings;
``metrics``       tv1, tv2, overshoot_encoder, overshoot_gripper, settling_time_encoder,
                  settling_time_gripper (s; ``null`` if not settled), rms_gripper_error (m),
                  peak_force (N);
``stable``        bool, the one verdict (:func:`stability_verdict`: at a
                  constant length the frozen loop's closed-loop poles, else the
                  simulator's divergence guard); ``reason`` why not ("" if stable);
``frozen_loop``   for a constant length, the loop the run goes through, named by
                  ``loop``.  The idealised loop (continuous PID, no drive):
                  ``loop`` "as simulated", gain_margin (ratio), gain_margin_db,
                  phase_margin_deg, crossover_freq_hz, m_s, m_t, order, poles_real,
                  poles_imag (rad/s), stable (the one verdict) and ``tv_bound`` = the
                  check M_T ≤ TV1 ≤ (2n+1) M_T (step reference, unsaturated run).  A
                  run through a drive: ``loop`` "drive", ``drive`` (in words), length
                  and the drive loop's margins by the tables' function and under their
                  names (:func:`drive_loop_record`: first_crossover_hz,
                  last_crossover_hz, n_crossovers, gain_margin_db, phase_margin_deg,
                  delay_margin_s, m_s, m_s_length, m_t, frozen_stable, loop_sampled, …),
                  ``crossovers`` (every 0 dB crossing: freq_hz, phase_margin_deg,
                  delay_margin_s) and the verdict's robust condition (robust,
                  robust_problem, ms_limit); ``null`` for a varying length;
``solver_info``   step, number of steps, sub-steps, …;
``flags``         what disagrees with the study followed (:func:`result_flags`);
``wall_s``        seconds of the simulation itself: the gain-independent preparation and
                  the run, excluding start-up, the model chain (``model_s``) and the
                  one-off numba compilation/cache load (``compile_s``: the first of
                  two identical runs less the second; only the kernel used compiles).

``--study FILE.yaml`` takes the model from a study file (loaded and validated by
:func:`cddopt.study.schema.load_study`; a bad file is reported as for ``cddopt run``:
``file:line:col: field: message``, exit 2): ``plant.beam`` and ``plant.frame``, the
chain settings ``model.fem`` / ``model.reduction`` / ``model.grid`` / ``model.fit``
(the LPV model is fitted on the study's grid, lengths are checked against its range and
``--length-sweep`` spans it), ``controller.*`` (ω_d, sampling, force limit),
``solver.method`` and ``solver.step``, and ``nominal_radius`` as the radius.  Options
given explicitly override the file.  ``--trajectory NAME`` simulates a named trajectory of the study
(reference, length profile, duration), as its designs are tuned on.  The model comes
from the study → physics adapter (:mod:`cddopt.study.physics`), through the same stage
functions FE → CB → fit as the pipeline's, so it is bit for bit the model the study's
designs are tuned with; they are computed here, not read from the study's stage cache
(which ``simulate`` never writes).  ``inputs.study`` names the file.

Without ``--study`` the shipped study :data:`DEFAULTS_STUDY` (configs/paper.yaml) is the
study, so that every command has one set of defaults (force limit, set-point weights,
stroke, fit basis, solver); one line on stderr says which (:func:`defaults_line`).
``--reference KIND`` takes the stroke (and, without ``--duration``, the duration) of
the study's first trajectory of that kind.  ``flags`` (JSON) / ``FLAG:`` lines: a
result that disagrees with the study it follows — a peak force above its force limit
(:func:`result_flags`).

Steps: :func:`_resolve` (the study under the options), :func:`_validate`,
:func:`_length_range`, :func:`_beam_model`, :func:`_trajectory`, the simulation,
:func:`_outcome` (metrics and verdict), :func:`_print_simulation`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import typer

from cddopt.cli_app import _fail, command, emit_json
from cddopt.solvers import SOLVERS, SOLVERS_TEXT


def _parse_gains(text: str) -> list[float]:
    try:
        vals = [float(v) for v in text.replace(" ", "").split(",") if v != ""]
    except ValueError:
        _fail(f"--gains must be comma-separated numbers, got {text!r}")
    if not all(math.isfinite(v) for v in vals):
        _fail(f"--gains must be finite, got {text!r}")
    return vals


@dataclass
class _Request:
    """The options of one ``cddopt simulate``, resolved: the study file's values where an
    option was not given, then the defaults (:func:`_resolve`); the controller options
    are resolved with the study's controller section (:func:`_controller_options`)."""

    radius: float
    controller: str
    gains: list[float]
    reference: str | None
    length: float | None
    length_sweep: bool
    duration: float
    plant: str
    solver: str
    output_dt: float
    macro_step: float | None
    coupling: str
    #: the controller options given (None: the study's, else the defaults)
    sample_period: float | None
    force_limit: float | None
    weights: tuple[float, ...] | None
    no_anti_windup: bool
    derivative_freq_hz: float | None
    study_file: Path | None
    trajectory: str | None
    study: Any = None
    tr: Any = None
    max_step: float | None = None
    #: the study's trajectory whose reference ``--reference KIND`` takes (its stroke)
    ref_tr: Any = None
    #: no ``--study``: the shipped study :data:`DEFAULTS_STUDY` gave the defaults
    defaults: bool = False


#: The shipped study whose settings are every command's defaults (force limit, set-point
#: weights, stroke, fit basis, solver, plant): the machine docs/model.md §5 describes.
DEFAULTS_STUDY = "paper"


def _resolve(radius, controller, reference, length, length_sweep, duration, plant,
             solver, output_dt, macro_step, coupling, sample_period, force_limit,
             setpoint_weights, no_anti_windup, derivative_freq_hz, study_file,
             trajectory) -> _Request:
    """Step 1: the study file (the shipped :data:`DEFAULTS_STUDY` without ``--study``)
    under the options given."""
    from cddopt.study.schema import load_study
    from cddopt.study.shipped import shipped_study

    defaults = study_file is None
    # a bad file raises StudyFileError: `file:line:col: field: message`, exit 2 (as run)
    study = load_study(shipped_study(DEFAULTS_STUDY) if defaults else study_file)
    radius = study.nominal_radius if radius is None else radius
    solver = study.solver.method if solver is None else solver
    max_step = study.solver.step
    tr = ref_tr = None
    if trajectory is not None:
        if trajectory not in study.trajectories:
            _fail(f"--trajectory {trajectory!r} is not a trajectory of {study_file}; it has "
                  + ", ".join(study.trajectories))
        if reference is not None:
            _fail("give either --trajectory or --reference, not both")
        tr = study.trajectories[trajectory]
        duration = tr.duration if duration is None else duration
    else:  # --reference KIND: the study's trajectory of that kind gives stroke and duration
        kind = reference or ("step" if length is not None else "pulses")
        ref_tr = next((t for t in study.trajectories.values() if t.reference.kind == kind),
                      None)
        if ref_tr is not None and duration is None:
            duration = ref_tr.duration
    weights = _setpoint_weights(setpoint_weights)
    return _Request(
        radius=radius, controller=controller,
        gains=[], reference=reference, length=length, length_sweep=length_sweep,
        duration=2.0 if duration is None else duration, plant=plant,
        solver="fast" if solver is None else solver, output_dt=output_dt,
        macro_step=macro_step, coupling=coupling, sample_period=sample_period,
        force_limit=force_limit, weights=weights, no_anti_windup=no_anti_windup,
        derivative_freq_hz=derivative_freq_hz,
        study_file=study_file, trajectory=trajectory, study=study, tr=tr,
        max_step=max_step, ref_tr=ref_tr, defaults=defaults)


def _setpoint_weights(setpoint_weights: str | None) -> tuple[float, ...] | None:
    """``--setpoint-weights B,C`` as two numbers (None if not given)."""
    if setpoint_weights is None:
        return None
    try:
        weights = tuple(float(v) for v in setpoint_weights.replace(" ", "").split(","))
    except ValueError:
        weights = ()
    if len(weights) != 2:
        _fail(f"--setpoint-weights must be B,C (two numbers in [0, 1]), "
              f"got {setpoint_weights!r}")
    return weights


def _validate(q: _Request, gains: str) -> None:
    """Step 2: every option in its range (one ``error: …`` line and exit 2 otherwise);
    sets ``q.gains``."""
    from cddopt.controllers import GAIN_NAMES
    from cddopt.model import check_radius

    check_radius(q.radius)
    if q.controller not in GAIN_NAMES:
        _fail(f"--controller must be 'lti' or 'lpv', got {q.controller!r}")
    if not gains:
        _fail(f"--gains is required: {','.join(GAIN_NAMES[q.controller])}")
    q.gains = _parse_gains(gains)
    if len(q.gains) != len(GAIN_NAMES[q.controller]):
        _fail(f"--controller {q.controller} needs {len(GAIN_NAMES[q.controller])} gains "
              f"{','.join(GAIN_NAMES[q.controller])}, got {len(q.gains)}")
    if q.length is not None and q.length_sweep:
        _fail("give either --length L or --length-sweep, not both")
    if q.tr is not None and q.length_sweep:
        _fail("give either --trajectory or --length-sweep, not both (the trajectory has its "
              "own length profile; --length L freezes it)")
    if q.plant not in ("lpv", "reduced"):
        _fail(f"--plant must be 'lpv' or 'reduced', got {q.plant!r}")
    if q.solver not in SOLVERS:
        _fail(f"--solver must be {SOLVERS_TEXT}, got {q.solver!r}")
    if q.reference not in (None, "step", "pulses"):
        _fail(f"--reference must be 'step' or 'pulses', got {q.reference!r}")
    if q.coupling not in ("jacobi", "gauss-seidel"):
        _fail(f"--coupling must be 'jacobi' or 'gauss-seidel', got {q.coupling!r}")
    for name, v in (("--duration", q.duration), ("--output-dt", q.output_dt),
                    ("--macro-step", q.macro_step),
                    ("--derivative-freq-hz", q.derivative_freq_hz)):
        if v is not None and not (math.isfinite(v) and v > 0):
            _fail(f"{name} must be > 0, got {v!r}")
    if q.plant == "reduced" and q.length is None:
        _fail("--plant reduced needs a constant --length (the CB model is exact at one "
              "length only)")


def _length_range(q: _Request) -> tuple[float, float]:
    """Step 3: the length range of the LPV model, m (the study's grid, or the paper's);
    checks ``--length`` against it (any l in (0, L] for the exact reduced plant)."""
    from cddopt.study import physics

    grid = physics.grid_lengths(q.study)[0]
    lo, hi = float(grid[0]), float(grid[-1])
    params = physics.beam_params(q.study)
    if q.plant == "reduced" and q.length is not None:
        q.length = params.check_length(q.length)  # CB is exact at any l in (0, L]
    elif q.length is not None and not (lo - 1e-12 <= q.length <= hi + 1e-12):
        _fail(f"--length {q.length!r} m is outside the range the LPV model is fitted on, "
              f"[{lo:g}, {hi:g}] m")
    return lo, hi


def _controller_options(q: _Request):
    """The PID options: the study's controller section (through the adapter) or the
    defaults of :class:`~cddopt.controllers.ControllerOptions`, under the options given."""
    import dataclasses

    from cddopt.study import physics

    base = physics.controller_options(q.study, q.controller, q.radius)
    given: dict[str, Any] = {}
    if q.derivative_freq_hz is not None:
        given["derivative_omega"] = 2 * math.pi * q.derivative_freq_hz
    if q.sample_period is not None:
        # the plain sampled PID: the study's drive keeps its current loop, not its
        # computation delay (a study file sets controller.drive for that)
        given["sample_period"] = q.sample_period
        if base.drive is not None:
            given["drive"] = dataclasses.replace(base.drive, sample_period=q.sample_period,
                                                 delay_samples=0)
    if q.force_limit is not None:
        given["force_limit"] = q.force_limit
    if q.weights is not None:
        given.update(setpoint_weight_p=q.weights[0], setpoint_weight_d=q.weights[1])
    if q.no_anti_windup:
        given["anti_windup"] = False
    return dataclasses.replace(base, **given) if given else base


def _beam_model(q: _Request):
    """Step 4: the beam model, and the frame (None: the default one).  With a study,
    through the study → physics adapter, the same stage functions as the pipeline's
    (so the LPV model is bit for bit the one the study's designs are tuned with)."""
    from cddopt.study import physics

    frame = physics.frame_params(q.study)
    if q.plant == "reduced":
        return physics.reduced_at(q.study, q.radius, [q.length])[0], frame
    return physics.fit_radius(q.study, q.radius), frame


def _trajectory(q: _Request, ref_kind: str, lo: float, hi: float):
    """Step 5: the reference and the length profile."""
    from cddopt.study import physics
    from cddopt.trajectories import constant_length, default_pulses, step_reference, varying_length

    if q.tr is not None:
        return physics.reference_of(q.tr), physics.length_of(q.tr, q.study, q.length)
    if q.ref_tr is not None:
        ref = physics.reference_of(q.ref_tr)
    else:  # the study has no trajectory of this kind: the unit ones of docs/model.md §4
        ref = step_reference() if ref_kind == "step" else default_pulses(q.duration)
    return ref, (constant_length(q.length) if q.length is not None
                 else varying_length(q.duration, (lo, hi)))


#: The ``frozen_loop.loop`` of the continuous PID's loop without the drive (``show`` of a
#: design that runs through a drive: its frozen metrics are not the run's).
CONTINUOUS_LOOP = "continuous PID without the drive"
#: The ``frozen_loop.loop`` of a run through a drive: the loop the run goes through.
DRIVE_LOOP = "drive"


def _runs_ideal_loop(sim) -> bool:
    """Whether ``sim`` runs the idealised loop (continuous PID, no drive around it): the
    loop whose frozen metrics (``sim.frozen_metrics``) describe the run."""
    opts = sim.controller
    return opts.sample_period is None and (opts.drive is None or opts.drive.ideal)


def drive_loop_record(sim, gains, length: float, ms_limit: float) -> dict[str, Any]:
    """The frozen margins at ``length`` (m) of the loop a run through a drive goes
    through (the sampled PID, its delay and filters, the current loop), by the function
    the tables use (:func:`cddopt.study.design.design_margins`, under the tables' column
    names): the first and last 0 dB crossing and how many, GM (dB), the smallest PM and
    delay margin, M_S, M_T, ``frozen_stable`` (its closed-loop poles), every 0 dB
    crossing with its PM and delay margin (``crossovers``), and the verdict's "robust"
    condition on them (``robust``, ``robust_problem``: M_S ≤ ``ms_limit`` and the frozen
    loop stable, :func:`cddopt.verdict.robustness_problem`, as the tables state it).
    The one stability verdict stays :func:`stability_verdict`'s."""
    import numpy as np

    from cddopt.drive import Drive
    from cddopt.study.design import design_margins
    from cddopt.verdict import robustness_problem

    c = sim.controller
    drive = c.drive if c.drive is not None else Drive(sample_period=c.sample_period)
    worst, per = design_margins(sim, np.asarray(gains, float), drive, np.array([length]))
    rec: dict[str, Any] = {"loop": DRIVE_LOOP, "drive": _drive_words(drive),
                           "length": float(length), **worst}
    rec["frozen_stable"] = bool(worst["frozen_stable"])
    rec["loop_sampled"] = bool(worst["loop_sampled"])
    rec["n_crossovers"] = int(worst["n_crossovers"])
    del rec["margin_lengths"]  # (one: the run's length)
    problem = robustness_problem(rec["m_s"], rec["m_s_length"], rec["frozen_stable"],
                                 ms_limit)
    rec.update(robust=problem is None, robust_problem=problem, ms_limit=float(ms_limit))
    rec["crossovers"] = [
        {"freq_hz": float(f), "phase_margin_deg": float(pm), "delay_margin_s": float(dm)}
        for f, pm, dm in zip(per["crossover_hz"][0], per["crossover_pm_deg"][0],
                             per["crossover_dm_s"][0], strict=True) if not np.isnan(f)]
    return rec


def _outcome(q: _Request, sim, res, ref_kind: str) -> tuple[dict, bool, str, dict | None]:
    """Step 7: metrics, the one stability verdict and the frozen-loop record: the
    continuous loop's (python-control, with the TV bound check) for the idealised loop,
    the drive's loop (:func:`drive_loop_record`) for a run through a drive."""
    metrics = quietly(lambda: res.metrics().as_dict())
    frozen = None
    fm = quietly(sim.frozen_metrics, q.gains) if q.length is not None else None
    stable, reason = stability_verdict(res, fm, ki_at(q.gains, q.controller, q.length))
    if fm is not None and not _runs_ideal_loop(sim):
        return metrics, stable, reason, quietly(drive_loop_record, sim, q.gains, q.length,
                                                q.study.verdict.ms_limit)
    if fm is not None:
        frozen = fm.as_dict()
        frozen["stable"] = stable  # the one verdict (a K_I = 0 integrator pole at 0 aside)
        frozen["gain_margin_db"] = gain_margin_db(frozen["gain_margin"])
        frozen["loop"] = "as simulated"
        # the bound is of that loop's T: it says nothing of a saturated run
        if ref_kind == "step" and stable and not metrics.get("saturated_fraction"):
            frozen["tv_bound"] = fm.tv_bound_check(metrics["tv1"])
    return metrics, stable, reason, frozen


@command()
def simulate(
    radius: Annotated[float | None, typer.Option(
        help="Beam radius r, m (> 0); default: the study's nominal_radius.",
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
    duration: Annotated[float | None, typer.Option(
        help="Simulated time T, s (> 0); default: the duration of the --trajectory (or of "
             "the study's trajectory of the --reference kind).",
        show_default=False)] = None,
    plant: Annotated[str, typer.Option(
        help="lpv (fitted LPV model) | reduced (exact Craig-Bampton at --length).")] = "lpv",
    solver: Annotated[str | None, typer.Option(
        help="fast | reference | cosim; default: the study's solver.method.",
        show_default=False)] = None,
    output_dt: Annotated[float, typer.Option(help="Output/TV sample period, s.")] = 1e-4,
    macro_step: Annotated[float | None, typer.Option(
        help="cosim macro step H, s; it must divide a sampled controller's period; default: "
             "the sample period, else 1 ms.", show_default=False)] = None,
    coupling: Annotated[str, typer.Option(help="cosim: jacobi | gauss-seidel.")] = "jacobi",
    sample_period: Annotated[float | None, typer.Option(
        help="Sampled-data controller period T_s, s; default: the study's "
             "controller.sample_period.", show_default=False)] = None,
    force_limit: Annotated[float | None, typer.Option(
        help="Force saturation F_max, N; default: the study's controller.force_limit (a "
             "peak force above it is flagged).", show_default=False)] = None,
    setpoint_weights: Annotated[str | None, typer.Option(
        help="Set-point weights B,C of the 2-DOF PID, each in [0, 1] (proportional, "
             "derivative); default: the study's controller.setpoint_weights.",
        show_default=False)] = None,
    no_anti_windup: Annotated[bool, typer.Option(
        "--no-anti-windup", help="Integrate the error also in saturation (for "
        "comparisons; default: conditional integration when a force limit is set).")
    ] = False,
    derivative_freq_hz: Annotated[float | None, typer.Option(
        help="Derivative filter corner, Hz (omega_d = 2 pi f); default: the study's "
             "controller.derivative_freq_hz.", show_default=False)] = None,
    study_file: Annotated[Path | None, typer.Option(
        "--study", help="Study YAML file (or a shipped study's name): plant, model chain "
        "(FE, CB, grid, fit), controller options, solver, nominal radius and strokes from "
        "it; options given explicitly override it. Default: the shipped study 'paper' "
        "(one line on stderr says so).", show_default=False)] = None,
    trajectory: Annotated[str | None, typer.Option(
        "--trajectory", help="A named trajectory of the --study (its reference, length "
        "profile and duration), as the study's designs are tuned on.", show_default=False)
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Simulate the closed loop (LPV or reduced beam + frame/carriage + PID) once and
    print the metrics TV1, TV2, overshoot, settling time, RMS gripper error, peak force.

    Every default is the study's (--study), else the shipped paper study's: force limit,
    set-point weights, stroke, fit basis, solver. A peak force above the study's force
    limit is flagged."""
    q = _resolve(radius, controller, reference, length, length_sweep, duration, plant, solver,
                 output_dt, macro_step, coupling, sample_period, force_limit,
                 setpoint_weights, no_anti_windup, derivative_freq_hz, study_file, trajectory)
    _validate(q, gains)
    _check_bounds(q)
    _run_simulation(q, as_json)


def _check_bounds(q: _Request) -> None:
    """The study file's rules for one simulation, before any work: a plausible radius,
    length ("did you give mm?"), force limit ("kN?"), derivative filter and gains, and the
    work of the run (integration steps, output memory) within the study's limits; exit
    2 with the estimate otherwise."""
    from cddopt.model import BeamParameters
    from cddopt.study import schema

    total = (q.study.plant.beam.total_length if q.study is not None
             else BeamParameters().total_length)
    problems = [schema.radius_problem(q.radius, "--radius", total)]
    if q.length is not None:
        problems.append(schema.length_problem(q.length, total, "--length"))
    for name, option, v in (("force_limit", "--force-limit", q.force_limit),
                            ("derivative_freq_hz", "--derivative-freq-hz",
                             q.derivative_freq_hz)):
        if v is not None:
            problems.append(schema.plausibility_problem(name, v, option))
    problems += [schema.plausibility_problem("gain", g, f"--gains value {i + 1}")
                 for i, g in enumerate(q.gains)]
    problems.append(schema.simulation_problem(q.duration, _step_of(q), q.output_dt))
    if q.solver == "cosim" and q.macro_step is not None:
        from cddopt.fixed_step import macro_step_problem

        problems.append(macro_step_problem(q.macro_step, _sample_period(q)))
    for msg in problems:
        if msg:
            _fail(msg)


def _sample_period(q: _Request) -> float | None:
    """The controller's sample period of ``q``'s simulation, s (None: continuous)."""
    return q.sample_period or (q.study.controller.sample_period if q.study is not None
                               else None)


def _step_of(q: _Request) -> float:
    """The integration step of ``q``'s simulation, s: the solver's (100 µs, or the study's
    solver.step, or the cosim macro step) or less, for the derivative filter (0.65/ω_d)
    and the sample period (the study's rule, :func:`cddopt.study.schema.work_problems`)."""
    f_d = q.derivative_freq_hz or (q.study.controller.derivative_freq_hz
                                   if q.study is not None else 1000.0)
    period = _sample_period(q)
    steps = [q.max_step or 1e-4, 0.65 / (2 * math.pi * f_d)]
    if q.solver == "cosim":  # its default macro step (CosimSimulator)
        from cddopt.fixed_step import DEFAULT_MACRO_STEP

        steps.append(q.macro_step or period or DEFAULT_MACRO_STEP)
    if period:
        steps.append(period)
    return min(steps)


def _run_simulation(q: _Request, as_json: bool) -> None:
    """Steps 3-8 of ``cddopt simulate``: model, simulation, verdict, output."""
    from cddopt.controllers import GAIN_NAMES
    from cddopt.simulate import make_simulator

    lo, hi = _length_range(q)
    ref_kind = q.tr.reference.kind if q.tr is not None else (
        q.reference or ("step" if q.length is not None else "pulses"))
    opts = _controller_options(q)
    if q.defaults:
        typer.echo(defaults_line(q.study), err=True)

    t0 = time.perf_counter()
    beam, frame = _beam_model(q)
    model_s = time.perf_counter() - t0
    numba_notice()

    # step 6: simulate — twice: the first run compiles (or loads from numba's cache) only
    # the kernel this solver and plant use, its extra time is compile_s (compiling every
    # kernel up front cost 3-4 kernels for the one needed)
    ref, len_traj = _trajectory(q, ref_kind, lo, hi)
    kwargs: dict = {"output_dt": q.output_dt}
    if q.solver == "cosim":
        kwargs.update(macro_step=q.macro_step, coupling=q.coupling)
    if q.max_step is not None and q.solver != "reference":
        kwargs["max_step"] = q.max_step
    t0 = time.perf_counter()
    sim = make_simulator(q.solver, beam, frame, ref, len_traj, opts, q.duration, **kwargs)
    quietly(sim.run, q.gains)
    first_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    sim = make_simulator(q.solver, beam, frame, ref, len_traj, opts, q.duration, **kwargs)
    res = quietly(sim.run, q.gains)
    wall_s = time.perf_counter() - t0
    compile_s = max(0.0, first_s - wall_s)

    metrics, stable, reason, frozen = _outcome(q, sim, res, ref_kind)
    inputs = {**sim.inputs(), "gains": dict(zip(GAIN_NAMES[q.controller], q.gains,
                                                strict=True))}
    inputs["study"] = (f"{DEFAULTS_STUDY} (shipped defaults)" if q.defaults
                       else str(q.study_file))
    flags = result_flags(metrics, q.study, inputs["study"])
    if as_json:
        emit_json({"inputs": inputs, "metrics": metrics, "stable": stable,
                   "reason": reason, "frozen_loop": frozen, "solver_info": res.info,
                   "wall_s": wall_s, "model_s": model_s, "compile_s": compile_s,
                   "flags": flags})
        return
    _print_simulation(q, inputs, ref_kind, (lo, hi), (wall_s, model_s, compile_s), metrics,
                      stable, reason, frozen)
    for flag in flags:
        typer.echo(f"FLAG: {flag}")


def defaults_line(study) -> str:
    """The one line ``simulate`` without ``--study`` prints (stderr): what it took from
    the shipped study :data:`DEFAULTS_STUDY`."""
    from cddopt.study.shipped import shipped_study

    c = study.controller
    w = c.setpoint_weights
    strokes = sorted({t.reference.amplitude for t in study.trajectories.values()
                      if hasattr(t.reference, "amplitude")})
    fmax = "none" if c.force_limit is None else f"{c.force_limit:g} N"
    return (f"defaults from the shipped study {DEFAULTS_STUDY!r} ({shipped_study(DEFAULTS_STUDY)}"
            f"): r = {study.nominal_radius * 1e3:g} mm, F_max {fmax}, set-point weights "
            f"b = {w.proportional:g}, c = {w.derivative:g}, stroke "
            f"{', '.join(f'{a:g}' for a in strokes)} m, fit basis {study.model.fit.basis}, "
            f"solver {study.solver.method}; --study FILE for another, options override")


def result_flags(metrics: dict, study, name: str) -> list[str]:
    """What makes a result disagree with the study it follows: a peak force above the
    study's force limit (an option raised it, or the controller ignored it)."""
    fmax = study.controller.force_limit
    peak = float(metrics.get("peak_force", math.nan))
    if fmax is not None and math.isfinite(peak) and peak > fmax * (1 + 1e-9):
        return [f"peak force {peak:.4g} N exceeds the force limit {fmax:g} N of the study "
                f"{name}: not a design that study's motor can run"]
    return []


def _print_simulation(q: _Request, inputs: dict, ref_kind: str, length_range, times,
                      metrics: dict, stable: bool, reason: str, frozen: dict | None) -> None:
    """Step 8: the text report of ``cddopt simulate``."""
    lo, hi = length_range
    wall_s, model_s, compile_s = times
    where = f"l = {q.length:g} m" if q.length is not None else (
        f"l as in trajectory {q.trajectory!r}" if q.tr is not None
        else f"l: {hi:g} -> {lo:g} -> {hi:g} m")
    if not q.defaults:
        typer.echo(f"model from study file {q.study_file}"
                   + (f", trajectory {q.trajectory!r}" if q.trajectory else ""))
    typer.echo(f"radius {q.radius:g} m, plant {q.plant}, solver {q.solver}, "
               f"{q.controller} PID "
               + ", ".join(f"{k}={v:.6g}" for k, v in inputs["gains"].items()))
    typer.echo(f"reference {ref_kind}, {where}, T = {q.duration:g} s, "
               f"wall {1e3 * wall_s:.2f} ms (model {model_s:.2f} s, compile {compile_s:.2f} s)")
    for note in inputs["reference"].get("notes", ()):  # e.g. a move short of v_max
        typer.echo(f"reference note: {note}")
    typer.echo(f"stable: {'yes' if stable else 'NO - ' + reason}")
    if not stable:
        typer.echo("(the metrics below are those of an unstable run: not a design result)")
    typer.echo(f"TV1 (encoder) {metrics['tv1']:.4f}   TV2 (gripper) {metrics['tv2']:.4f}")
    typer.echo(f"overshoot encoder {100 * metrics['overshoot_encoder']:.2f} %, gripper "
               f"{100 * metrics['overshoot_gripper']:.2f} %")
    typer.echo(f"2 % settling encoder {metrics['settling_time_encoder']:.4g} s, gripper "
               f"{metrics['settling_time_gripper']:.4g} s (after the last reference jump)")
    typer.echo(f"RMS gripper error {metrics['rms_gripper_error']:.4g} m, peak force "
               f"{metrics['peak_force']:.4g} N")
    if frozen is not None and frozen["loop"] == DRIVE_LOOP:
        typer.echo(_fmt_drive_loop(frozen))
    elif frozen is not None:
        typer.echo(_fmt_frozen(frozen))
        if "tv_bound" in frozen:
            b = frozen["tv_bound"]
            typer.echo(f"check M_T <= TV1 <= (2n+1) M_T: {b['lower']:.3g} <= {b['tv']:.3g} "
                       f"<= {b['upper']:.3g} (n = {b['order']}): "
                       f"{'holds' if b['lower_ok'] and b['upper_ok'] else 'VIOLATED'}")
        elif ref_kind == "step" and stable and metrics.get("saturated_fraction"):
            typer.echo("check M_T <= TV1 <= (2n+1) M_T: not made (the force saturates "
                       f"{100 * metrics['saturated_fraction']:.0f} % of the time; the bound "
                       "is the linear loop's)")


# --------------------------------------------------------------------------- shared
def stability_verdict(res, frozen, ki: float | None = None) -> tuple[bool, str]:
    """The one stability verdict of a simulation (printed and in ``--json``).

    At a constant length the frozen loop is exactly LTI, so its closed-loop poles
    decide (a slowly growing oscillation can stay bounded over a short run); the
    time-domain guard of the simulator (divergence, non-finite states) decides when
    the length varies, and also when it fired.  With ``K_I = 0`` (``ki``, N/(m s), at
    that length) the PID's integrator state is a pole exactly at s = 0 that nothing
    feeds back: it does not make the loop unstable and is not counted.
    """
    import numpy as np

    if not res.stable:
        return False, str(res.reason)
    if frozen is not None and not frozen.stable:
        p = np.asarray(frozen.poles)
        bad = p[p.real >= 0]
        tol = 1e-9 * max(1.0, float(np.max(np.abs(p))))
        if ki == 0.0 and bad.size == 1 and abs(bad[0]) <= tol:
            return True, ""
        worst = float(np.max(bad.real))
        return False, (f"{bad.size} closed-loop pole(s) in the closed right half-plane at "
                       f"l = {frozen.length:g} m (largest real part {worst:.3g} 1/s)")
    return True, ""


def ki_at(gains, controller: str, length: float | None) -> float | None:
    """K_I (N/(m s)) of a gain vector at a constant length (None if it varies)."""
    if length is None:
        return None
    g = [float(v) for v in gains]
    return g[1] if controller == "lti" else g[2] + length * g[3]


def gain_margin_db(gm: float) -> float:
    """A gain margin (ratio) in dB: 20 log10(GM); inf stays inf."""
    return math.inf if not math.isfinite(gm) else 20.0 * math.log10(gm) if gm > 0 else -math.inf


def quietly(func, *args, **kwargs):
    """Run ``func`` with numpy's floating-point warnings silenced: an unstable trial
    gain set overflows by design, and the verdict says so in one line instead."""
    import warnings

    import numpy as np

    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)
        return func(*args, **kwargs)


def numba_notice() -> None:
    """One line on stderr before the one-off numba compilation, when its cache is cold."""
    import os

    import cddopt

    # numba looks in NUMBA_CACHE_DIR when it is set, else in __pycache__ beside the source
    root = Path(os.environ["NUMBA_CACHE_DIR"]) if os.environ.get("NUMBA_CACHE_DIR") else \
        Path(cddopt.__file__).parent / "__pycache__"
    if root.is_dir() and any(root.rglob("_kernels*.nbi")):
        return
    typer.echo("compiling the simulation kernels once (numba, ~15-30 s); later runs load "
               "them from the cache", err=True)


def _drive_words(d) -> str:
    """The drive in words: sampling, delay, current loop, filters, encoder."""
    parts = [f"PID sampled at {1e-3 / d.sample_period:.4g} kHz, delay {d.delay_samples} "
             f"sample{'s' if d.delay_samples != 1 else ''}" if d.sampled else "continuous PID"]
    if d.current_loop_bandwidth_hz is not None:
        parts.append(f"current loop {d.current_loop_bandwidth_hz:g} Hz "
                     f"(order {d.current_loop_order})")
    if d.lowpass is not None:
        parts.append(f"low-pass {d.lowpass.freq_hz:g} Hz")
    parts += [("scheduled notch" if n.scheduled else f"notch {n.freq_hz:g} Hz")
              for n in d.notches]
    return ", ".join(parts)


def _fmt_drive_loop(rec: dict) -> str:
    """The drive's loop frozen at the run's length (:func:`drive_loop_record`): its
    margins, then every 0 dB crossing with its PM and delay margin."""
    xs = rec["crossovers"]
    head = (f"drive loop frozen at l = {rec['length']:g} m ({rec['drive']}): first 0 dB "
            f"crossing {rec['first_crossover_hz']:.4g} Hz, last "
            f"{rec['last_crossover_hz']:.4g} Hz; GM {rec['gain_margin_db']:.3g} dB, PM "
            f"{rec['phase_margin_deg']:.3g} deg, delay margin "
            f"{1e3 * rec['delay_margin_s']:.3g} ms, M_S {rec['m_s']:.3g}, M_T "
            f"{rec['m_t']:.3g}; robust (M_S <= {rec['ms_limit']:g}): "
            + ("yes" if rec["robust"] else f"no - {rec['robust_problem']}"))
    each = "; ".join(f"{x['freq_hz']:.4g} Hz (PM {x['phase_margin_deg']:.3g} deg, delay "
                     f"margin {1e3 * x['delay_margin_s']:.3g} ms)" for x in xs)
    return head + f"\n  {len(xs)} 0 dB crossing{'s' if len(xs) != 1 else ''}" + (
        f": {each}" if xs else "")


def _fmt_frozen(frozen: dict) -> str:
    what = ("frozen loop" if frozen.get("loop") != CONTINUOUS_LOOP else
            "frozen loop of the continuous PID (without the drive of this run)")
    return (f"{what} at l = {frozen['length']:g} m: GM {frozen['gain_margin_db']:.3g} dB, "
            f"PM {frozen['phase_margin_deg']:.3g} deg at {frozen['crossover_freq_hz']:.3g} Hz, "
            f"M_S {frozen['m_s']:.3g}, M_T {frozen['m_t']:.3g}")


# --------------------------------------------------------------------------- show
@command()
def show(
    run_dir: Annotated[Path, typer.Argument(help="Run folder (cddopt run's --out).",
                                            show_default=False)],
    design: Annotated[str, typer.Argument(
        help="Design (job) id as in results.h5 and the tables, e.g. r0.012/lti_sweep or "
             "ds/r0.016/pulses/lpv_opt.", show_default=False)],
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    plot: Annotated[Path | None, typer.Option(
        "--plot", help="Write the design's response, force and (fixed length) loop "
        "figures as PNG into this folder.", show_default=False)] = None,
) -> None:
    """Re-simulate one design of a run (its plant, trajectory, controller options and
    gains) and print its TV1/TV2 — the same numbers as the tables — and its metrics."""
    from cddopt.study.reproduce import reproduce_design
    from cddopt.study.results import read_results

    _check_plot_folder(plot)
    results = read_results(run_dir)
    numba_notice()
    if design.startswith("pareto/"):  # a co-design front design (cddopt.study.codesign_show)
        from cddopt.study.codesign_show import show_front_design

        return show_front_design(run_dir, design, results, as_json, plot)
    d = quietly(reproduce_design, results, design)
    out = _show_record(run_dir, d)
    if plot is not None:
        from cddopt.study.figures import design_figures, save_figures

        out["figures"] = [str(p) for p in save_figures(design_figures(d), plot, ("png",))]
    if as_json:
        emit_json(out)
        return
    _print_show(run_dir, d, out)


def _check_plot_folder(plot: Path | None) -> None:
    """Before any work: ``--plot`` is a real, writable folder (exit 3 naming it)."""
    if plot is None:
        return
    from cddopt.cli_app import EXIT_IO
    from cddopt.study import fsio

    try:
        fsio.make_folder(plot)
        fsio.probe_writable(plot)
    except OSError as exc:
        _fail(f"--plot {plot}: {exc.strerror or exc}; nothing was simulated", EXIT_IO)


def _show_record(run_dir: Path, d) -> dict[str, Any]:
    """The re-simulated design ``d`` (:class:`~cddopt.study.reproduce.Reproduced`):
    its verdict and metrics, as in the tables (the ``--json`` object)."""
    import json

    from cddopt.study.design import design_metrics
    from cddopt.study.physics import moving_mass
    from cddopt.study.report import _verdict

    stable, reason = stability_verdict(d.result, d.frozen,
                                       ki_at(d.gain_vector, d.controller, d.fixed_length))
    metrics = quietly(design_metrics, d.sim, d.result, d.gain_vector, d.controller,
                      moving_mass(d.study, d.radius),
                      d.study.verdict.settle_band) if d.result.stable else None
    if metrics is not None:  # the drive's loop margins, as in the tables
        from cddopt.study.design import design_margins, margin_lengths
        from cddopt.study.physics import drive_options

        metrics.update(design_margins(d.sim, d.gain_vector, drive_options(d.study),
                                      margin_lengths(d.sim, d.result,
                                                     d.study.verdict.frozen_lengths))[0])
    tv1 = float(metrics["tv1"]) if metrics and stable else math.inf
    tv2 = float(metrics["tv2"]) if metrics and stable else math.inf
    # the table's verdict (cddopt.verdict), from the re-simulated metrics
    verdict = _verdict({"stable": stable, "tv2": tv2}, metrics if stable else None,
                       json.loads(d.study.model_dump_json()))
    frozen = None
    if d.frozen is not None:
        frozen = d.frozen.as_dict()
        frozen["stable"] = stable
        frozen["gain_margin_db"] = gain_margin_db(frozen["gain_margin"])
        # the continuous loop's: not the run's when the design runs through a drive (whose
        # loop is in the metrics, as in the tables)
        frozen["loop"] = "as simulated" if _runs_ideal_loop(d.sim) else CONTINUOUS_LOOP
    return {"run": str(run_dir), "design": d.job_id, "role": d.role, "radius": d.radius,
            "controller": d.controller, "trajectory": d.trajectory,
            "fixed_length": d.fixed_length, "variant": d.variant, "gains": d.gains,
            "tv1": tv1, "tv2": tv2, "table_tv1": d.table_tv1, "table_tv2": d.table_tv2,
            "stable": stable, "reason": reason, "verdict": verdict.as_dict(),
            "metrics": metrics, "frozen_loop": frozen}


def _settle_line(metrics: dict[str, float], band: float) -> str:
    """Move-and-settle times in words: a move that never settles is said, not timed."""
    never, moves = int(metrics["settle_never"]), int(metrics["settle_moves"])
    head = f"move-and-settle into ±{band * 1e6:g} µm: "
    if never:
        return head + f"{never} of {moves} moves never settle before the next move"
    return head + (f"worst {metrics['settle_time_worst']:.4g} s, mean "
                   f"{metrics['settle_time_mean']:.4g} s over {moves} moves")


def _drive_loop_line(m: dict[str, float], verdict: dict[str, Any], ms_limit: float) -> str:
    """The drive's loop margins in one line (worst over the frozen lengths) and whether
    the design is robust (the verdict's condition)."""
    robust = not any(p.startswith("not robust") for p in verdict["problems"])
    n = int(m["margin_lengths"])
    where = "at its length" if n == 1 else f"worst over {n} frozen lengths"
    return (f"drive loop ({where}): 0 dB crossings {int(m['n_crossovers'])}, first "
            f"{m['first_crossover_hz']:.4g} Hz, last {m['last_crossover_hz']:.4g} Hz; GM "
            f"{m['gain_margin_db']:.3g} dB, PM {m['phase_margin_deg']:.3g} deg, delay margin "
            f"{1e3 * m['delay_margin_s']:.3g} ms, M_S {m['m_s']:.3g} (l = "
            f"{m['m_s_length']:.3g} m), M_T {m['m_t']:.3g}; robust (M_S <= {ms_limit:g}): "
            f"{'yes' if robust else 'no'}")


def _print_show(run_dir: Path, d, out: dict[str, Any]) -> None:
    """The text report of ``cddopt show``."""
    where = (f"l = {d.fixed_length:g} m" if d.fixed_length is not None
             else "length varying along the trajectory")
    typer.echo(f"design {d.job_id} of study {d.study.name!r} ({run_dir}): {d.role}, "
               f"r = {d.radius * 1e3:g} mm, {d.controller} PID, trajectory {d.trajectory!r}, "
               f"{where}" + (f", plant variation {d.variant}" if d.variant else ""))
    typer.echo("gains " + ", ".join(f"{k}={v:.6g}" for k, v in d.gains.items()))
    typer.echo(f"stable: {'yes' if out['stable'] else 'NO - ' + out['reason']}")
    typer.echo(f"verdict: {out['verdict']['label']}")
    typer.echo(f"TV1 {out['tv1']:.6g}   TV2 {out['tv2']:.6g}   (table: TV1 {d.table_tv1:.6g}, "
               f"TV2 {d.table_tv2:.6g})")
    metrics = out["metrics"]
    if metrics is not None and out["stable"]:
        typer.echo(f"RMS gripper error {metrics['rms_gripper_error']:.4g} m, peak force "
                   f"{metrics['peak_force']:.4g} N")
        typer.echo(_settle_line(metrics, d.study.verdict.settle_band))
        if "m_s" in metrics:
            typer.echo(_drive_loop_line(metrics, out["verdict"], d.study.verdict.ms_limit))
    if out["frozen_loop"] is not None:
        typer.echo(_fmt_frozen(out["frozen_loop"]))
    for p in out.get("figures", []):
        typer.echo(p)
