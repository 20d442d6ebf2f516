"""The modelling chain composed: FE → Craig–Bampton → affine LPV, for one radius.

Pure functions (no I/O); the study pipeline caches each stage separately, this module
is the uncached composition used by the CLI commands and by tests.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cddopt.errors import ParameterError
from cddopt.fem import assemble_beam
from cddopt.lpv import AffineLPV, Basis, FitQuality, GainKind, fit_affine_lpv, fit_quality
from cddopt.model import LENGTH_RANGE_M, BeamParameters, BeamTheory
from cddopt.reduction import CBModel, craig_bampton

__all__ = ["BeamLPV", "build_lpv", "length_grid", "reduced_models", "lpv_fit_report"]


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


@dataclass(frozen=True, slots=True)
class BeamLPV:
    """The two SISO LPV models of the beam subsystem, F_m → a_g and F_m → a_m."""

    radius: float
    ag: AffineLPV
    am: AffineLPV

    @property
    def length_range(self) -> tuple[float, float]:
        return self.ag.length_range

    def check_length(self, length):
        return self.ag.check_length(length)


def build_lpv(models: Sequence[CBModel], basis: Basis | None = None,
              gain_kind: GainKind = "low-frequency") -> BeamLPV:
    """Fit both SISO LPV models on reduced models over a grid."""
    return BeamLPV(models[0].radius, fit_affine_lpv(models, "ag", basis, gain_kind),
                   fit_affine_lpv(models, "am", basis, gain_kind))


def lpv_fit_report(
    radius: float,
    grid: np.ndarray,
    basis: Basis,
    params: BeamParameters | None = None,
    n_elements: int = 100,
    n_modes: int = 2,
    theory: BeamTheory = "euler-bernoulli",
    models: Sequence[CBModel] | None = None,
    gain_kind: GainKind = "low-frequency",
) -> tuple[BeamLPV, dict[str, tuple[FitQuality, FitQuality]]]:
    """Fit the LPV models and measure their quality on the grid and at grid midpoints.

    Off-grid models are computed fresh (FE + CB) at the midpoints between grid lengths.
    Returns the LPV pair and ``{"ag": (grid_quality, offgrid_quality), "am": …}``.
    """
    grid = np.sort(np.asarray(grid, dtype=float))
    models = list(models) if models is not None else reduced_models(
        radius, grid, params, n_elements, n_modes, theory)
    mids = 0.5 * (grid[1:] + grid[:-1])
    off = reduced_models(radius, mids, params, n_elements, n_modes, theory)
    lpv = build_lpv(models, basis, gain_kind)
    quality = {name: (fit_quality(m, models), fit_quality(m, off))
               for name, m in (("ag", lpv.ag), ("am", lpv.am))}
    return lpv, quality
