"""The ``codesign:`` section of a study file: beam and controller chosen together.

The problem the co-design driver (:mod:`cddopt.study.codesign_run`) solves with
NSGA-II: the variables (beam radius, PID gains in the tuner's box, optionally the
motor's peak force), two or more objectives out of :data:`cddopt.codesign.OBJECTIVES`,
the verdict as constraints, the algorithm's population, generations and seed.

Imported by :mod:`cddopt.study.schema` (the ``Study.codesign`` field and, through
:func:`codesign_problems`, the cross-field checks), so it imports nothing of it: the
base model below has the schema's configuration (unknown keys rejected, frozen, strict).
The physics names (objective names and units) come from :mod:`cddopt.codesign`.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from cddopt.codesign import OBJECTIVES
from cddopt.errors import did_you_mean

__all__ = ["CodesignSection", "ForceRange", "RadiusSpace", "codesign_problems",
           "codesign_work", "plan_lines", "MAX_CODESIGN_SIMULATIONS", "MAX_CODESIGN_MODELS"]

_Pos = Annotated[float, Field(gt=0, allow_inf_nan=False)]

#: Largest number of closed-loop simulations of one co-design run (population ×
#: generations × controllers × plants).  At ~5 ms per 2 s simulation (batched, one
#: core) 2e5 simulations are ~17 min on one core: the size of a study one waits for.
MAX_CODESIGN_SIMULATIONS: int = 200_000

#: Largest number of distinct beam models (FE → CB → fit, ~0.5 s each with the paper's
#: 100 elements and 20 lengths) a co-design run may build: 500 is ~4 min of model work.
MAX_CODESIGN_MODELS: int = 500


class _Model(BaseModel):
    # the configuration of cddopt.study.schema._Model (not imported: no import cycle)
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class RadiusSpace(_Model):
    """The beam radius as a design variable.

    ``continuous``: any radius in [min, max] (each visited radius gets its own FE → CB
    → fit model); ``snapped``: the radius rounded to the nearest multiple of ``step``
    inside [min, max] (a manufacturable step; the models of the grid are built once
    and kept in the stage cache); ``catalogue``: one of ``values``.
    """

    kind: Literal["continuous", "snapped", "catalogue"] = Field(
        "snapped", description="continuous | snapped (to `step`) | catalogue (`values`)")
    min: _Pos | None = Field(0.008, description="smallest radius, m, > 0 (continuous, "
                             "snapped); 8 mm: the design space's thinnest beam, first mode "
                             "~25 Hz at 0.53 m")
    max: _Pos | None = Field(0.024, description="largest radius, m, > min (continuous, "
                             "snapped); 24 mm: the design space's thickest beam, 2.2× the "
                             "moving mass of the 8 mm one")
    step: _Pos | None = Field(0.0005, description="manufacturable step of the radius, m "
                              "(snapped); 0.5 mm: the diameter step of standard ground "
                              "steel bar (1 mm)")
    values: list[_Pos] | None = Field(None, description="catalogue radii, m (catalogue); "
                                      "null = the study's `radii`")

    @model_validator(mode="after")
    def _box(self) -> RadiusSpace:
        if self.kind == "catalogue":
            if self.values is not None and len(self.values) == 0:
                raise ValueError("values: the catalogue is empty (give at least one radius "
                                 "or null for the study's radii)")
            return self
        if self.min is None or self.max is None:
            raise ValueError(f"a {self.kind} radius needs min and max (m)")
        if not self.min < self.max:
            raise ValueError(f"need min < max, got [{self.min:g}, {self.max:g}] m (an empty "
                             "box)")
        if self.kind == "snapped":
            if self.step is None:
                raise ValueError("a snapped radius needs step (m)")
            if math.floor(self.max / self.step + 1e-9) < math.ceil(self.min / self.step
                                                                   - 1e-9):
                raise ValueError(f"no multiple of step {self.step:g} m lies in [{self.min:g}, "
                                 f"{self.max:g}] m (an empty box)")
        return self


class ForceRange(_Model):
    """The motor's peak force as a design variable (motor sizing)."""

    min: _Pos = Field(description="smallest peak force, N, > 0")
    max: _Pos = Field(description="largest peak force, N, > min")

    @model_validator(mode="after")
    def _box(self) -> ForceRange:
        if not self.min < self.max:
            raise ValueError(f"need min < max, got [{self.min:g}, {self.max:g}] N (an empty "
                             "box)")
        return self


