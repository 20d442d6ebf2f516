"""Figures of the drive's loop (:mod:`cddopt.loop_metrics`): L, S and T of the sampled
loop of the fixed-length designs with every crossover, the margins and the notches; the
margins of the designs on a varying length against l.

Hooked into :func:`cddopt.study.figures.build_figures`; the same definitions as the
tables (the margins are recomputed by :func:`cddopt.loop_metrics.loop_margins_at` for
the curves, and read from the run for the margins against l).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from cddopt.drive import Drive
from cddopt.loop_metrics import _grid, loop_margins_at, sampled_loop
from cddopt.simulate import ClosedLoopModel
from cddopt.study.design import unpack_margins
from cddopt.study.figure_kit import (
    PALETTE,
    WIDEST_DEG_TICK,
    WIDEST_LINEAR_TICK,
    WIDEST_LOG_TICK,
    WIDEST_TIME_TICK,
    RadiusModels,
    StudyFigure,
    _jobs,
    _new,
    _rkey,
    fixed_suptitle,
    grid_margins,
    wrap_suptitle,
)

__all__ = ["design_loop_curves", "design_margins", "drive_loop_figure",
           "margins_against_length_figure"]

_SWEEP_ROLES = (("lti_sweep", "LTI PID"), ("lpv_interp", "interpolated LPV PID"),
                ("lpv_opt", "optimised LPV PID"))


def _describe(drive: Drive) -> str:
    if not drive.sampled:
        head = "continuous PID"
    else:
        head = (f"sampled at {1e-3 / drive.sample_period:g} kHz, "
                f"{drive.delay_samples} sample(s) of delay")
    cl = (f", current loop {drive.current_loop_bandwidth_hz:g} Hz (order "
          f"{drive.current_loop_order})" if drive.current_loop_bandwidth_hz else
          ", ideal force")
    filt = (f", low-pass {drive.lowpass.freq_hz:g} Hz" if drive.lowpass else "") + (
        f", {len(drive.notches)} notch(es)" if drive.notches else "")
    return head + cl + filt


#: Room a phase-margin label needs on the phase axis, as fractions of the axis' width (a
#: decade's share of a five-decade axis / 2.5) and height (a label's height at 6.5 pt
#: on a ~2.2 in axis, twice): closer labels would overlap.
_LABEL_ROOM = (0.08, 0.09)


def _branch_phase(cr) -> float:
    """∠L at a crossing, deg, on the branch the figure plots (-180 … 180)."""
    return cr.phase_margin_deg % 360.0 - 180.0


def _labelled(crossovers, f: np.ndarray) -> list:
    """The crossings whose PM label has room beside the labels already placed, placed
    by increasing |PM| (the smallest, the margin the title gives, always has a label)."""
    decades = math.log10(f[-1] / f[0])
    placed: list[tuple[float, float]] = []
    out = []
    for cr in sorted(crossovers, key=lambda c: abs(c.phase_margin_deg)):
        x = math.log10(cr.freq_hz / f[0]) / decades
        y = (_branch_phase(cr) + 180.0) / 360.0
        if all(abs(x - u) > _LABEL_ROOM[0] or abs(y - v) > _LABEL_ROOM[1]
               for u, v in placed):
            placed.append((x, y))
            out.append(cr)
    return out


def _plot(axes3, loop, notch_hz: list[float], gid: str, title: str) -> None:
    m = loop_margins_at(loop)
    f = _grid(loop)
    Lf = loop.response(f)
    S, T = 1.0 / (1.0 + Lf), Lf / (1.0 + Lf)
    a, b, c = axes3
    a.loglog(f, np.abs(Lf), color=PALETTE[0], gid=f"driveloop:{gid}:L")
    a.axhline(1.0, color="0.4", lw=0.8, ls=":")
    b.semilogx(f, np.degrees(np.angle(Lf)), color=PALETTE[0], lw=0.9,
               gid=f"driveloop:{gid}:phase")
    b.axhline(-180.0, color="0.4", lw=0.8, ls=":")
    b.axhline(180.0, color="0.4", lw=0.8, ls=":")
    for cr in m.crossovers:  # every 0 dB crossing
        a.plot([cr.freq_hz], [1.0], "o", color=PALETTE[1], ms=4)
        b.plot([cr.freq_hz], [_branch_phase(cr)], "o", color=PALETTE[1], ms=4)
    for k, cr in enumerate(_labelled(m.crossovers, f)):  # its PM where it has room
        b.annotate(f"{cr.phase_margin_deg:.0f}°", (cr.freq_hz, _branch_phase(cr)),
                   fontsize=6.5, color=PALETTE[1], xytext=(2, 4 if k % 2 else -9),
                   textcoords="offset points")
    if math.isfinite(m.gain_margin):
        fp = m.gain_margin_freq_hz
        a.plot([fp, fp], [1.0, 1.0 / m.gain_margin], color=PALETTE[2], lw=1.5)
        a.annotate(f"GM {m.gain_margin_db:.3g} dB", (fp, 1.0 / m.gain_margin), fontsize=7,
                   color=PALETTE[2])
    c.loglog(f, np.abs(S), color=PALETTE[1], label="|S|", gid=f"driveloop:{gid}:S")
    c.loglog(f, np.abs(T), color=PALETTE[2], label="|T|", gid=f"driveloop:{gid}:T")
    c.plot([m.m_s_freq_hz], [m.m_s], "v", color=PALETTE[1], ms=6)
    c.axhline(2.0, color=PALETTE[1], lw=0.8, ls="--")
    c.legend(loc="lower left", title=f"M_S {m.m_s:.3g}, M_T {m.m_t:.3g}", fontsize=7)
    for ax in (a, b, c):
        for fn in notch_hz:
            ax.axvline(fn, color=PALETTE[3], lw=0.9, ls="--")
        if loop.dt:
            ax.axvline(0.5 / loop.dt, color="0.3", lw=0.9, ls="-.")
    cross = ", ".join(f"{cr.freq_hz:.3g}" for cr in m.crossovers) or "none"
    a.set_title(f"{title}\n0 dB at {cross} Hz\nGM {m.gain_margin_db:.3g} dB, PM "
                f"{m.phase_margin_deg:.3g}°, delay margin {1e3 * m.delay_margin_s:.3g} ms"
                + ("" if m.stable else " — UNSTABLE"), loc="left", fontsize=8)
    a.set_ylabel("|L| [-]")
    b.set_ylabel("∠L [deg]")
    c.set_ylabel("|S|, |T| [-]")
    c.set_xlabel("frequency [Hz]")


def drive_loop_figure(results: dict[str, Any], m: RadiusModels, frame, wd: float,
                      drive: Drive) -> StudyFigure | None:
    """L, S, T of the drive's loop for each fixed-length design of radius ``m.radius``."""
    from cddopt.controllers import expand_gains, gains_at_length
    from cddopt.drive import first_mode_hz

    jobs = _jobs(results, "lti_fixed", m.radius)
    if not jobs:
        return None
    model = ClosedLoopModel(m.lpv, frame)
    w = 3.8 * len(jobs) + 0.8
    title = wrap_suptitle(f"Beam r = {m.radius * 1e3:g} mm: the drive's loop "
                          f"({_describe(drive)})", w)
    margins = grid_margins(yticks=(WIDEST_LOG_TICK, WIDEST_DEG_TICK), title_lines=3,
                           suptitle_lines=title.count("\n") + 1)
    fig, axes = _new(w, 8.0, 3, len(jobs), margins, sharex=True)
    for k, j in enumerate(jobs):
        length = float(j["fixed_length"])
        fm = first_mode_hz(m.lpv, length) if drive.scheduled_notch else None
        gains = gains_at_length(expand_gains(np.asarray(j["result"]["gains"], float),
                                             j["controller"]), length)
        loop = sampled_loop(model.plant_to_encoder(length), gains, wd, drive, length, fm)
        notch = [n.centre_hz(fm) for n in drive.notches]
        _plot(axes[:, k], loop, notch, j["job_id"], f"l = {length:.3g} m")
    fixed_suptitle(fig, title)
    return StudyFigure(f"driveloop_{_rkey(m.radius)}", "loops",
                       f"The drive's loop L, S, T, r = {m.radius * 1e3:g} mm",
                       "For each LTI PID tuned at a fixed length, the loop a drive runs "
                       "(cddopt.loop_metrics: sampled PID, delay, filters, ZOH plant with "
                       "the current loop; continuous when the study has no sample "
                       "period): |L| with every 0 dB crossing (dots) and the gain margin, "
                       "∠L with the phase margin at each crossing where its label has room "
                       "(the smallest always), |S| and |T| with M_S "
                       "(dashed: the robust limit 2); dashed verticals: notch centres, "
                       "dash-dotted: the Nyquist frequency.", fig)


