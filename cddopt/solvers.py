"""The names of the closed-loop solvers, one table for every check.

:mod:`cddopt.simulate` implements them; the study file's ``solver.method`` and the CLI's
``--solver`` accept exactly these.  This module imports nothing heavy, so the CLI and the
study schema can check a name without loading the simulators.
"""

from __future__ import annotations

from typing import Literal, get_args

__all__ = ["SOLVERS", "SOLVERS_TEXT", "SolverName"]

#: ``fast``: compiled fixed-step RK4 (:class:`cddopt.simulate.FastSimulator`);
#: ``reference``: tight-tolerance ``solve_ivp``, the yardstick; ``cosim``: the paper's
#: co-simulation of beam and frame.
SolverName = Literal["fast", "reference", "cosim"]

#: The solver names, in the order the messages list them.
SOLVERS: tuple[str, ...] = get_args(SolverName)

#: The names as an error message lists them: ``'fast', 'reference' or 'cosim'``.
SOLVERS_TEXT: str = ", ".join(repr(s) for s in SOLVERS[:-1]) + f" or {SOLVERS[-1]!r}"
