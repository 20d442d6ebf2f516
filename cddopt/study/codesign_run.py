"""The co-design run: NSGA-II (pymoo) over radius × PID gains, one front per controller.

Roles
-----
:func:`nsga2`          the driver, generic in its evaluator (the analytic test problems
                       go through it too): pymoo's NSGA-II by ask/tell, the first
                       generation given (the sequential designs + a Latin hypercube
                       sample), the hypervolume and feasible count per generation, and
                       a checkpoint after every finished generation;
:func:`evaluate`       one generation of co-designs: the beam models of its radii from
                       the stage cache (FE → CB → fit through the pipeline's
                       :func:`~cddopt.study.pipeline.model_job`, computed once per radius
                       and kept), then the designs in batches
                       (:func:`cddopt.codesign.simulate_designs`: one compiled call per
                       batch) fanned out over
                       :func:`cddopt.study.runner.run_jobs` (serial, loky, dask);
:func:`run_codesign`   the study's co-design: every controller of ``codesign.controllers``,
                       seeded with the study's tuned designs.

Determinism
-----------
Every design's numbers are its single run's bit for bit, whatever batch, worker or
backend computed it; NSGA-II draws from its own generator (``seed``), whose state the
checkpoint keeps: the algorithm object is pickled after each generation (pymoo 0.6
keeps its ``numpy.random.Generator`` on the algorithm), so a resumed run continues
with the very state an unkilled run has.  Fronts are therefore bit-identical across
``--jobs``, backends, reruns and resumes (tests/test_codesign_run.py).

The front
---------
The feasible non-dominated designs of everything the run evaluated (an archive kept
with the checkpoint), not only of the last population: NSGA-II's crowding may drop a
non-dominated design from its population, the archive never does, so the front and its
hypervolume only improve from one generation to the next.

Hypervolume
-----------
Of the feasible designs' objectives divided by the reference point (so the box is
``[0, 1]^n``, unitless); the reference point is 1.1 × the worst finite value of each
objective over the feasible sequential designs (over every sequential design if no
feasible one has a finite value; of the first generation when there are no sequential
designs), fixed before the first generation, the same for every controller (so the
hypervolumes of the fronts and of the sequential designs compare).
"""

from __future__ import annotations

import hashlib
import json
import math
import pickle
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cddopt.codesign import CONSTRAINTS, OBJECTIVES, DesignSpace, VerdictLimits
from cddopt.study.schema import Study

__all__ = ["CodesignRun", "Front", "design_space", "evaluate", "hypervolume", "nsga2",
           "run_codesign", "sequential_designs"]

#: Designs per compiled call: 64 simulations of the paper's 2 s trajectory hold
#: 64 × 20001 × 6 float64 outputs = 61 MB, well inside a worker's memory.
BATCH_SIZE: int = 64

#: Objective value given to pymoo for a design whose objective is not finite
#: (unstable): it is infeasible, and NSGA-II ranks infeasible designs by their
#: constraint violation only.
_PENALTY: float = 1e30

#: Checkpoint format; bump when its content changes.
CHECKPOINT_VERSION: int = 2  # 2: the "robust" constraint


class CodesignFailed(RuntimeError):
    """A model stage or a batch of co-designs could not compute (exit 1)."""


# --------------------------------------------------------------------------- problem
def verdict_limits(study: Study) -> VerdictLimits:
    v = study.verdict
    return VerdictLimits(v.tv_limit, v.reach_tolerance, v.min_bandwidth_hz, v.ms_limit)


def design_space(study: Study, kind: str) -> DesignSpace:
    """The :class:`~cddopt.codesign.DesignSpace` of the study's ``codesign`` for ``kind``."""
    from cddopt.study.codesign_schema import catalogue_radii
    from cddopt.study.physics import beam_params

    cd = study.codesign
    assert cd is not None
    rs = cd.radius
    opt = study.optimiser
    g = study.model.grid
    return DesignSpace(
        kind=kind, radius_kind=rs.kind,
        radius_range=(float(rs.min or 0.0), float(rs.max or 0.0)),
        radius_step=rs.step, catalogue=tuple(catalogue_radii(study)),
        box_ranges=(tuple(opt.bandwidth_range_hz), tuple(opt.damping_range),
                    tuple(opt.integral_ratio_range)),
        length_range=(g.min_length, g.max_length), beam=beam_params(study),
        force_range=(cd.force_limit.min, cd.force_limit.max) if cd.force_limit else None)


