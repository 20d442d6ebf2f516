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
    * :func:`table_reference` — any piecewise-linear table (jumps allowed);
    * :func:`point_to_point` — a jerk-limited (S-curve, 7-phase) motion profile through
      targets, exact piecewise cubic (:class:`PointToPoint`).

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
    "point_to_point",
    "PointToPoint",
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

    def velocity(self, t, side: str = "right") -> np.ndarray:
        """dr/dt (m/s): the slope of the knot interval (right or left of a knot); 0
        outside the knots and at jumps (the impulse of a jump is not a velocity)."""
        t = np.asarray(t, dtype=float)
        tk, vk = self.times, self.values
        idx = np.searchsorted(tk, t, side=side)
        ok = (idx > 0) & (idx < tk.size)
        i1 = np.clip(idx, 1, max(tk.size - 1, 1)) if tk.size > 1 else np.zeros_like(idx)
        i0 = np.maximum(i1 - 1, 0)
        dt = tk[i1] - tk[i0]
        with np.errstate(invalid="ignore", divide="ignore"):
            slope = np.where(dt > 0, (vk[i1] - vk[i0]) / np.where(dt > 0, dt, 1.0), 0.0)
        return np.where(ok, slope, 0.0)

    def acceleration(self, t, side: str = "right") -> np.ndarray:
        """d²r/dt² (m/s²): zero (a piecewise-linear reference accelerates only in
        impulses at its knots, which have no value)."""
        return np.zeros(np.shape(np.asarray(t, dtype=float)))

    @property
    def notes(self) -> tuple[str, ...]:
        """Remarks on how the reference was built (none for a piecewise-linear one)."""
        return ()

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


# --------------------------------------------------------------------------- point to point
#: Largest speed of the X axis, m/s: linear-motor gantries of placement machines move
#: at 1–3 m/s; 2 m/s is of that class (a 0.1 m move does not reach it at the default
#: a_max and j_max, so it rarely binds).
DEFAULT_V_MAX: float = 2.0
#: Largest acceleration, m/s²: 30 m/s² (about 3 g) takes 0.84 kN of the 2 kN motor at
#: the 28 kg moving mass, leaving more than half of the force to the PID (F_max/m is
#: 71 m/s², a profile at that limit leaves the feedback loop no force at all).
DEFAULT_A_MAX: float = 30.0
#: Largest jerk, m/s³: a_max/j_max = 30 ms, one period of the first beam mode at its
#: lowest (34 Hz at l = 0.53 m): a jerk phase as long as the mode's period excites it
#: little (the usual rule for flexible axes).
DEFAULT_J_MAX: float = 1000.0

_P2P_TOL: float = 1e-12  # relative: a peak this close to its limit counts as reached


def _move_phases(d: float, v: float, a: float, j: float) -> tuple[list[float], float, float]:
    """Durations (s) of the 7 phases of a rest-to-rest move of length ``d`` > 0 (m) under
    the limits v, a, j, and the peak velocity and acceleration reached.

    Phases: jerk +j, 0, −j (acceleration), cruise, jerk −j, 0, +j (deceleration).  The
    peak acceleration is ``a_p = min(a, √(v j))``; the move reaches v when
    ``d ≥ v (v/a_p + a_p/j)``, else (no cruise) the peak velocity solves
    ``d = v_p (v_p/a + a/j)`` while ``v_p ≥ a²/j`` (i.e. ``d ≥ 2 a³/j²``), and
    otherwise a is not reached either: ``T_j = (d/2j)^{1/3}``, ``v_p = j T_j²``.
    """
    ap = a if v * j >= a * a else math.sqrt(v * j)
    vp = v
    d_acc = v * (v / ap + ap / j)  # accelerate to v and back to rest
    tv = (d - d_acc) / v if d >= d_acc else 0.0
    if d < d_acc:
        if d >= 2.0 * a ** 3 / j ** 2:
            ap = a
            c = a * a / j
            vp = 0.5 * (-c + math.sqrt(c * c + 4.0 * a * d))
        else:
            tj = (d / (2.0 * j)) ** (1.0 / 3.0)
            ap, vp = j * tj, j * tj * tj
    tj = ap / j
    tc = max(vp / ap - tj, 0.0)
    return [tj, tc, tj, tv, tj, tc, tj], vp, ap


