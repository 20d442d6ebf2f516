"""The servo drive between the PID and the motor: sampling, delay, filters, current loop.

A position loop of this machine class runs in a digital drive (docs/model.md §3): the
encoder is read every sample period T_s, the PID and its filters are computed, and the
force command is applied ``delay_samples`` samples later (the computation delay) and
held (zero-order hold) until the next update.  The force reaches the axis through the
current (force) loop, a low-pass of given bandwidth.  This module holds the drive's
parameters (:class:`Drive`) and the realisations of its linear blocks as plain arrays
``(A, B, C, D)`` for the simulation kernels and the loop metrics; it simulates nothing.

The signal path, from the PID output F_u to the force on the axis F_m::

    F_u ─▶ low-pass ─▶ notch 1 ─▶ … ─▶ notch n ─▶ z^(−d) ─▶ ZOH ─▶ current loop ─▶ F_m
          └────────── filter chain (sampled) ──────────┘  delay     (continuous)

Sections (each a continuous transfer function of s, the reference design of the block):

* low-pass (second order):  ``ω_f² / (s² + 2 ζ_f ω_f s + ω_f²)``, ω_f = 2π ``freq_hz``,
  ζ_f = ``damping``;
* notch:  ``(s² + 2 ζ_z ω_n s + ω_n²) / (s² + 2 ζ_p ω_n s + ω_n²)``, ω_n = 2π f_n,
  ζ_p = ``width_damping``, ζ_z = ζ_p · 10^(−depth_db/20).  |N(jω_n)| = ζ_z/ζ_p, i.e.
  the gain at the centre is −``depth_db`` dB; for a deep notch the band where
  |N| < 1/√2 is ``ω_n (√(1 + ζ_p²) ± ζ_p)``, of width 2 ζ_p ω_n.  A *scheduled* notch
  sits at the first mode of the LPV model at the current length (:func:`first_mode_hz`),
  the notch analogue of the LPV PID;
* current loop:  ``ω_c / (s + ω_c)`` (order 1) or ``ω_c² / (s² + √2 ω_c s + ω_c²)``
  (order 2, Butterworth), ω_c = 2π ``current_loop_bandwidth_hz``: in both the −3 dB
  frequency is the bandwidth.

Discretisation (:func:`discretise_section`): ``"tustin"`` maps s = K (z − 1)/(z + 1)
with the prewarp K = ω₀ / tan(ω₀ T_s / 2) at the section's own frequency (the notch
centre, the low-pass corner), so that a digital notch keeps its centre and its depth
exactly — the way drives implement them; ``"zoh"`` is the step-invariant transform
(the current loop, a continuous block driven by the held command, in the sampled
loop's plant).  A continuous drive (``sample_period=None``) has no delay: the delay is
a whole number of samples.

References
----------
G. F. Franklin, J. D. Powell, M. Workman, *Digital Control of Dynamic Systems*, 3rd ed.,
§6.3 (Tustin with prewarping), §4.3.3 (ZOH equivalent).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np

from cddopt.errors import ParameterError

__all__ = [
    "BUTTERWORTH_DAMPING",
    "Discretisation",
    "Drive",
    "LowPass",
    "Notch",
    "Section",
    "canonical_realisation",
    "StateSpace",
    "current_loop_section",
    "current_loop_ss",
    "delay_ss",
    "discretise_section",
    "filter_chain_ss",
    "filter_sections",
    "first_mode_hz",
    "frequency_response",
    "lowpass_section",
    "notch_coefficients",
    "notch_section",
    "series",
    "tustin_biquad",
    "zoh_equivalent",
]

Discretisation = Literal["zoh", "tustin"]
#: ζ = 1/√2: the flattest pass band of a second-order low-pass (Butterworth); its −3 dB
#: frequency is then its natural frequency.
BUTTERWORTH_DAMPING: float = 1.0 / math.sqrt(2.0)


def _positive(name: str, value, unit: str, allow_none: bool = False) -> None:
    if value is None and allow_none:
        return
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)) or not (
            math.isfinite(value) and value > 0):
        raise ParameterError(f"{name} must be > 0 {unit}{' or None' if allow_none else ''}, "
                             f"got {value!r}")


@dataclass(frozen=True, slots=True)
class LowPass:
    """Second-order low-pass on the PID output (module notes).

    Parameters
    ----------
    freq_hz : float
        Natural (corner) frequency f_f, Hz.
    damping : float
        ζ_f in (0, 1]; default 1/√2 (Butterworth: flat pass band, −3 dB at f_f).
    """

    freq_hz: float
    damping: float = BUTTERWORTH_DAMPING

    def __post_init__(self) -> None:
        _positive("lowpass.freq_hz", self.freq_hz, "Hz")
        _positive("lowpass.damping", self.damping, "")
        if self.damping > 1.0:
            raise ParameterError(f"lowpass.damping must be in (0, 1], got {self.damping!r}")


@dataclass(frozen=True, slots=True)
class Notch:
    """Notch filter on the PID output (module notes for the transfer function).

    Parameters
    ----------
    freq_hz : float or None
        Centre frequency f_n, Hz; None for a scheduled notch.
    depth_db : float
        Attenuation at the centre, dB, > 0; default 20 dB (a factor 10: takes the 34 dB
        peak of a mode with ζ = 0.01 down to 14 dB).
    width_damping : float
        ζ_p in (0, 1], the damping of the notch's poles: the −3 dB band is
        f_n (√(1 + ζ_p²) ± ζ_p), about ±ζ_p·f_n; default 0.2 (±20 %: covers the spread of
        a mode between the grid lengths and the fit error of the LPV model, 1.4 %).
        A relative width, so that one value holds while a scheduled notch moves.
    scheduled : bool
        True: the notch follows the first mode of the LPV model at the current length
        (:func:`first_mode_hz`); ``freq_hz`` must then be None.
    """

    freq_hz: float | None = None
    depth_db: float = 20.0
    width_damping: float = 0.2
    scheduled: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.scheduled, (bool, np.bool_)):
            raise ParameterError(f"notch.scheduled must be true or false, got "
                                 f"{self.scheduled!r}")
        if self.scheduled and self.freq_hz is not None:
            raise ParameterError(f"a scheduled notch follows the first mode: give no "
                                 f"freq_hz, got {self.freq_hz!r}")
        if not self.scheduled:
            _positive("notch.freq_hz", self.freq_hz, "Hz (or scheduled: true)")
        _positive("notch.depth_db", self.depth_db, "dB")
        _positive("notch.width_damping", self.width_damping, "")
        if self.width_damping > 1.0:
            raise ParameterError(f"notch.width_damping must be in (0, 1], got "
                                 f"{self.width_damping!r}")

    @property
    def zero_damping(self) -> float:
        """ζ_z = ζ_p · 10^(−depth_db/20)."""
        return self.width_damping * 10.0 ** (-self.depth_db / 20.0)

    def centre_hz(self, first_mode: float | None = None) -> float:
        """The centre frequency, Hz: ``freq_hz``, or ``first_mode`` for a scheduled notch."""
        if not self.scheduled:
            return float(self.freq_hz)
        if first_mode is None:
            raise ParameterError("a scheduled notch needs the first-mode frequency at the "
                                 "current length (first_mode_hz)")
        return float(first_mode)


@dataclass(frozen=True, slots=True)
class Drive:
    """The digital servo drive around the PID (module notes).

    Parameters
    ----------
    sample_period : float or None
        T_s of the position loop, s; None (default) for a continuous controller, the
        idealised loop of the paper (a drive of this class samples at 4–16 kHz).
    delay_samples : int
        Computation delay d >= 0, whole samples (only with a sample period); default 1:
        the command computed from the sample at t_k is applied at t_(k+1), the usual
        timing of a drive that reads, computes and writes once per period.
    current_loop_bandwidth_hz : float or None
        −3 dB bandwidth of the current (force) loop, Hz; None (default) for an ideal
        force source (F_m = the command).
    current_loop_order : {1, 2}
        First-order lag, or second-order Butterworth; default 1 (a PI current loop on the
        motor's R–L closes to a first-order response).
    lowpass : LowPass or None
        Second-order low-pass on the PID output; None (default): none.
    notches : tuple of Notch
        Notch filters on the PID output, in series; default none.
    encoder_resolution_m : float or None
        Quantisation step of the measured position, m; None (default): exact.
    noise_std_m : float
        Standard deviation of white measurement noise added at each sample, m; default 0.
    noise_seed : int
        Seed of the noise generator (a run repeats bit for bit); default 0.
    """

    sample_period: float | None = None
    delay_samples: int = 1
    current_loop_bandwidth_hz: float | None = None
    current_loop_order: Literal[1, 2] = 1
    lowpass: LowPass | None = None
    notches: tuple[Notch, ...] = ()
    encoder_resolution_m: float | None = None
    noise_std_m: float = 0.0
    noise_seed: int = 0

    def __post_init__(self) -> None:
        _positive("sample_period", self.sample_period, "s", allow_none=True)
        d = self.delay_samples
        if isinstance(d, bool) or not isinstance(d, (int, np.integer)) or d < 0:
            raise ParameterError(f"delay_samples must be an integer >= 0, got {d!r}")
        _positive("current_loop_bandwidth_hz", self.current_loop_bandwidth_hz, "Hz",
                  allow_none=True)
        if self.current_loop_order not in (1, 2) or isinstance(self.current_loop_order, bool):
            raise ParameterError(f"current_loop_order must be 1 or 2, got "
                                 f"{self.current_loop_order!r}")
        if self.lowpass is not None and not isinstance(self.lowpass, LowPass):
            raise ParameterError(f"lowpass must be a LowPass or None, got {self.lowpass!r}")
        if not isinstance(self.notches, tuple) or not all(isinstance(n, Notch)
                                                          for n in self.notches):
            raise ParameterError(f"notches must be a tuple of Notch, got {self.notches!r}")
        _positive("encoder_resolution_m", self.encoder_resolution_m, "m", allow_none=True)
        s = self.noise_std_m
        if isinstance(s, bool) or not isinstance(s, (int, float)) or not (
                math.isfinite(s) and s >= 0):
            raise ParameterError(f"noise_std_m must be >= 0 m, got {s!r}")
        if isinstance(self.noise_seed, bool) or not isinstance(self.noise_seed,
                                                               (int, np.integer)):
            raise ParameterError(f"noise_seed must be an integer, got {self.noise_seed!r}")
        ts = self.sample_period
        if ts is not None:
            nyq = 0.5 / ts
            for name, f in self._filter_freqs():
                if f >= nyq:
                    raise ParameterError(f"{name} = {f:g} Hz must be below the Nyquist "
                                         f"frequency 1/(2 sample_period) = {nyq:g} Hz")

    def _filter_freqs(self):
        if self.lowpass is not None:
            yield "lowpass.freq_hz", self.lowpass.freq_hz
        for i, n in enumerate(self.notches):
            if not n.scheduled:
                yield f"notches[{i}].freq_hz", n.freq_hz

    @property
    def sampled(self) -> bool:
        return self.sample_period is not None

    @property
    def delay(self) -> float:
        """The computation delay, s (0 for a continuous drive)."""
        return self.delay_samples * self.sample_period if self.sampled else 0.0

    @property
    def has_filters(self) -> bool:
        return self.lowpass is not None or bool(self.notches)

    @property
    def scheduled_notch(self) -> bool:
        """Whether a notch follows the length (the filters then depend on l)."""
        return any(n.scheduled for n in self.notches)

    @property
    def ideal(self) -> bool:
        """The idealised loop: continuous, ideal force, no filters, exact measurement."""
        return (not self.sampled and self.current_loop_bandwidth_hz is None
                and not self.has_filters and self.encoder_resolution_m is None
                and self.noise_std_m == 0.0)


# --------------------------------------------------------------------------- sections
class StateSpace(NamedTuple):
    """A SISO realisation ``x' = A x + B u, y = C x + D u`` (x' = ẋ, or x[k+1] when
    ``dt`` is a sample period).  Shapes (n, n), (n,), (n,), scalar."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: float
    dt: float | None = None


