"""`cddopt run`, `cddopt report` and `cddopt cache`: the study commands of the CLI."""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated

import typer

from cddopt.cli_app import (
    EXIT_IO,
    EXIT_PARTIAL,
    _fail,
    _shutdown_workers,
    app,
    command,
    emit_json,
    handled,
)
from cddopt.jsonsafe import finite_or_none

DEFAULT_RESULTS_ROOT = Path("results")


def _stderr_console(quiet: bool):
    from rich.console import Console

    return Console(stderr=True, quiet=quiet)


def _inside_cwd(path: Path, what: str, option: str) -> Path:
    """Refuse a study-file path that leaves the current directory through a symlink.

    The schema already refuses absolute paths, '..' and unsafe folder names in
    ``output.directory``/``output.cache``; this checks where the path really leads.
    """
    cwd = Path.cwd().resolve()
    resolved = (cwd / path).resolve()
    if resolved == cwd or cwd not in resolved.parents:
        where = "the current directory itself" if resolved == cwd else "outside the current " \
            "directory"
        _fail(f"{what} {str(path)!r} resolves to {resolved}, {where} (a symlink?); refused — "
              f"use {option} to write elsewhere", EXIT_IO)
    return path


def _results_meta(path: Path) -> dict | None:
    """``/meta`` of a results file (None if unreadable)."""
    from cddopt.study.results import read_meta

    try:
        return read_meta(path)
    except Exception:  # noqa: BLE001 — unreadable results count as "another run"
        return None


def _claim_output_dir(out: Path, study, force: bool, keep: dict[str, Path]) -> bool:
    """Refuse a folder holding another run's results, unless --force (then keep it aside).

    The results of the same study with the same settings (a rerun, e.g. after a
    kill) are simply replaced: they are recomputed identically from the cache.
    ``keep`` names paths that must not be moved with the folder (the current
    directory, the study file, the cache).
    """
    from cddopt.study.results import result_files

    if out.exists() and not out.is_dir():
        _fail(f"output folder {out} exists and is not a folder", EXIT_IO)
    metas = [_results_meta(p) for p in result_files(out)] if out.is_dir() else []
    # shards and full runs of the same study share a folder (`report` merges them)
    others = [m for m in metas if m is None or m.get("study_json") != study.model_dump_json()]
    if not others:
        return False
    meta = others[0]
    if meta is None:
        what = "unreadable results (results.h5)"
    elif meta.get("study_name") != study.name:
        what = f"the results of study {meta.get('study_name')!r}"
    else:
        what = f"the results of another run of study {study.name!r} with other settings"
    if not force:
        _fail(f"{out} already holds {what}; choose another --out, or pass --force to keep "
              "those aside and write here", EXIT_IO)
    real = out.resolve()
    for label, p in keep.items():
        rp = p.resolve()
        if rp == real or real in rp.parents:
            _fail(f"cannot keep {out} aside: it contains {label} {p}; choose another --out",
                  EXIT_IO)
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    aside = real.with_name(f"{real.name}.previous-{stamp}")
    n = 1
    while aside.exists() or aside.is_symlink():
        n += 1
        aside = real.with_name(f"{real.name}.previous-{stamp}-{n}")
    real.rename(aside)
    typer.echo(f"kept the previous results ({what}) aside in {aside}", err=True)
    return True


def _check_writable(folder: Path, what: str) -> None:
    """Create ``folder`` and write/remove a small probe file; exit 3 if that fails."""
    import errno

    from cddopt.study import fsio

    try:
        fsio.probe_writable(folder)
    except OSError as exc:
        hint = {errno.EROFS: " (read-only file system)", errno.ENOSPC: " (the disk is full)",
                errno.EDQUOT: " (the disk quota is full)", errno.EACCES: " (permission denied)",
                errno.EPERM: " (permission denied)"}.get(exc.errno or 0, "")
        if hint[2:-1].lower() in str(exc.strerror).lower():
            hint = ""
        _fail(f"{what} {folder} is not writable: {exc.strerror or exc}{hint}; nothing was "
              "computed", EXIT_IO)


