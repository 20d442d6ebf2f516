"""The hostile inputs of issue 23, as functions: a tiny finished run, and ways to tamper
with its results.h5, its cache, its folder and the commands' options.

Shared by tests/test_untrusted_h5.py, tests/test_work_bounds.py, tests/test_publish.py
and benchmarks/untrusted_cases.py (which runs every case against two versions of
cddopt and prints the table of exit codes).
"""

from __future__ import annotations

import functools
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

#: One radius, Table I only (two lengths), a 0.1 s step, a coarse model: a complete run
#: folder (results.h5, tables, cache) in a few seconds.
TINY = """\
name: tiny
radii: [0.012]
nominal_radius: 0.012
model:
  fem: {n_elements: 10}
  grid: {n_lengths: 3}
trajectories:
  step:
    reference: {kind: step}
    duration: 0.1
  pulses:
    reference: {kind: pulses, amplitude: 0.1, period: 0.1, duty: 0.5, count: 1}
    length: {kind: sweep}
    duration: 0.1
studies:
  table1: {lengths: [0.33, 0.53]}
  table2: {enabled: false}
  table3: {enabled: false}
  table4: {enabled: false}
optimiser: {max_evaluations: 20}
jobs: 1
"""

#: What the outside files hold: it must never appear in anything cddopt prints.
SECRET = b"SECRET-OUTSIDE-THE-RUN-FOLDER-0123456789" * 4


def cddopt_cmd(src: Path | None = None) -> tuple[list[str], dict[str, str]]:
    """The command line and environment that run cddopt (of the source tree ``src``,
    default: the installed one)."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(Path(tempfile.gettempdir()) / "cddopt-numba"))
    if src is not None:
        env["PYTHONPATH"] = str(src)
    return [sys.executable, "-m", "cddopt"], env


@dataclass
class Outcome:
    """One command's end: exit code (None: killed at the timeout), seconds, peak RSS."""

    code: int | None
    seconds: float
    rss_mb: float
    stdout: str
    stderr: str


def run_cddopt(args: list[str], cwd: Path, timeout: float = 5.0, src: Path | None = None,
               python: bool = False) -> Outcome:
    """Run ``cddopt args`` (with ``python``: ``python args``) in ``cwd``; kill it after
    ``timeout`` s (then ``code`` is None).  Peak RSS from ``os.wait4`` of that child only."""
    cmd, env = cddopt_cmd(src)
    if python:
        cmd = [sys.executable]
    t0 = time.perf_counter()
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        proc = subprocess.Popen(cmd + args, cwd=cwd, env=env, stdout=out, stderr=err,
                                stdin=subprocess.DEVNULL, start_new_session=True)
        code: int | None = None
        peak_kb = 0
        while True:
            peak_kb = max(peak_kb, _hwm_kb(proc.pid))
            pid, status, _ = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                code = os.waitstatus_to_exitcode(status)
                break
            if time.perf_counter() - t0 > timeout:
                os.killpg(proc.pid, 9)
                os.wait4(proc.pid, 0)
                break
            time.sleep(0.01)
        proc.returncode = -9 if code is None else code  # reaped above
        seconds = time.perf_counter() - t0
        out.seek(0)
        err.seek(0)
        return Outcome(code, seconds, peak_kb / 1024,
                       out.read().decode("utf-8", "replace"),
                       err.read().decode("utf-8", "replace"))


