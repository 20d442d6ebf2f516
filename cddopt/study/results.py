"""The run folder: ``results.h5`` (gains, metrics, responses, provenance) and tables.

``results.h5`` is one payload tree (see :mod:`cddopt.study.cache`) written atomically
(:func:`cddopt.study.fsio.atomic_write`), with ``libver=("earliest", "v110")``::

    /meta        study name, study file text, normalised study (JSON), package
                 versions, UTC date, cddopt version, cache keys of every stage
    /models/<r>  per radius: cache keys, fit quality, reduced-model frequencies (Hz),
                 grid lengths and the fitted LPV pair (``lpv``, the ``fit`` payload)
    /jobs/<id>   per design: role, radius, controller, trajectory, fixed length,
                 cache key, the tuning result (gains, status, message, TV1, TV2, ...),
                 and the time response of the final design (t, r, l, x_m, x_c, x_g,
                 encoder, F_m; SI units)
    /failures    job id → reason, for every job that did not succeed

A run of one shard (``cddopt run --shard i/N``) writes the same tree to
``<run>/shards/shard-<i>-of-<N>.h5`` (``meta/shard`` = ``"i/N"``; ``in_run`` marks
the jobs of that shard); :func:`merge_results` joins the shard files (and a full
``results.h5`` of the same study) into one tree, listing the jobs no file has done.
"""

from __future__ import annotations

import datetime as _dt
import json
from importlib import metadata
from pathlib import Path
from typing import Any

import h5py

from cddopt import __version__
from cddopt.study import fsio
from cddopt.study.cache import h5_file_image, read_payload, write_payload
from cddopt.study.errors import CacheError

__all__ = ["RESULTS_FILE", "SHARDS_DIR", "merge_results", "package_versions", "read_results",
           "shard_file_name", "write_results", "ResultsFileError"]

RESULTS_FILE = "results.h5"
SHARDS_DIR = "shards"
_PACKAGES = ("numpy", "scipy", "control", "numba", "h5py", "joblib", "pydantic", "ruamel.yaml",
             "typer", "rich")


def package_versions() -> dict[str, str]:
    out = {"cddopt": __version__}
    for name in _PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    import platform

    out["python"] = platform.python_version()
    return out


def _job_group_name(job_id: str) -> str:
    return job_id.replace("/", "__")


def build_results_payload(run, study_text: str) -> dict[str, Any]:
    """Turn a :class:`~cddopt.study.pipeline.StudyRun` into the results payload."""
    plan = run.plan
    study = plan.study
    meta = {
        "study_name": study.name,
        "study_file": study_text,
        "study_json": study.model_dump_json(),
        "created_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "packages": json.dumps(package_versions(), sort_keys=True),
        "cache_keys": json.dumps({"models": {str(r): k for r, k in plan.model_keys.items()},
                                  "tuning": {j.job_id: j.key for j in plan.jobs}},
                                 sort_keys=True),
        "cache_hits": json.dumps(run.hits, sort_keys=True),
        "cache_misses": json.dumps(run.misses, sort_keys=True),
        "shard": "" if run.shard is None else f"{run.shard[0]}/{run.shard[1]}",
        "designs": json.dumps(plan.designs, sort_keys=True),
    }
    models = {}
    for r, m in run.models.items():
        models[f"r{r:.6g}"] = {
            "radius": float(r),
            "keys": m["keys"],
            "quality": m["fit"]["quality"],
            "basis": m["fit"]["basis"],  # requested/chosen basis and candidates' errors
            "reduced_hz": m["fit"]["reduced_hz"],
            "fixed_interface_hz": m["fit"]["fixed_interface_hz"],
            "grid": m["fit"]["lpv"]["ag"]["grid"],
            "lpv": m["fit"]["lpv"],  # the fitted LPV pair, for the figures of `report`
        }
    jobs = {}
    here = {j.job_id for j in run.planned_here()}
    for job in plan.jobs:
        entry: dict[str, Any] = {
            "job_id": job.job_id, "role": job.role, "radius": job.radius,
            "controller": job.controller, "trajectory": job.trajectory_name,
            "fixed_length": -1.0 if job.fixed_length is None else job.fixed_length,
            "key": job.key, "done": job.job_id in run.results, "group": job.group,
            "variant": job.variant or "", "in_run": job.job_id in here,
        }
        if job.job_id in run.results:
            entry.update(run.results[job.job_id])
        jobs[_job_group_name(job.job_id)] = entry
    return {"meta": meta, "models": models, "jobs": jobs,
            "failures": {_job_group_name(k): v for k, v in run.failures.items()}}


def shard_file_name(index: int, count: int) -> str:
    return f"shard-{index}-of-{count}.h5"


