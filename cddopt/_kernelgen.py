"""Generator of the unrolled closed-loop kernels in :mod:`cddopt._kernels_unrolled`.

The generic kernel :func:`cddopt._kernels.closed_loop_kernel` reads the sparsity
pattern of ``A_aug`` from CSR arrays and keeps the state in heap arrays: every stage
of every RK4 step walks index arrays, and ~5 ms of the ~6 ms of a default run went
there.  For a *fixed* pattern the same arithmetic can be written out as straight-line
code on scalar locals (state, stage slopes and LPV values in registers, the kinematic
rows ``ẋ_i = x_j`` and the ±1 encoder/output rows folded away, no index arrays, no
branch on the controller mode): 3-4× faster.  The two PID rows are written out as the
generic kernel computes them (ż_i = e unless the anti-windup clamp holds it, one
branch; ż_d = −ω_d z_d + ω_d e_d), from e, e_p = b r − y and e_d = c r − y.

The unrolled code performs exactly the floating-point operations of the generic
kernel in the same order (each row's products summed from 0.0 in column order, the
same RK4 and interpolation expressions), so its results are bitwise identical to it;
a pattern that is a subset of a shipped one (an entry exactly zero) runs on the shipped
kernel with a zero value, which adds ±0.0 and changes nothing either.

``python -m cddopt._kernelgen`` rewrites ``cddopt/_kernels_unrolled.py`` from the
patterns of :data:`SHIPPED` (the closed loops the project uses by default); the
tests check that the committed file is what this module generates.  Pure: the
functions here return text; only :func:`main` writes the file.
"""

from __future__ import annotations

import pathlib
from typing import Any

#: Unrolled kernels shipped: name → keyword arguments of the model chain
#: (:func:`cddopt.chain.reduced_models`) whose default closed loop (LPV beam,
#: docs/model.md §1 frame/carriage, continuous PID) defines the pattern.
SHIPPED: dict[str, dict[str, Any]] = {
    "lpv_2modes": {"n_modes": 2},  # the default and the paper's model
    # the same with a first-order current loop of the drive (one more plant state)
    "lpv_2modes_cl1": {"n_modes": 2, "current_loop_order": 1},
    # and with a second-order current loop (two more plant states): without it that
    # drive ran on the generic kernel, 3x slower (1.5 kHz, benchmarks/bench_simulate.py)
    "lpv_2modes_cl2": {"n_modes": 2, "current_loop_order": 2},
    # the study's default gripper output (x_g = x_m + d, model.gripper_output
    # relative_deflection: two states fewer), ideal force source and current loop
    "lpv_2modes_rd": {"n_modes": 2, "gripper_output": "relative_deflection"},
    "lpv_2modes_rd_cl1": {"n_modes": 2, "gripper_output": "relative_deflection",
                          "current_loop_order": 1},
    "lpv_2modes_rd_cl2": {"n_modes": 2, "gripper_output": "relative_deflection",
                          "current_loop_order": 2},
}

#: A loop's sparsity pattern, the plain data :meth:`cddopt.fixed_step.FastSimulator.pattern`
#: returns.
Pattern = dict[str, Any]


def shipped_patterns() -> dict[str, Pattern]:
    """The patterns of :data:`SHIPPED`, computed from small models of the chain."""
    from cddopt.chain import build_lpv, length_grid, reduced_models
    from cddopt.controllers import ControllerOptions
    from cddopt.drive import Drive
    from cddopt.fixed_step import FastSimulator

    out = {}
    for name, kw in SHIPPED.items():
        kw = dict(kw)
        order = kw.pop("current_loop_order", None)
        gout = kw.pop("gripper_output", "paper_double_integral")
        ctl = ControllerOptions(drive=Drive(current_loop_bandwidth_hz=1000.0,
                                            current_loop_order=order)) if order else None
        lpv = build_lpv(reduced_models(0.012, length_grid(5), n_elements=20, **kw),
                        gripper_output=gout)
        out[name] = FastSimulator(lpv, controller=ctl, duration=0.01,
                                  kernel="generic").pattern()  # (no match needed)
    return out


