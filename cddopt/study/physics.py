"""The study → physics adapter: validated study sections (pydantic) → model objects.

The one place where a :class:`~cddopt.study.schema.Study` becomes the inputs of the
pure physics modules.  The pipeline (:mod:`cddopt.study.pipeline`), the design stage
(:mod:`cddopt.study.design`), the figures (:mod:`cddopt.study.figures`),
``cddopt show`` (:mod:`cddopt.study.reproduce`) and ``cddopt simulate --study``
(:mod:`cddopt.cli_simulate`) all build their models here, so they all get the same
model from the same study.

=====================  =============================================================
``plant.beam``          :func:`beam_params` (:class:`~cddopt.model.BeamParameters`),
                        :func:`moving_mass` (kg)
``plant.frame``         :func:`frame_params` (:class:`~cddopt.model.FrameCarriage`)
``model.grid``          :func:`grid_lengths`: the grid and its midpoints (off-grid), m
``model.*``             the model stages of one radius: :func:`fe_stage` →
                        :func:`cb_stage` → :func:`fit_stage` (the payloads the pipeline
                        caches), built on :func:`fe_models` and :func:`cb_models`;
                        uncached compositions :func:`fit_radius` (the fitted LPV
                        model) and :func:`reduced_at` (Craig–Bampton models at given
                        lengths)
``trajectories.*``      :func:`reference_of`, :func:`length_of`
``controller``          :func:`controller_options` (with ``controller.drive``)
``solver``              :func:`build_simulator` (with the above)
=====================  =============================================================

Orchestration side: it may use the pydantic study, never h5py or joblib.  The physics
modules (scipy, numba) are imported inside the functions that need them, so that a
rerun served from the stage cache never loads them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from cddopt.model import BeamParameters, FrameCarriage
from cddopt.study.schema import (
    ConstantLength,
    PointToPointReference,
    PulsesReference,
    StepReference,
    Study,
    SweepLength,
    TableLength,
    Trajectory,
)

if TYPE_CHECKING:
    from cddopt.chain import BeamLPV
    from cddopt.controllers import ControllerOptions
    from cddopt.drive import Drive
    from cddopt.fem import BeamFE
    from cddopt.reduction import CBModel
    from cddopt.trajectories import PiecewiseLinear

__all__ = ["beam_params", "build_simulator", "cb_models", "cb_stage", "controller_options",
           "drive_options",
           "fe_models", "fe_stage", "fit_radius", "fit_stage", "frame_params", "grid_lengths",
           "length_of", "moving_mass", "reduced_at", "reference_of"]


# --------------------------------------------------------------------------- plant
def beam_params(study: Study) -> BeamParameters:
    """The beam, motor, clamp and gripper of ``plant.beam``."""
    return BeamParameters(**study.plant.beam.model_dump())


def frame_params(study: Study) -> FrameCarriage:
    """The frame and carriage of ``plant.frame``."""
    return FrameCarriage(**study.plant.frame.model_dump())


def moving_mass(study: Study, radius: float) -> float:
    """Rigid moving mass of the axis at beam radius ``radius`` (m), kg:
    :meth:`cddopt.model.BeamParameters.moving_mass` of ``plant.beam``."""
    return beam_params(study).moving_mass(radius)


def grid_lengths(study: Study) -> tuple[np.ndarray, np.ndarray]:
    """The fit grid of ``model.grid`` and the midpoints between its lengths (where the
    off-grid errors are measured), m."""
    g = study.model.grid
    grid = np.linspace(g.min_length, g.max_length, g.n_lengths)
    return grid, 0.5 * (grid[1:] + grid[:-1])


# --------------------------------------------------------------------------- model stages
def fe_models(study: Study, radius: float, lengths: Sequence[float]) -> list[BeamFE]:
    """FE models of ``model.fem`` at each free length (m) of ``lengths``."""
    from cddopt.fem import assemble_beam

    params = beam_params(study)
    fem = study.model.fem
    return [assemble_beam(radius, l, params, fem.n_elements, fem.theory) for l in lengths]


def cb_models(study: Study, fes: Sequence[BeamFE]) -> list[CBModel]:
    """Craig–Bampton reductions (``model.reduction``, ζ of ``plant.beam``) of FE models."""
    from cddopt.reduction import craig_bampton

    n, zeta = study.model.reduction.n_modes, study.plant.beam.damping_ratio
    return [craig_bampton(fe, n, zeta) for fe in fes]


def fe_stage(study: Study, radius: float) -> dict[str, Any]:
    """Payload of the ``fe`` stage: FE models on the grid and at its midpoints."""
    from cddopt.study.serialize import fe_to_payload

    grid, mids = grid_lengths(study)
    return {"grid": [fe_to_payload(fe) for fe in fe_models(study, radius, grid)],
            "offgrid": [fe_to_payload(fe) for fe in fe_models(study, radius, mids)]}


def cb_stage(study: Study, fe_payload: dict[str, Any]) -> dict[str, Any]:
    """Payload of the ``cb`` stage from that of the ``fe`` stage."""
    from cddopt.study.serialize import cb_to_payload, fe_from_payload

    return {part: [cb_to_payload(cb) for cb in
                   cb_models(study, [fe_from_payload(p) for p in fe_payload[part]])]
            for part in ("grid", "offgrid")}


def fit_stage(study: Study, cb_payload: dict[str, Any]) -> dict[str, Any]:
    """Payload of the ``fit`` stage from that of the ``cb`` stage: the LPV pair of
    ``model.fit``, its quality on and off the grid, the basis chosen, and the reduced
    and fixed-interface frequencies (Hz) on the grid."""
    from cddopt.chain import basis_summary
    from cddopt.lpv import fit_quality_table
    from cddopt.study.serialize import cb_from_payload, lpv_to_payload

    fit = study.model.fit
    grid = [cb_from_payload(p) for p in cb_payload["grid"]]
    off = [cb_from_payload(p) for p in cb_payload["offgrid"]]
    lpv, choice = _fit_lpv(study, grid, off)
    quality = fit_quality_table({"ag": lpv.ag, "am": lpv.am}, grid, off)
    basis = basis_summary(fit.basis, lpv,
                          max(quality[n]["offgrid_freq_rel_err"] for n in ("ag", "am")), choice)
    return {"lpv": lpv_to_payload(lpv), "quality": quality, "basis": basis,
            "reduced_hz": np.array([m.freq_hz for m in grid]),
            "fixed_interface_hz": np.array([m.fixed_interface_hz for m in grid])}


def _fit_lpv(study: Study, grid: Sequence[CBModel], off: Sequence[CBModel]):
    """The LPV pair of ``model.fit`` on the grid's CB models (``off``: the midpoints, for
    ``basis: auto``), and the basis choice: the fit stage's model, without its quality."""
    from cddopt.chain import fit_beam_lpv

    fit = study.model.fit
    return fit_beam_lpv(grid, fit.basis, fit.degree, fit.gain, off,
                        study.model.gripper_output)


