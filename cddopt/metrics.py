"""Stage 5e — simulation results and performance metrics.

Time-domain metrics (docs/model.md §4), all computed on the output grid of the result:

* **TV** of a response y sampled at t_0 … t_N (y(t_0) = 0, at rest):
  ``TV(y) = Σ_k |y_{k+1} − y_k| / TV(r)`` where TV(r) is the exact total variation of
  the reference over [0, T] including its jump at t = 0 (1 for a unit step, 2·count·A
  for a pulse train).  TV1 uses the encoder ``x_m − x_c``, TV2 the gripper ``x_g``.
  Ideal: 1.  The output grid must resolve the oscillations that matter; the default
  output period is 0.1 ms (10 kHz, ≥ 8 samples per period of the fastest beam mode
  of the catalogue below 1.3 kHz).
* **overshoot** — ``max_t (y − r_final)·sign(A) / |A|`` after the last reference jump,
  A the size of that jump (fraction; 0 if the response never exceeds the final value).
* **settling time (2 %)** — time from the last reference jump until y stays within
  ``0.02 |A|`` of the final reference value; ``inf`` if it never settles in the run.
* **move-and-settle time** (:func:`move_settle_times`) — the moves are found from the
  sampled reference: a *plateau* is a maximal run of samples of exactly constant r, a
  *move* is what leads into a plateau (a jump, or the samples of a ramp or profile
  between two plateaus; the run starts at rest at y(t_0), so r(t_0) ≠ y(t_0) is a move
  at t_0).  A move starts at the last sample of the plateau before it (a ramp) or at
  its first changed sample (a jump of one sample).  Its settle time is the time from
  that start until y stays within ``band`` (m) of the move's target (the plateau's r)
  for the rest of the plateau: the first sample from which it stays inside, so the
  answer is late by less than one output period; NaN if y is outside the band at the
  plateau's last sample ("never settles" before the next move starts).
* **RMS gripper error** — ``sqrt(mean((r − x_g)²))`` over the grid, m.
* **peak force** — ``max |F_m|``, N.
* **saturated fraction** — fraction of the output samples at which the motor force is
  at its limit, ``|F_m| ≥ (1 − 1e-9) F_max`` (the 1e-9 absorbs the rounding of the
  clip); 0 when the run had no force limit.

Frequency-domain metrics of a frozen-length loop (:func:`frozen_loop_metrics`): the
loop ``L(s) = C(s) P(s)`` broken at the controller output, P the transfer F_m → encoder;
gain margin GM and phase margin PM by python-control ``stability_margins``,
``M_S = max |1/(1 + L)|`` and ``M_T = max |L/(1 + L)|`` over a dense frequency grid,
the closed-loop poles, and the bound ``M_T ≤ TV ≤ (2n + 1)·M_T`` (paper eq. 16, n the
order of the complementary sensitivity T = L/(1 + L)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from cddopt.errors import ParameterError

__all__ = [
    "FrozenLoopMetrics",
    "MoveSettle",
    "SimResult",
    "TimeMetrics",
    "frozen_loop_metrics",
    "loop_margins",
    "move_settle_times",
    "plateaus",
    "overshoot",
    "settling_time",
    "time_metrics",
    "total_variation",
]


def _ro(a) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, slots=True)
class SimResult:
    """One closed-loop simulation on its output grid (all arrays shape (n_out,)).

    Attributes
    ----------
    t : ndarray
        Output times, s (uniform, t[0] = 0, t[-1] = duration).
    r, l : ndarray
        Reference position (m, right-continuous value) and free length (m).
    x_m, x_c, x_g : ndarray
        Motor, carriage and gripper positions, m.
    encoder : ndarray
        ``x_m − x_c``, m.
    F_m : ndarray
        Motor force, N.
    stable : bool
        False if the run diverged, the closed loop frozen at a length of the run has a
        pole in the right half-plane, or the fixed step is unstable for the loop.
    reason : str
        Empty when stable, otherwise why not.  After a divergence the arrays hold the
        last recorded finite value (never NaN), so residuals stay finite.
    reference_tv : float
        Exact total variation of r over the run (m), the TV normaliser.
    reference_jump_time : float
        Time of the last jump of r (s), start of the settling-time window.
    reference_jump : float
        Size of that jump (m).
    solver : str
        ``"fast"``, ``"reference"`` or ``"cosim"``.
    info : dict
        Solver settings and counts (step, number of steps, …).
    force_limit : float or None
        F_max the run used, N (``None``: no saturation).
    z_i : ndarray or None
        Integral state of the PID, ``∫ e dt`` while not clamped by the anti-windup
        (m s); ``None`` if the solver did not record it.
    """

    t: np.ndarray
    r: np.ndarray
    l: np.ndarray
    x_m: np.ndarray
    x_c: np.ndarray
    x_g: np.ndarray
    encoder: np.ndarray
    F_m: np.ndarray
    stable: bool
    reason: str
    reference_tv: float
    reference_jump_time: float
    reference_jump: float
    solver: str = ""
    info: dict = field(default_factory=dict)
    force_limit: float | None = None
    z_i: np.ndarray | None = None

    @property
    def gripper_error(self) -> np.ndarray:
        """Residual of the tuning problem, ``r − x_g`` (m), paper eq. 17."""
        return self.r - self.x_g

    def metrics(self) -> TimeMetrics:
        """Time-domain metrics of this run (module notes)."""
        return time_metrics(self)


def total_variation(y: np.ndarray, reference_tv: float = 1.0) -> float:
    """``Σ |y_{k+1} − y_k| / reference_tv`` (docs/model.md §4).

    Examples
    --------
    A response that overshoots to 1.2 and settles at 1 has TV = 1.4:

    >>> total_variation(np.array([0.0, 1.2, 1.0]))
    1.4
    """
    if not (math.isfinite(reference_tv) and reference_tv > 0):
        raise ParameterError(f"reference_tv must be > 0, got {reference_tv!r}")
    y = np.asarray(y, dtype=float)
    return float(np.round(np.sum(np.abs(np.diff(y))) / reference_tv, 15))


def overshoot(t: np.ndarray, y: np.ndarray, final: float, jump: float,
              jump_time: float = 0.0) -> float:
    """Largest excursion beyond ``final`` after ``jump_time``, as a fraction of |jump|."""
    if jump == 0:
        return 0.0
    sel = np.asarray(t) >= jump_time
    ex = (np.asarray(y)[sel] - final) * math.copysign(1.0, jump)
    return float(max(ex.max(initial=0.0), 0.0) / abs(jump))


def settling_time(t: np.ndarray, y: np.ndarray, final: float, jump: float,
                  jump_time: float = 0.0, band: float = 0.02) -> float:
    """Time after ``jump_time`` (s) from which |y − final| ≤ band·|jump| to the end.

    Returns ``inf`` if y is outside the band at the last sample, 0 if never outside.
    """
    t = np.asarray(t)
    y = np.asarray(y)
    sel = t >= jump_time
    tt, err = t[sel], np.abs(y[sel] - final)
    tol = band * abs(jump) if jump != 0 else band
    out = np.nonzero(err > tol)[0]
    if out.size == 0:
        return 0.0
    if out[-1] == tt.size - 1:
        return math.inf
    return float(tt[out[-1] + 1] - jump_time)


def plateaus(r: np.ndarray) -> list[tuple[int, int]]:
    """``(first, last)`` sample indices of every plateau of r: a maximal run of at least
    two samples of exactly the same value (module notes).

    Examples
    --------
    >>> plateaus(np.array([0.0, 0, 1, 1, 1, 0.5, 0.2, 0.2]))
    [(0, 1), (2, 4), (6, 7)]
    """
    r = np.asarray(r, dtype=float)
    if r.size < 2:
        return []
    same = np.diff(r) == 0.0
    # runs of True in ``same``: samples k..k+1 equal; a plateau spans first..last+1
    edges = np.diff(np.concatenate([[0], same.astype(np.int8), [0]]))
    starts = np.nonzero(edges == 1)[0]
    stops = np.nonzero(edges == -1)[0]
    return [(int(a), int(b)) for a, b in zip(starts, stops, strict=True)]


@dataclass(frozen=True, slots=True)
class MoveSettle:
    """The moves of a run and the settle time of each (:func:`move_settle_times`).

    Attributes
    ----------
    start : ndarray
        Start of each move, s.
    target : ndarray
        Its target (the value of r on the plateau it leads into), m.
    settle_time : ndarray
        Time from the start until the output stays inside the band for the rest of the
        plateau, s; NaN: it never settles before the next move (or the end of the run).
    band : float
        The band, m.
    """

    start: np.ndarray
    target: np.ndarray
    settle_time: np.ndarray
    band: float

    @property
    def n_moves(self) -> int:
        return int(self.settle_time.size)

    @property
    def n_never(self) -> int:
        """Moves that never settle."""
        return int(np.count_nonzero(np.isnan(self.settle_time)))

    @property
    def worst(self) -> float:
        """Longest settle time, s; NaN if any move never settles (or there is no move)."""
        if self.n_moves == 0 or self.n_never:
            return math.nan
        return float(np.max(self.settle_time))

    @property
    def mean(self) -> float:
        """Mean settle time over all moves, s; NaN if any never settles (or no move)."""
        if self.n_moves == 0 or self.n_never:
            return math.nan
        return float(np.mean(self.settle_time))

    def summary(self) -> dict[str, float]:
        """The scalar metrics of a design: ``settle_time_worst``, ``settle_time_mean``
        (s, NaN when a move never settles), ``settle_moves``, ``settle_never`` (counts)."""
        return {"settle_time_worst": self.worst, "settle_time_mean": self.mean,
                "settle_moves": float(self.n_moves), "settle_never": float(self.n_never)}


def move_settle_times(t: np.ndarray, r: np.ndarray, y: np.ndarray, band: float
                      ) -> MoveSettle:
    """Settle time of every move of ``r`` for the output ``y`` (module notes).

    Parameters
    ----------
    t, r, y : ndarray, shape (n,)
        Output times (s), reference and output (m), on the same grid.
    band : float
        Half-width of the band around each target, m, > 0.

    Examples
    --------
    A step at t = 0 to 1 (from rest at 0) followed by a return to 0 at t = 4:

    >>> t = np.arange(8.0)
    >>> r = np.array([1.0, 1, 1, 1, 0, 0, 0, 0])
    >>> y = np.array([0.0, 0.5, 0.95, 1.0, 0.9, 0.3, 0.2, 0.25])
    >>> m = move_settle_times(t, r, y, band=0.1)
    >>> m.settle_time.tolist()     # 2 s; the second move never settles
    [2.0, nan]
    >>> m.n_never, m.worst
    (1, nan)
    """
    if not (isinstance(band, (int, float)) and math.isfinite(band) and band > 0):
        raise ParameterError(f"settle band must be > 0 m, got {band!r}")
    t = np.asarray(t, dtype=float)
    r = np.asarray(r, dtype=float)
    y = np.asarray(y, dtype=float)
    starts, targets, times = [], [], []
    prev_last = None  # last sample of the plateau before (None: the rest at y[0])
    for first, last in plateaus(r):
        if prev_last is None:
            if first == 0 and r[0] == y[0]:
                prev_last = last  # the run starts at rest on its first plateau: no move
                continue
            # a move from the rest at y[0]: a jump at t_0, or a ramp from t_0
            t_start = t[0]
        elif first == prev_last + 1:
            t_start = t[first]  # a jump: r already has the new value at this sample
        else:
            t_start = t[prev_last]  # a ramp: r leaves the plateau after its last sample
        prev_last = last
        err = np.abs(y[first:last + 1] - r[first])
        out = np.nonzero(~(err <= band))[0]  # NaN counts as outside
        if out.size == 0:
            settled = t[first] - t_start
        elif out[-1] == last - first:
            settled = math.nan
        else:
            settled = t[first + out[-1] + 1] - t_start
        starts.append(t_start)
        targets.append(r[first])
        times.append(settled)
    return MoveSettle(_ro(starts), _ro(targets), _ro(times), float(band))


@dataclass(frozen=True, slots=True)
class TimeMetrics:
    """Time-domain metrics of one run (module notes for the definitions)."""

    tv1: float
    tv2: float
    overshoot_encoder: float
    overshoot_gripper: float
    settling_time_encoder: float
    settling_time_gripper: float
    rms_gripper_error: float
    peak_force: float
    saturated_fraction: float = 0.0

    def as_dict(self) -> dict[str, float]:
        return {k: getattr(self, k) for k in self.__slots__}


def time_metrics(res: SimResult) -> TimeMetrics:
    """Metrics TV1, TV2, overshoot, 2 % settling time, RMS gripper error, peak force,
    saturated fraction."""
    final = float(res.r[-1])
    fmax = res.force_limit
    sat = (float(np.mean(np.abs(res.F_m) >= (1.0 - 1e-9) * fmax))
           if fmax is not None else 0.0)
    jt, jump = res.reference_jump_time, res.reference_jump
    return TimeMetrics(
        tv1=total_variation(res.encoder, res.reference_tv),
        tv2=total_variation(res.x_g, res.reference_tv),
        overshoot_encoder=overshoot(res.t, res.encoder, final, jump, jt),
        overshoot_gripper=overshoot(res.t, res.x_g, final, jump, jt),
        settling_time_encoder=settling_time(res.t, res.encoder, final, jump, jt),
        settling_time_gripper=settling_time(res.t, res.x_g, final, jump, jt),
        rms_gripper_error=float(np.sqrt(np.mean((res.r - res.x_g) ** 2))),
        peak_force=float(np.max(np.abs(res.F_m))),
        saturated_fraction=sat,
    )


# --------------------------------------------------------------------------- frozen loop
@dataclass(frozen=True, slots=True)
class FrozenLoopMetrics:
    """Frequency-domain metrics of the loop frozen at one length.

    Attributes
    ----------
    length : float
        m.
    poles : ndarray of complex
        Closed-loop poles, rad/s.
    stable : bool
        All poles in the open left half-plane.
    gain_margin : float
        GM, the factor by which the loop gain may *rise* before instability (linear;
        the smallest |L|⁻¹ at a phase crossover with |L| < 1; ``inf`` if none).
    gain_reduction_margin : float
        The factor by which it may *fall* (the largest |L|⁻¹ < 1 at a phase crossover:
        a PID on a double integrator is conditionally stable; 0 if none).
    phase_margin_deg : float
        PM, degrees.
    crossover_freq_hz : float
        Gain crossover frequency of L, Hz.
    m_s, m_t : float
        Peaks of |S| and |T| on the frequency grid.
    order : int
        n, order of the closed-loop realisation of T (states of the encoder loop).
    """

    length: float
    poles: np.ndarray
    stable: bool
    gain_margin: float
    gain_reduction_margin: float
    phase_margin_deg: float
    crossover_freq_hz: float
    m_s: float
    m_t: float
    order: int

    def tv_bound_check(self, tv: float) -> dict:
        """The paper's check ``M_T ≤ TV ≤ (2n + 1) M_T`` (eq. 16) for a step-response TV.

        M_T is the peak of T = L/(1 + L), the transfer r → y of the PID on the error
        (set-point weights b = c = 1).  With b or c < 1 the step response is that of
        another transfer (same poles, other zeros), and the check does not apply to it.
        """
        lo, hi = self.m_t, (2 * self.order + 1) * self.m_t
        return {"m_t": self.m_t, "tv": tv, "order": self.order, "lower": lo, "upper": hi,
                "lower_ok": bool(tv >= lo * (1 - 1e-6)), "upper_ok": bool(tv <= hi)}

    def as_dict(self) -> dict:
        return {"length": self.length, "stable": self.stable,
                "gain_margin": self.gain_margin,
                "gain_reduction_margin": self.gain_reduction_margin,
                "phase_margin_deg": self.phase_margin_deg,
                "crossover_freq_hz": self.crossover_freq_hz, "m_s": self.m_s,
                "m_t": self.m_t, "order": self.order,
                "poles_real": self.poles.real, "poles_imag": self.poles.imag}


#: Gain margins above this factor (120 dB) are rounding-level crossovers: reported as inf.
GM_NOISE_FLOOR: float = 1e6


def loop_margins(L) -> dict[str, float]:
    """Margins of a loop gain ``L`` (python-control LTI system), the one definition the
    tables and the figures use.

    A PID on a double integrator is conditionally stable: the phase crosses −180° below
    the gain crossover too, where *lowering* the gain destabilises.  ``gm`` is the margin
    of a gain *increase* (the smallest 1/|L| > 1 at a phase crossover; the one
    M_T < 2 ⇒ GM ≥ 1.5 speaks of), ``gm_reduction`` that of a decrease (the largest
    1/|L| < 1; 0 if none).  A crossover where |L| < 1e-6 (GM > 120 dB) lies at the
    rounding level of the realisation: no usable margin, counted as none (inf).

    Returns
    -------
    dict
        ``gm``, ``w_gm`` (rad/s, nan if none), ``gm_reduction``, ``w_gm_reduction``,
        ``pm_deg`` (the smallest phase margin, inf if |L| never crosses 1) and ``w_gc``
        (its gain crossover, rad/s, nan if none).
    """
    import control

    _, pm, _, _, wgc, _ = control.stability_margins(L, returnall=False)
    gms, _, _, wpcs, _, _ = control.stability_margins(L, returnall=True)
    gms = np.atleast_1d(np.asarray(gms, dtype=float))
    wpcs = np.atleast_1d(np.asarray(wpcs, dtype=float))
    keep = np.isfinite(gms) & (gms > 0) & (gms < GM_NOISE_FLOOR)
    gms, wpcs = gms[keep], wpcs[keep]
    up, down = gms > 1.0, gms < 1.0
    iu = int(np.argmin(np.where(up, gms, np.inf))) if np.any(up) else -1
    idn = int(np.argmax(np.where(down, gms, -np.inf))) if np.any(down) else -1
    return {"gm": float(gms[iu]) if iu >= 0 else math.inf,
            "w_gm": float(wpcs[iu]) if iu >= 0 else math.nan,
            "gm_reduction": float(gms[idn]) if idn >= 0 else 0.0,
            "w_gm_reduction": float(wpcs[idn]) if idn >= 0 else math.nan,
            "pm_deg": float(pm) if pm is not None and np.isfinite(pm) else math.inf,
            "w_gc": float(wgc) if wgc is not None and np.isfinite(wgc) else math.nan}


def frozen_loop_metrics(A_cl: np.ndarray, plant_ss: tuple, controller_ss: tuple,
                        length: float, freq_hz: np.ndarray | None = None
                        ) -> FrozenLoopMetrics:
    """GM, PM, M_S, M_T and poles of a frozen loop (python-control).

    Parameters
    ----------
    A_cl : ndarray, shape (n, n)
        Closed-loop state matrix (its eigenvalues are the poles).
    plant_ss : tuple (A, B, C, D)
        F_m (N) → encoder (m) of the frozen plant.
    controller_ss : tuple (A, B, C, D)
        e (m) → F_m (N) of the frozen PID (:func:`cddopt.controllers.pid_state_space`).
    length : float
        Free length, m (reported).
    freq_hz : ndarray, optional
        Grid for M_S and M_T; default 6000 log-spaced points over 0.01 Hz – 20 kHz.
    """
    import control

    freq_hz = np.geomspace(1e-2, 2e4, 6000) if freq_hz is None else np.asarray(freq_hz)
    P = control.ss(*[np.atleast_2d(np.asarray(m, float)) for m in plant_ss])
    Ac, Bc, Cc, Dc = controller_ss
    Cs = control.ss(np.asarray(Ac, float), np.asarray(Bc, float).reshape(-1, 1),
                    np.asarray(Cc, float).reshape(1, -1), np.array([[float(Dc)]]))
    L = control.series(Cs, P)
    omega = 2 * math.pi * freq_hz
    Lj = np.asarray(L(1j * omega)).ravel()
    S = 1.0 / (1.0 + Lj)
    T = Lj * S
    mg = loop_margins(L)
    gm, gm_down, pm, wgc = mg["gm"], mg["gm_reduction"], mg["pm_deg"], mg["w_gc"]
    poles = np.linalg.eigvals(A_cl)
    return FrozenLoopMetrics(
        length=float(length),
        poles=poles,
        stable=bool(np.all(poles.real < 0)),
        gain_margin=gm,
        gain_reduction_margin=gm_down,
        phase_margin_deg=pm,
        crossover_freq_hz=wgc / (2 * math.pi),
        m_s=float(np.max(np.abs(S))),
        m_t=float(np.max(np.abs(T))),
        order=int(L.nstates),
    )