def _sum(terms: list[str]) -> str:
    """``0.0 + t0 + t1 + …`` (left to right, as ``acc = 0.0; acc += t`` does)."""
    return " + ".join(["0.0", *terms])


def _enc(p: Pattern, r: str, x: list[str]) -> str:
    s = r
    for i, v in p["enc"]:
        s = f"({s} - {v!r} * {x[i]})"
    return s


def _errors_lines(ind: str, p: Pattern, r: str, x: list[str]) -> list[str]:
    """e = r − y, e_p = b r − y, e_d = c r − y (encoder terms subtracted one by one)."""
    return [f"{ind}e = {_enc(p, r, x)}",
            f"{ind}ep = {_enc(p, f'bw * {r}', x)}",
            f"{ind}ed = {_enc(p, f'cw * {r}', x)}"]


def _force_lines(ind: str, f: str, zi: str, zd: str, kp: str, ki: str,
                 kd: str, ffv: str) -> list[str]:
    """fu = F_u of the 2-DOF PID (plus the feedforward ``ffv`` when ``ff``) and
    f = sat(fu) (from e_p, e_d)."""
    return [f"{ind}fu = {kp} * ep + {ki} * {zi} + {kd} * wd * (ed - {zd})",
            f"{ind}if ff:",
            f"{ind}    fu += {ffv}",
            f"{ind}{f} = fu",
            f"{ind}if fmax > 0.0:",
            f"{ind}    if {f} > fmax:",
            f"{ind}        {f} = fmax",
            f"{ind}    elif {f} < -fmax:",
            f"{ind}        {f} = -fmax"]


def _record_lines(ind: str, p: Pattern, x: list[str], j: str, f: str) -> list[str]:
    lines = []
    for q, terms in enumerate(p["outs"]):
        lines.append(f"{ind}out[{j}, {q}] = " + _sum([f"{v!r} * {x[i]}" for i, v in terms]))
    lines.append(f"{ind}out[{j}, 3] = out[{j}, 0] - out[{j}, 1]")
    lines.append(f"{ind}out[{j}, 4] = {f}")
    lines.append(f"{ind}out[{j}, 5] = {x[p['iz_i']]}")
    return lines


def _prologue_lines(name: str, p: Pattern, X: list[str]) -> list[str]:
    """Signature, docstring, the initial state, output row 0 and the values and gains of
    the first knot."""
    n, nnz = p["n"], len(p["rows"])
    L = ["", "", "@njit(cache=True)",
         f"def rk4_{name}(xinit, hs, kidx, th0, dth, r0, r1, f0, f1, ff, nsub, rec, vals, lknot,",
         "        interp,",
         "        gains, wd, fmax, bw, cw, clamp, bound, out):",
         f'    """Unrolled RK4 of pattern ``{name}`` ({n} states, {nnz} product terms, '
         f'{len(p["unit_rows"])} kinematic rows)."""']
    L += [f"    x{i} = xinit[{i}]" for i in range(n)]
    L += ["    n_steps = hs.size",
          "    k0 = kidx[0]",
          "    l = lknot[k0] + th0[0] * (lknot[k0 + 1] - lknot[k0])"]
    L += _errors_lines("    ", p, "r0[0]", X)
    L += _force_lines("    ", "f", X[p["iz_i"]], X[p["iz_d"]], "(gains[0] + l * gains[1])",
                      "(gains[2] + l * gains[3])", "(gains[4] + l * gains[5])", "f0[0]")
    L += _record_lines("    ", p, X, "0", "f")
    L.append("    n_done = 1")
    L += [f"    v{k} = vals[0, {k}]" for k in range(nnz)]
    L += ["    lm = lknot[0]",
          "    kp = gains[0] + lm * gains[1]",
          "    ki = gains[2] + lm * gains[3]",
          "    kd = gains[4] + lm * gains[5]"]
    return L


