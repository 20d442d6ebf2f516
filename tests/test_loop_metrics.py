"""Margins of the drive's loop against answers computed elsewhere: closed forms on an
integrator loop (continuous and sampled with one sample of delay), a frequency scan of
python-control's L, and python-control's discrete-time margins on a c2d'ed loop."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from cddopt import loop_metrics as lm
from cddopt.drive import Drive, LowPass, Notch, current_loop_section, filter_sections
from cddopt.loop_metrics import loop_margins_at, margins_over_lengths, sampled_loop

WD = 2 * math.pi * 1000.0
GAINS = (6.85e5, 1.9e7, 1.4e4)  # the README's Table II design (r = 12 mm), N/m, N/(m s), N s/m


@pytest.fixture(scope="module")
def model():
    from cddopt.chain import build_lpv, length_grid, reduced_models
    from cddopt.closed_loop import ClosedLoopModel
    from cddopt.lpv import Basis

    lpv = build_lpv(reduced_models(0.012, length_grid(8), n_elements=40),
                    Basis.parse("power:-2"))
    return ClosedLoopModel(lpv)


def _integrator():
    return (np.zeros((1, 1)), np.ones((1, 1)), np.ones((1, 1)), np.zeros((1, 1)))


def test_integrator_loop_continuous_known_answer():
    K = 50.0  # L(s) = K/s: crossover at K rad/s, PM = 90°, delay margin π/(2K)
    m = loop_margins_at(sampled_loop(_integrator(), (K, 0.0, 0.0), WD, Drive(), 0.4))
    assert m.n_crossovers == 1 and m.stable
    assert m.first_crossover_hz == pytest.approx(K / (2 * math.pi), rel=1e-9)
    assert m.phase_margin_deg == pytest.approx(90.0, abs=1e-7)
    assert m.delay_margin_s == pytest.approx(math.pi / (2 * K), rel=1e-9)
    assert m.delay_margin_s == pytest.approx(math.radians(m.phase_margin_deg)
                                             / (2 * math.pi * m.first_crossover_hz))
    assert math.isinf(m.gain_margin)  # the phase never reaches −180°
    # |S|, |T| < 1 at every frequency, tending to 1 at the ends of the grid
    assert 0.9999 < m.m_s <= 1.0 and 0.999 < m.m_t <= 1.0


def test_integrator_loop_sampled_with_one_sample_delay_known_answer():
    # L(z) = K T / (z (z − 1)): |L| = 1 at 2 sin(ωT/2) = K T, ∠L = −π/2 − 3ωT/2,
    # so ω_c = (2/T) asin(KT/2), PM = π/2 − 3 ω_c T / 2, delay margin PM/ω_c;
    # at Nyquist L = −KT/2: GM = 2/(KT) (Jury: stable for KT < 1).
    K, T = 800.0, 1e-4
    m = loop_margins_at(sampled_loop(_integrator(), (K, 0.0, 0.0), WD,
                                     Drive(sample_period=T, delay_samples=1), 0.4))
    wc = 2 / T * math.asin(K * T / 2)
    pm = math.pi / 2 - 1.5 * wc * T
    assert m.sampled and m.stable and m.n_crossovers == 1
    assert 2 * math.pi * m.first_crossover_hz == pytest.approx(wc, rel=1e-9)
    assert math.radians(m.phase_margin_deg) == pytest.approx(pm, rel=1e-9)
    assert m.delay_margin_s == pytest.approx(pm / wc, rel=1e-9)
    # phase crossover: −π/2 − 3ωT/2 = −π at ω = π/(3T)
    w180 = math.pi / (3 * T)
    gm = 2 * math.sin(w180 * T / 2) / (K * T)
    assert m.gain_margin == pytest.approx(gm, rel=1e-9)
    assert 2 * math.pi * m.gain_margin_freq_hz == pytest.approx(w180, rel=1e-9)


def _control_loop(model, length, drive, gains=GAINS):
    """L built by python-control: ss plant, current loop, c2d, the PID as a tf."""
    A, B, C, D = model.plant_to_encoder(length)
    P = control.ss(A, B, C, D)
    cl = current_loop_section(drive)
    if cl is not None:  # ss * ss (a tf product of this order loses digits near s = 0)
        P = P * control.ss(control.tf(list(cl.num), list(cl.den)))
    kp, ki, kd = gains
    T = drive.sample_period
    if T is None:
        L = control.ss(control.tf([kp + kd * WD, kp * WD + ki, ki * WD], [1, WD, 0]))
        for s in filter_sections(drive):
            L = control.ss(control.tf(list(s.num), list(s.den))) * L
        return P * L
    a = math.exp(-WD * T)
    z = control.tf([1, 0], [1], T)
    L = control.ss(kp + ki * T / (z - 1) + kd * WD * (z - 1) / (z - a))
    for s in filter_sections(drive):  # state space throughout: tf products of this order
        L = control.ss(control.sample_system(  # near z = 1 lose every digit
            control.tf(list(s.num), list(s.den)), T, "tustin",
            prewarp_frequency=s.prewarp_omega)) * L
    L = control.ss(control.tf([1], [1] + [0] * drive.delay_samples, T)) * L
    return control.sample_system(control.ss(P), T, "zoh") * L


def _response(L, f):
    """python-control's L at ``f`` (Hz): its own realisation (A, B, C, D), evaluated by a
    batched solve (python-control's discrete frequency_response takes ~0.1 ms a point;
    the two agree, checked on a short grid)."""
    lam = np.exp(2j * math.pi * f * L.dt) if L.dt else 2j * math.pi * f
    n = L.nstates
    x = np.linalg.solve(lam[:, None, None] * np.eye(n) - L.A,
                        np.broadcast_to(L.B.astype(complex), (f.size, n, 1)))
    h = (L.C @ x)[:, 0, 0] + L.D[0, 0]
    short = f[:: max(1, f.size // 50)]
    np.testing.assert_allclose(h[:: max(1, f.size // 50)],
                               np.asarray(L.frequency_response(2 * math.pi * short)
                                          .complex).ravel(), rtol=1e-8)
    return h


def _scan_crossings(resp, f):
    lm = np.log(np.abs(resp))
    i = np.nonzero(np.sign(lm[:-1]) != np.sign(lm[1:]))[0]
    return f[i] - lm[i] * (f[i + 1] - f[i]) / (lm[i + 1] - lm[i])


@pytest.mark.parametrize("length", [0.33, 0.53])
def test_crossovers_match_a_scan_of_python_control_L(model, length):
    drive = Drive()
    L = _control_loop(model, length, drive)
    f = np.geomspace(0.05, 2e4, 100_000)
    ref = _scan_crossings(_response(L, f), f)
    m = loop_margins_at(sampled_loop(model.plant_to_encoder(length), GAINS, WD, drive,
                                     length))
    ours = np.array([c.freq_hz for c in m.crossovers])
    assert ours.size == ref.size > 1  # |L| crosses 0 dB at the beam modes too
    np.testing.assert_allclose(ours, ref, rtol=1e-5)
    _, pm, _, _, wgc, _ = control.stability_margins(L)
    assert m.phase_margin_deg == pytest.approx(pm, abs=1e-4)


DRIVES = {
    "10kHz": Drive(sample_period=1e-4),
    "8kHz+current+filters": Drive(sample_period=1.25e-4, current_loop_bandwidth_hz=1500.0,
                                  lowpass=LowPass(freq_hz=1000.0),
                                  notches=(Notch(freq_hz=60.0, depth_db=10.0,
                                                 width_damping=0.1),)),
    "4kHz delay 2": Drive(sample_period=2.5e-4, delay_samples=2,
                          current_loop_bandwidth_hz=1000.0, current_loop_order=2),
}


def _scan_phase_crossings(resp, f):
    """(f, 1/|L|) where python-control's L crosses the negative real axis, on a scan."""
    i = np.nonzero((np.sign(resp.imag[:-1]) != np.sign(resp.imag[1:]))
                   & (resp.real[:-1] < 0))[0]
    t = resp.imag[i] / (resp.imag[i] - resp.imag[i + 1])
    return f[i] + t * (f[i + 1] - f[i]), 1.0 / np.abs(resp[i] + t * (resp[i + 1] - resp[i]))


