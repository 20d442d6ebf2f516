"""`extends:` — a study file holds only what it changes (deep merge onto a shipped study
or a file), errors point at the file that set the bad value, shipped studies run by name
from any folder, and the shipped configs' pointers into the docs exist."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from cddopt.study.errors import StudyFileError
from cddopt.study.loader import deep_merge
from cddopt.study.schema import load_study
from cddopt.study.shipped import shipped_names, shipped_study

ROOT = Path(__file__).resolve().parents[1]


def _write(folder: Path, name: str, text: str) -> Path:
    p = folder / name
    p.write_text(textwrap.dedent(text), encoding="utf-8")
    return p


def _flat(d, prefix=""):
    """Every leaf of a nested dump as ``{"a.b.c": value}``."""
    if isinstance(d, dict):
        out = {}
        for k, v in d.items():
            out.update(_flat(v, f"{prefix}{k}."))
        return out
    return {prefix[:-1]: d}


def _changed(a, b) -> set[str]:
    fa, fb = _flat(a.model_dump(mode="json")), _flat(b.model_dump(mode="json"))
    return {k for k in fa.keys() | fb.keys() if fa.get(k, "?") != fb.get(k, "?")}


def test_a_partial_section_changes_only_its_own_keys(tmp_path):
    paper = load_study("paper")
    mine = load_study(_write(tmp_path, "my.yaml", """\
        name: mine
        extends: paper
        controller: {force_limit: 1500.0}
        trajectories: {pulses: {duration: 3.0}}
        """))
    assert _changed(paper, mine) == {"name", "controller.force_limit",
                                     "trajectories.pulses.duration"}
    # the keys of the section the quick start edits stay the paper's (c = 0, not 1)
    assert mine.controller.setpoint_weights.derivative == 0.0
    assert mine.controller.force_limit == 1500.0


def test_lists_replace_and_another_kind_replaces_the_mapping(tmp_path):
    mine = load_study(_write(tmp_path, "my.yaml", """\
        name: mine
        extends: paper
        radii: [0.010, 0.014]
        nominal_radius: 0.010
        trajectories:
          pulses: {reference: {kind: step, amplitude: 0.05}}
        """))
    assert mine.radii == [0.010, 0.014]
    ref = mine.trajectories["pulses"].reference
    assert ref.kind == "step" and ref.amplitude == 0.05
    assert mine.trajectories["pulses"].duration == 2.0  # the rest of the trajectory stays
    assert deep_merge({"a": {"x": 1}}, {"a": None}) == {"a": None}


def test_a_chain_of_files_and_relative_paths(tmp_path):
    (tmp_path / "sub").mkdir()
    _write(tmp_path, "base.yaml", "name: base\nextends: paper\njobs: 1\n")
    mine = load_study(_write(tmp_path / "sub", "my.yaml",
                             "name: mine\nextends: ../base.yaml\nradii: [0.012]\n"))
    assert mine.jobs == 1 and mine.radii == [0.012] and mine.name == "mine"
    assert mine.controller.force_limit == load_study("paper").controller.force_limit


def test_errors_point_at_the_file_that_set_the_value(tmp_path):
    _write(tmp_path, "base.yaml", """\
        name: base
        extends: paper
        controller:
          setpoint_weights: {derivative: 3.0}
        """)
    child = _write(tmp_path, "child.yaml", "name: child\nextends: base.yaml\njobs: 0\n")
    with pytest.raises(StudyFileError) as exc:
        load_study(child)
    text = str(exc.value)
    assert f"{tmp_path / 'base.yaml'}:4:22: controller.setpoint_weights.derivative" in text
    assert f"{child}:3:1: jobs" in text
    # a cross-field problem: the child's radii leave out the inherited nominal radius,
    # reported where the nominal radius was set (configs/paper.yaml)
    other = _write(tmp_path, "other.yaml", "name: other\nextends: paper\nradii: [0.02]\n")
    with pytest.raises(StudyFileError, match=r"paper\.yaml:\d+:\d+: nominal_radius"):
        load_study(other)


@pytest.mark.parametrize("text, message", [
    ("name: x\nextends: papr\n", r"x\.yaml:2:1: extends: no shipped study named 'papr' "
                                 r"\(did you mean 'paper'\?\)"),
    ("name: x\nextends: [paper]\n", r"x\.yaml:2:1: extends: must be the name"),
    ("name: x\nextends: nothere.yaml\n", r"x\.yaml:2:1: extends: 'nothere.yaml': no such"),
    ("name: x\nextends: x.yaml\n", r"x\.yaml:2:1: extends: 'x.yaml' extends this file again"),
    ("extends: paper\n", r"x\.yaml:1:1: name: Field required"),
])
def test_bad_extends_are_located(tmp_path, text, message):
    with pytest.raises(StudyFileError, match=message):
        load_study(_write(tmp_path, "x.yaml", text))


def test_every_shipped_study_loads_by_name():
    assert {"paper", "design-space", "smoke"} <= set(shipped_names())
    for name in shipped_names():
        assert load_study(name).name == name
        assert shipped_study(name).read_text(encoding="utf-8") == (
            ROOT / "configs" / f"{name}.yaml").read_text(encoding="utf-8")


def _cddopt(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": ""}
    return subprocess.run([sys.executable, "-m", "cddopt", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=600)


def test_run_a_shipped_study_by_name_from_an_empty_folder(tmp_path):
    res = _cddopt("run", "paper", "--dry-run", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert "study 'paper'" in res.stdout
    res = _cddopt("run", "smoke", "--jobs", "1", "--quiet", "--summary", cwd=tmp_path)
    assert res.returncode in (0, 1), res.stderr
    assert (tmp_path / "results" / "smoke" / "results.h5").is_file()
    res = _cddopt("run", "papr", cwd=tmp_path)
    assert res.returncode == 2 and "did you mean 'paper'" in res.stderr


@pytest.mark.slow
def test_run_paper_from_an_empty_folder(tmp_path):
    res = _cddopt("run", "paper", "--jobs", "1", "--quiet", "--summary", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "results" / "paper" / "results.h5").is_file()


#: ``README "Section"`` or ``docs/x.md "Section"``: a heading that starts with Section;
#: ``docs/x.md §N``: a heading "§N"; a bare ``docs/x.md``: the file.
_POINTER = re.compile(r'(README|docs/[\w.-]+\.md)(?:,? "([^"]+)"| (§\d+))?')


def _headings(path: Path) -> list[str]:
    return [line.lstrip("#").strip() for line in path.read_text(encoding="utf-8").splitlines()
            if line.startswith("#")]


@pytest.mark.parametrize("config", sorted((ROOT / "configs").glob("*.yaml")),
                         ids=lambda p: p.name)
def test_every_pointer_of_a_shipped_config_exists(config):
    text = config.read_text(encoding="utf-8")
    found = _POINTER.findall(text)
    for doc, title, section in found:
        path = ROOT / ("README.md" if doc == "README" else doc)
        assert path.is_file(), f"{config.name}: {doc} does not exist"
        heads = _headings(path)
        if title:
            assert any(h.startswith(title) for h in heads), f"{config.name}: {doc} {title!r}"
        if section:
            assert any(h.startswith(section) for h in heads), f"{config.name}: {doc} {section}"


def test_init_writes_a_commented_study_that_is_its_base_until_edited(tmp_path):
    res = _cddopt("init", "mine", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    text = (tmp_path / "mine.yaml").read_text(encoding="utf-8")
    assert "extends: paper" in text and text.count("\n# ") > 5
    mine, paper = load_study(tmp_path / "mine.yaml"), load_study("paper")
    assert _changed(paper, mine) == {"name"}
    # uncommenting a line changes that key only
    edited = text.replace("#   force_limit: 2000", "controller:\n  force_limit: 1500")
    (tmp_path / "mine.yaml").write_text(edited.replace("# controller:\n", ""), "utf-8")
    assert _changed(paper, load_study(tmp_path / "mine.yaml")) == {"name",
                                                                   "controller.force_limit"}
    again = _cddopt("init", "mine", cwd=tmp_path)
    assert again.returncode == 3 and "exists" in again.stderr
    bad = _cddopt("init", "x", "--from", "papr", cwd=tmp_path)
    assert bad.returncode == 2 and "did you mean 'paper'" in bad.stderr


def _quick_start() -> str:
    """The README quick start's shell block, verbatim."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    part = readme[readme.index("## Quick start"):]
    return part[part.index("```sh\n") + 6:part.index("\n```", part.index("```sh\n"))]


def _bash(script: str, cwd: Path) -> subprocess.CompletedProcess:
    """``script`` in bash with the README's set-up done: this interpreter's cddopt on PATH."""
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}"}
    return subprocess.run(["bash", "-euo", "pipefail", "-c", script], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=1800)


def test_the_quick_start_study_is_valid_in_an_empty_folder(tmp_path):
    block = _quick_start()
    first = block[:block.index("cddopt show")]
    # the file it writes, then a dry run of it instead of the run (fast)
    res = _bash(first.replace("--summary", "--dry-run").split("cddopt report")[0], tmp_path)
    assert res.returncode == 0, res.stderr
    s = load_study(tmp_path / "mystudy.yaml")
    assert s.radii == [0.010, 0.014] and s.controller.force_limit == 1500.0
    assert s.controller.setpoint_weights == load_study("paper").controller.setpoint_weights


@pytest.mark.slow
def test_the_quick_start_runs_verbatim_in_an_empty_folder(tmp_path):
    res = _bash(_quick_start(), tmp_path)
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "results" / "mystudy" / "report.html").is_file()
    assert any((tmp_path / "figs").iterdir())
