"""Stage 5 — closed-loop simulation: beam (LPV or Craig–Bampton) + frame/carriage + PID.

The entry points of the stage: :func:`simulate_closed_loop` (one run with the chosen
solver) and :func:`make_simulator` (the prepared simulator object of a solver, run per
gain set).  The stage is split by concept (docs/model.md §2.5, paper Sec. III):

* :mod:`cddopt.closed_loop` — the closed-loop model (:class:`ClosedLoopModel`: state
  layout, ``A_aug(l)``, the frozen loop, the 2-DOF PID law and its clamp);
* :mod:`cddopt.timegrid` — the time grid (output times, nodes at every breakpoint,
  length knots);
* :mod:`cddopt.fixed_step` — the fixed-step solvers ``fast`` (:class:`FastSimulator`,
  numba RK4) and ``cosim`` (:class:`CosimSimulator`, the paper's co-simulation),
  :func:`default_step`, :func:`compile_kernels`;
* :mod:`cddopt.reference_sim` — the ``reference`` solver (:class:`ReferenceSimulator`,
  tight-tolerance ``solve_ivp``).

The public names of those modules are re-exported here, so ``from cddopt.simulate
import FastSimulator`` keeps working.
"""

from __future__ import annotations

import time

from cddopt.closed_loop import BeamModel, ClosedLoopModel, FrameModel
from cddopt.controllers import ControllerOptions
from cddopt.errors import ParameterError
from cddopt.fixed_step import (
    DEFAULT_MACRO_STEP,
    DEFAULT_STEP,
    CosimSimulator,
    Coupling,
    FastSimulator,
    Simulator,
    compile_kernels,
    default_step,
)
from cddopt.metrics import SimResult
from cddopt.reference_sim import ReferenceSimulator
from cddopt.solvers import SOLVERS, SOLVERS_TEXT, SolverName
from cddopt.timegrid import DEFAULT_LENGTH_BLOCK, DEFAULT_OUTPUT_DT
from cddopt.trajectories import PiecewiseLinear

__all__ = [
    "DEFAULT_LENGTH_BLOCK",
    "DEFAULT_MACRO_STEP",
    "DEFAULT_OUTPUT_DT",
    "DEFAULT_STEP",
    "ClosedLoopModel",
    "CosimSimulator",
    "FastSimulator",
    "ReferenceSimulator",
    "SimResult",
    "SolverName",
    "compile_kernels",
    "default_step",
    "make_simulator",
    "simulate_closed_loop",
]


def simulate_closed_loop(
    beam: BeamModel,
    gains,
    reference: PiecewiseLinear | None = None,
    length: PiecewiseLinear | float | None = None,
    *,
    frame: FrameModel | None = None,
    controller: ControllerOptions | None = None,
    duration: float = 2.0,
    solver: SolverName = "fast",
    output_dt: float = DEFAULT_OUTPUT_DT,
    max_step: float | None = None,
    macro_step: float | None = None,
    coupling: Coupling = "jacobi",
    rtol: float = 1e-10,
    atol: float = 1e-12,
) -> SimResult:
    """Simulate the closed loop once with the chosen solver.

    Parameters
    ----------
    beam : BeamLPV or CBModel
    gains : array_like
        3 (LTI: K_P N/m, K_I N/(m s), K_D N s/m) or 6 (LPV: KP0, KP1, KI0, KI1, KD0, KD1).
    reference, length : trajectories, optional
        See :class:`FastSimulator`.
    solver : {"fast", "reference", "cosim"}
    Other parameters are passed to the solver's simulator class.

    Returns
    -------
    SimResult
        ``info["wall_s"]`` holds the seconds of the simulation itself (preparation
        and the gain run, excluding numba compilation done on an earlier call).
    """
    if solver not in SOLVERS:
        raise ParameterError(f"solver must be {SOLVERS_TEXT}, got {solver!r}")
    t0 = time.perf_counter()
    if solver == "fast":
        sim = FastSimulator(beam, frame, reference, length, controller, duration,
                            output_dt=output_dt, max_step=max_step)
    elif solver == "cosim":
        sim = CosimSimulator(beam, frame, reference, length, controller, duration,
                             output_dt=output_dt, max_step=max_step, macro_step=macro_step,
                             coupling=coupling)
    else:
        sim = ReferenceSimulator(beam, frame, reference, length, controller, duration,
                                 output_dt=output_dt, rtol=rtol, atol=atol)
    res = sim.run(gains)
    res.info["wall_s"] = time.perf_counter() - t0
    return res


def make_simulator(solver: SolverName, beam: BeamModel, frame: FrameModel | None = None,
                   reference: PiecewiseLinear | None = None,
                   length: PiecewiseLinear | float | None = None,
                   controller: ControllerOptions | None = None, duration: float = 2.0,
                   **kwargs) -> Simulator:
    """The simulator object of ``solver`` (prepared once, :meth:`run` per gain set)."""
    cls = {"fast": FastSimulator, "cosim": CosimSimulator, "reference": ReferenceSimulator}
    if solver not in cls:
        raise ParameterError(f"solver must be {SOLVERS_TEXT}, got {solver!r}")
    return cls[solver](beam, frame, reference, length, controller, duration, **kwargs)