@pytest.mark.parametrize("name", list(DRIVES))
def test_sampled_margins_match_a_scan_of_python_control_c2d_loop(model, name):
    drive, length = DRIVES[name], 0.43
    L = _control_loop(model, length, drive)
    m = loop_margins_at(sampled_loop(model.plant_to_encoder(length), GAINS, WD, drive,
                                     length))
    f = np.geomspace(0.05, 0.4999999 / drive.sample_period, 100_000)
    resp = _response(L, f)
    np.testing.assert_allclose([c.freq_hz for c in m.crossovers], _scan_crossings(resp, f),
                               rtol=1e-5)
    fp, gp = _scan_phase_crossings(resp, f)
    up = gp > 1
    assert m.gain_margin == pytest.approx(gp[up].min(), rel=1e-4)
    assert m.gain_margin_freq_hz == pytest.approx(fp[up][np.argmin(gp[up])], rel=1e-5)
    assert m.gain_reduction_margin == pytest.approx(gp[~up].max(), rel=1e-4)
    # the scan's peaks lie at most ~(spacing/ζ)² below the refined ones
    ms_scan, mt_scan = np.max(np.abs(1 / (1 + resp))), np.max(np.abs(resp / (1 + resp)))
    assert ms_scan * (1 - 1e-6) <= m.m_s <= ms_scan * (1 + 1e-3)  # 1e-6: the two realisations
    assert mt_scan * (1 - 1e-6) <= m.m_t <= mt_scan * (1 + 1e-3)
    cl_poles = control.feedback(L, 1).poles()
    assert m.stable == bool(np.all(np.abs(cl_poles) < 1.0))


