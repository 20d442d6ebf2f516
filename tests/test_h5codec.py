"""The HDF5 payload codec (cddopt.study.h5codec) through an in-memory file image."""

from __future__ import annotations

import io
from typing import Any

import h5py
import numpy as np
import pytest

from cddopt.study.h5codec import (
    KIND_ATTR,
    OversizedData,
    check_declared_sizes,
    h5_file_image,
    payload_digest,
    read_payload,
    write_payload,
)

# one value of every storage kind the codec has (the kind is what it stores in KIND_ATTR)
SAMPLES: dict[str, tuple[str, Any]] = {
    "none": ("none", None),
    "bool_array": ("ndarray", np.array([True, False, True])),
    "int_array": ("ndarray", np.arange(-3, 3, dtype=np.int32).reshape(2, 3)),
    "uint_array": ("ndarray", np.array([0, 65535], dtype=np.uint16)),
    "float_array": ("ndarray", np.array([[0.1, -0.0], [np.inf, np.nan]])),
    "float32_empty": ("ndarray", np.zeros((0, 4), dtype=np.float32)),
    "complex_0d": ("ndarray", np.array(1.5 - 2j)),
    "bytes_array": ("ndarray", np.array([b"ab", b"", b"xyz"])),
    "unicode_array": ("ndarray", np.array([["ω", ""], ["ab", "λx"]])),
    "np_float": ("npscalar", np.float64(0.1)),
    "np_int": ("npscalar", np.int16(-7)),
    "np_bool": ("npscalar", np.bool_(True)),
    "np_complex": ("npscalar", np.complex64(1 + 1j)),
    "np_str": ("str", np.str_("text")),
    "bool": ("bool", True),
    "int": ("int", -(2**63)),
    "bigint": ("bigint", 2**80),
    "float": ("float", -0.0),
    "str": ("str", "Grüße, ωn = 2π·f"),
    "str_with_nul": ("str_bytes", "a\x00b"),
    "bytes": ("bytes", b"\x00\xff"),
    "dict": ("dict", {"z": 1, "a": {"b": [2.0]}}),
    "tuple": ("tuple", (1, "x", None)),
    "list": ("list", [1, "a", None, np.arange(2)]),
    "list_str": ("list_str", ["rigid", "mode 1"]),
    "list_float": ("list_float", [1.0, 2.5, -0.0]),
    "list_int": ("list_int", [1, -2, 3]),
    "list_bool": ("list_bool", [True, False]),
    "empty_list": ("list", []),
}
ALL_KINDS = {"none", "ndarray", "npscalar", "bool", "int", "bigint", "float", "str",
             "str_bytes", "bytes", "dict", "tuple", "list", "list_str", "list_float",
             "list_int", "list_bool"}


def _compare(a: Any, b: Any, where: str) -> None:
    """Equal values, with the same Python type, dtype, shape and key order."""
    if isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and b.dtype == a.dtype and b.shape == a.shape, where
        np.testing.assert_array_equal(b, a, err_msg=where)  # NaN equal to NaN
        return
    if isinstance(a, np.generic) and not isinstance(a, np.str_):
        assert type(b) is type(a) and b.dtype == a.dtype, where
        np.testing.assert_array_equal(b, a, err_msg=where)
        return
    expected_type = str if isinstance(a, np.str_) else type(a)
    assert type(b) is expected_type, f"{where}: {type(b)} is not {expected_type}"
    if isinstance(a, dict):
        assert list(b) == list(a), where
        for k in a:
            _compare(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(b) == len(a), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _compare(x, y, f"{where}[{i}]")
    elif isinstance(a, float):
        assert np.float64(b).tobytes() == np.float64(a).tobytes(), where  # -0.0 kept
    else:
        assert b == a, where


def _round_trip(payload: dict[str, Any]) -> tuple[dict[str, Any], dict[str, str]]:
    """Payload → in-memory HDF5 image → payload, and the stored kind of each key."""
    image = h5_file_image(lambda f: write_payload(f.create_group("p", track_order=True),
                                                  payload))
    with h5py.File(io.BytesIO(image), "r") as f:
        kinds = {k: f["p"][k].attrs[KIND_ATTR] for k in f["p"]}
        back = read_payload(f["p"])
    return back, {k: v.decode() if isinstance(v, bytes) else str(v) for k, v in kinds.items()}


@pytest.mark.parametrize("name", list(SAMPLES), ids=list(SAMPLES))
def test_every_kind_round_trips_through_a_file_image(name):
    kind, value = SAMPLES[name]
    back, kinds = _round_trip({name: value})
    assert kinds == {name: kind}
    _compare(value, back[name], name)
    assert payload_digest(back) == payload_digest({name: value})


def test_the_samples_cover_every_kind_and_keep_key_order():
    payload = {name: value for name, (_kind, value) in SAMPLES.items()}
    back, kinds = _round_trip(payload)
    assert set(kinds.values()) == ALL_KINDS
    assert list(back) == list(payload)
    _compare(payload, back, "payload")


@pytest.mark.parametrize("bad", [{"x": object()}, {"x": np.array([None], dtype=object)},
                                 {"a/b": 1}, {"": 1}, {"x": np.array(["a\x00b"])}],
                         ids=["object", "object-array", "slash-key", "empty-key", "nul-unicode"])
def test_unstorable_values_are_refused(bad):
    with pytest.raises((TypeError, ValueError)):
        h5_file_image(lambda f: write_payload(f, bad))
    with pytest.raises((TypeError, ValueError)):
        payload_digest(bad)


def test_declared_sizes_beyond_the_file_are_refused():
    image = h5_file_image(lambda f: f.create_dataset("big", shape=(10**6,), dtype="f8"))
    with h5py.File(io.BytesIO(image), "r") as f:
        with pytest.raises(OversizedData, match="dataset big declares 8000000 bytes"):
            check_declared_sizes(f, len(image))
        check_declared_sizes(f, 8 * 10**6)  # a file that large may hold it