def _step_head_lines(nnz: int) -> list[str]:
    """The step and sub-step loops' heads: step size, knot interval, the LPV values and
    gains interpolated to the middle of the sub-step, r at its start, middle and end."""
    L = ["    for s in range(n_steps):",
         "        h = hs[s] / nsub",
         "        kk = kidx[s]",
         "        la = lknot[kk]",
         "        dl = lknot[kk + 1] - la",
         "        dt_sub = dth[s] / nsub",
         "        dr = (r1[s] - r0[s]) / nsub",
         "        dff = (f1[s] - f0[s]) / nsub",
         "        for j in range(nsub):",
         "            if interp:",
         "                tm = th0[s] + (j + 0.5) * dt_sub"]
    L += [f"                v{k} = vals[kk, {k}] + tm * (vals[kk + 1, {k}] - vals[kk, {k}])"
          for k in range(nnz)]
    L += ["                lm = la + tm * dl",
          "                kp = gains[0] + lm * gains[1]",
          "                ki = gains[2] + lm * gains[3]",
          "                kd = gains[4] + lm * gains[5]",
          "            ra = r0[s] + j * dr",
          "            rb = ra + dr",
          "            rmid = 0.5 * (ra + rb)",
          "            fa = f0[s] + j * dff",
          "            fb = fa + dff",
          "            fmid = 0.5 * (fa + fb)"]
    return L


def _slope_lines(ind: str, p: Pattern, kname: str, src: list[str],
                 sampled: bool = False) -> list[str]:
    """Slope ``<kname>i`` of every state at the stage state ``src`` (the CSR product, the
    kinematic rows, the two PID rows with the anti-windup clamp; with ``sampled`` the
    PID rows are the CSR's empty rows, 0.0, F_m is the held ``f`` and the current
    loop's rows have no slope: its states are set exactly, :func:`_cl_lines`)."""
    n = p["n"]
    unit = dict(zip(p["unit_rows"], p["unit_cols"], strict=True))
    w = [*src, "f"]
    terms: list[list[str]] = [[] for _ in range(n)]
    for k, (i, jcol) in enumerate(zip(p["rows"], p["cols"], strict=True)):
        terms[i].append(f"v{k} * {w[jcol]}")
    L = []
    for i in range(n):
        if sampled and i in p["i_cl"]:
            continue
        if sampled and i in (p["iz_i"], p["iz_d"]):
            L.append(f"{ind}{kname}{i} = 0.0")
        elif i == p["iz_i"]:  # conditional integration (anti-windup clamp)
            L += [f"{ind}{kname}{i} = e",
                  f"{ind}if clamp and (fu > fmax or fu < -fmax) and e * fu > 0.0:",
                  f"{ind}    {kname}{i} = 0.0"]
        elif i == p["iz_d"]:
            L.append(f"{ind}{kname}{i} = -wd * {src[i]} + wd * ed")
        elif i in unit:
            L.append(f"{ind}{kname}{i} = {src[unit[i]]}")
        else:
            L.append(f"{ind}{kname}{i} = {_sum(terms[i])}")
    return L


def _rk4_lines(p: Pattern, X: list[str]) -> list[str]:
    """The four RK4 stages of a sub-step and the update of the state."""
    n = p["n"]
    S = [f"s{i}" for i in range(n)]
    read = ({j for j in p["cols"] if j < n} | set(p["unit_cols"]) | {i for i, _ in p["enc"]}
            | {p["iz_i"], p["iz_d"]})
    ind = "            "
    stages = (("a", X, "ra", None), ("b", S, "rmid", ("a", "0.5 * h")),
              ("c", S, "rmid", ("b", "0.5 * h")), ("d", S, "rb", ("c", "h")))
    ffs = {"ra": "fa", "rmid": "fmid", "rb": "fb"}
    L: list[str] = []
    for kname, src, r, prev in stages:
        if prev is not None:
            pk, coef = prev
            # the states a stage reads (x_g is only an output)
            L += [f"{ind}s{i} = x{i} + {coef} * {pk}{i}" for i in range(n) if i in read]
        L += _errors_lines(ind, p, r, src)
        L += _force_lines(ind, "f", src[p["iz_i"]], src[p["iz_d"]], "kp", "ki", "kd", ffs[r])
        L += _slope_lines(ind, p, kname, src)
    L += [f"{ind}x{i} += h / 6.0 * (a{i} + 2.0 * b{i} + 2.0 * c{i} + d{i})" for i in range(n)]
    return L


