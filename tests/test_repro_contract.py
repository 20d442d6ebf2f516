"""Issue 15: the same answer every time, and no file written where it should not be.

One test (or one parametrised case) per finding of the issue; the CLI cases run a
real subprocess and check the exit code.  Results files are compared dataset by
dataset, bit for bit, except :data:`PROVENANCE` (when the file was written and how
many stage results came from the cache: they describe the run, not its answer).
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from cddopt.study import fsio
from cddopt.study.cache import SCHEMA_VERSION, StageCache
from cddopt.study.h5codec import payload_digest
from cddopt.study.results import read_results, write_results

ROOT = Path(__file__).resolve().parents[1]
SMOKE_TEXT = (ROOT / "configs" / "smoke.yaml").read_text(encoding="utf-8")

#: The only datasets of results.h5 allowed to differ between runs of one study:
#: provenance of the run, not results.  (The tuning wall time is kept out of the
#: stage payloads altogether, so it is not here.)
PROVENANCE = {"meta/created_utc", "meta/cache_hits", "meta/cache_misses"}

#: smoke.yaml at the paper's mesh (100 elements).  At smoke's 20 elements the matrices
#: are too small for OpenBLAS to split over threads, so an unpinned stage would give
#: the same bits and the test could not see it; at 100 elements it does not (measured:
#: Craig–Bampton A differs by 0.07 between 1 and 2 BLAS threads).
SMOKE_100 = SMOKE_TEXT.replace("fem: {n_elements: 20}", "fem: {n_elements: 100}")
assert SMOKE_100 != SMOKE_TEXT


def _cli(*args: str, cwd: Path, env: dict[str, str] | None = None,
         timeout: float = 300) -> subprocess.CompletedProcess[str]:
    full_env = dict(os.environ, **(env or {}))
    full_env.pop("CDDOPT_DEBUG", None)
    return subprocess.run([sys.executable, "-m", "cddopt", *args], cwd=cwd, env=full_env,
                          capture_output=True, text=True, timeout=timeout)


def _datasets(path: Path) -> dict[str, object]:
    out: dict[str, object] = {}
    with h5py.File(path, "r") as f:
        def visit(name: str, obj: object) -> None:
            if isinstance(obj, h5py.Dataset):
                out[name] = (None if obj.shape is None else obj[()], str(obj.dtype),
                             dict(obj.attrs))
        f.visititems(visit)
    return out


def _bitwise_differences(a: Path, b: Path) -> list[str]:
    da, db = _datasets(a), _datasets(b)
    diffs = sorted(set(da) ^ set(db))
    for name in sorted(set(da) & set(db) - PROVENANCE):
        (x, tx, ax), (y, ty, ay) = da[name], db[name]
        if tx != ty or {k: str(v) for k, v in ax.items()} != {k: str(v) for k, v in ay.items()}:
            diffs.append(name)
        elif isinstance(x, np.ndarray):
            same = x.shape == y.shape and (x.tolist() == y.tolist() if x.dtype.kind == "O"
                                           else x.tobytes() == y.tobytes())
            if not same:
                diffs.append(name)
        elif x != y and not _same_nan(x, y):
            diffs.append(name)
    return diffs


def _same_nan(x, y) -> bool:
    """Two scalar NaNs with the same bits (a settle time that never comes) are the same."""
    return (isinstance(x, (float, np.floating)) and isinstance(y, (float, np.floating))
            and np.float64(x).tobytes() == np.float64(y).tobytes())


# =========================================================================== 1. determinism
@pytest.fixture(scope="module")
def smoke_runs(tmp_path_factory) -> dict[str, Path]:
    """smoke (100 elements) run three ways; returns the run folders and caches."""
    from cddopt.study.pipeline import plan_study
    from cddopt.study.schema import load_study

    base = tmp_path_factory.mktemp("determinism")
    (base / "smoke.yaml").write_text(SMOKE_100, encoding="utf-8")
    r1 = _cli("run", "smoke.yaml", "-q", "--jobs", "1", "--out", "j1", "--cache", "c1", cwd=base)
    assert r1.returncode in (0, 1), r1.stderr
    r2 = _cli("run", "smoke.yaml", "-q", "--jobs", "2", "--out", "j2", "--cache", "c2", cwd=base)
    assert r2.returncode == r1.returncode, r2.stderr
    # one model stage forced into the parent, with 2 BLAS threads: with exactly one job
    # missing, the run computes it in the parent (`_run_cached_first`) -- the situation
    # of a rerun after a kill in the middle of one radius's CB stage
    shutil.copytree(base / "c2", base / "c3")
    plan = plan_study(load_study(base / "smoke.yaml"))
    cache = StageCache(base / "c3")
    for stage in ("cb", "fit"):
        cache.entry_path(stage, plan.model_keys[0.02][stage]).unlink()
    threads = {v: "2" for v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    r3 = _cli("run", "smoke.yaml", "-q", "--jobs", "2", "--out", "parent", "--cache", "c3",
              cwd=base, env=threads)
    assert r3.returncode == r1.returncode, r3.stderr
    return {"base": base, "j1": base / "j1", "j2": base / "j2", "parent": base / "parent"}


@pytest.mark.parametrize("other", ["j2", "parent"], ids=["jobs-2", "parent-2-blas-threads"])
def test_results_are_bit_identical_whatever_jobs_and_threads(smoke_runs, other):
    """Finding 1.1-1.4: tables depended on --jobs and on the BLAS threads of the parent."""
    diffs = _bitwise_differences(smoke_runs["j1"] / "results.h5",
                                 smoke_runs[other] / "results.h5")
    assert diffs == [], f"results.h5 of --jobs 1 and {other} differ in {diffs[:10]}"


@pytest.mark.slow
def test_dask_and_shards_give_the_same_bits(smoke_runs):
    """Finding 1.1 for the other backends: a dask LocalCluster, and two shards into one
    folder (each shard file holds the same bits as the full run for its jobs)."""
    pytest.importorskip("dask.distributed")
    base = smoke_runs["base"]
    r = _cli("run", "smoke.yaml", "-q", "--jobs", "2", "--backend", "dask", "--out", "dask",
             "--cache", "cd", cwd=base)
    assert r.returncode in (0, 1), r.stderr
    assert _bitwise_differences(smoke_runs["j1"] / "results.h5", base / "dask" / "results.h5") \
        == []
    for i in (1, 2):
        r = _cli("run", "smoke.yaml", "-q", "--shard", f"{i}/2", "--out", "sh", "--cache", "cs",
                 cwd=base)
        assert r.returncode in (0, 1), r.stderr
    full = _datasets(smoke_runs["j1"] / "results.h5")
    compared = 0
    for shard in sorted((base / "sh" / "shards").glob("shard-*.h5")):
        with h5py.File(shard, "r") as f:
            # results layout 2: one group per design, in_run an attribute
            mine = {f"designs/{k}" for k in f["designs"] if f["designs"][k].attrs["in_run"]}
        for name, (value, _dtype, _attrs) in _datasets(shard).items():
            if not (name.startswith("models/") or any(name.startswith(j + "/") for j in mine)):
                continue
            if name.endswith("/in_run"):
                continue
            ref = full[name][0]
            # bits, also of numpy scalars (a never-settled move's NaN != NaN)
            same = (value.tolist() == ref.tolist() if isinstance(value, np.ndarray) and
                    value.dtype.kind == "O" else
                    np.asarray(value).tobytes() == np.asarray(ref).tobytes()
                    if isinstance(value, (np.ndarray, np.generic)) else value == ref)
            assert same, f"{shard.name}: {name} differs from the full run"
            compared += 1
    assert compared > 100


def test_every_job_runs_with_one_blas_thread_even_in_the_parent():
    """Finding 1.2: the parent computed stages with the process's BLAS thread count."""
    from threadpoolctl import threadpool_info, threadpool_limits

    from cddopt.study.runner import run_jobs

    def blas_threads(_job: int) -> list[int]:
        return sorted({p["num_threads"] for p in threadpool_info()
                       if p["user_api"] == "blas"})

    with threadpool_limits(limits=2):
        if not any(p["num_threads"] == 2 for p in threadpool_info() if p["user_api"] == "blas"):
            pytest.skip("this BLAS cannot run 2 threads here")
        rows = run_jobs(blas_threads, [0, 1], n_jobs=1)
    assert [r.value for r in rows] == [[1], [1]]


