"""results.h5 and cache entries read as untrusted input (issue 23): every hostile case
with its exit code, nothing read from outside the run folder, no hang, bounded memory;
and a property test writing random HDF5 structures into both."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import _untrusted_cases as cases
import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from cddopt.cli import app
from cddopt.study.cache import StageCache
from cddopt.study.h5codec import UntrustedFile, open_untrusted, read_regular_file

H5_CASES = [c for c in cases.CASES if c.name.startswith(("report:", "show:", "load_run",
                                                         "run: a FIFO", "run --out"))]


def _invoke(args: list[str]):
    return CliRunner().invoke(app, args)


@pytest.mark.parametrize("case", H5_CASES, ids=[c.name for c in H5_CASES])
def test_tampered_results_and_cache_entries(case, tmp_path, monkeypatch):
    """Each case of the issue: the exit code, one line naming the dataset, no secret, no
    hang (a process of its own when it could hang), RSS bounded (300 MB)."""
    base = cases.tiny_copy(tmp_path / "t")
    if case.subprocess:
        out, problems = cases.run_case(case, base)
        assert out.code is not None, f"hung: {case.name}"
        assert out.rss_mb < 300, out.rss_mb
        code, text = out.code, out.stdout + out.stderr
    else:
        monkeypatch.chdir(base)
        res = _invoke(case.setup(base))
        code, text = res.exit_code, res.output
        problems = cases._no_secret(base, cases.Outcome(code, 0, 0, text, ""))
    assert code == case.expected, text
    assert not problems, problems
    assert "Traceback" not in text or case.name.startswith("load_run")
    if code == 3 and case.name.startswith(("report", "show")):
        errors = [line for line in text.splitlines() if line.startswith("error:")]
        assert len(errors) == 1, text
        assert "response/x_g" in errors[0] or "response/x_m" in errors[0], errors[0]


def test_load_run_refuses_external_storage(tmp_path):
    import cddopt
    from cddopt.study.results import ResultsFileError

    base = cases.tiny_copy(tmp_path / "t")
    o = cases.outside_files(base)
    name = cases.external_storage(base / "run" / "results.h5", o["secret"])
    with pytest.raises(ResultsFileError, match=f"dataset {name} keeps its data in the "
                       f"external file '{o['secret']}'"):
        cddopt.load_run(base / "run")


def test_a_fifo_device_folder_or_symlink_is_refused_at_once(tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    (tmp_path / "dir").mkdir()
    (tmp_path / "link").symlink_to(tmp_path / "dir")
    signal.alarm(5)  # a blocking open would hang here: fail instead
    try:
        for path, what in ((fifo, "a FIFO"), ("/dev/zero", "a device"),
                           (tmp_path / "dir", "a folder"), (tmp_path / "link",
                                                            "a symbolic link")):
            with pytest.raises(UntrustedFile, match=what):
                read_regular_file(path)
    finally:
        signal.alarm(0)


def test_a_tampered_cache_entry_is_quarantined_and_recomputed(tmp_path):
    """A FIFO, an external-storage entry and a gzip bomb at entry paths: each a miss,
    moved to quarantine with the reason, recomputed; the outside file never read."""
    cache = StageCache(tmp_path / "c")
    o = cases.outside_files(tmp_path)
    for i, (kind, expect) in enumerate((("fifo", "FIFO"), ("external", "external file"),
                                        ("bomb", "declares"))):
        inputs = {"i": i}
        p1, hit = cache.get_or_compute("fe", 1, inputs, lambda: {"x": np.arange(100.0)})
        path = cache.entry_path("fe", _key(inputs))
        path.unlink()
        if kind == "fifo":
            os.mkfifo(path)
        else:
            with h5py.File(path, "w") as f:
                if kind == "external":
                    f.create_dataset("payload/x", shape=(100,), dtype="f8",
                                     external=[(str(o["secret"]), 0, 800)])
                else:
                    f.create_dataset("payload/x", shape=(10**9,), dtype="f8", chunks=(2**20,),
                                     compression="gzip")
        signal.alarm(5)
        try:
            p2, hit2 = cache.get_or_compute("fe", 1, inputs, lambda: {"x": np.arange(100.0)})
        finally:
            signal.alarm(0)
        assert not hit2
        np.testing.assert_array_equal(p2["x"], np.arange(100.0))
        assert expect in cache.quarantined[-1].reason, cache.quarantined[-1].reason
        assert cache.quarantined[-1].moved_to.parent == tmp_path / "c" / "quarantine" / "fe"


def _key(inputs):
    from cddopt.study.keys import stage_key

    return stage_key("fe", 1, inputs)


def test_a_symlinked_stage_folder_is_not_written_through(tmp_path):
    from cddopt.study.errors import CacheError

    outside = tmp_path / "outside"
    outside.mkdir()
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "fe").symlink_to(outside)
    cache = StageCache(tmp_path / "c")
    assert cache.lookup("fe", "0" * 64).status == "miss"
    with pytest.raises(CacheError, match="symbolic link"):
        cache.put("fe", "0" * 64, {"x": 1.0}, version=1)
    assert list(outside.iterdir()) == []


def test_valid_files_read_as_before(tmp_path):
    """The structure check passes every file cddopt writes: a results file of the tiny
    run and its cache entries."""
    base = cases.tiny_copy(tmp_path / "t")
    with open_untrusted(base / "run" / "results.h5") as f:
        assert f.attrs["format"] == "cddopt-results"
    for p in (base / "cache").rglob("*.h5"):
        with open_untrusted(p) as f:
            assert "payload" in f


# --------------------------------------------------------------------------- property test
_NAMES = st.sampled_from(["a", "b", "x_g", "t", "meta", "designs", "response", "payload"])
_DTYPES = st.sampled_from(["f8", "i4", "u1", "S3", "c16", "bool", "str", "compound"])


@st.composite
def _objects(draw, depth=0):
    """A random HDF5 object: a group of children, a dataset (any dtype, shape, declared
    size, compression, external storage), or a link (soft, external, virtual)."""
    kind = draw(st.sampled_from(["group", "data", "data", "big", "external", "soft",
                                 "extlink", "virtual"] if depth < 3 else
                                ["data", "big", "soft"]))
    if kind == "group":
        return ("group", draw(st.dictionaries(_NAMES, _objects(depth + 1), max_size=3)))
    if kind == "data":
        return ("data", draw(_DTYPES), draw(st.lists(st.integers(0, 5), max_size=2)))
    return (kind,)


def _write(group: h5py.Group, name: str, obj, outside: dict[str, Path]) -> None:
    kind = obj[0]
    if kind == "group":
        g = group.create_group(name)
        for k, v in obj[1].items():
            _write(g, k, v, outside)
    elif kind == "data":
        dtype, shape = obj[1], tuple(obj[2])
        if dtype == "str":
            group.create_dataset(name, data="text", dtype=h5py.string_dtype())
        elif dtype == "compound":
            group.create_dataset(name, shape=shape, dtype=[("a", "f8"), ("b", "i4")])
        else:
            group.create_dataset(name, data=np.zeros(shape, dtype=dtype))
    elif kind == "big":
        group.create_dataset(name, shape=(10**9,), dtype="f8", chunks=(2**20,),
                             compression="gzip")
    elif kind == "external":
        group.create_dataset(name, shape=(20,), dtype="f8",
                             external=[(str(outside["secret"]), 0, 160)])
    elif kind == "soft":
        group[name] = h5py.SoftLink("/nowhere")
    elif kind == "extlink":
        group[name] = h5py.ExternalLink(str(outside["h5"]), "/x")
    elif kind == "virtual":
        layout = h5py.VirtualLayout(shape=(20,), dtype="f8")
        layout[:] = h5py.VirtualSource(str(outside["h5"]), "x", shape=(160,))[:20]
        group.create_virtual_dataset(name, layout)


@pytest.fixture(scope="module")
def tiny_base(tmp_path_factory):
    return cases.tiny_copy(tmp_path_factory.mktemp("prop") / "t")


def _reaches_outside(tree) -> bool:
    """Whether a random tree holds an object whose data would come from outside the file."""
    return any(v[0] in ("external", "extlink", "virtual") or
               (v[0] == "group" and _reaches_outside(v[1])) for v in tree.values())


def _property_case(tree, into, tiny_base, base) -> None:
    """Random structures written as results.h5, into a design or its response, or as a
    cache entry: `report` exits 0 or 3 (never 4), 3 whenever the tree reaches outside the
    file, within 5 s (an alarm) and without the RSS growing by more than 200 MB, never
    showing the outside file; a cache entry is a hit or quarantined."""
    import shutil

    shutil.copytree(tiny_base / "run", base / "run")
    outside = cases.outside_files(base)
    results = base / "run" / "results.h5"
    rss0 = cases.rss_mb()
    signal.alarm(5)
    try:
        if into == "cache":
            _check_cache_entry(base, tree, outside)
            return
        if into == "results":
            results.unlink()
            with h5py.File(results, "w") as f:
                for k, v in tree.items():
                    _write(f, k, v, outside)
        else:
            with h5py.File(results, "r+") as f:
                g = f["designs"][cases.first_design(f)]
                g = g if into == "designs" else g["response"]
                for k, v in tree.items():
                    if k in g:
                        del g[k]
                    _write(g, k, v, outside)
        res = _invoke(["report", str(base / "run")])
    finally:
        signal.alarm(0)
    assert res.exit_code in (0, 3), res.output
    if _reaches_outside(tree):
        assert res.exit_code == 3, res.output
    assert cases.SECRET[:16].decode() not in res.output
    assert cases.rss_mb() - rss0 < 200


_TREES = st.dictionaries(_NAMES, _objects(), min_size=1, max_size=4)
_INTO = st.sampled_from(["results", "designs", "response", "cache"])
_SETTINGS = {"deadline": None, "suppress_health_check": [HealthCheck.too_slow,
                                                         HealthCheck.function_scoped_fixture]}


@settings(max_examples=25, **_SETTINGS)
@given(tree=_TREES, into=_INTO)
def test_random_hdf5_structures_are_read_or_refused(tree, into, tiny_base, tmp_path_factory):
    _property_case(tree, into, tiny_base, tmp_path_factory.mktemp("ex"))


@pytest.mark.slow
@settings(max_examples=150, **_SETTINGS)
@given(tree=_TREES, into=_INTO)
def test_random_hdf5_structures_many(tree, into, tiny_base, tmp_path_factory):
    _property_case(tree, into, tiny_base, tmp_path_factory.mktemp("ex"))


def _check_cache_entry(base: Path, tree, outside) -> None:
    cache = StageCache(base / "c")
    cache.put("fe", "a" * 64, {"x": 1.0}, version=1)
    path = cache.entry_path("fe", "a" * 64)
    path.unlink()
    with h5py.File(path, "w") as f:
        for k, v in tree.items():
            _write(f, k, v, outside)
    found = cache.lookup("fe", "a" * 64, 1)
    assert found.status in ("hit", "corrupt")
    if found.status == "corrupt":
        assert not path.exists()


def test_cache_clear_never_follows_a_planted_symlink(tmp_path):
    """A stage, entry or quarantine folder planted as a symlink: `cache clear` removes
    nothing outside the cache."""
    outside = tmp_path / "outside"
    (outside / "ab").mkdir(parents=True)
    victim = outside / "ab" / ("ab" + "0" * 62 + ".h5")
    victim.write_bytes(b"victim")
    (outside / "v.h5").write_bytes(b"victim")
    cache = StageCache(tmp_path / "c")
    cache.put("fe", "cd" + "0" * 62, {"x": 1.0}, version=1)
    (tmp_path / "c" / "cb").symlink_to(outside)
    (tmp_path / "c" / "fe" / "ab").symlink_to(outside / "ab")
    (tmp_path / "c" / "quarantine").mkdir()
    (tmp_path / "c" / "quarantine" / "fe").symlink_to(outside)
    assert cache.clear() == 1
    assert victim.read_bytes() == b"victim" and (outside / "v.h5").read_bytes() == b"victim"
