"""Content-addressed HDF5 cache of stage results, safe against kills and corruption.

Layout
------
One HDF5 file per entry::

    <root>/CACHEDIR.TAG                       (marks the folder as a cache for backup tools)
    <root>/<stage>/<key[:2]>/<key>.h5         a published entry
    <root>/<stage>/<key[:2]>/.<key>.h5~<host>~<pid>~<token>.tmp
                                              an entry being written (never read)
    <root>/quarantine/<stage>/<key>.<utc>.<pid>.h5 (+ .reason.txt)
                                              entries found corrupt, moved aside

``key`` is :func:`stage_key` — the sha256 of a canonical JSON of the stage name,
the stage version and the inputs.  Every file is written by
:func:`cddopt.study.fsio.atomic_write`: to a temporary file in its own folder
(``O_EXCL``, ``O_NOFOLLOW``, random name), flushed and fsynced, then published
with a hard link that fails if the entry exists (first writer wins), which is
atomic on POSIX: a reader sees either no entry or a complete one, and a
writer killed at any moment leaves at most a temporary file, which is never read;
it is removed when that entry is next published (the rerun after a kill
recomputes exactly that entry), by :meth:`StageCache.sweep_temp` (writer dead or
file older than an hour) and by :meth:`StageCache.clear` (writer dead; a live
writer's temporary file is left to it).
No HDF5 file is ever opened for writing by two processes, so two runs can share
one cache without HDF5 ``BlockingIOError``.  If both compute the same entry, the
second finds it published and checks that it holds the payload it computed: one
key never holds two different payloads (:class:`CacheConflict` otherwise — a stage
that is not deterministic — and the stored entry is kept and used).

Each entry's root attributes hold the cache schema version
(:data:`SCHEMA_VERSION`), the stage name and version, the key, the creation time
(UTC, ISO 8601), the cddopt version, a JSON ``meta`` string and the sha256 of the
payload (:func:`payload_digest`).  On read, an entry that cannot be opened
(truncated), whose checksum does not match (bit flip), whose schema/stage
version or key is not the expected one, or that cannot be decoded, is moved to
``quarantine/`` and reported as a miss with a reason
(:class:`CacheLookup`), so the caller recomputes it and can say so.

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
arrays), key order, and the Python type of every scalar.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import errno
import hashlib
import json
import logging
import os
import re
import struct
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import h5py
import numpy as np

from cddopt.study import fsio
from cddopt.study.errors import CacheConflict, CacheError

__all__ = [
    "H5_LOCKING",
    "SCHEMA_VERSION",
    "CacheLookup",
    "QuarantineRecord",
    "StageCache",
    "StageInfo",
    "StageStats",
    "canonical_json",
    "payload_digest",
    "read_payload",
    "stage_key",
    "h5_file_image",
    "CacheConflict",
    "write_payload",
]

log = logging.getLogger(__name__)

#: Version of the on-disk entry format; entries of another version are quarantined.
SCHEMA_VERSION: int = 1

#: Oldest/newest HDF5 file-format versions used when writing.
H5_LIBVER: tuple[str, str] = ("earliest", "v110")

_KIND = "cddopt_kind"
_QUARANTINE = "quarantine"
_STAGE_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
_KEY_RE = re.compile(r"^[0-9a-f]{64}$")
_INT64_MIN, _INT64_MAX = -(2**63), 2**63 - 1
_ARRAY_KINDS = set("biufcSU")
_CACHEDIR_TAG = (
    "Signature: 8a477f597d28d172789f06886806bc55\n"
    "# This file is a cache directory tag created by cddopt.\n"
    "# For information about cache directory tags see https://bford.info/cachedir/\n"
)


def _locking_supported() -> bool:
    import inspect

    if "locking" not in inspect.signature(h5py.File.__init__).parameters:
        return False
    v = h5py.version.hdf5_version_tuple
    return v >= (1, 12, 1) or ((1, 10, 7) <= v < (1, 11, 0))


#: True when ``h5py.File(..., locking="best-effort")`` is supported here.
H5_LOCKING: bool = _locking_supported()
_OPEN_KW: dict[str, Any] = {"locking": "best-effort"} if H5_LOCKING else {}


# =========================================================================== keys
def _canon(obj: Any, where: str) -> Any:
    """Convert ``obj`` into JSON-able data, exactly and deterministically."""
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind not in "biufc":
            raise TypeError(f"{where}: array of dtype {obj.dtype} cannot be hashed")
        return {
            "__ndarray__": {
                "dtype": obj.dtype.str,
                "shape": list(obj.shape),
                "data": _canon(obj.tolist(), where),
            }
        }
    if isinstance(obj, np.generic):
        return _canon(obj.item(), where)
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float):
        return float(obj)  # json writes floats with repr(): exact, round-trippable
    if isinstance(obj, complex):
        return {"__complex__": [obj.real, obj.imag]}
    if isinstance(obj, Mapping):
        out = {}
        for k, v in obj.items():
            if not isinstance(k, str):
                raise TypeError(f"{where}: mapping keys must be str, got {k!r}")
            out[k] = _canon(v, f"{where}.{k}")
        return out
    if isinstance(obj, (list, tuple)):
        return [_canon(v, f"{where}[{i}]") for i, v in enumerate(obj)]
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        fields = {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
        return {"__dataclass__": type(obj).__name__, **_canon(fields, where)}
    dump = getattr(obj, "model_dump", None)  # pydantic models
    if callable(dump):
        return {"__model__": type(obj).__name__, **_canon(dump(mode="python"), where)}
    raise TypeError(f"{where}: cannot hash a value of type {type(obj).__name__}")


def canonical_json(obj: Any) -> str:
    """Canonical JSON text of ``obj`` (the text :func:`stage_key` hashes).

    Keys sorted, no whitespace, floats written with ``repr`` (shortest exact
    form; ``1.0`` and ``1`` differ, as do ``0.0`` and ``-0.0``), numpy arrays as
    ``{"__ndarray__": {"dtype", "shape", "data"}}``, numpy scalars as Python
    scalars, tuples as lists, dataclasses and pydantic models as their fields
    plus the class name.

    Parameters
    ----------
    obj : Any
        Nested mappings (str keys), sequences, scalars, arrays, dataclasses.

    Returns
    -------
    str

    Raises
    ------
    TypeError
        A value of an unsupported type (its path is in the message).
    """
    return json.dumps(
        _canon(obj, "inputs"),
        sort_keys=True,
        separators=(",", ":"),
        ensure_ascii=False,
        allow_nan=True,
    )


def stage_key(stage: str, version: int, inputs: Mapping[str, Any]) -> str:
    """Cache key of a stage result: sha256 of the stage, its version and inputs.

    Parameters
    ----------
    stage : str
        Stage name (``[A-Za-z0-9][A-Za-z0-9_.-]*``, at most 64 characters).
    version : int
        Stage version; bump it when the stage's computation changes.
    inputs : mapping
        Exactly the inputs the stage depends on (validated, SI units).

    Returns
    -------
    str
        64 lowercase hex digits.

    Notes
    -----
    No source code is hashed and ``joblib.hash`` is not used, so keys are
    stable across Python, numpy and joblib versions.

    Examples
    --------
    >>> k = stage_key("fem", 1, {"radius": 0.012, "n_elements": 12})
    >>> k == stage_key("fem", 1, {"n_elements": 12, "radius": 0.012})
    True
    >>> k == stage_key("fem", 2, {"radius": 0.012, "n_elements": 12})
    False
    """
    _check_stage(stage)
    if isinstance(version, bool) or not isinstance(version, (int, np.integer)):
        raise TypeError(f"version must be an int, got {version!r}")
    text = canonical_json({"stage": stage, "version": int(version), "inputs": inputs})
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _check_stage(stage: str) -> None:
    if not isinstance(stage, str) or not _STAGE_RE.match(stage) or stage == _QUARANTINE:
        raise ValueError(
            f"stage must match {_STAGE_RE.pattern} and not be {_QUARANTINE!r}, got {stage!r}"
        )


def _check_key(key: str) -> None:
    if not isinstance(key, str) or not _KEY_RE.match(key):
        raise ValueError(f"key must be 64 lowercase hex digits, got {key!r}")


# =========================================================================== payloads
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
    obj.attrs[_KIND] = kind


def _read_value(obj: Any) -> Any:
    kind = obj.attrs[_KIND]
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
    group.attrs[_KIND] = "dict"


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


# =========================================================================== the cache
@dataclass(slots=True)
class StageStats:
    """Per-stage counters of one :class:`StageCache` object (this process only)."""

    hits: int = 0
    misses: int = 0
    quarantined: int = 0
    writes: int = 0


@dataclass(frozen=True, slots=True)
class StageInfo:
    """What is stored for one stage (see :meth:`StageCache.info`)."""

    entries: int
    bytes: int
    temp_files: int
    quarantined: int


@dataclass(frozen=True, slots=True)
class QuarantineRecord:
    """A corrupt entry found on read and moved aside."""

    stage: str
    key: str
    reason: str
    moved_to: Path | None


@dataclass(frozen=True, slots=True)
class CacheLookup:
    """Result of :meth:`StageCache.lookup`.

    Attributes
    ----------
    status : {"hit", "miss", "corrupt"}
        ``"corrupt"``: an entry existed but was unusable; it was quarantined.
    payload : dict or None
        The payload on a hit.
    reason : str or None
        Why a corrupt entry was rejected (e.g. ``"checksum mismatch"``).
    """

    status: Literal["hit", "miss", "corrupt"]
    payload: dict[str, Any] | None = None
    reason: str | None = None

    @property
    def hit(self) -> bool:
        """True on a hit."""
        return self.status == "hit"


class _Corrupt(Exception):
    pass


@dataclass
class StageCache:
    """HDF5 stage cache rooted at a directory (created on first write).

    Parameters
    ----------
    root : path-like
        The cache directory.
    durable : bool
        ``fsync`` each entry and its folder before/after publishing (survives
        power loss, not only killed processes).  Default True.

    Attributes
    ----------
    stats : dict of str to StageStats
        Hits, misses, quarantined entries and writes per stage, counted by this
        object.
    quarantined : list of QuarantineRecord
        Every corrupt entry this object moved aside, for the run summary.

    Examples
    --------
    >>> import tempfile
    >>> cache = StageCache(tempfile.mkdtemp())
    >>> calls = []
    >>> def compute():
    ...     calls.append(1)
    ...     return {"freq": np.array([1.0, 6.3])}
    >>> p, hit = cache.get_or_compute("fem", 1, {"radius": 0.012}, compute)
    >>> p2, hit2 = cache.get_or_compute("fem", 1, {"radius": 0.012}, compute)
    >>> hit, hit2, len(calls), cache.stats["fem"].hits
    (False, True, 1, 1)
    """

    root: Path
    durable: bool = True
    stats: dict[str, StageStats] = field(default_factory=dict, init=False)
    quarantined: list[QuarantineRecord] = field(default_factory=list, init=False)

    def __post_init__(self) -> None:
        self.root = Path(self.root)

    # ------------------------------------------------------------------ paths
    def entry_path(self, stage: str, key: str) -> Path:
        """Path of the entry file ``root/<stage>/<key[:2]>/<key>.h5``."""
        _check_stage(stage)
        _check_key(key)
        return self.root / stage / key[:2] / f"{key}.h5"

    def _stat(self, stage: str) -> StageStats:
        return self.stats.setdefault(stage, StageStats())

    # ------------------------------------------------------------------ reading
    def contains(self, stage: str, key: str) -> bool:
        """Whether a published entry file exists (not verified; see :meth:`lookup`)."""
        return self.entry_path(stage, key).is_file()

    def lookup(self, stage: str, key: str, version: int | None = None,
               validate: Callable[[dict[str, Any]], Any] | None = None) -> CacheLookup:
        """Read an entry, verifying it; quarantine it if it is corrupt.

        Before any data is read, the sizes the file declares for its datasets are
        bounded by the file's own size (entries are written uncompressed, so a
        dataset cannot hold more bytes than the file): a small file declaring a
        huge dataset is corrupt, not read.

        Parameters
        ----------
        stage, key : str
            Stage name and :func:`stage_key`.
        version : int, optional
            Expected stage version; an entry of another version is corrupt.
        validate : callable, optional
            ``validate(payload)`` raises if the payload is not the structure the
            stage writes (keys, shapes, dtypes); such an entry is corrupt too.

        Returns
        -------
        CacheLookup
            ``status`` is ``"hit"``, ``"miss"`` or ``"corrupt"`` (a corrupt entry
            has been moved to ``quarantine/`` and counts as a miss).
        """
        path = self.entry_path(stage, key)
        st = self._stat(stage)
        try:
            ident = os.stat(path)
        except FileNotFoundError:
            st.misses += 1
            return CacheLookup("miss")
        except OSError as exc:
            st.misses += 1
            log.warning("cache entry %s cannot be accessed: %s", path, exc)
            return CacheLookup("miss")
        try:
            payload = self._read_entry(path, stage, key, version, validate)
        except _Corrupt as exc:
            reason = str(exc)
            moved = self._quarantine(path, stage, key, reason, ident)
            st.misses += 1
            st.quarantined += 1
            self.quarantined.append(QuarantineRecord(stage, key, reason, moved))
            log.warning(
                "corrupt cache entry %s (%s); %s, will recompute",
                path,
                reason,
                f"moved to {moved}" if moved else "could not move it aside",
            )
            return CacheLookup("corrupt", reason=reason)
        st.hits += 1
        return CacheLookup("hit", payload=payload)

    def get(self, stage: str, key: str, version: int | None = None) -> dict[str, Any] | None:
        """The payload of a valid entry, or None (missing or corrupt → quarantined)."""
        return self.lookup(stage, key, version).payload

    def _read_entry(
        self, path: Path, stage: str, key: str, version: int | None,
        validate: Callable[[dict[str, Any]], Any] | None = None,
    ) -> dict[str, Any]:
        try:
            with h5py.File(path, "r", **_OPEN_KW) as f:
                attrs = f.attrs
                schema = _as_int(attrs.get("schema_version"))
                if schema != SCHEMA_VERSION:
                    raise _Corrupt(f"schema version {schema}, expected {SCHEMA_VERSION}")
                if _as_str(attrs.get("stage")) != stage or _as_str(attrs.get("key")) != key:
                    raise _Corrupt("stage or key attribute does not match the file name")
                stored_version = _as_int(attrs.get("stage_version"))
                if version is not None and stored_version != int(version):
                    raise _Corrupt(f"stage version {stored_version}, expected {version}")
                expected = _as_str(attrs.get("payload_sha256"))
                _check_declared_sizes(f, path.stat().st_size)
                payload = read_payload(f["payload"])
        except _Corrupt:
            raise
        except Exception as exc:  # noqa: BLE001 - anything unreadable is corrupt
            raise _Corrupt(f"unreadable ({type(exc).__name__}: {_short(exc)})") from None
        try:
            actual = payload_digest(payload)
        except (TypeError, ValueError) as exc:
            raise _Corrupt(f"undecodable payload ({_short(exc)})") from None
        if actual != expected:
            raise _Corrupt("checksum mismatch")
        if validate is not None:
            try:
                validate(payload)
            except Exception as exc:  # noqa: BLE001 - any failure: not what the stage writes
                raise _Corrupt(f"not the structure stage {stage!r} writes "
                               f"({type(exc).__name__}: {_short(exc)})") from None
        return payload

    def _quarantine(
        self, path: Path, stage: str, key: str, reason: str, ident: os.stat_result
    ) -> Path | None:
        stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%S%fZ")
        dest_dir = self.root / _QUARANTINE / stage
        dest = dest_dir / f"{key}.{stamp}.{os.getpid()}.h5"
        try:
            now = os.stat(path)
            if (now.st_ino, now.st_dev, now.st_mtime_ns) != (
                ident.st_ino,
                ident.st_dev,
                ident.st_mtime_ns,
            ):
                return None  # another process replaced it meanwhile; leave the new one
            dest_dir.mkdir(parents=True, exist_ok=True)
            os.replace(path, dest)
        except OSError:
            return None
        try:
            fsio.atomic_write(dest.with_suffix(".reason.txt"),
                              f"stage: {stage}\nkey: {key}\nreason: {reason}\nfound: {stamp}\n",
                              durable=False)
        except OSError:
            pass
        return dest

    # ------------------------------------------------------------------ writing
    def put(
        self,
        stage: str,
        key: str,
        payload: Mapping[str, Any],
        *,
        version: int,
        meta: Mapping[str, Any] | None = None,
    ) -> Path:
        """Store a payload atomically.

        Parameters
        ----------
        stage, key : str
            Stage name and :func:`stage_key`.
        payload : dict
            What to store (see the module docstring for allowed values).
        version : int
            The stage version (stored and checked on read).
        meta : dict, optional
            JSON-able provenance stored as the ``meta`` attribute.

        Returns
        -------
        Path
            The published entry file.

        Raises
        ------
        TypeError, ValueError
            The payload holds a value that cannot be stored (nothing written).
        CacheError
            The entry could not be written (read-only or full directory, ...);
            the temporary file is removed and existing entries are untouched.
        """
        path = self.entry_path(stage, key)
        digest = payload_digest(payload)  # validates the payload before touching disk
        meta_json = json.dumps(dict(meta or {}), sort_keys=True, default=str)
        created = _dt.datetime.now(_dt.UTC).isoformat(timespec="microseconds")
        try:
            self._ensure_root()
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise _cache_error(f"cannot create cache folder {path.parent}", exc) from None

        def fill(f: h5py.File) -> None:
            f.attrs["schema_version"] = SCHEMA_VERSION
            f.attrs["stage"] = stage
            f.attrs["stage_version"] = int(version)
            f.attrs["key"] = key
            f.attrs["created_utc"] = created
            f.attrs["cddopt_version"] = _cddopt_version()
            f.attrs["meta"] = meta_json
            f.attrs["payload_sha256"] = digest
            write_payload(f.create_group("payload", track_order=True), payload)

        image = h5_file_image(fill)  # HDF5 never writes to disk itself (see the helper)
        try:
            fsio.atomic_write(path, image, durable=self.durable, exclusive=True)
        except FileExistsError:
            # another writer published this key first (first writer wins): it must
            # hold the same payload, or a stage is not deterministic
            self._check_same(path, stage, key, version, digest, image)
        except (OSError, RuntimeError) as exc:
            raise _cache_error(f"cannot write cache entry {path}", exc) from None
        self._stat(stage).writes += 1
        fsio.remove_dead_temps(path.parent, path.name)
        return path

    def _check_same(self, path: Path, stage: str, key: str, version: int, digest: str,
                    image: bytes) -> None:
        """The entry at ``path`` appeared while we computed it: keep it if it holds the
        payload we computed, replace it if it is unreadable, else raise
        :class:`CacheConflict` (two payloads for one key)."""
        try:
            self._read_entry(path, stage, key, version)
        except _Corrupt:
            try:
                fsio.atomic_write(path, image, durable=self.durable)
            except (OSError, RuntimeError) as exc:
                raise _cache_error(f"cannot write cache entry {path}", exc) from None
            return
        with h5py.File(path, "r", **_OPEN_KW) as f:
            stored = _as_str(f.attrs.get("payload_sha256"))
        if stored != digest:
            raise CacheConflict(
                f"cache entry {path} already holds a different result for this key "
                f"(sha256 {stored[:12] if stored else '?'}… against {digest[:12]}… computed "
                f"here): stage {stage!r} did not give the same answer twice; the stored one "
                "is kept and used")

    def get_or_compute(
        self,
        stage: str,
        version: int,
        inputs: Mapping[str, Any],
        compute: Callable[[], Mapping[str, Any]],
        *,
        meta: Mapping[str, Any] | None = None,
        on_store_error: Callable[[CacheError], None] | None = None,
        validate: Callable[[dict[str, Any]], Any] | None = None,
    ) -> tuple[dict[str, Any], bool]:
        """Return the cached payload for these inputs, computing it on a miss.

        Parameters
        ----------
        stage : str
            Stage name.
        version : int
            Stage version (part of the key).
        inputs : mapping
            Exactly the inputs the stage depends on (hashed by :func:`stage_key`).
        compute : callable
            ``compute() -> payload``; called only on a miss (or a corrupt entry).
        meta : dict, optional
            Extra provenance stored with the entry.  The canonical inputs are
            stored too (``meta["inputs"]``) when shorter than 64 kB.
        on_store_error : callable, optional
            Called with the :class:`CacheError` when the computed payload cannot
            be stored (read-only or full cache); the payload is then returned
            anyway, so a computed result is not lost.  Without it the error is
            raised.  When the entry was published meanwhile by another process with
            a different payload (:class:`CacheConflict`), the stored payload is
            returned, so that every process uses one answer per key.
        validate : callable, optional
            Structure check of a stored payload (see :meth:`lookup`).

        Returns
        -------
        payload : dict
        hit : bool
            False when ``compute`` was called.  Corrupt entries that were
            recomputed are listed in :attr:`quarantined`.

        Raises
        ------
        CacheError
            The computed payload could not be stored (and no ``on_store_error``).
        """
        key = stage_key(stage, version, inputs)
        found = self.lookup(stage, key, version, validate)
        if found.payload is not None:
            return found.payload, True
        payload = compute()
        if not isinstance(payload, Mapping):
            raise TypeError(f"compute() for stage {stage!r} must return a dict payload")
        info = dict(meta or {})
        text = canonical_json(inputs)
        if len(text) < 65536:
            info.setdefault("inputs", text)
        try:
            self.put(stage, key, payload, version=version, meta=info)
        except CacheConflict as exc:
            # every process must see one answer per key: use the stored one
            if on_store_error is None:
                raise
            on_store_error(exc)
            stored = self.lookup(stage, key, version).payload
            return (stored if stored is not None else dict(payload)), False
        except CacheError as exc:
            if on_store_error is None:
                raise
            on_store_error(exc)
        return dict(payload), False

    # ------------------------------------------------------------------ housekeeping
    def _ensure_root(self) -> None:
        self.root.mkdir(parents=True, exist_ok=True)
        tag = self.root / "CACHEDIR.TAG"
        if not tag.exists():
            try:
                fsio.atomic_write(tag, _CACHEDIR_TAG, durable=False)
            except OSError:
                pass

    def stages(self) -> list[str]:
        """Names of the stages with a folder in the cache."""
        if not self.root.is_dir():
            return []
        return sorted(
            p.name
            for p in self.root.iterdir()
            if p.is_dir() and p.name != _QUARANTINE and _STAGE_RE.match(p.name)
        )

    def _stage_files(self, stage: str) -> Iterator[Path]:
        base = self.root / stage
        if not base.is_dir():
            return
        for sub in sorted(base.iterdir()):
            if sub.is_dir() and re.fullmatch(r"[0-9a-f]{2}", sub.name):
                yield from sorted(sub.iterdir())

    def info(self) -> dict[str, StageInfo]:
        """Number and total size of entries, temp files and quarantined entries per stage."""
        out: dict[str, StageInfo] = {}
        qroot = self.root / _QUARANTINE
        names = set(self.stages())
        if qroot.is_dir():
            names |= {p.name for p in qroot.iterdir() if p.is_dir()}
        for stage in sorted(names):
            entries = size = temps = 0
            for p in self._stage_files(stage):
                if p.name.endswith(".h5") and _KEY_RE.match(p.name[:-3]):
                    entries += 1
                    try:
                        size += p.stat().st_size
                    except OSError:
                        pass
                elif fsio.is_temp_file(p.name):
                    temps += 1
            qdir = qroot / stage
            quarantined = len(list(qdir.glob("*.h5"))) if qdir.is_dir() else 0
            out[stage] = StageInfo(entries, size, temps, quarantined)
        return out

    def sweep_temp(self, max_age: float = 3600.0) -> int:
        """Remove temporary files left by killed writers.

        A temp file is removed when its writer (same host) is no longer running,
        or when it is older than ``max_age`` seconds.

        Returns
        -------
        int
            Number of files removed.
        """
        removed = 0
        now = time.time()
        for stage in self.stages():
            for p in self._stage_files(stage):
                if not fsio.is_temp_file(p.name):
                    continue
                stale = not fsio.temp_owner_alive(p.name)
                try:
                    stale = stale or (now - p.stat().st_mtime) > max_age
                    if stale:
                        p.unlink()
                        removed += 1
                except FileNotFoundError:
                    pass
                except OSError as exc:
                    raise _cache_error(f"cannot remove temporary file {p}", exc) from None
        return removed

    def clear(self, stage: str | None = None) -> int:
        """Delete the entries of one stage, or of every stage and the quarantine.

        Only files the cache itself creates are removed (entries, temp files,
        quarantined entries and their reasons), then the folders left empty.

        Returns
        -------
        int
            Number of entries removed (temporary and quarantined files not counted).

        Raises
        ------
        CacheError
            A file could not be removed.
        """
        stages = [stage] if stage is not None else self.stages()
        if stage is not None:
            _check_stage(stage)
        removed = 0
        try:
            for s in stages:
                for p in self._stage_files(s):
                    is_entry = p.name.endswith(".h5") and _KEY_RE.match(p.name[:-3])
                    # a live writer's temp file is its own: it publishes it, or removes it
                    dead_temp = fsio.is_temp_file(p.name) and not fsio.temp_owner_alive(p.name)
                    if is_entry or dead_temp:
                        p.unlink(missing_ok=True)
                        removed += bool(is_entry)
                qdir = self.root / _QUARANTINE / s
                if stage is not None and qdir.is_dir():
                    for p in qdir.iterdir():
                        if p.suffix in (".h5", ".txt"):
                            p.unlink(missing_ok=True)
                _rmdir_empty(self.root / s)
            if stage is None:
                qroot = self.root / _QUARANTINE
                if qroot.is_dir():
                    for qdir in qroot.iterdir():
                        if qdir.is_dir():
                            for p in qdir.iterdir():
                                if p.suffix in (".h5", ".txt"):
                                    p.unlink(missing_ok=True)
                    _rmdir_empty(qroot)
            else:
                _rmdir_empty(self.root / _QUARANTINE)
        except OSError as exc:
            raise _cache_error(f"cannot clear cache {self.root}", exc) from None
        return removed


# =========================================================================== helpers
def _check_declared_sizes(f: h5py.File, file_size: int) -> None:
    """Raise :class:`_Corrupt` if the datasets declare more bytes than the file holds."""
    total = 0

    def visit(name: str, obj: Any) -> None:
        nonlocal total
        if not isinstance(obj, h5py.Dataset) or obj.shape is None:
            return
        n = int(np.prod(obj.shape, dtype=object))
        item = obj.dtype.itemsize if obj.dtype.kind != "O" else 1  # vlen: >= 1 byte each
        declared = n * item
        if declared > file_size:
            raise _Corrupt(f"dataset {name} declares {declared} bytes ({obj.shape}, "
                           f"{obj.dtype}) in a file of {file_size} bytes; not read")
        total += declared
        if total > file_size:
            raise _Corrupt(f"datasets declare more than the {file_size} bytes of the file; "
                           "not read")

    f.visititems(visit)


def _as_int(value: Any) -> int | None:
    try:
        return None if value is None else int(value)
    except (TypeError, ValueError):
        return None


def _as_str(value: Any) -> str | None:
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    return None if value is None else str(value)


def _short(exc: BaseException, limit: int = 200) -> str:
    text = " ".join(str(exc).split())
    return text[:limit]


def _cache_error(what: str, exc: BaseException) -> CacheError:
    code = getattr(exc, "errno", None)
    hint = ""
    if code in (errno.EACCES, errno.EPERM, errno.EROFS):
        hint = " (the cache directory is not writable)"
    elif code in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
        hint = " (the disk or quota is full)"
    elif "No space" in str(exc) or "File too large" in str(exc):
        hint = " (the disk or quota is full)"
    err = CacheError(f"{what}: {type(exc).__name__}: {_short(exc)}{hint}")
    err.errno = code  # type: ignore[misc]
    return err


def h5_file_image(fill: Callable[[h5py.File], None]) -> bytes:
    """The bytes of an HDF5 file built in memory by ``fill(file)``.

    Entries and results are built in memory and then written with plain
    :func:`os.write` (:func:`write_new_file`): a full or read-only disk then
    raises one clean ``OSError`` instead of HDF5 failing inside its own buffered
    writes and printing tracebacks when its objects are deallocated.
    """
    import io

    buf = io.BytesIO()
    with h5py.File(buf, "w", libver=H5_LIBVER, track_order=True) as f:
        fill(f)
    return buf.getvalue()


def _rmdir_empty(path: Path) -> None:
    if not path.is_dir():
        return
    for sub in sorted(path.rglob("*"), key=lambda p: len(p.parts), reverse=True):
        if sub.is_dir():
            try:
                sub.rmdir()
            except OSError:
                pass
    try:
        path.rmdir()
    except OSError:
        pass


def _cddopt_version() -> str:
    try:
        from cddopt import __version__
    except ImportError:  # pragma: no cover
        return "unknown"
    return str(__version__)


