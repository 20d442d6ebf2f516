"""The physics core stays pure: stage modules import no I/O or orchestration library,
and nothing of the orchestration package ``cddopt.study`` built on them."""

from __future__ import annotations

import ast
import pathlib

import pytest

PKG = pathlib.Path(__file__).resolve().parents[1] / "cddopt"
STAGES = ["model", "errors", "fem", "reduction", "lpv", "chain", "multibody", "controllers",
          "trajectories", "simulate", "closed_loop", "timegrid", "fixed_step", "reference_sim",
          "_kernels", "_kernelgen", "_kernels_unrolled", "metrics", "tuning", "verdict",
          "solvers", "jsonsafe", "drive", "loop_metrics", "ltv_stability"]
FORBIDDEN = {"yaml", "ruamel", "pydantic", "h5py", "joblib", "dask", "typer", "rich"}


@pytest.mark.parametrize("name", STAGES)
def test_stage_module_is_pure(name):
    path = PKG / f"{name}.py"
    if not path.exists():
        pytest.skip(f"{name}.py not written yet")
    tree = ast.parse(path.read_text())
    modules = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            modules |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            modules.add(node.module)
            if node.module == "cddopt":  # `from cddopt import study`
                modules |= {f"cddopt.{a.name}" for a in node.names}
    imported = {m.split(".")[0] for m in modules}
    assert not imported & FORBIDDEN, f"{name}.py imports {imported & FORBIDDEN}"
    study = sorted(m for m in modules if m == "cddopt.study" or m.startswith("cddopt.study."))
    assert not study, f"{name}.py imports {study} (the physics may not use the orchestration)"