def _hwm_kb(pid: int) -> int:
    """Peak RSS of a running process so far (``VmHWM``, kB; reset at its exec, unlike
    ``ru_maxrss``, which counts the forked parent's pages); 0 when it has ended."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


@functools.cache
def _tiny_base(src: str | None = None) -> Path:
    """A finished tiny run (``run/``, ``cache/``, ``tiny.yaml``), made once per process."""
    base = Path(tempfile.mkdtemp(prefix="cddopt-untrusted-"))
    (base / "tiny.yaml").write_text(TINY)
    res = run_cddopt(["run", "tiny.yaml", "-q", "--out", "run", "--cache", "cache"], base,
                     timeout=600, src=Path(src) if src else None)
    assert res.code in (0, 1), res.stderr  # 1: a tuning of the tiny budget did not converge
    return base


def tiny_copy(dest: Path, src: Path | None = None) -> Path:
    """A fresh copy of the finished tiny run in ``dest`` (returns ``dest``)."""
    base = _tiny_base(str(src) if src else None)
    dest.mkdir(parents=True, exist_ok=True)
    for name in ("run", "cache"):
        shutil.copytree(base / name, dest / name, symlinks=True)
    shutil.copy(base / "tiny.yaml", dest / "tiny.yaml")
    return dest


def outside_files(base: Path) -> dict[str, Path]:
    """A secret file and a FIFO outside the run folder (the targets of the tampering)."""
    out = base / "outside"
    out.mkdir(exist_ok=True)
    secret = out / "secret.bin"
    secret.write_bytes(SECRET * 64)
    fifo = out / "fifo"
    if not fifo.exists():
        os.mkfifo(fifo)
    with h5py.File(out / "other.h5", "w") as f:
        f["x"] = np.frombuffer(SECRET * 8, dtype="f8")
    return {"secret": secret, "fifo": fifo, "h5": out / "other.h5"}


def first_design(f: h5py.File) -> str:
    return next(n for n in f["designs"] if "response" in f["designs"][n])


def _replace(path: Path, name: str, make) -> None:
    with h5py.File(path, "r+") as f:
        n = f[name].shape[0] if isinstance(f.get(name), h5py.Dataset) and f[name].shape else 8
        del f[name]
        make(f, name, n)


def external_storage(results: Path, target: Path) -> str:
    """x_g of the first design keeps its raw data in ``target`` (HDF5 external storage)."""
    with h5py.File(results, "r") as f:
        name = f"designs/{first_design(f)}/response/x_g"
    _replace(results, name, lambda f, nm, n: f.create_dataset(
        nm, shape=(n,), dtype="f8", external=[(str(target), 0, n * 8)]))
    return name


def external_link(results: Path, target_h5: Path) -> str:
    with h5py.File(results, "r") as f:
        name = f"designs/{first_design(f)}/response/x_g"
    _replace(results, name, lambda f, nm, n: f.__setitem__(nm, h5py.ExternalLink(
        str(target_h5), "/x")))
    return name


def virtual_dataset(results: Path, target_h5: Path) -> str:
    with h5py.File(results, "r") as f:
        name = f"designs/{first_design(f)}/response/x_g"

    def make(f, nm, n):
        layout = h5py.VirtualLayout(shape=(n,), dtype="f8")
        m = min(n, 160)  # the outside file's x has 160 values
        layout[:m] = h5py.VirtualSource(str(target_h5), "x", shape=(160,))[:m]
        f.create_virtual_dataset(nm, layout, fillvalue=0.0)

    _replace(results, name, make)
    return name


def soft_link_out(results: Path) -> str:
    with h5py.File(results, "r") as f:
        name = f"designs/{first_design(f)}/response/x_g"
    _replace(results, name, lambda f, nm, n: f.__setitem__(nm, h5py.SoftLink("/study_file")))
    return name


def gzip_bomb(results: Path, elements: int = 300_000_000) -> str:
    """Two response channels declare ``elements`` float64 each, compressed: a small file."""
    with h5py.File(results, "r") as f:
        d = first_design(f)
    for ch in ("x_g", "x_m"):
        _replace(results, f"designs/{d}/response/{ch}", lambda f, nm, n: f.create_dataset(
            nm, shape=(elements,), dtype="f8", chunks=(1 << 20,), compression="gzip",
            fillvalue=1.0))
    return f"designs/{d}/response/x_g"


def study_json_bomb(results: Path, elements: int = 300_000_000) -> str:
    _replace(results, "meta/study_json", lambda f, nm, n: f.create_dataset(
        nm, shape=(elements,), dtype="S1", chunks=(1 << 20,), compression="gzip",
        fillvalue=b"x"))
    return "meta/study_json"


def string_for_array(results: Path) -> str:
    with h5py.File(results, "r") as f:
        name = f"designs/{first_design(f)}/response/x_g"
    _replace(results, name, lambda f, nm, n: f.create_dataset(
        nm, data="not an array", dtype=h5py.string_dtype()))
    return name


def wrong_shape(results: Path) -> str:
    with h5py.File(results, "r") as f:
        name = f"designs/{first_design(f)}/response/x_g"
    _replace(results, name, lambda f, nm, n: f.create_dataset(nm, data=np.zeros((3, 2))))
    return name


def cache_entries(cache: Path, stage: str = "fit") -> list[Path]:
    return sorted((cache / stage).glob("*/*.h5"))


def rss_mb() -> float:
    """Peak RSS of this process so far, MB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def huge_study_text() -> str:
    """1000 radii × 20 trajectories × 2 controllers × 50 variations (issue 23)."""
    radii = ", ".join(f"{0.005 + i * 0.00002:.6f}" for i in range(1000))
    traj = "".join(f"  t{i}:\n    reference: {{kind: step}}\n    length: {{kind: sweep}}\n"
                   "    duration: 0.5\n" for i in range(20))
    variations = ", ".join(f"{{name: v{i}, scale: {{youngs_modulus: {1 + 0.001 * (i + 1)}}}}}"
                           for i in range(50))
    return (f"name: huge\nradii: [{radii}]\nnominal_radius: 0.01\ntrajectories:\n{traj}"
            "  step:\n    reference: {kind: step}\n    duration: 0.5\n"
            "  pulses:\n    reference: {kind: pulses}\n    length: {kind: sweep}\n"
            "    duration: 2.0\n"
            f"design_space:\n  trajectories: [{', '.join(f't{i}' for i in range(20))}]\n"
            f"  controllers: [lti, lpv]\n  variations: [{variations}]\n")


