"""Run independent jobs serially or over joblib workers, one outcome row per job.

:func:`run_jobs` calls ``func(job)`` for every job and returns a
:class:`JobOutcome` per job, in job order.  A job that raises does not break
the run: it becomes a row with ``ok=False`` and ``error="Type: message"``.

- ``n_jobs == 1`` runs in this process without joblib (the default; what tests
  and debuggers want).
- Otherwise ``joblib.Parallel(n_jobs, backend=..., return_as="generator_unordered")``
  is used, results are collected in the parent as they finish (a rich progress
  bar on stderr advances per finished job), and then put back in job order.
  Serial and parallel runs give identical results: the same function is called
  on the same (pickled) job.
- Every job runs with its BLAS/OpenMP pools at one thread (:func:`pinned_threads`),
  wherever it runs: in this process (``n_jobs == 1``, or the parent's share of a
  run) as in any worker, so a job's result is bit-identical whatever the backend,
  the worker count and the thread settings of the environment.
- BLAS/OpenMP/numba thread pools in the workers are capped at one thread
  (``inner_max_num_threads=1``: ``OMP_NUM_THREADS``, ``OPENBLAS_NUM_THREADS``,
  ``MKL_NUM_THREADS``, ``NUMBA_NUM_THREADS``, ... are set before the worker
  starts), so two workers do not oversubscribe two cores.  Backends that cannot set
  them before the start (dask) get them capped at run time (``threadpoolctl``), and
  a worker started with ``MALLOC_TRIM_THRESHOLD_`` set (what dask's nannies do) gets
  glibc's large-block reuse back (:func:`_undo_malloc_trim`).
- Each worker process runs a watchdog thread that exits the worker (``os._exit``)
  within about :data:`WATCHDOG_PERIOD` seconds once its parent process has died
  (it is re-parented), instead of finishing its job and idling as an orphan.
- If a worker dies (segfault, out-of-memory kill), the jobs that had not
  finished become rows with ``error="WorkerDied: ..."``; the finished ones are kept.

Examples
--------
>>> import math
>>> rows = run_jobs(math.sqrt, [4.0, -1.0, 9.0])
>>> [r.value for r in rows]
[2.0, None, 3.0]
>>> rows[1].error
'ValueError: math domain error'
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

__all__ = ["WATCHDOG_PERIOD", "BackendError", "JobOutcome", "dask_cluster", "format_error",
           "located_warnings", "pinned_threads", "run_jobs"]

J = TypeVar("J")
R = TypeVar("R")

#: Seconds between the orphan watchdog's checks of the parent process.
WATCHDOG_PERIOD: float = 0.5


@dataclass(frozen=True, slots=True)
class JobOutcome(Generic[R]):
    """What happened to one job.

    Attributes
    ----------
    index : int
        Position of the job in the ``jobs`` sequence.
    ok : bool
        False when the job raised (or its worker died).
    value : Any
        ``func(job)`` when ``ok``, else None.
    error : str or None
        ``"ExceptionType: message"`` when not ``ok``.
    traceback : str or None
        The formatted traceback of the failure (for a log file, not the console).
    duration : float
        Wall time of the job in seconds (0.0 when the worker died).
    """

    index: int
    ok: bool
    value: R | None = None
    error: str | None = None
    traceback: str | None = None
    duration: float = 0.0


class BackendError(RuntimeError):
    """The parallel backend cannot be set up (not installed, scheduler unreachable)."""


@contextlib.contextmanager
def dask_cluster(scheduler: str | None, n_workers: int,
                 connect_timeout: float = 20.0) -> Iterator[Any]:
    """A dask.distributed client for ``run_jobs(..., backend="dask")``.

    ``scheduler`` is the address of a running scheduler (``tcp://host:8786``, e.g.
    one started by dask-jobqueue or ``dask scheduler``); without it a LocalCluster of
    ``n_workers`` processes × 1 thread is started on this machine (listening on
    127.0.0.1 only, its status page on a free port, so that several runs on one host
    do not collide) and stopped at the end.  Workers get BLAS/OpenMP/numba pools capped at
    one thread (dask sets ``OMP_NUM_THREADS=1``, ``MKL_NUM_THREADS=1`` and
    ``OPENBLAS_NUM_THREADS=1`` for its workers; :func:`run_jobs` also caps them at run
    time, ``threadpoolctl``).  Yields the ``Client``.

    Raises
    ------
    BackendError
        dask.distributed is not installed, or the scheduler cannot be reached.
    """
    try:
        import logging

        from dask.distributed import Client, LocalCluster
    except ImportError as exc:
        raise BackendError(f"--backend dask needs dask.distributed ({exc}); install it with "
                           "pip install 'cddopt[cluster]'") from None
    if scheduler:
        try:
            client = Client(scheduler, timeout=connect_timeout)
        except (OSError, TimeoutError, ValueError) as exc:
            raise BackendError(f"cannot connect to the dask scheduler {scheduler!r}: "
                               f"{' '.join(str(exc).split()) or type(exc).__name__}") from None
        with client:
            yield client
        return
    import dask

    # The scheduler, the nannies (both in this process) and the workers read
    # _LOCAL_CLUSTER_CONFIG when they start; the nannies hand it to the worker processes.
    with dask.config.set(_LOCAL_CLUSTER_CONFIG):
        cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address=":0",
                               silence_logs=logging.ERROR)
        with cluster, Client(cluster) as client:
            yield client


#: dask configuration of the LocalCluster (see :func:`dask_cluster`).  With one worker
#: per core there is no spare core for dask's own periodic work, so every CPU second it
#: takes is taken from the tunings (``benchmarks/bench_cluster.py``):
#:
#: - the workers' statistical profiler (samples the task thread every 10 ms) and GIL
#:   monitor (polls every 1 ms) are off;
#: - the event-loop health check runs every 1 s instead of 20 ms, the system monitor
#:   every 5 s instead of 0.5 s and without disk counters, the memory monitor every
#:   1 s instead of 0.1 s (a chain uses a few MB);
#: - the nannies do not set ``MALLOC_TRIM_THRESHOLD_=65536`` in the workers' environment
#:   (dask's default): setting it switches off glibc's adaptive mmap threshold, so that
#:   every array of more than 128 KiB (a simulated response) is a fresh mmap whose pages
#:   the kernel must fault in and zero; that took 5 s of system CPU per worker in the
#:   design-space study, against 0.8 s without.
_LOCAL_CLUSTER_CONFIG = {"distributed.worker.profile.enabled": False,
                         "distributed.admin.system-monitor.gil.enabled": False,
                         "distributed.admin.tick.interval": "1s",
                         "distributed.admin.system-monitor.interval": "5s",
                         "distributed.admin.system-monitor.disk": False,
                         "distributed.worker.memory.monitor-interval": "1s",
                         "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}


# --------------------------------------------------------------------------- worker side
_watchdog_lock = threading.Lock()
_watchdog_parent: int | None = None


def _orphan_watchdog(parent_pid: int) -> None:  # pragma: no cover - runs in workers
    while True:
        time.sleep(WATCHDOG_PERIOD)
        if os.getppid() != parent_pid:
            os._exit(70)


def _ensure_watchdog(parent_pid: int) -> None:
    """Start (once per process) a thread that exits this worker when orphaned."""
    global _watchdog_parent
    if os.getpid() == parent_pid:
        return  # serial or threading backend: we *are* the parent
    with _watchdog_lock:
        if _watchdog_parent == parent_pid:
            return
        if os.getppid() != parent_pid:
            # Not a direct child (e.g. a dask worker): watch whoever started us.
            parent_pid = os.getppid()
            if _watchdog_parent == parent_pid:
                return
        _watchdog_parent = parent_pid
        threading.Thread(
            target=_orphan_watchdog, args=(parent_pid,), name="cddopt-orphan-watchdog", daemon=True
        ).start()


def format_error(exc: BaseException) -> str:
    """``"Type: message"`` on one line (whitespace collapsed)."""
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


@contextlib.contextmanager
def pinned_threads() -> Iterator[None]:
    """BLAS and OpenMP pools at one thread for the duration of the block.

    The numbers of a stage must not depend on where it runs (module notes): a
    multi-threaded BLAS splits a product differently with the thread count, which
    changes the last bits of e.g. the Craig–Bampton eigenvectors.  Every job runs
    inside this block, in the parent as in every worker of every backend.
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        yield


