"""The closed-loop model: gain-independent matrices of beam + frame/carriage + PID.

This module owns :class:`ClosedLoopModel` — the state layout, the augmented plant map
``A_aug(l)``, the closed loop frozen at one length and the 2-DOF PID law with its
anti-windup clamp.  The simulators (:mod:`cddopt.fixed_step`,
:mod:`cddopt.reference_sim`) build on it; the model and the method are described in
docs/model.md §2.5 (closed-loop simulation) and §3 (controllers), paper Sec. III.

The closed loop
---------------
State ``x = [x_beam, z_i, z_d, x_frame]`` (beam first, the PID states, the frame/
carriage last, so that the co-simulation subsystems are contiguous)::

    beam (LPV):      ẋ_ag = A_g(l) x_ag + B_g(l) F_m,   a_g = C_g(l) x_ag + D_g(l) F_m
                     ẋ_am = A_m(l) x_am + B_m(l) F_m,   a_m = C_m(l) x_am + D_m(l) F_m
                     v̇_g = a_g, ẋ_g = v_g,  v̇_m = a_m, ẋ_m = v_m   (double integrals)
                     (gripper_output paper_double_integral, the paper's; with
                     relative_deflection the a_g block is the deflection model
                     ẋ_d = A_d(l) x_d + B_d(l) F_m, x_g = x_m + C_d x_d, no v_g, x_g)
    beam (reduced):  ẋ_cb = A x_cb + B F_m,  (x_g, x_m) = C_disp x_cb   (CB at one length)
    frame/carriage:  ż = A_f z + B_f F_m,  x_c = C_f z        (−F_m on the carriage)
    PID (2-DOF):     y = x_m − x_c,  e = r − y,  e_d = c r − y,
                     F_u = K_P (b r − y) + K_I z_i + K_D ω_d (e_d − z_d) (+ F_ff),
                     F_m = sat(F_u)
                     ż_i = e  (0 while clamped: |F_u| > F_max and e F_u > 0),
                     ż_d = ω_d (e_d − z_d)

b, c are the set-point weights (b = c = 1: the PID on the error e; c = 0: derivative
on the measurement), F_ff = m̂ a_r + c_v v_r the optional force feedforward of the
reference's acceleration and velocity, the clamp is the conditional-integration
anti-windup of :mod:`cddopt.controllers`, active when a force limit is set (it tests
the total force).  In every solver the
plant and frame/carriage rows are a linear map of ``[x; F_m]`` (``A_aug``) and the two
PID rows are computed explicitly from e, e_d and the clamp.

The beam and frame couple only through F_m and the encoder; the Z motion is ideal,
l(t) follows its trajectory exactly.  Everything but the three (or six) gains is
gain-independent; it is prepared once per trajectory and reused for every gain set.
"""

from __future__ import annotations

import numpy as np

from cddopt.chain import BeamLPV
from cddopt.controllers import (
    ControllerOptions,
    expand_gains,
    gains_at_length,
    pid_state_space,
)
from cddopt.errors import ParameterError
from cddopt.lpv import relative_deflection_state_space
from cddopt.metrics import FrozenLoopMetrics, frozen_loop_metrics
from cddopt.model import FrameCarriage
from cddopt.multibody import MultibodyModel, frame_carriage_model
from cddopt.reduction import CBModel

__all__ = ["BeamModel", "ClosedLoopModel", "FrameModel"]