def _output_lines(p: Pattern, X: list[str]) -> list[str]:
    """At the end of a step with an output row: F_m with the right-continuous r, the row,
    the non-finite and divergence checks; the kernel's final return."""
    ind = "            "
    L = ["        jrow = rec[s]",
         "        if jrow >= 0:",
         f"{ind}rnext = r0[s + 1] if s + 1 < n_steps else r1[s]",
         f"{ind}fnext = f0[s + 1] if s + 1 < n_steps else f1[s]",
         f"{ind}ln = la + (th0[s] + dth[s]) * dl"]
    L += _errors_lines(ind, p, "rnext", X)
    L += _force_lines(ind, "f", X[p["iz_i"]], X[p["iz_d"]], "(gains[0] + ln * gains[1])",
                      "(gains[2] + ln * gains[3])", "(gains[4] + ln * gains[5])", "fnext")
    L += _record_lines(ind, p, X, "jrow", "f")
    L += _finish_lines(ind)
    return L


def _finish_lines(ind: str) -> list[str]:
    """After a recorded row: stop on a non-finite or out-of-bound state, else go on; the
    kernel's return once every step is done."""
    return [f"{ind}if not (np.isfinite(abs(out[jrow, 3])) and np.isfinite(abs(out[jrow, 2]))",
            f"{ind}        and np.isfinite(abs(f))):",
            f"{ind}    return STATUS_NONFINITE, jrow",
            f"{ind}n_done = jrow + 1",
            f"{ind}if abs(out[jrow, 3]) > bound or abs(out[jrow, 2]) > bound:",
            f"{ind}    return STATUS_BOUND, n_done",
            "    return STATUS_OK, n_done"]


def _sampled_sample_lines(ind: str, p: Pattern, X: list[str], r: str, ffv: str,
                          l: str) -> list[str]:
    """A controller sample: the state into the array ``Xa``, :func:`_drive_sample` or
    :func:`_sample` (the generic kernel's), the PID states back; ``fhold`` the result."""
    n = p["n"]
    L = [f"{ind}Xa[{i}] = {X[i]}" for i in range(n)]
    gains = (f"gains[0] + {l} * gains[1], gains[2] + {l} * gains[3], "
             f"gains[4] + {l} * gains[5]")
    L += [f"{ind}if drive_on:",
          f"{ind}    fhold = _drive_sample(Xa, {r}, enc_idx, enc_val, {gains}, wd, fmax,",
          f"{ind}                          {p['iz_i']}, {p['iz_d']}, bw, cw, clamp, ad, ts,"
          f" {ffv}, ff, dv, st)",
          f"{ind}else:",
          f"{ind}    fhold = _sample(Xa, {r}, enc_idx, enc_val, {gains}, wd, fmax,",
          f"{ind}                    {p['iz_i']}, {p['iz_d']}, bw, cw, clamp, True, ad, ts,"
          f" {ffv}, ff)",
          f"{ind}{X[p['iz_i']]} = Xa[{p['iz_i']}]",
          f"{ind}{X[p['iz_d']]} = Xa[{p['iz_d']}]"]
    return L


def _cl_coefficient_lines(p: Pattern) -> list[str]:
    """The current loop's ``A``, ``B`` read from the values of knot 0 (the entries of
    :func:`cddopt._kernels.cl_coefficients`, 0.0 where the pattern has none) and the
    step its propagators were made for (none yet)."""
    icl, n = p["i_cl"], p["n"]
    if not icl:
        return []
    where = {(i, j): k for k, (i, j) in enumerate(zip(p["rows"], p["cols"], strict=True))}

    def val(i: int, j: int) -> str:
        k = where.get((i, j))
        return "0.0" if k is None else f"vals[0, {k}]"

    pad = [*icl, -1][:2]
    L = [f"    cla{a}{b} = {val(pad[a], pad[b])}" for a in range(2) for b in range(2)]
    L += [f"    clb{a} = {val(pad[a], n)}" for a in range(2)]
    L.append("    " + " = ".join(_cl_names(len(icl))) + " = 0.0")
    return L + ["    clh = np.empty(8)",
                "    clp = np.empty((8, 12))",
                "    ncl_rows = 0",
                "    hcl = -1.0"]