class CodesignSection(_Model):
    """Direct strategy: radius and PID gains optimised together by NSGA-II (pymoo).

    The gains live in the tuner's box (``optimiser.bandwidth_range_hz``,
    ``damping_range``, ``integral_ratio_range``) of each design's moving mass, mapped as
    :class:`cddopt.tuning.GainBox` maps them; an LPV PID has the box coordinates at both
    ends of the length range.  The constraints are the verdict (``verdict`` section).
    """

    controllers: list[Literal["lti", "lpv"]] = Field(
        ["lti", "lpv"], min_length=1, max_length=2,
        description="PIDs to co-design, one front each: lti (3 gains) | lpv (6 gains)")
    trajectory: str = Field("pulses", description="name of a trajectory in `trajectories`; "
                            "the designs are simulated on it")
    radius: RadiusSpace = Field(default_factory=RadiusSpace)
    force_limit: ForceRange | None = Field(
        None, description="motor peak force as a variable, N; null = the study's "
        "controller.force_limit for every design")
    objectives: list[str] = Field(
        ["rms_error", "rms_force", "beam_mass"],
        description="two or more of " + ", ".join(
            f"{k} ({v.label}, {v.unit})" for k, v in OBJECTIVES.items())
        + "; all minimised")
    robust: bool = Field(False, description="objectives and constraints as the worst over "
                         "the nominal plant and every design_space variation")
    population: int = Field(24, ge=4, le=2000, description="NSGA-II population, 4…2000 "
                            "(24: 4 catalogue radii × 2 sequential designs leave 16 "
                            "space-filling ones)")
    generations: int = Field(12, ge=1, le=10000, description="NSGA-II generations, "
                             "1…10000 (the first holds the sequential designs and the "
                             "space-filling sample; 12 × 24 designs are ~300 simulations "
                             "per controller, seconds of work: raise it while the "
                             "hypervolume table still grows)")
    seed: int = Field(1, ge=0, le=2**32 - 1, description="random seed of the sample and "
                      "of NSGA-II, 0…2³²−1")
    sequential: bool = Field(True, description="put the sequential designs (catalogue × "
                             "LM: the tuned Tables II and IV designs of this study) in the "
                             "first generation")

    @field_validator("objectives")
    @classmethod
    def _objectives(cls, v: list[str]) -> list[str]:
        for name in v:
            if name not in OBJECTIVES:
                hint = did_you_mean(name, list(OBJECTIVES))
                raise ValueError(f"unknown objective {name!r}" + (f"; {hint}" if hint else "")
                                 + f"; allowed: {', '.join(OBJECTIVES)}")
        if len(set(v)) != len(v):
            raise ValueError("an objective appears twice")
        if len(v) < 2:
            raise ValueError(f"need two or more objectives (a front), got {len(v)}")
        return v

    @field_validator("controllers")
    @classmethod
    def _distinct(cls, v: list[str]) -> list[str]:
        if len(set(v)) != len(v):
            raise ValueError("a controller appears twice")
        return v


Path_ = tuple[str | int, ...]


def catalogue_radii(study: Any) -> list[float]:
    """The catalogue of a ``catalogue`` radius: its values, or the study's radii."""
    rs = study.codesign.radius
    return list(rs.values) if rs.values is not None else list(study.radii)


def codesign_problems(study: Any, max_radius: float) -> list[tuple[Path_, str]]:
    """Checks of the ``codesign`` section against the rest of the study (the trajectory,
    the radius limit ``max_radius`` (m, the schema's), the work bound), each with the path
    of the value at fault."""
    cd = study.codesign
    if cd is None:
        return []
    out: list[tuple[Path_, str]] = []
    names = sorted(study.trajectories)
    if cd.trajectory not in study.trajectories:
        hint = did_you_mean(cd.trajectory, names)
        out.append((("codesign", "trajectory"), f"{cd.trajectory!r} is not a trajectory "
                    f"(have {names})" + (f"; {hint}" if hint else "")))
    rs = cd.radius
    top = max(catalogue_radii(study)) if rs.kind == "catalogue" else rs.max
    if top is not None and top > max_radius:
        out.append((("codesign", "radius", "values" if rs.kind == "catalogue" else "max"),
                    f"{top:g} m is above {max_radius:g} m; radii are in metres — did you "
                    "give mm?"))
    out += _work_problems(study)
    return out


