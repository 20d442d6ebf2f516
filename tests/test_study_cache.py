"""Tests of the HDF5 stage cache (cddopt.study.cache)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from cddopt.errors import CddoptError
from cddopt.study.cache import SCHEMA_VERSION, CacheLookup, StageCache
from cddopt.study.errors import CacheConflict, CacheError
from cddopt.study.h5codec import H5_LOCKING, payload_digest, read_payload, write_payload
from cddopt.study.keys import canonical_json, stage_key

REPO = Path(__file__).resolve().parents[1]


def assert_same(a: Any, b: Any, where: str = "payload") -> None:
    """Exact equality including Python/numpy types, dtypes, shapes and key order."""
    assert type(a) is type(b), f"{where}: {type(a)} != {type(b)}"
    if isinstance(a, dict):
        assert list(a) == list(b), where
        for k in a:
            assert_same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, (np.ndarray, np.generic)):
        assert a.dtype == b.dtype and a.shape == b.shape, where
        assert a.tobytes() == b.tobytes(), where  # bitwise, NaN-safe
    elif isinstance(a, float):
        assert a.hex() == b.hex() or (a != a and b != b), where
    else:
        assert a == b, where


def rich_payload() -> dict[str, Any]:
    return {
        "M": np.arange(12.0).reshape(3, 4),
        "fortran": np.asfortranarray(np.arange(6.0).reshape(2, 3)),
        "empty": np.zeros((0, 3), dtype=np.int32),
        "zero_d": np.array(2.5),
        "c": np.array([1 + 2j, -3j]),
        "f32": np.array([1.5, np.nan], dtype=np.float32),
        "bools": np.array([True, False]),
        "u8": np.array([0, 255], dtype=np.uint8),
        "unicode_arr": np.array([["ab", "é"], ["", "λx"]]),
        "bytes_arr": np.array([b"ab", b"c"]),
        "np_float": np.float64(0.1),
        "np_int": np.int16(-3),
        "np_bool": np.bool_(True),
        "py_float": 0.1,
        "neg_zero": -0.0,
        "inf": float("inf"),
        "py_int": 7,
        "big_int": 2**80,
        "flag": False,
        "none": None,
        "text": "Grüße, ωn = 2π·f",
        "text_nul": "a\x00b",
        "raw": b"\x00\xff",
        "names": ["rigid", "mode 1", "ünï"],
        "floats": [1.0, 2.5, -0.0],
        "ints": [1, -2, 3],
        "flags": [True, False],
        "mixed": [1, "a", None, [2.0, np.arange(2)], {"k": 1}],
        "tuple": (1, "x"),
        "empty_list": [],
        "empty_dict": {},
        "nested": {"z": {"y": np.eye(2)}, "a": 1},
    }


# ---------------------------------------------------------------- keys
def test_stage_key_is_canonical() -> None:
    a = stage_key("fem", 1, {"radius": 0.012, "n": 12, "grid": np.array([0.3, 0.5])})
    b = stage_key("fem", 1, {"grid": [0.3, 0.5], "n": 12, "radius": 0.012} | {})
    assert len(a) == 64 and int(a, 16) >= 0
    assert a != b  # an array is not a list (dtype and shape are part of the key)
    assert a == stage_key("fem", 1, {"n": 12, "grid": np.array([0.3, 0.5]), "radius": 0.012})
    assert a != stage_key("fem", 2, {"radius": 0.012, "n": 12, "grid": np.array([0.3, 0.5])})
    assert a != stage_key("cb", 1, {"radius": 0.012, "n": 12, "grid": np.array([0.3, 0.5])})


@pytest.mark.parametrize(
    ("x", "y"),
    [(1, 1.0), (0.0, -0.0), (True, 1), (0.1, 0.1 + 1e-17 * 2**3), ("1", 1), (None, 0)],
    ids=["int-float", "zero-sign", "bool-int", "last-ulp", "str-int", "none-zero"],
)
def test_stage_key_distinguishes(x: Any, y: Any) -> None:
    if isinstance(x, float) and isinstance(y, float) and x == y and repr(x) == repr(y):
        pytest.skip("same float")
    assert stage_key("s", 1, {"v": x}) != stage_key("s", 1, {"v": y})


def test_stage_key_numpy_scalars_equal_python_scalars() -> None:
    assert stage_key("s", 1, {"v": np.float64(0.1)}) == stage_key("s", 1, {"v": 0.1})
    assert stage_key("s", 1, {"v": (1, 2)}) == stage_key("s", 1, {"v": [1, 2]})


def test_stage_key_is_stable_across_versions() -> None:
    # Golden value: if this changes, every user's cache is invalidated.
    key = stage_key("fem", 1, {"radius": 0.012, "lengths": [0.33, 0.53], "n_elements": 12})
    text = canonical_json({"stage": "fem", "version": 1,
                           "inputs": {"radius": 0.012, "lengths": [0.33, 0.53],
                                      "n_elements": 12}})
    assert text == ('{"inputs":{"lengths":[0.33,0.53],"n_elements":12,"radius":0.012},'
                    '"stage":"fem","version":1}')
    import hashlib

    assert key == hashlib.sha256(text.encode()).hexdigest()


def test_stage_key_dataclass_and_rejects_unknown_types() -> None:
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class Beam:
        radius: float
        length: float

    assert stage_key("s", 1, {"b": Beam(0.01, 0.5)}) != stage_key("s", 1, {"b": Beam(0.01, 0.6)})
    with pytest.raises(TypeError, match=r"inputs\.x"):
        stage_key("s", 1, {"x": object()})
    with pytest.raises(TypeError, match="keys must be str"):
        stage_key("s", 1, {"x": {1: 2}})


@pytest.mark.parametrize("stage", ["", "../x", "a/b", "quarantine", ".hidden", "x" * 65])
def test_bad_stage_names_rejected(tmp_path: Path, stage: str) -> None:
    with pytest.raises(ValueError):
        StageCache(tmp_path).entry_path(stage, "0" * 64)


@pytest.mark.parametrize("key", ["", "../" + "0" * 61, "A" * 64, "0" * 63])
def test_bad_keys_rejected(tmp_path: Path, key: str) -> None:
    with pytest.raises(ValueError):
        StageCache(tmp_path).get("fem", key)


# ---------------------------------------------------------------- payload round trip
def test_payload_round_trip_exact(tmp_path: Path) -> None:
    payload = rich_payload()
    with h5py.File(tmp_path / "p.h5", "w") as f:
        write_payload(f.create_group("p", track_order=True), payload)
    with h5py.File(tmp_path / "p.h5", "r") as f:
        back = read_payload(f["p"])
    assert_same(payload | {"fortran": np.ascontiguousarray(payload["fortran"])}, back)
    assert payload_digest(back) == payload_digest(payload)


def test_payload_rejects_unstorable(tmp_path: Path) -> None:
    cache = StageCache(tmp_path)
    key = stage_key("s", 1, {})
    for bad in ({"x": object()}, {"x": np.array([None], dtype=object)}, {"a/b": 1}, {"": 1},
                {"x": np.array(["a\x00b"])}, {"x": {1: 2}}):
        with pytest.raises((TypeError, ValueError)):
            cache.put("s", key, bad, version=1)
    assert not cache.contains("s", key)
    assert list(tmp_path.rglob("*.tmp")) == []


_scalars = (
    st.none()
    | st.booleans()
    | st.integers()
    | st.floats(allow_nan=True)
    | st.text(max_size=10)
    | st.binary(max_size=10)
)
_arrays = hnp.arrays(
    dtype=st.sampled_from(["<f8", "<f4", "<i8", "<u2", "|b1", "<c16", "|S3", "<U3"]).map(np.dtype),
    shape=hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=3),
    elements=None,
).filter(
    lambda a: a.dtype.kind != "U" or all("\x00" not in s for s in a.ravel().tolist())
)
_names = st.text(min_size=1, max_size=6).filter(lambda s: "/" not in s and s != "." and
                                                "\x00" not in s)
_values = st.recursive(
    _scalars | _arrays,
    lambda ch: st.lists(ch, max_size=4) | st.dictionaries(_names, ch, max_size=4),
    max_leaves=12,
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture])
@given(st.dictionaries(_names, _values, max_size=5))
def test_payload_round_trip_fuzz(tmp_path: Path, payload: dict[str, Any]) -> None:
    try:
        payload_digest(payload)
    except (TypeError, ValueError):
        return  # unstorable by design (e.g. surrogates in unicode arrays)
    path = tmp_path / "fuzz.h5"
    with h5py.File(path, "w") as f:
        write_payload(f.create_group("p", track_order=True), payload)
    with h5py.File(path, "r") as f:
        back = read_payload(f["p"])
    assert_same(payload, back)
    path.unlink()


# ---------------------------------------------------------------- hits and misses
def test_get_or_compute_counts_and_skips_compute(tmp_path: Path) -> None:
    cache = StageCache(tmp_path / "cache")
    calls: list[int] = []

    def compute() -> dict[str, Any]:
        calls.append(1)
        return {"freq": np.array([1.0, 2.0]), "label": "x"}

    p1, hit1 = cache.get_or_compute("fem", 1, {"r": 0.01}, compute)
    p2, hit2 = cache.get_or_compute("fem", 1, {"r": 0.01}, compute)
    p3, hit3 = cache.get_or_compute("fem", 1, {"r": 0.02}, compute)
    assert (hit1, hit2, hit3) == (False, True, False)
    assert len(calls) == 2
    assert_same(p1, p2)
    s = cache.stats["fem"]
    assert (s.hits, s.misses, s.writes, s.quarantined) == (1, 2, 2, 0)
    # a second process-level object sees the entries (nothing in memory)
    again = StageCache(tmp_path / "cache")
    assert again.get_or_compute("fem", 1, {"r": 0.02}, compute)[1] is True
    assert len(calls) == 2
    info = again.info()["fem"]
    assert info.entries == 2 and info.bytes > 0 and info.temp_files == 0
    assert (tmp_path / "cache" / "CACHEDIR.TAG").is_file()


def test_layout_attributes_and_libver(tmp_path: Path) -> None:
    cache = StageCache(tmp_path)
    key = stage_key("cb", 3, {"a": 1})
    path = cache.put("cb", key, {"x": 1.0}, version=3, meta={"note": "hi"})
    assert path == tmp_path / "cb" / key[:2] / f"{key}.h5"
    with h5py.File(path, "r") as f:
        assert int(f.attrs["schema_version"]) == SCHEMA_VERSION
        assert f.attrs["stage"] == "cb" and int(f.attrs["stage_version"]) == 3
        assert f.attrs["key"] == key
        assert f.attrs["payload_sha256"] == payload_digest({"x": 1.0})
        assert json.loads(f.attrs["meta"]) == {"note": "hi"}
        assert f.attrs["created_utc"].endswith("+00:00")
    superblock_version = path.read_bytes()[8]
    assert superblock_version <= 3  # readable by HDF5 1.10 (libver upper bound v110)
    assert isinstance(H5_LOCKING, bool)


def test_one_key_never_holds_two_payloads(tmp_path: Path) -> None:
    """Issue 15: a shared cache held different payloads under one key (the last
    os.replace won).  Now the first writer wins; the same payload again is fine, a
    different one is a CacheConflict, and get_or_compute then uses the stored one."""
    cache = StageCache(tmp_path)
    key = stage_key("s", 1, {})
    cache.put("s", key, {"v": 1}, version=1)
    cache.put("s", key, {"v": 1}, version=1)  # a second writer of the same result
    with pytest.raises(CacheConflict, match="different result for this key"):
        cache.put("s", key, {"v": 2}, version=1)
    assert cache.get("s", key) == {"v": 1}
    assert list(tmp_path.rglob("*.tmp")) == []
    # a process that computed another payload while the entry was published meanwhile
    # (simulated: lookup misses once) ends up with the stored payload, and says so
    other = StageCache(tmp_path)
    real_lookup = other.lookup
    calls = []

    def miss_once(*a, **k):
        calls.append(1)
        return CacheLookup("miss") if len(calls) == 1 else real_lookup(*a, **k)

    other.lookup = miss_once  # type: ignore[method-assign]
    errors: list[Exception] = []
    payload, hit = other.get_or_compute("s", 1, {}, lambda: {"v": 2},
                                        on_store_error=errors.append)
    assert payload == {"v": 1} and hit is False
    assert len(errors) == 1 and isinstance(errors[0], CacheConflict)


# ---------------------------------------------------------------- corruption
def _stored(tmp_path: Path) -> tuple[StageCache, str, Path]:
    cache = StageCache(tmp_path / "cache")
    key = stage_key("fem", 1, {"r": 0.01})
    path = cache.put("fem", key, {"M": np.arange(2000.0), "name": "beam"}, version=1)
    return cache, key, path


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _flip_data_bit(path: Path) -> None:
    with h5py.File(path, "r") as f:
        offset = f["payload/M"].id.get_offset()
    data = bytearray(path.read_bytes())
    data[offset + 777] ^= 0x04
    path.write_bytes(bytes(data))


def _flip_header_bit(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[1] ^= 0x01  # HDF5 signature
    path.write_bytes(bytes(data))


def _wrong_schema(path: Path) -> None:
    with h5py.File(path, "r+") as f:
        f.attrs["schema_version"] = SCHEMA_VERSION + 1


def _empty(path: Path) -> None:
    path.write_bytes(b"")


def _garbage(path: Path) -> None:
    path.write_bytes(os.urandom(4096))


def _wrong_checksum(path: Path) -> None:
    with h5py.File(path, "r+") as f:
        f.attrs["payload_sha256"] = "0" * 64


def _payload_edited(path: Path) -> None:
    with h5py.File(path, "r+") as f:
        f["payload/M"][3] = -1.0


CORRUPTIONS = {
    "truncated": (_truncate, "unreadable"),
    "bit-flip-data": (_flip_data_bit, "checksum mismatch"),
    "bit-flip-header": (_flip_header_bit, "unreadable"),
    "wrong-schema-version": (_wrong_schema, "schema version"),
    "empty-file": (_empty, "unreadable"),
    "garbage": (_garbage, "unreadable"),
    "wrong-checksum": (_wrong_checksum, "checksum mismatch"),
    "payload-edited": (_payload_edited, "checksum mismatch"),
}


@pytest.mark.parametrize("name", list(CORRUPTIONS), ids=list(CORRUPTIONS))
def test_corrupt_entry_quarantined_and_recomputed(tmp_path: Path, name: str) -> None:
    corrupt, reason = CORRUPTIONS[name]
    cache, key, path = _stored(tmp_path)
    corrupt(path)
    found = cache.lookup("fem", key, version=1)
    assert found.status == "corrupt" and reason in (found.reason or "")
    assert not path.exists()
    qdir = tmp_path / "cache" / "quarantine" / "fem"
    moved = list(qdir.glob(f"{key}.*.h5"))
    assert len(moved) == 1
    assert reason in next(qdir.glob("*.reason.txt")).read_text()
    rec = cache.quarantined[-1]
    assert (rec.stage, rec.key, rec.moved_to) == ("fem", key, moved[0])
    assert cache.stats["fem"].quarantined == 1
    # recomputed by get_or_compute on the next call
    calls: list[int] = []

    def compute() -> dict[str, Any]:
        calls.append(1)
        return {"M": np.arange(2000.0), "name": "beam"}

    _, hit = cache.get_or_compute("fem", 1, {"r": 0.01}, compute)
    assert hit is False and calls == [1]
    assert cache.get_or_compute("fem", 1, {"r": 0.01}, compute)[1] is True
    assert cache.info()["fem"].quarantined == 1


def test_get_or_compute_recomputes_corrupt_entry_in_one_call(tmp_path: Path) -> None:
    cache, key, path = _stored(tmp_path)
    _flip_data_bit(path)
    payload, hit = cache.get_or_compute("fem", 1, {"r": 0.01},
                                        lambda: {"M": np.arange(2000.0), "name": "beam"})
    assert hit is False
    assert [r.reason for r in cache.quarantined] == ["checksum mismatch"]
    assert_same(cache.get("fem", key), payload)


def test_wrong_stage_version_is_corrupt(tmp_path: Path) -> None:
    cache, key, _ = _stored(tmp_path)
    found = cache.lookup("fem", key, version=2)
    assert found.status == "corrupt" and "stage version 1, expected 2" in (found.reason or "")


def test_random_bit_flips_never_return_wrong_data(tmp_path: Path) -> None:
    cache, key, path = _stored(tmp_path)
    good = path.read_bytes()
    expected = {"M": np.arange(2000.0), "name": "beam"}
    rng = np.random.default_rng(1234)
    statuses = []
    for _ in range(60):
        data = bytearray(good)
        pos = int(rng.integers(len(data)))
        data[pos] ^= 1 << int(rng.integers(8))
        path.write_bytes(bytes(data))
        found = cache.lookup("fem", key)
        statuses.append(found.status)
        if found.hit:  # a flip in unused bytes: harmless, data still exact
            assert_same(found.payload, expected)
    assert "corrupt" in statuses


# ---------------------------------------------------------------- killed and concurrent writers
def _run_py(code: str, **kw: Any) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(code)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, **kw,
    )


def test_sigkill_mid_put_leaves_no_readable_partial_entry(tmp_path: Path) -> None:
    root = tmp_path / "cache"
    proc = _run_py(f"""
        import os, sys, time, numpy as np
        from cddopt.study.cache import StageCache
        from cddopt.study.keys import stage_key
        cache = StageCache({str(root)!r})
        def stalled_link(src, dst, **kw):
            print("WRITTEN", flush=True)   # temp file complete, not yet published
            time.sleep(60)
        os.link = stalled_link
        cache.put("fem", stage_key("fem", 1, {{"r": 1}}), {{"M": np.ones(10**6)}}, version=1)
    """)
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "WRITTEN"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    cache = StageCache(root)
    key = stage_key("fem", 1, {"r": 1})
    assert list(root.rglob("*.tmp")), "the killed writer should have left its temp file"
    assert not cache.contains("fem", key)
    assert cache.lookup("fem", key).status == "miss"  # a clean miss, not a corrupt read
    assert cache.info()["fem"].temp_files == 1
    # the rerun recomputes the entry and removes the dead writer's temp file
    _, hit = cache.get_or_compute("fem", 1, {"r": 1}, lambda: {"M": np.ones(10**6)})
    assert hit is False and cache.stats["fem"].quarantined == 0
    assert list(root.rglob("*.tmp")) == []
    assert cache.get_or_compute("fem", 1, {"r": 1}, lambda: {})[1] is True


def test_sigkill_at_random_moments_never_publishes_partial_entries(tmp_path: Path) -> None:
    root = tmp_path / "cache"
    rng = np.random.default_rng(7)
    for trial in range(4):
        proc = _run_py(f"""
            import numpy as np
            from cddopt.study.cache import StageCache
            from cddopt.study.keys import stage_key
            cache = StageCache({str(root)!r}, durable=False)
            print("GO", flush=True)
            for i in range(1000):
                cache.put("sim", stage_key("sim", 1, {{"i": i, "t": {trial}}}),
                          {{"y": np.full(200_000, float(i)), "i": i}}, version=1)
        """)
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "GO"
        time.sleep(float(rng.uniform(0.05, 0.4)))
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    cache = StageCache(root)
    n = 0
    for path in root.glob("sim/*/*.h5"):
        key = path.stem
        found = cache.lookup("sim", key, version=1)
        assert found.status == "hit", found.reason
        assert found.payload is not None
        assert np.all(found.payload["y"] == float(found.payload["i"]))
        n += 1
    assert n > 0
    assert cache.stats.get("sim") is None or cache.stats["sim"].quarantined == 0
    cache.sweep_temp()
    assert list(root.rglob("*.tmp")) == []


def test_two_processes_share_one_cache(tmp_path: Path) -> None:
    root = tmp_path / "cache"
    code = f"""
        import sys, numpy as np
        from cddopt.study.cache import StageCache
        cache = StageCache({str(root)!r})
        me = int(sys.argv[1]); hits = 0; conflicts = []; seen = {{}}
        for rep in range(3):
            for i in range(12):
                # "who" differs between the processes: one key, two payloads; every
                # process must end up with the stored one
                p, hit = cache.get_or_compute(
                    "tuning", 1, {{"i": i}},
                    lambda: {{"gains": np.full(50_000, float(i)), "who": me}},
                    on_store_error=conflicts.append)
                assert np.all(p["gains"] == float(i)), (i, p)
                hits += hit
                if rep == 2:
                    seen[i] = p["who"]
            for i in range(6):   # private keys too
                cache.get_or_compute("fit", 1, {{"i": i, "me": me}},
                                     lambda: {{"x": np.arange(1000.0) * i}})
        print("OK", hits, cache.stats["tuning"].quarantined,
              ",".join(str(seen[i]) for i in range(12)))
    """
    env = dict(os.environ, PYTHONPATH=str(REPO))
    procs = [
        subprocess.Popen([sys.executable, "-c", textwrap.dedent(code), str(k)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        for k in (1, 2)
    ]
    outs = [p.communicate(timeout=120) for p in procs]
    for p, (out, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err
        assert out.startswith("OK") and out.split()[2] == "0", out
        assert "BlockingIOError" not in err
    assert outs[0][0].split()[3] == outs[1][0].split()[3]  # one answer per key, everywhere
    stored = [StageCache(root).get("tuning", stage_key("tuning", 1, {"i": i}))["who"]
              for i in range(12)]
    assert ",".join(map(str, stored)) == outs[0][0].split()[3]
    info = StageCache(root).info()
    assert info["tuning"].entries == 12 and info["fit"].entries == 12
    assert info["tuning"].temp_files == 0 and info["fit"].temp_files == 0


# ---------------------------------------------------------------- read-only / full directories
def test_cache_error_type() -> None:
    assert issubclass(CacheError, CddoptError) and issubclass(CacheError, OSError)


def _unprivileged_python(code: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    """Run code without the right to override file permissions.

    root ignores ``chmod``: then the child runs under ``setpriv`` with the
    DAC-override capabilities dropped, so a 0o555 folder is really read-only.
    """
    import shutil

    env = dict(os.environ, PYTHONPATH=str(REPO))
    cmd = [sys.executable, "-c", textwrap.dedent(code)]
    if os.geteuid() == 0:
        setpriv = shutil.which("setpriv")
        if setpriv is None:
            pytest.skip("running as root without setpriv: cannot make a directory read-only")
        cmd = [setpriv, "--inh-caps=-all", "--ambient-caps=-all",
               "--bounding-set=-dac_override,-dac_read_search,-fowner", "--", *cmd]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=cwd, timeout=60)


def test_read_only_cache_gives_cache_error_and_keeps_entries(tmp_path: Path) -> None:
    base = tmp_path
    try:
        root = base / "cache"
        cache = StageCache(root)
        key = stage_key("fem", 1, {"r": 1})
        cache.put("fem", key, {"M": np.arange(5.0)}, version=1)
        for d in [root, *[p for p in root.rglob("*") if p.is_dir()]]:
            d.chmod(0o555)
        for f in root.rglob("*.h5"):
            f.chmod(0o444)
        res = _unprivileged_python(f"""
            import numpy as np
            from cddopt.study.cache import StageCache
            from cddopt.study.keys import stage_key
            from cddopt.study.errors import CacheError
            cache = StageCache({str(root)!r})
            p, hit = cache.get_or_compute("fem", 1, {{"r": 1}}, lambda: 1 / 0)
            assert hit and list(p["M"]) == [0, 1, 2, 3, 4]
            for stage, inputs in (("fem", {{"r": 2}}), ("cb", {{"r": 1}})):
                try:
                    cache.get_or_compute(stage, 1, inputs, lambda: {{"M": np.ones(3)}})
                except CacheError as exc:
                    print("CacheError:", exc)
                else:
                    raise SystemExit("no CacheError")
        """, base)
        assert res.returncode == 0, res.stderr + res.stdout
        assert res.stdout.count("CacheError:") == 2
        assert "not writable" in res.stdout
        assert cache.get("fem", key) is not None  # nothing lost
        assert list(root.rglob("*.tmp")) == []
    finally:
        for d in [base, *[p for p in base.rglob("*") if p.is_dir()]]:
            d.chmod(0o755)


def test_full_disk_gives_cache_error_and_keeps_entries(tmp_path: Path) -> None:
    root = tmp_path / "cache"
    cache = StageCache(root)
    key = stage_key("fem", 1, {"r": 1})
    cache.put("fem", key, {"M": np.arange(5.0)}, version=1)
    proc = _run_py(f"""
        import resource, signal, numpy as np
        from cddopt.study.cache import StageCache
        from cddopt.study.errors import CacheError
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)     # a full disk: writes fail
        resource.setrlimit(resource.RLIMIT_FSIZE, (64_000, 64_000))
        cache = StageCache({str(root)!r})
        try:
            cache.get_or_compute("fem", 1, {{"r": 2}}, lambda: {{"M": np.ones(100_000)}})
        except CacheError as exc:
            print("CacheError:", exc)
    """)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert out.startswith("CacheError:") and "full" in out, out
    assert_same(cache.get("fem", key), {"M": np.arange(5.0)})
    assert list(root.rglob("*.tmp")) == []
    assert cache.info()["fem"].entries == 1


# ---------------------------------------------------------------- housekeeping
def test_clear_and_info(tmp_path: Path) -> None:
    cache = StageCache(tmp_path / "cache")
    for stage in ("fem", "cb"):
        for i in range(3):
            cache.put(stage, stage_key(stage, 1, {"i": i}), {"i": i}, version=1)
    _truncate(cache.entry_path("cb", stage_key("cb", 1, {"i": 0})))
    assert cache.get("cb", stage_key("cb", 1, {"i": 0})) is None
    (tmp_path / "cache" / "unrelated.txt").write_text("keep me")
    info = cache.info()
    assert info["fem"].entries == 3 and info["cb"].entries == 2 and info["cb"].quarantined == 1
    assert cache.clear("cb") == 2
    assert "cb" not in cache.info() and cache.info()["fem"].entries == 3
    assert cache.clear() == 3
    assert cache.info() == {}
    assert (tmp_path / "cache" / "unrelated.txt").read_text() == "keep me"


def test_sweep_keeps_live_writers_temp(tmp_path: Path) -> None:
    cache = StageCache(tmp_path)
    key = stage_key("fem", 1, {})
    folder = tmp_path / "fem" / key[:2]
    folder.mkdir(parents=True)
    import socket

    host = socket.gethostname()
    live = folder / f".{key}.h5~{host}~{os.getpid()}~abc123.tmp"
    dead = folder / f".{key}.h5~{host}~999999999~abc124.tmp"
    live.write_bytes(b"x")
    dead.write_bytes(b"x")
    assert cache.sweep_temp() == 1
    assert live.exists() and not dead.exists()
    old = time.time() - 7200
    os.utime(live, (old, old))
    assert cache.sweep_temp(max_age=3600) == 1


def _temp(folder: Path, target: str, pid: int, token: str) -> Path:
    """A temporary file of ``target`` as fsio names it, written by ``pid`` on this host."""
    from cddopt.study import fsio

    p = folder / f".{target}~{fsio.HOST}~{pid}~{token}.tmp"
    p.write_bytes(b"x")
    return p


def test_clear_removes_dead_writers_temps_and_keeps_live_ones(tmp_path: Path) -> None:
    cache = StageCache(tmp_path)
    key = stage_key("fem", 1, {})
    cache.put("fem", key, {"x": 1}, version=1)
    folder = cache.entry_path("fem", key).parent
    live = _temp(folder, f"{key}.h5", os.getpid(), "aa01")
    dead = _temp(folder, f"{key}.h5", 999999999, "aa02")
    assert cache.clear("fem") == 1  # entries counted, temp files not
    assert live.exists() and not dead.exists() and not cache.contains("fem", key)


def test_remove_dead_temps_covers_entry_and_quarantine_folders(tmp_path: Path) -> None:
    """What an interrupted run's workers leave: temps in <stage>/<xx>/ and quarantine/."""
    cache = StageCache(tmp_path)
    key = stage_key("fit", 1, {})
    entries = tmp_path / "fit" / key[:2]
    quarantine = tmp_path / "quarantine" / "fit"
    entries.mkdir(parents=True)
    quarantine.mkdir(parents=True)
    dead = [_temp(entries, f"{key}.h5", 999999999, "bb01"),
            _temp(quarantine, f"{key}.x.reason.txt", 999999999, "bb02")]
    live = _temp(entries, f"{key}.h5", os.getpid(), "bb03")
    assert cache.remove_dead_temps() == 2
    assert not any(p.exists() for p in dead) and live.exists()


