"""Cache keys: the canonical JSON of a stage's inputs, its sha256, and the name rules.

This module owns what identifies a stage result: :func:`canonical_json` (the exact,
deterministic text of the inputs), :func:`stage_key` (its sha256 with the stage name
and version) and the rules for stage names and keys (:func:`check_stage`,
:func:`check_key`), which are also the cache's folder and file names.  It reads and
writes nothing; the store is :mod:`cddopt.study.cache`, the HDF5 encoding of a
payload :mod:`cddopt.study.h5codec`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["KEY_RE", "QUARANTINE", "STAGE_RE", "canonical_json", "check_key", "check_stage",
           "stage_key"]

#: A stage name: also the name of its folder in the cache.
STAGE_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
#: A key: 64 lowercase hex digits (sha256), also the name of its entry file.
KEY_RE = re.compile(r"^[0-9a-f]{64}$")
#: The cache folder of quarantined entries, so no stage may have this name.
QUARANTINE = "quarantine"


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


def _canon_fast(obj: Any) -> Any:
    """:func:`_canon` for the plain JSON types (exact ``dict``, ``list``, ``tuple``, ``str``,
    ``bool``, ``int``, ``float``, ``None``), which make up almost all of a stage's inputs,
    without building the error path of every value; anything else goes to
    :func:`_canon`.  The same result as :func:`_canon` (measured 3x faster on a
    design-space plan: ``cddopt run --dry-run`` hashes every job's inputs)."""
    t = type(obj)
    if t is str or t is float or t is int or t is bool or obj is None:
        return obj
    if t is dict:
        out = {}
        for k, v in obj.items():
            if type(k) is not str:
                raise TypeError("not a str key")  # the slow walk names it
            out[k] = _canon_fast(v)
        return out
    if t is list or t is tuple:
        return [_canon_fast(v) for v in obj]
    return _canon(obj, "inputs")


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
    try:
        data = _canon_fast(obj)
    except TypeError:  # walk again, slowly, for the message naming the value's path
        data = _canon(obj, "inputs")
    return json.dumps(
        data,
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
    check_stage(stage)
    if isinstance(version, bool) or not isinstance(version, (int, np.integer)):
        raise TypeError(f"version must be an int, got {version!r}")
    text = canonical_json({"stage": stage, "version": int(version), "inputs": inputs})
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def check_stage(stage: str) -> None:
    """Raise ``ValueError`` unless ``stage`` is a valid stage name (not ``quarantine``)."""
    if not isinstance(stage, str) or not STAGE_RE.match(stage) or stage == QUARANTINE:
        raise ValueError(
            f"stage must match {STAGE_RE.pattern} and not be {QUARANTINE!r}, got {stage!r}"
        )


def check_key(key: str) -> None:
    """Raise ``ValueError`` unless ``key`` is 64 lowercase hex digits."""
    if not isinstance(key, str) or not KEY_RE.match(key):
        raise ValueError(f"key must be 64 lowercase hex digits, got {key!r}")
