"""Tests of the job runner (cddopt.study.runner)."""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from cddopt.study.runner import JobOutcome, run_jobs

HERE = Path(__file__).resolve().parent
REPO = HERE.parent


# ---------------------------------------------------------------- job functions (picklable)
def eig_job(seed: int) -> dict[str, object]:
    """A little linear algebra whose result depends only on the job."""
    if seed == 3:
        raise RuntimeError("tuning did not converge\n(iteration limit)")
    if seed == 5:
        raise ValueError("")
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((40, 40))
    w = np.linalg.eigvalsh(a @ a.T)
    return {"seed": seed, "w": w, "sum": float(w.sum())}


def sleep_then_return(x: float) -> float:
    time.sleep(x)
    return x


def thread_env(_: object) -> tuple[str | None, ...]:
    return tuple(
        os.environ.get(v)
        for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                  "NUMBA_NUM_THREADS")
    )


def die_on_one(x: int) -> int:
    if x == 1:
        os._exit(3)  # a segfault / OOM kill, as far as the parent can tell
    time.sleep(0.2)
    return x


def pid_then_sleep(path: str) -> int:
    with open(path, "a") as fh:
        fh.write(f"{os.getpid()}\n")
    time.sleep(60)
    return os.getpid()


# ---------------------------------------------------------------- tests
JOBS = list(range(8))


def _check_rows(rows: list[JobOutcome[dict[str, object]]]) -> None:
    assert [r.index for r in rows] == JOBS
    bad = {r.index: r.error for r in rows if not r.ok}
    assert bad == {3: "RuntimeError: tuning did not converge (iteration limit)", 5: "ValueError"}
    for r in rows:
        if r.ok:
            assert r.value is not None and r.value["seed"] == r.index and r.error is None
        else:
            assert r.value is None and r.traceback and "Traceback" in r.traceback


def test_serial_rows_and_failures() -> None:
    rows = run_jobs(eig_job, JOBS)
    _check_rows(rows)
    assert all(r.duration >= 0 for r in rows)


def test_parallel_equals_serial() -> None:
    serial = run_jobs(eig_job, JOBS, n_jobs=1)
    parallel = run_jobs(eig_job, JOBS, n_jobs=2, backend="loky")
    _check_rows(parallel)
    for s, p in zip(serial, parallel, strict=True):
        assert (s.index, s.ok, s.error) == (p.index, p.ok, p.error)
        if s.ok:
            assert s.value is not None and p.value is not None
            assert s.value["sum"] == p.value["sum"]  # bitwise identical, not just close
            assert np.array_equal(s.value["w"], p.value["w"])


def test_results_in_job_order_when_finishing_out_of_order() -> None:
    jobs = [0.6, 0.0, 0.3, 0.0]
    rows = run_jobs(sleep_then_return, jobs, n_jobs=2)
    assert [r.value for r in rows] == jobs


@pytest.mark.parametrize("backend", ["loky", "threading", "multiprocessing"])
def test_backends(backend: str) -> None:
    rows = run_jobs(eig_job, JOBS, n_jobs=2, backend=backend)
    _check_rows(rows)


def test_worker_threads_capped_to_one() -> None:
    rows = run_jobs(thread_env, range(4), n_jobs=2, backend="loky")
    assert {r.value for r in rows} == {("1", "1", "1", "1")}


def test_dead_worker_becomes_a_row_and_others_finish() -> None:
    rows = run_jobs(die_on_one, range(5), n_jobs=2)
    assert [r.ok for r in rows] == [True, False, True, True, True]
    assert [r.value for r in rows if r.ok] == [0, 2, 3, 4]
    assert rows[1].error is not None and rows[1].error.startswith("WorkerDied: ")


def test_bad_arguments_and_empty() -> None:
    assert run_jobs(eig_job, []) == []
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="n_jobs"):
            run_jobs(eig_job, JOBS, n_jobs=bad)  # type: ignore[arg-type]


