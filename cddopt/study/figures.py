"""Figures of a study run: the paper's Figs. 4, 6, 9, 11 and the TV1–TV2 trade-off.

What is drawn (one :class:`StudyFigure` each; ``name`` is the file stem)
-----------------------------------------------------------------------
``tradeoff``          TV1 (encoder) against TV2 (gripper) of every radius × controller
                      on the varying-length trajectory, the TV2 = 2 limit, the designs
                      meeting it filled, the others hollow.
``frf_r<r>``          |a_g/F_m| and |a_m/F_m| at the shortest, middle and longest grid
                      length: reduced (Craig–Bampton) model solid, LPV model frozen
                      there dashed (paper Fig. 4).
``frf_disp_r<r>``     |encoder/F_m| (x_m − x_c, frame/carriage included) and |x_g/F_m|,
                      same lengths and line styles (paper Fig. 6).
``loci_ag_r<r>``,     poles and zeros of a_g/F_m (a_m/F_m) against length, one panel per
``loci_am_r<r>``      branch: the tracked values at the grid lengths as points, the fitted
                      law as a line, the largest fit error on the grid written on it.
``step_r<r>``         step responses of the LTI PIDs tuned at fixed lengths: encoder and
                      gripper, reference dashed.
``sweep_r<r>``        pulse-train responses of every controller tuned (or evaluated) on the
                      varying-length trajectory, l(t) beneath (paper Fig. 11).
``gains_r<r>``        K_P, K_I, K_D against length: the interpolated and the optimised LPV
                      schedules as lines, the per-length LTI optima as points, the LTI PID
                      of the varying-length trajectory as a dotted constant.

Data sources.  Responses, gains and TVs come from ``results.h5``.  The LPV models
are the ones the designs were tuned with: ``results.h5`` ``/models/<r>/lpv`` (runs
before it was stored: the stage cache, else refitted).  The reduced models at the
three lengths are recomputed from the study (FE + CB, deterministic, ~10 ms per
length) and checked against the reduced-model frequencies stored in the results.

Every plotted data line carries a ``gid`` naming what it shows
(``"frf:r0.012:ag:reduced:0.33"``, ``"tv:r0.012/lti_sweep"``, …) so that tests can
check the plotted data against their source.  The look is fixed (matplotlib's default
style plus :data:`STYLE`, Agg canvas), and the files carry no date or software stamp:
the same results give byte-identical PNG and SVG files.
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

try:
    import matplotlib as mpl
    import matplotlib.style
    from matplotlib.lines import Line2D
except ImportError as exc:  # pragma: no cover - matplotlib is a main dependency
    raise ImportError("figures need matplotlib (pip install 'matplotlib>=3.8')") from exc

from cddopt.chain import BeamLPV
from cddopt.lpv import AffineLPV
from cddopt.metrics import loop_margins
from cddopt.model import BeamParameters
from cddopt.simulate import ClosedLoopModel
from cddopt.study.figure_kit import (
    PALETTE,
    WIDEST_DEG_TICK,
    WIDEST_LINEAR_TICK,
    WIDEST_LOG_TICK,
    WIDEST_NEG_LOG_TICK,
    WIDEST_TIME_TICK,
    RadiusModels,
    StudyFigure,
    _jobs,
    _new,
    _rkey,
    fixed_suptitle,
    freeze_layout,
    grid_margins,
    lean_log_ticks,
    refit,
    with_legend_right,
    wrap_suptitle,
)
from cddopt.study.physics import fit_radius, frame_params, reduced_at
from cddopt.study.report import TV_LIMIT
from cddopt.study.rows import MEETS, MEETS_TEXT, SETTLE_COLUMNS
from cddopt.study.schema import Study
from cddopt.study.serialize import lpv_from_payload

__all__ = ["FORMATS", "STYLE", "RadiusModels", "StudyFigure", "build_figures",
           "figure_bytes", "frf_frequencies", "load_models", "save_figures"]

#: Formats written by :func:`save_figures`.
FORMATS: tuple[str, ...] = ("png", "svg")

#: The one visual encoding of a design on every page and figure: colour = beam radius
#: (:func:`radius_colors`), marker = controller (:data:`CONTROLLER_MARKER`), fill = the
#: verdict (filled: meets, hollow: does not; :data:`cddopt.study.rows.MEETS`).
CONTROLLER_MARKER = {"LTI PID": "o", "LTI PID (fixed length)": "o",
                     "interpolated LPV PID": "s", "optimised LPV PID": "^"}

#: The encoding in words, for captions.
ENCODING_TEXT = ("Colour: beam radius (dark thin, light thick); marker: controller (● LTI, "
                 "■ interpolated LPV, ▲ optimised LPV); filled: the design meets its verdict, "
                 "hollow: it does not.")


def radius_colors(radii: Sequence[float]) -> dict[float, str]:
    """One colour per radius, distinct for every radius: evenly spaced on viridis from
    its dark end to 85 % (the last 15 % are yellows too faint on white), thin beams
    dark and thick ones light, so the order of the radii reads off the colour."""
    rs = sorted(set(float(r) for r in radii))
    cmap = mpl.colormaps["viridis"]
    pos = [0.0] if len(rs) == 1 else list(np.linspace(0.0, 0.85, len(rs)))
    return {r: mpl.colors.to_hex(cmap(p)) for r, p in zip(rs, pos, strict=True)}


def design_marker(row: dict[str, Any], radii: Sequence[float]) -> dict[str, Any]:
    """``ax.plot`` keywords of a design row (``radius [m]``, ``controller``, ``meets``)
    in the one encoding (:data:`CONTROLLER_MARKER`)."""
    c = radius_colors(radii)[float(row["radius [m]"])]
    return {"marker": CONTROLLER_MARKER[row["controller"]], "color": c, "mec": c,
            "mfc": c if row.get(MEETS) else "white"}


def encoding_legend(radii: Sequence[float], beam: BeamParameters | None,
                    controllers: Sequence[str]) -> list[Line2D]:
    """Legend handles of the encoding: one per radius (with its beam mass), one per
    controller, filled/hollow."""
    colors = radius_colors(radii)
    out = [Line2D([], [], marker="o", ls="none", ms=8, color=colors[r],
                  label=f"r = {r * 1e3:g} mm" + (f" ({beam.beam_mass(r):.2f} kg beam)"
                                                  if beam is not None else ""))
           for r in sorted(colors)]
    out += [Line2D([], [], marker=CONTROLLER_MARKER[k], ls="none", ms=8, color="0.3",
                   label=k) for k in controllers]
    out += [Line2D([], [], marker="o", ls="none", ms=8, color="0.3", label="filled: meets"),
            Line2D([], [], marker="o", ls="none", ms=8, mec="0.3", mfc="white",
                   label="hollow: does not meet")]
    return out


#: Resolution of the PNGs (the page shows them at their pixel size or smaller).
PNG_DPI = 110

#: rcParams on top of matplotlib's default style; nothing else is read from the user's setup.
STYLE: dict[str, Any] = {
    "font.family": "DejaVu Sans",
    "font.size": 9.0,
    "axes.titlesize": 9.5,
    "axes.labelsize": 9.0,
    "legend.fontsize": 8.0,
    "xtick.labelsize": 8.0,
    "ytick.labelsize": 8.0,
    "figure.titlesize": 11.0,
    "axes.grid": True,
    "grid.alpha": 0.35,
    "grid.linewidth": 0.5,
    "lines.linewidth": 1.3,
    "axes.prop_cycle": mpl.cycler(color=list(PALETTE)),
    "savefig.dpi": PNG_DPI,
    "figure.dpi": PNG_DPI,  # the layout is computed at the PNG's dpi (freeze_layout)
    "savefig.facecolor": "white",
    "svg.fonttype": "path",
    "svg.hashsalt": "cddopt",
    "path.simplify": True,
}

#: Metadata that replaces matplotlib's (no date, no software stamp).
_METADATA = {"svg": {"Date": None, "Creator": None}}

_ROLE_LABEL = {"lti_fixed": "LTI PID (fixed length)", "lti_sweep": "LTI PID",
               "lpv_interp": "interpolated LPV PID", "lpv_opt": "optimised LPV PID"}
_ROLE_MARKER = {"lti_sweep": "o", "lpv_interp": "s", "lpv_opt": "^"}
_SWEEP_ROLES = ("lti_sweep", "lpv_interp", "lpv_opt")
_SISO_LABEL = {"ag": "a_g/F_m (gripper)", "am": "a_m/F_m (motor)"}


@contextmanager
def _style() -> Iterator[None]:
    with mpl.style.context("default"), mpl.rc_context(STYLE):
        yield


# =========================================================================== models
def study_of(results: dict[str, Any]) -> Study:
    from cddopt.study.results import study_of_results

    return study_of_results(results)


def three_lengths(grid: np.ndarray) -> tuple[float, float, float]:
    """Shortest, middle and longest grid length (the middle one is a grid length too)."""
    g = np.sort(np.asarray(grid, float))
    return float(g[0]), float(g[len(g) // 2]), float(g[-1])


def load_models(results: dict[str, Any], cache: Path | None = None,
                reduced_for: Sequence[float] | None = None) -> dict[float, RadiusModels]:
    """LPV and reduced models of every radius of a run (module notes for the sources).

    ``reduced_for``: the radii whose reduced models are recomputed (default all; the
    others get an empty ``reduced``, enough for the pole–zero map).

    Raises
    ------
    ValueError
        The recomputed reduced models disagree with the frequencies stored in the run
        (the run was made by another version of the model code).
    """
    study = study_of(results)
    out: dict[float, RadiusModels] = {}
    for entry in results["models"].values():
        r = float(entry["radius"])
        grid = np.asarray(entry["grid"], float)
        lengths = three_lengths(grid)
        wanted = reduced_for is None or any(math.isclose(r, x) for x in reduced_for)
        red = tuple(reduced_at(study, r, lengths)) if wanted else ()
        idx = [int(np.argmin(np.abs(grid - l))) for l in lengths]
        stored = np.asarray(entry["reduced_hz"])[idx]
        got = np.array([m.freq_hz for m in red]) if red else stored
        if not np.allclose(got, stored, rtol=1e-6, atol=1e-9):
            raise ValueError(f"r = {r:g} m: the reduced models recomputed for the figures "
                             f"({got[:, 1:].round(3).tolist()} Hz) differ from those of the run "
                             f"({stored[:, 1:].round(3).tolist()} Hz); re-run the study")
        if "lpv" in entry:
            lpv, source = lpv_from_payload(entry["lpv"]), "results"
        else:
            lpv, source = None, "refitted"
            if cache is not None:
                from cddopt.study.cache import StageCache

                fit = StageCache(Path(cache)).get("fit", entry["keys"]["fit"])
                if fit is not None:
                    lpv, source = lpv_from_payload(fit["lpv"]), "cache"
            if lpv is None:  # FE → CB → fit of the study's grid, as the run did
                lpv = fit_radius(study, r)
        out[r] = RadiusModels(r, lpv, lengths, red, source)
    return out


# =========================================================================== FRFs
def frf_frequencies(models: RadiusModels, n: int = 600) -> np.ndarray:
    """Log-spaced frequencies (Hz) from 1 Hz to the decade above 1.3× the highest mode."""
    top = max(float(np.max(m.freq_hz)) for m in models.reduced)
    hi = max(1000.0, 10 ** math.ceil(math.log10(1.3 * top)))
    return np.geomspace(1.0, hi, n)


def ss_frf(A, B, C, D, freq_hz: np.ndarray) -> np.ndarray:
    """``C (sI − A)⁻¹ B + D`` at ``s = 2πj f`` of a SISO state-space model."""
    A = np.asarray(A, float)
    n = A.shape[0]
    s = 2j * math.pi * np.asarray(freq_hz, float)
    M = s[:, None, None] * np.eye(n)[None] - A[None]
    rhs = np.broadcast_to(np.asarray(B, float).reshape(1, n, 1), (s.size, n, 1))
    x = np.linalg.solve(M, rhs)[:, :, 0]
    return x @ np.asarray(C, float).reshape(n) + float(np.asarray(D).ravel()[0])


def displacement_frfs(models: RadiusModels, frame, freq_hz: np.ndarray
                      ) -> dict[tuple[str, str, float], np.ndarray]:
    """encoder/F_m (frame/carriage included) and x_g/F_m, reduced and LPV, m/N.

    ``x_g`` does not depend on the frame: F_m drives the motor directly, and only its
    reaction goes into the carriage.
    """
    out = {}
    s2 = (2j * math.pi * freq_hz) ** 2
    lpv_loop = ClosedLoopModel(models.lpv, frame)
    for l, cb in zip(models.lengths, models.reduced, strict=True):
        out[("enc", "reduced", l)] = ss_frf(*ClosedLoopModel(cb, frame).plant_to_encoder(l),
                                            freq_hz)
        out[("enc", "lpv", l)] = ss_frf(*lpv_loop.plant_to_encoder(l), freq_hz)
        out[("xg", "reduced", l)] = cb.frf("xg", freq_hz)
        out[("xg", "lpv", l)] = models.lpv.ag.frf(l, freq_hz) / s2
    return out


def _length_colors(n: int) -> list[str]:
    return [PALETTE[i] for i in (0, 2, 1)][:n]


def _frf_legend(ax, lengths, loc: str) -> None:
    """Colour = length, solid = reduced model, dashed = LPV model frozen."""
    handles = [Line2D([], [], color=c, lw=1.5, label=f"l = {l:.3g} m")
               for l, c in zip(lengths, _length_colors(len(lengths)), strict=True)]
    handles += [Line2D([], [], color="0.3", lw=1.5, label="reduced model (CB)"),
                Line2D([], [], color="0.3", lw=1.2, ls="--", label="LPV model frozen at l")]
    ax.legend(handles=handles, ncols=2, loc=loc)


def _frf_figure(m: RadiusModels, results) -> StudyFigure:
    f = frf_frequencies(m)
    title = f"Beam r = {m.radius * 1e3:g} mm: acceleration FRFs at three lengths"
    margins = grid_margins(yticks=(WIDEST_LOG_TICK, WIDEST_DEG_TICK), title_lines=3)
    fig, axes = _new(12.0, 6.8, 2, 2, margins, sharex=True)
    q = results["models"][_rkey(m.radius)]["quality"]
    for k, out in enumerate(("ag", "am")):
        ax, axp = axes[0, k], axes[1, k]
        lpv: AffineLPV = getattr(m.lpv, out)
        for l, cb, c in zip(m.lengths, m.reduced, _length_colors(3), strict=True):
            for model, h, ls, lw in (("reduced", cb.frf(out, f), "-", 1.5),
                                     ("lpv", lpv.frf(l, f), "--", 1.2)):
                ax.loglog(f, np.abs(h), color=c, lw=lw, ls=ls,
                          gid=f"frf:{_rkey(m.radius)}:{out}:{model}:{l:.6g}")
                axp.semilogx(f, np.degrees(np.unwrap(np.angle(h))), color=c, lw=lw, ls=ls,
                             gid=f"frfphase:{_rkey(m.radius)}:{out}:{model}:{l:.6g}")
        axp.set_ylabel(f"phase of {out[0]}_{out[1]}/F_m [deg]")
        axp.set_xlabel("frequency [Hz]")
        qq = q[out]
        ax.set_title(f"{_SISO_LABEL[out]}\nLPV vs reduced, largest |error| over 1 Hz–1 kHz:"
                     f"\n{qq['grid_frf_db_err']:.1f} dB on the grid, "
                     f"{qq['offgrid_frf_db_err']:.1f} dB between grid lengths", loc="left",
                     fontsize=8.5)
        ax.set_ylabel(f"|{out[0]}_{out[1]}/F_m| [(m/s²)/N]")
    _frf_legend(axes[0, 0], m.lengths, "lower left")
    axes[-1, 0].set_xlim(f[0], f[-1])
    name = f"frf_{_rkey(m.radius)}"
    fixed_suptitle(fig, title)
    return StudyFigure(name, "models", f"Acceleration FRFs (Bode), r = {m.radius * 1e3:g} mm",
                       "Gripper and motor acceleration per newton of motor force at the "
                       "shortest, middle and longest grid length, magnitude above and phase "
                       "below: the Craig–Bampton reduced model (solid) and the fitted LPV "
                       "model frozen at that length (dashed). Paper Fig. 4.", fig)


def _frf_disp_figure(m: RadiusModels, frame) -> StudyFigure:
    f = frf_frequencies(m)
    data = displacement_frfs(m, frame, f)
    margins = grid_margins(yticks=(WIDEST_LOG_TICK,), titled_rows="every")
    fig, axes = _new(8.0, 6.0, 2, 1, margins, sharex=True)
    titles = {"enc": "encoder x_m − x_c per motor force (frame and carriage included)",
              "xg": "gripper position x_g per motor force"}
    for ax, out in zip(axes[:, 0], ("enc", "xg"), strict=True):
        for l, c in zip(m.lengths, _length_colors(3), strict=True):
            for model, ls, lw in (("reduced", "-", 1.5), ("lpv", "--", 1.2)):
                ax.loglog(f, np.abs(data[(out, model, l)]), color=c, ls=ls, lw=lw,
                          gid=f"frfdisp:{_rkey(m.radius)}:{out}:{model}:{l:.6g}")
        ax.set_title(titles[out], loc="left")
        ax.set_ylabel("|encoder/F_m| [m/N]" if out == "enc" else "|x_g/F_m| [m/N]")
    _frf_legend(axes[0, 0], m.lengths, "lower left")
    axes[-1, 0].set_xlabel("frequency [Hz]")
    axes[-1, 0].set_xlim(f[0], f[-1])
    fixed_suptitle(fig, f"Beam r = {m.radius * 1e3:g} mm: displacement FRFs with the "
                   "frame/carriage")
    return StudyFigure(f"frf_disp_{_rkey(m.radius)}", "models",
                       f"Displacement FRFs, r = {m.radius * 1e3:g} mm",
                       "What the controller sees (encoder) and what the process sees "
                       "(gripper), per newton of motor force, with the frame/carriage "
                       "subsystem in the loop; reduced model solid, LPV frozen dashed. "
                       "Paper Fig. 6.", fig)


# =========================================================================== loci
def _branches(lpv: AffineLPV):
    """(label, kind, tracked values at the grid, law, ζ tracked, ζ law) per branch."""
    out = []
    for what, tracked, omega, zeta, real in (
            ("pole", lpv.tracked_poles, lpv.pole_omega, lpv.pole_zeta, lpv.pole_real),
            ("zero", lpv.tracked_zeros, lpv.zero_omega, lpv.zero_zeta, lpv.zero_real)):
        for k, (w, z) in enumerate(zip(omega, zeta, strict=True)):
            roots = tracked.complex_roots[:, k]
            out.append((f"{what} pair {k + 1}", f"{what}c{k + 1}", np.abs(roots), w,
                        -roots.real / np.abs(roots), z))
        for k, q in enumerate(real):
            out.append((f"real {what} {k + 1}", f"{what}r{k + 1}", tracked.real_roots[:, k], q,
                        None, None))
    return out


def _rel_err(law: np.ndarray, data: np.ndarray) -> float:
    scale = np.maximum(np.abs(data), 1e-300)
    return float(np.max(np.abs(law - data) / scale))


def _loci_figure(m: RadiusModels, out: str, results) -> StudyFigure:
    lpv: AffineLPV = getattr(m.lpv, out)
    br = _branches(lpv)
    ncols = 3
    nrows = max(1, math.ceil(len(br) / ncols))
    q = results["models"][_rkey(m.radius)]["quality"][out]
    title = wrap_suptitle(
        f"Beam r = {m.radius * 1e3:g} mm, {_SISO_LABEL[out]}: poles and zeros against "
        f"length\nlargest natural-frequency error of the LPV model "
        f"{100 * q['grid_freq_rel_err']:.2g} % at the grid lengths, "
        f"{100 * q['offgrid_freq_rel_err']:.2g} % between them", 8.4)
    margins = grid_margins(yticks=(WIDEST_LINEAR_TICK,), xtick=WIDEST_TIME_TICK,
                           titled_rows="every", suptitle_lines=title.count("\n") + 1,
                           legend_rows=1, shared_x=False)
    fig, axes = _new(8.4, 2.5 * nrows + 0.9, nrows, ncols, margins, sharex=True)
    grid = np.asarray(lpv.grid)
    lf = np.linspace(grid[0], grid[-1], 200)
    fl, fg = lpv.basis.f(lf), lpv.basis.f(grid)
    rk = _rkey(m.radius)
    for i, (label, tag, values, law, zt, zlaw) in enumerate(br):
        ax = axes.flat[i]
        ax.plot(grid, values / (2 * math.pi), "o", color=PALETTE[0], ms=4,
                label="tracked (reduced model)", gid=f"locus:{rk}:{out}:{tag}:tracked")
        ax.plot(lf, law(fl) / (2 * math.pi), "-", color=PALETTE[1],
                label=f"fitted law ({lpv.basis.label}, degree {lpv.basis.degree})",
                gid=f"locus:{rk}:{out}:{tag}:law")
        err = _rel_err(law(fg), values)
        text = f"fit error {100 * err:.2g} %"
        if zt is not None:
            zerr = float(np.max(np.abs(zlaw(fg) - zt)))
            ztext = "0" if zerr < 1e-9 else f"{zerr:.2g}"
            text = f"fit error: ω_n {100 * err:.2g} %,\nζ ±{ztext}"  # (a 2 in panel)
            ax.set_ylabel("ω_n/2π [Hz]")
        else:
            ax.set_ylabel("root/2π [Hz]")
        ax.set_title(label, loc="left")
        ax.text(0.98, 0.95, text, transform=ax.transAxes, ha="right", va="top", fontsize=8,
                bbox={"boxstyle": "round", "fc": "white", "ec": "0.7"})
    for ax in axes.flat[len(br):]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("free length l [m]")
    for i in range(len(br)):
        axes.flat[i].xaxis.set_tick_params(labelbottom=True)
        axes.flat[i].set_xlabel("free length l [m]")
    fixed_suptitle(fig, title)
    h, lab = axes.flat[0].get_legend_handles_labels()
    fig.legend(h, lab, loc="outside lower center", ncols=2)
    return StudyFigure(f"loci_{out}_{rk}", "models",
                       f"Pole/zero loci of {_SISO_LABEL[out]}, r = {m.radius * 1e3:g} mm",
                       "Each panel is one branch: natural frequency (complex pairs) or value "
                       "(real roots), in Hz, at the grid lengths as tracked from the reduced "
                       "models (points) and as given by the fitted law the LPV model uses "
                       "(line). The box gives the largest relative error of the law on the "
                       "grid (for ζ the largest absolute error). Paper Fig. 9.", fig)


# =========================================================================== responses
def _status_text(res) -> str:
    """Empty for a converged stable design, else what went wrong, in parentheses."""
    if not res["stable"]:
        return " (unstable)"
    return "" if res["success"] else " (not converged)"


def _tv_text(res) -> str:
    def f(x):
        return f"{float(x):.3g}" if math.isfinite(float(x)) else "—"
    return f"TV1 {f(res['tv1'])}, TV2 {f(res['tv2'])}"


def _study_limits(results) -> tuple[float | None, float]:
    """The force limit F_max (N, ``None``: none) and the verdict's reach tolerance
    (fraction of the stroke) of the run's study."""
    study = json.loads(results["meta"]["study_json"])
    tol = float((study.get("verdict") or {}).get("reach_tolerance", 0.02))
    return study.get("controller", {}).get("force_limit"), tol


