"""The unrolled fast-solver kernels: generated file up to date, chosen for the default
closed loop, and bitwise equal to the generic CSR kernel."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from cddopt import _kernelgen
from cddopt.chain import build_lpv, length_grid, reduced_models
from cddopt.controllers import ControllerOptions
from cddopt.errors import ParameterError
from cddopt.fixed_step import FastSimulator
from cddopt.model import CATALOGUE_RADII_M, FrameCarriage
from cddopt.trajectories import default_varying_case, step_reference

GAINS = np.array([1.0e5, 6.0e5, 2.3e3])
FIELDS = ("x_m", "x_c", "x_g", "encoder", "F_m", "z_i")


@functools.cache
def lpv_model(radius: float, n_modes: int = 2):
    return build_lpv(reduced_models(radius, length_grid(20), n_modes=n_modes))


def test_generated_module_is_up_to_date():
    text = _kernelgen.TARGET.read_text()
    assert text == _kernelgen.module_source(_kernelgen.shipped_patterns()), (
        "cddopt/_kernels_unrolled.py is stale: run `python -m cddopt._kernelgen`")


@pytest.mark.parametrize("radius", CATALOGUE_RADII_M, ids=lambda r: f"r{r * 1e3:g}mm")
def test_default_loop_uses_the_unrolled_kernel(radius):
    r, l = default_varying_case(0.1)
    lpv = lpv_model(radius)
    for kw in (dict(reference=r, length=l), dict(reference=step_reference(), length=0.43),
               dict(controller=ControllerOptions("lpv", force_limit=500.0)),
               dict(frame=FrameCarriage(frame_mass=120.0, carriage_damping=0.0))):
        sim = FastSimulator(lpv, duration=0.1, **kw)
        assert sim.kernel == "unrolled:lpv_2modes", kw
    # a sampled controller runs on the pattern's sampled kernel (rk4s_lpv_2modes)
    sampled = FastSimulator(lpv, duration=0.1, controller=ControllerOptions(
        sample_period=1e-4))
    assert sampled.kernel == "unrolled:lpv_2modes"
    # a current loop of the drive (first or second order: one or two more states) has
    # its own shipped kernel
    from cddopt.drive import Drive

    for order in (1, 2):
        cl = FastSimulator(lpv, duration=0.1, controller=ControllerOptions(
            drive=Drive(current_loop_bandwidth_hz=1000.0, current_loop_order=order)))
        assert cl.kernel == f"unrolled:lpv_2modes_cl{order}"
    assert FastSimulator(lpv, duration=0.1, kernel="generic").kernel == "generic"
    with pytest.raises(ParameterError, match="kernel"):
        FastSimulator(lpv, duration=0.1, kernel="fast")


def _cases():
    r, l = default_varying_case(0.4)
    lti, lpv6 = ControllerOptions(), ControllerOptions("lpv")
    g6 = [2.0e5, -2.0e5, 9.0e5, -6.0e5, 3.5e3, -2.5e3]
    return {
        "varying": (dict(reference=r, length=l), GAINS),
        "step": (dict(reference=step_reference(), length=0.33), GAINS),
        "lpv-gains": (dict(reference=r, length=l, controller=lpv6), g6),
        "saturated": (dict(reference=r, length=l, controller=ControllerOptions(
            force_limit=300.0)), GAINS),
        "2dof-clamped": (dict(reference=r, length=l, controller=ControllerOptions(
            "lpv", force_limit=3000.0, setpoint_weight_p=0.5, setpoint_weight_d=0.0)), g6),
        "2dof-no-anti-windup": (dict(reference=r, length=l, controller=ControllerOptions(
            "lpv", force_limit=3000.0, setpoint_weight_p=0.7, setpoint_weight_d=0.2,
            anti_windup=False)), g6),
        "substeps": (dict(reference=r, length=l, max_step=1e-3, output_dt=1e-3), GAINS),
        "diverging": (dict(reference=r, length=l, controller=lti), [-1e5, 6e5, 2.3e3]),
        "zero-damping": (dict(reference=r, length=l, frame=FrameCarriage(
            frame_damping=0.0, carriage_damping=0.0)), GAINS),
    }


@pytest.mark.parametrize("case", list(_cases()))
def test_unrolled_kernel_is_bitwise_the_generic_one(case):
    kw, gains = _cases()[case]
    for radius in (0.012, 0.020):
        fast = FastSimulator(lpv_model(radius), duration=0.4, **kw)
        generic = FastSimulator(lpv_model(radius), duration=0.4, kernel="generic", **kw)
        assert fast.kernel.startswith("unrolled") and generic.kernel == "generic"
        a, b = fast.run(gains), generic.run(gains)
        assert (a.stable, a.reason) == (b.stable, b.reason)
        assert a.stable == (case != "diverging")
        for f in FIELDS:
            assert np.array_equal(getattr(a, f), getattr(b, f)), (case, radius, f)
        if case == "substeps":
            assert a.info["substeps"] > 1


def test_other_mode_counts_run_on_the_generic_kernel():
    r, l = default_varying_case(0.2)
    sim = FastSimulator(lpv_model(0.012, 3), reference=r, length=l, duration=0.2)
    assert sim.kernel == "generic" and sim.run(GAINS).stable


# ------------------------------------------------------------ kernel-argument record
def test_kernel_args_match_each_kernel_signature():
    """Each tuple of the record has the kernel's number of arguments, and the named
    ones sit where the kernel's signature puts them."""
    import inspect

    from cddopt import _kernels as K
    from cddopt import _kernels_unrolled as U
    from cddopt.fixed_step import CosimSimulator

    r, l = default_varying_case(0.02)
    lpv = lpv_model(0.012)
    g6 = np.arange(6.0)
    out = np.zeros((3, 6))
    fast = FastSimulator(lpv, reference=r, length=l, duration=0.02)
    gen = FastSimulator(lpv, reference=r, length=l, duration=0.02, kernel="generic")
    co = CosimSimulator(lpv, reference=r, length=l, duration=0.02, coupling="gauss-seidel")
    st = np.zeros(1, np.int64)
    cases = [(K.closed_loop_kernel, gen.kernel_args.closed_loop(g6, 3, out)),
             (K.closed_loop_batch_kernel, gen.kernel_args.batch(g6[None], 3, out, st, st)),
             (U.KERNELS["lpv_2modes"], fast.kernel_args.unrolled(g6, 3, out)),
             (K.cosim_kernel, co.kernel_args.cosim(g6, 3, out))]
    for kern, args in cases:
        names = list(inspect.signature(kern.py_func).parameters)
        assert len(args) == len(names), kern.__name__
        where = dict(zip(names, args, strict=True))
        assert where["gains"] is g6 or where["gains"].base is g6
        assert where["nsub"] == 3
        assert where["out"] is out
        assert where["hs"] is fast.grid.hs or where["hs"] is gen.grid.hs or \
            where["hs"] is co.grid.hs
        assert where["bound"] > 0 and where["wd"] == float(fast.controller.derivative_omega)
    assert dict(zip(list(inspect.signature(K.cosim_kernel.py_func).parameters),
                    cases[3][1], strict=True))["gauss_seidel"] is True
    assert fast.kernel_args.unrolled_vals is not None and gen.kernel_args.unrolled_vals is None


def test_simulate_reexports_the_split_modules():
    """``cddopt.simulate`` keeps the names its importers use (the CLI, the study
    package, the benchmarks) as the very objects of the modules that define them."""
    from cddopt import closed_loop, fixed_step, reference_sim, simulate, timegrid

    home = {"ClosedLoopModel": closed_loop, "FastSimulator": fixed_step,
            "CosimSimulator": fixed_step, "compile_kernels": fixed_step,
            "default_step": fixed_step, "DEFAULT_STEP": fixed_step,
            "DEFAULT_MACRO_STEP": fixed_step, "ReferenceSimulator": reference_sim,
            "DEFAULT_OUTPUT_DT": timegrid, "DEFAULT_LENGTH_BLOCK": timegrid}
    for name, mod in home.items():
        assert name in simulate.__all__
        assert getattr(simulate, name) is getattr(mod, name), name
