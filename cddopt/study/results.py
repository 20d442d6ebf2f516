"""The run folder: ``results.h5`` (gains, metrics, responses, provenance) and tables.

``results.h5`` is one payload tree (see :mod:`cddopt.study.cache`) written atomically
(temp file + ``os.replace``), with ``libver=("earliest", "v110")``::

    /meta        study name, study file text, normalised study (JSON), package
                 versions, UTC date, cddopt version, cache keys of every stage
    /models/<r>  per radius: cache keys, fit quality, reduced-model frequencies (Hz),
                 grid lengths and the fitted LPV pair (``lpv``, the ``fit`` payload)
    /jobs/<id>   per design: role, radius, controller, trajectory, fixed length,
                 cache key, the tuning result (gains, status, message, TV1, TV2, ...),
                 and the time response of the final design (t, r, l, x_m, x_c, x_g,
                 encoder, F_m; SI units)
    /failures    job id → reason, for every job that did not succeed
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import secrets
from importlib import metadata
from pathlib import Path
from typing import Any

import h5py

from cddopt import __version__
from cddopt.study.cache import h5_file_image, read_payload, write_new_file, write_payload
from cddopt.study.errors import CacheError

__all__ = ["RESULTS_FILE", "package_versions", "read_results", "write_results"]

RESULTS_FILE = "results.h5"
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
    }
    models = {}
    for r, m in run.models.items():
        models[f"r{r:.6g}"] = {
            "radius": float(r),
            "keys": m["keys"],
            "quality": m["fit"]["quality"],
            "reduced_hz": m["fit"]["reduced_hz"],
            "fixed_interface_hz": m["fit"]["fixed_interface_hz"],
            "grid": m["fit"]["lpv"]["ag"]["grid"],
            "lpv": m["fit"]["lpv"],  # the fitted LPV pair, for the figures of `report`
        }
    jobs = {}
    for job in plan.jobs:
        entry: dict[str, Any] = {
            "job_id": job.job_id, "role": job.role, "radius": job.radius,
            "controller": job.controller, "trajectory": job.trajectory_name,
            "fixed_length": -1.0 if job.fixed_length is None else job.fixed_length,
            "key": job.key, "done": job.job_id in run.results,
        }
        if job.job_id in run.results:
            entry.update(run.results[job.job_id])
        jobs[_job_group_name(job.job_id)] = entry
    return {"meta": meta, "models": models, "jobs": jobs,
            "failures": {_job_group_name(k): v for k, v in run.failures.items()}}


def write_results(directory: Path, payload: dict[str, Any]) -> Path:
    """Write ``results.h5`` atomically into ``directory`` (created if needed)."""
    directory = Path(directory)
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CacheError(f"cannot create output folder {directory}: {exc.strerror or exc}") \
            from None
    path = directory / RESULTS_FILE
    tmp = directory / f".{RESULTS_FILE}.{os.getpid()}.{secrets.token_hex(4)}.tmp"
    try:
        write_new_file(tmp, h5_file_image(lambda f: write_payload(f, payload)))
        os.replace(tmp, path)
    except (OSError, RuntimeError) as exc:  # h5py reports some write errors as RuntimeError
        tmp.unlink(missing_ok=True)
        raise CacheError(f"cannot write {path}: {getattr(exc, 'strerror', None) or exc}") from None
    _remove_dead_temps(directory)
    return path


def _remove_dead_temps(directory: Path) -> None:
    """Remove ``.results.h5.<pid>.*.tmp`` files of writers that are no longer running."""
    for tmp in directory.glob(f".{RESULTS_FILE}.*.tmp"):
        parts = tmp.name.split(".")
        try:
            pid = int(parts[3])
        except (IndexError, ValueError):
            continue
        if pid == os.getpid():
            continue
        try:
            os.kill(pid, 0)
            continue  # still running
        except ProcessLookupError:
            pass
        except OSError:
            continue
        tmp.unlink(missing_ok=True)


def read_results(directory: Path) -> dict[str, Any]:
    """Read ``results.h5`` of a run folder."""
    path = Path(directory) / RESULTS_FILE
    if not path.is_file():
        raise FileNotFoundError(2, "no results.h5 in the run folder (run `cddopt run` first)",
                                str(path))
    with h5py.File(path, "r") as f:
        return read_payload(f)
