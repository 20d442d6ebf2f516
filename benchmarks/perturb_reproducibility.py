"""How much the tables move when the model is perturbed at rounding level.

Run: ``.venv/bin/python benchmarks/perturb_reproducibility.py [STUDY] [--rel 1e-12]
[--params youngs_modulus,density,gripper_mass,clamp_stiffness] [--jobs N] [--keep DIR]
[--tables DIR]`` (default:
configs/smoke.yaml, all four parameters).

The study is run with the CLI (real subprocesses, empty caches, in a temporary folder):
as given, and once per parameter with that plant parameter (``plant.beam.<name>``:
Young's modulus E, density ρ, gripper mass, clamp stiffness) multiplied by ``1 + rel``.
A change of 1e-12 relative is far below anything measurable about a
beam; it is the size of a rounding difference, so how much each table number moves is
the reproducibility of a design: a result that moves by more than its last printed
digit is decided by rounding, not by the physics.

For every table (Tables I–IV, trade-off, design space, ...) the script prints, over
all its numeric cells (gains, TV1, TV2, RMS errors, ...), the largest relative change
``|b - a| / max(|a|, tiny)``, the column where it happens, and the cells whose status
changed (e.g. a design stable in one run and unstable in the other).

Bit-identical reruns of one study are a separate contract, tested in
``tests/test_repro_contract.py``; this measures sensitivity, not determinism.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
#: Relative changes below this are rounding of the change itself (float64 epsilon).
TINY = 1e-300


def _run(study: Path, cwd: Path, jobs: int) -> dict:
    cmd = [sys.executable, "-m", "cddopt", "run", str(study), "--quiet", "--jobs", str(jobs),
           "--out", "run", "--cache", "cache"]
    p = subprocess.run(cmd, cwd=cwd, env=dict(os.environ), capture_output=True, text=True,
                       check=False)
    if p.returncode not in (0, 1):
        print(p.stdout[-2000:], p.stderr[-2000:], file=sys.stderr)
        raise SystemExit(f"run of {study} failed with exit code {p.returncode}")
    return json.loads((cwd / "run" / "tables.json").read_text(encoding="utf-8"))


#: The plant parameters perturbed by default (``plant.beam.<name>``).
PARAMS = ("youngs_modulus", "density", "gripper_mass", "clamp_stiffness")


def _perturbed(text: str, rel: float, key: str = "youngs_modulus") -> str:
    """The study text with plant.beam.<key> multiplied by 1 + rel."""
    from cddopt.study.schema import BeamSection

    m = re.search(rf"^(\s*){key}:\s*([^\s#,}}]+)", text, flags=re.M)
    if m:
        e = float(m.group(2)) * (1 + rel)
        return text[:m.start(2)] + repr(e) + text[m.end(2):]
    e = getattr(BeamSection(), key) * (1 + rel)
    if re.search(r"^plant:", text, flags=re.M):
        if re.search(r"^  beam:", text, flags=re.M):
            return re.sub(r"^  beam:[ \t]*\n", f"  beam:\n    {key}: {e!r}\n", text,
                          count=1, flags=re.M)
        return re.sub(r"^plant:[ \t]*\n", f"plant:\n  beam:\n    {key}: {e!r}\n",
                      text, count=1, flags=re.M)
    return text.rstrip("\n") + f"\nplant:\n  beam:\n    {key}: {e!r}\n"


#: The tables of designs whose verdicts and TVs the summary compares.
DESIGN_TABLES = ("table1", "table2", "table3", "table4", "tradeoff", "design_space")


def _condition(verdict) -> str:
    """The condition a verdict names, without the numbers it quotes: "does not reach the
    reference (end-of-move error 4.86 % ...)" and "... (4.85 % ...)" are one verdict."""
    return re.sub(r"\s*\(.*\)\s*$", "", str(verdict))