@dataclass(frozen=True, slots=True)
class PointToPoint(PiecewiseLinear):
    """A jerk-limited point-to-point profile, exact piecewise cubic (:func:`point_to_point`).

    ``times`` are the knots (every phase boundary: jerk switches, start and end of every
    move and dwell) and ``values`` the positions there (m).  Segment ``k`` (between
    knots k and k+1) is ``p(τ) = p_k + v_k τ + a_k τ²/2 + j_k τ³/6``, τ = t − t_k, with
    ``coef[k] = (p_k, v_k, a_k, j_k)`` (m, m/s, m/s², m/s³).  p, v and a are continuous
    (to rounding); jerk jumps at the knots.  Each move ends exactly at its target at
    rest, and a dwell segment is ``(target, 0, 0, 0)``: r is bitwise constant during a
    dwell.  Before the first knot r is the start, after the last one the last target.
    ``notes``: the moves whose v_max or a_max could not be reached (short moves), with
    the peaks reached.
    """

    coef: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    notes: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        PiecewiseLinear.__post_init__(self)
        if self.coef.shape != (self.times.size - 1, 4):
            raise ParameterError("a point-to-point profile needs one coefficient row per "
                                 "segment")

    def _seg(self, t, side: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Segment index, τ (s) and the outside masks (before, after) at times t."""
        t = np.asarray(t, dtype=float)
        tk = self.times
        k = np.clip(np.searchsorted(tk, t, side=side) - 1, 0, tk.size - 2)
        tau = np.clip(t - tk[k], 0.0, tk[k + 1] - tk[k])
        return k, tau, t >= tk[-1]

    def __call__(self, t, side: str = "right") -> np.ndarray:
        """Position r(t), m (continuous: ``side`` changes nothing)."""
        k, tau, after = self._seg(t, "right")
        c = self.coef[k]
        p = c[..., 0] + tau * (c[..., 1] + tau * (0.5 * c[..., 2] + tau * (c[..., 3] / 6.0)))
        return np.where(after, self.values[-1], p)

    def velocity(self, t, side: str = "right") -> np.ndarray:
        """dr/dt, m/s."""
        k, tau, after = self._seg(t, "right")
        c = self.coef[k]
        v = c[..., 1] + tau * (c[..., 2] + tau * (0.5 * c[..., 3]))
        return np.where(after, 0.0, v)

    def acceleration(self, t, side: str = "right") -> np.ndarray:
        """d²r/dt², m/s² (continuous: ``side`` changes nothing)."""
        k, tau, after = self._seg(t, "right")
        c = self.coef[k]
        return np.where(after, 0.0, c[..., 2] + tau * c[..., 3])

    def jerk(self, t, side: str = "right") -> np.ndarray:
        """d³r/dt³, m/s³; at a knot the value after it (``side="right"``) or before it."""
        k, _tau, after = self._seg(t, side)
        t = np.asarray(t, dtype=float)
        before = t < self.times[0] if side == "right" else t <= self.times[0]
        out = np.where(after | before, 0.0, self.coef[k][..., 3])
        if side == "left":
            out = np.where(t == self.times[-1], self.coef[-1, 3], out)
        return out

    @property
    def jumps(self) -> np.ndarray:
        return np.zeros(0)

    def describe(self) -> dict:
        return {"kind": self.kind, **self.params, "notes": list(self.notes)}

    def total_variation(self, t_end: float) -> float:
        """Σ |Δr| over the knots in [0, t_end] (r is monotone between knots)."""
        tk = self.times
        grid = np.unique(np.concatenate([[0.0, t_end], tk[(tk > 0) & (tk < t_end)]]))
        return float(np.sum(np.abs(np.diff(self(grid)))))


def _check_limits(v_max, a_max, j_max, dwell, delay) -> tuple[float, ...]:
    return (_finite("v_max", v_max, positive=True), _finite("a_max", a_max, positive=True),
            _finite("j_max", j_max, positive=True), _finite("dwell", dwell, nonneg=True),
            _finite("delay", delay, nonneg=True))


def _p2p_targets(targets, stroke, count) -> list[float]:
    """The targets visited from 0 m: ``targets`` as given, or ``stroke, 0`` ``count`` times."""
    if (targets is None) == (stroke is None):
        raise ParameterError("a point-to-point profile needs either targets or a stroke")
    if targets is not None:
        out = [_finite(f"targets[{i}]", x) for i, x in enumerate(targets)]
        if not out:
            raise ParameterError("targets must list at least one position, m")
        return out
    s = _finite("stroke", stroke)
    if s == 0:
        raise ParameterError("stroke must be ≠ 0 m")
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
        raise ParameterError(f"count must be an integer >= 1, got {count!r}")
    return [s, 0.0] * int(count)


def point_to_point(targets=None, *, stroke: float | None = None, count: int = 1,
                   v_max: float = DEFAULT_V_MAX, a_max: float = DEFAULT_A_MAX,
                   j_max: float = DEFAULT_J_MAX, dwell: float = 0.1,
                   delay: float = 0.0) -> PointToPoint:
    """Jerk-limited (third-order, 7-phase S-curve) profile from 0 m through ``targets``.

    Parameters
    ----------
    targets : sequence of float, optional
        Positions visited in turn, m (the profile starts at rest at 0 m, where the
        loop starts).
    stroke : float, optional
        Instead of targets: back and forth ``0 → stroke → 0``, ``count`` times, m.
    count : int
        Number of back-and-forth cycles of a ``stroke``, ≥ 1.
    v_max, a_max, j_max : float
        Limits, m/s, m/s², m/s³ (> 0; defaults :data:`DEFAULT_V_MAX`, … with their
        reasons).
    dwell : float
        Time at rest at each target, s, ≥ 0 (default 0.1 s: a pick or a place takes
        tens of ms, plus the settling the move needs).
    delay : float
        Time at rest at 0 m before the first move, s, ≥ 0.

    Returns
    -------
    PointToPoint
        Each move starts and ends at rest; a move too short to reach v_max (or a_max)
        uses the reduced-velocity (reduced-acceleration) solution of
        :func:`_move_phases`, and says so in ``notes``.

    Examples
    --------
    >>> r = point_to_point([0.1], v_max=2.0, a_max=30.0, j_max=1000.0, dwell=0.1)
    >>> round(float(r(10.0)), 12), len(r.notes)
    (0.1, 1)
    """
    v, a, j, dw, de = _check_limits(v_max, a_max, j_max, dwell, delay)
    goals = _p2p_targets(targets, stroke, count)
    t, p = de, 0.0
    times, values, coef = [0.0], [0.0], []
    if de > 0:
        times.append(de)
        values.append(0.0)
        coef.append([0.0, 0.0, 0.0, 0.0])
    notes: list[str] = []
    for m, goal in enumerate(goals, start=1):
        d = goal - p
        if d != 0.0:
            durs, vp, ap = _move_phases(abs(d), v, a, j)
            sgn = math.copysign(1.0, d)
            missed = [f"{name} not reached (peak {peak:.4g} {unit} of {lim:g})"
                      for name, peak, lim, unit in (("v_max", vp, v, "m/s"),
                                                    ("a_max", ap, a, "m/s^2"))
                      if peak < lim * (1 - _P2P_TOL)]
            if missed:
                notes.append(f"move {m} ({p:g} -> {goal:g} m): " + ", ".join(missed))
            pk, vk, ak = p, 0.0, 0.0
            for dur, jk in zip(durs, (j, 0.0, -j, 0.0, -j, 0.0, j), strict=True):
                if dur <= 0.0:
                    continue
                coef.append([pk, vk, ak, sgn * jk])
                jj = sgn * jk
                pk, vk, ak = (pk + dur * (vk + dur * (0.5 * ak + dur * jj / 6.0)),
                              vk + dur * (ak + dur * 0.5 * jj), ak + dur * jj)
                t += dur
                times.append(t)
                values.append(pk)
            values[-1] = goal  # ends at rest on the target (the sum is exact to rounding)
            p = goal
        if dw > 0:
            coef.append([goal, 0.0, 0.0, 0.0])
            t += dw
            times.append(t)
            values.append(goal)
    if len(times) < 2:
        raise ParameterError("a point-to-point profile needs a move or a dwell")
    params = {"targets" if targets is not None else "stroke":
              goals if targets is not None else float(stroke),
              **({"count": int(count)} if targets is None else {}),
              "v_max": v, "a_max": a, "j_max": j, "dwell": dw, "delay": de}
    return PointToPoint(_ro(times), _ro(values), "point_to_point", params, _ro(coef),
                        tuple(notes))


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
