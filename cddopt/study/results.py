"""The run folder: ``results.h5`` (gains, metrics, responses, provenance) and tables.

``results.h5`` describes itself (layout version :data:`LAYOUT_VERSION`); it is
written atomically (:func:`cddopt.study.fsio.atomic_write`) with
``libver=("earliest", "v110")`` so that h5py, MATLAB ``h5read`` and HDFView open it.
Every numeric dataset carries a ``units`` attribute (``"1"`` for dimensionless)::

    /                       attrs: format = "cddopt-results", layout_version, study_name,
                            created_utc, cddopt_version
    /study_file             the study file as given (UTF-8 text)
    /meta                   attrs: provenance (cache hits/misses and keys, the design
                            list, shard); /meta/study_json the normalised study;
                            /meta/packages attrs: package -> version
    /models/<r>             one group per radius: radius [m], grid [m] (a dimension
                            scale "length"), reduced_hz and fixed_interface_hz [Hz]
                            (rows along grid), quality/<ag|am> attrs (fit errors),
                            keys attrs (stage cache keys), lpv (the fitted LPV pair in
                            the stage-cache payload format, for re-simulation)
    /designs/<id>           one group per design (``/`` of the job id written ``__``):
                            attrs job_id, role, controller, trajectory, group, variant,
                            key, done, in_run; radius [m] and fixed_length [m] (-1: the
                            length varies) datasets;
      tuning/               attrs success, status, message, n_iterations, n_evaluations,
                            stable, tv1, tv2 [1], cost, initial_cost [m^2], wall_s [s];
                            gains/<KP|KI|KD|KP0|...> and initial_gains/... scalar
                            datasets with units (N/m, N/(m s), N s/m; K1 per metre more);
                            any array the optimiser reports (e.g. cost_history)
      metrics/<name>        scalar datasets with units (tv1, tv2, overshoot_*, settling
                            times [s], rms_gripper_error [m], peak_force [N])
      response/             t [s] (a dimension scale "time"), r, l, x_m, x_c, x_g,
                            encoder [m], F_m [N], each attached to t; attrs stable, reason
    /failures               attrs: design group name -> reason

MATLAB: ``h5read('results.h5', '/designs/r0.012__lti_sweep/response/x_g')``;
``h5readatt(file, '/designs/r0.012__lti_sweep/tuning/gains/KP', 'units')``.

:func:`read_results` turns the file back into the nested dict the tables and figures
use (the same tree :func:`build_results_payload` makes).  A file of the first layout
(a tagged payload dump, no ``format`` attribute) is refused with a clear message.

A run of one shard (``cddopt run --shard i/N``) writes the same layout to
``<run>/shards/shard-<i>-of-<N>.h5`` (``meta`` attr ``shard`` = ``"i/N"``; ``in_run``
marks the jobs of that shard); :func:`merge_results` joins the shard files (and a full
``results.h5`` of the same study) into one tree, listing the jobs no file has done.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
from importlib import metadata
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from cddopt import __version__
from cddopt.study import fsio
from cddopt.study.errors import CacheError, StudyFileError
from cddopt.study.h5codec import (
    UntrustedFile,
    h5_file_image,
    open_untrusted,
    read_payload,
    write_payload,
)

__all__ = ["LAYOUT_VERSION", "RESULTS_FILE", "SHARDS_DIR", "OldLayoutError", "ResultsFileError",
           "merge_results", "package_versions", "read_results", "results_image",
           "shard_file_name", "write_results"]

RESULTS_FILE = "results.h5"
#: Version of the ``results.h5`` layout written here (1 was the tagged payload dump).
LAYOUT_VERSION = 2
_FORMAT = "cddopt-results"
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


def results_image(payload: dict[str, Any]) -> bytes:
    """The bytes of ``results.h5`` for a results payload (built in memory)."""
    return h5_file_image(lambda f: write_layout(f, payload))


def write_results(directory: Path, payload: dict[str, Any], name: str = RESULTS_FILE, *,
                  root: Path | None = None) -> Path:
    """Write ``results.h5`` (or ``name``) atomically into ``directory`` (created if needed),
    through :func:`cddopt.study.fsio.atomic_write` (never through a symlink).

    ``root``: the run folder ``directory`` lies in (e.g. for ``shards/``); every folder
    below it must be a real folder (:func:`cddopt.study.fsio.make_folder`)."""
    directory = Path(directory)
    try:
        if root is not None:
            fsio.make_folder(directory, root)
        else:
            directory.mkdir(parents=True, exist_ok=True)
    except fsio.OutputRefused:
        raise
    except OSError as exc:
        raise CacheError(f"cannot create output folder {directory}: {exc.strerror or exc}") \
            from None
    path = directory / name
    try:
        fsio.atomic_write(path, results_image(payload))
    except fsio.OutputRefused:
        raise
    except (OSError, RuntimeError) as exc:  # h5py reports some write errors as RuntimeError
        raise CacheError(f"cannot write {path}: {getattr(exc, 'strerror', None) or exc}") from None
    fsio.remove_dead_temps(directory, name)
    return path


class ResultsFileError(CacheError):
    """A results file exists but cannot be read as one (truncated, not HDF5, wrong tree)."""


def _read_file(path: Path) -> dict[str, Any]:
    """One results file, read as untrusted input (:func:`~cddopt.study.h5codec.open_untrusted`:
    regular file, nothing outside it, sizes bounded, every value of the kind written)."""
    try:
        with open_untrusted(path) as f:
            tree = read_layout(f, path)
    except OldLayoutError:
        raise
    except UntrustedFile as exc:
        raise ResultsFileError(f"refusing the results file {path}: {exc} (not written by "
                               "cddopt run, or changed since; rerun the study to rewrite it)"
                               ) from None
    except Exception as exc:  # noqa: BLE001 - any unreadable file is reported with its path
        text = " ".join(str(exc).split())[:200]
        raise ResultsFileError(f"cannot read the results file {path}: {type(exc).__name__}: "
                               f"{text} (truncated, or not written by cddopt run; rerun the "
                               "study to rewrite it)") from None
    if not tree["meta"]["study_json"]:
        raise ResultsFileError(f"the results file {path} is not a cddopt results tree "
                               "(missing or malformed: meta/study_json); rerun the study to "
                               "rewrite it")
    return tree


def result_files(directory: Path) -> list[Path]:
    """``results.h5`` and the shard files of a run folder, in a fixed order.

    Whatever has those names is listed (a FIFO or symlink too: the reader then refuses
    it by name); a ``shards`` that is not a real folder is refused
    (:func:`cddopt.study.fsio.check_folder`), so no read leaves the run folder.
    """
    directory = Path(directory)
    full = [directory / RESULTS_FILE] if os.path.lexists(directory / RESULTS_FILE) else []
    shards = directory / SHARDS_DIR
    if not os.path.lexists(shards) or not fsio.check_folder(shards, directory):
        return full
    return full + sorted(shards.glob("shard-*-of-*.h5"))


def read_results(directory: Path) -> dict[str, Any]:
    """Read a run folder: ``results.h5``, or the merge of its shard files."""
    files = result_files(directory)
    if not files:
        raise FileNotFoundError(2, "no results.h5 and no shard results in the run folder "
                                "(run `cddopt run` first)", str(Path(directory) / RESULTS_FILE))
    if len(files) == 1 and files[0].name == RESULTS_FILE:
        return _read_file(files[0])
    trees = [_read_file(p) for p in files]
    try:
        return merge_results(trees, [p.name for p in files])
    except (KeyError, TypeError, AttributeError, IndexError) as exc:
        raise ResultsFileError(f"the result files of {directory} do not fit together "
                               f"({type(exc).__name__}: {exc}); rerun the study") from None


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


# =========================================================================== layout 2
class OldLayoutError(StudyFileError):
    """A results file of another layout (rerun the study to rewrite it)."""


#: Units of the gains by name (SI; the LPV K1 per metre of free length).
GAIN_UNITS: dict[str, str] = {
    "KP": "N/m", "KI": "N/(m s)", "KD": "N s/m",
    "KP0": "N/m", "KP1": "N/m^2", "KI0": "N/(m s)", "KI1": "N/(m^2 s)",
    "KD0": "N s/m", "KD1": "N s/m^2",
}
#: Units of the time-response channels.
RESPONSE_UNITS: dict[str, str] = {"t": "s", "r": "m", "l": "m", "x_m": "m", "x_c": "m",
                                  "x_g": "m", "encoder": "m", "F_m": "N"}
#: Units of the time-domain metrics (``"1"``: dimensionless).
METRIC_UNITS: dict[str, str] = {
    "tv1": "1", "tv2": "1", "overshoot_encoder": "1", "overshoot_gripper": "1",
    "settling_time_encoder": "s", "settling_time_gripper": "s", "rms_gripper_error": "m",
    "peak_force": "N", "peak_force_ratio": "1", "saturated_fraction": "1",
    "end_of_move_error": "1", "settle_time_worst": "s", "settle_time_mean": "s",
    "settle_moves": "1", "settle_never": "1", "moving_mass": "kg", "kp_min": "N/m",
    "rigid_p_freq_hz": "Hz", "gain_margin_db": "dB", "phase_margin_deg": "deg",
    "delay_margin_s": "s", "first_crossover_hz": "Hz", "last_crossover_hz": "Hz",
    "n_crossovers": "1", "m_s": "1", "m_t": "1", "frozen_stable": "1", "margin_lengths": "1",
    "loop_sampled": "1", "ltv_rate_bound": "m/s", "ltv_rate_bound_length": "m",
    "fastest_rate": "m/s", "ltv_proven": "1", "fastest_run_stable": "1",
    "fastest_run_bounded": "1",
    "m_s_length": "m",
}
#: Units of the scalar fields and arrays of a tuning result.
TUNING_UNITS: dict[str, str] = {"tv1": "1", "tv2": "1", "cost": "m^2", "initial_cost": "m^2",
                                "wall_s": "s", "cost_history": "m^2", "start_costs": "m^2",
                                "start_gains": "SI, the units of gains/ in their order"}
#: The tuning fields whose unit is the objective's cost unit (docs/model.md §2.7).
_COST_FIELDS = ("cost", "initial_cost", "cost_history", "start_costs")


def cost_units(study_json: str) -> dict[str, str]:
    """:data:`TUNING_UNITS` with the cost fields in the unit of the study's objective:
    m² for ``tracking`` (eq. 17), dimensionless ("1") for ``move_and_settle``."""
    try:
        objective = json.loads(study_json or "{}").get("optimiser", {}).get("objective")
    except (ValueError, AttributeError):
        objective = None
    unit = "m^2" if objective in (None, "tracking") else "1"
    return {**TUNING_UNITS, **{k: unit for k in _COST_FIELDS}}
_DESIGN_ATTRS = ("job_id", "role", "controller", "trajectory", "key", "done", "group",
                 "variant", "in_run")
_LONG_TEXT = 4096  # longer strings go into datasets (attributes are limited to 64 KiB)
_STR = h5py.string_dtype("utf-8")


def _py(v: Any) -> Any:
    """numpy scalars and bytes from h5py → Python scalars and str."""
    if isinstance(v, bytes):
        return v.decode("utf-8")
    if isinstance(v, np.generic):
        return v.item()
    return v


def _path(group: h5py.Group, name: str) -> str:
    return f"{group.name.rstrip('/')}/{name}".lstrip("/")


def _what(shape: Any, dtype: np.dtype) -> str:
    """What a dataset holds, in words (for the messages)."""
    if dtype.kind in "OSU":
        return "a string" if shape == () else f"strings of shape {shape}"
    return f"a {dtype} value" if shape == () else f"a {dtype} array of shape {shape}"


def _refuse(where: str, shape: Any, dtype: np.dtype, expected: str) -> UntrustedFile:
    return UntrustedFile(f"dataset {where} holds {_what(shape, dtype)} where {expected} "
                         "belongs")


def _member(group: h5py.Group, name: str, kind: type) -> Any:
    """The dataset or group ``name`` of ``group``; :class:`UntrustedFile` if missing or
    of the other kind."""
    obj = group.get(name)
    if not isinstance(obj, kind):
        what = "missing" if obj is None else f"a {type(obj).__name__.lower()}"
        raise UntrustedFile(f"{_path(group, name)} is {what} where a "
                            f"{kind.__name__.lower()} belongs")
    return obj


def _floats(group: h5py.Group, name: str, ndim: int, rows: int | None = None) -> np.ndarray:
    """A real array of ``ndim`` dimensions (and ``rows`` rows), as float64."""
    ds = _member(group, name, h5py.Dataset)
    if ds.shape is None or ds.dtype.kind not in "fiu" or len(ds.shape) != ndim or \
            (rows is not None and ds.shape[0] != rows):
        want = f"a {ndim}-d array of numbers" + (f" with {rows} rows" if rows is not None
                                                  else "")
        raise _refuse(_path(group, name), ds.shape, ds.dtype, want)
    return np.asarray(ds[()], dtype=np.float64)


def _string(group: h5py.Group, name: str) -> str:
    """A scalar string dataset."""
    ds = _member(group, name, h5py.Dataset)
    if ds.shape != () or not h5py.check_string_dtype(ds.dtype):
        raise _refuse(_path(group, name), ds.shape, ds.dtype, "a string")
    return str(_py(ds[()]))


def _typed_attrs(obj: h5py.HLObject, types: dict[str, type]) -> dict[str, Any]:
    """The attributes of ``obj``; each one named in ``types`` must be there, of that type."""
    out = _attrs(obj)
    for k, t in types.items():
        v = out.get(k)
        if not isinstance(v, t) or (t is int and isinstance(v, bool)):
            got = "missing" if k not in out else f"{type(v).__name__} {str(v)[:40]!r}"
            raise UntrustedFile(f"attribute {k!r} of {obj.name.lstrip('/') or '/'} is {got} "
                                f"where a {t.__name__} belongs")
    return out


def _f64(group: h5py.Group, name: str) -> float:
    """A scalar float64 dataset, read through h5py's low-level API (the high-level
    ``ds[()]`` costs ~4× more per dataset, and a design-space run has thousands)."""
    try:
        ds = h5py.h5d.open(group.id, name.encode())
    except (KeyError, ValueError, TypeError):
        ds = None
    if ds is None or not isinstance(ds, h5py.h5d.DatasetID):
        raise UntrustedFile(f"{_path(group, name)} is missing where a number belongs")
    if ds.shape != () or ds.dtype.kind not in "fiu":
        raise _refuse(_path(group, name), ds.shape, ds.dtype, "a number")
    out = np.empty((), np.float64)
    ds.read(h5py.h5s.ALL, h5py.h5s.ALL, out)
    return float(out)


def _attrs(obj: h5py.HLObject) -> dict[str, Any]:
    """Every scalar attribute of ``obj`` as Python values, read through the low-level API
    (as :class:`h5py.AttributeManager` does, without its per-attribute overhead)."""
    out: dict[str, Any] = {}
    oid = obj.id
    for i in range(h5py.h5a.get_num_attrs(oid)):
        a = h5py.h5a.open(oid, index=i)
        name = a.name.decode("utf-8")
        dt = a.dtype
        if a.shape != ():
            out[name] = obj.attrs[name]
            continue
        arr = np.zeros((), dtype=dt)
        a.read(arr, mtype=h5py.h5t.py_create(dt))
        out[name] = _py(arr[()])
    return out


def _text(group: h5py.Group, name: str, text: str) -> None:
    if len(text) > _LONG_TEXT:
        group.create_dataset(name, data=text, dtype=_STR)
    else:
        group.attrs[name] = text


def _scalar(group: h5py.Group, name: str, value: float, units: str) -> None:
    ds = group.create_dataset(name, data=float(value))
    ds.attrs["units"] = units


def _write_gains(group: h5py.Group, name: str, controller: str, gains) -> None:
    from cddopt.controllers import GAIN_NAMES

    g = group.create_group(name)
    values = np.asarray(gains, float).ravel()
    names = GAIN_NAMES.get(controller, ())
    if len(names) != values.size:
        names = tuple(f"gain{i}" for i in range(values.size))
    g.attrs["order"] = ",".join(names)
    for n, v in zip(names, values, strict=True):
        _scalar(g, n, v, GAIN_UNITS.get(n, ""))


def _read_gains(g: h5py.Group) -> np.ndarray:
    order = _typed_attrs(g, {"order": str})["order"]
    return np.array([_f64(g, n) for n in order.split(",")] if order else [], float)


def _write_tuning(group: h5py.Group, res: dict[str, Any], units: dict[str, str]) -> None:
    t = group.create_group("tuning")
    controller = str(res.get("controller", ""))
    for k, v in res.items():
        if k in ("gains", "initial_gains"):
            _write_gains(t, k, controller, v)
        elif isinstance(v, np.ndarray) or isinstance(v, list | tuple):
            ds = t.create_dataset(k, data=np.asarray(v))
            ds.attrs["units"] = units.get(k, "")
        elif isinstance(v, dict):
            write_payload(t.create_group(k), v)
        else:
            t.attrs[k] = v
    t.attrs["units"] = ", ".join(f"{k} [{u}]" for k, u in units.items() if k in res)


def _read_tuning(t: h5py.Group) -> dict[str, Any]:
    out = {k: v for k, v in _attrs(t).items() if k != "units"}
    for k in t:
        if k in ("gains", "initial_gains"):
            out[k] = _read_gains(_member(t, k, h5py.Group))
            continue
        obj = t[k]
        if isinstance(obj, h5py.Group):
            out[k] = read_payload(obj)
        else:  # the optimiser's arrays (cost_history, start_gains, ...)
            out[k] = _floats(t, k, len(obj.shape or ()))
    return out


def _write_response(group: h5py.Group, rsp: dict[str, Any]) -> None:
    g = group.create_group("response")
    t = np.asarray(rsp["t"], float)
    ts = g.create_dataset("t", data=t)
    ts.attrs["units"] = "s"
    ts.make_scale("time")
    for k, v in rsp.items():
        if k == "t":
            continue
        if isinstance(v, np.ndarray):
            ds = g.create_dataset(k, data=v)
            ds.attrs["units"] = RESPONSE_UNITS.get(k, "")
            if v.ndim >= 1 and v.shape[0] == t.size:
                ds.dims[0].attach_scale(ts)
                ds.dims[0].label = "time"
        else:
            g.attrs[k] = v


def _read_response(g: h5py.Group) -> dict[str, Any]:
    t = _floats(g, "t", 1)  # every channel: one number per output time
    out: dict[str, Any] = {k: t if k == "t" else _floats(g, k, 1, rows=t.size) for k in g}
    out.update(_attrs(g))
    return out


def _write_design(group: h5py.Group, entry: dict[str, Any], units: dict[str, str]) -> None:
    for k in _DESIGN_ATTRS:
        group.attrs[k] = entry[k]
    _scalar(group, "radius", entry["radius"], "m")
    _scalar(group, "fixed_length", entry["fixed_length"], "m")
    group["fixed_length"].attrs["note"] = "-1: the length varies along the trajectory"
    for k, v in entry.items():
        if k in _DESIGN_ATTRS or k in ("radius", "fixed_length"):
            continue
        if k == "result":
            _write_tuning(group, v, units)
        elif k == "response":
            _write_response(group, v)
        elif k == "metrics":
            m = group.create_group("metrics")
            for name, val in v.items():
                _scalar(m, name, val, METRIC_UNITS.get(name, ""))
        elif isinstance(v, dict):  # something added later: the generic payload form
            write_payload(group.create_group(k), v)
        else:
            group.attrs[k] = v


#: The attributes of a design group and their types.
_DESIGN_TYPES: dict[str, type] = {"job_id": str, "role": str, "controller": str,
                                  "trajectory": str, "key": str, "done": bool, "group": str,
                                  "variant": str, "in_run": bool}


def _read_design(g: h5py.Group) -> dict[str, Any]:
    from cddopt.controllers import GAIN_NAMES

    out: dict[str, Any] = _typed_attrs(g, _DESIGN_TYPES)
    if out["controller"] not in GAIN_NAMES:
        raise UntrustedFile(f"attribute 'controller' of {g.name.lstrip('/')} is "
                            f"{out['controller'][:40]!r}, not one of {', '.join(GAIN_NAMES)}")
    out["radius"] = _f64(g, "radius")
    out["fixed_length"] = _f64(g, "fixed_length")
    for k in g:
        if k == "tuning":
            out["result"] = _read_tuning(g[k])
        elif k == "response":
            out["response"] = _read_response(g[k])
        elif k == "metrics":
            m = g[k]
            out["metrics"] = {n: _f64(m, n) for n in m}
        elif k not in ("radius", "fixed_length"):
            out[k] = read_payload(_member(g, k, h5py.Group))
    if out["done"]:
        _check_design(g.name.lstrip("/"), out)
    return out


#: The fields of a done design's tuning result the tables, figures and `show` read.
_RESULT_TYPES: dict[str, tuple[type, ...]] = {"success": (bool,), "stable": (bool,),
                                              "tv1": (float, int), "tv2": (float, int),
                                              "message": (str,), "status": (int,)}


def _check_design(where: str, entry: dict[str, Any]) -> None:
    """A done design holds what the tables, figures and `show` read: a result with
    those fields (:data:`_RESULT_TYPES`) and the gains of its controller (the response
    channels and metrics were checked as they were read)."""
    from cddopt.controllers import GAIN_NAMES

    res = entry.get("result")
    if not isinstance(res, dict):
        raise UntrustedFile(f"{where}/tuning is missing where a done design's result belongs")
    for k, types in _RESULT_TYPES.items():
        if k in res and (not isinstance(res[k], types) or
                         (bool not in types and isinstance(res[k], bool))):
            raise UntrustedFile(f"attribute {k!r} of {where}/tuning is "
                                f"{type(res[k]).__name__} where a {types[0].__name__} belongs")
    n = len(GAIN_NAMES[entry["controller"]])
    gains = res.get("gains")
    if not isinstance(gains, np.ndarray) or gains.shape != (n,):
        raise UntrustedFile(f"{where}/tuning/gains holds {0 if gains is None else gains.size} "
                            f"gains; a {entry['controller']} design has {n}")


def _write_model(group: h5py.Group, m: dict[str, Any]) -> None:
    _scalar(group, "radius", m["radius"], "m")
    grid = group.create_dataset("grid", data=np.asarray(m["grid"], float))
    grid.attrs["units"] = "m"
    grid.make_scale("length")
    for k in ("reduced_hz", "fixed_interface_hz"):
        ds = group.create_dataset(k, data=np.asarray(m[k], float))
        ds.attrs["units"] = "Hz"
        ds.dims[0].attach_scale(grid)
        ds.dims[0].label = "length"
    group["reduced_hz"].attrs["note"] = "natural frequencies of the reduced model per grid " \
        "length; column 0 is the rigid-body mode"
    keys = group.create_group("keys")
    keys.attrs.update({k: str(v) for k, v in m["keys"].items()})
    q = group.create_group("quality")
    for name, vals in m["quality"].items():
        qq = q.create_group(name)
        qq.attrs.update({k: float(v) for k, v in vals.items()})
    write_payload(group.create_group("lpv"), m["lpv"])
    for k, v in m.items():
        if k not in ("radius", "grid", "reduced_hz", "fixed_interface_hz", "keys", "quality",
                     "lpv"):
            write_payload(group.create_group(k), v) if isinstance(v, dict) else \
                group.attrs.__setitem__(k, v)


def _read_model(g: h5py.Group) -> dict[str, Any]:
    from cddopt.study.serialize import lpv_from_payload

    out: dict[str, Any] = _attrs(g)
    out["radius"] = _f64(g, "radius")
    out["grid"] = _floats(g, "grid", 1)
    for k in ("reduced_hz", "fixed_interface_hz"):
        out[k] = _floats(g, k, 2, rows=out["grid"].size)
    out["keys"] = {k: str(v) for k, v in _attrs(_member(g, "keys", h5py.Group)).items()}
    quality = _member(g, "quality", h5py.Group)
    out["quality"] = {n: _number_attrs(_member(quality, n, h5py.Group)) for n in quality}
    out["lpv"] = read_payload(_member(g, "lpv", h5py.Group))
    try:  # the fitted pair the figures and `show` rebuild
        lpv_from_payload(out["lpv"])
    except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
        raise UntrustedFile(f"{g.name.lstrip('/')}/lpv is not a fitted LPV model "
                            f"({type(exc).__name__}: {' '.join(str(exc).split())[:160]})"
                            ) from None
    for k in g:
        if k not in out:
            out[k] = read_payload(_member(g, k, h5py.Group))
    return out


def _number_attrs(obj: h5py.HLObject) -> dict[str, float]:
    """Every attribute of ``obj``, each a real number, as floats."""
    out = _attrs(obj)
    for k, v in out.items():
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise UntrustedFile(f"attribute {k!r} of {obj.name.lstrip('/')} is "
                                f"{type(v).__name__} where a number belongs")
    return {k: float(v) for k, v in out.items()}


def write_layout(f: h5py.File, payload: dict[str, Any]) -> None:
    """Write a results payload (:func:`build_results_payload`) in layout 2 (module notes)."""
    meta = dict(payload["meta"])
    f.attrs["format"] = _FORMAT
    f.attrs["layout_version"] = LAYOUT_VERSION
    f.attrs["study_name"] = str(meta.get("study_name", ""))
    f.attrs["created_utc"] = str(meta.get("created_utc", ""))
    f.attrs["cddopt_version"] = __version__
    f.create_dataset("study_file", data=str(meta.pop("study_file", "")), dtype=_STR)
    mg = f.create_group("meta")
    units = cost_units(str(meta.get("study_json", "")))
    mg.create_dataset("study_json", data=str(meta.pop("study_json", "")), dtype=_STR)
    pk = mg.create_group("packages")
    pk.attrs.update(json.loads(meta.pop("packages", "{}") or "{}"))
    for k, v in meta.items():
        _text(mg, k, str(v))
    models = f.create_group("models")
    for name, m in payload.get("models", {}).items():
        _write_model(models.create_group(name), m)
    designs = f.create_group("designs")
    for name, entry in payload.get("jobs", {}).items():
        _write_design(designs.create_group(name), entry, units)
    fail = f.create_group("failures")
    fail.attrs.update({k: str(v) for k, v in payload.get("failures", {}).items()})


def read_layout(f: h5py.File, path: Path | str = "results.h5") -> dict[str, Any]:
    """The results tree of an open layout-2 file (the inverse of :func:`write_layout`).

    Raises
    ------
    OldLayoutError
        The file is not a layout-2 results file.
    """
    if _py(f.attrs.get("format", "")) != _FORMAT:
        if _py(f.attrs.get("cddopt_kind", "")) != "dict" or "meta" not in f:
            raise ValueError("no results layout (neither this one nor the first)")
        raise OldLayoutError(
            f"{path} was written by an older cddopt (results layout 1, a tagged payload dump); "
            "rerun the study with `cddopt run STUDY --out <its folder>` to rewrite it in layout "
            f"{LAYOUT_VERSION} (the stage cache makes that quick)")
    version = _typed_attrs(f, {"layout_version": int})["layout_version"]
    if version != LAYOUT_VERSION:
        raise OldLayoutError(f"{path} has results layout {version}; this cddopt reads layout "
                             f"{LAYOUT_VERSION} — rerun the study to rewrite it")
    mg = _member(f, "meta", h5py.Group)
    meta: dict[str, Any] = {k: str(v) for k, v in _attrs(mg).items()}
    for k, obj in mg.items():
        if isinstance(obj, h5py.Dataset):
            meta[k] = _string(mg, k)
    meta["study_file"] = _string(f, "study_file")
    meta["study_json"] = _string(mg, "study_json")
    meta["packages"] = json.dumps({k: str(v) for k, v in
                                   _attrs(_member(mg, "packages", h5py.Group)).items()},
                                  sort_keys=True)
    models = {name: _read_model(_member(f["models"], name, h5py.Group))
              for name in _member(f, "models", h5py.Group)}
    jobs = {name: _read_design(_member(f["designs"], name, h5py.Group))
            for name in _member(f, "designs", h5py.Group)}
    failures = {k: str(v) for k, v in _attrs(_member(f, "failures", h5py.Group)).items()}
    return {"meta": meta, "models": models, "jobs": jobs, "failures": failures}


def read_meta(path: Path) -> dict[str, Any]:
    """``meta`` of a results file (study name and normalised study), quickly; read as
    untrusted input (:func:`~cddopt.study.h5codec.open_untrusted`)."""
    with open_untrusted(path) as f:
        if _py(f.attrs.get("format", "")) != _FORMAT:
            raise OldLayoutError(f"{path} is not a layout-{LAYOUT_VERSION} results file")
        return {"study_name": str(_typed_attrs(f, {"study_name": str})["study_name"]),
                "study_json": _string(_member(f, "meta", h5py.Group), "study_json")}


def study_of_results(results: dict[str, Any]):
    """The :class:`~cddopt.study.schema.Study` a run was made with (its stored, normalised
    study); a clear error when this cddopt's schema no longer accepts it.

    Raises
    ------
    OldLayoutError
        The run was made by a cddopt with another study schema (rerun the study).
    """
    from pydantic import ValidationError

    from cddopt.study.schema import Study

    try:
        return Study.model_validate_json(results["meta"]["study_json"])
    except ValidationError as exc:
        problems = "; ".join(f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}"
                             for e in exc.errors()[:3])
        raise OldLayoutError(
            f"this run was made by a cddopt with another study schema ({problems}); rerun "
            "the study with this version (`cddopt run STUDY`) to report or re-simulate it"
        ) from None
