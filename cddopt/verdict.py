"""Stage 7 — the verdict on one design: would a control engineer sign it?

A design "meets TV2 ≤ 2" (the paper's limit, docs/model.md §4) only when *every* condition
below holds; otherwise the verdict names the first condition that fails, in this
order:

1. **stable** — the closed loop is stable (frozen-length poles and the time run);
2. **a position loop** — the proportional gain gives the rigid moving mass m a
   rigid-body P frequency ``f_p = √(K_P/m) / 2π`` (not a loop bandwidth: the loop's is
   its crossover) of at least ``min_bandwidth_hz`` (default 0.5 Hz: a loop slower than
   that cannot position the axis within the 0.2 s moves of the paper's pulse train;
   K_P ≈ 0 is a velocity servo, which is never recommended).  For an LPV PID the
   smallest K_P over the length range counts;
3. **robust** — the drive's loop (sampling, delay, current loop and filters,
   :mod:`cddopt.loop_metrics`) is stable with ``M_S = max |1/(1 + L)| ≤ ms_limit``
   (default 2, the usual 6 dB modulus margin) at every length of the frozen grid.
   Judged before the time-domain conditions: those are met on one model of the plant
   and one trajectory, and a loop that an error of 6 dB in its gain or a phase error
   of 29° can destabilise is not one to sign whatever its response on the model;
4. **reaches the reference** — at the end of every plateau of r (just before the next
   jump of the reference, and at the end of the run) the gripper is within
   ``reach_tolerance`` (default 2 %, the usual settling band) of the stroke from the
   reference, and ``TV2 ≥ 1 − 2·reach_tolerance`` (a response that covers each
   stroke to within the band has at least that total variation; a TV well below 1
   means the output never got there);
5. **within the force limit** — the peak motor force is at most the motor's limit
   (always true in a run that saturates F_m at that limit; when the study sets no
   limit the force is reported but cannot be checked, and the verdict says so);
6. **TV2 ≤ tv_limit** (default 2).

Pure: plain numbers in, a frozen :class:`Verdict` out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "beyond",
    "DEFAULT_MIN_BANDWIDTH_HZ",
    "DEFAULT_MS_LIMIT",
    "DEFAULT_REACH_TOLERANCE",
    "DEFAULT_SETTLE_BAND",
    "DEFAULT_TV_LIMIT",
    "Verdict",
    "end_of_move_error",
    "judge",
    "robustness_problem",
    "rigid_p_frequency_hz",
]

#: The paper's limit on TV2 (M_T < 2 ⇒ GM ≥ 1.5, PM ≥ 29°).
DEFAULT_TV_LIMIT: float = 2.0
#: Band around the reference a move must reach, as a fraction of the stroke (the usual
#: 2 % settling band).
DEFAULT_REACH_TOLERANCE: float = 0.02
#: How the problem of a design that does not reach the reference begins.
REACH_PROBLEM: str = "does not reach the reference"
#: What the tables add to it when none of the run's controllers for that beam reaches the
#: reference (``benchmarks/cross_gains.py`` also tries the other beams' gains).
NONE_REACHES: str = "no controller of this run for this beam reaches it"
#: How the one problem that leaves a design credible (:attr:`Verdict.credible`) begins.
TV2_PROBLEM: str = "TV2 = "
#: Settle band of a move, m: the gripper has settled when it stays within this distance
#: of the move's target.  50 µm: the placement accuracy of a chip shooter (±50 µm at
#: 3σ for 0402 chips on machines of this class); a head that is still further off than
#: that cannot place.  Reported (settle times), not judged: the verdict's condition is
#: ``reach_tolerance``.
DEFAULT_SETTLE_BAND: float = 50e-6
#: Smallest rigid-body P frequency √(K_P/m)/2π that counts as a position loop, Hz (a
#: period of 2 s: slower than the whole pulse train of the paper's study).
DEFAULT_MIN_BANDWIDTH_HZ: float = 0.5
#: Largest M_S = max |1/(1 + L)| of a robust loop: 2, the usual 6 dB modulus margin
#: (|1 + L| ≥ 1/2 everywhere ⇒ GM ≥ 2, PM ≥ 29°; Åström & Murray §12.2).
DEFAULT_MS_LIMIT: float = 2.0


def rigid_p_frequency_hz(kp: float, moving_mass: float) -> float:
    """``√(K_P/m) / 2π`` (Hz): the undamped natural frequency of a rigid mass m (kg)
    under a proportional position gain K_P (N/m); 0 for K_P ≤ 0.  Not the loop's
    bandwidth (that is the crossover of L, :mod:`cddopt.loop_metrics`): the rigid-body
    P frequency of the proportional term alone.

    Examples
    --------
    >>> round(rigid_p_frequency_hz(28.0 * (2 * math.pi * 30.0) ** 2, 28.0), 9)
    30.0
    """
    if not (moving_mass > 0 and math.isfinite(moving_mass)):
        raise ValueError(f"moving_mass must be > 0 kg, got {moving_mass!r}")
    if not math.isfinite(kp):
        return math.inf if kp > 0 else 0.0
    return math.sqrt(kp / moving_mass) / (2 * math.pi) if kp > 0 else 0.0


def end_of_move_error(r: np.ndarray, y: np.ndarray) -> float:
    """Largest ``|r − y|`` at the end of a plateau of r, as a fraction of the stroke.

    The plateau ends are the samples just before each change of r (a jump of a step or
    pulse train) and the last sample; the stroke is the range of r and of the rest
    position ``y[0]`` the run starts from (so a step at t = 0 counts).
    For a reference without plateaus (a ramp that never stops) only the last sample
    counts.

    Examples
    --------
    A pulse 0 → 1 → 0 that reaches 0.9 before falling back:

    >>> r = np.array([0.0, 1, 1, 1, 0, 0])
    >>> y = np.array([0.0, 0.3, 0.7, 0.9, 0.4, 0.01])
    >>> round(end_of_move_error(r, y), 6)
    0.1
    """
    r = np.asarray(r, dtype=float)
    y = np.asarray(y, dtype=float)
    # the run starts at rest at y[0]: a step at t = 0 moves from there
    span = np.concatenate([r, y[:1]])
    stroke = float(np.max(span) - np.min(span)) if r.size else 0.0
    if r.size < 2 or stroke <= 0:
        return math.inf
    change = np.nonzero(np.diff(r) != 0.0)[0]
    # the sample before a change ends a plateau if r was constant on the sample before it
    ends = [k for k in change if k >= 1 and r[k] == r[k - 1]]
    ends.append(r.size - 1)
    err = np.abs(r[ends] - y[ends])
    if not np.all(np.isfinite(err)):
        return math.inf
    return float(np.max(err)) / stroke


#: How the problem of a design that is not robust begins.
ROBUST_PROBLEM: str = "not robust"


def beyond(value: float, limit: float, digits: int = 3) -> str:
    """``value`` with the fewest significant digits (at least ``digits``) that print it
    apart from ``limit``: a verdict that says "TV2 = 2 > 2" for 2.0007 reads as a
    contradiction.

    Examples
    --------
    >>> beyond(2.0007, 2.0), beyond(2.34, 2.0), beyond(1.9996, 2.0)
    ('2.001', '2.34', '1.9996')
    """
    for d in range(digits, 18):
        text = f"{value:.{d}g}"
        if not math.isfinite(value) or float(text) != limit:
            return text
    return repr(value)


def robustness_problem(m_s: float | None, m_s_length: float | None,
                       frozen_stable: bool | None, ms_limit: float = DEFAULT_MS_LIMIT
                       ) -> str | None:
    """The "robust" condition in words, or None when it holds (or was not computed).

    Examples
    --------
    >>> robustness_problem(1.4, 0.33, True) is None
    True
    >>> robustness_problem(1.4, 0.33, False)
    'not robust (the loop of the drive is unstable at a frozen length)'
    """
    if frozen_stable is not None and not frozen_stable:
        return f"{ROBUST_PROBLEM} (the loop of the drive is unstable at a frozen length)"
    if m_s is None:
        return None
    if not m_s <= ms_limit:  # NaN fails too
        where = f" at l = {m_s_length:.3g} m" if m_s_length is not None and math.isfinite(
            m_s_length) else ""
        return f"{ROBUST_PROBLEM} (M_S = {beyond(m_s, ms_limit)} > {ms_limit:g}{where})"
    return None


@dataclass(frozen=True, slots=True)
class Verdict:
    """Outcome of :func:`judge`.

    Attributes
    ----------
    meets : bool
        The design meets ``TV2 ≤ tv_limit`` and every credibility condition.
    label : str
        One line: ``"meets TV2 ≤ 2"`` or the first failed condition, in words.
    problems : tuple of str
        Every failed condition, in the order of the module notes.
    notes : tuple of str
        What could not be checked (e.g. no force limit given).
    """

    meets: bool
    label: str
    problems: tuple[str, ...]
    notes: tuple[str, ...] = ()

    @property
    def credible(self) -> bool:
        """A design a machine could run: it fails, at most, the TV2 limit itself."""
        return all(p.startswith(TV2_PROBLEM) for p in self.problems)

    def as_dict(self) -> dict:
        return {"meets": self.meets, "label": self.label, "problems": list(self.problems),
                "notes": list(self.notes)}


def judge(*, stable: bool, tv2: float, end_of_move: float, peak_force: float,
          force_limit: float | None, p_frequency_hz: float,
          m_s: float | None = None, m_s_length: float | None = None,
          frozen_stable: bool | None = None,
          tv_limit: float = DEFAULT_TV_LIMIT,
          reach_tolerance: float = DEFAULT_REACH_TOLERANCE,
          min_bandwidth_hz: float = DEFAULT_MIN_BANDWIDTH_HZ,
          ms_limit: float = DEFAULT_MS_LIMIT) -> Verdict:
    """Verdict on one design (module notes).

    Parameters
    ----------
    stable : bool
    tv2 : float
        TV of the gripper / TV of the reference, –.
    end_of_move : float
        :func:`end_of_move_error` of the gripper, fraction of the stroke.
    peak_force : float
        max |F_m|, N.
    force_limit : float or None
        The motor's limit, N; ``None``: not given.
    p_frequency_hz : float
        Smallest :func:`rigid_p_frequency_hz` over the length range, Hz.
    m_s : float or None
        Largest M_S of the drive's loop over the frozen lengths; None: not computed (the
        verdict notes that robustness was not checked).
    m_s_length : float or None
        Where it occurs, m (reported).
    frozen_stable : bool or None
        The drive's loop is stable at every frozen length (None: not computed).
    tv_limit, reach_tolerance, min_bandwidth_hz, ms_limit : float
        Module constants by default.

    Examples
    --------
    An axis that never moves has TV2 = 0 ≤ 2, and still does not meet the limit:

    >>> judge(stable=True, tv2=0.0, end_of_move=1.0, peak_force=0.0, force_limit=2000.0,
    ...       p_frequency_hz=0.0).label
    'no position loop (rigid-body P frequency 0 Hz < 0.5 Hz)'

    A loop with less than 6 dB modulus margin is not robust, whatever its response:

    >>> judge(stable=True, tv2=1.1, end_of_move=0.0, peak_force=10.0, force_limit=2000.0,
    ...       p_frequency_hz=20.0, m_s=2.6, m_s_length=0.43, frozen_stable=True).label
    'not robust (M_S = 2.6 > 2 at l = 0.43 m)'
    """
    problems: list[str] = []
    notes: list[str] = []
    if not stable:
        problems.append("unstable")
    # a loop on the tuner's box floor (the same 0.5 Hz, reached through exp and sin)
    # lands within rounding of the limit: 1e-9 relative keeps that from deciding
    if not p_frequency_hz >= min_bandwidth_hz * (1 - 1e-9):
        problems.append(f"no position loop (rigid-body P frequency {p_frequency_hz:.3g} Hz "
                        f"< {min_bandwidth_hz:g} Hz)")
    robust = robustness_problem(m_s, m_s_length, frozen_stable, ms_limit)
    if robust is not None:
        problems.append(robust)
    elif m_s is None:
        notes.append("drive-loop margins not computed: robustness not checked")
    tv_floor = 1.0 - 2.0 * reach_tolerance
    if stable:
        if not end_of_move <= reach_tolerance:
            problems.append(f"{REACH_PROBLEM} (end-of-move error "
                            f"{100 * end_of_move:.3g} % of the stroke > "
                            f"{100 * reach_tolerance:g} %)")
        elif not tv2 >= tv_floor:
            problems.append(f"{REACH_PROBLEM} (TV2 = {beyond(tv2, tv_floor)} < {tv_floor:g})")
    if force_limit is None:
        notes.append(f"no force limit given: peak force {peak_force:.4g} N not checked")
    elif not peak_force <= force_limit * (1 + 1e-9):
        problems.append(f"peak force {peak_force:.4g} N exceeds the limit {force_limit:g} N")
    if stable and not tv2 <= tv_limit:
        problems.append(f"{TV2_PROBLEM}{beyond(tv2, tv_limit)} > {tv_limit:g}")
    meets = not problems
    label = f"meets TV2 ≤ {tv_limit:g}" if meets else problems[0]
    if meets and notes:
        label += f" ({notes[0]})"
    return Verdict(meets, label, tuple(problems), tuple(notes))