#: The locals of the current loop's propagators, in the column order of the rows of
#: :func:`cddopt._kernels.cl_add` (Φ, Γ over h/2, then over h).
CL_LOCALS = ("ph00", "ph01", "ph10", "ph11", "gh0", "gh1",
             "pf00", "pf01", "pf10", "pf11", "gf0", "gf1")


def _cl_names(m: int) -> list[str]:
    """The propagator locals a current loop of ``m`` states reads."""
    return [CL_LOCALS[i] for i in ((0, 4, 6, 10) if m == 1 else range(12))]


def _cl_propagator_lines(p: Pattern) -> list[str]:
    """When the step's row of the propagators changes: Φ, Γ of the current loop over
    h/2 (``ph*``, ``gh*``) and h (``pf*``, ``gf*``) from it
    (:func:`cddopt._kernels.cl_add`, :func:`cddopt._kernels.cl_row`)."""
    if not p["i_cl"]:
        return []
    m = len(p["i_cl"])
    return (["        if h != hcl:",
             "            q = cl_row(clh, ncl_rows, h)",
             "            if q < 0:",
             f"                clh, clp = cl_add(clh, clp, ncl_rows, {m}, cla00, cla01, cla10,"
             " cla11, clb0, clb1, h)",
             "                q = ncl_rows",
             "                ncl_rows += 1"]
            + [f"            {v} = clp[q, {CL_LOCALS.index(v)}]" for v in _cl_names(m)]
            + ["            hcl = h"])


def _cl_lines(ind: str, p: Pattern, q: str) -> list[str]:
    """``s_cl = Φ x_cl + Γ f`` (``q`` = "h": after h/2, "f": after h), the operations of
    :func:`cddopt._kernels._cl_exact`."""
    icl = p["i_cl"]
    if len(icl) == 1:
        c = icl[0]
        return [f"{ind}s{c} = p{q}00 * x{c} + g{q}0 * f"]
    c0, c1 = icl
    return [f"{ind}s{c0} = p{q}00 * x{c0} + p{q}01 * x{c1} + g{q}0 * f",
            f"{ind}s{c1} = p{q}10 * x{c0} + p{q}11 * x{c1} + g{q}1 * f"]


