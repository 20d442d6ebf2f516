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
}

#: A loop's sparsity pattern, the plain data :meth:`cddopt.fixed_step.FastSimulator.pattern`
#: returns.
Pattern = dict[str, Any]


def shipped_patterns() -> dict[str, Pattern]:
    """The patterns of :data:`SHIPPED`, computed from small models of the chain."""
    from cddopt.chain import build_lpv, length_grid, reduced_models
    from cddopt.fixed_step import FastSimulator

    out = {}
    for name, kw in SHIPPED.items():
        lpv = build_lpv(reduced_models(0.012, length_grid(5), n_elements=20, **kw))
        out[name] = FastSimulator(lpv, duration=0.01).pattern()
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
                 kd: str) -> list[str]:
    """fu = F_u of the 2-DOF PID and f = sat(fu) (from e_p, e_d)."""
    return [f"{ind}fu = {kp} * ep + {ki} * {zi} + {kd} * wd * (ed - {zd})",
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


def kernel_source(name: str, p: Pattern) -> str:
    """Source of one unrolled kernel ``rk4_<name>`` (same contract as the continuous,
    monolithic path of :func:`cddopt._kernels.closed_loop_kernel`)."""
    n = p["n"]
    nnz = len(p["rows"])
    unit = dict(zip(p["unit_rows"], p["unit_cols"], strict=True))
    X = [f"x{i}" for i in range(n)]
    S = [f"s{i}" for i in range(n)]
    V = [f"v{k}" for k in range(nnz)]
    L: list[str] = []
    a = L.append
    a("")
    a("")
    a("@njit(cache=True)")
    a(f"def rk4_{name}(xinit, hs, kidx, th0, dth, r0, r1, nsub, rec, vals, lknot, interp,")
    a("        gains, wd, fmax, bw, cw, clamp, bound, out):")
    a(f'    """Unrolled RK4 of pattern ``{name}`` ({n} states, {nnz} product terms, '
      f'{len(unit)} kinematic rows)."""')
    for i in range(n):
        a(f"    x{i} = xinit[{i}]")
    a("    n_steps = hs.size")
    a("    k0 = kidx[0]")
    a("    l = lknot[k0] + th0[0] * (lknot[k0 + 1] - lknot[k0])")
    L.extend(_errors_lines("    ", p, "r0[0]", X))
    L.extend(_force_lines("    ", "f", X[p["iz_i"]], X[p["iz_d"]],
                          "(gains[0] + l * gains[1])", "(gains[2] + l * gains[3])",
                          "(gains[4] + l * gains[5])"))
    L.extend(_record_lines("    ", p, X, "0", "f"))
    a("    n_done = 1")
    for k in range(nnz):
        a(f"    v{k} = vals[0, {k}]")
    a("    lm = lknot[0]")
    a("    kp = gains[0] + lm * gains[1]")
    a("    ki = gains[2] + lm * gains[3]")
    a("    kd = gains[4] + lm * gains[5]")
    a("    for s in range(n_steps):")
    a("        h = hs[s] / nsub")
    a("        kk = kidx[s]")
    a("        la = lknot[kk]")
    a("        dl = lknot[kk + 1] - la")
    a("        dt_sub = dth[s] / nsub")
    a("        dr = (r1[s] - r0[s]) / nsub")
    a("        for j in range(nsub):")
    a("            if interp:")
    a("                tm = th0[s] + (j + 0.5) * dt_sub")
    for k in range(nnz):
        a(f"                v{k} = vals[kk, {k}] + tm * (vals[kk + 1, {k}] - vals[kk, {k}])")
    a("                lm = la + tm * dl")
    a("                kp = gains[0] + lm * gains[1]")
    a("                ki = gains[2] + lm * gains[3]")
    a("                kd = gains[4] + lm * gains[5]")
    a("            ra = r0[s] + j * dr")
    a("            rb = ra + dr")
    a("            rmid = 0.5 * (ra + rb)")
    read = ({j for j in p["cols"] if j < n} | set(p["unit_cols"]) | {i for i, _ in p["enc"]}
            | {p["iz_i"], p["iz_d"]})
    ind = "            "
    stages = (("a", X, "ra", None), ("b", S, "rmid", ("a", "0.5 * h")),
              ("c", S, "rmid", ("b", "0.5 * h")), ("d", S, "rb", ("c", "h")))
    for kname, src, r, prev in stages:
        if prev is not None:
            pk, coef = prev
            for i in range(n):
                if i in read:  # the states a stage reads (x_g is only an output)
                    a(f"{ind}s{i} = x{i} + {coef} * {pk}{i}")
        L.extend(_errors_lines(ind, p, r, src))
        L.extend(_force_lines(ind, "f", src[p["iz_i"]], src[p["iz_d"]], "kp", "ki", "kd"))
        w = [*src, "f"]
        terms: list[list[str]] = [[] for _ in range(n)]
        for k, (i, jcol) in enumerate(zip(p["rows"], p["cols"], strict=True)):
            terms[i].append(f"{V[k]} * {w[jcol]}")
        for i in range(n):
            if i == p["iz_i"]:  # conditional integration (anti-windup clamp)
                a(f"{ind}{kname}{i} = e")
                a(f"{ind}if clamp and (fu > fmax or fu < -fmax) and e * fu > 0.0:")
                a(f"{ind}    {kname}{i} = 0.0")
            elif i == p["iz_d"]:
                a(f"{ind}{kname}{i} = -wd * {src[i]} + wd * ed")
            elif i in unit:
                a(f"{ind}{kname}{i} = {src[unit[i]]}")
            else:
                a(f"{ind}{kname}{i} = {_sum(terms[i])}")
    for i in range(n):
        a(f"{ind}x{i} += h / 6.0 * (a{i} + 2.0 * b{i} + 2.0 * c{i} + d{i})")
    a("        jrow = rec[s]")
    a("        if jrow >= 0:")
    ind = "            "
    a(f"{ind}rnext = r0[s + 1] if s + 1 < n_steps else r1[s]")
    a(f"{ind}ln = la + (th0[s] + dth[s]) * dl")
    L.extend(_errors_lines(ind, p, "rnext", X))
    L.extend(_force_lines(ind, "f", X[p["iz_i"]], X[p["iz_d"]],
                          "(gains[0] + ln * gains[1])", "(gains[2] + ln * gains[3])",
                          "(gains[4] + ln * gains[5])"))
    L.extend(_record_lines(ind, p, X, "jrow", "f"))
    a(f"{ind}if not (np.isfinite(abs(out[jrow, 3])) and np.isfinite(abs(out[jrow, 2]))")
    a(f"{ind}        and np.isfinite(abs(f))):")
    a(f"{ind}    return STATUS_NONFINITE, jrow")
    a(f"{ind}n_done = jrow + 1")
    a(f"{ind}if abs(out[jrow, 3]) > bound or abs(out[jrow, 2]) > bound:")
    a(f"{ind}    return STATUS_BOUND, n_done")
    a("    return STATUS_OK, n_done")
    return "\n".join(L) + "\n"


HEADER = '''"""Unrolled closed-loop RK4 kernels for fixed sparsity patterns (numba, ``cache=True``).

GENERATED by ``python -m cddopt._kernelgen`` — do not edit; see :mod:`cddopt._kernelgen`.

Each ``rk4_<name>`` is the continuous-controller, monolithic path of
:func:`cddopt._kernels.closed_loop_kernel` written out for the pattern
``PATTERNS[<name>]``: same arguments (minus the pattern arrays), same operations in
the same order, bitwise identical results.  ``vals`` holds the values of the pattern's
product terms per length knot, shape (n_knots, len(rows)).
"""

# ruff: noqa: E501
from __future__ import annotations

import numpy as np
from numba import njit

from cddopt._kernels import STATUS_BOUND, STATUS_NONFINITE, STATUS_OK
'''


def module_source(patterns: dict[str, Pattern]) -> str:
    """The whole generated module: header, ``PATTERNS``, the kernels, ``KERNELS``."""
    parts = [HEADER, "\nPATTERNS = {\n"]
    for name, p in patterns.items():
        parts.append(f"    {name!r}: {{\n")
        for key, val in p.items():
            parts.append(f"        {key!r}: {val!r},\n")
        parts.append("    },\n")
    parts.append("}\n")
    for name, p in patterns.items():
        parts.append(kernel_source(name, p))
    parts.append("\n\nKERNELS = {" + ", ".join(f"{name!r}: rk4_{name}" for name in patterns)
                 + "}\n")
    return "".join(parts)


TARGET = pathlib.Path(__file__).with_name("_kernels_unrolled.py")


def main() -> None:
    """Rewrite :data:`TARGET` from :data:`SHIPPED`."""
    TARGET.write_text(module_source(shipped_patterns()))
    print(f"wrote {TARGET}")


if __name__ == "__main__":
    main()
