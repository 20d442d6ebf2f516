"""Stage 1 — parametric finite-element model of the beam + X motor + gripper.

Degrees of freedom (in this order)::

    q = [x, w_0, w_1, θ_1, w_2, θ_2, …, w_N, θ_N]

``x`` is the motor translation, ``w_j`` and ``θ_j`` the lateral deflection (m) and
rotation (rad) of beam node ``j``; node 0 is the clamp (root), node N the free tip.
The clamp connects the root translation to the motor through the spring K and fixes
the root rotation (θ_0 is not a DOF).  The motor carries M plus the beam part above
the clamp, m_i(l) = (L − l) π r² ρ; the gripper m_g is a point mass on w_N.

The whole structure can translate freely along X, so it has exactly one rigid mode.
Its stiffness matrix satisfies ``K @ r = 0`` for the rigid vector ``r`` (1 on every
translation, 0 on every rotation).  A general eigen-solver applied to ``(K, M)``
returns that mode with an error of order eps·‖K‖/‖M‖ — here ‖K‖ ≈ 1e12 N/m from the
clamp and short elements, which gives a spurious "rigid" frequency of tenths of a Hz.
:func:`fe_modes` instead separates the rigid mode exactly: in relative coordinates
``w_j = x + u_j`` the stiffness no longer involves ``x`` (it is ``blockdiag(0, K_ii)``),
and the flexible modes are the eigenpairs of ``(K_ii, M_ii − m_ix m_xi / m_xx)``.
That is exact algebra, not a filter: it is the eigenproblem of the free structure
with the rigid DOF condensed out through the momentum balance.

References
----------
da Silva, Desmet, Van Brussel (2008), Sec. II-A, eq. (1); Sec. III-B.
Przemieniecki, *Theory of Matrix Structural Analysis* (1968), Timoshenko element.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from cddopt.errors import ModelError, ParameterError
from cddopt.model import MAX_ELEMENTS, BeamParameters, BeamTheory, CircularSection, check_radius

__all__ = ["BeamFE", "FEModes", "assemble_beam", "beam_element", "check_rigid_vector", "fe_modes",
           "free_free_modes", "lowest_eigenpairs", "rigid_residual_bound"]

_THEORIES: tuple[str, ...] = ("euler-bernoulli", "timoshenko")


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=float)
    a.setflags(write=False)
    return a


def beam_element(
    EI: float, rhoA: float, rhoI: float, le: float, phi: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Stiffness and consistent mass of a 2-node planar beam element.

    Parameters
    ----------
    EI : float
        Bending stiffness, N m².
    rhoA : float
        Mass per unit length, kg/m.
    rhoI : float
        Rotary inertia per unit length ρI, kg m; 0 for Euler–Bernoulli.
    le : float
        Element length, m.
    phi : float
        Shear parameter Φ = 12 EI / (κ G A le²); 0 for Euler–Bernoulli.

    Returns
    -------
    k, m : ndarray, shape (4, 4)
        Element matrices for DOFs ``[w_1, θ_1, w_2, θ_2]``.

    Notes
    -----
    Timoshenko element of Przemieniecki (1968) with translational and rotary
    consistent mass; with Φ = 0 and ρI = 0 it reduces to the Euler–Bernoulli
    element, ``k = EI/le³ [[12, 6le, −12, 6le], …]`` and ``m = ρA le/420 [[156, 22le, 54,
    −13le], …]``.

    Examples
    --------
    >>> k, m = beam_element(1.0, 1.0, 0.0, 1.0)
    >>> float(k[0, 0]), float(m[0, 0] * 420)
    (12.0, 156.0)
    """
    L = le
    p = phi
    c = EI / ((1.0 + p) * L**3)
    k = c * np.array(
        [
            [12.0, 6.0 * L, -12.0, 6.0 * L],
            [6.0 * L, (4.0 + p) * L**2, -6.0 * L, (2.0 - p) * L**2],
            [-12.0, -6.0 * L, 12.0, -6.0 * L],
            [6.0 * L, (2.0 - p) * L**2, -6.0 * L, (4.0 + p) * L**2],
        ]
    )
    ct = rhoA * L / (1.0 + p) ** 2
    m11 = 13 / 35 + 7 * p / 10 + p**2 / 3
    m12 = (11 / 210 + 11 * p / 120 + p**2 / 24) * L
    m13 = 9 / 70 + 3 * p / 10 + p**2 / 6
    m14 = -(13 / 420 + 3 * p / 40 + p**2 / 24) * L
    m22 = (1 / 105 + p / 60 + p**2 / 120) * L**2
    m24 = -(1 / 140 + p / 60 + p**2 / 120) * L**2
    mt = ct * np.array(
        [
            [m11, m12, m13, m14],
            [m12, m22, -m14, m24],
            [m13, -m14, m11, -m12],
            [m14, m24, -m12, m22],
        ]
    )
    cr = rhoI / ((1.0 + p) ** 2 * L)
    r12 = (1 / 10 - p / 2) * L
    r22 = (2 / 15 + p / 6 + p**2 / 3) * L**2
    r24 = (-1 / 30 - p / 6 + p**2 / 6) * L**2
    mr = cr * np.array(
        [
            [6 / 5, r12, -6 / 5, r12],
            [r12, r22, -r12, r24],
            [-6 / 5, -r12, 6 / 5, -r12],
            [r12, r24, -r12, r22],
        ]
    )
    return k, mt + mr


@dataclass(frozen=True, slots=True)
class BeamFE:
    """Finite-element model of the beam subsystem at one free length.

    Attributes
    ----------
    length, radius : float
        Free length l and beam radius r, m.
    n_elements : int
        Number of beam elements on the free length.
    theory : str
        ``"euler-bernoulli"`` or ``"timoshenko"``.
    M, K : ndarray, shape (n_dof, n_dof)
        Mass (kg, kg m, kg m²) and stiffness matrices in the DOF order of the module.
    motor_dof, root_dof, tip_dof : int
        Indices of x, w_0 and w_N.
    rigid_mode : ndarray, shape (n_dof,)
        1 on every translation, 0 on every rotation; ``K @ rigid_mode = 0``.
    lumped_motor_mass : float
        M + m_i(l), kg (what sits on ``motor_dof`` as a point mass).
    beam_mass : float
        Mass of the free length, ρ A l, kg.
    """

    length: float
    radius: float
    n_elements: int
    theory: str
    M: np.ndarray
    K: np.ndarray
    motor_dof: int
    root_dof: int
    tip_dof: int
    rigid_mode: np.ndarray
    lumped_motor_mass: float
    beam_mass: float

    @property
    def n_dof(self) -> int:
        return self.M.shape[0]

    @property
    def total_mass(self) -> float:
        """Rigid-body mass rᵀ M r, kg."""
        return float(self.rigid_mode @ self.M @ self.rigid_mode)

    @property
    def interior(self) -> np.ndarray:
        """Indices of every DOF but the motor translation (the CB interior set)."""
        return np.arange(1, self.n_dof)


def assemble_beam(
    radius: float,
    length: float,
    params: BeamParameters | None = None,
    n_elements: int = 100,
    theory: BeamTheory = "euler-bernoulli",
) -> BeamFE:
    """Assemble M(l) and K(l) of the beam + motor + gripper (paper eq. 1).

    Parameters
    ----------
    radius : float
        Beam radius r > 0, m.
    length : float
        Free length l in (0, L], m.
    params : BeamParameters, optional
        Material, masses and clamp; docs/model.md §1 defaults if omitted.
    n_elements : int
        Number of 2-node elements on the free length, ≥ 1 (default 100).
    theory : {"euler-bernoulli", "timoshenko"}
        Element type.  Timoshenko uses G = E/2(1+ν) and κ = 6(1+ν)/(7+6ν).

    Returns
    -------
    BeamFE

    Raises
    ------
    ParameterError
        If the radius, length, element count or theory is out of range.

    Examples
    --------
    >>> fe = assemble_beam(0.012, 0.53, n_elements=10)
    >>> fe.n_dof, round(fe.total_mass, 2)
    (22, 28.07)
    """
    params = params or BeamParameters()
    radius = check_radius(radius)
    length = params.check_length(length)
    n_elements = _check_mesh(n_elements, theory)
    sec = CircularSection(radius)
    EI, rhoA, rhoI, le, phi = _section_properties(sec, params, length / n_elements, theory)
    ke, me = beam_element(EI, rhoA, rhoI, le, phi)
    K, M = _assemble_free_length(ke, me, n_elements)
    motor, root, tip = 0, 1, K.shape[0] - 2
    lumped = _add_clamp_and_point_masses(K, M, params, length, rhoA, motor, root, tip)
    rigid = _rigid_vector(K.shape[0])
    return BeamFE(
        length=length,
        radius=radius,
        n_elements=n_elements,
        theory=theory,
        M=_readonly(0.5 * (M + M.T)),
        K=_readonly(0.5 * (K + K.T)),
        motor_dof=motor,
        root_dof=root,
        tip_dof=tip,
        rigid_mode=_readonly(rigid),
        lumped_motor_mass=lumped,
        beam_mass=rhoA * length,
    )