def _stroke(rsp) -> float:
    """The stroke of a response: the largest |r| (m)."""
    return float(np.max(np.abs(rsp["r"]))) if np.size(rsp["r"]) else 0.0


def _plot_band(ax, rsp, tol: float, gid: str) -> None:
    """The verdict's reach band r ± tol·stroke around the reference (docs/model.md §6)."""
    a = tol * _stroke(rsp)
    ax.fill_between(rsp["t"], rsp["r"] - a, rsp["r"] + a, color="0.55", alpha=0.22, lw=0,
                    step="post", label=f"reach band r ± {tol * 100:g} % of the stroke",
                    gid=gid, zorder=1)


def _plot_response(ax, job, tol: float | None = None):
    rsp, jid = job["response"], job["job_id"]
    if tol is not None:
        _plot_band(ax, rsp, tol, f"band:{jid}")
    # the encoder on top of the gripper (which rings more and would hide it)
    ax.plot(rsp["t"], rsp["encoder"], color=PALETTE[0], label="encoder x_m − x_c", zorder=3,
            gid=f"resp:{jid}:encoder")
    ax.plot(rsp["t"], rsp["x_g"], color=PALETTE[1], lw=1.0, label="gripper x_g", zorder=2,
            gid=f"resp:{jid}:x_g")
    ax.plot(rsp["t"], rsp["r"], color="black", ls="--", lw=1.0, label="reference r", zorder=4,
            gid=f"resp:{jid}:r")
    ax.set_ylabel("position [m]")


