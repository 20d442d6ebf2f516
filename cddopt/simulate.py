"""Stage 5 — closed-loop simulation: beam (LPV or Craig–Bampton) + frame/carriage + PID.

The closed loop (docs/model.md §2.5, paper Sec. III)
-------------------------------------------
State ``x = [x_beam, z_i, z_d, x_frame]`` (beam first, the PID states, the frame/
carriage last, so that the co-simulation subsystems are contiguous)::

    beam (LPV):      ẋ_ag = A_g(l) x_ag + B_g(l) F_m,   a_g = C_g(l) x_ag + D_g(l) F_m
                     ẋ_am = A_m(l) x_am + B_m(l) F_m,   a_m = C_m(l) x_am + D_m(l) F_m
                     v̇_g = a_g, ẋ_g = v_g,  v̇_m = a_m, ẋ_m = v_m   (double integrals)
    beam (reduced):  ẋ_cb = A x_cb + B F_m,  (x_g, x_m) = C_disp x_cb   (CB at one length)
    frame/carriage:  ż = A_f z + B_f F_m,  x_c = C_f z        (−F_m on the carriage)
    PID (2-DOF):     y = x_m − x_c,  e = r − y,  e_d = c r − y,
                     F_u = K_P (b r − y) + K_I z_i + K_D ω_d (e_d − z_d),  F_m = sat(F_u)
                     ż_i = e  (0 while clamped: |F_u| > F_max and e F_u > 0),
                     ż_d = ω_d (e_d − z_d)

b, c are the set-point weights (b = c = 1: the PID on the error e; c = 0: derivative
on the measurement), the clamp is the conditional-integration anti-windup of
:mod:`cddopt.controllers`, active when a force limit is set.  In every solver the
plant and frame/carriage rows are a linear map of ``[x; F_m]`` (``A_aug``) and the two
PID rows are computed explicitly from e, e_d and the clamp.

The beam and frame couple only through F_m and the encoder; the Z motion is ideal,
l(t) follows its trajectory exactly.  Everything but the three (or six) gains is
gain-independent; it is prepared once per trajectory (:class:`ClosedLoopModel`,
:class:`FastSimulator`) and reused for every gain set.

Solvers
-------
``reference``
    scipy ``solve_ivp`` (DOP853, rtol 1e-10, atol 1e-12 by default), integrated
    piecewise between the breakpoints of r(t) and l(t) (and the controller samples),
    with the LPV model re-evaluated at l(t) in every right-hand-side call (through an
    exact Chebyshev expansion of its realisation in l, checked to 1e-11 against the
    model, see ``_ChebyshevInLength``).
``fast``
    Classical RK4 with a fixed step compiled by numba (:mod:`cddopt._kernels`), all
    states (beam, PID, frame/carriage) integrated together.  Step (:func:`default_step`):
    ``h = min(100 µs, 0.65/ω_d, 0.5/ω_beam)`` with ω_beam the stiffest in-loop beam
    pole at the shortest length, i.e. 100 µs for r = 0.010, 0.012 m and 50 µs for
    r = 0.016, 0.020 m (second mode 6.0e3 and 7.8e3 rad/s); the grid is refined so that
    every output time and every breakpoint of r and l is a node (r is linear inside
    each step, jumps are never stepped over).  The LPV matrices are evaluated at
    length knots every 1 ms (``DEFAULT_LENGTH_BLOCK``) and interpolated linearly in
    time to the middle of each step (second order in the knot spacing: ≤ 3e-5 of the
    step amplitude on a sweep four times faster than the default one).  Measured
    against the reference (benchmark, four catalogue radii, step and default varying
    case): every signal within 4e-5 of the step amplitude, TV1 and TV2 within 1.5e-5.
    A force limit alone keeps this (saturated 2-DOF LPV pulses, clamp off: 1.4e-5).  While
    the anti-windup clamp switches, ż_i is discontinuous inside a step and RK4 is only
    first order there: measured 1.3e-4 of the step amplitude at the default 100 µs step
    (5e-5 at 25 µs, 1.5e-5 at 12.5 µs) on 0.05 m pulses at a varying length saturating
    half of the time (F_max = 1 kN); the tests hold such runs to 2e-4.
    The step is kept: it is what the accuracy needs (the derivative filter ω_d and the
    beam's second mode set it), and the speed comes from the kernel instead.  For the
    default loop (LPV beam with 2 modes, docs/model.md §1 frame/carriage, continuous PID) the
    loop runs as straight-line code generated for its sparsity pattern
    (:mod:`cddopt._kernelgen`, :mod:`cddopt._kernels_unrolled`) — the same operations in
    the same order as the generic CSR kernel, bitwise the same results, ~1.5 ms instead
    of ~5.3 ms for the default 2 s case (20 000 steps); other loops use the generic one.
    Before each run the loop frozen at the extreme lengths is checked: if
    ρ(A_cl)·h > 2.5 (RK4's limit is 2.78) each step is split in ``nsub`` sub-steps
    (≤ 64), beyond that the run is flagged unstable.  The gripper chain must stay in
    the same integrator as the motor chain: x_g and x_m are separate double integrals
    of a_g and a_m, and any difference in how they see F_m makes x_g drift.
``cosim``
    The paper's co-simulation: subsystem 1 (beam + PID) and subsystem 2 (frame/
    carriage) advanced separately over a fixed macro step H (default 1 ms), exchanging
    x_c and F_m through a zero-order hold; Jacobi by default (both use the values of
    the start of the macro step), Gauss–Seidel as option (frame/carriage first with the
    held F_m, then beam + controller with the frame's new x_c).  Inside a macro step each
    subsystem is integrated by RK4 with the fast step, so the error measured against
    the reference is the coupling error, O(H).

Stability
---------
A run is flagged ``stable=False`` with a reason when (i) the closed loop frozen at a
length of the run (extreme lengths) has a pole with Re > 0, (ii) the encoder or
gripper output exceeds 1e3·max|r| or becomes non-finite (the run stops; the rest of
the arrays repeat the last finite row), or (iii) the fixed step cannot be made
stable.  Arrays never contain NaN.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Literal

import numpy as np

from cddopt.chain import BeamLPV
from cddopt.controllers import ControllerOptions, expand_gains, pid_state_space
from cddopt.errors import ModelError, ParameterError
from cddopt.metrics import FrozenLoopMetrics, SimResult, frozen_loop_metrics
from cddopt.model import FrameCarriage, check_positive
from cddopt.multibody import MultibodyModel, frame_carriage_model
from cddopt.reduction import CBModel
from cddopt.solvers import SOLVERS, SOLVERS_TEXT, SolverName
from cddopt.trajectories import (
    PiecewiseLinear,
    constant_length,
    default_pulses,
    step_reference,
    varying_length,
)

__all__ = [
    "DEFAULT_LENGTH_BLOCK",
    "DEFAULT_MACRO_STEP",
    "DEFAULT_OUTPUT_DT",
    "DEFAULT_STEP",
    "ClosedLoopModel",
    "CosimSimulator",
    "FastSimulator",
    "ReferenceSimulator",
    "SolverName",
    "compile_kernels",
    "default_step",
    "make_simulator",
    "simulate_closed_loop",
]

Coupling = Literal["jacobi", "gauss-seidel"]
BeamModel = BeamLPV | CBModel
FrameModel = MultibodyModel | FrameCarriage
#: Largest RK4 step of the fast solver and the co-simulation, s (:func:`default_step`).
DEFAULT_STEP: float = 1e-4
#: Output (and TV) sample period, s.
DEFAULT_OUTPUT_DT: float = 1e-4
#: Length block of the fast solver: LPV matrices frozen per block, s.
DEFAULT_LENGTH_BLOCK: float = 1e-3
#: Co-simulation macro step, s.
DEFAULT_MACRO_STEP: float = 1e-3
#: Largest ρ(A_cl)·h accepted per RK4 (sub-)step.
RK4_RHO_H_MAX: float = 2.5
#: Largest number of sub-steps per fixed step before a run is declared unstable.
MAX_SUBSTEPS: int = 64
#: Smallest number of gain sets for which :meth:`FastSimulator.run_batch` batches.
BATCH_MIN_ROWS: int = 8
#: Divergence bound on the encoder and gripper, in multiples of max|r|.
DIVERGENCE_FACTOR: float = 1e3


# =========================================================================== model
class ClosedLoopModel:
    """Gain-independent matrices of the closed loop (module notes for the equations).

    Parameters
    ----------
    beam : BeamLPV or CBModel
        LPV beam model (``plant="lpv"``) or one Craig–Bampton model (``plant="reduced"``,
        valid at its own length only).
    frame : MultibodyModel or FrameCarriage, optional
        Configuration-independent subsystem; default docs/model.md §1 frame/carriage.
    controller : ControllerOptions, optional
        PID structure (LTI/LPV, ω_d, sampling, saturation, set-point weights b, c,
        anti-windup).

    Attributes
    ----------
    n_states : int
    n_beam : int
        States of the beam block (subsystem 1 is ``[0, n_beam + 2)``).
    iz_i, iz_d : int
        Indices of the PID states.
    c_m, c_c, c_g, c_enc : ndarray, shape (n_states,)
        Rows measuring x_m, x_c, x_g and the encoder x_m − x_c (m).
    """

    def __init__(self, beam: BeamLPV | CBModel, frame: MultibodyModel | FrameCarriage | None
                 = None, controller: ControllerOptions | None = None) -> None:
        if isinstance(frame, FrameCarriage) or frame is None:
            frame = frame_carriage_model(frame)
        if not isinstance(frame, MultibodyModel):
            raise ParameterError(f"frame must be a MultibodyModel or FrameCarriage, "
                                 f"got {type(frame).__name__}")
        if not isinstance(beam, (BeamLPV, CBModel)):
            raise ParameterError(f"beam must be a BeamLPV or CBModel, got {type(beam).__name__}")
        self.beam = beam
        self.frame = frame
        self.controller = controller or ControllerOptions()
        self.plant = "lpv" if isinstance(beam, BeamLPV) else "reduced"
        if self.plant == "lpv":
            self._ng = beam.ag.n_states
            self._nm = beam.am.n_states
            nb = self._ng + self._nm + 4
            cg = np.zeros(nb)
            cm = np.zeros(nb)
            cg[self._ng + self._nm + 1] = 1.0
            cm[self._ng + self._nm + 3] = 1.0
        else:
            nb = beam.n_states
            cg = np.asarray(beam.C_disp[0], float)
            cm = np.asarray(beam.C_disp[1], float)
        self.n_beam = nb
        self.iz_i, self.iz_d = nb, nb + 1
        self.A_f, self.B_f, self.C_f = frame.state_space()
        nf = self.A_f.shape[0]
        self.n_states = n = nb + 2 + nf
        self.n_sub1 = nb + 2
        self.c_g = np.zeros(n)
        self.c_g[:nb] = cg
        self.c_m = np.zeros(n)
        self.c_m[:nb] = cm
        self.c_c = np.zeros(n)
        self.c_c[nb + 2:] = self.C_f
        self.c_enc = self.c_m - self.c_c
        for a in ("c_g", "c_m", "c_c", "c_enc"):
            setattr(self, a, np.ascontiguousarray(getattr(self, a)))

    # ------------------------------------------------------------------ lengths
    @property
    def length_range(self) -> tuple[float, float]:
        """Lengths the beam model is valid for, m."""
        if self.plant == "lpv":
            return self.beam.length_range
        return (self.beam.length, self.beam.length)

    def check_lengths(self, lengths) -> np.ndarray:
        """Raise :class:`ParameterError` naming the value if a length is out of range."""
        arr = np.atleast_1d(np.asarray(lengths, dtype=float))
        if self.plant == "lpv":
            return self.beam.check_length(arr)
        l0 = self.beam.length
        bad = np.abs(arr - l0) > 1e-9 * max(l0, 1.0)
        if np.any(bad):
            raise ParameterError(f"length {float(arr[bad][0])!r} m: the reduced (Craig–Bampton)"
                                 f" plant is valid only at its own length {l0:g} m; use a "
                                 "constant length or the LPV plant")
        return arr

    # ------------------------------------------------------------------ matrices
    def beam_matrices(self, lengths) -> tuple[np.ndarray, np.ndarray]:
        """``A_b`` (k, n_beam, n_beam) and ``B_b`` (k, n_beam) of the beam block at ``lengths``."""
        lengths = self.check_lengths(lengths)
        k = lengths.size
        nb = self.n_beam
        A = np.zeros((k, nb, nb))
        B = np.zeros((k, nb))
        if self.plant == "reduced":
            A[:] = self.beam.A
            B[:] = self.beam.B[:, 0]
            return A, B
        ng, nm = self._ng, self._nm
        Ag, Bg, Cg, Dg = self.beam.ag.state_space_batch(lengths)
        Am, Bm, Cm, Dm = self.beam.am.state_space_batch(lengths)
        A[:, :ng, :ng] = Ag
        A[:, ng:ng + nm, ng:ng + nm] = Am
        B[:, :ng] = Bg[:, :, 0]
        B[:, ng:ng + nm] = Bm[:, :, 0]
        ivg, ixg, ivm, ixm = ng + nm, ng + nm + 1, ng + nm + 2, ng + nm + 3
        A[:, ivg, :ng] = Cg[:, 0, :]
        B[:, ivg] = Dg
        A[:, ixg, ivg] = 1.0
        A[:, ivm, ng:ng + nm] = Cm[:, 0, :]
        B[:, ivm] = Dm
        A[:, ixm, ivm] = 1.0
        return A, B

    def augmented(self, lengths) -> np.ndarray:
        """``A_aug`` (k, n, n + 1) with ``ẋ = A_aug [x; F_m]`` for all but the PID rows.

        The PID rows (``iz_i``, ``iz_d``) are zero: the solvers compute ż_i and ż_d
        from e, e_d and the anti-windup clamp (module notes), or, for a sampled-data
        controller, update the states at the samples.
        """
        Ab, Bb = self.beam_matrices(lengths)
        k = Ab.shape[0]
        n, nb = self.n_states, self.n_beam
        Aa = np.zeros((k, n, n + 1))
        Aa[:, :nb, :nb] = Ab
        Aa[:, :nb, n] = Bb
        f0 = nb + 2
        Aa[:, f0:, f0:n] = self.A_f
        Aa[:, f0:, n] = self.B_f
        return Aa

    def closed_loop(self, length: float, gains) -> tuple[np.ndarray, np.ndarray]:
        """Continuous closed loop frozen at ``length`` (no saturation, no sampling).

        ``ẋ = A_cl x + B_r r``.  A_cl does not depend on the set-point weights b, c
        (the feedback path y → F is the same); B_r does:
        ``B_r = b_F (K_P b + K_D ω_d c) + e_{z_i} + ω_d c e_{z_d}``.

        Returns
        -------
        A_cl : ndarray, shape (n, n)
        B_r : ndarray, shape (n,)
            Input vector of the reference r (m).
        """
        g6 = expand_gains(gains, self.controller.kind)
        kp, ki, kd = g6[0] + length * g6[1], g6[2] + length * g6[3], g6[4] + length * g6[5]
        wd = self.controller.derivative_omega
        bw = self.controller.setpoint_weight_p
        cw = self.controller.setpoint_weight_d
        A, bF, be = self._open_loop(float(length))
        # F = (kp b + kd wd c) r − (kp + kd wd) y + ki z_i − kd wd z_d,   y = c_enc x
        # ż_i = r − y,   ż_d = wd (c r − y − z_d)
        dF = -(kp + kd * wd) * self.c_enc
        dF[self.iz_i] += ki
        dF[self.iz_d] -= kd * wd
        A_cl = A + np.outer(bF, dF) - np.outer(be, self.c_enc)
        br = np.zeros(self.n_states)
        br[self.iz_i] = 1.0
        br[self.iz_d] = wd * cw
        B_r = bF * (kp * bw + kd * wd * cw) + br
        return A_cl, B_r

    def _open_loop(self, length: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cached gain-independent ``(A, b_F, b_e)`` of the continuous loop at ``length``."""
        cache = self.__dict__.setdefault("_ol_cache", {})
        hit = cache.get(length)
        if hit is not None:
            return hit
        wd = self.controller.derivative_omega
        Ab, Bb = self.beam_matrices([length])
        n, nb = self.n_states, self.n_beam
        A = np.zeros((n, n))
        A[:nb, :nb] = Ab[0]
        f0 = nb + 2
        A[f0:, f0:] = self.A_f
        bF = np.zeros(n)
        bF[:nb] = Bb[0]
        bF[f0:] = self.B_f
        be = np.zeros(n)
        be[self.iz_i] = 1.0
        be[self.iz_d] = wd
        A[self.iz_d, self.iz_d] = -wd
        if len(cache) < 64:
            cache[length] = (A, bF, be)
        return A, bF, be

    def gripper_states(self) -> np.ndarray:
        """Indices of the gripper chain of an LPV beam (a_g sections, v_g, x_g); empty for
        a reduced plant, whose modal states all reach the encoder."""
        if self.plant == "reduced":
            return np.zeros(0, dtype=np.int64)
        ng, nm = self._ng, self._nm
        return np.concatenate([np.arange(ng), [ng + nm, ng + nm + 1]]).astype(np.int64)

    def loop_states(self) -> np.ndarray:
        """Indices of the states that can influence the encoder (the feedback loop)."""
        if self.plant == "reduced":
            return np.arange(self.n_states)
        ng = self._ng
        keep = np.ones(self.n_states, dtype=bool)
        keep[:ng] = False
        keep[ng + self._nm:ng + self._nm + 2] = False  # v_g, x_g
        return np.nonzero(keep)[0]

    def plant_to_encoder(self, length: float) -> tuple:
        """``(A, B, C, D)`` of F_m → encoder x_m − x_c of the plant frozen at ``length``.

        The gripper chain of an LPV beam is left out (it does not reach the encoder).
        """
        Ab, Bb = self.beam_matrices([length])
        nb, nf = self.n_beam, self.A_f.shape[0]
        A = np.zeros((nb + nf, nb + nf))
        A[:nb, :nb] = Ab[0]
        A[nb:, nb:] = self.A_f
        B = np.concatenate([Bb[0], self.B_f]).reshape(-1, 1)
        C = np.concatenate([self.c_m[:nb], -self.C_f]).reshape(1, -1)
        keep = np.setdiff1d(np.arange(nb + nf), self.gripper_states())
        return A[np.ix_(keep, keep)], B[keep], C[:, keep], np.zeros((1, 1))

    def frozen_metrics(self, length: float, gains) -> FrozenLoopMetrics:
        """GM, PM, M_S, M_T and closed-loop poles at one length (python-control).

        The poles are those of the feedback loop (:meth:`loop_states`); the gripper
        chain of an LPV beam only filters F_m and keeps its open-loop poles.
        """
        g6 = expand_gains(gains, self.controller.kind)
        kp, ki, kd = g6[0] + length * g6[1], g6[2] + length * g6[3], g6[4] + length * g6[5]
        A_cl, _ = self.closed_loop(length, gains)
        keep = self.loop_states()
        return frozen_loop_metrics(A_cl[np.ix_(keep, keep)], self.plant_to_encoder(length),
                                   pid_state_space(kp, ki, kd,
                                                   self.controller.derivative_omega), length)

    def force(self, r, y, zi, zd, kp, ki, kd, saturate: bool = True):
        """2-DOF PID law (vectorised), N: ``sat(F_u)``, or F_u with ``saturate=False``.

        ``r`` reference (m), ``y`` encoder (m), ``zi``, ``zd`` the PID states.
        """
        wd = self.controller.derivative_omega
        bw = self.controller.setpoint_weight_p
        cw = self.controller.setpoint_weight_d
        f = kp * (bw * r - y) + ki * zi + kd * wd * ((cw * r - y) - zd)
        fm = self.controller.force_limit
        return np.clip(f, -fm, fm) if (fm is not None and saturate) else f

    def clamped(self, e, fu):
        """Whether the anti-windup holds z_i (vectorised): a force limit is set,
        anti-windup is on, ``|F_u| > F_max`` and ``e · F_u > 0``."""
        if not self.controller.clamping:
            return np.zeros(np.shape(fu), dtype=bool)
        fm = self.controller.force_limit
        return (np.abs(fu) > fm) & (e * fu > 0)


