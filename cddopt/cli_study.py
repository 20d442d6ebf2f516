"""`cddopt run`, `cddopt report` and `cddopt cache`: the study commands of the CLI."""

from __future__ import annotations

import datetime as _dt
import json
from pathlib import Path
from typing import Annotated

import typer

from cddopt.cli import EXIT_IO, EXIT_PARTIAL, _fail, app, command, emit_json, handled

DEFAULT_RESULTS_ROOT = Path("results")


def _stderr_console(quiet: bool):
    from rich.console import Console

    return Console(stderr=True, quiet=quiet)


def _safe_output_dir(path: Path, from_study: bool) -> Path:
    """Refuse a study-file output path that leaves the working directory."""
    if from_study:
        if path.is_absolute() or ".." in path.parts:
            _fail(f"output.directory {str(path)!r} must be a relative path inside the current "
                  "directory without '..' (use --out to write elsewhere)")
        cwd = Path.cwd().resolve()
        resolved = (cwd / path).resolve()
        if cwd != resolved and cwd not in resolved.parents:
            _fail(f"output.directory {str(path)!r} resolves to {resolved}, outside the current "
                  "directory (a symlink?); use --out to write elsewhere")
    return path


def _claim_output_dir(out: Path, study_name: str, force: bool) -> None:
    """Refuse a folder holding another study's results, unless --force (then keep it aside)."""
    from cddopt.study.results import RESULTS_FILE, read_results

    if not (out / RESULTS_FILE).is_file():
        return
    try:
        other = read_results(out)["meta"]["study_name"]
    except Exception:  # noqa: BLE001 — unreadable results count as "another run"
        other = "<unreadable>"
    if other == study_name:
        return
    if not force:
        _fail(f"{out} already holds the results of study {other!r}; choose another --out, or "
              "pass --force to keep those aside and write here", EXIT_IO)
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    aside = out.with_name(f"{out.name}.previous-{stamp}")
    out.rename(aside)
    typer.echo(f"kept the previous results aside in {aside}", err=True)


@command()
def run(
    study_file: Annotated[Path, typer.Argument(help="Study YAML file.", show_default=False)],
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
) -> None:
    """Run a study: FE → CB → fit → tuning for every radius × controller, cached."""
    from cddopt.study.pipeline import plan_study, run_study
    from cddopt.study.report import build_tables, render
    from cddopt.study.results import build_results_payload, read_results, write_results
    from cddopt.study.schema import load_study

    study = load_study(study_file)
    n_jobs = jobs if jobs is not None else study.jobs
    if n_jobs < 1:
        _fail(f"--jobs must be >= 1, got {n_jobs}")
    out_dir = out if out is not None else _safe_output_dir(study.output_directory(), True)
    cache_dir = cache if cache is not None else _safe_output_dir(Path(study.output.cache), True)

    if dry_run:
        from cddopt.study.cache import StageCache

        c = StageCache(cache_dir)
        plan = plan_study(study)
        typer.echo(f"study {study.name!r}: {len(study.radii)} radii, {len(plan.jobs)} designs; "
                   f"cache {cache_dir}; output {out_dir}")
        n_hit = n_all = 0
        for r, keys in plan.model_keys.items():
            marks = []
            for stage, key in keys.items():
                hit = c.contains(stage, key)
                n_hit += hit
                n_all += 1
                marks.append(f"{stage} {'hit' if hit else 'miss'} {key[:10]}")
            typer.echo(f"  r = {r:g} m: " + ", ".join(marks))
        for j in plan.jobs:
            hit = c.contains("tuning", j.key)
            n_hit += hit
            n_all += 1
            dep = f" (after {', '.join(j.depends)})" if j.depends else ""
            typer.echo(f"  {j.job_id:<28} {j.controller} on {j.trajectory_name:<8} tuning "
                       f"{'hit ' if hit else 'miss'} {j.key[:10]}{dep}")
        typer.echo(f"{n_hit} of {n_all} stage results cached; nothing written (dry run)")
        return

    _claim_output_dir(out_dir, study.name, force)
    console = _stderr_console(quiet)
    progress = False if quiet else None
    run_ = run_study(study, cache_dir, n_jobs=n_jobs, progress=progress,
                     on_phase=lambda s: console.print(f"[dim]{s}[/dim]"))
    payload = build_results_payload(run_, Path(study_file).read_text(encoding="utf-8"))
    path = write_results(out_dir, payload)
    tables = build_tables(read_results(out_dir))
    for fmt, name in (("markdown", "tables.md"), ("csv", "tables.csv")):
        (out_dir / name).write_text(render(tables, fmt), encoding="utf-8")
    (out_dir / "tables.json").write_text(json.dumps(_clean(tables), indent=1), encoding="utf-8")
    hits, misses = sum(run_.hits.values()), sum(run_.misses.values())
    typer.echo(render(tables, "markdown"))
    typer.echo(f"{len(run_.results)} of {len(run_.plan.jobs)} designs done; stage results: "
               f"{hits} from cache, {misses} computed"
               + (f"; {len(run_.quarantined)} corrupt cache entries quarantined and recomputed"
                  if run_.quarantined else "")
               + f"; results in {path}")
    if run_.failures:
        typer.echo(f"{len(run_.failures)} job(s) did not succeed (see the failures table)",
                   err=True)
        raise typer.Exit(EXIT_PARTIAL)


def _clean(obj):
    import math

    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_clean(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _latest_run() -> Path:
    runs = sorted(DEFAULT_RESULTS_ROOT.glob("*/results.h5"), key=lambda p: p.stat().st_mtime)
    if not runs:
        _fail("no run folder given and none found under results/ (run `cddopt run` first)")
    return runs[-1].parent


@command()
def report(
    run_dir: Annotated[Path | None, typer.Argument(help="Run folder (default: the most recent "
                                                   "under results/).", show_default=False)] = None,
    fmt: Annotated[str, typer.Option("--format", help="markdown | csv | json")] = "markdown",
) -> None:
    """Tables I–IV and the radius × controller trade-off of a finished run."""
    from cddopt.study.report import build_tables, render
    from cddopt.study.results import read_results

    if fmt not in ("markdown", "csv", "json"):
        _fail(f"--format must be markdown, csv or json, got {fmt!r}")
    run_dir = run_dir or _latest_run()
    tables = build_tables(read_results(run_dir))
    if fmt == "json":
        emit_json(_clean(tables))
    else:
        typer.echo(render(tables, fmt), nl=False)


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
    from cddopt.study.cache import StageCache

    n = StageCache(cache).clear(stage)
    typer.echo(f"removed {n} entries from {cache}" + (f" (stage {stage})" if stage else ""))