def summary(a: dict, b: dict) -> tuple[int, dict[str, float], str]:
    """Over the design tables: rows whose verdict changed (its condition or ``meets``);
    the largest relative change of TV1 and of TV2 among tuned designs (``tuned TV1``,
    ``tuned TV2``) and among designs evaluated with given gains (``evaluated TV``: the
    interpolated LPV schedules); and where the largest TV change is ("table row column: a -> b")."""
    verdicts = 0
    worst = {"tuned TV1": 0.0, "tuned TV2": 0.0, "evaluated TV": 0.0}
    where, top = "", 0.0
    for name in DESIGN_TABLES:
        for k, (ra, rb) in enumerate(zip(a.get(name, []), b.get(name, []), strict=False)):
            if _condition(ra.get("verdict")) != _condition(rb.get("verdict")) or \
                    ra.get("meets") != rb.get("meets"):
                verdicts += 1
            evaluated = str(ra.get("status", "")).startswith("evaluated")
            for col in ("TV1", "TV2"):
                va, vb = ra.get(col), rb.get(col)
                if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in (va, vb)):
                    continue
                rel = abs(vb - va) / max(abs(va), TINY)
                key = "evaluated TV" if evaluated else f"tuned {col}"
                worst[key] = max(worst[key], rel)
                if rel > top:
                    top, where = rel, f"{name} row {k + 1} {col}: {va:.4g} -> {vb:.4g}"
    return verdicts, worst, where


def compare(a: dict, b: dict) -> list[tuple[str, float, str, str, float, int, int]]:
    """Per table: (name, max relative change of a cell, its column, "value -> value",
    max change relative to the largest value of its column, rows, rows whose status
    changed).  The second measure keeps a gain that is ~0 in both runs (e.g. KI =
    3e-8 -> 1e-10) from dominating.

    Rows are matched by position: both runs are of one study, whose tables list the
    same designs in the same order."""
    out = []
    for name, rows_a in a.items():
        rows_b = b.get(name, [])
        worst, where, values = 0.0, "", ""
        changed = abs(len(rows_a) - len(rows_b))
        scale: dict[str, float] = {}  # largest |value| of each column (nominal run)
        for ra in rows_a:
            for col, va in ra.items():
                if isinstance(va, (int, float)) and not isinstance(va, bool) and \
                        math.isfinite(va):
                    scale[col] = max(scale.get(col, 0.0), abs(va))
        worst_col = 0.0
        for ra, rb in zip(rows_a, rows_b, strict=False):
            if ra.get("status") != rb.get("status"):
                changed += 1
            for col, va in ra.items():
                vb = rb.get(col)
                if isinstance(va, bool) or not isinstance(va, (int, float)) or \
                        not isinstance(vb, (int, float)) or isinstance(vb, bool):
                    continue
                if not (math.isfinite(va) and math.isfinite(vb)):
                    continue
                rel = abs(vb - va) / max(abs(va), TINY)
                worst_col = max(worst_col, abs(vb - va) / max(scale.get(col, 0.0), TINY))
                if rel > worst:
                    worst, where, values = rel, col, f"{va:.6g} -> {vb:.6g}"
        out.append((name, worst, where, values, worst_col, len(rows_a), changed))
    return out


def _run_all(text: str, filename: str, keys, args) -> dict:
    """The tables of the study as given ("nominal") and of each perturbed study."""
    results = {}
    if args.keep is not None:
        args.keep.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        for key in keys:
            folder = Path(tmp) / key
            folder.mkdir()
            body = text if key == "nominal" else _perturbed(text, args.rel, key)
            (folder / filename).write_text(body, encoding="utf-8")
            results[key] = _run(folder / filename, folder, args.jobs)
            if args.keep is not None:  # the tables, and results.h5 for the tunings' messages
                (args.keep / f"{key}.json").write_text(json.dumps(results[key]),
                                                       encoding="utf-8")
                (args.keep / key).mkdir(exist_ok=True)
                shutil.copyfile(folder / "run" / "results.h5", args.keep / key / "results.h5")
    return results


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("study", nargs="?", default=str(ROOT / "configs" / "smoke.yaml"))
    ap.add_argument("--rel", type=float, default=1e-12,
                    help="relative perturbation of each parameter (default 1e-12)")
    ap.add_argument("--params", default=",".join(PARAMS),
                    help="plant.beam parameters to perturb, one run each")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--keep", type=Path, default=None,
                    help="folder to keep each run's tables.json and results.h5 in "
                         "(<parameter>.json, <parameter>/results.h5)")
    ap.add_argument("--tables", type=Path, default=None,
                    help="compare the tables an earlier --keep wrote there; run nothing")
    args = ap.parse_args()
    study = Path(args.study).resolve()
    text = study.read_text(encoding="utf-8")
    keys = ("nominal", *args.params.split(","))
    if args.tables is not None:  # the tables of an earlier --keep, no run
        results = {k: json.loads((args.tables / f"{k}.json").read_text(encoding="utf-8"))
                   for k in keys}
    else:
        results = _run_all(text, study.name, keys, args)
    a = results.pop("nominal")
    print(f"study {study.name}: each plant parameter x (1 + {args.rel:g}), one run each\n")
    print("| parameter | verdicts changed | max TV1 change, tuned | max TV2 change, tuned | "
          "max TV change, evaluated | largest TV change |")
    print("|---|---|---|---|---|---|")
    for key, b in results.items():
        n, w, where = summary(a, b)
        print(f"| {key} | {n} | {100 * w['tuned TV1']:.3g} % | {100 * w['tuned TV2']:.3g} % | "
              f"{100 * w['evaluated TV']:.3g} % | {where or '—'} |")
    folder = args.tables if args.tables is not None else args.keep
    if folder is not None and (folder / "nominal" / "results.h5").is_file():
        _print_starts(folder, list(results))
    for key, b in results.items():
        print(f"\n{key}: max relative change of the numbers of each table")
        _print_tables(compare(a, b))


