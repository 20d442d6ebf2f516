"""The HDF5 encoding of a payload: what can be stored, how, and its content checksum.

This module owns the payload format shared by the stage cache
(:mod:`cddopt.study.cache`) and ``results.h5`` (:mod:`cddopt.study.results`):
:func:`write_payload` / :func:`read_payload` (exact round trips into an HDF5
group), :func:`payload_digest` (the sha256 of a payload's content, equal for a
payload and its round trip), :func:`h5_file_image` (an HDF5 file built in memory,
so that only :func:`cddopt.study.fsio.atomic_write` touches the disk),
:func:`check_declared_sizes` (a file that declares more data than it holds is not
read) and the options files are written and opened with (:data:`H5_LIBVER`,
:data:`H5_LOCKING`, :data:`OPEN_KW`).  Keys are in :mod:`cddopt.study.keys`.

Files are created with ``libver=("earliest", "v110")`` so that HDF5 1.10
readers (e.g. MATLAB's ``h5read``; MATLAB shows arrays transposed) can open
them, and opened with ``locking="best-effort"`` (network file systems) when the
installed h5py/HDF5 support it (:data:`H5_LOCKING`).

Payloads
--------
A payload is a ``dict`` with ``str`` keys (non-empty, without ``/``, not ``.``)
whose values are, recursively: ``dict``, ``list``, ``tuple``, ``str``,
``bytes``, ``bool``, ``int``, ``float``, ``None``, numpy scalars and numpy arrays
of boolean, integer, float, complex, bytes (``S``) or unicode (``U``) dtype.
Round trips are exact: values, dtypes, shapes (including empty and 0-d
arrays), key order, and the Python type of every scalar.  Each stored object
carries its kind in the ``cddopt_kind`` attribute (:data:`KIND_ATTR`).
"""

from __future__ import annotations

import hashlib
import struct
from collections.abc import Callable, Mapping
from typing import Any

import h5py
import numpy as np

__all__ = ["H5_LIBVER", "H5_LOCKING", "KIND_ATTR", "OPEN_KW", "OversizedData",
           "check_declared_sizes", "h5_file_image", "payload_digest", "read_payload",
           "write_payload"]

#: Oldest/newest HDF5 file-format versions used when writing.
H5_LIBVER: tuple[str, str] = ("earliest", "v110")

#: The attribute that holds the storage kind of every stored object.
KIND_ATTR = "cddopt_kind"
_INT64_MIN, _INT64_MAX = -(2**63), 2**63 - 1
_ARRAY_KINDS = set("biufcSU")


def _locking_supported() -> bool:
    """Whether this h5py/HDF5 accepts ``locking="best-effort"``."""
    import inspect

    if "locking" not in inspect.signature(h5py.File.__init__).parameters:
        return False
    v = h5py.version.hdf5_version_tuple
    return v >= (1, 12, 1) or ((1, 10, 7) <= v < (1, 11, 0))


#: True when ``h5py.File(..., locking="best-effort")`` is supported here.
H5_LOCKING: bool = _locking_supported()
#: Keyword arguments of ``h5py.File`` for reading a cache entry.
OPEN_KW: dict[str, Any] = {"locking": "best-effort"} if H5_LOCKING else {}


class OversizedData(ValueError):
    """A file declares more bytes in its datasets than it holds (corrupt, not read)."""


def _str_ok_for_hdf5(s: str) -> bool:
    if "\x00" in s:
        return False
    try:
        s.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def _classify(value: Any) -> str:
    """Storage kind of a payload value (the same for a value and its round trip)."""
    if value is None:
        return "none"
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in _ARRAY_KINDS:
            raise TypeError(f"arrays of dtype {value.dtype} cannot be stored")
        if value.dtype.kind == "U" and not all(
            _str_ok_for_hdf5(s) for s in value.ravel().tolist()
        ):
            raise ValueError("unicode arrays with NUL or unencodable characters cannot be stored")
        return "ndarray"
    if isinstance(value, np.generic):
        if value.dtype.kind not in _ARRAY_KINDS or value.dtype.kind == "U":
            if isinstance(value, np.str_):
                return "str" if _str_ok_for_hdf5(str(value)) else "str_bytes"
            raise TypeError(f"numpy scalars of dtype {value.dtype} cannot be stored")
        return "npscalar"
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, int):
        return "int" if _INT64_MIN <= value <= _INT64_MAX else "bigint"
    if isinstance(value, float):
        return "float"
    if isinstance(value, str):
        return "str" if _str_ok_for_hdf5(value) else "str_bytes"
    if isinstance(value, bytes):
        return "bytes"
    if isinstance(value, Mapping):
        return "dict"
    if isinstance(value, tuple):
        return "tuple"
    if isinstance(value, list):
        if value:
            types = {type(v) for v in value}
            if types == {str} and all(_str_ok_for_hdf5(v) for v in value):
                return "list_str"
            if types == {float}:
                return "list_float"
            if types == {bool}:
                return "list_bool"
            if types == {int} and all(_INT64_MIN <= v <= _INT64_MAX for v in value):
                return "list_int"
        return "list"
    raise TypeError(f"values of type {type(value).__name__} cannot be stored in a payload")