def fit_radius(study: Study, radius: float) -> BeamLPV:
    """The LPV model of one radius, FE → CB → fit through the stage functions
    (uncached): the model the pipeline's designs are tuned with, bit for bit (its fit
    quality, 2/3 of the fit stage's time, is not computed: no caller of this needs it)."""
    from cddopt.study.serialize import cb_from_payload, lpv_from_payload, lpv_to_payload

    cb = cb_stage(study, fe_stage(study, radius))
    lpv, _ = _fit_lpv(study, [cb_from_payload(p) for p in cb["grid"]],
                      [cb_from_payload(p) for p in cb["offgrid"]])
    return lpv_from_payload(lpv_to_payload(lpv))


def reduced_at(study: Study, radius: float, lengths: Sequence[float]) -> list[CBModel]:
    """Craig–Bampton models of one radius at the free lengths ``lengths`` (m)."""
    return cb_models(study, fe_models(study, radius, [float(l) for l in lengths]))


# --------------------------------------------------------------------------- designs
def reference_of(tr: Trajectory) -> PiecewiseLinear:
    """The reference x_r(t) (m) of a trajectory."""
    from cddopt.trajectories import pulse_train, step_reference, table_reference

    ref = tr.reference
    if isinstance(ref, StepReference):
        return step_reference(ref.amplitude, ref.delay)
    if isinstance(ref, PulsesReference):
        return pulse_train(ref.amplitude, ref.period, ref.duty, ref.count, ref.delay)
    if isinstance(ref, PointToPointReference):
        return ref.profile()
    return table_reference(ref.times, ref.values)


