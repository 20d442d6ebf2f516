"""The smoke study run once per test session for the figure and HTML tests.

(A helper module with a cache rather than a conftest fixture, so that the two test
files share one run without a project-wide conftest.)
"""

from __future__ import annotations

import atexit
import functools
import pathlib
import shutil
import tempfile

from cddopt.study import figures as fg
from cddopt.study.pipeline import run_study
from cddopt.study.results import build_results_payload, read_results, write_results
from cddopt.study.schema import load_study

ROOT = pathlib.Path(__file__).resolve().parents[1]
SMOKE = ROOT / "configs" / "smoke.yaml"


@functools.cache
def smoke_run_dir() -> pathlib.Path:
    """A run folder of the smoke study (results.h5 written as `cddopt run` does)."""
    base = pathlib.Path(tempfile.mkdtemp(prefix="cddopt-smoke-report-"))
    atexit.register(shutil.rmtree, base, ignore_errors=True)
    run = run_study(load_study(SMOKE), base / "cache", n_jobs=1, progress=False)
    write_results(base / "run", build_results_payload(run, SMOKE.read_text()))
    return base / "run"


def smoke_results() -> dict:
    """``read_results`` of :func:`smoke_run_dir` (a fresh dict each call)."""
    return read_results(smoke_run_dir())


@functools.cache
def smoke_figures() -> tuple[fg.StudyFigure, ...]:
    return tuple(fg.build_figures(smoke_results()))


@functools.cache
def smoke_pngs() -> dict[str, bytes]:
    return {f.name: fg.figure_bytes(f, "png") for f in smoke_figures()}


@functools.cache
def smoke_svgs() -> dict[str, bytes]:
    return {f.name: fg.figure_bytes(f, "svg") for f in smoke_figures()}


def cached_figure_bytes(fig: fg.StudyFigure, fmt: str) -> bytes:
    """:func:`cddopt.study.figures.figure_bytes` of the cached smoke figures."""
    return (smoke_pngs() if fmt == "png" else smoke_svgs())[fig.name]


def documented_columns() -> dict[str, list[str]]:
    """The CSV columns of each table as docs/api.md "Table columns" lists them."""
    import re

    text = (ROOT / "docs" / "api.md").read_text(encoding="utf-8")
    text = text[text.index("## Table columns"):]
    return {m.group(1): re.findall(r"`([^`]+)`", m.group(2))
            for m in re.finditer(r"^- `(\w+)`: (.+)$", text, re.M)}


def check_documented_columns(tables: dict) -> list[str]:
    """Every non-empty table of ``tables`` has exactly the columns docs/api.md lists
    (asserted); returns the names of the tables checked."""
    from cddopt.study.report import csv_column

    docs = documented_columns()
    checked = []
    for name, rows in tables.items():
        if not rows:
            continue
        cols = [csv_column(c) for c in dict.fromkeys(c for r in rows for c in r)]
        assert docs.get(name) == cols, (name, cols)
        checked.append(name)
    return checked
