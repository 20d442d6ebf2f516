"""``cddopt export RUN DESIGN`` — a tuned controller for a drive (:mod:`cddopt.export`).

``--format json`` (default) prints one object; ``--format csv`` writes, into ``--out``
(default ``RUN/export/<design>``), ``gains.csv`` (every coefficient, continuous and
discrete, one row each with its unit), ``schedule.csv`` (K_P, K_I, K_D on a length grid;
an LTI design's gains are the same at every length) and ``lst.csv`` (the frozen loop's
L, S, T at each length: magnitude and phase against frequency).

The JSON object: ``design``, ``units``, ``law`` (the 2-DOF PID in words, the clamp and
anti-windup), ``continuous`` (gains, ω_d, b, c, C_r(s) and C_y(s) at each length),
``discrete`` (method, T, the difference equations of each term and C_r(z), C_y(z) in
z⁻¹ at each length), ``schedule`` and ``lst``.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer

from cddopt.cli_app import EXIT_IO, _fail, command, emit_json

UNITS = {"KP": "N/m", "KI": "N/(m s)", "KD": "N s/m", "derivative_omega": "rad/s",
         "sample_period": "s", "length": "m", "frequency": "Hz", "force_limit": "N",
         "C_r, C_y": "N/m (force per metre of r or y)", "phase": "deg"}

#: Lengths of the schedule table (over the study's grid range).
SCHEDULE_POINTS = 21


def _design(run_dir: Path, design: str):
    """The run's study, the job, its LPV beam model and frame."""
    from cddopt.study.physics import frame_params
    from cddopt.study.reproduce import find_job, variant_lpv
    from cddopt.study.results import read_results, study_of_results
    from cddopt.study.schema import varied_study
    from cddopt.study.serialize import lpv_from_payload

    results = read_results(run_dir)
    try:
        j = find_job(results, design)
    except ValueError as exc:
        _fail(str(exc))
    study = study_of_results(results)
    radius = float(j["radius"])
    if j.get("variant"):
        var = next(v for v in study.design_space.variations if v.name == j["variant"])
        study = varied_study(study, var)
        lpv = variant_lpv(study, radius, Path(study.output.cache))
    else:
        lpv = lpv_from_payload(results["models"][f"r{radius:.6g}"]["lpv"])
    return study, j, lpv, frame_params(study)


def _lengths(study, j) -> list[float]:
    """The lengths of the exported loop: the design's fixed length, else the grid's
    shortest, middle and longest."""
    fl = float(j["fixed_length"])
    if fl >= 0:
        return [fl]
    g = study.model.grid
    return [g.min_length, 0.5 * (g.min_length + g.max_length), g.max_length]


def export_record(run_dir: Path, design: str, sample_period: float | None, method: str,
                  n_freq: int = 400) -> dict[str, Any]:
    """Everything ``cddopt export`` gives (module notes)."""
    from cddopt.closed_loop import ClosedLoopModel
    from cddopt.controllers import expand_gains
    from cddopt.export import (
        PidLaw,
        continuous_tf,
        default_sample_period,
        discrete_terms,
        discrete_tf,
        frozen_lst,
        gain_schedule,
    )

    study, j, lpv, frame = _design(run_dir, design)
    c = study.controller
    wd = 2 * math.pi * c.derivative_freq_hz
    T = sample_period or c.sample_period or default_sample_period(wd)
    g6 = expand_gains(np.asarray(j["result"]["gains"], float), j["controller"])
    grid = np.round(np.linspace(study.model.grid.min_length, study.model.grid.max_length,
                                SCHEDULE_POINTS), 12)
    sched = gain_schedule(g6, grid)
    freq = np.logspace(0, math.log10(0.45 / T), n_freq)  # 1 Hz to 0.9 × Nyquist
    model = ClosedLoopModel(lpv, frame)
    at: list[dict[str, Any]] = []
    for length in _lengths(study, j):
        kp, ki, kd = (float(v) for v in gain_schedule(g6, [length])[:, 0])
        law = PidLaw(kp, ki, kd, wd, c.setpoint_weights.proportional,
                     c.setpoint_weights.derivative)
        lst = frozen_lst(model.plant_to_encoder(length), law, freq)
        at.append({"length": length, "law": law, "lst": lst,
                   "continuous": {p: [v.tolist() for v in continuous_tf(law, p)] for p in "ry"},
                   "discrete": {p: [v.tolist() for v in discrete_tf(law, p, T, method)]
                                for p in "ry"},
                   "terms": discrete_terms(law, T, method)})
    return {"design": j["job_id"], "controller": j["controller"], "units": UNITS,
            "law": ("F = KP (b r - y) + KI int(r - y) dt + KD s/(1 + s/wd) (c r - y), "
                    "clamped at +-force_limit; the integrator holds while F is clamped"
                    if c.anti_windup else "(no anti-windup)"),
            "force_limit": c.force_limit, "derivative_omega": wd,
            "setpoint_weights": {"b": c.setpoint_weights.proportional,
                                 "c": c.setpoint_weights.derivative},
            "gains": {"K0": g6[0::2].tolist(), "K1": g6[1::2].tolist()},
            "discrete_method": method, "sample_period": T, "at": at,
            "schedule": {"length": grid.tolist(), "KP": sched[0].tolist(),
                         "KI": sched[1].tolist(), "KD": sched[2].tolist()},
            "frequency": freq.tolist()}