def test_tuning_payload_holds_no_wall_time(smoke_runs):
    """Finding 1.5 (part): the cached tuning payload held its wall time, so two
    computations of one key stored two payloads; timings are provenance now."""
    tree = read_results(smoke_runs["j1"])
    done = [j for j in tree["jobs"].values() if j.get("done")]
    assert done and all("wall_s" not in j["result"] for j in done)


# =========================================================================== 2. writes
def test_report_html_path_dev_null_is_refused(smoke_runs):
    """Finding 2.1: `report --html-path /dev/null` renamed a file over /dev/null."""
    before = os.stat("/dev/null")
    res = _cli("report", "j1", "--html-path", "/dev/null", cwd=smoke_runs["base"])
    assert res.returncode == 3, res.stderr
    assert "refusing to write /dev/null: it is a device" in res.stderr
    after = os.stat("/dev/null")
    assert stat.S_ISCHR(after.st_mode) and after.st_ino == before.st_ino


@pytest.mark.slow  # ~20 s: renders every figure of the page
def test_planted_temp_symlink_is_not_followed(smoke_runs, tmp_path):
    """Finding 2.2: a planted `.report.html.tmp -> ../victim.txt` was written through."""
    run = tmp_path / "run"
    shutil.copytree(smoke_runs["j1"], run)
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me")
    (run / ".report.html.tmp").symlink_to("../victim.txt")
    res = _cli("report", "run", "--html", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert victim.read_text() == "keep me"
    report = run / "report.html"
    assert report.is_file() and not report.is_symlink()
    assert report.read_text(encoding="utf-8").lstrip().lower().startswith("<!doctype html")
    assert [p.name for p in run.iterdir() if p.name.endswith(".tmp")] == [".report.html.tmp"]


def test_symlinked_target_is_refused(smoke_runs, tmp_path):
    """Finding 2.2 (target): report.html a symlink to another file is refused, exit 3."""
    run = tmp_path / "run"
    shutil.copytree(smoke_runs["j1"], run)
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me")
    (run / "report.html").symlink_to(victim)
    res = _cli("report", "run", "--html", cwd=tmp_path)
    assert res.returncode == 3, res.stderr
    assert "it is a symbolic link" in res.stderr
    assert victim.read_text() == "keep me" and (run / "report.html").is_symlink()


@pytest.mark.parametrize("kind", ["symlink", "folder", "fifo", "device"])
def test_atomic_write_refuses_what_is_not_a_regular_file(tmp_path, kind):
    target = tmp_path / "out.txt"
    other = tmp_path / "other.txt"
    other.write_text("keep")
    if kind == "symlink":
        target.symlink_to(other)
    elif kind == "folder":
        target.mkdir()
    elif kind == "fifo":
        os.mkfifo(target)
    else:
        target = Path("/dev/null")
    with pytest.raises(fsio.OutputRefused, match="refusing to write"):
        fsio.atomic_write(target, "data")
    assert other.read_text() == "keep"
    assert not list(tmp_path.glob(".*.tmp"))


def test_atomic_write_never_writes_through_a_planted_temp_name(tmp_path):
    """Finding 2.2 without the page: names planted beside the target (the old fixed
    temp name, and a symlink at every name of the old schemes) are not used."""
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me")
    run = tmp_path / "run"
    run.mkdir()
    for name in (".tables.md.tmp", f".tables.md.{os.getpid()}.tmp"):
        (run / name).symlink_to("../victim.txt")
    fsio.atomic_write(run / "tables.md", "| a |\n")
    assert victim.read_text() == "keep me"
    assert (run / "tables.md").read_text() == "| a |\n" and not (run / "tables.md").is_symlink()


def test_atomic_write_replaces_a_regular_file_and_leaves_no_temp(tmp_path):
    target = tmp_path / "t.csv"
    fsio.atomic_write(target, "a")
    fsio.atomic_write(target, b"b")
    assert target.read_bytes() == b"b" and sorted(os.listdir(tmp_path)) == ["t.csv"]


def test_every_output_goes_through_the_one_writer():
    """Finding 2: four writers with three temp-name schemes; now fsio.atomic_write only.
    No module outside fsio opens a file for writing or renames one over a target."""
    allowed = {
        # moves a corrupt entry aside (a rename inside the cache, not an output write)
        ("cddopt/study/cache.py", "os.replace(path, dest)"),
        # the developer tool that regenerates a source file of the package
        ("cddopt/_kernelgen.py", "TARGET.write_text(module_source(shipped_patterns()))"),
    }
    pattern = re.compile(r"os\.replace\(|\.write_text\(|\.write_bytes\(|os\.rename\(|"
                         r"\.rename\(|open\([^)]*[\"'][wax]b?[\"']|os\.O_CREAT")
    found = []
    for path in sorted((ROOT / "cddopt").rglob("*.py")):
        rel = str(path.relative_to(ROOT))
        if rel == "cddopt/study/fsio.py":
            continue
        for line in path.read_text(encoding="utf-8").splitlines():
            code = line.split("#")[0]
            if pattern.search(code) and ">>>" not in line and \
                    (rel, line.strip()) not in allowed:
                found.append(f"{rel}: {line.strip()}")
    # renaming the whole run folder aside (--force) is a move, not a write
    found = [f for f in found if "real.rename(aside)" not in f]
    assert found == []


# =========================================================================== 3. one run per folder
def test_second_run_into_a_locked_folder_exits_3_naming_the_holder(tmp_path):
    """Finding 3: two studies into one --out at once; the second silently lost."""
    (tmp_path / "smoke.yaml").write_text(SMOKE_TEXT, encoding="utf-8")
    with fsio.folder_lock(tmp_path / "shared", "output folder"):
        res = _cli("run", "smoke.yaml", "-q", "--out", "shared", "--cache", "cB", cwd=tmp_path,
                   timeout=120)
    assert res.returncode == 3, res.stderr
    assert f"output folder shared is in use by another cddopt process (pid {os.getpid()} on " \
           f"host {fsio.HOST}, started " in res.stderr
    assert not (tmp_path / "shared" / "results.h5").exists()
    assert not (tmp_path / "cB").exists()  # nothing computed


def test_two_studies_into_one_out_at_once(tmp_path):
    """Finding 3 as reported: the first run holds the folder; the second exits 3."""
    (tmp_path / "smoke.yaml").write_text(SMOKE_TEXT, encoding="utf-8")
    (tmp_path / "other.yaml").write_text(SMOKE_TEXT.replace("name: smoke", "name: other"),
                                         encoding="utf-8")
    first = subprocess.Popen([sys.executable, "-m", "cddopt", "run", "smoke.yaml", "-q",
                              "--out", "shared", "--cache", "cA"], cwd=tmp_path,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lock = tmp_path / "shared" / fsio.LOCK_NAME
        deadline = time.monotonic() + 60
        while not (lock.exists() and str(first.pid) in lock.read_text()):
            assert first.poll() is None and time.monotonic() < deadline, "first run not started"
            time.sleep(0.05)
        second = _cli("run", "other.yaml", "-q", "--out", "shared", "--cache", "cB",
                      cwd=tmp_path, timeout=120)
        out, err = first.communicate(timeout=300)
    finally:
        if first.poll() is None:
            first.kill()
    assert second.returncode == 3, second.stderr
    assert f"pid {first.pid}" in second.stderr
    assert first.returncode in (0, 1), err
    assert read_results(tmp_path / "shared")["meta"]["study_name"] == "smoke"
    assert not (tmp_path / "shared" / fsio.LOCK_NAME).exists()  # released and removed


def test_cache_clear_refuses_while_a_run_uses_the_cache(tmp_path):
    """Finding 6.2: `cache clear` during a run deleted a live writer's temp file."""
    cache = tmp_path / "c"
    StageCache(cache).put("fe", "a" * 64, {"x": 1.0}, version=1)
    with fsio.folder_lock(cache, "cache", shared=True):
        res = _cli("cache", "clear", "--cache", "c", cwd=tmp_path, timeout=60)
    assert res.returncode == 3, res.stderr
    assert f"cache c is in use by another cddopt process (pid {os.getpid()}" in res.stderr
    assert StageCache(cache).info()["fe"].entries == 1
    res = _cli("cache", "clear", "--cache", "c", cwd=tmp_path, timeout=60)
    assert res.returncode == 0, res.stderr
    assert "removed 1 entries" in res.stdout


def test_cache_clear_keeps_a_live_writers_temp_file(tmp_path):
    """Finding 6.2 (without the lock): a live writer's temp file is its own."""
    cache = StageCache(tmp_path)
    cache.put("fe", "b" * 64, {"x": 1.0}, version=1)
    folder = cache.entry_path("fe", "b" * 64).parent
    live = folder / f".{'c' * 64}.h5~{fsio.HOST}~{os.getpid()}~0123abcd.tmp"
    dead = folder / f".{'d' * 64}.h5~{fsio.HOST}~999999999~0123abce.tmp"
    live.write_bytes(b"being written")
    dead.write_bytes(b"left by a killed writer")
    assert cache.clear() == 1
    assert live.exists() and not dead.exists()


# =========================================================================== 4. bounded work
BOUND_CASES = [
    ("duration-1e4", ("duration: 0.3", "duration: 1e4"), "GiB"),
    ("duration-1e9", ("duration: 0.3", "duration: 1e9"), "integration steps"),
    ("duration-1e308", ("duration: 0.3", "duration: 1e308"), "integration steps"),
    ("sample_period-1e-12", ("jobs: 1", "controller: {sample_period: 1.0e-12}\njobs: 1"),
     "set by controller.sample_period"),
    ("solver.step-1e-12", ("jobs: 1", "solver: {step: 1.0e-12}\njobs: 1"), "set by solver.step"),
    ("derivative_freq_hz-1e12", ("jobs: 1", "controller: {derivative_freq_hz: 1.0e12}\njobs: 1"),
     "controller.derivative_freq_hz: 1e+12 Hz is outside the plausible range"),
    ("radii-mm", ("radii: [0.012, 0.020]", "radii: [12, 20]\nnominal_radius: 12"),
     "did you give mm?"),
    ("radii-1e308", ("radii: [0.012, 0.020]", "radii: [0.012, 1e308]"), "did you give mm?"),
    ("length-mm", ("lengths: [0.33, 0.53]", "lengths: [0.33, 530]"), "did you give mm?"),
    ("n_elements-true", ("n_elements: 20", "n_elements: true"),
     "model.fem.n_elements: Input should be a valid integer"),
    ("radius-true", ("radii: [0.012, 0.020]", "radii: [0.012, true]"),
     "radii[1]: Input should be a valid number"),
]


@pytest.mark.parametrize("case", BOUND_CASES, ids=[c[0] for c in BOUND_CASES])
def test_work_and_units_are_bounded_before_anything_runs(tmp_path, case):
    """Findings 4 and 6.1: these passed validation, then ran out of memory or were
    read as other numbers."""
    _, (old, new), expect = case
    assert old in SMOKE_TEXT
    text = SMOKE_TEXT.replace(old, new, 1)
    if new.startswith("radii: [12"):
        text = text.replace("nominal_radius: 0.012\n", "")
    (tmp_path / "s.yaml").write_text(text, encoding="utf-8")
    res = _cli("run", "s.yaml", "--dry-run", cwd=tmp_path, timeout=60)
    assert res.returncode == 2, res.stdout + res.stderr
    assert res.stderr.startswith("error: s.yaml:") and expect in res.stderr, res.stderr
    assert "Traceback" not in res.stderr
    assert list(tmp_path.iterdir()) == [tmp_path / "s.yaml"]


def test_non_finite_numbers_in_tables_are_reported_not_a_crash(smoke_runs, tmp_path):
    """Finding 4.4: radius 1e308 gave OverflowError in build_tables; report exited 4."""
    from cddopt.study.report import build_tables, render

    tree = read_results(smoke_runs["j1"])
    for job in tree["jobs"].values():
        if job["radius"] == 0.02:
            job["radius"] = 1e308
    tables = build_tables(tree)
    row = next(r for r in tables["tradeoff"] if r["radius [m]"] == 1e308)
    assert row["beam mass [kg]"] == float("inf")
    assert "inf" in render(tables, "markdown")
    write_results(tmp_path / "run", tree)
    res = _cli("report", "run", cwd=tmp_path, timeout=120)
    assert res.returncode in (0, 1), res.stderr
    assert "internal error" not in res.stderr


# =========================================================================== 5. hostile entries
def _plant_entry(path: Path, stage: str, key: str, build, payload_for_digest) -> None:
    """An entry file with every attribute right and a valid sha256 of its payload."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w", libver=("earliest", "v110"), track_order=True) as f:
        from cddopt.study.pipeline import STAGE_VERSIONS

        f.attrs.update({"schema_version": SCHEMA_VERSION, "stage": stage,
                        "stage_version": STAGE_VERSIONS[stage],
                        "key": key, "created_utc": "2026-01-01T00:00:00+00:00",
                        "cddopt_version": "x", "meta": "{}",
                        "payload_sha256": payload_digest(payload_for_digest)})
        g = f.create_group("payload", track_order=True)
        g.attrs["cddopt_kind"] = "dict"
        build(g)


def _huge(g: h5py.Group, n: int) -> None:
    ds = g.create_dataset("lpv", shape=(n,), dtype="<f8")  # declared, never written
    ds.attrs.update({"cddopt_kind": "ndarray", "dtype": "<f8"})


def _lpv_string(g: h5py.Group) -> None:
    ds = g.create_dataset("lpv", data="not a model", dtype=h5py.string_dtype("utf-8"))
    ds.attrs["cddopt_kind"] = "str"


#: 5e6 float64 = 40 MB declared in a file of a few kB (the issue's entry declared 6 GB;
#: kept small here so the test is harmless on code that would read it).
N_HUGE = 5_000_000


@pytest.mark.parametrize("kind", ["declares-huge-dataset", "lpv-is-a-string"])
def test_hostile_fit_entry_is_quarantined_and_recomputed(tmp_path, kind):
    """Findings 5.1 and 5.2: entries with a valid checksum but a huge declared dataset
    or the wrong structure were read (33 s, 11.8 GB) or crashed every run (exit 4)."""
    from cddopt.study.pipeline import ModelJob, model_job, plan_study
    from cddopt.study.schema import load_study

    (tmp_path / "s.yaml").write_text(SMOKE_TEXT, encoding="utf-8")
    study = load_study(tmp_path / "s.yaml")
    key = plan_study(study).model_keys[0.012]["fit"]
    cache = StageCache(tmp_path / "cache")
    entry = cache.entry_path("fit", key)
    if kind == "declares-huge-dataset":
        _plant_entry(entry, "fit", key, lambda g: _huge(g, N_HUGE),
                     {"lpv": np.zeros(N_HUGE)})
        reason = f"dataset payload/lpv declares {8 * N_HUGE} bytes"
    else:
        _plant_entry(entry, "fit", key, _lpv_string, {"lpv": "not a model"})
        reason = "not the structure stage 'fit' writes"
    assert entry.stat().st_size < 64 * 1024
    out = model_job(ModelJob(study, 0.012, str(tmp_path / "cache")))
    assert out["hits"]["fit"] is False  # recomputed
    assert isinstance(out["fit"]["lpv"], dict) and out["fit"]["lpv"]["radius"] == 0.012
    assert len(out["quarantined"]) == 1 and reason in out["quarantined"][0]["reason"]
    assert list((tmp_path / "cache" / "quarantine" / "fit").glob("*.reason.txt"))
    # the next run reads the recomputed entry
    again = model_job(ModelJob(study, 0.012, str(tmp_path / "cache")))
    assert again["hits"]["fit"] is True and again["quarantined"] == []


# =========================================================================== 6. signals, bad files
def test_sigterm_is_handled_like_ctrl_c(tmp_path):
    """Finding 6.3: SIGTERM printed no `error:` line and leaked semaphores."""
    (tmp_path / "smoke.yaml").write_text(SMOKE_TEXT, encoding="utf-8")
    proc = subprocess.Popen([sys.executable, "-m", "cddopt", "run", "smoke.yaml", "--jobs", "2"],
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        assert proc.stderr is not None
        seen = []
        for line in proc.stderr:  # the phases are printed on stderr as they start
            seen.append(line)
            if "model stages" in line:
                break
        time.sleep(1.5)  # the workers are computing
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    err = "".join(seen) + err
    assert proc.returncode == 143, err
    assert "error: terminated (SIGTERM)" in err
    assert "leaked" not in err and "Traceback" not in err
    deadline = time.monotonic() + 10
    while True:  # no worker outlives the run
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            break
        assert time.monotonic() < deadline, "worker processes left behind"
        time.sleep(0.1)
    assert not (tmp_path / "results" / "smoke" / "results.h5").exists()
    assert not list(tmp_path.rglob("*.tmp"))


@pytest.mark.parametrize("damage", ["not-hdf5", "truncated", "wrong-tree"])
def test_bad_results_file_is_exit_3_with_its_path(smoke_runs, tmp_path, damage):
    """Finding 6.4: a malformed results.h5 gave exit 4; a truncated one named no path."""
    run = tmp_path / "run"
    run.mkdir()
    results = run / "results.h5"
    good = (smoke_runs["j1"] / "results.h5").read_bytes()
    if damage == "not-hdf5":
        results.write_bytes(b"not an HDF5 file")
    elif damage == "truncated":
        results.write_bytes(good[: len(good) // 3])
    else:
        with h5py.File(results, "w") as f:
            f.create_dataset("something", data=1.0)
    res = _cli("report", "run", cwd=tmp_path, timeout=60)
    assert res.returncode == 3, res.stderr
    assert res.stderr.startswith("error: ") and "run/results.h5" in res.stderr
    assert "internal error" not in res.stderr