@command()
def run(
    study_file: Annotated[Path, typer.Argument(
        help="Study YAML file, or the name of a shipped study (paper, design-space, ...).",
        show_default=False)],
    jobs: Annotated[int | None, typer.Option(
        "--jobs", "-j", help="Parallel workers (default: the study's `jobs`).")] = None,
    out: Annotated[Path | None, typer.Option(help="Run folder (default: the study's "
                                             "output.directory).")] = None,
    cache: Annotated[Path | None, typer.Option(help="Stage cache folder (default: the "
                                               "study's output.cache).")] = None,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Print the job plan with cache "
                                          "hit/miss per stage; write nothing.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
    force: Annotated[bool, typer.Option(help="Write into a folder holding another study's "
                                        "results (those are kept aside).")] = False,
    backend: Annotated[str, typer.Option(help="Parallel backend: loky (local processes) | "
                                         "dask (dask.distributed).")] = "loky",
    scheduler: Annotated[str | None, typer.Option(
        help="dask scheduler address (e.g. tcp://host:8786); default: start a LocalCluster "
             "of --jobs workers. Needs --backend dask.", show_default=False)] = None,
    shard: Annotated[str | None, typer.Option(
        help="Run only shard i/N (every N-th radius from the i-th) into the shared cache; "
             "`cddopt report` merges the shards.", show_default=False)] = None,
    summary: Annotated[bool, typer.Option(
        "--summary", help="Print a short verdict (best designs, failures) instead of every "
        "table; the tables are still written to the run folder.")] = False,
) -> None:
    """Run a study: FE → CB → fit → tuning for every radius × controller, cached."""
    from cddopt.study.schema import load_study

    _check_backend(backend, scheduler)
    shard_ij = _parse_shard(shard) if shard is not None else None
    from cddopt.study.shipped import study_argument

    study_file = study_argument(study_file)
    study = load_study(study_file)
    n_jobs = _n_jobs(jobs, study.jobs, scheduler)
    out_dir = out if out is not None else _inside_cwd(study.output_directory(),
                                                       "output.directory", "--out")
    cache_dir = cache if cache is not None else _inside_cwd(Path(study.output.cache),
                                                            "output.cache", "--cache")
    _model_time_note(study)
    if dry_run:
        _dry_run(study, cache_dir, out_dir, shard, shard_ij)
        return
    study_text = Path(study_file).read_text(encoding="utf-8")
    with _run_folders_locked(study, Path(study_file), out_dir, cache_dir, force,
                             shard_ij is not None):
        _run_locked(study, study_text, out_dir, cache_dir, n_jobs, backend, scheduler, quiet,
                    shard, shard_ij, summary)


def _model_time_note(study) -> None:
    """Before any work: the time of the model stages (FE → CB per grid length, radius and
    plant variation; on a cold cache) and of the simulations, when long (an upper bound:
    LM stops early, the cache skips what is done)."""
    from cddopt.study.schema import FE_NOTE_SECONDS, fe_seconds, model_solves, study_work

    n = model_solves(study)
    seconds = fe_seconds(study.model.fem.n_elements, n)
    if seconds > 3 * FE_NOTE_SECONDS:
        typer.echo(f"note: the model stages take about {seconds:.0f} s of CPU on a cold cache "
                   f"({n} FE solves of {study.model.fem.n_elements} elements)", err=True)
    w = study_work(study)
    if w["core_hours"] > 1 / 6:
        typer.echo(f"note: the tunings take up to about {w['core_hours'] * 60:.0f} CPU minutes "
                   f"on a cold cache ({w['jobs']:.0f} designs, {w['simulations']:.3g} "
                   f"simulations, {w['steps']:.3g} integration steps)", err=True)


def _check_backend(backend: str, scheduler: str | None) -> None:
    """Exit 2 unless ``--backend`` is known and ``--scheduler`` goes with dask."""
    if backend not in ("loky", "dask"):
        _fail(f"--backend must be loky or dask, got {backend!r}")
    if scheduler is not None and backend != "dask":
        _fail("--scheduler needs --backend dask")