def _kept_starts(run: Path) -> dict[str, tuple[int, int, np.ndarray]]:
    """Per tuning of a kept run: (the start LM's kept design came from, how many LM runs
    ended more than 1 % from it, the gains at both ends of the length range)."""
    from cddopt.study.results import read_results, study_of_results
    from cddopt.tuning import STARTS_DISAGREE

    results = read_results(run)
    grid = study_of_results(results).model.grid
    out = {}
    for name, job in results["jobs"].items():
        res = job.get("result") or {}
        if "start_costs" not in res or len(np.atleast_1d(res["start_costs"])) < 2:
            continue
        msg = str(res.get("message", ""))
        apart = msg.split(STARTS_DISAGREE, 1)[1].count("ended") if STARTS_DISAGREE in msg else 0
        out[name] = (int(np.argmin(res["start_costs"])), apart,
                     _end_gains(res["gains"], grid.min_length, grid.max_length))
    return out


def _end_gains(gains, l_min: float, l_max: float) -> np.ndarray:
    """The gains as the tuning compares its starts (``Parametrisation.end_gains``): an LTI
    set itself, an LPV schedule K0 + l·K1 at both ends of the length range (its K1
    coefficients alone can differ by several % where the gains differ by < 1 %)."""
    g = np.asarray(gains, float)
    if g.size == 3:
        return g
    k0, k1 = g[0::2], g[1::2]
    return np.concatenate([k0 + l_min * k1, k0 + l_max * k1])


def _print_starts(folder: Path, keys: list[str]) -> None:
    """Per perturbed run: the tunings from several starts whose kept design came from
    another start and lies more than 1 % away (a start-selection flip), and the largest
    gain change of the others (LM endpoint drift, or a switch between starts that agree)."""
    from cddopt.tuning import START_AGREEMENT_RTOL

    a = _kept_starts(folder / "nominal")
    n_apart = sum(v[1] > 0 for v in a.values())
    print(f"\nLM from several starts: {len(a)} tunings, {n_apart} with starts that end more "
          "than 1 % apart (the study says which and keeps the best by the objective)\n")
    print("| parameter | kept design from another start, > 1 % away | max gain change, others "
          "| where |")
    print("|---|---|---|---|")
    for key in keys:
        b = _kept_starts(folder / key)
        flips, drift, where = [], 0.0, "—"
        for n in (n for n in a if n in b):
            (ia, _, ga), (ib, _, gb) = a[n], b[n]
            rel = float(np.max(np.abs(gb - ga) / np.maximum(np.abs(ga), TINY)))
            if ia != ib and rel > START_AGREEMENT_RTOL:
                flips.append(f"{n} (start {ia + 1} -> {ib + 1}, {100 * rel:.3g} %)")
            elif rel > drift:
                drift, where = rel, n + (f" (start {ia + 1} -> {ib + 1})" if ia != ib else "")
        print(f"| {key} | {', '.join(flips) or 'none'} | {100 * drift:.3g} % | {where} |")

def _print_tables(rows) -> None:
    print(f"| {'table':<10} | rows | max rel. change | column {'':<16} | {'values':<27} | "
          "max change / column max | status changed |")
    print(f"|{'-' * 12}|------|-----------------|{'-' * 25}|{'-' * 29}|"
          "-------------------------|----------------|")
    for name, worst, where, values, worst_col, n, changed in rows:
        if n == 0 or name == "failures":
            continue
        print(f"| {name:<10} | {n:4d} | {worst:15.3g} | {where:<23} | {values:<27} | "
              f"{worst_col:23.3g} | {changed:14d} |")

if __name__ == "__main__":
    main()