def codesign_work(study: Any) -> dict[str, int]:
    """The co-design run's size before it runs: ``plants`` (nominal + variations when
    robust), ``simulations`` (population × generations × controllers × plants),
    ``radii`` (the radius space's distinct radii; a continuous one: every design) and
    ``models`` (radii × plants, FE → CB → fit each)."""
    cd = study.codesign
    plants = 1 + (len(study.design_space.variations) if cd.robust and study.design_space
                  else 0)
    rs = cd.radius
    if rs.kind == "snapped":
        n_r = math.floor(rs.max / rs.step + 1e-9) - math.ceil(rs.min / rs.step - 1e-9) + 1
    elif rs.kind == "catalogue":
        n_r = len(catalogue_radii(study))
    else:
        n_r = cd.population * cd.generations * len(cd.controllers)
    return {"plants": plants, "radii": n_r, "models": n_r * plants,
            "simulations": cd.population * cd.generations * len(cd.controllers) * plants}


def _work_problems(study: Any) -> list[tuple[Path_, str]]:
    """The co-design run's simulations and models, bounded before anything runs."""
    cd = study.codesign
    w = codesign_work(study)
    out: list[tuple[Path_, str]] = []
    if w["simulations"] > MAX_CODESIGN_SIMULATIONS:
        out.append((("codesign", "generations"), f"{cd.population} designs × "
                    f"{cd.generations} generations × {len(cd.controllers)} controller(s) × "
                    f"{w['plants']} plant(s) = {w['simulations']} simulations; the limit is "
                    f"{MAX_CODESIGN_SIMULATIONS}"))
    rs = cd.radius
    if w["models"] > MAX_CODESIGN_MODELS:
        out.append((("codesign", "radius", "step" if rs.kind == "snapped" else "kind"),
                    f"the radius space needs up to {w['models']} beam models (FE → CB → fit);"
                    f" the limit is {MAX_CODESIGN_MODELS}" + (
                        " — use a snapped radius" if rs.kind == "continuous" else
                        " — use a coarser step")))
    return out


#: CPU time of one co-design, s, on one core: a 2 s pulse-train simulation through the
#: drive in a batch (7.4 ms, benchmarks/bench_codesign.py) and its objectives, and M_S
#: on the 21-length frozen grid (~11 ms, SensitivityPeaks with the verdict's
#: refinement; measured on a loaded machine); for the dry run's estimate.
SECONDS_PER_DESIGN: float = 0.018


def plan_lines(study: Any) -> list[str]:
    """What ``cddopt run --dry-run`` says of the co-design: population × generations per
    controller, the variables, objectives and constraints, and the bounded work."""
    from cddopt.codesign import CONSTRAINTS

    cd = study.codesign
    w = codesign_work(study)
    rs = cd.radius
    radius = {"snapped": f"snapped [{rs.min:g}, {rs.max:g}] m step {rs.step:g} m",
              "continuous": f"continuous [{rs.min:g}, {rs.max:g}] m",
              "catalogue": f"catalogue {catalogue_radii(study)} m"}[rs.kind]
    gains = {"lti": "3 (ln f_bw, ln ζ, ln ρ)", "lpv": "6 (ln f_bw, ln ζ, ln ρ at both "
             "ends of the length range)"}
    force = (f"; motor peak force [{cd.force_limit.min:g}, {cd.force_limit.max:g}] N"
             if cd.force_limit else "")
    est = w["simulations"] * SECONDS_PER_DESIGN
    lines = [f"co-design: {cd.population} designs × {cd.generations} generations for each of "
             f"{', '.join(cd.controllers)} (NSGA-II, seed {cd.seed}); trajectory "
             f"{cd.trajectory}" + (f"; robust: worst over {w['plants']} plants"
                                   if cd.robust else ""),
             f"  variables: radius {radius} ({w['radii']} radii); gains "
             + "; ".join(f"{k} {gains[k]}" for k in cd.controllers) + force,
             f"  objectives: {', '.join(cd.objectives)}; constraints (the verdict): "
             f"{', '.join(CONSTRAINTS)}",
             f"  work: {w['simulations']} simulations (limit {MAX_CODESIGN_SIMULATIONS}), "
             f"{w['models']} beam models at most (limit {MAX_CODESIGN_MODELS}); "
             f"≈ {est:.0f} s of simulation on one core ({1e3 * SECONDS_PER_DESIGN:g} ms "
             "a design)"]
    return lines