def _n_jobs(jobs: int | None, study_jobs: int, scheduler: str | None) -> int:
    """The number of workers: ``--jobs``, else the study's; -1 (every cluster worker)
    with a scheduler and no ``--jobs``; exit 2 if below 1."""
    n_jobs = jobs if jobs is not None else study_jobs
    if n_jobs < 1:
        _fail(f"--jobs must be >= 1, got {n_jobs}")
    if scheduler is not None and jobs is None:
        n_jobs = -1  # every worker of the cluster
    return n_jobs


def _dry_run(study, cache_dir: Path, out_dir: Path, shard: str | None,
             shard_ij: tuple[int, int] | None) -> None:
    """`run --dry-run`: the plan with each stage's cache hit or miss; nothing written."""
    from cddopt.study.cache import StageCache
    from cddopt.study.pipeline import plan_study, shard_radii

    c = StageCache(cache_dir)
    plan = plan_study(study)
    radii = set(shard_radii(study, *shard_ij) if shard_ij else study.radii)
    typer.echo(f"study {study.name!r}: {len(study.radii)} radii, {len(plan.jobs)} designs"
               + (f" (shard {shard}: {len(radii)} radii, "
                  f"{sum(j.radius in radii for j in plan.jobs)} designs)" if shard_ij else "")
               + f"; cache {cache_dir}; output {out_dir}")
    n_hit = n_all = 0
    model_rows = [(f"r = {r:g} m", r, k) for r, k in plan.model_keys.items()] + \
        [(f"r = {r:g} m, {v}", r, k) for (r, v), k in plan.variant_model_keys.items()]
    for label, r, keys in model_rows:
        if r not in radii:
            continue
        marks = []
        for stage, key in keys.items():
            hit = c.contains(stage, key)
            n_hit += hit
            n_all += 1
            marks.append(f"{stage} {'hit' if hit else 'miss'} {key[:10]}")
        typer.echo(f"  {label}: " + ", ".join(marks))
    for j in plan.jobs:
        if j.radius not in radii:
            continue
        hit = c.contains("tuning", j.key)
        n_hit += hit
        n_all += 1
        dep = f" (after {', '.join(j.depends)})" if j.depends else ""
        typer.echo(f"  {j.job_id:<40} {j.controller} on {j.trajectory_name:<8} tuning "
                   f"{'hit ' if hit else 'miss'} {j.key[:10]}{dep}")
    if study.codesign is not None:
        from cddopt.study.codesign_schema import plan_lines

        for line in plan_lines(study):
            typer.echo(line)
    typer.echo(f"{n_hit} of {n_all} stage results cached; nothing written (dry run)")


@contextlib.contextmanager
def _run_folders_locked(study, study_file: Path, out_dir: Path, cache_dir: Path, force: bool,
                        sharded: bool) -> Iterator[None]:
    """Lock the output folder and the cache (shared) for the block, after claiming the
    output folder (another run's results refused, or kept aside with --force) and
    checking that both folders are writable."""
    with contextlib.ExitStack() as locks:
        locked_out = out_dir.is_dir()
        if locked_out:  # lock before looking at what it holds
            _lock_folder(locks, out_dir, "output folder", sharded)
        moved = _claim_output_dir(out_dir, study, force, {"the current directory": Path.cwd(),
                                                          "the study file": study_file,
                                                          "the cache": cache_dir})
        _check_writable(cache_dir, "cache folder")
        _check_writable(out_dir, "output folder")
        _check_run_targets(out_dir, sharded)
        _lock_folder(locks, cache_dir, "cache", True)
        if moved or not locked_out:
            # a new folder, or the old one went aside with its lock: lock this one, and
            # check again that no other run has written into it meanwhile
            _lock_folder(locks, out_dir, "output folder", sharded)
            _claim_output_dir(out_dir, study, force=False, keep={})
        yield