def sampled_kernel_source(name: str, p: Pattern) -> str:
    """Source of the sampled-controller kernel ``rk4s_<name>``: the sampled path of
    :func:`cddopt._kernels.closed_loop_kernel` (F_m held between samples, the PID rows
    zero, the current loop's states at their exact value under the held command, the
    samples by the generic kernel's own functions, through the drive when
    ``drive_on``), same operations in the same order."""
    n, nnz = p["n"], len(p["rows"])
    X = [f"x{i}" for i in range(n)]
    S = [f"s{i}" for i in range(n)]
    enc_i = ", ".join(str(i) for i, _ in p["enc"])
    enc_v = ", ".join(repr(v) for _, v in p["enc"])
    L = ["", "", "@njit(cache=True)",
         f"def rk4s_{name}(xinit, hs, kidx, th0, dth, r0, r1, f0, f1, ff, nsub, rec,",
         "        sample_end, vals, lknot, interp, gains, wd, fmax, bw, cw, clamp, bound,",
         "        out, ad, ts, drive_on, dv):",
         f'    """Unrolled sampled-controller RK4 of pattern ``{name}``."""']
    L += [f"    x{i} = xinit[{i}]" for i in range(n)]
    L += [f"    Xa = np.zeros({n + 1})",
          f"    enc_idx = np.array([{enc_i}], dtype=np.int64)",
          f"    enc_val = np.array([{enc_v}])",
          "    st = np.zeros(2, dtype=np.int64)",
          "    n_steps = hs.size",
          "    k0 = kidx[0]",
          "    l = lknot[k0] + th0[0] * (lknot[k0 + 1] - lknot[k0])"]
    L += _sampled_sample_lines("    ", p, X, "r0[0]", "f0[0]", "l")
    L += _record_lines("    ", p, X, "0", "fhold")
    L.append("    n_done = 1")
    # the current loop's terms are read once as its A, B (_cl_coefficient_lines)
    live = [k for k in range(nnz) if p["rows"][k] not in p["i_cl"]]
    L += [f"    v{k} = vals[0, {k}]" for k in live]
    L += _cl_coefficient_lines(p)
    L += ["    f = fhold",
          "    for s in range(n_steps):",
          "        h = hs[s] / nsub",
          "        kk = kidx[s]",
          "        la = lknot[kk]",
          "        dl = lknot[kk + 1] - la",
          "        dt_sub = dth[s] / nsub"]
    L += _cl_propagator_lines(p)
    L += ["        for j in range(nsub):",
          "            if interp:",
          "                tm = th0[s] + (j + 0.5) * dt_sub"]
    L += [f"                v{k} = vals[kk, {k}] + tm * (vals[kk + 1, {k}] - vals[kk, {k}])"
          for k in live]
    read = {j for j in p["cols"] if j < n} | set(p["unit_cols"])  # (no PID at the stages)
    icl = set(p["i_cl"])
    ind = "            "
    for kname, src, prev in (("a", X, None), ("b", S, ("a", "0.5 * h")),
                             ("c", S, ("b", "0.5 * h")), ("d", S, ("c", "h"))):
        if prev is not None:
            pk, coef = prev
            L += [f"{ind}s{i} = x{i} + {coef} * {pk}{i}" for i in range(n)
                  if i in read and i not in icl]
            if icl and kname != "c":  # (stage c: s_cl still holds stage b's, the same)
                L += _cl_lines(ind, p, "f" if kname == "d" else "h")
        L += _slope_lines(ind, p, kname, src, sampled=True)
    L += [f"{ind}x{i} = s{i}" if i in icl else
          f"{ind}x{i} += h / 6.0 * (a{i} + 2.0 * b{i} + 2.0 * c{i} + d{i})" for i in range(n)]
    L += ["        if sample_end[s]:",
          "            rnext = r0[s + 1] if s + 1 < n_steps else r1[s]",
          "            fnext = f0[s + 1] if s + 1 < n_steps else f1[s]",
          "            ln = la + (th0[s] + dth[s]) * dl"]
    L += _sampled_sample_lines(ind, p, X, "rnext", "fnext", "ln")
    L += ["            f = fhold",
          "        jrow = rec[s]",
          "        if jrow >= 0:"]
    L += _record_lines(ind, p, X, "jrow", "f")
    L += _finish_lines(ind)
    return "\n".join(L) + "\n"


def kernel_source(name: str, p: Pattern) -> str:
    """Source of one unrolled kernel ``rk4_<name>`` (same contract as the continuous,
    monolithic path of :func:`cddopt._kernels.closed_loop_kernel`)."""
    X = [f"x{i}" for i in range(p["n"])]
    L = (_prologue_lines(name, p, X) + _step_head_lines(len(p["rows"])) + _rk4_lines(p, X)
         + _output_lines(p, X))
    return "\n".join(L) + "\n"


