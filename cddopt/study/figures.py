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
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

try:
    import matplotlib as mpl
    import matplotlib.style
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
except ImportError as exc:  # pragma: no cover - matplotlib is a main dependency
    raise ImportError("figures need matplotlib (pip install 'matplotlib>=3.8')") from exc

from cddopt.chain import BeamLPV, fit_beam_lpv, midpoints, reduced_models
from cddopt.lpv import AffineLPV
from cddopt.reduction import CBModel
from cddopt.simulate import ClosedLoopModel
from cddopt.study.pipeline import beam_params, frame_params
from cddopt.study.report import TV_LIMIT
from cddopt.study.schema import Study
from cddopt.study.serialize import lpv_from_payload

__all__ = ["FORMATS", "STYLE", "RadiusModels", "StudyFigure", "build_figures",
           "figure_bytes", "frf_frequencies", "load_models", "save_figures"]

#: Formats written by :func:`save_figures`.
FORMATS: tuple[str, ...] = ("png", "svg")

#: Colours (colour-blind safe, Okabe–Ito) used in a fixed order.
PALETTE = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#F0E442",
           "#000000")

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
    "savefig.dpi": 110,
    "savefig.facecolor": "white",
    "svg.fonttype": "path",
    "svg.hashsalt": "cddopt",
    "path.simplify": True,
}

#: Metadata that replaces matplotlib's (no date, no software stamp).
_METADATA = {"png": {"Software": None}, "svg": {"Date": None, "Creator": None}}

_ROLE_LABEL = {"lti_fixed": "LTI PID (fixed length)", "lti_sweep": "LTI PID",
               "lpv_interp": "interpolated LPV PID", "lpv_opt": "optimised LPV PID"}
_ROLE_MARKER = {"lti_sweep": "o", "lpv_interp": "s", "lpv_opt": "^"}
_SWEEP_ROLES = ("lti_sweep", "lpv_interp", "lpv_opt")
_SISO_LABEL = {"ag": "a_g/F_m (gripper)", "am": "a_m/F_m (motor)"}


@contextmanager
def _style() -> Iterator[None]:
    with mpl.style.context("default"), mpl.rc_context(STYLE):
        yield


@dataclass(frozen=True)
class StudyFigure:
    """One figure of a run: ``name`` (file stem), ``section`` of the HTML page, text."""

    name: str
    section: str  # "summary" | "design" | "models" | "responses" | "gains"
    title: str
    caption: str
    figure: Figure

    def lines(self) -> dict[str, Line2D]:
        """Every data line of the figure by its ``gid``."""
        return {ln.get_gid(): ln for ax in self.figure.axes for ln in ax.get_lines()
                if ln.get_gid()}


# =========================================================================== models
@dataclass(frozen=True)
class RadiusModels:
    """What the model figures of one radius need.

    Attributes
    ----------
    radius : float
        m.
    lpv : BeamLPV
        The fitted LPV pair the designs were tuned with.
    lengths : tuple of float
        Shortest, middle and longest grid length, m.
    reduced : tuple of CBModel
        Reduced models at ``lengths``.
    lpv_source : str
        Where ``lpv`` came from: ``"results"``, ``"cache"`` or ``"refitted"``.
    """

    radius: float
    lpv: BeamLPV
    lengths: tuple[float, float, float]
    reduced: tuple[CBModel, ...]
    lpv_source: str


def _rkey(r: float) -> str:
    return f"r{r:.6g}"


def study_of(results: dict[str, Any]) -> Study:
    return Study.model_validate_json(results["meta"]["study_json"])


