"""The ``/codesign`` group of results.h5: written with the run's other results, read by
``cddopt show RUN pareto/K``, ``cddopt.load_run`` and the figures.

Layout: attributes ``objectives`` and ``constraints`` (JSON lists) and
``reference_point``; one group per table (``pareto``, ``hypervolume``, ``sequential``)
with one dataset per column, named by position (``000``, ``001``, …), each with the
attributes ``column`` (the table's header) and ``units`` (the unit in its brackets);
``vectors/<controller>``: the design vectors of that controller's ``pareto`` rows, in
order.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from cddopt.codesign import CONSTRAINTS

__all__ = ["FOLDER", "LTI_GAIN_COLUMNS", "read_codesign", "write_codesign_group"]

#: The run folder's sub-folder of the co-design files, and the results.h5 group.
FOLDER = "codesign"
#: Table columns of an LTI PID's gains (the LPV ones: cddopt.study.rows._LPV).
LTI_GAIN_COLUMNS = [("KP [N/m]", 0), ("KI [N/(m s)]", 1), ("KD [N s/m]", 2)]


def _units(column: str) -> str:
    m = re.search(r"\[([^\]]*)\]\s*$", column)
    return m.group(1) if m else ""


def _write_table(group: h5py.Group, rows: list[dict[str, Any]]) -> None:
    cols = list(dict.fromkeys(k for r in rows for k in r))
    for i, c in enumerate(cols):
        vals = [r.get(c) for r in rows]
        if all(isinstance(v, (bool, np.bool_)) for v in vals):
            data = np.array(vals, bool)
        elif all(isinstance(v, (int, np.integer)) for v in vals):
            data = np.array(vals, np.int64)
        elif all(isinstance(v, (int, float, np.floating)) or v is None for v in vals) and \
                not all(isinstance(v, bool) for v in vals):
            data = np.array([np.nan if v is None else float(v) for v in vals], float)
        else:
            data = np.array([str(v) for v in vals], dtype=h5py.string_dtype())
        ds = group.create_dataset(f"{i:03d}", data=data)
        ds.attrs["column"] = c
        ds.attrs["units"] = _units(c)


def write_codesign_group(f: h5py.File, run: Any, tables: dict[str, list]) -> None:
    """The ``/codesign`` group (module notes) into an open results file."""
    g = f.create_group(FOLDER)
    g.attrs["objectives"] = json.dumps(run.objectives)
    g.attrs["constraints"] = json.dumps(list(CONSTRAINTS))
    g.attrs["reference_point"] = np.asarray(run.ref if run.ref is not None else [], float)
    for name, rows in tables.items():
        _write_table(g.create_group(name), rows)
    vec = g.create_group("vectors")
    for kind, front in run.fronts.items():
        vec.create_dataset(kind, data=np.asarray(front.X, float))


def read_codesign(run_dir: Path) -> dict[str, Any] | None:
    """The ``/codesign`` group of a run's results.h5: ``{"tables": {name: rows},
    "vectors": {controller: X}, "objectives": [...]}``; None when the run has none."""
    from cddopt.study.results import RESULTS_FILE

    path = Path(run_dir) / RESULTS_FILE
    if not path.is_file():
        return None
    with h5py.File(path, "r") as f:
        if FOLDER not in f:
            return None
        g = f[FOLDER]
        tables = {}
        for name in ("pareto", "hypervolume", "sequential"):
            if name not in g:
                continue
            cols = [(ds.attrs["column"], ds[()]) for _, ds in sorted(g[name].items())]
            n = len(cols[0][1]) if cols else 0
            tables[name] = [{c: _value(v[i]) for c, v in cols} for i in range(n)]
        return {"tables": tables, "objectives": json.loads(g.attrs["objectives"]),
                "reference_point": np.asarray(g.attrs["reference_point"], float),
                "vectors": {k: np.asarray(ds[()]) for k, ds in g["vectors"].items()}}


def _value(v: Any) -> Any:
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, np.floating):
        return float(v)
    if isinstance(v, np.integer):
        return int(v)
    return v