@dataclass(frozen=True, slots=True)
class Section:
    """A continuous first- or second-order section ``num(s)/den(s)``.

    ``num``, ``den``: coefficients in descending powers of s, both of length order + 1,
    ``den[0] = 1``.  ``prewarp_omega`` (rad/s): where Tustin keeps the response exact.
    """

    name: str
    num: tuple[float, ...]
    den: tuple[float, ...]
    prewarp_omega: float

    @property
    def order(self) -> int:
        return len(self.den) - 1

    def response(self, freq_hz) -> np.ndarray:
        """The analytic frequency response num(jω)/den(jω)."""
        s = 2j * math.pi * np.asarray(freq_hz, dtype=float)
        return np.polyval(self.num, s) / np.polyval(self.den, s)

    def state_space(self) -> StateSpace:
        """Observable canonical realisation (continuous)."""
        return canonical_realisation(np.asarray(self.num, float), np.asarray(self.den, float), None)


def canonical_realisation(num: np.ndarray, den: np.ndarray, dt: float | None
                          ) -> StateSpace:
    """Observable canonical form of num/den (same length, den[0] = 1; s, or z with
    ``dt``)."""
    n = den.size - 1
    d0 = num[0] / den[0]
    A = np.zeros((n, n))
    A[:, 0] = -den[1:] / den[0]
    A[:-1, 1:] = np.eye(n - 1)
    B = num[1:] / den[0] - den[1:] / den[0] * d0
    C = np.zeros(n)
    C[0] = 1.0
    return StateSpace(A, B, C, float(d0), dt)