def _plot_force_limit(ax, fmax: float | None) -> None:
    """±F_max, the motor's force limit, as dashed lines (nothing without a limit)."""
    if fmax is None:
        return
    for sign in (1, -1):
        ax.axhline(sign * float(fmax), color="0.25", lw=0.9, ls="--",
                   label=f"±F_max = {float(fmax):g} N" if sign > 0 else None,
                   gid=f"limit:force:{'+' if sign > 0 else '-'}")


def _plot_force(ax, job, fmax: float | None = None) -> None:
    rsp, jid = job["response"], job["job_id"]
    ax.plot(rsp["t"], rsp["F_m"], color=PALETTE[3], lw=1.0, label="motor force F_m",
            gid=f"resp:{jid}:F_m")
    _plot_force_limit(ax, fmax)
    ax.set_ylabel("F_m [N]")
    ax.ticklabel_format(axis="y", style="sci", scilimits=(-3, 4))


def _response_margins(title: str):
    """The fixed margins of the step and sweep figures: linear axes sharing y by row,
    two-line titles, a figure legend of at most two rows (reference, band, encoder,
    gripper; force, ±F_max; l(t): 7 entries in 4 columns, 6 in 3)."""
    return grid_margins(yticks=(WIDEST_LINEAR_TICK,), xtick=WIDEST_TIME_TICK,
                        title_lines=2, suptitle_lines=title.count("\n") + 1,
                        legend_rows=2, ylabels="labels")


def _step_figure(results, r: float) -> StudyFigure | None:
    jobs = _jobs(results, "lti_fixed", r)
    if not jobs:
        return None
    fmax, tol = _study_limits(results)
    w = 3.0 * len(jobs) + 1.0
    title = wrap_suptitle(f"Beam r = {r * 1e3:g} mm: LTI PID tuned on the step at fixed "
                          "lengths", w)
    fig, axes = _new(w, 5.4, 2, len(jobs), _response_margins(title), sharex=True,
                     sharey="row", gridspec_kw={"height_ratios": [3, 1.3]})
    for k, j in enumerate(jobs):
        ax = axes[0, k]
        _plot_response(ax, j, tol)
        ax.set_title(f"l = {j['fixed_length']:.3g} m{_status_text(j['result'])}\n"
                     f"{_tv_text(j['result'])}", loc="left")
        _plot_force(axes[1, k], j, fmax)
        axes[1, k].set_xlabel("time [s]")
    h, lab = axes[0, 0].get_legend_handles_labels()
    h2, lab2 = axes[1, 0].get_legend_handles_labels()
    fig.legend(h + h2, lab + lab2, loc="outside lower center", ncols=3)
    stroke = _stroke(jobs[0]["response"])
    fixed_suptitle(fig, title)
    return StudyFigure(f"step_{_rkey(r)}", "responses",
                       f"Step responses at fixed lengths, r = {r * 1e3:g} mm",
                       f"Responses to a {stroke:g} m step of the LTI PIDs tuned at each "
                       "fixed length (Table I): encoder and gripper, reference dashed, the "
                       "grey band the verdict's reach tolerance around it; the motor force "
                       "F_m beneath with the force limit ±F_max dashed.", fig)


def _sweep_figure(results, r: float) -> StudyFigure | None:
    jobs = [j for role in _SWEEP_ROLES for j in _jobs(results, role, r)]
    if not jobs:
        return None
    fmax, tol = _study_limits(results)
    w = 3.2 * len(jobs) + 1.0
    title = wrap_suptitle(f"Beam r = {r * 1e3:g} mm: pulse train while the length varies", w)
    fig, axes = _new(w, 6.4, 3, len(jobs), _response_margins(title), sharex=True,
                     sharey="row", gridspec_kw={"height_ratios": [3, 1.2, 1]})
    for k, j in enumerate(jobs):
        ax, axl = axes[0, k], axes[2, k]
        _plot_force(axes[1, k], j, fmax)
        _plot_response(ax, j, tol)
        ax.set_title(f"{_ROLE_LABEL[j['role']]}{_status_text(j['result'])}\n"
                     f"{_tv_text(j['result'])}", loc="left")
        rsp = j["response"]
        axl.plot(rsp["t"], rsp["l"], color=PALETTE[2], label="free length l(t)",
                 gid=f"resp:{j['job_id']}:l")
        axl.set_xlabel("time [s]")
        axl.set_ylabel("l [m]")
    h, lab = axes[0, 0].get_legend_handles_labels()
    h1, lab1 = axes[1, 0].get_legend_handles_labels()
    h2, lab2 = axes[2, 0].get_legend_handles_labels()
    fig.legend(h + h1 + h2, lab + lab1 + lab2, loc="outside lower center", ncols=4)
    fixed_suptitle(fig, title)
    return StudyFigure(f"sweep_{_rkey(r)}", "responses",
                       f"Pulse-train responses with varying length, r = {r * 1e3:g} mm",
                       "Every controller tuned (or, for the interpolated schedule, evaluated) "
                       "on the varying-length trajectory: encoder and gripper, reference "
                       "dashed, the grey band the verdict's reach tolerance around it; the "
                       "motor force F_m (±F_max dashed) and the free length l(t) beneath. "
                       "Paper Fig. 11.", fig)


# =========================================================================== placement
def best_placement_row(rows: Sequence[dict[str, Any]]) -> dict[str, Any] | None:
    """The best design of a placement cycle, from the trade-off rows: among the designs
    that meet the verdict and settle every move, the shortest worst settle time, ties
    (equal to 0.1 ms, the resolution a placement cycle is budgeted in) by the RMS gripper
    error; None when no design qualifies."""
    worst, rms = SETTLE_COLUMNS[0], "RMS gripper error [m]"
    ok = [r for r in rows if r.get(MEETS) and r.get(worst) is not None
          and math.isfinite(float(r[worst])) and r.get(rms) is not None]
    return min(ok, key=lambda r: (round(float(r[worst]) * 1e4), float(r[rms])),
               default=None)


def _plot_settle_error(ax, rsp, jid: str, band: float) -> tuple[float, float]:
    """The gripper error r − x_g in um against ±band, a dotted line where each move has
    settled (:func:`cddopt.metrics.move_settle_times`); returns the peak |error| and the
    axis limit, um."""
    from cddopt.metrics import move_settle_times

    err_um = (rsp["r"] - rsp["x_g"]) * 1e6
    ax.plot(rsp["t"], err_um, color=PALETTE[1], lw=0.9, label="r − x_g",
            gid=f"place:{jid}:error_um")
    for sign in (1, -1):
        ax.axhline(sign * band * 1e6, color=PALETTE[2], lw=1.0, ls="--",
                   label=f"±settle band {band * 1e6:g} µm" if sign > 0 else None,
                   gid=f"limit:band:{'+' if sign > 0 else '-'}")
    moves = move_settle_times(rsp["t"], rsp["r"], rsp["x_g"], band)
    for k, (t0, ts) in enumerate(zip(moves.start, moves.settle_time, strict=True)):
        if math.isfinite(ts):
            ax.axvline(t0 + ts, color="0.4", lw=0.8, ls=":", gid=f"settled:{k}",
                       label="settled (stays in the band)" if k == 0 else None)
    peak = float(np.max(np.abs(err_um))) if err_um.size else 0.0
    # at most 10 bands, so that the band stays readable; the moves' peak is in the caption
    clip = min(10.0 * band * 1e6, max(2.0 * band * 1e6, 1.1 * peak))
    ax.set_ylim(-clip, clip)
    ax.set_ylabel("error [µm]")
    return peak, clip