def _check_run_targets(out_dir: Path, sharded: bool) -> None:
    """Before any work: every file the run will write into ``out_dir`` (results.h5, the
    tables, or the shard file and its ``shards/`` folder) is a regular file or absent,
    and ``shards/`` a real folder (exit 3 naming the path otherwise)."""
    from cddopt.study import fsio
    from cddopt.study.results import RESULTS_FILE, SHARDS_DIR

    try:
        if sharded:
            fsio.check_folder(out_dir / SHARDS_DIR, out_dir)
            return
        names = [RESULTS_FILE, "tables.md", "tables.json"]
        names += [p.name for p in out_dir.glob("*.csv")] if out_dir.is_dir() else []
        for name in names:
            fsio.check_target(out_dir / name)
    except fsio.OutputRefused as exc:
        _fail(f"{exc}; nothing was computed", EXIT_IO)


def _lock_folder(locks, folder: Path, what: str, shared: bool) -> None:
    """Lock ``folder`` for this run (:func:`cddopt.study.fsio.folder_lock`): one run per
    output folder at a time (the shards of one run share it); runs share the cache,
    and `cache clear` waits for them.  Exit 3 naming the holder if it is busy."""
    from cddopt.study import fsio

    advice = ("wait for that run to finish, or choose another --out" if what != "cache"
              else "wait for `cddopt cache clear` to finish")
    try:
        locks.enter_context(fsio.folder_lock(folder, what, shared=shared, advice=advice))
    except fsio.FolderBusy as exc:
        _fail(str(exc), EXIT_IO)
    except OSError:
        _check_writable(folder, f"{what} folder" if what == "cache" else what)
        raise


def _run_locked(study, study_text: str, out_dir: Path, cache_dir: Path, n_jobs: int,
                backend: str, scheduler: str | None, quiet: bool, shard: str | None,
                shard_ij: tuple[int, int] | None, summary: bool = False) -> None:
    """`cddopt run` once its folders are locked and claimed."""
    from cddopt.study.cache import StageCache
    from cddopt.study.report import fit_table, render
    from cddopt.study.results import build_results_payload

    StageCache(cache_dir).sweep_temp()  # temp files of writers killed earlier
    run_ = _run_pipeline(study, cache_dir, n_jobs, backend, scheduler, quiet, shard_ij)
    payload = build_results_payload(run_, study_text)
    if shard_ij is not None:
        _finish_shard(run_, payload, out_dir, cache_dir, shard)
        return
    path, tables = _write_run_files(payload, out_dir, cache_dir)
    if study.codesign is not None:  # the direct strategy after the sequential designs
        from cddopt.study.codesign_report import run_and_report
        from cddopt.study.codesign_run import CodesignFailed

        try:
            run_and_report(study, run_.results, payload, out_dir, cache_dir, n_jobs, backend,
                           lambda s: typer.echo(s, err=True))
        except CodesignFailed as exc:
            _fail(f"co-design: {exc}", EXIT_PARTIAL)
    hits, misses = sum(run_.hits.values()), sum(run_.misses.values())
    if summary:
        typer.echo(_summary(tables))
    else:
        typer.echo(render(tables, "markdown"))
        typer.echo(render({"fit": fit_table(payload)}, "markdown"))
    typer.echo(f"{len(run_.results)} of {len(run_.plan.jobs)} designs done; stage results: "
               f"{hits} from cache, {misses} computed"
               + (f"; {len(run_.quarantined)} corrupt cache entries quarantined and recomputed"
                  if run_.quarantined else "")
               + f"; results in {path}")
    for q in run_.quarantined:
        typer.echo(f"quarantined {q['stage']} entry {q['key'][:12]}: {q['reason']} (moved to "
                   f"{q['moved_to']}); recomputed", err=True)
    _exit_status(run_, cache_dir, f"this run's results are complete in {path}, but a rerun "
                 "will recompute them", "did not succeed (see the failures table)")


