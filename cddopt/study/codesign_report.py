"""The co-design's outputs: the ``pareto``, ``hypervolume`` and ``sequential`` tables,
their files (CSV with units in the headers, markdown) and the ``/codesign`` group of
results.h5.

Tables
------
``pareto``        one row per front design (``design`` = ``<controller>/<K>``, K from 0 in
                  the order of the first objective): radius, gains, motor force limit,
                  every objective (the worst over the plants when ``robust``), the
                  verdict's numbers on the nominal plant and its label;
``hypervolume``   per controller and generation: designs evaluated, feasible, on the
                  front, hypervolume (of the objectives over the reference point);
``sequential``    the sequential designs (catalogue × LM) evaluated as co-designs, their
                  objectives, verdict, which front designs dominate each (or none) and
                  the front design it is itself (the same objectives), if any.

results.h5
----------
``/codesign`` (attributes ``objectives`` (JSON), ``reference_point``) holds one group per
table, one dataset per column (attribute ``column``: the table's header, ``units``: the
unit in its brackets), and ``/codesign/vectors/<controller>``: the design vectors
(``x``, the rows of ``pareto`` of that controller, in order).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from cddopt.codesign import OBJECTIVES
from cddopt.study.codesign_files import FOLDER, LTI_GAIN_COLUMNS, write_codesign_group
from cddopt.study.codesign_run import CodesignRun, hypervolume, verdict_limits
from cddopt.study.rows import _LPV
from cddopt.study.schema import Study

__all__ = ["codesign_tables", "report_html", "report_markdown", "run_and_report",
           "write_codesign"]



def _gain_columns(gains: np.ndarray) -> dict[str, float]:
    g = np.asarray(gains, float)
    names = LTI_GAIN_COLUMNS if g.size == 3 else _LPV
    return {name: float(g[i]) for name, i in names}


def _verdict_columns(v: dict[str, Any], study: Study) -> dict[str, Any]:
    from cddopt.codesign import design_verdict

    verdict = design_verdict(v, verdict_limits(study))
    return {"TV1": v["tv1"], "TV2": v["tv2"],
            "end-of-move error [% of stroke]": 100 * v["end_of_move_error"],
            "peak force [N]": v["peak_force"], "rigid-body P frequency [Hz]": v["bandwidth_hz"],
            "saturated [%]": 100 * v["saturated_fraction"],
            "M_S": v.get("m_s", math.nan), "M_S at l [m]": v.get("m_s_length", math.nan),
            "meets": verdict.meets, "verdict": verdict.label}


def _objective_columns(F: np.ndarray, objectives: list[str], robust: bool) -> dict[str, float]:
    pre = "worst " if robust else ""
    return {pre + OBJECTIVES[o].column: float(f) for o, f in zip(objectives, F, strict=True)}


def _dominates(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.all(a <= b) and np.any(a < b))


def _names(designs: list[str], most: int = 5) -> str:
    """``a, b, c`` — or the first ``most`` and the count — or ``none``."""
    if not designs:
        return "none"
    more = f" … ({len(designs)} in all)" if len(designs) > most else ""
    return ", ".join(designs[:most]) + more


def codesign_tables(run: CodesignRun, study: Study) -> dict[str, list[dict[str, Any]]]:
    """The ``pareto``, ``hypervolume`` and ``sequential`` tables (module notes)."""
    robust = bool(study.codesign and study.codesign.robust)
    pareto = []
    for kind, front in run.fronts.items():
        for F, G, rec in zip(front.F, front.G, front.records, strict=True):
            nominal = rec["plants"][""]["values"]
            pareto.append({"design": f"pareto/{len(pareto)}", "controller": kind,
                           "radius [m]": rec["radius"], **_gain_columns(rec["gains"]),
                           "force limit [N]": rec["force_limit"],
                           **_objective_columns(F, run.objectives, robust),
                           **_verdict_columns(nominal, study),
                           "largest constraint [-]": float(np.max(G))})
    hv = [{"controller": kind, **{k: v for k, v in row.items() if k != "wall_s"}}
          for kind, front in run.fronts.items() for row in front.history]
    seq = []
    for d in run.sequential:
        cols = list(_objective_columns(d["F"], run.objectives, robust))
        front_F = [(r["design"], np.array([r[c] for c in cols])) for r in pareto]
        dom = [name for name, f in front_F if _dominates(f, d["F"])]
        same = [name for name, f in front_F if np.array_equal(f, d["F"])]
        seq.append({"design": d["job"], "controller": d["controller"],
                    "radius [m]": d["radius"], **_gain_columns(d["gains"]),
                    **_objective_columns(d["F"], run.objectives, robust),
                    **_verdict_columns(d["record"]["plants"][""]["values"], study),
                    "dominated by": _names(dom),
                    "on the front as": ", ".join(same)})
    return {"pareto": pareto, "hypervolume": hv, "sequential": seq}


TITLES = {
    "pareto": "Co-design front — radius, gains, objectives and verdict of every front design",
    "hypervolume": "Co-design progress — designs, feasible, front and hypervolume per "
                   "generation",
    "sequential": "Sequential designs (catalogue × LM) as co-designs — and the front designs "
                  "that dominate them",
}


def render_markdown(tables: dict[str, list[dict[str, Any]]]) -> str:
    """The co-design tables as markdown, one section each (the cells as in the report)."""
    from cddopt.study.report import format_cell

    out = []
    for name, rows in tables.items():
        if not rows:
            continue
        cols = list(dict.fromkeys(k for r in rows for k in r))
        out += [f"### {TITLES[name]}\n", "| " + " | ".join(cols) + " |",
                "|" + "|".join("---" for _ in cols) + "|"]
        out += ["| " + " | ".join(format_cell(r.get(c)) for c in cols) + " |" for r in rows]
        out.append("")
    return "\n".join(out)


def summary_lines(run: CodesignRun, tables: dict[str, list[dict[str, Any]]]) -> list[str]:
    """Hypervolume of each front and of the feasible sequential designs (same reference
    point), and the sequential designs no front design dominates."""
    lines = []
    ref = run.ref if run.ref is not None else np.ones(len(run.objectives))
    for kind, front in run.fronts.items():
        hv = front.history[-1]["hypervolume"] if front.history else 0.0
        lines.append(f"co-design {kind}: {len(front.F)} designs on the front, hypervolume "
                     f"{hv:.4g}")
    if run.sequential:
        F = np.array([d["F"] for d in run.sequential])
        ok = np.array([d["feasible"] for d in run.sequential])
        lines.append(f"sequential designs: {int(ok.sum())} of {len(ok)} meet the verdict, "
                     f"hypervolume {hypervolume(F, ok, ref):.4g}")
        on = [f"{r['design']} ({r['on the front as']})" for r in tables["sequential"]
              if r["on the front as"]]
        free = [r["design"] for r in tables["sequential"] if r["meets"]
                and r["dominated by"] == "none" and not r["on the front as"]]
        if on:
            lines.append("on the front themselves: " + ", ".join(on))
        if free:
            lines.append("not dominated by any front design: " + ", ".join(free))
    return lines


def write_codesign(out_dir: Path, run: CodesignRun, study: Study, payload: dict[str, Any]
                   ) -> dict[str, Any]:
    """Write ``codesign/<table>.csv``, ``codesign/tables.md`` and results.h5 again, from
    the run's ``payload`` plus the ``/codesign`` group (atomically); return the tables."""
    from cddopt.study import fsio
    from cddopt.study.h5codec import h5_file_image
    from cddopt.study.report import table_files
    from cddopt.study.results import RESULTS_FILE, write_layout

    tables = codesign_tables(run, study)
    folder = Path(out_dir) / FOLDER
    folder.mkdir(parents=True, exist_ok=True)
    for name, text in table_files(tables).items():
        fsio.atomic_write(folder / name, text)
    fsio.atomic_write(folder / "tables.md", render_markdown(tables) + "\n"
                      + "\n".join(summary_lines(run, tables)) + "\n")
    path = Path(out_dir) / RESULTS_FILE

    def fill(f: h5py.File) -> None:
        write_layout(f, payload)
        write_codesign_group(f, run, tables)

    fsio.atomic_write(path, h5_file_image(fill))
    return tables