# =========================================================================== grid
@dataclass(frozen=True, slots=True)
class _Grid:
    t_out: np.ndarray
    hs: np.ndarray
    t_start: np.ndarray
    rec: np.ndarray
    sample_end: np.ndarray
    group_ptr: np.ndarray
    r0: np.ndarray
    r1: np.ndarray
    kidx: np.ndarray
    th0: np.ndarray
    dth: np.ndarray
    knots: np.ndarray
    lknot: np.ndarray
    interp: bool


def _output_times(duration: float, output_dt: float) -> np.ndarray:
    n_out = max(1, int(round(duration / output_dt)))
    if abs(n_out * output_dt - duration) > 1e-9 * duration:
        raise ParameterError(f"duration {duration!r} s must be a multiple of the output "
                             f"period {output_dt!r} s")
    return np.linspace(0.0, duration, n_out + 1)


def _merge_nodes(times: list[np.ndarray], duration: float) -> np.ndarray:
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


def _nearest_node(nodes: np.ndarray, times: np.ndarray) -> np.ndarray:
    idx = np.searchsorted(nodes, times)
    idx = np.clip(idx, 1, nodes.size - 1)
    left = nodes[idx - 1]
    right = nodes[idx]
    return np.where(np.abs(times - left) <= np.abs(times - right), idx - 1, idx)


