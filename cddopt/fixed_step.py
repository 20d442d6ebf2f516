"""The fixed-step simulators: compiled RK4 (``fast``) and the co-simulation (``cosim``).

This module owns the simulator base class shared with the reference solver
(:class:`Simulator`: trajectories, output times, the frozen-loop check, the result),
the fixed-step preparation (CSR pattern of ``A_aug`` on the time grid of
:mod:`cddopt.timegrid`, :class:`KernelArgs`), :class:`FastSimulator`,
:class:`CosimSimulator`, :func:`default_step` and :func:`compile_kernels`.  The
compiled loops are in :mod:`cddopt._kernels` and :mod:`cddopt._kernels_unrolled`; the
closed loop they integrate is :class:`cddopt.closed_loop.ClosedLoopModel`
(docs/model.md §2.5, numerical notes in §7).

Solvers
-------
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
    of a_g and a_m, and any difference in how they see F_m makes x_g drift.  A drive's
    current loop behind a sampled PID is not integrated: its states take their exact
    value under the held command at every RK4 stage (:mod:`cddopt._kernels`), so its
    pole does not limit the step (:func:`default_step`).
``cosim``
    The paper's co-simulation: subsystem 1 (beam + PID) and subsystem 2 (frame/
    carriage) advanced separately over a fixed macro step H (default 1 ms), exchanging
    x_c and F_m through a zero-order hold; Jacobi by default (both use the values of
    the start of the macro step), Gauss–Seidel as option (frame/carriage first with the
    held F_m, then beam + controller with the frame's new x_c).  Inside a macro step each
    subsystem is integrated by RK4 with the fast step, so the error measured against
    the reference is the coupling error, O(H).  With the drive (docs/model.md §2,
    "The co-simulation"): H divides the sample period (default H = T_s), the drive
    samples at the exchanges, its current loop runs with the beam (closed form), and the
    frame gets the current loop's F_m held over H; measured against fast on the paper
    study's drive (8 kHz, a 0.1 m step at 2 kN): 1.2e-4 of the stroke at H = T_s,
    5.5e-5 at T_s/2 (tests/test_cosim_drive.py).

Stability
---------
A run is flagged ``stable=False`` with a reason when (i) the closed loop frozen at a
length of the run (extreme lengths) has a pole with Re > 0, (ii) the encoder or
gripper output exceeds 1e3·max|r| or becomes non-finite (the run stops; the rest of
the arrays repeat the last finite row), or (iii) the fixed step cannot be made
stable.  Arrays never contain NaN.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from cddopt.closed_loop import BeamModel, ClosedLoopModel, FrameModel
from cddopt.controllers import ControllerOptions, expand_gains
from cddopt.errors import ParameterError
from cddopt.metrics import FrozenLoopMetrics, SimResult
from cddopt.model import check_positive
from cddopt.timegrid import (
    DEFAULT_LENGTH_BLOCK,
    DEFAULT_OUTPUT_DT,
    Grid,
    build_grid,
    default_trajectories,
    jump_info,
    output_times,
    snap,
)
from cddopt.trajectories import PiecewiseLinear

__all__ = [
    "BATCH_MIN_ROWS",
    "DEFAULT_MACRO_STEP",
    "DEFAULT_STEP",
    "DIVERGENCE_FACTOR",
    "MAX_SUBSTEPS",
    "RK4_RHO_H_MAX",
    "Coupling",
    "CosimSimulator",
    "FastSimulator",
    "KernelArgs",
    "Simulator",
    "compile_kernels",
    "default_step",
    "macro_step_problem",
]

Coupling = Literal["jacobi", "gauss-seidel"]
#: Largest RK4 step of the fast solver and the co-simulation, s (:func:`default_step`).
DEFAULT_STEP: float = 1e-4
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


@dataclass(frozen=True, slots=True)
class KernelArgs:
    """The gain-independent arguments of the compiled kernels, one record per simulator.

    Built once by each fixed-step simulator (:meth:`_FixedStep._kernel_args`, after the
    loop's CSR pattern and the unrolled-kernel match are known); :meth:`closed_loop`,
    :meth:`batch`, :meth:`unrolled` and :meth:`cosim` return the positional argument
    tuple of :func:`cddopt._kernels.closed_loop_kernel`,
    :func:`~cddopt._kernels.closed_loop_batch_kernel`, the ``rk4_<name>`` kernels of
    :mod:`cddopt._kernels_unrolled` and :func:`~cddopt._kernels.cosim_kernel`, in each
    kernel's order, with the per-run ``gains``, ``nsub`` and output arrays added.  Each
    kernel's argument order is written here once; the runs and :func:`compile_kernels`
    splat the tuple.

    Choice: a Python-side record rather than a numba namedtuple argument.  The njit
    signatures stay as they are (plain C-contiguous arrays and scalars), so numba's
    on-disk cache, the compiled types and the kernels' arithmetic are untouched;
    building the tuple costs ~1 µs per run against the ~1.5 ms of the compiled loop.

    Attributes
    ----------
    grid : Grid
        The fixed-step grid (:mod:`cddopt.timegrid`).
    x0 : ndarray, shape (n,)
        Initial state (zeros: the loop starts at rest).
    indptr, indices, vals : ndarray
        CSR pattern of ``A_aug`` (all but the PID and kinematic rows) and its values per
        length knot, shape (n_knots, nnz).
    unit_rows, unit_cols : ndarray of int64
        Kinematic rows ``ẋ_i = x_j`` (empty for the co-simulation).
    enc_idx, enc_val : ndarray
        Sparse encoder row x_m − x_c.
    optr, oidx, oval : ndarray
        Output rows x_m, x_c, x_g in CSR form.
    wd : float
        ω_d, rad/s.
    fmax : float
        Force limit, N (0: none).
    sampled : bool
        Sampled-data controller.
    iz_i, iz_d : int
        Indices of the PID states.
    ad, ts : float
        ``exp(−ω_d T_s)`` and the sample period T_s, s (0 for a continuous controller).
    bw, cw : float
        Set-point weights b, c.
    clamp : bool
        Conditional integration in saturation (force limit and anti-windup).
    ff : bool
        Force feedforward on (its values per step: ``grid.f0``, ``grid.f1``).
    bound : float
        Divergence bound on the encoder and gripper, m.
    c_enc, c_m, c_c, c_g : ndarray, shape (n,)
        Dense output rows (co-simulation kernel).
    n1 : int
        States of subsystem 1 (beam + controller) of the co-simulation.
    gauss_seidel : bool
        Co-simulation coupling.
    unrolled_vals : ndarray or None
        Values of the matched unrolled kernel's product terms per knot, or ``None``.
    drive_on : bool
        The samples run through the drive (delay, filters, encoder; :attr:`drive`).
    drive : tuple
        ``(fA, fB, fC, fD, fidx, noise, qres, n_delay)``: the drive's filter-chain
        realisations, the index of each sample's, the noise of each sample (m), the
        encoder resolution (m, 0 exact) and the delay in samples; the kernel's state
        arrays are made fresh for every run (:meth:`drive_data`).
    icl : ndarray of int64
        The current loop's states when its command is held (a sampled controller), set
        to their exact value at each RK4 stage instead of integrated (:mod:`cddopt._kernels`,
        :func:`~cddopt._kernels.cl_propagator`); empty otherwise.
    c_f : ndarray, shape (n,), or None
        Co-simulation with a current loop: the row of F_m (the current loop's output
        ``C_cl x_cl``); ``None`` for an ideal force source (F_m = the command).
    """

    grid: Grid
    x0: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray
    vals: np.ndarray
    unit_rows: np.ndarray
    unit_cols: np.ndarray
    enc_idx: np.ndarray
    enc_val: np.ndarray
    optr: np.ndarray
    oidx: np.ndarray
    oval: np.ndarray
    wd: float
    fmax: float
    sampled: bool
    iz_i: int
    iz_d: int
    ad: float
    ts: float
    bw: float
    cw: float
    clamp: bool
    ff: bool
    bound: float
    c_enc: np.ndarray
    c_m: np.ndarray
    c_c: np.ndarray
    c_g: np.ndarray
    n1: int
    gauss_seidel: bool = False
    unrolled_vals: np.ndarray | None = None
    drive_on: bool = False
    drive: tuple = ()
    icl: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    c_f: np.ndarray | None = None

    def drive_data(self) -> tuple:
        """The kernel's ``dv``: the drive tables with zeroed filter state and delay line."""
        if not self.drive_on:
            z = np.zeros(0)
            return (np.zeros((1, 0, 0)), np.zeros((1, 0)), np.zeros((1, 0)), np.ones(1),
                    np.zeros(1, dtype=np.int64), np.zeros(1), 0.0, z, z.copy(), z.copy())
        fA, fB, fC, fD, fidx, noise, qres, nd = self.drive
        nf = fA.shape[1]
        return (fA, fB, fC, fD, fidx, noise, qres, np.zeros(nf), np.zeros(nf), np.zeros(nd))

    def closed_loop(self, gains: np.ndarray, nsub: int, out: np.ndarray) -> tuple:
        """Arguments of :func:`cddopt._kernels.closed_loop_kernel`."""
        g = self.grid
        return (self.x0, g.hs, g.kidx, g.th0, g.dth, g.r0, g.r1, g.f0, g.f1, self.ff, nsub,
                g.rec, g.sample_end,
                self.indptr, self.indices, self.vals, self.unit_rows, self.unit_cols,
                g.lknot, g.interp, self.enc_idx, self.enc_val, self.optr, self.oidx,
                self.oval, gains, self.wd, self.fmax, self.sampled, self.iz_i, self.iz_d,
                self.ad, self.ts, self.bw, self.cw, self.clamp, self.bound, out, self.drive_on,
                self.drive_data(), self.icl)

    def batch(self, gains: np.ndarray, nsub: int, out: np.ndarray, status: np.ndarray,
              n_done: np.ndarray) -> tuple:
        """Arguments of :func:`cddopt._kernels.closed_loop_batch_kernel` (``gains``
        shape (k, 6), ``out`` (k, n_out, 6), ``status``/``n_done`` (k,))."""
        # (no icl: a held current loop's rows run one by one, FastSimulator.run_batch)
        return (*self.closed_loop(gains, nsub, out)[:-1], status, n_done)

    def unrolled(self, gains: np.ndarray, nsub: int, out: np.ndarray) -> tuple:
        """Arguments of an unrolled kernel ``rk4_<name>`` (:mod:`cddopt._kernels_unrolled`)."""
        g = self.grid
        return (self.x0, g.hs, g.kidx, g.th0, g.dth, g.r0, g.r1, g.f0, g.f1, self.ff, nsub,
                g.rec, self.unrolled_vals, g.lknot, g.interp, gains, self.wd, self.fmax, self.bw,
                self.cw, self.clamp, self.bound, out)

    def unrolled_sampled(self, gains: np.ndarray, nsub: int, out: np.ndarray) -> tuple:
        """Arguments of a sampled unrolled kernel ``rk4s_<name>``."""
        g = self.grid
        return (self.x0, g.hs, g.kidx, g.th0, g.dth, g.r0, g.r1, g.f0, g.f1, self.ff, nsub,
                g.rec, g.sample_end, self.unrolled_vals, g.lknot, g.interp, gains, self.wd,
                self.fmax, self.bw, self.cw, self.clamp, self.bound, out, self.ad, self.ts,
                self.drive_on, self.drive_data())

    def cosim(self, gains: np.ndarray, nsub: int, out: np.ndarray) -> tuple:
        """Arguments of :func:`cddopt._kernels.cosim_kernel`."""
        g = self.grid
        return (self.x0, g.hs, g.kidx, g.th0, g.dth, g.r0, g.r1, g.f0, g.f1, self.ff, nsub,
                g.rec, g.group_ptr,
                self.indptr, self.indices, self.vals, g.lknot, g.interp, self.c_enc,
                self.c_m, self.c_c, self.c_g, *self._force_row(), gains, self.wd,
                self.fmax, self.iz_i, self.iz_d, self.n1, self.gauss_seidel, self.bw,
                self.cw, self.clamp, self.bound, out)

    def _force_row(self) -> tuple[np.ndarray, bool]:
        """``(c_f, on)``: the co-simulation's row of F_m (zeros and off without one)."""
        on = self.c_f is not None
        return (self.c_f if on else np.zeros(self.x0.size)), on

    def cosim_sampled(self, gains: np.ndarray, nsub: int, out: np.ndarray) -> tuple:
        """Arguments of :func:`cddopt._kernels.cosim_sampled_kernel`."""
        g = self.grid
        return (self.x0, g.hs, g.kidx, g.th0, g.dth, g.r0, g.r1, g.f0, g.f1, self.ff, nsub,
                g.rec, g.sample_end, g.group_ptr, self.indptr, self.indices, self.vals,
                g.lknot, g.interp, self.enc_idx, self.enc_val, self.optr, self.oidx,
                self.oval, *self._force_row(), gains, self.wd, self.fmax, self.iz_i, self.iz_d,
                self.n1, self.ad, self.ts, self.bw, self.cw, self.clamp, self.bound, out,
                self.drive_on, self.drive_data(), self.icl)


class Simulator:
    """Common preparation of the three solvers (gain-independent)."""

    solver: str = ""

    def __init__(self, beam: BeamModel,
                 frame: FrameModel | None = None,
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
        self.reference, self.length = default_trajectories(beam, reference, length, self.duration)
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
        self.jump_time, self.jump = jump_info(self.reference, self.duration)
        self.t = snap(output_times(self.duration, self.output_dt),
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

    def make_result(self, out: np.ndarray, status: int, n_done: int, reason: str,
                    info: dict) -> SimResult:
        """The :class:`SimResult` of a kernel's output rows ``out`` (n_out, 6), its status
        and rows done (the stop and non-finite rules of the module notes)."""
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
        if self.notes:  # only then: the info of other runs stays as it was
            info = {**info, "reference_notes": list(self.notes)}
        cols = np.ascontiguousarray(out.T)  # one copy; the fields are read-only views
        cols.setflags(write=False)
        return SimResult(
            t=self.t, r=self.r, l=self.l, x_m=cols[0], x_c=cols[1], x_g=cols[2],
            encoder=cols[3], F_m=cols[4], z_i=cols[5],
            stable=stable, reason=reason, reference_tv=self.reference_tv,
            reference_jump_time=self.jump_time, reference_jump=self.jump,
            solver=self.solver, info=info, force_limit=self.controller.force_limit)

    def _sample_times(self) -> np.ndarray:
        """The controller's sample instants k T_s in [0, T], s."""
        ts = self.controller.sample_period
        return np.arange(0, int(math.floor(self.duration / ts + 1e-9)) + 1) * ts

    def _drive_tables(self) -> tuple | None:
        """``(fA, fB, fC, fD, fidx, noise, qres, n_delay)`` of a loop through the drive
        (:class:`KernelArgs`), or ``None``: the filter chain's Tustin realisation (one,
        or one per 1 ms length block for a scheduled notch), the sample's index
        into them, the seeded noise of each sample (m), the encoder resolution (m)."""
        c = self.controller
        if not c.sampled_drive:
            return None
        from cddopt.chain import BeamLPV
        from cddopt.drive import filter_chain_ss, first_mode_hz

        d = c.drive
        t_samp = self._sample_times()
        n = t_samp.size + 1  # (one spare: the kernels do not check bounds)
        if d.scheduled_notch:
            if not isinstance(self.model.beam, BeamLPV):
                raise ParameterError("a scheduled notch follows the LPV model's first mode: "
                                     "it needs the LPV plant")
            # the centre is updated once per length block (1 ms, as the LPV matrices):
            # it moves by <= 0.04 Hz per update on the default sweep (34-73 Hz in 1 s),
            # and one realisation per block, not per sample, is prepared
            blk = np.round(t_samp / DEFAULT_LENGTH_BLOCK) * DEFAULT_LENGTH_BLOCK
            modes = np.atleast_1d(first_mode_hz(self.model.beam, self.length(
                np.minimum(blk, self.duration))))
            uniq, fidx = np.unique(modes, return_inverse=True)
            chains = [filter_chain_ss(d, float(f), discrete=True) for f in uniq]
        else:
            chains, fidx = [filter_chain_ss(d, discrete=True)], np.zeros(t_samp.size, int)
        nf = chains[0].A.shape[0]
        fA = np.ascontiguousarray(np.stack([np.reshape(ch.A, (nf, nf)) for ch in chains]))
        fB = np.ascontiguousarray(np.stack([np.reshape(ch.B, (nf,)) for ch in chains]))
        fC = np.ascontiguousarray(np.stack([np.reshape(ch.C, (nf,)) for ch in chains]))
        fD = np.ascontiguousarray([float(ch.D) for ch in chains])
        fidx = np.ascontiguousarray(np.append(fidx, fidx[-1]), dtype=np.int64)
        noise = (np.random.default_rng(d.noise_seed).normal(0.0, d.noise_std_m, n)
                 if d.noise_std_m > 0 else np.zeros(n))
        return (fA, fB, fC, fD, fidx, noise, float(d.encoder_resolution_m or 0.0),
                int(d.delay_samples))

    def _feedforward(self):
        """``F_ff(t, side)`` (N) of this run's reference, or ``None`` without feedforward."""
        if not self.controller.feedforward:
            return None
        return lambda t, side="right": self.model.feedforward_force(self.reference, t, side)

    @property
    def notes(self) -> tuple[str, ...]:
        """The reference's notes (e.g. the moves of a profile that do not reach v_max)."""
        return tuple(getattr(self.reference, "notes", ()))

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


class _FixedStep(Simulator):
    def __init__(self, *args, max_step: float = DEFAULT_STEP,
                 length_block: float = DEFAULT_LENGTH_BLOCK,
                 macro_step: float | None = None, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.max_step = check_positive("max_step", max_step)
        self.length_block = check_positive("length_block", length_block)
        self._drive = self._drive_tables()
        self.grid = build_grid(self.t, self.max_step, self.reference, self.length,
                                self.length_block, self.controller.sample_period, macro_step,
                                self._feedforward())
        Aa = self.model.augmented(self.grid.lknot)
        mask = np.any(Aa != 0.0, axis=0)
        rows, cols = np.nonzero(mask)
        self.indptr = np.ascontiguousarray(
            np.searchsorted(rows, np.arange(self.model.n_states + 1)), dtype=np.int64)
        self.indices = np.ascontiguousarray(cols, dtype=np.int64)
        self.vals = np.ascontiguousarray(Aa[:, rows, cols], dtype=float)
        self.h_max = float(self.grid.hs.max())
        self.n_steps = int(self.grid.hs.size)
        nz = np.nonzero(self.model.c_enc)[0]
        self._enc_idx = np.ascontiguousarray(nz, dtype=np.int64)
        self._enc_val = np.ascontiguousarray(self.model.c_enc[nz], dtype=float)
        rows_o = np.vstack([self.model.c_m, self.model.c_c, self.model.c_g])
        ro, co = np.nonzero(rows_o)
        self._optr = np.ascontiguousarray(np.searchsorted(ro, np.arange(4)), dtype=np.int64)
        self._oidx = np.ascontiguousarray(co, dtype=np.int64)
        self._oval = np.ascontiguousarray(rows_o[ro, co], dtype=float)

    def _kernel_args(self, unit_rows: np.ndarray, unit_cols: np.ndarray, *,
                     gauss_seidel: bool = False,
                     unrolled_vals: np.ndarray | None = None) -> KernelArgs:
        """The :class:`KernelArgs` of this prepared loop (its final CSR pattern)."""
        c = self.controller
        ts = c.sample_period
        m = self.model
        return KernelArgs(
            grid=self.grid, x0=np.zeros(m.n_states), indptr=self.indptr,
            indices=self.indices, vals=self.vals, unit_rows=unit_rows, unit_cols=unit_cols,
            enc_idx=self._enc_idx, enc_val=self._enc_val, optr=self._optr, oidx=self._oidx,
            oval=self._oval, wd=float(c.derivative_omega), fmax=float(c.force_limit or 0.0),
            sampled=ts is not None, iz_i=m.iz_i, iz_d=m.iz_d,
            ad=math.exp(-c.derivative_omega * ts) if ts is not None else 0.0,
            ts=float(ts) if ts is not None else 0.0, bw=float(c.setpoint_weight_p),
            cw=float(c.setpoint_weight_d), clamp=bool(c.clamping), ff=c.feedforward,
            bound=self.bound,
            c_enc=m.c_enc, c_m=m.c_m, c_c=m.c_c, c_g=m.c_g, n1=m.n_sub1,
            gauss_seidel=gauss_seidel, unrolled_vals=unrolled_vals,
            drive_on=self._drive is not None, drive=self._drive or (),
            icl=np.ascontiguousarray(m.i_cl if ts is not None else [], dtype=np.int64))

    def substeps(self, gains6: np.ndarray) -> tuple[int, str, float]:
        """``(nsub, reason, ρ)`` of the 6 gains: RK4 sub-steps per step (0: refused), an
        instability reason ('' if none) and ρ(A_cl), 1/s (module notes, Stability)."""
        rho, reason = self._frozen_check(gains6)
        if not math.isfinite(rho):
            return 0, reason, rho
        nsub = max(1, int(math.ceil(rho * self.h_max / RK4_RHO_H_MAX - 1e-12)))
        if nsub > MAX_SUBSTEPS:
            why = (f"fixed step too large for this loop: rho(A_cl)*h = {rho * self.h_max:.3g}"
                   f" needs {nsub} > {MAX_SUBSTEPS} sub-steps")
            return 0, f"{reason}; {why}" if reason else why, rho
        return nsub, reason, rho

    def failed_result(self, reason: str, info: dict) -> SimResult:
        """The result of a run refused before the kernel (zeros, unstable, ``reason``)."""
        out = np.zeros((self.t.size, 6))
        return self.make_result(out, 0, self.t.size, reason, info)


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
        match = self._match_unrolled() if kernel == "auto" else None
        #: ``(pattern name, kernel)`` of the unrolled kernel in use, or ``None``.
        self.unrolled_kernel = match[:2] if match is not None else None
        self.kernel_args = self._kernel_args(
            self._unit_rows, self._unit_cols,
            unrolled_vals=match[2] if match is not None else None)

    def pattern(self) -> dict[str, object]:
        """The sparsity pattern of this prepared loop, as plain data (ints, floats, tuples).

        Number of states ``n``, the (row, column) of every product term of
        ``ẋ = A_aug [x; F_m; e]`` in CSR order (``rows``, ``cols``), the kinematic rows
        (``unit_rows``, ``unit_cols``), the encoder and output rows (index, coefficient;
        ``enc``, ``outs``), the PID state indices (``iz_i``, ``iz_d``), the current
        loop's states (``i_cl``, empty for an ideal force source).  The unrolled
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
            "i_cl": tuple(int(i) for i in self.model.i_cl),
        }

    def _match_unrolled(self) -> tuple[str, object, np.ndarray] | None:
        """``(name, kernel, values)`` of the shipped unrolled kernel whose pattern
        contains this loop's (:mod:`cddopt._kernelgen`), or ``None`` (generic kernel).

        Applies to a loop with the same states, kinematic rows, encoder and output rows;
        every product term of this loop must be one of the kernel's (the kernel's other
        terms get the value 0).  A sampled controller (through the drive or not) runs on
        the pattern's sampled kernel ``rk4s_<name>``.
        """
        try:
            from cddopt import _kernels_unrolled as U
        except ImportError:  # only while the module is being generated
            return None
        mine = self.pattern()
        same = ("n", "unit_rows", "unit_cols", "enc", "outs", "iz_i", "iz_d", "i_cl")
        for name, pat in U.PATTERNS.items():
            if any(mine[k] != pat[k] for k in same):
                continue
            pos = {rc: k for k, rc in enumerate(zip(pat["rows"], pat["cols"], strict=True))}
            idx = [pos.get(rc, -1) for rc in zip(mine["rows"], mine["cols"], strict=True)]
            if min(idx, default=0) < 0:
                continue
            vals = np.zeros((self.vals.shape[0], len(pos)))
            vals[:, idx] = self.vals
            kernels = U.KERNELS if self.controller.sample_period is None else U.SAMPLED_KERNELS
            return name, kernels[name], np.ascontiguousarray(vals)
        return None

    @property
    def kernel(self) -> str:
        """Kernel :meth:`run` uses: ``"unrolled:<pattern>"`` or ``"generic"``."""
        u = self.unrolled_kernel
        return f"unrolled:{u[0]}" if u is not None else "generic"

    def run(self, gains: np.ndarray | list[float]) -> SimResult:
        """Simulate with ``gains`` (3 for LTI, 6 for LPV; SI units) → :class:`SimResult`."""
        from cddopt._kernels import closed_loop_kernel

        g6 = expand_gains(gains, self.controller.kind)
        g = self.grid
        out = np.zeros((self.t.size, 6))
        nsub, reason, rho = self.substeps(g6)
        info = {"max_step": self.h_max, "n_steps": self.n_steps,
                "substeps": nsub, "rho_h": rho * self.h_max,
                "length_knots": int(g.knots.size), "kernel": self.kernel}
        if nsub == 0:
            return self.failed_result(reason, info)
        if self.unrolled_kernel is not None and self.controller.sample_period is not None:
            status, n_done = self.unrolled_kernel[1](*self.kernel_args.unrolled_sampled(
                g6, nsub, out))
        elif self.unrolled_kernel is not None:
            status, n_done = self.unrolled_kernel[1](*self.kernel_args.unrolled(
                g6, nsub, out))
        else:
            status, n_done = closed_loop_kernel(*self.kernel_args.closed_loop(g6, nsub, out))
        return self.make_result(out, int(status), int(n_done), reason, info)


    def run_batch(self, gains: np.ndarray) -> list[SimResult]:
        """Simulate several gain sets in one compiled pass (e.g. a finite-difference
        Jacobian): ``gains`` shape (k, 3) or (k, 6) → ``k`` results, each identical to
        :meth:`run` of that row (same grid; the number of RK4 sub-steps is the largest
        any row needs).  The gain-independent data are read once per step for all rows
        and the inner loops run over the rows.  Measured with the generic kernel
        (r = 0.012 m, default case): 3.7 ms per row for 16 rows against 6 ms for
        :meth:`run`; below ``BATCH_MIN_ROWS`` = 8 rows the batch is slower and the rows
        are run one by one.  When :meth:`run` uses an unrolled kernel (:attr:`kernel`,
        ~1.5 ms per run) the rows are always run one by one, which is faster.  So are the
        rows of a loop through the drive: the batch kernel has no per-row drive state
        (filters, delay line), and the drive's loops of the shipped patterns (no current
        loop, or one of first or second order) run on unrolled kernels, faster one by
        one than the batch would be; and so are those of a sampled loop with a current
        loop (its exact held-command solution is in the single kernel only).
        """
        from cddopt._kernels import closed_loop_batch_kernel

        G = np.atleast_2d(np.asarray(gains, dtype=float))
        if (G.shape[0] < BATCH_MIN_ROWS or self.unrolled_kernel is not None or self._drive
                or self.kernel_args.icl.size):
            return [self.run(row) for row in G]
        g6 = np.ascontiguousarray(np.stack([expand_gains(row, self.controller.kind)
                                            for row in G]))
        checks = [self.substeps(row) for row in g6]
        results: list[SimResult | None] = [None] * len(g6)
        ok = [i for i, (nsub, _, _) in enumerate(checks) if nsub > 0]
        g = self.grid
        for i, (nsub, reason, _rho) in enumerate(checks):
            if nsub == 0:
                results[i] = self.failed_result(reason, {"max_step": self.h_max,
                                                         "n_steps": self.n_steps,
                                                         "substeps": 0})
        if ok:
            nsub = max(checks[i][0] for i in ok)
            out = np.zeros((len(ok), self.t.size, 6))
            status = np.zeros(len(ok), dtype=np.int64)
            n_done = np.zeros(len(ok), dtype=np.int64)
            closed_loop_batch_kernel(*self.kernel_args.batch(
                np.ascontiguousarray(g6[ok]), nsub, out, status, n_done))
            for q, i in enumerate(ok):
                _, reason, rho = checks[i]
                info = {"max_step": self.h_max, "n_steps": self.n_steps, "substeps": nsub,
                        "rho_h": rho * self.h_max, "length_knots": int(g.knots.size),
                        "batch": len(ok)}
                results[i] = self.make_result(out[q], int(status[q]), int(n_done[q]),
                                              reason, info)
        return results  # type: ignore[return-value]


def default_step(model: ClosedLoopModel) -> float:
    """Default RK4 step of the fast solver, s: ``min(100 µs, 0.65/ω_d, 0.5/ω_beam)``,
    and ``0.65/ω_c`` with a current loop of bandwidth ω_c behind a *continuous* PID
    (its pole, as fast as ω_d, is then integrated by RK4).  Behind a sampled PID the
    command is held between samples and the kernels set the current loop's states to
    their exact solution (:func:`cddopt._kernels.cl_propagator`): its pole does not
    limit the step.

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
    d = model.controller.drive
    current_limit = (0.65 / (2 * math.pi * d.current_loop_bandwidth_hz)
                     if d is not None and d.current_loop_bandwidth_hz is not None
                     and model.controller.sample_period is None else math.inf)
    return min(DEFAULT_STEP, 0.65 / float(model.controller.derivative_omega), beam_limit,
               current_limit)


def macro_step_problem(macro_step: float, sample_period: float | None) -> str:
    """Why the co-simulation cannot run macro step ``macro_step`` (s) with a controller
    sampled at ``sample_period`` (s), or ``''``.

    H must divide T_s (T_s = k H, k = 1, 2, …): the controller's command then changes
    only at the exchanges, and every sample reads the x_c exchanged at that instant.
    """
    if sample_period is None:
        return ""
    k = round(sample_period / macro_step)
    if k >= 1 and abs(k * macro_step - sample_period) <= 1e-9 * sample_period:
        return ""
    allowed = ", ".join(f"{sample_period / q:.6g}" for q in (1, 2, 3, 4))
    return (f"macro_step (--macro-step) H = {macro_step:g} s does not divide the controller's "
            f"sample period T_s = {sample_period:g} s: every sample must fall on an exchange "
            f"of x_c and F_m, so H = T_s/k, k = 1, 2, 3, … ({allowed} s, …)")


class CosimSimulator(_FixedStep):
    """The paper's co-simulation (module notes); same interface as :class:`FastSimulator`.

    Subsystem 1 is the beam with the controller, subsystem 2 the frame/carriage; they
    exchange x_c and F_m by zero-order hold every macro step H.  A continuous PID runs
    inside subsystem 1 (:func:`cddopt._kernels.cosim_kernel`; the paper's loop), and so
    does a drive's current loop, driven by the PID's force (the frame is given its
    output held over H).  A sampled controller — the plain sampled PID, or the drive
    with its delay, filters, encoder and current loop (docs/model.md §3) — is itself a
    hold: H must then divide its sample period (:func:`macro_step_problem`), each
    sample reads the encoder at an exchange, the command is held until the next
    sample, and the current loop, driven by the held command, is integrated with the
    beam in subsystem 1, so the beam sees the F_m the fast solver computes; the frame
    sees that F_m held over H, the only coupling error
    (:func:`cddopt._kernels.cosim_sampled_kernel`; docs/model.md §2, "The
    co-simulation").

    Parameters
    ----------
    macro_step : float, optional
        H, s: exchange period of x_c and F_m (zero-order hold).  Default: the sample
        period T_s of a sampled controller (the coarsest H it allows), else 1 ms (the
        paper's).
    coupling : {"jacobi", "gauss-seidel"}
        Jacobi (default): both subsystems use the exchanged values of the start of the
        macro step; Gauss–Seidel: the frame/carriage first (F_m of the start of the
        macro step), then beam + controller with the new x_c.  A sampled controller
        reads x_c only at the exchanges: both give the same run.
    """

    solver = "cosim"

    def __init__(self, beam: BeamModel, frame: FrameModel | None = None,
                 reference: PiecewiseLinear | None = None,
                 length: PiecewiseLinear | float | None = None,
                 controller: ControllerOptions | None = None, duration: float = 2.0, *,
                 output_dt: float = DEFAULT_OUTPUT_DT,
                 max_step: float | None = None,
                 length_block: float = DEFAULT_LENGTH_BLOCK,
                 macro_step: float | None = None, coupling: Coupling = "jacobi") -> None:
        ts = controller.sample_period if controller is not None else None
        if macro_step is None:
            macro_step = ts if ts is not None else DEFAULT_MACRO_STEP
        macro_step = check_positive("macro_step", macro_step)
        if coupling not in ("jacobi", "gauss-seidel"):
            raise ParameterError(f"coupling must be 'jacobi' or 'gauss-seidel', got {coupling!r}")
        why = macro_step_problem(macro_step, ts)
        if why:
            raise ParameterError(why)
        if max_step is None:
            max_step = default_step(ClosedLoopModel(beam, frame, controller))
        super().__init__(beam, frame, reference, length, controller, duration,
                         output_dt=output_dt, max_step=min(max_step, macro_step),
                         length_block=length_block, macro_step=macro_step)
        self.macro_step = macro_step
        self.coupling = coupling
        no_rows = np.zeros(0, dtype=np.int64)
        self.kernel_args = self._kernel_args(no_rows, no_rows,
                                             gauss_seidel=coupling == "gauss-seidel")
        if ts is not None or self.model.cl is not None:
            self.kernel_args = self._drive_layout(self.kernel_args)

    def _drive_layout(self, args: KernelArgs) -> KernelArgs:
        """``args`` in the co-simulation layout of a drive (sampled, or with a current
        loop): states ``[beam, z_i, z_d, current loop | frame/carriage]`` (subsystem 1
        contiguous), the frame rows driven by the exchanged F_m (column n) instead of the
        current loop's states, ``c_f`` the row of F_m and ``icl`` the current loop's
        states there (behind a sampled PID: set in closed form, as in the fast kernels)."""
        m = self.model
        n, nb, nf = m.n_states, m.n_beam, m.A_f.shape[0]
        frame = np.arange(nb + 2, nb + 2 + nf)
        perm = np.concatenate([np.arange(nb + 2), m.i_cl, frame]).astype(np.int64)
        Aa = m.augmented(self.grid.lknot)
        if m.cl is not None:  # the frame sees the exchanged F_m, not the current loop
            Aa[:, frame[:, None], m.i_cl[None, :]] = 0.0
            Aa[:, frame, n] = m.B_f
        Aa = Aa[:, perm][:, :, np.append(perm, n)]
        rows, cols = np.nonzero(np.any(Aa != 0.0, axis=0))
        c_f = None
        if m.cl is not None:
            c_f = np.zeros(n)
            c_f[nb + 2:nb + 2 + m.i_cl.size] = m.cl.C
        out_rows = np.vstack([m.c_m, m.c_c, m.c_g])[:, perm]
        ro, co = np.nonzero(out_rows)
        enc = m.c_enc[perm]
        nz = np.nonzero(enc)[0]
        c = np.ascontiguousarray
        return dataclasses.replace(
            args, indptr=c(np.searchsorted(rows, np.arange(n + 1)), dtype=np.int64),
            indices=c(cols, dtype=np.int64), vals=c(Aa[:, rows, cols], dtype=float),
            enc_idx=c(nz, dtype=np.int64), enc_val=c(enc[nz], dtype=float),
            optr=c(np.searchsorted(ro, np.arange(4)), dtype=np.int64),
            oidx=c(co, dtype=np.int64), oval=c(out_rows[ro, co], dtype=float),
            c_enc=c(enc), c_m=c(m.c_m[perm]), c_c=c(m.c_c[perm]), c_g=c(m.c_g[perm]),
            n1=nb + 2 + m.i_cl.size, c_f=c_f,
            icl=c(np.arange(nb + 2, nb + 2 + args.icl.size), dtype=np.int64))

    def run(self, gains: np.ndarray | list[float]) -> SimResult:
        from cddopt._kernels import cosim_kernel, cosim_sampled_kernel

        g6 = expand_gains(gains, self.controller.kind)
        nsub, reason, rho = self.substeps(g6)
        info = {"max_step": self.h_max, "n_steps": self.n_steps, "substeps": nsub,
                "macro_step": self.macro_step, "coupling": self.coupling}
        if nsub == 0:
            return self.failed_result(reason, info)
        out = np.zeros((self.t.size, 6))
        if self.controller.sample_period is not None:
            status, n_done = cosim_sampled_kernel(*self.kernel_args.cosim_sampled(
                g6, nsub, out))
        else:
            status, n_done = cosim_kernel(*self.kernel_args.cosim(g6, nsub, out))
        return self.make_result(out, int(status), int(n_done), reason, info)

    def inputs(self) -> dict:
        return {**super().inputs(), "macro_step": self.macro_step, "coupling": self.coupling}


def _toy_kernel_args(n: int, nnz: int = 0) -> KernelArgs:
    """:class:`KernelArgs` of an ``n``-state toy loop of one 1 ms step with ``nnz`` zero
    product terms (the argument types of every real loop, for :func:`compile_kernels`)."""
    i64 = np.zeros(1, dtype=np.int64)
    f1 = np.ones(1)
    idx = np.zeros(0, dtype=np.int64)
    z = np.zeros(n)
    grid = Grid(t_out=np.array([0.0, 1e-3]), hs=np.array([1e-3]), t_start=np.zeros(1),
                rec=np.array([1], dtype=np.int64), sample_end=np.zeros(1, np.bool_),
                group_ptr=np.array([0, 1], dtype=np.int64), r0=f1, r1=f1, f0=f1, f1=f1,
                kidx=i64,
                th0=np.zeros(1), dth=f1, knots=np.array([0.0, 1e-3]),
                lknot=np.array([0.4, 0.4]), interp=False)
    return KernelArgs(
        grid=grid, x0=z, indptr=np.zeros(n + 1, dtype=np.int64), indices=idx,
        vals=np.zeros((2, 0)), unit_rows=idx, unit_cols=idx, enc_idx=i64, enc_val=f1,
        optr=np.zeros(4, dtype=np.int64), oidx=idx, oval=np.zeros(0), wd=1.0, fmax=0.0,
        sampled=False, iz_i=0, iz_d=1, ad=0.0, ts=0.0, bw=1.0, cw=1.0, clamp=False, ff=False,
        bound=1e9, c_enc=z, c_m=z, c_c=z, c_g=z, n1=1, unrolled_vals=np.zeros((2, nnz)))


def compile_kernels() -> None:
    """Compile (or load from numba's cache) the kernels: the generic ones on a 2-state
    toy loop, the unrolled ones (:mod:`cddopt._kernels_unrolled`) on zeros."""
    from cddopt import _kernels as K

    toy = _toy_kernel_args(2)
    out = np.zeros((2, 6))
    K.closed_loop_kernel(*toy.closed_loop(np.zeros(6), 1, out))
    K.closed_loop_batch_kernel(*toy.batch(np.zeros((1, 6)), 1, np.zeros((1, 2, 6)),
                                          np.zeros(1, np.int64), np.zeros(1, np.int64)))
    try:
        from cddopt._kernels_unrolled import KERNELS, PATTERNS, SAMPLED_KERNELS
    except ImportError:  # only while the module is being generated
        KERNELS, PATTERNS, SAMPLED_KERNELS = {}, {}, {}
    for name, kern in KERNELS.items():
        pat = PATTERNS[name]
        toy_u = _toy_kernel_args(pat["n"], len(pat["rows"]))
        kern(*toy_u.unrolled(np.zeros(6), 1, out))
        SAMPLED_KERNELS[name](*toy_u.unrolled_sampled(np.zeros(6), 1, out))
    K.cosim_kernel(*toy.cosim(np.zeros(6), 1, out))
    K.cosim_sampled_kernel(*toy.cosim_sampled(np.zeros(6), 1, out))
