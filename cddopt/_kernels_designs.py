"""Many designs in one compiled call: the unrolled RK4 kernels run for each row.

For every shipped pattern of :mod:`cddopt._kernels_unrolled` (``lpv_2modes``: the ideal
force source; ``_cl1``: the drive's first-order current loop; ``_rd``: the study's
gripper output ``relative_deflection``) the generator (:mod:`cddopt._kernelgen`,
:data:`~cddopt._kernelgen.DESIGNS_TEMPLATE`) writes two many-designs kernels, looked up
here by pattern name:

``DESIGN_KERNELS[name]`` (continuous PID) and ``SAMPLED_DESIGN_KERNELS[name]`` (sampled
PID, through the drive — delay line, filter chain, encoder — when ``drive_on``)
    loop, inside one numba call, over designs that share a time grid and the pattern —
    any radius, gains and force limit — each design with its own product-term values
    (its radius's LPV model, ``vals[vidx[q]]``), gains, number of RK4 sub-steps and
    force limit.  The drive's tables are shared by the batch (the caller groups designs
    whose tables are equal) and every row starts from a fresh filter state and delay
    line, as a single run does (:meth:`cddopt.fixed_step.KernelArgs.drive_data`).

Each row calls the same compiled kernel :meth:`cddopt.fixed_step.FastSimulator.run`
calls, with the same arguments, so a row is that design's single run bit for bit
(tests/test_codesign.py).  What is shared: one Python → numba transition, the grid
arrays and the output buffer for the whole batch; the per-design Python work of a
single run (building a simulator for the design's radius: grid, CSR pattern, drive
tables) is done once per radius by the caller
(:func:`cddopt.codesign.simulate_designs`).
"""

from __future__ import annotations

from cddopt._kernels_unrolled import DESIGN_KERNELS, SAMPLED_DESIGN_KERNELS

__all__ = ["DESIGN_KERNELS", "SAMPLED_DESIGN_KERNELS"]