def _placement_figure(results) -> StudyFigure | None:
    """The best design of a point-to-point study (:func:`best_placement_row`): the
    profile with the motor and gripper positions, the gripper error in um against the
    settle band, the motor force against +-F_max and l(t)."""
    from cddopt.study.report import _CONTROLLERS, _PaperJobs, _tradeoff

    study = json.loads(results["meta"]["study_json"])
    best = best_placement_row(_tradeoff(_PaperJobs(results)))
    if best is None:
        return None
    role = {label: role for role, label in _CONTROLLERS}[best["controller"]]
    jobs = _jobs(results, role, best["radius [m]"])
    if not jobs or study["trajectories"][jobs[0]["trajectory"]]["reference"]["kind"] \
            != "point_to_point":
        return None
    job, band = jobs[0], float(study["verdict"]["settle_band"])
    rsp, jid = job["response"], job["job_id"]
    fmax, _tol = _study_limits(results)
    name = f"r = {best['radius [m]'] * 1e3:g} mm, {best['controller']}"
    title = wrap_suptitle(f"Best placement design: {name} — settle worst "
                          f"{best[SETTLE_COLUMNS[0]]:.4g} s, mean "
                          f"{best[SETTLE_COLUMNS[1]]:.4g} s", 10.0)
    # linear axes (a line above each for an offset text), legends beside three of them:
    # their room is added once their labels are known (refit)
    margins = grid_margins(yticks=(WIDEST_LINEAR_TICK,), xtick=WIDEST_TIME_TICK,
                           suptitle_lines=title.count("\n") + 1)
    fig, axes = _new(10.0, 8.4, 4, 1, margins, sharex=True,
                     gridspec_kw={"height_ratios": [2.2, 2.0, 1.4, 0.9]})
    a, b, c, d = axes[:, 0]
    a.plot(rsp["t"], rsp["r"], color="black", ls="--", lw=1.0, label="profile r", zorder=4,
           gid=f"place:{jid}:r")
    a.plot(rsp["t"], rsp["x_m"], color=PALETTE[0], label="motor x_m", gid=f"place:{jid}:x_m")
    a.plot(rsp["t"], rsp["x_g"], color=PALETTE[1], lw=1.0, label="gripper x_g",
           gid=f"place:{jid}:x_g")
    a.set_ylabel("position [m]")
    a.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    peak, clip = _plot_settle_error(b, rsp, jid, band)
    b.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    _plot_force(c, job, fmax)
    c.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    d.plot(rsp["t"], rsp["l"], color=PALETTE[2], gid=f"place:{jid}:l")
    d.set_ylabel("l [m]")
    d.set_xlabel("time [s]")
    labels = [t.get_text() for ax in (a, b, c) for t in ax.get_legend().get_texts()]
    refit(fig, axes, with_legend_right(margins, 10.0, labels, 8.0, pad_em=0.5))
    fixed_suptitle(fig, title)
    return StudyFigure(
        "placement_best", "summary", f"The best placement design: {name}",
        f"The design {name}: the shortest worst settle time of the designs that meet the "
        "verdict, ties (to 0.1 ms) by the RMS gripper error. Top: the jerk-limited "
        "profile r (dashed), the motor x_m and the gripper x_g. Then the gripper error "
        f"r − x_g in µm against the ±{band * 1e6:g} µm settle band (verdict.settle_band), "
        f"its peak {peak:.4g} µm" + (f" (the axis clipped at ±{clip:.4g} µm)"
                                     if peak > clip else "")
        + "; dotted: the instant each move has settled. Then the motor force F_m against "
        "±F_max, and the free length l(t) (Z).", fig)


# =========================================================================== gains
_GAIN_AXES = (("K_P", "[N/m]"), ("K_I", "[N/(m s)]"), ("K_D", "[N s/m]"))


def lpv_gain_at(gains6: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """K_P, K_I, K_D at ``lengths`` of an LPV PID, shape (3, n): K = K0 + l·K1."""
    g = np.asarray(gains6, float)
    lengths = np.asarray(lengths, float)
    return np.stack([g[2 * i] + lengths * g[2 * i + 1] for i in range(3)])


def _log_y(ax) -> None:
    """A log y axis when every plotted value is > 0; symmetric log (linear within a
    decade of the smallest non-zero |value|) when some are ≤ 0."""
    ys = np.concatenate([np.asarray(ln.get_ydata(), float) for ln in ax.get_lines()] or
                        [np.zeros(0)])
    ys = ys[np.isfinite(ys)]
    if ys.size and np.all(ys > 0):
        ax.set_yscale("log")
    elif ys.size and np.any(ys != 0):
        ax.set_yscale("symlog", linthresh=float(np.min(np.abs(ys[ys != 0]))))


def _gains_figure(results, r: float) -> StudyFigure | None:
    interp, opt = _jobs(results, "lpv_interp", r), _jobs(results, "lpv_opt", r)
    fixed, sweep = _jobs(results, "lti_fixed", r), _jobs(results, "lti_sweep", r)
    if not (interp or opt):
        return None
    grid = np.asarray(results["models"][_rkey(r)]["grid"], float)
    lf = np.linspace(grid.min(), grid.max(), 101)
    title = wrap_suptitle(f"Beam r = {r * 1e3:g} mm: PID gains against length", 10.0)
    # each axes its own y ticks: K_P, K_D linear with an offset (``1e5``) above the axes,
    # which lifts the one-line title by a line; K_I log, or symmetric log (−10^k)
    # and a figure legend of two rows beneath (four entries, two columns)
    margins = grid_margins(yticks=(WIDEST_LINEAR_TICK, WIDEST_LOG_TICK, WIDEST_NEG_LOG_TICK),
                           xtick=WIDEST_TIME_TICK, title_lines=2, legend_rows=2,
                           suptitle_lines=title.count("\n") + 1, shared_x=False)
    fig, axes = _new(10.0, 3.9, 1, 3, margins, pin_titles=False)
    rk = _rkey(r)
    for i, (ax, (name, unit)) in enumerate(zip(axes[0], _GAIN_AXES, strict=True)):
        for jobs, tag, color, ls, label in ((interp, "interp", PALETTE[0], "-",
                                             "interpolated LPV schedule"),
                                            (opt, "opt", PALETTE[1], "-",
                                             "optimised LPV schedule")):
            for j in jobs:
                ax.plot(lf, lpv_gain_at(j["result"]["gains"], lf)[i], color=color, ls=ls,
                        label=label + _status_text(j["result"]), gid=f"gain:{rk}:{name}:{tag}")
        if fixed:
            ax.plot([j["fixed_length"] for j in fixed],
                    [float(j["result"]["gains"][i]) for j in fixed], "o", color="black",
                    ms=5, label="LTI optimum at a fixed length", gid=f"gain:{rk}:{name}:lti_fixed")
        for j in sweep:
            ax.plot(lf[[0, -1]], [float(j["result"]["gains"][i])] * 2, ":", color=PALETTE[2],
                    label="LTI PID on the varying-length run", gid=f"gain:{rk}:{name}:lti_sweep")
        ax.set_title(name, loc="left")
        ax.set_xlabel("free length l [m]")
        ax.set_ylabel(f"{name} {unit}")
        if name == "K_I":  # the optima span decades (a slow and a fast integrator)
            _log_y(ax)
        else:
            ax.ticklabel_format(axis="y", style="sci", scilimits=(-3, 4))
    fig.legend(*axes[0, 0].get_legend_handles_labels(), loc="lower center", ncols=2)
    fixed_suptitle(fig, title)
    return StudyFigure(f"gains_{rk}", "gains", f"PID gains against length, r = {r * 1e3:g} mm",
                       "The LPV schedules K = K0 + l·K1 (interpolated: straight line through "
                       "the fixed-length LTI optima; optimised: all six gains by LM), the "
                       "per-length LTI optima (points) and the single LTI PID tuned on the "
                       "varying-length trajectory (dotted).", fig)


# =========================================================================== trade-off
def tradeoff_designs(results) -> list[dict[str, Any]]:
    """The designs of the trade-off chart: every radius × controller on the sweep."""
    return [j for role in _SWEEP_ROLES for j in _jobs(results, role)]


def _tradeoff_figure(results) -> StudyFigure:
    """TV1–TV2 of the trade-off table's rows: fill = the row's verdict (``meets``), the
    count in the title is that of the table (one meaning of "meets")."""
    from cddopt.study.report import _CONTROLLERS, _PaperJobs, _tradeoff

    study = json.loads(results["meta"]["study_json"])
    beam = BeamParameters(**study["plant"]["beam"])
    rows = _tradeoff(_PaperJobs(results))
    role_of = {label: role for role, label in _CONTROLLERS}
    radii = sorted({float(j["radius"]) for j in results["jobs"].values()})
    handles = encoding_legend(radii, beam, [_ROLE_LABEL[k] for k in _SWEEP_ROLES])
    handles += [Line2D([], [], ls="--", color="black", label="TV2 = 2 limit"),
                Line2D([], [], marker="*", ls="none", ms=10, color="0.4", label="ideal (1, 1)")]
    title = wrap_suptitle("Motor (TV1) against gripper (TV2) on the varying-length "
                          "trajectory", 9.0)
    # TV axes (linear), a two-line title, the legend beside (its text measured)
    margins = with_legend_right(
        grid_margins(yticks=(WIDEST_LINEAR_TICK,), xtick=WIDEST_TIME_TICK, title_lines=2,
                     suptitle_lines=title.count("\n") + 1, shared_x=False),
        9.0, [h.get_label() for h in handles], float(mpl.rcParams["legend.fontsize"]))
    fig, axes = _new(9.0, 5.2, 1, 1, margins)
    ax = axes[0, 0]
    left_out, plotted = [], []
    for r in rows:
        role, tv1, tv2 = role_of[r["controller"]], r["TV1"], r["TV2"]
        label = f"r = {r['radius [m]'] * 1e3:g} mm, {r['controller']}"
        if tv1 is None or tv2 is None or not (math.isfinite(tv1) and math.isfinite(tv2)):
            left_out.append(f"{label}: {r['verdict']}")
            continue
        job = f"{_rkey(r['radius [m]'])}/{role}"
        ax.plot([tv1], [tv2], **design_marker(r, radii), ms=9, mew=1.8, linestyle="none",
                gid=f"tv:{job}")
        plotted.append((tv1, tv2))
        if r["status"] == "not converged":
            left_out.append(f"{label}: not converged (plotted)")
    ax.axhline(TV_LIMIT, color="black", lw=1.2, ls="--", gid="limit:tv2")
    ax.axhspan(0.0, TV_LIMIT, color=PALETTE[2], alpha=0.10, lw=0)
    xs = [p[0] for p in plotted] + [1.0]
    ys = [p[1] for p in plotted] + [TV_LIMIT, 1.0]
    pad_x = 0.08 * max(max(xs) - 1.0, 0.5)
    pad_y = 0.08 * max(max(ys) - 1.0, 0.5)
    ax.set_xlim(min(1.0, min(xs)) - pad_x, max(xs) + pad_x)
    ax.set_ylim(min(1.0, min(ys)) - pad_y, max(ys) + pad_y)
    ax.plot([1.0], [1.0], marker="*", ms=12, color="0.4", linestyle="none", gid="ideal")
    ax.text(0.01, TV_LIMIT, "  TV2 = 2: the paper's limit", va="bottom",
            ha="left", fontsize=8, transform=ax.get_yaxis_transform())
    ax.set_xlabel("TV1 — total variation of the encoder / that of the reference [-]")
    ax.set_ylabel("TV2 — total variation of the gripper / that of the reference [-]")
    n_ok = sum(1 for r in rows if r.get(MEETS))
    ax.set_title(f"{n_ok} of {len(rows)} designs {MEETS_TEXT}\n"
                 "lower is better on both axes; ideal (1, 1)", loc="left", fontsize=8.5)
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0,
              alignment="left")
    if left_out:
        ax.text(0.99, 0.02, "\n".join(left_out), transform=ax.transAxes, ha="right",
                va="bottom", fontsize=7.5, color="0.25",
                bbox={"boxstyle": "round", "fc": "white", "ec": "0.7"})
    fixed_suptitle(fig, title)
    return StudyFigure("tradeoff", "summary", "Trade-off: TV1 against TV2",
                       "Every beam radius × controller tuned on the pulse train with varying "
                       f"length (the trade-off table). {ENCODING_TEXT} The dashed line and "
                       "the shaded region are TV2 ≤ 2. Designs without a finite TV are "
                       "listed in the box, not plotted.", fig)