def plants(study: Study) -> dict[str, Study]:
    """The plants a design is judged on: the nominal one (``""``) and, with
    ``codesign.robust``, every design_space variation."""
    from cddopt.study.pipeline import variant_studies

    out = {"": study}
    if study.codesign is not None and study.codesign.robust:
        out.update(variant_studies(study))
    return out


# --------------------------------------------------------------------------- evaluation
@dataclass(frozen=True)
class DesignTask:
    """A batch of designs for one worker (picklable)."""

    study: Study
    kind: str
    xs: np.ndarray
    cache_root: str


#: Per process: (study json sha, plant, radius, kind) → (simulator, its M_S evaluator).
_SIMULATORS: dict[tuple, Any] = {}


def _study_sha(study: Study) -> str:
    return hashlib.sha256(study.model_dump_json().encode()).hexdigest()


def _simulator(study: Study, sha: str, plant: str, variant: Study, radius: float,
               kind: str, cache_root: str):
    """The simulator of one radius on one plant (its model from the stage cache) and the
    M_S of its drive loop on the frozen grid (:func:`_sensitivity`)."""
    from cddopt.study.physics import build_simulator
    from cddopt.study.pipeline import ModelJob, model_job
    from cddopt.study.serialize import lpv_from_payload

    key = (sha, plant, radius, kind)
    if key not in _SIMULATORS:
        if len(_SIMULATORS) > 256:  # bounded memory per worker
            _SIMULATORS.clear()
        fit = model_job(ModelJob(variant, radius, cache_root))["fit"]
        sim = build_simulator(variant, lpv_from_payload(fit["lpv"]), kind,
                              study.codesign.trajectory, None)
        _SIMULATORS[key] = (sim, _sensitivity(variant, sim))
    return _SIMULATORS[key]


def _sensitivity(study: Study, sim):
    """M_S of the drive's loop at the verdict's frozen grid of ``sim``'s run
    (``verdict.frozen_lengths`` lengths over its length range, as the study's designs
    are judged: :func:`cddopt.study.design.margin_lengths`), for any gains:
    :class:`cddopt.loop_metrics.SensitivityPeaks`, the gain-independent part of every
    length computed here, once per radius; a design costs one PID response, one
    stability check and the peak's refinement per length: the verdict's M_S."""
    from cddopt.loop_metrics import SensitivityPeaks
    from cddopt.study.design import margin_lengths, notch_schedule
    from cddopt.study.physics import drive_options

    lengths = margin_lengths(sim, sim, study.verdict.frozen_lengths)  # sim.l is the run's l
    drive = drive_options(study)
    return SensitivityPeaks(sim.model, drive, lengths, notch_schedule(sim.model.beam, drive))


def evaluate_task(task: DesignTask) -> list[dict[str, Any]]:
    """Every design of a batch on every plant: its gains, values and constraints
    (robust: the worst over the plants)."""
    from cddopt.codesign import constraint_values, design_values, simulate_designs

    study = task.study
    space = design_space(study, task.kind)
    limits = verdict_limits(study)
    default_f = study.controller.force_limit
    radii = [space.radius(x) for x in task.xs]
    gains = [space.gains(x) for x in task.xs]
    forces = [space.force_limit(x, default_f) for x in task.xs]
    out: list[dict[str, Any]] = [{"radius": r, "gains": g, "force_limit": f,
                                  "plants": {}} for r, g, f in zip(radii, gains, forces,
                                                                   strict=True)]
    sha = _study_sha(study)
    for name, variant in plants(study).items():
        pairs = [_simulator(study, sha, name, variant, r, task.kind, task.cache_root)
                 for r in radii]
        results = simulate_designs([p[0] for p in pairs], gains, forces)
        beam = space.beam if not name else design_space(variant, task.kind).beam
        for rec, res, r, g, (_, peaks) in zip(out, results, radii, gains, pairs,
                                              strict=True):
            v = design_values(res, g, task.kind, r, beam, study.verdict.settle_band,
                              peaks.m_s(g), peaks.lengths)
            rec["plants"][name] = {"values": v, "G": constraint_values(v, limits)}
    return out


