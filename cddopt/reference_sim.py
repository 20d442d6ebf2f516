"""The reference simulator: a tight-tolerance ``solve_ivp`` yardstick of the closed loop.

This module owns :class:`ReferenceSimulator` and the exact Chebyshev representation of
the LPV realisation in l that it evaluates in every right-hand-side call
(:class:`_ChebyshevInLength`).  The fixed-step solvers (:mod:`cddopt.fixed_step`) are
measured against it; the closed loop is :class:`cddopt.closed_loop.ClosedLoopModel`
(docs/model.md §2.5; §7: an adaptive solver must be restarted at every discontinuity
of the reference, so it is integrated piecewise between breakpoints).

Solver
------
``reference``
    scipy ``solve_ivp`` (DOP853, rtol 1e-10, atol 1e-12 by default), integrated
    piecewise between the breakpoints of r(t) and l(t) (and the controller samples),
    with the LPV model re-evaluated at l(t) in every right-hand-side call (through an
    exact Chebyshev expansion of its realisation in l, checked to 1e-11 against the
    model, see ``_ChebyshevInLength``).  Between two breakpoints r is linear (a step,
    pulses, a table) or one cubic of a point-to-point profile, evaluated exactly in
    every call, and so is the force feedforward ``m̂ a_r + c_v v_r``.
"""

from __future__ import annotations

import math

import numpy as np

from cddopt.closed_loop import BeamModel, ClosedLoopModel, FrameModel
from cddopt.controllers import ControllerOptions, expand_gains, gains_at_length
from cddopt.errors import ModelError, ParameterError
from cddopt.fixed_step import Simulator
from cddopt.metrics import SimResult
from cddopt.timegrid import DEFAULT_OUTPUT_DT, merge_nodes, nearest_node
from cddopt.trajectories import PiecewiseLinear, PointToPoint

__all__ = ["ReferenceSimulator"]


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


