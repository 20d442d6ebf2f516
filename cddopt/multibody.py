"""Stage 5a — the configuration-independent subsystem as a linear multibody model.

The frame/carriage of docs/model.md §1 is a chain of two rigid bodies on springs and dampers::

    ground —(k_f, c_f)— frame (m_f) —(k_c, c_c)— carriage (m_c)

with coordinates ``q = [x_f, x_c]`` (absolute translations along X, m).  The linear
motor pushes the X motor with F_m and the carriage with the reaction −F_m; the
encoder reads x_m − x_c, so the measured output of this subsystem is x_c.

Equations of motion (second order, then first order with ``z = [q; q̇]``)::

    M q̈ + C q̇ + K q = b F_m,            y = cᵀ q

    M = [[m_f, 0], [0, m_c]]
    K = [[k_f + k_c, −k_c], [−k_c, k_c]]
    C = [[c_f + c_c, −c_c], [−c_c, c_c]]
    b = [0, −1]ᵀ  (reaction on the carriage),   c = [0, 1]ᵀ  (x_c)

    ż = [[0, I], [−M⁻¹K, −M⁻¹C]] z + [0; M⁻¹ b] F_m

The model does not depend on the beam length (configuration-independent).  Any
other topology — more bodies, another force or sensor location — is given by its
own ``M, K, C, b, c`` through :meth:`MultibodyModel.from_matrices`.

References
----------
da Silva, Desmet, Van Brussel (2008), Sec. III-B (the frame/carriage modelled in a
multibody code and co-simulated with the LPV beam model).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cddopt.errors import ParameterError
from cddopt.model import FrameCarriage

__all__ = ["MultibodyModel", "frame_carriage_model"]


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, slots=True)
class MultibodyModel:
    """A linear multibody model ``M q̈ + C q̇ + K q = b F_m``, measured output ``y = cᵀq``.

    Attributes
    ----------
    M, K, C : ndarray, shape (n_dof, n_dof)
        Mass (kg), stiffness (N/m) and damping (N s/m) matrices; M symmetric positive
        definite, K and C symmetric positive semidefinite.
    force : ndarray, shape (n_dof,)
        Influence vector of the motor force F_m (−1 on the carriage for docs/model.md §1).
    output : ndarray, shape (n_dof,)
        Measurement vector of the position sent to the encoder (x_c for docs/model.md §1), m.
    dof_names : tuple of str
        Names of the coordinates, e.g. ``("frame", "carriage")``.
    """

    M: np.ndarray
    K: np.ndarray
    C: np.ndarray
    force: np.ndarray
    output: np.ndarray
    dof_names: tuple[str, ...]

    @classmethod
    def from_matrices(cls, M, K, C, force, output, dof_names=None) -> MultibodyModel:
        """Build and validate a model from arbitrary matrices (any topology).

        Raises
        ------
        ParameterError
            Wrong shapes, non-finite entries, M not symmetric positive definite, or K, C
            not symmetric positive semidefinite.
        """
        M = np.atleast_2d(np.asarray(M, dtype=float))
        n = M.shape[0]
        K = np.atleast_2d(np.asarray(K, dtype=float))
        C = np.atleast_2d(np.asarray(C, dtype=float))
        force = np.asarray(force, dtype=float).ravel()
        output = np.asarray(output, dtype=float).ravel()
        for name, a, shape in (("M", M, (n, n)), ("K", K, (n, n)), ("C", C, (n, n)),
                               ("force", force, (n,)), ("output", output, (n,))):
            if a.shape != shape:
                raise ParameterError(f"{name} must have shape {shape}, got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ParameterError(f"{name} must be finite")
        for name, a, strict in (("M", M, True), ("K", K, False), ("C", C, False)):
            scale = max(np.abs(a).max(), 1e-300)
            if np.abs(a - a.T).max() > 1e-12 * scale:
                raise ParameterError(f"{name} must be symmetric")
            ev = np.linalg.eigvalsh(0.5 * (a + a.T))
            if (strict and ev.min() <= 0) or ev.min() < -1e-12 * scale:
                kind = "positive definite" if strict else "positive semidefinite"
                raise ParameterError(f"{name} must be {kind}, smallest eigenvalue {ev.min():g}")
        if dof_names is None:
            dof_names = tuple(f"q{i}" for i in range(n))
        dof_names = tuple(str(s) for s in dof_names)
        if len(dof_names) != n:
            raise ParameterError(f"dof_names must have {n} entries, got {len(dof_names)}")
        return cls(_ro(M), _ro(K), _ro(C), _ro(force), _ro(output), dof_names)

    @property
    def n_dof(self) -> int:
        return self.M.shape[0]

    @property
    def n_states(self) -> int:
        return 2 * self.n_dof

    def state_space(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``A, B, C`` of ``ż = A z + B F_m``, ``y = C z`` with ``z = [q; q̇]``.

        Returns
        -------
        A : ndarray, shape (2 n_dof, 2 n_dof)
        B : ndarray, shape (2 n_dof,)
        C : ndarray, shape (2 n_dof,)
            Row that measures ``y = cᵀ q`` (m).
        """
        n = self.n_dof
        Minv = np.linalg.inv(self.M)
        A = np.zeros((2 * n, 2 * n))
        A[:n, n:] = np.eye(n)
        A[n:, :n] = -Minv @ self.K
        A[n:, n:] = -Minv @ self.C
        B = np.concatenate([np.zeros(n), Minv @ self.force])
        Cy = np.concatenate([self.output, np.zeros(n)])
        return A, B, Cy

    def natural_frequencies_hz(self) -> np.ndarray:
        """Undamped natural frequencies, Hz, ascending (solutions of det(K − ω²M) = 0)."""
        L = np.linalg.cholesky(self.M)
        Li = np.linalg.inv(L)
        lam = np.linalg.eigvalsh(Li @ self.K @ Li.T)
        return np.sqrt(np.maximum(lam, 0.0)) / (2 * math.pi)


def frame_carriage_model(frame: FrameCarriage | None = None) -> MultibodyModel:
    """The frame/carriage chain of docs/model.md §1 (module notes for the matrices).

    Parameters
    ----------
    frame : FrameCarriage, optional
        Masses (kg), stiffnesses (N/m) and dampings (N s/m); default docs/model.md §1 values.

    Returns
    -------
    MultibodyModel
        Coordinates ``(frame, carriage)``, force ``[0, −1]``, output x_c.

    Examples
    --------
    A single mass on a spring, checked against ω = √(k/m):

    >>> m = MultibodyModel.from_matrices([[2.0]], [[8.0]], [[0.0]], [1.0], [1.0])
    >>> round(float(m.natural_frequencies_hz()[0] * 2 * math.pi), 12)
    2.0
    >>> frame_carriage_model().dof_names
    ('frame', 'carriage')
    """
    f = frame or FrameCarriage()
    M = np.diag([f.frame_mass, f.carriage_mass])
    K = np.array([[f.frame_stiffness + f.carriage_stiffness, -f.carriage_stiffness],
                  [-f.carriage_stiffness, f.carriage_stiffness]])
    C = np.array([[f.frame_damping + f.carriage_damping, -f.carriage_damping],
                  [-f.carriage_damping, f.carriage_damping]])
    return MultibodyModel.from_matrices(M, K, C, [0.0, -1.0], [0.0, 1.0],
                                        ("frame", "carriage"))