def located_warnings() -> None:
    """Show a numerical warning of numpy, scipy or python-control as one located note
    (``note: <module>:<line>: <message>``, once per place and process), never as the raw
    two-line warning with a source excerpt.  Installed by the CLI's entry point and in
    every worker process (:func:`_worker_call`), whose stderr is the run's."""
    import os
    import sys
    import warnings

    seen: set[tuple[str, int]] = set()

    def show(message, category, filename, lineno, file=None, line=None) -> None:
        if (filename, lineno) in seen:
            return
        seen.add((filename, lineno))
        parts = os.path.normpath(filename).split(os.sep)
        where = "/".join(parts[-2:])
        text = " ".join(str(message).split())[:200]
        print(f"note: {where}:{lineno}: {category.__name__}: {text}", file=sys.stderr)

    if getattr(warnings.showwarning, "__name__", "") != "show":
        warnings.showwarning = show


def _call(func: Callable[[Any], Any], index: int, job: Any) -> JobOutcome[Any]:
    t0 = time.perf_counter()
    try:
        with pinned_threads():
            value = func(job)
    except Exception as exc:  # noqa: BLE001 - a failed job is a row, not a crash
        return JobOutcome(
            index=index,
            ok=False,
            error=format_error(exc),
            traceback=traceback.format_exc(),
            duration=time.perf_counter() - t0,
        )
    return JobOutcome(index=index, ok=True, value=value, duration=time.perf_counter() - t0)