class ReferenceSimulator(Simulator):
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
        self._drive = self._drive_tables()
        bps = [self.reference.breakpoints, self.length.breakpoints]
        ts = self.controller.sample_period
        if ts is not None:
            bps.append(np.arange(0, int(math.floor(self.duration / ts + 1e-9)) + 1) * ts)
        self.nodes = merge_nodes(bps, self.duration)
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
        """Simulate with ``gains`` (3 for LTI, 6 for LPV; SI units) → :class:`SimResult`."""
        g6 = expand_gains(gains, self.controller.kind)
        _, reason = self._frozen_check(g6)
        states, fh_at_out, n_rhs, status_reason = self._integrate(g6)
        out = self._outputs(g6, states, fh_at_out)
        info = {"method": self.method, "rtol": self.rtol, "atol": self.atol,
                "n_rhs": n_rhs, "segments": int(self.nodes.size - 1)}
        if status_reason:
            k = int(np.max(np.nonzero(np.any(states != 0, axis=1))[0], initial=0)) + 1
            res = self.make_result(out, 0, k, reason, info)
            return SimResult(**{**{f: getattr(res, f) for f in res.__slots__},
                                "stable": False,
                                "reason": f"{res.reason}; {status_reason}".strip("; ")})
        return self.make_result(out, 0, self.t.size, reason, info)

    def _segment_reference(self, a: float, b: float, ra: float, rb: float):
        """``(r(t), F_ff(t))`` on the segment [a, b] (s) between breakpoints: r linear
        from ``ra`` to ``rb`` (m), or the profile's cubic there; F_ff (N) 0 without
        feedforward."""
        c = self.controller
        mass = c.feedforward_mass if c.feedforward else 0.0
        visc = c.feedforward_viscous
        ref = self.reference
        if isinstance(ref, PointToPoint):
            k = int(np.clip(np.searchsorted(ref.times, 0.5 * (a + b), "right") - 1, 0,
                            ref.times.size - 2))
            tk = float(ref.times[k])
            p0, v0, a0, j0 = (float(q) for q in ref.coef[k])
            if 0.5 * (a + b) >= ref.times[-1]:
                p0, v0, a0, j0 = float(ref.values[-1]), 0.0, 0.0, 0.0

            def rf(t):
                tau = t - tk
                return p0 + tau * (v0 + tau * (0.5 * a0 + tau * (j0 / 6.0)))

            def ff(t):
                tau = t - tk
                return mass * (a0 + tau * j0) + visc * (v0 + tau * (a0 + tau * 0.5 * j0))

            return rf, ff
        slope = (rb - ra) / (b - a)

        def rl(t):
            return ra + (rb - ra) * (t - a) / (b - a)

        return rl, (lambda t: visc * slope)

    def _drive_sample(self, g6: np.ndarray, t: float, r: float, x: np.ndarray,
                      ds: dict) -> float:
        """A sample through the drive (:func:`cddopt._kernels._drive_sample`, the same
        steps): ``ds`` holds the filter state, the delay line and the sample count."""
        m = self.model
        c = self.controller
        fA, fB, fC, fD, fidx, noise, qres, _nd = self._drive
        k = ds["k"]
        y = float(m.c_enc @ x) + noise[k]
        if qres > 0:
            y = qres * math.floor(y / qres + 0.5)
        kp, ki, kd = gains_at_length(g6, float(self.length(t)))
        ff = m.feedforward_force(self.reference, t)
        u = float(m.force(r, y, x[m.iz_i], x[m.iz_d], kp, ki, kd, saturate=False,
                          ff=None if ff is None else float(ff)))
        j = fidx[k]
        w = fD[j] * u + float(fC[j] @ ds["xf"])
        ds["xf"] = fA[j] @ ds["xf"] + fB[j] * u
        if not m.clamped(r - y, w):
            x[m.iz_i] += c.sample_period * (r - y)
        ad = math.exp(-c.derivative_omega * c.sample_period)
        x[m.iz_d] = ad * x[m.iz_d] + (1 - ad) * (c.setpoint_weight_d * r - y)
        cmd = w if c.force_limit is None else min(max(w, -c.force_limit), c.force_limit)
        ds["k"] = k + 1
        ds["line"].append(cmd)
        return ds["line"].pop(0)

    def _sample(self, g6: np.ndarray, t: float, r: float, x: np.ndarray,
                ds: dict | None = None) -> float:
        """Sampled-data controller sample at t (r right-continuous): update the PID states
        of x in place (:mod:`cddopt.controllers`), → the F_m held until the next one, N
        (through the drive with its state ``ds`` when the loop has one)."""
        if ds is not None:
            return self._drive_sample(g6, t, r, x, ds)
        m = self.model
        ts = self.controller.sample_period
        ad = math.exp(-self.controller.derivative_omega * ts)
        cw = self.controller.setpoint_weight_d
        kp, ki, kd = gains_at_length(g6, float(self.length(t)))
        y = float(m.c_enc @ x)
        ff = m.feedforward_force(self.reference, t)
        ff = None if ff is None else float(ff)
        fu = float(m.force(r, y, x[m.iz_i], x[m.iz_d], kp, ki, kd, saturate=False, ff=ff))
        f = float(m.force(r, y, x[m.iz_i], x[m.iz_d], kp, ki, kd, ff=ff))
        if not m.clamped(r - y, fu):
            x[m.iz_i] += ts * (r - y)
        x[m.iz_d] = ad * x[m.iz_d] + (1 - ad) * (cw * r - y)
        return f

    def _segment_rhs(self, g6: np.ndarray, a: float, b: float, ra: float, rb: float,
                     fhold: float, calls: list[int]):
        """Right-hand side ``f(t, x)`` of the closed loop on the segment [a, b] (s) between
        breakpoints, r linear from ``ra`` to ``rb`` (m), ``A_aug`` at l(t); a sampled
        controller holds F_m = ``fhold``.  ``calls[0]`` counts the calls."""
        m = self.model
        n = m.n_states
        wd = self.controller.derivative_omega
        fm = self.controller.force_limit
        bw = self.controller.setpoint_weight_p
        cw = self.controller.setpoint_weight_d
        clamp = self.controller.clamping
        sampled = self.controller.sample_period is not None
        ffon = self.controller.feedforward
        rfun, fffun = self._segment_reference(a, b, ra, rb)

        def rhs(t, xx):
            calls[0] += 1
            l = float(self.length(t)) if not self._constant else float(self.length.values[0])
            Aa = self._aug(l)
            r = rfun(t)
            y = m.c_enc @ xx
            e = r - y
            if sampled:
                dx = Aa[:, :n] @ xx + Aa[:, n] * fhold
                return dx  # the PID rows of A_aug are zero: states jump at samples
            kp, ki, kd = gains_at_length(g6, l)
            ed = cw * r - y
            fu = kp * (bw * r - y) + ki * xx[m.iz_i] + kd * wd * (ed - xx[m.iz_d])
            if ffon:
                fu += fffun(t)
            f = fu if fm is None else min(max(fu, -fm), fm)
            dx = Aa[:, :n] @ xx + Aa[:, n] * f
            dx[m.iz_i] = 0.0 if (clamp and abs(fu) > fm and e * fu > 0) else e
            dx[m.iz_d] = wd * (ed - xx[m.iz_d])
            return dx

        return rhs

    def _integrate(self, g6: np.ndarray) -> tuple[np.ndarray, np.ndarray, int, str]:
        """``solve_ivp`` segment by segment between the breakpoints (and samples) →
        states at the output times, the held F_m there (sampled controller), the number
        of right-hand-side calls and a failure reason ('' if none)."""
        from scipy.integrate import solve_ivp

        m = self.model
        sampled = self.controller.sample_period is not None
        x = np.zeros(m.n_states)
        states = np.zeros((self.t.size, m.n_states))
        t_tol = 1e-9 * max(self.duration, 1e-3)
        calls = [0]
        fhold = 0.0
        status_reason = ""
        samples = set()
        if sampled:
            ts = self.controller.sample_period
            samp = np.arange(0, int(math.floor(self.duration / ts + 1e-9)) + 1) * ts
            samples = set(nearest_node(self.nodes, samp).tolist())
        fh_at_out = np.zeros(self.t.size)
        ds = None
        if self._drive is not None:
            ds = {"k": 0, "xf": np.zeros(self._drive[0].shape[1]),
                  "line": [0.0] * self._drive[7]}
        for k in range(self.nodes.size - 1):
            a, b = float(self.nodes[k]), float(self.nodes[k + 1])
            ra = float(self.reference(a, "right"))
            rb = float(self.reference(b, "left"))
            if sampled and k in samples:
                fhold = self._sample(g6, a, ra, x, ds)
            sel = np.nonzero((self.t >= a - t_tol) & (self.t <= b + t_tol))[0]
            t_eval = np.concatenate([np.clip(self.t[sel], a, b), [b]])
            if sel.size and t_eval[-2] >= b:
                t_eval = t_eval[:-1]
            sol = solve_ivp(self._segment_rhs(g6, a, b, ra, rb, fhold, calls), (a, b), x,
                            method=self.method, rtol=self.rtol, atol=self.atol,
                            t_eval=t_eval)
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
            fh_at_out[-1] = self._sample(g6, self.duration, float(self.r[-1]), x, ds)
            states[-1] = x
        return states, fh_at_out, calls[0], status_reason

    def _outputs(self, g6: np.ndarray, states: np.ndarray, fh_at_out: np.ndarray
                 ) -> np.ndarray:
        """Output columns x_m, x_c, x_g, encoder, F_m, z_i at the output times; F_m with
        the right-continuous r and the gains at l(t) (the held F_m of a sampled one)."""
        m = self.model
        if self.controller.sample_period is not None:
            F = fh_at_out
        else:
            kp, ki, kd = gains_at_length(g6, self.l)
            F = m.force(self.r, states @ m.c_enc, states[:, m.iz_i], states[:, m.iz_d], kp, ki,
                        kd, ff=m.feedforward_force(self.reference, self.t))
        return np.column_stack([states @ m.c_m, states @ m.c_c, states @ m.c_g,
                                states @ m.c_enc, F, states[:, m.iz_i]])
