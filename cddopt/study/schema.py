"""The study file: a pydantic model of every setting, SI units, with ranges.

Every field has a type, a unit and an allowed range in its description; unknown keys
are rejected (``extra="forbid"``).  Defaults are docs/model.md §1 and the paper's studies, so
``name: x`` alone is a valid study (the paper's).  Loaded by
:func:`load_study`, which reports problems as ``file:line:col: field: message``.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Annotated, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from cddopt.drive import Drive, LowPass, Notch
from cddopt.errors import did_you_mean
from cddopt.model import (
    CATALOGUE_RADII_M,
    LENGTH_RANGE_M,
    MAX_ELEMENTS,
    NOMINAL_RADIUS_M,
    BeamParameters,
    FrameCarriage,
)
from cddopt.solvers import SolverName
from cddopt.study.codesign_schema import CodesignSection, codesign_problems
from cddopt.trajectories import point_to_point, pulse_train, step_reference
from cddopt.tuning import (
    DEFAULT_BANDWIDTH_RANGE_HZ,
    DEFAULT_DAMPING_RANGE,
    DEFAULT_FULL_RUNS,
    DEFAULT_INTEGRAL_RATIO_RANGE,
    DEFAULT_SETTLE_WINDOW,
    DEFAULT_START_BANDWIDTHS_HZ,
)
from cddopt.verdict import DEFAULT_MS_LIMIT, DEFAULT_SETTLE_BAND

__all__ = ["Study", "Variation", "load_study", "study_problems", "varied_study", "SAFE_NAME",
           "SAFE_PATH_PART", "MAX_JOBS", "MAX_RADIUS_M", "MAX_SIMULATION_BYTES",
           "MAX_STEPS_PER_SIMULATION", "MAX_STUDY_STEPS", "PLAUSIBLE", "fe_seconds",
           "length_problem", "model_solves", "plausibility_problem", "radius_problem",
           "simulation_problem", "study_jobs", "study_work", "work_problems"]

#: Names that end up in file paths: letters, digits, ``-``, ``_``, ``.`` (not leading).
SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")

#: Folder names of ``output.directory`` / ``output.cache`` (a leading '.' is allowed).
SAFE_PATH_PART = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")

PosFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]


def _is_tuple_type(annotation: object) -> bool:
    """Whether a field annotation is a tuple type (or an optional/union of one)."""
    import types
    import typing

    origin = typing.get_origin(annotation)
    if origin is tuple or annotation is tuple:
        return True
    if origin in (typing.Union, types.UnionType):
        return any(_is_tuple_type(a) for a in typing.get_args(annotation))
    if origin is typing.Annotated:
        return _is_tuple_type(typing.get_args(annotation)[0])
    return False


def _signature_default(function: object, name: str) -> object:
    """The default of argument ``name`` of ``function`` (one source for the trajectories)."""
    import inspect

    return inspect.signature(function).parameters[name].default


# The physical defaults are the model's (cddopt/model.py, cddopt/trajectories.py): the
# reasons for each value are written there, and a study file with the section omitted
# builds the same plant as the library's defaults.
_BEAM = BeamParameters()
_FRAME = FrameCarriage()


class _Model(BaseModel):
    # strict: a boolean is not a number (`n_elements: true` is not 1) and a number is
    # not a string; ints are accepted where floats are expected
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    @model_validator(mode="before")
    @classmethod
    def _lists_as_tuples(cls, data: object) -> object:
        # YAML has no tuples: a list given for a tuple-typed setting is that tuple
        # (strict mode would refuse it)
        if not isinstance(data, dict):
            return data
        out = dict(data)
        for name, f in cls.model_fields.items():
            for key in (name, f.alias):
                if key in out and isinstance(out[key], list) and _is_tuple_type(f.annotation):
                    out[key] = tuple(out[key])
        return out


class BeamSection(_Model):
    """Beam, motor, clamp and gripper (docs/model.md §1)."""

    youngs_modulus: PosFloat = Field(_BEAM.youngs_modulus, description="E, N/m², > 0")
    density: PosFloat = Field(_BEAM.density, description="ρ, kg/m³, > 0")
    poisson_ratio: float = Field(_BEAM.poisson_ratio, gt=-1.0, lt=0.5,
                                 description="ν, –, in (−1, 0.5)")
    damping_ratio: float = Field(_BEAM.damping_ratio, ge=0.0, lt=1.0,
                                 description="modal damping ratio ζ of the flexible modes, "
                                 "in [0, 1)")
    total_length: PosFloat = Field(_BEAM.total_length,
                                   description="L, total beam length, m, > 0")
    motor_mass: PosFloat = Field(_BEAM.motor_mass, description="M, X-motor mass, kg, > 0")
    clamp_stiffness: PosFloat = Field(_BEAM.clamp_stiffness,
                                      description="K, motor–clamp stiffness, N/m, > 0")
    gripper_mass: NonNegFloat = Field(_BEAM.gripper_mass,
                                      description="m_g, gripper point mass, kg, ≥ 0")


class FrameSection(_Model):
    """Frame/carriage subsystem (docs/model.md §1): ground–frame–carriage spring-dampers."""

    frame_mass: PosFloat = Field(_FRAME.frame_mass, description="frame + Y motors, kg, > 0")
    frame_stiffness: PosFloat = Field(_FRAME.frame_stiffness,
                                      description="frame to ground, N/m, > 0")
    frame_damping: NonNegFloat = Field(_FRAME.frame_damping,
                                       description="frame to ground, N s/m, ≥ 0")
    carriage_mass: PosFloat = Field(_FRAME.carriage_mass, description="carriage, kg, > 0")
    carriage_stiffness: PosFloat = Field(_FRAME.carriage_stiffness,
                                         description="carriage to frame, N/m, > 0")
    carriage_damping: NonNegFloat = Field(_FRAME.carriage_damping,
                                          description="carriage to frame, N s/m, ≥ 0")


class PlantSection(_Model):
    beam: BeamSection = Field(default_factory=BeamSection)
    frame: FrameSection = Field(default_factory=FrameSection)


class FemSection(_Model):
    n_elements: int = Field(100, ge=1, le=MAX_ELEMENTS, description=(
        f"beam elements, 1…{MAX_ELEMENTS} (the worst-case rounding error of the first "
        "frequency grows as n⁴, 4e-4 at 1000; see cddopt.model.MAX_ELEMENTS)"))
    theory: Literal["euler-bernoulli", "timoshenko"] = Field(
        "euler-bernoulli", description="beam element theory")


class ReductionSection(_Model):
    n_modes: int = Field(2, ge=1, description="fixed-interface modes kept by Craig–Bampton, "
                         "≥ 1 and < the interior DOFs (2·n_elements + 1)")


class GridSection(_Model):
    n_lengths: int = Field(20, ge=2, le=400, description="grid lengths for the fit, 2…400")
    min_length: PosFloat = Field(LENGTH_RANGE_M[0],
                                 description="shortest free length of the grid, m, > 0")
    max_length: PosFloat = Field(LENGTH_RANGE_M[1],
                                 description="longest free length of the grid, m, "
                                 "≤ total_length")


class FitSection(_Model):
    basis: str = Field("l", description="fit basis f(l): 'l' (paper), 'power:K' for l^K, or "
                       "'auto' (the candidate l^k, k in 1, -1, -1.5, -2, -2.5, -3, with the "
                       "smallest off-grid frequency error at this degree)")
    degree: int = Field(1, ge=1, le=10, description="polynomial degree in f(l), 1…10, "
                        "< n_lengths")
    gain: Literal["low-frequency", "high-frequency"] = Field(
        "low-frequency", description="fitted gain: the rigid-body gain G(0) (keeps a_g and "
        "a_m consistent) or the high-frequency gain k")

    @field_validator("basis")
    @classmethod
    def _basis(cls, v: str) -> str:
        # the syntax is Basis.parse's (one grammar for the study file and `cddopt lpv`);
        # the file keeps the text as written, so it must not need stripping
        if v == "auto":
            return v
        from cddopt.errors import ParameterError
        from cddopt.lpv import Basis  # scipy: only when a file names a basis

        try:
            if v != v.strip():
                raise ParameterError("surrounding spaces")
            Basis.parse(v)
        except ParameterError:
            raise ValueError("must be 'l', 'power:K' with K a non-zero number (e.g. "
                             f"'power:-1.5'), or 'auto'; got {v!r}") from None
        return v


class ModelSection(_Model):
    fem: FemSection = Field(default_factory=FemSection)
    reduction: ReductionSection = Field(default_factory=ReductionSection)
    grid: GridSection = Field(default_factory=GridSection)
    fit: FitSection = Field(default_factory=FitSection)
    gripper_output: Literal["relative_deflection", "paper_double_integral"] = Field(
        "relative_deflection", description="how x_g is formed (docs/model.md §2.4): "
        "'relative_deflection' x_g = x_m + d, d the elastic part of (a_g − a_m)/F_m/s² "
        "(no rigid mode, no integrator: d = 0 at rest, as for a physical beam, whatever l "
        "did); "
        "'paper_double_integral' x_g = ∬ a_g, the paper's, which keeps a velocity error "
        "once l has changed under load (0.39 mm/s after one 0.1 m move with Z moving)")


class StepReference(_Model):
    kind: Literal["step"]
    amplitude: float = Field(_signature_default(step_reference, "amplitude"),
                             allow_inf_nan=False, description="step height, m, ≠ 0")
    delay: NonNegFloat = Field(_signature_default(step_reference, "delay"),
                               description="time of the step, s, ≥ 0")


class PulsesReference(_Model):
    kind: Literal["pulses"]
    amplitude: float = Field(_signature_default(pulse_train, "amplitude"),
                             allow_inf_nan=False, description="pulse height, m, ≠ 0")
    period: PosFloat = Field(_signature_default(pulse_train, "period"),
                             description="pulse period, s, > 0")
    duty: float = Field(_signature_default(pulse_train, "duty"), gt=0.0, lt=1.0,
                        description="high fraction of a period, (0, 1)")
    count: int = Field(_signature_default(pulse_train, "count"), ge=1, le=10000,
                       description="number of pulses, 1…10000")
    delay: NonNegFloat = Field(_signature_default(pulse_train, "delay"),
                               description="first rising edge, s, ≥ 0")


class TableReference(_Model):
    kind: Literal["table"]
    times: list[NonNegFloat] = Field(description="knot times, s, ≥ 0, non-decreasing "
                                     "(repeat a time for a jump)")
    values: list[Annotated[float, Field(allow_inf_nan=False)]] = Field(
        description="reference at the knots, m")

    @model_validator(mode="after")
    def _table(self) -> TableReference:
        if len(self.times) != len(self.values) or len(self.times) < 1:
            raise ValueError("times and values must have the same, non-zero length")
        if any(b < a for a, b in zip(self.times, self.times[1:], strict=False)):
            raise ValueError("times must be non-decreasing")
        return self


class PointToPointReference(_Model):
    """A jerk-limited (S-curve) profile from 0 m through ``targets``, or back and forth
    over ``stroke`` ``count`` times (:func:`cddopt.trajectories.point_to_point`)."""

    kind: Literal["point_to_point"]
    targets: list[Annotated[float, Field(allow_inf_nan=False)]] | None = Field(
        None, min_length=1, description="positions visited in turn from 0 m, m; give "
        "either targets or stroke")
    stroke: float | None = Field(None, allow_inf_nan=False, description="back and forth "
                                 "0 → stroke → 0, m, ≠ 0; instead of targets")
    count: int = Field(1, ge=1, le=10000, description="back-and-forth cycles of a stroke, "
                       "1…10000")
    v_max: PosFloat = Field(_signature_default(point_to_point, "v_max"),
                            description="largest speed, m/s, > 0 (default: linear-motor "
                            "placement axes run at 1–3 m/s)")
    a_max: PosFloat = Field(_signature_default(point_to_point, "a_max"),
                            description="largest acceleration, m/s², > 0 (default ≈ 3 g: "
                            "0.84 kN of the 2 kN motor at 28 kg, the rest left to the PID)")
    j_max: PosFloat = Field(_signature_default(point_to_point, "j_max"),
                            description="largest jerk, m/s³, > 0 (default: a jerk phase "
                            "a_max/j_max = 30 ms, one period of the 34 Hz first beam mode)")
    dwell: NonNegFloat = Field(_signature_default(point_to_point, "dwell"),
                               description="rest at each target, s, ≥ 0 (default 0.1 s: a "
                               "pick or place plus the settling of the move)")
    delay: NonNegFloat = Field(_signature_default(point_to_point, "delay"),
                               description="rest at 0 m before the first move, s, ≥ 0")

    @model_validator(mode="after")
    def _one_path(self) -> PointToPointReference:
        if (self.targets is None) == (self.stroke is None):
            raise ValueError("give either targets or stroke")
        if self.stroke == 0:
            raise ValueError("stroke must be ≠ 0 m")
        return self

    def profile(self):
        """The :class:`~cddopt.trajectories.PointToPoint` of this section."""
        return point_to_point(self.targets, stroke=self.stroke, count=self.count,
                              v_max=self.v_max, a_max=self.a_max, j_max=self.j_max,
                              dwell=self.dwell, delay=self.delay)


Reference = Annotated[StepReference | PulsesReference | TableReference
                      | PointToPointReference, Field(discriminator="kind")]


class ConstantLength(_Model):
    kind: Literal["constant"]
    length: PosFloat = Field(description="free length, m, inside the fitted grid range")


class SweepLength(_Model):
    kind: Literal["sweep"]
    """l goes max → min → max of the grid range over the trajectory (paper Fig. 11)."""


class TableLength(_Model):
    kind: Literal["table"]
    times: list[NonNegFloat] = Field(description="knot times, s, strictly increasing")
    values: list[PosFloat] = Field(description="free length at the knots, m, inside the "
                                   "fitted grid range")

    @model_validator(mode="after")
    def _table(self) -> TableLength:
        if len(self.times) != len(self.values) or len(self.times) < 1:
            raise ValueError("times and values must have the same, non-zero length")
        if any(b <= a for a, b in zip(self.times, self.times[1:], strict=False)):
            raise ValueError("times must be strictly increasing (the length cannot jump)")
        return self


LengthTrajectory = Annotated[ConstantLength | SweepLength | TableLength,
                             Field(discriminator="kind")]


class Trajectory(_Model):
    reference: Reference
    length: LengthTrajectory | None = Field(
        None, description="length trajectory; omit for the fixed lengths of a study")
    duration: PosFloat = Field(description="simulated time, s, > 0")


def _default_trajectories() -> dict[str, Trajectory]:
    return {
        "step": Trajectory(reference=StepReference(kind="step"), duration=0.5),
        "pulses": Trajectory(reference=PulsesReference(kind="pulses"),
                             length=SweepLength(kind="sweep"), duration=2.0),
    }


class SetpointWeights(_Model):
    """Set-point weights of the 2-DOF PID; b = c = 1 is the PID on the error (docs/model.md §3)."""

    proportional: float = Field(1.0, ge=0.0, le=1.0, allow_inf_nan=False,
                                description="b, weight of r in the proportional term, "
                                "–, in [0, 1]")
    derivative: float = Field(1.0, ge=0.0, le=1.0, allow_inf_nan=False,
                              description="c, weight of r in the derivative term, –, in "
                              "[0, 1]; 0 = derivative on the measurement")


class VerdictSection(_Model):
    """When a design counts as meeting the limit (cddopt.verdict)."""

    tv_limit: float = Field(2.0, ge=1.0, le=100.0, allow_inf_nan=False,
                            description="largest TV2 that meets the limit, –, in [1, 100] "
                            "(the paper: 2)")
    reach_tolerance: float = Field(0.02, gt=0.0, le=0.5, allow_inf_nan=False,
                                   description="band around the reference every move must "
                                   "reach by the next edge, fraction of the stroke, (0, 0.5]")
    min_bandwidth_hz: float = Field(0.5, gt=0.0, le=1000.0, allow_inf_nan=False,
                                    description="smallest rigid-body P frequency √(K_P/m)/2π "
                                    "(not a loop bandwidth) that counts as a position loop, "
                                    "Hz, (0, 1000]")
    ms_limit: float = Field(DEFAULT_MS_LIMIT, ge=1.0, le=100.0, allow_inf_nan=False,
                            description="largest M_S = max|1/(1 + L)| of the drive's loop at "
                            "every frozen length that counts as robust, –, [1, 100]; "
                            "default 2 (the usual 6 dB modulus margin)")
    frozen_lengths: int = Field(21, ge=2, le=401, description="lengths of the frozen grid "
                                "over a design's length range where its margins are "
                                "computed, 2…401; default 21 (every 10 mm of the paper's "
                                "0.2 m range: the first mode moves ≤ 3 Hz between them)")
    settle_band: float = Field(DEFAULT_SETTLE_BAND, gt=0.0, le=0.1, allow_inf_nan=False,
                               description="band around a move's target in which the "
                               "gripper counts as settled (settle times; the "
                               "move_and_settle objective), m, (0, 0.1]; default 50 µm, "
                               "the placement accuracy of a chip shooter")


# The drive's defaults are the dataclass's (cddopt/drive.py, with the reason for each).
_DRIVE = Drive()
_NOTCH = Notch(freq_hz=1.0)


class LowPassSection(_Model):
    """Second-order low-pass on the PID output (cddopt.drive)."""

    freq_hz: PosFloat = Field(description="corner (natural) frequency f_f, Hz, > 0, below "
                              "the Nyquist frequency 1/(2 sample_period)")
    damping: float = Field(LowPass(1.0).damping, gt=0.0, le=1.0, allow_inf_nan=False,
                           description="ζ_f, –, (0, 1]; default 1/√2 (Butterworth)")


class NotchSection(_Model):
    """A notch on the PID output: fixed (``freq_hz``) or ``scheduled`` on the first mode
    of the LPV model at the current length (cddopt.drive)."""

    freq_hz: PosFloat | None = Field(None, description="centre frequency, Hz, > 0; null "
                                     "with scheduled: true")
    depth_db: PosFloat = Field(_NOTCH.depth_db, description="attenuation at the centre, "
                               "dB, > 0")
    width_damping: float = Field(_NOTCH.width_damping, gt=0.0, le=1.0, allow_inf_nan=False,
                                 description="ζ_p of the notch's poles, –, (0, 1]: the "
                                 "−3 dB band is about ±ζ_p·f_n")
    scheduled: bool = Field(False, description="follow the first mode of the LPV model at "
                            "the current length (freq_hz must be null)")

    @model_validator(mode="after")
    def _one_centre(self) -> NotchSection:
        if self.scheduled == (self.freq_hz is not None):
            raise ValueError("give freq_hz (Hz) or scheduled: true, not both or neither")
        return self


class DriveSection(_Model):
    """The digital drive around the PID, besides controller.sample_period (cddopt.drive):
    computation delay, current loop, filters, encoder quantisation and noise."""

    delay_samples: int = Field(_DRIVE.delay_samples, ge=0, le=100,
                               description="computation delay, whole samples, 0…100; only "
                               "with a sample_period; default 1 (read, compute, write once "
                               "per period)")
    current_loop_bandwidth_hz: PosFloat | None = Field(
        _DRIVE.current_loop_bandwidth_hz, description="−3 dB bandwidth of the current "
        "(force) loop, Hz, > 0; null = ideal force source")
    current_loop_order: Literal[1, 2] = Field(_DRIVE.current_loop_order,
                                              description="1: first-order lag; 2: "
                                              "second-order Butterworth")
    lowpass: LowPassSection | None = Field(None, description="second-order low-pass on the "
                                           "PID output; null = none")
    notches: tuple[NotchSection, ...] = Field((), description="notch filters on the PID "
                                              "output, in series")
    encoder_resolution_m: PosFloat | None = Field(
        _DRIVE.encoder_resolution_m, description="encoder quantisation step, m, > 0; null = "
        "exact")
    noise_std_m: NonNegFloat = Field(_DRIVE.noise_std_m, description="white measurement "
                                     "noise per sample, standard deviation, m, ≥ 0")
    noise_seed: int = Field(_DRIVE.noise_seed, ge=0, description="seed of the measurement "
                            "noise, ≥ 0")


class Feedforward(_Model):
    """Force feedforward F_ff = m̂ a_r + c_v v_r added to the PID (cddopt.controllers)."""

    mass: PosFloat | Literal["moving_mass"] = Field(
        "moving_mass", description="m̂, kg, > 0, or moving_mass (default: the rigid mass "
        "the motor accelerates at each design's radius, plant.beam: motor + beam + gripper)")
    viscous: NonNegFloat = Field(0.0, description="c_v, N s/m, ≥ 0 (default 0: the plant "
                                 "model has no viscous friction to compensate)")


class ControllerSection(_Model):
    derivative_freq_hz: PosFloat = Field(1000.0, description="derivative filter corner "
                                         "ω_d/2π, Hz, > 0")
    sample_period: PosFloat | None = Field(None, description="controller sample period T_s, "
                                           "s, > 0; null = continuous time")
    force_limit: PosFloat | None = Field(None, description="motor force saturation, N, > 0; "
                                         "null = none")
    setpoint_weights: SetpointWeights = Field(
        default_factory=lambda: SetpointWeights(),
        description="set-point weights b, c of the two-degree-of-freedom PID "
        "F = K_P (b r − y) + K_I ∫(r − y) + K_D s/(1 + s/ω_d) (c r − y)")
    anti_windup: bool = Field(True, description="conditional integration while F_m is "
                              "saturated (only with a force_limit); false only for comparisons")
    feedforward: Feedforward | None = Field(
        None, description="force feedforward of the reference's acceleration (and "
        "velocity), F_m = sat(F_ff + F_PID); null (default) = none, the paper's loop; a "
        "step or pulse train has no acceleration to feed forward (F_ff = 0 there)")
    drive: DriveSection = Field(default_factory=DriveSection, description="the drive around "
                                "the PID: delay, current loop, filters, encoder")


class Table1(_Model):
    """LTI PID optimised on a step at fixed lengths, nominal radius (and, for the LPV
    starts, every radius of Table IV)."""

    enabled: bool = True
    lengths: list[PosFloat] = Field([0.33, 0.43, 0.53], min_length=2,
                                    description="fixed free lengths, m, ≥ 2 distinct, inside "
                                    "the grid range")
    trajectory: str = Field("step", description="name of a trajectory in `trajectories`")


class SweepStudy(_Model):
    enabled: bool = True
    trajectory: str = Field("pulses", description="name of a trajectory in `trajectories`")


class StudiesSection(_Model):
    table1: Table1 = Field(default_factory=Table1)
    table2: SweepStudy = Field(default_factory=SweepStudy,
                               description="LTI PID on the varying-length trajectory, per radius")
    table3: SweepStudy = Field(default_factory=SweepStudy,
                               description="nominal radius: LTI vs interpolated LPV vs "
                               "optimised LPV")
    table4: SweepStudy = Field(default_factory=SweepStudy,
                               description="optimised LPV PID per radius")


#: Plant parameters a variation may scale (the numeric fields of plant.beam / plant.frame).
VARIABLE_PARAMETERS: tuple[str, ...] = (
    *(k for k in BeamSection.model_fields if k != "poisson_ratio"),
    *FrameSection.model_fields,
)


class Variation(_Model):
    """A plant variation of the robustness view: each design is re-evaluated (not
    re-tuned) on the nominal plant with these parameters scaled."""

    name: str = Field(description="variation name: letters, digits, '-', '_', '.', '+'; "
                      "1–32 chars")
    scale: dict[str, PosFloat] = Field(min_length=1, description="parameter → factor (> 0), "
                                       "e.g. {youngs_modulus: 1.1}; parameters of plant.beam "
                                       "and plant.frame")

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.+-]{0,31}", v):
            raise ValueError("must be 1–32 letters, digits, '-', '_', '.', '+', starting with a "
                             "letter or digit")
        return v

    @field_validator("scale")
    @classmethod
    def _known(cls, v: dict[str, float]) -> dict[str, float]:
        for k in v:
            if k not in VARIABLE_PARAMETERS:
                raise ValueError(f"{k!r} is not a plant parameter that can vary"
                                 f"{_suggest(k, list(VARIABLE_PARAMETERS))}; allowed: "
                                 f"{', '.join(VARIABLE_PARAMETERS)}")
        return v


class DesignSpaceSection(_Model):
    """Every radius × controller × trajectory, each design also evaluated on the plant
    variations (robustness view).  LPV schedules start, as in Table III, from LTI PIDs
    tuned on ``studies.table1`` (its lengths and trajectory) for each radius."""

    trajectories: list[str] = Field(min_length=1, max_length=20, description="names of "
                                    "trajectories in `trajectories`, distinct")
    controllers: list[Literal["lti", "lpv"]] = Field(
        ["lti", "lpv"], min_length=1, description="lti: LTI PID tuned per trajectory; lpv: "
        "interpolated and optimised LPV PID per trajectory")
    variations: list[Variation] = Field([], max_length=50, description="plant variations; "
                                        "names distinct")


class SolverSection(_Model):
    method: SolverName = Field(
        "fast", description="closed-loop solver used inside the optimisation")
    step: PosFloat | None = Field(None, description="fixed integration step, s; null = the "
                                  "solver's documented default")


Pair = tuple[PosFloat, PosFloat]


class OptimiserSection(_Model):
    """LM tuning settings (:mod:`cddopt.tuning`); the gain box and its reasons are there.

    Defaults: the box ranges of :mod:`cddopt.tuning` (``DEFAULT_*_RANGE*``); starts 5,
    15, 40 Hz (below, at half of, and inside the nominal beam's first-mode band 32–66
    Hz); one LM run from the best-screened start; ``ftol`` 1e-8 and 400 simulations —
    measured on the paper's plant (r = 0.012 m, 0.1 m pulses, force limits none, 2000 N,
    500 N): LTI tunings converged in 58–182 simulations, LPV in 117–329 (README
    "Tuning").
    """

    max_evaluations: int = Field(400, ge=10, le=100000, description="simulations per tuning, "
                                 "all starts and finite differences included, 10…100000")
    ftol: float = Field(1e-8, gt=0, lt=1, description="relative cost tolerance, (0, 1)")
    xtol: float = Field(1e-8, gt=0, lt=1, description="relative step tolerance, (0, 1)")
    fd_step: float = Field(1e-6, gt=0, lt=0.1, description="finite-difference step of the "
                           "optimiser variables (≈ relative change of a box coordinate), "
                           "(0, 0.1)")
    start_bandwidths_hz: list[PosFloat] = Field(
        list(DEFAULT_START_BANDWIDTHS_HZ), min_length=1, max_length=10,
        description="position bandwidths of the LTI starts, Hz, 1…10 values inside "
                    "bandwidth_range_hz")
    full_runs: int = Field(DEFAULT_FULL_RUNS, ge=1, le=10, description="LM runs, from the "
                           "best-screened starts, 1…number of starts")
    bandwidth_range_hz: Pair = Field(
        DEFAULT_BANDWIDTH_RANGE_HZ, description="[min, max] position bandwidth "
        "f_bw = √(K_P/m)/2π, Hz, 0 < min < max")
    damping_range: Pair = Field(
        DEFAULT_DAMPING_RANGE, description="[min, max] damping ratio ζ = K_D/(2√(m K_P)) of the "
        "rigid-body loop, 0 < min < max")
    integral_ratio_range: Pair = Field(
        DEFAULT_INTEGRAL_RATIO_RANGE, description="[min, max] integrator zero K_I/K_P over "
        "2π f_bw, 0 < min < max")
    objective: Literal["tracking", "move_and_settle"] = Field(
        "tracking", description="what LM minimises (docs/model.md §2.7): 'tracking', the "
        "paper's Σ (r − x_g)² (eq. 17); 'move_and_settle', that plus the gripper inside "
        "verdict.settle_band in the settle window of every plateau of r and TV2 ≤ "
        "verdict.tv_limit as a soft constraint")
    settle_window: float = Field(DEFAULT_SETTLE_WINDOW, gt=0.0, le=1.0, allow_inf_nan=False,
                                 description="move_and_settle: the fraction of each plateau "
                                 "of r, at its end, in which the gripper is asked inside the "
                                 "band, (0, 1]; default 0.5: the second half (the dwell), the "
                                 "first being the move's time budget")
    ms_penalty: bool = Field(False, description="add the robustness constraint M_S ≤ "
                             "verdict.ms_limit of the drive's loop at every length of the "
                             "frozen grid (verdict.frozen_lengths) as a least-squares penalty "
                             "(cddopt.tuning.RobustnessPenalty, its hinge 1 % inside the "
                             "limit); default off: the tunings are those of the objective "
                             "alone and the verdict's 'robust' condition judges them "
                             "(configs/paper.yaml turns it on)")

    @model_validator(mode="after")
    def _consistent(self) -> OptimiserSection:
        for name in ("bandwidth_range_hz", "damping_range", "integral_ratio_range"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise ValueError(f"{name} must be [min, max] with min < max, got "
                                 f"[{lo:g}, {hi:g}]")
        lo, hi = self.bandwidth_range_hz
        out = [f for f in self.start_bandwidths_hz if not lo <= f <= hi]
        if out:
            raise ValueError(f"start_bandwidths_hz must lie inside bandwidth_range_hz "
                             f"[{lo:g}, {hi:g}] Hz, got {', '.join(f'{f:g}' for f in out)}")
        if self.full_runs > len(self.start_bandwidths_hz):
            raise ValueError(f"full_runs must be 1…{len(self.start_bandwidths_hz)} (the number "
                             f"of start_bandwidths_hz), got {self.full_runs}")
        need = len(self.start_bandwidths_hz) + 7
        if self.max_evaluations < need:
            raise ValueError(f"max_evaluations must be >= {need} (one screening simulation per "
                             "start + 7 for one LM iteration of the 6 LPV gains), got "
                             f"{self.max_evaluations}")
        return self


class OutputSection(_Model):
    directory: str = Field("results/{name}", description="run folder; '{name}' is the study "
                           "name; relative to the current directory")
    cache: str = Field(".cddopt-cache", description="stage cache folder, relative to the "
                       "current directory")

    @field_validator("directory", "cache")
    @classmethod
    def _relative_inside(cls, v: str) -> str:
        parts = v.replace("{name}", "x").rstrip("/").split("/")
        if v.startswith("/") or not v.strip("/"):
            raise ValueError("must be a non-empty relative path inside the current directory "
                             "(use --out/--cache to write elsewhere)")
        for part in parts:
            if part in ("", ".", "..") or not SAFE_PATH_PART.match(part):
                raise ValueError("each folder name must be 1–64 letters, digits, '-', '_', "
                                 "'.', not '.' or '..' (use --out/--cache to write "
                                 "elsewhere)")
        return v


class Study(_Model):
    """A cddopt study (README "Quick start"). `extends: BASE` — a shipped study's name
    (`paper`, `design-space`, `smoke`, `paper-*`) or a path relative to the file — merges
    the file onto BASE: mappings key by key (a partial section changes only its keys), a
    list, a value or a mapping of another `kind` replaces BASE's; `name` is never
    inherited; an error points at the file and line that set the value."""

    name: str = Field(description="study name: letters, digits, '-', '_', '.'; 1–64 chars")
    description: str = Field("", max_length=2000)
    plant: PlantSection = Field(default_factory=PlantSection)
    radii: list[PosFloat] = Field(list(CATALOGUE_RADII_M), min_length=1, max_length=1000,
                                  description="beam radii, m, > 0, distinct")
    nominal_radius: PosFloat = Field(NOMINAL_RADIUS_M, description="radius of Tables I and "
                                     "III, m; must be one of `radii`")
    model: ModelSection = Field(default_factory=ModelSection)
    trajectories: dict[str, Trajectory] = Field(default_factory=_default_trajectories)
    controller: ControllerSection = Field(default_factory=ControllerSection)
    studies: StudiesSection = Field(default_factory=StudiesSection)
    design_space: DesignSpaceSection | None = Field(
        None, description="radius × controller × trajectory sweep with plant variations; "
        "null = the paper's tables only")
    codesign: CodesignSection | None = Field(None, description="direct co-design of radius "
                                             "and gains by NSGA-II; null = none")
    solver: SolverSection = Field(default_factory=SolverSection)
    optimiser: OptimiserSection = Field(default_factory=OptimiserSection)
    verdict: VerdictSection = Field(default_factory=VerdictSection)
    output: OutputSection = Field(default_factory=OutputSection)
    jobs: int = Field(1, ge=1, le=256, description="parallel workers, 1…256")

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        if not SAFE_NAME.match(v):
            raise ValueError("must be 1–64 characters of letters, digits, '-', '_', '.', "
                             "not starting with '.', '-' or '_' (it is used in file paths)")
        return v

    @model_validator(mode="after")
    def _consistency(self, info: ValidationInfo) -> Study:
        # load_study defers these checks to point each problem at its line
        if isinstance(info.context, dict) and info.context.get(_DEFER_CHECKS):
            return self
        problems = study_problems(self)
        if problems:
            path, message = problems[0]
            raise ValueError(f"{_dotted(path)}: {message}")
        return self

    def output_directory(self) -> Path:
        return Path(self.output.directory.replace("{name}", self.name))


_DEFER_CHECKS = "cddopt_defer_cross_field_checks"

#: Data path of a setting, e.g. ``("model", "fit", "degree")`` or ``("radii", 2)``.
StudyPath = tuple[str | int, ...]


def _dotted(path: StudyPath) -> str:
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else ("." if out else "") + str(part)
    return out


def _suggest(name: str, choices: list[str]) -> str:
    hint = did_you_mean(name, choices)
    return f"; {hint}" if hint else ""


#: Largest beam radius accepted, m.  At r = 0.1 m the 0.53 m beam has L/r = 5.3, the
#: limit of beam theory (Euler–Bernoulli and Timoshenko need a slender beam), and it
#: weighs 130 kg, five times the 25 kg X motor: no longer the flexible beam of this
#: machine.  A larger value is almost always a radius given in mm.
MAX_RADIUS_M: float = 0.1

#: Largest number of fixed integration steps per simulation.  At ~1e7 RK4 steps/s of
#: the compiled fast solver a tuning of 400 simulations of 1e8 steps would take hours;
#: the paper's studies need 2e4 (2 s at 100 µs).
MAX_STEPS_PER_SIMULATION: float = 1e8

#: Largest estimated memory of one simulation's output, bytes (2 GiB: well inside
#: what one worker of a laptop or a cluster node can hold, twice over on 2 workers).
MAX_SIMULATION_BYTES: float = 2 * 2**30

#: Bytes per output sample of a simulation: ~32 float64 signals (time, reference,
#: length, positions, encoder, force, the closed-loop states), 8 bytes each.
_BYTES_PER_SAMPLE: int = 32 * 8

#: Output (and TV) sample period of the simulations, s (``simulate.DEFAULT_OUTPUT_DT``;
#: restated here so that validation does not import the physics modules).
_OUTPUT_DT: float = 1e-4

#: Largest fixed RK4 step of the fast solver, s (``simulate.DEFAULT_STEP``), and its
#: bound from the derivative filter, ``0.65/ω_d`` (``simulate.default_step``).
_DEFAULT_STEP: float = 1e-4
_DERIVATIVE_STEP_FACTOR: float = 0.65


#: Largest number of designs (jobs) in a study.  `cddopt run --dry-run` plans and lists
#: every job (its cache key is a sha256 of its inputs): measured 0.9 s of CPU for a
#: 1386-job study (imports 0.2 s, loading 0.2 s, planning 0.2 s, the listing), so at
#: 1000 jobs the dry run stays under a second.  The shipped design-space study has 432.
MAX_JOBS: int = 1000

#: Largest number of integration steps of a whole study (every job × its simulations ×
#: the steps of each, :func:`study_work`).  The shipped design-space study plans 1.2e9
#: steps (432 jobs × up to 400 simulations) and ran in 56 s on 2 cores (README): ~1e7
#: steps per core-second, LM stopping early.  2e10 steps, 17 times that study, are then
#: up to ~30 core-minutes; a larger study is several studies.  (The default study with
#: 800 s trajectories plans 6.4e10.)
MAX_STUDY_STEPS: float = 2e10
_STEPS_PER_SECOND: float = 1e7

#: Roles whose job is one evaluation (a simulation with given gains), not a tuning.
_EVALUATION_ROLES = ("lpv_interp", "robust")


def _integration_step(study: Study) -> tuple[float, StudyPath, str]:
    """The fixed integration step of the study's simulations, s, the setting that sets it
    and its name: the smallest of ``solver.step`` (or the fast solver's 100 µs),
    ``0.65/(2π derivative_freq_hz)`` and ``controller.sample_period``."""
    c = study.controller
    candidates: list[tuple[float, StudyPath, str]] = [
        (study.solver.step if study.solver.step is not None else _DEFAULT_STEP,
         ("solver", "step"), "solver.step" if study.solver.step is not None
         else "the fast solver's largest step"),
        (_DERIVATIVE_STEP_FACTOR / (2 * math.pi * c.derivative_freq_hz),
         ("controller", "derivative_freq_hz"), "the derivative filter (0.65/ω_d)")]
    if c.sample_period is not None:
        candidates.append((c.sample_period, ("controller", "sample_period"),
                           "controller.sample_period"))
    return min(candidates, key=lambda x: x[0])


def study_jobs(study: Study) -> list[tuple[str, str, int]]:
    """``(role, trajectory name, count)`` of the jobs the study plans, counted from its
    settings alone (an upper bound of :func:`cddopt.study.pipeline.plan_study`, which
    also merges identical computations), fast for any study size."""
    st, n_radii = study.studies, len(study.radii)
    nominal_only = {"table1": st.table1.enabled, "table3": st.table3.enabled}
    lpv_radii = n_radii if st.table4.enabled else int(nominal_only["table3"])
    fixed_radii = max(lpv_radii, int(nominal_only["table1"]))
    sweep_radii = n_radii if st.table2.enabled else int(nominal_only["table3"])
    lpv_traj = (st.table4 if st.table4.enabled else st.table3).trajectory
    out = [("lti_fixed", st.table1.trajectory, fixed_radii * len(st.table1.lengths)),
           ("lti_sweep", (st.table2 if st.table2.enabled else st.table3).trajectory,
            sweep_radii),
           ("lpv_interp", lpv_traj, lpv_radii), ("lpv_opt", lpv_traj, lpv_radii)]
    ds = study.design_space
    if ds is not None:
        per_traj = ("lti" in ds.controllers) + 2 * ("lpv" in ds.controllers)
        if "lpv" in ds.controllers:
            out.append(("lti_fixed", st.table1.trajectory, n_radii * len(st.table1.lengths)))
        for name in ds.trajectories:
            out += [("lti_sweep", name, n_radii * ("lti" in ds.controllers)),
                    ("lpv_interp", name, n_radii * ("lpv" in ds.controllers)),
                    ("lpv_opt", name, n_radii * ("lpv" in ds.controllers)),
                    ("robust", name, n_radii * per_traj * len(ds.variations))]
    return [(role, name, n) for role, name, n in out if n > 0]


def study_work(study: Study) -> dict[str, float]:
    """The work of a whole study, estimated before anything runs: ``jobs``,
    ``simulations`` (a tuning counts ``optimiser.max_evaluations``, an evaluation one)
    and integration ``steps`` (each simulation's duration over the integration step);
    ``core_hours`` at the measured steps per second (:data:`MAX_STUDY_STEPS`)."""
    h = _integration_step(study)[0]
    jobs = sims = steps = 0.0
    for role, name, n in study_jobs(study):
        tr = study.trajectories.get(name)
        per_job = 1 if role in _EVALUATION_ROLES else study.optimiser.max_evaluations
        jobs += n
        sims += n * per_job
        steps += n * per_job * (tr.duration / h if tr is not None else 0.0)
    return {"jobs": jobs, "simulations": sims, "steps": steps,
            "core_hours": steps / _STEPS_PER_SECOND / 3600}


def _whole_study_problems(study: Study) -> list[tuple[StudyPath, str]]:
    """The whole study against :data:`MAX_JOBS` and :data:`MAX_STUDY_STEPS`."""
    if any(not math.isfinite(tr.duration / _integration_step(study)[0])
           for tr in study.trajectories.values()):
        return []  # reported per simulation
    w = study_work(study)
    where: StudyPath = ("design_space",) if study.design_space is not None else ("radii",)
    ds = study.design_space
    counts = (f"{len(study.radii)} radii" + (f" × {len(ds.trajectories)} trajectories × "
                                             f"{len(ds.controllers)} controllers × "
                                             f"(1 + {len(ds.variations)} variations)"
                                             if ds is not None else ""))
    if w["jobs"] > MAX_JOBS:
        return [(where, f"the study has {w['jobs']:.0f} designs ({counts}); the limit is "
                 f"{MAX_JOBS} designs per study (a dry run lists them in about a second): "
                 "split it into several studies, e.g. fewer radii each")]
    if w["steps"] > MAX_STUDY_STEPS:
        name = max(study.trajectories, key=lambda k: study.trajectories[k].duration)
        return [(("trajectories", name, "duration"),
                 f"the study would take up to {w['steps']:.3g} integration steps "
                 f"({w['jobs']:.0f} designs, {w['simulations']:.3g} simulations; about "
                 f"{w['core_hours']:.3g} core-hours at {_STEPS_PER_SECOND:.0e} steps/s); the "
                 f"limit is {MAX_STUDY_STEPS:.0e} steps per study: shorten the trajectories "
                 "(the longest is this one), lower optimiser.max_evaluations, or split the "
                 "study")]
    return []


# --------------------------------------------------------------------------- model work
#: Seconds of one FE → Craig–Bampton solve (one length) at 1000 elements, and the power
#: of the element count it grows with: measured with `cddopt modes --length 0.5` (one
#: length, 1 s of start-up taken off): 0.7 s at 300 elements, 8.5 s at 1000.
_FE_SECONDS_1000: float = 8.5
_FE_POWER: float = 2.3
#: Estimated model time (s) above which a command says how long it will take before it
#: starts, and the time above which `modes`/`lpv` refuse (an hour: a study, with its
#: cache, is the place for such meshes).
FE_NOTE_SECONDS: float = 10.0
MAX_INTERACTIVE_SECONDS: float = 3600.0


def fe_seconds(n_elements: int, n_solves: int) -> float:
    """Estimated seconds of ``n_solves`` FE → CB solves of ``n_elements`` elements."""
    return n_solves * _FE_SECONDS_1000 * (n_elements / 1000) ** _FE_POWER


def model_solves(study: Study) -> int:
    """FE → CB solves of a study's model stages: every radius and plant variation, on the
    grid lengths and the off-grid midpoints."""
    plants = len(study.radii) * (1 + (len(study.design_space.variations)
                                      if study.design_space is not None else 0))
    return plants * (2 * study.model.grid.n_lengths - 1)


def simulation_problem(duration: float, step: float, output_dt: float) -> str | None:
    """Why one simulation of ``duration`` s at integration ``step`` s with output every
    ``output_dt`` s is too large (:data:`MAX_STEPS_PER_SIMULATION`,
    :data:`MAX_SIMULATION_BYTES`; the rule of the study file, for `cddopt simulate`)."""
    steps = duration / step if step > 0 else math.inf
    mem = duration / output_dt * _BYTES_PER_SAMPLE if output_dt > 0 else math.inf
    if not steps <= MAX_STEPS_PER_SIMULATION:
        return (f"a simulation of {duration:g} s at a step of {step:.3g} s would take "
                f"{steps:.3g} integration steps; the limit is {MAX_STEPS_PER_SIMULATION:.0e}")
    if not mem <= MAX_SIMULATION_BYTES:
        return (f"a simulation of {duration:g} s with an output every {output_dt:.3g} s would "
                f"need about {mem / 2**30:.3g} GiB ({duration / output_dt:.3g} samples of "
                f"{_BYTES_PER_SAMPLE} bytes); the limit is {MAX_SIMULATION_BYTES / 2**30:g} GiB")
    return None


# --------------------------------------------------------------------------- plausibility
#: Physically plausible ranges of the plant parameters: (lowest, highest, unit, reason).
#: Outside them a value is a typo or a unit slip, not a machine (the checks name the
#: setting and say why); the defaults (docs/model.md §1) sit well inside each.
PLAUSIBLE: dict[str, tuple[float, float, str, str]] = {
    "youngs_modulus": (1e8, 2e12, "N/m²", "from stiff polymers (~1e9) to diamond (1.2e12); "
                       "E is in Pa — did you give GPa or MPa?"),
    "density": (100.0, 25000.0, "kg/m³", "from foams (~100) to osmium (22600); did you give "
                "g/cm³?"),
    "total_length": (0.01, 10.0, "m", "a beam on a pick-and-place axis; lengths are in "
                     "metres — did you give mm?"),
    "motor_mass": (0.01, 1e4, "kg", "a linear motor's moving mass; did you give g?"),
    "clamp_stiffness": (1e2, 1e13, "N/m", "a bolted steel clamp is ~1e8–1e11; above 1e13 it "
                        "is rigid to double precision"),
    "gripper_mass": (0.0, 1e3, "kg", "a gripper point mass; did you give g?"),
    "frame_mass": (0.01, 1e5, "kg", "a machine frame; did you give g?"),
    "frame_stiffness": (1.0, 1e13, "N/m", "a machine frame's mounting"),
    "frame_damping": (0.0, 1e9, "N s/m", "a machine frame's mounting"),
    "carriage_mass": (0.01, 1e4, "kg", "a carriage; did you give g?"),
    "carriage_stiffness": (1.0, 1e13, "N/m", "a carriage guide"),
    "carriage_damping": (0.0, 1e9, "N s/m", "a carriage guide"),
    "derivative_freq_hz": (1e-3, 1e6, "Hz", "a derivative filter above 1 MHz is beyond any "
                           "servo drive (and needs integration steps below 0.1 µs)"),
    "force_limit": (10.0, 1e7, "N", "below 10 N a 28 kg axis barely moves (is it in kN? "
                    "force_limit is in N, e.g. 2000 for 2 kN); above 10 MN no linear motor"),
    "amplitude": (1e-6, 10.0, "m", "a move of the X axis, 1 µm to 10 m (not 0); lengths are "
                  "in metres — did you give mm?"),
    "gain": (0.0, 1e15, "SI", "a PID gain in N/m, N/(m s) or N s/m; above 1e15 the loop "
             "overflows double precision within one step"),
}


def plausibility_problem(name: str, value: float, what: str | None = None) -> str | None:
    """Why ``value`` of the quantity ``name`` (a key of :data:`PLAUSIBLE`; its magnitude
    for amplitudes and gains) is not plausible, or None.  The one rule of the study file
    and the command-line options."""
    lo, hi, unit, reason = PLAUSIBLE[name]
    v = abs(value) if name in ("amplitude", "gain") else value
    if math.isfinite(v) and lo <= v <= hi:
        return None
    shown = f"{name if what is None else what} ".lstrip()
    return (f"{shown}{value:g} {unit} is outside the plausible range [{lo:g}, {hi:g}] {unit}: "
            f"{reason}")


def radius_problem(value: float, what: str = "radius",
                   total_length: float = _BEAM.total_length) -> str | None:
    """Why a beam radius (m) is not plausible: above :data:`MAX_RADIUS_M` (a radius in mm?)
    or below 0.1 mm (the same rule for the study's radii and every ``--radius``)."""
    if math.isfinite(value) and 1e-4 <= value <= MAX_RADIUS_M:
        return None
    if math.isfinite(value) and value > MAX_RADIUS_M:
        return (f"{what} {value:g} m is above {MAX_RADIUS_M} m (a beam of L/r < "
                f"{total_length / MAX_RADIUS_M:.3g} is no longer slender); radii are in "
                "metres — did you give mm?")
    return f"{what} {value:g} m is outside [0.0001, {MAX_RADIUS_M}] m (0.1 mm to 100 mm)"


def length_problem(value: float, total: float, what: str = "length") -> str | None:
    """Why a free length (m) of a beam of ``total`` m is not plausible: in (0, total]; a
    "did you give mm?" hint when it is longer (the rule of every length option)."""
    if math.isfinite(value) and 0 < value <= total * (1 + 1e-12):
        return None
    hint = (" (outside the range of the beam's length; lengths are in metres — did you "
            "give mm?)") if math.isfinite(value) and value > total else ""
    return f"{what} must be in (0, {total:g}] m, got {value:g}{hint}"


def _plausibility_problems(study: Study) -> list[tuple[StudyPath, str]]:
    """Every plant parameter, the controller's filter and force limit, and every
    trajectory's amplitude and delays against :data:`PLAUSIBLE` and the duration."""
    out: list[tuple[StudyPath, str]] = []
    for section, values in (("beam", study.plant.beam), ("frame", study.plant.frame)):
        for k, v in values.model_dump().items():
            if k in PLAUSIBLE and (msg := plausibility_problem(k, v, "")):
                out.append((("plant", section, k), msg))
    c = study.controller
    for k in ("derivative_freq_hz", "force_limit"):
        v = getattr(c, k, None)
        if isinstance(v, int | float) and (msg := plausibility_problem(k, v, "")):
            out.append((("controller", k), msg))
    for name, tr in study.trajectories.items():
        ref = tr.reference
        base: StudyPath = ("trajectories", name, "reference")
        amplitude = getattr(ref, "amplitude", None)
        if isinstance(amplitude, int | float) and \
                (msg := plausibility_problem("amplitude", amplitude, "")):
            out.append(((*base, "amplitude"), msg))
        for i, v in enumerate(getattr(ref, "values", None) or ()):
            if abs(v) > PLAUSIBLE["amplitude"][1]:
                out.append(((*base, "values", i), plausibility_problem("amplitude", v, "") or ""))
        delay = getattr(ref, "delay", None)
        if isinstance(delay, int | float) and delay >= tr.duration:
            out.append(((*base, "delay"), f"{delay:g} s is not before the end of the "
                        f"trajectory (duration {tr.duration:g} s): the reference would never "
                        "move"))
    return out


def work_problems(study: Study) -> list[tuple[StudyPath, str]]:
    """Refuse studies whose simulations exceed :data:`MAX_STEPS_PER_SIMULATION` steps or
    :data:`MAX_SIMULATION_BYTES` of output, before anything runs.

    The step of a simulation is the smallest of ``solver.step`` (or the fast solver's
    100 µs), ``0.65/(2π derivative_freq_hz)`` and ``controller.sample_period`` (each
    sample instant is a node of the integration grid); the output has one sample per
    100 µs.  The message gives the estimate and names the setting that sets it.
    """
    out: list[tuple[StudyPath, str]] = []
    h, h_path, h_why = _integration_step(study)
    for name, tr in study.trajectories.items():
        steps = tr.duration / h
        n_out = tr.duration / _OUTPUT_DT
        mem = n_out * _BYTES_PER_SAMPLE
        if steps > MAX_STEPS_PER_SIMULATION:
            culprit = ("trajectories", name, "duration") if h >= _DEFAULT_STEP * 0.999 \
                else h_path
            out.append((culprit, f"a simulation of trajectory {name!r} would take "
                        f"{steps:.3g} integration steps ({tr.duration:g} s at a step of "
                        f"{h:.3g} s, set by {h_why}); the limit is "
                        f"{MAX_STEPS_PER_SIMULATION:.0e} steps per simulation"))
        elif mem > MAX_SIMULATION_BYTES:
            out.append((("trajectories", name, "duration"), f"a simulation of "
                        f"{tr.duration:g} s would need about {mem / 2**30:.3g} GiB "
                        f"({n_out:.3g} output samples of {_BYTES_PER_SAMPLE} bytes); the "
                        f"limit is {MAX_SIMULATION_BYTES / 2**30:g} GiB, i.e. a duration of "
                        f"at most {MAX_SIMULATION_BYTES / _BYTES_PER_SAMPLE * _OUTPUT_DT:.0f} s"))
    return out or _whole_study_problems(study)


def study_problems(study: Study) -> list[tuple[StudyPath, str]]:
    """Checks that involve several settings, each with the path of the value at fault.

    Parameters
    ----------
    study : Study
        A study whose fields passed their own (single-field) validation.

    Returns
    -------
    list of (path, message)
        Empty when the study is consistent.  ``path`` is the data path of the
        offending value, used by :func:`load_study` to report its line.
    """
    implausible = _plausibility_problems(study)
    return (_name_problems(study) + _radius_problems(study) + _model_problems(study)
            + _trajectory_problems(study) + _profile_problems(study)
            + _reference_problems(study)
            + _table1_problems(study) + _drive_problems(study) + implausible
            + _design_problems(study)
            # the work is estimated from plausible values only (ω_d = 1e308 would divide by 0)
            + ([] if implausible else work_problems(study)
               + codesign_problems(study, MAX_RADIUS_M)))


def _design_problems(study: Study) -> list[tuple[StudyPath, str]]:
    """A study must ask for at least one design (a table or the design space)."""
    st = study.studies
    if study.design_space is None and not any(
            getattr(st, k).enabled for k in ("table1", "table2", "table3", "table4")):
        return [(("studies",), "every table is disabled and there is no design_space: the "
                 "study asks for no design; enable a table or add a design_space")]
    return []


def _drive_problems(study: Study) -> list[tuple[StudyPath, str]]:
    """Filters at or above the Nyquist frequency of ``controller.sample_period``; drive
    settings a continuous controller cannot take.  (Every solver runs the drive; the
    co-simulation of a study exchanges at its default macro step, the sample period,
    which divides it: :class:`cddopt.fixed_step.CosimSimulator`.)"""
    ts = study.controller.sample_period
    if ts is None:
        d = study.controller.drive
        sampled_only = [k for k, on in (("lowpass", d.lowpass is not None),
                                        ("notches", bool(d.notches)),
                                        ("encoder_resolution_m",
                                         d.encoder_resolution_m is not None),
                                        ("noise_std_m", d.noise_std_m > 0)) if on]
        return [(("controller", "drive", k), "a continuous controller takes a drive with "
                 "a current loop only: set controller.sample_period for filters, "
                 "quantisation and noise") for k in sampled_only]
    d, nyq = study.controller.drive, 0.5 / ts
    base: StudyPath = ("controller", "drive")
    out: list[tuple[StudyPath, str]] = []
    if d.lowpass is not None and d.lowpass.freq_hz >= nyq:
        out.append(((*base, "lowpass", "freq_hz"), f"{d.lowpass.freq_hz} Hz must be below "
                    f"the Nyquist frequency 1/(2 sample_period) = {nyq:g} Hz"))
    for i, n in enumerate(d.notches):
        if n.freq_hz is not None and n.freq_hz >= nyq:
            out.append(((*base, "notches", i, "freq_hz"), f"{n.freq_hz} Hz must be below "
                        f"the Nyquist frequency 1/(2 sample_period) = {nyq:g} Hz"))
    return out


def _name_problems(study: Study) -> list[tuple[StudyPath, str]]:
    """Trajectory names that are not safe file-name parts."""
    out: list[tuple[StudyPath, str]] = []
    for name in study.trajectories:
        if not SAFE_NAME.match(name):
            out.append((("trajectories", name), f"trajectory name {name!r} must be 1–64 "
                        "letters, digits, '-', '_', '.', not starting with '.', '-' or '_' "
                        "(it is used in file paths)"))
    return out


def _radius_problems(study: Study) -> list[tuple[StudyPath, str]]:
    """Radii above the slender-beam limit or repeated, and a nominal radius not among them."""
    out: list[tuple[StudyPath, str]] = []
    beam = study.plant.beam
    seen: set[float] = set()
    for i, r in enumerate(study.radii):
        if msg := radius_problem(r, total_length=beam.total_length):
            out.append((("radii", i), msg))
        if r in seen:
            out.append((("radii", i), f"radius {r} m appears twice; radii must be distinct"))
        seen.add(r)
    if study.nominal_radius > MAX_RADIUS_M:
        out.append((("nominal_radius",), f"{study.nominal_radius:g} m is above "
                    f"{MAX_RADIUS_M} m; radii are in metres — did you give mm?"))
    elif study.nominal_radius not in study.radii:
        out.append((("nominal_radius",), f"{study.nominal_radius} m is not one of radii "
                    f"{study.radii}"))
    return out


def _model_problems(study: Study) -> list[tuple[StudyPath, str]]:
    """The length grid against the beam, the fit degree against it, n_modes against the mesh."""
    out: list[tuple[StudyPath, str]] = []
    beam = study.plant.beam
    g = study.model.grid
    if not g.min_length < g.max_length:
        out.append((("model", "grid", "min_length"), f"need 0 < min_length < max_length, got "
                    f"[{g.min_length}, {g.max_length}] m"))
    if g.max_length > beam.total_length * (1 + 1e-12):
        out.append((("model", "grid", "max_length"), f"{g.max_length} m is longer than the beam: "
                    f"need max_length <= plant.beam.total_length ({beam.total_length} m); "
                    "lengths are in metres — did you give mm?"))
    if study.model.fit.degree >= g.n_lengths:
        out.append((("model", "fit", "degree"), f"a degree-{study.model.fit.degree} fit needs "
                    f"at least {study.model.fit.degree + 1} grid lengths, "
                    f"model.grid.n_lengths is {g.n_lengths}"))
    n_interior = 2 * study.model.fem.n_elements + 1
    if study.model.reduction.n_modes >= n_interior:
        out.append((("model", "reduction", "n_modes"), f"must be < the {n_interior} interior "
                    f"DOFs of {study.model.fem.n_elements} elements, got "
                    f"{study.model.reduction.n_modes}"))
    return out


def _outside(study: Study, v: float) -> bool:
    """The length ``v`` (m) leaves the fitted range (to 1e-12 m)."""
    g = study.model.grid
    return not g.min_length - 1e-12 <= v <= g.max_length + 1e-12


def _mm_hint(study: Study, v: float) -> str:
    """A "did you give mm?" tail when the length ``v`` (m) is longer than the beam."""
    total = study.plant.beam.total_length
    return (f"; it is longer than the beam ({total} m): lengths are in "
            "metres — did you give mm?") if v > total else ""


def _trajectory_problems(study: Study) -> list[tuple[StudyPath, str]]:
    """Trajectory lengths outside the fitted range, sample periods not shorter than a run."""
    out: list[tuple[StudyPath, str]] = []
    lo, hi = study.model.grid.min_length, study.model.grid.max_length
    ts = study.controller.sample_period
    for name, tr in study.trajectories.items():
        base: StudyPath = ("trajectories", name)
        if isinstance(tr.length, ConstantLength) and _outside(study, tr.length.length):
            out.append(((*base, "length", "length"), f"{tr.length.length} m leaves the fitted "
                        f"length range [{lo}, {hi}] m{_mm_hint(study, tr.length.length)}"))
        elif isinstance(tr.length, TableLength):
            for i, v in enumerate(tr.length.values):
                if _outside(study, v):
                    out.append(((*base, "length", "values", i), f"{v} m leaves the fitted "
                                f"length range [{lo}, {hi}] m{_mm_hint(study, v)}"))
        if ts is not None and ts >= tr.duration:
            out.append((("controller", "sample_period"), f"{ts} s is not shorter than "
                        f"trajectories.{name}.duration {tr.duration} s"))
    return out


def _profile_problems(study: Study) -> list[tuple[StudyPath, str]]:
    """Point-to-point profiles that cannot be built, or whose peak feedforward force
    m̂ |a_r| + c_v |v_r| exceeds ``controller.force_limit`` (m̂ the feedforward mass, or
    the moving mass of the heaviest radius: the force a rigid axis needs to follow r)."""
    from cddopt.errors import ParameterError

    out: list[tuple[StudyPath, str]] = []
    c = study.controller
    ff = c.feedforward
    beam = BeamParameters(**study.plant.beam.model_dump())
    if ff is not None and ff.mass != "moving_mass":
        mass, who = float(ff.mass), "controller.feedforward.mass"
    else:  # (a radius above the slender-beam limit is refused by _radius_problems)
        sane = [r for r in study.radii if r <= MAX_RADIUS_M]
        if not sane:
            return out
        r_max = max(sane)
        mass, who = beam.moving_mass(r_max), f"the moving mass at r = {r_max:g} m"
    visc = ff.viscous if ff is not None else 0.0
    for name, tr in study.trajectories.items():
        ref = tr.reference
        if not isinstance(ref, PointToPointReference):
            continue
        base: StudyPath = ("trajectories", name, "reference")
        try:
            prof = ref.profile()
        except ParameterError as exc:
            out.append((base, str(exc)))
            continue
        a_pk = float(max(abs(prof.acceleration(prof.times)).max(), 0.0))
        v_pk = float(abs(prof.velocity(prof.times)).max())
        peak = mass * a_pk + visc * v_pk
        if c.force_limit is not None and peak > c.force_limit:
            out.append(((*base, "a_max"), f"peak feedforward force {peak:.4g} N "
                        f"(m̂ = {mass:.4g} kg, {who}, × peak acceleration {a_pk:.4g} m/s² "
                        f"of a_max {ref.a_max:g}" + (f", + c_v {visc:g} N s/m × "
                                                      f"{v_pk:.4g} m/s" if visc else "")
                        + f") exceeds controller.force_limit {c.force_limit:g} N; need "
                        f"a_max ≤ {(c.force_limit - visc * v_pk) / mass:.4g} m/s²"))
    return out


def _reference_problems(study: Study) -> list[tuple[StudyPath, str]]:
    """Tables and design space naming unknown or repeated trajectories, repeated variations."""
    out: list[tuple[StudyPath, str]] = []
    studies = study.studies
    names = sorted(study.trajectories)
    for key in ("table1", "table2", "table3", "table4"):
        st = getattr(studies, key)
        if st.enabled and st.trajectory not in study.trajectories:
            out.append((("studies", key, "trajectory"), f"{st.trajectory!r} is not a trajectory "
                        f"(have {names}){_suggest(st.trajectory, names)}"))
    ds = study.design_space
    if ds is not None:
        for i, name in enumerate(ds.trajectories):
            if name not in study.trajectories:
                out.append((("design_space", "trajectories", i), f"{name!r} is not a trajectory "
                            f"(have {names}){_suggest(name, names)}"))
            elif name in ds.trajectories[:i]:
                out.append((("design_space", "trajectories", i), f"{name!r} appears twice"))
        if "lpv" in ds.controllers and studies.table1.trajectory not in study.trajectories:
            out.append((("studies", "table1", "trajectory"), "the LPV designs of design_space "
                        f"start from LTI tunings on this trajectory; {studies.table1.trajectory!r}"
                        f" is not one (have {names})"))
        seen_names: set[str] = set()
        for i, v in enumerate(ds.variations):
            if v.name in seen_names:
                out.append((("design_space", "variations", i, "name"), f"{v.name!r} appears "
                            "twice; variation names must be distinct"))
            seen_names.add(v.name)
            out += _variation_problems(study, v, ("design_space", "variations", i, "scale"))
    return out


def _table1_problems(study: Study) -> list[tuple[StudyPath, str]]:
    """Table I lengths: at least two distinct, each inside the fitted range."""
    out: list[tuple[StudyPath, str]] = []
    lo, hi = study.model.grid.min_length, study.model.grid.max_length
    t1 = study.studies.table1
    if len(set(t1.lengths)) < 2:
        out.append((("studies", "table1", "lengths"), "need at least 2 distinct lengths"))
    for i, v in enumerate(t1.lengths):
        if _outside(study, v):
            out.append((("studies", "table1", "lengths", i), f"{v} m is outside the fitted "
                        f"length range [{lo}, {hi}] m{_mm_hint(study, v)}"))
    return out


def varied_plant(study: Study, variation: Variation) -> PlantSection:
    """The plant section with the variation's factors applied (validated)."""
    beam = study.plant.beam.model_dump()
    frame = study.plant.frame.model_dump()
    for k, f in variation.scale.items():
        (beam if k in beam else frame)[k] *= f
    return PlantSection(beam=BeamSection(**beam), frame=FrameSection(**frame))


def varied_study(study: Study, variation: Variation) -> Study:
    """The study with the varied plant (the model stages then get their own cache keys)."""
    return study.model_copy(update={"plant": varied_plant(study, variation)})


def _variation_problems(study: Study, variation: Variation, path: StudyPath
                        ) -> list[tuple[StudyPath, str]]:
    try:
        plant = varied_plant(study, variation)
    except ValidationError as exc:
        err = exc.errors()[0]
        field_name = str(err["loc"][-1]) if err["loc"] else "?"
        return [((*path, field_name), f"the varied value leaves the allowed range: "
                 f"{err['msg']}")]
    g = study.model.grid
    if g.max_length > plant.beam.total_length * (1 + 1e-12):
        return [((*path, "total_length"), f"the varied beam ({plant.beam.total_length} m) is "
                 f"shorter than model.grid.max_length ({g.max_length} m)")]
    return []


def load_study(path: str | Path) -> Study:
    """Load and validate a study file (errors name file, line, column and field).

    ``path`` may name a shipped study (``paper``); a file with ``extends: BASE`` is
    merged onto BASE (:func:`cddopt.study.loader.load_extended`: a partial section
    changes only its own keys), and a bad value points at the file that set it.
    Every problem, including those between settings (:func:`study_problems`),
    is reported as ``file:line:col: dotted.path: message``.

    Raises
    ------
    StudyFileError
        The file cannot be read or parsed, or a setting is invalid.
    """
    from cddopt.study.errors import StudyFileError
    from cddopt.study.loader import format_validation_error, load_extended
    from cddopt.study.shipped import resolve_extends, study_argument

    loaded = load_extended(study_argument(Path(path)), resolve_extends)
    try:
        study = Study.model_validate(loaded.data, context={_DEFER_CHECKS: True})
    except ValidationError as exc:
        raise format_validation_error(exc, loaded, Study) from None
    problems = study_problems(study)
    if not problems:
        return study
    located = sorted(((loaded.locations.position(p) or (0, 0)), str(loaded.error(p, m)))
                     for p, m in problems)
    n = len(located)
    header = "" if n == 1 else f"{loaded.source}: {n} problems in the study file:\n"
    raise StudyFileError(header + "\n".join(text for _, text in located))
