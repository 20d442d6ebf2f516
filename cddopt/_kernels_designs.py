"""Many designs in one compiled call: the unrolled RK4 kernel run for each row.

:func:`designs_lpv_2modes` loops, inside one numba call, over designs that share a time
grid and the ``lpv_2modes`` sparsity pattern (:mod:`cddopt._kernels_unrolled`) — the
default closed loop at any radius, gains and force limit — each design with its own
product-term values (its radius's LPV model, ``vals[vidx[q]]``), gains, number of RK4
sub-steps and force limit.  Each row calls the same compiled kernel
:meth:`cddopt.fixed_step.FastSimulator.run` calls, with the same arguments, so a row
is that design's single run bit for bit (tests/test_codesign_batch.py).

What is shared: one Python → numba transition, the grid arrays and the output buffer
for the whole batch; the per-design Python work of a single run (building a simulator
for the design's radius) is done once per radius by the caller
(:func:`cddopt.codesign.simulate_designs`).
"""

from __future__ import annotations

from numba import njit

from cddopt._kernels_unrolled import rk4_lpv_2modes

__all__ = ["DESIGN_KERNELS", "designs_lpv_2modes"]


@njit(cache=True)
def designs_lpv_2modes(xinit, hs, kidx, th0, dth, r0, r1, f0, f1, ff, nsub, rec, vals, vidx,
                       lknot, interp, gains, wd, fmax, bw, cw, clamp, bound, out, status,
                       n_done):
    """Row q: ``rk4_lpv_2modes`` with ``nsub[q]``, ``vals[vidx[q]]``, ``gains[q]``,
    ``fmax[q]``, ``clamp[q]`` into ``out[q]``; its status and rows done in
    ``status[q]``, ``n_done[q]``."""
    for q in range(gains.shape[0]):
        s, d = rk4_lpv_2modes(xinit, hs, kidx, th0, dth, r0, r1, f0, f1, ff, nsub[q], rec,
                              vals[vidx[q]], lknot, interp, gains[q], wd, fmax[q], bw, cw,
                              clamp[q], bound, out[q])
        status[q] = s
        n_done[q] = d


#: Unrolled pattern name → its many-designs kernel.
DESIGN_KERNELS = {"lpv_2modes": designs_lpv_2modes}