def test_progress_bar_on_given_console_and_off_when_not_terminal(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from rich.console import Console

    buf = io.StringIO()
    console = Console(file=buf, force_terminal=True, width=80)
    run_jobs(eig_job, range(3), progress=True, description="tuning", console=console)
    assert "tuning" in buf.getvalue() and "3/3" in buf.getvalue()
    run_jobs(eig_job, range(3))  # progress=None and stderr is not a terminal here
    run_jobs(eig_job, range(3), n_jobs=2, progress=False)
    assert capsys.readouterr().err == ""


def test_orphaned_workers_stop_when_parent_is_killed(tmp_path: Path) -> None:
    pid_file = tmp_path / "pids"
    code = f"""
        import sys
        sys.path[:0] = [{str(HERE)!r}, {str(REPO)!r}]
        from cddopt.study.runner import run_jobs
        from test_study_runner import pid_then_sleep
        run_jobs(pid_then_sleep, [{str(pid_file)!r}] * 4, n_jobs=2)
    """
    parent = subprocess.Popen([sys.executable, "-c", textwrap.dedent(code)],
                              stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        pids: list[int] = []
        while time.monotonic() < deadline:
            if pid_file.exists():
                pids = [int(x) for x in pid_file.read_text().split()]
                if len(pids) >= 2:
                    break
            time.sleep(0.05)
        assert len(pids) >= 2, "workers did not start"
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=10)
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and any(_alive(p) for p in pids):
            time.sleep(0.1)
        survivors = [p for p in pids if _alive(p)]
    finally:
        if parent.poll() is None:
            parent.kill()
    for p in survivors:  # do not leave them behind even if the test fails
        os.kill(p, signal.SIGKILL)
    assert survivors == [], "orphaned workers kept running"


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            state = fh.read().rsplit(")", 1)[1].split()[0]
        return state not in ("Z", "X")
    except FileNotFoundError:
        return False
    except OSError:  # pragma: no cover - no /proc: fall back to signal 0
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True


def unpicklable_result(x: int) -> object:
    if x == 2:
        import threading

        return threading.Lock()  # cannot be pickled back to the parent
    return x


def test_unpicklable_result_is_a_row() -> None:
    rows = run_jobs(unpicklable_result, range(4), n_jobs=2)
    assert [r.ok for r in rows] == [True, True, False, True]
    assert rows[2].error is not None and not rows[2].error.startswith("WorkerDied")


_CHURN = """
import resource, sys
import numpy as np
from cddopt.study import runner

def churn():  # minor page faults of allocating and freeing 200 arrays of 320 kB
    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(200):
        a = np.ones(40_000)
        del a
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0

before = churn()
raised = runner._undo_malloc_trim()
churn()  # the heap grows once
print(before, raised, churn(), runner._undo_malloc_trim())
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc mallopt")
@pytest.mark.parametrize("trim", ["65536", None])
def test_worker_started_with_malloc_trim_reuses_its_memory(trim: str | None) -> None:
    env = {k: v for k, v in os.environ.items() if k != "MALLOC_TRIM_THRESHOLD_"}
    if trim:
        env["MALLOC_TRIM_THRESHOLD_"] = trim  # as dask's nannies start their workers
    out = subprocess.run([sys.executable, "-c", _CHURN], env=env, capture_output=True,
                         text=True, check=True).stdout.split()
    before, raised, after, again = int(out[0]), out[1] == "True", int(out[2]), out[3]
    pages = 40_000 * 8 // 4096
    if trim:
        # each array was a fresh mmap: its pages faulted in on every allocation
        assert before >= 200 * pages * 0.9
        assert raised and after < before / 20
    else:  # nothing to undo: glibc's adaptive threshold already reuses the heap
        assert not raised and before < 200 * pages / 4 and after < 200 * pages / 4
    assert again == "False"  # once per process
