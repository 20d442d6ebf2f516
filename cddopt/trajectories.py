"""Stage 5c — reference position r(t) and free-length l(t) trajectories.

Every trajectory is a piecewise-linear function of time given by knots
``(t_j, v_j)``; two knots at the same time make a jump (the value after the jump is
the second).  Before the first knot the value is the first value, after the last
knot the last value.  The function is right-continuous: at a jump time the value is
the one after the jump.  :attr:`PiecewiseLinear.breakpoints` lists every time at
which the value jumps or the slope changes, so that solvers can restart there.

References (m)
    * :func:`step_reference` — ``r = A`` for ``t ≥ delay`` (default unit step at 0);
    * :func:`pulse_train` — ``count`` rectangular pulses of height ``amplitude``,
      period ``period`` (s), high for ``duty·period``, first rising edge at ``delay``;
    * :func:`table_reference` — any piecewise-linear table (jumps allowed).

Lengths (m)
    * :func:`constant_length`;
    * :func:`table_length` — continuous piecewise-linear table (no jumps: the Z
      drive moves the beam, it cannot teleport it);
    * :func:`varying_length` — the default varying case (docs/model.md §4, paper Fig. 11):
      l goes linearly 0.53 → 0.33 m over the first half of the run and back to
      0.53 m over the second half, while :func:`default_pulses` runs.

The default varying-length case (:func:`default_varying_case`), for a run of
duration T (default 2 s): 5 pulses of unit height, period T/5, duty 0.5, first
rising edge at t = 0 (10 edges in the run, one every T/10), and the length
triangle above.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from cddopt.errors import ParameterError
from cddopt.model import LENGTH_RANGE_M

__all__ = [
    "PiecewiseLinear",
    "constant_length",
    "default_pulses",
    "default_varying_case",
    "pulse_train",
    "step_reference",
    "table_length",
    "table_reference",
    "varying_length",
]


def _ro(a) -> np.ndarray:
    a = np.array(a, dtype=float, copy=True)
    a.setflags(write=False)
    return a


def _finite(name: str, value, positive: bool = False, nonneg: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v) or (positive and v <= 0) or (nonneg and v < 0):
        cond = " > 0" if positive else (" >= 0" if nonneg else "")
        raise ParameterError(f"{name} must be a finite number{cond}, got {value!r}")
    return v


@dataclass(frozen=True, slots=True)
class PiecewiseLinear:
    """A right-continuous piecewise-linear function of time.

    Attributes
    ----------
    times : ndarray, shape (k,)
        Knot times, s, non-decreasing; a repeated time is a jump.
    values : ndarray, shape (k,)
        Knot values (m for positions and lengths).
    kind : str
        Label for reports (``"step"``, ``"pulses"``, ``"table"``, ``"constant"``, …).
    params : dict
        The parameters that built it, for reports and JSON.
    """

    times: np.ndarray
    values: np.ndarray
    kind: str = "table"
    params: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        t, v = np.asarray(self.times, float), np.asarray(self.values, float)
        if t.ndim != 1 or t.shape != v.shape or t.size == 0:
            raise ParameterError("a trajectory table needs equal-length 1-D times and values")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v))):
            raise ParameterError("trajectory times and values must be finite")
        if np.any(np.diff(t) < 0):
            raise ParameterError("trajectory times must be non-decreasing")
        if np.any((t[2:] == t[1:-1]) & (t[1:-1] == t[:-2])):
            raise ParameterError("at most two knots may share a time (one jump)")

    # ------------------------------------------------------------------ evaluation
    def __call__(self, t, side: str = "right") -> np.ndarray:
        """Value at times ``t`` (s); ``side="left"`` gives the left limit at jumps."""
        t = np.asarray(t, dtype=float)
        tk, vk = self.times, self.values
        idx = np.searchsorted(tk, t, side=side)  # first knot strictly after (right)
        i1 = np.clip(idx, 0, tk.size - 1)
        i0 = np.clip(idx - 1, 0, tk.size - 1)
        t0, t1, v0, v1 = tk[i0], tk[i1], vk[i0], vk[i1]
        dt = t1 - t0
        with np.errstate(invalid="ignore", divide="ignore"):
            w = np.where(dt > 0, (t - t0) / np.where(dt > 0, dt, 1.0), 0.0)
        out = v0 + np.clip(w, 0.0, 1.0) * (v1 - v0)
        out = np.where(idx == 0, vk[0], out)
        out = np.where(idx >= tk.size, vk[-1], out)
        return out

    @property
    def jumps(self) -> np.ndarray:
        """Times at which the value jumps, s."""
        t = self.times
        return np.unique(t[1:][(t[1:] == t[:-1]) & (self.values[1:] != self.values[:-1])])

    @property
    def breakpoints(self) -> np.ndarray:
        """Every knot time (jump or slope change), s, unique and sorted."""
        return np.unique(self.times)

    def total_variation(self, t_end: float) -> float:
        """Σ |Δv| over the knots in [0, t_end] (exact TV of the function on that span)."""
        grid = np.unique(np.concatenate([[0.0, t_end], self.times[(self.times > 0)
                                                                    & (self.times < t_end)]]))
        vals = []
        for tt in grid:
            vals.extend([float(self(tt, "left")), float(self(tt, "right"))])
        return float(np.sum(np.abs(np.diff(vals))))

    def describe(self) -> dict:
        return {"kind": self.kind, **self.params}


# --------------------------------------------------------------------------- references
def step_reference(amplitude: float = 1.0, delay: float = 0.0) -> PiecewiseLinear:
    """Step of ``amplitude`` (m) at ``delay`` (s, ≥ 0); default the unit step at t = 0.

    Examples
    --------
    >>> r = step_reference()
    >>> r([-1.0, 0.0, 1.0]).tolist()
    [0.0, 1.0, 1.0]
    """
    a = _finite("amplitude", amplitude)
    d = _finite("delay", delay, nonneg=True)
    return PiecewiseLinear(_ro([d, d]), _ro([0.0, a]), "step",
                           {"amplitude": a, "delay": d})


def pulse_train(amplitude: float = 1.0, period: float = 0.4, duty: float = 0.5,
                count: int = 5, delay: float = 0.0) -> PiecewiseLinear:
    """``count`` rectangular pulses: r = amplitude on ``[delay + k·period,
    delay + k·period + duty·period)``, k = 0 … count−1, else 0.

    Parameters
    ----------
    amplitude : float
        Pulse height, m.
    period : float
        s, > 0.
    duty : float
        Fraction of the period at the high level, in (0, 1).
    count : int
        Number of pulses, ≥ 1.
    delay : float
        Time of the first rising edge, s, ≥ 0.
    """
    a = _finite("amplitude", amplitude)
    p = _finite("period", period, positive=True)
    du = _finite("duty", duty)
    if not 0.0 < du < 1.0:
        raise ParameterError(f"duty must be in (0, 1), got {duty!r}")
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
        raise ParameterError(f"count must be an integer >= 1, got {count!r}")
    d = _finite("delay", delay, nonneg=True)
    t, v = [], []
    for k in range(int(count)):
        up = d + k * p
        down = up + du * p
        t += [up, up, down, down]
        v += [0.0, a, a, 0.0]
    return PiecewiseLinear(_ro(t), _ro(v), "pulses",
                           {"amplitude": a, "period": p, "duty": du, "count": int(count),
                            "delay": d})


def table_reference(times, values) -> PiecewiseLinear:
    """Piecewise-linear reference from a table (s, m); repeat a time for a jump."""
    return PiecewiseLinear(_ro(times), _ro(values), "table",
                           {"times": list(map(float, times)), "values": list(map(float, values))})


def default_pulses(duration: float = 2.0) -> PiecewiseLinear:
    """The pulse train of the default varying case: 5 unit pulses, period T/5, duty 0.5."""
    T = _finite("duration", duration, positive=True)
    return pulse_train(1.0, T / 5.0, 0.5, 5, 0.0)


# --------------------------------------------------------------------------- lengths
def constant_length(length: float) -> PiecewiseLinear:
    """l(t) = ``length`` (m)."""
    l = _finite("length", length, positive=True)
    return PiecewiseLinear(_ro([0.0]), _ro([l]), "constant", {"length": l})


def table_length(times, values) -> PiecewiseLinear:
    """Continuous piecewise-linear length table (s, m); jumps are rejected."""
    t = np.asarray(times, dtype=float)
    if t.size > 1 and np.any(np.diff(t) <= 0):
        raise ParameterError("length table times must be strictly increasing "
                             "(the length cannot jump)")
    v = np.asarray(values, dtype=float)
    if np.any(~np.isfinite(v)) or np.any(v <= 0):
        raise ParameterError(f"lengths must be > 0 m, got {v.tolist()!r}")
    return PiecewiseLinear(_ro(t), _ro(v), "table",
                           {"times": t.tolist(), "values": v.tolist()})


def varying_length(duration: float = 2.0,
                   length_range: tuple[float, float] = LENGTH_RANGE_M) -> PiecewiseLinear:
    """Length triangle max → min → max (m) over ``duration`` (s) (docs/model.md §4, Fig. 11)."""
    T = _finite("duration", duration, positive=True)
    lo, hi = (float(x) for x in length_range)
    if not 0 < lo < hi:
        raise ParameterError(f"length range must satisfy 0 < min < max, got {length_range!r}")
    out = table_length([0.0, T / 2, T], [hi, lo, hi])
    return PiecewiseLinear(out.times, out.values, "sweep",
                           {"duration": T, "length_range": [lo, hi]})


def default_varying_case(duration: float = 2.0) -> tuple[PiecewiseLinear, PiecewiseLinear]:
    """``(reference, length)`` of the default varying-length pulse case (module notes)."""
    return default_pulses(duration), varying_length(duration)