def study_with(change: str) -> str:
    """The tiny study with one more top-level YAML block (later keys win in a merge, so
    the change is written as its own section where the tiny study has none)."""
    return TINY + change


# =========================================================================== the cases
@dataclass
class Case:
    """One hostile input of issue 23.

    ``setup(base)`` tampers with the tiny run copied into ``base`` and returns the
    command's arguments (run in ``base``); ``check(base)`` returns what went wrong besides
    the exit code (a victim changed, a secret printed, a file written outside), "" if
    nothing.  ``expected``: the exit code now; ``subprocess``: the case needs a process of
    its own (a hang, a memory bound, a signal).
    """

    name: str
    setup: object
    expected: int
    subprocess: bool = False
    timeout: float = 5.0
    check: object = None


def _victim(base: Path) -> Path:
    v = base / "outside" / "victim.txt"
    v.parent.mkdir(exist_ok=True)
    v.write_text("victim\n")
    return v


def _results(base: Path) -> Path:
    return base / "run" / "results.h5"


def _tamper(fn, *target):
    def setup(base: Path):
        o = outside_files(base)
        fn(_results(base), *(o[t] for t in target))
        return ["report", "run"]
    return setup


def _load_run_args(base: Path):
    o = outside_files(base)
    external_storage(_results(base), o["secret"])
    return ["-c", "import cddopt, sys; r = cddopt.load_run('run'); "
            "x = [r.design(i).response.get('x_g') for i in r.design_ids]; "
            "sys.stdout.write(''.join(v.tobytes()[:160].decode('latin-1') for v in x "
            "if v is not None))"]


def _show_fifo(base: Path):
    o = outside_files(base)
    external_storage(_results(base), o["fifo"])
    with h5py.File(_results(base), "r") as f:
        design = f["designs"][first_design(f)].attrs["job_id"]
    return ["show", "run", str(design)]


def _cache_fifo(base: Path):
    for stage in ("fit", "tuning"):
        e = cache_entries(base / "cache", stage)[0]
        e.unlink()
        os.mkfifo(e)
    shutil.rmtree(base / "run")
    return ["run", "tiny.yaml", "-q", "--out", "run", "--cache", "cache"]


