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
from cddopt.trajectories import pulse_train, step_reference
from cddopt.tuning import (
    DEFAULT_BANDWIDTH_RANGE_HZ,
    DEFAULT_DAMPING_RANGE,
    DEFAULT_FULL_RUNS,
    DEFAULT_INTEGRAL_RATIO_RANGE,
    DEFAULT_START_BANDWIDTHS_HZ,
)

__all__ = ["Study", "Variation", "load_study", "study_problems", "varied_study", "SAFE_NAME",
           "SAFE_PATH_PART", "MAX_RADIUS_M", "MAX_SIMULATION_BYTES", "MAX_STEPS_PER_SIMULATION",
           "work_problems"]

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


Reference = Annotated[StepReference | PulsesReference | TableReference,
                      Field(discriminator="kind")]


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
                                    description="smallest position bandwidth √(K_P/m)/2π "
                                    "that counts as a position loop, Hz, (0, 1000]")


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


def work_problems(study: Study) -> list[tuple[StudyPath, str]]:
    """Refuse studies whose simulations exceed :data:`MAX_STEPS_PER_SIMULATION` steps or
    :data:`MAX_SIMULATION_BYTES` of output, before anything runs.

    The step of a simulation is the smallest of ``solver.step`` (or the fast solver's
    100 µs), ``0.65/(2π derivative_freq_hz)`` and ``controller.sample_period`` (each
    sample instant is a node of the integration grid); the output has one sample per
    100 µs.  The message gives the estimate and names the setting that sets it.
    """
    out: list[tuple[StudyPath, str]] = []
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
    h, h_path, h_why = min(candidates, key=lambda x: x[0])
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
    return out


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
    return (_name_problems(study) + _radius_problems(study) + _model_problems(study)
            + _trajectory_problems(study) + _reference_problems(study)
            + _table1_problems(study) + work_problems(study))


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
        if r > MAX_RADIUS_M:
            out.append((("radii", i), f"radius {r:g} m is above {MAX_RADIUS_M} m (a beam "
                        f"of L/r < {beam.total_length / MAX_RADIUS_M:.3g} is no longer "
                        "slender); radii are in metres — did you give mm?"))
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
