"""Property-based fuzzing of the study loader through ``load_study`` (the real schema).

Whatever the bytes of a study file, ``load_study`` either returns a :class:`Study` or
raises :class:`StudyFileError` whose every problem line starts with
``file:line:col:`` pointing inside the file — no other exception escapes.
"""

from __future__ import annotations

import re
import tempfile
from pathlib import Path

import pytest
import yaml as pyyaml
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st

from cddopt.study.errors import StudyFileError
from cddopt.study.schema import Study, load_study

ROOT = Path(__file__).resolve().parents[1]
SMOKE = (ROOT / "configs" / "smoke.yaml").read_text(encoding="utf-8")
_DIR = tempfile.TemporaryDirectory(prefix="cddopt-fuzz-")
FILE = Path(_DIR.name) / "fuzz.yaml"
LOC = re.compile(r"^" + re.escape(str(FILE)) + r":(\d+):(\d+): \S")
HEADER = re.compile(r"^" + re.escape(str(FILE)) + r": \d+ problems in the study file:$")

FUZZ = settings(max_examples=250, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def _check(raw: bytes) -> None:
    FILE.write_bytes(raw)
    try:
        study = load_study(FILE)
    except StudyFileError as exc:
        text = str(exc)
        lines = text.splitlines()
        assert lines, "empty message"
        if len(lines) > 1:
            assert HEADER.match(lines[0]), text
            lines = lines[1:]
        # YAML line breaks: \n, \r\n and a lone \r (ruamel also counts NEL, LS, PS)
        decoded = raw.decode("utf-8", "replace")
        n_lines = len(re.split("\r\n|\r|\n|\x85|\u2028|\u2029", decoded))
        for line in lines:
            m = LOC.match(line)
            assert m, f"no location in {line!r}"
            assert 1 <= int(m[1]) <= n_lines + 1 and int(m[2]) >= 1, line
        return
    assert isinstance(study, Study)


ALPHABET = st.sampled_from(list(":-[]{},#&*!|>'\"%@`?~=<\\/ \n\t\r0123456789.eE+_") +
                           list("abcxyznamelength") + ["\x00", "\ufeff", "é", "\u2028",
                                                       "\x85", "1e-3", "null", "true", "!!",
                                                       "&a", "*a", "<<: ", "- ", ": ", "\n  "])


@st.composite
def mutated_smoke(draw) -> bytes:
    text = SMOKE
    for _ in range(draw(st.integers(1, 6))):
        i = draw(st.integers(0, len(text)))
        j = min(len(text), i + draw(st.integers(0, 12)))
        op = draw(st.sampled_from(["insert", "delete", "replace"]))
        piece = "".join(draw(st.lists(ALPHABET, min_size=1, max_size=6)))
        if op == "insert":
            text = text[:i] + piece + text[i:]
        elif op == "delete":
            text = text[:i] + text[j:]
        else:
            text = text[:i] + piece + text[j:]
    return text.encode("utf-8", "surrogatepass")


@given(mutated_smoke())
@FUZZ
@seed(6)
def test_mutated_smoke_study_only_located_project_errors(raw):
    _check(raw)


# values of any YAML-able kind, at the real keys of the schema
SCALARS = (st.none() | st.booleans() | st.integers(-(2**70), 2**70)
           | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=12))
VALUES = st.recursive(SCALARS, lambda inner: st.lists(inner, max_size=4)
                      | st.dictionaries(st.text(max_size=8), inner, max_size=4), max_leaves=12)


def _paths(data, prefix=()):
    if isinstance(data, dict):
        for k, v in data.items():
            yield (*prefix, k)
            yield from _paths(v, (*prefix, k))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            yield (*prefix, i)
            yield from _paths(v, (*prefix, i))


BASE = pyyaml.safe_load(SMOKE)
PATHS = list(_paths(BASE))


@st.composite
def structured(draw) -> bytes:
    import copy

    data = copy.deepcopy(BASE)
    for _ in range(draw(st.integers(1, 4))):
        path = draw(st.sampled_from(PATHS))
        node = data
        try:
            for part in path[:-1]:
                node = node[part]
            if draw(st.booleans()):
                node[path[-1]] = draw(VALUES)
            elif isinstance(node, dict):
                node.pop(path[-1], None)
        except (KeyError, IndexError, TypeError):
            continue
    return pyyaml.safe_dump(data, allow_unicode=True).encode("utf-8", "surrogatepass")


@given(structured())
@FUZZ
@seed(7)
def test_structured_values_at_real_keys_only_located_project_errors(raw):
    _check(raw)


@given(st.binary(max_size=400))
@FUZZ
@seed(8)
def test_arbitrary_bytes_only_located_project_errors(raw):
    _check(raw)


@pytest.mark.parametrize("raw", [
    b"", b"\n", b"---\n...\n", b"- a\n", b"x", b"\xff\xfe", b"name: x\n---\nname: y\n",
    b"name: x\n" + b"[" * 200, b"name: " + b"9" * 400 + b"\n", b"%YAML 1.1\n---\nname: x\n",
    b"name: x\nradii: !!set {0.01}\n", b"? [a]\n: 1\n", b"name: x\n<<: {jobs: 2}\n",
], ids=["empty", "newline", "empty-doc", "list", "scalar", "utf16-bom", "two-docs",
        "deep", "huge-int", "directive", "set-tag", "complex-key", "merge"])
def test_edge_cases_only_located_project_errors(raw):
    _check(raw)