@pytest.mark.slow
def test_sampled_margins_match_python_control_stability_margins(model):
    """python-control's own discrete-time margins (stability_margins on the c2d loop;
    it falls back to its frequency-response method on a loop of this order)."""
    drive, length = DRIVES["10kHz"], 0.43
    L = _control_loop(model, length, drive)
    m = loop_margins_at(sampled_loop(model.plant_to_encoder(length), GAINS, WD, drive,
                                     length))
    with pytest.warns(UserWarning):
        gms, pms, sms, wpc, wgc, wms = control.stability_margins(L, returnall=True)
    pms, gms, wpc = np.atleast_1d(pms), np.atleast_1d(gms), np.atleast_1d(wpc)
    assert m.phase_margin_deg == pytest.approx(pms[np.argmin(np.abs(pms))], abs=1e-3)
    # python-control 0.10's fallback also returns points that are no phase crossing (on
    # this loop 84 points, 83 with a phase of L between 92 and 176 deg, e.g. a "GM" of
    # 2.89 at 5.3 Hz where L is at -175.5 deg): keep those where its own L is at -180 deg
    phase = np.array([np.angle(L(np.exp(1j * w * drive.sample_period)), deg=True)
                      for w in wpc])
    at_180 = np.abs(np.abs(phase) - 180.0) < 0.01
    assert at_180.any()
    assert m.gain_margin == pytest.approx(gms[at_180 & (gms > 1)].min(), rel=1e-5)
    # likewise its stability margins: of 135 points 1 has |1 + L| equal to the margin it
    # reports (the others give M_S up to 1.5e5); keep the ones that are
    sms, wms = np.atleast_1d(sms), np.atleast_1d(wms)
    dist = np.array([abs(1 + L(np.exp(1j * w * drive.sample_period))) for w in wms])
    true_sm = np.abs(dist - sms) < 1e-6 * np.maximum(1.0, dist)
    assert true_sm.any()
    assert m.m_s == pytest.approx(1.0 / sms[true_sm].min(), rel=1e-4)


def test_unstable_sampled_loop_is_reported_unstable():
    # L = K T/(z (z − 1)) is unstable for K T > 1 (Jury): GM < 1 there
    m = loop_margins_at(sampled_loop(_integrator(), (1.2e4, 0.0, 0.0), WD,
                                     Drive(sample_period=1e-4), 0.4))
    assert not m.stable and m.gain_margin == math.inf and m.gain_reduction_margin < 1.0


def test_margins_over_lengths_worst_and_where(model):
    drive = Drive(sample_period=1e-4, current_loop_bandwidth_hz=1000.0)
    lengths = np.linspace(0.33, 0.53, 21)
    r = margins_over_lengths(model, GAINS, drive, lengths)
    w = r.worst()
    ms = r.column("m_s")
    assert w["m_s"] == ms.max() and w["m_s_length"] == lengths[np.argmax(ms)]
    pm = r.column("phase_margin_deg")
    assert w["phase_margin_deg"] == pm.min()
    one = loop_margins_at(sampled_loop(model.plant_to_encoder(float(lengths[3])), GAINS, WD,
                                       drive, float(lengths[3])))
    assert r.margins[3].m_s == one.m_s


