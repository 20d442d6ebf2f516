"""The runnable examples in the stage modules' docstrings are tests too."""

from __future__ import annotations

import doctest
import importlib

import pytest

MODULES = ["cddopt.errors", "cddopt.jsonsafe", "cddopt.fem", "cddopt.reduction", "cddopt.lpv",
           "cddopt.tuning", "cddopt.chain", "cddopt.study.loader", "cddopt.drive",
           "cddopt.ltv_stability"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS)
    assert result.failed == 0
    assert name == "cddopt.chain" or result.attempted > 0