def _worst(rec: dict[str, Any], objectives: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Objectives and constraints of a design: the worst over its plants."""
    F = np.max([[p["values"][o] for o in objectives] for p in rec["plants"].values()], axis=0)
    G = np.max([p["G"] for p in rec["plants"].values()], axis=0)
    return F, G


def _ensure_models(study: Study, radii: list[float], cache_root: Path, n_jobs: int,
                   backend: str) -> None:
    """FE → CB → fit of every (radius, plant) not yet in the stage cache, fanned out."""
    from cddopt.study.cache import StageCache
    from cddopt.study.pipeline import ModelJob, model_job, model_stage_keys
    from cddopt.study.runner import run_jobs

    cache = StageCache(cache_root)
    todo = [ModelJob(v, r, str(cache_root)) for v in plants(study).values() for r in radii
            if not cache.contains("fit", model_stage_keys(v, r)["fit"])]
    if not todo:
        return
    outs = run_jobs(model_job, todo, n_jobs=min(n_jobs, len(todo)), backend=backend,
                    progress=False, description="co-design models")
    bad = [(j.radius, o.error) for j, o in zip(todo, outs, strict=True) if not o.ok]
    if bad:
        raise CodesignFailed(f"the model stages failed for radius {bad[0][0]:g} m: {bad[0][1]}")


def evaluate(study: Study, kind: str, X: np.ndarray, cache_root: Path, n_jobs: int = 1,
             backend: str = "loky") -> list[dict[str, Any]]:
    """Evaluate designs ``X`` (rows of the design vector) → one record each, in order.

    Designs are sorted by radius and cut into batches of at most :data:`BATCH_SIZE`
    (at least one per worker), so a batch holds few radii; the numbers of a design do
    not depend on its batch.
    """
    from cddopt.study.runner import run_jobs

    space = design_space(study, kind)
    radii = [space.radius(x) for x in X]
    _ensure_models(study, sorted(set(radii)), cache_root, n_jobs, backend)
    order = sorted(range(len(X)), key=lambda i: (radii[i], i))
    n_batches = max(min(n_jobs, len(X)), math.ceil(len(X) / BATCH_SIZE), 1)
    chunks = [c for c in np.array_split(np.array(order, dtype=int), n_batches) if c.size]
    tasks = [DesignTask(study, kind, np.ascontiguousarray(X[c]), str(cache_root))
             for c in chunks]
    outs = run_jobs(evaluate_task, tasks, n_jobs=min(n_jobs, len(tasks)), backend=backend,
                    progress=False, description="co-designs")
    recs: list[dict[str, Any] | None] = [None] * len(X)
    for c, o in zip(chunks, outs, strict=True):
        if not o.ok:
            raise CodesignFailed(f"a batch of co-designs failed: {o.error}")
        for i, rec in zip(c, o.value, strict=True):
            recs[int(i)] = rec
    return recs  # type: ignore[return-value]


# --------------------------------------------------------------------------- driver
def hypervolume(F: np.ndarray, feasible: np.ndarray, ref: np.ndarray) -> float:
    """Hypervolume of the feasible rows of ``F`` divided by ``ref`` (reference point 1)."""
    from pymoo.indicators.hv import HV

    pts = np.asarray(F, float)[np.asarray(feasible, bool)] / ref
    pts = pts[np.all(pts < 1.0, axis=1)]  # an infinite objective is outside the box
    if pts.size == 0:
        return 0.0
    return float(HV(ref_point=np.ones(pts.shape[1]))(pts))


@dataclass
class Front:
    """The outcome of one NSGA-II run."""

    X: np.ndarray
    F: np.ndarray
    G: np.ndarray
    records: list[Any]
    history: list[dict[str, float]]
    ref: np.ndarray
    resumed_from: int = 0


def _bare_problem(xl: np.ndarray, xu: np.ndarray, n_obj: int, n_constr: int):
    """A pymoo Problem of bounds and sizes only: the evaluation is done by ask/tell."""
    from pymoo.core.problem import Problem

    return Problem(n_var=xl.size, n_obj=n_obj, n_ieq_constr=n_constr, xl=xl, xu=xu,
                   elementwise=False)


def initial_population(xl: np.ndarray, xu: np.ndarray, seeds: np.ndarray, size: int,
                       seed: int) -> np.ndarray:
    """The first generation: the given designs (at most ``size``), then a Latin
    hypercube sample of the box (pymoo's LHS, its own generator from ``seed``)."""
    from pymoo.operators.sampling.lhs import LHS

    seeds = np.asarray(seeds, float).reshape(-1, xl.size)[:size]
    n = size - len(seeds)
    if n == 0:
        return seeds
    problem = _bare_problem(xl, xu, 2, 0)
    rng = np.random.default_rng([seed, 1])
    lhs = LHS().do(problem, n, random_state=rng).get("X")
    return np.vstack([seeds, lhs])


def nsga2(evaluate_X: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, list[Any]]],
          xl: np.ndarray, xu: np.ndarray, n_obj: int, n_constr: int, population: int,
          generations: int, seed: int, X0: np.ndarray, checkpoint: Path | None = None,
          key: str = "", ref: np.ndarray | None = None,
          on_generation: Callable[[dict[str, float]], None] | None = None,
          stop_after: int | None = None) -> Front:
    """NSGA-II by ask/tell from the first generation ``X0``; ``evaluate_X(X) -> (F, G,
    records)``.  With ``checkpoint``, the state after each finished generation is written
    there (atomically) and a run whose file holds the same ``key`` resumes after its
    last generation.  ``ref`` is the hypervolume's reference point (None: 1.1 × the
    worst feasible objectives of the first generation).  ``stop_after`` ends the run
    after that many generations (tests of the resume)."""
    from pymoo.algorithms.moo.nsga2 import NSGA2
    from pymoo.termination.max_gen import MaximumGenerationTermination

    state = _load_checkpoint(checkpoint, key)
    if state is None:
        algo = NSGA2(pop_size=population, sampling=np.asarray(X0, float), seed=seed,
                     eliminate_duplicates=True)
        algo.setup(_bare_problem(xl, xu, n_obj, n_constr),
                   termination=MaximumGenerationTermination(generations))
        state = {"version": CHECKPOINT_VERSION, "key": key, "algorithm": algo,
                 "history": [], "records": {}, "ref": ref, "archive": None}
    resumed = len(state["history"])
    algo = state["algorithm"]
    while len(state["history"]) < generations and algo.has_next():
        t0 = time.perf_counter()
        pop = algo.ask()
        X = pop.get("X")
        F, G, recs = evaluate_X(X)
        pymoo_F = np.where(np.isfinite(F), F, _PENALTY)
        pop.set("F", pymoo_F, "G", G)
        algo.tell(infills=pop)
        for x, rec in zip(X, recs, strict=True):
            state["records"][x.tobytes()] = rec
        feasible = np.all(G <= 0.0, axis=1)
        if state["ref"] is None:
            state["ref"] = _default_ref(F, feasible)
        state["archive"] = _non_dominated(state.get("archive"), X[feasible], F[feasible],
                                          G[feasible])
        arch = state["archive"]
        row = {"generation": len(state["history"]) + 1, "evaluated": int(len(X)),
               "feasible": int(np.sum(feasible)), "front": int(len(arch["F"])),
               "hypervolume": hypervolume(arch["F"], np.ones(len(arch["F"]), bool),
                                          state["ref"]),
               "wall_s": time.perf_counter() - t0}
        state["history"].append(row)
        if checkpoint is not None:
            _save_checkpoint(checkpoint, state)
        if on_generation:
            on_generation(row)
        if stop_after is not None and len(state["history"]) >= stop_after:
            break
    arch = state.get("archive") or _non_dominated(None, *(np.empty((0, k)) for k in (
        xl.size, n_obj, n_constr)))
    return Front(arch["X"], arch["F"], arch["G"],
                 [state["records"][x.tobytes()] for x in arch["X"]], state["history"],
                 np.asarray(state["ref"]), resumed)