def _json_record(rec: dict[str, Any]) -> dict[str, Any]:
    """The record as JSON-able data (complex L, S, T as magnitude and phase)."""
    out = {k: v for k, v in rec.items() if k != "at"}
    out["at"] = []
    for a in rec["at"]:
        law = a["law"]
        out["at"].append({
            "length": a["length"], "KP": law.kp, "KI": law.ki, "KD": law.kd,
            "continuous": {f"C_{p}(s)": {"num": v[0], "den": v[1]}
                           for p, v in a["continuous"].items()},
            "discrete": {f"C_{p}(z)": {"num_zinv": v[0], "den_zinv": v[1]}
                         for p, v in a["discrete"].items()},
            "terms": a["terms"],
            "lst": {k: {"mag": np.abs(x).tolist(),
                        "phase_deg": np.degrees(np.unwrap(np.angle(x))).tolist()}
                    for k, x in a["lst"].items()}})
    return out


def _csv_files(rec: dict[str, Any]) -> dict[str, str]:
    """gains.csv, schedule.csv, lst.csv (module notes) as text."""
    def table(header, rows) -> str:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(header)
        w.writerows(rows)
        return buf.getvalue()

    T, m = rec["sample_period"], rec["discrete_method"]
    rows: list[list[Any]] = [["derivative_omega", "", repr(rec["derivative_omega"]), "rad/s"],
                             ["sample_period", m, repr(T), "s"],
                             ["setpoint_weight_b", "", rec["setpoint_weights"]["b"], "-"],
                             ["setpoint_weight_c", "", rec["setpoint_weights"]["c"], "-"],
                             ["force_limit", "", rec["force_limit"], "N"]]
    for a in rec["at"]:
        law, length = a["law"], a["length"]
        rows += [[f"{n}@l={length:g}", "continuous", repr(v), UNITS[n]]
                 for n, v in (("KP", law.kp), ("KI", law.ki), ("KD", law.kd))]
        for p, (num, den) in a["discrete"].items():
            rows += [[f"C_{p}(z)@l={length:g} b{i}", m, repr(x), "N/m"] for i, x in enumerate(num)]
            rows += [[f"C_{p}(z)@l={length:g} a{i}", m, repr(x), "-"] for i, x in enumerate(den)]
    s = rec["schedule"]
    lst_rows = []
    for a in rec["at"]:
        cols = {k: (np.abs(x), np.degrees(np.unwrap(np.angle(x)))) for k, x in a["lst"].items()}
        for i, f in enumerate(rec["frequency"]):
            lst_rows.append([a["length"], f] + [repr(float(cols[k][q][i])) for k in "LST"
                                                for q in (0, 1)])
    return {
        "gains.csv": table(["name", "form", "value", "unit"], rows),
        "schedule.csv": table(["length_m", "kp_N_per_m", "ki_N_per_m_s", "kd_N_s_per_m"],
                              zip(s["length"], s["KP"], s["KI"], s["KD"], strict=True)),
        "lst.csv": table(["length_m", "frequency_hz", "L_mag", "L_phase_deg", "S_mag",
                          "S_phase_deg", "T_mag", "T_phase_deg"], lst_rows)}


@command()
def export(
    run_dir: Annotated[Path, typer.Argument(help="Run folder (cddopt run's --out).",
                                            show_default=False)],
    design: Annotated[str, typer.Argument(help="Design (job) id, e.g. r0.012/lpv_opt.",
                                          show_default=False)],
    fmt: Annotated[str, typer.Option("--format", help="json (stdout) | csv (files).")
                   ] = "json",
    sample_period: Annotated[float | None, typer.Option(
        help="Drive sample period T, s; default: the study's controller.sample_period, "
             "else 1/(10 f_d) (the derivative corner a decade below the sample rate).",
        show_default=False)] = None,
    method: Annotated[str, typer.Option(help="Discretisation: tustin | zoh.")] = "tustin",
    out: Annotated[Path | None, typer.Option(
        help="Folder of the CSV files (default RUN/export/<design>).", show_default=False)
    ] = None,
) -> None:
    """Export a design's controller for a drive: gains and filter in continuous and
    discrete time (Tustin or ZOH), its K(l) table on a length grid, and the frozen
    loop's L, S, T frequency responses. SI units, stated."""
    from cddopt.export import DISCRETE_METHODS

    if fmt not in ("json", "csv"):
        _fail(f"--format must be json or csv, got {fmt!r}")
    if method not in DISCRETE_METHODS:
        _fail(f"--method must be {' or '.join(DISCRETE_METHODS)}, got {method!r}")
    if sample_period is not None and not (math.isfinite(sample_period) and
                                          0 < sample_period <= 0.1):
        _fail(f"--sample-period must be in (0, 0.1] s, got {sample_period!r}")
    rec = export_record(run_dir, design, sample_period, method)
    if fmt == "json":
        emit_json(_json_record(rec))
        return
    folder = out if out is not None else run_dir / "export" / rec["design"].replace("/", "__")
    from cddopt.study import fsio

    try:  # the one folder maker and atomic writer (never through a symlink)
        fsio.make_folder(folder)
        for name, text in _csv_files(rec).items():
            fsio.atomic_write(folder / name, text)
    except OSError as exc:
        _fail(f"cannot write the export into {folder}: {exc.strerror or exc}", EXIT_IO)
    typer.echo(f"{rec['design']}: {rec['discrete_method']} at T = {rec['sample_period']:g} s "
               f"-> {folder}/gains.csv, schedule.csv, lst.csv")