# =========================================================================== design space
def _front_line(ax, rows, x: str, y: str, **kw) -> None:
    """The Pareto front of ``rows`` (already the front) as a staircase in ``x``/``y``."""
    pts = sorted((float(r[x]), float(r[y])) for r in rows)
    if not pts:  # no design passes the verdict: an empty front (the line stays, empty)
        ax.plot([], [], **kw)
        return
    xs, ys = [pts[0][0]], [pts[0][1]]
    for px, py in pts[1:]:
        xs += [px, px]
        ys += [ys[-1], py]
    ax.plot(xs, ys, **kw)


def _design_space_figures(results) -> list[StudyFigure]:
    """Per trajectory of the design_space: TV1–TV2 and beam mass–TV2 with the fronts."""
    from cddopt.study.design_space import design_rows

    study = json.loads(results["meta"]["study_json"])
    if not study.get("design_space"):
        return []
    rows = design_rows(results, study)
    radii = sorted({r["radius [m]"] for r in rows})
    out = []
    for traj in dict.fromkeys(r["trajectory"] for r in rows):
        mine = [r for r in rows if r["trajectory"] == traj]
        out.append(_design_space_figure(traj, mine, radii))
        out.append(_settle_figure(traj, mine, radii))
    return out


def _settle_figure(traj: str, mine: list[dict[str, Any]], radii: list[float]) -> StudyFigure:
    """Settle time against beam mass and against RMS force, with their fronts."""
    from cddopt.study.design_space import SETTLE

    ok = [r for r in mine if r.get(SETTLE) is not None and math.isfinite(r[SETTLE])
          and r.get("RMS force [N]") is not None]
    handles = encoding_legend(radii, None, sorted({r["controller"] for r in mine},
                                                  key=list(CONTROLLER_MARKER).index))
    handles.append(Line2D([], [], color="black", label="front (designs that pass)"))
    n_out = len(mine) - len(ok)
    title = wrap_suptitle(f"Trajectory {traj!r}: settle time against beam mass and motor "
                          "force" + (f" ({n_out} designs with a move that never settles "
                                     "left out)" if n_out else ""), 11.0)
    # times in s against masses, forces (linear), y shared; the legend beside
    margins = with_legend_right(
        grid_margins(yticks=(WIDEST_LINEAR_TICK,), xtick=WIDEST_TIME_TICK, title_lines=0,
                     suptitle_lines=title.count("\n") + 1, shared_x=False,
                     ylabels="labels"),
        11.0, [h.get_label() for h in handles], 7.5)
    fig, axes = _new(11.0, 4.6, 1, 2, margins, sharey=True)
    for ax, x, front in ((axes[0, 0], "beam mass [kg]", "front mass-settle"),
                         (axes[0, 1], "RMS force [N]", "front force-settle")):
        for r in ok:
            ax.plot([r[x]], [r[SETTLE]], **design_marker(r, radii), ms=7, mew=1.3,
                    linestyle="none", gid=f"ds-settle:{x}:{r['job']}")
        _front_line(ax, [r for r in ok if r.get(front)], x, SETTLE, color="black", lw=1.0,
                    gid=f"front:{front}")
        ax.set_xlabel({"beam mass [kg]": "beam mass ρπr²L [kg]",
                       "RMS force [N]": "RMS motor force √mean(F_m²) [N]"}[x])
    axes[0, 0].set_ylabel("worst move-and-settle time [s]")
    if not ok:
        axes[0, 0].text(0.02, 0.5, "no design settles every move on this trajectory",
                        transform=axes[0, 0].transAxes, fontsize=8, color="0.25")
    axes[0, 1].legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0),
                      borderaxespad=0, fontsize=7.5)
    fixed_suptitle(fig, title)
    return StudyFigure(
        f"settle_{traj}", "design", f"Design space, trajectory {traj}: settle time",
        "The worst move-and-settle time (from the start of a move until the gripper stays "
        "within the verdict's settle band of its target, the tables' 'settle worst') "
        "against the beam mass (left) and the RMS motor force (right, what heats the "
        "motor); the staircases "
        f"are the fronts of the designs that pass the verdict's other checks. {ENCODING_TEXT}",
        fig)


def _design_space_points(a, b, ok: list[dict[str, Any]], radii: Sequence[float]) -> None:
    """The designs of one trajectory on TV1–TV2 (``a``) and beam mass–TV2 (``b``), and
    their fronts."""
    for r in ok:
        mk = design_marker(r, radii)
        c = mk["color"]
        if r["front TV1-TV2"]:  # a grey ring behind the marker: on the front
            a.plot([r["TV1"]], [r["TV2"]], "o", ms=14, mfc="none", mec="0.55", mew=1.0,
                   linestyle="none", zorder=1)
        a.plot([r["TV1"]], [r["TV2"]], **mk, ms=7, mew=1.3,
               linestyle="none", gid=f"ds-tv:{r['job']}", zorder=2)
        b.plot([r["beam mass [kg]"]], [r["TV2"]], **mk, ms=7, mew=1.3,
               linestyle="none", gid=f"ds-mass:{r['job']}", zorder=2)
        if math.isfinite(r["worst TV2"]):
            b.plot([r["beam mass [kg]"]] * 2, [r["TV2"], r["worst TV2"]], color=c, lw=0.8)
            b.plot([r["beam mass [kg]"]], [r["worst TV2"]], "_", ms=10, mew=1.6, color=c,
                   linestyle="none", gid=f"ds-worst:{r['job']}")
    _front_line(a, [r for r in ok if r["front TV1-TV2"]], "TV1", "TV2", color="black",
                lw=1.0, gid="front:tv1-tv2")
    _front_line(b, [r for r in ok if r["front mass-TV2"]], "beam mass [kg]", "TV2",
                color="black", lw=1.0, gid="front:mass-tv2")
    _front_line(b, [r for r in ok if r["front mass-worst TV2"]
                    and math.isfinite(r["worst TV2"])], "beam mass [kg]", "worst TV2",
                color="black", lw=1.0, ls="--", gid="front:mass-worst-tv2")


def _design_space_figure(traj: str, mine: list[dict[str, Any]], radii: list[float]
                         ) -> StudyFigure:
    """The Pareto figure of one trajectory of the design space."""
    ok = [r for r in mine if math.isfinite(r["TV1"]) and math.isfinite(r["TV2"])]
    left_out = [f"r = {r['radius [m]'] * 1e3:g} mm, {r['controller']}: {r['status']}"
                for r in mine if r not in ok]
    handles = encoding_legend(radii, None, sorted({r["controller"] for r in mine},
                                                  key=list(CONTROLLER_MARKER).index))
    handles += [Line2D([], [], color="black", label="Pareto front (nominal)"),
                Line2D([], [], color="black", ls="--", label="front of the worst case"),
                Line2D([], [], color="0.3", ls=":", label="TV2 = 2")]
    title = wrap_suptitle(f"Design space on trajectory {traj!r}: {len(ok)} of {len(mine)} "
                          "designs stable", 11.0)
    # TV and mass axes (linear), a one-line title over each, the legend beside
    margins = with_legend_right(
        grid_margins(yticks=(WIDEST_LINEAR_TICK,), xtick=WIDEST_TIME_TICK,
                     suptitle_lines=title.count("\n") + 1, shared_x=False),
        11.0, [h.get_label() for h in handles], 7.5)
    fig, axes = _new(11.0, 4.8, 1, 2, margins)
    a, b = axes[0]
    _design_space_points(a, b, ok, radii)
    if not any(r["front TV1-TV2"] for r in ok):
        a.text(0.02, 0.02, "no front: no design passes the verdict (see the table)",
               transform=a.transAxes, fontsize=7.5, color="0.25")
    for ax in (a, b):
        ax.axhline(TV_LIMIT, color="0.3", lw=1.0, ls=":")
        ax.set_ylabel("TV2 — gripper [-]")
    a.set_xlabel("TV1 — encoder [-]")
    b.set_xlabel("beam mass ρπr²L [kg]")
    a.set_title("TV1 against TV2 (grey ring: on the front)", loc="left")
    b.set_title("beam mass against TV2: nominal (marker), worst over the variations "
                "(bar)", loc="left", fontsize=8.5)
    b.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0),
             borderaxespad=0, fontsize=7.5)
    if left_out:
        more = "\n…" if len(left_out) > 12 else ""
        a.text(0.99, 0.98, "\n".join(left_out[:12]) + more, transform=a.transAxes,
               ha="right", va="top", fontsize=6.5, color="0.25",
               bbox={"boxstyle": "round", "fc": "white", "ec": "0.7"})
    fixed_suptitle(fig, title)
    return StudyFigure(
        f"pareto_{traj}", "design", f"Design space, trajectory {traj}: Pareto fronts",
        f"Every radius × controller tuned on this trajectory. {ENCODING_TEXT} Left: motor "
        "TV1 against gripper TV2, the staircase is the "
        "non-dominated front (designs on it ringed). Right: beam mass against TV2 on the "
        "nominal plant (marker) and the worst TV2 over the plant variations (bar, joined "
        "by a line); solid staircase: front of mass–TV2, dashed: front of mass–worst TV2. "
        "Unstable or missing designs are listed, not plotted.", fig)


# =========================================================================== pole-zero map
#: The widest tick labels of the pole–zero maps: an imaginary part in rad/s of a mode
#: up to ~1.6 kHz (the reduced models keep modes up to a few times the 1 kHz FRF band),
#: and a decade of the symmetric-log real axis.
WIDEST_RAD_S_TICK = "−10000"
WIDEST_SYMLOG_TICK = "$\\mathdefault{-10^{4}}$"