def lowpass_section(lp: LowPass) -> Section:
    w = 2 * math.pi * lp.freq_hz
    return Section("lowpass", (0.0, 0.0, w * w), (1.0, 2 * lp.damping * w, w * w), w)


def notch_section(notch: Notch, first_mode: float | None = None) -> Section:
    """The notch at its centre (``first_mode``, Hz, for a scheduled notch).

    Examples
    --------
    A 20 dB notch at 50 Hz passes 1/10 of its input at the centre:

    >>> sec = notch_section(Notch(freq_hz=50.0, depth_db=20.0))
    >>> round(float(abs(sec.response(50.0))), 12)
    0.1
    """
    w = 2 * math.pi * notch.centre_hz(first_mode)
    return Section("notch", (1.0, 2 * notch.zero_damping * w, w * w),
                   (1.0, 2 * notch.width_damping * w, w * w), w)


def current_loop_section(drive: Drive) -> Section | None:
    """The current loop's lag, or None for an ideal force source."""
    if drive.current_loop_bandwidth_hz is None:
        return None
    w = 2 * math.pi * drive.current_loop_bandwidth_hz
    if drive.current_loop_order == 1:
        return Section("current loop", (0.0, w), (1.0, w), w)
    return Section("current loop", (0.0, 0.0, w * w), (1.0, 2 * BUTTERWORTH_DAMPING * w, w * w),
                   w)