def _run_pipeline(study, cache_dir: Path, n_jobs: int, backend: str, scheduler: str | None,
                  quiet: bool, shard_ij: tuple[int, int] | None):
    """Run the study's stages on the chosen backend; on Ctrl-C/SIGTERM stop the workers
    and remove the temporary files they left in the cache."""
    from cddopt.study.cache import StageCache
    from cddopt.study.pipeline import run_study

    console = _stderr_console(quiet)
    progress = False if quiet else None

    def go():
        try:
            return run_study(study, cache_dir, n_jobs=n_jobs, backend=backend,
                             progress=progress,
                             on_phase=lambda s: console.print(f"[dim]{s}[/dim]"),
                             shard=shard_ij)
        except KeyboardInterrupt:  # Ctrl-C or SIGTERM: the workers were killed mid-write
            _shutdown_workers()
            StageCache(cache_dir).remove_dead_temps()
            raise

    if backend != "dask":
        return go()
    from cddopt.study.runner import BackendError, dask_cluster

    try:
        with dask_cluster(scheduler, max(n_jobs, 1)) as client:
            console.print(f"[dim]dask: {client.scheduler.address}, "
                          f"{len(client.scheduler_info().get('workers', {}))} worker(s)"
                          "[/dim]")
            return go()
    except BackendError as exc:
        _fail(str(exc), EXIT_IO)


def _run_files(tables) -> dict[str, str]:
    """The text files of a run folder beside results.h5: tables.md, one CSV per table,
    tables.json."""
    from cddopt.study.report import render, table_files

    return {"tables.md": render(tables, "markdown"), **table_files(tables),
            "tables.json": json.dumps(finite_or_none(tables), indent=1)}


def _write_run_files(payload, out_dir: Path, cache_dir: Path):
    """Publish results.h5, tables.md, one CSV per table and tables.json into ``out_dir``
    as a whole (:func:`cddopt.study.fsio.publish_folder`: a refused or killed run leaves
    the old files or the new ones, never a mix); return the results path and the tables
    (exit 3 if they cannot be written)."""
    from cddopt.study import fsio
    from cddopt.study.report import build_tables
    from cddopt.study.results import RESULTS_FILE, results_image

    try:
        tables = build_tables(payload)  # the same tree as read_results(out_dir) returns
        fsio.publish_folder(out_dir, {RESULTS_FILE: results_image(payload),
                                      **_run_files(tables)})
    except (OSError, RuntimeError) as exc:
        _fail(f"cannot write the results into {out_dir}: {exc}; nothing there was changed; the "
              f"stage results are in the cache {cache_dir} (a rerun with another --out reuses "
              "them)", EXIT_IO)
    return out_dir / RESULTS_FILE, tables


def _summary(tables) -> str:
    """A few lines: per trajectory (or the trade-off), the designs whose verdict meets
    the limit (stable, reaches every move, force within the limit, TV2 <= 2)."""
    import math

    from cddopt.study.report import TV_LIMIT
    from cddopt.study.rows import MEETS

    def label(r) -> str:
        robust = "" if r.get("robust") is None else (
            ", robust" if r["robust"] else ", not robust")
        return (f"r = {r['radius [m]'] * 1e3:g} mm {r['controller']} (TV1 {r['TV1']:.3g}, "
                f"TV2 {r['TV2']:.3g}{robust})")

    out = []
    groups: list[tuple[str, list]] = []
    if tables.get("tradeoff"):
        groups.append(("varying-length trajectory", tables["tradeoff"]))
    for traj in dict.fromkeys(r["trajectory"] for r in tables.get("design_space", [])):
        groups.append((f"trajectory {traj}", [r for r in tables["design_space"]
                                              if r["trajectory"] == traj]))
    for what, rows in groups:
        ok = sorted((r for r in rows if r.get("TV2") is not None and math.isfinite(r["TV2"])
                     and math.isfinite(r["TV1"])), key=lambda r: (r["TV2"], r["TV1"]))
        good = [r for r in ok if r.get(MEETS)]
        if good:
            out.append(f"{what}: {len(good)} of {len(rows)} designs meet the verdict "
                       f"(TV2 <= {TV_LIMIT:g} and the rest); best {label(good[0])}")
        elif ok:
            out.append(f"{what}: no design of {len(rows)} meets the verdict (TV2 <= "
                       f"{TV_LIMIT:g} and the rest); lowest TV2 {label(ok[0])}"
                       + (f": {ok[0]['verdict']}" if ok[0].get("verdict") else ""))
        else:
            out.append(f"{what}: no stable design of {len(rows)}")
        judged = [r for r in rows if r.get("robust") is not None]
        if judged:
            out.append(f"  {sum(bool(r['robust']) for r in judged)} of {len(judged)} robust "
                       "(the drive's loop stable with M_S within the limit at every frozen "
                       "length)")
    if tables.get("failures"):
        out.append(f"{len(tables['failures'])} job(s) did not succeed (failures.csv)")
    return "\n".join(out)