def _pzmap_figure(models: dict[float, RadiusModels]) -> StudyFigure:
    """Poles (×) and zeros (○) of a_g/F_m and a_m/F_m in the s-plane at every grid length,
    one panel per radius, colour = length."""
    from matplotlib import colormaps

    radii = sorted(models)
    ncols = min(3, len(radii))
    nrows = math.ceil(len(radii) / ncols)
    w = 3.9 * ncols + 1.2
    title = wrap_suptitle("Pole–zero maps of the beam across the grid lengths (tracked "
                          "from the reduced models)", w)
    legend_cols = 5 if ncols > 1 else 2  # five entries are ~6.5 in wide in one row
    margins = grid_margins(yticks=(WIDEST_RAD_S_TICK,), xtick=WIDEST_SYMLOG_TICK,
                           titled_rows="every", suptitle_lines=title.count("\n") + 1,
                           legend_rows=math.ceil(5 / legend_cols), shared_x=False)
    fig, axes = _new(w, 3.3 * nrows + 0.9, nrows, ncols, margins)
    cmap = colormaps["viridis"]
    for ax, r in zip(axes.flat, radii, strict=False):
        lpv = models[r].lpv
        grid = np.asarray(lpv.ag.grid)
        span = max(float(grid[-1] - grid[0]), 1e-12)
        for out, mk_z in (("ag", "o"), ("am", "D")):
            m: AffineLPV = getattr(lpv, out)
            for i, l in enumerate(grid):
                c = cmap(0.9 * (l - grid[0]) / span)
                poles = np.concatenate([m.tracked_poles.complex_roots[i],
                                        np.conj(m.tracked_poles.complex_roots[i]),
                                        m.tracked_poles.real_roots[i]])
                zeros = np.concatenate([m.tracked_zeros.complex_roots[i],
                                        np.conj(m.tracked_zeros.complex_roots[i]),
                                        m.tracked_zeros.real_roots[i]])
                if out == "ag":
                    ax.plot(poles.real, poles.imag, "x", color=c, ms=5, ls="none",
                            gid=f"pz:{_rkey(r)}:poles:{l:.6g}")
                ax.plot(zeros.real, zeros.imag, mk_z, mfc="none", mec=c, ms=4, ls="none",
                        gid=f"pz:{_rkey(r)}:{out}:zeros:{l:.6g}")
        ax.axvline(0.0, color="0.3", lw=0.8)
        ax.set_title(f"r = {r * 1e3:g} mm", loc="left")
        ax.set_xlabel("Re s [rad/s]")
        ax.set_ylabel("Im s [rad/s]")
        ax.set_xscale("symlog", linthresh=10.0)
    for ax in list(axes.flat)[len(radii):]:
        ax.set_visible(False)
    handles = [Line2D([], [], marker="x", ls="none", color="0.3", label="poles (both FRFs)"),
               Line2D([], [], marker="o", ls="none", mfc="none", mec="0.3",
                      label="zeros of a_g/F_m"),
               Line2D([], [], marker="D", ls="none", mfc="none", mec="0.3",
                      label="zeros of a_m/F_m"),
               Line2D([], [], color=cmap(0.0), lw=4, label="shortest grid length"),
               Line2D([], [], color=cmap(0.9), lw=4, label="longest grid length")]
    fig.legend(handles=handles, loc="outside lower center", ncols=legend_cols)
    fixed_suptitle(fig, title)
    return StudyFigure("pzmap", "models", "Pole–zero maps in the s-plane across lengths",
                       "Poles (×) and zeros (○ gripper, ◇ motor) of a_g/F_m and a_m/F_m at "
                       "every grid length, coloured from the shortest (dark) to the longest "
                       "(light) length; real axis symmetric-logarithmic beyond ±10 rad/s.",
                       fig)


# =========================================================================== loops
def loop_transfer(lpv: BeamLPV, frame, length: float, gains, controller: str,
                  derivative_omega: float):
    """The loop gain L(s) = C(s) P(s) at a frozen length (python-control ``StateSpace``):
    P from F_m (N) to the encoder (m), C the filtered PID on e (m) → F_m (N)."""
    import control

    from cddopt.controllers import expand_gains, pid_state_space

    g6 = expand_gains(np.asarray(gains, float), controller)
    kp, ki, kd = (g6[0] + length * g6[1], g6[2] + length * g6[3], g6[4] + length * g6[5])
    A, B, C, D = ClosedLoopModel(lpv, frame).plant_to_encoder(length)
    P = control.ss(*[np.atleast_2d(np.asarray(x, float)) for x in (A, B, C, D)])
    Ac, Bc, Cc, Dc = pid_state_space(kp, ki, kd, derivative_omega)
    Cs = control.ss(np.asarray(Ac, float), np.asarray(Bc, float).reshape(-1, 1),
                    np.asarray(Cc, float).reshape(1, -1), np.array([[float(Dc)]]))
    return control.series(Cs, P)


def _plot_loop(axes3, L, title: str, gid: str) -> None:
    """|L| and ∠L with GM/PM marked, |S| and |T| with M_S/M_T marked."""
    freq = np.geomspace(0.1, 2e4, 1500)
    Lj = ss_frf(L.A, L.B, L.C, L.D, freq)  # (python-control's own loop: 4× longer)
    S, T = 1.0 / (1.0 + Lj), Lj / (1.0 + Lj)
    mg = loop_margins(L)  # the tables' definition (cddopt.metrics)
    gm, pm, wgc = mg["gm"], mg["pm_deg"], mg["w_gc"]
    a, b, c = axes3
    a.loglog(freq, np.abs(Lj), color=PALETTE[0], gid=f"loop:{gid}:L")
    a.axhline(1.0, color="0.4", lw=0.8, ls=":")
    phase = np.degrees(np.unwrap(np.angle(Lj)))
    if np.isfinite(wgc) and np.isfinite(pm):  # the branch on which the PM is read
        ic = int(np.argmin(np.abs(freq - wgc / (2 * math.pi))))
        phase -= 360.0 * np.round((phase[ic] - (-180.0 + pm)) / 360.0)
    b.semilogx(freq, phase, color=PALETTE[0], gid=f"loop:{gid}:phase")
    b.axhline(-180.0, color="0.4", lw=0.8, ls=":")
    gm_db = 20 * math.log10(gm) if math.isfinite(gm) else math.inf
    if np.isfinite(wgc):
        fc = wgc / (2 * math.pi)
        a.plot([fc], [1.0], "o", color=PALETTE[1], ms=5)
        b.annotate(f"PM {pm:.3g}°", (fc, -180.0 + pm), fontsize=7.5, color=PALETTE[1])
        b.plot([fc, fc], [-180.0, -180.0 + pm], color=PALETTE[1], lw=1.5)
    for g, w, label in ((gm, mg["w_gm"], "GM"),
                        (mg["gm_reduction"], mg["w_gm_reduction"], "GM (reduction)")):
        if np.isfinite(w) and g > 0 and freq[0] <= w / (2 * math.pi) <= freq[-1]:
            fp = w / (2 * math.pi)
            a.plot([fp, fp], [1.0, 1.0 / g], color=PALETTE[2], lw=1.5)
            a.annotate(f"{label} {20 * math.log10(g):.3g} dB", (fp, 1.0 / g), fontsize=7.5,
                       color=PALETTE[2])
    ms, mt = float(np.max(np.abs(S))), float(np.max(np.abs(T)))
    c.loglog(freq, np.abs(S), color=PALETTE[1], label="|S|", gid=f"loop:{gid}:S")
    c.loglog(freq, np.abs(T), color=PALETTE[2], label="|T|", gid=f"loop:{gid}:T")
    c.plot([freq[int(np.argmax(np.abs(S)))]], [ms], "v", color=PALETTE[1], ms=6)
    c.plot([freq[int(np.argmax(np.abs(T)))]], [mt], "^", color=PALETTE[2], ms=6)
    c.legend(loc="lower left", title=f"M_S {ms:.3g}, M_T {mt:.3g}", fontsize=7)
    a.set_title(title + f"\nGM {gm_db:.3g} dB, PM {pm:.3g}°", loc="left")
    a.set_ylabel("|L| [-]")
    b.set_ylabel("∠L [deg]")
    c.set_ylabel("|S|, |T| [-]")
    c.set_xlabel("frequency [Hz]")


def _loop_figure(results, m: RadiusModels, frame, wd: float) -> StudyFigure | None:
    jobs = _jobs(results, "lti_fixed", m.radius)
    if not jobs:
        return None
    w = 3.6 * len(jobs) + 0.8
    title = wrap_suptitle(f"Beam r = {m.radius * 1e3:g} mm: loop gain L = C·P (encoder "
                          "loop), sensitivity S and complementary sensitivity T of the "
                          "fixed-length designs", w)
    margins = grid_margins(yticks=(WIDEST_LOG_TICK, WIDEST_DEG_TICK), title_lines=2,
                           suptitle_lines=title.count("\n") + 1)
    fig, axes = _new(w, 7.2, 3, len(jobs), margins, sharex=True)
    for k, j in enumerate(jobs):
        L = loop_transfer(m.lpv, frame, float(j["fixed_length"]), j["result"]["gains"],
                          j["controller"], wd)
        _plot_loop(axes[:, k], L, f"l = {j['fixed_length']:.3g} m", j["job_id"])
    fixed_suptitle(fig, title)
    return StudyFigure(f"loop_{_rkey(m.radius)}", "loops",
                       f"Loop gain, S and T, r = {m.radius * 1e3:g} mm",
                       "For each LTI PID tuned at a fixed length: |L| and its phase with "
                       "the gain margin (GM, at the phase crossover) and the phase margin "
                       "(PM, at the gain crossover) marked, and |S| = |1/(1+L)|, |T| = "
                       "|L/(1+L)| with their peaks M_S, M_T (python-control "
                       "stability_margins; LPV plant frozen at l).", fig)


# =========================================================================== convergence
def mean_square_history(job: dict[str, Any], objective: str = "tracking") -> np.ndarray:
    """The LM cost history of a tuned design on a scale that does not depend on the
    output step: for ``tracking`` (eq. 17, ½Σ(r − x_g)², m²) the mean square tracking
    error mean((r − x_g)²) = 2·cost/N (m²), N the output samples of its response; for
    ``move_and_settle`` the cost itself, which is already a mean (dimensionless,
    docs/model.md §2.7)."""
    h = np.asarray(job["result"]["cost_history"], float).ravel()
    h = np.where(np.isfinite(h) & (h > 0), h, np.nan)  # a guarded (diverged) trial
    if objective != "tracking":
        return h
    n = int(np.size(job["response"]["t"]))
    return 2.0 * h / max(n, 1)


#: The convergence figure's axis label and caption words per objective.
_COST_WORDS = {
    "tracking": ("mean square error mean((r − x_g)²) [m²]",
                 "the mean square gripper error 2·cost/N over the N output samples"),
    "move_and_settle": ("move-and-settle cost (§2.7) [–]",
                        "the dimensionless move-and-settle cost of docs/model.md §2.7 "
                        "(tracking per stroke², settle windows per band², TV2 excess)"),
}


_ROLE_LINE = {"lti_fixed": ":", "lti_sweep": "-", "lpv_opt": "--"}


def _cost_figure(results) -> StudyFigure | None:
    """LM convergence of every tuned design (not the evaluated interpolated schedule)."""
    from cddopt.study.rows import TUNED_ROLES

    jobs = [j for j in results["jobs"].values() if j.get("done") and "response" in j
            and j.get("group", "paper") == "paper" and j["role"] in TUNED_ROLES
            and np.asarray((j.get("result") or {}).get("cost_history", [])).size > 0]
    if not jobs:
        return None
    objective = json.loads(results["meta"]["study_json"]).get("optimiser", {}).get(
        "objective", "tracking")
    label, words = _COST_WORDS.get(objective, _COST_WORDS["tracking"])
    radii = sorted({float(j["radius"]) for j in jobs})
    colors = radius_colors(radii)
    roles = [k for k in _ROLE_LINE if any(j["role"] == k for j in jobs)]
    handles = [Line2D([], [], color=colors[r], label=f"r = {r * 1e3:g} mm") for r in radii]
    handles += [Line2D([], [], color="0.3", ls=_ROLE_LINE[k], label=_ROLE_LABEL[k])
                for k in roles]
    title = wrap_suptitle(f"Levenberg–Marquardt convergence: the {objective} cost against "
                          "simulations", 9.0)
    # a log cost axis, the simulation count beneath, the legend beside (its text measured)
    margins = with_legend_right(
        grid_margins(yticks=(WIDEST_LOG_TICK,), xtick="0000", title_lines=0,
                     suptitle_lines=title.count("\n") + 1, shared_x=False),
        9.0, [h.get_label() for h in handles], 7.5, pad_em=0.5)
    fig, axes = _new(9.0, 4.6, 1, 1, margins)
    ax = axes[0, 0]
    for j in sorted(jobs, key=lambda j: (j["radius"], j["role"], j["fixed_length"])):
        h = mean_square_history(j, objective)
        ax.semilogy(np.arange(1, h.size + 1), h, color=colors[float(j["radius"])],
                    ls=_ROLE_LINE[j["role"]], lw=1.0, gid=f"cost:{j['job_id']}")
    ax.set_xlabel("simulation of the tuning [-]")
    ax.set_ylabel(label)
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7.5)
    fixed_suptitle(fig, title)
    return StudyFigure("convergence", "convergence", "Optimiser convergence",
                       "The cost the LM optimiser minimises at each simulation it made "
                       "(screening, steps and finite differences), per tuned design, as "
                       f"{words} (independent of the output step). Colour: beam radius; line: "
                       "controller. The interpolated LPV schedule is evaluated, not tuned, "
                       "and is not shown.", fig)