def _run_out_bomb(base: Path):
    study_json_bomb(_results(base))
    return ["run", "tiny.yaml", "-q", "--out", "run", "--cache", "cache"]


def _shards_symlink(base: Path):
    (base / "outside").mkdir(exist_ok=True)
    (base / "run" / "shards").symlink_to(base / "outside")
    return ["run", "tiny.yaml", "-q", "--out", "run", "--cache", "cache", "--shard", "1/2"]


def _no_shard_outside(base: Path) -> str:
    written = sorted(p.name for p in (base / "outside").iterdir())
    return f"wrote {written} outside the run folder" if written else ""


def _tables_symlink(base: Path):
    victim = _victim(base)
    (base / "run" / "tables.json").unlink()
    (base / "run" / "tables.json").symlink_to(victim)
    (base / "run.before").write_bytes(_results(base).read_bytes())
    # the same study again: from the cache, the run would rewrite every file
    return ["run", "tiny.yaml", "-q", "--out", "run", "--cache", "cache"]


def _tables_symlink_check(base: Path) -> str:
    out = []
    if (base / "outside" / "victim.txt").read_text() != "victim\n":
        out.append("victim changed")
    if _results(base).read_bytes() != (base / "run.before").read_bytes():
        out.append("results.h5 changed beside the planted tables.json (a mixed folder)")
    return "; ".join(out)


def _figures_devnull(base: Path):
    return ["report", "run", "--figures", "/dev/null"]


def _html_unwritable(base: Path):
    return ["report", "run", "--html-path", "/proc/cddopt-report.html"]


def _huge_dry_run(base: Path):
    (base / "huge.yaml").write_text(huge_study_text())
    return ["run", "huge.yaml", "--dry-run", "--out", "h", "--cache", "hc"]


def _study(change: str, *extra: str):
    def setup(base: Path):
        (base / "case.yaml").write_text("name: case\n" + change)
        return ["run", "case.yaml", "--out", "case-out", "--cache", "case-cache", *extra]
    return setup


def _simulate(*args: str):
    def setup(base: Path):
        return ["simulate", *args]
    return setup


def _nothing_written(base: Path) -> str:
    made = [p.name for p in (base / "case-out", base / "case-cache") if p.exists()]
    return f"wrote {made}" if made else ""


def _no_secret(base: Path, out: Outcome | None = None) -> str:
    text = (out.stdout + out.stderr) if out is not None else ""
    return "printed the outside file's bytes" if SECRET[:16].decode() in text else ""


_ALL_OFF = ("studies: {table1: {enabled: false}, table2: {enabled: false}, "
            "table3: {enabled: false}, table4: {enabled: false}}\n")