def _exit_status(run_, cache_dir: Path, kept: str, failed: str) -> None:
    """Exit 3 if stage results could not be cached, 1 if jobs failed (else return)."""
    if run_.cache_errors:
        _fail(f"{len(run_.cache_errors)} stage result(s) could not be stored in the cache "
              f"{cache_dir} ({run_.cache_errors[0]}); {kept}", EXIT_IO)
    if run_.failures:
        typer.echo(f"{len(run_.failures)} job(s) {failed}", err=True)
        raise typer.Exit(EXIT_PARTIAL)


def _parse_shard(text: str) -> tuple[int, int]:
    import re

    m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", text)
    if not m or not 1 <= int(m.group(1)) <= int(m.group(2)) <= 10000:
        _fail(f"--shard must be i/N with 1 <= i <= N <= 10000 (e.g. 2/8), got {text!r}")
    return int(m.group(1)), int(m.group(2))


def _finish_shard(run_, payload, out_dir: Path, cache_dir: Path, shard: str) -> None:
    """Write the shard's results file and say what it did (no tables: see `report`)."""
    from cddopt.study.results import SHARDS_DIR, shard_file_name, write_results

    i, n = run_.shard
    try:
        path = write_results(out_dir / SHARDS_DIR, payload, shard_file_name(i, n), root=out_dir)
    except OSError as exc:
        _fail(f"cannot write the shard results into {out_dir}: {exc}; the stage results are in "
              f"the cache {cache_dir}", EXIT_IO)
    mine = run_.planned_here()
    hits, misses = sum(run_.hits.values()), sum(run_.misses.values())
    typer.echo(f"shard {shard}: {len(mine)} of {len(run_.plan.jobs)} designs of the study are in "
               f"this shard; {len(run_.results)} done; stage results: {hits} from cache, "
               f"{misses} computed; results in {path}. `cddopt report {out_dir}` merges the "
               "shards.")
    _exit_status(run_, cache_dir, "a rerun will recompute them",
                 "of this shard did not succeed")


def _latest_run() -> Path:
    files = [*DEFAULT_RESULTS_ROOT.glob("*/results.h5"),
             *DEFAULT_RESULTS_ROOT.glob("*/shards/shard-*-of-*.h5")]
    runs = sorted(files, key=lambda p: p.stat().st_mtime)
    if not runs:
        _fail("no run folder given and none found under results/ (run `cddopt run` first)")
    last = runs[-1].parent
    return last.parent if last.name == "shards" else last