def filter_sections(drive: Drive, first_mode: float | None = None) -> tuple[Section, ...]:
    """The filter chain's sections in signal order (low-pass, then the notches)."""
    out = [lowpass_section(drive.lowpass)] if drive.lowpass is not None else []
    return tuple(out + [notch_section(n, first_mode) for n in drive.notches])


# --------------------------------------------------------------------------- discretisation
def tustin_biquad(num, den, prewarp_omega, sample_period: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Tustin transform with prewarping of second-order sections, vectorised.

    Parameters
    ----------
    num, den : array_like, shape (..., 3)
        Continuous coefficients (s², s, 1); ``den[..., 0] = 1``.
    prewarp_omega : array_like, shape (...)
        ω₀, rad/s, below π/T_s.
    sample_period : float

    Returns
    -------
    b, a : ndarray, shape (..., 3)
        ``(b0 + b1 z⁻¹ + b2 z⁻²) / (1 + a1 z⁻¹ + a2 z⁻²)``, ``a[..., 0] = 1``.

    Notes
    -----
    With K = ω₀ / tan(ω₀ T_s / 2), s = K (z − 1)/(z + 1) turns
    ``n2 s² + n1 s + n0`` into ``(n2 K² + n1 K + n0) z² + 2 (n0 − n2 K²) z +
    (n2 K² − n1 K + n0)`` over (z + 1)²; the response at z = exp(jω₀T_s) equals the
    continuous one at s = jω₀ (Franklin, Powell, Workman §6.3).
    """
    num = np.asarray(num, float)
    den = np.asarray(den, float)
    w0 = np.asarray(prewarp_omega, float)
    K = w0 / np.tan(0.5 * w0 * sample_period)

    def z_poly(p):
        k2, k1 = (K * K), K
        return np.stack([p[..., 0] * k2 + p[..., 1] * k1 + p[..., 2],
                         2.0 * (p[..., 2] - p[..., 0] * k2),
                         p[..., 0] * k2 - p[..., 1] * k1 + p[..., 2]], axis=-1)

    b, a = z_poly(num), z_poly(den)
    a0 = a[..., :1]
    return b / a0, a / a0


def zoh_equivalent(ss: StateSpace, sample_period: float) -> StateSpace:
    """The step-invariant (ZOH) discretisation of a continuous realisation."""
    from scipy.linalg import expm  # (lazy: the study schema imports this module)

    n = ss.A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = ss.A
    M[:n, n] = ss.B
    E = expm(M * sample_period)
    return StateSpace(E[:n, :n], E[:n, n].copy(), ss.C.copy(), ss.D, sample_period)


def discretise_section(section: Section, sample_period: float,
                       method: Discretisation = "tustin") -> StateSpace:
    """Discrete realisation of one section: ``"tustin"`` (prewarped at the section's
    frequency) or ``"zoh"`` (step invariant)."""
    _positive("sample_period", sample_period, "s")
    if method == "zoh":
        return zoh_equivalent(section.state_space(), sample_period)
    if method != "tustin":
        raise ParameterError(f"discretisation must be 'zoh' or 'tustin', got {method!r}")
    if section.order == 1:
        # (n1 s + n0)/(s + d0) with s = K (z − 1)/(z + 1), over (z + 1)
        w0 = section.prewarp_omega
        K = w0 / math.tan(0.5 * w0 * sample_period)
        (n1, n0), (d1, d0) = section.num, section.den
        b = np.array([n1 * K + n0, n0 - n1 * K]) / (d1 * K + d0)
        a = np.array([1.0, (d0 - d1 * K) / (d1 * K + d0)])
    else:
        b, a = tustin_biquad(section.num, section.den, section.prewarp_omega, sample_period)
    return canonical_realisation(b, a, sample_period)


def series(first: StateSpace, second: StateSpace) -> StateSpace:
    """``second ∘ first`` (the output of ``first`` drives ``second``)."""
    if first.dt != second.dt:
        raise ParameterError(f"series of a {first.dt!r} and a {second.dt!r} realisation")
    n1, n2 = first.A.shape[0], second.A.shape[0]
    A = np.zeros((n1 + n2, n1 + n2))
    A[:n1, :n1] = first.A
    A[n1:, :n1] = np.outer(second.B, first.C)
    A[n1:, n1:] = second.A
    B = np.concatenate([first.B, second.B * first.D])
    C = np.concatenate([second.D * first.C, second.C])
    return StateSpace(A, B, C, float(second.D * first.D), first.dt)


def _identity(dt: float | None) -> StateSpace:
    return StateSpace(np.zeros((0, 0)), np.zeros(0), np.zeros(0), 1.0, dt)


def _chain(sections, sample_period: float | None, method: Discretisation) -> StateSpace:
    out = _identity(sample_period)
    for sec in sections:
        ss = sec.state_space() if sample_period is None else discretise_section(
            sec, sample_period, method)
        out = series(out, ss)
    return out


def filter_chain_ss(drive: Drive, first_mode: float | None = None,
                    discrete: bool | None = None) -> StateSpace:
    """Realisation of low-pass and notches in series (identity when there are none).

    ``discrete`` (default: ``drive.sampled``) gives the Tustin-prewarped realisation at
    ``drive.sample_period``; ``first_mode`` (Hz) places a scheduled notch.
    """
    discrete = drive.sampled if discrete is None else discrete
    if discrete and not drive.sampled:
        raise ParameterError("a discrete filter chain needs a sample_period")
    return _chain(filter_sections(drive, first_mode), drive.sample_period if discrete
                  else None, "tustin")


def current_loop_ss(drive: Drive, discrete: bool = False) -> StateSpace:
    """The current loop (identity when ideal); ``discrete``: its ZOH equivalent."""
    sec = current_loop_section(drive)
    if discrete and not drive.sampled:
        raise ParameterError("a discrete current loop needs a sample_period")
    dt = drive.sample_period if discrete else None
    return _identity(dt) if sec is None else _chain([sec], dt, "zoh")


def delay_ss(n_samples: int, sample_period: float) -> StateSpace:
    """z^(−n): a shift register of ``n_samples`` states (identity for 0)."""
    n = int(n_samples)
    if n == 0:
        return _identity(sample_period)
    A = np.eye(n, k=-1)
    B = np.zeros(n)
    B[0] = 1.0
    C = np.zeros(n)
    C[-1] = 1.0
    return StateSpace(A, B, C, 0.0, sample_period)


def frequency_response(ss: StateSpace, freq_hz) -> np.ndarray:
    """``C (λI − A)⁻¹ B + D`` at λ = jω (continuous) or exp(jω dt) (discrete)."""
    f = np.atleast_1d(np.asarray(freq_hz, float))
    w = 2 * math.pi * f
    lam = 1j * w if ss.dt is None else np.exp(1j * w * ss.dt)
    n = ss.A.shape[0]
    if n == 0:
        return np.full(f.shape, ss.D, dtype=complex)
    M = lam[:, None, None] * np.eye(n) - ss.A  # batched solve (A may be defective)
    x = np.linalg.solve(M, np.broadcast_to(ss.B.astype(complex), (lam.size, n))[..., None])
    return x[..., 0] @ ss.C + ss.D


# --------------------------------------------------------------------------- schedule
def first_mode_hz(beam, lengths) -> np.ndarray | float:
    """First beam-mode frequency of the LPV model at ``lengths`` (m), Hz: the schedule of
    a scheduled notch.

    The undamped natural frequency ω(l)/2π of the lowest complex pole law of the
    F_m → a_m model (the transfer the encoder sees), from the fitted laws of
    :mod:`cddopt.lpv` (no eigen-solver: cheap along a trajectory).

    Parameters
    ----------
    beam : BeamLPV or AffineLPV
        A :class:`cddopt.chain.BeamLPV` (its ``am`` model is used) or one SISO model.
    lengths : float or array_like
        Free lengths, m, inside the fitted range.
    """
    lpv = getattr(beam, "am", beam)
    arr = lpv.check_length(lengths)
    if not lpv.pole_omega:
        raise ParameterError("the LPV model has no complex pole: no mode to follow")
    fl = lpv.basis.f(arr)
    w = np.min(np.stack([np.asarray(q(fl), float) for q in lpv.pole_omega], -1), axis=-1)
    out = w / (2 * math.pi)
    return float(out) if np.ndim(out) == 0 else out


def notch_coefficients(notch: Notch, centre_hz, sample_period: float
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Tustin coefficients (prewarped at the centre) of a notch at each of ``centre_hz``
    (Hz, array): for a scheduled notch, precomputed along a length trajectory.

    Returns ``b, a`` of shape ``centre_hz.shape + (3,)`` as in :func:`tustin_biquad`.
    """
    w = 2 * math.pi * np.asarray(centre_hz, float)
    one = np.ones_like(w)
    num = np.stack([one, 2 * notch.zero_damping * w, w * w], -1)
    den = np.stack([one, 2 * notch.width_damping * w, w * w], -1)
    return tustin_biquad(num, den, w, sample_period)