def margins_against_length_figure(results: dict[str, Any], r: float) -> StudyFigure | None:
    """The margins of the designs on a varying length of radius ``r`` against l, read
    from the run (the frozen grid of each design, with its scheduled gains)."""
    rows = []
    for role, label in _SWEEP_ROLES:
        for j in _jobs(results, role, r):
            mg = design_margins(j)
            if mg is not None and mg["length"].size > 1:
                rows.append((label, mg))
    if not rows:
        return None
    title = wrap_suptitle(f"Beam r = {r * 1e3:g} mm: margins of the drive's loop along l "
                          "(frozen lengths, scheduled gains)", 7.6)
    # linear axes, untitled: a line above the top one for its offset text (``1e-3``)
    margins = grid_margins(yticks=(WIDEST_LINEAR_TICK,), xtick=WIDEST_TIME_TICK,
                           title_lines=1, suptitle_lines=title.count("\n") + 1)
    fig, axes = _new(7.6, 8.2, 5, 1, margins, sharex=True)
    panels = (("phase_margin_deg", "PM [deg]", 1.0), ("gain_margin_db", "GM [dB]", 1.0),
              ("delay_margin_s", "delay margin [ms]", 1e3), ("m_s", "M_S [-]", 1.0),
              ("last_crossover_hz", "last 0 dB crossing [Hz]", 1.0))
    for k, (label, mg) in enumerate(rows):
        ls = np.asarray(mg["length"], float)
        for ax, (key, _, scale) in zip(axes[:, 0], panels, strict=True):
            y = scale * np.asarray(mg[key], float)
            ok = np.isfinite(y)  # GM = ∞ (no phase crossover) is said, not drawn
            if np.any(ok):
                ax.plot(ls[ok], y[ok], "o-", ms=3, color=PALETTE[k], label=label,
                        gid=f"margins:{_rkey(r)}:{label}:{key}")
    axes[3, 0].axhline(2.0, color="0.3", lw=0.8, ls="--")
    if all(not np.any(np.isfinite(np.asarray(mg["gain_margin_db"], float))) for _, mg in rows):
        axes[1, 0].text(0.5, 0.5, "GM = ∞ at every length: no phase crossover with |L| < 1",
                        transform=axes[1, 0].transAxes, ha="center", fontsize=8)
    for ax, (_, ylabel, _) in zip(axes[:, 0], panels, strict=True):
        ax.set_ylabel(ylabel)
    if axes[0, 0].get_lines():
        axes[0, 0].legend(fontsize=7)
    axes[-1, 0].set_xlabel("free length l [m]")
    fixed_suptitle(fig, title)
    return StudyFigure(f"margins_vs_length_{_rkey(r)}", "gains",
                       f"Margins against l, r = {r * 1e3:g} mm",
                       "For each design on the varying length: the smallest |PM| over the "
                       "0 dB crossings, GM, delay margin, M_S (dashed: the robust limit 2) "
                       "and the last 0 dB crossing of the drive's loop frozen at each "
                       "length of its grid, with the gains scheduled there.", fig)


