"""Does the gripper come to rest on the motor after the length changed under load?

One 0.1 m move of configs/pick-place.yaml's ``move`` profile driven open loop by the mass
feedforward alone (F_m = m a_r, then F_m = 0), with Z going 0.53 → 0.33 m at several
speeds, then 3 s at rest; the beam block alone (no frame, no PID), fixed-step RK4
(h = 50 µs, matrices at every stage point).  It prints x_g − x_m (µm) over time for
three models of the beam:

* ``paper``  — the LPV model with x_g = ∬ a_g (``gripper_output: paper_double_integral``);
* ``reldef`` — the LPV model with x_g = x_m + d (``relative_deflection``);
* ``cb``     — a Craig–Bampton model whose M, K, C are interpolated in l on the fit grid
  (mode signs fixed by the tip; momentum form d(M η̇)/dt = B F_m − C η̇ − K η), the
  physically consistent yardstick: a beam at rest has x_g = x_m (docs/model.md §2.4).

    .venv/bin/python benchmarks/lpv_drift.py [RADIUS_M]      # ~3 min on 2 busy cores
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np

from cddopt.closed_loop import ClosedLoopModel
from cddopt.study import physics
from cddopt.study.schema import load_study
from cddopt.trajectories import constant_length, table_length

H = 5e-5          # s, RK4 step (ω_max h = 0.4 for the 1.3 kHz second mode of r = 20 mm)
T = 3.0           # s
STUDY = Path(__file__).resolve().parents[1] / "configs" / "pick-place.yaml"


def _rk4(length, mats, n, force):
    N = int(round(T / H))
    t = np.arange(N + 1) * H
    ts = np.concatenate([t[:-1], t[:-1] + H / 2, t[1:]])
    A, B = mats(length(ts))
    F = force(ts)
    x = np.zeros(n)
    X = np.empty((N + 1, n))
    X[0] = x

    def f(i, x):
        return A[i] @ x + B[i] * F[i]

    for k in range(N):
        k1 = f(k, x)
        k2 = f(N + k, x + H / 2 * k1)
        k3 = f(N + k, x + H / 2 * k2)
        k4 = f(2 * N + k, x + H * k3)
        x = x + H / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        X[k + 1] = x
    return t, X


def _lpv(lpv):
    cl = ClosedLoopModel(lpv)
    nb = cl.n_beam

    def mats(L):
        uL, inv = np.unique(L, return_inverse=True)
        A, B = cl.beam_matrices(uL)
        return A[inv], B[inv]

    return mats, nb, lambda X, L: (X @ cl.c_g[:nb], X @ cl.c_m[:nb])


def _cb(study, radius, grid):
    fes = physics.fe_models(study, radius, grid)
    Ms, Ks, Cs, Pt = [], [], [], []
    for cb, fe in zip(physics.cb_models(study, fes), fes, strict=True):
        s = np.sign(cb.Psi[fe.tip_dof, 1:])
        Tm = np.diag(np.r_[1.0, s])
        Ms.append(Tm @ cb.M_r @ Tm)
        Ks.append(Tm @ cb.K_r @ Tm)
        Cs.append(Tm @ cb.C_r @ Tm)
        Pt.append(cb.Psi[fe.tip_dof] * np.r_[1.0, s])
    Ms, Ks, Cs, Pt = map(np.array, (Ms, Ks, Cs, Pt))

    def interp(arr, L):
        flat = arr.reshape(arr.shape[0], -1)
        return np.stack([np.interp(L, grid, flat[:, i]) for i in range(flat.shape[1])],
                        -1).reshape((len(L),) + arr.shape[1:])

    def mats(L):
        uL, inv = np.unique(L, return_inverse=True)
        M, K, C = interp(Ms, uL), interp(Ks, uL), interp(Cs, uL)
        Mi = np.linalg.inv(M)
        A = np.zeros((uL.size, 6, 6))
        B = np.zeros((uL.size, 6))
        A[:, :3, 3:] = Mi
        A[:, 3:, :3] = -K
        A[:, 3:, 3:] = -C @ Mi
        B[:, 3] = 1.0
        return A[inv], B[inv]

    return mats, 6, lambda X, L: (np.sum(interp(Pt, L) * X[:, :3], axis=1), X[:, 0])


def main() -> None:
    radius = float(sys.argv[1]) if len(sys.argv) > 1 else 0.012
    study = load_study(STUDY)
    lpv = physics.fit_radius(study, radius)
    m = physics.moving_mass(study, radius)
    ref = physics.reference_of(study.trajectories["move"])
    grid, _ = physics.grid_lengths(study)
    models = {"paper": _lpv(dataclasses.replace(lpv, gripper_output="paper_double_integral")),
              "reldef": _lpv(dataclasses.replace(lpv, gripper_output="relative_deflection")),
              "cb": _cb(study, radius, grid)}
    cases = [("l = 0.53 m constant", constant_length(0.53))]
    for slow in (1, 2, 4, 8):
        cases.append((f"Z 0.53 -> 0.33 m in {0.1 * slow:.1f} s from 0.0993 s",
                      table_length([0, 0.0993, 0.0993 + 0.1 * slow, T],
                                   [0.53, 0.53, 0.33, 0.33])))
    cases.append(("Z 0.53 -> 0.33 m in 0.1 s from 0.2 s (X at rest)",
                  table_length([0, 0.2, 0.3, T], [0.53, 0.53, 0.33, 0.33])))
    probe = (0.3, 0.5, 1.0, 2.0, 3.0)
    print(f"r = {radius * 1e3:g} mm; x_g - x_m [um] at t = {probe} s; x_m(3 s) - 0.1 m [um]")
    for label, length in cases:
        print(label)
        for name, (mats, n, out) in models.items():
            t, X = _rk4(length, mats, n, lambda ts: m * ref.acceleration(ts, "right"))
            xg, xm = out(X, length(t))
            row = " ".join(f"{1e6 * np.interp(p, t, xg - xm):9.2f}" for p in probe)
            print(f"  {name:6s} {row} | {1e6 * (xm[-1] - 0.1):9.2f}", flush=True)


if __name__ == "__main__":
    main()