def test_the_one_cleaner_ages_live_temps_and_reports_errors(tmp_path: Path) -> None:
    from cddopt.study import fsio

    live = _temp(tmp_path, "t.csv", os.getpid(), "cc01")
    other = _temp(tmp_path, "u.csv", 999999999, "cc02")
    stuck = tmp_path / f".v.csv~{fsio.HOST}~999999999~cc03.tmp"
    stuck.mkdir()  # cannot be unlinked: reported, not raised, not counted
    errors: list[Path] = []
    assert fsio.remove_dead_temps(tmp_path, "t.csv") == 0  # live, young: kept
    old = time.time() - 7200
    os.utime(live, (old, old))
    assert fsio.remove_dead_temps(tmp_path, "t.csv", max_age=3600) == 1
    assert fsio.remove_dead_temps(tmp_path, on_error=lambda p, e: errors.append(p)) == 1
    assert not live.exists() and not other.exists() and errors == [stuck]
    assert fsio.remove_dead_temps(tmp_path) == 0  # best effort: ignored without on_error


def test_write_probe_uses_the_temp_scheme_and_leaves_nothing(tmp_path: Path,
                                                              monkeypatch) -> None:
    from cddopt.study import fsio

    folder = tmp_path / "new" / "run"
    fsio.probe_writable(folder)
    assert folder.is_dir() and list(folder.iterdir()) == []
    assert fsio.is_temp_file(fsio.temp_path(folder / "cddopt-probe").name)

    def full(fd, data):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(fsio.os, "write", full)
    with pytest.raises(OSError, match="No space left"):
        fsio.probe_writable(folder)
    assert list(folder.iterdir()) == []  # the probe is removed after a failure
