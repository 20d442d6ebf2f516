"""cddopt — design-space explorer for mechatronic systems with configuration-dependent dynamics.

Pipeline (one module per stage): :mod:`cddopt.fem` → :mod:`cddopt.reduction` →
:mod:`cddopt.lpv` → closed-loop simulation → tuning.  All quantities in SI units.
"""

__version__ = "0.1.0"
