"""Stage 5b — PID position controllers: LTI and gain-scheduled (LPV), continuous or sampled.

Control law (docs/model.md §3, paper eq. 20): a two-degree-of-freedom PID with set-point
weights b (proportional) and c (derivative), acting on the reference r (m) and the
encoder y = x_m − x_c (m), producing the unsaturated force F_u and the motor force
F_m (N)::

    F_u = K_P (b r − y) + K_I ∫ e dt + K_D · s/(1 + s/ω_d) (c r − y),   e = r − y
    F_m = sat(F_u) = clip(F_u, −F_max, F_max)        (when a force limit is set)

    LTI:  K_P, K_I, K_D constant                        (3 gains)
    LPV:  K_X(l) = K_X0 + l · K_X1,  X ∈ {P, I, D}       (6 gains, order
          KP0, KP1, KI0, KI1, KD0, KD1; l the free beam length in m)

b = c = 1 (the default, docs/model.md §3) is the one-degree-of-freedom parallel PID on the error
``C(s) = K_P + K_I/s + K_D s/(1 + s/ω_d)``; c = 0 puts the derivative on the measurement
only (no derivative kick at a step of r, the common industrial choice), b < 1 softens
the proportional kick.  The feedback path (y → F) does not depend on b and c, so the
loop gain, the margins and the closed-loop poles do not either; only the zeros of the
r → y transfer move.  The integral always acts on the full error e, so the steady state
is exact for any b, c.

Units: K_P in N/m, K_I in N/(m s), K_D in N s/m; the LPV slopes K_X1 carry one more
1/m (e.g. K_P1 in N/m²).  ω_d (rad/s) is the derivative-filter corner, default
2π·1000 rad/s.

State-space form used by every solver, states ``z = [z_i, z_d]``::

    e   = r − y,     e_d = c r − y
    ż_i = e                          (integral of the error, m s; see anti-windup)
    ż_d = ω_d (e_d − z_d)            (low-passed derivative error, m)
    F_u = K_P (b r − y) + K_I z_i + K_D ω_d (e_d − z_d)

since ``ω_d (e_d − z_d) = s/(1 + s/ω_d) e_d``.  For the LPV PID the scheduled gains
multiply the states (``K_I(l) z_i``), i.e. the integral itself is not rescaled when l
moves — the usual gain-scheduling implementation.

Anti-windup (active whenever a force limit is set, ``anti_windup=True``): conditional
integration (clamping)::

    ż_i = 0   if |F_u| > F_max and e · F_u > 0      (integrating would push further
    ż_i = e   otherwise                                into saturation)

Clamping needs no tuning parameter of its own (back-calculation needs a tracking time
constant T_t, which would be one more design choice) and is the usual choice in motor
drives.  While clamped the integral holds its value; it resumes as soon as the error
changes sign or the force leaves saturation.  ``anti_windup=False`` integrates e always
(for tests and comparisons only).

Sampled-data option (period T_s): the controller states are updated at ``t_k = k T_s``
by the step-invariant (ZOH-equivalent) discretisation of the equations above,
``z_i ← z_i + T_s e_k`` (unless clamped at t_k by the rule above, evaluated on F_u,k),
``z_d ← a z_d + (1 − a) e_d,k`` with ``a = exp(−ω_d T_s)``, and ``F_m(t) = sat(F_u,k)`` is
held (zero-order hold) until the next sample.

Feedforward (``feedforward_mass`` set): the motor force is ``F_m = sat(F_ff + F_u)`` with
``F_ff = m̂ a_r + c_v v_r`` (m̂ in kg, ``feedforward_mass``; c_v in N s/m,
``feedforward_viscous``; a_r, v_r the reference's acceleration and velocity, m/s²,
m/s).  The PID (its set-point weights included) is unchanged; F_ff only adds the
force a rigid mass m̂ with viscous friction c_v needs to follow r.  The anti-windup
clamp tests the total force ``F_ff + F_u``.  A step, a pulse train or a table has no
acceleration but impulses at its knots (and a step no velocity): the feedforward of a
step is not defined, F_ff is 0 there (and ``c_v`` × the slope of a table's ramps).
A sampled controller samples F_ff with the PID and holds the sum.  With a set-point
weight c < 1 the derivative term acts on (c r − y) and brakes a move with
(1 − c) K_D v_r; F_ff does not compensate that (it is the PID's, not the plant's):
c = 1 suits a smooth profile, which has no edge to kick.

The servo drive (``drive``, a :class:`cddopt.drive.Drive`): with a sample period the
sampled PID reads the encoder quantised (``encoder_resolution_m``) and with seeded
white noise (``noise_std_m``), its output ``u_k = F_u,k + F_ff,k`` passes the drive's
discrete filter chain (low-pass, notches: ``w_k``), is saturated (``c_k = sat(w_k)``)
and applied ``delay_samples`` samples later, held until the next sample; the current
loop (a continuous lag of the applied command, plant states) makes the force on the
axis (the simulations record the applied command as ``F_m``: what saturates).  The clamp
tests the filtered command ``w_k`` (the force that saturates).  The drive's sample
period is the controller's (one value: ``sample_period``).  A continuous controller
takes a drive with a current loop only (filters, delay and quantisation are sampled).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from cddopt.errors import ParameterError

__all__ = [
    "ControllerKind",
    "ControllerOptions",
    "DEFAULT_DERIVATIVE_OMEGA",
    "GAIN_NAMES",
    "expand_gains",
    "gains_at_length",
    "pid2dof_state_space",
    "pid_state_space",
]

ControllerKind = Literal["lti", "lpv"]
#: Default derivative-filter corner ω_d, rad/s (2π · 1000 Hz).
DEFAULT_DERIVATIVE_OMEGA: float = 2.0 * math.pi * 1000.0
#: Gain names in the order of the gain vectors.
GAIN_NAMES: dict[str, tuple[str, ...]] = {
    "lti": ("KP", "KI", "KD"),
    "lpv": ("KP0", "KP1", "KI0", "KI1", "KD0", "KD1"),
}


@dataclass(frozen=True, slots=True)
class ControllerOptions:
    """Structure of the PID controller; the gains are passed separately.

    Parameters
    ----------
    kind : {"lti", "lpv"}
        Three constant gains, or six gains affine in the length.
    derivative_omega : float
        ω_d, rad/s, > 0 (default 2π·1000).
    sample_period : float or None
        T_s, s; ``None`` (default) for a continuous-time controller.
    force_limit : float or None
        F_max, N; ``None`` (default) for no saturation.
    setpoint_weight_p : float
        b in [0, 1], weight of r in the proportional term (default 1: the 1-DOF PID
        of docs/model.md §3).
    setpoint_weight_d : float
        c in [0, 1], weight of r in the derivative term (default 1; 0 = derivative on
        the measurement).
    anti_windup : bool
        Conditional integration while the force saturates (default True; only acts
        with a force limit; False for tests and comparisons).
    feedforward_mass : float or None
        m̂, kg, ≥ 0: the mass of the feedforward ``F_ff = m̂ a_r + c_v v_r`` (module
        notes); ``None`` (default): no feedforward (the paper's loop).
    feedforward_viscous : float
        c_v, N s/m, ≥ 0 (default 0: the model has no friction on the carriage); only
        with a ``feedforward_mass``.
    """

    kind: ControllerKind = "lti"
    derivative_omega: float = DEFAULT_DERIVATIVE_OMEGA
    sample_period: float | None = None
    force_limit: float | None = None
    #: b = 1: the standard (docs/model.md §3) parallel PID on the error (no set-point weighting).
    setpoint_weight_p: float = 1.0
    #: c = 1: the standard (docs/model.md §3) parallel PID on the error (no set-point weighting).
    setpoint_weight_d: float = 1.0
    #: Clamping on: without it a saturated loop winds the integral up and overshoots.
    anti_windup: bool = True
    #: None: the paper's loop has no feedforward.
    feedforward_mass: float | None = None
    #: 0: the plant model has no viscous friction to compensate.
    feedforward_viscous: float = 0.0
    #: None: the paper's idealised loop (no delay, ideal force source, no filters).
    drive: Any = None

    def __post_init__(self) -> None:
        if self.kind not in GAIN_NAMES:
            raise ParameterError(f"controller kind must be 'lti' or 'lpv', got {self.kind!r}")
        w = self.derivative_omega
        if not (isinstance(w, (int, float)) and math.isfinite(w) and w > 0):
            raise ParameterError(f"derivative_omega must be > 0 rad/s, got {w!r}")
        ts = self.sample_period
        if ts is not None and not (math.isfinite(ts) and ts > 0):
            raise ParameterError(f"sample_period must be > 0 s or None, got {ts!r}")
        fm = self.force_limit
        if fm is not None and not (math.isfinite(fm) and fm > 0):
            raise ParameterError(f"force_limit must be > 0 N or None, got {fm!r}")
        for name in ("setpoint_weight_p", "setpoint_weight_d"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool)
                    and math.isfinite(v) and 0.0 <= v <= 1.0):
                raise ParameterError(f"{name} must be a number in [0, 1], got {v!r}")
        if not isinstance(self.anti_windup, (bool, np.bool_)):
            raise ParameterError(f"anti_windup must be true or false, got "
                                 f"{self.anti_windup!r}")
        for name in ("feedforward_mass", "feedforward_viscous"):
            v = getattr(self, name)
            if v is None and name == "feedforward_mass":
                continue
            if not (isinstance(v, (int, float)) and not isinstance(v, bool)
                    and math.isfinite(v) and v >= 0.0):
                raise ParameterError(f"{name} must be a number >= 0, got {v!r}")
        self._check_drive()
        if self.feedforward_mass is None and self.feedforward_viscous != 0.0:
            raise ParameterError("feedforward_viscous needs a feedforward_mass (set it to "
                                 "0 kg for a viscous feedforward alone)")

    def _check_drive(self) -> None:
        """The drive's type and its sample period against the controller's."""
        d = self.drive
        if d is None:
            return
        from cddopt.drive import Drive

        if not isinstance(d, Drive):
            raise ParameterError(f"drive must be a cddopt.drive.Drive or None, got {d!r}")
        if d.sample_period is not None and d.sample_period != self.sample_period:
            raise ParameterError(f"drive.sample_period {d.sample_period!r} s differs from "
                                 f"sample_period {self.sample_period!r} s (one sample period)")
        if self.sample_period is None and not (d.has_filters is False
                                               and d.encoder_resolution_m is None
                                               and d.noise_std_m == 0.0):
            raise ParameterError("a continuous controller takes a drive with a current loop "
                                 "only: filters, quantisation and noise need sample_period")

    @property
    def sampled_drive(self) -> bool:
        """Whether the sampled loop runs through the drive (delay, filters, encoder) rather
        than the plain sampled PID (a drive with none of them changes nothing)."""
        d = self.drive
        return (self.sample_period is not None and d is not None
                and (d.delay_samples > 0 or d.has_filters or d.encoder_resolution_m is not None
                     or d.noise_std_m > 0.0))

    @property
    def current_loop(self):
        """The drive's current-loop section (:func:`cddopt.drive.current_loop_section`) or
        ``None`` (an ideal force source)."""
        if self.drive is None or self.drive.current_loop_bandwidth_hz is None:
            return None
        from cddopt.drive import current_loop_section

        return current_loop_section(self.drive)

    @property
    def feedforward(self) -> bool:
        """Whether the force feedforward ``F_ff = m̂ a_r + c_v v_r`` is on."""
        return self.feedforward_mass is not None

    @property
    def n_gains(self) -> int:
        return len(GAIN_NAMES[self.kind])

    @property
    def gain_names(self) -> tuple[str, ...]:
        return GAIN_NAMES[self.kind]

    def as_dict(self) -> dict:
        return {"kind": self.kind, "derivative_omega": self.derivative_omega,
                "sample_period": self.sample_period, "force_limit": self.force_limit,
                "setpoint_weight_p": self.setpoint_weight_p,
                "setpoint_weight_d": self.setpoint_weight_d,
                "anti_windup": self.anti_windup,
                # only when on: the inputs of a run without feedforward stay as before
                **({"feedforward_mass": self.feedforward_mass,
                    "feedforward_viscous": self.feedforward_viscous}
                   if self.feedforward else {}),
                # only a drive that changes the loop (the inputs of the others stay)
                **({"drive": _drive_dict(self.drive)}
                   if self.sampled_drive or self.current_loop is not None else {})}

    @property
    def clamping(self) -> bool:
        """Whether the integral is clamped in saturation (a limit is set and anti-windup
        is on)."""
        return self.force_limit is not None and bool(self.anti_windup)


def _drive_dict(drive) -> dict:
    """The drive's settings as plain data (for reports and JSON)."""
    import dataclasses

    d = dataclasses.asdict(drive)
    d["notches"] = [dict(n) for n in d["notches"]]
    return d


def expand_gains(gains, kind: ControllerKind) -> np.ndarray:
    """Gain vector → ``[KP0, KP1, KI0, KI1, KD0, KD1]`` (float64, C-contiguous).

    Parameters
    ----------
    gains : array_like, shape (3,) for ``"lti"`` or (6,) for ``"lpv"``
        SI units (module notes).
    kind : {"lti", "lpv"}

    Raises
    ------
    ParameterError
        Wrong number of gains or non-finite values.

    Examples
    --------
    >>> expand_gains([1.0, 2.0, 3.0], "lti").tolist()
    [1.0, 0.0, 2.0, 0.0, 3.0, 0.0]
    """
    if kind not in GAIN_NAMES:
        raise ParameterError(f"controller kind must be 'lti' or 'lpv', got {kind!r}")
    try:
        g = np.asarray(gains, dtype=float).ravel()
    except (TypeError, ValueError):
        raise ParameterError(f"gains must be numbers, got {gains!r}") from None
    n = len(GAIN_NAMES[kind])
    if g.size != n:
        raise ParameterError(f"a {kind} PID needs {n} gains {','.join(GAIN_NAMES[kind])}, "
                             f"got {g.size}")
    if not np.all(np.isfinite(g)):
        raise ParameterError(f"gains must be finite, got {g.tolist()!r}")
    out = np.zeros(6)
    if kind == "lti":
        out[0::2] = g
    else:
        out[:] = g
    return np.ascontiguousarray(out)


def gains_at_length(gains6: np.ndarray, length):
    """``(K_P, K_I, K_D)`` at free length ``length`` (m) from the expanded 6-vector.

    ``K_X = K_X0 + l K_X1`` (the arithmetic of every solver, kernels included).  A
    scalar ``length`` gives three floats; an array of lengths (m) gives three arrays of
    its shape.
    """
    g = np.asarray(gains6, dtype=float)
    kp, ki, kd = g[0] + length * g[1], g[2] + length * g[3], g[4] + length * g[5]
    if isinstance(length, float) or np.ndim(length) == 0:  # (float first: the hot path)
        return float(kp), float(ki), float(kd)
    return kp, ki, kd


def pid_state_space(kp: float, ki: float, kd: float,
                    derivative_omega: float = DEFAULT_DERIVATIVE_OMEGA
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Continuous PID from e (m) to F_m (N): ``ż = A z + B e``, ``F = C z + D e``.

    Returns
    -------
    A : ndarray, shape (2, 2)
    B : ndarray, shape (2,)
    C : ndarray, shape (2,)
    D : float
        ``K_P + K_D ω_d``.

    Examples
    --------
    At s = 0.5j the transfer function equals K_P + K_I/s + K_D s/(1 + s/ω_d):

    >>> A, B, C, D = pid_state_space(2.0, 3.0, 0.5, 100.0)
    >>> s = 0.5j
    >>> g = C @ np.linalg.solve(s * np.eye(2) - A, B) + D
    >>> bool(abs(g - (2.0 + 3.0 / s + 0.5 * s / (1 + s / 100.0))) < 1e-12)
    True
    """
    w = float(derivative_omega)
    A = np.array([[0.0, 0.0], [0.0, -w]])
    B = np.array([1.0, w])
    C = np.array([ki, -kd * w])
    return A, B, C, float(kp + kd * w)


def pid2dof_state_space(kp: float, ki: float, kd: float,
                        derivative_omega: float = DEFAULT_DERIVATIVE_OMEGA,
                        b: float = 1.0, c: float = 1.0
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Continuous 2-DOF PID from ``[r, y]`` (m) to the unsaturated force F_u (N).

    ``ż = A z + B [r; y]``, ``F_u = C z + D [r; y]`` with ``z = [z_i, z_d]`` (module
    notes; no saturation, no anti-windup: the linear part).

    Parameters
    ----------
    kp, ki, kd : float
        K_P (N/m), K_I (N/(m s)), K_D (N s/m) at the length of interest.
    derivative_omega : float
        ω_d, rad/s.
    b, c : float
        Set-point weights of the proportional and derivative terms.

    Returns
    -------
    A : ndarray, shape (2, 2)
    B : ndarray, shape (2, 2)
        Columns: r, y.
    C : ndarray, shape (1, 2)
    D : ndarray, shape (1, 2)
        ``[K_P b + K_D ω_d c, −(K_P + K_D ω_d)]``.

    Examples
    --------
    From y the law is −C(s) of the 1-DOF PID; from r it is
    ``K_P b + K_I/s + K_D c s/(1 + s/ω_d)``:

    >>> A, B, C, D = pid2dof_state_space(2.0, 3.0, 0.5, 100.0, b=0.5, c=0.0)
    >>> s = 0.5j
    >>> G = C @ np.linalg.solve(s * np.eye(2) - A, B) + D
    >>> bool(abs(G[0, 0] - (2.0 * 0.5 + 3.0 / s)) < 1e-12)
    True
    >>> bool(abs(G[0, 1] + (2.0 + 3.0 / s + 0.5 * s / (1 + s / 100.0))) < 1e-12)
    True
    """
    w = float(derivative_omega)
    A = np.array([[0.0, 0.0], [0.0, -w]])
    B = np.array([[1.0, -1.0], [w * c, -w]])
    C = np.array([[ki, -kd * w]])
    D = np.array([[kp * b + kd * w * c, -(kp + kd * w)]])
    return A, B, C, D