def results_tree(payload: dict[str, Any]) -> dict[str, Any]:
    """The payload as :func:`cddopt.study.results.read_results` would return it (the
    parts the re-simulation reads: meta and models)."""
    return {"meta": payload["meta"], "models": payload["models"], "jobs": payload["jobs"],
            "failures": payload.get("failures", {})}


def run_and_report(study: Study, results: dict[str, Any], payload: dict[str, Any],
                   out_dir: Path, cache_dir: Path, n_jobs: int, backend: str,
                   echo) -> dict[str, Any]:
    """`cddopt run`'s co-design step: run it (progress lines through ``echo``), write its
    tables, results.h5 group and figures, print its tables and summary."""
    from cddopt.study.codesign_run import run_codesign

    run = run_codesign(study, results, out_dir, cache_dir, n_jobs, backend, echo)
    tables = write_codesign(out_dir, run, study, payload)
    from cddopt.study.codesign_figures import knee, write_figures
    from cddopt.study.codesign_show import reproduce_front_design

    chosen = None
    where = knee(run)
    if where is not None:  # the knee design's response, re-simulated as `show` does
        mine = [r["design"] for r in tables["pareto"] if r["controller"] == where[0]]
        chosen = reproduce_front_design(Path(out_dir), mine[where[1]], results_tree(payload),
                                        cache_dir)
    write_figures(Path(out_dir) / FOLDER, run, tables, chosen)
    print(render_markdown({"pareto": tables["pareto"]}))
    for line in summary_lines(run, tables):
        print(line)
    return tables