#: Beam models the closed loop accepts: the LPV model or one Craig–Bampton model.
BeamModel = BeamLPV | CBModel
#: Configuration-independent subsystem: a multibody model or its physical parameters.
FrameModel = MultibodyModel | FrameCarriage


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
            nb, cg, cm = self._lpv_layout(beam)
        else:
            nb = beam.n_states
            cg = np.asarray(beam.C_disp[0], float)
            cm = np.asarray(beam.C_disp[1], float)
        self.n_beam = nb
        self.iz_i, self.iz_d = nb, nb + 1
        self.A_f, self.B_f, self.C_f = frame.state_space()
        nf = self.A_f.shape[0]
        # the drive's current loop: states after the frame's, driven by the command
        cl = self.controller.current_loop
        self.cl = None if cl is None else cl.state_space()
        ncl = 0 if self.cl is None else self.cl.A.shape[0]
        self.i_cl = np.arange(nb + 2 + nf, nb + 2 + nf + ncl)
        self.n_states = n = nb + 2 + nf + ncl
        self.n_sub1 = nb + 2
        self.c_g = np.zeros(n)
        self.c_g[:nb] = cg
        self.c_m = np.zeros(n)
        self.c_m[:nb] = cm
        self.c_c = np.zeros(n)
        self.c_c[nb + 2:nb + 2 + nf] = self.C_f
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
        Am, Bm, Cm, Dm = self.beam.am.state_space_batch(lengths)
        if self._gripper_ints:
            Ag, Bg, Cg, Dg = self.beam.ag.state_space_batch(lengths)
        else:  # relative deflection: no rigid mode, no integrator
            Ag, Bg = relative_deflection_state_space(self.beam.ag, self.beam.am, lengths)
        A[:, :ng, :ng] = Ag
        A[:, ng:ng + nm, ng:ng + nm] = Am
        B[:, :ng] = Bg[:, :, 0]
        B[:, ng:ng + nm] = Bm[:, :, 0]
        ivm = ng + nm + 2 * self._gripper_ints
        if self._gripper_ints:
            ivg, ixg = ng + nm, ng + nm + 1
            A[:, ivg, :ng] = Cg[:, 0, :]
            B[:, ivg] = Dg
            A[:, ixg, ivg] = 1.0
        A[:, ivm, ng:ng + nm] = Cm[:, 0, :]
        B[:, ivm] = Dm
        A[:, ivm + 1, ivm] = 1.0
        return A, B

    def _lpv_layout(self, beam: BeamLPV) -> tuple[int, np.ndarray, np.ndarray]:
        """Beam-block size and the x_g, x_m rows of an LPV beam (module notes).

        ``paper_double_integral``: ``[x_ag, x_am, v_g, x_g, v_m, x_m]``, x_g a state;
        ``relative_deflection``: ``[x_d, x_am, v_m, x_m]``, x_g = x_m + x_d[0] + x_d[2] + …
        (one section per mode, :func:`cddopt.lpv.relative_deflection_state_space`).
        """
        self._gripper_ints = beam.gripper_output == "paper_double_integral"
        self._ng, self._nm = beam.ag.n_states, beam.am.n_states
        nb = self._ng + self._nm + 2 + 2 * self._gripper_ints
        cg, cm = np.zeros(nb), np.zeros(nb)
        cm[nb - 1] = 1.0
        if self._gripper_ints:
            cg[nb - 3] = 1.0
        else:
            cg[nb - 1] = 1.0
            cg[0:self._ng:2] = 1.0
        return nb, cg, cm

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
        nf = self.A_f.shape[0]
        Aa[:, f0:f0 + nf, f0:f0 + nf] = self.A_f
        Aa[:, f0:f0 + nf, n] = self.B_f
        if self.cl is not None:  # F_m = C_cl x_cl, ẋ_cl = A_cl x_cl + B_cl (command)
            self._route_through_current_loop(Aa)
        return Aa

    def _route_through_current_loop(self, Aa: np.ndarray) -> None:
        """Move the force column of ``Aa`` (k, n, n + 1) onto the current loop's output
        ``F_m = C_cl x_cl``; the command (column n) drives the current loop."""
        n = self.n_states
        ic = self.i_cl
        col = Aa[:, :, n].copy()
        Aa[:, :, n] = 0.0
        Aa[:, :, ic] += col[:, :, None] * self.cl.C[None, None, :]
        Aa[:, ic[:, None], ic[None, :]] = self.cl.A
        Aa[:, ic, n] = self.cl.B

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
        kp, ki, kd = gains_at_length(g6, length)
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
        nf = self.A_f.shape[0]
        A[f0:f0 + nf, f0:f0 + nf] = self.A_f
        bF = np.zeros(n)
        bF[:nb] = Bb[0]
        bF[f0:f0 + nf] = self.B_f
        if self.cl is not None:  # the command drives the current loop, which drives F_m
            Aa = np.concatenate([A, bF[:, None]], axis=1)[None]
            self._route_through_current_loop(Aa)
            A, bF = Aa[0, :, :n].copy(), Aa[0, :, n].copy()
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
        ints = [ng + nm, ng + nm + 1] if self._gripper_ints else []
        return np.concatenate([np.arange(ng), ints]).astype(np.int64)

    def loop_states(self) -> np.ndarray:
        """Indices of the states that can influence the encoder (the feedback loop)."""
        if self.plant == "reduced":
            return np.arange(self.n_states)
        keep = np.ones(self.n_states, dtype=bool)
        keep[self.gripper_states()] = False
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
        kp, ki, kd = gains_at_length(g6, length)
        A_cl, _ = self.closed_loop(length, gains)
        keep = self.loop_states()
        return frozen_loop_metrics(A_cl[np.ix_(keep, keep)], self.plant_to_encoder(length),
                                   pid_state_space(kp, ki, kd,
                                                   self.controller.derivative_omega), length)

    def force(self, r, y, zi, zd, kp, ki, kd, saturate: bool = True, ff=None):
        """2-DOF PID law (vectorised), N: ``sat(F_u + F_ff)``, or the sum unsaturated
        with ``saturate=False``.

        ``r`` reference (m), ``y`` encoder (m), ``zi``, ``zd`` the PID states, ``ff``
        the feedforward force F_ff (N; ``None``: none, :meth:`feedforward_force`).
        """
        wd = self.controller.derivative_omega
        bw = self.controller.setpoint_weight_p
        cw = self.controller.setpoint_weight_d
        f = kp * (bw * r - y) + ki * zi + kd * wd * ((cw * r - y) - zd)
        if ff is not None:
            f = f + ff
        fm = self.controller.force_limit
        return np.clip(f, -fm, fm) if (fm is not None and saturate) else f

    def feedforward_force(self, reference, t, side: str = "right"):
        """``F_ff = m̂ a_r(t) + c_v v_r(t)`` (N) of the reference at times ``t`` (s), or
        ``None`` without feedforward (:mod:`cddopt.controllers`, module notes)."""
        c = self.controller
        if not c.feedforward:
            return None
        return (c.feedforward_mass * reference.acceleration(t, side)
                + c.feedforward_viscous * reference.velocity(t, side))

    def clamped(self, e, fu):
        """Whether the anti-windup holds z_i (vectorised): a force limit is set,
        anti-windup is on, ``|F_u| > F_max`` and ``e · F_u > 0``."""
        if not self.controller.clamping:
            return np.zeros(np.shape(fu), dtype=bool)
        fm = self.controller.force_limit
        return (np.abs(fu) > fm) & (e * fu > 0)