# =========================================================================== fronts


def _front_responses_figures(results) -> list[StudyFigure]:
    """Per design-space trajectory: gripper responses and F_m of the designs on a front."""
    from cddopt.study.design_space import design_rows

    study = json.loads(results["meta"]["study_json"])
    if not study.get("design_space"):
        return []
    rows = design_rows(results, study)
    radii = sorted({r["radius [m]"] for r in rows})
    fmax, _tol = _study_limits(results)
    figs = []
    for traj in dict.fromkeys(r["trajectory"] for r in rows):
        stable = [r for r in rows if r["trajectory"] == traj and math.isfinite(r["TV2"])]
        front = [r for r in stable if r["front mass-TV2"] or r["front TV1-TV2"]]
        # no design a machine could run is on a front: show the lowest TV2 instead
        what = "the designs on the Pareto fronts" if front else \
            f"no design is on a front (none passes the verdict); the {min(4, len(stable))} " \
            "stable designs of lowest TV2"
        chosen = front or sorted(stable, key=lambda r: (r["TV2"], r["TV1"]))[:4]
        jobs = [(r, results["jobs"].get(r["job"].replace("/", "__"))) for r in chosen]
        jobs = [(r, j) for r, j in jobs if j and j.get("done") and "response" in j]
        if not jobs:
            continue
        labels = ["reference r"] + [
            f"r = {r['radius [m]'] * 1e3:g} mm, {r['controller']} (TV2 {r['TV2']:.3g})"
            for r, _j in jobs]
        title = wrap_suptitle(f"Trajectory {traj!r}: {what}", 10.0)
        # position and force (linear; a line above each for an offset text), the legend
        # beside the top axes
        margins = with_legend_right(
            grid_margins(yticks=(WIDEST_LINEAR_TICK,), xtick=WIDEST_TIME_TICK,
                         suptitle_lines=title.count("\n") + 1),
            10.0, labels, 7.0, pad_em=0.5)
        fig, axes = _new(10.0, 6.0, 2, 1, margins, sharex=True,
                         gridspec_kw={"height_ratios": [3, 1.4]})
        a, b = axes[:, 0]
        ref = jobs[0][1]["response"]
        a.plot(ref["t"], ref["r"], color="black", ls="--", lw=1.0, label="reference r",
               gid=f"front:{traj}:r")
        for (r, j), lab in zip(jobs, labels[1:], strict=True):
            mk = design_marker(r, radii)
            rsp = j["response"]
            a.plot(rsp["t"], rsp["x_g"], **mk, lw=1.0, ms=4,
                   ls={"LTI PID": "-", "interpolated LPV PID": "--"}.get(r["controller"], ":"),
                   markevery=max(1, rsp["t"].size // 12),
                   label=lab, gid=f"resp:{j['job_id']}:x_g")
            b.plot(rsp["t"], rsp["F_m"], color=mk["color"], lw=0.9,
                   gid=f"resp:{j['job_id']}:F_m")
        _plot_force_limit(b, fmax)
        a.set_ylabel("gripper x_g [m]")
        b.set_ylabel("F_m [N]")
        b.set_xlabel("time [s]")
        b.ticklabel_format(axis="y", style="sci", scilimits=(-3, 4))
        a.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7)
        fixed_suptitle(fig, title)
        figs.append(StudyFigure(
            f"front_responses_{traj}", "design", f"Responses of the front designs, {traj}",
            f"Gripper position and motor force of {what} (a design is on a front when it is "
            f"on the TV1–TV2 or the beam mass–TV2 front of this trajectory). {ENCODING_TEXT} "
            "Line: solid LTI, dashed interpolated LPV, dotted optimised LPV; ±F_max dashed "
            "under the force.", fig))
    return figs


# =========================================================================== one design
def design_figures(d) -> list[StudyFigure]:
    """Figures of one re-simulated design (``cddopt show --plot``): the response with
    F_m and l(t), and for a fixed length the loop gain with S and T."""
    res = d.result
    job = {"job_id": d.job_id, "response": {k: getattr(res, k) for k in
                                             ("t", "r", "l", "x_m", "x_c", "x_g", "encoder",
                                              "F_m")}}
    stem = d.job_id.replace("/", "__")
    figs = []
    with _style():
        fig, axes = _new(8.0, 6.4, 3, 1, sharex=True, gridspec_kw={"height_ratios": [3, 1.3, 1]})
        _plot_response(axes[0, 0], job)
        axes[0, 0].legend(loc="best", fontsize=7.5)
        _plot_force(axes[1, 0], job)
        axes[2, 0].plot(res.t, res.l, color=PALETTE[2], gid=f"resp:{d.job_id}:l")
        axes[2, 0].set_ylabel("l [m]")
        axes[2, 0].set_xlabel("time [s]")
        fig.suptitle(f"{d.job_id}: r = {d.radius * 1e3:g} mm, {d.controller} PID on "
                     f"{d.trajectory!r}")
        figs.append(StudyFigure(f"{stem}_response", "responses", "Response", "", fig))
        if d.fixed_length is not None:
            L = loop_transfer(d.sim.model.beam, frame_params(d.study), d.fixed_length,
                              d.gain_vector, d.controller,
                              2 * math.pi * d.study.controller.derivative_freq_hz)
            fig, axes = _new(5.0, 7.2, 3, 1, sharex=True)
            _plot_loop(axes[:, 0], L, f"{d.job_id}, l = {d.fixed_length:g} m", d.job_id)
            figs.append(StudyFigure(f"{stem}_loop", "loops", "Loop", "", fig))
        for f in figs:
            lean_log_ticks(f.figure)
            freeze_layout(f.figure)
    return figs


# =========================================================================== all
#: With more radii than this, the per-radius model figures (Bode, loci) are drawn for
#: the nominal radius only (the pole–zero map still shows every radius): a
#: design-space sweep of 9 radii would otherwise add 36 figures nobody compares.
MAX_MODEL_RADII = 4


def _makers(results: dict[str, Any], models: dict[float, RadiusModels] | None,
            cache: Path | None) -> list:
    """The figure makers of a run, in the order of the HTML page (each returns a figure,
    a list of figures or None).  The list depends on the results only; the models (FE
    and CB of every radius) are computed by the first maker that needs them."""
    import functools

    study = study_of(results)
    radii_all = sorted(float(m["radius"]) for m in results["models"].values())
    reduced_for = radii_all  # the FRF of every radius (FE + CB at 3 lengths: ~10 ms each)
    nominal = [r for r in radii_all if math.isclose(r, study.nominal_radius)]

    @functools.cache
    def mods() -> dict[float, RadiusModels]:
        return models if models is not None else load_models(results, cache, reduced_for)

    if models is not None:
        radii_models = sorted(models)
        reduced_for = [r for r in radii_models if models[r].reduced]
    else:
        radii_models = radii_all
    # with many radii: the FRF of every one, the other model figures of the nominal one
    model_radii = reduced_for if len(reduced_for) <= MAX_MODEL_RADII else \
        [r for r in reduced_for if r in nominal]
    frf_only = [r for r in reduced_for if r not in model_radii]
    frame = frame_params(study)
    wd = 2 * math.pi * study.controller.derivative_freq_hz
    makers = []
    if tradeoff_designs(results):
        makers.append(lambda: _tradeoff_figure(results))
        makers.append(lambda: _placement_figure(results))  # point-to-point studies only
    for r in model_radii:
        makers += [lambda r=r: _frf_figure(mods()[r], results),
                   lambda r=r: _frf_disp_figure(mods()[r], frame),
                   lambda r=r: _loci_figure(mods()[r], "ag", results),
                   lambda r=r: _loci_figure(mods()[r], "am", results)]
    makers += [lambda r=r: _frf_figure(mods()[r], results) for r in frf_only]
    if radii_models:
        makers.append(lambda: _pzmap_figure(mods()))
    radii = sorted({float(j["radius"]) for j in results["jobs"].values()})
    for r in radii:
        makers += [lambda r=r: _step_figure(results, r), lambda r=r: _sweep_figure(results, r)]
    from cddopt.study import loop_figures as lf  # (it imports this module)
    from cddopt.study.physics import drive_options

    drive = drive_options(study)
    for r in radii_models:
        makers += [_costly(lambda r=r: _loop_figure(results, mods()[r], frame, wd),
                           control=True),
                   _costly(lambda r=r: lf.drive_loop_figure(results, mods()[r], frame, wd,
                                                            drive))]
    for r in radii:
        makers += [lambda r=r: _gains_figure(results, r),
                   lambda r=r: lf.margins_against_length_figure(results, r)]
    makers.append(lambda: _cost_figure(results))
    makers.append(_costly(lambda: _design_space_figures(results)))
    makers.append(_costly(lambda: _front_responses_figures(results)))
    return makers


#: The render time of a maker marked :func:`_costly` against the others': the nine-axes
#: loop figures take 0.9–1.3 s of CPU, the other figures 0.2–0.6 s (the paper run).
COSTLY = 3.0


def _costly(make, control: bool = False):
    """Mark a figure maker as one of the longest (:data:`COSTLY`); ``control``: it needs
    python-control (the loop figure's margins)."""
    make.cost, make.control = COSTLY, control
    return make


def _schedule(makers: Sequence) -> tuple[list[int], list[int]]:
    """The order two render processes take the makers in: this process's own first (the
    makers that need python-control, so that only one process imports it: 0.75 s), then
    both from one queue, the longest first (:func:`_costly`, else the page's order), so
    that what is left at the end is short and the processes finish together.  Own
    makers only if they are at most half of the work."""
    cost = [getattr(m, "cost", 1.0) for m in makers]
    own = [i for i, m in enumerate(makers) if getattr(m, "control", False)]
    if sum(cost[i] for i in own) > 0.5 * sum(cost):
        own = []
    shared = sorted((i for i in range(len(makers)) if i not in own), key=lambda i: -cost[i])
    return own, shared


def _made(make) -> list[StudyFigure]:
    """The figures of one maker, laid out once and frozen (:func:`freeze_layout`: every
    save draws the same picture, in one draw)."""
    out = make()
    new = out if isinstance(out, list) else [out] if out is not None else []
    for f in new:
        lean_log_ticks(f.figure)
        freeze_layout(f.figure)
    return new