def _worker_call(
    func: Callable[[Any], Any], index: int, job: Any, parent_pid: int
) -> JobOutcome[Any]:
    _ensure_watchdog(parent_pid)
    located_warnings()
    return _call(func, index, job)


# --------------------------------------------------------------------------- parent side
class _NoProgress:
    def advance(self) -> None:
        pass

    def __enter__(self) -> _NoProgress:
        return self

    def __exit__(self, *exc: object) -> None:
        pass


class _RichProgress:
    def __init__(self, total: int, description: str, console: Any) -> None:
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self._progress = Progress(
            TextColumn("[progress.description]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=console if console is not None else Console(stderr=True),
            transient=False,
        )
        self._task = self._progress.add_task(description, total=total)

    def advance(self) -> None:
        self._progress.advance(self._task)

    def __enter__(self) -> _RichProgress:
        self._progress.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._progress.stop()


def _want_progress(progress: bool | None, console: Any) -> bool:
    if progress is not None:
        return progress
    if console is not None:
        return bool(getattr(console, "is_terminal", False))
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):
        return False


def run_jobs(
    func: Callable[[J], R],
    jobs: Sequence[J],
    n_jobs: int = 1,
    backend: str = "loky",
    progress: bool | None = None,
    description: str = "jobs",
    *,
    console: Any = None,
) -> list[JobOutcome[R]]:
    """Run ``func`` on every job; a failure is a row, not an exception.

    Parameters
    ----------
    func : callable
        ``func(job) -> result``; for ``n_jobs != 1`` with a process backend it
        must be picklable (a module-level function) and so must jobs/results.
    jobs : sequence
        The jobs, in the order the outcomes are returned.
    n_jobs : int
        1 (default): serial, in this process, no joblib.  ``k > 1``: k workers.
        Negative values follow joblib (``-1``: one per CPU).  0 is invalid.
    backend : str
        joblib backend for ``n_jobs != 1``: ``"loky"`` (default, processes),
        ``"multiprocessing"``, ``"threading"``, or a registered one such as
        ``"dask"`` (the caller sets up the cluster).
    progress : bool or None
        Show a rich progress bar on stderr.  None (default): only when stderr
        (or ``console``) is a terminal.
    description : str
        Label of the progress bar.
    console : rich.console.Console, optional
        Console to draw the bar on; pass the one your log handler uses so that
        log lines and the bar do not garble each other.

    Returns
    -------
    list of JobOutcome
        ``outcomes[i]`` belongs to ``jobs[i]``.

    Raises
    ------
    ValueError
        ``n_jobs == 0`` or not an int.
    KeyboardInterrupt
        Propagated (joblib stops the workers).
    """
    if isinstance(n_jobs, bool) or not isinstance(n_jobs, int) or n_jobs == 0:
        raise ValueError(f"n_jobs must be a non-zero int, got {n_jobs!r}")
    jobs = list(jobs)
    if not jobs:
        return []
    show = _want_progress(progress, console)
    bar: Any = _RichProgress(len(jobs), description, console) if show else _NoProgress()
    outcomes: list[JobOutcome[R] | None] = [None] * len(jobs)

    with bar:
        if n_jobs == 1:
            for i, job in enumerate(jobs):
                outcomes[i] = _call(func, i, job)
                bar.advance()
        else:
            _run_parallel(func, jobs, n_jobs, backend, outcomes, bar)
    return [o for o in outcomes if o is not None]


def _limit_threads_here() -> None:
    """Cap thread pools in this worker at run time (non-loky backends)."""
    for var in _THREAD_VARS:
        os.environ[var] = "1"
    numba = sys.modules.get("numba")
    if numba is not None:
        try:
            numba.set_num_threads(1)
        except Exception:  # noqa: BLE001 - best effort
            pass
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return
    threadpool_limits(1)


_THREAD_VARS = (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "BLIS_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
    "NUMBA_NUM_THREADS",
    "NUMEXPR_NUM_THREADS",
)


#: glibc ``mallopt`` parameters (malloc.h) and the values :func:`_undo_malloc_trim` sets.
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_MMAP_THRESHOLD_BYTES = 32 << 20  # glibc's ceiling for the adaptive threshold (64 bit)
_TRIM_THRESHOLD_BYTES = 64 << 20
_malloc_checked = False