def write_results(directory: Path, payload: dict[str, Any], name: str = RESULTS_FILE) -> Path:
    """Write ``results.h5`` (or ``name``) atomically into ``directory`` (created if needed),
    through :func:`cddopt.study.fsio.atomic_write` (never through a symlink)."""
    directory = Path(directory)
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CacheError(f"cannot create output folder {directory}: {exc.strerror or exc}") \
            from None
    path = directory / name
    try:
        fsio.atomic_write(path, h5_file_image(lambda f: write_payload(f, payload)))
    except fsio.OutputRefused:
        raise
    except (OSError, RuntimeError) as exc:  # h5py reports some write errors as RuntimeError
        raise CacheError(f"cannot write {path}: {getattr(exc, 'strerror', None) or exc}") from None
    fsio.remove_dead_temps(directory, name)
    return path


class ResultsFileError(CacheError):
    """A results file exists but cannot be read as one (truncated, not HDF5, wrong tree)."""


def _read_file(path: Path) -> dict[str, Any]:
    try:
        with h5py.File(path, "r") as f:
            tree = read_payload(f)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is reported with its path
        text = " ".join(str(exc).split())[:200]
        raise ResultsFileError(f"cannot read the results file {path}: {type(exc).__name__}: "
                               f"{text} (truncated, or not written by cddopt run; rerun the "
                               "study to rewrite it)") from None
    missing = [k for k in ("meta", "models", "jobs", "failures") if not isinstance(
        tree.get(k), dict)]
    if missing or not isinstance(tree["meta"].get("study_json"), str):
        raise ResultsFileError(f"the results file {path} is not a cddopt results tree "
                               f"(missing or malformed: {', '.join(missing) or 'meta/study_json'})"
                               "; rerun the study to rewrite it")
    return tree


def result_files(directory: Path) -> list[Path]:
    """``results.h5`` and the shard files of a run folder, in a fixed order."""
    directory = Path(directory)
    full = [directory / RESULTS_FILE] if (directory / RESULTS_FILE).is_file() else []
    return full + sorted((directory / SHARDS_DIR).glob("shard-*-of-*.h5"))


def read_results(directory: Path) -> dict[str, Any]:
    """Read a run folder: ``results.h5``, or the merge of its shard files."""
    files = result_files(directory)
    if not files:
        raise FileNotFoundError(2, "no results.h5 and no shard results in the run folder "
                                "(run `cddopt run` first)", str(Path(directory) / RESULTS_FILE))
    if len(files) == 1 and files[0].name == RESULTS_FILE:
        return _read_file(files[0])
    return merge_results([_read_file(p) for p in files], [p.name for p in files])


def merge_results(trees: list[dict[str, Any]], names: list[str]) -> dict[str, Any]:
    """Join result trees of one study (shards, or a full run): a job is done if any
    tree has done it.  ``meta/missing`` (JSON) lists the jobs no tree has done, each
    with the shard ``"i/N"`` it belongs to (for the N of the shard files), and
    ``meta/merged_from`` the file names.

    Raises
    ------
    ValueError
        The trees come from different studies (or settings).
    """
    from cddopt.study.pipeline import shard_radii
    from cddopt.study.schema import Study

    base = trees[0]
    for t, n in zip(trees[1:], names[1:], strict=True):
        if t["meta"]["study_json"] != base["meta"]["study_json"]:
            raise ValueError(f"{n} and {names[0]} hold results of different studies or "
                             "settings; remove the stale one (or rerun its shard)")
    jobs = {k: dict(v) for k, v in base["jobs"].items()}
    models = dict(base["models"])
    for t in trees[1:]:
        models.update({k: v for k, v in t["models"].items() if k not in models})
        for k, v in t["jobs"].items():
            if v.get("done") and not jobs[k].get("done"):
                jobs[k] = dict(v)
    covered: set[str] = set()
    failures: dict[str, str] = {}
    for t in trees:
        covered.update(k for k, v in t["jobs"].items() if v.get("in_run", True))
        for k, reason in t["failures"].items():
            failures.setdefault(k, reason)

    def settled(k: str) -> bool:  # done by some file, and not a failure there
        j = jobs.get(k)
        return bool(j and j.get("done") and (j["result"]["success"] or j["role"] == "robust"))

    failures = {k: v for k, v in failures.items() if not settled(k)}
    counts = sorted({int(t["meta"]["shard"].split("/")[1]) for t in trees
                     if t["meta"].get("shard")})
    study = Study.model_validate_json(base["meta"]["study_json"])
    owner: dict[float, str] = {}
    if counts:
        n = counts[-1]
        for i in range(1, n + 1):
            for r in shard_radii(study, i, n):
                owner[r] = f"{i}/{n}"
    missing = []
    for k, v in jobs.items():
        if v.get("done") or k in failures:
            continue
        shard = owner.get(float(v["radius"]), "")
        missing.append({"job": v["job_id"], "shard": shard,
                        "reason": "not run" if k not in covered else "not finished"})
        failures[k] = f"missing: shard {shard} not run" if shard and k not in covered \
            else "missing: not run"
    meta = dict(base["meta"])
    meta["merged_from"] = json.dumps(names)
    meta["missing"] = json.dumps(missing)
    return {"meta": meta, "models": models, "jobs": jobs, "failures": failures}