# --------------------------------------------------------------------------- `cddopt report`
def report_markdown(run_dir: Path) -> str:
    """The co-design part of ``cddopt report RUN`` (markdown): the run's ``pareto``,
    ``hypervolume`` and ``sequential`` tables from results.h5; "" without a co-design."""
    from cddopt.study.codesign_files import read_codesign

    cd = read_codesign(run_dir)
    return "" if cd is None else "\n## Co-design\n\n" + render_markdown(cd["tables"])


def report_html(run_dir: Path) -> list[str]:
    """The co-design section of ``cddopt report RUN --html``: the three tables and the
    run's co-design figures (``codesign/*.png``, the front, the hypervolume against
    generation and the knee design's response) embedded; [] without a co-design."""
    import base64
    import html

    from cddopt.study.codesign_files import read_codesign
    from cddopt.study.report import format_cell

    cd = read_codesign(run_dir)
    if cd is None:
        return []
    parts = ['<h2 id="codesign">Co-design</h2>']
    for name, rows in cd["tables"].items():
        if not rows:
            continue
        cols = list(dict.fromkeys(k for r in rows for k in r))
        head = "".join(f"<th>{html.escape(c)}</th>" for c in cols)
        body = "".join("<tr>" + "".join(f"<td>{html.escape(format_cell(r.get(c), c))}</td>"
                                        for c in cols) + "</tr>" for r in rows)
        parts.append(f'<table id="table-codesign-{name}" class="sortable"><caption>'
                     f"{html.escape(TITLES[name])}</caption><thead><tr>{head}</tr></thead>"
                     f"<tbody>{body}</tbody></table>")
    for png in sorted((Path(run_dir) / FOLDER).glob("*.png")):
        data = base64.b64encode(png.read_bytes()).decode()
        parts.append(f'<figure><img alt="{html.escape(png.stem)}" '
                     f'src="data:image/png;base64,{data}"><figcaption>'
                     f"{html.escape(png.stem)}</figcaption></figure>")
    return parts
