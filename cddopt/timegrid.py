"""The time grid of a closed-loop run: output times, fixed-step nodes, length knots.

This module owns the grid the fixed-step solvers march on (:class:`Grid`,
:func:`build_grid`) and the time helpers every solver shares: the output times, the
merging and snapping of breakpoints, the default trajectories and the last jump of the
reference.  Every output time and every breakpoint of r(t) and l(t) (and every
controller sample and co-simulation macro step) is a node, so a jump of r is never
stepped over and r is linear inside each step (docs/model.md §2.5 and §7: an adaptive
or fixed-step solver must not step over a discontinuity of the reference).  The LPV
matrices are evaluated at length knots every ``length_block`` s and interpolated to
the middle of each step (docs/model.md §7).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cddopt.errors import ParameterError
from cddopt.reduction import CBModel
from cddopt.trajectories import (
    PiecewiseLinear,
    constant_length,
    default_pulses,
    step_reference,
    varying_length,
)

__all__ = [
    "DEFAULT_LENGTH_BLOCK",
    "DEFAULT_OUTPUT_DT",
    "Grid",
    "build_grid",
    "default_trajectories",
    "jump_info",
    "merge_nodes",
    "nearest_node",
    "output_times",
    "snap",
]

#: Output (and TV) sample period, s.
DEFAULT_OUTPUT_DT: float = 1e-4
#: Length block of the fast solver: LPV matrices frozen per block, s.
DEFAULT_LENGTH_BLOCK: float = 1e-3


@dataclass(frozen=True, slots=True)
class Grid:
    """The fixed-step grid of one run (:func:`build_grid`); arrays C-contiguous.

    Per step ``s``: size ``hs[s]`` (s), start ``t_start[s]`` (s), output row written at
    its end ``rec[s]`` (−1: none), controller sample at its end ``sample_end[s]``,
    reference at its start (right value) ``r0[s]`` and end (left value) ``r1[s]`` (m),
    the feedforward force there ``f0[s]``, ``f1[s]`` (N; zeros without feedforward),
    length-knot interval ``kidx[s]`` with the position ``th0[s]`` of its start in it and
    its size ``dth[s]`` as fractions of the knot spacing.  ``group_ptr``: first step of
    each co-simulation macro step (and of each reference segment).  ``knots`` (s) and
    ``lknot`` (m): the length knots and l there; ``interp``: l varies (the LPV values are
    interpolated between knots).  ``t_out``: the output times, s.
    """

    t_out: np.ndarray
    hs: np.ndarray
    t_start: np.ndarray
    rec: np.ndarray
    sample_end: np.ndarray
    group_ptr: np.ndarray
    r0: np.ndarray
    r1: np.ndarray
    f0: np.ndarray
    f1: np.ndarray
    kidx: np.ndarray
    th0: np.ndarray
    dth: np.ndarray
    knots: np.ndarray
    lknot: np.ndarray
    interp: bool


def output_times(duration: float, output_dt: float) -> np.ndarray:
    """``0, output_dt, …, duration`` (s); the duration must be a multiple of the period."""
    n_out = max(1, int(round(duration / output_dt)))
    if abs(n_out * output_dt - duration) > 1e-9 * duration:
        raise ParameterError(f"duration {duration!r} s must be a multiple of the output "
                             f"period {output_dt!r} s")
    return np.linspace(0.0, duration, n_out + 1)


def merge_nodes(times: list[np.ndarray], duration: float) -> np.ndarray:
    """Sorted unique nodes in [0, duration]; of two times closer than 1e-9·T the one
    listed first in ``times`` is kept (breakpoints must come first, so that a jump of r
    is never moved onto a rounded output time)."""
    tol = 1e-9 * max(duration, 1e-3)
    kept = np.array([0.0, duration])
    for x in times:
        x = np.atleast_1d(np.asarray(x, dtype=float))
        x = x[(x >= 0) & (x <= duration)]
        if x.size == 0:
            continue
        kept_sorted = np.sort(kept)
        idx = np.clip(np.searchsorted(kept_sorted, x), 1, kept_sorted.size - 1)
        near = np.minimum(np.abs(x - kept_sorted[idx - 1]), np.abs(x - kept_sorted[idx]))
        new = np.unique(x[near > tol])
        if new.size:
            # drop near-duplicates among the new ones
            new = new[np.concatenate([[True], np.diff(new) > tol])]
            kept = np.concatenate([kept, new])
    return np.sort(kept)


def nearest_node(nodes: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Index of the node of the sorted ``nodes`` nearest to each of ``times``."""
    idx = np.searchsorted(nodes, times)
    idx = np.clip(idx, 1, nodes.size - 1)
    left = nodes[idx - 1]
    right = nodes[idx]
    return np.where(np.abs(times - left) <= np.abs(times - right), idx - 1, idx)


def snap(t: np.ndarray, points: np.ndarray, duration: float) -> np.ndarray:
    """Move times within 1e-9·T of one of ``points`` exactly onto it."""
    t = np.array(t, dtype=float)
    if points.size == 0:
        return t
    p = np.sort(points)
    idx = np.clip(np.searchsorted(p, t), 1, max(p.size - 1, 1)) if p.size > 1 else (
        np.zeros(t.size, dtype=int))
    for cand in ((idx - 1, idx) if p.size > 1 else (idx,)):
        near = np.abs(t - p[cand]) <= 1e-9 * max(duration, 1e-3)
        t[near] = p[cand][near]
    return t


