"""Compiled fixed-step kernels of the closed loop (numba, ``cache=True``).

Everything a kernel needs comes in as arguments (C-contiguous float64 / int64 arrays
and scalars): no module-level constants are frozen into the compiled code.

The plant right-hand side is one sparse (CSR) product with the augmented vector
``w = [x, F_m]``; the two controller rows are computed explicitly (the 2-DOF PID of
:mod:`cddopt.controllers`, set-point weights b, c; the clamp makes ż_i conditional)::

    ẋ = A_aug(l_block) w    (rows z_i, z_d of A_aug are zero),
    y = c_encᵀ x,   e = r − y,   e_p = b r − y,   e_d = c r − y,
    F_u = K_P e_p + K_I z_i + K_D ω_d (e_d − z_d) (+ F_ff),   F_m = sat(F_u),
    ż_i = 0 if (clamp and |F_u| > F_max and e F_u > 0) else e,
    ż_d = −ω_d z_d + ω_d e_d,                       K_X = K_X0 + l_block K_X1

(each of e, e_p, e_d is ``b r`` minus the encoder terms one by one, and ż_d is written
as the CSR row ``0 + (−ω_d) z_d + ω_d e`` was, so that b = c = 1 without a clamp gives
the operations of the 1-DOF law bit for bit).  ``A_aug`` holds the plant and the
frame/carriage; its values are prepared per length block, its sparsity pattern is
shared.  ``clamp`` is true when a force limit is set and anti-windup is on.

Feedforward (``ff`` true): F_ff is given per step at its ends (``f0``, ``f1``, N) and
interpolated linearly inside it as r is (exact for the mass term of a point-to-point
profile, whose acceleration is piecewise linear); it is added to F_u after the PID
terms, so that with ``ff`` false the operations are those without feedforward, bit
for bit.  A sampled controller samples it with the PID.

Current loop: behind a sampled PID the command c of the drive's current loop is held
between samples, so its states (``icl``, 1 or 2) have the closed form
``x_cl(τ + σ) = e^{Aσ} x_cl(τ) + A⁻¹(e^{Aσ} − I) B c`` (:func:`cl_propagator`).  The
sampled path sets them to it at every RK4 stage (σ = 0, h/2, h) and at the end of the
step instead of integrating them; the plant rows read F_m = C x_cl from them, so the
current loop's pole does not limit the step (docs/model.md §3).  Behind a continuous
PID they are integrated by RK4 with the rest.

Status codes returned by the kernels: 0 ok, 1 the output left the divergence bound,
2 a state became non-finite.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

STATUS_OK, STATUS_BOUND, STATUS_NONFINITE = 0, 1, 2


@njit(cache=True, inline="always")
def _sat(f, fmax):
    """clip(f, −F_max, F_max); no limit when ``fmax`` is 0."""
    if fmax > 0.0:
        if f > fmax:
            f = fmax
        elif f < -fmax:
            f = -fmax
    return f


@njit(cache=True, inline="always")
def _force_ff(ep, ed, zi, zd, kp, ki, kd, wd, fmax, ffv, ff):
    """F_m = sat(F_u + F_ff) (F_ff = ``ffv`` added after the PID terms when ``ff``)."""
    fu = kp * ep + ki * zi + kd * wd * (ed - zd)
    if ff:
        fu += ffv
    return _sat(fu, fmax)


@njit(cache=True, inline="always")
def _errors(X, r, enc_idx, enc_val, bw, cw):
    """``(e, e_p, e_d) = (r − y, b r − y, c r − y)``, y the encoder row applied to X."""
    e = r
    ep = bw * r
    ed = cw * r
    for k in range(enc_idx.size):
        c = enc_val[k] * X[enc_idx[k]]
        e -= c
        ep -= c
        ed -= c
    return e, ep, ed


@njit(cache=True, inline="always")
def _clamped(e, fu, fmax, clamp):
    """Conditional integration: hold z_i when saturated and e would push further."""
    return clamp and (fu > fmax or fu < -fmax) and e * fu > 0.0


@njit(cache=True, inline="always")
def _dot(c, x, n):
    s = 0.0
    for i in range(n):
        s += c[i] * x[i]
    return s


@njit(cache=True)
def cl_propagator(m, a00, a01, a10, a11, b0, b1, t):
    """``Φ = e^{A t}`` and ``Γ = A⁻¹ (e^{A t} − I) B`` of the current loop (``m`` = 1 or
    2 states, ``A = [[a00, a01], [a10, a11]]``, ``B = [b0, b1]``, A invertible: the lag's
    poles are in the open left half-plane), so that over an interval of constant command
    u the loop's state is ``x(τ + t) = Φ x(τ) + Γ u`` exactly (module notes).

    Returns ``(Φ00, Φ01, Φ10, Φ11, Γ0, Γ1)`` (the entries of index 1 are 0 for m = 1).
    For m = 2 the closed form of the 2 × 2 exponential with eigenvalues σ ± jω
    (``e^{σt} [cos ωt I + sin ωt / ω (A − σ I)]``), σ ± ω (cosh, sinh) or a double σ.
    A singular A is taken as A = 0 (Φ = I, Γ = t B): only the all-zero values of
    :func:`cddopt.fixed_step.compile_kernels` make one.
    """
    if m == 1:
        if a00 == 0.0:
            return 1.0, 0.0, 0.0, 0.0, t * b0, 0.0
        return math.exp(a00 * t), 0.0, 0.0, 0.0, math.expm1(a00 * t) / a00 * b0, 0.0
    det = a00 * a11 - a01 * a10
    if det == 0.0:
        return 1.0, 0.0, 0.0, 1.0, t * b0, t * b1
    sig = 0.5 * (a00 + a11)
    disc = sig * sig - det
    if disc < 0.0:
        w = math.sqrt(-disc)
        c = math.cos(w * t)
        q = math.sin(w * t) / w
    elif disc > 0.0:
        w = math.sqrt(disc)
        c = math.cosh(w * t)
        q = math.sinh(w * t) / w
    else:
        c = 1.0
        q = t
    g = math.exp(sig * t)
    p00 = g * (c + q * (a00 - sig))
    p01 = g * q * a01
    p10 = g * q * a10
    p11 = g * (c + q * (a11 - sig))
    # Γ = A⁻¹ (Φ − I) B, A⁻¹ = [[a11, −a01], [−a10, a00]] / det
    u0 = (p00 - 1.0) * b0 + p01 * b1
    u1 = p10 * b0 + (p11 - 1.0) * b1
    return p00, p01, p10, p11, (a11 * u0 - a01 * u1) / det, (a00 * u1 - a10 * u0) / det


#: Relative difference of two RK4 steps that share the current loop's propagators
#: (:func:`cl_row`).
CL_STEP_RTOL: float = 1e-12


@njit(cache=True)
def cl_add(clh, clp, k, m, a00, a01, a10, a11, b0, b1, h):
    """Row ``k`` of the current loop's propagators for the RK4 step h: ``clh[k] = h``
    and ``clp[k]`` its propagators over h/2 (columns 0-5) and h (6-11) as
    :func:`cl_propagator` returns them; the arrays, twice as long when they were full.

    A run has a few distinct steps (the output period, the sample period and the
    remainders between their nodes: 4 at 8 kHz on the 100 µs output grid), so each is
    computed once, when it first occurs (:func:`cl_row` finds it, inline, after): the
    exponentials at every change of step cost ~40 ns a step."""
    if k == clh.size:
        clh = np.concatenate((clh, np.empty(k)))
        clp = np.concatenate((clp, np.empty((k, 12))))
    ph = cl_propagator(m, a00, a01, a10, a11, b0, b1, 0.5 * h)
    pf = cl_propagator(m, a00, a01, a10, a11, b0, b1, h)
    for c in range(6):
        clp[k, c] = ph[c]
        clp[k, 6 + c] = pf[c]
    clh[k] = h
    return clh, clp


@njit(cache=True, inline="always")
def cl_row(clh, k, h) -> int:
    """The row of step h among the first ``k`` of ``clh`` (:func:`cl_add`), −1 if
    none.  Steps equal to ``CL_STEP_RTOL`` share a row: a grid's steps differ in their
    last bits (65 distinct values at 8 kHz on the 100 µs output grid, 4 steps), and the
    propagators of a step 1e-12 longer differ by ~ω_c·h·1e-12 < 1e-11."""
    for i in range(k):
        if abs(clh[i] - h) <= CL_STEP_RTOL * h:
            return i
    return -1


@njit(cache=True)
def cl_coefficients(indptr, indices, vals, icl, n):
    """``(m, a00, a01, a10, a11, b0, b1)``: the current loop's ``A`` and ``B`` read from
    its rows ``icl`` of ``A_aug`` (values of knot 0: they do not depend on l; column
    ``n`` is the held command).  Absent entries are 0."""
    m = icl.size
    a = np.zeros((2, 2))
    b = np.zeros(2)
    for i in range(m):
        for k in range(indptr[icl[i]], indptr[icl[i] + 1]):
            c = indices[k]
            if c == n:
                b[i] = vals[0, k]
            for j in range(m):
                if c == icl[j]:
                    a[i, j] = vals[0, k]
    return m, a[0, 0], a[0, 1], a[1, 0], a[1, 1], b[0], b[1]


@njit(cache=True, inline="always")
def _cl_exact(S, X, icl, P, q, o, f):
    """``S[icl] = Φ X[icl] + Γ f``: the current loop's exact state after h/2 (``o`` = 0)
    or h (``o`` = 6) of row ``q`` of the propagators ``P`` (:func:`cl_add`:
    ``Φ00, Φ01, Φ10, Φ11, Γ0, Γ1`` from column ``o``) under the held command f (the
    operations of the unrolled kernels, :mod:`cddopt._kernelgen`)."""
    if icl.size == 1:
        S[icl[0]] = P[q, o] * X[icl[0]] + P[q, o + 4] * f
    else:
        x0 = X[icl[0]]
        x1 = X[icl[1]]
        S[icl[0]] = P[q, o] * x0 + P[q, o + 1] * x1 + P[q, o + 4] * f
        S[icl[1]] = P[q, o + 2] * x0 + P[q, o + 3] * x1 + P[q, o + 5] * f


@njit(cache=True)
def _csr_rows(indptr, indices, vals, w, out, lo, hi):
    for i in range(lo, hi):
        s = 0.0
        for k in range(indptr[i], indptr[i + 1]):
            s += vals[k] * w[indices[k]]
        out[i] = s


@njit(cache=True)
def _record(x, n, c_m, c_c, c_g, f, out, j):
    xm = _dot(c_m, x, n)
    xc = _dot(c_c, x, n)
    out[j, 0] = xm
    out[j, 1] = xc
    out[j, 2] = _dot(c_g, x, n)
    out[j, 3] = xm - xc
    out[j, 4] = f


@njit(cache=True)
def _rhs(xs, rr, w, kout, lo, hi, n1, indptr, indices, v, c_enc, c_m, cosim, xc_hold,
         f_frame, ffv, ff, kp, ki, kd, wd, fmax, iz_i, iz_d, bw, cw, clamp):
    """Slopes of rows [lo, hi) at the stage state xs, reference rr and feedforward ffv
    (continuous controller; ``cosim``: the encoder with the held x_c, the frame rows
    driven by the held ``f_frame``)."""
    n = c_enc.size
    if cosim:
        y = _dot(c_m, xs, n) - xc_hold
    else:
        y = _dot(c_enc, xs, n)
    e = rr - y
    ep = bw * rr - y
    ed = cw * rr - y
    fu = kp * ep + ki * xs[iz_i] + kd * wd * (ed - xs[iz_d])
    if ff:
        fu += ffv
    f = _sat(fu, fmax)
    for i in range(n):
        w[i] = xs[i]
    w[n] = f
    if cosim:
        if lo < n1:
            _csr_rows(indptr, indices, v, w, kout, lo, min(hi, n1))
        if hi > n1:
            w[n] = f_frame
            _csr_rows(indptr, indices, v, w, kout, max(lo, n1), hi)
    else:
        _csr_rows(indptr, indices, v, w, kout, lo, hi)
    if lo <= iz_i < hi:
        kout[iz_d] = -wd * xs[iz_d] + wd * ed
        kout[iz_i] = 0.0 if _clamped(e, fu, fmax, clamp) else e


@njit(cache=True)
def _rk4(x, h, ra, rb, lo, hi, n1, work, indptr, indices, v, c_enc, c_m, cosim, xc_hold,
         f_frame, ffs, kp, ki, kd, wd, fmax, iz_i, iz_d, bw, cw, clamp):
    """One classical RK4 step of size h on rows [lo, hi); r linear from ra to rb, the
    feedforward ``ffs = (F_ff at the start, at the end, on)`` likewise."""
    n = x.size
    w = work[0]
    k1 = work[1]
    k2 = work[2]
    k3 = work[3]
    k4 = work[4]
    xs = work[5]
    rmid = 0.5 * (ra + rb)
    fa, fb, ff = ffs
    fmid = 0.5 * (fa + fb)
    for i in range(n):
        xs[i] = x[i]
    _rhs(xs, ra, w, k1, lo, hi, n1, indptr, indices, v, c_enc, c_m, cosim, xc_hold,
         f_frame, fa, ff, kp, ki, kd, wd, fmax, iz_i, iz_d, bw, cw, clamp)
    for i in range(lo, hi):
        xs[i] = x[i] + 0.5 * h * k1[i]
    _rhs(xs, rmid, w, k2, lo, hi, n1, indptr, indices, v, c_enc, c_m, cosim, xc_hold,
         f_frame, fmid, ff, kp, ki, kd, wd, fmax, iz_i, iz_d, bw, cw, clamp)
    for i in range(lo, hi):
        xs[i] = x[i] + 0.5 * h * k2[i]
    _rhs(xs, rmid, w, k3, lo, hi, n1, indptr, indices, v, c_enc, c_m, cosim, xc_hold,
         f_frame, fmid, ff, kp, ki, kd, wd, fmax, iz_i, iz_d, bw, cw, clamp)
    for i in range(lo, hi):
        xs[i] = x[i] + h * k3[i]
    _rhs(xs, rb, w, k4, lo, hi, n1, indptr, indices, v, c_enc, c_m, cosim, xc_hold,
         f_frame, fb, ff, kp, ki, kd, wd, fmax, iz_i, iz_d, bw, cw, clamp)
    for i in range(lo, hi):
        x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@njit(cache=True, inline="always")
def _record_csr(x, optr, oidx, oval, f, out, j, iz_i):
    """Rows x_m, x_c, x_g of the output matrix in CSR form (optr has 4 entries), the
    encoder, F_m and the integral state z_i."""
    for q in range(3):
        acc = 0.0
        for k in range(optr[q], optr[q + 1]):
            acc += oval[k] * x[oidx[k]]
        out[j, q] = acc
    out[j, 3] = out[j, 0] - out[j, 1]
    out[j, 4] = f
    out[j, 5] = x[iz_i]


@njit(cache=True)
def _check(out, j):
    a = abs(out[j, 3])
    g = abs(out[j, 2])
    f = abs(out[j, 4])
    if not (np.isfinite(a) and np.isfinite(g) and np.isfinite(f)):
        return STATUS_NONFINITE
    return STATUS_OK


@njit(cache=True, inline="always")
def _record_checked(x, optr, oidx, oval, f, out, j, iz_i, bound):
    """:func:`_record_csr` of output row ``j``, then ``(status, rows done)``: non-finite
    (row ``j`` not counted), past the divergence ``bound`` (encoder or gripper; row ``j``
    counted), or ok — the end of a recorded step of the sampled and the co-simulation
    kernels, which return at once unless the status is ok."""
    _record_csr(x, optr, oidx, oval, f, out, j, iz_i)
    if _check(out, j) != STATUS_OK:
        return STATUS_NONFINITE, j
    if abs(out[j, 3]) > bound or abs(out[j, 2]) > bound:
        return STATUS_BOUND, j + 1
    return STATUS_OK, j + 1


@njit(cache=True, inline="always")
def _stage(S, K, indptr, indices, v, unit_rows, unit_cols, enc_idx, enc_val, n, r, kp, ki,
           kd, wd, fmax, sampled, fhold, iz_i, iz_d, bw, cw, clamp, ffv, ff):
    """K[:n] = A_aug(v) [S[:n]; F] plus the PID rows, monolithic loop (S[n] set here).

    Rows ``unit_rows`` are kinematic (ẋ_i = x_j, coefficient 1) and bypass the CSR
    product (their CSR rows are empty); the PID rows are empty in the CSR and written
    after it (continuous controller; zero for a sampled one).  ``ffv``: F_ff at this
    stage (added when ``ff``).
    """
    e, ep, ed = _errors(S, r, enc_idx, enc_val, bw, cw)
    fu = 0.0
    if sampled:
        f = fhold
    else:
        fu = kp * ep + ki * S[iz_i] + kd * wd * (ed - S[iz_d])
        if ff:
            fu += ffv
        f = _sat(fu, fmax)
    S[n] = f
    for i in range(n):
        acc = 0.0
        for k in range(indptr[i], indptr[i + 1]):
            acc += v[k] * S[indices[k]]
        K[i] = acc
    for q in range(unit_rows.size):
        K[unit_rows[q]] = S[unit_cols[q]]
    if not sampled:
        K[iz_d] = -wd * S[iz_d] + wd * ed
        K[iz_i] = 0.0 if _clamped(e, fu, fmax, clamp) else e


@njit(cache=True, inline="always")
def _sample(X, r, enc_idx, enc_val, kp, ki, kd, wd, fmax, iz_i, iz_d, bw, cw, clamp, update,
            ad, ts, ffv, ff):
    """F_m = sat(F_u + F_ff) at the state X, reference r and feedforward ffv (right-
    continuous values); with ``update`` also the sampled-data controller update of
    X[iz_i], X[iz_d] (module notes of :mod:`cddopt.controllers`)."""
    e, ep, ed = _errors(X, r, enc_idx, enc_val, bw, cw)
    fu = kp * ep + ki * X[iz_i] + kd * wd * (ed - X[iz_d])
    if ff:
        fu += ffv
    f = _sat(fu, fmax)
    if update:
        if not _clamped(e, fu, fmax, clamp):
            X[iz_i] += ts * e
        X[iz_d] = ad * X[iz_d] + (1.0 - ad) * ed
    return f


@njit(cache=True, inline="always")
def _drive_sample(X, r, enc_idx, enc_val, kp, ki, kd, wd, fmax, iz_i, iz_d, bw, cw, clamp,
                  ad, ts, ffv, ff, dv, st):
    """The sampled PID through the drive (:mod:`cddopt.controllers`, module notes): the
    encoder with noise and quantisation, the PID and feedforward, the filter chain, the
    clamp on the filtered command, the saturation and the delay line; updates the PID
    and filter states and returns the command applied (held) from now on.

    ``dv = (fA, fB, fC, fD, fidx, noise, qres, xf, xtmp, buf)``: the filter chain's
    realisations (one per index ``fidx[k]`` of sample k), the noise of each sample (m),
    the encoder resolution (m, 0: exact), the filter state and scratch, the delay line;
    ``st = [k, position in the delay line]``.
    """
    fA, fB, fC, fD, fidx, noise, qres, xf, xtmp, buf = dv
    k = st[0]
    y = 0.0
    for q in range(enc_idx.size):
        y += enc_val[q] * X[enc_idx[q]]
    y += noise[k]
    if qres > 0.0:
        y = qres * np.floor(y / qres + 0.5)
    e = r - y
    ep = bw * r - y
    ed = cw * r - y
    u = kp * ep + ki * X[iz_i] + kd * wd * (ed - X[iz_d])
    if ff:
        u += ffv
    m = fidx[k]
    nf = xf.size
    w = fD[m] * u
    for i in range(nf):
        w += fC[m, i] * xf[i]
    for i in range(nf):
        acc = fB[m, i] * u
        for j in range(nf):
            acc += fA[m, i, j] * xf[j]
        xtmp[i] = acc
    for i in range(nf):
        xf[i] = xtmp[i]
    if not _clamped(e, w, fmax, clamp):
        X[iz_i] += ts * e
    X[iz_d] = ad * X[iz_d] + (1.0 - ad) * ed
    c = _sat(w, fmax)
    st[0] = k + 1
    if buf.size == 0:
        return c
    p = st[1]
    applied = buf[p]
    buf[p] = c
    st[1] = (p + 1) % buf.size
    return applied


@njit(cache=True, inline="always")
def _gains_at(gains, l):
    """``(K_P, K_I, K_D)`` at length l: ``K_X = K_X0 + l K_X1`` (``gains`` the 6-vector)."""
    return gains[0] + l * gains[1], gains[2] + l * gains[3], gains[4] + l * gains[5]


@njit(cache=True, inline="always")
def _interp_vals(vals, kk, tm, vm, nnz):
    """``vm = vals[kk] + tm (vals[kk + 1] − vals[kk])``: the LPV values at θ = tm (``nnz``
    the number of values, passed so that the loop bound is a local)."""
    for k in range(nnz):
        vm[k] = vals[kk, k] + tm * (vals[kk + 1, k] - vals[kk, k])


@njit(cache=True)
def closed_loop_kernel(x0, hs, kidx, th0, dth, r0, r1, f0, f1, ff, nsub, rec, sample_end, indptr,
                       indices, vals, unit_rows, unit_cols, lknot, interp, enc_idx, enc_val,
                       optr, oidx, oval, gains, wd, fmax, sampled, iz_i, iz_d, ad, ts, bw, cw,
                       clamp, bound, out, drive_on, dv, icl):
    """Monolithic RK4 over the fixed grid ``hs`` (each step split in ``nsub``).

    Step s lies in the length-knot interval ``kidx[s]``; the LPV values and l are
    interpolated linearly between knots ``k`` and ``k+1`` (when ``interp``) at the
    middle of each (sub-)step, ``θ = th0[s] + …`` with ``dth[s]`` = step / knot spacing,
    and held over that (sub-)step (a second-order error in the step, ~1e-9 here).
    ``r0[s]``, ``r1[s]``: reference at the start (right value) and end (left value) of
    step s; r is linear inside a step because every breakpoint is a grid node (the
    exact values of a point-to-point profile at the ends, linear in between);
    ``f0[s]``, ``f1[s]``: the feedforward force likewise (used when ``ff``).
    ``rec[s]``: output row written at the end of step s (−1: none).  ``sample_end[s]``:
    a controller sample at the end of step s (sampled-data mode).  The encoder row is
    given sparse (``enc_idx``, ``enc_val``).  Columns of ``out``: x_m, x_c, x_g,
    encoder, F_m, z_i.  ``bw``, ``cw``: set-point weights b, c; ``clamp``: conditional
    integration in saturation.  ``drive_on``: the samples run through the drive
    (:func:`_drive_sample`, its data ``dv``).  ``icl``: the current loop's states when
    its command is held (a sampled controller; else empty): they are not integrated by
    RK4 but set at each stage to their exact value (:func:`cl_propagator`, the held
    ``fhold``), which the plant rows read.  Returns ``(status, n_rows_written)``.
    """
    n = x0.size
    X = np.zeros(n + 1)  # the state, then F_m (the stage product reads [x; F_m])
    S = np.zeros(n + 1)
    k1, k2, k3, k4 = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
    X[:n] = x0
    fhold = 0.0
    l = lknot[kidx[0]] + th0[0] * (lknot[kidx[0] + 1] - lknot[kidx[0]])
    kp, ki, kd = _gains_at(gains, l)
    st = np.zeros(2, dtype=np.int64)
    if drive_on:
        f = _drive_sample(X, r0[0], enc_idx, enc_val, kp, ki, kd, wd, fmax, iz_i, iz_d, bw,
                          cw, clamp, ad, ts, f0[0], ff, dv, st)
    else:
        f = _sample(X, r0[0], enc_idx, enc_val, kp, ki, kd, wd, fmax, iz_i, iz_d, bw, cw,
                    clamp, sampled, ad, ts, f0[0], ff)
    if sampled:
        fhold = f
    _record_csr(X, optr, oidx, oval, f, out, 0, iz_i)
    n_done = 1
    n_steps = hs.size
    nnz = indices.size
    vm = vals[0].copy()  # the LPV values of the (sub-)step, knot 0 while l is constant
    kp, ki, kd = _gains_at(gains, lknot[0])
    ncl = icl.size
    m, a00, a01, a10, a11, b0, b1 = cl_coefficients(indptr, indices, vals, icl, n)
    clh = np.empty(8)
    clp = np.empty((8, 12))
    ncl_rows = 0
    hcl = -1.0
    q = 0
    for s in range(n_steps):
        h = hs[s] / nsub
        kk = kidx[s]
        la = lknot[kk]
        dl = lknot[kk + 1] - la
        dt_sub = dth[s] / nsub
        dr = (r1[s] - r0[s]) / nsub
        dff = (f1[s] - f0[s]) / nsub
        if ncl > 0 and h != hcl:
            q = cl_row(clh, ncl_rows, h)
            if q < 0:  # a step not seen before in this run
                clh, clp = cl_add(clh, clp, ncl_rows, m, a00, a01, a10, a11, b0, b1, h)
                q = ncl_rows
                ncl_rows += 1
            hcl = h
        for j in range(nsub):
            if interp:
                tm = th0[s] + (j + 0.5) * dt_sub
                _interp_vals(vals, kk, tm, vm, nnz)
                kp, ki, kd = _gains_at(gains, la + tm * dl)
            ra = r0[s] + j * dr
            rb = ra + dr
            rmid = 0.5 * (ra + rb)
            fa = f0[s] + j * dff
            fb = fa + dff
            fmid = 0.5 * (fa + fb)
            for i in range(n):
                S[i] = X[i]
            _stage(S, k1, indptr, indices, vm, unit_rows, unit_cols, enc_idx, enc_val, n,
                   ra, kp, ki, kd, wd, fmax, sampled, fhold, iz_i, iz_d, bw, cw, clamp,
                   fa, ff)
            for i in range(n):
                S[i] = X[i] + 0.5 * h * k1[i]
            if ncl > 0:
                _cl_exact(S, X, icl, clp, q, 0, fhold)
            _stage(S, k2, indptr, indices, vm, unit_rows, unit_cols, enc_idx, enc_val, n,
                   rmid, kp, ki, kd, wd, fmax, sampled, fhold, iz_i, iz_d, bw, cw, clamp,
                   fmid, ff)
            for i in range(n):
                S[i] = X[i] + 0.5 * h * k2[i]
            if ncl > 0:
                _cl_exact(S, X, icl, clp, q, 0, fhold)
            _stage(S, k3, indptr, indices, vm, unit_rows, unit_cols, enc_idx, enc_val, n,
                   rmid, kp, ki, kd, wd, fmax, sampled, fhold, iz_i, iz_d, bw, cw, clamp,
                   fmid, ff)
            for i in range(n):
                S[i] = X[i] + h * k3[i]
            if ncl > 0:
                _cl_exact(S, X, icl, clp, q, 6, fhold)
            _stage(S, k4, indptr, indices, vm, unit_rows, unit_cols, enc_idx, enc_val, n,
                   rb, kp, ki, kd, wd, fmax, sampled, fhold, iz_i, iz_d, bw, cw, clamp,
                   fb, ff)
            for i in range(n):
                X[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            for i in range(ncl):  # the exact end value (stage 4's), not RK4's
                X[icl[i]] = S[icl[i]]
        if sample_end[s] or rec[s] >= 0:
            # right-continuous values at the end of the step
            rnext = r0[s + 1] if s + 1 < n_steps else r1[s]
            fnext = f0[s + 1] if s + 1 < n_steps else f1[s]
            kpn, kin, kdn = _gains_at(gains, la + (th0[s] + dth[s]) * dl)
            if drive_on and sample_end[s]:
                f = _drive_sample(X, rnext, enc_idx, enc_val, kpn, kin, kdn, wd, fmax, iz_i,
                                  iz_d, bw, cw, clamp, ad, ts, fnext, ff, dv, st)
            elif not drive_on:
                f = _sample(X, rnext, enc_idx, enc_val, kpn, kin, kdn, wd, fmax, iz_i, iz_d,
                            bw, cw, clamp, sampled and sample_end[s], ad, ts, fnext, ff)
            if sampled and sample_end[s]:
                fhold = f
            if rec[s] >= 0:
                if sampled:
                    f = fhold
                j = rec[s]
                rec_status, n_done = _record_checked(X, optr, oidx, oval, f, out, j, iz_i,
                                                     bound)
                if rec_status != STATUS_OK:
                    return rec_status, n_done
    return STATUS_OK, n_done


@njit(cache=True)
def cosim_kernel(x0, hs, kidx, th0, dth, r0, r1, f0, f1, ff, nsub, rec, group_ptr, indptr,
                 indices, vals,
                 lknot, interp,
                 c_enc, c_m, c_c, c_g, c_f, cl_on, gains, wd, fmax, iz_i, iz_d, n1,
                 gauss_seidel, bw, cw, clamp, bound, out):
    """Co-simulation: subsystem 1 = rows [0, n1) (beam + controller), subsystem 2 = rows
    [n1, n) (frame/carriage), exchanging x_c and F_m by zero-order hold at the start
    of each macro step (fine steps ``group_ptr[g] … group_ptr[g+1]``, RK4 each).

    Jacobi (``gauss_seidel=False``): both subsystems use the values exchanged at the
    start of the macro step.  Gauss–Seidel: subsystem 2 (frame/carriage) is advanced
    first with F_m held at its start value; subsystem 1 (beam + controller) is then
    advanced with x_c held at subsystem 2's new value at the end of the macro step.
    Recorded F_m is the controller output (computed with the held x_c).  The LPV
    values are interpolated between length knots at the middle of each fine step.
    The feedforward (``ff``: ``f0``, ``f1`` as in :func:`closed_loop_kernel`) enters
    the controller's force, the held F_m of the frame included.  With a current loop
    (``cl_on``) its states are in subsystem 1, driven by the controller's force, and the
    frame's held F_m is its output ``c_f`` x at the start of the macro step.
    """
    n = x0.size
    x = x0.copy()
    work = np.zeros((6, n + 1))
    nnz = indices.size
    v = np.empty(nnz)
    l0 = lknot[kidx[0]] + th0[0] * (lknot[kidx[0] + 1] - lknot[kidx[0]])
    y = _dot(c_enc, x, n)
    kp, ki, kd = _gains_at(gains, l0)
    fstart = _force_ff(bw * r0[0] - y, cw * r0[0] - y, x[iz_i], x[iz_d], kp, ki, kd, wd,
                       fmax, f0[0], ff)
    _record(x, n, c_m, c_c, c_g, fstart, out, 0)
    out[0, 5] = x[iz_i]
    n_done = 1
    n_steps = hs.size
    n_pass = 2 if gauss_seidel else 1
    for g in range(group_ptr.size - 1):
        s0 = group_ptr[g]
        s1 = group_ptr[g + 1]
        lb = lknot[kidx[s0]] + th0[s0] * (lknot[kidx[s0] + 1] - lknot[kidx[s0]])
        xc_hold = _dot(c_c, x, n)
        y = _dot(c_m, x, n) - xc_hold
        kp, ki, kd = _gains_at(gains, lb)
        f_hold = _force_ff(bw * r0[s0] - y, cw * r0[s0] - y, x[iz_i], x[iz_d], kp, ki, kd,
                           wd, fmax, f0[s0], ff)
        if cl_on:
            f_hold = _dot(c_f, x, n)
        for p in range(n_pass):
            # Gauss–Seidel: the frame/carriage rows first, then beam + controller
            lo = (n1 if p == 0 else 0) if gauss_seidel else 0
            hi = (n if p == 0 else n1) if gauss_seidel else n
            if gauss_seidel and p == 1:
                # x_c held at the frame's new value (end of the macro step)
                xc_hold = _dot(c_c, x, n)
            for s in range(s0, s1):
                kq = kidx[s]
                tm = th0[s] + 0.5 * dth[s] if interp else 0.0
                _interp_vals(vals, kq, tm, v, nnz)
                kp, ki, kd = _gains_at(gains, lknot[kq] + tm * (lknot[kq + 1] - lknot[kq]))
                hsub = hs[s] / nsub
                dr = (r1[s] - r0[s]) / nsub
                dff = (f1[s] - f0[s]) / nsub
                for j in range(nsub):
                    _rk4(x, hsub, r0[s] + j * dr, r0[s] + (j + 1) * dr, lo, hi, n1, work,
                         indptr, indices, v, c_enc, c_m, True, xc_hold, f_hold,
                         (f0[s] + j * dff, f0[s] + (j + 1) * dff, ff),
                         kp, ki, kd, wd, fmax, iz_i, iz_d, bw, cw, clamp)
                if rec[s] >= 0:
                    j = rec[s]
                    if hi > n1:  # subsystem 2 advanced in this pass
                        out[j, 1] = _dot(c_c, x, n)
                    if lo < n1:  # subsystem 1 advanced in this pass
                        rnext = r0[s + 1] if s + 1 < n_steps else r1[s]
                        fnext = f0[s + 1] if s + 1 < n_steps else f1[s]
                        xm = _dot(c_m, x, n)
                        y = xm - xc_hold
                        out[j, 0] = xm
                        out[j, 2] = _dot(c_g, x, n)
                        out[j, 4] = _force_ff(bw * rnext - y, cw * rnext - y, x[iz_i],
                                              x[iz_d], kp, ki, kd, wd, fmax, fnext, ff)
                        out[j, 5] = x[iz_i]
                    if p == n_pass - 1:  # both subsystems advanced now
                        out[j, 3] = out[j, 0] - out[j, 1]
                        if _check(out, j) != STATUS_OK:
                            return STATUS_NONFINITE, j
                        n_done = j + 1
                        if abs(out[j, 3]) > bound or abs(out[j, 2]) > bound:
                            return STATUS_BOUND, n_done
    return STATUS_OK, n_done


@njit(cache=True)
def _held_rhs(xs, w, kout, n, n1, indptr, indices, v, u1, u2):
    """Slopes ``A_aug [xs; u]`` of the co-simulation through the drive: rows [0, n1)
    (beam, PID, current loop) with u = ``u1`` (the held command), rows [n1, n) (frame/
    carriage) with u = ``u2`` (the F_m held over the macro step)."""
    for i in range(n):
        w[i] = xs[i]
    w[n] = u1
    _csr_rows(indptr, indices, v, w, kout, 0, n1)
    w[n] = u2
    _csr_rows(indptr, indices, v, w, kout, n1, n)


@njit(cache=True)
def _rk4_held(x, h, n1, work, indptr, indices, v, u1, u2, icl, clp, q):
    """One classical RK4 step of size h of the linear subsystems with held inputs
    (:func:`_held_rhs`); the current loop's states ``icl`` take their exact value under
    the held command ``u1`` at each stage and at the end (row ``q`` of its propagators
    ``clp``, :func:`cl_add`), as in :func:`closed_loop_kernel`."""
    n = x.size
    ncl = icl.size
    w = work[0]
    k1 = work[1]
    k2 = work[2]
    k3 = work[3]
    k4 = work[4]
    xs = work[5]
    _held_rhs(x, w, k1, n, n1, indptr, indices, v, u1, u2)
    for i in range(n):
        xs[i] = x[i] + 0.5 * h * k1[i]
    if ncl > 0:
        _cl_exact(xs, x, icl, clp, q, 0, u1)
    _held_rhs(xs, w, k2, n, n1, indptr, indices, v, u1, u2)
    for i in range(n):
        xs[i] = x[i] + 0.5 * h * k2[i]
    if ncl > 0:
        _cl_exact(xs, x, icl, clp, q, 0, u1)
    _held_rhs(xs, w, k3, n, n1, indptr, indices, v, u1, u2)
    for i in range(n):
        xs[i] = x[i] + h * k3[i]
    if ncl > 0:
        _cl_exact(xs, x, icl, clp, q, 6, u1)
    _held_rhs(xs, w, k4, n, n1, indptr, indices, v, u1, u2)
    for i in range(n):
        x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    for i in range(ncl):  # the exact end value (stage 4's), not RK4's
        x[icl[i]] = xs[icl[i]]


@njit(cache=True)
def cosim_sampled_kernel(x0, hs, kidx, th0, dth, r0, r1, f0, f1, ff, nsub, rec, sample_end,
                         group_ptr, indptr, indices, vals, lknot, interp, enc_idx, enc_val,
                         optr, oidx, oval, c_f, cl_on, gains, wd, fmax, iz_i, iz_d, n1, ad,
                         ts, bw, cw, clamp, bound, out, drive_on, dv, icl):
    """Co-simulation of a sampled controller (the drive, or the plain sampled PID):
    subsystem 1 = rows [0, n1) (beam, PID states, current loop), subsystem 2 = rows
    [n1, n) (frame/carriage), exchanging x_c and F_m at the start of each macro step
    (fine steps ``group_ptr[g] … group_ptr[g+1]``, RK4 each); the macro step divides the
    sample period, so every sample ``sample_end[s]`` ends a macro step.

    At a sample the controller reads the encoder x_m − x_c of both subsystems at that
    instant (the exchanged x_c is exact there) and updates, as the fast kernel does
    (:func:`_drive_sample` through the drive, :func:`_sample` without); its command c
    is held until the next sample.  Subsystem 1 integrates the beam and the current
    loop driven by c (exact: c is constant over the macro step; the current loop's
    states ``icl`` in closed form, as in :func:`closed_loop_kernel`); subsystem 2 the frame
    with F_m held at its value at the start of the macro step (``c_f`` x, the current
    loop's output, when ``cl_on``; else c): the coupling error, O(H).  Jacobi and
    Gauss–Seidel coincide here (the controller reads x_c only at the exchanges).
    The recorded F_m is the held command, as in :func:`closed_loop_kernel`.
    """
    n = x0.size
    x = x0.copy()
    work = np.zeros((6, n + 1))
    nnz = indices.size
    vm = vals[0].copy()
    st = np.zeros(2, dtype=np.int64)
    l = lknot[kidx[0]] + th0[0] * (lknot[kidx[0] + 1] - lknot[kidx[0]])
    kp, ki, kd = _gains_at(gains, l)
    if drive_on:
        c = _drive_sample(x, r0[0], enc_idx, enc_val, kp, ki, kd, wd, fmax, iz_i, iz_d, bw,
                          cw, clamp, ad, ts, f0[0], ff, dv, st)
    else:
        c = _sample(x, r0[0], enc_idx, enc_val, kp, ki, kd, wd, fmax, iz_i, iz_d, bw, cw,
                    clamp, True, ad, ts, f0[0], ff)
    _record_csr(x, optr, oidx, oval, c, out, 0, iz_i)
    n_done = 1
    n_steps = hs.size
    m, a00, a01, a10, a11, b0, b1 = cl_coefficients(indptr, indices, vals, icl, n)
    clh = np.empty(8)
    clp = np.empty((8, 12))
    ncl_rows = 0
    hcl = -1.0
    q = 0
    for g in range(group_ptr.size - 1):
        f_frame = _dot(c_f, x, n) if cl_on else c
        for s in range(group_ptr[g], group_ptr[g + 1]):
            h = hs[s] / nsub
            kk = kidx[s]
            la = lknot[kk]
            dl = lknot[kk + 1] - la
            if icl.size > 0 and h != hcl:  # (the fast kernel's rows, in the same order)
                q = cl_row(clh, ncl_rows, h)
                if q < 0:
                    clh, clp = cl_add(clh, clp, ncl_rows, m, a00, a01, a10, a11, b0, b1, h)
                    q = ncl_rows
                    ncl_rows += 1
                hcl = h
            for j in range(nsub):
                if interp:
                    _interp_vals(vals, kk, th0[s] + (j + 0.5) * dth[s] / nsub, vm, nnz)
                _rk4_held(x, h, n1, work, indptr, indices, vm, c, f_frame, icl, clp, q)
            if sample_end[s]:
                rnext = r0[s + 1] if s + 1 < n_steps else r1[s]
                fnext = f0[s + 1] if s + 1 < n_steps else f1[s]
                kp, ki, kd = _gains_at(gains, la + (th0[s] + dth[s]) * dl)
                if drive_on:
                    c = _drive_sample(x, rnext, enc_idx, enc_val, kp, ki, kd, wd, fmax, iz_i,
                                      iz_d, bw, cw, clamp, ad, ts, fnext, ff, dv, st)
                else:
                    c = _sample(x, rnext, enc_idx, enc_val, kp, ki, kd, wd, fmax, iz_i, iz_d,
                                bw, cw, clamp, True, ad, ts, fnext, ff)
            if rec[s] >= 0:
                j = rec[s]
                rec_status, n_done = _record_checked(x, optr, oidx, oval, c, out, j, iz_i,
                                                     bound)
                if rec_status != STATUS_OK:
                    return rec_status, n_done
    return STATUS_OK, n_done


@njit(cache=True, inline="always")
def _stage_batch(S, K, indptr, indices, v, unit_rows, unit_cols, enc_idx, enc_val, n, nb, r,
                 kp, ki, kd, wd, fmax, sampled, fhold, iz_i, iz_d, e, ep, ed, fu, bw, cw,
                 clamp, ffx):
    """:func:`_stage` for ``nb`` gain sets at once (last axis = gain set); ``ffx =
    (F_ff, on)``."""
    ffv, ff = ffx
    for b in range(nb):
        e[b] = r
        ep[b] = bw * r
        ed[b] = cw * r
    for k in range(enc_idx.size):
        c = enc_val[k]
        row = enc_idx[k]
        for b in range(nb):
            p = c * S[row, b]
            e[b] -= p
            ep[b] -= p
            ed[b] -= p
    for b in range(nb):
        if sampled:
            f = fhold[b]
        else:
            fu[b] = kp[b] * ep[b] + ki[b] * S[iz_i, b] + kd[b] * wd * (ed[b] - S[iz_d, b])
            if ff:
                fu[b] += ffv
            f = _sat(fu[b], fmax)
        S[n, b] = f
    for i in range(n):
        for b in range(nb):
            K[i, b] = 0.0
        for k in range(indptr[i], indptr[i + 1]):
            c = v[k]
            col = indices[k]
            for b in range(nb):
                K[i, b] += c * S[col, b]
    for q in range(unit_rows.size):
        for b in range(nb):
            K[unit_rows[q], b] = S[unit_cols[q], b]
    if not sampled:
        for b in range(nb):
            K[iz_d, b] = -wd * S[iz_d, b] + wd * ed[b]
            K[iz_i, b] = 0.0 if _clamped(e[b], fu[b], fmax, clamp) else e[b]


@njit(cache=True, inline="always")
def _sample_batch(X, b, r, enc_idx, enc_val, kp, ki, kd, wd, fmax, iz_i, iz_d, bw, cw, clamp,
                  update, ad, ts, ffv, ff):
    """:func:`_sample` for column ``b`` of the batch state ``X``."""
    e = r
    ep = bw * r
    ed = cw * r
    for k in range(enc_idx.size):
        c = enc_val[k] * X[enc_idx[k], b]
        e -= c
        ep -= c
        ed -= c
    fu = kp * ep + ki * X[iz_i, b] + kd * wd * (ed - X[iz_d, b])
    if ff:
        fu += ffv
    f = _sat(fu, fmax)
    if update:
        if not _clamped(e, fu, fmax, clamp):
            X[iz_i, b] += ts * e
        X[iz_d, b] = ad * X[iz_d, b] + (1.0 - ad) * ed
    return f


@njit(cache=True, inline="always")
def _gains_at_batch(gains, l, kp, ki, kd):
    """:func:`_gains_at` for every gain set (rows of ``gains``) into ``kp``, ``ki``, ``kd``."""
    for b in range(gains.shape[0]):
        kp[b] = gains[b, 0] + l * gains[b, 1]
        ki[b] = gains[b, 2] + l * gains[b, 3]
        kd[b] = gains[b, 4] + l * gains[b, 5]


@njit(cache=True, inline="always")
def _record_batch(X, b, optr, oidx, oval, f, out, j, iz_i):
    """:func:`_record_csr` for gain set ``b``: row j of ``out[b]``."""
    for q in range(3):
        acc = 0.0
        for k in range(optr[q], optr[q + 1]):
            acc += oval[k] * X[oidx[k], b]
        out[b, j, q] = acc
    out[b, j, 3] = out[b, j, 0] - out[b, j, 1]
    out[b, j, 4] = f
    out[b, j, 5] = X[iz_i, b]


@njit(cache=True, inline="always")
def _rk4_step_batch(X, work, h, ra, rb, indptr, indices, vm, unit_rows, unit_cols, enc_idx,
                    enc_val, n, nb, gk, wd, fmax, sampled, fhold, iz_i, iz_d, errs, bw, cw,
                    clamp, ffs):
    """:func:`_rk4_step` for ``nb`` gain sets at once (:func:`_stage_batch` per stage).

    ``work = (S, k1, k2, k3, k4)``, ``gk = (kp, ki, kd)``, ``errs = (e, ep, ed, fu)``:
    the stage state, the slopes, the gains and the per-set scratch, ``ffs = (F_ff at
    the start, at the end, on)``, grouped so that
    the call stays below CPython's 30 positional arguments (beyond them it compiles to
    a ``*args`` call, which numba cannot inline).
    """
    S, k1, k2, k3, k4 = work
    kp, ki, kd = gk
    e, ep, ed, fu = errs
    rmid = 0.5 * (ra + rb)
    fa, fb, ff = ffs
    fmid = 0.5 * (fa + fb)
    for i in range(n):
        for b in range(nb):
            S[i, b] = X[i, b]
    _stage_batch(S, k1, indptr, indices, vm, unit_rows, unit_cols, enc_idx, enc_val,
                 n, nb, ra, kp, ki, kd, wd, fmax, sampled, fhold, iz_i, iz_d, e,
                 ep, ed, fu, bw, cw, clamp, (fa, ff))
    for i in range(n):
        for b in range(nb):
            S[i, b] = X[i, b] + 0.5 * h * k1[i, b]
    _stage_batch(S, k2, indptr, indices, vm, unit_rows, unit_cols, enc_idx, enc_val,
                 n, nb, rmid, kp, ki, kd, wd, fmax, sampled, fhold, iz_i, iz_d, e,
                 ep, ed, fu, bw, cw, clamp, (fmid, ff))
    for i in range(n):
        for b in range(nb):
            S[i, b] = X[i, b] + 0.5 * h * k2[i, b]
    _stage_batch(S, k3, indptr, indices, vm, unit_rows, unit_cols, enc_idx, enc_val,
                 n, nb, rmid, kp, ki, kd, wd, fmax, sampled, fhold, iz_i, iz_d, e,
                 ep, ed, fu, bw, cw, clamp, (fmid, ff))
    for i in range(n):
        for b in range(nb):
            S[i, b] = X[i, b] + h * k3[i, b]
    _stage_batch(S, k4, indptr, indices, vm, unit_rows, unit_cols, enc_idx, enc_val,
                 n, nb, rb, kp, ki, kd, wd, fmax, sampled, fhold, iz_i, iz_d, e,
                 ep, ed, fu, bw, cw, clamp, (fb, ff))
    for i in range(n):
        for b in range(nb):
            X[i, b] += h / 6.0 * (k1[i, b] + 2.0 * k2[i, b] + 2.0 * k3[i, b]
                                  + k4[i, b])


@njit(cache=True, inline="always")
def _end_of_step_batch(X, active, status, n_done, fhold, j, rnext, ln, gains, enc_idx,
                       enc_val, optr, oidx, oval, wd, fmax, iz_i, iz_d, bw, cw, clamp,
                       sampled, update, ad, ts, bound, out, ffx):
    """At the end of a step with a sample or an output row j (−1: none), for every active
    gain set: the sample (:func:`_sample_batch`, the controller update when ``update``;
    with ``sampled`` the recorded F_m is the held one),
    the output row, the checks; a gain set that fails is made inactive.  ``ffx =
    (F_ff, on)`` at the end of the step."""
    ffv, ff = ffx
    for b in range(gains.shape[0]):
        if not active[b]:
            continue
        f = _sample_batch(X, b, rnext, enc_idx, enc_val, gains[b, 0] + ln * gains[b, 1],
                          gains[b, 2] + ln * gains[b, 3], gains[b, 4] + ln * gains[b, 5],
                          wd, fmax, iz_i, iz_d, bw, cw, clamp, update, ad, ts, ffv, ff)
        if update:
            fhold[b] = f
        if j >= 0:
            if sampled:  # sampled-data controller: F_m is the held value
                f = fhold[b]
            _record_batch(X, b, optr, oidx, oval, f, out, j, iz_i)
            if not (np.isfinite(out[b, j, 3]) and np.isfinite(out[b, j, 2])
                    and np.isfinite(f)):
                status[b] = STATUS_NONFINITE
                active[b] = False
                continue
            n_done[b] = j + 1
            if abs(out[b, j, 3]) > bound or abs(out[b, j, 2]) > bound:
                status[b] = STATUS_BOUND
                active[b] = False


@njit(cache=True)
def closed_loop_batch_kernel(x0, hs, kidx, th0, dth, r0, r1, f0, f1, ff, nsub, rec, sample_end,
                             indptr,
                             indices, vals, unit_rows, unit_cols, lknot, interp, enc_idx,
                             enc_val, optr, oidx, oval, gains, wd, fmax, sampled, iz_i, iz_d,
                             ad, ts, bw, cw, clamp, bound, out, drive_on, dv, status, n_done):
    """:func:`closed_loop_kernel` for the gain sets ``gains`` (nb, 6) at once.

    The gain-independent data are read once per step for all gain sets, and the inner
    loops run over the gain sets (contiguous, vectorisable).  ``out`` has shape
    (nb, n_out, 6); ``status[b]``, ``n_done[b]`` as the single kernel returns them.
    A gain set that diverges is frozen (its rows stop being written).  A loop through
    the drive (``drive_on``) is not batched: the caller runs its rows one by one.
    """
    n = x0.size
    nb = gains.shape[0]
    X = np.zeros((n + 1, nb))
    S = np.zeros((n + 1, nb))
    k1 = np.zeros((n, nb))
    k2 = np.zeros((n, nb))
    k3 = np.zeros((n, nb))
    k4 = np.zeros((n, nb))
    e = np.zeros(nb)
    ep = np.zeros(nb)
    ed = np.zeros(nb)
    fu = np.zeros(nb)
    kp = np.zeros(nb)
    ki = np.zeros(nb)
    kd = np.zeros(nb)
    fhold = np.zeros(nb)
    active = np.ones(nb, dtype=np.bool_)
    nnz = indices.size
    vm = np.empty(nnz)
    for i in range(n):
        for b in range(nb):
            X[i, b] = x0[i]
    l0 = lknot[kidx[0]] + th0[0] * (lknot[kidx[0] + 1] - lknot[kidx[0]])
    _gains_at_batch(gains, l0, kp, ki, kd)
    for b in range(nb):
        f = _sample_batch(X, b, r0[0], enc_idx, enc_val, kp[b], ki[b], kd[b], wd, fmax, iz_i,
                          iz_d, bw, cw, clamp, sampled, ad, ts, f0[0], ff)
        if sampled:
            fhold[b] = f
        _record_batch(X, b, optr, oidx, oval, f, out, 0, iz_i)
        status[b] = STATUS_OK
        n_done[b] = 1
    n_steps = hs.size
    for k in range(nnz):
        vm[k] = vals[0, k]
    _gains_at_batch(gains, lknot[0], kp, ki, kd)
    work = (S, k1, k2, k3, k4)
    gk = (kp, ki, kd)
    errs = (e, ep, ed, fu)
    for s in range(n_steps):
        h = hs[s] / nsub
        kk = kidx[s]
        la = lknot[kk]
        dl = lknot[kk + 1] - la
        dt_sub = dth[s] / nsub
        dr = (r1[s] - r0[s]) / nsub
        dff = (f1[s] - f0[s]) / nsub
        for j in range(nsub):
            if interp:
                tm = th0[s] + (j + 0.5) * dt_sub
                _interp_vals(vals, kk, tm, vm, nnz)
                _gains_at_batch(gains, la + tm * dl, kp, ki, kd)
            ra = r0[s] + j * dr
            fa = f0[s] + j * dff
            _rk4_step_batch(X, work, h, ra, ra + dr, indptr, indices, vm, unit_rows,
                            unit_cols, enc_idx, enc_val, n, nb, gk, wd, fmax, sampled, fhold,
                            iz_i, iz_d, errs, bw, cw, clamp, (fa, fa + dff, ff))
        if sample_end[s] or rec[s] >= 0:
            rnext = r0[s + 1] if s + 1 < n_steps else r1[s]
            fnext = f0[s + 1] if s + 1 < n_steps else f1[s]
            j = rec[s]
            _end_of_step_batch(X, active, status, n_done, fhold, j, rnext,
                               la + (th0[s] + dth[s]) * dl, gains, enc_idx, enc_val, optr,
                               oidx, oval, wd, fmax, iz_i, iz_d, bw, cw, clamp,
                               sampled, sampled and sample_end[s], ad, ts, bound, out,
                               (fnext, ff))
            if j >= 0 and not np.any(active):
                return
            # frozen (diverged) gain sets: keep their states finite
            for b in range(nb):
                if not active[b]:
                    for i in range(n):
                        X[i, b] = 0.0