def length_of(tr: Trajectory, study: Study, fixed_length: float | None
              ) -> PiecewiseLinear | float:
    """The free length l(t) (m) of a trajectory, or ``fixed_length`` held constant; a
    sweep spans the study's ``model.grid`` range."""
    from cddopt.trajectories import constant_length, table_length, varying_length

    if fixed_length is not None:
        return constant_length(fixed_length)
    g = study.model.grid
    ln = tr.length
    if isinstance(ln, SweepLength) or ln is None:
        return varying_length(tr.duration, (g.min_length, g.max_length))
    if isinstance(ln, ConstantLength):
        return constant_length(ln.length)
    assert isinstance(ln, TableLength)
    return table_length(ln.times, ln.values)


def controller_options(study: Study, kind: str, radius: float | None = None
                       ) -> ControllerOptions:
    """The PID options of the ``controller`` section for a ``kind`` ("lti" | "lpv").

    A feedforward with ``mass: moving_mass`` takes :func:`moving_mass` at ``radius`` (m),
    which must then be given.
    """
    from cddopt.controllers import ControllerOptions

    c = study.controller
    ff: dict[str, Any] = {}
    if c.feedforward is not None:
        if c.feedforward.mass == "moving_mass":
            if radius is None:
                raise ValueError("controller.feedforward.mass: moving_mass needs the radius")
            mass = moving_mass(study, radius)
        else:
            mass = float(c.feedforward.mass)
        ff = {"feedforward_mass": mass, "feedforward_viscous": c.feedforward.viscous}
    return ControllerOptions(kind=kind, derivative_omega=2 * math.pi * c.derivative_freq_hz,
                             sample_period=c.sample_period, force_limit=c.force_limit,
                             setpoint_weight_p=c.setpoint_weights.proportional,
                             setpoint_weight_d=c.setpoint_weights.derivative,
                             anti_windup=c.anti_windup, drive=drive_options(study), **ff)


def drive_options(study: Study) -> Drive:
    """The drive of the ``controller`` section (its sample period and ``drive``)."""
    from cddopt.drive import Drive, LowPass, Notch

    c, d = study.controller, study.controller.drive
    lp = None if d.lowpass is None else LowPass(d.lowpass.freq_hz, d.lowpass.damping)
    notches = tuple(Notch(n.freq_hz, n.depth_db, n.width_damping, n.scheduled)
                    for n in d.notches)
    return Drive(sample_period=c.sample_period, delay_samples=d.delay_samples,
                 current_loop_bandwidth_hz=d.current_loop_bandwidth_hz,
                 current_loop_order=d.current_loop_order, lowpass=lp, notches=notches,
                 encoder_resolution_m=d.encoder_resolution_m, noise_std_m=d.noise_std_m,
                 noise_seed=d.noise_seed)


def build_simulator(study: Study, lpv: BeamLPV, kind: str, trajectory: str,
                    fixed_length: float | None):
    """The closed-loop simulator of one design: ``solver`` of the study, its frame,
    the named trajectory (at ``fixed_length`` if given) and its controller options."""
    from cddopt.simulate import make_simulator

    tr = study.trajectories[trajectory]
    kwargs: dict[str, Any] = {}
    if study.solver.step is not None:
        kwargs["max_step"] = study.solver.step
    return make_simulator(study.solver.method, lpv, frame_params(study), reference_of(tr),
                          length_of(tr, study, fixed_length),
                          controller_options(study, kind, float(lpv.radius)),
                          tr.duration, **kwargs)