def _check_mesh(n_elements: int, theory: str) -> int:
    """``n_elements`` as an int in [1, MAX_ELEMENTS] and a known theory, or a ParameterError."""
    if isinstance(n_elements, bool) or not isinstance(n_elements, (int, np.integer)) or not (
        1 <= n_elements <= MAX_ELEMENTS
    ):
        raise ParameterError(f"n_elements must be an integer in [1, {MAX_ELEMENTS}] (rounding "
                             f"limit, see cddopt.model.MAX_ELEMENTS), got {n_elements!r}")
    n_elements = int(n_elements)
    if theory not in _THEORIES:
        raise ParameterError(f"theory must be one of {_THEORIES}, got {theory!r}")
    return n_elements


def _section_properties(sec: CircularSection, params: BeamParameters, le: float, theory: str
                        ) -> tuple[float, float, float, float, float]:
    """EI, ρA, ρI, le and Φ = 12 EI / (κ G A le²) of one element (docs/model.md §2, 2.1 FE)."""
    E, rho = params.youngs_modulus, params.density
    EI = E * sec.second_moment
    rhoA = rho * sec.area
    if theory == "timoshenko":
        kappa = sec.shear_coefficient(params.poisson_ratio)
        phi = 12.0 * EI / (kappa * params.shear_modulus() * sec.area * le**2)
        rhoI = rho * sec.second_moment
    else:
        phi, rhoI = 0.0, 0.0
    return EI, rhoA, rhoI, le, phi


def _assemble_free_length(ke: np.ndarray, me: np.ndarray, n_elements: int
                          ) -> tuple[np.ndarray, np.ndarray]:
    """K, M of the free length in the module's DOF order, θ_0 dropped, x (still 0) in front."""
    # Node j (0..N) has w at 2j and θ at 2j+1 in the "beam numbering" (θ_0 included);
    # the global vector drops θ_0 and puts x in front.
    n_beam = 2 * (n_elements + 1)
    Kb = np.zeros((n_beam, n_beam))
    Mb = np.zeros((n_beam, n_beam))
    for e in range(n_elements):
        s = slice(2 * e, 2 * e + 4)
        Kb[s, s] += ke
        Mb[s, s] += me
    keep = np.r_[0, 2:n_beam]  # drop θ_0 (clamp rotation fixed)
    n_dof = 1 + keep.size
    K = np.zeros((n_dof, n_dof))
    M = np.zeros((n_dof, n_dof))
    K[1:, 1:] = Kb[np.ix_(keep, keep)]
    M[1:, 1:] = Mb[np.ix_(keep, keep)]
    return K, M


def _add_clamp_and_point_masses(K: np.ndarray, M: np.ndarray, params: BeamParameters,
                                length: float, rhoA: float, motor: int, root: int, tip: int
                                ) -> float:
    """Add the clamp spring (x–w_0), M + m_i(l) on x and m_g on w_N in place; M + m_i(l), kg."""
    k_clamp = params.clamp_stiffness
    K[motor, motor] += k_clamp
    K[root, root] += k_clamp
    K[motor, root] -= k_clamp
    K[root, motor] -= k_clamp
    m_above = (params.total_length - length) * rhoA  # m_i(l) = (L − l) ρA (docs/model.md §1)
    lumped = params.motor_mass + m_above
    M[motor, motor] += lumped
    M[tip, tip] += params.gripper_mass
    return lumped


def _rigid_vector(n_dof: int) -> np.ndarray:
    """r: 1 on x and on every w_j, 0 on every θ_j (so K r = 0)."""
    rigid = np.zeros(n_dof)
    rigid[0] = 1.0
    rigid[1] = 1.0
    rigid[2::2] = 1.0  # w_1 … w_N sit at even indices ≥ 2
    return rigid


@dataclass(frozen=True, slots=True)
class FEModes:
    """Free–free modes of the full FE model.

    Attributes
    ----------
    freq_hz : ndarray, shape (n,)
        Natural frequencies, Hz, ascending; ``freq_hz[0] == 0.0`` is the rigid mode.
    shapes : ndarray, shape (n_dof, n)
        Mass-normalised mode shapes in physical coordinates.
    """

    freq_hz: np.ndarray
    shapes: np.ndarray


