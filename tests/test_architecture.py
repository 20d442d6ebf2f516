"""The physics core stays pure: stage modules import no I/O or orchestration library."""

from __future__ import annotations

import ast
import pathlib

import pytest

PKG = pathlib.Path(__file__).resolve().parents[1] / "cddopt"
STAGES = ["model", "errors", "fem", "reduction", "lpv", "chain", "multibody", "controllers",
          "trajectories", "simulate", "metrics", "tuning", "verdict", "solvers", "jsonsafe"]
FORBIDDEN = {"yaml", "ruamel", "pydantic", "h5py", "joblib", "dask", "typer", "rich"}


@pytest.mark.parametrize("name", STAGES)
def test_stage_module_is_pure(name):
    path = PKG / f"{name}.py"
    if not path.exists():
        pytest.skip(f"{name}.py not written yet")
    tree = ast.parse(path.read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            imported.add(node.module.split(".")[0])
    assert not imported & FORBIDDEN, f"{name}.py imports {imported & FORBIDDEN}"
