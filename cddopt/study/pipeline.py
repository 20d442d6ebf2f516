"""The study pipeline: cached stages FE → CB → fit → tuning, fanned out over workers.

Stages and their cache keys (``stage_key(stage, version, inputs)``)
-------------------------------------------------------------------
======== ======================================================================
fe       per radius: beam parameters except ζ, radius, mesh, theory, and the grid
         lengths plus their midpoints (the off-grid check lengths)
cb       per radius: the ``fe`` key, n_modes, ζ
fit      per radius: the ``cb`` key, basis, degree
tuning   per design: the ``fit`` key, frame/carriage, trajectory, controller
         options, solver, optimiser options, controller kind, fixed length, and
         (LPV) the keys of the LTI tunings it starts from
======== ======================================================================

A key holds exactly what its stage depends on, plus its upstream key, so a change
recomputes only what lies downstream of it: a controller option changes only
tuning keys; a new radius adds keys for that radius only.

The stages compute through the study → physics adapter (:mod:`cddopt.study.physics`:
``fe_stage``, ``cb_stage``, ``fit_stage``; the tuning stage in
:mod:`cddopt.study.design`), the same functions ``cddopt simulate --study``, ``cddopt
show`` and the figures use; this module keys, caches and schedules them.

Jobs
----
1. model jobs, one per radius: FE → CB → fit (each cached on its own);
2. LTI jobs: per (radius, Table-I length) on the step, and per radius on the
   varying-length trajectory;
3. LPV jobs, per radius: the interpolated schedule (straight-line fit through that
   radius's fixed-length LTI gains) evaluated on the varying-length trajectory, and
   the optimised schedule (LM on six gains, started from the interpolated one).
4. With a ``design_space`` section, for every radius × trajectory × controller of it
   the same jobs (ids ``ds/r<r>/<trajectory>/<role>``), and for every variation a
   ``robust`` job (``ds/r<r>/<trajectory>/<role>/<variation>``): the design's gains
   evaluated (not re-tuned) on the varied plant, whose model stages run per
   (radius, variation) with their own cache keys.  A job
   whose key equals that of a job already planned (e.g. a Table I tuning) is not
   planned twice.

Shards
------
``--shard i/N`` runs the jobs of every N-th radius, starting at the i-th
(:func:`shard_radii`): all jobs of one radius depend only on that radius, so shards
never wait for each other and together are exactly the full run.

Execution
---------
The model jobs fan out first.  The tuning-stage jobs then run as *chains*
(:func:`plan_chains`): a job with exactly one dependency (an optimised LPV schedule
after its interpolated start, a robustness evaluation after its design) runs right
after it in the same worker, so only a job with several dependencies (the
interpolated schedule, after the fixed-length LTI tunings) waits for a second *wave*.
A chain nothing waits for (an LTI tuning on a trajectory and its robustness
evaluations) runs in the last wave, so the first wave is only what the second needs
and the short independent chains fill the workers while the long LPV chains finish.
Two waves instead of one barrier per role keep both workers busy (the long chains
of a wave start first).  Each job is still computed and cached on its own, with the
same key, by the same function, so the numbers do not depend on the grouping, the
worker count or the backend.  Each wave fans out over
:func:`cddopt.study.runner.run_jobs`; workers read and write the cache themselves
(atomic per entry), results are collected in the parent.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cddopt.study import physics
from cddopt.study.cache import StageCache, stage_key
from cddopt.study.physics import grid_lengths
from cddopt.study.report import TUNED_ROLES
from cddopt.study.runner import JobOutcome, run_jobs
from cddopt.study.schema import Study, varied_study

# The physics stages (scipy, numba, python-control) are imported inside the functions
# that compute: a rerun served from the cache never loads them (~1 s of start-up).

__all__ = ["STAGE_VERSIONS", "Plan", "TuningJob", "plan_study", "model_stage_keys", "run_study",
           "shard_radii"]

#: Bump a stage's version when its computation changes; its entries then miss.
STAGE_VERSIONS: dict[str, int] = {"fe": 1, "cb": 2, "fit": 2, "tuning": 10}


# --------------------------------------------------------------------------- inputs
def _fe_inputs(study: Study, radius: float) -> dict[str, Any]:
    beam = study.plant.beam.model_dump()
    beam.pop("damping_ratio")
    grid, mids = grid_lengths(study)
    return {"beam": beam, "radius": radius, "fem": study.model.fem.model_dump(),
            "grid": grid, "offgrid": mids}


def _cb_inputs(study: Study, fe_key: str) -> dict[str, Any]:
    return {"fe": fe_key, "n_modes": study.model.reduction.n_modes,
            "damping_ratio": study.plant.beam.damping_ratio}


def _fit_inputs(study: Study, cb_key: str) -> dict[str, Any]:
    return {"cb": cb_key, **study.model.fit.model_dump(),
            "gripper_output": study.model.gripper_output}


# --------------------------------------------------------------------------- payload checks
# A cached payload passed its checksum, so it is what some writer stored; these check
# that it is what *this* stage writes (keys, types, shapes, dtypes) before anything
# downstream uses it.  A payload that fails is quarantined and recomputed.
def _array(p: Any, what: str, ndim: int, kind: str = "f",
           shape: tuple[int | None, ...] | None = None) -> np.ndarray:
    if not isinstance(p, np.ndarray) or p.dtype.kind not in kind or p.ndim != ndim:
        got = (f"{p.dtype} array of shape {p.shape}" if isinstance(p, np.ndarray)
               else type(p).__name__)
        raise ValueError(f"{what} must be a {ndim}-d array of kind {kind!r}, got {got}")
    if shape is not None and any(s is not None and s != n for s, n in zip(shape, p.shape,
                                                                           strict=True)):
        raise ValueError(f"{what} has shape {p.shape}, expected {shape}")
    return p


def _parts(p: Any, n_grid: int) -> dict[str, list]:
    if not isinstance(p, dict):
        raise ValueError(f"payload must be a dict, got {type(p).__name__}")
    for part, n in (("grid", n_grid), ("offgrid", n_grid - 1)):
        if not isinstance(p.get(part), list) or len(p[part]) != n:
            raise ValueError(f"{part} must be a list of {n} models")
    return p


def _check_fe(study: Study, p: dict[str, Any]) -> None:
    from cddopt.study.serialize import fe_from_payload

    for part in _parts(p, study.model.grid.n_lengths).values():
        for x in part:
            fe = fe_from_payload(x)
            n = fe.M.shape[0]
            _array(fe.M, "M", 2, shape=(n, n))
            _array(fe.K, "K", 2, shape=(n, n))
            if fe.n_elements != study.model.fem.n_elements:
                raise ValueError(f"n_elements {fe.n_elements}, expected "
                                 f"{study.model.fem.n_elements}")


def _check_cb(study: Study, p: dict[str, Any]) -> None:
    from cddopt.study.serialize import cb_from_payload

    for part in (_parts(p, study.model.grid.n_lengths)[k] for k in ("grid", "offgrid")):
        for x in part:
            cb = cb_from_payload(x)
            if cb.n_modes != study.model.reduction.n_modes:
                raise ValueError(f"n_modes {cb.n_modes}, expected "
                                 f"{study.model.reduction.n_modes}")
            n = cb.A.shape[0] if isinstance(cb.A, np.ndarray) else -1
            _array(cb.A, "A", 2, shape=(n, n))
            _array(cb.B, "B", 2, shape=(n, None))


def _check_fit(study: Study, p: dict[str, Any]) -> None:
    from cddopt.study.serialize import lpv_from_payload

    if not isinstance(p, dict) or not isinstance(p.get("lpv"), dict):
        raise ValueError("'lpv' must be a group of the fitted models")
    if lpv_from_payload(p["lpv"]).gripper_output != study.model.gripper_output:
        raise ValueError("'lpv' was fitted for another model.gripper_output")
    n = study.model.grid.n_lengths
    _array(p.get("reduced_hz"), "reduced_hz", 2, shape=(n, None))
    _array(p.get("fixed_interface_hz"), "fixed_interface_hz", 2, shape=(n, None))
    q = p.get("quality")
    if not isinstance(q, dict) or set(q) != {"ag", "am"}:
        raise ValueError("'quality' must hold 'ag' and 'am'")
    for name, v in q.items():
        if not isinstance(v, dict) or not all(isinstance(x, float) for x in v.values()):
            raise ValueError(f"quality.{name} must map names to floats")


def _check_tuning(job: TuningJob, p: dict[str, Any]) -> None:
    from cddopt.study.serialize import tuning_from_payload

    if not isinstance(p, dict) or not isinstance(p.get("result"), dict):
        raise ValueError("'result' must be a group")
    res = tuning_from_payload(p["result"])
    n_gains = 3 if job.controller == "lti" else 6
    _array(res.gains, "result.gains", 1, shape=(n_gains,))
    if "response" in p:
        r = p["response"]
        if not isinstance(r, dict):
            raise ValueError("'response' must be a group")
        t = _array(r.get("t"), "response.t", 1)
        for k in ("r", "l", "x_m", "x_c", "x_g", "encoder", "F_m"):
            _array(r.get(k), f"response.{k}", 1, shape=t.shape)
    if "metrics" in p and (not isinstance(p["metrics"], dict) or not all(
            isinstance(v, float) for v in p["metrics"].values())):
        raise ValueError("'metrics' must map names to floats")


@dataclass(frozen=True)
class ModelJob:
    study: Study
    radius: float
    cache_root: str


def model_job(job: ModelJob) -> dict[str, Any]:
    """FE → CB → fit for one radius, each stage cached; returns keys, hits and the fit."""
    cache = StageCache(Path(job.cache_root))
    s, r = job.study, job.radius
    fe_in = _fe_inputs(s, r)
    fe_key = stage_key("fe", STAGE_VERSIONS["fe"], fe_in)
    hits = {}
    store_errors: list[str] = []
    fe_payload: dict[str, Any] | None = None

    def fe_payload_once() -> dict[str, Any]:
        nonlocal fe_payload
        if fe_payload is None:
            fe_payload, hits["fe"] = cache.get_or_compute(
                "fe", STAGE_VERSIONS["fe"], fe_in, lambda: physics.fe_stage(s, r),
                on_store_error=lambda e: store_errors.append(str(e)),
                validate=lambda p: _check_fe(s, p))
        return fe_payload

    cb_in = _cb_inputs(s, fe_key)
    cb_key = stage_key("cb", STAGE_VERSIONS["cb"], cb_in)
    fit_in = _fit_inputs(s, cb_key)
    fit_key = stage_key("fit", STAGE_VERSIONS["fit"], fit_in)
    cb_payload: dict[str, Any] | None = None

    def cb_payload_once() -> dict[str, Any]:
        nonlocal cb_payload
        if cb_payload is None:
            cb_payload, hits["cb"] = cache.get_or_compute(
                "cb", STAGE_VERSIONS["cb"], cb_in, lambda: physics.cb_stage(s, fe_payload_once()),
                on_store_error=lambda e: store_errors.append(str(e)),
                validate=lambda p: _check_cb(s, p))
        return cb_payload

    fit, hits["fit"] = cache.get_or_compute(
        "fit", STAGE_VERSIONS["fit"], fit_in, lambda: physics.fit_stage(s, cb_payload_once()),
        on_store_error=lambda e: store_errors.append(str(e)),
        validate=lambda p: _check_fit(s, p))
    return {"radius": r, "keys": {"fe": fe_key, "cb": cb_key, "fit": fit_key}, "hits": hits,
            "fit": fit, "quarantined": [dataclasses.asdict(q) for q in cache.quarantined],
            "store_errors": store_errors}


# --------------------------------------------------------------------------- tuning jobs
@dataclass(frozen=True)
class TuningJob:
    """One design to tune (or, for ``role == "lpv_interp"``, to evaluate)."""

    job_id: str
    role: str  # "lti_fixed" | "lti_sweep" | "lpv_interp" | "lpv_opt"
    radius: float
    controller: str  # "lti" | "lpv"
    trajectory_name: str
    fixed_length: float | None
    depends: tuple[str, ...] = ()
    key: str = ""
    inputs: dict = field(default_factory=dict, compare=False, hash=False)
    #: "paper" (Tables I–IV) or "design" (the design_space sweep).
    group: str = "paper"
    #: For ``role == "robust"``: the name of the plant variation.
    variant: str | None = None


@dataclass
class Plan:
    """Every job of a study with its cache keys (no computation)."""

    study: Study
    model_keys: dict[float, dict[str, str]]
    jobs: list[TuningJob]
    #: Model keys of the varied plants, per (radius, variation name).
    variant_model_keys: dict[tuple[float, str], dict[str, str]] = field(default_factory=dict)
    #: The design_space designs: radius, trajectory, controller, job id, robust job ids.
    designs: list[dict[str, Any]] = field(default_factory=list)

    def job(self, job_id: str) -> TuningJob:
        return next(j for j in self.jobs if j.job_id == job_id)


def shard_radii(study: Study, index: int, count: int) -> list[float]:
    """The radii of shard ``index`` of ``count`` (1-based): every count-th one from
    the index-th, in the order of ``study.radii``."""
    if not (isinstance(index, int) and isinstance(count, int) and 1 <= index <= count):
        raise ValueError(f"shard must be i/N with 1 <= i <= N, got {index}/{count}")
    return [r for k, r in enumerate(study.radii) if k % count == index - 1]


def _fmt(x: float) -> str:
    return f"{x:.4g}"


def _tuning_inputs(study: Study, fit_key: str, role: str, controller: str, traj_name: str,
                   fixed_length: float | None, depends_keys: tuple[str, ...]) -> dict[str, Any]:
    return {
        "fit": fit_key, "frame": study.plant.frame.model_dump(),
        "trajectory": study.trajectories[traj_name].model_dump(), "role": role,
        "controller_kind": controller, "controller": study.controller.model_dump(),
        "solver": study.solver.model_dump(), "optimiser": study.optimiser.model_dump(),
        # the settle band sets the settle metrics, it and the TV2 limit the move_and_settle
        # objective
        "verdict": {k: getattr(study.verdict, k) for k in ("settle_band", "tv_limit")},
        "fixed_length": fixed_length, "start_from": list(depends_keys),
    }


def model_stage_keys(study: Study, r: float) -> dict[str, str]:
    """The stage-cache keys ``{"fe", "cb", "fit"}`` of the beam model at radius ``r``."""
    fe_key = stage_key("fe", STAGE_VERSIONS["fe"], _fe_inputs(study, r))
    cb_key = stage_key("cb", STAGE_VERSIONS["cb"], _cb_inputs(study, fe_key))
    fit_key = stage_key("fit", STAGE_VERSIONS["fit"], _fit_inputs(study, cb_key))
    return {"fe": fe_key, "cb": cb_key, "fit": fit_key}


def variant_studies(study: Study) -> dict[str, Study]:
    """The study with each design_space variation applied, by variation name."""
    ds = study.design_space
    return {v.name: varied_study(study, v) for v in ds.variations} if ds else {}


def plan_study(study: Study) -> Plan:
    """All jobs and keys of a study, in a deterministic order."""
    model_keys = {r: model_stage_keys(study, r) for r in study.radii}
    variants = variant_studies(study)
    variant_keys = {(r, name): model_stage_keys(vs, r) for r in study.radii
                    for name, vs in variants.items()}
    st = study.studies
    nominal = study.nominal_radius
    lpv_radii = sorted({*([nominal] if st.table3.enabled else []),
                        *(study.radii if st.table4.enabled else [])})
    fixed_radii = sorted({*([nominal] if st.table1.enabled else []), *lpv_radii})
    sweep_radii = sorted({*(study.radii if st.table2.enabled else []),
                          *([nominal] if st.table3.enabled else [])})
    jobs: list[TuningJob] = []

    by_key: dict[str, str] = {}

    def add(role, r, controller, traj, length=None, depends=(), group="paper", variant=None):
        if group == "paper":
            job_id = f"r{_fmt(r)}/{role}"
        elif variant:  # ds/r<r>/<trajectory>/<role of the design>/<variation>
            job_id = f"ds/r{_fmt(r)}/{traj}/{depends[0].split('/')[-1]}"
        else:
            job_id = f"ds/r{_fmt(r)}/{traj}/{role}"
        job_id += (f"/l{_fmt(length)}" if length is not None else "") + \
            (f"/{variant}" if variant else "")
        dep_keys = tuple(next(j.key for j in jobs if j.job_id == d) for d in depends)
        if variant is None:
            inputs = _tuning_inputs(study, model_keys[r]["fit"], role, controller, traj,
                                    length, dep_keys)
        else:
            inputs = _tuning_inputs(variants[variant], variant_keys[(r, variant)]["fit"], role,
                                    controller, traj, length, dep_keys)
        key = stage_key("tuning", STAGE_VERSIONS["tuning"], inputs)
        if key in by_key:  # the same computation is already planned (e.g. a Table I job)
            return by_key[key]
        by_key[key] = job_id
        jobs.append(TuningJob(job_id, role, r, controller, traj, length, tuple(depends), key,
                              inputs, group, variant))
        return job_id

    t1 = st.table1
    fixed_ids: dict[float, list[str]] = {}
    for r in fixed_radii:
        fixed_ids[r] = [add("lti_fixed", r, "lti", t1.trajectory, float(l)) for l in t1.lengths]
    sweep_traj = (st.table2 if st.table2.enabled else st.table3).trajectory
    sweep_ids = {r: add("lti_sweep", r, "lti", sweep_traj) for r in sweep_radii}
    lpv_traj = (st.table4 if st.table4.enabled else st.table3).trajectory
    for r in lpv_radii:
        interp = add("lpv_interp", r, "lpv", lpv_traj, None, tuple(fixed_ids[r]))
        add("lpv_opt", r, "lpv", lpv_traj, None, (interp,) + _lti_start(
            sweep_ids.get(r) if sweep_traj == lpv_traj else None))
    designs = _plan_design_space(study, add) if study.design_space else []
    return Plan(study, model_keys, jobs, variant_keys, designs)


def _lti_start(sweep_id: str | None) -> tuple[str, ...]:
    """The second start of an ``lpv_opt`` job: the same radius's LTI PID on the same
    trajectory, when the study tunes one.  The LPV family holds the LTI PID (K_1 = 0), so
    from it the optimised schedule ends no worse than the LTI PID (paper study, r = 16
    mm: from the interpolation alone LM ended at cost 525 against the LTI PID's 3.77)."""
    return () if sweep_id is None else (sweep_id,)


def _plan_design_space(study: Study, add: Callable[..., str]) -> list[dict[str, Any]]:
    ds = study.design_space
    assert ds is not None
    t1 = study.studies.table1
    designs = []
    for r in study.radii:
        starts = (tuple(add("lti_fixed", r, "lti", t1.trajectory, float(l), group="design")
                        for l in t1.lengths) if "lpv" in ds.controllers else ())
        for traj in ds.trajectories:
            made = []
            if "lti" in ds.controllers:
                made.append(("lti", "lti", add("lti_sweep", r, "lti", traj, group="design")))
            if "lpv" in ds.controllers:
                interp = add("lpv_interp", r, "lpv", traj, None, starts, group="design")
                made.append(("lpv_interp", "lpv", interp))
                lti = made[0][2] if made and made[0][0] == "lti" else None
                made.append(("lpv_opt", "lpv", add("lpv_opt", r, "lpv", traj, None,
                                                   (interp,) + _lti_start(lti),
                                                   group="design")))
            for label, kind, job_id in made:
                robust = {v.name: add("robust", r, kind, traj, None, (job_id,), group="design",
                                      variant=v.name) for v in ds.variations}
                designs.append({"radius": r, "trajectory": traj, "controller": label,
                                "job_id": job_id, "robust": robust})
    return designs


# --------------------------------------------------------------------------- running
@dataclass(frozen=True)
class TuningTask:
    """What a worker needs: the job, the study, the fitted LPV, and upstream gains."""

    job: TuningJob
    study: Study
    lpv_payload: dict[str, Any]
    start_gains: tuple[np.ndarray, ...]
    start_lengths: tuple[float, ...]
    cache_root: str


def tuning_task(task: TuningTask) -> dict[str, Any]:
    """Run one tuning job through the cache; returns the payload and whether it was a hit."""
    cache = StageCache(Path(task.cache_root))
    job = task.job

    def compute() -> dict[str, Any]:
        from cddopt.study import design  # the sim adapter: numba, only on a miss
        from cddopt.study.serialize import lpv_from_payload

        lpv = lpv_from_payload(task.lpv_payload)
        payload = design.tune_job(task.study, job, lpv, task.start_gains, task.start_lengths,
                                  physics.moving_mass(task.study, job.radius))
        # the wall time is provenance, not a result: it differs at every computation,
        # so it is kept out of the payload (one key, one payload: cache module notes)
        timing["wall_s"] = payload["result"].pop("wall_s", None)
        return payload

    timing: dict[str, Any] = {}
    store_errors: list[str] = []
    payload, hit = cache.get_or_compute("tuning", STAGE_VERSIONS["tuning"], job.inputs, compute,
                                        on_store_error=lambda e: store_errors.append(str(e)),
                                        meta=timing, validate=lambda p: _check_tuning(job, p))
    return {"job_id": job.job_id, "hit": hit, "payload": payload,
            "quarantined": [dataclasses.asdict(q) for q in cache.quarantined],
            "store_errors": store_errors}


@dataclass
class StudyRun:
    """Everything a run produced (collected in the parent)."""

    plan: Plan
    models: dict[float, dict[str, Any]]
    results: dict[str, dict[str, Any]]
    failures: dict[str, str]
    hits: dict[str, int]
    misses: dict[str, int]
    quarantined: list[dict[str, Any]]
    #: Stage results computed but not stored (read-only or full cache): one message each.
    cache_errors: list[str] = field(default_factory=list)
    #: ``(i, N)`` when only shard i of N was run.
    shard: tuple[int, int] | None = None

    def planned_here(self) -> list[TuningJob]:
        """The jobs this run was asked to do (all, or those of its shard)."""
        if self.shard is None:
            return list(self.plan.jobs)
        radii = set(shard_radii(self.plan.study, *self.shard))
        return [j for j in self.plan.jobs if j.radius in radii]

    def tuning(self, job_id: str):
        """The :class:`~cddopt.tuning.TuningResult` of a job, or None."""
        from cddopt.study.serialize import tuning_from_payload

        r = self.results.get(job_id)
        return tuning_from_payload(r["result"]) if r else None


def _run_cached_first(func, jobs: list, entries: list[list[tuple[str, str]]],
                      cache_root: Path, n_jobs: int, backend: str, progress: bool | None,
                      description: str) -> list[JobOutcome]:
    """Jobs whose cache entries all exist run here (reads); only the others fan out.

    Starting worker processes costs about a second; a rerun with nothing changed
    therefore never starts them.  Results are the same either way (same function,
    same job), so serial and parallel runs stay identical.
    """
    cache = StageCache(Path(cache_root))
    cached = [i for i, ents in enumerate(entries)
              if all(cache.contains(stage, key) for stage, key in ents)]
    cached_set = set(cached)
    todo = [i for i in range(len(jobs)) if i not in cached_set]
    out: list[JobOutcome | None] = [None] * len(jobs)
    for i, o in zip(cached, run_jobs(func, [jobs[i] for i in cached], n_jobs=1,
                                     progress=False), strict=True):
        out[i] = o
    workers = min(n_jobs, len(todo)) if todo else 1
    for i, o in zip(todo, run_jobs(func, [jobs[i] for i in todo], n_jobs=workers,
                                   backend=backend, progress=progress,
                                   description=description), strict=True):
        out[i] = o
    return [o for o in out if o is not None]


# --------------------------------------------------------------------------- chains
@dataclass(frozen=True)
class ChainTask:
    """Jobs run one after the other in one worker.

    Each job depends only on jobs before it in the chain or on ``upstream`` (gains of
    finished jobs outside the chain).  ``lpv_payloads[i]`` is None when the model of
    job i failed (``errors[i]`` says why).
    """

    jobs: tuple[TuningJob, ...]
    studies: tuple[Study, ...]
    lpv_payloads: tuple[dict[str, Any] | None, ...]
    errors: tuple[str, ...]
    start_lengths: tuple[tuple[float, ...], ...]
    upstream: dict[str, np.ndarray]
    cache_root: str


def chain_task(task: ChainTask) -> list[dict[str, Any]]:
    """Run a chain; one ``{"job_id", "ok", "value" | "error"}`` per job, in order."""
    from cddopt.study.runner import format_error

    gains = dict(task.upstream)
    out: list[dict[str, Any]] = []
    for job, study, lpv, err, lengths in zip(task.jobs, task.studies, task.lpv_payloads,
                                             task.errors, task.start_lengths, strict=True):
        missing = [d for d in job.depends if d not in gains]
        if lpv is None or missing:
            out.append({"job_id": job.job_id, "ok": False, "error": err or
                        f"depends on failed job(s) {', '.join(missing)}"})
            continue
        try:
            value = tuning_task(TuningTask(job, study, lpv, tuple(gains[d] for d in job.depends),
                                           lengths, task.cache_root))
        except Exception as exc:  # noqa: BLE001 - a failed job is a row; the chain goes on
            out.append({"job_id": job.job_id, "ok": False, "error": format_error(exc)})
            continue
        gains[job.job_id] = np.asarray(value["payload"]["result"]["gains"])
        out.append({"job_id": job.job_id, "ok": True, "value": value})
    return out


#: Relative cost of a job by role, to start the long chains of a wave first.
_COST = {"lpv_opt": 10.0, "lti_sweep": 5.0, "lti_fixed": 1.0, "lpv_interp": 0.1,
         "robust": 0.1}


def plan_chains(jobs: list[TuningJob]) -> list[list[list[TuningJob]]]:
    """Group jobs into waves of chains (module notes): a job runs right after its first
    dependency in the same chain when its others (if any) run in earlier waves (an
    optimised LPV schedule after its interpolation; its LTI start before); otherwise (an
    interpolated LPV schedule) it starts a chain in the wave after those it depends on.
    A chain that no other chain depends on runs in the last wave.  Within a wave,
    chains are ordered by decreasing estimated cost (then plan order), so that the
    long ones do not finish last."""
    by_id = {j.job_id: j for j in jobs}
    chain_of: dict[str, int] = {}
    chains: list[list[TuningJob]] = []
    wave_of: list[int] = []
    for job in jobs:
        deps = [d for d in job.depends if d in by_id]
        if deps and deps[0] == job.depends[0] and all(
                wave_of[chain_of[d]] < wave_of[chain_of[deps[0]]] for d in deps[1:]):
            # after its first dependency, in its chain, when the others are done by then
            # (an optimised LPV schedule after its interpolation, its LTI start earlier)
            k = chain_of[deps[0]]
            chains[k].append(job)
        else:
            k = len(chains)
            chains.append([job])
            wave_of.append(1 + max((wave_of[chain_of[d]] for d in deps), default=-1))
        chain_of[job.job_id] = k
    # a chain no other chain waits for runs in the last wave, after the long chains
    # there: it fills the workers while those finish instead of delaying them
    needed = {chain_of[d] for job in jobs for d in job.depends
              if d in by_id and chain_of[d] != chain_of[job.job_id]}
    last = max(wave_of, default=-1)
    waves: list[list[list[TuningJob]]] = [[] for _ in range(last + 1)]
    for k, chain in enumerate(chains):
        waves[wave_of[k] if k in needed else last].append(chain)
    for w in waves:
        w.sort(key=lambda c: -sum(_COST.get(j.role, 1.0) for j in c))  # stable: plan order
    return waves


@dataclass
class _Tally:
    """What the waves of a run add up: stage hits and misses, quarantined entries,
    failed jobs (id → message) and cache entries not stored."""

    hits: dict[str, int] = field(default_factory=dict)
    misses: dict[str, int] = field(default_factory=dict)
    quarantined: list[dict[str, Any]] = field(default_factory=list)
    failures: dict[str, str] = field(default_factory=dict)
    cache_errors: list[str] = field(default_factory=list)

    def count(self, stage: str, hit: bool) -> None:
        d = self.hits if hit else self.misses
        d[stage] = d.get(stage, 0) + 1

    def add(self, value: dict[str, Any]) -> None:
        """The cache record of one model or tuning job's value."""
        self.quarantined += value["quarantined"]
        self.cache_errors += value.get("store_errors", [])


def _run_models(study: Study, plan: Plan, radii: list[float], variants: dict[str, Study],
                cache_root: Path, n_jobs: int, backend: str, progress: bool | None,
                on_phase: Callable[[str], None] | None, tally: _Tally
                ) -> tuple[dict[float, dict[str, Any]], dict[tuple[float, str], dict[str, Any]]]:
    """Step 1: the model jobs (FE → CB → fit) of every radius and plant variation."""
    model_jobs = [(r, None) for r in radii] + [(r, v) for r in radii for v in variants]
    if on_phase:
        on_phase(f"model stages (FE → CB → fit): {len(model_jobs)} plant(s)")
    outs = _run_cached_first(
        model_job, [ModelJob(variants[v] if v else study, r, str(cache_root))
                    for r, v in model_jobs],
        [[("fit", (plan.variant_model_keys[(r, v)] if v else plan.model_keys[r])["fit"])]
         for r, v in model_jobs], cache_root, n_jobs, backend, progress, "models")
    models: dict[float, dict[str, Any]] = {}
    variant_models: dict[tuple[float, str], dict[str, Any]] = {}
    for (r, v), o in zip(model_jobs, outs, strict=True):
        if not o.ok:
            tally.failures[f"r{_fmt(r)}/model" + (f"/{v}" if v else "")] = o.error or "failed"
            continue
        if v is None:
            models[r] = o.value
        else:
            variant_models[(r, v)] = o.value
        for stage, h in o.value["hits"].items():
            tally.count(stage, h)
        tally.add(o.value)
    return models, variant_models


def _chain_tasks(wave: list[list[TuningJob]], study: Study, plan: Plan,
                 variants: dict[str, Study], models: dict[float, dict[str, Any]],
                 variant_models: dict[tuple[float, str], dict[str, Any]],
                 results: dict[str, dict[str, Any]], cache_root: Path) -> list[ChainTask]:
    """Step 2, per wave: one :class:`ChainTask` per chain, with its fitted models and
    the gains of the finished jobs it starts from."""
    tasks = []
    for chain in wave:
        # the gains every job of the chain starts from that earlier waves made (the
        # root's dependencies, and e.g. an optimised schedule's LTI start)
        upstream = {d: np.asarray(results[d]["result"]["gains"]) for job in chain
                    for d in job.depends if d in results}
        payloads, errors = [], []
        for job in chain:
            model = variant_models.get((job.radius, job.variant)) if job.variant else \
                models.get(job.radius)
            payloads.append(model["fit"]["lpv"] if model else None)
            errors.append("" if model else "model stages failed for this radius" + (
                f" (variation {job.variant})" if job.variant else ""))
        tasks.append(ChainTask(
            tuple(chain), tuple(variants[j.variant] if j.variant else study for j in chain),
            tuple(payloads), tuple(errors),
            tuple(tuple(float(plan.job(d).fixed_length or 0.0) for d in j.depends)
                  for j in chain), upstream, str(cache_root)))
    return tasks


def _collect_wave(tasks: list[ChainTask], outs: list[JobOutcome],
                  results: dict[str, dict[str, Any]], tally: _Tally) -> None:
    """Step 3, per wave: each job's payload into ``results``, or its failure."""
    for task, o in zip(tasks, outs, strict=True):
        rows = o.value if o.ok else [{"job_id": j.job_id, "ok": False,
                                      "error": o.error or "failed"} for j in task.jobs]
        for job, row in zip(task.jobs, rows, strict=True):
            if not row["ok"]:
                tally.failures[job.job_id] = row["error"]
                continue
            value = row["value"]
            tally.count("tuning", value["hit"])
            tally.add(value)
            results[job.job_id] = value["payload"]
            res = value["payload"]["result"]
            # an evaluated design (interpolated schedule, robustness) that turns out
            # unstable is a result, reported by its verdict; a tuning that did not
            # converge is a failed job
            if job.role in TUNED_ROLES and not res["success"]:
                tally.failures[job.job_id] = res["message"]


def run_study(study: Study, cache_root: Path, n_jobs: int = 1, backend: str = "loky",
              progress: bool | None = None,
              on_phase: Callable[[str], None] | None = None,
              shard: tuple[int, int] | None = None) -> StudyRun:
    """Run every job of the study (module notes); failures become rows, not exceptions.

    ``shard=(i, N)`` runs only the jobs of :func:`shard_radii` ``(study, i, N)``; the
    other jobs are left out of the run (neither results nor failures).
    """
    plan = plan_study(study)
    radii = shard_radii(study, *shard) if shard else list(study.radii)
    tally = _Tally()
    variants = variant_studies(study)
    models, variant_models = _run_models(study, plan, radii, variants, cache_root, n_jobs,
                                         backend, progress, on_phase, tally)
    results: dict[str, dict[str, Any]] = {}
    selected = set(radii)
    waves = plan_chains([j for j in plan.jobs if j.radius in selected])
    for w, wave in enumerate(waves):
        tasks = _chain_tasks(wave, study, plan, variants, models, variant_models, results,
                             cache_root)
        if on_phase:
            n = sum(len(c) for c in wave)
            on_phase(f"designs, wave {w + 1} of {len(waves)}: {n} job(s) in {len(wave)} "
                     "chain(s)")
        outs = _run_cached_first(chain_task, tasks,
                                 [[("tuning", j.key) for j in t.jobs] for t in tasks],
                                 cache_root, n_jobs, backend, progress,
                                 f"wave {w + 1}/{len(waves)}")
        _collect_wave(tasks, outs, results, tally)
    return StudyRun(plan, models, results, tally.failures, tally.hits, tally.misses,
                    tally.quarantined, tally.cache_errors, shard=shard)


__all__ += ["ChainTask", "StudyRun", "chain_task", "model_job", "plan_chains", "tuning_task"]