def _undo_malloc_trim() -> bool:
    """In a process started with ``MALLOC_TRIM_THRESHOLD_`` set, raise glibc's mmap and
    trim thresholds (once per process); True when they were raised.

    dask's nannies start workers with ``MALLOC_TRIM_THRESHOLD_=65536``, which switches
    off glibc's adaptive mmap threshold: every block of more than 128 KiB (a simulated
    response is 160 KiB) is then a fresh ``mmap`` whose pages the kernel faults in and
    zeroes, and freed heap is handed back to the kernel at once.  In the design-space
    study that was 5 s of system CPU per worker against 0.8 s with loky
    (``benchmarks/bench_cluster.py``).  With blocks up to 32 MiB served from the heap
    and the heap trimmed above 64 MiB free, the workers reuse their memory as loky's do.
    Elsewhere (no such variable, not glibc) nothing is changed.
    """
    global _malloc_checked
    if _malloc_checked:
        return False
    _malloc_checked = True
    if "MALLOC_TRIM_THRESHOLD_" not in os.environ or not sys.platform.startswith("linux"):
        return False
    import ctypes

    try:
        mallopt = ctypes.CDLL("libc.so.6").mallopt
    except (OSError, AttributeError):  # not glibc (e.g. musl)
        return False
    return (mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD_BYTES) == 1
            and mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD_BYTES) == 1)


def _worker_call_limited(
    func: Callable[[Any], Any], index: int, job: Any, parent_pid: int
) -> JobOutcome[Any]:
    if os.getpid() != parent_pid:
        _limit_threads_here()
        _undo_malloc_trim()
    return _worker_call(func, index, job, parent_pid)


def _pool_error(err: BaseException | None) -> str:
    """Row message for a job that broke its pool when run alone."""
    if err is None:
        return "WorkerDied: no result"
    name = type(err).__name__
    if "Terminated" in name or "BrokenProcessPool" in name or "Broken" in name:
        return f"WorkerDied: {format_error(err)}"
    return format_error(err)  # e.g. a result that cannot be pickled


def _supports_inner_threads(backend: str) -> bool:
    from joblib.parallel import BACKENDS

    cls = BACKENDS.get(backend)
    return bool(getattr(cls, "supports_inner_max_num_threads", False))


def _one_pass(
    func: Callable[[Any], Any],
    jobs: list[Any],
    indices: list[int],
    n_jobs: int,
    backend: str,
    outcomes: list[Any],
    bar: Any,
) -> BaseException | None:
    """Run ``jobs[i]`` for ``i in indices``; return the error if the pool broke."""
    from joblib import Parallel, delayed, parallel_config

    parent = os.getpid()
    if _supports_inner_threads(backend):
        config = parallel_config(backend=backend, inner_max_num_threads=1)
        call: Callable[..., Any] = _worker_call
    else:  # the backend cannot pass thread limits to its workers: cap them there
        config = parallel_config(backend=backend)
        call = _worker_call_limited
    with config:
        try:
            parallel = Parallel(n_jobs=n_jobs, return_as="generator_unordered", batch_size=1)
        except ValueError as exc:
            if "return_as" not in str(exc):
                raise
            # e.g. multiprocessing
            parallel = Parallel(n_jobs=n_jobs, return_as="list", batch_size=1)
        try:
            for outcome in parallel(delayed(call)(func, i, jobs[i], parent) for i in indices):
                outcomes[outcome.index] = outcome
                bar.advance()
        except KeyboardInterrupt:
            raise
        except Exception as exc:  # noqa: BLE001 - a dead worker / broken pool
            return exc
    return None


def _run_parallel(
    func: Callable[[Any], Any],
    jobs: list[Any],
    n_jobs: int,
    backend: str,
    outcomes: list[Any],
    bar: Any,
) -> None:
    """Fan out; after a broken pool, rerun the unfinished jobs (isolating crashers).

    A pass that breaks but finished some jobs is followed by another pass over
    the rest.  A pass that finished nothing is followed by running each remaining
    job alone in a fresh pool, so one crashing job cannot take innocent ones
    with it; a job whose worker dies alone becomes a ``WorkerDied`` row.
    """
    remaining = list(range(len(jobs)))
    while remaining:
        before = len(remaining)
        broken = _one_pass(func, jobs, remaining, n_jobs, backend, outcomes, bar)
        remaining = [i for i in remaining if outcomes[i] is None]
        if broken is None or not remaining:
            return
        if len(remaining) < before:
            continue
        for i in remaining:
            err = _one_pass(func, jobs, [i], n_jobs, backend, outcomes, bar)
            if outcomes[i] is None:
                outcomes[i] = JobOutcome(index=i, ok=False, error=_pool_error(err))
                bar.advance()
        return
