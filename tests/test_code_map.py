"""The README's code map names every module of the package, one row each (issue 14)."""
from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "cddopt"


def _code_map_modules() -> set[str]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("## Code map", 1)[1].split("\n## ", 1)[0]
    names: set[str] = set()
    for line in section.splitlines():
        if line.startswith("| `"):
            first_cell = line.split("|")[1]
            names.update(re.findall(r"`([\w/]+\.py)`", first_cell))
    return names


def _package_modules() -> set[str]:
    return {p.relative_to(PACKAGE).as_posix() for p in PACKAGE.rglob("*.py")
            if p.name not in ("__init__.py", "__main__.py")}


def test_every_module_is_in_the_code_map():
    missing = _package_modules() - _code_map_modules()
    assert not missing, f"modules missing from the README code map: {sorted(missing)}"


def test_the_code_map_names_no_module_that_does_not_exist():
    stale = _code_map_modules() - _package_modules()
    assert not stale, f"README code map names modules that do not exist: {sorted(stale)}"
