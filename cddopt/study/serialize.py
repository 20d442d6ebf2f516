"""Stage results ↔ cache payloads (nested dicts of arrays, scalars and strings).

Every ``*_to_payload`` has an exact inverse ``*_from_payload``; tests check round trips.
FE matrices are stored in CSR form (they are banded: ~7 non-zeros a row).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.polynomial import Polynomial

from cddopt.chain import BeamLPV
from cddopt.fem import BeamFE, _readonly
from cddopt.lpv import AffineLPV, Basis, FittedQuantity, TrackedRoots, _Section
from cddopt.reduction import CBModel
from cddopt.tuning import TuningResult

__all__ = [
    "fe_from_payload", "fe_to_payload", "cb_from_payload", "cb_to_payload",
    "lpv_from_payload", "lpv_to_payload", "tuning_from_payload", "tuning_to_payload",
]


# --------------------------------------------------------------------------- FE
def _csr(a: np.ndarray) -> dict[str, Any]:
    m = sp.csr_matrix(np.asarray(a))
    return {"data": m.data, "indices": m.indices.astype(np.int64),
            "indptr": m.indptr.astype(np.int64), "shape": np.array(m.shape, np.int64)}


def _dense(p: dict[str, Any]) -> np.ndarray:
    return sp.csr_matrix((p["data"], p["indices"], p["indptr"]),
                         shape=tuple(int(x) for x in p["shape"])).toarray()


def fe_to_payload(fe: BeamFE) -> dict[str, Any]:
    return {
        "length": fe.length, "radius": fe.radius, "n_elements": fe.n_elements,
        "theory": fe.theory, "M": _csr(fe.M), "K": _csr(fe.K), "motor_dof": fe.motor_dof,
        "root_dof": fe.root_dof, "tip_dof": fe.tip_dof, "rigid_mode": np.asarray(fe.rigid_mode),
        "lumped_motor_mass": fe.lumped_motor_mass, "beam_mass": fe.beam_mass,
    }


def fe_from_payload(p: dict[str, Any]) -> BeamFE:
    return BeamFE(
        length=float(p["length"]), radius=float(p["radius"]), n_elements=int(p["n_elements"]),
        theory=str(p["theory"]), M=_readonly(_dense(p["M"])), K=_readonly(_dense(p["K"])),
        motor_dof=int(p["motor_dof"]), root_dof=int(p["root_dof"]), tip_dof=int(p["tip_dof"]),
        rigid_mode=_readonly(p["rigid_mode"]), lumped_motor_mass=float(p["lumped_motor_mass"]),
        beam_mass=float(p["beam_mass"]),
    )


# --------------------------------------------------------------------------- CB
_CB_ARRAYS = ("fixed_interface_hz", "Psi", "M_r", "K_r", "C_r", "freq_hz", "A", "B", "C_acc",
              "D_acc", "C_disp")


def cb_to_payload(cb: CBModel) -> dict[str, Any]:
    out: dict[str, Any] = {"length": cb.length, "radius": cb.radius, "n_modes": cb.n_modes,
                           "damping_ratio": cb.damping_ratio}
    out.update({k: np.asarray(getattr(cb, k)) for k in _CB_ARRAYS})
    return out


def cb_from_payload(p: dict[str, Any]) -> CBModel:
    return CBModel(length=float(p["length"]), radius=float(p["radius"]),
                   n_modes=int(p["n_modes"]), damping_ratio=float(p["damping_ratio"]),
                   **{k: _readonly(p[k]) for k in _CB_ARRAYS})


# --------------------------------------------------------------------------- LPV
def _laws(qs: tuple[FittedQuantity, ...]) -> list[dict[str, Any]]:
    return [{"name": q.name, "coef": q.poly.coef, "domain": q.poly.domain,
             "window": q.poly.window} for q in qs]


def _unlaws(ps: list[dict[str, Any]]) -> tuple[FittedQuantity, ...]:
    return tuple(FittedQuantity(str(p["name"]), Polynomial(p["coef"], domain=p["domain"],
                                                           window=p["window"])) for p in ps)


def _sec(s: _Section) -> str:
    return ";".join([f"{s.pole[0]}:{s.pole[1]}"] + [f"{f}:{i}" for f, i in s.zeros])


def _unsec(text: str) -> _Section:
    parts = [(p.split(":")[0], int(p.split(":")[1])) for p in text.split(";")]
    return _Section(pole=parts[0], zeros=tuple(parts[1:]))  # type: ignore[arg-type]


def _affine_to_payload(m: AffineLPV) -> dict[str, Any]:
    return {
        "output": m.output,
        "basis": {"name": m.basis.name, "degree": m.basis.degree, "exponent": m.basis.exponent},
        "length_range": np.array(m.length_range), "grid": np.asarray(m.grid),
        **{k: _laws(getattr(m, k)) for k in ("pole_omega", "pole_zeta", "pole_real",
                                             "zero_omega", "zero_zeta", "zero_real")},
        "gain": _laws((m.gain,))[0],
        "tracked_poles": {"complex": m.tracked_poles.complex_roots,
                          "real": m.tracked_poles.real_roots},
        "tracked_zeros": {"complex": m.tracked_zeros.complex_roots,
                          "real": m.tracked_zeros.real_roots},
        "tracked_gain": np.asarray(m.tracked_gain),
        "sections": [_sec(s) for s in m.sections],
        "gain_kind": m.gain_kind,
    }


def _affine_from_payload(p: dict[str, Any]) -> AffineLPV:
    b = p["basis"]
    return AffineLPV(
        output=str(p["output"]),
        basis=Basis(str(b["name"]), int(b["degree"]), float(b["exponent"])),  # type: ignore[arg-type]
        length_range=(float(p["length_range"][0]), float(p["length_range"][1])),
        grid=np.asarray(p["grid"]),
        **{k: _unlaws(p[k]) for k in ("pole_omega", "pole_zeta", "pole_real", "zero_omega",
                                      "zero_zeta", "zero_real")},
        gain=_unlaws([p["gain"]])[0],
        tracked_poles=TrackedRoots(np.asarray(p["tracked_poles"]["complex"]),
                                   np.asarray(p["tracked_poles"]["real"])),
        tracked_zeros=TrackedRoots(np.asarray(p["tracked_zeros"]["complex"]),
                                   np.asarray(p["tracked_zeros"]["real"])),
        tracked_gain=np.asarray(p["tracked_gain"]),
        sections=tuple(_unsec(s) for s in p["sections"]),
        gain_kind=str(p["gain_kind"]),
    )


def lpv_to_payload(m: BeamLPV) -> dict[str, Any]:
    out = {"radius": m.radius, "ag": _affine_to_payload(m.ag), "am": _affine_to_payload(m.am)}
    if m.gripper_output != "paper_double_integral":  # the paper's payload stays as it was
        out["gripper_output"] = m.gripper_output
    return out


def lpv_from_payload(p: dict[str, Any]) -> BeamLPV:
    return BeamLPV(float(p["radius"]), _affine_from_payload(p["ag"]),
                   _affine_from_payload(p["am"]),
                   str(p.get("gripper_output", "paper_double_integral")))


# --------------------------------------------------------------------------- tuning
_TUNING_FIELDS = ("controller", "success", "status", "message", "n_iterations",
                  "n_evaluations", "cost", "initial_cost", "stable", "tv1", "tv2", "wall_s",
                  "converged")
_TUNING_ARRAYS = ("gains", "initial_gains", "cost_history", "start_gains", "start_costs")


def tuning_to_payload(t: TuningResult) -> dict[str, Any]:
    """``cost_history`` (cost of every simulation, in order) lets a report plot LM
    progress; ``at_bounds`` is stored as one ``";"``-joined string ("" if none)."""
    out: dict[str, Any] = {k: getattr(t, k) for k in _TUNING_FIELDS}
    out.update({k: np.asarray(getattr(t, k), dtype=float) for k in _TUNING_ARRAYS})
    out["at_bounds"] = ";".join(t.at_bounds)
    return out


def tuning_from_payload(p: dict[str, Any]) -> TuningResult:
    # the pipeline keeps the wall time out of cached payloads (it is provenance, and
    # differs at every computation): nan when absent
    kw = {k: p[k] for k in _TUNING_FIELDS if k != "wall_s"}
    kw["wall_s"] = float(p.get("wall_s", float("nan")))
    kw["converged"] = bool(kw["converged"])
    arrays = {k: np.asarray(p[k], dtype=float) for k in _TUNING_ARRAYS}
    bounds = str(p["at_bounds"])
    return TuningResult(**kw, **arrays, at_bounds=tuple(bounds.split(";")) if bounds else ())