def _non_dominated(archive: dict[str, np.ndarray] | None, X: np.ndarray, F: np.ndarray,
                   G: np.ndarray) -> dict[str, np.ndarray]:
    """The non-dominated designs (all objectives minimised) of an archive and new
    feasible designs, sorted by the objectives (then the vector): the front of
    everything evaluated so far, which never loses a design (its hypervolume never
    falls, unlike that of NSGA-II's crowded population)."""
    if archive is not None:
        X = np.vstack([archive["X"], X])
        F = np.vstack([archive["F"], F])
        G = np.vstack([archive["G"], G])
    if len(F):
        le = np.all(F[:, None, :] <= F[None, :, :], axis=2)   # [q, p]: q ≤ p everywhere
        lt = np.any(F[:, None, :] < F[None, :, :], axis=2)
        keep = ~np.any(le & lt, axis=0)
        # each design once: vectors that decode to the same design (two radius values
        # snapped to one) give bit-identical objectives; the first evaluated is kept
        _, first = np.unique(F[keep], axis=0, return_index=True)
        idx = np.flatnonzero(keep)[np.sort(first)]
        X, F, G = X[idx], F[idx], G[idx]
        order = np.lexsort((*X.T[::-1], *F.T[::-1]))
        X, F, G = X[order], F[order], G[order]
    return {"X": X, "F": F, "G": G}