def build_figures(results: dict[str, Any], models: dict[float, RadiusModels] | None = None,
                  cache: Path | None = None, progress=None) -> list[StudyFigure]:
    """Every figure of a run, in the order of the HTML page (module notes).

    ``progress(done, total, name)`` is called after each figure (e.g. to print a line).
    """
    with _style():
        figs: list[StudyFigure] = []
        for make in _makers(results, models, cache):
            for f in _made(make):
                figs.append(f)
                if progress is not None:
                    progress(len(figs), None, f.name)
    return figs


@dataclass(frozen=True)
class RenderedFigure:
    """A figure as the HTML page needs it: its text and its PNG (no matplotlib object)."""

    name: str
    section: str
    title: str
    caption: str
    png: bytes


#: Bump when a figure changes without its source files changing (the cache key also holds
#: the source of the figure modules, :data:`_FIGURE_MODULES`, and the package version).
FIGURE_CACHE_VERSION = 2
#: The modules whose code draws the page's figures (their source is in the cache key).
_FIGURE_MODULES = ("figures.py", "figure_kit.py", "loop_figures.py")


def figure_cache_key(run_dir: Path) -> str:
    """The key of a run's rendered figures: the run's result files, the figure modules'
    source and the package version (another run, or other figure code, renders again)."""
    import hashlib

    from cddopt import __version__
    from cddopt.study.results import result_files

    h = hashlib.sha256(f"{FIGURE_CACHE_VERSION}:{__version__}:".encode())
    for name in _FIGURE_MODULES:
        h.update(name.encode())
        h.update((Path(__file__).parent / name).read_bytes())
    for p in result_files(Path(run_dir)):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:32]


def _render_chunk(results: dict[str, Any], indices: Iterable[int]
                  ) -> list[tuple[int, RenderedFigure]]:
    """Build and render the figures of makers ``indices`` of a run (one worker's share).

    BLAS at one thread (:func:`cddopt.study.runner.pinned_threads`): the reduced models
    are eigenproblems of a few hundred DOFs, which a multi-threaded BLAS on a loaded
    machine spends ~30× longer on (3.3 s instead of 0.1 s for the paper's four radii),
    and the numbers then match those of the run, which pinned them too."""
    from cddopt.study.runner import pinned_threads

    out: list[tuple[int, RenderedFigure]] = []
    with pinned_threads(), _style():
        makers = _makers(results, None, None)
        for i in indices:
            for f in _made(makers[i]):
                out.append((i, RenderedFigure(f.name, f.section, f.title, f.caption,
                                              png_bytes(f.figure))))
    return out


#: What a forked render worker draws from: the run, the counter of the next maker of the
#: shared queue, that queue and the first worker's own makers (set in the parent before
#: the fork, so the workers inherit the results, matplotlib and its font cache instead of
#: loading them).
_FORKED: tuple[dict[str, Any], Any, list[int], list[int]] | None = None


def _next_makers() -> Iterator[int]:
    """The makers of the shared queue not yet taken by any process, one at a time."""
    assert _FORKED is not None
    _results, counter, queue, _own = _FORKED
    while True:
        with counter.get_lock():
            i = counter.value
            counter.value += 1
        if i >= len(queue):
            return
        yield queue[i]


def _forked_share(worker: int, conn) -> None:
    """A forked worker: its own makers (worker 0), then the shared queue; sends
    ``("ok", figures)`` or ``("error", exception)`` through ``conn``.

    Its garbage collector is off: the process ends (``os._exit``) once its figures are
    sent, so the cyclic garbage of the figures it drew (~15 000 objects each) need not
    be traced and freed one figure at a time (~12 % of its CPU, for ~6 MB a figure)."""
    import gc
    import itertools

    assert _FORKED is not None
    gc.disable()
    try:
        own = _FORKED[3] if worker == 0 else []
        conn.send(("ok", _render_chunk(_FORKED[0], itertools.chain(own, _next_makers()))))
    except BaseException as exc:  # (re-raised in the parent)
        conn.send(("error", exc))
    finally:
        conn.close()


def _spawned_chunk(run_dir: str, indices: Sequence[int]) -> list[tuple[int, RenderedFigure]]:
    from cddopt.study.results import read_results

    return _render_chunk(read_results(Path(run_dir)), indices)


def _render_parallel(run_dir: Path, results: dict[str, Any], n: int,
                     n_jobs: int) -> list[list[tuple[int, RenderedFigure]]]:
    """The ``n`` makers on ``n_jobs`` worker processes.

    Linux: forked workers (``fork`` start method), which inherit the imported modules
    and the results (a spawned worker spends ~2.5 s CPU importing and reading the run
    again); the first draws the makers that need python-control first, then every
    worker takes the next maker of one queue, the longest first, when it is done with
    one (:func:`_schedule`), so the workers finish together; this process waits (its
    own garbage collector stays on).  Elsewhere (fork is unsafe on macOS): joblib's
    loky workers, the makers dealt round-robin."""
    import multiprocessing
    import sys

    global _FORKED
    if sys.platform.startswith("linux"):
        ctx = multiprocessing.get_context("fork")
        with _style():
            own, queue = _schedule(_makers(results, None, None))
        _FORKED = (results, ctx.Value("i", 0), queue, own)
        workers = []
        try:
            for k in range(n_jobs):
                receive, send = ctx.Pipe(duplex=False)
                p = ctx.Process(target=_forked_share, args=(k, send), daemon=True)
                p.start()
                send.close()
                workers.append((p, receive))
            return [_received(p, receive) for p, receive in workers]
        finally:
            _FORKED = None
            for p, _ in workers:
                if p.is_alive():
                    p.terminate()
                p.join()
    from joblib import Parallel, delayed

    chunks = [list(range(k, n, n_jobs)) for k in range(n_jobs)]
    return Parallel(n_jobs=n_jobs, backend="loky")(
        delayed(_spawned_chunk)(str(run_dir), c) for c in chunks if c)


def _received(process, conn) -> list[tuple[int, RenderedFigure]]:
    """The figures a forked worker sent, or its exception raised here."""
    try:
        status, value = conn.recv()
    except EOFError:
        process.join()
        raise RuntimeError(f"a figure worker died (exit code {process.exitcode}) "
                           "before sending its figures") from None
    finally:
        conn.close()
    if status != "ok":
        raise value
    return value


def _cache_read(folder: Path) -> list[RenderedFigure] | None:
    import json as _json

    index = folder / "index.json"
    if not index.is_file():
        return None
    try:
        meta = _json.loads(index.read_text(encoding="utf-8"))
        return [RenderedFigure(m["name"], m["section"], m["title"], m["caption"],
                               (folder / f"{m['name']}.png").read_bytes()) for m in meta]
    except (OSError, ValueError, KeyError):
        return None  # a damaged cache renders again


def _cache_write(folder: Path, figs: Sequence[RenderedFigure]) -> None:
    import json as _json

    from cddopt.study import fsio

    try:
        folder.mkdir(parents=True, exist_ok=True)
        for f in figs:
            fsio.atomic_write(folder / f"{f.name}.png", f.png, durable=False)
        fsio.atomic_write(folder / "index.json", _json.dumps(
            [{"name": f.name, "section": f.section, "title": f.title, "caption": f.caption}
             for f in figs], indent=1).encode(), durable=False)
    except OSError:
        pass  # a read-only run folder: the page is still written, only not cached


def render_run_figures(run_dir: Path, n_jobs: int = 2, use_cache: bool = True,
                       progress=None, results: dict[str, Any] | None = None
                       ) -> list[RenderedFigure]:
    """Every figure of the run in ``run_dir`` as PNG, in the page's order: from the run's
    figure cache (``RUN/.figures/<key>``, :func:`figure_cache_key`) when it holds this
    run's figures, else built and rendered by ``n_jobs`` worker processes (this one
    with ``n_jobs`` = 1; :func:`_render_parallel`), and cached.  Byte-identical to
    rendering them one by one in one process.  ``results``: the run's results if the
    caller has read them already (``read_results(run_dir)``; else they are read here)."""
    from cddopt.study.results import read_results

    folder = Path(run_dir) / ".figures" / figure_cache_key(run_dir)
    if use_cache:
        hit = _cache_read(folder)
        if hit is not None:
            return hit
    if results is None:
        results = read_results(Path(run_dir))
    with _style():
        n = len(_makers(results, None, None))
    workers = max(1, min(n_jobs, n))
    parts = _render_parallel(Path(run_dir), results, n, workers) if workers > 1 else \
        [_render_chunk(results, range(n))]
    # a stable sort: the figures of one maker keep their order
    figs = [f for _i, f in sorted((x for part in parts for x in part), key=lambda x: x[0])]
    if progress is not None:
        progress(len(figs), len(figs), "rendered")
    if use_cache:
        _cache_write(folder, figs)
    return figs


#: zlib level of the PNGs: 3 encodes the page's figures in half the time of level 6
#: (matplotlib's and Pillow's default) for ~4 % more bytes; the pixels are the same.
PNG_COMPRESS_LEVEL = 3


def png_bytes(figure) -> bytes:
    """``figure`` as a PNG: the pixels of ``savefig(format="png")``, without its alpha
    channel when every pixel is opaque (the figures have a white face), at
    :data:`PNG_COMPRESS_LEVEL`, with no date or software stamp.

    Three bytes a pixel instead of four and the lower zlib level halve the encoding
    (~1.7 → 0.85 s CPU for the paper run's 43 figures) and make the files smaller."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from PIL import Image

    canvas = figure.canvas if isinstance(figure.canvas, FigureCanvasAgg) else \
        FigureCanvasAgg(figure)
    raw = io.BytesIO()
    figure.savefig(raw, format="rgba")  # the draw of a PNG savefig, not encoded
    drawn = canvas.renderer  # the one it drew with, at ``savefig.dpi``
    w, h = int(drawn.width), int(drawn.height)
    rgba = np.frombuffer(raw.getbuffer(), np.uint8).reshape(h, w, 4)
    opaque = bool(rgba[..., 3].min() == 255)
    img = Image.fromarray(np.ascontiguousarray(rgba[..., :3]) if opaque else rgba,
                          "RGB" if opaque else "RGBA")
    out = io.BytesIO()
    img.save(out, format="png", compress_level=PNG_COMPRESS_LEVEL,
             dpi=(drawn.dpi, drawn.dpi))
    return out.getvalue()


def figure_bytes(fig: StudyFigure, fmt: str) -> bytes:
    """The figure as PNG (:func:`png_bytes`) or SVG bytes (deterministic: no date, fixed
    hash salt)."""
    if fmt not in FORMATS:
        raise ValueError(f"format must be one of {FORMATS}, got {fmt!r}")
    with _style():
        if fmt == "png":
            return png_bytes(fig.figure)
        buf = io.BytesIO()
        fig.figure.savefig(buf, format=fmt, metadata=_METADATA[fmt])
    return buf.getvalue()


def save_figures(figs: Sequence[StudyFigure], directory: Path,
                 formats: Sequence[str] = FORMATS) -> list[Path]:
    """Write every figure as ``<name>.<fmt>`` into ``directory`` (created if needed)."""
    from cddopt.study import fsio

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for f in figs:
        for fmt in formats:
            p = directory / f"{f.name}.{fmt}"
            fsio.atomic_write(p, figure_bytes(f, fmt), durable=False)  # the one writer
            paths.append(p)
    return paths