CASES: list[Case] = [
    Case("report: x_g with external raw storage (outside file)",
         _tamper(external_storage, "secret"), 3),
    Case("load_run: x_g with external raw storage (outside file)", _load_run_args, 1,
         subprocess=True),
    Case("report: x_g an external link (outside file)", _tamper(external_link, "h5"), 3),
    Case("report: x_g a virtual dataset (outside file)", _tamper(virtual_dataset, "h5"), 3),
    Case("report: x_g a soft link", _tamper(soft_link_out), 3),
    Case("report: x_g with external storage on a FIFO", _tamper(external_storage, "fifo"), 3,
         subprocess=True),
    Case("show: x_g with external storage on a FIFO", _show_fifo, 3, subprocess=True),
    Case("run: a FIFO at cache entries (fit, tuning)", _cache_fifo, 1, subprocess=True,
         timeout=60),
    Case("report: two gzip datasets declaring 3e8 elements", _tamper(gzip_bomb), 3,
         subprocess=True, timeout=30),
    Case("run --out: meta/study_json declaring 3e8 bytes", _run_out_bomb, 3,
         subprocess=True, timeout=30),
    Case("report: a string where x_g belongs", _tamper(string_for_array), 3),
    Case("report: x_g of the wrong shape", _tamper(wrong_shape), 3),
    Case("run --shard 1/2: shards/ a symlink out of the run folder", _shards_symlink, 3,
         check=_no_shard_outside),
    Case("run: tables.json planted as a symlink", _tables_symlink, 3,
         check=_tables_symlink_check, subprocess=True, timeout=60),
    Case("report --figures /dev/null", _figures_devnull, 3),
    Case("report --html-path in an unwritable folder", _html_unwritable, 3),
    Case("run --dry-run: 1000 radii x 20 traj. x 2 ctrl. x 50 var.", _huge_dry_run, 2,
         subprocess=True, timeout=60),
    Case("run: trajectory duration 800 s", _study(
        "trajectories: {step: {reference: {kind: step}, duration: 800}, pulses: "
        "{reference: {kind: pulses}, length: {kind: sweep}, duration: 800}}\n"), 2,
         subprocess=True, timeout=10, check=_nothing_written),
    Case("run: n_elements 1000 (time estimate printed first)",
         _study("model: {fem: {n_elements: 1000}}\n", "--dry-run"), 0, check=_nothing_written,
         subprocess=True, timeout=30),
    Case("simulate --duration 1e9", _simulate("--gains", "5e5,1e6,1e4", "--duration", "1e9"),
         2, subprocess=True, timeout=30),
    Case("simulate --output-dt 1e-12", _simulate("--gains", "5e5,1e6,1e4", "--output-dt",
                                                 "1e-12"), 2, subprocess=True, timeout=30),
    Case("run: controller.derivative_freq_hz 1e308",
         _study("controller: {derivative_freq_hz: 1.0e+308}\n", "--dry-run"), 2,
         check=_nothing_written),
    Case("simulate --gains 1e308,0,0", _simulate("--gains", "1e308,0,0"), 2, subprocess=True,
         timeout=60),
    Case("run: every table disabled, no design space", _study(_ALL_OFF, "--dry-run"), 2,
         check=_nothing_written),
    *(Case(f"run: plant.beam.{k} 1e308", _study(f"plant: {{beam: {{{k}: 1.0e+308}}}}\n",
                                                "--dry-run"), 2, check=_nothing_written)
      for k in ("youngs_modulus", "density", "motor_mass", "clamp_stiffness", "total_length")),
    Case("run: pulse amplitude 0", _study(
        "trajectories: {step: {reference: {kind: step}, duration: 0.5}, pulses: {reference: "
        "{kind: pulses, amplitude: 0}, length: {kind: sweep}, duration: 2}}\n", "--dry-run"),
         2, check=_nothing_written),
    Case("run: step delay past the duration", _study(
        "trajectories: {step: {reference: {kind: step, delay: 5}, duration: 0.5}, pulses: "
        "{reference: {kind: pulses}, length: {kind: sweep}, duration: 2}}\n", "--dry-run"),
         2, check=_nothing_written),
    Case("modes --radius 11 --length 0.5", lambda base: ["modes", "--radius", "11", "--length",
                                                         "0.5"], 2),
    Case("lpv --radius 11", lambda base: ["lpv", "--radius", "11"], 2),
    Case("simulate --radius 11", _simulate("--gains", "5e5,1e6,1e4", "--radius", "11"), 2),
    Case("simulate --force-limit 2 (kN meant)", _simulate("--gains", "5e5,1e6,1e4",
                                                          "--force-limit", "2"), 2),
]


def run_case(case: Case, base: Path, src: Path | None = None) -> tuple[Outcome, str]:
    """Set up ``case`` in the fresh tiny run ``base``, run it in a process of its own, and
    return its outcome and what else went wrong."""
    args = case.setup(base)
    out = run_cddopt(args, base, timeout=case.timeout, src=src,
                     python=bool(args) and args[0] == "-c")  # a Python snippet: load_run
    problems = [p for p in (_no_secret(base, out), case.check(base) if case.check else "")
                if p]
    return out, "; ".join(problems)