def build_grid(t_out: np.ndarray, max_step: float, reference: PiecewiseLinear,
                length: PiecewiseLinear, length_block: float,
                sample_period: float | None = None, macro_step: float | None = None,
                feedforward=None) -> Grid:
    """The fixed-step grid: nodes at every breakpoint, sample, macro step and output
    time, each node interval split in equal steps ≤ ``max_step`` (s).

    r0, r1 are the reference's exact values at the ends of each step (every knot of a
    point-to-point profile is a node, so each step lies inside one of its cubic
    segments); the kernels interpolate r linearly inside a step, an error of at most
    ``a h²/8`` at the step's middle, a the acceleration there (measured 3.75e-8 m at
    a_max = 30 m/s², h = 100 µs: the bound is attained in the constant-acceleration
    phases, tests/test_profiles.py; on a rigid mass with exact feedforward it leaves a
    tracking error of 2.7e-8 m, tests/test_feedforward.py).  ``feedforward``:
    ``F_ff(t, side)`` (N) or ``None``; f0, f1 are its values at the ends of each step
    (linear inside a step for the mass term of a point-to-point profile: exact).
    """
    duration = float(t_out[-1])
    constant = bool(np.all(length.values == length.values[0]))
    if constant:
        knots = np.array([0.0, duration])
    else:
        n_blk = max(1, int(math.ceil(duration / length_block - 1e-9)))
        knots = merge_nodes([length.breakpoints, np.arange(n_blk + 1) * length_block],
                             duration)
    extra = [reference.breakpoints, length.breakpoints, knots]
    t_samp = t_macro = np.zeros(0)
    if sample_period is not None:
        t_samp = np.arange(0, int(math.floor(duration / sample_period + 1e-9)) + 1) * sample_period
        extra.append(t_samp)
    if macro_step is not None:
        t_macro = np.arange(0, int(math.floor(duration / macro_step + 1e-9)) + 1) * macro_step
        extra.append(t_macro)
    extra.append(t_out)
    nodes = merge_nodes(extra, duration)
    is_out = np.full(nodes.size, -1, dtype=np.int64)
    is_out[nearest_node(nodes, t_out)] = np.arange(t_out.size)
    is_samp = np.zeros(nodes.size, dtype=bool)
    if t_samp.size:
        is_samp[nearest_node(nodes, t_samp)] = True
    is_group = np.zeros(nodes.size, dtype=bool)
    bp = reference.breakpoints
    is_group[nearest_node(nodes, bp[(bp > 0) & (bp < duration)])] = True
    if t_macro.size:
        is_group[nearest_node(nodes, t_macro)] = True
    is_group[0] = True
    dt = np.diff(nodes)
    m = np.maximum(1, np.ceil(dt / max_step - 1e-9).astype(np.int64))
    hs = np.repeat(dt / m, m)
    first = np.concatenate([[0], np.cumsum(m)[:-1]])
    t_start = np.repeat(nodes[:-1], m) + (np.arange(hs.size) - np.repeat(first, m)) * hs
    last_of_node = np.cumsum(m) - 1
    rec = np.full(hs.size, -1, dtype=np.int64)
    rec[last_of_node] = is_out[1:]
    sample_end = np.zeros(hs.size, dtype=np.bool_)
    sample_end[last_of_node] = is_samp[1:]
    group_ptr = np.concatenate([first[is_group[:-1]], [hs.size]]).astype(np.int64)
    t_end = t_start + hs
    t_end[last_of_node] = nodes[1:]
    r0 = reference(t_start, "right")
    r1 = reference(t_end, "left")
    if feedforward is not None:
        f0, f1 = feedforward(t_start, "right"), feedforward(t_end, "left")
    else:
        f0 = f1 = np.zeros(hs.size)
    # length knots: every step lies inside one knot interval (knots are nodes)
    t_mid = t_start + 0.5 * hs
    kidx = np.clip(np.searchsorted(knots, t_mid) - 1, 0, knots.size - 2).astype(np.int64)
    span = knots[kidx + 1] - knots[kidx]
    th0 = (t_start - knots[kidx]) / span
    dth = hs / span
    lknot = length(knots)
    c = np.ascontiguousarray
    return Grid(c(t_out), c(hs), c(t_start), c(rec), c(sample_end), c(group_ptr),
                 c(r0, dtype=float), c(r1, dtype=float), c(f0, dtype=float),
                 c(f1, dtype=float), c(kidx), c(th0), c(dth), c(knots),
                 c(lknot, dtype=float), not constant)


def default_trajectories(beam, reference, length, duration):
    """``(reference, length)`` with the defaults filled in: l fixed at a CB model's own
    length or the default varying case of an LPV beam; a unit step for a constant
    length, else the default pulse train (docs/model.md §4)."""
    if isinstance(length, (int, float, np.floating)):
        length = constant_length(float(length))
    if length is None:
        if isinstance(beam, CBModel):
            length = constant_length(beam.length)
        else:
            length = varying_length(duration, beam.length_range)
    if reference is None:
        reference = step_reference() if length.kind == "constant" else default_pulses(duration)
    if isinstance(length, (int, float)):
        length = constant_length(length)
    return reference, length


def jump_info(reference: PiecewiseLinear, duration: float) -> tuple[float, float]:
    """Time and size of the last jump of r inside [0, duration]."""
    j = reference.jumps
    j = j[j <= duration]
    if j.size == 0:
        return 0.0, float(reference(0.0) - 0.0)
    tj = float(j[-1])
    return tj, float(reference(tj, "right") - reference(tj, "left"))