def _snap(t: np.ndarray, points: np.ndarray, duration: float) -> np.ndarray:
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


def _build_grid(t_out: np.ndarray, max_step: float, reference: PiecewiseLinear,
                length: PiecewiseLinear, length_block: float,
                sample_period: float | None = None, macro_step: float | None = None
                ) -> _Grid:
    duration = float(t_out[-1])
    constant = bool(np.all(length.values == length.values[0]))
    if constant:
        knots = np.array([0.0, duration])
    else:
        n_blk = max(1, int(math.ceil(duration / length_block - 1e-9)))
        knots = _merge_nodes([length.breakpoints, np.arange(n_blk + 1) * length_block],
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
    nodes = _merge_nodes(extra, duration)
    is_out = np.full(nodes.size, -1, dtype=np.int64)
    is_out[_nearest_node(nodes, t_out)] = np.arange(t_out.size)
    is_samp = np.zeros(nodes.size, dtype=bool)
    if t_samp.size:
        is_samp[_nearest_node(nodes, t_samp)] = True
    is_group = np.zeros(nodes.size, dtype=bool)
    bp = reference.breakpoints
    is_group[_nearest_node(nodes, bp[(bp > 0) & (bp < duration)])] = True
    if t_macro.size:
        is_group[_nearest_node(nodes, t_macro)] = True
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
    # length knots: every step lies inside one knot interval (knots are nodes)
    t_mid = t_start + 0.5 * hs
    kidx = np.clip(np.searchsorted(knots, t_mid) - 1, 0, knots.size - 2).astype(np.int64)
    span = knots[kidx + 1] - knots[kidx]
    th0 = (t_start - knots[kidx]) / span
    dth = hs / span
    lknot = length(knots)
    c = np.ascontiguousarray
    return _Grid(c(t_out), c(hs), c(t_start), c(rec), c(sample_end), c(group_ptr),
                 c(r0, dtype=float), c(r1, dtype=float), c(kidx), c(th0), c(dth), c(knots),
                 c(lknot, dtype=float), not constant)


def _defaults(beam, reference, length, duration):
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


def _jump_info(reference: PiecewiseLinear, duration: float) -> tuple[float, float]:
    """Time and size of the last jump of r inside [0, duration]."""
    j = reference.jumps
    j = j[j <= duration]
    if j.size == 0:
        return 0.0, float(reference(0.0) - 0.0)
    tj = float(j[-1])
    return tj, float(reference(tj, "right") - reference(tj, "left"))


# =========================================================================== simulators
class _Simulator:
    """Common preparation of the three solvers (gain-independent)."""

    solver: str = ""

    def __init__(self, beam: BeamLPV | CBModel,
                 frame: MultibodyModel | FrameCarriage | None = None,
                 reference: PiecewiseLinear | None = None,
                 length: PiecewiseLinear | float | None = None,
                 controller: ControllerOptions | None = None,
                 duration: float = 2.0, *, output_dt: float = DEFAULT_OUTPUT_DT) -> None:
        self.duration = check_positive("duration", duration)
        self.output_dt = check_positive("output_dt", output_dt)
        if self.output_dt > self.duration:
            raise ParameterError(f"output_dt {output_dt!r} s exceeds the duration "
                                 f"{duration!r} s")
        self.model = ClosedLoopModel(beam, frame, controller)
        self.controller = self.model.controller
        self.reference, self.length = _defaults(beam, reference, length, self.duration)
        if not isinstance(self.reference, PiecewiseLinear) or not isinstance(
                self.length, PiecewiseLinear):
            raise ParameterError("reference and length must be trajectories "
                                 "(cddopt.trajectories)")
        # lengths along the run: every knot inside the run plus both ends
        kn = self.length.times[(self.length.times > 0) & (self.length.times < self.duration)]
        self.model.check_lengths(self.length(np.concatenate([[0.0, self.duration], kn])))
        ts = self.controller.sample_period
        if ts is not None and ts > self.duration:
            raise ParameterError(f"sample_period {ts!r} s exceeds the duration")
        self.reference_tv = self.reference.total_variation(self.duration)
        if self.reference_tv <= 0:
            raise ParameterError("the reference does not move in [0, duration]: TV(r) = 0")
        self.jump_time, self.jump = _jump_info(self.reference, self.duration)
        self.t = _snap(_output_times(self.duration, self.output_dt),
                       np.concatenate([self.reference.breakpoints, self.length.breakpoints]),
                       self.duration)
        self.r = self.reference(self.t, "right")
        self.l = self.length(self.t)
        for a in (self.t, self.r, self.l):  # shared by every result: read-only
            a.setflags(write=False)
        self.bound = DIVERGENCE_FACTOR * max(float(np.max(np.abs(self.r))), 1e-6)
        ends = self.length(np.concatenate([[0.0, self.duration], kn]))
        self._check_lengths_at = np.unique([ends.min(), ends.max()])
        # states inside the feedback loop (the gripper chain of the LPV beam is an
        # output filter: its poles are open-loop, it is left out of the check)
        self._loop_states = self.model.loop_states()

    # ------------------------------------------------------------------ helpers
    def _frozen_check(self, gains6: np.ndarray) -> tuple[float, str]:
        """ρ(A_cl) max over the checked lengths, and an instability reason ('' if none)."""
        rho = 0.0
        reason = ""
        for length in self._check_lengths_at:
            A_cl, _ = self.model.closed_loop(float(length), gains6[0::2] if
                                             self.controller.kind == "lti" else gains6)
            A_cl = A_cl[self._loop_states][:, self._loop_states]
            ev = np.linalg.eigvals(A_cl)
            if not np.all(np.isfinite(ev)):
                return math.inf, f"closed loop at l = {length:g} m is not finite"
            rho = max(rho, float(np.max(np.abs(ev))))
            mr = float(np.max(ev.real))
            if mr > 1e-9 * max(rho, 1.0) and not reason:
                reason = (f"closed loop frozen at l = {length:g} m is unstable: pole with "
                          f"Re = {mr:.4g} rad/s")
        return rho, reason

    def _result(self, out: np.ndarray, status: int, n_done: int, reason: str,
                info: dict) -> SimResult:
        from cddopt._kernels import STATUS_BOUND, STATUS_NONFINITE

        stable = not reason
        if status != 0 or n_done < out.shape[0]:
            k = max(n_done, 1)
            t_bad = float(self.t[min(k, self.t.size - 1)])
            if status == STATUS_BOUND:
                why = (f"diverged: encoder or gripper exceeded {DIVERGENCE_FACTOR:g} x max|r| "
                       f"at t = {t_bad:.4g} s")
            elif status == STATUS_NONFINITE:
                why = f"diverged: non-finite state at t = {t_bad:.4g} s"
            else:
                why = f"stopped at t = {t_bad:.4g} s"
            out[k:] = out[k - 1]
            reason = f"{reason}; {why}" if reason else why
            stable = False
        if not np.all(np.isfinite(out)):
            bad = ~np.isfinite(out)
            out[bad] = 0.0
            stable = False
            reason = reason or "non-finite values"
        cols = np.ascontiguousarray(out.T)  # one copy; the fields are read-only views
        cols.setflags(write=False)
        return SimResult(
            t=self.t, r=self.r, l=self.l, x_m=cols[0], x_c=cols[1], x_g=cols[2],
            encoder=cols[3], F_m=cols[4], z_i=cols[5],
            stable=stable, reason=reason, reference_tv=self.reference_tv,
            reference_jump_time=self.jump_time, reference_jump=self.jump,
            solver=self.solver, info=info, force_limit=self.controller.force_limit)

    def frozen_metrics(self, gains) -> FrozenLoopMetrics | None:
        """Frequency-domain metrics if the length is constant, else ``None``."""
        if self.length.kind != "constant" and not np.all(
                self.length.values == self.length.values[0]):
            return None
        return self.model.frozen_metrics(float(self.length.values[0]), gains)

    def inputs(self) -> dict:
        """Description of the run's inputs (for reports and JSON)."""
        return {"plant": self.model.plant, "radius": float(self.model.beam.radius),
                "controller": self.controller.as_dict(), "reference": self.reference.describe(),
                "length": self.length.describe(), "duration": self.duration,
                "output_dt": self.output_dt, "solver": self.solver}


class _FixedStep(_Simulator):
    def __init__(self, *args, max_step: float = DEFAULT_STEP,
                 length_block: float = DEFAULT_LENGTH_BLOCK,
                 macro_step: float | None = None, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.max_step = check_positive("max_step", max_step)
        self.length_block = check_positive("length_block", length_block)
        self.grid = _build_grid(self.t, self.max_step, self.reference, self.length,
                                self.length_block, self.controller.sample_period, macro_step)
        Aa = self.model.augmented(self.grid.lknot)
        mask = np.any(Aa != 0.0, axis=0)
        rows, cols = np.nonzero(mask)
        self.indptr = np.ascontiguousarray(
            np.searchsorted(rows, np.arange(self.model.n_states + 1)), dtype=np.int64)
        self.indices = np.ascontiguousarray(cols, dtype=np.int64)
        self.vals = np.ascontiguousarray(Aa[:, rows, cols], dtype=float)
        self.h_max = float(self.grid.hs.max())
        self.n_steps = int(self.grid.hs.size)
        ts = self.controller.sample_period
        self._ts = float(ts) if ts is not None else 0.0
        self._ad = math.exp(-self.controller.derivative_omega * ts) if ts is not None else 0.0
        self._fmax = float(self.controller.force_limit or 0.0)
        self._bw = float(self.controller.setpoint_weight_p)
        self._cw = float(self.controller.setpoint_weight_d)
        self._clamp = bool(self.controller.clamping)
        self._x0 = np.zeros(self.model.n_states)
        nz = np.nonzero(self.model.c_enc)[0]
        self._enc_idx = np.ascontiguousarray(nz, dtype=np.int64)
        self._enc_val = np.ascontiguousarray(self.model.c_enc[nz], dtype=float)
        rows_o = np.vstack([self.model.c_m, self.model.c_c, self.model.c_g])
        ro, co = np.nonzero(rows_o)
        self._optr = np.ascontiguousarray(np.searchsorted(ro, np.arange(4)), dtype=np.int64)
        self._oidx = np.ascontiguousarray(co, dtype=np.int64)
        self._oval = np.ascontiguousarray(rows_o[ro, co], dtype=float)

    def _substeps(self, gains6: np.ndarray) -> tuple[int, str, float]:
        rho, reason = self._frozen_check(gains6)
        if not math.isfinite(rho):
            return 0, reason, rho
        nsub = max(1, int(math.ceil(rho * self.h_max / RK4_RHO_H_MAX - 1e-12)))
        if nsub > MAX_SUBSTEPS:
            why = (f"fixed step too large for this loop: rho(A_cl)*h = {rho * self.h_max:.3g}"
                   f" needs {nsub} > {MAX_SUBSTEPS} sub-steps")
            return 0, f"{reason}; {why}" if reason else why, rho
        return nsub, reason, rho

    def _failed(self, reason: str, info: dict) -> SimResult:
        out = np.zeros((self.t.size, 6))
        return self._result(out, 0, self.t.size, reason, info)


class FastSimulator(_FixedStep):
    """Compiled fixed-step RK4 closed-loop simulator; prepare once, run many gain sets.

    Parameters
    ----------
    beam : BeamLPV or CBModel
        ``plant="lpv"`` or ``plant="reduced"`` (constant length only).
    frame : MultibodyModel or FrameCarriage, optional
        Default docs/model.md §1 frame/carriage.
    reference : PiecewiseLinear, optional
        r(t), m; default: unit step for a constant length, else the default pulse train.
    length : PiecewiseLinear or float, optional
        l(t), m; default: the default varying case for an LPV beam, the model's own
        length for a CB beam.
    controller : ControllerOptions, optional
        Default continuous LTI PID, ω_d = 2π·1000 rad/s.
    duration : float
        T, s (default 2).
    output_dt : float
        Output and TV sample period, s (default 1e-4); T must be a multiple of it.
    max_step : float, optional
        Largest RK4 step, s (default :func:`default_step`: 100 µs for r ≤ 0.012 m,
        50 µs for r ≥ 0.016 m).
    length_block : float
        Spacing of the length knots at which the LPV matrices are evaluated, s (default
        1 ms); the values are interpolated linearly to the middle of each step.
    kernel : {"auto", "generic"}
        ``"auto"`` (default): the unrolled kernel of :mod:`cddopt._kernels_unrolled`
        when one is shipped for this loop's sparsity pattern, else the generic CSR
        kernel; ``"generic"``: always the generic one (same results bit for bit,
        slower; for checks).

    Notes
    -----
    :meth:`run` costs one eigenvalue check per extreme length of the trajectory plus
    the compiled loop; everything else is prepared in the constructor.  The first
    call compiles (or loads from numba's cache) the kernel.

    Kernels: the generic kernel (:func:`cddopt._kernels.closed_loop_kernel`) reads the
    pattern of ``A_aug`` from CSR arrays.  For the default closed loop (LPV beam with
    2 modes, docs/model.md §1 frame/carriage, continuous PID, any ω_d, force limit, set-point
    weights, anti-windup, gains, radius or trajectory) :meth:`run` uses a kernel
    generated for that pattern
    (:mod:`cddopt._kernelgen`): straight-line code on scalar locals performing the same
    floating-point operations in the same order, so the results are bitwise those of
    the generic kernel, 3-4× faster (default case, r = 0.012 m: ~1.5 ms kernel, ~2 ms
    per :meth:`run`, against 5.3 / 5.8 ms).  :attr:`kernel` names the one in use, and
    ``info["kernel"]`` of each result.

    Examples
    --------
    >>> from cddopt.chain import build_lpv, length_grid, reduced_models
    >>> lpv = build_lpv(reduced_models(0.012, length_grid(5), n_elements=20))
    >>> sim = FastSimulator(lpv, duration=0.2, max_step=5e-5)
    >>> res = sim.run([3e5, 1e6, 3e3])
    >>> res.stable, res.t.size
    (True, 2001)
    """

    solver = "fast"

    def __init__(self, beam: BeamModel, frame: FrameModel | None = None,
                 reference: PiecewiseLinear | None = None,
                 length: PiecewiseLinear | float | None = None,
                 controller: ControllerOptions | None = None, duration: float = 2.0, *,
                 output_dt: float = DEFAULT_OUTPUT_DT,
                 max_step: float | None = None,
                 length_block: float = DEFAULT_LENGTH_BLOCK,
                 kernel: Literal["auto", "generic"] = "auto") -> None:
        if kernel not in ("auto", "generic"):
            raise ParameterError(f"kernel must be 'auto' or 'generic', got {kernel!r}")
        if max_step is None:
            max_step = default_step(ClosedLoopModel(beam, frame, controller))
        super().__init__(beam, frame, reference, length, controller, duration,
                         output_dt=output_dt, max_step=max_step, length_block=length_block)
        # Kinematic rows (ẋ_i = x_j with coefficient exactly 1 at every knot) bypass the
        # CSR product.  (The gripper chain stays inside the RK4 loop: integrating it
        # separately, even exactly, with another approximation of F_m than the motor
        # chain sees breaks the consistency of the two double integrals: x_g drifts.)
        n = self.model.n_states
        rows = np.repeat(np.arange(n), np.diff(self.indptr))
        cnt = np.bincount(rows, minlength=n)
        unit = np.array([i for i in range(n) if cnt[i] == 1
                         and np.all(self.vals[:, self.indptr[i]] == 1.0)
                         and self.indices[self.indptr[i]] < n], dtype=np.int64)
        self._unit_rows = np.ascontiguousarray(unit)
        self._unit_cols = np.ascontiguousarray(self.indices[self.indptr[unit]], dtype=np.int64)
        keep = ~np.isin(rows, unit)
        self.indices = np.ascontiguousarray(self.indices[keep])
        self.vals = np.ascontiguousarray(self.vals[:, keep])
        self.indptr = np.ascontiguousarray(np.searchsorted(rows[keep], np.arange(n + 1)),
                                           dtype=np.int64)
        self._unrolled = self._match_unrolled() if kernel == "auto" else None

    def pattern(self) -> dict[str, object]:
        """The sparsity pattern of this prepared loop, as plain data (ints, floats, tuples).

        Number of states ``n``, the (row, column) of every product term of
        ``ẋ = A_aug [x; F_m; e]`` in CSR order (``rows``, ``cols``), the kinematic rows
        (``unit_rows``, ``unit_cols``), the encoder and output rows (index, coefficient;
        ``enc``, ``outs``), the PID state indices (``iz_i``, ``iz_d``).  The unrolled
        kernels are generated from it (:mod:`cddopt._kernelgen`) and matched against it.
        """
        n = int(self.model.n_states)
        rows = np.repeat(np.arange(n), np.diff(self.indptr))
        outs = tuple(
            tuple((int(self._oidx[k]), float(self._oval[k]))
                  for k in range(int(self._optr[q]), int(self._optr[q + 1])))
            for q in range(3))
        return {
            "n": n,
            "rows": tuple(int(i) for i in rows),
            "cols": tuple(int(j) for j in self.indices),
            "unit_rows": tuple(int(i) for i in self._unit_rows),
            "unit_cols": tuple(int(j) for j in self._unit_cols),
            "enc": tuple((int(i), float(v)) for i, v in zip(self._enc_idx, self._enc_val,
                                                             strict=True)),
            "outs": outs,
            "iz_i": int(self.model.iz_i),
            "iz_d": int(self.model.iz_d),
        }

    def _match_unrolled(self) -> tuple[str, object, np.ndarray] | None:
        """``(name, kernel, values)`` of the shipped unrolled kernel whose pattern
        contains this loop's (:mod:`cddopt._kernelgen`), or ``None`` (generic kernel).

        Applies to a continuous controller with the same states, kinematic rows, encoder
        and output rows; every product term of this loop must be one of the kernel's
        (the kernel's other terms get the value 0).
        """
        if self.controller.sample_period is not None:
            return None
        try:
            from cddopt import _kernels_unrolled as U
        except ImportError:  # only while the module is being generated
            return None
        mine = self.pattern()
        same = ("n", "unit_rows", "unit_cols", "enc", "outs", "iz_i", "iz_d")
        for name, pat in U.PATTERNS.items():
            if any(mine[k] != pat[k] for k in same):
                continue
            pos = {rc: k for k, rc in enumerate(zip(pat["rows"], pat["cols"], strict=True))}
            idx = [pos.get(rc, -1) for rc in zip(mine["rows"], mine["cols"], strict=True)]
            if min(idx, default=0) < 0:
                continue
            vals = np.zeros((self.vals.shape[0], len(pos)))
            vals[:, idx] = self.vals
            return name, U.KERNELS[name], np.ascontiguousarray(vals)
        return None

    @property
    def kernel(self) -> str:
        """Kernel :meth:`run` uses: ``"unrolled:<pattern>"`` or ``"generic"``."""
        return f"unrolled:{self._unrolled[0]}" if self._unrolled is not None else "generic"

    def run(self, gains: np.ndarray | list[float]) -> SimResult:
        """Simulate with ``gains`` (3 for LTI, 6 for LPV; SI units) → :class:`SimResult`."""
        from cddopt._kernels import closed_loop_kernel

        g6 = expand_gains(gains, self.controller.kind)
        g = self.grid
        out = np.zeros((self.t.size, 6))
        nsub, reason, rho = self._substeps(g6)
        info = {"max_step": self.h_max, "n_steps": self.n_steps,
                "substeps": nsub, "rho_h": rho * self.h_max,
                "length_knots": int(g.knots.size), "kernel": self.kernel}
        if nsub == 0:
            return self._failed(reason, info)
        if self._unrolled is not None:
            status, n_done = self._unrolled[1](
                self._x0, g.hs, g.kidx, g.th0, g.dth, g.r0, g.r1, nsub, g.rec,
                self._unrolled[2], g.lknot, g.interp, g6,
                float(self.controller.derivative_omega), self._fmax, self._bw, self._cw,
                self._clamp, self.bound, out)
            return self._result(out, int(status), int(n_done), reason, info)
        status, n_done = closed_loop_kernel(
            self._x0, g.hs, g.kidx, g.th0, g.dth, g.r0, g.r1, nsub, g.rec, g.sample_end,
            self.indptr, self.indices, self.vals, self._unit_rows, self._unit_cols, g.lknot,
            g.interp, self._enc_idx, self._enc_val, self._optr, self._oidx, self._oval, g6,
            float(self.controller.derivative_omega), self._fmax,
            self.controller.sample_period is not None, self.model.iz_i,
            self.model.iz_d, self._ad, self._ts, self._bw, self._cw, self._clamp, self.bound,
            out)
        return self._result(out, int(status), int(n_done), reason, info)


    def run_batch(self, gains: np.ndarray) -> list[SimResult]:
        """Simulate several gain sets in one compiled pass (e.g. a finite-difference
        Jacobian): ``gains`` shape (k, 3) or (k, 6) → ``k`` results, each identical to
        :meth:`run` of that row (same grid; the number of RK4 sub-steps is the largest
        any row needs).  The gain-independent data are read once per step for all rows
        and the inner loops run over the rows.  Measured with the generic kernel
        (r = 0.012 m, default case): 3.7 ms per row for 16 rows against 6 ms for
        :meth:`run`; below ``BATCH_MIN_ROWS`` = 8 rows the batch is slower and the rows
        are run one by one.  When :meth:`run` uses an unrolled kernel (:attr:`kernel`,
        ~1.5 ms per run) the rows are always run one by one, which is faster.
        """
        from cddopt._kernels import closed_loop_batch_kernel

        G = np.atleast_2d(np.asarray(gains, dtype=float))
        if G.shape[0] < BATCH_MIN_ROWS or self._unrolled is not None:
            return [self.run(row) for row in G]
        g6 = np.ascontiguousarray(np.stack([expand_gains(row, self.controller.kind)
                                            for row in G]))
        checks = [self._substeps(row) for row in g6]
        results: list[SimResult | None] = [None] * len(g6)
        ok = [i for i, (nsub, _, _) in enumerate(checks) if nsub > 0]
        g = self.grid
        for i, (nsub, reason, _rho) in enumerate(checks):
            if nsub == 0:
                results[i] = self._failed(reason, {"max_step": self.h_max,
                                                   "n_steps": self.n_steps, "substeps": 0})
        if ok:
            nsub = max(checks[i][0] for i in ok)
            out = np.zeros((len(ok), self.t.size, 6))
            status = np.zeros(len(ok), dtype=np.int64)
            n_done = np.zeros(len(ok), dtype=np.int64)
            closed_loop_batch_kernel(
                self._x0, g.hs, g.kidx, g.th0, g.dth, g.r0, g.r1, nsub, g.rec, g.sample_end,
                self.indptr, self.indices, self.vals, self._unit_rows, self._unit_cols,
                g.lknot, g.interp, self._enc_idx, self._enc_val, self._optr, self._oidx,
                self._oval, np.ascontiguousarray(g6[ok]),
                float(self.controller.derivative_omega), self._fmax,
                self.controller.sample_period is not None, self.model.iz_i, self.model.iz_d,
                self._ad, self._ts, self._bw, self._cw, self._clamp, self.bound, out, status,
                n_done)
            for q, i in enumerate(ok):
                _, reason, rho = checks[i]
                info = {"max_step": self.h_max, "n_steps": self.n_steps, "substeps": nsub,
                        "rho_h": rho * self.h_max, "length_knots": int(g.knots.size),
                        "batch": len(ok)}
                results[i] = self._result(out[q], int(status[q]), int(n_done[q]), reason,
                                          info)
        return results  # type: ignore[return-value]


def default_step(model: ClosedLoopModel) -> float:
    """Default RK4 step of the fast solver, s: ``min(100 µs, 0.65/ω_d, 0.5/ω_beam)``.

    ω_d is the derivative-filter corner (rad/s) and ω_beam the modulus of the
    stiffest in-loop beam pole at the shortest length of the model (its second mode).
    The grid uses the largest step ≤ this value that divides the 100 µs output period:
    100 µs for r = 0.010 and 0.012 m, 50 µs for r = 0.016 m (ω_beam = 6.0e3 rad/s)
    and r = 0.020 m (7.8e3 rad/s).  Measured against the reference (benchmark): every
    signal within 4e-5 of the step amplitude, TV1 and TV2 within 1.5e-5.
    """
    Ab, _ = model.beam_matrices([model.length_range[0]])
    keep = model.loop_states()
    keep = keep[keep < model.n_beam]
    w_beam = float(np.max(np.abs(np.linalg.eigvals(Ab[0][np.ix_(keep, keep)]))))
    beam_limit = 0.5 / w_beam if w_beam > 0 else math.inf
    return min(DEFAULT_STEP, 0.65 / float(model.controller.derivative_omega), beam_limit)


class CosimSimulator(_FixedStep):
    """The paper's co-simulation (module notes); same interface as :class:`FastSimulator`.

    Parameters
    ----------
    macro_step : float
        H, s (default 1 ms): exchange period of x_c and F_m (zero-order hold).
    coupling : {"jacobi", "gauss-seidel"}
        Jacobi (default): both subsystems use the exchanged values of the start of the
        macro step; Gauss–Seidel: the frame/carriage first (F_m of the start of the
        macro step), then beam + controller with the new x_c.
    """

    solver = "cosim"

    def __init__(self, beam: BeamModel, frame: FrameModel | None = None,
                 reference: PiecewiseLinear | None = None,
                 length: PiecewiseLinear | float | None = None,
                 controller: ControllerOptions | None = None, duration: float = 2.0, *,
                 output_dt: float = DEFAULT_OUTPUT_DT,
                 max_step: float | None = None,
                 length_block: float = DEFAULT_LENGTH_BLOCK,
                 macro_step: float = DEFAULT_MACRO_STEP, coupling: Coupling = "jacobi") -> None:
        macro_step = check_positive("macro_step", macro_step)
        if coupling not in ("jacobi", "gauss-seidel"):
            raise ParameterError(f"coupling must be 'jacobi' or 'gauss-seidel', got {coupling!r}")
        if controller is not None and controller.sample_period is not None:
            raise ParameterError("the co-simulation supports a continuous controller only")
        if max_step is None:
            max_step = default_step(ClosedLoopModel(beam, frame, controller))
        super().__init__(beam, frame, reference, length, controller, duration,
                         output_dt=output_dt, max_step=min(max_step, macro_step),
                         length_block=length_block, macro_step=macro_step)
        self.macro_step = macro_step
        self.coupling = coupling

    def run(self, gains: np.ndarray | list[float]) -> SimResult:
        from cddopt._kernels import cosim_kernel

        g6 = expand_gains(gains, self.controller.kind)
        nsub, reason, rho = self._substeps(g6)
        info = {"max_step": self.h_max, "n_steps": self.n_steps, "substeps": nsub,
                "macro_step": self.macro_step, "coupling": self.coupling}
        if nsub == 0:
            return self._failed(reason, info)
        g = self.grid
        out = np.zeros((self.t.size, 6))
        status, n_done = cosim_kernel(
            self._x0, g.hs, g.kidx, g.th0, g.dth, g.r0, g.r1, nsub, g.rec, g.group_ptr,
            self.indptr, self.indices, self.vals, g.lknot, g.interp, self.model.c_enc,
            self.model.c_m, self.model.c_c, self.model.c_g, g6,
            float(self.controller.derivative_omega),
            self._fmax, self.model.iz_i, self.model.iz_d, self.model.n_sub1,
            self.coupling == "gauss-seidel", self._bw, self._cw, self._clamp, self.bound, out)
        return self._result(out, int(status), int(n_done), reason, info)

    def inputs(self) -> dict:
        return {**super().inputs(), "macro_step": self.macro_step, "coupling": self.coupling}


class _ChebyshevInLength:
    """``A_aug(l)`` through a Chebyshev expansion of every non-zero entry over [lo, hi].

    The fitted laws of the LPV model are polynomials (or smooth power laws) in l, and so
    are the entries of its realisation; 40 Chebyshev nodes represent them to rounding
    error.  The expansion is checked at 64 off-node lengths against the model itself
    (largest error ≤ 1e-11 of each entry's magnitude, else :class:`ModelError`), so the
    reference solver still evaluates the LPV model at l(t), only ~20× faster than
    rebuilding the realisation in every right-hand-side call.
    """

    def __init__(self, model: ClosedLoopModel, lo: float, hi: float, n_nodes: int = 40):
        from numpy.polynomial import chebyshev as C

        self.lo, self.hi = float(lo), float(hi)
        if self.hi <= self.lo:
            self.hi = self.lo + 1e-9
        k = np.arange(n_nodes)
        xn = np.cos(np.pi * (k + 0.5) / n_nodes)
        A = model.augmented(self._to_l(xn))
        self.shape = A.shape[1:]
        flat = A.reshape(n_nodes, -1)
        self.nz = np.nonzero(np.any(flat != 0, axis=0))[0]
        self.coef = C.chebfit(xn, flat[:, self.nz], n_nodes - 1)
        rng = np.random.default_rng(0)
        lt = rng.uniform(self.lo, self.hi, 64)
        exact = model.augmented(lt).reshape(64, -1)[:, self.nz]
        approx = C.chebval(self._to_x(lt), self.coef).T
        scale = np.max(np.abs(flat[:, self.nz]), axis=0)
        err = float(np.max(np.abs(approx - exact) / np.maximum(scale, 1e-300)))
        if err > 1e-11:
            raise ModelError(f"Chebyshev representation of the LPV model in l is not exact "
                             f"(relative error {err:.2e}); the length range is too wide")
        self.max_rel_err = err

    def _to_l(self, x):
        return self.lo + (np.asarray(x) + 1.0) * 0.5 * (self.hi - self.lo)

    def _to_x(self, l):
        return 2.0 * (np.asarray(l) - self.lo) / (self.hi - self.lo) - 1.0

    def __call__(self, l: float) -> np.ndarray:
        from numpy.polynomial import chebyshev as C

        x = min(max(2.0 * (l - self.lo) / (self.hi - self.lo) - 1.0, -1.0), 1.0)
        out = np.zeros(int(np.prod(self.shape)))
        out[self.nz] = C.chebval(x, self.coef)
        return out.reshape(self.shape)


class ReferenceSimulator(_Simulator):
    """Tight-tolerance ``solve_ivp`` yardstick (module notes); same interface.

    Parameters
    ----------
    method : str
        ``solve_ivp`` method (default ``"DOP853"``).
    rtol, atol : float
        Tolerances (default 1e-10, 1e-12; rtol must be ≤ 1e-9).
    """

    solver = "reference"

    def __init__(self, beam: BeamModel, frame: FrameModel | None = None,
                 reference: PiecewiseLinear | None = None,
                 length: PiecewiseLinear | float | None = None,
                 controller: ControllerOptions | None = None, duration: float = 2.0, *,
                 output_dt: float = DEFAULT_OUTPUT_DT,
                 method: str = "DOP853", rtol: float = 1e-10, atol: float = 1e-12) -> None:
        super().__init__(beam, frame, reference, length, controller, duration,
                         output_dt=output_dt)
        if not (0 < rtol <= 1e-9):
            raise ParameterError(f"the reference solver needs 0 < rtol <= 1e-9, got {rtol!r}")
        self.method, self.rtol, self.atol = method, float(rtol), float(atol)
        bps = [self.reference.breakpoints, self.length.breakpoints]
        ts = self.controller.sample_period
        if ts is not None:
            bps.append(np.arange(0, int(math.floor(self.duration / ts + 1e-9)) + 1) * ts)
        self.nodes = _merge_nodes(bps, self.duration)
        self._constant = bool(np.all(self.length.values == self.length.values[0]))
        self._aug_cache: dict[float, np.ndarray] = {}
        self._cheb = None
        if self._constant:
            self._aug_cache[float(self.length.values[0])] = self.model.augmented(
                [float(self.length.values[0])])[0]
        else:
            self._cheb = _ChebyshevInLength(self.model, self._check_lengths_at[0],
                                            self._check_lengths_at[-1])

    def _aug(self, l: float) -> np.ndarray:
        a = self._aug_cache.get(l)
        if a is None:
            if self._cheb is not None:
                return self._cheb(l)
            a = self.model.augmented(np.array([min(max(l, self.model.length_range[0]),
                                                   self.model.length_range[1])]))[0]
        return a

    def run(self, gains: np.ndarray | list[float]) -> SimResult:
        from scipy.integrate import solve_ivp

        g6 = expand_gains(gains, self.controller.kind)
        _, reason = self._frozen_check(g6)
        m = self.model
        n = m.n_states
        wd = self.controller.derivative_omega
        fm = self.controller.force_limit
        bw = self.controller.setpoint_weight_p
        cw = self.controller.setpoint_weight_d
        clamp = self.controller.clamping
        sampled = self.controller.sample_period is not None
        ts = self.controller.sample_period or 0.0
        ad = math.exp(-wd * ts) if sampled else 0.0
        x = np.zeros(n)
        states = np.zeros((self.t.size, n))
        t_tol = 1e-9 * max(self.duration, 1e-3)
        n_rhs = 0
        fhold = 0.0
        status_reason = ""
        samples = set()
        if sampled:
            samp = np.arange(0, int(math.floor(self.duration / ts + 1e-9)) + 1) * ts
            samples = set(_nearest_node(self.nodes, samp).tolist())
        fh_at_out = np.zeros(self.t.size)

        def gains_at(l):
            return g6[0] + l * g6[1], g6[2] + l * g6[3], g6[4] + l * g6[5]

        def sample(t, r, x):
            """Controller sample at t (r right-continuous): update x in place, → F held."""
            kp, ki, kd = gains_at(float(self.length(t)))
            y = float(m.c_enc @ x)
            fu = float(m.force(r, y, x[m.iz_i], x[m.iz_d], kp, ki, kd, saturate=False))
            f = float(m.force(r, y, x[m.iz_i], x[m.iz_d], kp, ki, kd))
            if not m.clamped(r - y, fu):
                x[m.iz_i] += ts * (r - y)
            x[m.iz_d] = ad * x[m.iz_d] + (1 - ad) * (cw * r - y)
            return f

        for k in range(self.nodes.size - 1):
            a, b = float(self.nodes[k]), float(self.nodes[k + 1])
            ra = float(self.reference(a, "right"))
            rb = float(self.reference(b, "left"))
            if sampled and k in samples:
                fhold = sample(a, ra, x)

            def rhs(t, xx, a=a, b=b, ra=ra, rb=rb, fhold=fhold):
                nonlocal n_rhs
                n_rhs += 1
                l = float(self.length(t)) if not self._constant else float(self.length.values[0])
                Aa = self._aug(l)
                r = ra + (rb - ra) * (t - a) / (b - a)
                y = m.c_enc @ xx
                e = r - y
                if sampled:
                    dx = Aa[:, :n] @ xx + Aa[:, n] * fhold
                    return dx  # the PID rows of A_aug are zero: states jump at samples
                kp, ki, kd = gains_at(l)
                ed = cw * r - y
                fu = kp * (bw * r - y) + ki * xx[m.iz_i] + kd * wd * (ed - xx[m.iz_d])
                f = fu if fm is None else min(max(fu, -fm), fm)
                dx = Aa[:, :n] @ xx + Aa[:, n] * f
                dx[m.iz_i] = 0.0 if (clamp and abs(fu) > fm and e * fu > 0) else e
                dx[m.iz_d] = wd * (ed - xx[m.iz_d])
                return dx

            sel = np.nonzero((self.t >= a - t_tol) & (self.t <= b + t_tol))[0]
            t_eval = np.concatenate([np.clip(self.t[sel], a, b), [b]])
            if sel.size and t_eval[-2] >= b:
                t_eval = t_eval[:-1]
            sol = solve_ivp(rhs, (a, b), x, method=self.method, rtol=self.rtol,
                            atol=self.atol, t_eval=t_eval)
            if not sol.success or not np.all(np.isfinite(sol.y)):
                status_reason = f"solve_ivp failed on [{a:g}, {b:g}] s: {sol.message}"
                break
            states[sel] = sol.y[:, :sel.size].T
            fh_at_out[sel] = fhold  # the next segment overwrites its start (F after a sample)
            x = sol.y[:, -1].copy()
            if sel.size and np.max(np.abs(np.concatenate(
                    [states[sel] @ m.c_enc, states[sel] @ m.c_g]))) > self.bound:
                status_reason = f"diverged: output exceeded the bound before t = {b:.4g} s"
                break
        if sampled and not status_reason and (self.nodes.size - 1) in samples:
            # a sample at t = T itself: the last output row shows it (as the fast solver)
            fh_at_out[-1] = sample(self.duration, float(self.r[-1]), x)
            states[-1] = x
        # outputs; F_m with right-continuous r and the gains at l(t)
        kp, ki, kd = gains_at(self.l)
        if sampled:
            F = fh_at_out
        else:
            F = m.force(self.r, states @ m.c_enc, states[:, m.iz_i], states[:, m.iz_d], kp, ki,
                        kd)
        out = np.column_stack([states @ m.c_m, states @ m.c_c, states @ m.c_g,
                               states @ m.c_enc, F, states[:, m.iz_i]])
        info = {"method": self.method, "rtol": self.rtol, "atol": self.atol,
                "n_rhs": n_rhs, "segments": int(self.nodes.size - 1)}
        if status_reason:
            k = int(np.max(np.nonzero(np.any(states != 0, axis=1))[0], initial=0)) + 1
            res = self._result(out, 0, k, reason, info)
            return SimResult(**{**{f: getattr(res, f) for f in res.__slots__},
                                "stable": False,
                                "reason": f"{res.reason}; {status_reason}".strip("; ")})
        return self._result(out, 0, self.t.size, reason, info)


# =========================================================================== top level
def simulate_closed_loop(
    beam: BeamLPV | CBModel,
    gains,
    reference: PiecewiseLinear | None = None,
    length: PiecewiseLinear | float | None = None,
    *,
    frame: MultibodyModel | FrameCarriage | None = None,
    controller: ControllerOptions | None = None,
    duration: float = 2.0,
    solver: SolverName = "fast",
    output_dt: float = DEFAULT_OUTPUT_DT,
    max_step: float | None = None,
    macro_step: float = DEFAULT_MACRO_STEP,
    coupling: Coupling = "jacobi",
    rtol: float = 1e-10,
    atol: float = 1e-12,
) -> SimResult:
    """Simulate the closed loop once with the chosen solver.

    Parameters
    ----------
    beam : BeamLPV or CBModel
    gains : array_like
        3 (LTI: K_P N/m, K_I N/(m s), K_D N s/m) or 6 (LPV: KP0, KP1, KI0, KI1, KD0, KD1).
    reference, length : trajectories, optional
        See :class:`FastSimulator`.
    solver : {"fast", "reference", "cosim"}
    Other parameters are passed to the solver's simulator class.

    Returns
    -------
    SimResult
        ``info["wall_s"]`` holds the seconds of the simulation itself (preparation
        and the gain run, excluding numba compilation done on an earlier call).
    """
    if solver not in SOLVERS:
        raise ParameterError(f"solver must be {SOLVERS_TEXT}, got {solver!r}")
    t0 = time.perf_counter()
    if solver == "fast":
        sim = FastSimulator(beam, frame, reference, length, controller, duration,
                            output_dt=output_dt, max_step=max_step)
    elif solver == "cosim":
        sim = CosimSimulator(beam, frame, reference, length, controller, duration,
                             output_dt=output_dt, max_step=max_step, macro_step=macro_step,
                             coupling=coupling)
    else:
        sim = ReferenceSimulator(beam, frame, reference, length, controller, duration,
                                 output_dt=output_dt, rtol=rtol, atol=atol)
    res = sim.run(gains)
    res.info["wall_s"] = time.perf_counter() - t0
    return res


def compile_kernels() -> None:
    """Compile (or load from numba's cache) the kernels: the generic ones on a 2-state
    toy loop, the unrolled ones (:mod:`cddopt._kernels_unrolled`) on zeros."""
    from cddopt import _kernels as K

    i64 = np.zeros(1, dtype=np.int64)
    n = 2
    hs = np.array([1e-3])
    f1 = np.ones(1)
    out = np.zeros((2, 6))
    indptr = np.array([0, 0, 0], dtype=np.int64)
    idx = np.zeros(0, dtype=np.int64)
    vals = np.zeros((2, 0))
    lk = np.array([0.4, 0.4])
    z = np.zeros(n)
    rec = np.array([1], dtype=np.int64)
    optr = np.zeros(4, dtype=np.int64)
    K.closed_loop_kernel(z, hs, i64, np.zeros(1), f1, f1, f1, 1, rec, np.zeros(1, np.bool_),
                         indptr, idx, vals, idx, idx, lk, False, i64, f1, optr, idx,
                         np.zeros(0), np.zeros(6), 1.0, 0.0, False, 0, 1, 0.0, 0.0, 1.0, 1.0,
                         False, 1e9, out)
    K.closed_loop_batch_kernel(z, hs, i64, np.zeros(1), f1, f1, f1, 1, rec,
                               np.zeros(1, np.bool_), indptr, idx, vals, idx, idx, lk, False,
                               i64, f1, optr, idx, np.zeros(0), np.zeros((1, 6)), 1.0, 0.0,
                               False, 0, 1, 0.0, 0.0, 1.0, 1.0, False, 1e9, np.zeros((1, 2, 6)),
                               np.zeros(1, np.int64), np.zeros(1, np.int64))
    try:
        from cddopt._kernels_unrolled import KERNELS, PATTERNS
    except ImportError:  # only while the module is being generated
        KERNELS, PATTERNS = {}, {}
    for name, kern in KERNELS.items():
        pat = PATTERNS[name]
        kern(np.zeros(pat["n"]), hs, i64, np.zeros(1), f1, f1, f1, 1, rec,
             np.zeros((2, len(pat["rows"]))), lk, False, np.zeros(6), 1.0, 0.0, 1.0, 1.0,
             False, 1e9, out)
    K.cosim_kernel(z, hs, i64, np.zeros(1), f1, f1, f1, 1, rec,
                   np.array([0, 1], dtype=np.int64), indptr, idx, vals, lk, False, z, z, z, z,
                   np.zeros(6), 1.0, 0.0, 0, 1, 1, False, 1.0, 1.0, False, 1e9, out)


def make_simulator(solver: SolverName, beam: BeamModel, frame: FrameModel | None = None,
                   reference: PiecewiseLinear | None = None,
                   length: PiecewiseLinear | float | None = None,
                   controller: ControllerOptions | None = None, duration: float = 2.0,
                   **kwargs) -> _Simulator:
    """The simulator object of ``solver`` (prepared once, :meth:`run` per gain set)."""
    cls = {"fast": FastSimulator, "cosim": CosimSimulator, "reference": ReferenceSimulator}
    if solver not in cls:
        raise ParameterError(f"solver must be {SOLVERS_TEXT}, got {solver!r}")
    return cls[solver](beam, frame, reference, length, controller, duration, **kwargs)