def three_lengths(grid: np.ndarray) -> tuple[float, float, float]:
    """Shortest, middle and longest grid length (the middle one is a grid length too)."""
    g = np.sort(np.asarray(grid, float))
    return float(g[0]), float(g[len(g) // 2]), float(g[-1])


def load_models(results: dict[str, Any], cache: Path | None = None) -> dict[float, RadiusModels]:
    """LPV and reduced models of every radius of a run (module notes for the sources).

    Raises
    ------
    ValueError
        The recomputed reduced models disagree with the frequencies stored in the run
        (the run was made by another version of the model code).
    """
    study = study_of(results)
    params = beam_params(study)
    fem, n_modes = study.model.fem, study.model.reduction.n_modes
    out: dict[float, RadiusModels] = {}
    for entry in results["models"].values():
        r = float(entry["radius"])
        grid = np.asarray(entry["grid"], float)
        lengths = three_lengths(grid)
        red = tuple(reduced_models(r, lengths, params, fem.n_elements, n_modes, fem.theory))
        idx = [int(np.argmin(np.abs(grid - l))) for l in lengths]
        stored = np.asarray(entry["reduced_hz"])[idx]
        got = np.array([m.freq_hz for m in red])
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
            if lpv is None:
                models = reduced_models(r, grid, params, fem.n_elements, n_modes, fem.theory)
                fit = study.model.fit
                off = (reduced_models(r, midpoints(grid), params, fem.n_elements, n_modes,
                                      fem.theory) if fit.basis == "auto" else None)
                lpv = fit_beam_lpv(models, fit.basis, fit.degree, fit.gain, off)[0]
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


def _new(w: float, h: float, nrows: int = 1, ncols: int = 1, **kw):
    fig = Figure(figsize=(w, h), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False, **kw)
    return fig, axes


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
    fig, axes = _new(8.0, 6.0, 2, 1, sharex=True)
    q = results["models"][_rkey(m.radius)]["quality"]
    for ax, out in zip(axes[:, 0], ("ag", "am"), strict=True):
        lpv: AffineLPV = getattr(m.lpv, out)
        for l, cb, c in zip(m.lengths, m.reduced, _length_colors(3), strict=True):
            ax.loglog(f, np.abs(cb.frf(out, f)), color=c, lw=1.5,
                      gid=f"frf:{_rkey(m.radius)}:{out}:reduced:{l:.6g}")
            ax.loglog(f, np.abs(lpv.frf(l, f)), color=c, lw=1.2, ls="--",
                      gid=f"frf:{_rkey(m.radius)}:{out}:lpv:{l:.6g}")
        qq = q[out]
        ax.set_title(f"{_SISO_LABEL[out]}\nLPV vs reduced, largest magnitude error over "
                     f"1 Hz–1 kHz: {qq['grid_frf_db_err']:.1f} dB on the grid, "
                     f"{qq['offgrid_frf_db_err']:.1f} dB between", loc="left")
        ax.set_ylabel(f"|{out[0]}_{out[1]}/F_m| [(m/s²)/N]")
    _frf_legend(axes[0, 0], m.lengths, "lower left")
    axes[-1, 0].set_xlabel("frequency [Hz]")
    axes[-1, 0].set_xlim(f[0], f[-1])
    name = f"frf_{_rkey(m.radius)}"
    fig.suptitle(f"Beam r = {m.radius * 1e3:g} mm: acceleration FRFs at three lengths")
    return StudyFigure(name, "models", f"Acceleration FRFs, r = {m.radius * 1e3:g} mm",
                       "Gripper and motor acceleration per newton of motor force at the "
                       "shortest, middle and longest grid length: the Craig–Bampton reduced "
                       "model (solid) and the fitted LPV model frozen at that length "
                       "(dashed). Paper Fig. 4.", fig)


def _frf_disp_figure(m: RadiusModels, frame) -> StudyFigure:
    f = frf_frequencies(m)
    data = displacement_frfs(m, frame, f)
    fig, axes = _new(8.0, 6.0, 2, 1, sharex=True)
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
    fig.suptitle(f"Beam r = {m.radius * 1e3:g} mm: displacement FRFs with the frame/carriage")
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
    fig, axes = _new(8.4, 2.5 * nrows + 0.6, nrows, ncols, sharex=True)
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
            text = f"fit error: ω_n {100 * err:.2g} %, ζ ±{ztext}"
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
    q = results["models"][rk]["quality"][out]
    fig.suptitle(f"Beam r = {m.radius * 1e3:g} mm, {_SISO_LABEL[out]}: poles and zeros against "
                 f"length\nlargest natural-frequency error of the LPV model "
                 f"{100 * q['grid_freq_rel_err']:.2g} % at the grid lengths, "
                 f"{100 * q['offgrid_freq_rel_err']:.2g} % between them")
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
def _jobs(results, role: str, radius: float | None = None) -> list[dict[str, Any]]:
    out = [j for j in results["jobs"].values() if j["role"] == role
           and j.get("group", "paper") == "paper"
           and (radius is None or math.isclose(j["radius"], radius)) and j.get("done")
           and "response" in j]
    return sorted(out, key=lambda j: (j["radius"], j["fixed_length"]))


def _status_text(res) -> str:
    """Empty for a converged stable design, else what went wrong, in parentheses."""
    if not res["stable"]:
        return " (unstable)"
    return "" if res["success"] else " (not converged)"


def _tv_text(res) -> str:
    def f(x):
        return f"{float(x):.3g}" if math.isfinite(float(x)) else "—"
    return f"TV1 {f(res['tv1'])}, TV2 {f(res['tv2'])}"


def _plot_response(ax, job):
    rsp, jid = job["response"], job["job_id"]
    # the encoder on top of the gripper (which rings more and would hide it)
    ax.plot(rsp["t"], rsp["encoder"], color=PALETTE[0], label="encoder x_m − x_c", zorder=3,
            gid=f"resp:{jid}:encoder")
    ax.plot(rsp["t"], rsp["x_g"], color=PALETTE[1], lw=1.0, label="gripper x_g", zorder=2,
            gid=f"resp:{jid}:x_g")
    ax.plot(rsp["t"], rsp["r"], color="black", ls="--", lw=1.0, label="reference r", zorder=4,
            gid=f"resp:{jid}:r")
    ax.set_ylabel("position [m]")


def _step_figure(results, r: float) -> StudyFigure | None:
    jobs = _jobs(results, "lti_fixed", r)
    if not jobs:
        return None
    fig, axes = _new(3.0 * len(jobs) + 1.0, 3.7, 1, len(jobs), sharey=True)
    for ax, j in zip(axes[0], jobs, strict=True):
        _plot_response(ax, j)
        ax.set_title(f"l = {j['fixed_length']:.3g} m{_status_text(j['result'])} — "
                     f"{_tv_text(j['result'])}", loc="left")
        ax.set_xlabel("time [s]")
    h, lab = axes[0, 0].get_legend_handles_labels()
    fig.legend(h, lab, loc="outside lower center", ncols=3)
    fig.suptitle(f"Beam r = {r * 1e3:g} mm: LTI PID tuned on the step at fixed lengths")
    return StudyFigure(f"step_{_rkey(r)}", "responses",
                       f"Step responses at fixed lengths, r = {r * 1e3:g} mm",
                       "Unit-step responses of the LTI PIDs tuned at each fixed length "
                       "(Table I): encoder and gripper, reference dashed.", fig)


def _sweep_figure(results, r: float) -> StudyFigure | None:
    jobs = [j for role in _SWEEP_ROLES for j in _jobs(results, role, r)]
    if not jobs:
        return None
    fig, axes = _new(3.2 * len(jobs) + 1.0, 5.0, 2, len(jobs), sharex=True, sharey="row",
                     gridspec_kw={"height_ratios": [3, 1]})
    for k, j in enumerate(jobs):
        ax, axl = axes[0, k], axes[1, k]
        _plot_response(ax, j)
        ax.set_title(f"{_ROLE_LABEL[j['role']]}{_status_text(j['result'])}\n"
                     f"{_tv_text(j['result'])}", loc="left")
        rsp = j["response"]
        axl.plot(rsp["t"], rsp["l"], color=PALETTE[2], label="free length l(t)",
                 gid=f"resp:{j['job_id']}:l")
        axl.set_xlabel("time [s]")
        axl.set_ylabel("l [m]")
    h, lab = axes[0, 0].get_legend_handles_labels()
    h2, lab2 = axes[1, 0].get_legend_handles_labels()
    fig.legend(h + h2, lab + lab2, loc="outside lower center", ncols=4)
    fig.suptitle(f"Beam r = {r * 1e3:g} mm: pulse train while the length varies")
    return StudyFigure(f"sweep_{_rkey(r)}", "responses",
                       f"Pulse-train responses with varying length, r = {r * 1e3:g} mm",
                       "Every controller tuned (or, for the interpolated schedule, evaluated) "
                       "on the varying-length trajectory: encoder and gripper, reference "
                       "dashed, the free length l(t) beneath. Paper Fig. 11.", fig)


# =========================================================================== gains
_GAIN_AXES = (("K_P", "[N/m]"), ("K_I", "[N/(m s)]"), ("K_D", "[N s/m]"))


def lpv_gain_at(gains6: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """K_P, K_I, K_D at ``lengths`` of an LPV PID, shape (3, n): K = K0 + l·K1."""
    g = np.asarray(gains6, float)
    lengths = np.asarray(lengths, float)
    return np.stack([g[2 * i] + lengths * g[2 * i + 1] for i in range(3)])


def _gains_figure(results, r: float) -> StudyFigure | None:
    interp, opt = _jobs(results, "lpv_interp", r), _jobs(results, "lpv_opt", r)
    fixed, sweep = _jobs(results, "lti_fixed", r), _jobs(results, "lti_sweep", r)
    if not (interp or opt):
        return None
    grid = np.asarray(results["models"][_rkey(r)]["grid"], float)
    lf = np.linspace(grid.min(), grid.max(), 101)
    fig, axes = _new(10.0, 3.3, 1, 3)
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
        ax.ticklabel_format(axis="y", style="sci", scilimits=(-3, 4))
    axes[0, 0].legend(loc="best")
    fig.suptitle(f"Beam r = {r * 1e3:g} mm: PID gains against length")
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
    study = json.loads(results["meta"]["study_json"])
    beam = study["plant"]["beam"]
    designs = tradeoff_designs(results)
    radii = sorted({float(j["radius"]) for j in results["jobs"].values()})
    color = {r: PALETTE[i % len(PALETTE)] for i, r in enumerate(radii)}
    fig, axes = _new(9.0, 5.2)
    ax = axes[0, 0]
    left_out, plotted = [], []
    for j in designs:
        res = j["result"]
        tv1, tv2 = float(res["tv1"]), float(res["tv2"])
        label = f"r = {j['radius'] * 1e3:g} mm, {_ROLE_LABEL[j['role']]}"
        if not (res["stable"] and math.isfinite(tv1) and math.isfinite(tv2)):
            left_out.append(f"{label}: unstable")
            continue
        ok = tv2 <= TV_LIMIT
        c = color[float(j["radius"])]
        ax.plot([tv1], [tv2], _ROLE_MARKER[j["role"]], ms=9, mec=c, mew=1.8,
                mfc=c if ok else "white", linestyle="none", gid=f"tv:{j['job_id']}")
        plotted.append((tv1, tv2))
        if not res["success"]:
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
    ax.text(0.01, TV_LIMIT, "  TV2 = 2: the paper's limit (below: meets it)", va="bottom",
            ha="left", fontsize=8, transform=ax.get_yaxis_transform())
    ax.set_xlabel("TV1 — total variation of the encoder / that of the reference [-]")
    ax.set_ylabel("TV2 — total variation of the gripper / that of the reference [-]")
    n_ok = sum(1 for p in plotted if p[1] <= TV_LIMIT)
    ax.set_title(f"{n_ok} of {len(designs)} designs meet TV2 ≤ 2 "
                 "(lower is better on both axes; ideal 1, 1)", loc="left")
    handles = [Line2D([], [], marker="o", ls="none", ms=8, color=color[r],
                      label=f"r = {r * 1e3:g} mm ({beam['density'] * math.pi * r ** 2 * beam['total_length']:.2f} kg beam)")  # noqa: E501
               for r in radii]
    handles += [Line2D([], [], marker=_ROLE_MARKER[k], ls="none", ms=8, color="0.3",
                       label=_ROLE_LABEL[k]) for k in _SWEEP_ROLES]
    handles += [Line2D([], [], marker="o", ls="none", ms=8, color="0.3",
                       label="filled: meets TV2 ≤ 2"),
                Line2D([], [], marker="o", ls="none", ms=8, mec="0.3", mfc="white",
                       label="hollow: misses TV2 ≤ 2"),
                Line2D([], [], ls="--", color="black", label="TV2 = 2 limit"),
                Line2D([], [], marker="*", ls="none", ms=10, color="0.4", label="ideal (1, 1)")]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0,
              title="colour: beam radius\nmarker: controller", alignment="left")
    if left_out:
        ax.text(0.99, 0.02, "\n".join(left_out), transform=ax.transAxes, ha="right",
                va="bottom", fontsize=7.5, color="0.25",
                bbox={"boxstyle": "round", "fc": "white", "ec": "0.7"})
    fig.suptitle("Motor (TV1) against gripper (TV2) on the varying-length trajectory")
    return StudyFigure("tradeoff", "summary", "Trade-off: TV1 against TV2",
                       "Every beam radius × controller tuned on the pulse train with varying "
                       "length. Colour is the beam radius, the marker the controller; filled "
                       "markers meet the paper's limit TV2 ≤ 2 (dashed line, shaded region). "
                       "Unstable designs are listed in the box, not plotted.", fig)


# =========================================================================== design space
_DS_MARKER = {"LTI PID": "o", "interpolated LPV PID": "s", "optimised LPV PID": "^"}


def _front_line(ax, rows, x: str, y: str, **kw) -> None:
    """The Pareto front of ``rows`` (already the front) as a staircase in ``x``/``y``."""
    pts = sorted((float(r[x]), float(r[y])) for r in rows)
    if not pts:
        return
    xs, ys = [pts[0][0]], [pts[0][1]]
    for px, py in pts[1:]:
        xs += [px, px]
        ys += [ys[-1], py]
    ax.plot(xs, ys, **kw)


def _design_space_figures(results) -> list[StudyFigure]:
    """Per trajectory of the design_space: TV1–TV2 and beam mass–TV2 with the fronts."""
    from matplotlib import colormaps

    from cddopt.study.design_space import design_rows

    study = json.loads(results["meta"]["study_json"])
    if not study.get("design_space"):
        return []
    rows = design_rows(results, study)
    radii = sorted({r["radius [m]"] for r in rows})
    cmap = colormaps["viridis"]
    color = {r: cmap(0.9 * i / max(len(radii) - 1, 1)) for i, r in enumerate(radii)}
    figs = []
    for traj in dict.fromkeys(r["trajectory"] for r in rows):
        mine = [r for r in rows if r["trajectory"] == traj]
        ok = [r for r in mine if math.isfinite(r["TV1"]) and math.isfinite(r["TV2"])]
        left_out = [f"r = {r['radius [m]'] * 1e3:g} mm, {r['controller']}: {r['status']}"
                    for r in mine if r not in ok]
        fig, axes = _new(11.0, 4.8, 1, 2)
        a, b = axes[0]
        for r in ok:
            c, mk = color[r["radius [m]"]], _DS_MARKER[r["controller"]]
            a.plot([r["TV1"]], [r["TV2"]], mk, ms=7, color=c, linestyle="none",
                   mec="black" if r["front TV1-TV2"] else c, gid=f"ds-tv:{r['job']}")
            b.plot([r["beam mass [kg]"]], [r["TV2"]], mk, ms=7, color=c, linestyle="none",
                   gid=f"ds-mass:{r['job']}")
            if math.isfinite(r["worst TV2"]):
                b.plot([r["beam mass [kg]"]] * 2, [r["TV2"], r["worst TV2"]], color=c, lw=0.8)
                b.plot([r["beam mass [kg]"]], [r["worst TV2"]], mk, ms=7, mec=c, mfc="white",
                       linestyle="none", gid=f"ds-worst:{r['job']}")
        _front_line(a, [r for r in ok if r["front TV1-TV2"]], "TV1", "TV2", color="black",
                    lw=1.0, gid="front:tv1-tv2")
        _front_line(b, [r for r in ok if r["front mass-TV2"]], "beam mass [kg]", "TV2",
                    color="black", lw=1.0, gid="front:mass-tv2")
        _front_line(b, [r for r in ok if r["front mass-worst TV2"]
                        and math.isfinite(r["worst TV2"])], "beam mass [kg]", "worst TV2",
                    color="black", lw=1.0, ls="--", gid="front:mass-worst-tv2")
        for ax in (a, b):
            ax.axhline(TV_LIMIT, color="0.3", lw=1.0, ls=":")
            ax.set_ylabel("TV2 — gripper [-]")
        a.set_xlabel("TV1 — encoder [-]")
        b.set_xlabel("beam mass ρπr²L [kg]")
        a.set_title("TV1 against TV2 (black edge: on the front)", loc="left")
        b.set_title("beam mass against TV2: nominal (filled), worst over the variations "
                    "(hollow)", loc="left", fontsize=8.5)
        handles = [Line2D([], [], marker="o", ls="none", ms=7, color=color[r],
                          label=f"r = {r * 1e3:g} mm") for r in radii]
        handles += [Line2D([], [], marker=m, ls="none", ms=7, color="0.3", label=k)
                    for k, m in _DS_MARKER.items()]
        handles += [Line2D([], [], color="black", label="Pareto front (nominal)"),
                    Line2D([], [], color="black", ls="--", label="front of the worst case"),
                    Line2D([], [], color="0.3", ls=":", label="TV2 = 2")]
        b.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0),
                 borderaxespad=0, fontsize=7.5)
        if left_out:
            more = "\n…" if len(left_out) > 12 else ""
            a.text(0.99, 0.98, "\n".join(left_out[:12]) + more, transform=a.transAxes,
                   ha="right", va="top", fontsize=6.5, color="0.25",
                   bbox={"boxstyle": "round", "fc": "white", "ec": "0.7"})
        fig.suptitle(f"Design space on trajectory {traj!r}: {len(ok)} of {len(mine)} designs "
                     "stable")
        figs.append(StudyFigure(
            f"pareto_{traj}", "design", f"Design space, trajectory {traj}: Pareto fronts",
            "Every radius (colour) × controller (marker) tuned on this trajectory. Left: motor "
            "TV1 against gripper TV2, the staircase is the non-dominated front. Right: beam "
            "mass against TV2 on the nominal plant (filled) and the worst TV2 over the plant "
            "variations (hollow, joined by a line); solid staircase: front of mass–TV2, "
            "dashed: front of mass–worst TV2. Unstable or missing designs are listed, not "
            "plotted.", fig))
    return figs


