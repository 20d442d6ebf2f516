"""Values made fit for strict JSON: a non-finite float (NaN, ±inf) becomes ``null``.

JSON has no NaN or infinity (``json.dumps(..., allow_nan=False)`` refuses them), and the
tables carry them on purpose: an infinite gain margin, an unstable design's TV.  Their
meaning is written beside each field where it is printed (docs/api.md).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["finite_or_none"]


def finite_or_none(obj):
    """``obj`` with every non-finite float replaced by ``None``, recursively.

    Dicts keep their keys; lists, tuples and numpy arrays become lists; numpy scalars
    become Python ``float``/``int``; anything else is returned as it is.

    Examples
    --------
    >>> finite_or_none({"gm": float("inf"), "tv": [1.5, float("nan")], "n": np.int64(3)})
    {'gm': None, 'tv': [1.5, None], 'n': 3}
    """
    if isinstance(obj, dict):
        return {k: finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_or_none(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return finite_or_none(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj
