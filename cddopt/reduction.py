"""Stage 2 — Craig–Bampton reduction and the SIMO state-space model (paper eqs. 3–9).

Boundary set: the motor translation ``x`` (one constraint mode).  Interior set: every
beam DOF.  With the interior partition ``i`` and boundary ``b``::

    Ψ = [[ I        , 0  ],        q = Ψ η,   η = [x, φ_1 … φ_n]
         [ −K_ii⁻¹K_ib, Φ_k]]

``Φ_k`` holds the ``n`` lowest fixed-interface normal modes (x held at 0), mass
normalised, so ``Φ_kᵀ M_ii Φ_k = I`` and ``Φ_kᵀ K_ii Φ_k = diag(ω_k²)``.  For this
structure the constraint mode is the rigid translation, so the reduced boundary
stiffness ``K_bb − K_bi K_ii⁻¹ K_ib`` is zero in exact arithmetic; ``K r = 0`` is
checked row by row against its rounding bound, the condensed row is checked to vanish
to rounding, and then set to exactly 0.

Damping: modal damping ζ on the flexible modes of the *reduced* model (its
free–free modes, rigid mode undamped), i.e. ``C_r = M_r Φ_r diag(0, 2ζω_1, …) Φ_rᵀ M_r``.

State space (paper eqs. 8–9), in the modal coordinates ξ of the reduced model
(``η = Φ_r ξ``, ``Φ_rᵀ M_r Φ_r = I``)::

    ẋ = [[0, I], [−Ω², −2ζΩ]] x + [0; Φ_rᵀ Ψ_uᵀ] F_m,     x = [ξ; ξ̇]
    displacement  y = Ψ_y Φ_r ξ
    acceleration  a = Ψ_y Φ_r ξ̈ = Ψ_y Φ_r (−Ω² ξ − 2ζΩ ξ̇ + Φ_rᵀ Ψ_uᵀ F_m)

``Ψ_u`` is the row of Ψ at the motor DOF and ``Ψ_y`` the rows at the gripper (tip)
and the motor; the output order is ``(a_g, a_m)``.  The acceleration outputs have a
direct feedthrough D (the reduced model is mass-coupled).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from cddopt.errors import ModelError, ParameterError
from cddopt.fem import (
    BeamFE,
    _readonly,
    check_rigid_vector,
    free_free_modes,
    lowest_eigenpairs,
    rigid_residual_bound,
)

__all__ = ["CBModel", "Output", "craig_bampton"]

Output = Literal["ag", "am", "xg", "xm"]
#: Order of the SIMO outputs.
OUTPUTS: tuple[str, str] = ("ag", "am")


@dataclass(frozen=True, slots=True)
class CBModel:
    """Craig–Bampton reduced model at one length.

    Attributes
    ----------
    length, radius : float
        m.
    n_modes : int
        Fixed-interface modes kept.
    damping_ratio : float
        ζ applied to the reduced model's flexible modes.
    fixed_interface_hz : ndarray, shape (n_modes,)
        Fixed-interface natural frequencies, Hz.
    Psi : ndarray, shape (n_dof, 1 + n_modes)
        CB transformation, q = Ψ η.
    M_r, K_r, C_r : ndarray, shape (1 + n_modes, 1 + n_modes)
        Reduced mass, stiffness and damping in η = [x, φ].
    freq_hz : ndarray, shape (1 + n_modes,)
        Free–free natural frequencies of the reduced model, Hz, rigid mode 0.0 first.
    A, B : ndarray
        State matrices, shapes (2m, 2m) and (2m, 1), m = 1 + n_modes.
    C_acc, D_acc : ndarray
        Acceleration outputs (a_g, a_m): shapes (2, 2m), (2, 1); m/s² per N.
    C_disp : ndarray, shape (2, 2m)
        Displacement outputs (x_g, x_m), m per N (no feedthrough).
    """

    length: float
    radius: float
    n_modes: int
    damping_ratio: float
    fixed_interface_hz: np.ndarray
    Psi: np.ndarray
    M_r: np.ndarray
    K_r: np.ndarray
    C_r: np.ndarray
    freq_hz: np.ndarray
    A: np.ndarray
    B: np.ndarray
    C_acc: np.ndarray
    D_acc: np.ndarray
    C_disp: np.ndarray

    @property
    def n_states(self) -> int:
        return self.A.shape[0]

    def siso(self, output: Output) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(A, B, C, D)`` from F_m to one output: ``"ag"``, ``"am"``, ``"xg"`` or ``"xm"``."""
        rows = {"ag": 0, "am": 1, "xg": 0, "xm": 1}
        if output not in rows:
            raise ParameterError(f"output must be one of {tuple(rows)}, got {output!r}")
        k = rows[output]
        if output.startswith("a"):
            C, D = self.C_acc[k : k + 1], self.D_acc[k : k + 1]
        else:
            C, D = self.C_disp[k : k + 1], np.zeros((1, 1))
        return self.A, self.B, C, D

    def frf(self, output: Output, freq_hz: np.ndarray) -> np.ndarray:
        """Complex frequency response of one output per N of F_m at ``freq_hz`` (Hz)."""
        A, B, C, D = self.siso(output)
        s = 2j * math.pi * np.asarray(freq_hz, dtype=float)
        n = A.shape[0]
        out = np.empty(s.shape, dtype=complex)
        for k, sk in enumerate(s.ravel()):
            out.flat[k] = (C @ np.linalg.solve(sk * np.eye(n) - A, B))[0, 0] + D[0, 0]
        return out


