"""Test-session settings shared by every test file.

One BLAS/OpenMP thread per test process.  ``make test`` runs two pytest-xdist workers
on the two cores; with OpenBLAS's default of one thread per core each small dense
solve (a 200 × 200 ``eigh`` of the FE stage) then waits on threads the other worker
holds: measured 0.4-0.7 s against 0.02 s with one thread on a loaded 2-core machine.
The numbers do not depend on it (every study stage already runs on one thread,
tests/test_repro_contract.py); tests that want more threads ask for them explicitly.
"""
import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # subprocesses (the CLI tests) inherit it

from threadpoolctl import threadpool_limits  # noqa: E402 - after the variables

threadpool_limits(limits=1)  # pools already loaded in this process