def _check_name(name: Any) -> str:
    if not isinstance(name, str) or not name or "/" in name or name == "." or "\x00" in name:
        raise ValueError(f"payload keys must be non-empty str without '/', got {name!r}")
    return name


def _feed(h: Any, tag: str, data: bytes) -> None:
    tb = tag.encode()
    h.update(struct.pack("<Q", len(tb)) + tb + struct.pack("<Q", len(data)) + data)


def _digest_value(h: Any, value: Any) -> None:
    kind = _classify(value)
    if kind == "none":
        _feed(h, kind, b"")
    elif kind in ("ndarray", "npscalar"):
        arr = np.ascontiguousarray(value) if kind == "ndarray" else np.asarray(value)
        shape = ",".join(map(str, arr.shape))
        _feed(h, f"{kind}:{arr.dtype.str}:{shape}", arr.tobytes())
    elif kind == "bool":
        _feed(h, kind, b"\x01" if value else b"\x00")
    elif kind in ("int", "bigint"):
        _feed(h, kind, str(int(value)).encode())
    elif kind == "float":
        _feed(h, kind, struct.pack("<d", value))
    elif kind in ("str", "str_bytes"):
        _feed(h, "str", str(value).encode("utf-8", "surrogatepass"))
    elif kind == "bytes":
        _feed(h, kind, bytes(value))
    elif kind == "dict":
        _feed(h, kind, str(len(value)).encode())
        for k in value:  # insertion order is part of what round-trips
            _feed(h, "key", _check_name(k).encode("utf-8", "surrogatepass"))
            _digest_value(h, value[k])
    else:  # list, tuple and the typed lists
        _feed(h, "tuple" if kind == "tuple" else "list", str(len(value)).encode())
        for v in value:
            _digest_value(h, v)


def payload_digest(payload: Mapping[str, Any]) -> str:
    """sha256 of a payload's content, independent of how it is stored.

    Parameters
    ----------
    payload : dict
        A payload (see the module docstring).

    Returns
    -------
    str
        64 hex digits; equal for a payload and its HDF5 round trip.

    Raises
    ------
    TypeError, ValueError
        The payload holds a value that cannot be stored.
    """
    if not isinstance(payload, Mapping):
        raise TypeError(f"a payload must be a dict, got {type(payload).__name__}")
    h = hashlib.sha256()
    _digest_value(h, payload)
    return h.hexdigest()


def _write_value(group: h5py.Group, name: str, value: Any) -> None:
    kind = _classify(value)
    str_dt = h5py.string_dtype("utf-8")
    if kind == "dict":
        g = group.create_group(name, track_order=True)
        for k, v in value.items():
            _write_value(g, _check_name(k), v)
        obj: Any = g
    elif kind in ("list", "tuple"):
        g = group.create_group(name, track_order=True)
        g.attrs["length"] = len(value)
        for i, v in enumerate(value):
            _write_value(g, str(i), v)
        obj = g
    elif kind == "none":
        obj = group.create_dataset(name, data=h5py.Empty("f"))
    elif kind == "ndarray":
        arr = np.asarray(value)
        if arr.dtype.kind == "U":
            data = np.array(arr.ravel().tolist(), dtype=object).reshape(arr.shape)
            obj = group.create_dataset(name, shape=arr.shape, dtype=str_dt)
            if arr.size:
                obj[...] = data
        else:
            obj = group.create_dataset(name, data=arr)
        obj.attrs["dtype"] = arr.dtype.str
    elif kind == "npscalar":
        obj = group.create_dataset(name, data=value)
        obj.attrs["dtype"] = value.dtype.str
    elif kind == "bool":
        obj = group.create_dataset(name, data=np.bool_(value))
    elif kind == "int":
        obj = group.create_dataset(name, data=np.int64(value))
    elif kind == "bigint":
        obj = group.create_dataset(name, data=str(int(value)), dtype=str_dt)
    elif kind == "float":
        obj = group.create_dataset(name, data=np.float64(value))
    elif kind == "str":
        obj = group.create_dataset(name, data=str(value), dtype=str_dt)
    elif kind == "str_bytes":
        raw = str(value).encode("utf-8", "surrogatepass")
        obj = group.create_dataset(name, data=np.frombuffer(raw, dtype=np.uint8))
    elif kind == "bytes":
        obj = group.create_dataset(name, data=np.frombuffer(bytes(value), dtype=np.uint8))
    elif kind == "list_str":
        obj = group.create_dataset(name, data=np.array(value, dtype=object), dtype=str_dt)
    elif kind == "list_float":
        obj = group.create_dataset(name, data=np.array(value, dtype=np.float64))
    elif kind == "list_int":
        obj = group.create_dataset(name, data=np.array(value, dtype=np.int64))
    elif kind == "list_bool":
        obj = group.create_dataset(name, data=np.array(value, dtype=np.bool_))
    else:  # pragma: no cover - _classify covers every kind above
        raise TypeError(kind)
    obj.attrs[KIND_ATTR] = kind