def test_penalty_stability_of_the_real_form_equals_the_complex_loops(model):
    """The penalty's frozen-loop stability (the closed loop in real coordinates, dgeev)
    against each length's complex closed loop (SampledLoop.stable, zgeev): the same
    poles to rounding, and the same flag for random gain sets and for gains 1e-6 inside
    and outside the stability boundary, found by bisection along random directions."""
    from cddopt.loop_metrics import SensitivityPeaks

    rng = np.random.default_rng(7)
    lengths = [0.33, 0.43, 0.53]
    for name in ("10kHz", "8kHz+current+filters", "4kHz delay 2"):
        drive = DRIVES[name]
        sp = SensitivityPeaks(model, drive, lengths)
        # the real form where the modal form's residues are conjugate to rounding; the
        # second-order current loop's ill-conditioned modes (residues conjugate to
        # ~4e-6 only) keep the complex basis
        assert sp._cl.dtype == (complex if name == "4kHz delay 2" else float), name

        def complex_flags(k, sp=sp):
            return np.array([sp._at(i, *k[i])[0].stable() for i in range(len(lengths))])

        for _ in range(20):
            k = np.asarray(GAINS) * np.exp(rng.uniform(-2.0, 2.0, (len(lengths), 3)))
            np.testing.assert_array_equal(sp._stable(k), complex_flags(k))
            A = sp._cl[0] + np.einsum("kg,gknm->knm", k, sp._cl[1:])
            for i in range(len(lengths)):
                ref = sp._at(i, *k[i])[0].closed_loop_poles()
                got = np.linalg.eigvals(A[i])
                d = np.abs(got[:, None] - ref[None, :]).min(axis=1)
                # the poles near z = 0 of a two-sample delay form a defective pair
                # (their computed values carry ~√eps in either form); the stability
                # flag reads the largest |z|, which is well conditioned
                assert np.max(d) < 1e-6, (name, i)
                assert np.max(np.abs(got)) == pytest.approx(np.max(np.abs(ref)), abs=1e-12)
        for _ in range(4):  # along a direction: stable at scale 1, unstable at 1e3
            k0 = np.asarray(GAINS) * np.exp(rng.uniform(-0.5, 0.5, 3))
            k0 = np.tile(k0, (len(lengths), 1))
            lo, hi = 1.0, 1e3
            if not (complex_flags(k0).all() and not complex_flags(hi * k0).any()):
                continue
            for _ in range(60):
                mid = math.sqrt(lo * hi)
                lo, hi = (mid, hi) if complex_flags(mid * k0).all() else (lo, mid)
            for s in (lo * (1 - 1e-6), hi * (1 + 1e-6)):
                np.testing.assert_array_equal(sp._stable(s * k0), complex_flags(s * k0))


def test_sensitivity_peaks_of_the_tuner_match_the_margins(model):
    """The tuner's fast M_S (gain-independent parts precomputed, the grid peak refined
    as the margins refine it) against the refined margins (themselves checked against
    python-control above): the verdict's value, not a grid's underestimate of it."""
    from cddopt.loop_metrics import SensitivityPeaks

    lengths = [0.33, 0.43, 0.53]
    for name in ("10kHz", "8kHz+current+filters"):  # M_S 1.7; 14-21
        drive = DRIVES[name]
        sp = SensitivityPeaks(model, drive, lengths)
        peaks, prof = sp.profile(GAINS)
        np.testing.assert_array_equal(peaks, sp.m_s(GAINS))
        for l, ms, s_abs in zip(lengths, peaks, prof, strict=True):
            loop = sampled_loop(model.plant_to_encoder(l), GAINS, WD, drive, l)
            ref = loop_margins_at(loop)
            assert ms == pytest.approx(ref.m_s, rel=1e-9), (name, l)
            # the profile is |S| on the margins' grid
            f = lm._grid(loop)
            np.testing.assert_allclose(s_abs, np.abs(1 / (1 + loop.response(f))), rtol=1e-9)
            assert np.max(s_abs) <= ms * (1 + 1e-12)
        # above refine_above the refined peak, below it the grid's (the penalty's use)
        grid_ms, _ = sp.profile(GAINS, refine_above=math.inf)
        np.testing.assert_array_equal(grid_ms, [np.max(a) for a in prof])
        split = float(np.median(peaks))
        mixed, _ = sp.profile(GAINS, refine_above=split)
        np.testing.assert_array_equal(mixed, np.where(grid_ms >= split, peaks, grid_ms))
    unstable = SensitivityPeaks(model, Drive(sample_period=2.5e-4, delay_samples=2,
                                             current_loop_bandwidth_hz=1000.0,
                                             current_loop_order=2), [0.43]).m_s(GAINS)
    assert np.isinf(unstable[0])  # that loop is unstable (python-control agrees, above)
