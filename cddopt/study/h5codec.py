"""The HDF5 encoding of a payload: what can be stored, how, and its content checksum.

This module owns the payload format shared by the stage cache
(:mod:`cddopt.study.cache`) and ``results.h5`` (:mod:`cddopt.study.results`):
:func:`write_payload` / :func:`read_payload` (exact round trips into an HDF5
group), :func:`payload_digest` (the sha256 of a payload's content, equal for a
payload and its round trip), :func:`h5_file_image` (an HDF5 file built in memory,
so that only :func:`cddopt.study.fsio.atomic_write` touches the disk), the one reader
of every file cddopt reads back, :func:`open_untrusted` (a regular file read without
blocking, its structure checked by :func:`check_declared_sizes` before any data is
read: no links, no storage outside the file, no dataset declaring more than the file
holds) and the options files are written and opened with (:data:`H5_LIBVER`,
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

import contextlib
import hashlib
import os
import struct
from collections.abc import Callable, Iterator, Mapping
from typing import Any

import h5py
import numpy as np

__all__ = ["H5_LIBVER", "H5_LOCKING", "KIND_ATTR", "MAX_DEPTH", "MAX_READ_BYTES", "OPEN_KW",
           "OversizedData", "UntrustedFile", "check_declared_sizes", "h5_file_image",
           "open_untrusted", "payload_digest", "read_payload", "read_regular_file",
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


#: Largest file cddopt reads back (``results.h5``, a shard, a cache entry), bytes.  The
#: file is read into memory whole (one ``os.read`` loop on a descriptor opened without
#: blocking), so this bounds the memory a read takes besides the data it decodes; the
#: design-space study's results.h5 (432 designs with responses) is far below it.
MAX_READ_BYTES: int = 4 * 2**30
#: Deepest group nesting read back: payloads nest a few levels (results: designs/<id>/
#: tuning/<field>/...); a deeper file is not one cddopt wrote (and would exhaust the
#: recursion of the reader).
MAX_DEPTH: int = 32
#: Bytes one variable-length element takes in the file (an HDF5 global-heap id).
_VLEN_ITEM: int = 16
_O_READ = (os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOFOLLOW", 0)
           | getattr(os, "O_CLOEXEC", 0))


class UntrustedFile(ValueError):
    """A file cddopt reads back is not one it writes: not a regular file, or its HDF5
    structure reaches outside the file (links, external or virtual storage), declares
    more data than it holds, or holds the wrong kind of value.  The message names the
    file or the dataset and why; nothing of it was read."""


class OversizedData(UntrustedFile):
    """A file declares more bytes in its datasets than it holds (corrupt, not read)."""


def _file_kind(mode: int) -> str:
    import stat

    for test, what in ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISCHR, "a device"), (stat.S_ISBLK, "a device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return what
    return "not a regular file"


def read_regular_file(path: str | os.PathLike, max_bytes: int = MAX_READ_BYTES) -> bytes:
    """The bytes of the regular file ``path``, opened without blocking and not through a
    symlink: a FIFO, device, socket or folder is refused at once, never waited on.

    Raises
    ------
    UntrustedFile
        ``path`` is a symlink or not a regular file, or larger than ``max_bytes``.
    OSError
        It cannot be opened (missing, permission denied, ...).
    """
    import errno
    import stat

    try:
        fd = os.open(path, _O_READ)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise UntrustedFile(f"{path} is a symbolic link; cddopt reads only the regular "
                                "files it wrote (not read)") from None
        raise
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise UntrustedFile(f"{path} is {_file_kind(st.st_mode)}, not a regular file "
                                "(not read)")
        if st.st_size > max_bytes:
            raise UntrustedFile(f"{path} has {st.st_size} bytes, more than the "
                                f"{max_bytes} bytes cddopt reads back (not read)")
        chunks, left = [], st.st_size
        while left > 0:
            chunk = os.read(fd, min(left, 1 << 24))
            if not chunk:
                break
            chunks.append(chunk)
            left -= len(chunk)
        return b"".join(chunks)
    finally:
        os.close(fd)


def _image_file(data: bytes) -> h5py.File:
    """An HDF5 file opened read-only from its bytes (HDF5's core driver, no disk access;
    each image gets its own name: HDF5 refuses a second open file of the same name)."""
    import secrets

    fapl = h5py.h5p.create(h5py.h5p.FILE_ACCESS)
    fapl.set_fapl_core(backing_store=False)
    fapl.set_file_image(data)
    name = f"cddopt-image-{os.getpid()}-{secrets.token_hex(8)}".encode()
    return h5py.File(h5py.h5f.open(name, h5py.h5f.ACC_RDONLY, fapl=fapl))


@contextlib.contextmanager
def open_untrusted(path: str | os.PathLike) -> Iterator[h5py.File]:
    """Open a file cddopt wrote earlier (``results.h5``, a shard, a cache entry) as
    untrusted input: the one reader of every HDF5 file cddopt reads back.

    The file is read whole through :func:`read_regular_file` (no FIFO, device or
    symlink, never blocking) and opened from memory; then its structure is checked
    (:func:`check_declared_sizes`) before any dataset is read.

    Raises
    ------
    UntrustedFile
        The file or its structure is refused (the message names the dataset).
    OSError
        It cannot be opened.
    Exception
        h5py's own error for bytes that are not an HDF5 file.
    """
    data = read_regular_file(path)
    f = _image_file(data)
    try:
        check_declared_sizes(f, len(data))
        yield f
    finally:
        f.close()


def _attribute_bytes(oid: Any, name: str, file_size: int, count: int) -> int:
    """The bytes the ``count`` attributes of object ``oid`` declare (each bounded by the
    file), from their dataspace and stored type size (no numpy dtype is built)."""
    total = 0
    for i in range(count):
        a = h5py.h5a.open(oid, index=i)
        declared = a.get_space().get_simple_extent_npoints() * max(a.get_type().get_size(),
                                                                   1)
        if declared > file_size:
            raise OversizedData(f"attribute {a.name.decode('utf-8', 'replace')!r} of "
                                f"{name or '/'} declares {declared} bytes in a file of "
                                f"{file_size} bytes; not read")
        total += declared
    return total


#: HDF5 type classes of the datasets payloads and results hold (numbers, booleans as
#: enums, fixed and variable-length strings; complex numbers as a compound or complex).
_DATA_CLASSES = {h5py.h5t.INTEGER, h5py.h5t.FLOAT, h5py.h5t.ENUM, h5py.h5t.STRING,
                 h5py.h5t.COMPOUND, getattr(h5py.h5t, "COMPLEX", h5py.h5t.FLOAT)}


def _dataset_bytes(dsid: Any, name: str, file_size: int) -> int:
    """The bytes dataset ``dsid`` declares, after refusing storage outside the file and
    dtypes no payload has (compound other than complex, opaque, references, vlen
    sequences).  Low-level calls only: a results file has thousands of datasets."""
    dcpl = dsid.get_create_plist()
    if dcpl.get_layout() == h5py.h5d.VIRTUAL:
        raise UntrustedFile(f"dataset {name} is a virtual dataset (its data would come from "
                            "other files); cddopt writes none; not read")
    if dcpl.get_external_count() > 0:
        target = dcpl.get_external(0)[0].decode("utf-8", "replace")
        raise UntrustedFile(f"dataset {name} keeps its data in the external file "
                            f"{target!r}; cddopt writes none; not read")
    tid = dsid.get_type()
    cls = tid.get_class()
    if cls not in _DATA_CLASSES or (cls == h5py.h5t.COMPOUND and dsid.dtype.kind != "c"):
        raise UntrustedFile(f"dataset {name} has dtype {dsid.dtype}, which cddopt does not "
                            "write; not read")
    vlen = cls == h5py.h5t.STRING and tid.is_variable_str()
    space = dsid.get_space()
    if space.get_simple_extent_type() == h5py.h5s.NULL:  # h5py.Empty
        return 0
    declared = space.get_simple_extent_npoints() * (_VLEN_ITEM if vlen else tid.get_size())
    if declared > file_size:
        raise OversizedData(f"dataset {name} declares {declared} bytes "
                            f"({space.get_simple_extent_dims()}, {dsid.dtype}) in a file of "
                            f"{file_size} bytes; not read")
    return declared


def _link_problem(gid: Any, raw: bytes, name: str) -> str | None:
    """Why the link ``raw`` of group ``gid`` is refused (None for a hard link)."""
    kind = gid.links.get_info(raw).type
    if kind == h5py.h5l.TYPE_HARD:
        return None
    if kind == h5py.h5l.TYPE_SOFT:
        target = gid.links.get_val(raw).decode("utf-8", "replace")
        return f"{name} is a soft link to {target!r}"
    if kind == h5py.h5l.TYPE_EXTERNAL:
        file_name, obj = (v.decode("utf-8", "replace") for v in gid.links.get_val(raw))
        return f"{name} is an external link to {obj!r} in the file {file_name!r}"
    return f"{name} is a user-defined link (type {kind})"


def check_declared_sizes(f: h5py.File, file_size: int) -> None:
    """Refuse a file whose structure is not one cddopt writes, before any data is read.

    The one rule for every file cddopt reads back (cache entries and results files are
    written uncompressed, with hard links only, one link per object).  The file is walked
    without following any link: soft, external and user-defined links, objects linked
    twice, named datatypes, groups nested deeper than :data:`MAX_DEPTH`, virtual
    datasets, external raw storage and dtypes no payload has are refused; and no dataset
    or attribute may declare more bytes than the file holds, nor all of them together
    (a small file declaring a huge, e.g. compressed or unallocated, dataset is not read).

    Raises
    ------
    UntrustedFile
        The structure is refused (:class:`OversizedData` for the sizes); the message
        names the dataset, group or link.
    """
    root = h5py.h5g.open(f.id, b"/")
    total = _attribute_bytes(root, "", file_size, h5py.h5a.get_num_attrs(root))
    seen: set[int] = set()
    stack = [(root, "", 0)]
    while stack:
        gid, gname, depth = stack.pop()
        names: list[bytes] = []
        gid.links.iterate(names.append)
        for raw in names:
            name = f"{gname}/{raw.decode('utf-8', 'replace')}".lstrip("/")
            problem = _link_problem(gid, raw, name)
            if problem:
                raise UntrustedFile(f"{problem}; cddopt writes no links; not read")
            oid = h5py.h5o.open(gid, raw)
            info = h5py.h5o.get_info(oid)
            if info.rc != 1 or info.addr in seen:
                raise UntrustedFile(f"{name} is linked from more than one place; cddopt "
                                    "writes each object once; not read")
            seen.add(info.addr)
            total += _attribute_bytes(oid, name, file_size, info.num_attrs)
            if isinstance(oid, h5py.h5g.GroupID):
                if depth + 1 > MAX_DEPTH:
                    raise UntrustedFile(f"group {name} is nested {depth + 1} levels deep, "
                                        f"more than the {MAX_DEPTH} cddopt writes; not read")
                stack.append((oid, name, depth + 1))
            elif isinstance(oid, h5py.h5d.DatasetID):
                total += _dataset_bytes(oid, name, file_size)
            else:
                raise UntrustedFile(f"{name} is a named datatype; cddopt writes none; not read")
            if total > file_size:
                raise OversizedData(f"datasets declare more than the {file_size} bytes of "
                                    f"the file (at {name}); not read")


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
