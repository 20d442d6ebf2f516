"""Tests of the safe YAML study loader (cddopt.study.loader)."""

from __future__ import annotations

import re
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import BaseModel, ConfigDict, Field

from cddopt.errors import CddoptError
from cddopt.study.errors import StudyFileError
from cddopt.study.loader import (
    MAX_DEPTH,
    MAX_FILE_BYTES,
    load_model,
    load_yaml,
    load_yaml_text,
)

LOC = re.compile(r"^(?P<src>.+?):(?P<line>\d+):(?P<col>\d+): ")


def write(tmp_path: Path, text: str | bytes, name: str = "study.yaml") -> Path:
    p = tmp_path / name
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text, encoding="utf-8")
    return p


def located(exc: StudyFileError, path: Path) -> tuple[int, int]:
    m = LOC.match(str(exc))
    assert m, f"no file:line:col prefix in {exc}"
    assert m["src"] == str(path)
    return int(m["line"]), int(m["col"])


# ---------------------------------------------------------------- example schema
class Fem(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    n_elements: int = Field(gt=0, description="number of beam elements (-)")
    theory: str = "timoshenko"


class Trajectory(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    name: str
    duration: float = Field(gt=0, description="duration (s)")


class Study(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    radii: list[float] = Field(description="beam radii (m)")
    fem: Fem
    damping: float = Field(0.01, ge=0, lt=1)
    trajectories: list[Trajectory] = []
    n_jobs: int | None = None


GOOD = """\
radii: [0.012, 0.016, 2e-2]
fem:
  n_elements: 12
damping: 1e-3
trajectories:
  - name: step
    duration: 4.0
"""


# ---------------------------------------------------------------- good files
def test_loads_plain_python_and_yaml12_numbers(tmp_path: Path) -> None:
    doc = load_yaml(write(tmp_path, GOOD))
    assert doc.data["damping"] == 1e-3
    assert isinstance(doc.data["damping"], float)
    assert doc.data["radii"] == [0.012, 0.016, 0.02]
    assert type(doc.data["fem"]) is dict and type(doc.data["radii"]) is list


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("1e-3", 1e-3),
        ("1.5E+2", 150.0),
        ("-.inf", float("-inf")),
        ("0x1F", 31),
        ("42", 42),
        ("on", "on"),  # YAML 1.1 boolean, a string in 1.2
        ("NO", "NO"),
        ("true", True),
        ("~", None),
        ("'1e-3'", "1e-3"),
        ("2020-01-01", "2020-01-01"),  # no datetime objects
    ],
    ids=["exp", "exp-upper", "neg-inf", "hex", "int", "on", "NO", "true", "null", "quoted",
         "date"],
)
def test_scalar_resolution(text: str, expected: object) -> None:
    value = load_yaml_text(f"x: {text}\n").data["x"]
    assert value == expected and type(value) is type(expected)


def test_positions_of_keys_and_items(tmp_path: Path) -> None:
    p = write(tmp_path, GOOD)
    doc = load_yaml(p)
    assert doc.where(("fem", "n_elements")) == f"{p}:3:3"
    assert doc.where(("radii", 2)) == f"{p}:1:23"
    assert doc.where(("trajectories", 0, "duration")) == f"{p}:7:5"
    assert doc.where(("trajectories", 0)) == f"{p}:6:5"
    # unknown tail falls back to the deepest known parent
    assert doc.where(("fem", "missing_field")) == f"{p}:2:1"


def test_load_model_ok(tmp_path: Path) -> None:
    study = load_model(write(tmp_path, GOOD), Study)
    assert study.fem.n_elements == 12 and study.damping == 1e-3


def test_bom_accepted(tmp_path: Path) -> None:
    p = write(tmp_path, b"\xef\xbb\xbfa: 1\n")
    assert load_yaml(p).data == {"a": 1}


# ---------------------------------------------------------------- rejections
REJECT = [
    ("syntax", "a: [1, 2\nb: 3\n", (2, 2), "syntax error"),
    ("syntax-mapping", "a: b: c\n", (1, 5), "syntax error"),
    ("tab", "a:\n\tb: 1\n", (2, 1), "syntax error"),
    ("duplicate", "a: 1\nb: 2\na: 3\n", (3, 1), "duplicate key 'a'"),
    ("dup-nested", "fem:\n  n: 1\n  n: 2\n", (3, 3), "duplicate key 'n'"),
    ("python-tag", "a: !!python/object/apply:os.system ['echo hi']\n", (1, 4), "tags are not"),
    ("custom-tag", "a: !foo bar\n", (1, 4), "tags are not"),
    ("std-tag", "a: !!str 3\n", (1, 4), "tags are not"),
    ("non-specific-tag", "a: ! 3\n", (1, 4), "tags are not"),
    ("tag-on-mapping", "a: !!map {b: 1}\n", (1, 4), "tags are not"),
    ("anchor", "a: &x 1\nb: 2\n", (1, 4), "anchors are not"),
    ("alias", "b: *x\n", (1, 4), "aliases are not"),
    ("merge", "a: 1\n<<: {b: 2}\n", (2, 1), "merge keys"),
    ("top-list", "- 1\n- 2\n", (1, 1), "top level must be a mapping"),
    ("top-scalar", "42\n", (1, 1), "top level must be a mapping"),
    ("empty", "", (1, 1), "empty"),
    ("comment-only", "# nothing\n", (1, 1), "empty"),
    ("two-docs", "a: 1\n---\nb: 2\n", (2, 1), "single document"),
    ("directive", "%YAML 1.1\n---\na: on\n", (2, 1), "directives"),
    ("int-key", "1: a\n", (1, 1), "must be a string"),
    ("null-key", "~: a\n", (1, 1), "must be a string"),
    ("complex-key", "? [1, 2]\n: 3\n", (1, 3), "plain string"),
    ("nul-char", "a: \x00\n", (1, 4), "unacceptable character"),
    ("deep", "a: " + "[" * (MAX_DEPTH + 10) + "]" * (MAX_DEPTH + 10) + "\n", None, "nesting"),
    ("huge-int", "a: 1\nb: 1" + "0" * 5000 + "\n", (2, 4), "bad int value"),
    ("huge-hex", "a:\n  - 0x" + "f" * 5000 + "\n", (2, 5), "out of range"),
    ("huge-key-int", "1" + "0" * 30 + ": x\n", (1, 1), "out of range"),
]


@pytest.mark.parametrize(("text", "where", "words"), [r[1:] for r in REJECT],
                         ids=[r[0] for r in REJECT])
def test_rejections_are_located(
    tmp_path: Path, text: str, where: tuple[int, int] | None, words: str
) -> None:
    p = write(tmp_path, text)
    with pytest.raises(StudyFileError) as info:
        load_yaml(p)
    assert words in str(info.value)
    line, col = located(info.value, p)
    if where is not None:
        assert (line, col) == where


def test_error_hierarchy() -> None:
    with pytest.raises(CddoptError):
        load_yaml_text("a: *b\n")
    with pytest.raises(ValueError):
        load_yaml_text("a: *b\n")


def test_python_tag_is_not_executed(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    text = f"a: !!python/object/apply:os.system ['touch {marker}']\n"
    with pytest.raises(StudyFileError):
        load_yaml(write(tmp_path, text))
    assert not marker.exists()


def billion_laughs(levels: int = 9) -> str:
    lines = ['a0: &a0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for i in range(1, levels + 1):
        refs = ",".join([f"*a{i - 1}"] * 9)
        lines.append(f"a{i}: &a{i} [{refs}]")
    return "\n".join(lines) + "\n"


def test_alias_bomb_rejected_quickly(tmp_path: Path) -> None:
    p = write(tmp_path, billion_laughs())
    t0 = time.perf_counter()
    with pytest.raises(StudyFileError, match="anchors are not allowed"):
        load_yaml(p)
    elapsed = time.perf_counter() - t0  # reported, not asserted (no timing assertions)
    print(f"alias bomb rejected in {elapsed * 1e3:.2f} ms")
    assert located(_raise(p), p) == (1, 5)


def test_alias_bomb_without_anchors_first(tmp_path: Path) -> None:
    # aliases are refused even where the anchor check would not fire first
    text = "x: 1\n" + "".join(f"k{i}: *a\n" for i in range(10000))
    with pytest.raises(StudyFileError, match="aliases are not allowed") as info:
        load_yaml(write(tmp_path, text))
    assert str(info.value).startswith(f"{tmp_path / 'study.yaml'}:2:5:")


def _raise(p: Path) -> StudyFileError:
    try:
        load_yaml(p)
    except StudyFileError as exc:
        return exc
    raise AssertionError("not rejected")


def test_oversize_rejected(tmp_path: Path) -> None:
    p = write(tmp_path, "a: 1\n" + "#" * MAX_FILE_BYTES + "\n")
    with pytest.raises(StudyFileError, match="larger than") as info:
        load_yaml(p)
    assert str(info.value).startswith(f"{p}: ")


def test_not_utf8_rejected(tmp_path: Path) -> None:
    p = write(tmp_path, b"a: 1\nb: caf" + b"\xe9\n")  # latin-1 é
    with pytest.raises(StudyFileError, match="not valid UTF-8") as info:
        load_yaml(p)
    assert located(info.value, p) == (2, 7)


def test_utf16_rejected(tmp_path: Path) -> None:
    p = write(tmp_path, "a: 1\n".encode("utf-16"))
    with pytest.raises(StudyFileError, match="UTF-8"):
        load_yaml(p)


def test_missing_file_and_directory(tmp_path: Path) -> None:
    with pytest.raises(StudyFileError, match="cannot read"):
        load_yaml(tmp_path / "nope.yaml")
    with pytest.raises(StudyFileError, match="directory"):
        load_yaml(tmp_path)


# ---------------------------------------------------------------- validation messages
def test_validation_errors_listed_with_locations(tmp_path: Path) -> None:
    text = """\
radii: [0.01, 0.02, -x]
fem:
  n_elments: 12
damping: 1.5
trajectories:
  - name: a
    duration: -1
  - nme: b
    duration: 1
"""
    p = write(tmp_path, text)
    with pytest.raises(StudyFileError) as info:
        load_model(p, Study)
    lines = str(info.value).splitlines()
    assert lines[0] == f"{p}: 7 problems in the study file:"
    assert lines[1:] == [
        f"{p}:1:21: radii[2]: Input should be a valid number, unable to parse string as a"
        " number (got '-x')",
        f"{p}:2:1: fem.n_elements: Field required",
        f"{p}:3:3: fem.n_elments: unknown key (did you mean 'n_elements'?)",
        f"{p}:4:1: damping: Input should be less than 1 (got 1.5)",
        f"{p}:7:5: trajectories[0].duration: Input should be greater than 0 (got -1)",
        f"{p}:8:5: trajectories[1].name: Field required",
        f"{p}:8:5: trajectories[1].nme: unknown key (did you mean 'name'?)",
    ]


def test_single_problem_is_one_line(tmp_path: Path) -> None:
    p = write(tmp_path, GOOD.replace("  n_elements: 12", "  n_elements: 0"))
    with pytest.raises(StudyFileError) as info:
        load_model(p, Study)
    assert str(info.value) == (
        f"{p}:3:3: fem.n_elements: Input should be greater than 0 (got 0)"
    )


def test_unknown_top_level_key_suggestion(tmp_path: Path) -> None:
    p = write(tmp_path, GOOD + "radi: [1]\n")
    with pytest.raises(StudyFileError) as info:
        load_model(p, Study)
    assert str(info.value) == f"{p}:8:1: radi: unknown key (did you mean 'radii'?)"


def test_unknown_key_without_close_match_lists_allowed(tmp_path: Path) -> None:
    p = write(tmp_path, GOOD.replace("  n_elements: 12", "  n_elements: 12\n  zzz: 1"))
    with pytest.raises(StudyFileError) as info:
        load_model(p, Study)
    assert str(info.value) == f"{p}:4:3: fem.zzz: unknown key (allowed: n_elements, theory)"


def test_missing_top_level_field_points_at_file_start(tmp_path: Path) -> None:
    p = write(tmp_path, "\n\nradii: [0.01]\n")
    with pytest.raises(StudyFileError) as info:
        load_model(p, Study)
    assert str(info.value) == f"{p}:3:1: fem: Field required"


def test_model_is_frozen(tmp_path: Path) -> None:
    study = load_model(write(tmp_path, GOOD), Study)
    with pytest.raises(Exception):  # noqa: B017 - pydantic's ValidationError
        study.damping = 0.5  # type: ignore[misc]


# ---------------------------------------------------------------- fuzzing
def _check_only_located_errors(text: str) -> None:
    try:
        doc = load_yaml_text(text, "fuzz.yaml")
    except StudyFileError as exc:
        msg = str(exc)
        assert msg.startswith("fuzz.yaml:"), msg
        assert LOC.match(msg) or msg.startswith("fuzz.yaml: "), msg
        if "larger than" not in msg and "nesting too deep" not in msg:
            assert LOC.match(msg), msg
        return
    assert isinstance(doc.data, dict)
    _assert_plain(doc.data)


def _assert_plain(value: object) -> None:
    assert type(value) in (dict, list, str, int, float, bool, type(None)), type(value)
    if isinstance(value, dict):
        for k, v in value.items():
            assert type(k) is str
            _assert_plain(v)
    elif isinstance(value, list):
        for v in value:
            _assert_plain(v)


FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@FUZZ
@given(st.binary(max_size=300))
def test_fuzz_random_bytes(tmp_path_factory: pytest.TempPathFactory, raw: bytes) -> None:
    p = tmp_path_factory.mktemp("fz") / "f.yaml"
    p.write_bytes(raw)
    try:
        doc = load_yaml(p)
    except StudyFileError as exc:
        assert str(exc).startswith(f"{p}:"), str(exc)
        assert LOC.match(str(exc)), str(exc)
        return
    _assert_plain(doc.data)


@FUZZ
@given(st.text(max_size=300))
def test_fuzz_random_text(text: str) -> None:
    _check_only_located_errors(text)


_TOKENS = st.sampled_from(
    [
        "a", "b", "fem", "radii", ":", ": ", "- ", "-", "\n", "\n  ", "  ", "[", "]", "{", "}",
        ",", "&x ", "*x", "!!python/object/apply:os.system ", "!foo ", "? ", "'", '"', "#",
        "1e-3", "0x1F", ".inf", "~", "<<: ", "---\n", "...\n", "%YAML 1.1\n", "|\n", ">\n",
        "\t", "\\", "@", "`", "%", "\x00", "\ufeff", "é", "2020-01-01", "true", "on",
        "9" * 5000, "0x" + "f" * 40, "1e999", "-.nan", "0o17", "1_0",
    ]
)


@FUZZ
@given(st.lists(_TOKENS, max_size=60).map("".join))
def test_fuzz_yamlish_documents(text: str) -> None:
    _check_only_located_errors(text)


@settings(max_examples=150, deadline=None)
@given(
    st.recursive(
        st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False)
        | st.text(max_size=8),
        lambda children: st.lists(children, max_size=4)
        | st.dictionaries(st.text(min_size=1, max_size=6), children, max_size=4),
        max_leaves=20,
    )
)
def test_fuzz_structured_documents_through_validation(value: object) -> None:
    import json

    text = "radii: " + json.dumps(value) + "\nfem: " + json.dumps(value) + "\n"
    try:
        doc = load_yaml_text(text, "fuzz.yaml")
    except StudyFileError as exc:
        assert LOC.match(str(exc)), str(exc)
        return
    from cddopt.study.loader import validate_model

    try:
        validate_model(doc, Study)
    except StudyFileError as exc:
        for line in str(exc).splitlines():
            assert line.startswith("fuzz.yaml"), line
            if not line.endswith("problems in the study file:"):
                assert LOC.match(line), line


def test_fifo_and_device_rejected(tmp_path: Path) -> None:
    import os

    fifo = tmp_path / "study.yaml"
    os.mkfifo(fifo)  # opening it for reading would block forever
    with pytest.raises(StudyFileError, match="not a regular file"):
        load_yaml(fifo)
    with pytest.raises(StudyFileError, match="not a regular file"):
        load_yaml("/dev/zero")


def test_post_validation_error_is_located(tmp_path: Path) -> None:
    from cddopt.study.loader import validate_model

    p = write(tmp_path, GOOD)
    doc = load_yaml(p)
    study = validate_model(doc, Study)
    assert study.trajectories[0].duration == 4.0
    err = doc.error(("trajectories", 0, "duration"), "longer than the fitted range allows")
    assert isinstance(err, StudyFileError)
    assert str(err) == f"{p}:7:5: trajectories[0].duration: longer than the fitted range allows"


@pytest.mark.parametrize("module", ["loader", "cache", "runner"])
def test_docstring_examples_run(module: str) -> None:
    import doctest
    import importlib

    mod = importlib.import_module(f"cddopt.study.{module}")
    result = doctest.testmod(mod, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0
