"""The modelling chain composed: FE → Craig–Bampton → affine LPV, for one radius.

Pure functions (no I/O); the study pipeline caches each stage separately, this module
is the uncached composition used by the CLI commands and by tests.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from cddopt.errors import ParameterError
from cddopt.fem import assemble_beam
from cddopt.lpv import (
    AffineLPV,
    Basis,
    BasisChoice,
    GainKind,
    auto_candidates,
    fit_affine_lpv,
    fit_quality_table,
    select_basis,
)
from cddopt.model import LENGTH_RANGE_M, BeamParameters, BeamTheory
from cddopt.reduction import CBModel, craig_bampton

__all__ = ["GRIPPER_OUTPUTS", "BeamLPV", "basis_summary", "build_lpv", "fit_beam_lpv",
           "length_grid", "lpv_fit_report", "midpoints", "reduced_models"]


def length_grid(n_lengths: int = 20, length_range: tuple[float, float] = LENGTH_RANGE_M
                ) -> np.ndarray:
    """``n_lengths`` evenly spaced free lengths over ``length_range`` (m), paper: 20."""
    if isinstance(n_lengths, bool) or not isinstance(n_lengths, (int, np.integer)) or (
        n_lengths < 2
    ):
        raise ParameterError(f"grid must be an integer >= 2 lengths, got {n_lengths!r}")
    lo, hi = length_range
    if not (0 < lo < hi):
        raise ParameterError(f"length range must satisfy 0 < min < max, got {length_range!r}")
    return np.linspace(lo, hi, int(n_lengths))


def reduced_models(
    radius: float,
    lengths: Sequence[float],
    params: BeamParameters | None = None,
    n_elements: int = 100,
    n_modes: int = 2,
    theory: BeamTheory = "euler-bernoulli",
) -> list[CBModel]:
    """FE + Craig–Bampton at every length (ζ from ``params``)."""
    params = params or BeamParameters()
    return [
        craig_bampton(assemble_beam(radius, float(l), params, n_elements, theory), n_modes,
                      params.damping_ratio)
        for l in lengths
    ]


#: How the gripper position x_g is formed from the LPV models (docs/model.md §2.4):
#: ``paper_double_integral`` — x_g = ∬ a_g, the paper's (eqs. 12–14 realised for a_g/F_m,
#: integrated twice); ``relative_deflection`` — x_g = x_m + d, d the gripper's deflection
#: relative to the motor, the elastic part of (a_g − a_m)/F_m / s² (no rigid mode, no
#: integrator: :func:`cddopt.lpv.relative_deflection_state_space`).
#: The library's functions keep the paper's as their default (their results as before);
#: the study schema's default, with its reason, is relative_deflection
#: (cddopt.study.schema.ModelSection).
GRIPPER_OUTPUTS: tuple[str, ...] = ("relative_deflection", "paper_double_integral")


@dataclass(frozen=True, slots=True)
class BeamLPV:
    """The two SISO LPV models of the beam subsystem, F_m → a_g and F_m → a_m.

    ``gripper_output`` (:data:`GRIPPER_OUTPUTS`) says how the closed loop forms x_g from
    them (:func:`cddopt.lpv.relative_deflection_state_space` for ``relative_deflection``).
    """

    radius: float
    ag: AffineLPV
    am: AffineLPV
    gripper_output: str = "paper_double_integral"

    def __post_init__(self) -> None:
        if self.gripper_output not in GRIPPER_OUTPUTS:
            raise ParameterError(f"gripper_output must be one of {GRIPPER_OUTPUTS}, "
                                 f"got {self.gripper_output!r}")

    @property
    def length_range(self) -> tuple[float, float]:
        return self.ag.length_range

    def check_length(self, length):
        return self.ag.check_length(length)


def build_lpv(models: Sequence[CBModel], basis: Basis | None = None,
              gain_kind: GainKind = "low-frequency",
              gripper_output: str = "paper_double_integral") -> BeamLPV:
    """Fit both SISO LPV models on reduced models over a grid; ``gripper_output`` says
    how x_g is formed from them (:data:`GRIPPER_OUTPUTS`)."""
    return BeamLPV(models[0].radius, fit_affine_lpv(models, "ag", basis, gain_kind),
                   fit_affine_lpv(models, "am", basis, gain_kind), gripper_output)


def midpoints(grid: Sequence[float]) -> np.ndarray:
    """Midpoints between consecutive (sorted) grid lengths, m: where off-grid errors are
    measured."""
    g = np.sort(np.asarray(grid, dtype=float))
    return 0.5 * (g[1:] + g[:-1])


def fit_beam_lpv(
    models: Sequence[CBModel],
    basis: Basis | str,
    degree: int = 1,
    gain_kind: GainKind = "low-frequency",
    offgrid: Sequence[CBModel] | Callable[[], Sequence[CBModel]] | None = None,
    gripper_output: str = "paper_double_integral",
) -> tuple[BeamLPV, BasisChoice | None]:
    """Fit both SISO LPV models with a given basis or, for ``basis="auto"``, the best one.

    Parameters
    ----------
    models : sequence of CBModel
        Reduced models on the grid.
    basis : Basis or str
        A :class:`Basis`, a text for :meth:`Basis.parse`, or ``"auto"``
        (:func:`cddopt.lpv.select_basis` over :func:`cddopt.lpv.auto_candidates`).
    degree : int
        Degree in f(l) when ``basis`` is a text.
    gain_kind : {"low-frequency", "high-frequency"}
    offgrid : sequence of CBModel, or a callable returning them
        Fresh reduced models between the grid lengths; required (only) for ``"auto"``,
        called only then.
    gripper_output : str
        :data:`GRIPPER_OUTPUTS`; the basis is chosen on a_g and a_m either way.

    Returns
    -------
    (BeamLPV, BasisChoice or None)
        The choice is None unless ``basis == "auto"``.
    """
    if isinstance(basis, str) and basis.strip() == "auto":
        if offgrid is None:
            raise ParameterError("basis 'auto' needs the off-grid reduced models")
        off = offgrid() if callable(offgrid) else offgrid
        choice = select_basis(models, off, auto_candidates(degree), gain_kind)
        return build_lpv(models, choice.basis, gain_kind, gripper_output), choice
    b = Basis.parse(basis, degree) if isinstance(basis, str) else basis
    return build_lpv(models, b, gain_kind, gripper_output), None


def basis_summary(requested: str, lpv: BeamLPV, offgrid_freq_rel_err: float,
                  choice: BasisChoice | None) -> dict:
    """What was fitted, for reports: the requested and chosen basis, the chosen one's
    off-grid natural-frequency error (fraction) and every candidate's (one, the chosen,
    unless ``requested == "auto"``)."""
    b = lpv.ag.basis
    cands = choice.candidates if choice is not None else ((b, offgrid_freq_rel_err),)
    return {"requested": requested, "chosen": b.spec, "label": b.label, "degree": b.degree,
            "offgrid_freq_rel_err": float(offgrid_freq_rel_err),
            "candidates": [{"basis": c.spec, "label": c.label, "offgrid_freq_rel_err": float(e)}
                           for c, e in cands]}


def lpv_fit_report(
    radius: float,
    grid: np.ndarray,
    basis: Basis | str,
    params: BeamParameters | None = None,
    n_elements: int = 100,
    n_modes: int = 2,
    theory: BeamTheory = "euler-bernoulli",
    models: Sequence[CBModel] | None = None,
    gain_kind: GainKind = "low-frequency",
    degree: int = 1,
) -> tuple[BeamLPV, dict[str, dict[str, float]], BasisChoice | None]:
    """Fit the LPV models and measure their quality on the grid and at grid midpoints.

    Off-grid models are computed fresh (FE + CB) at the midpoints between grid lengths.
    ``basis`` as for :func:`fit_beam_lpv` (``degree`` applies to a text basis).
    Returns the LPV pair, the fit-quality record ``{"ag": {...}, "am": {...}}`` of
    :func:`cddopt.lpv.fit_quality_table` (the one the study's fit stage stores) and the
    basis choice (None unless ``basis == "auto"``).
    """
    grid = np.sort(np.asarray(grid, dtype=float))
    models = list(models) if models is not None else reduced_models(
        radius, grid, params, n_elements, n_modes, theory)
    off = reduced_models(radius, midpoints(grid), params, n_elements, n_modes, theory)
    lpv, choice = fit_beam_lpv(models, basis, degree, gain_kind, off)
    return lpv, fit_quality_table({"ag": lpv.ag, "am": lpv.am}, models, off), choice