# =========================================================================== all
def build_figures(results: dict[str, Any], models: dict[float, RadiusModels] | None = None,
                  cache: Path | None = None) -> list[StudyFigure]:
    """Every figure of a run, in the order of the HTML page (module notes)."""
    with _style():
        models = models if models is not None else load_models(results, cache)
        frame = frame_params(study_of(results))
        figs = [_tradeoff_figure(results)]
        for r in sorted(models):
            m = models[r]
            figs += [_frf_figure(m, results), _frf_disp_figure(m, frame),
                     _loci_figure(m, "ag", results), _loci_figure(m, "am", results)]
        radii = sorted({float(j["radius"]) for j in results["jobs"].values()})
        for r in radii:
            figs += [f for f in (_step_figure(results, r), _sweep_figure(results, r)) if f]
        for r in radii:
            f = _gains_figure(results, r)
            if f:
                figs.append(f)
        figs += _design_space_figures(results)
        for f in figs:  # lay out once, then freeze: every save draws the same picture
            f.figure.draw_without_rendering()
            f.figure.set_layout_engine("none")
    return figs


def figure_bytes(fig: StudyFigure, fmt: str) -> bytes:
    """The figure as PNG or SVG bytes (deterministic: no date, fixed hash salt)."""
    if fmt not in FORMATS:
        raise ValueError(f"format must be one of {FORMATS}, got {fmt!r}")
    buf = io.BytesIO()
    with _style():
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
