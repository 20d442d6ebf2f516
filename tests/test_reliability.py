"""Reliability of ``cddopt run`` (issue 6): bad input, output folders, kills, concurrent
runs, read-only/full folders, corrupt cache entries and numerical failures — each
through the user-facing CLI.

Root note: the tests run as root, for whom ``chmod`` does not make a folder
read-only.  Read-only and full folders are therefore real tmpfs mounts
(``mount -t tmpfs -o size=...`` and ``mount -o remount,ro``; those tests are
skipped where mounting is not permitted) plus monkeypatched ``ENOSPC`` errors
at the moment an entry or the results file is written (always run).
"""

from __future__ import annotations

import errno
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from cddopt.cli import app
from cddopt.study.results import read_results, write_results

ROOT = Path(__file__).resolve().parents[1]
SMOKE_TEXT = (ROOT / "configs" / "smoke.yaml").read_text(encoding="utf-8")
N_ENTRIES = 16  # smoke: 2 radii x (fe, cb, fit) + 10 tunings
KEY_FILE = re.compile(r"^[0-9a-f]{64}\.h5$")
LOCATED = re.compile(r"^error: \S+\.yaml:\d+:\d+: ")


def _smoke(max_evaluations: int | None = None, **replace: str) -> str:
    """configs/smoke.yaml with some text replaced (and optimiser.max_evaluations set)."""
    text = SMOKE_TEXT
    for old, new in replace.items():
        assert old in text, old
        text = text.replace(old, new)
    if max_evaluations is not None:
        text, n = re.subn(r"max_evaluations: \d+", f"max_evaluations: {max_evaluations}", text)
        assert n == 1
    return text


#: one radius, Table I only, 10 evaluations: 2 tunings that stop at their limit (exit 1)
TINY = _smoke(max_evaluations=10, **{
    "radii: [0.012, 0.020]": "radii: [0.012]",
    "table1: {lengths: [0.33, 0.53]}": "table1: {lengths: [0.33, 0.53]}\n  table2: {enabled: "
    "false}\n  table3: {enabled: false}\n  table4: {enabled: false}"})


def _invoke(args: list[str]):
    return CliRunner().invoke(app, args, catch_exceptions=False)


def _entries(cache: Path) -> dict[str, int]:
    out: dict[str, int] = {}
    for stage in ("fe", "cb", "fit", "tuning"):
        out[stage] = sum(1 for p in (cache / stage).glob("??/*.h5") if KEY_FILE.match(p.name))
    return out


def _temp_files(*folders: Path) -> list[Path]:
    return [p for f in folders if f.exists() for p in f.rglob("*.tmp")]


def _meta_counts(run_dir: Path) -> tuple[dict[str, int], dict[str, int]]:
    meta = read_results(run_dir)["meta"]
    return json.loads(meta["cache_hits"]), json.loads(meta["cache_misses"])