def craig_bampton(
    fe: BeamFE, n_modes: int = 2, damping_ratio: float = 0.01
) -> CBModel:
    """Reduce the FE model by Craig–Bampton with the motor translation as boundary DOF.

    Parameters
    ----------
    fe : BeamFE
        Full model from :func:`cddopt.fem.assemble_beam`.
    n_modes : int
        Fixed-interface normal modes kept, 1 ≤ n_modes ≤ n_dof − 1 (default 2, the paper).
        Keeping all ``n_dof − 1`` reproduces the full model exactly.
    damping_ratio : float
        Modal damping ratio ζ of the reduced flexible modes, in [0, 1).

    Returns
    -------
    CBModel

    Raises
    ------
    ParameterError
        If ``n_modes`` or ``damping_ratio`` is out of range.

    Notes
    -----
    See the module docstring for the equations.  Reference: Craig & Bampton (1968);
    da Silva et al. (2008) eqs. (3)–(9).

    Examples
    --------
    With every interior mode kept the reduced model has the full model's free–free
    frequencies, the rigid mode exactly at 0 Hz:

    >>> import numpy as np
    >>> from cddopt.fem import assemble_beam, fe_modes
    >>> fe = assemble_beam(0.012, 0.43, n_elements=4)
    >>> cb = craig_bampton(fe, n_modes=fe.n_dof - 1)
    >>> float(cb.freq_hz[0]), bool(np.allclose(cb.freq_hz, fe_modes(fe, fe.n_dof).freq_hz))
    (0.0, True)
    """
    n_modes = _check_cb_arguments(fe, n_modes, damping_ratio)
    Psi, lam, omega_k = _cb_transformation(fe, n_modes)
    M_r, K_r = _reduced_mass_stiffness(fe, Psi, lam)
    omega_r, Phi_r, zeta, C_r = _reduced_modes_damping(M_r, K_r, damping_ratio)
    A, B, C_acc, D_acc, C_disp = _modal_state_space(fe, Psi, Phi_r, omega_r, zeta)
    return CBModel(
        length=fe.length,
        radius=fe.radius,
        n_modes=n_modes,
        damping_ratio=float(damping_ratio),
        fixed_interface_hz=_readonly(omega_k / (2 * math.pi)),
        Psi=_readonly(Psi),
        M_r=_readonly(M_r),
        K_r=_readonly(K_r),
        C_r=_readonly(0.5 * (C_r + C_r.T)),
        freq_hz=_readonly(omega_r / (2 * math.pi)),
        A=_readonly(A),
        B=_readonly(B),
        C_acc=_readonly(C_acc),
        D_acc=_readonly(D_acc),
        C_disp=_readonly(C_disp),
    )


def _check_cb_arguments(fe: BeamFE, n_modes: int, damping_ratio: float) -> int:
    """``n_modes`` as an int in [1, n_dof − 1] and ζ in [0, 1), or a ParameterError."""
    n_int = fe.n_dof - 1
    if isinstance(n_modes, bool) or not isinstance(n_modes, (int, np.integer)) or not (
        1 <= n_modes <= n_int
    ):
        raise ParameterError(
            f"n_modes must be an integer in [1, {n_int}] (interior DOFs), got {n_modes!r}"
        )
    if not (0.0 <= damping_ratio < 1.0):
        raise ParameterError(f"damping_ratio must be in [0, 1), got {damping_ratio!r}")
    return int(n_modes)


def _cb_transformation(fe: BeamFE, n_modes: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ψ = [[1, 0], [−K_ii⁻¹K_ib, Φ_k]], ω_k² and ω_k (rad/s) (docs/model.md §2, eqs. 3–4)."""
    M, K = np.asarray(fe.M), np.asarray(fe.K)
    b = np.array([fe.motor_dof])
    i = fe.interior
    K_ii = K[np.ix_(i, i)]
    M_ii = M[np.ix_(i, i)]

    # Constraint mode.  K r = 0 for the rigid vector r, so −K_ii⁻¹ K_ib = r_i exactly
    # (rows i of K r = K_ii r_i + K_ib); r_i is used as is.  What is checked is that
    # premise, K r = 0 to rounding, row by row (fem.rigid_residual_bound) — not the
    # solve −K_ii⁻¹ K_ib, whose forward error grows with cond(K_ii) ∝ n_elements⁴
    # (4.7e12 at 400 elements) and is a property of the solver, not of the structure.
    r = np.asarray(fe.rigid_mode)
    check_rigid_vector(K, r)
    psi_c = r[i][:, None]
    lam, Phi_k = lowest_eigenpairs(K_ii, M_ii, n_modes)  # mesh-independent accuracy
    omega_k = np.sqrt(np.maximum(lam, 0.0))
    m = 1 + n_modes
    Psi = np.zeros((fe.n_dof, m))
    Psi[b, 0] = 1.0
    Psi[i, :1] = psi_c
    Psi[i, 1:] = Phi_k
    return Psi, lam, omega_k


def _reduced_mass_stiffness(fe: BeamFE, Psi: np.ndarray, lam: np.ndarray
                            ) -> tuple[np.ndarray, np.ndarray]:
    """M_r = Ψᵀ M Ψ, K_r = blockdiag(0, ω_k²) once Ψ_cᵀ K Ψ ≈ 0 (docs/model.md §2, eq. 5)."""
    M, K = np.asarray(fe.M), np.asarray(fe.K)
    r = np.asarray(fe.rigid_mode)
    m = Psi.shape[1]
    M_r = Psi.T @ M @ Psi
    K_r = Psi.T @ K @ Psi
    # The boundary is free: its condensed stiffness row Ψ_cᵀ K Ψ = (K r)ᵀ Ψ must vanish
    # (module notes) — to the rounding of K r (bounded above) carried through Ψ, plus
    # that of the n_dof-term dot products themselves.
    eps = np.finfo(float).eps
    row_bound = (rigid_residual_bound(K, r) @ np.abs(Psi)
                 + fe.n_dof * eps * (np.abs(r) @ np.abs(K) @ np.abs(Psi)))
    if np.any(np.abs(K_r[0]) > row_bound):
        raise ModelError(
            f"condensed boundary stiffness {K_r[0, 0]:.3e} N/m is not ~0: the structure "
            "is not free along X"
        )
    K_r = np.zeros((m, m))
    K_r[1:, 1:] = np.diag(lam)
    M_r = 0.5 * (M_r + M_r.T)
    return M_r, K_r


def _reduced_modes_damping(M_r: np.ndarray, K_r: np.ndarray, damping_ratio: float
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """ω_r (rad/s), Φ_r, ζ and C_r = M_r Φ_r diag(2ζω_r) Φ_rᵀ M_r (docs/model.md §2, eq. 5)."""
    m = M_r.shape[0]
    rigid = np.zeros(m)
    rigid[0] = 1.0
    omega_r, Phi_r = free_free_modes(K_r, M_r, rigid, m, pivot=0)
    zeta = np.full(m, float(damping_ratio))
    zeta[0] = 0.0
    C_r = M_r @ Phi_r @ np.diag(2.0 * zeta * omega_r) @ Phi_r.T @ M_r
    return omega_r, Phi_r, zeta, C_r


def _modal_state_space(fe: BeamFE, Psi: np.ndarray, Phi_r: np.ndarray, omega_r: np.ndarray,
                       zeta: np.ndarray) -> tuple[np.ndarray, ...]:
    """A = [[0, I], [−Ω², −2ζΩ]], B = [0; Φ_rᵀΨ_uᵀ], C, D (docs/model.md §2, eqs. 7–9)."""
    m = Psi.shape[1]
    Psi_u = Psi[fe.motor_dof]  # force influence (row of Ψ at the motor)
    Psi_y = Psi[[fe.tip_dof, fe.motor_dof]]  # (x_g, x_m)
    b_modal = Phi_r.T @ Psi_u
    C_disp_q = Psi_y @ Phi_r
    A = np.zeros((2 * m, 2 * m))
    A[:m, m:] = np.eye(m)
    A[m:, :m] = -np.diag(omega_r**2)
    A[m:, m:] = -np.diag(2.0 * zeta * omega_r)
    B = np.zeros((2 * m, 1))
    B[m:, 0] = b_modal
    C_acc = C_disp_q @ A[m:, :]
    D_acc = (C_disp_q @ b_modal)[:, None]
    C_disp = np.hstack([C_disp_q, np.zeros((2, m))])
    return A, B, C_acc, D_acc, C_disp
