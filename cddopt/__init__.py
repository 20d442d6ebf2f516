"""cddopt — design-space explorer for mechatronic systems with configuration-dependent dynamics.

Pipeline (one module per stage): :mod:`cddopt.fem` → :mod:`cddopt.reduction` →
:mod:`cddopt.lpv` → closed-loop simulation → tuning.  All quantities in SI units.
"""

__version__ = "0.1.0"


def load_run(path):
    """Load a finished run: tables as pandas DataFrames, designs' responses as arrays.

    See :func:`cddopt.study.api.load_run` (needs pandas: ``pip install 'cddopt[api]'``).

    Examples
    --------
    >>> import cddopt
    >>> run = cddopt.load_run("results/smoke")                   # doctest: +SKIP
    >>> run.tables["tradeoff"]                                   # doctest: +SKIP
    """
    from cddopt.study.api import load_run as _load_run

    return _load_run(path)