def _default_ref(F: np.ndarray, feasible: np.ndarray) -> np.ndarray:
    """1.1 × the worst finite value of each objective over the feasible rows (over every
    row if no feasible row has one; 1 if none has): a design that never settles (an
    infinite settle time) does not move the point, it lies outside the box."""
    ref = np.ones(F.shape[1])
    for j in range(F.shape[1]):
        for rows in (F[feasible, j], F[:, j]):
            finite = rows[np.isfinite(rows)]
            if finite.size:
                ref[j] = 1.1 * float(np.max(finite))
                break
    return ref


def _load_checkpoint(path: Path | None, key: str) -> dict[str, Any] | None:
    """The saved state of the same problem (``key``), or None (none, or another one)."""
    if path is None or not path.is_file():
        return None
    try:
        state = pickle.loads(path.read_bytes())
    except Exception:  # noqa: BLE001 - a truncated or foreign file: start afresh
        return None
    if not isinstance(state, dict) or state.get("version") != CHECKPOINT_VERSION \
            or state.get("key") != key:
        return None
    return state


def _save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    from cddopt.study import fsio

    path.parent.mkdir(parents=True, exist_ok=True)
    fsio.atomic_write(path, pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL),
                      durable=False)


# --------------------------------------------------------------------------- the study
def sequential_designs(study: Study, results: dict[str, dict[str, Any]]
                       ) -> list[dict[str, Any]]:
    """The study's sequential designs (catalogue × LM): the tuned Table II (LTI) and
    Table IV (optimised LPV) designs of every radius, as ``{radius, controller, gains,
    job}``."""
    out = []
    for r in study.radii:
        for role, kind in (("lti_sweep", "lti"), ("lpv_opt", "lpv")):
            job = f"r{r:.4g}/{role}"
            p = results.get(job)
            if p is not None and p["result"].get("success"):
                out.append({"radius": float(r), "controller": kind, "job": job,
                            "gains": np.asarray(p["result"]["gains"], float)})
    return out


def _as_lpv(gains: np.ndarray) -> np.ndarray:
    """An LTI PID as a schedule with K1 = 0 (the same controller)."""
    g = np.asarray(gains, float)
    return g if g.size == 6 else np.array([g[0], 0.0, g[1], 0.0, g[2], 0.0])


def _seeds(space: DesignSpace, seq: list[dict[str, Any]], force: float | None
           ) -> tuple[np.ndarray, list[dict[str, Any]]]:
    """Design vectors of the sequential designs a ``space`` can hold (an LPV space also
    takes the LTI ones, as schedules with K1 = 0)."""
    rows, used = [], []
    for d in seq:
        if d["controller"] != space.kind and space.kind == "lti":
            continue
        g = d["gains"] if space.kind == "lti" else _as_lpv(d["gains"])
        rows.append(space.encode(d["radius"], g, force))
        used.append(d)
    return np.array(rows).reshape(-1, space.n_var), used