#: Frequencies of a drill-down curve: a log grid of this many points, plus 7 around each
#: lightly damped resonance (its peak is narrower than the log grid's step).
CURVE_POINTS = 160


def design_loop_curves(job: dict[str, Any], m: RadiusModels, frame, wd: float,
                       drive: Drive) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """The drive's loop of one design (the loop :func:`drive_loop_figure` draws) frozen
    at its fixed length, or at the shortest, middle and longest length of its radius's
    grid with its gains scheduled there: ``[(length m, f Hz, L(j2πf)), ...]`` on a grid
    of about :data:`CURVE_POINTS` frequencies (the drill-down of the design-space page)."""
    from cddopt.controllers import expand_gains, gains_at_length
    from cddopt.drive import first_mode_hz

    model = ClosedLoopModel(m.lpv, frame)
    g6 = expand_gains(np.asarray(job["result"]["gains"], float), job["controller"])
    fixed = job.get("fixed_length")
    lengths = [float(fixed)] if fixed is not None and float(fixed) >= 0 else list(m.lengths)
    # (results.h5 stores -1 for a length that varies along the trajectory)
    out = []
    for length in lengths:
        fm = first_mode_hz(m.lpv, length) if drive.scheduled_notch else None
        loop = sampled_loop(model.plant_to_encoder(length), gains_at_length(g6, length), wd,
                            drive, length, fm)
        full = _grid(loop)
        f = np.geomspace(full[0], full[-1], CURVE_POINTS)
        peaks = [fr * (1.0 + np.linspace(-3.0, 3.0, 7) * max(z, 1e-4))
                 for fr, z in loop.resonances]
        f = np.unique(np.concatenate([f, *peaks]))
        f = f[(f >= full[0]) & (f <= full[-1])]
        out.append((length, f, loop.response(f)))
    return out


def design_margins(job: dict[str, Any]) -> dict[str, np.ndarray] | None:
    """The margins of a design on its frozen length grid, as the run stored them (what
    :func:`margins_against_length_figure` draws); None without them."""
    packed = job.get("margins")
    if not (isinstance(packed, dict) and "table" in packed):
        return None
    return unpack_margins(packed)