def lowest_eigenpairs(K: np.ndarray, M: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``n`` lowest eigenpairs of ``K φ = λ M φ`` (K, M symmetric positive definite),
    without the eps·λ_max error of a direct solve.

    Parameters
    ----------
    K, M : ndarray, shape (N, N)
        Stiffness and mass, positive definite.
    n : int
        Number of eigenpairs, 1 ≤ n ≤ N.

    Returns
    -------
    lam : ndarray, shape (n,)
        Eigenvalues ω², (rad/s)², ascending.
    phi : ndarray, shape (N, n)
        Mass-normalised eigenvectors, ``φᵀ M φ = I``.

    Notes
    -----
    A direct ``eigh(K, M)`` has an absolute eigenvalue error of order eps·λ_max, and
    λ_max of a beam mesh grows as n_elements⁴ (shortest element, ``EI/(ρA le⁴)``): at
    2000 elements eps·λ_max exceeds ω₁² itself and the first mode came out 51 % off.
    The inverted problem ``M φ = μ K φ``, μ = 1/λ, after the Jacobi scaling
    ``D = diag(M)^-½`` (a congruence: same eigenvalues, eigenvectors ``D ψ``), has the
    wanted modes as its *largest* μ, and its absolute error eps·‖D M D‖·‖(D K D)⁻¹‖ is at
    most eps·cond(D M D)·μ_max (Rayleigh quotient of the lowest eigenvector of
    ``D K D``): a relative error of eps·cond(D M D) on λ₁ from the solve, independent of
    the mesh (cond(D M D) = 7 measured at 1500 elements).  What remains is the rounding
    of the stored K itself, which moves λ₁ by up to eps·|φ₁|ᵀ|K||φ₁|/λ₁ ≈ 3.8·eps·n⁴
    and sets :data:`cddopt.model.MAX_ELEMENTS` (measured first-mode errors against the
    analytic cantilever, r = 12 mm, l = 0.33 m: 1e-6 up to 800 elements and ≤ 3e-5 at
    1000 with this solve; 2.7e-4 at 400, 1.7e-2 at 800 and 0.51 at 2000 with the direct one).
    """
    K = np.asarray(K, dtype=float)
    M = np.asarray(M, dtype=float)
    N = K.shape[0]
    d = 1.0 / np.sqrt(np.diag(M))
    Ks = K * d[:, None] * d[None, :]
    Ms = M * d[:, None] * d[None, :]
    try:
        mu, psi = sla.eigh(0.5 * (Ms + Ms.T), 0.5 * (Ks + Ks.T),
                           subset_by_index=[N - n, N - 1])
    except np.linalg.LinAlgError:
        raise ModelError("stiffness matrix is not positive definite once the rigid mode is "
                         "removed: the structure has another mechanism") from None
    order = np.argsort(mu)[::-1]
    mu, psi = mu[order], psi[:, order]
    phi = psi * d[:, None]
    phi /= np.sqrt(np.einsum("ji,jk,ki->i", phi, M, phi))
    return 1.0 / mu, phi


def rigid_residual_bound(K: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Rounding bound on ``K @ r`` for a vector ``r`` that ``K`` annihilates exactly, per row.

    Parameters
    ----------
    K : ndarray, shape (n, n)
        Stiffness, N/m (or N/rad for rotation rows).
    r : ndarray, shape (n,)
        Candidate rigid-body vector.

    Returns
    -------
    ndarray, shape (n,)
        ``(k + 8) · eps · (|K| |r|)_i`` with ``k`` the non-zeros of the densest row.

    Notes
    -----
    Componentwise error analysis (Higham, *Accuracy and Stability of Numerical
    Algorithms*, 2nd ed., §3.5): the computed ``fl(K r)`` of a row with ``k`` non-zero
    products differs from the exact one by at most ``γ_k (|K||r|)_i ≈ k·eps·(|K||r|)_i``;
    the entries of ``K`` themselves carry the rounding of their element formula
    (``EI/le³`` times a constant: ≈ 5 operations) and of the assembly (≤ 2 additions
    per entry, two elements and the clamp spring), ≤ 8 eps relative, hence ``k + 8``.
    The bound is independent of the mesh's condition number (which reaches 1e13 at
    400 elements, where a solve-based test ``K_ii⁻¹ K_ib ≈ −r_i`` loses 1e-6 to
    conditioning alone) and, being relative to each row's own magnitude, still
    detects a stiffness to ground of ~1e3 N/m at 2000 elements.
    """
    absk = np.abs(K)
    k = int(np.count_nonzero(absk, axis=1).max()) if K.size else 0
    return (k + 8) * np.finfo(float).eps * (absk @ np.abs(r))


def check_rigid_vector(K: np.ndarray, r: np.ndarray) -> None:
    """Raise :class:`ModelError` unless ``K @ r`` vanishes to rounding (see
    :func:`rigid_residual_bound`): the structure must be free along ``r``."""
    res = np.abs(K @ r)
    bound = rigid_residual_bound(K, r)
    bad = res > bound
    if np.any(bad):
        j = int(np.argmax(np.where(bad, res - bound, -np.inf)))
        raise ModelError(f"stiffness matrix is not free along the rigid vector: |(K r)_{j}| "
                         f"= {res[j]:.3e} exceeds its rounding bound {bound[j]:.3e} (a "
                         "stiffness to ground?)")


def free_free_modes(
    K: np.ndarray, M: np.ndarray, rigid: np.ndarray, n_modes: int, pivot: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Modes of a structure with exactly one known rigid mode, the rigid mode separated exactly.

    Parameters
    ----------
    K, M : ndarray, shape (n, n)
        Symmetric stiffness and mass; ``K @ rigid`` must vanish (to rounding).
    rigid : ndarray, shape (n,)
        The rigid-body vector, with ``rigid[pivot] == 1``.
    n_modes : int
        Modes returned, rigid mode first (1 ≤ n_modes ≤ n).
    pivot : int
        DOF that carries the rigid coordinate (the boundary/motor DOF).

    Returns
    -------
    omega : ndarray, shape (n_modes,)
        Natural angular frequencies, rad/s; ``omega[0] == 0.0``.
    shapes : ndarray, shape (n, n_modes)
        Mass-normalised mode shapes.

    Notes
    -----
    With ``q = r x + E u`` (``E`` the unit vectors of every DOF but ``pivot``) the
    stiffness is ``blockdiag(0, Eᵀ K E)`` because ``K r = 0``; the momentum balance
    ``m_xx ẍ + m_xu ü = 0`` of the free structure eliminates ``x`` and leaves the
    flexible eigenproblem ``(Eᵀ K E, Eᵀ M E − m_ux m_xu / m_xx)``.  The rigid mode is
    therefore exactly 0 rad/s, whatever the spread of the stiffnesses.
    """
    K = np.asarray(K, dtype=float)
    M = np.asarray(M, dtype=float)
    r = np.asarray(rigid, dtype=float)
    n = K.shape[0]
    if not 1 <= n_modes <= n:
        raise ParameterError(f"n_modes must be in [1, {n}], got {n_modes!r}")
    if r[pivot] != 1.0:
        raise ModelError("rigid vector must be 1 on the pivot DOF")
    check_rigid_vector(K, r)
    others = np.array([j for j in range(n) if j != pivot], dtype=int)
    m_xx = float(r @ M @ r)
    m_xu = r @ M[:, others]
    omega = np.zeros(n_modes)
    shapes = np.zeros((n, n_modes))
    shapes[:, 0] = r / math.sqrt(m_xx)
    n_flex = n_modes - 1
    if n_flex:
        K_uu = K[np.ix_(others, others)]
        M_hat = M[np.ix_(others, others)] - np.outer(m_xu, m_xu) / m_xx
        lam, U = lowest_eigenpairs(K_uu, 0.5 * (M_hat + M_hat.T), n_flex)
        omega[1:] = np.sqrt(np.maximum(lam, 0.0))
        x = -(m_xu @ U) / m_xx  # zero momentum of each flexible mode
        Q = np.outer(r, x)
        Q[others, :] += U
        Q /= np.sqrt(np.einsum("ji,jk,ki->i", Q, M, Q))
        shapes[:, 1:] = Q
    return omega, shapes


def fe_modes(fe: BeamFE, n_modes: int = 4) -> FEModes:
    """The first ``n_modes`` free–free modes of the full FE model, rigid mode first.

    The rigid mode is separated exactly (module notes), so its frequency is 0.0 Hz and
    the flexible frequencies are unpolluted by the 2.5e11 N/m clamp stiffness.

    Parameters
    ----------
    fe : BeamFE
    n_modes : int
        Number of modes returned, rigid mode included (≥ 1).

    Returns
    -------
    FEModes
    """
    omega, shapes = free_free_modes(fe.K, fe.M, fe.rigid_mode, n_modes, pivot=fe.motor_dof)
    return FEModes(freq_hz=_readonly(omega / (2 * math.pi)), shapes=_readonly(shapes))