DESIGNS_TEMPLATE = '''

@njit(cache=True)
def designs_{name}(xinit, hs, kidx, th0, dth, r0, r1, f0, f1, ff, nsub, rec, vals, vidx,
        lknot, interp, gains, wd, fmax, bw, cw, clamp, bound, out, status, n_done):
    """Many designs on ``rk4_{name}``: row q with ``nsub[q]``, ``vals[vidx[q]]``,
    ``gains[q]``, ``fmax[q]``, ``clamp[q]`` into ``out[q]``, ``status[q]``, ``n_done[q]``."""
    for q in range(gains.shape[0]):
        s, d = rk4_{name}(xinit, hs, kidx, th0, dth, r0, r1, f0, f1, ff, nsub[q], rec,
                          vals[vidx[q]], lknot, interp, gains[q], wd, fmax[q], bw, cw,
                          clamp[q], bound, out[q])
        status[q] = s
        n_done[q] = d


@njit(cache=True)
def designs_s{name}(xinit, hs, kidx, th0, dth, r0, r1, f0, f1, ff, nsub, rec, sample_end,
        vals, vidx, lknot, interp, gains, wd, fmax, bw, cw, clamp, bound, out, ad, ts,
        drive_on, fA, fB, fC, fD, fidx, noise, qres, n_delay, status, n_done):
    """Many designs on ``rk4s_{name}`` (row q as :func:`designs_{name}`), the drive's
    tables ``fA … qres`` shared, each row from a zeroed filter state and delay line."""
    nf = fA.shape[1]
    for q in range(gains.shape[0]):
        dv = (fA, fB, fC, fD, fidx, noise, qres, np.zeros(nf), np.zeros(nf),
              np.zeros(n_delay))
        s, d = rk4s_{name}(xinit, hs, kidx, th0, dth, r0, r1, f0, f1, ff, nsub[q], rec,
                           sample_end, vals[vidx[q]], lknot, interp, gains[q], wd, fmax[q],
                           bw, cw, clamp[q], bound, out[q], ad, ts, drive_on, dv)
        status[q] = s
        n_done[q] = d
'''


def designs_source(name: str) -> str:
    """Source of ``designs_<name>`` and ``designs_s<name>``: many designs (own values,
    gains, sub-steps, force limit) through the pattern's kernels in one compiled call
    (:mod:`cddopt._kernels_designs`)."""
    return DESIGNS_TEMPLATE.format(name=name)


HEADER = '''"""Unrolled closed-loop RK4 kernels for fixed sparsity patterns (numba, ``cache=True``).

GENERATED by ``python -m cddopt._kernelgen`` — do not edit; see :mod:`cddopt._kernelgen`.

Each ``rk4_<name>`` is the continuous-controller, monolithic path of
:func:`cddopt._kernels.closed_loop_kernel` written out for the pattern
``PATTERNS[<name>]``: same arguments (minus the pattern arrays), same operations in
the same order, bitwise identical results (``rk4s_<name>``: the sampled path, with
the current loop's states of ``PATTERNS[<name>]["i_cl"]`` at their exact held-command
value).  ``vals`` holds the values of the pattern's product terms per length knot,
shape (n_knots, len(rows)).
"""

# ruff: noqa: E501
from __future__ import annotations

import numpy as np
from numba import njit

from cddopt._kernels import (
    STATUS_BOUND,
    STATUS_NONFINITE,
    STATUS_OK,
    _drive_sample,
    _sample,
    cl_add,
    cl_row,
)
'''


def module_source(patterns: dict[str, Pattern]) -> str:
    """The whole generated module: header, ``PATTERNS``, the kernels, ``KERNELS``,
    ``SAMPLED_KERNELS`` and the many-designs tables."""
    parts = [HEADER, "\nPATTERNS = {\n"]
    for name, p in patterns.items():
        parts.append(f"    {name!r}: {{\n")
        for key, val in p.items():
            parts.append(f"        {key!r}: {val!r},\n")
        parts.append("    },\n")
    parts.append("}\n")
    for name, p in patterns.items():
        parts.append(kernel_source(name, p))
        parts.append(sampled_kernel_source(name, p))
        parts.append(designs_source(name))
    parts.append("\n\nKERNELS = {" + ", ".join(f"{name!r}: rk4_{name}" for name in patterns)
                 + "}\n")
    parts.append("SAMPLED_KERNELS = {" + ", ".join(f"{name!r}: rk4s_{name}"
                                                   for name in patterns) + "}\n")
    for kind, pre in (("DESIGN_KERNELS", "designs_"), ("SAMPLED_DESIGN_KERNELS", "designs_s")):
        parts.append(kind + " = {" + ", ".join(f"{name!r}: {pre}{name}" for name in patterns)
                     + "}\n")
    return "".join(parts)


TARGET = pathlib.Path(__file__).with_name("_kernels_unrolled.py")


def main() -> None:
    """Rewrite :data:`TARGET` from :data:`SHIPPED`."""
    TARGET.write_text(module_source(shipped_patterns()))
    print(f"wrote {TARGET}")


if __name__ == "__main__":
    main()