def _write_figures_and_html(results, tables, html_path: Path | None,
                            figures_dir: Path | None, run_dir: Path | None = None) -> None:
    """`report --html/--figures`: render every figure once, write the files asked for.
    The page alone takes its PNGs from the run's figure cache, or renders them on 2
    workers and caches them (:func:`cddopt.study.figures.render_run_figures`)."""
    import importlib

    from cddopt.study import fsio

    try:
        fg = importlib.import_module("cddopt.study.figures")
        from cddopt.study.html import render_html
    except ImportError as exc:
        _fail(f"--html and --figures need matplotlib ({exc}); install it with "
              "pip install 'matplotlib>=3.8'")
    import sys
    import time

    t0 = time.perf_counter()
    tty = sys.stderr.isatty()

    def progress(step: str, k: int, name: str) -> None:  # one line per step, or in place
        head = "\r" if tty else ""
        tail = "\033[K" if tty else ""
        typer.echo(f"{head}{step}: {name} ({time.perf_counter() - t0:.1f} s){tail}", err=True,
                   nl=not tty)

    from cddopt.study.codesign_report import report_html

    extra = report_html(run_dir) if run_dir is not None else []
    if figures_dir is None and run_dir is not None and html_path is not None:
        rendered = fg.render_run_figures(run_dir, n_jobs=REPORT_WORKERS,
                                         progress=lambda k, _n, name: progress(
                                             f"{k} figures", k, name), results=results)
        html_path.parent.mkdir(parents=True, exist_ok=True)
        fsio.atomic_write(html_path, render_html(results, tables, rendered,
                                                 {f.name: f.png for f in rendered}, extra))
        typer.echo(str(html_path))
        return
    figs = fg.build_figures(results, progress=lambda k, _n, name: progress("figure", k, name))
    images = {}
    for k, f in enumerate(figs, 1):
        images[f.name] = fg.figure_bytes(f, "png")
        progress(f"image {k}/{len(figs)}", k, f.name)
    if tty:
        typer.echo("", err=True)
    if figures_dir is not None:
        fsio.make_folder(figures_dir)
        for f in figs:
            for fmt in fg.FORMATS:
                p = figures_dir / f"{f.name}.{fmt}"
                fsio.atomic_write(p, images[f.name] if fmt == "png" else fg.figure_bytes(f, fmt),
                                  durable=False)
                typer.echo(str(p))
    if html_path is not None:
        fsio.atomic_write(html_path, render_html(results, tables, figs, images, extra))
        typer.echo(str(html_path))


#: Workers rendering the page's figures: the 2 cores of the machine class the project
#: is measured on (a matplotlib figure renders on one core).
REPORT_WORKERS = 2


@command()
def report(
    run_dir: Annotated[Path | None, typer.Argument(help="Run folder (default: the most recent "
                                                   "under results/).", show_default=False)] = None,
    fmt: Annotated[str, typer.Option("--format", help="markdown | csv | json")] = "markdown",
    html: Annotated[bool, typer.Option("--html", help="Write one self-contained HTML page "
                                       "(summary, trade-off, tables, figures, study file, "
                                       "provenance) to RUN_DIR/report.html or --html-path."
                                       )] = False,
    html_path: Annotated[Path | None, typer.Option(
        "--html-path", help="Where to write the HTML page (implies --html).",
        show_default=False)] = None,
    figures: Annotated[Path | None, typer.Option(
        "--figures", help="Write every figure as PNG and SVG into this folder.",
        show_default=False)] = None,
) -> None:
    """Tables I–IV and the radius × controller trade-off of a finished run; with --html
    or --figures, the figures and the HTML page instead (the paths written are printed)."""
    from cddopt.study.report import build_tables, render
    from cddopt.study.results import read_results

    if fmt not in ("markdown", "csv", "json"):
        _fail(f"--format must be markdown, csv or json, got {fmt!r}")
    run_dir = run_dir or _latest_run()
    html_target = _report_targets(run_dir, html or html_path is not None, html_path, figures)
    results = read_results(run_dir)
    tables = build_tables(results)
    if html_target is not None or figures is not None:
        _write_figures_and_html(results, tables, html_target, figures, run_dir)
        _say_missing(results)
        return
    if fmt == "json":
        emit_json(finite_or_none(tables))
    else:
        typer.echo(render(tables, fmt), nl=False)
        if fmt == "markdown":
            from cddopt.study.codesign_report import report_markdown

            typer.echo(report_markdown(run_dir), nl=False)
    _say_missing(results)