@dataclass
class CodesignRun:
    """The co-design of a study: a front per controller, the sequential designs."""

    objectives: list[str]
    fronts: dict[str, Front]
    sequential: list[dict[str, Any]] = field(default_factory=list)
    ref: np.ndarray | None = None


def problem_key(study: Study, kind: str, seeds: np.ndarray) -> str:
    """What a checkpoint must match: the study (every setting), the controller and the
    sequential designs' vectors (bit for bit)."""
    h = hashlib.sha256()
    h.update(study.model_dump_json().encode())
    h.update(kind.encode())
    h.update(np.ascontiguousarray(seeds, float).tobytes())
    return h.hexdigest()


def run_codesign(study: Study, results: dict[str, dict[str, Any]], out_dir: Path,
                 cache_root: Path, n_jobs: int = 1, backend: str = "loky",
                 echo: Callable[[str], None] = print,
                 stop_after: int | None = None) -> CodesignRun:
    """The study's co-design (module notes); checkpoints in ``out_dir/codesign``."""
    cd = study.codesign
    assert cd is not None
    objectives = list(cd.objectives)
    seq = sequential_designs(study, results) if cd.sequential else []
    force = study.controller.force_limit
    seq_eval = _evaluate_sequential(study, seq, objectives, cache_root, n_jobs, backend)
    ref = _sequential_ref(seq_eval) if seq_eval else None
    run = CodesignRun(objectives, {}, seq_eval, ref)
    for kind in cd.controllers:
        space = design_space(study, kind)
        seeds, _ = _seeds(space, seq, force)
        xl, xu = space.bounds()
        X0 = initial_population(xl, xu, seeds, cd.population, cd.seed)

        def evaluate_X(X: np.ndarray, kind: str = kind):
            recs = evaluate(study, kind, X, cache_root, n_jobs, backend)
            FG = [_worst(r, objectives) for r in recs]
            return np.array([f for f, _ in FG]), np.array([g for _, g in FG]), recs

        def line(row: dict[str, float], kind: str = kind) -> None:
            echo(f"co-design {kind}: generation {row['generation']}/{cd.generations}: "
                 f"{row['evaluated']} designs, {row['feasible']} feasible, front "
                 f"{row['front']}, hypervolume {row['hypervolume']:.4g} "
                 f"({row['wall_s']:.1f} s)")

        front = nsga2(evaluate_X, xl, xu, len(objectives), len(CONSTRAINTS), cd.population,
                      cd.generations, cd.seed, X0, out_dir / "codesign" / f"{kind}.ckpt",
                      problem_key(study, kind, seeds), ref, line, stop_after)
        if front.resumed_from:
            echo(f"co-design {kind}: resumed after generation {front.resumed_from}")
        run.fronts[kind] = front
        if run.ref is None:
            run.ref = front.ref
            ref = front.ref
    return run


def _evaluate_sequential(study: Study, seq: list[dict[str, Any]], objectives: list[str],
                         cache_root: Path, n_jobs: int, backend: str) -> list[dict[str, Any]]:
    """The sequential designs evaluated as co-designs (same trajectory and plants)."""
    out = []
    for kind in ("lti", "lpv"):
        mine = [d for d in seq if d["controller"] == kind]
        if not mine:
            continue
        space = design_space(study, kind)
        X = np.array([space.encode(d["radius"], d["gains"], study.controller.force_limit)
                      for d in mine])
        for d, rec in zip(mine, evaluate(study, kind, X, cache_root, n_jobs, backend),
                          strict=True):
            F, G = _worst(rec, objectives)
            out.append({**d, "record": rec, "F": F, "G": G,
                        "feasible": bool(np.all(G <= 0.0))})
    return out


def _sequential_ref(seq_eval: list[dict[str, Any]]) -> np.ndarray:
    F = np.array([d["F"] for d in seq_eval])
    feasible = np.array([d["feasible"] for d in seq_eval])
    return _default_ref(F, feasible)


def describe(objectives: list[str]) -> str:
    return json.dumps({k: OBJECTIVES[k].column for k in objectives})