def _assert_same_results(a_dir: Path, b_dir: Path) -> None:
    a, b = read_results(a_dir)["jobs"], read_results(b_dir)["jobs"]
    assert set(a) == set(b)
    for job in a:
        ra, rb = a[job], b[job]
        assert ra["done"] == rb["done"], job
        if not ra["done"]:
            continue
        for k in ("success", "status", "message", "tv1", "tv2", "cost", "n_evaluations"):
            assert ra["result"][k] == rb["result"][k], (job, k)
        np.testing.assert_array_equal(ra["result"]["gains"], rb["result"]["gains"])
        np.testing.assert_array_equal(ra["response"]["x_g"], rb["response"]["x_g"])


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted smoke run: (run folder, cache folder, exit code)."""
    base = tmp_path_factory.mktemp("reference")
    (base / "smoke.yaml").write_text(SMOKE_TEXT, encoding="utf-8")
    res = _invoke(["run", str(base / "smoke.yaml"), "-q", "--out", str(base / "run"),
                   "--cache", str(base / "cache")])
    assert res.exit_code in (0, 1), res.output
    assert _entries(base / "cache") == {"fe": 2, "cb": 2, "fit": 2, "tuning": 10}
    return base / "run", base / "cache", res.exit_code


# =========================================================================== bad input
BAD_INPUT = [
    ("yaml-syntax", "name: x\nradii: [0.012\n",
     r"s\.yaml:3:1: YAML syntax error"),
    ("unknown-key", "name: x\nmodel:\n  fem: {n_elments: 10}\n",
     r"s\.yaml:3:9: model\.fem\.n_elments: unknown key \(did you mean 'n_elements'\?\)"),
    ("missing-name", "radii: [0.012]\nnominal_radius: 0.012\n",
     r"s\.yaml:1:1: name: Field required"),
    ("missing-duration", "name: x\ntrajectories:\n  step:\n    reference: {kind: step}\n",
     r"s\.yaml:3:3: trajectories\.step\.duration: Field required"),
    ("wrong-type", "name: x\njobs: two\n",
     r"s\.yaml:2:1: jobs: Input should be a valid integer.*\(got 'two'\)"),
    ("radius-zero", "name: x\nradii: [0.012, 0.0]\nnominal_radius: 0.012\n",
     r"s\.yaml:2:16: radii\[1\]: Input should be greater than 0 \(got 0\.0\)"),
    ("radius-negative", "name: x\nradii: [-0.012]\nnominal_radius: 0.012\n",
     r"s\.yaml:2:9: radii\[0\]: Input should be greater than 0"),
    ("length-beyond-beam", _smoke(**{"max_length: 0.53}": "max_length: 0.6}"}),
     r"s\.yaml:9:42: model\.grid\.max_length: 0\.6 m is longer than the beam"),
    ("length-zero", _smoke(**{"min_length: 0.33": "min_length: 0"}),
     r"s\.yaml:9:24: model\.grid\.min_length: Input should be greater than 0"),
    ("damping-one", _smoke(**{"jobs: 1": "plant: {beam: {damping_ratio: 1.0}}\njobs: 1"}),
     r"s\.yaml:26:16: plant\.beam\.damping_ratio: Input should be less than 1"),
    ("damping-negative", _smoke(**{"jobs: 1": "plant: {beam: {damping_ratio: -0.01}}\njobs: 1"}),
     r"plant\.beam\.damping_ratio: Input should be greater than or equal to 0"),
    ("n-modes-too-many", _smoke(**{"n_modes: 2": "n_modes: 41"}),
     r"s\.yaml:8:15: model\.reduction\.n_modes: must be < the 41 interior DOFs of 20 elements"),
    ("grid-too-coarse-for-degree", _smoke(**{"degree: 1}": "degree: 5}"}),
     r"s\.yaml:10:19: model\.fit\.degree: a degree-5 fit needs at least 6 grid lengths"),
    ("trajectory-leaves-range", _smoke(**{"length: {kind: sweep}":
                                          "length: {kind: table, times: [0, 0.5], "
                                          "values: [0.4, 0.2]}"}),
     r"s\.yaml:17:58: trajectories\.pulses\.length\.values\[1\]: 0\.2 m leaves the fitted "
     r"length range"),
    ("constant-length-outside", _smoke(**{"length: {kind: sweep}":
                                          "length: {kind: constant, length: 0.6}"}),
     r"s\.yaml:17:30: trajectories\.pulses\.length\.length: 0\.6 m leaves the fitted"),
    ("table1-length-outside", _smoke(**{"lengths: [0.33, 0.53]": "lengths: [0.33, 0.73]"}),
     r"s\.yaml:20:28: studies\.table1\.lengths\[1\]: 0\.73 m is outside"),
    ("negative-duration", _smoke(**{"duration: 0.3": "duration: -0.3"}),
     r"s\.yaml:14:5: trajectories\.step\.duration: Input should be greater than 0"),
    ("negative-sample-time", _smoke(**{"jobs: 1": "controller: {sample_period: -1e-3}\njobs: 1"}),
     r"s\.yaml:26:14: controller\.sample_period: Input should be greater than 0 "
     r"\(got -0\.001\)"),
    ("sample-time-beyond-duration", _smoke(**{"jobs: 1": "controller: {sample_period: 0.5}\n"
                                              "jobs: 1"}),
     r"s\.yaml:26:14: controller\.sample_period: 0\.5 s is not shorter than "
     r"trajectories\.step\.duration"),
    ("negative-delay", _smoke(**{"reference: {kind: step}": "reference: {kind: step, delay: -1}"}),
     r"s\.yaml:13:29: trajectories\.step\.reference\.delay: Input should be greater than or"),
    ("unknown-trajectory", _smoke(**{"lengths: [0.33, 0.53]}": "lengths: [0.33, 0.53], "
                                     "trajectory: stp}"}),
     r"studies\.table1\.trajectory: 'stp' is not a trajectory .*did you mean 'step'\?"),
    ("nominal-not-a-radius", _smoke(**{"nominal_radius: 0.012": "nominal_radius: 0.014"}),
     r"s\.yaml:5:1: nominal_radius: 0\.014 m is not one of radii"),
    ("duplicate-key", "name: x\njobs: 1\njobs: 2\n",
     r"s\.yaml:3:1: duplicate key 'jobs' \(first defined at line 2, column 1\)"),
    ("python-tag", "name: x\ndescription: !!python/object/apply:os.system ['touch pwned']\n",
     r"s\.yaml:2:14: tags are not allowed"),
    ("alias-bomb", "a: &a [x, x, x, x, x, x, x, x, x]\nb: &b [*a, *a, *a, *a, *a, *a, *a]\n"
     "c: &c [*b, *b, *b, *b, *b, *b, *b]\nd: [*c, *c, *c, *c, *c, *c, *c]\nname: x\n",
     r"s\.yaml:1:4: anchors are not allowed \(found &a\)"),
    ("unsafe-study-name", "name: ../../etc\n",
     r"s\.yaml:1:1: name: Value error, must be 1–64 characters"),
    ("unsafe-trajectory-name", _smoke(**{"  pulses:\n": "  pul/ses:\n"}),
     r"s\.yaml:15:3: trajectories\.pul/ses: trajectory name 'pul/ses' must be 1–64"),
    ("output-dotdot", _smoke(**{"directory: results/{name}": "directory: ../elsewhere"}),
     r"s\.yaml:24:3: output\.directory: Value error, each folder name must be"),
    ("output-absolute", _smoke(**{"directory: results/{name}": "directory: /tmp/elsewhere"}),
     r"s\.yaml:24:3: output\.directory: Value error, must be a non-empty relative path"),
    ("cache-absolute", _smoke(**{"cache: .cddopt-cache": "cache: /var/tmp/c"}),
     r"s\.yaml:25:3: output\.cache: Value error, must be a non-empty relative path"),
]


@pytest.mark.parametrize(("text", "pattern"), [c[1:] for c in BAD_INPUT],
                         ids=[c[0] for c in BAD_INPUT])
def test_bad_study_file_is_refused_with_location_and_nothing_written(text, pattern, tmp_path,
                                                                     monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "s.yaml").write_text(text, encoding="utf-8")
    res = _invoke(["run", "s.yaml", "-q"])
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output
    assert re.search(pattern, res.output), res.output
    assert LOCATED.match(res.output) or res.output.startswith("error: s.yaml: "), res.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.yaml"]  # nothing written


def test_oversize_and_non_utf8_files_are_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "big.yaml").write_text("name: x\n" + "#" * (300 * 1024) + "\n")
    res = _invoke(["run", "big.yaml"])
    assert res.exit_code == 2 and "big.yaml: file larger than 256 KiB" in res.output
    (tmp_path / "latin.yaml").write_bytes("name: x\ndescription: caf\xe9\n".encode("latin-1"))
    res = _invoke(["run", "latin.yaml"])
    assert res.exit_code == 2
    assert "latin.yaml:2:17: not valid UTF-8 (byte 0xe9" in res.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.yaml", "latin.yaml"]


def test_numbers_in_exponent_form_load_as_numbers(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "s.yaml").write_text(_smoke(**{"radii: [0.012, 0.020]": "radii: [12e-3, 2e-2]",
                                               "nominal_radius: 0.012": "nominal_radius: 1.2e-2"}))
    res = _invoke(["run", "s.yaml", "--dry-run"])
    assert res.exit_code == 0, res.output
    assert "r = 0.012 m" in res.output and "r = 0.02 m" in res.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.yaml"]


# =========================================================================== output folders
def _fake_results(folder: Path, name: str) -> bytes:
    write_results(folder, {"meta": {"study_name": name, "study_json": "{}"}, "jobs": {}})
    return (folder / "results.h5").read_bytes()


def test_folder_with_another_studys_results_is_refused_then_kept_aside_with_force(
        tmp_path, monkeypatch, reference):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "smoke.yaml").write_text(SMOKE_TEXT)
    shutil.copytree(reference[1], tmp_path / ".cddopt-cache")
    old = _fake_results(tmp_path / "results" / "smoke", "other-study")
    res = _invoke(["run", "smoke.yaml", "-q"])
    assert res.exit_code == 3, res.output
    assert ("error: results/smoke already holds the results of study 'other-study'; choose "
            "another --out, or pass --force") in res.output
    assert (tmp_path / "results" / "smoke" / "results.h5").read_bytes() == old
    # the same through an explicit --out
    res = _invoke(["run", "smoke.yaml", "-q", "--out", "results/smoke"])
    assert res.exit_code == 3 and "already holds the results of study" in res.output
    res = _invoke(["run", "smoke.yaml", "-q", "--force"])
    assert res.exit_code == reference[2], res.output
    aside = [p for p in (tmp_path / "results").iterdir() if ".previous-" in p.name]
    assert len(aside) == 1 and (aside[0] / "results.h5").read_bytes() == old
    assert f"kept the previous results (the results of study 'other-study') aside in " \
           f"{aside[0]}" in res.output
    _assert_same_results(reference[0], tmp_path / "results" / "smoke")
    # rerunning the same study with the same settings replaces its own results
    res = _invoke(["run", "smoke.yaml", "-q"])
    assert res.exit_code == reference[2], res.output
    # other settings: another run
    (tmp_path / "smoke.yaml").write_text(_smoke(max_evaluations=11))
    res = _invoke(["run", "smoke.yaml", "-q"])
    assert res.exit_code == 3
    assert "already holds the results of another run of study 'smoke' with other settings" \
        in res.output


def test_force_never_moves_the_current_directory_or_the_study_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "smoke.yaml").write_text(SMOKE_TEXT)
    old = _fake_results(tmp_path, "other-study")
    res = _invoke(["run", "smoke.yaml", "-q", "--out", ".", "--force"])
    assert res.exit_code == 3, res.output
    assert "error: cannot keep . aside: it contains the current directory" in res.output
    assert (tmp_path / "results.h5").read_bytes() == old
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.h5", "smoke.yaml"]


def test_unreadable_results_count_as_another_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "smoke.yaml").write_text(SMOKE_TEXT)
    (tmp_path / "results" / "smoke").mkdir(parents=True)
    (tmp_path / "results" / "smoke" / "results.h5").write_bytes(b"not an HDF5 file")
    res = _invoke(["run", "smoke.yaml", "-q"])
    assert res.exit_code == 3, res.output
    assert "error: results/smoke already holds unreadable results (results.h5); choose " \
           "another --out, or pass --force" in res.output
    assert (tmp_path / "results" / "smoke" / "results.h5").read_bytes() == b"not an HDF5 file"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results", "smoke.yaml"]


@pytest.mark.parametrize("which", ["output", "cache"])
def test_symlink_escaping_the_current_directory_is_refused(which, tmp_path, monkeypatch):
    work, outside = tmp_path / "work", tmp_path / "outside"
    work.mkdir()
    outside.mkdir()
    monkeypatch.chdir(work)
    (work / "smoke.yaml").write_text(SMOKE_TEXT)
    (work / ("results" if which == "output" else ".cddopt-cache")).symlink_to(outside)
    res = _invoke(["run", "smoke.yaml", "-q"])
    assert res.exit_code == 3, res.output
    field = "output.directory 'results/smoke'" if which == "output" else \
        "output.cache '.cddopt-cache'"
    assert f"error: {field} resolves to {outside}" in res.output
    assert "outside the current directory (a symlink?); refused" in res.output
    assert list(outside.iterdir()) == []


def test_cache_clear_refuses_unsafe_or_unknown_stage(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for bad in ("../etc", "quarantine", "fem"):
        res = _invoke(["cache", "clear", "--cache", "c", "--stage", bad])
        assert res.exit_code == 2, res.output
        assert "Traceback" not in res.output
    res = _invoke(["cache", "clear", "--cache", "c", "--stage", "fem"])
    assert "error: --stage 'fem' is not a stage (fe, cb, fit, tuning); did you mean 'fe'?" \
        in res.output
    assert list(tmp_path.iterdir()) == []


# =========================================================================== killed runs
def _start(cwd: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "cddopt", "run", "smoke.yaml", "-q", *args],
                            cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)


def _wait_for(pred, timeout: float = 120.0, what: str = "", proc=None) -> None:
    end = time.monotonic() + timeout
    while not pred():
        if proc is not None and proc.poll() is not None:
            out, err = proc.communicate()
            raise AssertionError(f"the run ended (code {proc.returncode}) before {what}:\n"
                                 f"{out[-2000:]}\n{err[-2000:]}")
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


def _descendants(pid: int) -> set[int]:
    parents: dict[int, int] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue
        parents[int(stat.parent.name)] = int(text.rsplit(")", 1)[1].split()[1])
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        for child, parent in parents.items():
            if parent == p and child not in out:
                out.add(child)
                todo.append(child)
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


def _kill_group(p: subprocess.Popen) -> None:
    try:
        os.killpg(p.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    p.communicate()


@pytest.mark.parametrize("moment", [pytest.param("model-stages", marks=pytest.mark.slow),
                                    "tunings"])
def test_sigkill_midway_then_rerun_recomputes_only_the_rest(moment, tmp_path, reference):
    (tmp_path / "smoke.yaml").write_text(SMOKE_TEXT)
    cache = tmp_path / ".cddopt-cache"
    p = _start(tmp_path)
    try:
        if moment == "model-stages":
            _wait_for(lambda: _entries(cache)["fe"] >= 1 if cache.is_dir() else False,
                      what="the first FE entry", proc=p)
        else:
            _wait_for(lambda: _entries(cache)["tuning"] >= 2 if cache.is_dir() else False,
                      what="two tuning entries", proc=p)
        os.kill(p.pid, signal.SIGKILL)  # the run has no workers (jobs: 1)
        p.communicate()
    finally:
        _kill_group(p)
    assert p.returncode == -signal.SIGKILL
    present = _entries(cache)
    assert sum(present.values()) < N_ENTRIES, "the run finished before it was killed"
    assert not (tmp_path / "results" / "smoke" / "results.h5").exists()
    # a writer killed mid-entry leaves a temp file: simulate one of a dead process
    some = next(cache.glob("fe/??/*.h5"))
    dead = some.parent / f".{some.name}~{os.uname().nodename}~999999~abcdef.tmp"
    dead.write_bytes(some.read_bytes()[:1000])
    (tmp_path / "results" / "smoke").mkdir(parents=True, exist_ok=True)  # ... and in results
    (tmp_path / "results" / "smoke"
     / f".results.h5~{os.uname().nodename}~999999~abcd1234.tmp").write_bytes(b"\x89HDF")

    rerun = subprocess.run([sys.executable, "-m", "cddopt", "run", "smoke.yaml", "-q"],
                           cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == reference[2], rerun.stderr
    assert "quarantined" not in rerun.stdout + rerun.stderr  # no partial entry was read
    hits, misses = _meta_counts(tmp_path / "results" / "smoke")
    assert sum(misses.values()) == N_ENTRIES - sum(present.values())
    assert hits.get("tuning", 0) == present["tuning"]
    assert misses.get("tuning", 0) == 10 - present["tuning"]
    assert f"{sum(hits.values())} from cache, {sum(misses.values())} computed" in rerun.stdout
    assert _entries(cache) == {"fe": 2, "cb": 2, "fit": 2, "tuning": 10}
    assert _temp_files(cache, tmp_path / "results") == []
    _assert_same_results(reference[0], tmp_path / "results" / "smoke")


@pytest.mark.slow
def test_orphaned_workers_stop_after_the_parent_is_killed(tmp_path, reference):
    (tmp_path / "smoke.yaml").write_text(SMOKE_TEXT)
    cache = tmp_path / ".cddopt-cache"
    p = _start(tmp_path, "--jobs", "2")
    try:
        _wait_for(lambda: cache.is_dir() and _entries(cache)["tuning"] >= 1,
                  what="the first tuning entry", proc=p)
        workers = _descendants(p.pid)
        assert workers, "no worker processes found"
        os.kill(p.pid, signal.SIGKILL)  # the parent only: the workers become orphans
        p.communicate()
        _wait_for(lambda: not any(_alive(w) for w in workers), timeout=60,
                  what=f"orphaned workers {sorted(workers)} to stop")
    finally:
        _kill_group(p)
    rerun = subprocess.run([sys.executable, "-m", "cddopt", "run", "smoke.yaml", "-q",
                            "--jobs", "2"], cwd=tmp_path, capture_output=True, text=True,
                           timeout=300)
    assert rerun.returncode == reference[2], rerun.stderr
    assert _temp_files(cache, tmp_path / "results") == []
    _assert_same_results(reference[0], tmp_path / "results" / "smoke")


@pytest.mark.slow  # 15-25 s each on 2 cores: `make test-all` runs it
def test_two_runs_on_one_cache_at_the_same_time(tmp_path, reference):
    (tmp_path / "smoke.yaml").write_text(SMOKE_TEXT)
    procs = [_start(tmp_path, "--out", out, "--cache", "shared") for out in ("a", "b")]
    outs = []
    try:
        for p in procs:
            outs.append(p.communicate(timeout=300))
    finally:
        for p in procs:
            _kill_group(p)
    for p, (stdout, stderr) in zip(procs, outs, strict=True):
        assert p.returncode == reference[2], stderr
        assert "BlockingIOError" not in stdout + stderr and "error:" not in stderr
    assert _entries(tmp_path / "shared") == {"fe": 2, "cb": 2, "fit": 2, "tuning": 10}
    assert _temp_files(tmp_path / "shared", tmp_path / "a", tmp_path / "b") == []
    for out in ("a", "b"):
        _assert_same_results(reference[0], tmp_path / out)


# =========================================================================== read-only / full
def _can_mount() -> bool:
    if os.geteuid() != 0 or shutil.which("mount") is None:
        return False
    probe = Path(f"/tmp/cddopt-mount-probe-{os.getpid()}")
    probe.mkdir(exist_ok=True)
    try:
        ok = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(probe)],
                            capture_output=True).returncode == 0
        if ok:
            subprocess.run(["umount", str(probe)], check=True)
        return ok
    finally:
        probe.rmdir()


needs_mount = pytest.mark.skipif(not _can_mount(), reason="mounting a tmpfs is not permitted")


@pytest.fixture
def tmpfs(tmp_path):
    mounted: list[Path] = []

    def mount(name: str, size: str) -> Path:
        path = tmp_path / name
        path.mkdir()
        subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                       check=True)
        mounted.append(path)
        return path

    yield mount
    for path in reversed(mounted):
        subprocess.run(["umount", "-l", str(path)], check=False)


def _remount_ro(path: Path) -> None:
    subprocess.run(["mount", "-o", "remount,ro", str(path)], check=True)


@needs_mount
@pytest.mark.parametrize("which", ["cache", "output"])
def test_read_only_folder_is_refused_before_computing_and_nothing_is_lost(
        which, tmp_path, monkeypatch, tmpfs, reference):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "smoke.yaml").write_text(SMOKE_TEXT)
    ro = tmpfs("ro", "16m")
    if which == "cache":
        shutil.copytree(reference[1], ro / "cache")
        args = ["--cache", str(ro / "cache"), "--out", "run"]
    else:
        shutil.copytree(reference[0], ro / "run")
        args = ["--cache", "cache", "--out", str(ro / "run")]
    before = {p: p.read_bytes() for p in ro.rglob("*") if p.is_file()}
    _remount_ro(ro)
    res = _invoke(["run", "smoke.yaml", "-q", *args])
    assert res.exit_code == 3, res.output
    folder = f"{ro / 'cache'}" if which == "cache" else f"{ro / 'run'}"
    label = "cache folder" if which == "cache" else "output folder"
    assert (f"error: {label} {folder} is not writable: Read-only file system; nothing was "
            "computed") in res.output
    assert {p: p.read_bytes() for p in ro.rglob("*") if p.is_file()} == before
    if which == "cache":
        res = _invoke(["cache", "clear", "--cache", str(ro / "cache")])
        assert res.exit_code == 3, res.output
        assert "error: cannot clear cache" in res.output and "Read-only" in res.output
        assert {p: p.read_bytes() for p in ro.rglob("*") if p.is_file()} == before


@needs_mount
def test_full_output_folder_is_refused_before_computing(tmp_path, monkeypatch, tmpfs):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "smoke.yaml").write_text(SMOKE_TEXT)
    full = tmpfs("full", "32k")
    res = _invoke(["run", "smoke.yaml", "-q", "--out", str(full / "run"), "--cache", "cache"])
    assert res.exit_code == 3, res.output
    assert (f"error: output folder {full / 'run'} is not writable: No space left on device "
            "(the disk is full); nothing was computed") in res.output
    assert list((full / "run").iterdir()) == []


@needs_mount
def test_cache_filling_up_mid_run_keeps_the_computed_results(tmp_path, monkeypatch, tmpfs,
                                                             reference):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "smoke.yaml").write_text(SMOKE_TEXT)
    small = tmpfs("small", "1500k")
    res = _invoke(["run", "smoke.yaml", "-q", "--out", "run", "--cache", str(small / "c")])
    assert res.exit_code == 3, res.output
    assert re.search(r"error: \d+ stage result\(s\) could not be stored in the cache .*No space "
                     r"left on device.*\(the disk or quota is full\)\); this run's results are "
                     r"complete in run/results\.h5, but a rerun will recompute them", res.output)
    _assert_same_results(reference[0], tmp_path / "run")
    assert _temp_files(small) == []
    stored = _entries(small / "c")
    assert 0 < sum(stored.values()) < N_ENTRIES
    for p in (small / "c").rglob("*.h5"):  # what was stored is complete
        with h5py.File(p, "r") as f:
            assert f.attrs["schema_version"] == 1


def test_enospc_while_storing_entries_or_results_is_exit_3_and_keeps_old_results(
        tmp_path, monkeypatch, reference):
    """The same without mounts: ENOSPC injected when an entry / results.h5 is written."""
    from cddopt.study import cache as cache_mod

    monkeypatch.chdir(tmp_path)
    (tmp_path / "smoke.yaml").write_text(SMOKE_TEXT)
    shutil.copytree(reference[1], tmp_path / "cache")
    shutil.copytree(reference[0], tmp_path / "run")
    old = (tmp_path / "run" / "results.h5").read_bytes()
    import types

    from cddopt.study import fsio

    def full_disk(path, data, **kw):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    # the one writer (fsio.atomic_write) fails, as seen from one module at a time
    failing = types.SimpleNamespace(**{**vars(fsio), "atomic_write": full_disk})
    # the run folder is published as a whole (fsio.publish_folder): its writes fail
    monkeypatch.setattr(fsio, "atomic_write", full_disk)
    res = _invoke(["run", "smoke.yaml", "-q", "--out", "run", "--cache", "cache"])
    assert res.exit_code == 3, res.output
    assert re.search(r"error: cannot write the results into run: \[Errno 28\] No space left on "
                     r"device: '.*results\.h5'; nothing there was changed; the stage results "
                     r"are in the cache cache", res.output), res.output
    assert (tmp_path / "run" / "results.h5").read_bytes() == old
    assert _temp_files(tmp_path / "run", tmp_path / "cache") == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cache", "run", "smoke.yaml"]
    monkeypatch.undo()
    monkeypatch.chdir(tmp_path)
    # entries: a fresh cache whose writes fail
    monkeypatch.setattr(cache_mod, "fsio", failing)
    (tmp_path / "tiny.yaml").write_text(TINY)
    res = _invoke(["run", "tiny.yaml", "-q", "--out", "run2", "--cache", "cache2"])
    assert res.exit_code == 3, res.output
    assert "error: 5 stage result(s) could not be stored in the cache cache2" in res.output
    assert "(the disk or quota is full)" in res.output
    assert read_results(tmp_path / "run2")["jobs"]["r0.012__lti_fixed__l0.33"]["done"]
    assert _temp_files(tmp_path / "cache2") == []


# =========================================================================== corrupt cache
def _flip_payload_byte(path: Path) -> None:
    with h5py.File(path, "r") as f:
        offset = f["payload/result/gains"].id.get_offset()
    raw = bytearray(path.read_bytes())
    raw[offset + 3] ^= 0x10
    path.write_bytes(bytes(raw))


def test_corrupt_entries_are_quarantined_recomputed_and_reported(tmp_path, monkeypatch,
                                                                 reference):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "smoke.yaml").write_text(SMOKE_TEXT)
    cache = tmp_path / "cache"
    shutil.copytree(reference[1], cache)
    fit = sorted(cache.glob("fit/??/*.h5"))[0]
    tunings = sorted(cache.glob("tuning/??/*.h5"))
    fit.write_bytes(fit.read_bytes()[: fit.stat().st_size // 2])  # truncated
    _flip_payload_byte(tunings[0])  # bit flip in the gains
    with h5py.File(tunings[1], "r+") as f:  # written by another (future) schema
        f.attrs["schema_version"] = 99
    res = _invoke(["run", "smoke.yaml", "-q", "--out", "run", "--cache", "cache"])
    assert res.exit_code == reference[2], res.output
    assert "3 corrupt cache entries quarantined and recomputed" in res.output
    assert f"quarantined fit entry {fit.stem[:12]}: unreadable" in res.output
    assert f"quarantined tuning entry {tunings[0].stem[:12]}: checksum mismatch" in res.output
    assert f"quarantined tuning entry {tunings[1].stem[:12]}: schema version 99, expected 1" \
        in res.output
    hits, misses = _meta_counts(tmp_path / "run")
    assert misses == {"cb": 0, "fe": 0, "fit": 1, "tuning": 2} or \
        (misses.get("fit"), misses.get("tuning")) == (1, 2)
    reasons = sorted(p.read_text() for p in (cache / "quarantine").rglob("*.reason.txt"))
    assert len(reasons) == 3 and len(list((cache / "quarantine").rglob("*.h5"))) == 3
    _assert_same_results(reference[0], tmp_path / "run")
    # the recomputed entries are valid again: a third run computes nothing
    res = _invoke(["run", "smoke.yaml", "-q", "--out", "run", "--cache", "cache"])
    assert "12 from cache, 0 computed" in res.output and "quarantined" not in res.output

    # cache info / clear --stage
    res = _invoke(["cache", "info", "--cache", "cache"])
    assert res.exit_code == 0, res.output
    lines = {ln.split()[0]: ln for ln in res.output.splitlines()}
    assert re.search(r"^fit\s+2 entries .* 1 quarantined$", lines["fit"])
    assert re.search(r"^tuning\s+10 entries .* 2 quarantined$", lines["tuning"])
    assert re.search(r"^fe\s+2 entries\s+[\d.]+ MB$", lines["fe"])
    res = _invoke(["cache", "clear", "--cache", "cache", "--stage", "tuning"])
    assert res.exit_code == 0 and "removed 10 entries from cache (stage tuning)" in res.output
    assert _entries(cache) == {"fe": 2, "cb": 2, "fit": 2, "tuning": 0}
    assert not (cache / "quarantine" / "tuning").exists()
    assert len(list((cache / "quarantine" / "fit").glob("*.h5"))) == 1
    res = _invoke(["cache", "clear", "--cache", "cache"])
    assert res.exit_code == 0 and "removed 6 entries from cache" in res.output
    res = _invoke(["cache", "info", "--cache", "cache"])
    assert res.output.strip() == "cache: empty"


# =========================================================================== numerical failures
def _run_text(tmp_path, monkeypatch, text: str):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "s.yaml").write_text(text)
    res = _invoke(["run", "s.yaml", "-q", "--out", "run", "--cache", "cache"])
    return res, read_results(tmp_path / "run")


def test_gain_sets_that_destabilise_the_loop_become_rows(tmp_path, monkeypatch):
    # a 20 ms sampled PID cannot hold the 15 Hz starting design: every loop diverges
    res, results = _run_text(tmp_path, monkeypatch, _smoke(max_evaluations=20, **{
        "jobs: 1": "controller: {sample_period: 0.02}\njobs: 1"}))
    assert res.exit_code == 1, res.output
    assert "10 of 10 designs done" in res.output
    # the 8 tunings failed; the 2 evaluated (interpolated) schedules are results
    assert "8 job(s) did not succeed (see the failures table)" in res.output
    fails = results["failures"]
    assert "r0.012__lpv_interp" not in fails and "r0.02__lpv_interp" not in fails
    assert re.match(r"unstable: diverged: encoder or gripper exceeded 1000 x max\|r\| at t = ",
                    results["jobs"]["r0.012__lpv_interp"]["result"]["message"])
    assert "final gains give an unstable loop (diverged" in fails["r0.012__lti_sweep"]
    for job in results["jobs"].values():
        assert job["done"] and job["result"]["stable"] is False
        assert job["result"]["status"] != 1 or not job["result"]["success"]
    assert "| 0.012 | interpolated LPV PID |" in res.output
    row = next(ln for ln in res.output.splitlines() if "| 0.012 | interpolated LPV PID |" in ln)
    assert "| unstable |" in row and "| no |" in row  # its verdict, not a failed job


def test_optimisations_at_their_iteration_limit_become_rows(tmp_path, monkeypatch):
    res, results = _run_text(tmp_path, monkeypatch, _smoke(max_evaluations=10))
    assert res.exit_code == 1, res.output
    assert "10 of 10 designs done" in res.output
    limit = {k: v for k, v in results["failures"].items()
             if v.startswith("not converged: stopped at the evaluation limit (10 simulations)")}
    assert limit, results["failures"]
    for k in limit:
        r = results["jobs"][k]["result"]
        assert r["success"] is False and r["status"] == 0 and r["converged"] is False
        assert 0 < r["n_evaluations"] <= 10 and r["cost_history"].size == r["n_evaluations"]
    assert "not converged" in res.output
    ok = [k for k, j in results["jobs"].items() if k not in results["failures"]]
    assert all(results["jobs"][k]["done"] for k in ok)


def test_a_failing_fit_becomes_rows_and_the_other_radius_completes(tmp_path, monkeypatch):
    # r = 4 mm, 3 modes over 0.1-0.53 m: two zero branches of a_g collide (real -> complex)
    res, results = _run_text(tmp_path, monkeypatch, _smoke(max_evaluations=20, **{
        "radii: [0.012, 0.020]": "radii: [0.004, 0.012]",
        "n_modes: 2": "n_modes: 3",
        "n_lengths: 5, min_length: 0.33": "n_lengths: 12, min_length: 0.1"}))
    assert res.exit_code == 1, res.output
    fails = results["failures"]
    assert re.match(r"ModelError: ag zeros: 2 complex pairs and 2 real roots at l = .* two "
                    r"branches collide and change kind", fails["r0.004__model"])
    assert fails["r0.004__lti_sweep"] == "model stages failed for this radius"
    done = {k for k, j in results["jobs"].items() if j["done"]}
    assert done and all(k.startswith("r0.012") for k in done)
    assert all(j["done"] for k, j in results["jobs"].items() if k.startswith("r0.012"))
    assert "| r0.004/model | ModelError: ag zeros" in res.output


# =========================================================================== exit codes
def test_every_documented_exit_code(tmp_path, reference):
    """README's table, each code from a real subprocess."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    table = dict(re.findall(r"^\| (\d) \| (.+) \|$", readme, flags=re.M))
    assert set(table) == {"0", "1", "2", "3", "4"}

    def cddopt(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "cddopt", *args], cwd=tmp_path,
                              capture_output=True, text=True, timeout=300,
                              env={**os.environ, **(env or {})})

    (tmp_path / "ok.yaml").write_text(TINY)
    shutil.copytree(reference[1], tmp_path / ".cddopt-cache")
    assert cddopt("cache", "info").returncode == 0                       # 0 success
    p = cddopt("run", "ok.yaml", "-q")                                   # 1 partial
    assert p.returncode == 1 and "did not succeed" in p.stderr
    (tmp_path / "bad.yaml").write_text("name: x\nradii: [0.0]\n")        # 2 bad input
    p = cddopt("run", "bad.yaml")
    assert p.returncode == 2 and "bad.yaml:2:9: radii[0]" in p.stderr
    (tmp_path / "file").write_text("")                                   # 3 file system
    p = cddopt("run", "ok.yaml", "-q", "--out", "file/run")
    assert p.returncode == 3 and "error: output folder file/run is not writable" in p.stderr
    probe = tmp_path / "boom.py"                                         # 4 internal
    probe.write_text("import sys\nfrom cddopt import cli\n"
                     "@cli.command()\ndef boom():\n    raise KeyError('bug')\n"
                     "sys.argv = ['cddopt', 'boom']\ncli.main()\n")
    p = subprocess.run([sys.executable, str(probe)], cwd=tmp_path, capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 4
    assert p.stderr.strip() == ("error: internal error: KeyError: 'bug' (set CDDOPT_DEBUG=1 "
                                "for the traceback)")
    assert "did not converge" in table["1"] and "iteration limit" in table["1"]
    assert "unstable" in table["0"] and "a result" in table["0"]  # an evaluated design
    assert "study file" in table["2"] and "nothing written" in table["2"]
    assert "read-only or full" in table["3"] and "--force" in table["3"]
    assert "CDDOPT_DEBUG=1" in table["4"]


@pytest.mark.parametrize(("args", "message"), [
    (["--jobs", "abc"], "Invalid value for '--jobs' / '-j'"),
    (["--jobs", "0"], "error: --jobs must be >= 1, got 0"),
    (["--bogus"], "No such option: --bogus"),
], ids=["jobs-not-int", "jobs-zero", "unknown-option"])
def test_bad_command_line_options_are_exit_2_and_write_nothing(args, message, tmp_path,
                                                               monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "smoke.yaml").write_text(SMOKE_TEXT)
    res = CliRunner().invoke(app, ["run", "smoke.yaml", *args])
    assert res.exit_code == 2, res.output
    flat = " ".join(re.sub("[│╭╮╰╯─]", " ", res.output).split())  # rich's usage box
    assert message in flat and "Traceback" not in res.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["smoke.yaml"]
