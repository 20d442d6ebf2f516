"""Point-to-point profiles (cddopt.trajectories.point_to_point) against answers computed
elsewhere: an independent integration of the jerk (scipy), closed forms of the
reduced-velocity and reduced-acceleration moves, and the grid the solvers march on."""

from __future__ import annotations

import textwrap

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cddopt.errors import ParameterError
from cddopt.timegrid import build_grid, output_times
from cddopt.trajectories import constant_length, point_to_point

V, A, J = 2.0, 30.0, 1000.0


def _integrate_jerk(prof):
    """p, v, a at every knot from the jerk alone (solve_ivp, restarted at each knot)."""
    x = np.zeros(3)
    out = [x.copy()]
    for k in range(prof.times.size - 1):
        t0, t1 = prof.times[k], prof.times[k + 1]
        jk = float(prof.jerk(0.5 * (t0 + t1)))
        sol = solve_ivp(lambda t, y, jk=jk: [y[1], y[2], jk], (t0, t1), x, method="DOP853",
                        rtol=1e-13, atol=1e-15)
        x = sol.y[:, -1]
        out.append(x.copy())
    return np.array(out)


@pytest.mark.parametrize("targets", [[0.1], [0.1, 0.105, -0.2, 0.0], [0.5, 0.0]])
def test_profile_matches_the_integrated_jerk(targets):
    prof = point_to_point(targets, v_max=V, a_max=A, j_max=J, dwell=0.05, delay=0.02)
    ref = _integrate_jerk(prof)
    tk = prof.times
    scale = max(abs(t) for t in targets)
    np.testing.assert_allclose(prof(tk), ref[:, 0], rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(prof.velocity(tk), ref[:, 1], rtol=0, atol=1e-10 * V)
    np.testing.assert_allclose(prof.acceleration(tk), ref[:, 2], rtol=0, atol=1e-10 * A)
    # the distance: every target reached, the total travel is the sum of the moves
    path = np.abs(np.diff([0.0, *targets])).sum()
    assert prof.total_variation(float(tk[-1])) == pytest.approx(path, rel=1e-12)


def test_continuity_at_every_knot_and_limits_met():
    prof = point_to_point(stroke=0.3, count=2, v_max=V, a_max=A, j_max=J, dwell=0.0)
    c = prof.coef
    dur = np.diff(prof.times)
    # left limit of segment k at its end, from its own polynomial
    p_end = c[:, 0] + dur * c[:, 1] + dur**2 * c[:, 2] / 2 + dur**3 * c[:, 3] / 6
    v_end = c[:, 1] + dur * c[:, 2] + dur**2 * c[:, 3] / 2
    a_end = c[:, 2] + dur * c[:, 3]
    np.testing.assert_allclose(p_end[:-1], c[1:, 0], rtol=0, atol=1e-14)
    np.testing.assert_allclose(v_end[:-1], c[1:, 1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(a_end[:-1], c[1:, 2], rtol=0, atol=1e-10)
    t = np.linspace(0.0, prof.times[-1], 200_001)
    assert np.max(np.abs(prof.velocity(t))) <= V * (1 + 1e-12)
    assert np.max(np.abs(prof.acceleration(t))) <= A * (1 + 1e-12)
    assert np.max(np.abs(prof.jerk(t))) <= J
    # a 0.3 m move at these limits reaches v_max (0.3 > v (v/a + a/j) = 0.193 m)
    assert np.max(prof.velocity(t)) == pytest.approx(V, rel=1e-9)
    assert prof.notes == ()
    # every move starts and ends at rest, on its target
    ends = prof.times[np.isin(prof.values, [0.0, 0.3])]
    assert np.all(prof.velocity(ends) == 0.0) and np.all(prof.acceleration(ends) == 0.0)


def test_short_move_reduced_velocity_closed_form():
    # d = 0.1 m: d < v (v/a + a/j) = 0.193 m, d >= 2 a³/j² = 0.054 m: a is reached, v is not;
    # the peak speed solves d = v_p²/a + v_p a/j (the two halves of the move)
    d = 0.1
    vp = max(np.roots([1.0 / A, A / J, -d]).real)
    prof = point_to_point([d], v_max=V, a_max=A, j_max=J, dwell=0.1)
    t = np.union1d(np.linspace(0.0, prof.times[-1], 400_001), prof.times)
    assert np.max(prof.velocity(t)) == pytest.approx(vp, rel=1e-8)
    assert np.max(prof.acceleration(t)) == pytest.approx(A, rel=1e-12)
    assert prof.times[-1] - 0.1 == pytest.approx(2 * (vp / A + A / J), rel=1e-12)
    assert prof.notes == (f"move 1 (0 -> 0.1 m): v_max not reached (peak {vp:.4g} m/s of 2)",)


def test_short_move_reduced_acceleration_closed_form():
    # d = 5 mm < 2 a³/j² = 0.054 m: four jerk phases of T_j, d = 2 j T_j³
    d = 0.005
    tj = (d / (2 * J)) ** (1 / 3)
    prof = point_to_point([0.1, 0.1 + d], v_max=V, a_max=A, j_max=J, dwell=0.05)
    k0 = np.searchsorted(prof.times, prof.times[-1] - 0.05 - 4 * tj - 1e-9)
    t = np.union1d(np.linspace(prof.times[k0], prof.times[-1], 200_001), prof.times[k0:])
    assert np.max(prof.velocity(t)) == pytest.approx(J * tj**2, rel=1e-8)
    assert np.max(prof.acceleration(t)) == pytest.approx(J * tj, rel=1e-12)
    assert prof(prof.times[-1]) == 0.1 + d
    note = prof.notes[-1]
    assert note.startswith("move 2 (0.1 -> 0.105 m): v_max not reached")
    assert f"a_max not reached (peak {J * tj:.4g} m/s^2 of 30)" in note


def test_dwell_is_bitwise_constant_and_breakpoints_are_nodes():
    prof = point_to_point([0.1, 0.0], dwell=0.1)
    t_out = output_times(0.5, 1e-4)
    grid = build_grid(t_out, 1e-4, prof, constant_length(0.43), 1e-3)
    t_end = grid.t_start + grid.hs
    for k, tk in enumerate(prof.times[1:-1], start=1):
        assert np.min(np.abs(grid.t_start - tk)) == 0.0, f"knot {k} at {tk} s is no node"
    # the first dwell: r exactly the target at every sample and at every step end
    d0, d1 = prof.times[np.nonzero(prof.values == 0.1)[0][[0, -1]]]
    sel = (t_out >= d0) & (t_out <= d1)
    assert np.all(prof(t_out[sel]) == 0.1)
    inside = (grid.t_start >= d0) & (t_end <= d1)
    assert np.all(grid.r0[inside] == 0.1) and np.all(grid.r1[inside] == 0.1)
    # the exact profile at the ends of every step; linear inside: error <= a h²/8
    np.testing.assert_array_equal(grid.r0, prof(grid.t_start))
    mid = prof(grid.t_start + 0.5 * grid.hs)
    err = np.max(np.abs(mid - 0.5 * (grid.r0 + grid.r1)))
    assert err <= prof.params["a_max"] * 1e-8 / 8 * (1 + 1e-6)
    assert err > 0.5 * prof.params["a_max"] * 1e-8 / 8  # (the bound is attained)


def test_bad_profiles_are_refused():
    with pytest.raises(ParameterError, match="either targets or a stroke"):
        point_to_point()
    with pytest.raises(ParameterError, match="a_max"):
        point_to_point([0.1], a_max=-1.0)
    with pytest.raises(ParameterError, match="count"):
        point_to_point(stroke=0.1, count=0)


def _study(tmp_path, a_max, extra=""):
    from cddopt.study.schema import load_study

    p = tmp_path / "s.yaml"
    p.write_text(textwrap.dedent(f"""\
        name: p2p
        controller:
          force_limit: 2000.0
        {extra}
        trajectories:
          step: {{reference: {{kind: step}}, duration: 0.5}}
          pulses: {{reference: {{kind: pulses}}, duration: 2.0}}
          move:
            reference: {{kind: point_to_point, stroke: 0.1, count: 1, a_max: {a_max},
                        j_max: 10000.0}}
            duration: 0.5
        """))
    return load_study(p)


def test_study_refuses_a_profile_beyond_the_motor(tmp_path):
    from cddopt.model import BeamParameters
    from cddopt.study.errors import StudyFileError

    ok = _study(tmp_path, 30.0)
    assert ok.trajectories["move"].reference.profile().notes
    m = BeamParameters().moving_mass(0.020)  # the heaviest catalogue radius
    with pytest.raises(StudyFileError) as exc:
        _study(tmp_path, 100.0)
    msg = str(exc.value)
    assert "s.yaml:" in msg and "trajectories.move.reference.a_max" in msg
    assert f"peak feedforward force {m * 100:.4g} N" in msg
    assert f"a_max ≤ {2000 / m:.4g} m/s²" in msg
    # a feedforward mass given is the one checked
    with pytest.raises(StudyFileError, match="m̂ = 40 kg"):
        _study(tmp_path, 60.0, "  feedforward: {mass: 40.0}")
