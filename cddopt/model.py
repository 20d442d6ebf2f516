"""Physical inputs of the pick-and-place X axis, as frozen dataclasses in SI units.

Defaults are those of docs/model.md §1 (da Silva, Desmet, Van Brussel 2008, Sec. III-B).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Literal

from cddopt.errors import ParameterError

BeamTheory = Literal["euler-bernoulli", "timoshenko"]

#: Catalogue radii of the beam (docs/model.md §1), m.
CATALOGUE_RADII_M: tuple[float, ...] = (0.010, 0.012, 0.016, 0.020)
#: Nominal radius, m.
NOMINAL_RADIUS_M: float = 0.012
#: Working range of the free length, m.
LENGTH_RANGE_M: tuple[float, float] = (0.33, 0.53)
#: Largest beam mesh, elements.  In double precision the first eigenvalue of the
#: assembled stiffness is determined only to eps·κ, κ = |φ₁|ᵀ|K||φ₁| / φ₁ᵀKφ₁ ≈ 3.8·n⁴
#: (measured, any radius and length: the shortest element's EI/le³ against the first
#: mode's curvature); f₁ = √λ₁/2π then carries a worst-case rounding error ≈ 1.9·eps·n⁴:
#: 4e-4 at 1000 elements (measured: ≤ 3e-5 from the 100-element value, catalogue radii,
#: l = 0.33…0.53 m) but 1.4e-2 at 2000 (measured 2.4e-4, erratic).  The cubic Hermite
#: element converges as h⁴ and is within 1e-6 of the analytic frequencies from 50
#: elements, so finer meshes buy nothing.
MAX_ELEMENTS: int = 1000


def _check_positive(obj: object, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ParameterError(f"{name} must be a finite number > 0, got {value!r}")


@dataclass(frozen=True, slots=True)
class BeamParameters:
    """Beam, motor, clamp and gripper of the configuration-dependent subsystem.

    Parameters
    ----------
    youngs_modulus : float
        E, N/m².
    density : float
        ρ, kg/m³.
    poisson_ratio : float
        ν, –; used by Timoshenko elements only (shear modulus G = E / 2(1+ν)).
    damping_ratio : float
        Modal damping ratio ζ of the flexible modes, in [0, 1).
    total_length : float
        L, total beam length, m; the free length l lies in (0, L].
    motor_mass : float
        M, X-motor mass, kg.
    clamp_stiffness : float
        K, translational stiffness motor ↔ beam root, N/m (root rotation fixed).
    gripper_mass : float
        m_g, point mass at the free tip, kg.
    """

    youngs_modulus: float = 2.12e11
    density: float = 7800.0
    poisson_ratio: float = 0.3
    damping_ratio: float = 0.01
    total_length: float = 0.53
    motor_mass: float = 25.0
    clamp_stiffness: float = 2.5e11
    gripper_mass: float = 1.2

    def __post_init__(self) -> None:
        _check_positive(self, "youngs_modulus", "density", "total_length", "motor_mass",
                        "clamp_stiffness")
        if not (math.isfinite(self.gripper_mass) and self.gripper_mass >= 0):
            raise ParameterError(f"gripper_mass must be >= 0 kg, got {self.gripper_mass!r}")
        if not (-1.0 < self.poisson_ratio < 0.5):
            raise ParameterError(f"poisson_ratio must be in (-1, 0.5), got {self.poisson_ratio!r}")
        if not (0.0 <= self.damping_ratio < 1.0):
            raise ParameterError(f"damping_ratio must be in [0, 1), got {self.damping_ratio!r}")

    def shear_modulus(self) -> float:
        """G = E / (2 (1 + ν)), N/m²."""
        return self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))

    def beam_mass(self, radius: float) -> float:
        """Mass of the whole beam, ρ π r² L, kg (``radius`` r in m)."""
        return self.density * math.pi * radius**2 * self.total_length

    def moving_mass(self, radius: float) -> float:
        """Rigid mass the X motor accelerates, m = M + ρ π r² L + m_g, kg (docs/model.md §1):
        motor, whole beam (the part above the clamp moves with the motor too) and gripper."""
        return self.motor_mass + self.beam_mass(radius) + self.gripper_mass

    def check_length(self, length: float) -> float:
        """Return ``length`` as float if it lies in (0, L], else raise :class:`ParameterError`."""
        try:
            value = float(length)
        except (TypeError, ValueError):
            raise ParameterError(f"length must be a number in (0, {self.total_length}] m, "
                                 f"got {length!r}") from None
        if not (math.isfinite(value) and 0.0 < value <= self.total_length * (1 + 1e-12)):
            raise ParameterError(f"length must be in (0, {self.total_length}] m, got {length!r}")
        return min(value, self.total_length)

    def as_dict(self) -> dict[str, float]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def check_positive(name: str, value: object, unit: str = "") -> float:
    """Return ``value`` as float if finite and > 0, else raise :class:`ParameterError`.

    The message names the parameter, the allowed range and ``unit`` (e.g. ``" m"``).
    """
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be a number > 0{unit}, got {value!r}") from None
    if not (math.isfinite(v) and v > 0.0):
        raise ParameterError(f"{name} must be > 0{unit}, got {value!r}")
    return v


def check_radius(radius: float) -> float:
    """Return ``radius`` as float if > 0 and finite, else raise :class:`ParameterError`."""
    return check_positive("radius", radius, " m")


@dataclass(frozen=True, slots=True)
class CircularSection:
    """Solid circular cross-section of radius ``radius`` (m)."""

    radius: float

    def __post_init__(self) -> None:
        check_radius(self.radius)

    @property
    def area(self) -> float:
        """A = π r², m²."""
        return math.pi * self.radius**2

    @property
    def second_moment(self) -> float:
        """I = π r⁴ / 4, m⁴."""
        return math.pi * self.radius**4 / 4.0

    def shear_coefficient(self, poisson_ratio: float) -> float:
        """Timoshenko shear coefficient κ of a solid circle, 6(1+ν)/(7+6ν) (Cowper 1966)."""
        return 6.0 * (1.0 + poisson_ratio) / (7.0 + 6.0 * poisson_ratio)


@dataclass(frozen=True, slots=True)
class FrameCarriage:
    """Configuration-independent frame/carriage subsystem (docs/model.md §1), SI units.

    Topology: ground —(k_frame, c_frame)— frame —(k_carriage, c_carriage)— carriage.
    The motor force F_m acts on the X motor and its reaction −F_m on the carriage.
    """

    frame_mass: float = 169.0
    frame_stiffness: float = 2.6e7
    frame_damping: float = 2500.0
    carriage_mass: float = 13.9
    carriage_stiffness: float = 9.2e6
    carriage_damping: float = 1000.0

    def __post_init__(self) -> None:
        _check_positive(self, "frame_mass", "frame_stiffness", "carriage_mass",
                        "carriage_stiffness")
        for name in ("frame_damping", "carriage_damping"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ParameterError(f"{name} must be >= 0 N s/m, got {value!r}")


@dataclass(frozen=True, slots=True)
class Plant:
    """Everything physical about one design: beam parameters, radius, frame/carriage."""

    radius: float = NOMINAL_RADIUS_M
    beam: BeamParameters = field(default_factory=BeamParameters)
    frame: FrameCarriage = field(default_factory=FrameCarriage)

    def __post_init__(self) -> None:
        check_radius(self.radius)