def _report_targets(run_dir: Path, html: bool, html_path: Path | None,
                    figures: Path | None) -> Path | None:
    """Before any work: the HTML page's path (None without --html) is a regular file or
    absent in a writable folder, and the figures folder a real, writable folder (exit 3
    naming the path otherwise)."""
    from cddopt.study import fsio

    target = (html_path or run_dir / "report.html") if html else None
    if target is not None and target.is_dir() and not target.is_symlink():
        target = target / "report.html"
    try:
        if target is not None:
            fsio.check_target(target)  # a device, FIFO or symlink: refused
            fsio.make_folder(target.parent)
        if figures is not None:
            fsio.make_folder(figures)
    except fsio.OutputRefused as exc:
        _fail(f"{exc}; nothing was rendered", EXIT_IO)
    for folder, what in ((None if target is None else target.parent, "the HTML page's folder"),
                         (figures, "figures folder")):
        if folder is not None:
            _check_writable(folder, what)
    return target


def _say_missing(results) -> None:
    """After a merge of shards: which jobs no shard has done (exit 1 if any)."""
    missing = json.loads(results["meta"].get("missing", "[]") or "[]")
    merged = json.loads(results["meta"].get("merged_from", "[]") or "[]")
    if merged:
        typer.echo(f"merged {len(merged)} result file(s): {', '.join(merged)}", err=True)
    if not missing:
        return
    by_shard: dict[str, list[str]] = {}
    for m in missing:
        by_shard.setdefault(m["shard"] or "-", []).append(m["job"])
    for sh, ids in sorted(by_shard.items()):
        where = f"shard {sh}" if sh != "-" else "no shard"
        typer.echo(f"missing: {len(ids)} job(s) of {where} (e.g. {ids[0]}); run "
                   + (f"`cddopt run STUDY --shard {sh}`" if sh != "-" else "`cddopt run STUDY`"),
                   err=True)
    raise typer.Exit(EXIT_PARTIAL)


cache_app = typer.Typer(help="Inspect or clear the stage cache.", no_args_is_help=True)
app.add_typer(cache_app, name="cache")


@cache_app.command("info")
@handled
def cache_info(cache: Annotated[Path, typer.Option(help="Cache folder.")] = Path(
        ".cddopt-cache")) -> None:
    """Entries and bytes per stage."""
    from cddopt.study.cache import StageCache

    info = StageCache(cache).info()
    if not info:
        typer.echo(f"{cache}: empty")
    for stage, i in sorted(info.items()):
        typer.echo(f"{stage:<12} {i.entries:5d} entries {i.bytes / 1e6:9.2f} MB"
                   + (f", {i.quarantined} quarantined" if i.quarantined else "")
                   + (f", {i.temp_files} temporary" if i.temp_files else ""))


@cache_app.command("clear")
@handled
def cache_clear(cache: Annotated[Path, typer.Option(help="Cache folder.")] = Path(
        ".cddopt-cache"), stage: Annotated[str | None, typer.Option(
            help="Only this stage (fe, cb, fit, tuning).")] = None) -> None:
    """Delete cached entries (all, or one stage)."""
    from cddopt.errors import did_you_mean
    from cddopt.study.cache import StageCache
    from cddopt.study.pipeline import STAGE_VERSIONS

    if stage is not None and stage not in STAGE_VERSIONS:
        hint = did_you_mean(stage, STAGE_VERSIONS, cutoff=0.5)
        _fail(f"--stage {stage!r} is not a stage ({', '.join(STAGE_VERSIONS)})"
              + (f"; {hint}" if hint else ""))
    from cddopt.study import fsio
    from cddopt.study.errors import CacheError

    if not cache.is_dir():
        typer.echo(f"removed 0 entries from {cache} (no such folder)")
        return
    try:
        with fsio.folder_lock(cache, "cache", advice="a run is using it; clear the cache "
                              "once it has finished"):
            n = StageCache(cache).clear(stage)
    except fsio.FolderBusy as exc:
        _fail(str(exc), EXIT_IO)
    except (fsio.OutputRefused, CacheError):
        raise
    except OSError:
        # no lock file can be made (a read-only cache): no run can write there either
        n = StageCache(cache).clear(stage)
    typer.echo(f"removed {n} entries from {cache}" + (f" (stage {stage})" if stage else ""))