def _read_value(obj: Any) -> Any:
    kind = obj.attrs[KIND_ATTR]
    if isinstance(kind, bytes):
        kind = kind.decode()
    if kind == "dict":
        return {name: _read_value(obj[name]) for name in obj}
    if kind in ("list", "tuple"):
        n = int(obj.attrs["length"])
        if len(obj) != n:
            raise ValueError(f"list {obj.name} has {len(obj)} items, expected {n}")
        items = [_read_value(obj[str(i)]) for i in range(n)]
        return tuple(items) if kind == "tuple" else items
    if kind == "none":
        return None
    if kind == "ndarray":
        dtype = np.dtype(obj.attrs["dtype"])
        if dtype.kind == "U":
            values = obj.asstr()[...] if obj.size else np.empty(obj.shape, dtype=object)
            return np.array(np.asarray(values, dtype=object).tolist(), dtype=dtype).reshape(
                obj.shape
            )
        arr = obj[...]
        if arr.dtype != dtype:
            raise ValueError(f"{obj.name}: stored dtype {arr.dtype}, expected {dtype}")
        return arr
    if kind == "npscalar":
        dtype = np.dtype(obj.attrs["dtype"])
        val = obj[()]
        if val.dtype != dtype:
            raise ValueError(f"{obj.name}: stored dtype {val.dtype}, expected {dtype}")
        return val
    if kind == "bool":
        return bool(obj[()])
    if kind == "int":
        return int(obj[()])
    if kind == "bigint":
        return int(obj.asstr()[()])
    if kind == "float":
        return float(obj[()])
    if kind == "str":
        return obj.asstr()[()]
    if kind == "str_bytes":
        return obj[...].tobytes().decode("utf-8", "surrogatepass")
    if kind == "bytes":
        return obj[...].tobytes()
    if kind == "list_str":
        return list(obj.asstr()[...].tolist())
    if kind == "list_float":
        return [float(v) for v in obj[...].tolist()]
    if kind == "list_int":
        return [int(v) for v in obj[...].tolist()]
    if kind == "list_bool":
        return [bool(v) for v in obj[...].tolist()]
    raise ValueError(f"{obj.name}: unknown stored kind {kind!r}")


def write_payload(group: h5py.Group, payload: Mapping[str, Any]) -> None:
    """Write a payload as children of an open HDF5 group (see module docstring).

    Parameters
    ----------
    group : h5py.Group
        An empty group (or file) opened for writing.
    payload : dict
        The payload.

    Raises
    ------
    TypeError, ValueError
        The payload holds a value that cannot be stored.
    """
    if not isinstance(payload, Mapping):
        raise TypeError(f"a payload must be a dict, got {type(payload).__name__}")
    for k, v in payload.items():
        _write_value(group, _check_name(k), v)
    group.attrs[KIND_ATTR] = "dict"


def read_payload(group: h5py.Group) -> dict[str, Any]:
    """Read a payload written by :func:`write_payload`.

    Parameters
    ----------
    group : h5py.Group

    Returns
    -------
    dict
    """
    out = _read_value(group)
    if not isinstance(out, dict):
        raise ValueError(f"{group.name} does not hold a payload")
    return out


def check_declared_sizes(f: h5py.File, file_size: int) -> None:
    """Raise :class:`OversizedData` if the datasets declare more bytes than the file holds.

    Entries are written uncompressed, so a dataset cannot hold more bytes than its
    file: a small file declaring a huge dataset is corrupt, and is not read.
    """
    total = 0

    def visit(name: str, obj: Any) -> None:
        nonlocal total
        if not isinstance(obj, h5py.Dataset) or obj.shape is None:
            return
        n = int(np.prod(obj.shape, dtype=object))
        item = obj.dtype.itemsize if obj.dtype.kind != "O" else 1  # vlen: >= 1 byte each
        declared = n * item
        if declared > file_size:
            raise OversizedData(f"dataset {name} declares {declared} bytes ({obj.shape}, "
                                f"{obj.dtype}) in a file of {file_size} bytes; not read")
        total += declared
        if total > file_size:
            raise OversizedData(f"datasets declare more than the {file_size} bytes of the "
                                "file; not read")

    f.visititems(visit)


def h5_file_image(fill: Callable[[h5py.File], None]) -> bytes:
    """The bytes of an HDF5 file built in memory by ``fill(file)``.

    Entries and results are built in memory and then written with plain
    :func:`os.write` (:func:`cddopt.study.fsio.atomic_write`): a full or read-only disk then
    raises one clean ``OSError`` instead of HDF5 failing inside its own buffered
    writes and printing tracebacks when its objects are deallocated.
    """
    import io

    buf = io.BytesIO()
    with h5py.File(buf, "w", libver=H5_LIBVER, track_order=True) as f:
        fill(f)
    return buf.getvalue()
